//! A line of reservoirs with continuous levels, filled from one shared main: a simulator
//! whose states are not discrete (no factored model), for the learners' continuous-state path.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::{MAX_ZOO_AGENTS, check_agents, check_cost};
use crate::basis::{Basis, RbfGrid, RealFeatures, TileCoding, TileGroup, Tiled, TiledState};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, Policy, Simulator, StepStatus};

/// The observation function of [`Reservoirs::tiled`]: level `d`.
pub type Observe = fn(&Vec<f64>, usize) -> f64;

/// [`Reservoirs`] seen through its tile coding ([`Reservoirs::tiled`]).
pub type TiledReservoirs = Tiled<Reservoirs, Observe>;

/// The numbers of [`Reservoirs`].
///
/// Defaults (ours): `inflow = 0.2`, `shared_loss = 0.25`, `demand = [0.02, 0.14]`,
/// `low = 0.2`, `shortage_cost = 1.0`, `pump_cost = 0.05`, `discount = 0.95`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ReservoirsParams {
    /// Water a pump adds in one step when no neighbour pumps.
    pub inflow: f64,
    /// Share of the inflow lost per pumping neighbour (the main's pressure is shared), in [0, 0.5].
    pub shared_loss: f64,
    /// The range [a, b] of the uniform demand drawn from each reservoir per step.
    pub demand: [f64; 2],
    /// Below this level a reservoir is short.
    pub low: f64,
    /// Cost per short reservoir per step.
    pub shortage_cost: f64,
    /// Cost of running a pump for one step.
    pub pump_cost: f64,
    /// Discount γ in [0, 1).
    pub discount: f64,
}

impl Default for ReservoirsParams {
    fn default() -> Self {
        ReservoirsParams {
            inflow: 0.2,
            shared_loss: 0.25,
            demand: [0.02, 0.14],
            low: 0.2,
            shortage_cost: 1.0,
            pump_cost: 0.05,
            discount: 0.95,
        }
    }
}

impl ReservoirsParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, value: String, reason: &str| Error::InvalidConfig {
            field: format!("ReservoirsParams.{field}"),
            value,
            reason: reason.into(),
        };
        if !(self.inflow.is_finite() && (0.0..=1.0).contains(&self.inflow)) {
            return Err(bad("inflow", self.inflow.to_string(), "must lie in [0, 1]"));
        }
        if !(0.0..=0.5).contains(&self.shared_loss) {
            return Err(bad(
                "shared_loss",
                self.shared_loss.to_string(),
                "must lie in [0, 0.5]",
            ));
        }
        let [a, b] = self.demand;
        if !(0.0 <= a && a <= b && b <= 1.0) {
            return Err(bad(
                "demand",
                format!("{:?}", self.demand),
                "must be 0 <= a <= b <= 1",
            ));
        }
        if !(0.0..=1.0).contains(&self.low) {
            return Err(bad("low", self.low.to_string(), "must lie in [0, 1]"));
        }
        check_cost("ReservoirsParams.shortage_cost", self.shortage_cost)?;
        check_cost("ReservoirsParams.pump_cost", self.pump_cost)?;
        crate::learn::check_discount("ReservoirsParams.discount", self.discount)
    }
}

/// n reservoirs on a line (ours), each with a continuous level in [0, 1] and a pump on one
/// shared main.
///
/// # State, actions
/// The state is the n levels (`Vec<f64>`, all 0.5 at reset; a level outside [0, 1] or not
/// finite is refused with [`Error::InvalidInput`]). Agent i runs its pump (action 1) or not
/// (0).
///
/// # Transitions (one step)
/// Reservoir i receives `inflow` · a_i · (1 − `shared_loss` · (a_{i−1} + a_{i+1})) — a
/// neighbour pumping at the same time halves the pressure in part — loses a demand drawn
/// uniformly from `demand`, and its level is clamped to [0, 1]. So neighbours do best when
/// they take turns: the coupling is through actions.
///
/// # Rewards (owned by the reservoir)
/// −`shortage_cost` when the next level is below `low`; −`pump_cost` when the pump ran.
///
/// The learners reach it through a tile coding ([`Reservoirs::tiled`]): each level tiled on
/// its own, and each neighbouring pair of levels tiled together.
#[derive(Clone, Debug, PartialEq)]
pub struct Reservoirs {
    n: usize,
    params: ReservoirsParams,
    action_counts: Vec<usize>,
}

