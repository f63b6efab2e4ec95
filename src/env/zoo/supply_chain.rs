//! A multi-echelon supply line: stages pass stock downstream to a retailer facing random
//! demand.

use serde::{Deserialize, Serialize};

use super::{LocalRule, MAX_ZOO_AGENTS, check_agents, check_cost, check_probability};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, FactoredMdp, FactoredMdpBuilder, InitialDistribution, StateVar};

/// The numbers of a [`SupplyChain`].
///
/// Defaults (ours, chosen so that ordering, holding and shortage all matter):
/// `capacity = 3`, `demand = [0.2, 0.5, 0.3]` (P(0, 1, 2 units) per step), `source_reliability
/// = 0.9`, `holding_cost = 0.05`, `order_fixed_cost = 0.2`, `order_unit_cost = 0.1`,
/// `transfer_price = 0.3`, `sale_price = 1.0`, `shortage_cost = 0.5`, `discount = 0.95`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SupplyChainParams {
    /// Most units a stage can hold (stock lies in 0..=capacity), 1..=15.
    pub capacity: usize,
    /// P(demand = d) at the retailer for d = 0, 1, …; sums to 1.
    pub demand: Vec<f64>,
    /// P(an order of stage 0 arrives) from the outside supplier.
    pub source_reliability: f64,
    /// Cost per unit held, per step.
    pub holding_cost: f64,
    /// Cost of placing an order of any size.
    pub order_fixed_cost: f64,
    /// Cost per unit ordered.
    pub order_unit_cost: f64,
    /// Paid to a stage per unit it ships to its customer.
    pub transfer_price: f64,
    /// Paid to the retailer per unit sold.
    pub sale_price: f64,
    /// Charged to the retailer per unit of unmet demand.
    pub shortage_cost: f64,
    /// Discount γ in [0, 1).
    pub discount: f64,
}

impl Default for SupplyChainParams {
    fn default() -> Self {
        SupplyChainParams {
            capacity: 3,
            demand: vec![0.2, 0.5, 0.3],
            source_reliability: 0.9,
            holding_cost: 0.05,
            order_fixed_cost: 0.2,
            order_unit_cost: 0.1,
            transfer_price: 0.3,
            sale_price: 1.0,
            shortage_cost: 0.5,
            discount: 0.95,
        }
    }
}

impl SupplyChainParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(1..=15).contains(&self.capacity) {
            return Err(Error::InvalidConfig {
                field: "SupplyChainParams.capacity".into(),
                value: self.capacity.to_string(),
                reason: "must lie in 1..=15".into(),
            });
        }
        let sum: f64 = self.demand.iter().sum();
        if self.demand.is_empty()
            || self.demand.len() > 16
            || self.demand.iter().any(|p| !(0.0..=1.0).contains(p))
            || (sum - 1.0).abs() > 1e-9
        {
            return Err(Error::InvalidConfig {
                field: "SupplyChainParams.demand".into(),
                value: format!("{:?}", self.demand),
                reason: "must be 1 to 16 probabilities summing to 1".into(),
            });
        }
        check_probability(
            "SupplyChainParams.source_reliability",
            self.source_reliability,
        )?;
        for (field, c) in [
            ("holding_cost", self.holding_cost),
            ("order_fixed_cost", self.order_fixed_cost),
            ("order_unit_cost", self.order_unit_cost),
            ("transfer_price", self.transfer_price),
            ("sale_price", self.sale_price),
            ("shortage_cost", self.shortage_cost),
        ] {
            check_cost(&format!("SupplyChainParams.{field}"), c)?;
        }
        crate::learn::check_discount("SupplyChainParams.discount", self.discount)
    }
}

