//! FireFightingGraph's actions, numbers and per-house transition rule.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::memory::MemoryCap;

/// Action of agent i: fight at house i (the house on its left).
pub const FIGHT_LEFT: usize = 0;
/// Action of agent i: fight at house i + 1 (the house on its right).
pub const FIGHT_RIGHT: usize = 1;

/// P(level rises) of an unattended house with a burning neighbour (Oliehoek et al. 2008).
pub const P_SPREAD_NEIGHBOUR_BURNS: f64 = 0.8;
/// P(level rises) of an unattended burning house whose neighbours do not burn.
pub const P_SPREAD_ALONE: f64 = 0.4;
/// P(level drops) of a house fought by one agent while a neighbour burns.
pub const P_EXTINGUISH_NEIGHBOUR_BURNS: f64 = 0.6;
/// P(level drops) of a house fought by one agent while no neighbour burns.
pub const P_EXTINGUISH_ALONE: f64 = 1.0;

/// Most fire levels [`FireFightingParams::validate`] accepts.
pub const MAX_FIRE_LEVELS: usize = 1 << 16;

/// The numbers of a FireFightingGraph instance (the transition probabilities are fixed by the
/// papers, see the constants of this module).
///
/// Defaults: `fire_levels = 3` (N_f, the papers'), `discount = 0.95` (ours: the papers'
/// Dec-POMDP versions are finite-horizon), `memory_cap = MemoryCap::DEFAULT`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FireFightingParams {
    /// Number of fire levels N_f: a house's level lies in 0..N_f (3).
    pub fire_levels: usize,
    /// Discount factor γ (0.95, our choice).
    pub discount: f64,
    /// Cap on the simulator's buffers (proportional to the number of houses).
    pub memory_cap: MemoryCap,
}

