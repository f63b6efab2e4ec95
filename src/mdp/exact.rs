//! Exact solution of small factored MDPs by flattening the state space.
//!
//! The Bellman backup needs E[V(x') | x, a] for every (x, a). Because the next-state
//! distribution factorises, P(x' | x, a) = Π_i P_i(x'_i | parents_i), this expectation is a sum
//! over x' of a product of small tables, and it is computed here by eliminating the next-state
//! variables one at a time: starting from V (a table over x'), each step multiplies in one CPT
//! and sums its variable out, replacing x'_i by x'_i's parents. What is left is a table over the
//! current-state variables and actions that the expectation depends on, broadcast into Q(x, a).
//! No |S| × |S| matrix is ever formed; a sweep costs O(Σ intermediate table sizes × domain
//! size), which for SysAdmin is a small multiple of |S|·|A| (instead of |S|²·|A|).

use serde::{Deserialize, Serialize};

use crate::error::check_domain;
use crate::error::{Error, Result};
use crate::mdp::model::FactoredMdp;
use crate::memory::{MemoryCap, MemoryEstimate};

/// Entries of an output row summed block by block in [`contract`] (2 KiB of `f64`).
const AXPY_BLOCK: usize = 256;

/// Policies [`ExactSolver::evaluate_table_policies_horizon`] evaluates in one pass.
pub const POLICY_LANES: usize = 8;

/// Settings of the [`ExactSolver`].
///
/// Defaults: `tolerance = 1e-10`, `max_iterations = 100_000`, `max_entries = 2^24`
/// (16,777,216: SysAdmin with 5 machines has 59,049 × 32 = 1,889,568 state-action pairs, 6
/// machines 34 million), `memory_cap =` [`MemoryCap::DEFAULT`] (4 GiB).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct ExactConfig {
    /// Iterations stop once the guaranteed sup-norm error of the value function is at most this.
    pub tolerance: f64,
    /// Iteration limit of value iteration and policy evaluation.
    pub max_iterations: usize,
    /// Cap on |S|·|A| and on the size of every intermediate table of the expectation.
    pub max_entries: u64,
    /// Cap on the solver's predicted memory ([`ExactSolver::memory_estimate`]), checked in
    /// [`ExactSolver::new`] before the flat tables are allocated.
    pub memory_cap: MemoryCap,
}

crate::builder::builder_steps!(ExactConfig {
    with_tolerance => tolerance: f64,
    with_max_iterations => max_iterations: usize,
    with_max_entries => max_entries: u64,
    with_memory_cap => memory_cap: MemoryCap,
});

impl Default for ExactConfig {
    fn default() -> Self {
        ExactConfig {
            tolerance: 1e-10,
            max_iterations: 100_000,
            max_entries: 1 << 24,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl ExactConfig {
    /// Checks the settings.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a tolerance that is not positive and finite, or a zero
    /// iteration limit or cap.
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance > 0.0 && self.tolerance.is_finite()) {
            return Err(Error::InvalidConfig {
                field: "ExactConfig.tolerance".into(),
                value: self.tolerance.to_string(),
                reason: "must be positive and finite".into(),
            });
        }
        for (field, v) in [
            ("ExactConfig.max_iterations", self.max_iterations as u64),
            ("ExactConfig.max_entries", self.max_entries),
        ] {
            if v == 0 {
                return Err(Error::InvalidConfig {
                    field: field.into(),
                    value: "0".into(),
                    reason: "must be positive".into(),
                });
            }
        }
        Ok(())
    }
}

/// Mixed-radix numbering of the flat states and joint actions of a model: state variable 0 and
/// agent 0 vary slowest (row-major, as [`Factor`](crate::Factor) tables).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FlatSpace {
    state_cards: Vec<usize>,
    action_counts: Vec<usize>,
    state_strides: Vec<usize>,
    action_strides: Vec<usize>,
    num_states: usize,
    num_joint_actions: usize,
}

fn strides(cards: &[usize]) -> (Vec<usize>, usize) {
    let mut st = vec![0; cards.len()];
    let mut s = 1;
    for (x, &c) in st.iter_mut().zip(cards).rev() {
        *x = s;
        s *= c;
    }
    (st, s)
}

fn encode(values: &[usize], cards: &[usize], strides: &[usize], what: &str) -> Result<usize> {
    check_domain(what, values, cards)?;
    Ok(values.iter().zip(strides).map(|(x, s)| x * s).sum())
}

fn decode(
    index: usize,
    total: usize,
    cards: &[usize],
    strides: &[usize],
    out: &mut [usize],
) -> Result<()> {
    if index >= total {
        return Err(crate::error::out_of_domain("flat index", 0, index, total));
    }
    if out.len() != cards.len() {
        return Err(Error::ShapeMismatch {
            what: "buffer of a decoded flat index".into(),
            expected: cards.len().to_string(),
            got: out.len().to_string(),
        });
    }
    for ((o, &c), &s) in out.iter_mut().zip(cards).zip(strides) {
        *o = (index / s) % c;
    }
    Ok(())
}

impl FlatSpace {
    /// The flat space of `mdp`, refusing when |S|·|A| exceeds `max_entries`.
    ///
    /// # Errors
    /// [`Error::FlatSpaceTooLarge`].
    pub fn new(mdp: &FactoredMdp, max_entries: u64) -> Result<Self> {
        let states: u128 = mdp
            .state_cards()
            .iter()
            .try_fold(1u128, |a, &c| a.checked_mul(c as u128))
            .unwrap_or(u128::MAX);
        let actions: u128 = mdp
            .action_counts()
            .iter()
            .try_fold(1u128, |a, &c| a.checked_mul(c as u128))
            .unwrap_or(u128::MAX);
        if states.saturating_mul(actions) > max_entries as u128 {
            return Err(Error::FlatSpaceTooLarge {
                states,
                joint_actions: actions,
                cap: max_entries,
            });
        }
        let (state_strides, num_states) = strides(mdp.state_cards());
        let (action_strides, num_joint_actions) = strides(mdp.action_counts());
        Ok(FlatSpace {
            state_cards: mdp.state_cards().to_vec(),
            action_counts: mdp.action_counts().to_vec(),
            state_strides,
            action_strides,
            num_states,
            num_joint_actions,
        })
    }

    /// |S|.
    pub fn num_states(&self) -> usize {
        self.num_states
    }

    /// |A|.
    pub fn num_joint_actions(&self) -> usize {
        self.num_joint_actions
    }

    /// Flat index of a state.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] for a value outside its domain, [`Error::ShapeMismatch`] for
    /// a state of the wrong length.
    pub fn state_index(&self, state: &[usize]) -> Result<usize> {
        encode(state, &self.state_cards, &self.state_strides, "state")
    }

