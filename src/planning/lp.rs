//! The approximate linear program of Guestrin, Koller & Parr (2001) over a factored MDP.
//!
//! With V(x) = Σ_i w_i h_i(x), the exact LP of an MDP becomes
//!
//! minimise Σ_x α(x) V(x) subject to V(x) ≥ R(x, a) + γ Σ_{x'} P(x' | x, a) V(x') ∀ x, a.
//!
//! The objective is Σ_i w_i Σ_x α(x) h_i(x), and because α is uniform or a point mass, the inner
//! sum is computed from h_i's scope alone. The constraints say 0 ≥ max_{x,a} Σ_k c_k(x, a) with
//! the functions c = {R_j} ∪ {−w_i h_i} ∪ {γ w_i g_i}, g_i the backprojection of h_i — each a
//! small table whose entries are linear in w. The exponentially many constraints are replaced by
//! running variable elimination over the state *and* action variables on these functions: when a
//! variable x_l is eliminated, the functions mentioning it are replaced by a new function
//! u_e(z) over the other variables Z of their scopes, with one new LP variable per entry of Z and
//! the constraints u_e(z) ≥ Σ_{f mentions x_l} f(z, x_l) for every value of x_l; the last
//! constraint is 0 ≥ Σ (the functions left with an empty scope). Every feasible point of this LP
//! gives weights feasible for the original one and vice versa, so both have the same optimum.
//! (Buckets holding only reward tables are maximised numerically, without LP variables.)
//!
//! The elimination order is the crate's greedy order ([`EliminationOrder::with_heuristic`]) on
//! the interaction graph of the functions' scopes; the LP has Σ_steps |Z| + #weights variables
//! and Σ_steps |Z|·|x_l| + 1 constraints — linear in the number of variables for a bounded
//! induced width, and never an enumeration of the joint state or action space.
//!
//! Measured on a 2-core machine (`examples/lp.rs`, single basis, min-fill): star n = 15 gives
//! 508 variables and 1,119 constraints (width 3), solved in 0.02 s; ring-of-rings with 6 rings
//! 1,103 variables and 2,605 constraints (width 4), 0.04 s. The pair basis on ring-of-rings with
//! 6 rings reaches width 10 (73,036 variables, 208,659 constraints), which the interior-point
//! solver does not finish in minutes.
//!
//! With the pair basis the time is the interior-point steps' KKT factorisations (93% of it in
//! clarabel's QDLDL on ring n = 9, by perf): ring n = 9 (8,374 variables, 22,845 constraints,
//! width 8) 17.5 s, ring n = 15 (18,274 / 50,385, width 8) 25.8 s, star-and-ring n = 9
//! (43,350 / 119,905, width 10) not done in 800 s. The `lp-faer` feature factors them with faer's
//! supernodal LDLᵀ ([`KKT_SOLVER`](super::KKT_SOLVER)): 4.3 s, 6.6 s and 75 s, the same
//! iterations and objectives (whole processes, alternating pairs, median of 3; one pair for
//! star-and-ring). Its dense fronts (the width-10 tables) then take two thirds of the time in
//! GEMM.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::state_basis::StateBasis;
use crate::basis::{Basis, backproject};
use crate::elimination::{EliminationOrder, OrderHeuristic, PlanOptions};
use crate::error::{Error, Result};
use crate::factor::{Factor, VarId};
use crate::graph::CoordinationGraph;
use crate::mdp::FactoredMdp;
use crate::memory::{MemoryCap, MemoryEstimate};
use crate::qfunction::LinearQFunction;

/// A linear program min c·x subject to A x ≤ b, every variable free, A stored by rows.
///
/// This is what [`FactoredLp`] and [`flat_lp`] build; it is public so the program can be
/// inspected or handed to another solver.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearProgram {
    objective: Vec<f64>,
    row_starts: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    rhs: Vec<f64>,
}

impl LinearProgram {
    fn new(num_variables: usize) -> Self {
        LinearProgram {
            objective: vec![0.0; num_variables],
            row_starts: vec![0],
            cols: Vec::new(),
            vals: Vec::new(),
            rhs: Vec::new(),
        }
    }

    /// Number of variables.
    pub fn num_variables(&self) -> usize {
        self.objective.len()
    }

