//! The crate's one error type.
//!
//! Every fallible function returns [`Result<T>`]. Variants carry enough context (which factor,
//! which variable, which line) for the message alone to locate the problem.

/// Shorthand for `std::result::Result<T, coordinated_rl::Error>`.
pub type Result<T> = std::result::Result<T, Error>;

/// Everything that can go wrong in this crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    // ----- factors and graphs -----
    /// A variable was declared with cardinality 0.
    #[error("variable {var} has cardinality 0 (every variable needs at least one value)")]
    ZeroCardinality {
        /// Index of the offending variable.
        var: usize,
    },
    /// A variable's cardinality exceeds what table indexing supports.
    #[error("variable {var} has cardinality {card}, above the supported maximum {max}")]
    CardinalityTooLarge {
        /// Index of the offending variable.
        var: usize,
        /// Its declared cardinality.
        card: usize,
        /// The largest supported cardinality.
        max: usize,
    },
    /// A scope lists the same variable twice.
    #[error("scope {scope:?} lists variable {var} more than once")]
    DuplicateVariable {
        /// The variable listed twice.
        var: usize,
        /// The scope as given.
        scope: Vec<usize>,
    },
    /// Scope and cardinality lists of different lengths.
    #[error("a scope of {scope_len} variables was given {cards_len} cardinalities")]
    CardinalityCount {
        /// Length of the scope.
        scope_len: usize,
        /// Length of the cardinality list.
        cards_len: usize,
    },
    /// A table whose length is not the product of its scope's cardinalities.
    #[error("table has {got} entries but its scope {scope:?} needs {expected}")]
    TableLength {
        /// The factor's scope.
        scope: Vec<usize>,
        /// Product of the cardinalities.
        expected: usize,
        /// Entries supplied.
        got: usize,
    },
    /// A table entry that is NaN or +∞ (log-space tables allow −∞ only).
    #[error("table entry {entry} is {value} (entries must be finite or -inf)")]
    InvalidEntry {
        /// Flat index of the entry.
        entry: usize,
        /// The value found.
        value: f64,
    },
    /// A factor names a variable the graph does not have.
    #[error("factor {factor} uses variable {var}, but the graph has only {num_vars} variables")]
    UnknownVariable {
        /// Index of the factor.
        factor: usize,
        /// The unknown variable.
        var: usize,
        /// Number of variables in the graph.
        num_vars: usize,
    },
    /// A factor disagrees with the graph about a variable's cardinality.
    #[error("factor {factor} gives variable {var} cardinality {got}, the graph says {expected}")]
    ScopeMismatch {
        /// Index of the factor.
        factor: usize,
        /// The variable.
        var: usize,
        /// Cardinality in the graph.
        expected: usize,
        /// Cardinality in the factor.
        got: usize,
    },
    /// A value outside its variable's domain: entry `index` of `what` (a state, a joint
    /// action, an assignment, evidence, ...) is `value`, which is not below `cardinality`.
    /// Every domain check of the crate reports this ([`check_domain`]); an assignment of the
    /// wrong length is [`Error::ShapeMismatch`].
    #[error("{what}: entry {index} is {value}, outside its domain 0..{cardinality}")]
    InvalidAssignment {
        /// What held the value, e.g. "state", "joint action", "evidence".
        what: String,
        /// The position of the value (the variable, agent or scope position; 0 for a single
        /// value such as a flat index or a table row).
        index: usize,
        /// The value found.
        value: usize,
        /// The variable's cardinality (its domain is `0..cardinality`).
        cardinality: usize,
    },
    /// Input that is malformed in a way no other variant names (for example evidence giving
    /// one variable two values, or a policy's probabilities that are not a distribution).
    #[error("invalid input ({what}): {reason}")]
    InvalidInput {
        /// What the input was.
        what: String,
        /// What was wrong.
        reason: String,
    },
    /// A variable asked of a factor that is not in its scope.
    #[error("variable {var} is not in the factor's scope {scope:?}")]
    NotInScope {
        /// The variable.
        var: usize,
        /// The factor's scope.
        scope: Vec<usize>,
    },
    /// A factor index out of range.
    #[error("factor {factor} does not exist (the graph has {num_factors} factors)")]
    UnknownFactor {
        /// The index asked for.
        factor: usize,
        /// Number of factors.
        num_factors: usize,
    },

    // ----- elimination -----
    /// A user-given elimination order that is not a permutation of the variables.
    #[error("invalid elimination order: {reason}")]
    InvalidOrder {
        /// What was wrong.
        reason: String,
    },
    /// Elimination would create more table entries than the configured cap.
    #[error(
        "elimination would create at least {entries} table entries (induced width at least {width}), above the cap of {cap}"
    )]
    TableTooLarge {
        /// Entries the plan would need (a lower bound when the count overflowed or was cut short).
        entries: u128,
        /// The cap in force.
        cap: u64,
        /// Induced width reached when the cap was crossed.
        width: usize,
    },
    /// A workspace used with a plan other than the one that created it.
    #[error("workspace was created by a different elimination plan")]
    WorkspaceMismatch,
    /// An inverse temperature that is not a positive finite number.
    #[error("inverse temperature beta = {beta} must be positive and finite")]
    InvalidBeta {
        /// The value given.
        beta: f64,
    },
    /// Sampling from a model whose every assignment has zero probability.
    #[error("the model is infeasible: every assignment has -inf log-potential")]
    Infeasible,

    // ----- learning -----
    /// A linear system that could not be solved (singular or numerically singular matrix).
    #[error(
        "singular linear system: solution entry {k} is not finite (condition estimate {condition_estimate:e}); add a ridge term or check the basis for linear dependence"
    )]
    Singular {
        /// First non-finite entry of the solution.
        k: usize,
        /// max/min |pivot| of the LU factor.
        condition_estimate: f64,
    },

    // ----- file formats -----
    /// A malformed input file.
    #[error("parse error at line {line}, token {token:?}: {reason}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// The offending token (empty at end of input).
        token: String,
        /// What was expected.
        reason: String,
    },
    /// A finite log-value whose exponential, the potential a file would hold, is not a positive
    /// finite `f64` (it overflows to ∞ or underflows to 0).
    #[error(
        "factor {factor}, entry {entry}: log-value {value} cannot be written as a potential (its exponential is not a positive finite f64)"
    )]
    PotentialOutOfRange {
        /// Index of the factor.
        factor: usize,
        /// Flat index of the entry (row-major over the sorted scope).
        entry: usize,
        /// The log-value.
        value: f64,
    },

    // ----- models and environments -----
    /// A factored-MDP model that is structurally invalid (no state variables, a missing or
    /// duplicated transition table, a wrong initial state, ...).
    #[error("invalid factored MDP: {reason}")]
    InvalidModel {
        /// What was wrong.
        reason: String,
    },
    /// A model component refers to a state variable or agent that does not exist.
    #[error("{context} refers to {kind} {index}, but the model has only {count}")]
    UnknownModelIndex {
        /// Which component (e.g. "transition of state variable 3").
        context: String,
        /// "state variable" or "agent".
        kind: &'static str,
        /// The index used.
        index: usize,
        /// How many the model has.
        count: usize,
    },
    /// A transition table (CPT) whose shape is wrong: duplicated parents or a table length
    /// that does not match the parents' cardinalities.
    #[error("transition table of state variable {var}: {reason}")]
    InvalidCpt {
        /// Index of the next-state variable.
        var: usize,
        /// What was wrong.
        reason: String,
    },
    /// A CPT row that is not a probability distribution (negative or NaN entry, or a sum that
    /// differs from 1 by more than 1e-9).
    #[error("transition table of state variable {var}, row {row}: {reason}")]
    InvalidCptRow {
        /// Index of the next-state variable.
        var: usize,
        /// Row index (the parent assignment, row-major over the listed parents).
        row: usize,
        /// What was wrong.
        reason: String,
    },
    /// A local reward function whose scope or table is invalid.
    #[error("local reward {index}: {reason}")]
    InvalidReward {
        /// Position of the reward in the model.
        index: usize,
        /// What was wrong.
        reason: String,
    },
    /// An exact (flat) solution was asked for a model whose flat state-action space is above
    /// the configured cap.
    #[error(
        "flat state-action space has {} entries ({} states x {} joint actions), above the cap of {cap} entries; use a factored method instead (a Monte-Carlo evaluation, LSPI, the factored LP)",
        flat_product(*.states, *.joint_actions), count_text(*.states), count_text(*.joint_actions)
    )]
    FlatSpaceTooLarge {
        /// Number of flat states.
        states: u128,
        /// Number of joint actions.
        joint_actions: u128,
        /// The cap on states x joint actions.
        cap: u64,
    },
    /// An iterative solver stopped at its iteration limit before reaching its tolerance.
    #[error("no convergence after {iterations} iterations (error bound {bound:e})")]
    NotConverged {
        /// Iterations performed.
        iterations: usize,
        /// The error bound reached.
        bound: f64,
    },
    /// Reading or writing a serialised object failed.
    #[error("serialisation failed: {reason}")]
    Serialization {
        /// The underlying message.
        reason: String,
    },

    // ----- planning -----
    /// A linear program would exceed the configured size cap; nothing was allocated.
    #[error(
        "the linear program would have {variables} variables and {constraints} constraints, above the cap of {cap} constraints"
    )]
    LpTooLarge {
        /// LP variables it would need (weights plus intermediate-function entries).
        variables: u128,
        /// Constraints it would need (a lower bound when the count was cut short at the cap).
        constraints: u128,
        /// The cap on constraints in force.
        cap: u64,
    },
    // ----- configuration, resources, learning outcomes (shared by every layer) -----
    /// A configuration field (or function argument) with a value outside its domain.
    #[error("invalid configuration {field} = {value}: {reason}")]
    InvalidConfig {
        /// The field, qualified by its config type where it has one (e.g. `LspiConfig.ridge`).
        field: String,
        /// The value given, rendered.
        value: String,
        /// What the value must satisfy.
        reason: String,
    },
    /// A computation would need more of a resource (memory, table entries, threads, samples)
    /// than the cap in force; nothing was allocated.
    #[error("{what} would need {needed}, above the cap of {cap}")]
    ResourceLimit {
        /// What would be allocated (e.g. "LSTDQ matrix (bytes)").
        what: String,
        /// How much it would need.
        needed: u128,
        /// The cap in force.
        cap: u128,
    },
    /// An iterative learner produced a non-finite value (its step size or data made it diverge).
    #[error("{learner} diverged at {at}: {quantity} became {value}")]
    Diverged {
        /// The learner (e.g. "coordinated Q-learning").
        learner: &'static str,
        /// Where (e.g. "step 1234", "iteration 3").
        at: String,
        /// Which quantity (e.g. "TD error", "weight 17").
        quantity: String,
        /// The value it took.
        value: f64,
    },
    /// Two sources of the discount factor disagree (a config and the model it is used with).
    #[error("discount mismatch: {config_field} = {config} but the model's discount is {model}")]
    DiscountMismatch {
        /// The config field that holds the other value.
        config_field: &'static str,
        /// Its value.
        config: f64,
        /// The model's (or simulator's) discount.
        model: f64,
    },
    /// An object built for one model used with another whose shape differs (a Q-function for
    /// 6 agents with a 4-agent environment, a workspace of another Q-function, ...).
    #[error("{what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// What was compared (e.g. "number of agents").
        what: String,
        /// The value the object was built for.
        expected: String,
        /// The value found.
        got: String,
    },

    /// A saved file (a Q-function's JSON, ...) that cannot be read back: malformed, of another
    /// format version, or written for another structure.
    #[error("{what}: {reason}")]
    Format {
        /// Which kind of file.
        what: &'static str,
        /// What was wrong.
        reason: String,
    },
    /// A basis block (of a Q-function basis or an LP state basis) whose scope or tables are
    /// invalid: an unknown owner or variable, a repeated variable, an oversized scope.
    #[error("basis block {block}: {reason}")]
    InvalidBlock {
        /// The block's name (or the backprojection's scope).
        block: String,
        /// What was wrong.
        reason: String,
    },

    /// The LP solver did not return an optimal solution.
    #[error("the LP solver stopped after {iterations} iterations: {failure}")]
    LpFailed {
        /// Why it stopped.
        failure: LpFailure,
        /// Iterations performed.
        iterations: u32,
    },

    // ----- LSPI / LSTDQ -----
    /// A learner or solve that needs samples got none: an empty sample corpus, or an LSTDQ
    /// system that has accumulated no sample.
    #[error("{what} needs at least one sample, but got none")]
    EmptyCorpus {
        /// Who needed them (e.g. "lspi", "an LSTDQ solve").
        what: &'static str,
    },

    // ----- factor layout (declared vs stored scope order) -----
    /// Direct access to a factor's stored table, whose layout is row-major over the *sorted*
    /// scope, asked for a factor whose scope was declared in another order: the slice would be
    /// transposed relative to the declared layout, so it is refused.
    #[error(
        "factor {factor} was declared over {declared:?} but is stored over the sorted scope {sorted:?}; refill or read it in declared order (Workspace::set_factor_values, Workspace::copy_factor_values) or map entries with EliminationPlan::factor_layout"
    )]
    UnsortedScope {
        /// Index of the factor.
        factor: usize,
        /// Its scope in declared order.
        declared: Vec<usize>,
        /// Its scope in stored (sorted) order.
        sorted: Vec<usize>,
    },
    /// A serialised factor whose declared scope is not a permutation of its scope.
    #[error("declared scope {declared:?} is not a permutation of the factor's scope {scope:?}")]
    DeclaredScopeMismatch {
        /// The declared scope read.
        declared: Vec<usize>,
        /// The (sorted) scope read.
        scope: Vec<usize>,
    },
}

