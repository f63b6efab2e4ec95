//! TD sessions ([`TdSession`]): one sweep over the blocks per step of online TD learning
//! (coordinated Q-learning, SARSA, a user's own loop).
//!
//! A step at (x, a) → x' needs Q_w(x, a) and ‖φ(x, a)‖², max_a' Q_w(x', a') for the target,
//! the update w' = w + c φ(x, a) with c = α δ / max(1, ‖φ‖²), and the tables of Q_w'(x', ·)
//! for the next greedy action. Done naively that is three sweeps over every block (condition
//! x' with w, update, condition x' with w'), and the sweeps, not the arithmetic, are the cost.
//! Conditioning is linear in the weights, so
//! Q_w'(x', a') = Q_w(x', a') + c · φ(x, a) · φ(x', a'):
//! one sweep writes both tables of x' — with w, and with φ(x, a) in place of w — and once the
//! target has fixed c, their sum costs one pass over the small factor tables. The update of w
//! itself is deferred to the start of the next sweep, from the features of (x, a) the sweep
//! saved in one dense vector (one sequential pass instead of a second scattered read of the
//! tables). Q(x, a) and ‖φ(x, a)‖² are read from the tables of x (kept from the
//! previous step, with the tables of ‖φ(x, ·)‖²) by one lookup per factor.
//!
//! The results equal those of the three sweeps up to floating-point association (the tables
//! are sums of the same products in another order). Bases with custom or real blocks are not
//! swept: their sessions take the plain path of `LinearQFunction::max_value` and `lms_step`.
//!
//! The session types own what the sweep leaves between calls — the workspace holding the
//! tables of the current state, and the pending update — so that the order the sweep needs
//! (condition, look up Q(x, a), sweep, bootstrap, correct, apply) is the only one the types
//! allow, and the pending update is applied on every read of the weights and on drop.

use super::local_td::{LocalCredit, Sharing};
use super::program::StepKind;
use super::{LinearQFunction, LmsStep, QWorkspace, STATE_ONLY, SparseFeatures, ValueAndNorm};
use crate::basis::{Obs, QState, StateParts};
use crate::error::{Error, Result};

/// One tables block of a sweep: its weights `w`, where its φ is at the current (x, a) (`e`)
/// and its row of x' (`r`), offsets into the program's feature-major `values`.
struct SweptBlock<'v> {
    values: &'v [f64],
    w: &'v [f64],
    e: usize,
    r: usize,
}

