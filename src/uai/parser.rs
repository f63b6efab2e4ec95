//! The grammar of a UAI model file (see the [module docs](crate::uai) for the format).

use super::lexer::{Lexer, Token};
use super::{BAYES_ROW_TOLERANCE, MAX_TABLE_ENTRIES, UaiKind, UaiModel};
use crate::error::{Error, Result};
use crate::factor::{Factor, MAX_CARDINALITY, VarId};
use crate::graph::CoordinationGraph;

/// A recursive-descent reader over the tokens of one input.
pub(super) struct Parser<'a> {
    pub(super) lex: Lexer<'a>,
}

impl<'a> Parser<'a> {
    pub(super) fn new(text: &'a str) -> Self {
        Parser {
            lex: Lexer::new(text),
        }
    }

    pub(super) fn token(&mut self, what: &str) -> Result<Token<'a>> {
        self.lex.next_token().ok_or_else(|| Error::Parse {
            line: self.lex.last_line,
            token: String::new(),
            reason: format!("unexpected end of input: expected {what}"),
        })
    }

    pub(super) fn integer(&mut self, what: &str) -> Result<(usize, Token<'a>)> {
        let tok = self.token(what)?;
        match tok.text.parse::<usize>() {
            Ok(x) => Ok((x, tok)),
            Err(_) => Err(tok.error(format!("expected {what} (a non-negative integer)"))),
        }
    }

    /// A count of items that each need at least `tokens_per_item` further tokens; refused when
    /// the input cannot hold them, so that it is safe to allocate for.
    pub(super) fn count(
        &mut self,
        what: &str,
        tokens_per_item: usize,
    ) -> Result<(usize, Token<'a>)> {
        let (n, tok) = self.integer(what)?;
        let left = self.lex.max_tokens_left();
        if n.checked_mul(tokens_per_item)
            .is_none_or(|need| need > left)
        {
            return Err(tok.error(format!(
                "{what} is {n}, but the rest of the input holds at most {left} tokens"
            )));
        }
        Ok((n, tok))
    }

    pub(super) fn end(&mut self, after: &str) -> Result<()> {
        match self.lex.next_token() {
            Some(tok) => Err(tok.error(format!("unexpected input after {after}"))),
            None => Ok(()),
        }
    }

    /// Parses a model; `check_bayes` validates a `BAYES` network (see [`check_bayes`]).
    pub(super) fn model(mut self, check_bayes: bool) -> Result<UaiModel> {
        let tok = self.token("the network type MARKOV or BAYES")?;
        let kind = if tok.text.eq_ignore_ascii_case("MARKOV") {
            UaiKind::Markov
        } else if tok.text.eq_ignore_ascii_case("BAYES") {
            UaiKind::Bayes
        } else {
            return Err(tok.error("expected the network type MARKOV or BAYES"));
        };

        let (n, _) = self.count("the number of variables", 1)?;
        let mut cards = Vec::with_capacity(n);
        for i in 0..n {
            let (c, tok) = self.integer(&format!("the cardinality of variable {i}"))?;
            if c == 0 {
                return Err(tok.error(format!("variable {i} has cardinality 0")));
            }
            if c > MAX_CARDINALITY {
                return Err(tok.error(format!(
                    "variable {i} has cardinality {c}, above the supported maximum \
                     {MAX_CARDINALITY}"
                )));
            }
            cards.push(c);
        }

        // A function needs at least its arity, its table size and one entry.
        let (m, m_tok) = self.count("the number of functions", 3)?;
        let bayes = check_bayes && kind == UaiKind::Bayes;
        if bayes && m != n {
            return Err(m_tok.error(format!(
                "a BAYES network has exactly one function (CPT) per variable: {n} variables \
                 but {m} functions"
            )));
        }
        // child_of[v] = the function whose child (last scope variable) v is, for BAYES.
        let mut child_of: Vec<Option<usize>> = if bayes { vec![None; n] } else { Vec::new() };
        let mut scopes: Vec<Vec<VarId>> = Vec::with_capacity(m);
        let mut sizes = Vec::with_capacity(m);
        // mark[v] == k + 1 while reading function k's scope, to find repeats in O(arity).
        let mut mark = vec![0usize; n];
        for k in 0..m {
            let (arity, tok) = self.count(&format!("the arity of function {k}"), 1)?;
            if arity > n {
                return Err(tok.error(format!(
                    "function {k} has arity {arity}, but the model has only {n} variables"
                )));
            }
            let mut scope = Vec::with_capacity(arity);
            let mut size: u128 = 1;
            let mut first_too_large: Option<Token<'a>> = None;
            for _ in 0..arity {
                let (v, tok) = self.integer(&format!("a variable of function {k}'s scope"))?;
                if v >= n {
                    return Err(tok.error(format!(
                        "function {k} names variable {v}, but the model has only {n} variables"
                    )));
                }
                if mark[v] == k + 1 {
                    return Err(tok.error(format!("function {k} names variable {v} twice")));
                }
                mark[v] = k + 1;
                size = size.saturating_mul(cards[v] as u128);
                if size > MAX_TABLE_ENTRIES as u128 && first_too_large.is_none() {
                    first_too_large = Some(tok);
                }
                scope.push(VarId::new(v));
            }
            if bayes {
                let Some(&child) = scope.last() else {
                    return Err(tok.error(format!(
                        "function {k} has an empty scope, but a BAYES CPT needs its child \
                         variable (last in the scope)"
                    )));
                };
                if let Some(j) = child_of[child.index()] {
                    return Err(tok.error(format!(
                        "variable {} is the child (last scope variable) of functions {j} and \
                         {k}; a BAYES network has exactly one CPT per variable",
                        child.index()
                    )));
                }
                child_of[child.index()] = Some(k);
            }
            if let Some(tok) = first_too_large {
                let size = if size == u128::MAX {
                    "more than 2^128".to_string()
                } else {
                    size.to_string()
                };
                return Err(tok.error(format!(
                    "function {k}'s table would have {size} entries, above the limit of \
                     {MAX_TABLE_ENTRIES} (2^28)"
                )));
            }
            scopes.push(scope);
            // Below MAX_TABLE_ENTRIES, so it fits in usize.
            sizes.push(size as usize);
        }

        let mut factors = Vec::with_capacity(m);
        for (k, (scope, &size)) in scopes.iter().zip(&sizes).enumerate() {
            let (len, len_tok) = self.integer(&format!("the table size of function {k}"))?;
            if len != size {
                return Err(len_tok.error(format!(
                    "function {k}'s table declares {len} entries, but its scope {:?} needs {size}",
                    scope.iter().map(|v| v.index()).collect::<Vec<_>>()
                )));
            }
            // The capacity is bounded by the input, so a truncated file cannot reserve 2 GiB.
            let mut values = Vec::with_capacity(size.min(self.lex.max_tokens_left()));
            // A BAYES table is the child's distribution per parent assignment: rows of
            // card(child) consecutive entries (the child varies fastest).
            let row_len = match scope.last() {
                Some(c) if bayes => cards[c.index()],
                _ => 0,
            };
            let mut row_sum = 0.0;
            for i in 0..size {
                let tok = self.token(&format!(
                    "entry {i} of function {k}'s table of {size} (the table is truncated)"
                ))?;
                let ln = potential(&tok, i, k)?;
                values.push(ln);
                if row_len > 0 {
                    row_sum += ln.exp();
                    if (i + 1) % row_len == 0 {
                        if (row_sum - 1.0).abs() > BAYES_ROW_TOLERANCE {
                            return Err(tok.error(format!(
                                "function {k} (the CPT of variable {}), row {}: the entries \
                                 sum to {row_sum}, not 1 (tolerance {BAYES_ROW_TOLERANCE:e})",
                                scope[scope.len() - 1].index(),
                                i / row_len
                            )));
                        }
                        row_sum = 0.0;
                    }
                }
            }
            let cards_k = scope.iter().map(|v| cards[v.index()]).collect();
            let f = Factor::new(scope.clone(), cards_k, values)
                .map_err(|e| len_tok.error(format!("function {k}: {e}")))?;
            factors.push(f);
        }
        self.end("the last table")?;
        if bayes {
            check_acyclic(&scopes, n).map_err(|reason| Error::Parse {
                line: m_tok.line,
                token: m_tok.text.to_string(),
                reason,
            })?;
        }

        let graph = CoordinationGraph::new(cards, factors).map_err(|e| Error::Parse {
            line: self.lex.last_line,
            token: String::new(),
            reason: e.to_string(),
        })?;
        Ok(UaiModel {
            kind,
            graph,
            written_scopes: scopes,
        })
    }
}

