//! The reference policies of the papers' plots.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::params::{NOOP, REBOOT, Status};
use crate::error::{Error, Result};
use crate::mdp::Policy;

/// A state that is not two values per machine.
fn bad_length(state: usize, machines: usize) -> Error {
    Error::ShapeMismatch {
        what: format!("length of a SysAdmin state for {machines} machines"),
        expected: (2 * machines).to_string(),
        got: state.to_string(),
    }
}

/// Machine `i`'s status `s` is not a status.
fn bad_status(i: usize, s: usize) -> Error {
    crate::error::out_of_domain("state", 2 * i, s, 3)
}

/// The reference policies of the papers' plots.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum SysAdminPolicy {
    /// Always Noop.
    NeverReboot,
    /// Reboot a machine when it is Dead.
    RebootWhenDead,
    /// Reboot a machine when it is Faulty or Dead.
    RebootWhenFaultyOrDead,
    /// Each agent picks Noop or Reboot with probability 1/2.
    UniformRandom,
}

impl SysAdminPolicy {
    /// The action a deterministic policy takes on a machine with status `status` (`None` for
    /// [`SysAdminPolicy::UniformRandom`]).
    pub fn machine_action(self, status: Status) -> Option<usize> {
        match self {
            SysAdminPolicy::NeverReboot => Some(NOOP),
            SysAdminPolicy::RebootWhenDead => {
                Some(if status == Status::Dead { REBOOT } else { NOOP })
            }
            SysAdminPolicy::RebootWhenFaultyOrDead => {
                Some(if status == Status::Good { NOOP } else { REBOOT })
            }
            SysAdminPolicy::UniformRandom => None,
        }
    }

    /// Writes the joint action of a deterministic policy for a SysAdmin `state` into
    /// `joint_action` (one entry per machine).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for [`SysAdminPolicy::UniformRandom`];
    /// [`Error::ShapeMismatch`] when `state` is not 2 values per entry of `joint_action`,
    /// [`Error::InvalidAssignment`] when it holds an invalid status.
    pub fn deterministic_action(self, state: &[usize], joint_action: &mut [usize]) -> Result<()> {
        if state.len() != 2 * joint_action.len() {
            return Err(bad_length(state.len(), joint_action.len()));
        }
        for (i, (a, x)) in joint_action
            .iter_mut()
            .zip(state.chunks_exact(2))
            .enumerate()
        {
            let status = Status::from_index(x[0]).ok_or_else(|| bad_status(i, x[0]))?;
            *a = self
                .machine_action(status)
                .ok_or_else(|| Error::InvalidConfig {
                    field: "policy".into(),
                    value: "UniformRandom".into(),
                    reason: "the policy is not deterministic".into(),
                })?;
        }
        Ok(())
    }
}

/// A state that is not 2 values per agent is an [`Error::ShapeMismatch`], one that holds an
/// invalid status an [`Error::InvalidAssignment`].
impl Policy<[usize]> for SysAdminPolicy {
    fn act(&self, state: &[usize], joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        if state.len() != 2 * joint_action.len() {
            return Err(bad_length(state.len(), joint_action.len()));
        }
        for (i, a) in joint_action.iter_mut().enumerate() {
            let status =
                Status::from_index(state[2 * i]).ok_or_else(|| bad_status(i, state[2 * i]))?;
            *a = match self.machine_action(status) {
                Some(a) => a,
                None => rng.random_range(0..2),
            };
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        crate::env::require_action_counts(action_counts, 2, "SysAdmin")
    }
}

impl Policy<Vec<usize>> for SysAdminPolicy {
    fn act(&self, state: &Vec<usize>, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        Policy::<[usize]>::act(self, state.as_slice(), joint_action, rng)
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        Policy::<[usize]>::check_action_counts(self, action_counts)
    }
}