impl SweptBlock<'_> {
    /// Runs the block with `k` features over `ae` action entries; the common shapes
    /// (`shape`, see [`sweep_shape`]) are compiled with fixed sizes, which unrolls the loops
    /// into registers. With a non-empty `local` (per-block sweeps) it also writes the block's
    /// own Q_b(x', ·) there and returns Q_b(x, a) and ‖φ_b(x, a)‖² in `cur`.
    #[inline(always)]
    // Separate slices, not a struct of them: bundling the three output tables measured 6%
    // more instructions per Q-learning step (callgrind, ring n = 500).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        shape: u8,
        k: usize,
        ae: usize,
        saved: &mut [f64],
        table: &mut [f64],
        phi: &mut [f64],
        norms: &mut [f64],
        local: &mut [f64],
        cur: &mut [f64; 2],
    ) {
        macro_rules! shapes {
            ($($k:literal),*) => {
                match shape {
                    $(
                        s if s == 3 * ($k - 1) => self.fixed::<$k, 1>(saved, table, phi, norms, local, cur),
                        s if s == 3 * ($k - 1) + 1 => self.fixed::<$k, 2>(saved, table, phi, norms, local, cur),
                        s if s == 3 * ($k - 1) + 2 => self.fixed::<$k, 4>(saved, table, phi, norms, local, cur),
                    )*
                    _ => self.any(k, ae, saved, table, phi, norms, local, cur),
                }
            };
        }
        shapes!(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn fixed<const K: usize, const A: usize>(
        &self,
        saved: &mut [f64],
        table: &mut [f64],
        phi: &mut [f64],
        norms: &mut [f64],
        local: &mut [f64],
        cur: &mut [f64; 2],
    ) {
        let (w, saved) = (&self.w[..K], &mut saved[..K]);
        let (table, phi, norms) = (&mut table[..A], &mut phi[..A], &mut norms[..A]);
        let current = &self.values[self.e..self.e + (K - 1) * A + 1];
        let rows = &self.values[self.r..self.r + (K + 1) * A];
        let (mut t, mut p) = ([0.0; A], [0.0; A]);
        let (mut v, mut nn) = (0.0, 0.0);
        for f in 0..K {
            let (wf, pf) = (w[f], current[f * A]);
            saved[f] = pf;
            v += wf * pf;
            nn += pf * pf;
            for a in 0..A {
                t[a] += wf * rows[f * A + a];
                p[a] += pf * rows[f * A + a];
            }
        }
        for a in 0..A {
            table[a] += t[a];
            phi[a] += p[a];
            norms[a] += rows[K * A + a];
        }
        if !local.is_empty() {
            local[..A].copy_from_slice(&t);
            *cur = [v, nn];
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn any(
        &self,
        k: usize,
        ae: usize,
        saved: &mut [f64],
        table: &mut [f64],
        phi: &mut [f64],
        norms: &mut [f64],
        local: &mut [f64],
        cur: &mut [f64; 2],
    ) {
        let (mut v, mut nn) = (0.0, 0.0);
        for (f, s) in saved[..k].iter_mut().enumerate() {
            *s = self.values[self.e + f * ae];
            v += self.w[f] * *s;
            nn += *s * *s;
        }
        let rows = &self.values[self.r..self.r + (k + 1) * ae];
        // Tiles of 8, 4, 2 and 1 action entries, feature by feature: each row is read in
        // order and a tile's sums stay in registers (an entry-outer loop strode through the
        // rows by `ae`: 59% of a Q-learning run on three-action models). Every entry still
        // sums f = 0, 1, … from 0.
        let mut lo = 0;
        while lo < ae {
            let (w, sv) = (&self.w[..k], &saved[..k]);
            let out = (&mut table[..], &mut phi[..], &mut norms[..], &mut local[..]);
            lo += match ae - lo {
                8.. => tile::<8>(w, sv, rows, k, ae, lo, out),
                4.. => tile::<4>(w, sv, rows, k, ae, lo, out),
                2.. => tile::<2>(w, sv, rows, k, ae, lo, out),
                _ => tile::<1>(w, sv, rows, k, ae, lo, out),
            };
        }
        if !local.is_empty() {
            *cur = [v, nn];
        }
    }
}

/// One tile of [`SweptBlock::any`]: action entries `lo .. lo + W` of a block with `k`
/// features over `ae` entries (`rows` feature-major, then the entries' ‖φ‖²); returns `W`.
#[inline(always)]
fn tile<const W: usize>(
    w: &[f64],
    saved: &[f64],
    rows: &[f64],
    k: usize,
    ae: usize,
    lo: usize,
    (table, phi, norms, local): (&mut [f64], &mut [f64], &mut [f64], &mut [f64]),
) -> usize {
    let (mut t, mut p) = ([0.0; W], [0.0; W]);
    for (f, (&wf, &sf)) in w.iter().zip(saved).enumerate() {
        let row = &rows[f * ae + lo..f * ae + lo + W];
        for j in 0..W {
            t[j] += wf * row[j];
            p[j] += sf * row[j];
        }
    }
    let nrow = &rows[k * ae + lo..k * ae + lo + W];
    for j in 0..W {
        table[lo + j] += t[j];
        phi[lo + j] += p[j];
        norms[lo + j] += nrow[j];
    }
    if !local.is_empty() {
        local[lo..lo + W].copy_from_slice(&t);
    }
    W
}

/// The code [`SweptBlock::run`] dispatches on: 3·(k − 1) + log₂|A| for k ∈ 1..=16 features
/// and |A| ∈ {1, 2, 4} action entries, `u8::MAX` (the generic loop) otherwise.
pub(super) fn sweep_shape(k: usize, ae: usize) -> u8 {
    let la = match ae {
        1 => 0,
        2 => 1,
        4 => 2,
        _ => return u8::MAX,
    };
    if (1..=16).contains(&k) {
        (3 * (k - 1) + la) as u8
    } else {
        u8::MAX
    }
}

impl LinearQFunction {
    /// Whether [`td_sweep`](Self::td_sweep) applies (no custom or real blocks).
    fn supports_td_sweep(&self) -> bool {
        self.program
            .steps
            .iter()
            .all(|s| !matches!(s.kind, StepKind::Custom | StepKind::Real))
    }

    /// Conditions `ws` on `state` for a TD step (the tables of Q(x, ·) and ‖φ(x, ·)‖², and
    /// each block's row of x): the start of an episode.
    ///
    /// # Errors
    /// [`crate::Error::InvalidAssignment`] (a value out of range) or
    /// [`crate::Error::ShapeMismatch`] (a wrong length) for an invalid state.
    fn td_restart(&self, ws: &mut QWorkspace, x: Obs<'_>) -> Result<()> {
        self.check_state(x)?;
        self.condition_impl(ws, x, true);
        for (r, st) in ws.rows.iter_mut().zip(&self.program.steps) {
            *r = self.program.row(st, x.d);
        }
        Ok(())
    }

    /// Q(x, a) and ‖φ(x, a)‖² for the state of the last restart or sweep (and the
    /// weights of its tables), by one lookup per factor.
    fn conditioned_value_and_norm(
        &self,
        ws: &QWorkspace,
        action: &[usize],
    ) -> Result<ValueAndNorm> {
        self.check_action(action)?;
        let (mut value, mut squared_norm) = (ws.constant, ws.norm_constant);
        let tables = ws.elim.sorted_factor_tables();
        let mut t = 0;
        for (g, group) in self.groups.iter().enumerate() {
            let width = group.agents.len();
            let idx: usize = self.group_terms[t..t + width]
                .iter()
                .map(|&(a, s)| action[a] * s)
                .sum();
            t += width;
            value += tables[self.norm_offsets[g] + idx];
            squared_norm += ws.norms[self.norm_offsets[g] + idx];
        }
        Ok(ValueAndNorm {
            value,
            squared_norm,
        })
    }

    /// The greedy joint action (left in `ws.action`) and value for the tables in `ws` (the
    /// max pass only).
    fn greedy_conditioned(&self, ws: &mut QWorkspace) -> Result<f64> {
        let v = self.plan.max(&mut ws.elim)?;
        ws.action.copy_from_slice(ws.elim.assignment());
        Ok(v + ws.constant)
    }

    /// max_a Q(x, a) for the tables in `ws` (the forward half of the max pass).
    fn max_value_conditioned(&self, ws: &mut QWorkspace) -> Result<f64> {
        Ok(self.plan.max_value(&mut ws.elim)? + ws.constant)
    }

    /// The sweep of a step (x, a) → x', where x is the state the tables in `ws` are of (the
    /// last restart's or sweep's), with nothing pending: records where each block's φ(x, a)
    /// is (from the row of x kept by the previous sweep), and writes the tables of x' —
    /// Q_w(x', ·) into the factors, φ(x, a) · φ(x', ·) and ‖φ(x', ·)‖² beside them.
    ///
    /// `action` and `next` must be valid (the caller checks them first).
    ///
    /// With `per_block`, each block's φ(x, a) · φ(x', ·) goes to its own slice of
    /// `ws.block_phi` instead of being summed into its factor's (the local update scales each
    /// block by its own step).
    fn td_sweep(&self, ws: &mut QWorkspace, action: &[usize], next: &[usize], per_block: bool) {
        let QWorkspace {
            elim,
            norms,
            phi_tables,
            entries,
            rows,
            saved_phi,
            block_phi,
            block_q,
            block_cur,
            ..
        } = ws;
        let tables = elim.sorted_factor_tables_mut();
        tables.fill(0.0);
        norms.fill(0.0);
        if per_block {
            block_phi.fill(0.0);
        } else {
            phi_tables.fill(0.0);
        }
        let (mut constant, mut phi_constant, mut norm_constant) = ([0.0], [0.0], [0.0]);
        let prog = &self.program;
        let weights = &self.weights;
        for &(k, out) in &self.sweep_order {
            let st = &prog.steps[k];
            let ae = st.action_entries;
            let (table, phi, norms) = if out == STATE_ONLY {
                (
                    &mut constant[..],
                    &mut phi_constant[..],
                    &mut norm_constant[..],
                )
            } else {
                let span = out..out + ae;
                (
                    &mut tables[span.clone()],
                    &mut phi_tables[span.clone()],
                    &mut norms[span],
                )
            };
            let o = self.block_phi_offsets[k];
            let (phi, local): (&mut [f64], &mut [f64]) = if per_block {
                (&mut block_phi[o..o + ae], &mut block_q[o..o + ae])
            } else {
                (phi, &mut [])
            };
            match st.kind {
                StepKind::Indicator => {
                    let e = st.weights + rows[k] + prog.entry(st, action);
                    entries[k] = e;
                    rows[k] = prog.row(st, next);
                    let r = st.weights + rows[k];
                    for (a, ((t, p), n)) in table.iter_mut().zip(&mut *phi).zip(norms).enumerate() {
                        *t += weights[r + a];
                        // φ(x, a) is the indicator of weight e; φ(x', a') of weight r + a'.
                        *p += if r + a == e { 1.0 } else { 0.0 };
                        *n += 1.0;
                    }
                    if per_block {
                        local.copy_from_slice(&weights[r..r + ae]);
                        block_cur[k] = [weights[e], 1.0];
                    }
                }
                StepKind::Tables => {
                    let e = st.values + rows[k] + prog.entry(st, action);
                    entries[k] = e;
                    rows[k] = prog.row(st, next);
                    let r = st.values + rows[k];
                    let saved = &mut saved_phi[st.weights..st.weights + st.k];
                    let block = SweptBlock {
                        values: &prog.values,
                        w: &weights[st.weights..st.weights + st.k],
                        e,
                        r,
                    };
                    block.run(
                        st.shape,
                        st.k,
                        ae,
                        saved,
                        table,
                        phi,
                        norms,
                        local,
                        &mut block_cur[k],
                    );
                }
                // Excluded by `supports_td_sweep`: sessions with custom or real blocks take
                // the plain path.
                StepKind::Custom | StepKind::Real => {}
            }
        }
        ws.constant = constant[0];
        ws.phi_constant = phi_constant[0];
        ws.norm_constant = norm_constant[0];
    }

    /// Turns the sweep's tables of x' into those of the updated weights w + `scale` · φ(x, a):
    /// Q(x', ·) += `scale` · φ(x, a) · φ(x', ·).
    fn td_correct(&self, ws: &mut QWorkspace, scale: f64) {
        let tables = ws.elim.sorted_factor_tables_mut();
        for (t, p) in tables.iter_mut().zip(&ws.phi_tables) {
            *t += scale * p;
        }
        ws.constant += scale * ws.phi_constant;
    }

    /// w += `pending` · φ of the last sweep's (x, a): one dense pass over the saved features
    /// of the tables blocks (0 elsewhere), then one weight per indicator block.
    fn apply_pending(&mut self, ws: &QWorkspace, pending: f64) {
        for (w, p) in self.weights.iter_mut().zip(&ws.saved_phi) {
            *w += pending * p;
        }
        for (st, &e) in self.program.steps.iter().zip(&ws.entries) {
            if st.kind == StepKind::Indicator {
                self.weights[e] += pending;
            }
        }
    }
}

/// A TD-learning session on a [`LinearQFunction`]: online TD updates (Q-learning, SARSA, or
/// any target of one's own) at the cost of about one pass over the blocks per step.
///
/// The session borrows the Q-function mutably and owns its workspace and the deferred update
/// of the last step. Learning runs in episodes: [`start`](Self::start) an episode at a
/// state, then, step by step, query the behaviour's action ([`TdEpisode::greedy`]), take a
/// transition ([`TdEpisode::step`]) and update Q(x, a) toward a target built from the next
/// state ([`TdStep::max_value`] for Q-learning, [`TdStep::value`] for SARSA) with
/// [`TdStep::update`]. The borrows make every call sequence valid: no step without an
/// episode, one update per step, no other use of the Q-function while the session lives.
///
/// The update of a step, w ← w + α δ φ(x, a) / max(1, ‖φ(x, a)‖²) with
/// δ = target − Q(x, a) (the normalised LMS step of [`LinearQFunction::lms_step`]), is
/// applied to the tables of x' at once and to the weights lazily, by the next step's sweep
/// (one pass over the blocks per step instead of three). Every read through
/// the session ([`weights`](Self::weights), [`q`](Self::q), the values of
/// episodes and steps) sees it, and [`finish`](Self::finish) or dropping the session —
/// also on an early return by `?` — applies it. The results equal those of a plain loop of
/// [`LinearQFunction::greedy`], [`LinearQFunction::max_value`] and
/// [`LinearQFunction::lms_step`] up to floating-point association.
///
/// A basis with custom or real blocks cannot be swept; its session takes that plain path,
/// with the same interface (see [`swept`](Self::swept)).
///
/// # Examples
/// Q-learning with a schedule of one's own on a two-state, one-agent chain: the agent's
/// action is the next state, and reaching state 1 pays 1.
/// ```
/// use coordinated_rl::basis::Basis;
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::mdp::{AgentId, StateVar};
/// use coordinated_rl::qfunction::{LinearQFunction, TdSession};
///
/// let agent = AgentId::new(0);
/// let mut basis = Basis::new(vec![2], vec![2])?;
/// basis.add_indicator("q", agent, vec![StateVar::new(0)], vec![agent])?;
/// let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
/// let discount = 0.5;
/// let mut session = TdSession::new(&mut q);
/// for episode in 0..50 {
///     let mut ep = session.start(&[episode % 2])?;
///     for t in 0..10 {
///         // Explore on even steps, act greedily on odd ones.
///         let action = if t % 2 == 0 { vec![(t / 2 + episode) % 2] } else {
///             ep.greedy()?;
///             ep.action().to_vec()
///         };
///         let next = action.clone();
///         let reward = if next[0] == 1 { 1.0 } else { 0.0 };
///         let mut step = ep.step(&action, &next)?;
///         let target = reward + discount * step.max_value()?;
///         step.update(target, 0.5)?;
///     }
/// }
/// // Q*(x, 1) = 1 / (1 − γ) = 2, Q*(x, 0) = γ · 2 = 1.
/// let w = session.weights().to_vec();
/// session.finish();
/// assert!(w.iter().zip([1.0, 2.0, 1.0, 2.0]).all(|(w, q)| (w - q).abs() < 1e-3), "{w:?}");
/// assert_eq!(q.weights(), &w[..]);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Debug)]
pub struct TdSession<'q> {
    q: &'q mut LinearQFunction,
    ws: QWorkspace,
    /// Whether steps run as one sweep over the blocks (no custom or real blocks).
    swept: bool,
    /// Swept path: the scale c of the deferred update w += c · φ(x, a) of the last step's
    /// (x, a), whose features the workspace saved; 0 when nothing is pending.
    pending: f64,
    /// Plain path: the state the episode is at, the state before the last step, and the
    /// last step's action.
    state: StateParts,
    previous: StateParts,
    action: Vec<usize>,
    /// Updates applied so far.
    updates: u64,
    /// The buffers of local updates ([`with_local_credit`](Self::with_local_credit)).
    local: Option<Box<LocalState>>,
}

/// What a session keeps for [`TdStep::update_local`]: the sharing of the blocks, per-block and
/// per-agent buffers, the pending per-block steps, and the plain path's features.
#[derive(Debug)]
struct LocalState {
    sharing: Sharing,
    block_cur: Vec<f64>,
    block_norm: Vec<f64>,
    block_next: Vec<f64>,
    block_scale: Vec<f64>,
    q_cur: Vec<f64>,
    q_next: Vec<f64>,
    nu: Vec<f64>,
    delta: Vec<f64>,
    /// Swept path: `block_scale` waits to be applied to the weights.
    pending: bool,
    feature_block: Vec<usize>,
    phi: SparseFeatures,
    next_phi: SparseFeatures,
    a_star: Vec<usize>,
}

/// The outcome of one [`TdStep::update_local`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalTdUpdate {
    /// Σ_j δ_j² over the agents.
    pub squared_errors: f64,
    /// Q(x, a) before the update (the sum of the agents' Q_j).
    pub value: f64,
}

impl<'q> TdSession<'q> {
    /// A session on `q`, starting from its current weights.
    pub fn new(q: &'q mut LinearQFunction) -> Self {
        let ws = q.workspace();
        let swept = q.supports_td_sweep();
        TdSession {
            ws,
            swept,
            pending: 0.0,
            state: StateParts::default(),
            previous: StateParts::default(),
            action: Vec::new(),
            updates: 0,
            q,
            local: None,
        }
    }

    /// A session whose steps can also take local (per-agent) updates,
    /// [`TdStep::update_local`], with the blocks shared among agents as `credit` says. Team
    /// updates ([`TdStep::update`]) work as in [`new`](Self::new).
    pub fn with_local_credit(q: &'q mut LinearQFunction, credit: LocalCredit) -> Self {
        let blocks = q.basis.blocks().len();
        let n = q.basis.action_counts().len();
        let local = LocalState {
            sharing: Sharing::new(q, credit),
            block_cur: vec![0.0; blocks],
            block_norm: vec![0.0; blocks],
            block_next: vec![0.0; blocks],
            block_scale: vec![0.0; blocks],
            q_cur: vec![0.0; n],
            q_next: vec![0.0; n],
            nu: vec![0.0; n],
            delta: vec![0.0; n],
            pending: false,
            feature_block: q.feature_blocks(),
            phi: SparseFeatures::default(),
            next_phi: SparseFeatures::default(),
            a_star: vec![0; n],
        };
        let mut s = TdSession::new(q);
        s.local = Some(Box::new(local));
        s
    }

    /// The sharing of local updates, if the session takes them.
    pub fn local_credit(&self) -> Option<LocalCredit> {
        self.local.as_ref().map(|l| l.sharing.credit)
    }

    /// Every agent's TD error δ_j of the last [`TdStep::update_local`] (empty for a session
    /// without local credit).
    pub fn local_errors(&self) -> &[f64] {
        self.local.as_ref().map_or(&[], |l| &l.delta)
    }

    /// Starts an episode at `state` (ending the previous one).
    ///
    /// # Errors
    /// [`crate::Error::InvalidAssignment`] (a value out of range) or
    /// [`crate::Error::ShapeMismatch`] (a wrong length) for a state that does not fit the
    /// Q-function.
    ///
    /// # Complexity
    /// One conditioning of `state`: O(Σ blocks × actions of their scope).
    pub fn start<S: QState + ?Sized>(&mut self, state: &S) -> Result<TdEpisode<'_, 'q>> {
        let x = Obs::of(state);
        if self.swept {
            self.flush();
            self.q.td_restart(&mut self.ws, x)?;
        } else {
            self.q.check_state(x)?;
            self.state.set(x);
        }
        Ok(TdEpisode { session: self })
    }

    /// Whether steps run as one sweep over the blocks (the fast path); `false` for a basis
    /// with custom or real blocks, whose steps take the plain path of
    /// [`LinearQFunction::max_value`] and [`LinearQFunction::lms_step`].
    pub fn swept(&self) -> bool {
        self.swept
    }

    /// Updates applied so far (steps whose [`TdStep::update`] or [`TdStep::update_local`]
    /// succeeded).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The weights, with every update so far applied.
    pub fn weights(&mut self) -> &[f64] {
        self.q().weights()
    }

    /// The Q-function, with every update so far applied.
    pub fn q(&mut self) -> &LinearQFunction {
        self.flush();
        self.q
    }

    /// Ends the session, applying the pending update (as dropping it does).
    pub fn finish(self) {}

    /// Applies the pending update. The tables in the workspace stay valid: they already
    /// include it.
    fn flush(&mut self) {
        if self.pending != 0.0 {
            self.q.apply_pending(&self.ws, self.pending);
            self.pending = 0.0;
        }
        if let Some(l) = self.local.as_mut()
            && l.pending
        {
            self.q.apply_pending_blocks(&self.ws, &l.block_scale);
            l.pending = false;
        }
    }
}

impl Drop for TdSession<'_> {
    fn drop(&mut self) {
        self.flush();
    }
}