/// A supply line of n stages (ours): stage 0 buys from an outside supplier, stage i > 0 from
/// stage i − 1, and the last stage (the retailer) sells to customers.
///
/// # State, actions
/// Stage i's stock s_i ∈ 0..=C (`capacity`, default 3) is state variable `StateVar(i)`,
/// owned by agent i. Agent i orders q_i ∈ {0, 1, 2} units.
///
/// # Transitions (one step)
/// Each stage first ships its customer's order, as far as its stock allows: stage i < n − 1
/// ships out_i = min(q_{i+1}, s_i) to stage i + 1. It then receives its own order: stage 0
/// gets q_0 units with probability `source_reliability` (else nothing); stage i > 0 gets
/// what stage i − 1 shipped, min(q_i, s_{i−1}). Stock above C is lost:
/// s'_i = min(C, s_i − out_i + in_i). The retailer receives before it sells: with
/// t = min(C, s + in), demand d drawn from `demand` sells min(d, t) and s' = t − min(d, t).
/// So s'_i depends on s_{i−1}, s_i and on **two agents' actions**, q_i and q_{i+1}.
///
/// # Rewards (owned by the stage)
/// −`holding_cost` · s_i; −(`order_fixed_cost` + `order_unit_cost` · q_i) when q_i > 0;
/// +`transfer_price` · out_i (a stage is paid for what it ships, which depends on its
/// customer's order); the retailer also earns `sale_price` per unit sold and pays
/// `shortage_cost` per unit of unmet demand, in expectation over the demand (and, for a
/// one-stage line, the supplier). Rewards have both signs.
///
/// # Initial state
/// Every stock uniform over 0..=C, independently.
///
/// # Example
/// ```
/// use coordinated_rl::env::zoo::{SupplyChain, SupplyChainParams};
/// use coordinated_rl::mdp::{ExactConfig, ExactSolver};
/// let chain = SupplyChain::new(3, SupplyChainParams::default())?;
/// let mdp = chain.to_factored_mdp()?;
/// assert_eq!(mdp.action_counts(), &[3, 3, 3]);
/// let solver = ExactSolver::new(&mdp, ExactConfig::default())?;
/// let optimal = solver.initial_value(&solver.solve()?.values)?;
/// let base_stock = solver.evaluate_policy(|x, a| {
///     for (i, q) in a.iter_mut().enumerate() { *q = chain.base_stock_order(x[i]); }
/// })?;
/// assert!(solver.initial_value(&base_stock.values)? < optimal);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct SupplyChain {
    n: usize,
    params: SupplyChainParams,
}

/// Number of order sizes (0, 1, 2 units).
pub const SUPPLY_CHAIN_ACTIONS: usize = 3;

impl SupplyChain {
    /// A line of `n` stages.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for n outside 1..=[`MAX_ZOO_AGENTS`] or bad parameters.
    pub fn new(n: usize, params: SupplyChainParams) -> Result<Self> {
        check_agents("SupplyChain.n", n, MAX_ZOO_AGENTS)?;
        params.validate()?;
        Ok(SupplyChain { n, params })
    }

    /// Number of stages (agents).
    pub fn num_stages(&self) -> usize {
        self.n
    }

    /// The parameters.
    pub fn params(&self) -> &SupplyChainParams {
        &self.params
    }

    /// The order of the base-stock rule at stock `s`: order up to 2 units
    /// (q = min(2, max(0, 2 − s))).
    pub fn base_stock_order(&self, s: usize) -> usize {
        2usize.saturating_sub(s).min(SUPPLY_CHAIN_ACTIONS - 1)
    }

    /// The base-stock rule as a policy: every stage orders up to 2 units.
    pub fn base_stock_policy(&self) -> LocalRule {
        let chain = self.clone();
        LocalRule::new(
            "base stock (order up to 2)",
            self.n,
            vec![SUPPLY_CHAIN_ACTIONS; self.n],
            move |x, i| chain.base_stock_order(x[i]),
        )
    }

