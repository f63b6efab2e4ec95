//! Policies: how agents pick a joint action in a state.

use std::sync::Arc;

use rand::{Rng, RngExt};

use crate::error::{Error, Result};

/// A (possibly stochastic) joint policy over states of type `S`.
///
/// The trait is object-safe: the random-number generator comes in as `&mut dyn Rng`, so
/// policies of different types can be collected as `Vec<Box<dyn Policy<Vec<usize>>>>`. The
/// parallel evaluation protocol needs `Sync` policies: box them as
/// `Box<dyn Policy<Vec<usize>> + Send + Sync>`. A caller holding a generic `rng: &mut R`
/// passes `&mut rng` (a `&mut R` is itself an [`Rng`]).
///
/// # Examples
/// ```
/// use coordinated_rl::mdp::{Policy, UniformRandomPolicy};
/// use coordinated_rl::env::sysadmin::SysAdminPolicy;
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let policies: Vec<Box<dyn Policy<Vec<usize>> + Send + Sync>> = vec![
///     Box::new(UniformRandomPolicy::new(vec![2, 2])?),
///     Box::new(SysAdminPolicy::RebootWhenDead),
/// ];
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
/// let state = vec![0, 2, 2, 0]; // (Good, Success), (Dead, Idle)
/// let mut a = [0; 2];
/// policies[1].act(&state, &mut a, &mut rng)?;
/// assert_eq!(a, [0, 1]);
/// // Boxed policies run through the (parallel) evaluation protocol.
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
/// let env = SysAdmin::new(Topology::Star { n: 2 }, SysAdminParams::default())?;
/// for pi in &policies {
///     assert!(evaluate_with_seed(&env, pi, &EvalConfig::default(), 1)?.mean > 0.0);
/// }
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub trait Policy<S: ?Sized> {
    /// Chooses a joint action in `state`, one action per agent, into `joint_action`.
    ///
    /// # Errors
    /// A typed error when `state` or the length of `joint_action` does not fit the policy
    /// (e.g. [`Error::ShapeMismatch`], [`Error::InvalidAssignment`]); `joint_action` is then
    /// unspecified and must not be used.
    fn act(&self, state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()>;

    /// Checks, before a run, that the policy fits an environment whose agents have
    /// `action_counts` actions. The default accepts everything; policies built for one shape
    /// (a Q-function's greedy policy, a table) refuse another with [`Error::ShapeMismatch`].
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] naming the first difference.
    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        let _ = action_counts;
        Ok(())
    }
}

impl<S: ?Sized, P: Policy<S> + ?Sized> Policy<S> for &P {
    fn act(&self, state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        (**self).act(state, joint_action, rng)
    }
    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        (**self).check_action_counts(action_counts)
    }
}

impl<S: ?Sized, P: Policy<S> + ?Sized> Policy<S> for Box<P> {
    fn act(&self, state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        (**self).act(state, joint_action, rng)
    }
    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        (**self).check_action_counts(action_counts)
    }
}

impl<S: ?Sized, P: Policy<S> + ?Sized> Policy<S> for Arc<P> {
    fn act(&self, state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        (**self).act(state, joint_action, rng)
    }
    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        (**self).check_action_counts(action_counts)
    }
}

/// Compares the action counts a policy was built for with an environment's.
///
/// # Errors
/// [`Error::ShapeMismatch`] naming the number of agents or the first agent whose count differs.
pub fn check_same_action_counts(expected: &[usize], got: &[usize]) -> Result<()> {
    if expected.len() != got.len() {
        return Err(Error::ShapeMismatch {
            what: "number of agents".into(),
            expected: expected.len().to_string(),
            got: got.len().to_string(),
        });
    }
    if let Some(i) = (0..expected.len()).find(|&i| expected[i] != got[i]) {
        return Err(Error::ShapeMismatch {
            what: format!("number of actions of agent {i}"),
            expected: expected[i].to_string(),
            got: got[i].to_string(),
        });
    }
    Ok(())
}

/// Checks that a joint-action buffer has one slot per agent.
///
/// # Errors
/// [`Error::ShapeMismatch`] otherwise.
pub(crate) fn check_joint_action_len(expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(Error::ShapeMismatch {
            what: "joint-action buffer length (number of agents)".into(),
            expected: expected.to_string(),
            got: got.to_string(),
        });
    }
    Ok(())
}

/// Every agent picks one of its actions uniformly at random, independently.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UniformRandomPolicy {
    action_counts: Vec<usize>,
}

impl UniformRandomPolicy {
    /// The uniform policy for agents with these action counts.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when an agent has no action.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::mdp::{Policy, UniformRandomPolicy};
    /// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
    /// let pi = UniformRandomPolicy::new(vec![2, 3])?;
    /// let mut a = [0; 2];
    /// pi.act(&(), &mut a, &mut Xoshiro256PlusPlus::seed_from_u64(1))?;
    /// assert!(a[0] < 2 && a[1] < 3);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(action_counts: Vec<usize>) -> Result<Self> {
        if let Some(i) = action_counts.iter().position(|&k| k == 0) {
            return Err(Error::InvalidConfig {
                field: format!("action_counts[{i}]"),
                value: "0".into(),
                reason: "every agent needs at least one action".into(),
            });
        }
        Ok(UniformRandomPolicy { action_counts })
    }

    /// The action counts.
    pub fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }
}

impl<S: ?Sized> Policy<S> for UniformRandomPolicy {
    fn act(&self, _state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        check_joint_action_len(self.action_counts.len(), joint_action.len())?;
        for (a, &k) in joint_action.iter_mut().zip(&self.action_counts) {
            *a = rng.random_range(0..k);
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        check_same_action_counts(&self.action_counts, action_counts)
    }
}
