//! A line of machines whose neighbours share repair crews.

use serde::{Deserialize, Serialize};

use super::{LocalRule, MAX_ZOO_AGENTS, check_agents, check_cost, check_probability};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, FactoredMdp, FactoredMdpBuilder, InitialDistribution, StateVar};

/// Condition of a machine: good.
pub const GOOD: usize = 0;
/// Condition of a machine: worn.
pub const WORN: usize = 1;
/// Condition of a machine: broken.
pub const BROKEN: usize = 2;
/// Action: run the machine.
pub const RUN: usize = 0;
/// Action: stop it and call the crew.
pub const REPAIR: usize = 1;

/// The numbers of a [`RepairCrew`].
///
/// Defaults (ours): `p_wear = 0.1`, `p_break = 0.15`, `neighbour_bonus = 0.15`,
/// `p_repair_alone = 0.9`, `p_repair_shared = 0.4`, `production = [1.0, 0.6, 0.0]`
/// (good, worn, broken), `repair_cost = 0.4`, `broken_penalty = 0.5`, `discount = 0.95`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RepairCrewParams {
    /// P(good → worn) of a running machine with no broken neighbour.
    pub p_wear: f64,
    /// P(worn → broken) of a running machine with no broken neighbour.
    pub p_break: f64,
    /// Added to both per broken neighbour (its load moves to the neighbours).
    pub neighbour_bonus: f64,
    /// P(a repair restores the machine to good) when no neighbour calls the crew too.
    pub p_repair_alone: f64,
    /// The same when a neighbour calls it in the same step (the crew is split).
    pub p_repair_shared: f64,
    /// Reward of running in each condition (good, worn, broken).
    pub production: [f64; 3],
    /// Cost of a repair call.
    pub repair_cost: f64,
    /// Cost per step of a broken machine, whatever its action.
    pub broken_penalty: f64,
    /// Discount γ in [0, 1).
    pub discount: f64,
}

impl Default for RepairCrewParams {
    fn default() -> Self {
        RepairCrewParams {
            p_wear: 0.1,
            p_break: 0.15,
            neighbour_bonus: 0.15,
            p_repair_alone: 0.9,
            p_repair_shared: 0.4,
            production: [1.0, 0.6, 0.0],
            repair_cost: 0.4,
            broken_penalty: 0.5,
            discount: 0.95,
        }
    }
}

impl RepairCrewParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("p_wear", self.p_wear),
            ("p_break", self.p_break),
            ("neighbour_bonus", self.neighbour_bonus),
            ("p_repair_alone", self.p_repair_alone),
            ("p_repair_shared", self.p_repair_shared),
        ] {
            check_probability(&format!("RepairCrewParams.{field}"), v)?;
        }
        if let Some(v) = self.production.iter().find(|v| !v.is_finite()) {
            return Err(Error::InvalidConfig {
                field: "RepairCrewParams.production".into(),
                value: v.to_string(),
                reason: "must be finite".into(),
            });
        }
        check_cost("RepairCrewParams.repair_cost", self.repair_cost)?;
        check_cost("RepairCrewParams.broken_penalty", self.broken_penalty)?;
        crate::learn::check_discount("RepairCrewParams.discount", self.discount)
    }
}

/// n machines in a line (ours); neighbours share a repair crew.
///
/// # State, actions
/// Machine i's condition c_i ∈ {[`GOOD`], [`WORN`], [`BROKEN`]} is `StateVar(i)`, owned by
/// agent i, which runs the machine ([`RUN`]) or stops it and calls the crew ([`REPAIR`]).
///
/// # Transitions
/// With b the number of broken neighbours (i ± 1): a running machine wears, good → worn
/// w.p. min(1, `p_wear` + b·`neighbour_bonus`), and breaks, worn → broken w.p.
/// min(1, `p_break` + b·`neighbour_bonus`); a broken one stays broken. A repair restores
/// the machine to good w.p. `p_repair_alone`, or only `p_repair_shared` when a neighbour
/// calls the crew in the same step; otherwise the condition stays. So c'_i depends on the
/// conditions and the **actions** of i − 1, i and i + 1.
///
/// # Rewards (owned by the machine)
/// `production[c_i]` when running, −`repair_cost` when repairing, and −`broken_penalty`
/// while broken: rewards of both signs.
///
/// # Initial state
/// Every condition uniform, independently.
///
/// # Example
/// ```
/// use coordinated_rl::env::zoo::{RepairCrew, RepairCrewParams};
/// use coordinated_rl::mdp::{ExactConfig, ExactSolver, Policy};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let line = RepairCrew::new(4, RepairCrewParams::default())?;
/// let mdp = line.to_factored_mdp()?;
/// let solver = ExactSolver::new(&mdp, ExactConfig::default())?;
/// let optimal = solver.initial_value(&solver.solve()?.values)?;
/// let rule = line.hand_policy();
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
/// let v = solver.evaluate_policy(|x, a| rule.act(x, a, &mut rng))?;
/// assert!(solver.initial_value(&v.values)? < optimal);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct RepairCrew {
    n: usize,
    params: RepairCrewParams,
}

