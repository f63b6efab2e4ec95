//! FireFightingGraph: a line of firefighters between burning houses (Oliehoek, Spaan, Whiteson
//! & Vlassis, *Exploiting Locality of Interaction in Factored Dec-POMDPs*, AAMAS 2008; the
//! numbers are those of the MADP Toolbox's `ProblemFireFightingGraph`), here fully observable.
//!
//! n agents stand between n + 1 houses in a line; house h has a fire level in 0..N_f
//! (default N_f = 3). Agent i stands between houses i and i + 1 and fights at one of them:
//! action [`FIGHT_LEFT`] (0) fights house i, [`FIGHT_RIGHT`] (1) house i + 1. The state space
//! has N_f^(n+1) states and the joint action space 2^n joint actions.
//!
//! # Transition model (one slice of a dynamic Bayesian network)
//! Each house moves independently given its own level, its neighbours' levels and the number
//! k of agents fighting it (agents i − 1 choosing FIGHT_RIGHT and i choosing FIGHT_LEFT).
//! "A neighbour burns" means that an adjacent house has level > 0;
//! higher = min(level + 1, N_f − 1), lower = max(level − 1, 0):
//! - k = 0: a neighbour burns → higher w.p. 0.8, same w.p. 0.2; else level 0 stays 0; else
//!   higher w.p. 0.4, same w.p. 0.6.
//! - k = 1: a neighbour burns → lower w.p. 0.6, same w.p. 0.4; else level 0 stays 0; else
//!   lower (w.p. 1).
//! - k ≥ 2: the fire is put out (level 0).
//!
//! [`FireFightingParams::next_level_distribution`] gives these rows.
//!
//! # Rewards
//! House h pays −(its fire level in the next state). Both the [`FactoredMdp`] and the
//! dedicated simulator pay, at step t, the *expected* value of that reward given (x_t, a_t),
//! R_h(x, a) = −E[level'_h | x_{h−1..h+1}, a_{h−1}, a_h]: every policy has the same value as
//! under the sampled reward, the two simulators agree exactly, and learners see less noise.
//!
//! **Ownership** (for local-reward learners and DR/DVF): house h's reward is shared equally by
//! the agents that can fight it — agents h − 1 and h for an inner house (1/2 each), agent 0
//! for house 0 and agent n − 1 for house n — so agent i's reward covers exactly its two houses.
//!
//! # Initial state, discount, evaluation
//! Every house's level is uniform over 0..N_f, independently. The papers' Dec-POMDP versions are
//! finite-horizon; the discount γ = 0.95 is ours ([`FireFightingParams::discount`]), and so is
//! the evaluation protocol of the `ffg` example, the library's default
//! [`EvalConfig`](crate::eval::EvalConfig): 20 runs of 100 steps from the initial
//! distribution, value per agent.
//!
//! # State layout
//! A state is a `Vec<usize>` of the n + 1 house levels; state variable `StateVar(h)` is house h
//! and agent `AgentId(i)` firefighter i in [`FireFightingGraph::to_factored_mdp`]. The generic
//! local state of agent i ([`FactoredMdp::local_state_vars`]: the variables whose CPT reads
//! its action) is therefore (house i, house i + 1), which is also this module's
//! [`LocalView`].
//!
//! # Example
//! ```
//! use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams, FireFightingPolicy};
//! use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
//! use coordinated_rl::mdp::ExactConfig;
//! let ffg = FireFightingGraph::new(3, FireFightingParams::default())?;
//! // The exact optimum and the uniform random policy (3 agents, 4 houses: 81 states).
//! let reference = ffg.exact_reference(&ExactConfig::default())?;
//! let hotter = reference.value_per_agent(&FireFightingPolicy::HotterNeighbour)?;
//! assert!(reference.random_per_agent() < hotter && hotter <= reference.optimal_per_agent());
//! // The dedicated simulator under the evaluation protocol (20 runs of 100 steps).
//! let mc = evaluate_with_seed(&ffg, &FireFightingPolicy::HotterNeighbour, &EvalConfig::default(), 7)?;
//! assert!(mc.mean < 0.0);
//! # Ok::<(), coordinated_rl::Error>(())
//! ```

