//! Seeded graph generators shared by the benches.
#![allow(dead_code)]

use coordinated_rl::{CoordinationGraph, Factor, VarId};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};

/// Interaction structures the engine benches run on.
#[derive(Clone, Copy, Debug)]
pub enum Topology {
    /// 0 – 1 – … – n-1.
    Chain,
    /// A chain closed into a cycle (induced width 2).
    Ring,
    /// Agent 0 linked to every other (width 1).
    Star,
    /// A k × k grid, n = k² (width k).
    Grid,
    /// Each agent linked to up to two random earlier agents (a random partial 2-tree, width ≤ 2).
    Random,
}

impl Topology {
    /// The name used in benchmark ids.
    pub fn name(self) -> &'static str {
        match self {
            Topology::Chain => "chain",
            Topology::Ring => "ring",
            Topology::Star => "star",
            Topology::Grid => "grid",
            Topology::Random => "random",
        }
    }

    /// Undirected edges of the topology on n agents (n a perfect square for the grid).
    pub fn edges(self, n: usize, rng: &mut impl Rng) -> Vec<(usize, usize)> {
        match self {
            Topology::Chain => (1..n).map(|i| (i - 1, i)).collect(),
            Topology::Ring => (0..n).map(|i| (i, (i + 1) % n)).collect(),
            Topology::Star => (1..n).map(|i| (0, i)).collect(),
            Topology::Grid => {
                let k = (n as f64).sqrt().round() as usize;
                let mut e = Vec::new();
                for r in 0..k {
                    for c in 0..k {
                        if c + 1 < k {
                            e.push((r * k + c, r * k + c + 1));
                        }
                        if r + 1 < k {
                            e.push((r * k + c, (r + 1) * k + c));
                        }
                    }
                }
                e
            }
            Topology::Random => {
                // Attach each agent to an existing edge's endpoints (or one agent): a 2-tree.
                let mut e: Vec<(usize, usize)> = Vec::new();
                for i in 1..n {
                    if e.is_empty() || rng.next_u32().is_multiple_of(3) {
                        e.push(((rng.next_u64() % i as u64) as usize, i));
                    } else {
                        let (a, b) = e[(rng.next_u64() % e.len() as u64) as usize];
                        e.push((a, i));
                        e.push((b, i));
                    }
                }
                e
            }
        }
    }
}

/// A graph of `n` agents with `actions` actions each and one random pairwise factor per edge
/// (entries uniform in [0, 1)).
pub fn pairwise_graph(
    topology: Topology,
    n: usize,
    actions: usize,
    seed: u64,
) -> CoordinationGraph {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let edges = topology.edges(n, &mut rng);
    let factors = edges
        .into_iter()
        .map(|(a, b)| {
            let values = (0..actions * actions)
                .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
                .collect();
            Factor::new(
                vec![VarId::new(a), VarId::new(b)],
                vec![actions, actions],
                values,
            )
            .unwrap()
        })
        .collect();
    CoordinationGraph::new(vec![actions; n], factors).unwrap()
}

/// Brute-force max over all joint actions (for small n), with an odometer over the assignment.
pub fn brute_max(graph: &CoordinationGraph) -> f64 {
    let cards = graph.cards();
    let mut x = vec![0usize; cards.len()];
    let mut best = f64::NEG_INFINITY;
    loop {
        let v: f64 = graph.factors().iter().map(|f| f.eval(&x).unwrap()).sum();
        best = best.max(v);
        let mut j = cards.len();
        loop {
            if j == 0 {
                return best;
            }
            j -= 1;
            x[j] += 1;
            if x[j] < cards[j] {
                break;
            }
            x[j] = 0;
        }
    }
}