    /// Number of constraints (rows of A).
    pub fn num_constraints(&self) -> usize {
        self.rhs.len()
    }

    /// Number of nonzero entries of A.
    pub fn num_nonzeros(&self) -> usize {
        self.vals.len()
    }

    /// The objective vector c.
    pub fn objective(&self) -> &[f64] {
        &self.objective
    }

    /// The right-hand side b.
    pub fn rhs(&self) -> &[f64] {
        &self.rhs
    }

    /// Row `r` of A: its column indices and values (empty past the last row).
    pub fn row(&self, r: usize) -> (&[usize], &[f64]) {
        match (self.row_starts.get(r), self.row_starts.get(r + 1)) {
            (Some(&s), Some(&e)) => (&self.cols[s..e], &self.vals[s..e]),
            _ => (&[], &[]),
        }
    }

    /// A in compressed sparse rows: row starts (one more than the rows), columns, values.
    pub fn csr(&self) -> (&[usize], &[usize], &[f64]) {
        (&self.row_starts, &self.cols, &self.vals)
    }

    /// c·x.
    ///
    /// # Errors
    /// [`Error::TableLength`] when `x` does not have one value per variable.
    pub fn objective_value(&self, x: &[f64]) -> Result<f64> {
        self.check_len(x)?;
        Ok(self.objective.iter().zip(x).map(|(c, x)| c * x).sum())
    }

    /// max_r (A x − b)_r: the largest constraint violation (≤ 0 when x is feasible).
    ///
    /// # Errors
    /// [`Error::TableLength`] when `x` does not have one value per variable.
    pub fn max_violation(&self, x: &[f64]) -> Result<f64> {
        self.check_len(x)?;
        Ok((0..self.num_constraints())
            .map(|r| {
                let (c, v) = self.row(r);
                c.iter().zip(v).map(|(&c, v)| v * x[c]).sum::<f64>() - self.rhs[r]
            })
            .fold(f64::NEG_INFINITY, f64::max))
    }

    fn check_len(&self, x: &[f64]) -> Result<()> {
        if x.len() != self.num_variables() {
            return Err(Error::TableLength {
                scope: Vec::new(),
                expected: self.num_variables(),
                got: x.len(),
            });
        }
        Ok(())
    }

    fn push_row(&mut self, acc: &mut RowAccumulator, rhs: f64) {
        for &c in &acc.touched {
            let v = acc.values[c];
            if v != 0.0 {
                self.cols.push(c);
                self.vals.push(v);
            }
            acc.values[c] = 0.0;
            acc.seen[c] = false;
        }
        acc.touched.clear();
        self.row_starts.push(self.cols.len());
        self.rhs.push(rhs);
    }
}

/// A dense scratch row that remembers which columns it touched.
struct RowAccumulator {
    values: Vec<f64>,
    seen: Vec<bool>,
    touched: Vec<usize>,
}

impl RowAccumulator {
    fn new(n: usize) -> Self {
        RowAccumulator {
            values: vec![0.0; n],
            seen: vec![false; n],
            touched: Vec::new(),
        }
    }

    #[inline]
    fn add(&mut self, col: usize, v: f64) {
        if !self.seen[col] {
            self.seen[col] = true;
            self.touched.push(col);
        }
        self.values[col] += v;
    }
}

/// The state-relevance weights α(x) of the LP objective Σ_x α(x) V(x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum StateRelevance {
    /// α uniform over the joint states (the default): each h_i contributes its mean.
    #[default]
    Uniform,
    /// α the model's initial-state distribution: each h_i contributes E[h_i(x_0)] (h_i(x_0)
    /// for a fixed initial state).
    InitialState,
}