mod basis;
mod params;
mod policy;

use rand::Rng;

use crate::error::{Error, Result};
use crate::mdp::{
    AgentId, ExactConfig, ExactSolution, ExactSolver, FactoredMdp, FactoredMdpBuilder,
    InitialDistribution, LocalView, Policy, Simulator, StateVar, StepStatus,
};
use crate::memory::MemoryEstimate;

pub use basis::{FireFightingBasis, firefighting_basis, firefighting_state_basis};
pub use params::{
    FIGHT_LEFT, FIGHT_RIGHT, FireFightingParams, MAX_FIRE_LEVELS, P_EXTINGUISH_ALONE,
    P_EXTINGUISH_NEIGHBOUR_BURNS, P_SPREAD_ALONE, P_SPREAD_NEIGHBOUR_BURNS,
};
use params::{expected_next_level, fill_next_level_row, next_level_law};
pub use policy::FireFightingPolicy;

/// The outcome of one house's step in one case (level, a neighbour burns, min(k, 2)): the
/// next level is `lo` when the house's uniform draw is below `threshold`, else `hi`.
#[derive(Copy, Clone, Debug, PartialEq)]
struct Outcome {
    threshold: u64,
    lo: usize,
    hi: usize,
    /// −E[level'], the reward of a house owned by one agent.
    reward_full: f64,
    /// −E[level'] · 1/2, each owner's share of an inner house's reward.
    reward_half: f64,
}

/// The integer form of the test `u < p` for rand's uniform f64 `u = (x >> 11) · 2^-53`:
/// `u < p` exactly when `x >> 11 < ceil(p · 2^53)` (p · 2^53 is exact in f64).
#[inline]
fn threshold(p: f64) -> u64 {
    (p * (1u64 << 53) as f64).ceil() as u64
}

/// A validated FireFightingGraph instance: it is a fast dedicated [`Simulator`], converts to the
/// equivalent [`FactoredMdp`], and is its own [`LocalView`].
///
/// # Examples
/// ```
/// use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams, FireFightingPolicy};
/// use coordinated_rl::mdp::{Policy, Simulator};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = FireFightingGraph::new(4, FireFightingParams::default())?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(42);
/// let mut x = env.reset(&mut rng);
/// assert_eq!(x.len(), 5);
/// let (mut next, mut r, mut a) = (x.clone(), vec![0.0; 4], vec![0; 4]);
/// let mut total = 0.0;
/// for _ in 0..100 {
///     FireFightingPolicy::HotterNeighbour.act(&x, &mut a, &mut rng)?;
///     env.step_into(&x, &a, &mut next, &mut r, &mut rng)?;
///     total += r.iter().sum::<f64>();
///     std::mem::swap(&mut x, &mut next);
/// }
/// assert!(total <= 0.0);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct FireFightingGraph {
    num_agents: usize,
    params: FireFightingParams,
    action_counts: Vec<usize>,
    initial: InitialDistribution,
    /// Indexed by (level · 2 + neighbour burns) · 3 + min(k, 2).
    outcomes: Vec<Outcome>,
}

