//! Reading and writing the UAI inference-competition format.
//!
//! # The model file
//! A UAI file is a list of whitespace-separated tokens (line breaks carry no meaning, but error
//! messages name the 1-based line of the offending token). In order:
//!
//! 1. the network type, `MARKOV` or `BAYES` (case is ignored);
//! 2. the number of variables `n`, then the `n` cardinalities (each at least 1);
//! 3. the number of functions `m`, then for each function its scope `k v1 … vk` (variables are
//!    `0..n`, no variable twice, `k = 0` allowed);
//! 4. for each function, in the same order, its table: the number of entries (which must equal
//!    the product of the scope's cardinalities) and then the entries, laid out over the scope
//!    *as written* with the last variable varying fastest.
//!
//! Nothing may follow the last table. Comments are not part of the format and are refused.
//!
//! ```text
//! MARKOV
//! 2
//! 2 3
//! 1
//! 2 1 0        <- scope (x1, x0): x1 is the outer index
//!
//! 6
//! 1 2
//! 3 4
//! 5 6          <- f(x1 = 2, x0 = 1) = 6
//! ```
//!
//! Entries are non-negative multiplicative potentials. They are stored as natural logarithms, so
//! that a [`UaiModel`] turns directly into a [`CoordinationGraph`] whose factors are summed:
//! a 0 entry becomes −∞. Negative entries, NaN, ∞ and anything that is not a number are errors.
//! In a `BAYES` file the last variable of each scope is the child and the table is its
//! conditional distribution; it is read exactly like a `MARKOV` potential (rows are not checked
//! to sum to one).
//!
//! # The evidence file
//! [`parse_evidence`] accepts two forms:
//! - the current one, `n v1 x1 … vn xn` (the number of observed variables, then pairs of a
//!   variable and its observed value);
//! - the older one with a leading number of evidence samples, `1 n v1 x1 … vn xn`, with exactly
//!   one sample. The current form always has an odd number of tokens and the one-sample old form
//!   an even number, which is how the two are told apart. Files with several samples are not
//!   supported; they are refused when the sample count is not 1 and the token count is even,
//!   and may otherwise be read as the current form.
//!
//! An empty evidence file means no evidence. A variable listed twice with the same value is
//! accepted; with two different values it is an error.
//!
//! # Robustness
//! Every malformed input, whatever its bytes, gives [`Error::Parse`] with the line and the token
//! at fault; nothing panics. Declared counts are checked against the input that remains before
//! anything is allocated for them, and no table may exceed [`MAX_TABLE_ENTRIES`] entries, so a
//! short file cannot make the parser allocate much more than a few times its own size.
//!
//! # Evidence and elimination
//! [`UaiModel::condition`] reduces every factor on the evidence and gives each observed
//! variable cardinality 1, so elimination over the returned graph neither sums nor maximises over
//! it. [`Conditioned`] maps results back: value 0 of an observed variable stands for its observed
//! value, and its marginal is one-hot there.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::factor::{Factor, MAX_CARDINALITY, VarId, for_each_assignment};
use crate::graph::CoordinationGraph;

/// Largest table a UAI function may declare: 2^28 entries (2 GiB of `f64`).
pub const MAX_TABLE_ENTRIES: usize = 1 << 28;

/// Longest token quoted in an error message; longer ones are cut (with an ellipsis).
const MAX_QUOTED_TOKEN: usize = 40;

/// The network type named on the first line of a UAI file.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum UaiKind {
    /// `MARKOV`: an undirected model, a product of potentials.
    Markov,
    /// `BAYES`: a Bayesian network; each table is the distribution of the last scope variable
    /// given the others.
    Bayes,
}

impl UaiKind {
    /// The keyword that names this kind in a file (`MARKOV` or `BAYES`).
    pub fn keyword(self) -> &'static str {
        match self {
            UaiKind::Markov => "MARKOV",
            UaiKind::Bayes => "BAYES",
        }
    }
}

impl std::fmt::Display for UaiKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.keyword())
    }
}

