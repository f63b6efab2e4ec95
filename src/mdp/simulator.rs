//! The environment interface the learners use, and its implementation for any factored MDP.

use rand::{Rng, RngExt};

use crate::error::{Error, Result};
use crate::mdp::model::{AgentId, FactoredMdp};

/// Episode-end signals of one step (PettingZoo's `terminations` / `truncations`, shared by all
/// agents since the agents here act in one cooperative team).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct StepStatus {
    /// The new state is terminal (absorbing): do not bootstrap from it.
    pub terminated: bool,
    /// The episode was cut short by the environment (a time limit); the state is not terminal.
    pub truncated: bool,
}

/// The owned result of [`Simulator::step`].
#[derive(Clone, Debug, PartialEq)]
pub struct Step<S> {
    /// The state at t + 1.
    pub next_state: S,
    /// Each agent's reward for the transition (its local reward R_i(x, a)).
    pub rewards: Vec<f64>,
    /// The new state is terminal.
    pub terminated: bool,
    /// The episode was cut short.
    pub truncated: bool,
}

/// A cooperative multiagent environment, in the spirit of PettingZoo's parallel API.
///
/// - A fixed list of agents `0..num_agents()`; agent `i` has `action_counts()[i]` discrete
///   actions, and a joint action is a `[usize]` with one action per agent.
/// - The state is explicit: `reset` returns it, `step` takes it and produces the next one, so a
///   simulator is an immutable description (shareable between threads) and the caller owns the
///   trajectory. The state is the *global* state (PettingZoo's `state()`), which centralised
///   learners use whole and decentralised learners restrict to their scopes.
/// - Per-agent rewards; termination and truncation signals; the discount γ of the task, which
///   the learners and the evaluation read from here (a config holding another γ is refused
///   with [`Error::DiscountMismatch`]).
/// - All randomness comes from the injected `rng`; a simulator never seeds itself.
///
/// The trait is object-safe (`&dyn Simulator<State = Vec<usize>>`, `Box<dyn …>`): the RNG comes
/// in as `&mut dyn Rng`. A caller holding a generic `rng: &mut R` passes `&mut rng`.
///
/// Implement [`Simulator::step_into`] (allocation-free, for learners that take millions of
/// steps); [`Simulator::step`] is provided on top of it. States need not be discrete: a
/// continuous-feature simulator picks any `State` type.
pub trait Simulator {
    /// The global state.
    type State: Clone;

    /// Number of agents.
    fn num_agents(&self) -> usize;

    /// Number of actions of each agent (length `num_agents()`).
    fn action_counts(&self) -> &[usize];

    /// The discount factor γ ∈ [0, 1) of the task.
    fn discount(&self) -> f64;

    /// Heap bytes one state owns (e.g. `8 · len` for a `Vec<usize>` state), for the memory
    /// predictions of sample collection and evaluation ([`crate::memory`]). The default, 0,
    /// suits states without heap data; simulators with `Vec` states should override it.
    fn state_heap_bytes(&self) -> usize {
        0
    }

    /// The agents, in order.
    fn agents(&self) -> std::iter::Map<std::ops::Range<usize>, fn(usize) -> AgentId> {
        (0..self.num_agents()).map(AgentId::new as fn(usize) -> AgentId)
    }

    /// Starts an episode and returns its initial state (drawn from the initial-state
    /// distribution, with `rng`).
    fn reset(&self, rng: &mut dyn Rng) -> Self::State;