/// Settings of the approximate LP.
///
/// Defaults: `relevance = Uniform`, `heuristic = MinFill`, `max_constraints = 2^22`
/// (4,194,304), `max_iterations = 200`, `tolerance = 1e-8`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct LpConfig {
    /// The state-relevance weights of the objective.
    pub relevance: StateRelevance,
    /// Heuristic for the elimination order over state and action variables.
    pub heuristic: OrderHeuristic,
    /// Largest number of constraints the LP may have; checked before anything is built. For
    /// [`flat_lp`], the cap on |S|·|A|.
    pub max_constraints: u64,
    /// Iteration limit of the interior-point solver.
    pub max_iterations: u32,
    /// Relative and absolute duality-gap and feasibility tolerance of the solver.
    pub tolerance: f64,
    /// Cap on the LP's predicted memory ([`LpConfig::memory_estimate`]), checked in
    /// [`FactoredLp::new`] once the LP's size is known and before its rows are allocated.
    pub memory_cap: MemoryCap,
}

crate::builder::builder_steps!(LpConfig {
    with_relevance => relevance: StateRelevance,
    with_heuristic => heuristic: OrderHeuristic,
    with_max_constraints => max_constraints: u64,
    with_max_iterations => max_iterations: u32,
    with_tolerance => tolerance: f64,
    with_memory_cap => memory_cap: MemoryCap,
});

impl Default for LpConfig {
    fn default() -> Self {
        LpConfig {
            relevance: StateRelevance::Uniform,
            heuristic: OrderHeuristic::MinFill,
            max_constraints: 1 << 22,
            max_iterations: 200,
            tolerance: 1e-8,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl LpConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a tolerance that is not in (0, 1), or a zero cap or
    /// iteration limit.
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(Error::InvalidConfig {
                field: "LpConfig.tolerance".into(),
                value: self.tolerance.to_string(),
                reason: "must be in (0, 1)".into(),
            });
        }
        if self.max_constraints == 0 || self.max_iterations == 0 {
            return Err(Error::InvalidConfig {
                field: "LpConfig.max_constraints / LpConfig.max_iterations".into(),
                value: format!("{} / {}", self.max_constraints, self.max_iterations),
                reason: "must be positive".into(),
            });
        }
        Ok(())
    }

    /// The predicted dominant allocations of an LP with `variables` variables, `constraints`
    /// rows and `nonzeros` coefficients: the program itself (an index and a value per nonzero,
    /// a start and a right-hand side per row, an objective entry per variable) times 16, for
    /// the interior-point solver's KKT system, its factorisation and the iterates. The factor
    /// is measured, not derived: SysAdmin ring n = 30,000 (1.32 M variables, 2.97 M
    /// constraints, 8.8 M nonzeros, a 199 MB program) peaked at 2.9 GB resident.
    pub fn memory_estimate(variables: u128, constraints: u128, nonzeros: u128) -> MemoryEstimate {
        let program = nonzeros
            .saturating_mul(16)
            .saturating_add(constraints.saturating_mul(16))
            .saturating_add(variables.saturating_mul(8));
        let mut need = MemoryEstimate::new("factored LP");
        need.add_bytes(program.saturating_mul(16));
        need
    }
}

/// How the solver's answer was accepted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum LpStatus {
    /// Solved to the configured tolerance.
    Optimal,
    /// Solved to the solver's reduced-accuracy tolerance only.
    AlmostOptimal,
}

/// The solution of an approximate LP.
#[derive(Clone, Debug, PartialEq)]
pub struct LpSolution {
    /// The basis weights w (one per feature of the [`StateBasis`]).
    pub weights: Vec<f64>,
    /// The optimal objective Σ_x α(x) V(x).
    pub objective: f64,
    /// LP variables (weights plus intermediate-function entries).
    pub num_variables: usize,
    /// LP constraints.
    pub num_constraints: usize,
    /// Nonzero constraint coefficients.
    pub num_nonzeros: usize,
    /// Induced width of the elimination order over state and action variables (0 for the flat
    /// LP).
    pub induced_width: usize,
    /// Seconds spent building the LP (backprojections, order, rows).
    pub build_seconds: f64,
    /// Seconds spent in the solver.
    pub solve_seconds: f64,
    /// How the solution was accepted.
    pub status: LpStatus,
    /// Solver iterations.
    pub iterations: u32,
}

/// A function of the constraint sum: a table over a few elimination variables whose entries
/// are linear in the LP variables.
struct LinFn {
    /// Elimination variables (state variables 0..m, agents m..m+k), in layout order.
    vars: Vec<usize>,
    /// Row-major strides over `vars`.
    strides: Vec<usize>,
    kind: FnKind,
}