impl FireFightingGraph {
    /// An instance with `num_agents` firefighters (`num_agents + 1` houses).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for 0 agents or from [`FireFightingParams::validate`];
    /// [`Error::ResourceLimit`] when the simulator's buffers (a few words per house, the
    /// initial distribution's N_f probabilities per house) exceed `params.memory_cap`.
    pub fn new(num_agents: usize, params: FireFightingParams) -> Result<Self> {
        params.validate()?;
        if num_agents == 0 {
            return Err(Error::InvalidConfig {
                field: "num_agents".into(),
                value: "0".into(),
                reason: "FireFightingGraph needs at least one agent".into(),
            });
        }
        let houses = num_agents as u128 + 1;
        let nf = params.fire_levels;
        let mut need = MemoryEstimate::new("FireFightingGraph simulator");
        // Action counts, a state and a next state; the initial distribution; the outcomes.
        need.add_u128::<usize>(3 * houses)
            .add_u128::<f64>(houses.saturating_mul(nf as u128 + 3))
            .add_u128::<Outcome>(6 * nf as u128);
        params.memory_cap.check(&need)?;
        let mut outcomes = Vec::with_capacity(6 * nf);
        for level in 0..nf {
            for burns in [false, true] {
                for k in 0..3 {
                    let law = next_level_law(level, burns, k, nf - 1);
                    let [(a, pa), (b, pb)] = law;
                    // The model's sampler inverts the CDF in level order: from one uniform u it
                    // picks the lower level a when u < P(a), else b. This table draws the same
                    // next level from the same uniform.
                    let (lo, hi) = if pa > 0.0 {
                        (a, if pb > 0.0 { b } else { a })
                    } else {
                        (b, b)
                    };
                    let e = expected_next_level(&law);
                    outcomes.push(Outcome {
                        threshold: if lo == hi { u64::MAX } else { threshold(pa) },
                        lo,
                        hi,
                        reward_full: -e,
                        reward_half: -e * 0.5,
                    });
                }
            }
        }
        Ok(FireFightingGraph {
            num_agents,
            action_counts: vec![2; num_agents],
            initial: InitialDistribution::uniform(&vec![nf; num_agents + 1]),
            params,
            outcomes,
        })
    }

    /// Number of houses (n + 1).
    pub fn num_houses(&self) -> usize {
        self.num_agents + 1
    }

    /// The parameters.
    pub fn params(&self) -> &FireFightingParams {
        &self.params
    }

    /// The state variable of house `house` in [`FireFightingGraph::to_factored_mdp`].
    pub fn house_var(house: usize) -> StateVar {
        StateVar::new(house)
    }

    /// The agents that can fight house `house` (its reward's owners): agent h − 1 (fighting
    /// right) and agent h (fighting left), those that exist. Empty for a house out of range.
    pub fn guards(&self, house: usize) -> Vec<AgentId> {
        let n = self.num_agents;
        let mut g = Vec::with_capacity(2);
        if house > n {
            return g;
        }
        if house > 0 {
            g.push(AgentId::new(house - 1));
        }
        if house < n {
            g.push(AgentId::new(house));
        }
        g
    }