/// A model read from (or to be written to) the UAI format: its kind and a validated
/// [`CoordinationGraph`] of log-potentials.
///
/// The scope of every function is also kept in the order the file wrote it, so that
/// [`UaiModel::to_uai_string`] writes a `BAYES` table with its child variable last, as it was
/// read.
#[derive(Clone, Debug, PartialEq)]
pub struct UaiModel {
    kind: UaiKind,
    graph: CoordinationGraph,
    written_scopes: Vec<Vec<VarId>>,
}

impl UaiModel {
    /// Parses a UAI model file (see the [module docs](self) for the format).
    ///
    /// # Errors
    /// [`Error::Parse`] with the 1-based line and the offending token (empty at the end of the
    /// input) for any malformed file: a missing or non-numeric count, a cardinality of 0, a scope
    /// naming a variable that does not exist or naming one twice, a table whose declared size is
    /// not the product of its scope's cardinalities or exceeds [`MAX_TABLE_ENTRIES`], a negative,
    /// NaN, infinite or non-numeric entry, a truncated table, or input after the last table.
    ///
    /// # Complexity
    /// O(size of the input + Σ table entries).
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::uai::{UaiKind, UaiModel};
    /// use coordinated_rl::VarId;
    /// let text = "MARKOV\n2\n2 3\n1\n2 1 0\n6\n1 2\n3 4\n5 6\n";
    /// let model = UaiModel::parse(text)?;
    /// assert_eq!(model.kind(), UaiKind::Markov);
    /// assert_eq!(model.cards(), &[2, 3]);
    /// // The scope was written (x1, x0); entries are stored as natural logs.
    /// let f = &model.factors()[0];
    /// assert_eq!(f.scope(), &[VarId::new(0), VarId::new(1)]);
    /// assert_eq!(f.eval(&[1, 2])?, 6f64.ln());
    /// assert_eq!(f.eval(&[0, 1])?, 3f64.ln());
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn parse(text: &str) -> Result<UaiModel> {
        Parser::new(text).model()
    }

    /// Parses a UAI model file given as bytes.
    ///
    /// # Errors
    /// As [`UaiModel::parse`], and [`Error::Parse`] naming the line and token of the first byte
    /// sequence that is not UTF-8.
    pub fn parse_bytes(bytes: &[u8]) -> Result<UaiModel> {
        UaiModel::parse(utf8(bytes)?)
    }

