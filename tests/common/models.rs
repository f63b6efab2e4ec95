//! Factored MDPs the tests build themselves through the public API (also used by the
//! `learner_matrix` example): nothing in the library was tuned on them.
#![allow(dead_code)]

use coordinated_rl::mdp::{FactoredMdp, FactoredMdpBuilder, InitialDistribution};

/// Discount of [`pumps`].
pub const PUMPS_GAMMA: f64 = 0.9;

/// "Pumps": a chain of n tanks, tank i with level w_i ∈ {dry, low, full}, its agent idles or
/// pumps. Pumping raises the level w.p. 0.8 and costs 0.3; idling lets it drop w.p. 0.3, or
/// 0.6 when the upstream tank is dry. Agent i earns 1 while its tank is not dry. Every level
/// starts uniform and independent; γ = 0.9.
pub fn pumps(n: usize) -> FactoredMdp {
    let mut b = FactoredMdpBuilder::new(PUMPS_GAMMA);
    let w: Vec<_> = (0..n)
        .map(|i| b.add_state_var(format!("tank{i}"), 3))
        .collect();
    let a: Vec<_> = (0..n).map(|i| b.add_agent(format!("pump{i}"), 2)).collect();
    for i in 0..n {
        let parents = if i == 0 {
            vec![w[0]]
        } else {
            vec![w[i - 1], w[i]]
        };
        b.set_transition_fn(w[i], parents, vec![a[i]], |x, act, row| {
            let level = *x.last().unwrap();
            let upstream_dry = x.len() == 2 && x[0] == 0;
            if act[0] == 1 {
                row[(level + 1).min(2)] += 0.8;
                row[level] += 0.2;
            } else {
                let p = if upstream_dry { 0.6 } else { 0.3 };
                row[level.saturating_sub(1)] += p;
                row[level] += 1.0 - p;
            }
        })
        .unwrap();
        b.add_reward(a[i], vec![w[i]], vec![], vec![0.0, 1.0, 1.0]);
        b.add_reward(a[i], vec![], vec![a[i]], vec![0.0, -0.3]);
    }
    b.set_initial_distribution(InitialDistribution::uniform(&vec![3; n]));
    b.build().unwrap()
}

/// The hand rule of [`pumps`]: pump while the tank is not full.
pub fn pumps_rule(x: &[usize], i: usize) -> usize {
    usize::from(x[i] < 2)
}

/// "Chorded ring": n relays on a ring with chords, relay i with state ok / degraded /
/// failed, its agent idles or repairs. Relay i's parents are its ring predecessor i − 1 and
/// its chord partner i + ⌊n/2⌋ (when distinct). An idle relay degrades w.p.
/// 0.05 + 0.25·f and fails from degraded w.p. 0.15 + 0.25·f, f the number of failed parents
/// (capped at 1); a failed relay stays failed. A repair (cost 0.3) restores it to ok w.p.
/// 0.85. Rewards: −1 while failed, −0.25 while degraded, −0.3 per repair: every reward is ≤ 0.
/// Every state starts uniform; γ = 0.95.
pub fn chorded_ring(n: usize) -> FactoredMdp {
    let mut b = FactoredMdpBuilder::new(0.95);
    let x: Vec<_> = (0..n)
        .map(|i| b.add_state_var(format!("relay{i}"), 3))
        .collect();
    let a: Vec<_> = (0..n).map(|i| b.add_agent(format!("crew{i}"), 2)).collect();
    for i in 0..n {
        b.set_owner(x[i], a[i]);
    }
    for i in 0..n {
        let mut parents: Vec<usize> = vec![i, (i + n - 1) % n, (i + n / 2) % n];
        parents.sort_unstable();
        parents.dedup();
        let me = parents.iter().position(|&j| j == i).unwrap();
        let vars: Vec<_> = parents.iter().map(|&j| x[j]).collect();
        b.set_transition_fn(x[i], vars, vec![a[i]], move |s, act, row| {
            let own = s[me];
            if act[0] == 1 {
                row[0] += 0.85;
                row[own] += 0.15;
                return;
            }
            let failed = (0..s.len()).filter(|&j| j != me && s[j] == 2).count() as f64;
            match own {
                0 => {
                    let p = (0.05 + 0.25 * failed).min(1.0);
                    row[1] += p;
                    row[0] += 1.0 - p;
                }
                1 => {
                    let p = (0.15 + 0.25 * failed).min(1.0);
                    row[2] += p;
                    row[1] += 1.0 - p;
                }
                _ => row[2] += 1.0,
            }
        })
        .unwrap();
        b.add_reward(a[i], vec![x[i]], vec![], vec![0.0, -0.25, -1.0]);
        b.add_reward(a[i], vec![], vec![a[i]], vec![0.0, -0.3]);
    }
    b.set_initial_distribution(InitialDistribution::uniform(&vec![3; n]));
    b.build().unwrap()
}

/// The hand rule of [`chorded_ring`]: repair when failed.
pub fn chorded_ring_rule(x: &[usize], i: usize) -> usize {
    usize::from(x[i] == 2)
}