    /// The equivalent factored MDP: one state variable per house, one agent per firefighter
    /// with actions ([`FIGHT_LEFT`], [`FIGHT_RIGHT`]), house h's CPT over (houses h − 1..=h + 1
    /// that exist; agents h − 1, h that exist), its expected reward shared by its guards (see
    /// the module docs), the uniform initial distribution and discount `params.discount`.
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] when a CPT (N_f^4 · 4 entries for an inner house) exceeds
    /// the builder's [`MAX_CPT_ENTRIES`](crate::mdp::MAX_CPT_ENTRIES).
    pub fn to_factored_mdp(&self) -> Result<FactoredMdp> {
        let n = self.num_agents;
        let nf = self.params.fire_levels;
        let mut b = FactoredMdpBuilder::new(self.params.discount);
        let houses: Vec<StateVar> = (0..=n)
            .map(|h| b.add_state_var(format!("house[{h}]"), nf))
            .collect();
        for i in 0..n {
            b.add_agent(format!("firefighter[{i}]"), 2);
        }
        for h in 0..=n {
            let state_parents: Vec<StateVar> =
                houses[h.saturating_sub(1)..=(h + 1).min(n)].to_vec();
            let me = h - h.saturating_sub(1);
            let guards = self.guards(h);
            // Which agent-parent action means "fight house h": agent h − 1 fights right,
            // agent h fights left.
            let fight: Vec<usize> = guards
                .iter()
                .map(|g| {
                    if g.index() + 1 == h {
                        FIGHT_RIGHT
                    } else {
                        FIGHT_LEFT
                    }
                })
                .collect();
            let rule = |x: &[usize], a: &[usize], row: &mut [f64]| {
                let burns = x.iter().enumerate().any(|(j, &v)| j != me && v > 0);
                let k = a.iter().zip(&fight).filter(|(a, f)| a == f).count();
                fill_next_level_row(x[me], burns, k, row);
            };
            b.set_transition_fn(houses[h], state_parents.clone(), guards.clone(), rule)?;
            // The reward table over the same parents: −E[level'_h] · share.
            let share = 1.0 / guards.len() as f64;
            let mut values = Vec::new();
            let mut cards = vec![nf; state_parents.len()];
            cards.extend(std::iter::repeat_n(2, guards.len()));
            crate::factor::for_each_assignment(&cards, |_, z| {
                let (x, a) = z.split_at(state_parents.len());
                let burns = x.iter().enumerate().any(|(j, &v)| j != me && v > 0);
                let k = a.iter().zip(&fight).filter(|(a, f)| a == f).count();
                let law = next_level_law(x[me], burns, k, nf - 1);
                values.push(-expected_next_level(&law) * share);
            });
            for &g in &guards {
                b.add_reward(g, state_parents.clone(), guards.clone(), values.clone());
            }
        }
        b.set_initial_distribution(self.initial.clone());
        b.build()
    }

    /// The exact optimum and the uniform random policy of this instance, by
    /// [`ExactSolver`] on [`FireFightingGraph::to_factored_mdp`] (small n only: the flat space
    /// has N_f^(n+1) · 2^n state-action pairs).
    ///
    /// # Errors
    /// The errors of [`FireFightingGraph::to_factored_mdp`], [`ExactSolver::new`] (e.g.
    /// [`Error::FlatSpaceTooLarge`]) and [`ExactSolver::solve`].
    pub fn exact_reference(&self, config: &ExactConfig) -> Result<ExactReference> {
        let mdp = self.to_factored_mdp()?;
        let solver = ExactSolver::new(&mdp, config.clone())?;
        let solution = solver.solve()?;
        let n = self.num_agents as f64;
        let optimal = solver.initial_value(&solution.values)? / n;
        let k = solver.space().num_joint_actions() as f64;
        let random = solver.evaluate_stochastic_policy(|_, p| p.fill(1.0 / k))?;
        let random = solver.initial_value(&random.values)? / n;
        Ok(ExactReference {
            solver,
            solution,
            num_agents: self.num_agents,
            optimal,
            random,
        })
    }

    fn invalid_shapes(&self, state: usize, actions: usize, rewards: usize) -> Error {
        let n = self.num_agents;
        Error::ShapeMismatch {
            what: format!(
                "FireFightingGraph with {n} agents: houses of the state, actions, reward slots"
            ),
            expected: format!("{}, {n}, {n}", n + 1),
            got: format!("{state}, {actions}, {rewards}"),
        }
    }
}

/// The exact references of a small instance ([`FireFightingGraph::exact_reference`]): values
/// per agent, in expectation over the initial distribution, of the optimal policy and of the
/// uniform random policy, and the solver to evaluate other policies exactly.
#[derive(Clone, Debug)]
pub struct ExactReference {
    solver: ExactSolver,
    solution: ExactSolution,
    num_agents: usize,
    optimal: f64,
    random: f64,
}

impl ExactReference {
    /// V* per agent, E[V*(x₀)] / n.
    pub fn optimal_per_agent(&self) -> f64 {
        self.optimal
    }

    /// The uniform random policy's value per agent.
    pub fn random_per_agent(&self) -> f64 {
        self.random
    }

    /// The solver (flat space, policy evaluation).
    pub fn solver(&self) -> &ExactSolver {
        &self.solver
    }

    /// The optimal values and policy.
    pub fn solution(&self) -> &ExactSolution {
        &self.solution
    }

    /// The exact value per agent of a *deterministic* policy (it is tabulated once per state).
    ///
    /// # Errors
    /// The policy's first error; [`Error::InvalidAssignment`] for an action outside the
    /// action space; the errors of [`ExactSolver::evaluate_table_policy`].
    pub fn value_per_agent<P: Policy<Vec<usize>> + ?Sized>(&self, policy: &P) -> Result<f64> {
        let eval = self.solver.evaluate_table_policy(&self.tabulate(policy)?)?;
        Ok(self.solver.initial_value(&eval.values)? / self.num_agents as f64)
    }