/// An episode of a [`TdSession`], at a state: the one it started at, then the next state of
/// each [`step`](Self::step).
#[derive(Debug)]
pub struct TdEpisode<'s, 'q> {
    session: &'s mut TdSession<'q>,
}

impl<'q> TdEpisode<'_, 'q> {
    /// The greedy joint action at the current state under the current weights, left in
    /// [`action`](Self::action), and its value max_a Q(x, a). Ties break towards lower
    /// actions.
    ///
    /// # Errors
    /// Errors of the max pass.
    ///
    /// # Complexity
    /// One max pass (the state is already conditioned on the swept path).
    pub fn greedy(&mut self) -> Result<f64> {
        let s = &mut *self.session;
        if s.swept {
            s.q.greedy_conditioned(&mut s.ws)
        } else {
            s.q.greedy(&mut s.ws, &s.state)
        }
    }

    /// The joint action found by the last [`greedy`](Self::greedy) (or by
    /// [`TdStep::greedy`]) of this session.
    pub fn action(&self) -> &[usize] {
        self.session.ws.action()
    }

    /// max_a Q(x, a) at the current state under the current weights, without the maximiser.
    ///
    /// # Errors
    /// Errors of the max pass.
    pub fn max_value(&mut self) -> Result<f64> {
        let s = &mut *self.session;
        if s.swept {
            s.q.max_value_conditioned(&mut s.ws)
        } else {
            s.q.max_value(&mut s.ws, &s.state)
        }
    }

    /// Q(x, a) and ‖φ(x, a)‖² at the current state under the current weights.
    ///
    /// # Errors
    /// [`crate::Error::InvalidAssignment`] (a value out of range) or
    /// [`crate::Error::ShapeMismatch`] (a wrong length) for an invalid joint action.
    pub fn value(&mut self, action: &[usize]) -> Result<ValueAndNorm> {
        let s = &mut *self.session;
        if s.swept {
            s.q.conditioned_value_and_norm(&s.ws, action)
        } else {
            s.q.value_and_norm(&mut s.ws, &s.state, action)
        }
    }

    /// The weights, with every update so far applied.
    pub fn weights(&mut self) -> &[f64] {
        self.session.weights()
    }

    /// The Q-function, with every update so far applied.
    pub fn q(&mut self) -> &LinearQFunction {
        self.session.q()
    }

    /// The transition (x, `action`) → `next` from the current state x: moves the episode to
    /// `next` and returns the step, whose [`update`](TdStep::update) moves Q(x, `action`)
    /// toward a target. A step dropped without an update changes no weight.
    ///
    /// # Errors
    /// [`crate::Error::InvalidAssignment`] (a value out of range) or
    /// [`crate::Error::ShapeMismatch`] (a wrong length) for an invalid joint action or next state;
    /// the episode is then unchanged.
    ///
    /// # Complexity
    /// On the swept path, one pass over the blocks writing the tables of `next`; on the plain
    /// path, one pass computing Q(x, a) and ‖φ(x, a)‖².
    pub fn step<'e, S: QState + ?Sized>(
        &'e mut self,
        action: &[usize],
        next: &S,
    ) -> Result<TdStep<'e, 'q>> {
        let x = Obs::of(next);
        let next = x.d;
        let s = &mut *self.session;
        s.q.check_action(action)?;
        s.q.check_state(x)?;
        let current = if s.swept {
            // From the tables of x, before the sweep replaces them with those of x'.
            let current = s.q.conditioned_value_and_norm(&s.ws, action)?;
            s.flush();
            s.q.td_sweep(&mut s.ws, action, next, s.local.is_some());
            current
        } else {
            let current = s.q.value_and_norm(&mut s.ws, &s.state, action)?;
            std::mem::swap(&mut s.previous, &mut s.state);
            s.state.set(x);
            s.action.clear();
            s.action.extend_from_slice(action);
            current
        };
        Ok(TdStep {
            session: s,
            current,
        })
    }
}