enum FnKind {
    /// A constant table (a reward, or a maximised reward bucket).
    Constant(Vec<f64>),
    /// Entry e is Σ_q coefs[e·k + q] · x[first + q].
    Weighted {
        first: usize,
        k: usize,
        coefs: Vec<f64>,
    },
    /// Entry e is the LP variable x[first + e].
    Message { first: usize },
}

impl LinFn {
    fn new(vars: Vec<usize>, cards: &[usize], kind: FnKind) -> Self {
        let mut strides = vec![0; vars.len()];
        let mut s = 1;
        for (st, &v) in strides.iter_mut().zip(&vars).rev() {
            *st = s;
            s *= cards[v];
        }
        LinFn {
            vars,
            strides,
            kind,
        }
    }

    fn is_constant(&self) -> bool {
        matches!(self.kind, FnKind::Constant(_))
    }
}

/// One elimination step of the symbolic pass.
struct Step {
    var: usize,
    inputs: Vec<usize>,
    out: Vec<usize>,
    constant: bool,
}

/// The factored approximate LP of a model and a state basis, built and ready to solve.
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_state_basis};
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::planning::{FactoredLp, LpConfig, lp_q_function};
///
/// let sys = SysAdmin::new(Topology::Star { n: 5 }, SysAdminParams::default())?;
/// let mdp = sys.to_factored_mdp()?;
/// let basis = sysadmin_state_basis(&sys, &mdp, SysAdminBasis::Single)?;
/// let lp = FactoredLp::new(&mdp, &basis, &LpConfig::default())?;
/// let sol = lp.solve()?;
/// // V at the initial state: between 0 and the utopic n/(1−γ).
/// let v0 = basis.value(&sol.weights, mdp.initial_state().unwrap())?;
/// assert!(v0 > 0.0 && v0 < 5.0 / (1.0 - 0.95));
///
/// // Its greedy policy, by the max pass over the agents.
/// let q = lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default())?;
/// let mut ws = q.workspace();
/// q.greedy(&mut ws, mdp.initial_state().unwrap())?;
/// assert_eq!(ws.action().len(), 5);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct FactoredLp {
    program: LinearProgram,
    num_weights: usize,
    induced_width: usize,
    build_seconds: f64,
    config: LpConfig,
}

fn check_basis(mdp: &FactoredMdp, basis: &StateBasis) -> Result<()> {
    if basis.state_cards() != mdp.state_cards()
        || basis
            .blocks()
            .iter()
            .any(|b| b.owner().index() >= mdp.num_agents())
    {
        return Err(Error::InvalidConfig {
            field: "basis".into(),
            value: format!("{:?}", basis.state_cards()),
            reason: "the state basis was built for another model".into(),
        });
    }
    Ok(())
}

/// Σ_x α(x) h(x) for every feature of every block, in feature order.
fn relevance_weights(mdp: &FactoredMdp, basis: &StateBasis, relevance: StateRelevance) -> Vec<f64> {
    let initial = mdp.initial_distribution();
    basis
        .blocks()
        .iter()
        .flat_map(|b| {
            // P0(x_scope = e) for every entry e of the block's scope (initial distribution).
            let p0: Vec<f64> = match relevance {
                StateRelevance::Uniform => Vec::new(),
                StateRelevance::InitialState => {
                    let mut p = vec![0.0; b.tables().first().map_or(0, Vec::len)];
                    initial.for_each_scope_entry(b.scope(), b.cards(), |e, q| p[e] += q);
                    p
                }
            };
            b.tables().iter().map(move |t| match relevance {
                StateRelevance::Uniform => t.iter().sum::<f64>() / t.len() as f64,
                StateRelevance::InitialState => t.iter().zip(&p0).map(|(h, q)| h * q).sum(),
            })
        })
        .collect()
}