    /// Flat index of a joint action.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] for an action outside its agent's range,
    /// [`Error::ShapeMismatch`] for a joint action of the wrong length.
    pub fn joint_action_index(&self, joint_action: &[usize]) -> Result<usize> {
        encode(
            joint_action,
            &self.action_counts,
            &self.action_strides,
            "joint action",
        )
    }

    /// Writes the state with flat index `index` into `out`.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when out of range, [`Error::ShapeMismatch`] when `out` has
    /// the wrong length.
    pub fn state_into(&self, index: usize, out: &mut [usize]) -> Result<()> {
        decode(
            index,
            self.num_states,
            &self.state_cards,
            &self.state_strides,
            out,
        )
    }

    /// Writes the joint action with flat index `index` into `out`.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when out of range, [`Error::ShapeMismatch`] when `out` has
    /// the wrong length.
    pub fn joint_action_into(&self, index: usize, out: &mut [usize]) -> Result<()> {
        decode(
            index,
            self.num_joint_actions,
            &self.action_counts,
            &self.action_strides,
            out,
        )
    }

    /// The state with flat index `index`.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when out of range.
    pub fn state(&self, index: usize) -> Result<Vec<usize>> {
        let mut out = vec![0; self.state_cards.len()];
        self.state_into(index, &mut out)?;
        Ok(out)
    }

    /// The joint action with flat index `index`.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when out of range.
    pub fn joint_action(&self, index: usize) -> Result<Vec<usize>> {
        let mut out = vec![0; self.action_counts.len()];
        self.joint_action_into(index, &mut out)?;
        Ok(out)
    }
}

/// V*, a greedy optimal policy and convergence information, from [`ExactSolver::solve`].
#[derive(Clone, Debug, PartialEq)]
pub struct ExactSolution {
    /// V*(x) per flat state (within `tolerance`).
    pub values: Vec<f64>,
    /// Flat joint-action index of a greedy optimal action per flat state (lowest index on ties).
    pub policy: Vec<usize>,
    /// Value-iteration sweeps performed.
    pub iterations: usize,
    /// max_x |(T V)(x) − V(x)| of the returned values.
    pub bellman_residual: f64,
}

/// V^π and convergence information, from the `evaluate_*` methods of [`ExactSolver`].
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyEvaluation {
    /// V^π(x) per flat state (within `tolerance`).
    pub values: Vec<f64>,
    /// Sweeps performed.
    pub iterations: usize,
}

/// One elimination of a next-state variable: out[z] = Σ_v P_i(v | pa(z)) · T[z, v].
#[derive(Clone, Debug)]
struct Contraction {
    cpt: usize,
    card: usize,
    out_cards: Vec<usize>,
    out_size: usize,
    t_strides: Vec<usize>,
    p_strides: Vec<usize>,
    t_stride_v: usize,
}

impl Contraction {
    /// For the output entry at row-major offset `off`: where its terms start in the source
    /// table (before the summed variable's stride and the lanes) and its CPT row in the probs.
    fn gather_offsets(&self, off: usize) -> (usize, usize) {
        let (mut rest, mut source, mut row) = (off, 0, 0);
        for ax in (0..self.out_cards.len()).rev() {
            let i = rest % self.out_cards[ax];
            rest /= self.out_cards[ax];
            source += i * self.t_strides[ax];
            row += i * self.p_strides[ax];
        }
        (source, row)
    }

    /// Whether [`contract`] takes its contiguous path (one CPT row along the innermost output
    /// axis, which starts each sum from its first product rather than from 0).
    fn contiguous_inner(&self) -> bool {
        let r = self.out_cards.len();
        r > 0 && self.p_strides[r - 1] == 0 && self.t_strides[r - 1] == 1
    }

    /// The same contraction over fewer, longer axes: adjacent output axes that step through
    /// both the table and the CPT as one axis would (stride of the outer = stride of the inner
    /// × its cardinality, in both) are merged, and axes of one value dropped. The output's
    /// row-major order is unchanged; the kernel's inner loop gets longer.
    fn coalesced(mut self) -> Self {
        let (mut cards, mut ts, mut ps) = (Vec::new(), Vec::new(), Vec::new());
        for ((&c, &t), &p) in self
            .out_cards
            .iter()
            .zip(&self.t_strides)
            .zip(&self.p_strides)
        {
            if c == 1 {
                continue;
            }
            if let (Some(lc), Some(lt), Some(lp)) = (cards.last_mut(), ts.last_mut(), ps.last_mut())
                && *lt == t * c
                && *lp == p * c
            {
                *lc *= c;
                *lt = t;
                *lp = p;
                continue;
            }
            cards.push(c);
            ts.push(t);
            ps.push(p);
        }
        self.out_cards = cards;
        self.t_strides = ts;
        self.p_strides = ps;
        self
    }
}