    /// Samples x' ~ P(· | `state`, `joint_action`) into `next_state` (overwritten; its buffer
    /// is reused) and writes each agent's reward into `rewards` (length `num_agents()`).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] (a value out of range) or [`Error::ShapeMismatch`] (a wrong
    /// length) when the state, joint action or reward buffer is invalid (implementations may leave
    /// the buffers partly written in that case).
    fn step_into(
        &self,
        state: &Self::State,
        joint_action: &[usize],
        next_state: &mut Self::State,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus>;

    /// As [`Simulator::step_into`], allocating the results.
    ///
    /// # Errors
    /// As [`Simulator::step_into`].
    fn step(
        &self,
        state: &Self::State,
        joint_action: &[usize],
        rng: &mut dyn Rng,
    ) -> Result<Step<Self::State>> {
        let mut next_state = state.clone();
        let mut rewards = vec![0.0; self.num_agents()];
        let status = self.step_into(state, joint_action, &mut next_state, &mut rewards, rng)?;
        Ok(Step {
            next_state,
            rewards,
            terminated: status.terminated,
            truncated: status.truncated,
        })
    }
}

macro_rules! forward_simulator {
    ($($ptr:ty),*) => {$(
        impl<E: Simulator + ?Sized> Simulator for $ptr {
            type State = E::State;
            fn num_agents(&self) -> usize {
                (**self).num_agents()
            }
            fn action_counts(&self) -> &[usize] {
                (**self).action_counts()
            }
            fn discount(&self) -> f64 {
                (**self).discount()
            }
            fn state_heap_bytes(&self) -> usize {
                (**self).state_heap_bytes()
            }
            fn reset(&self, rng: &mut dyn Rng) -> Self::State {
                (**self).reset(rng)
            }
            fn step_into(
                &self,
                state: &Self::State,
                joint_action: &[usize],
                next_state: &mut Self::State,
                rewards: &mut [f64],
                rng: &mut dyn Rng,
            ) -> Result<StepStatus> {
                (**self).step_into(state, joint_action, next_state, rewards, rng)
            }
        }
    )*};
}
forward_simulator!(&E, Box<E>, std::sync::Arc<E>);

/// Checks a config's discount against the environment's: numerically equal, or
/// [`Error::DiscountMismatch`] naming the config field.
///
/// # Errors
/// [`Error::DiscountMismatch`].
pub fn check_discount_matches(config_field: &'static str, config: f64, model: f64) -> Result<()> {
    if config == model {
        Ok(())
    } else {
        Err(Error::DiscountMismatch {
            config_field,
            config,
            model,
        })
    }
}

/// The discount a learner or an evaluation uses: `config` when it is set (it must then equal
/// the model's: [`Error::DiscountMismatch`] naming `config_field`), else the model's own.
///
/// # Errors
/// [`Error::DiscountMismatch`] for a set discount other than the model's.
///
/// # Examples
/// ```
/// use coordinated_rl::mdp::resolve_discount;
/// assert_eq!(resolve_discount("MyConfig.discount", None, 0.9)?, 0.9);
/// assert_eq!(resolve_discount("MyConfig.discount", Some(0.9), 0.9)?, 0.9);
/// assert!(resolve_discount("MyConfig.discount", Some(0.95), 0.9).is_err());
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn resolve_discount(
    config_field: &'static str,
    config: Option<f64>,
    model: f64,
) -> Result<f64> {
    match config {
        Some(g) => check_discount_matches(config_field, g, model).map(|()| g),
        None => Ok(model),
    }
}

/// Draws a value from a distribution row by inversion of its CDF (one uniform draw).
#[inline]
pub(crate) fn sample_row<R: Rng + ?Sized>(row: &[f64], rng: &mut R) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (v, &p) in row.iter().enumerate() {
        acc += p;
        if u < acc {
            return v;
        }
    }
    // Rounding left the row sum just below u: the last value with positive probability.
    row.iter().rposition(|&p| p > 0.0).unwrap_or(0)
}

/// Any factored MDP is an environment: each next-state variable is drawn from its CPT row,
/// in variable order, one uniform draw per variable. The episode never ends by itself
/// (`terminated` and `truncated` are always false); callers choose the episode length.
///
/// # Examples
/// ```
/// use coordinated_rl::mdp::{FactoredMdpBuilder, Simulator};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let mut b = FactoredMdpBuilder::new(0.9);
/// let lamp = b.add_state_var("lamp", 2);
/// let me = b.add_agent("me", 2);
/// b.set_transition(lamp, vec![lamp], vec![me], vec![1., 0., 0., 1., 0., 1., 0., 1.]);
/// b.add_reward(me, vec![lamp], vec![], vec![0., 1.]);
/// let mdp = b.build()?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
/// let x0 = mdp.reset(&mut rng);
/// let step = mdp.step(&x0, &[1], &mut rng)?;
/// assert_eq!(step.next_state, vec![1]);
/// assert_eq!(step.rewards, vec![0.0]); // the reward of x0, where the lamp is off
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
impl Simulator for FactoredMdp {
    type State = Vec<usize>;

    fn num_agents(&self) -> usize {
        FactoredMdp::num_agents(self)
    }

    fn action_counts(&self) -> &[usize] {
        FactoredMdp::action_counts(self)
    }

    fn discount(&self) -> f64 {
        FactoredMdp::discount(self)
    }

    fn state_heap_bytes(&self) -> usize {
        self.num_state_vars()
            .saturating_mul(std::mem::size_of::<usize>())
    }

    fn reset(&self, rng: &mut dyn Rng) -> Vec<usize> {
        self.initial_distribution().sample(rng)
    }

    fn step_into(
        &self,
        state: &Vec<usize>,
        joint_action: &[usize],
        next_state: &mut Vec<usize>,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        self.check_state(state)?;
        self.check_joint_action(joint_action)?;
        if rewards.len() != FactoredMdp::num_agents(self) {
            return Err(Error::ShapeMismatch {
                what: "reward slots (one per agent)".into(),
                expected: FactoredMdp::num_agents(self).to_string(),
                got: rewards.len().to_string(),
            });
        }
        next_state.clear();
        for cpt in self.transitions() {
            let row = cpt.row_unchecked(state, joint_action);
            let probs = &cpt.probs()[row * cpt.card()..(row + 1) * cpt.card()];
            next_state.push(sample_row(probs, rng));
        }
        self.agent_rewards_unchecked(state, joint_action, rewards);
        Ok(StepStatus::default())
    }
}