impl FactoredLp {
    /// Builds the factored LP of `mdp` over `basis`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid `config` or a basis of another model;
    /// [`Error::LpTooLarge`] (or [`Error::TableTooLarge`] from the order heuristic) when the LP
    /// would have more than `config.max_constraints` constraints — found before anything is
    /// allocated; [`Error::ResourceLimit`] when [`LpConfig::memory_estimate`] exceeds
    /// `config.memory_cap` (also before the rows are allocated); the errors of [`backproject`].
    ///
    /// # Complexity
    /// O(Σ_steps |Z ∪ x_l| · (inputs + features)) time and memory: linear in the number of
    /// variables for a bounded induced width, exponential in the width.
    pub fn new(mdp: &FactoredMdp, basis: &StateBasis, config: &LpConfig) -> Result<Self> {
        config.validate()?;
        check_basis(mdp, basis)?;
        let start = Instant::now();
        let m = mdp.num_state_vars();
        let cards: Vec<usize> = mdp
            .state_cards()
            .iter()
            .chain(mdp.action_counts())
            .copied()
            .collect();
        let gamma = mdp.discount();

        // The functions c(x, a): rewards, then −w h and γ w g per block.
        let mut fns: Vec<LinFn> = Vec::new();
        for r in mdp.rewards() {
            let vars = r
                .state_scope()
                .iter()
                .map(|v| v.index())
                .chain(r.agent_scope().iter().map(|a| m + a.index()))
                .collect();
            fns.push(LinFn::new(
                vars,
                &cards,
                FnKind::Constant(r.values().to_vec()),
            ));
        }
        let mut first = 0;
        for b in basis.blocks() {
            let k = b.num_features();
            let size = b.tables()[0].len();
            let mut coefs = vec![0.0; size * k];
            for (q, t) in b.tables().iter().enumerate() {
                for (e, &h) in t.iter().enumerate() {
                    coefs[e * k + q] = -h;
                }
            }
            let vars = b.scope().iter().map(|v| v.index()).collect();
            fns.push(LinFn::new(
                vars,
                &cards,
                FnKind::Weighted { first, k, coefs },
            ));
            let g = backproject(mdp, b.scope(), b.tables())?;
            let vars = g
                .state_scope
                .iter()
                .map(|v| v.index())
                .chain(g.agent_scope.iter().map(|a| m + a.index()))
                .collect();
            let coefs = g.values.iter().map(|v| gamma * v).collect();
            fns.push(LinFn::new(
                vars,
                &cards,
                FnKind::Weighted { first, k, coefs },
            ));
            first += k;
        }
        let num_weights = first;

        // An order over state and action variables from the interaction graph of the scopes.
        let factors = fns
            .iter()
            .filter(|f| !f.vars.is_empty())
            .map(|f| {
                let scope: Vec<VarId> = f.vars.iter().map(|&v| VarId::new(v)).collect();
                let fc: Vec<usize> = f.vars.iter().map(|&v| cards[v]).collect();
                let len = fc.iter().product();
                Factor::new(scope, fc, vec![0.0; len])
            })
            .collect::<Result<Vec<_>>>()?;
        let graph = CoordinationGraph::new(cards.clone(), factors)?;
        let order =
            EliminationOrder::with_heuristic(&graph, config.heuristic, config.max_constraints)?;

        let (steps, finals, num_vars) = symbolic(&fns, order.vars(), &cards, num_weights, config)?;

        let mut program = LinearProgram::new(num_vars);
        program.objective[..num_weights].copy_from_slice(&relevance_weights(
            mdp,
            basis,
            config.relevance,
        ));
        let mut acc = RowAccumulator::new(num_vars);
        let mut next_var = num_weights;
        for step in &steps {
            let f = emit_step(&fns, step, &cards, &mut program, &mut acc, &mut next_var);
            fns.push(f);
        }
        // 0 ≥ Σ of the scalar functions left.
        let mut rhs = 0.0;
        for &id in &finals {
            add_entry(&fns[id], 0, &mut acc, &mut rhs);
        }
        program.push_row(&mut acc, rhs);
        debug_assert_eq!(next_var, num_vars);
        Ok(FactoredLp {
            program,
            num_weights,
            induced_width: order.induced_width(),
            build_seconds: start.elapsed().as_secs_f64(),
            config: config.clone(),
        })
    }

    /// The LP (weights are variables `0..num_weights()`).
    pub fn program(&self) -> &LinearProgram {
        &self.program
    }

    /// Number of basis weights.
    pub fn num_weights(&self) -> usize {
        self.num_weights
    }

