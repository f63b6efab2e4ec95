//! The coordination graph: variables with cardinalities and the factors over them.
//!
//! Two variables interact when some factor mentions both; the interaction (primal) graph is what
//! the elimination-order heuristics look at, and what the induced width is measured on.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::factor::{Factor, MAX_CARDINALITY, VarId};

/// Index of a factor in a [`CoordinationGraph`], in the order the factors were given.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FactorId(usize);

impl FactorId {
    /// The factor with index `index`.
    pub const fn new(index: usize) -> Self {
        FactorId(index)
    }

    /// Its index.
    pub const fn index(self) -> usize {
        self.0
    }
}

/// A validated set of variables and factors whose sum is the objective Σ_k f_k(x).
///
/// In coordinated RL the variables are the agents' actions and the factors the local
/// Q-functions conditioned on the current state; in a UAI model they are the random variables and
/// the log-potentials.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GraphData", into = "GraphData")]
pub struct CoordinationGraph {
    cards: Vec<usize>,
    factors: Vec<Factor>,
}

#[derive(Serialize, Deserialize)]
struct GraphData {
    cards: Vec<usize>,
    factors: Vec<Factor>,
}

impl TryFrom<GraphData> for CoordinationGraph {
    type Error = Error;
    fn try_from(d: GraphData) -> Result<Self> {
        CoordinationGraph::new(d.cards, d.factors)
    }
}

impl From<CoordinationGraph> for GraphData {
    fn from(g: CoordinationGraph) -> Self {
        GraphData {
            cards: g.cards,
            factors: g.factors,
        }
    }
}

impl CoordinationGraph {
    /// A graph over variables `0..cards.len()` (variable i has `cards[i]` values) and `factors`.
    ///
    /// Variables that no factor mentions are allowed: they are free (any value maximises, and they
    /// contribute ln card to the log partition function).
    ///
    /// # Errors
    /// [`Error::ZeroCardinality`], [`Error::CardinalityTooLarge`], [`Error::UnknownVariable`]
    /// when a factor names a variable beyond `cards.len()`, and [`Error::ScopeMismatch`] when a
    /// factor's cardinality for a variable differs from `cards`.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{CoordinationGraph, Factor, VarId};
    /// let f = Factor::new(vec![VarId::new(0), VarId::new(1)], vec![2, 2], vec![0., 1., 1., 0.])?;
    /// let g = CoordinationGraph::new(vec![2, 2], vec![f])?;
    /// assert_eq!(g.num_vars(), 2);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(cards: Vec<usize>, factors: Vec<Factor>) -> Result<Self> {
        for (var, &c) in cards.iter().enumerate() {
            if c == 0 {
                return Err(Error::ZeroCardinality { var });
            }
            if c > MAX_CARDINALITY {
                return Err(Error::CardinalityTooLarge {
                    var,
                    card: c,
                    max: MAX_CARDINALITY,
                });
            }
        }
        for (k, f) in factors.iter().enumerate() {
            for (&v, &c) in f.scope().iter().zip(f.cards()) {
                let expected = *cards.get(v.index()).ok_or(Error::UnknownVariable {
                    factor: k,
                    var: v.index(),
                    num_vars: cards.len(),
                })?;
                if expected != c {
                    return Err(Error::ScopeMismatch {
                        factor: k,
                        var: v.index(),
                        expected,
                        got: c,
                    });
                }
            }
        }
        Ok(CoordinationGraph { cards, factors })
    }

    /// Number of variables.
    pub fn num_vars(&self) -> usize {
        self.cards.len()
    }

    /// Number of factors.
    pub fn num_factors(&self) -> usize {
        self.factors.len()
    }

    /// Cardinality of every variable, by index.
    pub fn cards(&self) -> &[usize] {
        &self.cards
    }

    /// The factors, in the order given.
    pub fn factors(&self) -> &[Factor] {
        &self.factors
    }

    /// One factor.
    ///
    /// # Errors
    /// [`Error::UnknownFactor`] when `id` is out of range.
    pub fn factor(&self, id: FactorId) -> Result<&Factor> {
        self.factors.get(id.0).ok_or(Error::UnknownFactor {
            factor: id.0,
            num_factors: self.factors.len(),
        })
    }

    /// Σ_k f_k(x) for a full assignment `x` (indexed by variable index).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `x` has the wrong length, [`Error::InvalidAssignment`]
    /// for a value out of range.
    pub fn eval(&self, x: &[usize]) -> Result<f64> {
        if x.len() != self.cards.len() {
            return Err(Error::ShapeMismatch {
                what: "number of values of a full assignment to the graph".into(),
                expected: self.cards.len().to_string(),
                got: x.len().to_string(),
            });
        }
        self.factors.iter().map(|f| f.eval(x)).sum()
    }

    /// The interaction graph: for each variable, the sorted list of variables it shares a factor
    /// with.
    pub fn neighbors(&self) -> Vec<Vec<VarId>> {
        let mut adj: Vec<Vec<VarId>> = vec![Vec::new(); self.cards.len()];
        for f in &self.factors {
            for &a in f.scope() {
                for &b in f.scope() {
                    if a != b {
                        adj[a.index()].push(b);
                    }
                }
            }
        }
        for list in &mut adj {
            list.sort_unstable();
            list.dedup();
        }
        adj
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validates_factors_against_cards() {
        let f = Factor::new(vec![VarId::new(2)], vec![3], vec![0.0; 3]).unwrap();
        assert!(matches!(
            CoordinationGraph::new(vec![2, 2], vec![f.clone()]),
            Err(Error::UnknownVariable { var: 2, .. })
        ));
        assert!(matches!(
            CoordinationGraph::new(vec![2, 2, 2], vec![f.clone()]),
            Err(Error::ScopeMismatch {
                var: 2,
                expected: 2,
                got: 3,
                ..
            })
        ));
        assert!(CoordinationGraph::new(vec![2, 2, 3], vec![f]).is_ok());
        assert!(matches!(
            CoordinationGraph::new(vec![1, 0], vec![]),
            Err(Error::ZeroCardinality { var: 1 })
        ));
    }

    #[test]
    fn neighbors_are_symmetric_and_deduplicated() {
        let v = VarId::new;
        let f = Factor::new(vec![v(0), v(1)], vec![2, 2], vec![0.0; 4]).unwrap();
        let g = Factor::new(vec![v(1), v(0), v(2)], vec![2, 2, 2], vec![0.0; 8]).unwrap();
        let graph = CoordinationGraph::new(vec![2, 2, 2, 2], vec![f, g]).unwrap();
        let n = graph.neighbors();
        assert_eq!(n[0], vec![v(1), v(2)]);
        assert_eq!(n[1], vec![v(0), v(2)]);
        assert!(n[3].is_empty());
    }
}
