//! Small factored MDPs of our own design, built through the public [`FactoredMdpBuilder`]
//! and used to check that every learner works on models nobody tuned it on.
//!
//! Each model differs from SysAdmin and FireFightingGraph in what a learner has to cope with:
//!
//! | model | local values | actions | rewards | coupling |
//! |---|---|---|---|---|
//! | [`SupplyChain`] | 4 (stock) | 3 (order 0, 1, 2) | both signs | a stage's stock moves with its own and its customer's orders (through actions), and with its supplier's stock |
//! | [`RepairCrew`] | 3 (condition) | 2 (run, repair) | both signs | neighbours share a repair crew (through actions) and a broken machine wears its neighbours (through states) |
//!
//! [`Reservoirs`] is not a factored model at all: a simulator with continuous levels, which the
//! learners reach through a tile coding ([`crate::basis::tiles`]).
//!
//! The first two have an exact optimum for n ≤ 5 ([`crate::mdp::ExactSolver`]), and a hand-written
//! reference policy ([`LocalRule`]). The learner matrix (`cargo run --release --example
//! learner_matrix`) scores every learner on them.
//!
//! [`FactoredMdpBuilder`]: crate::mdp::FactoredMdpBuilder

pub mod repair_crew;
pub mod reservoirs;
mod rule;
pub mod supply_chain;

pub use repair_crew::{RepairCrew, RepairCrewParams};
pub use reservoirs::{PumpBelow, Reservoirs, ReservoirsParams, TiledReservoirs};
pub use rule::LocalRule;
pub use supply_chain::{SupplyChain, SupplyChainParams};

use crate::error::{Error, Result};

/// Refuses a probability outside [0, 1] (or NaN) for the config field `field`.
pub(crate) fn check_probability(field: &str, p: f64) -> Result<()> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field: field.into(),
            value: p.to_string(),
            reason: "must be a probability in [0, 1]".into(),
        })
    }
}

/// Refuses a value that is not finite, or negative, for the config field `field`.
pub(crate) fn check_cost(field: &str, c: f64) -> Result<()> {
    if c.is_finite() && c >= 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field: field.into(),
            value: c.to_string(),
            reason: "must be finite and at least 0".into(),
        })
    }
}

/// Refuses fewer than one agent, or more than `max`.
pub(crate) fn check_agents(field: &str, n: usize, max: usize) -> Result<()> {
    if (1..=max).contains(&n) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field: field.into(),
            value: n.to_string(),
            reason: format!("must lie in 1..={max}"),
        })
    }
}

/// Most agents of a zoo model (its builder tabulates O(n) small tables).
pub const MAX_ZOO_AGENTS: usize = 1 << 16;