impl RepairCrew {
    /// A line of `n` machines.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for n outside 1..=[`MAX_ZOO_AGENTS`] or bad parameters.
    pub fn new(n: usize, params: RepairCrewParams) -> Result<Self> {
        check_agents("RepairCrew.n", n, MAX_ZOO_AGENTS)?;
        params.validate()?;
        Ok(RepairCrew { n, params })
    }

    /// Number of machines (agents).
    pub fn num_machines(&self) -> usize {
        self.n
    }

    /// The parameters.
    pub fn params(&self) -> &RepairCrewParams {
        &self.params
    }

    /// The hand-written rule: repair a broken machine; repair a worn one unless its left
    /// neighbour is not good (and so may call the crew itself).
    pub fn hand_policy(&self) -> LocalRule {
        LocalRule::new(
            "repair when broken, or worn with a good left neighbour",
            self.n,
            vec![2; self.n],
            |x, i| match x[i] {
                BROKEN => REPAIR,
                WORN if i == 0 || x[i - 1] == GOOD => REPAIR,
                _ => RUN,
            },
        )
    }

    /// The model as a [`FactoredMdp`] (the type's docs give the rules).
    ///
    /// # Errors
    /// None for valid parameters.
    pub fn to_factored_mdp(&self) -> Result<FactoredMdp> {
        let p = self.params.clone();
        let n = self.n;
        let mut b = FactoredMdpBuilder::new(p.discount);
        let c: Vec<StateVar> = (0..n)
            .map(|i| b.add_state_var(format!("machine{i}"), 3))
            .collect();
        let a: Vec<AgentId> = (0..n)
            .map(|i| b.add_agent(format!("operator{i}"), 2))
            .collect();
        for i in 0..n {
            b.set_owner(c[i], a[i]);
        }
        for i in 0..n {
            let range: Vec<usize> = (i.saturating_sub(1)..=(i + 1).min(n - 1)).collect();
            let me = i - range[0];
            let state_parents: Vec<StateVar> = range.iter().map(|&j| c[j]).collect();
            let agent_parents: Vec<AgentId> = range.iter().map(|&j| a[j]).collect();
            let p = p.clone();
            b.set_transition_fn(c[i], state_parents, agent_parents, move |x, act, row| {
                let own = x[me];
                let others = (0..x.len()).filter(|&j| j != me);
                if act[me] == REPAIR {
                    let shared = others.clone().any(|j| act[j] == REPAIR);
                    let ok = if shared {
                        p.p_repair_shared
                    } else {
                        p.p_repair_alone
                    };
                    row[GOOD] += ok;
                    row[own] += 1.0 - ok;
                } else {
                    let broken = others.filter(|&j| x[j] == BROKEN).count() as f64;
                    let bonus = broken * p.neighbour_bonus;
                    match own {
                        GOOD => {
                            let w = (p.p_wear + bonus).min(1.0);
                            row[WORN] += w;
                            row[GOOD] += 1.0 - w;
                        }
                        WORN => {
                            let k = (p.p_break + bonus).min(1.0);
                            row[BROKEN] += k;
                            row[WORN] += 1.0 - k;
                        }
                        _ => row[BROKEN] += 1.0,
                    }
                }
            })?;
            b.add_reward_fn(a[i], vec![c[i]], vec![a[i]], |x, act| {
                let work = if act[0] == RUN {
                    p.production[x[0]]
                } else {
                    -p.repair_cost
                };
                work - if x[0] == BROKEN {
                    p.broken_penalty
                } else {
                    0.0
                }
            })?;
        }
        b.set_initial_distribution(InitialDistribution::uniform(&vec![3; n]));
        b.build()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_are_tabulated() {
        let line = RepairCrew::new(3, RepairCrewParams::default()).unwrap();
        let mdp = line.to_factored_mdp().unwrap();
        // Machines (worn, broken, good); 0 and 1 repair (sharing the crew), 2 runs.
        let (x, act) = ([WORN, BROKEN, GOOD], [REPAIR, REPAIR, RUN]);
        // 0 → good w.p. 0.4; 1 stays broken w.p. 0.6; 2 (one broken neighbour) wears w.p.
        // 0.1 + 0.15.
        let p = mdp
            .transition_prob(&x, &act, &[GOOD, BROKEN, WORN])
            .unwrap();
        assert!((p - 0.4 * 0.6 * 0.25).abs() < 1e-12, "{p}");
        let mut r = [0.0; 3];
        mdp.agent_rewards(&x, &act, &mut r).unwrap();
        assert_eq!(r, [-0.4, -0.9, 1.0]);
        assert!(
            RepairCrew::new(
                2,
                RepairCrewParams {
                    p_wear: 1.5,
                    ..Default::default()
                }
            )
            .is_err()
        );
    }
}
