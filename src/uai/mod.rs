//! Reading and writing the UAI inference-competition format.
//!
//! Files: `lexer` (tokens and line numbers), `parser` (the model grammar), `writer` (models
//! back to text), `evidence` (evidence files and conditioning).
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
//! conditional distribution; it is read like a `MARKOV` potential and then validated
//! ([`UaiModel::parse`]): there is exactly one function per variable, each variable is the child
//! of exactly one function, every row (the child's entries for one parent assignment) sums to 1
//! within [`BAYES_ROW_TOLERANCE`], and the parent → child edges have no directed cycle.
//! [`UaiModel::parse_unchecked`] skips these checks (for tables that are potentials in all but
//! name).
//!
//! Each factor keeps the scope order of the file as its
//! [declared scope](crate::Factor::declared_scope), so a table refilled with
//! [`Workspace::set_factor_values`](crate::elimination::Workspace::set_factor_values) is laid
//! out exactly as in the file.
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
//! Every malformed input, whatever its bytes, gives [`Error::Parse`](crate::Error::Parse) with the line and the token
//! at fault; nothing panics. Declared counts are checked against the input that remains before
//! anything is allocated for them, and no table may exceed [`MAX_TABLE_ENTRIES`] entries, so a
//! short file cannot make the parser allocate much more than a few times its own size. Input is
//! read through [`read_capped`], which refuses a file (or an endless stream such as
//! `/dev/zero`) longer than a cap ([`DEFAULT_MAX_INPUT_BYTES`] unless told otherwise) instead of
//! reading it until memory runs out.
//!
//! # Evidence and elimination
//! [`UaiModel::condition`] reduces every factor on the evidence and gives each observed
//! variable cardinality 1, so elimination over the returned graph neither sums nor maximises over
//! it. [`Conditioned`] maps results back: value 0 of an observed variable stands for its observed
//! value, and its marginal is one-hot there.

mod evidence;
mod lexer;
mod parser;
mod writer;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::factor::{Factor, VarId};
use crate::graph::CoordinationGraph;

pub use evidence::{Conditioned, evidence_to_string, parse_evidence, parse_evidence_bytes};

/// Largest table a UAI function may declare: 2^28 entries (2 GiB of `f64`).
pub const MAX_TABLE_ENTRIES: usize = 1 << 28;

/// How far a `BAYES` CPT row may sum from 1 (absolute): 1e-5, loose enough for tables printed
/// with 6 significant digits (ten entries rounded to 6 decimals are off by at most 5e-6).
pub const BAYES_ROW_TOLERANCE: f64 = 1e-5;

/// The default cap of [`read_capped`] for model and evidence files: 1 GiB.
pub const DEFAULT_MAX_INPUT_BYTES: u64 = 1 << 30;

/// Reads all of `reader` into memory, refusing input longer than `max_bytes` bytes: at most
/// `max_bytes + 1` bytes are ever read, so an endless stream ends in an error, not an OOM.
///
/// # Errors
/// [`Error::ResourceLimit`](crate::Error::ResourceLimit) when the input is longer than
/// `max_bytes` (`needed` is then `max_bytes + 1`, a lower bound);
/// [`Error::Format`](crate::Error::Format) with the I/O error's message when reading fails.
///
/// # Examples
/// ```
/// use coordinated_rl::uai::read_capped;
/// assert_eq!(read_capped(&b"MARKOV 0 0"[..], 100)?.len(), 10);
/// assert!(read_capped(std::io::repeat(0), 1 << 10).is_err());
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
pub fn read_capped<R: std::io::Read>(reader: R, max_bytes: u64) -> Result<Vec<u8>> {
    use std::io::Read as _;
    let mut bytes = Vec::new();
    reader
        .take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| crate::Error::Format {
            what: "UAI input",
            reason: e.to_string(),
        })?;
    if bytes.len() as u64 > max_bytes {
        return Err(crate::Error::ResourceLimit {
            what: "UAI input (bytes)".into(),
            needed: u128::from(max_bytes) + 1,
            cap: u128::from(max_bytes),
        });
    }
    Ok(bytes)
}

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
    /// [`Error::Parse`](crate::Error::Parse) with the 1-based line and the offending token (empty at the end of the
    /// input) for any malformed file: a missing or non-numeric count, a cardinality of 0, a scope
    /// naming a variable that does not exist or naming one twice, a table whose declared size is
    /// not the product of its scope's cardinalities or exceeds [`MAX_TABLE_ENTRIES`], a negative,
    /// NaN, infinite or non-numeric entry, a truncated table, or input after the last table;
    /// for a `BAYES` file also a number of functions other than the number of variables, a
    /// variable that is the child of two functions, a row that does not sum to 1 within
    /// [`BAYES_ROW_TOLERANCE`], or a directed cycle (see the [module docs](self)).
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
        parser::Parser::new(text).model(true)
    }

    /// As [`UaiModel::parse`] without the `BAYES` checks (one CPT per variable, normalised
    /// rows, no cycle): a `BAYES` file is then read exactly like a `MARKOV` one.
    ///
    /// # Errors
    /// As [`UaiModel::parse`], but for the `BAYES` checks.
    pub fn parse_unchecked(text: &str) -> Result<UaiModel> {
        parser::Parser::new(text).model(false)
    }

    /// Parses a UAI model file given as bytes.
    ///
    /// # Errors
    /// As [`UaiModel::parse`], and [`Error::Parse`](crate::Error::Parse) naming the line and token of the first byte
    /// sequence that is not UTF-8.
    pub fn parse_bytes(bytes: &[u8]) -> Result<UaiModel> {
        UaiModel::parse(lexer::utf8(bytes)?)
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
    /// factor's stored scope is sorted; its [declared scope](Factor::declared_scope), like
    /// [`UaiModel::written_scope`], is the order in the file.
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
}

/// A small valid model shared by the unit tests of the submodules.
#[cfg(test)]
const GOOD: &str = "MARKOV\n2\n2 3\n2\n1 0\n2 1 0\n\n2\n0.5 2\n\n6\n1 2\n3 0\n5 6\n";
