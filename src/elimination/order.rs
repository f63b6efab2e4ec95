//! Elimination orders: greedy heuristics on the interaction graph, or a user-given permutation.
//!
//! The greedy heuristics repeatedly eliminate the variable with the lowest score — the number of
//! fill edges (min-fill), the number of neighbours (min-degree), or the summed size of the fill
//! edges (weighted min-fill) — breaking ties by the lowest variable index, so an order is a
//! deterministic function of the graph.
//!
//! Scores are maintained incrementally: for every vertex we keep its degree and the number of
//! edges among its neighbours (and their cardinality-weighted sums), so the fill of a vertex is
//! `C(deg, 2) − edges_among_neighbours`, read in O(1). Eliminating a vertex touches only its
//! neighbours and the common neighbours of each new fill edge; a priority queue with lazy
//! deletion picks the next vertex. On chains, rings, stars and grids compilation is therefore
//! O(n log n), not the O(n²) of rescanning every vertex.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::factor::VarId;
use crate::graph::CoordinationGraph;

/// Greedy elimination-order heuristics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum OrderHeuristic {
    /// Fewest fill edges first (the default: usually the smallest induced width).
    #[default]
    MinFill,
    /// Fewest neighbours first (cheapest to compute).
    MinDegree,
    /// Smallest Σ card(a)·card(b) over the fill edges (a, b) first: prefers adding edges between
    /// small-domain variables when cardinalities differ.
    WeightedMinFill,
}

impl std::str::FromStr for OrderHeuristic {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "min-fill" => Ok(OrderHeuristic::MinFill),
            "min-degree" => Ok(OrderHeuristic::MinDegree),
            "weighted-min-fill" => Ok(OrderHeuristic::WeightedMinFill),
            _ => Err(Error::InvalidParameter {
                name: "order".into(),
                value: s.into(),
                reason: "expected min-fill, min-degree or weighted-min-fill".into(),
            }),
        }
    }
}

/// A validated elimination order with the cost it implies.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EliminationOrder {
    order: Vec<VarId>,
    induced_width: usize,
    total_entries: u128,
}

impl EliminationOrder {
    /// Computes an order with a greedy heuristic.
    ///
    /// # Errors
    /// [`Error::TableTooLarge`] as soon as the tables the order creates exceed `max_entries`
    /// (the computation stops there instead of building an ever denser graph).
    ///
    /// # Complexity
    /// O((n + fill) log n) plus, per eliminated vertex, its degree squared; near-linear for
    /// bounded-width sparse graphs.
    pub fn with_heuristic(
        graph: &CoordinationGraph,
        heuristic: OrderHeuristic,
        max_entries: u64,
    ) -> Result<Self> {
        let mut sym = Symbolic::new(graph, Some(heuristic));
        let n = graph.num_vars();
        let mut heap: BinaryHeap<Reverse<(u128, u32)>> =
            (0..n as u32).map(|v| Reverse((sym.score(v), v))).collect();
        let mut order = Vec::with_capacity(n);
        while let Some(Reverse((key, v))) = heap.pop() {
            if !sym.alive[v as usize] || sym.score(v) != key {
                continue; // stale entry: a fresher one is in the heap
            }
            sym.eliminate(v, max_entries)?;
            order.push(VarId::new(v as usize));
            for &u in &sym.touched {
                heap.push(Reverse((sym.score(u), u)));
            }
        }
        Ok(EliminationOrder {
            order,
            induced_width: sym.width,
            total_entries: sym.entries,
        })
    }