/// Checks that the parent → child graph of a BAYES network (one function per variable, the
/// child last in its scope; already checked) has no directed cycle, by Kahn's algorithm.
fn check_acyclic(scopes: &[Vec<VarId>], n: usize) -> std::result::Result<(), String> {
    let mut indegree = vec![0usize; n];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for scope in scopes {
        if let Some((child, parents)) = scope.split_last() {
            indegree[child.index()] += parents.len();
            for p in parents {
                children[p.index()].push(child.index());
            }
        }
    }
    let mut ready: Vec<usize> = (0..n).filter(|&v| indegree[v] == 0).collect();
    let mut done = 0;
    while let Some(v) = ready.pop() {
        done += 1;
        for &c in &children[v] {
            indegree[c] -= 1;
            if indegree[c] == 0 {
                ready.push(c);
            }
        }
    }
    if done == n {
        return Ok(());
    }
    let on_cycle = (0..n).find(|&v| indegree[v] > 0).unwrap_or(0);
    Err(format!(
        "the BAYES network has a directed cycle through variable {on_cycle} (parents -> child \
         edges must form a DAG)"
    ))
}

/// Reads table entry `i` of function `k` and returns its natural log.
fn potential(tok: &Token<'_>, i: usize, k: usize) -> Result<f64> {
    let at = || format!("entry {i} of function {k}'s table");
    let x: f64 = tok
        .text
        .parse()
        .map_err(|_| tok.error(format!("{}: expected a non-negative number", at())))?;
    if !x.is_finite() {
        return Err(tok.error(format!("{}: {x} is not a finite number", at())));
    }
    if x < 0.0 {
        return Err(tok.error(format!(
            "{}: {x} is negative (UAI tables hold potentials, which are at least 0)",
            at()
        )));
    }
    Ok(x.ln())
}