/// A transition (x, a) → x' of a [`TdEpisode`] whose update is still to be decided: the
/// values of x' it offers are under the weights before the update.
#[derive(Debug)]
pub struct TdStep<'e, 'q> {
    session: &'e mut TdSession<'q>,
    current: ValueAndNorm,
}

impl TdStep<'_, '_> {
    /// Q(x, a) and ‖φ(x, a)‖² before the update.
    pub fn current(&self) -> ValueAndNorm {
        self.current
    }

    /// max_a' Q(x', a') (the Q-learning target's bootstrap).
    ///
    /// # Errors
    /// Errors of the max pass.
    ///
    /// # Complexity
    /// The forward half of a max pass.
    pub fn max_value(&mut self) -> Result<f64> {
        let s = &mut *self.session;
        if s.swept {
            s.q.max_value_conditioned(&mut s.ws)
        } else {
            s.q.max_value(&mut s.ws, &s.state)
        }
    }

    /// The greedy joint action at x' (left in [`TdEpisode::action`] and
    /// [`action`](Self::action)) and its value: the next action of SARSA's greedy
    /// behaviour.
    ///
    /// # Errors
    /// Errors of the max pass.
    pub fn greedy(&mut self) -> Result<f64> {
        let s = &mut *self.session;
        if s.swept {
            s.q.greedy_conditioned(&mut s.ws)
        } else {
            s.q.greedy(&mut s.ws, &s.state)
        }
    }