    /// Validates a user-given order: it must list every variable of the graph exactly once.
    ///
    /// # Errors
    /// [`Error::InvalidOrder`] when it is not a permutation of the variables;
    /// [`Error::TableTooLarge`] when it would create more than `max_entries` table entries.
    pub fn given(graph: &CoordinationGraph, order: Vec<VarId>, max_entries: u64) -> Result<Self> {
        let n = graph.num_vars();
        if order.len() != n {
            return Err(Error::InvalidOrder {
                reason: format!("lists {} variables but the graph has {n}", order.len()),
            });
        }
        let mut seen = vec![false; n];
        for (pos, v) in order.iter().enumerate() {
            let i = v.index();
            if i >= n {
                return Err(Error::InvalidOrder {
                    reason: format!("position {pos} names {v}, which is not a variable"),
                });
            }
            if std::mem::replace(&mut seen[i], true) {
                return Err(Error::InvalidOrder {
                    reason: format!("{v} appears twice (again at position {pos})"),
                });
            }
        }
        let mut sym = Symbolic::new(graph, None);
        for v in &order {
            sym.eliminate(v.index() as u32, max_entries)?;
        }
        Ok(EliminationOrder {
            order,
            induced_width: sym.width,
            total_entries: sym.entries,
        })
    }

    /// The variables in elimination order.
    pub fn vars(&self) -> &[VarId] {
        &self.order
    }

    /// Induced width: the largest number of other variables a variable is connected to when it
    /// is eliminated (the largest intermediate table has that many variables).
    pub fn induced_width(&self) -> usize {
        self.induced_width
    }

    /// Σ over eliminated variables of the size of the combined table (the variable and its
    /// neighbours at that time): the work of one pass, in table entries.
    pub fn total_entries(&self) -> u128 {
        self.total_entries
    }
}

/// FxHash: a fast, deterministic hasher for small integer keys.
#[derive(Default, Clone, Copy)]
struct Fx(u64);

impl Hasher for Fx {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u32(&mut self, i: u32) {
        self.write_u64(i as u64);
    }
    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

type FxSet = HashSet<u32, BuildHasherDefault<Fx>>;

/// The interaction graph under symbolic elimination, with incrementally maintained scores.
struct Symbolic {
    heuristic: Option<OrderHeuristic>,
    cards: Vec<u128>,
    adj: Vec<FxSet>,
    alive: Vec<bool>,
    /// Number of edges among the neighbours of each vertex.
    edges_among: Vec<u128>,
    /// Σ card over neighbours, Σ card² over neighbours, Σ card(a)·card(b) over edges among them.
    w1: Vec<u128>,
    w2: Vec<u128>,
    wedges: Vec<u128>,
    /// Vertices whose score changed in the last elimination.
    touched: Vec<u32>,
    width: usize,
    entries: u128,
}

impl Symbolic {
    fn new(graph: &CoordinationGraph, heuristic: Option<OrderHeuristic>) -> Self {
        let n = graph.num_vars();
        let cards: Vec<u128> = graph.cards().iter().map(|&c| c as u128).collect();
        let mut adj: Vec<FxSet> = vec![FxSet::default(); n];
        for f in graph.factors() {
            for &a in f.scope() {
                for &b in f.scope() {
                    if a != b {
                        adj[a.index()].insert(b.index() as u32);
                    }
                }
            }
        }
        let mut sym = Symbolic {
            heuristic,
            cards,
            adj,
            alive: vec![true; n],
            edges_among: vec![0; n],
            w1: vec![0; n],
            w2: vec![0; n],
            wedges: vec![0; n],
            touched: Vec::new(),
            width: 0,
            entries: 0,
        };
        let needs_fill = matches!(
            heuristic,
            Some(OrderHeuristic::MinFill | OrderHeuristic::WeightedMinFill)
        );
        if needs_fill {
            let mut common = Vec::new();
            for a in 0..n as u32 {
                let (ca, s1, s2) = sym.adj[a as usize]
                    .iter()
                    .fold((0, 0, 0), |(k, s1, s2), &b| {
                        let c = sym.cards[b as usize];
                        (k + 1, s1 + c, s2 + c * c)
                    });
                let _ = ca;
                sym.w1[a as usize] = s1;
                sym.w2[a as usize] = s2;
                let mut nbrs: Vec<u32> = sym.adj[a as usize].iter().copied().collect();
                nbrs.sort_unstable();
                for b in nbrs.into_iter().filter(|&b| b > a) {
                    sym.common_neighbors(a, b, &mut common);
                    let wab = sym.cards[a as usize] * sym.cards[b as usize];
                    for &c in &common {
                        sym.edges_among[c as usize] += 1;
                        sym.wedges[c as usize] += wab;
                    }
                }
            }
        }
        sym
    }