/// How a policy picks actions, per flat state.
enum PolicyTable<'p> {
    Deterministic(&'p [usize]),
    Stochastic(&'p [f64]),
}

/// Exact dynamic programming over the flattened state space of a small [`FactoredMdp`].
///
/// Value iteration with Puterman's (MacQueen's) bounds: after each sweep V* is bracketed by
/// V_{k+1} + γ/(1−γ)·[min Δ, max Δ], Δ = V_{k+1} − V_k; iteration stops once that bracket is
/// narrower than `2 · tolerance` and returns its midpoint. Policies are evaluated the same way.
///
/// # Complexity
/// Per sweep, O(Σ_steps |intermediate table| · |domain|) + O(|S|·|A|) time and
/// O(max intermediate + |S|·|A|) memory; for SysAdmin each intermediate is at most a few times
/// |S|·|A| = 18^n.
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::mdp::{ExactConfig, ExactSolver};
/// let env = SysAdmin::new(Topology::Star { n: 2 }, SysAdminParams::default())?;
/// let mdp = env.to_factored_mdp()?;
/// let solver = ExactSolver::new(&mdp, ExactConfig::default())?;
/// let sol = solver.solve()?;
/// let x0 = solver.space().state_index(mdp.initial_state().unwrap())?;
/// assert!(sol.bellman_residual < 1e-9);
/// assert!(sol.values[x0] > 0.0);
/// // The same number, as the expectation over the initial distribution (a point mass here).
/// assert_eq!(solver.initial_value(&sol.values)?, sol.values[x0]);
/// // The optimal policy as a `Policy`, for simulation and evaluation.
/// let pi = solver.table_policy(&sol.policy)?;
/// # let _ = pi;
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct ExactSolver {
    initial: crate::mdp::InitialDistribution,
    config: ExactConfig,
    space: FlatSpace,
    discount: f64,
    cpt_probs: Vec<Vec<f64>>,
    plan: Vec<Contraction>,
    /// Stride into the last contraction's output of each (state variable, agent) axis.
    final_strides: Vec<usize>,
    /// Cardinalities of the (state variable, agent) axes.
    sa_cards: Vec<usize>,
    /// R(x, a), state-major.
    rewards: Vec<f64>,
    buffer_len: usize,
}

/// Calls `f(flat, offset)` for every assignment of `cards` in row-major order, where `offset`
/// is Σ assignment_j · strides_j.
#[inline]
fn for_each_offset(cards: &[usize], strides: &[usize], mut f: impl FnMut(usize, usize)) {
    let r = cards.len();
    if r == 0 {
        f(0, 0);
        return;
    }
    let inner_card = cards[r - 1];
    let inner_stride = strides[r - 1];
    let total: usize = cards.iter().product();
    let mut idx = vec![0usize; r - 1];
    let mut off = 0usize;
    let mut flat = 0usize;
    while flat < total {
        for j in 0..inner_card {
            f(flat + j, off + j * inner_stride);
        }
        flat += inner_card;
        for ax in (0..r - 1).rev() {
            idx[ax] += 1;
            off += strides[ax];
            if idx[ax] < cards[ax] {
                break;
            }
            off -= strides[ax] * cards[ax];
            idx[ax] = 0;
        }
    }
}

impl ExactSolver {
    /// Prepares the flat space, the elimination plan of the expectation and R(x, a).
    ///
    /// The next-state variables are eliminated greedily, each time the one whose elimination
    /// creates the smallest table.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid `config`; [`Error::FlatSpaceTooLarge`] when
    /// |S|·|A| exceeds `config.max_entries`; [`Error::TableTooLarge`] when an intermediate table
    /// would (its `width` is the number of variables in that table); [`Error::ResourceLimit`]
    /// when [`ExactSolver::memory_estimate`] exceeds `config.memory_cap`.
    pub fn new(mdp: &FactoredMdp, config: ExactConfig) -> Result<Self> {
        config.validate()?;
        let space = FlatSpace::new(mdp, config.max_entries)?;
        let m = mdp.num_state_vars();
        let k = mdp.num_agents();
        // Variable ids: current state vars 0..m, agents m..m+k, next state vars m+k..2m+k.
        let mut id_cards: Vec<usize> = mdp.state_cards().to_vec();
        id_cards.extend_from_slice(mdp.action_counts());
        id_cards.extend_from_slice(mdp.state_cards());
        let parent_ids: Vec<Vec<usize>> = mdp
            .transitions()
            .iter()
            .map(|c| {
                c.state_parents()
                    .iter()
                    .map(|p| p.index())
                    .chain(c.agent_parents().iter().map(|a| m + a.index()))
                    .collect()
            })
            .collect();

        let mut scope: Vec<usize> = (m + k..2 * m + k).collect();
        let mut remaining: Vec<usize> = (0..m).collect();
        let mut plan = Vec::with_capacity(m);
        let mut buffer_len = 1usize;
        let out_scope_of = |scope: &[usize], i: usize| -> Vec<usize> {
            let mut s: Vec<usize> = scope
                .iter()
                .copied()
                .filter(|&v| v != m + k + i)
                .chain(parent_ids[i].iter().copied())
                .collect();
            s.sort_unstable();
            s.dedup();
            s
        };
        let size_of = |s: &[usize]| -> u128 {
            s.iter()
                .fold(1u128, |a, &v| a.saturating_mul(id_cards[v] as u128))
        };
        while !remaining.is_empty() {
            let (pos, best_scope, best_size) = remaining
                .iter()
                .enumerate()
                .map(|(pos, &i)| {
                    let s = out_scope_of(&scope, i);
                    let size = size_of(&s);
                    (pos, s, size)
                })
                .min_by_key(|(_, _, size)| *size)
                .expect("remaining is not empty");
            if best_size > config.max_entries as u128 {
                return Err(Error::TableTooLarge {
                    entries: best_size,
                    cap: config.max_entries,
                    width: best_scope.len(),
                });
            }
            let i = remaining.remove(pos);
            let cpt = &mdp.transitions()[i];
            let card = cpt.card();
            let t_cards: Vec<usize> = scope.iter().map(|&v| id_cards[v]).collect();
            let (t_str, _) = strides(&t_cards);
            let stride_in_t = |id: usize| scope.iter().position(|&v| v == id).map(|p| t_str[p]);
            let (row_str, _) = strides(cpt.parent_cards());
            let stride_in_p = |id: usize| {
                parent_ids[i]
                    .iter()
                    .position(|&v| v == id)
                    .map(|p| row_str[p] * card)
            };
            let out_cards: Vec<usize> = best_scope.iter().map(|&v| id_cards[v]).collect();
            let out_size = best_size as usize;
            buffer_len = buffer_len.max(out_size);
            plan.push(
                Contraction {
                    cpt: i,
                    card,
                    t_strides: best_scope
                        .iter()
                        .map(|&v| stride_in_t(v).unwrap_or(0))
                        .collect(),
                    p_strides: best_scope
                        .iter()
                        .map(|&v| stride_in_p(v).unwrap_or(0))
                        .collect(),
                    t_stride_v: stride_in_t(m + k + i)
                        .expect("x'_i is in the table until eliminated"),
                    out_cards,
                    out_size,
                }
                .coalesced(),
            );
            scope = best_scope;
        }
        let (f_str, _) = strides(&scope.iter().map(|&v| id_cards[v]).collect::<Vec<_>>());
        let final_strides: Vec<usize> = (0..m + k)
            .map(|id| {
                scope
                    .iter()
                    .position(|&v| v == id)
                    .map(|p| f_str[p])
                    .unwrap_or(0)
            })
            .collect();
        let sa_cards: Vec<usize> = id_cards[..m + k].to_vec();

        config.memory_cap.check(&Self::memory_estimate(
            space.num_states(),
            space.num_joint_actions(),
            buffer_len,
        ))?;
        // R(x, a): each local reward broadcast over the (state, action) axes.
        let sa_len = space.num_states() * space.num_joint_actions();
        let mut rewards = vec![0.0; sa_len];
        for r in mdp.rewards() {
            let ids: Vec<usize> = r
                .state_scope()
                .iter()
                .map(|p| p.index())
                .chain(r.agent_scope().iter().map(|a| m + a.index()))
                .collect();
            let (r_str, _) = strides(r.cards());
            let mut st = vec![0; m + k];
            for (&id, &s) in ids.iter().zip(&r_str) {
                st[id] = s;
            }
            let vals = r.values();
            for_each_offset(&sa_cards, &st, |flat, off| rewards[flat] += vals[off]);
        }

        Ok(ExactSolver {
            initial: mdp.initial_distribution().clone(),
            config,
            space,
            discount: mdp.discount(),
            cpt_probs: mdp
                .transitions()
                .iter()
                .map(|c| c.probs().to_vec())
                .collect(),
            plan,
            final_strides,
            sa_cards,
            rewards,
            buffer_len,
        })
    }

    /// The predicted dominant allocations of a solver over `states` flat states and
    /// `joint_actions` joint actions whose largest intermediate table has `buffer_len` entries:
    /// R(x, a) and Q(x, a) (2 · |S|·|A| `f64`), the stochastic-policy weights (|S|·|A| `f64`),
    /// two intermediate buffers, and three value vectors and a policy over the states.
    pub fn memory_estimate(
        states: usize,
        joint_actions: usize,
        buffer_len: usize,
    ) -> MemoryEstimate {
        let sa = (states as u128).saturating_mul(joint_actions as u128);
        let mut need = MemoryEstimate::new("exact solver");
        need.add_u128::<f64>(sa.saturating_mul(3))
            .add_u128::<f64>((buffer_len as u128).saturating_mul(2))
            .add_u128::<f64>((states as u128).saturating_mul(3))
            .add::<usize>(states);
        need
    }

    /// The numbering of flat states and joint actions.
    pub fn space(&self) -> &FlatSpace {
        &self.space
    }

    /// The settings.
    pub fn config(&self) -> &ExactConfig {
        &self.config
    }

    /// R(x, a) per flat (state, joint action), state-major.
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// E[v(x') | x, a] as the last table of the elimination (indexed through
    /// `final_strides`), for `L` interleaved value functions; `bufs` hold at least
    /// `buffer_len · L` entries each.
    fn expectation<'b, const L: usize>(
        &self,
        v: &'b [f64],
        bufs: &'b mut [Vec<f64>; 2],
    ) -> &'b [f64] {
        self.expectation_prefix::<L>(v, bufs, 0)
    }

    /// Whether the batched horizon evaluation gathers the last two contractions (rather than
    /// the last one): when the second-to-last table has more entries than the |S| · d (d the
    /// last summed variable's values) of it that the policies read.
    fn gathers_two(&self, ns: usize) -> bool {
        match self.plan.len() {
            n if n >= 2 => {
                let (last, prev) = (&self.plan[n - 1], &self.plan[n - 2]);
                ns.saturating_mul(last.card) < prev.out_size
            }
            _ => false,
        }
    }

    /// The largest table of the contractions before the last `skip` (the buffers
    /// [`expectation_prefix`](Self::expectation_prefix) needs; at least 1).
    fn prefix_buffer_len(&self, skip: usize) -> usize {
        let steps = self.plan.len().saturating_sub(skip);
        self.plan[..steps]
            .iter()
            .map(|c| c.out_size)
            .max()
            .unwrap_or(1)
            .max(1)
    }

    /// The source table of the last `skip` contractions of
    /// [`expectation`](Self::expectation): every contraction before them run on `L`
    /// interleaved value functions (`v` itself when there is none).
    #[inline(always)]
    fn expectation_prefix<'b, const L: usize>(
        &self,
        v: &'b [f64],
        bufs: &'b mut [Vec<f64>; 2],
        skip: usize,
    ) -> &'b [f64] {
        let [a, b] = bufs;
        let steps = self.plan.len().saturating_sub(skip);
        for (j, c) in self.plan[..steps].iter().enumerate() {
            let (src, dst): (&[f64], &mut [f64]) = if j == 0 {
                (v, &mut a[..])
            } else if j % 2 == 1 {
                (&a[..], &mut b[..])
            } else {
                (&b[..], &mut a[..])
            };
            contract::<L>(c, src, &self.cpt_probs[c.cpt], &mut dst[..c.out_size * L]);
        }
        match steps {
            0 => v,
            j if j % 2 == 1 => a,
            _ => b,
        }
    }

    /// Q(x, a) = R(x, a) + γ E[v(x') | x, a] into `q` (state-major).
    fn q_into(&self, v: &[f64], bufs: &mut [Vec<f64>; 2], q: &mut [f64]) {
        let src = self.expectation::<1>(v, bufs);
        let g = self.discount;
        let r = &self.rewards;
        for_each_offset(&self.sa_cards, &self.final_strides, |flat, off| {
            q[flat] = r[flat] + g * src[off];
        });
    }

    /// The exact finite-horizon discounted values Σ_{t=0}^{H−1} γ^t E\[R_t\] of several
    /// deterministic stationary policies, each given as a flat table (one joint-action index
    /// per flat state, e.g. [`ExactSolution::policy`]), from every state: one vector per
    /// policy, equal to [`ExactSolver::evaluate_table_policy_horizon`] of that policy.
    ///
    /// Identical tables are evaluated once. The distinct policies are evaluated
    /// [`POLICY_LANES`] at a time, interleaved, so that one pass of the expectation serves all
    /// of them (a last group of 1, 2 or 3–4 policies runs on 1, 2 or 4 lanes; in a larger
    /// group, or a group of 3, the extra lanes repeat its last policy); only
    /// E[v(x') | x, π(x)] is read, and Q(x, a) is never formed. The groups run in
    /// parallel on the current rayon pool. Each lane sums in the order of a single
    /// evaluation, so the values are bit-identical to it whatever the lane count and the
    /// thread count (tested).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a table of the wrong length, [`Error::InvalidAssignment`]
    /// for one with an invalid index;
    /// [`Error::ResourceLimit`] when the interleaved buffers of the groups that may run at
    /// once would exceed the memory cap.
    ///
    /// # Complexity
    /// Per [`POLICY_LANES`] distinct policies and step: one pass of the expectation's
    /// contractions but the last one or two over `POLICY_LANES` lanes, and for each policy and
    /// state the terms of those last contractions at the policy's own action only (d or d·d′
    /// products, d and d′ the values of the variables they sum).
    pub fn evaluate_table_policies_horizon(
        &self,
        policies: &[&[usize]],
        horizon: usize,
    ) -> Result<Vec<Vec<f64>>> {
        use rayon::prelude::*;
        const L: usize = POLICY_LANES;
        for p in policies {
            self.check_table_policy(p)?;
        }
        // The distinct tables, in order of first appearance, and where each input went.
        let mut first: std::collections::HashMap<&[usize], usize> =
            std::collections::HashMap::with_capacity(policies.len());
        let mut distinct: Vec<&[usize]> = Vec::new();
        let slot: Vec<usize> = policies
            .iter()
            .map(|&p| {
                *first.entry(p).or_insert_with(|| {
                    distinct.push(p);
                    distinct.len() - 1
                })
            })
            .collect();
        let ns = self.space.num_states() as u128;
        let groups = distinct.len().div_ceil(L);
        let concurrent = groups.min(rayon::current_num_threads()).max(1) as u128;
        let mut need = MemoryEstimate::new("exact evaluation of several policies");
        let gathered = if self.gathers_two(ns as usize) { 2 } else { 1 };
        let buffer = self.prefix_buffer_len(gathered) as u128;
        need.add_u128::<f64>(buffer.saturating_mul(2 * L as u128 * concurrent))
            .add_u128::<f64>(ns.saturating_mul(2 * L as u128 * concurrent))
            .add_u128::<usize>(ns.saturating_mul(3 * L as u128 * concurrent))
            .add_u128::<f64>(ns.saturating_mul(policies.len() as u128));
        if self.gathers_two(ns as usize) {
            // The second-to-last contraction's gather offsets: two per entry and value of the
            // last summed variable.
            let d = self.plan.last().map_or(0, |c| c.card) as u128;
            need.add_u128::<usize>(ns.saturating_mul(2 * L as u128 * d * concurrent));
        }
        self.config.memory_cap.check(&need)?;
        let values: Vec<Vec<Vec<f64>>> = distinct
            .par_chunks(L)
            .map(|group| match group.len() {
                1 => self.horizon_lanes::<1>(group, horizon),
                2 => self.horizon_lanes::<2>(group, horizon),
                3 | 4 => self.horizon_lanes::<4>(group, horizon),
                _ => self.horizon_lanes::<L>(group, horizon),
            })
            .collect::<Result<_>>()?;
        // Each distinct result moves to its last input and is copied for the earlier ones.
        let mut values: Vec<Vec<f64>> = values.into_iter().flatten().collect();
        let mut last = vec![0usize; values.len()];
        for (j, &i) in slot.iter().enumerate() {
            last[i] = j;
        }
        Ok(slot
            .iter()
            .enumerate()
            .map(|(j, &i)| {
                if last[i] == j {
                    std::mem::take(&mut values[i])
                } else {
                    values[i].clone()
                }
            })
            .collect())
    }

    crate::simd::avx2_method!(
        /// The horizon values of up to `LANES` policies (checked tables), interleaved in one
        /// pass; lanes past the last policy repeat it and are dropped. Compiled for AVX2 where
        /// the CPU has it (the same operations in the same order: the same bits).
        fn horizon_lanes / horizon_lanes_avx2 => horizon_lanes_any<const LANES: usize>(
            &self,
            group: &[&[usize]],
            horizon: usize,
        ) -> Result<Vec<Vec<f64>>>
    );

    #[inline(always)]
    fn horizon_lanes_any<const LANES: usize>(
        &self,
        group: &[&[usize]],
        horizon: usize,
    ) -> Result<Vec<Vec<f64>>> {
        let ns = self.space.num_states();
        let na = self.space.num_joint_actions();
        // With the second-to-last contraction gathered too (`two`): for each entry (x, π(x))
        // and each value t of the last summed variable, where the second-to-last one's terms
        // start and its CPT row. Chosen where those |S|·d entries are fewer than its table.
        let two = self.gathers_two(ns);
        let buffer = self.prefix_buffer_len(if two { 2 } else { 1 });
        let mut bufs = [vec![0.0; buffer * LANES], vec![0.0; buffer * LANES]];
        let (mut x, mut act) = (
            vec![0; self.space.state_cards.len()],
            vec![0; self.space.action_counts.len()],
        );
        // The last contraction is gathered: each lane needs E[v(x') | x, π(x)] at its own
        // (x, π(x)) only, |S| entries instead of the |S|·|A| of the whole last table (the
        // largest). Per lane and state: where R(x, π(x)) is, and where the last contraction
        // reads its source and its CPT row for the entry (x, π(x)).
        let last = self.plan.last();
        let d_last = last.map_or(0, |c| c.card);
        let mut reward_at = vec![0usize; ns * LANES];
        let mut source_at = vec![0usize; ns * LANES];
        let mut row_at = vec![0usize; ns * LANES];
        let inner_len = if two { ns * LANES * d_last } else { 0 };
        let (mut inner_source, mut inner_row) = (vec![0usize; inner_len], vec![0usize; inner_len]);
        for l in 0..LANES {
            let pol = group[l.min(group.len() - 1)];
            for (i, &a) in pol.iter().enumerate() {
                self.space.state_into(i, &mut x)?;
                self.space.joint_action_into(a, &mut act)?;
                let m = x.len();
                let off: usize = x
                    .iter()
                    .enumerate()
                    .map(|(k, &v)| v * self.final_strides[k])
                    .chain(
                        act.iter()
                            .enumerate()
                            .map(|(j, &v)| v * self.final_strides[m + j]),
                    )
                    .sum();
                let e = i * LANES + l;
                reward_at[e] = i * na + a;
                (source_at[e], row_at[e]) = match last {
                    Some(c) => c.gather_offsets(off),
                    // No state variable: the "expectation" is v itself, one entry.
                    None => (off, 0),
                };
                if let (true, Some(c)) = (two, last) {
                    let prev = &self.plan[self.plan.len() - 2];
                    for t in 0..d_last {
                        let u = source_at[e] + t * c.t_stride_v;
                        (inner_source[e * d_last + t], inner_row[e * d_last + t]) =
                            prev.gather_offsets(u);
                    }
                }
            }
        }
        let mut v = vec![0.0; ns * LANES];
        let mut next = vec![0.0; ns * LANES];
        let g = self.discount;
        for _ in 0..horizon {
            let src = self.expectation_prefix::<LANES>(&v, &mut bufs, if two { 2 } else { 1 });
            match last {
                Some(c) => {
                    let probs = &self.cpt_probs[c.cpt];
                    let (d, sv) = (c.card, c.t_stride_v);
                    // The sums of `contract` for these entries, in its order: t = 0, 1, …,
                    // from its first product (the contiguous path) or from 0.
                    let from_first = c.contiguous_inner();
                    let start = |p0: f64, x: f64, first: bool| {
                        if first { p0 * x } else { 0.0 + p0 * x }
                    };
                    if two {
                        let prev = &self.plan[self.plan.len() - 2];
                        let pprobs = &self.cpt_probs[prev.cpt];
                        let (pd, psv, pfirst) =
                            (prev.card, prev.t_stride_v, prev.contiguous_inner());
                        for (e, o) in next.iter_mut().enumerate() {
                            let l = e % LANES;
                            let p = &probs[row_at[e]..row_at[e] + d];
                            let mut acc = 0.0;
                            for (t, &pv) in p.iter().enumerate() {
                                // Entry u = source + t · sv of the second-to-last table.
                                let (base, row) = (inner_source[e * d + t], inner_row[e * d + t]);
                                let q = &pprobs[row..row + pd];
                                let mut inner = start(q[0], src[base * LANES + l], pfirst);
                                for (w, &qw) in q.iter().enumerate().skip(1) {
                                    inner += qw * src[(base + w * psv) * LANES + l];
                                }
                                acc = if t == 0 {
                                    start(pv, inner, from_first)
                                } else {
                                    acc + pv * inner
                                };
                            }
                            *o = self.rewards[reward_at[e]] + g * acc;
                        }
                    } else {
                        for (e, o) in next.iter_mut().enumerate() {
                            let l = e % LANES;
                            let (base, row) = (source_at[e], row_at[e]);
                            let p = &probs[row..row + d];
                            let mut acc = start(p[0], src[base * LANES + l], from_first);
                            for (t, &pv) in p.iter().enumerate().skip(1) {
                                acc += pv * src[(base + t * sv) * LANES + l];
                            }
                            *o = self.rewards[reward_at[e]] + g * acc;
                        }
                    }
                }
                None => {
                    for (e, o) in next.iter_mut().enumerate() {
                        let l = e % LANES;
                        *o = self.rewards[reward_at[e]] + g * src[source_at[e] * LANES + l];
                    }
                }
            }
            std::mem::swap(&mut v, &mut next);
        }
        Ok((0..group.len())
            .map(|l| (0..ns).map(|i| v[i * LANES + l]).collect())
            .collect())
    }

    fn workspace(&self) -> ([Vec<f64>; 2], Vec<f64>) {
        let sa = self.space.num_states() * self.space.num_joint_actions();
        (
            [vec![0.0; self.buffer_len], vec![0.0; self.buffer_len]],
            vec![0.0; sa],
        )
    }

    fn check_values_len(&self, v: &[f64]) -> Result<()> {
        if v.len() != self.space.num_states() {
            return Err(Error::ShapeMismatch {
                what: "length of a value function (one value per state)".into(),
                expected: self.space.num_states().to_string(),
                got: v.len().to_string(),
            });
        }
        Ok(())
    }

    /// Q(x, a) = R(x, a) + γ Σ_x' P(x' | x, a) v(x') for every flat (state, joint action),
    /// state-major (index `x · |A| + a`).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `v` does not have one entry per state.
    pub fn q_values(&self, v: &[f64]) -> Result<Vec<f64>> {
        self.check_values_len(v)?;
        let (mut bufs, mut q) = self.workspace();
        self.q_into(v, &mut bufs, &mut q);
        Ok(q)
    }

    /// max_x |max_a Q_v(x, a) − v(x)|, the Bellman residual of `v`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `v` does not have one entry per state.
    pub fn bellman_residual(&self, v: &[f64]) -> Result<f64> {
        let q = self.q_values(v)?;
        let na = self.space.num_joint_actions();
        Ok(q.chunks_exact(na)
            .zip(v)
            .map(|(row, &vx)| (row.iter().copied().fold(f64::NEG_INFINITY, f64::max) - vx).abs())
            .fold(0.0, f64::max))
    }

    /// Runs `backup` (q ↦ new values) to the bounded fixed point.
    fn iterate(&self, mut backup: impl FnMut(&[f64], &mut [f64])) -> Result<(Vec<f64>, usize)> {
        let ns = self.space.num_states();
        let (mut bufs, mut q) = self.workspace();
        let mut v = vec![0.0; ns];
        let mut next = vec![0.0; ns];
        let g = self.discount;
        let factor = if g > 0.0 { g / (1.0 - g) } else { 0.0 };
        let mut bound = f64::INFINITY;
        for it in 1..=self.config.max_iterations {
            self.q_into(&v, &mut bufs, &mut q);
            backup(&q, &mut next);
            let (lo, hi) = v
                .iter()
                .zip(&next)
                .map(|(a, b)| b - a)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| {
                    (lo.min(d), hi.max(d))
                });
            bound = factor * (hi - lo) / 2.0;
            std::mem::swap(&mut v, &mut next);
            if bound <= self.config.tolerance {
                let shift = factor * (hi + lo) / 2.0;
                v.iter_mut().for_each(|x| *x += shift);
                return Ok((v, it));
            }
        }
        Err(Error::NotConverged {
            iterations: self.config.max_iterations,
            bound,
        })
    }

    /// Value iteration to V* and a greedy optimal policy.
    ///
    /// # Errors
    /// [`Error::NotConverged`] when `max_iterations` sweeps do not reach `tolerance`.
    pub fn solve(&self) -> Result<ExactSolution> {
        let na = self.space.num_joint_actions();
        let (values, iterations) = self.iterate(|q, out| {
            for (o, row) in out.iter_mut().zip(q.chunks_exact(na)) {
                *o = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            }
        })?;
        let q = self.q_values(&values)?;
        let mut policy = Vec::with_capacity(values.len());
        let mut residual = 0.0f64;
        for (row, &vx) in q.chunks_exact(na).zip(&values) {
            let (best, qmax) =
                row.iter()
                    .enumerate()
                    .fold((0, f64::NEG_INFINITY), |(bi, bq), (i, &x)| {
                        if x > bq { (i, x) } else { (bi, bq) }
                    });
            policy.push(best);
            residual = residual.max((qmax - vx).abs());
        }
        Ok(ExactSolution {
            values,
            policy,
            iterations,
            bellman_residual: residual,
        })
    }

    fn select(&self, policy: &PolicyTable<'_>, q: &[f64], out: &mut [f64]) {
        let na = self.space.num_joint_actions();
        match policy {
            PolicyTable::Deterministic(p) => {
                for ((o, row), &a) in out.iter_mut().zip(q.chunks_exact(na)).zip(p.iter()) {
                    *o = row[a];
                }
            }
            PolicyTable::Stochastic(w) => {
                for ((o, row), wr) in out
                    .iter_mut()
                    .zip(q.chunks_exact(na))
                    .zip(w.chunks_exact(na))
                {
                    *o = row.iter().zip(wr).map(|(q, w)| q * w).sum();
                }
            }
        }
    }

    fn check_table_policy(&self, policy: &[usize]) -> Result<()> {
        if policy.len() != self.space.num_states() {
            return Err(Error::ShapeMismatch {
                what: "length of a table policy (one joint action per state)".into(),
                expected: self.space.num_states().to_string(),
                got: policy.len().to_string(),
            });
        }
        let k = self.space.num_joint_actions();
        if let Some((x, &a)) = policy.iter().enumerate().find(|(_, a)| **a >= k) {
            return Err(crate::error::out_of_domain(
                "table policy (joint action index of each state)",
                x,
                a,
                k,
            ));
        }
        Ok(())
    }

    fn tabulate<O: PolicyOutcome>(
        &self,
        mut policy: impl FnMut(&[usize], &mut [usize]) -> O,
    ) -> Result<Vec<usize>> {
        let mut x = vec![0; self.space.state_cards.len()];
        let mut a = vec![0; self.space.action_counts.len()];
        (0..self.space.num_states())
            .map(|i| {
                self.space.state_into(i, &mut x)?;
                a.fill(0);
                policy(&x, &mut a).into_result()?;
                self.space.joint_action_index(&a)
            })
            .collect()
    }

    fn tabulate_stochastic<O: PolicyOutcome>(
        &self,
        mut policy: impl FnMut(&[usize], &mut [f64]) -> O,
    ) -> Result<Vec<f64>> {
        let na = self.space.num_joint_actions();
        let mut x = vec![0; self.space.state_cards.len()];
        let mut w = vec![0.0; self.space.num_states() * na];
        for (i, row) in w.chunks_exact_mut(na).enumerate() {
            self.space.state_into(i, &mut x)?;
            policy(&x, row).into_result()?;
            let sum: f64 = row.iter().sum();
            if row.iter().any(|p| p.is_nan() || *p < 0.0)
                || (sum - 1.0).abs() > 1e-9
                || sum.is_nan()
            {
                return Err(Error::InvalidInput {
                    what: "stochastic policy".into(),
                    reason: format!(
                        "its probabilities in state {x:?} are not a distribution (sum {sum})"
                    ),
                });
            }
        }
        Ok(w)
    }

    fn evaluate_table(&self, policy: PolicyTable<'_>) -> Result<PolicyEvaluation> {
        let (values, iterations) = self.iterate(|q, out| self.select(&policy, q, out))?;
        Ok(PolicyEvaluation { values, iterations })
    }

    fn horizon_table(&self, policy: PolicyTable<'_>, horizon: usize) -> Vec<f64> {
        let (mut bufs, mut q) = self.workspace();
        let mut v = vec![0.0; self.space.num_states()];
        for _ in 0..horizon {
            self.q_into(&v, &mut bufs, &mut q);
            self.select(&policy, &q, &mut v);
        }
        v
    }

    /// E[v(x₀)] under the model's initial-state distribution, for a vector of values per flat
    /// state (e.g. [`ExactSolution::values`] or [`PolicyEvaluation::values`]).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `v` does not have one entry per flat state.
    pub fn initial_value(&self, v: &[f64]) -> Result<f64> {
        if v.len() != self.space.num_states() {
            return Err(Error::ShapeMismatch {
                what: "values per flat state".into(),
                expected: self.space.num_states().to_string(),
                got: v.len().to_string(),
            });
        }
        let mut total = 0.0;
        let mut err = None;
        self.initial
            .for_each_state(&self.space.state_cards, |x, p| {
                match self.space.state_index(x) {
                    Ok(i) => total += p * v[i],
                    Err(e) => err = Some(e),
                }
            });
        match err {
            Some(e) => Err(e),
            None => Ok(total),
        }
    }

    /// A flat policy table (one joint-action index per flat state, e.g.
    /// [`ExactSolution::policy`]) as a [`Policy`](crate::mdp::Policy) that simulators and the
    /// evaluation protocol can run.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a wrong length, [`Error::InvalidAssignment`] for an
    /// invalid index.
    pub fn table_policy(&self, policy: &[usize]) -> Result<TablePolicy> {
        self.check_table_policy(policy)?;
        Ok(TablePolicy {
            space: self.space.clone(),
            table: policy.to_vec(),
        })
    }

    /// V^π of a deterministic policy given as a function from a state to a joint action
    /// (written into its second argument, which starts zeroed). The function returns `()`, or a
    /// [`Result`] whose error stops the evaluation ([`PolicyOutcome`]), so a policy that can
    /// fail — a Q-function's greedy query — passes its error on instead of panicking.
    ///
    /// # Errors
    /// The policy's own error; [`Error::InvalidAssignment`] when the policy writes an invalid
    /// joint action; [`Error::NotConverged`].
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::env::zoo::{SupplyChain, SupplyChainParams};
    /// use coordinated_rl::mdp::{ExactConfig, ExactSolver, Policy};
    /// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
    /// let chain = SupplyChain::new(2, SupplyChainParams::default())?;
    /// let solver = ExactSolver::new(&chain.to_factored_mdp()?, ExactConfig::default())?;
    /// let rule = chain.base_stock_policy();
    /// let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    /// // A fallible policy: its errors come back from the evaluation.
    /// let v = solver.evaluate_policy(|x, a| rule.act(x, a, &mut rng))?;
    /// assert!(v.values.iter().all(|v| v.is_finite()));
    /// let refused = solver.evaluate_policy(|_, _| -> coordinated_rl::Result<()> {
    ///     Err(coordinated_rl::Error::InvalidInput {
    ///         what: "policy".into(),
    ///         reason: "no action here".into(),
    ///     })
    /// });
    /// assert!(refused.unwrap_err().to_string().contains("no action here"));
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn evaluate_policy<O: PolicyOutcome>(
        &self,
        policy: impl FnMut(&[usize], &mut [usize]) -> O,
    ) -> Result<PolicyEvaluation> {
        let table = self.tabulate(policy)?;
        self.evaluate_table(PolicyTable::Deterministic(&table))
    }

    /// V^π of a deterministic policy given as a flat joint-action index per flat state (e.g.
    /// [`ExactSolution::policy`]).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a wrong length, [`Error::InvalidAssignment`] for an
    /// invalid index; [`Error::NotConverged`].
    pub fn evaluate_table_policy(&self, policy: &[usize]) -> Result<PolicyEvaluation> {
        self.check_table_policy(policy)?;
        self.evaluate_table(PolicyTable::Deterministic(policy))
    }

    /// V^π of a stochastic policy: `policy(state, probs)` writes π(a | state) for every flat
    /// joint action `a` (see [`FlatSpace::joint_action`]); `probs` starts zeroed. It returns
    /// `()` or a [`Result`], as in [`ExactSolver::evaluate_policy`].
    ///
    /// # Errors
    /// The policy's own error; [`Error::InvalidInput`] when a row is not a distribution;
    /// [`Error::NotConverged`].
    pub fn evaluate_stochastic_policy<O: PolicyOutcome>(
        &self,
        policy: impl FnMut(&[usize], &mut [f64]) -> O,
    ) -> Result<PolicyEvaluation> {
        let w = self.tabulate_stochastic(policy)?;
        self.evaluate_table(PolicyTable::Stochastic(&w))
    }

    /// The exact finite-horizon discounted value Σ_{t=0}^{H−1} γ^t E\[R_t\] of a deterministic
    /// stationary policy from every state, by backward recursion
    /// (V_0 = 0, V_{h+1}(x) = R(x, π(x)) + γ E[V_h(x')]).
    ///
    /// # Errors
    /// The policy's own error; [`Error::InvalidAssignment`] when the policy writes an invalid
    /// joint action.
    pub fn evaluate_policy_horizon<O: PolicyOutcome>(
        &self,
        policy: impl FnMut(&[usize], &mut [usize]) -> O,
        horizon: usize,
    ) -> Result<Vec<f64>> {
        let table = self.tabulate(policy)?;
        Ok(self.horizon_table(PolicyTable::Deterministic(&table), horizon))
    }

    /// As [`ExactSolver::evaluate_policy_horizon`] for a flat policy table.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a wrong length, [`Error::InvalidAssignment`] for an
    /// invalid index.
    pub fn evaluate_table_policy_horizon(
        &self,
        policy: &[usize],
        horizon: usize,
    ) -> Result<Vec<f64>> {
        self.check_table_policy(policy)?;
        Ok(self.horizon_table(PolicyTable::Deterministic(policy), horizon))
    }

    /// As [`ExactSolver::evaluate_policy_horizon`] for a stochastic policy (as in
    /// [`ExactSolver::evaluate_stochastic_policy`]).
    ///
    /// # Errors
    /// The policy's own error; [`Error::InvalidInput`] when a row is not a distribution.
    pub fn evaluate_stochastic_policy_horizon<O: PolicyOutcome>(
        &self,
        policy: impl FnMut(&[usize], &mut [f64]) -> O,
        horizon: usize,
    ) -> Result<Vec<f64>> {
        let w = self.tabulate_stochastic(policy)?;
        Ok(self.horizon_table(PolicyTable::Stochastic(&w), horizon))
    }
}