    /// As [`ExactReference::value_per_agent`] over the first `horizon` steps (the evaluation
    /// protocol's 100-step value, without its Monte-Carlo error).
    ///
    /// # Errors
    /// As [`ExactReference::value_per_agent`].
    pub fn value_per_agent_horizon<P: Policy<Vec<usize>> + ?Sized>(
        &self,
        policy: &P,
        horizon: usize,
    ) -> Result<f64> {
        let v = self
            .solver
            .evaluate_table_policy_horizon(&self.tabulate(policy)?, horizon)?;
        Ok(self.solver.initial_value(&v)? / self.num_agents as f64)
    }

    /// The optimal policy's value per agent over the first `horizon` steps.
    ///
    /// # Errors
    /// The errors of [`ExactSolver::evaluate_table_policy_horizon`].
    pub fn optimal_per_agent_horizon(&self, horizon: usize) -> Result<f64> {
        let v = self
            .solver
            .evaluate_table_policy_horizon(&self.solution.policy, horizon)?;
        Ok(self.solver.initial_value(&v)? / self.num_agents as f64)
    }

    /// q = (v − V_random) / (V* − V_random): the share of the way from the random policy to the
    /// optimum that a value per agent `v` covers (NaN when V* = V_random).
    pub fn share_of_optimum(&self, v: f64) -> f64 {
        (v - self.random) / (self.optimal - self.random)
    }

    /// The policy's joint action index in every flat state (the policy's first error is
    /// returned instead).
    fn tabulate<P: Policy<Vec<usize>> + ?Sized>(&self, policy: &P) -> Result<Vec<usize>> {
        let space = self.solver.space();
        // Only a stochastic policy draws from it; the values are for deterministic ones.
        let mut rng = <rand::rngs::Xoshiro256PlusPlus as rand::SeedableRng>::seed_from_u64(0);
        let mut x = vec![0; self.num_agents + 1];
        let mut a = vec![0; self.num_agents];
        (0..space.num_states())
            .map(|s| {
                space.state_into(s, &mut x)?;
                policy.act(&x, &mut a, &mut rng)?;
                space.joint_action_index(&a)
            })
            .collect()
    }
}

/// The typed error of house `h` at fire level `level` (of `nf`) with its right-hand agent's
/// action `right_action`, one of them out of range (kept off the step's hot loop).
#[cold]
fn house_error(h: usize, level: usize, nf: usize, right_action: usize) -> Error {
    if level >= nf {
        crate::error::out_of_domain("state", h, level, nf)
    } else {
        crate::error::out_of_domain("joint action", h, right_action, FIGHT_RIGHT + 1)
    }
}

/// The dedicated simulator: one pass over the houses, one uniform draw per house (drawn in
/// batches with one `fill_bytes`), the next level looked up in a small table. It consumes the
/// generator exactly as the [`FactoredMdp`]'s simulator does (one 64-bit word per house, in
/// house order) and maps each word to the same next level, so for word-based generators
/// (Xoshiro) both produce the same trajectories. The episode never ends by itself.
impl Simulator for FireFightingGraph {
    type State = Vec<usize>;

    fn num_agents(&self) -> usize {
        self.num_agents
    }

    fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }

    fn discount(&self) -> f64 {
        self.params.discount
    }

    fn reset(&self, rng: &mut dyn Rng) -> Vec<usize> {
        self.initial.sample(rng)
    }

    fn step_into(
        &self,
        state: &Vec<usize>,
        joint_action: &[usize],
        next_state: &mut Vec<usize>,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let n = self.num_agents;
        if state.len() != n + 1 || joint_action.len() != n || rewards.len() != n {
            return Err(self.invalid_shapes(state.len(), joint_action.len(), rewards.len()));
        }
        let nf = self.params.fire_levels;
        next_state.resize(n + 1, 0);
        rewards.fill(0.0);
        const BATCH: usize = 64;
        let mut words = [0u8; 8 * BATCH];
        for start in (0..=n).step_by(BATCH) {
            let end = (start + BATCH).min(n + 1);
            let bytes = &mut words[..8 * (end - start)];
            rng.fill_bytes(bytes);
            for (j, h) in (start..end).enumerate() {
                let level = state[h];
                let right_action = joint_action.get(h).copied().unwrap_or(FIGHT_RIGHT);
                if level >= nf || right_action > FIGHT_RIGHT {
                    return Err(house_error(h, level, nf, right_action));
                }
                let left_burns = h > 0 && state[h - 1] > 0;
                let right_burns = h < n && state[h + 1] > 0;
                let from_left = h > 0 && joint_action[h - 1] == FIGHT_RIGHT;
                let from_right = h < n && right_action == FIGHT_LEFT;
                let k = from_left as usize + from_right as usize;
                let o = &self.outcomes[(level * 2 + (left_burns || right_burns) as usize) * 3 + k];
                let mut b = [0u8; 8];
                b.copy_from_slice(&bytes[8 * j..8 * j + 8]);
                let u = u64::from_le_bytes(b) >> 11;
                next_state[h] = if u < o.threshold { o.lo } else { o.hi };
                match (h > 0, h < n) {
                    (true, true) => {
                        rewards[h - 1] += o.reward_half;
                        rewards[h] += o.reward_half;
                    }
                    (true, false) => rewards[h - 1] += o.reward_full,
                    (false, _) => rewards[h] += o.reward_full,
                }
            }
        }
        Ok(StepStatus::default())
    }
}

/// Agent i's local state is N_f · level(i) + level(i + 1) (its two houses, the generic
/// local state of [`FactoredMdp::local_state_vars`], numbered as
/// [`FactoredLocalView`](crate::mdp::FactoredLocalView) numbers it); its neighbours are the
/// agents it shares a house with, i − 1 and i + 1. (The generic view of the model also links
/// agents two apart, whose houses' transitions and rewards read each other's levels.)
impl<S: AsRef<[usize]> + ?Sized> LocalView<S> for FireFightingGraph {
    fn local_state_count(&self, _agent: AgentId) -> usize {
        self.params.fire_levels * self.params.fire_levels
    }

    fn local_state(&self, state: &S, agent: AgentId) -> Option<usize> {
        let state = state.as_ref();
        let nf = self.params.fire_levels;
        let i = agent.index();
        if state.len() != self.num_agents + 1 || i >= self.num_agents {
            return None;
        }
        match (state[i], state[i + 1]) {
            (l, r) if l < nf && r < nf => Some(nf * l + r),
            _ => None,
        }
    }

    fn neighbours(&self) -> Vec<Vec<AgentId>> {
        (0..self.num_agents)
            .map(|i| {
                let mut nb = Vec::with_capacity(2);
                if i > 0 {
                    nb.push(AgentId::new(i - 1));
                }
                if i + 1 < self.num_agents {
                    nb.push(AgentId::new(i + 1));
                }
                nb
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked() {
        let p = FireFightingParams::default();
        assert!(matches!(
            FireFightingGraph::new(0, p.clone()),
            Err(Error::InvalidConfig { .. })
        ));
        assert!(matches!(
            FireFightingGraph::new(usize::MAX, p.clone()),
            Err(Error::ResourceLimit { .. })
        ));
        let big = FireFightingParams {
            fire_levels: MAX_FIRE_LEVELS,
            ..p
        };
        let env = FireFightingGraph::new(2, big).unwrap();
        assert!(matches!(
            env.to_factored_mdp(),
            Err(Error::ResourceLimit { .. })
        ));
    }

    #[test]
    fn guards_and_neighbours() {
        let env = FireFightingGraph::new(3, FireFightingParams::default()).unwrap();
        assert_eq!(env.guards(0), vec![AgentId::new(0)]);
        assert_eq!(env.guards(2), vec![AgentId::new(1), AgentId::new(2)]);
        assert_eq!(env.guards(3), vec![AgentId::new(2)]);
        assert!(env.guards(4).is_empty());
        let nb = LocalView::<[usize]>::neighbours(&env);
        assert_eq!(nb[1], vec![AgentId::new(0), AgentId::new(2)]);
    }
}