    /// Induced width of the elimination order over state and action variables.
    pub fn induced_width(&self) -> usize {
        self.induced_width
    }

    /// Solves the LP.
    ///
    /// # Errors
    /// [`Error::LpFailed`] when the solver reports infeasibility (a basis that cannot express
    /// a constant), unboundedness, its iteration limit or a numerical failure.
    pub fn solve(&self) -> Result<LpSolution> {
        let start = Instant::now();
        let raw = super::solver::solve(&self.program, &self.config)?;
        Ok(LpSolution {
            weights: raw.x[..self.num_weights].to_vec(),
            objective: raw.objective,
            num_variables: self.program.num_variables(),
            num_constraints: self.program.num_constraints(),
            num_nonzeros: self.program.num_nonzeros(),
            induced_width: self.induced_width,
            build_seconds: self.build_seconds,
            solve_seconds: start.elapsed().as_secs_f64(),
            status: raw.status,
            iterations: raw.iterations,
        })
    }
}

/// The bucket-elimination schedule over scopes only, with the LP size checked against the cap.
/// Returns the steps, the ids of the scalar functions left, and the number of LP variables.
fn symbolic(
    fns: &[LinFn],
    order: &[VarId],
    cards: &[usize],
    num_weights: usize,
    config: &LpConfig,
) -> Result<(Vec<Step>, Vec<usize>, usize)> {
    let mut pos = vec![0; cards.len()];
    for (p, v) in order.iter().enumerate() {
        pos[v.index()] = p;
    }
    let mut buckets: Vec<Vec<usize>> = vec![Vec::new(); order.len()];
    let mut finals = Vec::new();
    let mut scopes: Vec<Vec<usize>> = Vec::with_capacity(fns.len());
    let mut constant: Vec<bool> = Vec::with_capacity(fns.len());
    let place =
        |vars: &[usize], id: usize, buckets: &mut Vec<Vec<usize>>, finals: &mut Vec<usize>| {
            match vars.iter().map(|&v| pos[v]).min() {
                Some(p) => buckets[p].push(id),
                None => finals.push(id),
            }
        };
    for (id, f) in fns.iter().enumerate() {
        scopes.push(f.vars.clone());
        constant.push(f.is_constant());
        place(&f.vars, id, &mut buckets, &mut finals);
    }
    let mut variables = num_weights as u128;
    let mut constraints = 1u128;
    let mut nonzeros = 0u128;
    // Coefficients each function puts in a row: a weighted function its k weights, a message
    // its one variable, a constant none.
    let mut widths: Vec<u128> = fns
        .iter()
        .map(|f| match &f.kind {
            FnKind::Constant(_) => 0,
            FnKind::Weighted { k, .. } => *k as u128,
            FnKind::Message { .. } => 1,
        })
        .collect();
    let mut steps = Vec::new();
    for (p, v) in order.iter().enumerate() {
        let inputs = std::mem::take(&mut buckets[p]);
        if inputs.is_empty() {
            continue;
        }
        let var = v.index();
        let mut out: Vec<usize> = inputs
            .iter()
            .flat_map(|&i| scopes[i].iter().copied())
            .filter(|&u| u != var)
            .collect();
        out.sort_unstable();
        out.dedup();
        let is_const = inputs.iter().all(|&i| constant[i]);
        if !is_const {
            let size: u128 = out.iter().map(|&u| cards[u] as u128).product();
            variables += size;
            let rows = size * cards[var] as u128;
            constraints += rows;
            let width = inputs.iter().map(|&i| widths[i]).sum::<u128>() + 1;
            nonzeros = nonzeros.saturating_add(rows.saturating_mul(width));
            if constraints > config.max_constraints as u128 {
                return Err(Error::LpTooLarge {
                    variables,
                    constraints,
                    cap: config.max_constraints,
                });
            }
        }
        let id = scopes.len();
        place(&out, id, &mut buckets, &mut finals);
        scopes.push(out.clone());
        constant.push(is_const);
        widths.push(u128::from(!is_const));
        steps.push(Step {
            var,
            inputs,
            out,
            constant: is_const,
        });
    }
    config
        .memory_cap
        .check(&LpConfig::memory_estimate(variables, constraints, nonzeros))?;
    let num_vars = usize::try_from(variables).map_err(|_| Error::LpTooLarge {
        variables,
        constraints,
        cap: config.max_constraints,
    })?;
    Ok((steps, finals, num_vars))
}

