//! Evidence files (reading and writing) and conditioning a model on evidence.

use std::fmt::Write as _;

use super::UaiModel;
use super::lexer::{Lexer, utf8};
use super::parser::Parser;
use crate::error::{Error, Result};
use crate::factor::VarId;
use crate::graph::CoordinationGraph;

impl UaiModel {
    /// Conditions the model on `evidence` (pairs of a variable and its observed value).
    ///
    /// Every factor is reduced on the evidence ([`Factor::reduce`](crate::Factor::reduce)) and every observed variable
    /// gets cardinality 1 in the returned graph, so that elimination does not sum or maximise
    /// over it. For a `BAYES` model, ln Z of the conditioned graph is ln P(evidence). Results on
    /// the conditioned graph map back with [`Conditioned::original_assignment`] and
    /// [`Conditioned::original_marginal`].
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when a value is outside its variable's domain;
    /// [`Error::InvalidInput`] when an evidence variable does not exist or a variable is given
    /// two different values.
    pub fn condition(&self, evidence: &[(VarId, usize)]) -> Result<Conditioned> {
        let n = self.num_vars();
        let mut observed: Vec<Option<usize>> = vec![None; n];
        for &(v, x) in evidence {
            let card = *self
                .cards()
                .get(v.index())
                .ok_or_else(|| Error::InvalidInput {
                    what: "evidence".into(),
                    reason: format!("it names {v}, but the model has {n} variables"),
                })?;
            if x >= card {
                return Err(crate::error::out_of_domain(
                    "evidence (entry = variable)",
                    v.index(),
                    x,
                    card,
                ));
            }
            match observed[v.index()] {
                Some(y) if y != x => {
                    return Err(Error::InvalidInput {
                        what: "evidence".into(),
                        reason: format!("it gives {v} two values, {y} and {x}"),
                    });
                }
                _ => observed[v.index()] = Some(x),
            }
        }
        let factors = self
            .factors()
            .iter()
            .map(|f| f.reduce(evidence))
            .collect::<Result<Vec<_>>>()?;
        let cards = self
            .cards()
            .iter()
            .zip(&observed)
            .map(|(&c, o)| if o.is_some() { 1 } else { c })
            .collect();
        Ok(Conditioned {
            graph: CoordinationGraph::new(cards, factors)?,
            observed,
            original_cards: self.cards().to_vec(),
        })
    }
}

/// A model conditioned on evidence ([`UaiModel::condition`]): a graph over the same variable
/// indices, in which each observed variable has the single value 0 standing for its observed
/// value.
#[derive(Clone, Debug, PartialEq)]
pub struct Conditioned {
    graph: CoordinationGraph,
    observed: Vec<Option<usize>>,
    original_cards: Vec<usize>,
}

impl Conditioned {
    /// The conditioned graph, to eliminate.
    pub fn graph(&self) -> &CoordinationGraph {
        &self.graph
    }

    /// The conditioned graph, consuming `self`.
    pub fn into_graph(self) -> CoordinationGraph {
        self.graph
    }

    /// The observed value of `var`, or `None` if it is not observed (or does not exist).
    pub fn observed(&self, var: VarId) -> Option<usize> {
        self.observed.get(var.index()).copied().flatten()
    }

    /// Maps an assignment of the conditioned graph to one of the original model: each observed
    /// variable takes its observed value, the others keep theirs.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `x` has the wrong length, [`Error::InvalidAssignment`]
    /// for a value outside the conditioned graph's domain.
    pub fn original_assignment(&self, x: &[usize]) -> Result<Vec<usize>> {
        crate::error::check_domain("assignment of the conditioned graph", x, self.graph.cards())?;
        Ok(x.iter()
            .zip(&self.observed)
            .map(|(&xi, &o)| o.unwrap_or(xi))
            .collect())
    }

