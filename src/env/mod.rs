//! Environments.
//!
//! - [`sysadmin`]: the SysAdmin network-administration benchmark (Guestrin, Koller & Parr 2001).
//! - [`firefighting`]: FireFightingGraph, a line of firefighters between burning houses
//!   (Oliehoek, Spaan, Whiteson & Vlassis 2008).
//! - [`zoo`]: small factored MDPs of our own (a supply line, a repair crew) built through the
//!   public model builder, for checking learners on models they were not tuned on.

pub mod firefighting;
pub mod sysadmin;
pub mod zoo;

use crate::error::{Error, Result};

/// Refuses action counts other than `count` for every agent: the check of a reference policy
/// written for `domain` (e.g. "SysAdmin").
pub(crate) fn require_action_counts(
    action_counts: &[usize],
    count: usize,
    domain: &str,
) -> Result<()> {
    match action_counts.iter().position(|&k| k != count) {
        Some(i) => Err(Error::ShapeMismatch {
            what: format!("number of actions of agent {i} ({domain} policies need {count})"),
            expected: count.to_string(),
            got: action_counts[i].to_string(),
        }),
        None => Ok(()),
    }
}