/// Adds entry `e` of `f` to a row: LP coefficients into `acc`, constants (negated, moved to the
/// right-hand side) into `rhs`.
#[inline]
fn add_entry(f: &LinFn, e: usize, acc: &mut RowAccumulator, rhs: &mut f64) {
    match &f.kind {
        FnKind::Constant(t) => *rhs -= t[e],
        FnKind::Weighted { first, k, coefs } => {
            for (q, &c) in coefs[e * k..(e + 1) * k].iter().enumerate() {
                acc.add(first + q, c);
            }
        }
        FnKind::Message { first } => acc.add(first + e, 1.0),
    }
}

/// Runs one elimination step: emits u(z) ≥ Σ inputs(z, x_l) for every (z, x_l) (or maximises a
/// constant bucket) and returns the new function over z.
fn emit_step(
    fns: &[LinFn],
    step: &Step,
    cards: &[usize],
    program: &mut LinearProgram,
    acc: &mut RowAccumulator,
    next_var: &mut usize,
) -> LinFn {
    // The clique is (out..., var) with var fastest; each input's stride per clique position.
    let clique: Vec<usize> = step.out.iter().copied().chain([step.var]).collect();
    let clique_cards: Vec<usize> = clique.iter().map(|&v| cards[v]).collect();
    let strides: Vec<Vec<usize>> = step
        .inputs
        .iter()
        .map(|&i| {
            let f = &fns[i];
            clique
                .iter()
                .map(|v| {
                    f.vars
                        .iter()
                        .position(|u| u == v)
                        .map_or(0, |j| f.strides[j])
                })
                .collect()
        })
        .collect();
    let card_v = cards[step.var];
    let out_size: usize = clique_cards[..step.out.len()].iter().product();
    let mut entries = vec![0usize; step.inputs.len()];
    let mut constant_table = if step.constant {
        vec![f64::NEG_INFINITY; out_size]
    } else {
        Vec::new()
    };
    let first = *next_var;
    if !step.constant {
        *next_var += out_size;
    }
    crate::factor::for_each_assignment(&clique_cards, |flat, a| {
        for (e, s) in entries.iter_mut().zip(&strides) {
            *e = a.iter().zip(s).map(|(x, s)| x * s).sum();
        }
        let z = flat / card_v;
        let mut rhs = 0.0;
        for (&i, &e) in step.inputs.iter().zip(&entries) {
            add_entry(&fns[i], e, acc, &mut rhs);
        }
        if step.constant {
            // rhs holds −Σ constants.
            constant_table[z] = constant_table[z].max(-rhs);
        } else {
            acc.add(first + z, -1.0);
            program.push_row(acc, rhs);
        }
    });
    let kind = if step.constant {
        FnKind::Constant(constant_table)
    } else {
        FnKind::Message { first }
    };
    LinFn::new(step.out.clone(), cards, kind)
}