    /// The joint action found by the last greedy query of this session.
    pub fn action(&self) -> &[usize] {
        self.session.ws.action()
    }

    /// Q(x', a') and ‖φ(x', a')‖² (SARSA's bootstrap, for the next action a').
    ///
    /// # Errors
    /// [`crate::Error::InvalidAssignment`] (a value out of range) or
    /// [`crate::Error::ShapeMismatch`] (a wrong length) for an invalid joint action.
    pub fn value(&mut self, next_action: &[usize]) -> Result<ValueAndNorm> {
        let s = &mut *self.session;
        if s.swept {
            s.q.conditioned_value_and_norm(&s.ws, next_action)
        } else {
            s.q.value_and_norm(&mut s.ws, &s.state, next_action)
        }
    }

    /// The normalised LMS step of Q(x, a) toward `target`: δ = target − Q(x, a), then
    /// w ← w + `step_size` · δ · φ(x, a) / max(1, ‖φ(x, a)‖²).
    ///
    /// # Errors
    /// [`crate::Error::InvalidConfig`] for a `step_size` that is negative or not finite;
    /// [`crate::Error::Diverged`] when δ or the step is not finite (a non-finite target, or
    /// diverged weights). On an error no weight changes.
    pub fn update(self, target: f64, step_size: f64) -> Result<LmsStep> {
        let s = self.session;
        if !(step_size.is_finite() && step_size >= 0.0) {
            return Err(Error::InvalidConfig {
                field: "step_size".into(),
                value: step_size.to_string(),
                reason: "must be finite and at least 0".into(),
            });
        }
        let delta = target - self.current.value;
        let scale = step_size * delta / self.current.squared_norm.max(1.0);
        if !scale.is_finite() {
            let (quantity, value) = if delta.is_finite() {
                ("TD step δ·α/max(1, ‖φ‖²)", scale)
            } else {
                ("TD error δ", delta)
            };
            return Err(Error::Diverged {
                learner: "TD session",
                at: format!("update {}", s.updates + 1),
                quantity: format!(
                    "{quantity} (target {target}, Q(x, a) = {})",
                    self.current.value
                ),
                value,
            });
        }
        if s.swept {
            match s.local.as_mut() {
                // The per-block sweep left no factor-wise φ(x, a) · φ(x', ·): every block
                // takes the same step.
                Some(l) => {
                    l.block_scale.fill(scale);
                    s.q.td_correct_blocks(&mut s.ws, &l.block_scale);
                    l.pending = true;
                }
                None => {
                    s.q.td_correct(&mut s.ws, scale);
                    s.pending = scale;
                }
            }
        } else {
            s.q.add_features(&mut s.ws, &s.previous, &s.action, scale)?;
        }
        s.updates += 1;
        Ok(LmsStep {
            delta,
            squared_norm: self.current.squared_norm,
        })
    }