impl Default for FireFightingParams {
    fn default() -> Self {
        FireFightingParams {
            fire_levels: 3,
            discount: 0.95,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl FireFightingParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for fewer than 2 or more than [`MAX_FIRE_LEVELS`] fire levels,
    /// or a discount outside [0, 1).
    pub fn validate(&self) -> Result<()> {
        if !(2..=MAX_FIRE_LEVELS).contains(&self.fire_levels) {
            return Err(Error::InvalidConfig {
                field: "FireFightingParams.fire_levels".into(),
                value: self.fire_levels.to_string(),
                reason: format!(
                    "must lie in 2..={MAX_FIRE_LEVELS} (with one level no house ever burns)"
                ),
            });
        }
        if !(0.0..1.0).contains(&self.discount) {
            return Err(Error::InvalidConfig {
                field: "FireFightingParams.discount".into(),
                value: self.discount.to_string(),
                reason: "must lie in [0, 1)".into(),
            });
        }
        Ok(())
    }

    /// P(level' | level, a neighbour burns, `fighters` agents fight the house), one entry per
    /// level 0..N_f (see the module docs for the rule).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when `level` is not below `fire_levels`;
    /// [`Error::InvalidConfig`] from [`FireFightingParams::validate`].
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::env::firefighting::FireFightingParams;
    /// let p = FireFightingParams::default();
    /// // An unattended house at level 1 next to a burning one rises w.p. 0.8.
    /// assert_eq!(p.next_level_distribution(1, true, 0)?, vec![0.0, 0.2, 0.8]);
    /// // Two firefighters put any fire out.
    /// assert_eq!(p.next_level_distribution(2, true, 2)?, vec![1.0, 0.0, 0.0]);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn next_level_distribution(
        &self,
        level: usize,
        neighbour_burns: bool,
        fighters: usize,
    ) -> Result<Vec<f64>> {
        self.validate()?;
        if level >= self.fire_levels {
            return Err(crate::error::out_of_domain(
                "fire level",
                0,
                level,
                self.fire_levels,
            ));
        }
        let mut row = vec![0.0; self.fire_levels];
        fill_next_level_row(level, neighbour_burns, fighters, &mut row);
        Ok(row)
    }
}

/// The law of a house's next level given its level, whether a neighbour burns and the number
/// k of agents fighting it, with `top` = N_f − 1: two (level, probability) pairs, the first
/// with the lower level, the probabilities summing to 1 (the second may be 0, and both levels
/// may coincide). The one place the rule is written, shared by the factored model and the
/// dedicated simulator's tables; O(1) whatever N_f.
pub(super) fn next_level_law(
    level: usize,
    neighbour_burns: bool,
    k: usize,
    top: usize,
) -> [(usize, f64); 2] {
    let higher = (level + 1).min(top);
    let lower = level.saturating_sub(1);
    // The complements are written out: 1.0 − 0.8 is not 0.2 in floating point.
    match (k, neighbour_burns) {
        (0, true) => [(level, 0.2), (higher, P_SPREAD_NEIGHBOUR_BURNS)],
        (0, false) if level == 0 => [(0, 1.0), (0, 0.0)],
        (0, false) => [(level, 0.6), (higher, P_SPREAD_ALONE)],
        (1, true) => [(lower, P_EXTINGUISH_NEIGHBOUR_BURNS), (level, 0.4)],
        (1, false) if level == 0 => [(0, 1.0), (0, 0.0)],
        (1, false) => [(lower, P_EXTINGUISH_ALONE), (level, 0.0)],
        _ => [(0, 1.0), (0, 0.0)],
    }
}

/// E[level'] of a law from [`next_level_law`], summed in its order (the model's reward tables
/// and the simulator's use this one function, so they agree to the last bit).
pub(super) fn expected_next_level(law: &[(usize, f64); 2]) -> f64 {
    law[0].0 as f64 * law[0].1 + law[1].0 as f64 * law[1].1
}

/// Adds the law of [`next_level_law`] into `row` (zeroed, length N_f, `level < N_f`).
pub(super) fn fill_next_level_row(level: usize, neighbour_burns: bool, k: usize, row: &mut [f64]) {
    for (v, p) in next_level_law(level, neighbour_burns, k, row.len() - 1) {
        row[v] += p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation() {
        FireFightingParams::default().validate().unwrap();
        for (bad, field) in [
            (
                FireFightingParams {
                    fire_levels: 1,
                    ..Default::default()
                },
                "FireFightingParams.fire_levels",
            ),
            (
                FireFightingParams {
                    fire_levels: MAX_FIRE_LEVELS + 1,
                    ..Default::default()
                },
                "FireFightingParams.fire_levels",
            ),
            (
                FireFightingParams {
                    discount: 1.0,
                    ..Default::default()
                },
                "FireFightingParams.discount",
            ),
            (
                FireFightingParams {
                    discount: f64::NAN,
                    ..Default::default()
                },
                "FireFightingParams.discount",
            ),
        ] {
            assert!(
                matches!(bad.validate(), Err(Error::InvalidConfig { field: f, .. }) if f == field)
            );
        }
    }

    #[test]
    fn complements_are_exact() {
        assert_eq!(P_SPREAD_NEIGHBOUR_BURNS + 0.2, 1.0);
        assert_eq!(P_SPREAD_ALONE + 0.6, 1.0);
        assert_eq!(P_EXTINGUISH_NEIGHBOUR_BURNS + 0.4, 1.0);
        assert_eq!(P_EXTINGUISH_ALONE, 1.0);
    }

    #[test]
    fn rows_are_distributions() {
        for nf in 2..6 {
            for level in 0..nf {
                for burns in [false, true] {
                    for k in 0..4 {
                        let mut row = vec![0.0; nf];
                        fill_next_level_row(level, burns, k, &mut row);
                        assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-15);
                        assert!(row.iter().filter(|&&p| p > 0.0).count() <= 2);
                    }
                }
            }
        }
    }
}