    /// Maps the marginal `p` of `var` in the conditioned graph to a distribution over the
    /// variable's original domain: one-hot at the observed value for an observed variable, `p`
    /// itself otherwise.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when `var` does not exist, [`Error::ShapeMismatch`] when `p`
    /// does not have one entry per value of `var` in the conditioned graph.
    pub fn original_marginal(&self, var: VarId, p: &[f64]) -> Result<Vec<f64>> {
        let i = var.index();
        let card = *self
            .graph
            .cards()
            .get(i)
            .ok_or_else(|| Error::InvalidInput {
                what: "variable".into(),
                reason: format!(
                    "no variable {var} in a model of {} variables",
                    self.observed.len()
                ),
            })?;
        if p.len() != card {
            return Err(Error::ShapeMismatch {
                what: format!("entries of a marginal of {var} (one per value)"),
                expected: card.to_string(),
                got: p.len().to_string(),
            });
        }
        Ok(match self.observed[i] {
            Some(x) => {
                let mut one_hot = vec![0.0; self.original_cards[i]];
                one_hot[x] = 1.0;
                one_hot
            }
            None => p.to_vec(),
        })
    }
}

/// Parses an evidence file for a model whose variables have cardinalities `cards` (see the
/// [module docs](crate::uai) for the two accepted forms).
///
/// # Errors
/// [`Error::Parse`] with line and token for a malformed file, a variable that does not exist, a
/// value outside its variable's domain, a variable observed with two different values, an old
/// multi-sample file, or input after the last pair.
///
/// # Examples
/// ```
/// use coordinated_rl::uai::parse_evidence;
/// use coordinated_rl::VarId;
/// let cards = [2, 3, 2];
/// assert_eq!(parse_evidence("2\n1 2\n0 0\n", &cards)?, vec![(VarId::new(1), 2), (VarId::new(0), 0)]);
/// assert_eq!(parse_evidence("1\n1 2 1\n", &cards)?, vec![(VarId::new(2), 1)]); // old form
/// assert!(parse_evidence("1\n1 3\n", &cards).is_err()); // x1 has no value 3
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn parse_evidence(text: &str, cards: &[usize]) -> Result<Vec<(VarId, usize)>> {
    Parser::new(text).evidence(cards)
}

/// [`parse_evidence`] for bytes.
///
/// # Errors
/// As [`parse_evidence`], and [`Error::Parse`] for input that is not UTF-8.
pub fn parse_evidence_bytes(bytes: &[u8], cards: &[usize]) -> Result<Vec<(VarId, usize)>> {
    parse_evidence(utf8(bytes)?, cards)
}

/// Writes evidence in the current form, `n v1 x1 … vn xn`.
pub fn evidence_to_string(evidence: &[(VarId, usize)]) -> String {
    let mut out = evidence.len().to_string();
    for (v, x) in evidence {
        let _ = write!(out, " {} {x}", v.index());
    }
    out.push('\n');
    out
}

impl<'a> Parser<'a> {
    fn evidence(mut self, cards: &[usize]) -> Result<Vec<(VarId, usize)>> {
        let mut tokens = 0usize;
        let mut probe = Lexer::new(self.lex.text);
        while probe.next_token().is_some() {
            tokens += 1;
        }
        if tokens == 0 {
            return Ok(Vec::new());
        }
        if tokens.is_multiple_of(2) {
            // Only the old form `samples n v1 x1 ...` has an even number of tokens.
            let (samples, tok) = self.integer("the number of evidence samples")?;
            if samples != 1 {
                return Err(tok.error(format!(
                    "an evidence file with an even number of tokens is read as the old form with \
                     a sample count, which must be 1 (found {samples})"
                )));
            }
        }
        let (n, _) = self.count("the number of observed variables", 2)?;
        let mut evidence: Vec<(VarId, usize)> = Vec::with_capacity(n);
        let mut observed: Vec<Option<usize>> = vec![None; cards.len()];
        for j in 0..n {
            let (v, vtok) = self.integer(&format!("observed variable {j}"))?;
            let Some(&card) = cards.get(v) else {
                return Err(vtok.error(format!(
                    "evidence on variable {v}, but the model has only {} variables",
                    cards.len()
                )));
            };
            let (x, xtok) = self.integer(&format!("the value of variable {v}"))?;
            if x >= card {
                return Err(xtok.error(format!(
                    "variable {v} observed with value {x}, but its cardinality is {card}"
                )));
            }
            match observed[v] {
                Some(y) if y != x => {
                    return Err(xtok.error(format!(
                        "variable {v} observed with two different values, {y} and {x}"
                    )));
                }
                Some(_) => {}
                None => {
                    observed[v] = Some(x);
                    evidence.push((VarId::new(v), x));
                }
            }
        }
        self.end("the last observation")?;
        Ok(evidence)
    }
}

