//! Local TD errors for [`TdStep::update_local`](super::TdStep::update_local): each agent's
//! terms learn the agent's own reward, with the errors shared among the feature blocks as the
//! agent-based update of Kok & Vlassis (JMLR 2006) shares them among the edges.
//!
//! Agent j's local Q-function is the share of every block b it belongs to,
//! Q_j = Σ_{b ∋ j} Q_b / |K_b|, where K_b is the set of agents block b serves
//! ([`LocalCredit`]); the shares sum to Q. Its error is
//! δ_j = r_j + γ Q_j(x', a*) − Q_j(x, a) with a* the *joint* greedy action at x', and block b
//! moves by the mean of its agents' normalised errors:
//! w_b ← w_b + α · (1/|K_b|) Σ_{j ∈ K_b} δ_j / max(1, ν_j) · φ_b(x, a),
//! ν_j = Σ_{b ∋ j} ‖φ_b(x, a)‖² / |K_b| (agent j's share of the feature norm). Agent j's own
//! error then moves Q_j by at most α δ_j toward its target, whatever the number of agents (a
//! normalised LMS step per agent); the errors of the agents it shares blocks with move it
//! too, each by at most the same bound, and their number is the degree of j in the blocks'
//! scopes, not n. The team error Σ_j δ_j = δ couples every feature to every
//! agent's reward; the local errors couple a block only to the agents it serves, which kept
//! coordinated Q-learning stable on SysAdmin at n = 5 to 50 where the team error diverged.

use serde::{Deserialize, Serialize};

use super::program::StepKind;
use super::{LinearQFunction, QWorkspace, STATE_ONLY};

/// Which agents each feature block serves in [`TdStep::update_local`](super::TdStep::update_local).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[non_exhaustive]
pub enum LocalCredit {
    /// Its owner and every agent whose action it reads (the agent-based update of Kok &
    /// Vlassis, 2006, over the blocks' agent scopes). A block over the actions of i and
    /// i + 1 learns a share of both agents' rewards, so an agent whose reward depends on a
    /// neighbour's state is served by the blocks that see that neighbour.
    #[default]
    Scope,
    /// Its owner only: agent j's local Q-function is the sum of the blocks it owns (the
    /// local variant of Guestrin, Lagoudakis & Parr, 2002). Measured on a supply line of
    /// three stages (`env::zoo::SupplyChain`) it reached q = 0.68 where [`Scope`](Self::Scope)
    /// reached 0.96: a stage's transfer revenue depends on its customer's stock, which only
    /// the customer's blocks see.
    Owner,
}

/// Per block, the agents it serves (CSR), and 1 / |K_b|.
#[derive(Clone, Debug)]
pub(super) struct Sharing {
    pub(super) credit: LocalCredit,
    starts: Vec<usize>,
    agents: Vec<usize>,
    pub(super) inv: Vec<f64>,
}

impl Sharing {
    pub(super) fn new(q: &LinearQFunction, credit: LocalCredit) -> Self {
        let mut starts = vec![0];
        let mut agents = Vec::new();
        let mut inv = Vec::new();
        for b in q.basis.blocks() {
            let before = agents.len();
            agents.push(b.owner().index());
            if credit == LocalCredit::Scope {
                agents.extend(b.agent_scope().iter().map(|a| a.index()));
            }
            agents[before..].sort_unstable();
            let mut k = before;
            for i in before..agents.len() {
                if i == before || agents[i] != agents[k - 1] {
                    agents[k] = agents[i];
                    k += 1;
                }
            }
            agents.truncate(k);
            starts.push(agents.len());
            inv.push(1.0 / (k - before) as f64);
        }
        Sharing {
            credit,
            starts,
            agents,
            inv,
        }
    }

    /// The agents block `b` serves.
    #[inline]
    pub(super) fn agents(&self, b: usize) -> &[usize] {
        &self.agents[self.starts[b]..self.starts[b + 1]]
    }

    /// Per agent j and each of the three inputs, Σ_{b ∋ j} `per_block[b]` / |K_b|, into the
    /// matching output (zeroed first), in one pass over the blocks.
    pub(super) fn to_agents(&self, per_block: [&[f64]; 3], out: [&mut [f64]; 3]) {
        let [o0, o1, o2] = out;
        o0.fill(0.0);
        o1.fill(0.0);
        o2.fill(0.0);
        let [p0, p1, p2] = per_block;
        for b in 0..self.inv.len() {
            let inv = self.inv[b];
            let (s0, s1, s2) = (p0[b] * inv, p1[b] * inv, p2[b] * inv);
            for &j in self.agents(b) {
                o0[j] += s0;
                o1[j] += s1;
                o2[j] += s2;
            }
        }
    }

    /// Per block, α · (1/|K_b|) Σ_{j ∈ K_b} δ_j / max(1, ν_j), into `out`.
    pub(super) fn block_scales(&self, alpha: f64, delta: &[f64], nu: &[f64], out: &mut [f64]) {
        for (b, o) in out.iter_mut().enumerate() {
            let sum: f64 = self
                .agents(b)
                .iter()
                .map(|&j| delta[j] / nu[j].max(1.0))
                .sum();
            *o = alpha * self.inv[b] * sum;
        }
    }
}

impl LinearQFunction {
    /// Per block, Q_b(x', a') at the state of the last per-block sweep, from the block tables
    /// it left (swept sessions, the weights of the sweep).
    pub(super) fn block_values_next(&self, ws: &QWorkspace, action: &[usize], q: &mut [f64]) {
        let prog = &self.program;
        for (k, st) in prog.steps.iter().enumerate() {
            q[k] = match st.kind {
                StepKind::Custom | StepKind::Real => 0.0,
                _ => ws.block_q[self.block_phi_offsets[k] + prog.entry(st, action)],
            };
        }
    }

    /// Turns the per-block sweep's tables of x' into those of the weights after the local
    /// update: Q(x', ·) += Σ_b `scales[b]` · φ_b(x, a) · φ_b(x', ·).
    pub(super) fn td_correct_blocks(&self, ws: &mut QWorkspace, scales: &[f64]) {
        let QWorkspace {
            elim,
            block_phi,
            constant,
            ..
        } = ws;
        let tables = elim.sorted_factor_tables_mut();
        for &(k, out) in &self.sweep_order {
            let c = scales[k];
            let o = self.block_phi_offsets[k];
            let ae = self.program.steps[k].action_entries;
            if out == STATE_ONLY {
                *constant += c * block_phi[o];
            } else {
                for (t, p) in tables[out..out + ae].iter_mut().zip(&block_phi[o..o + ae]) {
                    *t += c * p;
                }
            }
        }
    }

    /// w_b += `scales[b]` · φ_b of the last sweep's (x, a), block by block.
    pub(super) fn apply_pending_blocks(&mut self, ws: &QWorkspace, scales: &[f64]) {
        for (k, st) in self.program.steps.iter().enumerate() {
            let c = scales[k];
            match st.kind {
                StepKind::Tables => {
                    let r = st.weights..st.weights + st.k;
                    for (w, p) in self.weights[r.clone()].iter_mut().zip(&ws.saved_phi[r]) {
                        *w += c * p;
                    }
                }
                StepKind::Indicator => self.weights[ws.entries[k]] += c,
                StepKind::Custom | StepKind::Real => {}
            }
        }
    }

    /// The block of every feature.
    pub(super) fn feature_blocks(&self) -> Vec<usize> {
        let mut out = vec![0; self.num_features()];
        for b in 0..self.basis.blocks().len() {
            out[self.offsets[b]..self.offsets[b + 1]].fill(b);
        }
        out
    }
}