/// The same approximate LP written out flat: one constraint per (x, a) over the weights only.
/// A reference for small models.
///
/// # Errors
/// [`Error::InvalidConfig`] for an invalid `config` or a basis of another model;
/// [`Error::FlatSpaceTooLarge`] when |S|·|A| exceeds `config.max_constraints`; the errors of
/// [`backproject`].
///
/// # Complexity
/// O(|S|·|A|·#weights).
pub fn flat_lp(mdp: &FactoredMdp, basis: &StateBasis, config: &LpConfig) -> Result<LinearProgram> {
    config.validate()?;
    check_basis(mdp, basis)?;
    let states: u128 = mdp.state_cards().iter().map(|&c| c as u128).product();
    let actions: u128 = mdp.action_counts().iter().map(|&c| c as u128).product();
    if states.saturating_mul(actions) > config.max_constraints as u128 {
        return Err(Error::FlatSpaceTooLarge {
            states,
            joint_actions: actions,
            cap: config.max_constraints,
        });
    }
    let gamma = mdp.discount();
    let w = basis.num_features();
    let gs = basis
        .blocks()
        .iter()
        .map(|b| backproject(mdp, b.scope(), b.tables()))
        .collect::<Result<Vec<_>>>()?;
    let mut program = LinearProgram::new(w);
    program
        .objective
        .copy_from_slice(&relevance_weights(mdp, basis, config.relevance));
    let mut acc = RowAccumulator::new(w);
    let scope_cards = |g: &crate::basis::Backprojection| -> Vec<usize> {
        g.state_scope
            .iter()
            .map(|v| mdp.state_cards()[v.index()])
            .chain(g.agent_scope.iter().map(|a| mdp.action_counts()[a.index()]))
            .collect()
    };
    let g_strides: Vec<Vec<usize>> = gs
        .iter()
        .map(|g| crate::factor::row_major_strides(&scope_cards(g)))
        .collect();
    crate::factor::for_each_assignment(mdp.state_cards(), |_, x| {
        crate::factor::for_each_assignment(mdp.action_counts(), |_, a| {
            let mut first = 0;
            for ((b, g), st) in basis.blocks().iter().zip(&gs).zip(&g_strides) {
                let k = b.num_features();
                let e = b.entry(x);
                let ge: usize = g
                    .state_scope
                    .iter()
                    .map(|v| x[v.index()])
                    .chain(g.agent_scope.iter().map(|ag| a[ag.index()]))
                    .zip(st)
                    .map(|(x, s)| x * s)
                    .sum();
                for (q, t) in b.tables().iter().enumerate() {
                    acc.add(first + q, gamma * g.values[ge * k + q] - t[e]);
                }
                first += k;
            }
            let r: f64 = mdp.rewards().iter().map(|r| r.eval_unchecked(x, a)).sum();
            program.push_row(&mut acc, -r);
        });
    });
    Ok(program)
}

/// Builds and solves [`flat_lp`] with the same solver as [`FactoredLp::solve`].
///
/// # Errors
/// Those of [`flat_lp`] and [`FactoredLp::solve`].
pub fn solve_flat_lp(
    mdp: &FactoredMdp,
    basis: &StateBasis,
    config: &LpConfig,
) -> Result<LpSolution> {
    let start = Instant::now();
    let program = flat_lp(mdp, basis, config)?;
    let build_seconds = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let raw = super::solver::solve(&program, config)?;
    Ok(LpSolution {
        weights: raw.x,
        objective: raw.objective,
        num_variables: program.num_variables(),
        num_constraints: program.num_constraints(),
        num_nonzeros: program.num_nonzeros(),
        induced_width: 0,
        build_seconds,
        solve_seconds: start.elapsed().as_secs_f64(),
        status: raw.status,
        iterations: raw.iterations,
    })
}

/// The greedy policy of an LP value function as a linear Q-function:
/// Q(x, a) = R(x, a) + γ Σ_i w_i g_i(x, a), with g_i the backprojection of h_i.
///
/// Its [`Basis`] holds the model's local rewards (one feature each, weight 1) followed by one
/// backprojection block per state block (same names and owners, weights γ w). The −h(x) part of
/// the LP's constraint is omitted: it does not depend on the action.
///
/// # Errors
/// [`Error::InvalidConfig`] for a basis of another model; [`Error::TableLength`] for a
/// wrong number of weights; [`Error::InvalidEntry`] for a non-finite weight; the errors of
/// [`LinearQFunction::new`].
pub fn lp_q_function(
    mdp: &FactoredMdp,
    basis: &StateBasis,
    weights: &[f64],
    options: &PlanOptions,
) -> Result<LinearQFunction> {
    check_basis(mdp, basis)?;
    basis.check_weights(weights)?;
    let mut q_basis = Basis::for_mdp(mdp);
    q_basis.add_rewards(mdp)?;
    for b in basis.blocks() {
        q_basis.add_backprojection(b.name(), b.owner(), mdp, b.scope(), b.tables())?;
    }
    let gamma = mdp.discount();
    let all: Vec<f64> = std::iter::repeat_n(1.0, mdp.rewards().len())
        .chain(weights.iter().map(|w| gamma * w))
        .collect();
    let mut q = LinearQFunction::new(q_basis, options)?;
    q.set_weights(&all)?;
    Ok(q)
}
