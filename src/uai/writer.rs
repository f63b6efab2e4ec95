//! Writing a [`UaiModel`] back to UAI text, with potentials as short as round-tripping allows.

use std::fmt::Write as _;

use super::{UaiKind, UaiModel};
use crate::error::{Error, Result};
use crate::factor::for_each_assignment;
use crate::graph::CoordinationGraph;

impl UaiModel {
    /// A model of kind `kind` over the variables and factors of `graph`. Each scope is written
    /// in its factor's [declared order](crate::Factor::declared_scope) (sorted for a factor
    /// declared sorted).
    ///
    /// # Errors
    /// [`Error::PotentialOutOfRange`] when a finite log-value's exponential, the potential the
    /// file would hold, overflows to ∞ (log-values above about 709.78) or underflows to 0 (below
    /// about −745), since the file could not represent it. Log-values between about −745 and
    /// −708 give subnormal potentials, which keep fewer digits.
    pub fn from_graph(kind: UaiKind, graph: &CoordinationGraph) -> Result<UaiModel> {
        for (factor, f) in graph.factors().iter().enumerate() {
            let unwritable = |v: &f64| {
                let x = v.exp();
                x.is_infinite() || (x == 0.0 && *v != f64::NEG_INFINITY)
            };
            if let Some(entry) = f.values().iter().position(unwritable) {
                return Err(Error::PotentialOutOfRange {
                    factor,
                    entry,
                    value: f.values()[entry],
                });
            }
        }
        Ok(UaiModel {
            kind,
            graph: graph.clone(),
            written_scopes: graph
                .factors()
                .iter()
                .map(|f| f.declared_scope().to_vec())
                .collect(),
        })
    }

    /// Writes the model in the UAI format.
    ///
    /// Each potential is written as the shortest decimal whose natural log is exactly the stored
    /// log-value, so a model read from a file writes its numbers back as they were (`0.3`, not
    /// `0.30000000000000004`) and `UaiModel::parse(&m.to_uai_string())` usually reproduces the
    /// log-values bit for bit. When no decimal does, the shortest round-tripping form of the
    /// exponential is written and the log-value comes back up to the rounding of one `exp` and
    /// one `ln` (about 1e-16 relative). −∞ is written as `0` and read back as −∞. Each table is written over its scope as originally written, one row
    /// of the last variable per line.
    pub fn to_uai_string(&self) -> String {
        let mut out = String::new();
        // `write!` into a String cannot fail; the results are ignored for that reason.
        let _ = writeln!(out, "{}", self.kind.keyword());
        let _ = writeln!(out, "{}", self.num_vars());
        let _ = writeln!(out, "{}", join(self.cards().iter()));
        let _ = writeln!(out, "{}", self.factors().len());
        for scope in &self.written_scopes {
            let vars = scope.iter().map(|v| v.index());
            let _ = writeln!(out, "{} {}", scope.len(), join(vars).trim_end());
        }
        for (f, scope) in self.factors().iter().zip(&self.written_scopes) {
            let cards: Vec<usize> = scope.iter().map(|&v| f.card_of(v).unwrap_or(1)).collect();
            let strides = f.strides_for(scope);
            let row = cards.last().copied().unwrap_or(1);
            let _ = write!(out, "\n{}\n", f.num_entries());
            for_each_assignment(&cards, |flat, a| {
                let at: usize = a.iter().zip(&strides).map(|(x, s)| x * s).sum();
                out.push_str(&format_potential(f.values()[at]));
                out.push(if (flat + 1) % row == 0 { '\n' } else { ' ' });
            });
        }
        out
    }
}

pub(super) fn join(items: impl Iterator<Item = impl std::fmt::Display>) -> String {
    let mut s = String::new();
    for (i, x) in items.enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{x}");
    }
    s
}

/// A potential whose natural log is `log_value`, written as briefly as possible.
///
/// The shortest decimal whose `ln` gives back exactly `log_value` is preferred (so a table read
/// from a file as `0.3` is written `0.3` again, not `0.30000000000000004`); when no decimal of
/// up to 17 significant digits does, the shortest round-tripping form of `exp(log_value)` is used.
fn format_potential(log_value: f64) -> String {
    if log_value == f64::NEG_INFINITY {
        return "0".to_string();
    }
    let mut x = log_value.exp();
    // Only reachable for a log-value within rounding of ln f64::MAX (from_graph refuses larger
    // ones): write the largest finite potential rather than an unreadable "inf".
    if x.is_infinite() {
        x = f64::MAX;
    }
    for digits in 0..17 {
        if let Ok(y) = format!("{x:.digits$e}").parse::<f64>()
            && y.is_finite()
            && y.ln() == log_value
        {
            return shortest(y);
        }
    }
    shortest(x)
}

/// Rust's shortest round-tripping notation, without an exponent for moderate magnitudes.
fn shortest(x: f64) -> String {
    if x == 0.0 || (1e-4..1e16).contains(&x) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::super::GOOD;
    use super::*;
    use crate::factor::{Factor, VarId};

    #[test]
    fn writer_round_trips() {
        let m = UaiModel::parse(GOOD).unwrap();
        let text = m.to_uai_string();
        assert_eq!(UaiModel::parse(&text).unwrap(), m);
        assert!(text.contains("2 1 0\n"), "{text}");
        assert_eq!(format_potential(f64::NEG_INFINITY), "0");
        assert_eq!(format_potential(0.0), "1");
        assert_eq!(format_potential(0.3f64.ln()), "0.3");
        assert_eq!(format_potential(3f64.ln()), "3");
        assert_eq!(format_potential(2.5e-300f64.ln()), "2.5e-300");
        for v in [-700.0, -1.234567, 0.1, 700.0, 709.78, f64::MAX.ln()] {
            let back = format_potential(v).parse::<f64>().unwrap().ln();
            assert!((back - v).abs() <= 1e-15 * v.abs(), "{v}: {back}");
        }
    }

    #[test]
    fn from_graph_refuses_unwritable_potentials() {
        for bad in [710.0, -746.0] {
            let f = Factor::new(vec![VarId::new(0)], vec![2], vec![0.0, bad]).unwrap();
            let g = CoordinationGraph::new(vec![2], vec![f]).unwrap();
            assert!(matches!(
                UaiModel::from_graph(UaiKind::Markov, &g),
                Err(Error::PotentialOutOfRange {
                    factor: 0,
                    entry: 1,
                    ..
                })
            ));
        }
        let f = Factor::new(
            vec![VarId::new(0)],
            vec![2],
            vec![f64::NEG_INFINITY, -700.0],
        );
        let g = CoordinationGraph::new(vec![2], vec![f.unwrap()]).unwrap();
        assert!(UaiModel::from_graph(UaiKind::Bayes, &g).is_ok());
    }
}