#[cfg(test)]
mod tests {
    use super::super::GOOD;
    use super::*;

    #[test]
    fn evidence_forms_and_errors() {
        let cards = [2, 3];
        let v = VarId::new;
        assert_eq!(parse_evidence("", &cards).unwrap(), vec![]);
        assert_eq!(parse_evidence("0", &cards).unwrap(), vec![]);
        assert_eq!(parse_evidence("1 0", &cards).unwrap(), vec![]);
        assert_eq!(parse_evidence("1 1 2", &cards).unwrap(), vec![(v(1), 2)]);
        assert_eq!(
            parse_evidence("1\n2 1 2 0 1", &cards).unwrap(),
            vec![(v(1), 2), (v(0), 1)]
        );
        assert_eq!(
            parse_evidence("2 1 2 1 2", &cards).unwrap(),
            vec![(v(1), 2)]
        );
        let err = |text: &str| match parse_evidence(text, &cards) {
            Err(Error::Parse { line, token, .. }) => (line, token),
            other => panic!("{text:?}: {other:?}"),
        };
        assert_eq!(err("1\n2 0"), (2, "2".into()));
        assert_eq!(err("1\n1 3"), (2, "3".into()));
        assert_eq!(err("2\n1 0\n1 1"), (3, "1".into()));
        assert_eq!(err("2 1 0 0"), (1, "2".into()));
        assert_eq!(err("1 1 2 5 5"), (1, "5".into()));
        assert_eq!(err("3 1 2 0"), (1, "3".into()));
        assert_eq!(err("1 x 1"), (1, "x".into()));
        assert!(parse_evidence_bytes(b"1 0 \xff", &cards).is_err());
        assert_eq!(evidence_to_string(&[(v(1), 2), (v(0), 0)]), "2 1 2 0 0\n");
    }

    #[test]
    fn conditioning_restricts_observed_domains() {
        let m = UaiModel::parse(GOOD).unwrap();
        let c = m.condition(&[(VarId::new(1), 2)]).unwrap();
        assert_eq!(c.graph().cards(), &[2, 1]);
        assert_eq!(c.observed(VarId::new(1)), Some(2));
        assert_eq!(c.observed(VarId::new(0)), None);
        for x0 in 0..2 {
            let want = m.graph().eval(&[x0, 2]).unwrap();
            assert_eq!(c.graph().eval(&[x0, 0]).unwrap(), want);
        }
        assert_eq!(c.original_assignment(&[1, 0]).unwrap(), vec![1, 2]);
        assert!(c.original_assignment(&[1, 1]).is_err());
        assert_eq!(
            c.original_marginal(VarId::new(1), &[1.0]).unwrap(),
            vec![0.0, 0.0, 1.0]
        );
        assert_eq!(
            c.original_marginal(VarId::new(0), &[0.25, 0.75]).unwrap(),
            vec![0.25, 0.75]
        );
        assert!(c.original_marginal(VarId::new(0), &[1.0]).is_err());
        assert!(m.condition(&[(VarId::new(2), 0)]).is_err());
        assert!(m.condition(&[(VarId::new(1), 3)]).is_err());
        assert!(
            m.condition(&[(VarId::new(1), 0), (VarId::new(1), 1)])
                .is_err()
        );
    }
}