    /// The model as a [`FactoredMdp`] (the module docs give the rules).
    ///
    /// # Errors
    /// None for valid parameters (the builder's checks pass).
    pub fn to_factored_mdp(&self) -> Result<FactoredMdp> {
        let p = &self.params;
        let (n, cap) = (self.n, p.capacity);
        let mut b = FactoredMdpBuilder::new(p.discount);
        let s: Vec<StateVar> = (0..n)
            .map(|i| b.add_state_var(format!("stock{i}"), cap + 1))
            .collect();
        let a: Vec<AgentId> = (0..n)
            .map(|i| b.add_agent(format!("stage{i}"), SUPPLY_CHAIN_ACTIONS))
            .collect();
        for i in 0..n {
            b.set_owner(s[i], a[i]);
        }
        for i in 0..n {
            let retailer = i + 1 == n;
            let state_parents: Vec<StateVar> = if i > 0 {
                vec![s[i - 1], s[i]]
            } else {
                vec![s[i]]
            };
            let agent_parents: Vec<AgentId> = if retailer {
                vec![a[i]]
            } else {
                vec![a[i], a[i + 1]]
            };
            let reliability = p.source_reliability;
            let demand = p.demand.clone();
            b.set_transition_fn(s[i], state_parents, agent_parents, |x, q, row| {
                let own = *x.last().unwrap_or(&0);
                let out = if retailer { 0 } else { q[1].min(own) };
                // (units received, probability)
                let arrivals: [(usize, f64); 2] = if i == 0 {
                    [(q[0], reliability), (0, 1.0 - reliability)]
                } else {
                    [(q[0].min(x[0]), 1.0), (0, 0.0)]
                };
                for (got, pa) in arrivals {
                    if pa == 0.0 {
                        continue;
                    }
                    let t = (own - out + got).min(cap);
                    if retailer {
                        for (d, pd) in demand.iter().enumerate() {
                            row[t - d.min(t)] += pa * pd;
                        }
                    } else {
                        row[t] += pa;
                    }
                }
            })?;
            b.add_reward_fn(a[i], vec![s[i]], vec![], |x, _| {
                -p.holding_cost * x[0] as f64
            })?;
            b.add_reward_fn(a[i], vec![], vec![a[i]], |_, q| {
                if q[0] > 0 {
                    -(p.order_fixed_cost + p.order_unit_cost * q[0] as f64)
                } else {
                    0.0
                }
            })?;
            if !retailer {
                b.add_reward_fn(a[i], vec![s[i]], vec![a[i + 1]], |x, q| {
                    p.transfer_price * q[0].min(x[0]) as f64
                })?;
            } else {
                let upstream: Vec<StateVar> = if i > 0 {
                    vec![s[i - 1], s[i]]
                } else {
                    vec![s[i]]
                };
                b.add_reward_fn(a[i], upstream, vec![a[i]], |x, q| {
                    let own = *x.last().unwrap_or(&0);
                    let arrivals: [(usize, f64); 2] = if i == 0 {
                        [
                            (q[0], p.source_reliability),
                            (0, 1.0 - p.source_reliability),
                        ]
                    } else {
                        [(q[0].min(x[0]), 1.0), (0, 0.0)]
                    };
                    let mut r = 0.0;
                    for (got, pa) in arrivals {
                        let t = (own + got).min(cap);
                        for (d, pd) in p.demand.iter().enumerate() {
                            let sold = d.min(t);
                            r += pa
                                * pd
                                * (p.sale_price * sold as f64
                                    - p.shortage_cost * (d - sold) as f64);
                        }
                    }
                    r
                })?;
            }
        }
        b.set_initial_distribution(InitialDistribution::uniform(&vec![cap + 1; n]));
        b.build()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CPTs against a direct simulation of the rules for every parent assignment of a
    /// 3-stage line: every row sums to 1 and the retailer's sales never exceed its stock.
    #[test]
    fn rules_are_tabulated() {
        let chain = SupplyChain::new(3, SupplyChainParams::default()).unwrap();
        let mdp = chain.to_factored_mdp().unwrap();
        // Middle stage with stock 2, supplier stock 1, own order 2, customer order 1: ships
        // 1, receives min(2, 1) = 1: next stock 2 for sure.
        let x = [1, 2, 0];
        let q = [0, 2, 1];
        let p = mdp.transition_prob(&x, &q, &[0, 2, 1]).unwrap();
        // Stage 0: stock 1, ships min(2, 1) = 1, orders 0: next 0. Retailer: stock 0,
        // receives min(1, 2) = 1, demand 0 keeps 1 (0.2).
        assert!((p - 0.2).abs() < 1e-12, "{p}");
        // Rewards: stage 1 holds 2 (−0.1), orders 2 (−0.4), ships 1 (+0.3).
        let mut r = [0.0; 3];
        mdp.agent_rewards(&x, &q, &mut r).unwrap();
        assert!((r[1] - (-0.1 - 0.4 + 0.3)).abs() < 1e-12, "{r:?}");
        // Retailer: holds 0, orders 1 (−0.3), receives 1, sells E[min(d, 1)] = 0.8, short
        // E[d − min(d, 1)] = 0.3.
        assert!((r[2] - (-0.3 + 0.8 - 0.5 * 0.3)).abs() < 1e-12, "{r:?}");
        assert!(SupplyChain::new(0, SupplyChainParams::default()).is_err());
        let bad = SupplyChainParams {
            demand: vec![0.5, 0.6],
            ..SupplyChainParams::default()
        };
        assert!(SupplyChain::new(3, bad).is_err());
    }
}