impl Reservoirs {
    /// A line of `n` reservoirs.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for `n` outside 1..=[`MAX_ZOO_AGENTS`] or a bad parameter.
    pub fn new(n: usize, params: ReservoirsParams) -> Result<Self> {
        check_agents("Reservoirs n", n, MAX_ZOO_AGENTS)?;
        params.validate()?;
        Ok(Reservoirs {
            n,
            params,
            action_counts: vec![2; n],
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ReservoirsParams {
        &self.params
    }

    /// The tile coding the learners see: group i (i < n) tiles level i with `tiles` tiles and
    /// 4 tilings; group n + i (i < n − 1) tiles levels i and i + 1 together with 4 tiles per
    /// level and 2 tilings.
    ///
    /// # Errors
    /// As [`TileCoding::new`].
    pub fn tile_coding(&self, tiles: usize) -> Result<TileCoding> {
        let single = (0..self.n).map(|i| TileGroup {
            dims: vec![i],
            low: vec![0.0],
            high: vec![1.0],
            tiles,
            tilings: 4,
        });
        let pairs = (0..self.n.saturating_sub(1)).map(|i| TileGroup {
            dims: vec![i, i + 1],
            low: vec![0.0; 2],
            high: vec![1.0; 2],
            tiles: 4,
            tilings: 2,
        });
        TileCoding::new(self.n, single.chain(pairs).collect())
    }

    /// The simulator seen through [`Reservoirs::tile_coding`]`(8)`.
    ///
    /// # Errors
    /// As [`Reservoirs::tile_coding`].
    pub fn tiled(self) -> Result<TiledReservoirs> {
        let coding = self.tile_coding(8)?;
        #[allow(clippy::ptr_arg)] // the simulator's state type is `Vec<f64>`
        fn level(s: &Vec<f64>, d: usize) -> f64 {
            s.get(d).copied().unwrap_or(f64::NAN)
        }
        Ok(Tiled::new(self, coding, level as Observe))
    }

    /// The basis over `coding` (from [`Reservoirs::tile_coding`]): a constant, and per
    /// reservoir i the tiles of its level over its own pump (owner i) and the tiles of levels
    /// i, i + 1 over both their pumps (owner i).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a coding that is not [`Reservoirs::tile_coding`]'s shape
    /// for this line (observation length, number of groups, a group's dimensions); as
    /// [`TileCoding::add_blocks`].
    pub fn basis(&self, coding: &TileCoding) -> Result<Basis> {
        let n = self.n;
        let dims_ok = coding.groups().iter().enumerate().all(|(g, group)| {
            if g < n {
                group.dims == [g]
            } else {
                group.dims == [g - n, g - n + 1]
            }
        });
        if coding.observation_len() != n || coding.groups().len() != 2 * n - 1 || !dims_ok {
            return Err(Error::ShapeMismatch {
                what: format!("tile coding of a line of {n} reservoirs (Reservoirs::tile_coding)"),
                expected: format!("{n} levels in {} groups", 2 * n - 1),
                got: format!(
                    "{} levels in {} groups",
                    coding.observation_len(),
                    coding.groups().len()
                ),
            });
        }
        let mut basis = Basis::new(coding.cards().to_vec(), self.action_counts.clone())?;
        basis.add_constant("constant", AgentId::new(0))?;
        for i in 0..self.n {
            let a = AgentId::new(i);
            coding.add_blocks(&mut basis, i, a, &[a])?;
            if i + 1 < self.n {
                coding.add_blocks(&mut basis, self.n + i, a, &[a, AgentId::new(i + 1)])?;
            }
        }
        Ok(basis)
    }

    /// The radial-basis basis over the levels (the state itself, `Vec<f64>`; no tile coding):
    /// a constant, and per reservoir i [`RbfGrid::default`] (8 normalised Gaussians on
    /// [0, 1]) of level i over its own pump and a normalised 4 × 4 grid of levels i, i + 1 over
    /// both pumps (owner i).
    ///
    /// # Errors
    /// As [`Basis::add_real`] (none for a valid line).
    pub fn rbf_basis(&self) -> Result<Basis> {
        let n = self.n;
        let single = RealFeatures::rbf(RbfGrid::default())?;
        let pair = RealFeatures::rbf(RbfGrid {
            low: vec![0.0; 2],
            high: vec![1.0; 2],
            centres: vec![4, 4],
            ..RbfGrid::default()
        })?;
        let mut basis = Basis::with_real_inputs(Vec::new(), n, self.action_counts.clone())?;
        basis.add_constant("constant", AgentId::new(0))?;
        for i in 0..n {
            let a = AgentId::new(i);
            basis.add_real(format!("level[{i}]"), a, vec![i], vec![a], single.clone())?;
            if i + 1 < n {
                let b = AgentId::new(i + 1);
                basis.add_real(
                    format!("pair[{i}]"),
                    a,
                    vec![i, i + 1],
                    vec![a, b],
                    pair.clone(),
                )?;
            }
        }
        Ok(basis)
    }

    /// The hand rule: pump while the level is below `threshold`.
    pub fn pump_below(threshold: f64) -> PumpBelow {
        PumpBelow {
            threshold,
            yielding: false,
        }
    }

    /// The coordinated hand rule: of the reservoirs below `threshold`, the lowest pumps first
    /// (ties: the lower index) and its neighbours yield, then the next lowest that is left,
    /// and so on (a maximal set of wanting reservoirs with no two neighbours), so that
    /// neighbours take turns rather than share the main's pressure. It reads every level, which
    /// the independent rule [`Reservoirs::pump_below`] does not; it allocates a list per step.
    pub fn pump_below_yielding(threshold: f64) -> PumpBelow {
        PumpBelow {
            threshold,
            yielding: true,
        }
    }
}

/// Pump while the level is below a threshold ([`Reservoirs::pump_below`]), optionally
/// yielding to a lower neighbour ([`Reservoirs::pump_below_yielding`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PumpBelow {
    threshold: f64,
    yielding: bool,
}

impl Policy<Vec<f64>> for PumpBelow {
    fn act(&self, state: &Vec<f64>, joint_action: &mut [usize], _rng: &mut dyn Rng) -> Result<()> {
        if state.len() != joint_action.len() {
            return Err(Error::ShapeMismatch {
                what: "levels of a Reservoirs state (one per pump)".into(),
                expected: joint_action.len().to_string(),
                got: state.len().to_string(),
            });
        }
        for (a, &x) in joint_action.iter_mut().zip(state) {
            *a = usize::from(x < self.threshold);
        }
        if self.yielding {
            // Greedy by priority: the lowest level first (ties: the lower index) pumps, its
            // neighbours then yield; the result is a maximal set of wanting reservoirs with no
            // two neighbours.
            let mut order: Vec<usize> =
                (0..state.len()).filter(|&i| joint_action[i] == 1).collect();
            order.sort_by(|&i, &j| state[i].total_cmp(&state[j]).then(i.cmp(&j)));
            joint_action.fill(0);
            for i in order {
                let left = i > 0 && joint_action[i - 1] == 1;
                let right = i + 1 < state.len() && joint_action[i + 1] == 1;
                if !left && !right {
                    joint_action[i] = 1;
                }
            }
        }
        Ok(())
    }
}

impl Policy<TiledState<Vec<f64>>> for PumpBelow {
    fn act(
        &self,
        state: &TiledState<Vec<f64>>,
        joint_action: &mut [usize],
        rng: &mut dyn Rng,
    ) -> Result<()> {
        Policy::<Vec<f64>>::act(self, &state.inner, joint_action, rng)
    }
}

impl Simulator for Reservoirs {
    type State = Vec<f64>;

    fn num_agents(&self) -> usize {
        self.n
    }

    fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }

    fn discount(&self) -> f64 {
        self.params.discount
    }

    fn state_heap_bytes(&self) -> usize {
        self.n * std::mem::size_of::<f64>()
    }

    fn reset(&self, _rng: &mut dyn Rng) -> Vec<f64> {
        vec![0.5; self.n]
    }

    fn step_into(
        &self,
        state: &Vec<f64>,
        joint_action: &[usize],
        next_state: &mut Vec<f64>,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let n = self.n;
        if state.len() != n || joint_action.len() != n || rewards.len() != n {
            return Err(Error::ShapeMismatch {
                what: format!("Reservoirs with {n} pumps: levels, actions, reward slots"),
                expected: format!("{n}, {n}, {n}"),
                got: format!("{}, {}, {}", state.len(), joint_action.len(), rewards.len()),
            });
        }
        crate::error::check_domain("joint action", joint_action, &self.action_counts)?;
        if let Some(i) = state.iter().position(|x| !(0.0..=1.0).contains(x)) {
            return Err(Error::InvalidInput {
                what: "Reservoirs state".into(),
                reason: format!("level {i} is {}, outside [0, 1]", state[i]),
            });
        }
        let p = &self.params;
        next_state.resize(n, 0.0);
        for i in 0..n {
            let a = joint_action[i] as f64;
            let left = if i > 0 { joint_action[i - 1] } else { 0 };
            let right = joint_action.get(i + 1).copied().unwrap_or(0);
            let inflow = p.inflow * a * (1.0 - p.shared_loss * (left + right) as f64);
            let u: f64 = rng.random();
            let demand = p.demand[0] + (p.demand[1] - p.demand[0]) * u;
            let x = (state[i] + inflow - demand).clamp(0.0, 1.0);
            next_state[i] = x;
            rewards[i] = -p.pump_cost * a - if x < p.low { p.shortage_cost } else { 0.0 };
        }
        Ok(StepStatus::default())
    }
}