/// `x` as text, or "more than 2^128" for the saturated `u128::MAX`.
fn count_text(x: u128) -> String {
    if x == u128::MAX {
        "more than 2^128".to_string()
    } else {
        x.to_string()
    }
}

/// The crate's one domain check: `values` has one entry per entry of `cards` and each value
/// lies below its cardinality.
///
/// # Errors
/// [`Error::ShapeMismatch`] (naming `what`) when the lengths differ; else
/// [`Error::InvalidAssignment`] for the first value outside its domain.
///
/// # Examples
/// ```
/// use coordinated_rl::{Error, error::check_domain};
/// assert!(check_domain("state", &[0, 2], &[2, 3]).is_ok());
/// assert_eq!(
///     check_domain("state", &[0, 3], &[2, 3]),
///     Err(Error::InvalidAssignment { what: "state".into(), index: 1, value: 3, cardinality: 3 })
/// );
/// assert!(matches!(check_domain("state", &[0], &[2, 3]), Err(Error::ShapeMismatch { .. })));
/// ```
pub fn check_domain(what: &str, values: &[usize], cards: &[usize]) -> Result<()> {
    if values.len() != cards.len() {
        return Err(Error::ShapeMismatch {
            what: format!("number of values of {what}"),
            expected: cards.len().to_string(),
            got: values.len().to_string(),
        });
    }
    match values.iter().zip(cards).position(|(&v, &c)| v >= c) {
        Some(i) => Err(out_of_domain(what, i, values[i], cards[i])),
        None => Ok(()),
    }
}

