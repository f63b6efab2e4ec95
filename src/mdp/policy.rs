//! Policies: how agents pick a joint action in a state.

use rand::{Rng, RngExt};

use crate::error::{Error, Result};

/// A (possibly stochastic) joint policy over states of type `S`.
///
/// `act` writes one action per agent into `joint_action`; implementations fill as many entries
/// as the slice has (a mismatched length is caught by the simulator's `step`).
pub trait Policy<S: ?Sized> {
    /// Chooses a joint action in `state`.
    fn act<R: Rng + ?Sized>(&self, state: &S, joint_action: &mut [usize], rng: &mut R);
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
    /// [`Error::InvalidParameter`] when an agent has no action.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::mdp::{Policy, UniformRandomPolicy};
    /// use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
    /// let pi = UniformRandomPolicy::new(vec![2, 3])?;
    /// let mut a = [0; 2];
    /// pi.act(&(), &mut a, &mut Xoshiro256PlusPlus::seed_from_u64(1));
    /// assert!(a[0] < 2 && a[1] < 3);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(action_counts: Vec<usize>) -> Result<Self> {
        if let Some(i) = action_counts.iter().position(|&k| k == 0) {
            return Err(Error::InvalidParameter {
                name: format!("action_counts[{i}]"),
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
    fn act<R: Rng + ?Sized>(&self, _state: &S, joint_action: &mut [usize], rng: &mut R) {
        for (a, &k) in joint_action.iter_mut().zip(&self.action_counts) {
            *a = rng.random_range(0..k);
        }
    }
}