    /// The local TD update of this step (see `qfunction::local_td` for the rule): agent j's
    /// error δ_j = `rewards[j]` + `discount` · Q_j(x', a*) − Q_j(x, a), with a* the joint
    /// greedy action at x' under the weights before the update (0 in place of Q_j(x', a*)
    /// when `bootstrap` is false, for a terminal x'), and every block moves by the mean of
    /// the normalised errors of the agents it serves, times `step_size`. The session must come
    /// from [`TdSession::with_local_credit`]. Afterwards [`TdStep::action`] is a* (when
    /// bootstrapping) and [`TdSession::local_errors`] holds the errors.
    ///
    /// # Errors
    /// [`crate::Error::InvalidConfig`] for a session without local credit, a `step_size` that
    /// is negative or not finite, or a discount outside [0, 1); [`crate::Error::ShapeMismatch`]
    /// for `rewards` not one per agent; [`crate::Error::Diverged`] when an error or a step is
    /// not finite (no weight changes then); errors of the max pass.
    ///
    /// # Complexity
    /// On the swept path a max pass at x' and O(blocks · features + Σ blocks' action entries)
    /// besides the step's sweep; no allocation.
    pub fn update_local(
        self,
        rewards: &[f64],
        discount: f64,
        bootstrap: bool,
        step_size: f64,
    ) -> Result<LocalTdUpdate> {
        let s = self.session;
        let value = self.current.value;
        if !(step_size.is_finite() && step_size >= 0.0) {
            return Err(Error::InvalidConfig {
                field: "step_size".into(),
                value: step_size.to_string(),
                reason: "must be finite and at least 0".into(),
            });
        }
        if !(0.0..1.0).contains(&discount) {
            return Err(Error::InvalidConfig {
                field: "discount".into(),
                value: discount.to_string(),
                reason: "must lie in [0, 1)".into(),
            });
        }
        let n = s.q.basis.action_counts().len();
        if rewards.len() != n {
            return Err(Error::ShapeMismatch {
                what: "rewards of a local TD update (one per agent)".into(),
                expected: n.to_string(),
                got: rewards.len().to_string(),
            });
        }
        let Some(l) = s.local.as_deref_mut() else {
            return Err(Error::InvalidConfig {
                field: "TdSession".into(),
                value: "TdSession::new".into(),
                reason: "local updates need a session from TdSession::with_local_credit".into(),
            });
        };
        if s.swept {
            for (k, c) in s.ws.block_cur.iter().enumerate() {
                l.block_cur[k] = c[0];
                l.block_norm[k] = c[1];
            }
            if bootstrap {
                s.q.greedy_conditioned(&mut s.ws)?;
                s.q.block_values_next(&s.ws, &s.ws.action, &mut l.block_next);
            } else {
                l.block_next.fill(0.0);
            }
        } else {
            // x = the state before the step, x' = the current one.
            let fb = &l.feature_block;
            s.q.features_into(&mut s.ws, &s.previous, &s.action, &mut l.phi)?;
            l.block_cur.fill(0.0);
            l.block_norm.fill(0.0);
            for (&i, &v) in l.phi.indices.iter().zip(&l.phi.values) {
                l.block_cur[fb[i]] += s.q.weights[i] * v;
                l.block_norm[fb[i]] += v * v;
            }
            l.block_next.fill(0.0);
            if bootstrap {
                s.q.greedy(&mut s.ws, &s.state)?;
                l.a_star.copy_from_slice(&s.ws.action);
                s.q.features_into(&mut s.ws, &s.state, &l.a_star, &mut l.next_phi)?;
                for (&i, &v) in l.next_phi.indices.iter().zip(&l.next_phi.values) {
                    l.block_next[fb[i]] += s.q.weights[i] * v;
                }
            }
        }
        l.sharing.to_agents(
            [&l.block_cur, &l.block_next, &l.block_norm],
            [&mut l.q_cur, &mut l.q_next, &mut l.nu],
        );
        for (j, d) in l.delta.iter_mut().enumerate() {
            *d = rewards[j] + discount * l.q_next[j] - l.q_cur[j];
        }
        let update = s.updates + 1;
        let diverged = |quantity: String, value: f64| Error::Diverged {
            learner: "TD session",
            at: format!("update {update}"),
            quantity,
            value,
        };
        if let Some(j) = l.delta.iter().position(|d| !d.is_finite()) {
            return Err(diverged(
                format!("local TD error of agent {j} (reward {})", rewards[j]),
                l.delta[j],
            ));
        }
        l.sharing
            .block_scales(step_size, &l.delta, &l.nu, &mut l.block_scale);
        if let Some(b) = l.block_scale.iter().position(|c| !c.is_finite()) {
            return Err(diverged(
                format!("local TD step of block {b}"),
                l.block_scale[b],
            ));
        }
        if s.swept {
            s.q.td_correct_blocks(&mut s.ws, &l.block_scale);
            l.pending = true;
        } else {
            let fb = &l.feature_block;
            for (&i, &v) in l.phi.indices.iter().zip(&l.phi.values) {
                s.q.weights[i] += l.block_scale[fb[i]] * v;
            }
        }
        s.updates += 1;
        Ok(LocalTdUpdate {
            squared_errors: l.delta.iter().map(|d| d * d).sum(),
            value,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::Basis;
    use crate::elimination::PlanOptions;
    use crate::graph::FactorId;
    use crate::mdp::{AgentId, StateVar};
    use crate::qfunction::SparseFeatures;

    fn q() -> LinearQFunction {
        let (a0, a1, a2) = (AgentId::new(0), AgentId::new(1), AgentId::new(2));
        let (s0, s1) = (StateVar::new(0), StateVar::new(1));
        let mut basis = Basis::new(vec![3, 2], vec![2, 3, 2]).unwrap();
        let tables: Vec<f64> = (0..6 * 6 * 2)
            .map(|i| ((i * 7) % 11) as f64 * 0.1)
            .collect();
        let small: Vec<f64> = (0..3 * 3 * 3).map(|i| ((i * 5) % 7) as f64 * 0.2).collect();
        basis
            .add_indicator("ind", a0, vec![s0], vec![a0, a1])
            .unwrap()
            .add_tables("tab", a2, vec![s1, s0], vec![a1, a2], 2, tables)
            .unwrap()
            .add_tables("small", a1, vec![s0], vec![a1], 3, small)
            .unwrap()
            .add_constant("c", a0)
            .unwrap()
            .add_indicator("si", a2, vec![s0], vec![])
            .unwrap();
        let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        let w: Vec<f64> = (0..q.num_features())
            .map(|i| ((i * 13) % 7) as f64 * 0.3 - 1.0)
            .collect();
        q.set_weights(&w).unwrap();
        q
    }

    /// Three steps of sweeps, corrections and deferred updates against plain conditioning
    /// and updates.
    #[test]
    fn sweeps_match_conditioning_and_updates() {
        let mut swept = q();
        let mut plain = swept.clone();
        assert!(swept.supports_td_sweep());
        let (mut ws, mut pws) = (swept.workspace(), plain.workspace());
        let path: [([usize; 2], [usize; 3]); 4] = [
            ([2, 1], [1, 2, 0]),
            ([0, 1], [0, 1, 1]),
            ([1, 0], [1, 0, 1]),
            ([2, 0], [0, 0, 0]),
        ];
        let scales = [0.37, -0.8, 0.05];
        let mut pending = 0.0;
        let mut phi = SparseFeatures::default();
        swept
            .td_restart(&mut ws, Obs::discrete(&path[0].0))
            .unwrap();
        for (i, &c) in scales.iter().enumerate() {
            let ((x, a), (next, _)) = (path[i], path[i + 1]);
            // The lookup at (x, a) agrees with the plain value and feature norm.
            let vn = swept.conditioned_value_and_norm(&ws, &a).unwrap();
            plain.features_into(&mut pws, &x, &a, &mut phi).unwrap();
            let norm: f64 = phi.values.iter().map(|v| v * v).sum();
            assert!((vn.value - plain.value(&x, &a).unwrap()).abs() < 1e-12);
            assert!((vn.squared_norm - norm).abs() < 1e-12);
            swept.apply_pending(&ws, pending);
            swept.td_sweep(&mut ws, &a, &next, false);
            // Before the correction: the tables of x' under the weights before this update.
            let before = swept.max_value_conditioned(&mut ws).unwrap();
            assert!((before - plain.max_value(&mut pws, &next).unwrap()).abs() < 1e-12);
            assert_eq!(before, swept.greedy_conditioned(&mut ws).unwrap());
            swept.td_correct(&mut ws, c);
            pending = c;
            plain.add_features(&mut pws, &x, &a, c).unwrap();
            let after = swept.greedy_conditioned(&mut ws).unwrap();
            assert!((after - plain.greedy(&mut pws, &next).unwrap()).abs() < 1e-12);
            assert_eq!(ws.action(), pws.action());
            for g in 0..swept.groups.len() {
                let id = FactorId::new(g);
                for (s, p) in ws
                    .elim
                    .sorted_values(id)
                    .iter()
                    .zip(pws.elim.sorted_values(id))
                {
                    assert!((s - p).abs() < 1e-12, "{s} vs {p}");
                }
            }
        }
        swept.apply_pending(&ws, pending);
        for (s, p) in swept.weights().iter().zip(plain.weights()) {
            assert!((s - p).abs() < 1e-12, "{s} vs {p}");
        }
    }

    /// Bad input to a session step is refused before anything changes.
    #[test]
    fn session_refuses_bad_input() {
        let mut q = q();
        let w0 = q.weights().to_vec();
        let mut session = TdSession::new(&mut q);
        assert!(session.swept());
        assert!(session.start(&[3, 0]).is_err());
        let mut ep = session.start(&[0, 0]).unwrap();
        // A short action, an out-of-range next state.
        assert!(ep.step(&[0], &[0, 0]).is_err());
        assert!(ep.step(&[0, 0, 0], &[3, 0]).is_err());
        assert!(ep.value(&[0, 3, 0]).is_err());
        let step = ep.step(&[0, 0, 0], &[1, 1]).unwrap();
        assert!(matches!(
            step.update(1.0, f64::NAN),
            Err(Error::InvalidConfig { .. })
        ));
        let step = ep.step(&[1, 0, 0], &[1, 0]).unwrap();
        assert!(matches!(
            step.update(f64::INFINITY, 0.5),
            Err(Error::Diverged { .. })
        ));
        assert_eq!(session.updates(), 0);
        assert_eq!(session.weights(), &w0[..]);
    }

    /// One local update by hand: per-block values and norms from the features, the joint
    /// greedy action at x', the agents' errors over the blocks they share, the blocks' steps.
    #[allow(clippy::too_many_arguments)]
    fn reference_local_step(
        q: &LinearQFunction,
        credit: LocalCredit,
        x: &[usize],
        a: &[usize],
        r: &[f64],
        next: &[usize],
        gamma: f64,
        alpha: f64,
    ) -> Vec<f64> {
        let n = q.basis().action_counts().len();
        let blocks = q.basis().blocks();
        let serve: Vec<Vec<usize>> = blocks
            .iter()
            .map(|b| {
                let mut k = vec![b.owner().index()];
                if credit == LocalCredit::Scope {
                    k.extend(b.agent_scope().iter().map(|a| a.index()));
                }
                k.sort_unstable();
                k.dedup();
                k
            })
            .collect();
        let per_block = |state: &[usize], action: &[usize]| -> (Vec<f64>, Vec<f64>, Vec<f64>) {
            let mut f = SparseFeatures::default();
            q.features(state, action, &mut f).unwrap();
            let (mut v, mut nn) = (vec![0.0; blocks.len()], vec![0.0; blocks.len()]);
            let mut dense = vec![0.0; q.num_features()];
            for (&i, &x) in f.indices.iter().zip(&f.values) {
                let b = (0..blocks.len())
                    .find(|&b| q.feature_offset(b + 1).unwrap() > i)
                    .unwrap();
                v[b] += q.weights()[i] * x;
                nn[b] += x * x;
                dense[i] += x;
            }
            (v, nn, dense)
        };
        let (cur, norm, phi) = per_block(x, a);
        let mut ws = q.workspace();
        q.greedy(&mut ws, next).unwrap();
        let (nxt, _, _) = per_block(next, ws.action());
        let mut qj = vec![0.0; n];
        let mut qn = vec![0.0; n];
        let mut nu = vec![0.0; n];
        for (b, k) in serve.iter().enumerate() {
            for &j in k {
                qj[j] += cur[b] / k.len() as f64;
                qn[j] += nxt[b] / k.len() as f64;
                nu[j] += norm[b] / k.len() as f64;
            }
        }
        let delta: Vec<f64> = (0..n).map(|j| r[j] + gamma * qn[j] - qj[j]).collect();
        let mut w = q.weights().to_vec();
        for (b, k) in serve.iter().enumerate() {
            let c: f64 =
                alpha * k.iter().map(|&j| delta[j] / nu[j].max(1.0)).sum::<f64>() / k.len() as f64;
            let (lo, hi) = (
                q.feature_offset(b).unwrap(),
                q.feature_offset(b + 1).unwrap(),
            );
            for i in lo..hi {
                w[i] += c * phi[i];
            }
        }
        w
    }

    /// The swept local update (per-block sweep, deferred per-block steps) and the plain path
    /// (a basis with a custom block) against the hand computation, step after step; the next
    /// greedy query sees the updated weights.
    #[test]
    fn local_updates_match_a_hand_computation() {
        let swept = q();
        let mut with_custom = swept.clone().basis().clone();
        with_custom
            .add_custom(
                "custom",
                AgentId::new(1),
                vec![StateVar::new(1)],
                vec![AgentId::new(1), AgentId::new(2)],
                2,
                crate::basis::CustomFeatures::new(|x, a, out| {
                    out[0] = (x[0] + a[0]) as f64 * 0.5;
                    out[1] = if a[1] == 1 { 1.0 } else { -0.5 };
                }),
            )
            .unwrap();
        let mut plain = LinearQFunction::new(with_custom, &PlanOptions::default()).unwrap();
        let w: Vec<f64> = (0..plain.num_features())
            .map(|i| ((i * 13) % 7) as f64 * 0.3 - 1.0)
            .collect();
        plain.set_weights(&w).unwrap();
        let path: [([usize; 2], [usize; 3], [f64; 3]); 4] = [
            ([2, 1], [1, 2, 0], [1.0, -0.5, 0.25]),
            ([0, 1], [0, 1, 1], [0.0, 2.0, -1.0]),
            ([1, 0], [1, 0, 1], [0.5, 0.5, 0.5]),
            ([2, 0], [0, 0, 0], [0.0, 0.0, 0.0]),
        ];
        for credit in [LocalCredit::Scope, LocalCredit::Owner] {
            for q0 in [swept.clone(), plain.clone()] {
                let mut reference = q0.clone();
                let mut q = q0.clone();
                let mut session = TdSession::with_local_credit(&mut q, credit);
                assert_eq!(session.swept(), q0.supports_td_sweep());
                assert_eq!(session.local_credit(), Some(credit));
                let mut ep = session.start(&path[0].0).unwrap();
                for i in 0..3 {
                    let ((x, a, r), next) = (path[i], path[i + 1].0);
                    let want =
                        reference_local_step(&reference, credit, &x, &a, &r, &next, 0.9, 0.4);
                    reference.set_weights(&want).unwrap();
                    let step = ep.step(&a, &next).unwrap();
                    step.update_local(&r, 0.9, true, 0.4).unwrap();
                    for (g, w) in ep.weights().iter().zip(&want) {
                        assert!((g - w).abs() < 1e-12, "{credit:?} step {i}: {g} vs {w}");
                    }
                    let value = ep.greedy().unwrap();
                    let mut rws = reference.workspace();
                    let want_value = reference.greedy(&mut rws, &next).unwrap();
                    assert!((value - want_value).abs() < 1e-12);
                    assert_eq!(ep.action(), rws.action());
                }
                assert_eq!(session.local_errors().len(), 3);
            }
        }
    }

    /// Local updates need a session with local credit, one reward per agent, a finite step.
    #[test]
    fn local_update_refuses_bad_input() {
        let mut q = q();
        let w0 = q.weights().to_vec();
        let mut plain_session = TdSession::new(&mut q);
        let mut ep = plain_session.start(&[0, 0]).unwrap();
        let step = ep.step(&[0, 0, 0], &[1, 1]).unwrap();
        assert!(matches!(
            step.update_local(&[0.0; 3], 0.9, true, 0.1),
            Err(Error::InvalidConfig { .. })
        ));
        drop(plain_session);
        let mut session = TdSession::with_local_credit(&mut q, LocalCredit::Scope);
        let mut ep = session.start(&[0, 0]).unwrap();
        let step = ep.step(&[0, 0, 0], &[1, 1]).unwrap();
        assert!(matches!(
            step.update_local(&[0.0; 2], 0.9, true, 0.1),
            Err(Error::ShapeMismatch { .. })
        ));
        let step = ep.step(&[0, 0, 0], &[1, 1]).unwrap();
        assert!(matches!(
            step.update_local(&[f64::NAN, 0.0, 0.0], 0.9, true, 0.1),
            Err(Error::Diverged { .. })
        ));
        let step = ep.step(&[0, 0, 0], &[1, 1]).unwrap();
        assert!(matches!(
            step.update_local(&[0.0; 3], 1.0, true, 0.1),
            Err(Error::InvalidConfig { .. })
        ));
        assert_eq!(session.updates(), 0);
        assert_eq!(session.weights(), &w0[..]);
    }
}