#[cfg(test)]
mod tests {
    use super::super::GOOD;
    use super::*;

    /// The (line, token) of a parse error, panicking on anything else.
    pub(crate) fn at(result: Result<UaiModel>) -> (usize, String, String) {
        match result {
            Err(Error::Parse {
                line,
                token,
                reason,
            }) => (line, token, reason),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    fn fails_at(text: &str, line: usize, token: &str) -> String {
        let (l, t, reason) = at(UaiModel::parse(text));
        assert_eq!((l, t.as_str()), (line, token), "{text:?}: {reason}");
        reason
    }

    #[test]
    fn parses_a_good_file() {
        let m = UaiModel::parse(GOOD).unwrap();
        assert_eq!(m.kind(), UaiKind::Markov);
        assert_eq!(m.cards(), &[2, 3]);
        assert_eq!(m.factors()[0].values(), &[0.5f64.ln(), 2f64.ln()]);
        assert_eq!(
            m.written_scope(1),
            Some(&[VarId::new(1), VarId::new(0)][..])
        );
        // f(x1, x0) with x1 outer; the 0 at (x1 = 1, x0 = 1) is -inf.
        let f = &m.factors()[1];
        assert_eq!(f.eval(&[1, 1]).unwrap(), f64::NEG_INFINITY);
        assert_eq!(f.eval(&[0, 2]).unwrap(), 5f64.ln());
        assert_eq!(f.eval(&[1, 2]).unwrap(), 6f64.ln());
        assert!(UaiModel::parse("bayes 0 0").is_ok());
        assert!(UaiModel::parse("MARKOV 1 2 1 0 1 7").is_ok());
    }

    #[test]
    fn header_and_counts() {
        fails_at("", 1, "");
        fails_at("\n\nMARKOF\n", 3, "MARKOF");
        fails_at("MARKOV\n\n", 1, "");
        fails_at("MARKOV\n-2\n", 2, "-2");
        fails_at("MARKOV\n2.0\n", 2, "2.0");
        fails_at("MARKOV\n2\n2 x\n", 3, "x");
        fails_at("MARKOV\n2\n2\n", 3, "");
        fails_at("MARKOV\n2\n2 2\nfour\n", 4, "four");
    }

    #[test]
    fn zero_cardinality() {
        let r = fails_at("MARKOV\n3\n2 0 2\n0\n", 3, "0");
        assert!(r.contains("variable 1 has cardinality 0"), "{r}");
    }

    #[test]
    fn absurd_counts_are_refused_before_allocating() {
        let r = fails_at("MARKOV\n99999999999999\n2 2\n", 2, "99999999999999");
        assert!(r.contains("at most"), "{r}");
        fails_at(
            "MARKOV\n1\n2\n18446744073709551615\n",
            4,
            "18446744073709551615",
        );
        fails_at("MARKOV\n1 2 1\n7 0\n", 3, "7");
        // Too many digits for usize.
        fails_at(
            "MARKOV\n1\n2\n99999999999999999999999\n",
            4,
            "99999999999999999999999",
        );
        fails_at("MARKOV\n1\n5000000000\n0\n", 3, "5000000000");
    }

    #[test]
    fn scope_errors() {
        let r = fails_at("MARKOV\n2\n2 2\n1\n2 0 2\n4 1 1 1 1\n", 5, "2");
        assert!(r.contains("names variable 2"), "{r}");
        let r = fails_at("MARKOV\n2\n2 2\n1\n2 1\n1\n4 1 1 1 1\n", 6, "1");
        assert!(r.contains("twice"), "{r}");
        fails_at("MARKOV\n2\n2 2\n1\n3 0 1 0 0 0\n", 5, "3");
    }

    #[test]
    fn table_too_large_names_its_size() {
        // 2^15 * 2^15 = 2^30 entries.
        let text = "MARKOV\n3\n32768 32768 2\n1\n3 0 1 2\n";
        let r = fails_at(text, 5, "1");
        assert!(r.contains("2147483648") && r.contains("2^28"), "{r}");
        let huge = "MARKOV\n5\n4294967295 4294967295 4294967295 4294967295 4294967295\n1\n\
                    5 0 1 2 3 4\n";
        let r = fails_at(huge, 5, "0");
        assert!(r.contains("more than 2^128"), "{r}");
    }

    #[test]
    fn table_errors() {
        let head = "MARKOV\n2\n2 3\n1\n2 1 0\n";
        let r = fails_at(&format!("{head}\n5\n1 2 3 4 5\n"), 7, "5");
        assert!(r.contains("needs 6"), "{r}");
        // Truncated: the error is at the end of the input, on the last line with a token.
        let r = fails_at(&format!("{head}\n6\n1 2 3\n4\n\n"), 9, "");
        assert!(r.contains("entry 4") && r.contains("truncated"), "{r}");
        fails_at(&format!("{head}6\n1 2 3\n4 -5 6\n"), 8, "-5");
        fails_at(&format!("{head}6\n1 2 3\n4 NaN 6\n"), 8, "NaN");
        fails_at(&format!("{head}6\n1 2 3\n4 inf 6\n"), 8, "inf");
        fails_at(&format!("{head}6\n1 2 3\n4 1e999 6\n"), 8, "1e999");
        fails_at(&format!("{head}6\n1 2 3\n4 five 6\n"), 8, "five");
        fails_at(&format!("{head}6\n1 2 3\n4 5 6 7\n"), 8, "7");
        fails_at(&format!("{head}6\n1 2 3\n4 5 6\n\n# comment\n"), 10, "#");
        // -0 is zero, so it is allowed and becomes -inf.
        let m = UaiModel::parse(&format!("{head}6\n1 2 3\n4 5 -0\n")).unwrap();
        assert_eq!(m.factors()[0].eval(&[1, 2]).unwrap(), f64::NEG_INFINITY);
    }

    #[test]
    fn long_tokens_are_cut_in_messages() {
        let long = "y".repeat(10_000);
        let (_, t, _) = at(UaiModel::parse(&format!("MARKOV 1 {long}")));
        assert!(t.len() < 50 && t.ends_with("..."), "{t}");
    }

    #[test]
    fn non_utf8_is_a_parse_error() {
        let (line, token, _) = at(UaiModel::parse_bytes(b"MARKOV\n1\n2\xff 3\n"));
        assert_eq!((line, token.as_str()), (3, "2\u{fffd}"));
        let (line, _, _) = at(UaiModel::parse_bytes(b"\xc3"));
        assert_eq!(line, 1);
    }
}