    /// The heuristic's score of `v` (0 when no heuristic is in use).
    fn score(&self, v: u32) -> u128 {
        let v = v as usize;
        let d = self.adj[v].len() as u128;
        match self.heuristic {
            Some(OrderHeuristic::MinFill) => d * d.saturating_sub(1) / 2 - self.edges_among[v],
            Some(OrderHeuristic::MinDegree) => d,
            Some(OrderHeuristic::WeightedMinFill) => {
                (self.w1[v] * self.w1[v] - self.w2[v]) / 2 - self.wedges[v]
            }
            None => 0,
        }
    }

    fn common_neighbors(&self, a: u32, b: u32, out: &mut Vec<u32>) {
        out.clear();
        let (small, large) = if self.adj[a as usize].len() <= self.adj[b as usize].len() {
            (&self.adj[a as usize], &self.adj[b as usize])
        } else {
            (&self.adj[b as usize], &self.adj[a as usize])
        };
        out.extend(small.iter().copied().filter(|c| large.contains(c)));
    }

    /// Eliminates `v`: counts its combined table, connects its neighbours, updates scores.
    fn eliminate(&mut self, v: u32, max_entries: u64) -> Result<()> {
        let vi = v as usize;
        let mut nbrs: Vec<u32> = self.adj[vi].iter().copied().collect();
        nbrs.sort_unstable();
        self.width = self.width.max(nbrs.len());
        let clique = nbrs.iter().try_fold(self.cards[vi], |acc, &u| {
            acc.checked_mul(self.cards[u as usize])
        });
        self.entries = clique
            .and_then(|c| self.entries.checked_add(c))
            .unwrap_or(u128::MAX);
        if self.entries > max_entries as u128 {
            return Err(Error::TableTooLarge {
                entries: self.entries,
                cap: max_entries,
                width: self.width,
            });
        }
        self.alive[vi] = false;
        self.touched.clear();
        let track = matches!(
            self.heuristic,
            Some(OrderHeuristic::MinFill | OrderHeuristic::WeightedMinFill)
        );
        let mut common = Vec::new();
        let cv = self.cards[vi];
        // Remove v from its neighbours' lists, forgetting the edges (v, w) that lay among them.
        for &u in &nbrs {
            if track {
                self.common_neighbors(u, v, &mut common);
                let ui = u as usize;
                self.edges_among[ui] -= common.len() as u128;
                let ws: u128 = common.iter().map(|&w| self.cards[w as usize]).sum();
                self.wedges[ui] -= cv * ws;
                self.w1[ui] -= cv;
                self.w2[ui] -= cv * cv;
            }
            self.adj[u as usize].remove(&v);
            self.touched.push(u);
        }
        self.adj[vi].clear();
        // Connect the neighbours pairwise (the fill edges).
        for (i, &a) in nbrs.iter().enumerate() {
            for &b in &nbrs[i + 1..] {
                if self.adj[a as usize].contains(&b) {
                    continue;
                }
                let (ai, bi) = (a as usize, b as usize);
                if track {
                    self.common_neighbors(a, b, &mut common);
                    let (ca, cb) = (self.cards[ai], self.cards[bi]);
                    let ws: u128 = common.iter().map(|&w| self.cards[w as usize]).sum();
                    for &c in &common {
                        self.edges_among[c as usize] += 1;
                        self.wedges[c as usize] += ca * cb;
                        self.touched.push(c);
                    }
                    self.edges_among[ai] += common.len() as u128;
                    self.edges_among[bi] += common.len() as u128;
                    self.wedges[ai] += cb * ws;
                    self.wedges[bi] += ca * ws;
                    self.w1[ai] += cb;
                    self.w2[ai] += cb * cb;
                    self.w1[bi] += ca;
                    self.w2[bi] += ca * ca;
                }
                self.adj[ai].insert(b);
                self.adj[bi].insert(a);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factor::Factor;

    fn graph(n: usize, edges: &[(usize, usize)], card: usize) -> CoordinationGraph {
        let factors = edges
            .iter()
            .map(|&(a, b)| {
                Factor::new(
                    vec![VarId::new(a), VarId::new(b)],
                    vec![card, card],
                    vec![0.0; card * card],
                )
                .unwrap()
            })
            .collect();
        CoordinationGraph::new(vec![card; n], factors).unwrap()
    }

    /// Scores recomputed from scratch after every elimination agree with the incremental ones.
    #[test]
    fn incremental_scores_match_recomputation() {
        let edges = [
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 0),
            (0, 4),
            (4, 5),
            (5, 1),
            (2, 6),
            (6, 7),
        ];
        let g = graph(8, &edges, 3);
        for h in [OrderHeuristic::MinFill, OrderHeuristic::WeightedMinFill] {
            let mut sym = Symbolic::new(&g, Some(h));
            for v in [4u32, 0, 6, 2] {
                sym.eliminate(v, u64::MAX).unwrap();
                for u in 0..8u32 {
                    if !sym.alive[u as usize] {
                        continue;
                    }
                    let nb: Vec<u32> = sym.adj[u as usize].iter().copied().collect();
                    let mut fill = 0u128;
                    let mut wfill = 0u128;
                    for (i, &a) in nb.iter().enumerate() {
                        for &b in &nb[i + 1..] {
                            if !sym.adj[a as usize].contains(&b) {
                                fill += 1;
                                wfill += 9;
                            }
                        }
                    }
                    let want = if h == OrderHeuristic::MinFill {
                        fill
                    } else {
                        wfill
                    };
                    assert_eq!(sym.score(u), want, "vertex {u} under {h:?}");
                }
            }
        }
    }

    #[test]
    fn ring_has_width_two_and_chain_width_one() {
        let n = 50;
        let ring: Vec<_> = (0..n).map(|i| (i, (i + 1) % n)).collect();
        let chain: Vec<_> = (0..n - 1).map(|i| (i, i + 1)).collect();
        for h in [
            OrderHeuristic::MinFill,
            OrderHeuristic::MinDegree,
            OrderHeuristic::WeightedMinFill,
        ] {
            let o = EliminationOrder::with_heuristic(&graph(n, &ring, 2), h, u64::MAX).unwrap();
            assert_eq!(o.induced_width(), 2);
            assert_eq!(o.vars().len(), n);
            let o = EliminationOrder::with_heuristic(&graph(n, &chain, 2), h, u64::MAX).unwrap();
            assert_eq!(o.induced_width(), 1);
        }
    }

    #[test]
    fn star_eliminates_leaves_first() {
        let edges: Vec<_> = (1..20).map(|i| (0, i)).collect();
        let o = EliminationOrder::with_heuristic(
            &graph(20, &edges, 2),
            OrderHeuristic::MinFill,
            u64::MAX,
        )
        .unwrap();
        assert_eq!(o.induced_width(), 1);
        assert_eq!(o.vars()[0], VarId::new(1));
        assert_eq!(o.total_entries(), 19 * 4 + 2);
    }

    #[test]
    fn given_order_is_validated() {
        let g = graph(3, &[(0, 1), (1, 2)], 2);
        let v = VarId::new;
        assert!(EliminationOrder::given(&g, vec![v(0), v(1)], u64::MAX).is_err());
        assert!(EliminationOrder::given(&g, vec![v(0), v(1), v(1)], u64::MAX).is_err());
        assert!(EliminationOrder::given(&g, vec![v(0), v(1), v(5)], u64::MAX).is_err());
        // Eliminating the middle first creates a 3-variable table.
        let o = EliminationOrder::given(&g, vec![v(1), v(0), v(2)], u64::MAX).unwrap();
        assert_eq!(o.induced_width(), 2);
        assert_eq!(o.total_entries(), 8 + 4 + 2);
    }

    #[test]
    fn cap_stops_dense_graphs() {
        let mut edges = Vec::new();
        for a in 0..40 {
            for b in a + 1..40 {
                edges.push((a, b));
            }
        }
        let err = EliminationOrder::with_heuristic(
            &graph(40, &edges, 2),
            OrderHeuristic::MinFill,
            1 << 20,
        )
        .unwrap_err();
        assert!(
            matches!(err, Error::TableTooLarge { width: 39, .. }),
            "{err}"
        );
    }
}