/// What a policy function given to an [`ExactSolver`] evaluation returns: `()` for a policy
/// that cannot fail, or [`Result<()>`](crate::Result), whose error stops the evaluation and is
/// returned by it.
pub trait PolicyOutcome {
    /// The outcome as a result.
    ///
    /// # Errors
    /// The policy's error, for a `Result`.
    fn into_result(self) -> Result<()>;
}

impl PolicyOutcome for () {
    fn into_result(self) -> Result<()> {
        Ok(())
    }
}

impl PolicyOutcome for Result<()> {
    fn into_result(self) -> Result<()> {
        self
    }
}

/// out[z] = Σ_v probs[p_off(z) + v] · t[t_off(z) + v · t_stride_v].
/// One elimination step of the expectation, over `L` value functions at once: `t` and `out`
/// hold `L` interleaved lanes per entry (entry e, lane l at `e · L + l`), and every lane is
/// summed in the same order as a single one (`L = 1` is the single pass), so a lane's values
/// are bit-identical to a single pass of its value function.
#[inline(always)]
fn contract<const L: usize>(c: &Contraction, t: &[f64], probs: &[f64], out: &mut [f64]) {
    let r = c.out_cards.len();
    let d = c.card;
    let sv = c.t_stride_v;
    if r == 0 {
        let mut acc = [0.0; L];
        for (v, &pv) in probs[..d].iter().enumerate() {
            for (a, &x) in acc.iter_mut().zip(&t[v * sv * L..(v * sv + 1) * L]) {
                *a += pv * x;
            }
        }
        out[..L].copy_from_slice(&acc);
        return;
    }
    let inner_card = c.out_cards[r - 1];
    let (its, ips) = (c.t_strides[r - 1], c.p_strides[r - 1]);
    let mut idx = vec![0usize; r - 1];
    let (mut ot, mut op) = (0usize, 0usize);
    for chunk in out.chunks_exact_mut(inner_card * L) {
        if ips == 0 && its == 1 {
            // One CPT row for the whole contiguous inner axis: out = Σ_v p_v · t_v over it, in
            // blocks small enough to stay in L1 while the d terms are added (each source is
            // read once, each output written once; the first term writes, 0 + p·x = p·x).
            // Every entry still sums v = 0, 1, … in order, as the per-entry loop below does.
            let p = &probs[op..op + d];
            let len = chunk.len();
            let mut start = 0;
            while start < len {
                let end = (start + AXPY_BLOCK).min(len);
                let block = &mut chunk[start..end];
                for (v, &pv) in p.iter().enumerate() {
                    let base = (ot + v * sv) * L;
                    let src = &t[base + start..base + end];
                    if v == 0 {
                        for (slot, &x) in block.iter_mut().zip(src) {
                            *slot = pv * x;
                        }
                    } else {
                        for (slot, &x) in block.iter_mut().zip(src) {
                            *slot += pv * x;
                        }
                    }
                }
                start = end;
            }
        } else {
            for (j, slot) in chunk.chunks_exact_mut(L).enumerate() {
                let bt = ot + j * its;
                let p = &probs[op + j * ips..op + j * ips + d];
                let mut acc = [0.0; L];
                for (v, &pv) in p.iter().enumerate() {
                    let src = &t[(bt + v * sv) * L..(bt + v * sv + 1) * L];
                    for (a, &x) in acc.iter_mut().zip(src) {
                        *a += pv * x;
                    }
                }
                slot.copy_from_slice(&acc);
            }
        }
        for ax in (0..r - 1).rev() {
            idx[ax] += 1;
            ot += c.t_strides[ax];
            op += c.p_strides[ax];
            if idx[ax] < c.out_cards[ax] {
                break;
            }
            ot -= c.t_strides[ax] * c.out_cards[ax];
            op -= c.p_strides[ax] * c.out_cards[ax];
            idx[ax] = 0;
        }
    }
}

/// A deterministic policy given by a flat table (one joint-action index per flat state), made
/// by [`ExactSolver::table_policy`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TablePolicy {
    space: FlatSpace,
    table: Vec<usize>,
}

impl TablePolicy {
    /// The flat space the table indexes.
    pub fn space(&self) -> &FlatSpace {
        &self.space
    }

    /// The joint-action index per flat state.
    pub fn table(&self) -> &[usize] {
        &self.table
    }
}

impl crate::mdp::Policy<Vec<usize>> for TablePolicy {
    fn act(
        &self,
        state: &Vec<usize>,
        joint_action: &mut [usize],
        _rng: &mut dyn rand::Rng,
    ) -> Result<()> {
        crate::mdp::policy::check_joint_action_len(
            self.space.action_counts.len(),
            joint_action.len(),
        )?;
        let i = self.space.state_index(state)?;
        self.space.joint_action_into(self.table[i], joint_action)
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        crate::mdp::check_same_action_counts(&self.space.action_counts, action_counts)
    }
}