/// [`Error::InvalidAssignment`] for entry `index` of `what` being `value`, outside
/// `0..cardinality`.
pub fn out_of_domain(what: &str, index: usize, value: usize, cardinality: usize) -> Error {
    Error::InvalidAssignment {
        what: what.to_string(),
        index,
        value,
        cardinality,
    }
}

/// `a · b` as text, or "more than 2^128" when the product (or a factor, saturated at
/// `u128::MAX`) does not fit in 128 bits.
fn flat_product(a: u128, b: u128) -> String {
    match a.checked_mul(b) {
        Some(p) if a != u128::MAX && b != u128::MAX => p.to_string(),
        _ => "more than 2^128".to_string(),
    }
}

/// Why an LP solve failed (see [`Error::LpFailed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LpFailure {
    /// No point satisfies the constraints (for the approximate LP: the basis cannot represent a
    /// function with V ≥ T V, typically because no combination of it is a constant).
    Infeasible,
    /// The objective decreases without bound.
    Unbounded,
    /// The iteration limit was reached first.
    IterationLimit,
    /// The time limit was reached first.
    TimeLimit,
    /// The solver hit a numerical difficulty or stopped making progress.
    Numerical,
}

impl std::fmt::Display for LpFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LpFailure::Infeasible => "the problem is infeasible",
            LpFailure::Unbounded => "the problem is unbounded",
            LpFailure::IterationLimit => "iteration limit reached",
            LpFailure::TimeLimit => "time limit reached",
            LpFailure::Numerical => "numerical difficulties",
        })
    }
}