    /// A model of kind `kind` over the variables and factors of `graph`. Scopes are written
    /// sorted.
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
            written_scopes: graph.factors().iter().map(|f| f.scope().to_vec()).collect(),
        })
    }

    /// The network type.
    pub fn kind(&self) -> UaiKind {
        self.kind
    }

    /// Number of variables.
    pub fn num_vars(&self) -> usize {
        self.graph.num_vars()
    }

    /// Cardinality of every variable, by index.
    pub fn cards(&self) -> &[usize] {
        self.graph.cards()
    }

    /// The functions as log-space factors (natural log of the potentials), in file order. Each
    /// factor's scope is sorted; see [`UaiModel::written_scope`] for the order in the file.
    pub fn factors(&self) -> &[Factor] {
        self.graph.factors()
    }

    /// The scope of function `k` in the order the file wrote it (for `BAYES`, the child last),
    /// or `None` when there is no function `k`.
    pub fn written_scope(&self, k: usize) -> Option<&[VarId]> {
        self.written_scopes.get(k).map(Vec::as_slice)
    }

    /// The model as a coordination graph: Σ_k ln φ_k(x) is the log of the unnormalised
    /// probability of `x`.
    pub fn graph(&self) -> &CoordinationGraph {
        &self.graph
    }

    /// A copy of [`UaiModel::graph`].
    pub fn to_graph(&self) -> CoordinationGraph {
        self.graph.clone()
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

    /// Conditions the model on `evidence` (pairs of a variable and its observed value).
    ///
    /// Every factor is reduced on the evidence ([`Factor::reduce`]) and every observed variable
    /// gets cardinality 1 in the returned graph, so that elimination does not sum or maximise
    /// over it. For a `BAYES` model, ln Z of the conditioned graph is ln P(evidence). Results on
    /// the conditioned graph map back with [`Conditioned::original_assignment`] and
    /// [`Conditioned::original_marginal`].
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when an evidence variable does not exist, a value is outside
    /// its variable's domain, or a variable is given two different values.
    pub fn condition(&self, evidence: &[(VarId, usize)]) -> Result<Conditioned> {
        let n = self.num_vars();
        let mut observed: Vec<Option<usize>> = vec![None; n];
        for &(v, x) in evidence {
            let card = *self
                .cards()
                .get(v.index())
                .ok_or_else(|| Error::InvalidAssignment {
                    reason: format!("evidence on {v}, but the model has {n} variables"),
                })?;
            if x >= card {
                return Err(Error::InvalidAssignment {
                    reason: format!("evidence {v} = {x} but its cardinality is {card}"),
                });
            }
            match observed[v.index()] {
                Some(y) if y != x => {
                    return Err(Error::InvalidAssignment {
                        reason: format!("evidence gives {v} two values, {y} and {x}"),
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
    /// [`Error::InvalidAssignment`] when `x` has the wrong length or a value outside the
    /// conditioned graph's domain.
    pub fn original_assignment(&self, x: &[usize]) -> Result<Vec<usize>> {
        if x.len() != self.observed.len() {
            return Err(Error::InvalidAssignment {
                reason: format!(
                    "{} values for a model of {} variables",
                    x.len(),
                    self.observed.len()
                ),
            });
        }
        x.iter()
            .zip(&self.observed)
            .zip(self.graph.cards())
            .enumerate()
            .map(|(i, ((&xi, &o), &c))| {
                if xi >= c {
                    return Err(Error::InvalidAssignment {
                        reason: format!("x{i} = {xi} but its cardinality is {c}"),
                    });
                }
                Ok(o.unwrap_or(xi))
            })
            .collect()
    }

    /// Maps the marginal `p` of `var` in the conditioned graph to a distribution over the
    /// variable's original domain: one-hot at the observed value for an observed variable, `p`
    /// itself otherwise.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when `var` does not exist or `p` does not have one entry per
    /// value of `var` in the conditioned graph.
    pub fn original_marginal(&self, var: VarId, p: &[f64]) -> Result<Vec<f64>> {
        let i = var.index();
        let card = *self
            .graph
            .cards()
            .get(i)
            .ok_or_else(|| Error::InvalidAssignment {
                reason: format!(
                    "no variable {var} in a model of {} variables",
                    self.observed.len()
                ),
            })?;
        if p.len() != card {
            return Err(Error::InvalidAssignment {
                reason: format!(
                    "a marginal of {} entries for {var}, which has {card} values",
                    p.len()
                ),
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
/// [module docs](self) for the two accepted forms).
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

fn join(items: impl Iterator<Item = impl std::fmt::Display>) -> String {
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
        if let Ok(y) = format!("{x:.digits$e}").parse::<f64>() {
            if y.is_finite() && y.ln() == log_value {
                return shortest(y);
            }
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

fn utf8(bytes: &[u8]) -> Result<&str> {
    std::str::from_utf8(bytes).map_err(|e| {
        let bad = e.valid_up_to();
        let is_space = |b: &u8| b.is_ascii_whitespace();
        let start = bytes[..bad].iter().rposition(is_space).map_or(0, |p| p + 1);
        let end = bytes[bad..]
            .iter()
            .position(is_space)
            .map_or(bytes.len(), |p| bad + p);
        Error::Parse {
            line: 1 + bytes[..bad].iter().filter(|&&b| b == b'\n').count(),
            token: quote(&String::from_utf8_lossy(&bytes[start..end])),
            reason: format!("input is not valid UTF-8 (at byte {bad})"),
        }
    })
}

/// The token as quoted in an error: cut to [`MAX_QUOTED_TOKEN`] characters.
fn quote(token: &str) -> String {
    match token.char_indices().nth(MAX_QUOTED_TOKEN) {
        Some((cut, _)) => format!("{}...", &token[..cut]),
        None => token.to_string(),
    }
}

#[derive(Copy, Clone, Debug)]
struct Token<'a> {
    text: &'a str,
    line: usize,
}

impl Token<'_> {
    fn error(&self, reason: impl Into<String>) -> Error {
        Error::Parse {
            line: self.line,
            token: quote(self.text),
            reason: reason.into(),
        }
    }
}

/// Splits the input into whitespace-separated tokens, counting lines.
struct Lexer<'a> {
    text: &'a str,
    pos: usize,
    line: usize,
    last_line: usize,
}

impl<'a> Lexer<'a> {
    fn new(text: &'a str) -> Self {
        Lexer {
            text,
            pos: 0,
            line: 1,
            last_line: 1,
        }
    }

    fn next_token(&mut self) -> Option<Token<'a>> {
        let bytes = self.text.as_bytes();
        while let Some(&b) = bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        if self.pos >= bytes.len() {
            return None;
        }
        let start = self.pos;
        while bytes
            .get(self.pos)
            .is_some_and(|b| !b.is_ascii_whitespace())
        {
            self.pos += 1;
        }
        self.last_line = self.line;
        // ASCII whitespace never occurs inside a multi-byte character, so both ends are char
        // boundaries and `get` always succeeds.
        Some(Token {
            text: self.text.get(start..self.pos).unwrap_or(""),
            line: self.line,
        })
    }

    /// An upper bound on the number of tokens left: each needs a byte and a separator.
    fn max_tokens_left(&self) -> usize {
        (self.text.len() - self.pos).div_ceil(2)
    }
}

struct Parser<'a> {
    lex: Lexer<'a>,
}

impl<'a> Parser<'a> {
    fn new(text: &'a str) -> Self {
        Parser {
            lex: Lexer::new(text),
        }
    }

    fn token(&mut self, what: &str) -> Result<Token<'a>> {
        self.lex.next_token().ok_or_else(|| Error::Parse {
            line: self.lex.last_line,
            token: String::new(),
            reason: format!("unexpected end of input: expected {what}"),
        })
    }

    fn integer(&mut self, what: &str) -> Result<(usize, Token<'a>)> {
        let tok = self.token(what)?;
        match tok.text.parse::<usize>() {
            Ok(x) => Ok((x, tok)),
            Err(_) => Err(tok.error(format!("expected {what} (a non-negative integer)"))),
        }
    }

    /// A count of items that each need at least `tokens_per_item` further tokens; refused when
    /// the input cannot hold them, so that it is safe to allocate for.
    fn count(&mut self, what: &str, tokens_per_item: usize) -> Result<(usize, Token<'a>)> {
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

    fn end(&mut self, after: &str) -> Result<()> {
        match self.lex.next_token() {
            Some(tok) => Err(tok.error(format!("unexpected input after {after}"))),
            None => Ok(()),
        }
    }

    fn model(mut self) -> Result<UaiModel> {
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
        let (m, _) = self.count("the number of functions", 3)?;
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
            for i in 0..size {
                let tok = self.token(&format!(
                    "entry {i} of function {k}'s table of {size} (the table is truncated)"
                ))?;
                values.push(potential(&tok, i, k)?);
            }
            let cards_k = scope.iter().map(|v| cards[v.index()]).collect();
            let f = Factor::new(scope.clone(), cards_k, values)
                .map_err(|e| len_tok.error(format!("function {k}: {e}")))?;
            factors.push(f);
        }
        self.end("the last table")?;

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

    fn evidence(mut self, cards: &[usize]) -> Result<Vec<(VarId, usize)>> {
        let mut tokens = 0usize;
        let mut probe = Lexer::new(self.lex.text);
        while probe.next_token().is_some() {
            tokens += 1;
        }
        if tokens == 0 {
            return Ok(Vec::new());
        }
        if tokens % 2 == 0 {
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
    use super::*;

    const GOOD: &str = "MARKOV\n2\n2 3\n2\n1 0\n2 1 0\n\n2\n0.5 2\n\n6\n1 2\n3 0\n5 6\n";

    /// The (line, token) of a parse error, panicking on anything else.
    fn at(result: Result<UaiModel>) -> (usize, String, String) {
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
    fn lexer_counts_lines_and_splits_on_any_ascii_whitespace() {
        let mut lex = Lexer::new("a\tb\r\n\n  c\x0cd\n");
        let got: Vec<(&str, usize)> = std::iter::from_fn(|| lex.next_token())
            .map(|t| (t.text, t.line))
            .collect();
        assert_eq!(got, vec![("a", 1), ("b", 1), ("c", 3), ("d", 3)]);
        assert_eq!(lex.last_line, 3);
        assert_eq!(Lexer::new("").next_token().map(|t| t.text), None);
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
