//! The matrix-free LSTDQ operator over a compact feature tape.
//!
//! Every indicator or tables block's features are a fixed function of one *entry* of its
//! scope, e = state_index · |A| + action_index. Blocks over the same (state scope, agent
//! scope) share that entry and form a *group*; the tape stores, per sample, one entry per group
//! for φ(x, a) (fixed) and one for φ(x', π(x')) (rewritten by each greedy pass), in the
//! narrowest unsigned type that holds every group's entry count. A product with
//! A = Σ φ (φ − γ φ')ᵀ is then, for a vector v:
//!
//! 1. project: P_g[e] = φ_g(e) · v for every group g and entry e (Σ_g E_g · m_g flops);
//! 2. per sample: t = Σ_g P_g[e_g] − γ Σ_g P_g[e'_g], and H_g[e_g] += t (3 lookups per group);
//! 3. back-project: (A v)_g = Σ_e φ_g(e) H_g[e].
//!
//! Step 2 runs over a fixed number of sample shards, each with its own H, added in shard order:
//! the product does not depend on the number of threads. Across machines, step 2 is local to
//! each shard and the only exchange is the sum of the shards' H (or of their back-projected
//! k-vectors) per product.

use rayon::prelude::*;

use crate::basis::BlockKind;
use crate::error::{Error, Result};
use crate::memory::MemoryEstimate;
use crate::qfunction::LinearQFunction;

/// Blocks merged over the union of their scopes: one entry per sample.
#[derive(Clone, Debug)]
struct Group {
    /// (state variable, stride in entries) of the union state scope.
    state_terms: Vec<(usize, usize)>,
    /// (agent, stride in entries) of the union agent scope.
    action_terms: Vec<(usize, usize)>,
    entries: usize,
    /// Global feature index of each of the group's `m` features.
    features: Vec<usize>,
    /// φ restricted to the group's features for every entry, dense `entries × m`.
    rows: Vec<f64>,
}

impl Group {
    fn m(&self) -> usize {
        self.features.len()
    }

    #[inline]
    fn entry(&self, state: &[usize], action: &[usize]) -> usize {
        let mut e = 0;
        for &(v, s) in &self.state_terms {
            e += state[v] * s;
        }
        for &(a, s) in &self.action_terms {
            e += action[a] * s;
        }
        e
    }
}

/// Most entries of a merged group (union of the scopes of one owner's blocks); owners whose
/// union is larger keep one group per distinct scope.
const MERGE_MAX_ENTRIES: usize = 4096;

/// An unsigned entry type of the tape.
pub(super) trait Idx: Copy + Send + Sync + Default + 'static {
    /// The largest entry count it holds.
    const CAP: usize;
    fn get(self) -> usize;
    fn put(e: usize) -> Self;
}

macro_rules! idx {
    ($t:ty) => {
        impl Idx for $t {
            const CAP: usize = <$t>::MAX as usize + 1;
            #[inline(always)]
            fn get(self) -> usize {
                self as usize
            }
            #[inline(always)]
            fn put(e: usize) -> Self {
                e as $t
            }
        }
    };
}
idx!(u8);
idx!(u16);
idx!(u32);

/// The groups of a Q-function's basis, their dense rows, and the entry layout; `None` when a
/// block is custom (a closure: not tabulated).
#[derive(Clone, Debug)]
pub(super) struct Layout {
    k: usize,
    groups: Vec<Group>,
    /// Start of each group's entries in the projected vector, and the total at the end.
    goff: Vec<usize>,
}

/// Builds one group over the union of the scopes of `members` (block indices).
fn build_group(q: &LinearQFunction, members: &[usize]) -> Group {
    let basis = q.basis();
    let blocks = basis.blocks();
    let mut vars: Vec<usize> = Vec::new();
    let mut agents: Vec<usize> = Vec::new();
    for &b in members {
        vars.extend(blocks[b].state_scope().iter().map(|v| v.index()));
        agents.extend(blocks[b].agent_scope().iter().map(|a| a.index()));
    }
    vars.sort_unstable();
    vars.dedup();
    agents.sort_unstable();
    agents.dedup();
    let scards: Vec<usize> = vars.iter().map(|&v| basis.state_cards()[v]).collect();
    let acards: Vec<usize> = agents.iter().map(|&a| basis.action_counts()[a]).collect();
    let ae: usize = acards.iter().product();
    let se: usize = scards.iter().product();
    let sstr = crate::factor::row_major_strides(&scards);
    let astr = crate::factor::row_major_strides(&acards);
    let state_terms: Vec<(usize, usize)> =
        vars.iter().zip(&sstr).map(|(&v, &s)| (v, s * ae)).collect();
    let action_terms: Vec<(usize, usize)> = agents.iter().copied().zip(astr).collect();
    let mut features = Vec::new();
    for &b in members {
        let off = q.feature_offset(b).unwrap_or(0);
        features.extend(off..off + blocks[b].num_features());
    }
    let m = features.len();
    let entries = se * ae;
    let mut rows = vec![0.0; entries * m];
    // Enumerate the union's assignments, write each member's features of that entry.
    let mut state = vec![0usize; basis.state_cards().len()];
    let mut action = vec![0usize; basis.action_counts().len()];
    for e in 0..entries {
        let (mut si, ai) = (e / ae, e % ae);
        for (j, &v) in vars.iter().enumerate() {
            state[v] = si / sstr[j];
            si %= sstr[j];
        }
        let mut a_rest = ai;
        for (j, &a) in agents.iter().enumerate() {
            let st = action_terms[j].1;
            action[a] = a_rest / st;
            a_rest %= st;
        }
        let row = &mut rows[e * m..(e + 1) * m];
        let mut col = 0;
        for &b in members {
            let blk = &blocks[b];
            let be = blk.state_index(&state) * blk.action_entries() + blk.action_index(&action);
            match blk.kind() {
                BlockKind::Indicator => row[col + be] = 1.0,
                BlockKind::Tables {
                    num_features,
                    values,
                } => row[col..col + num_features]
                    .copy_from_slice(&values[be * num_features..(be + 1) * num_features]),
                _ => {}
            }
            col += blk.num_features();
        }
    }
    Group {
        state_terms,
        action_terms,
        entries,
        features,
        rows,
    }
}

impl Layout {
    pub(super) fn new(q: &LinearQFunction) -> Option<Layout> {
        let basis = q.basis();
        let blocks = basis.blocks();
        if blocks
            .iter()
            .any(|b| !matches!(b.kind(), BlockKind::Indicator | BlockKind::Tables { .. }))
        {
            return None;
        }
        // One group per owner when the union of its blocks' scopes is small; else one per
        // distinct scope of that owner.
        let mut by_owner: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
        for (i, b) in blocks.iter().enumerate() {
            by_owner.entry(b.owner().index()).or_default().push(i);
        }
        let mut groups = Vec::new();
        for members in by_owner.values() {
            let union = build_group_size(q, members);
            if union <= MERGE_MAX_ENTRIES {
                groups.push(build_group(q, members));
            } else {
                let mut by_scope: std::collections::BTreeMap<_, Vec<usize>> = Default::default();
                for &b in members {
                    let key = (
                        blocks[b].state_scope().to_vec(),
                        blocks[b].agent_scope().to_vec(),
                    );
                    by_scope.entry(key).or_default().push(b);
                }
                for ms in by_scope.values() {
                    groups.push(build_group(q, ms));
                }
            }
        }
        let mut goff = Vec::with_capacity(groups.len() + 1);
        let mut acc = 0;
        for g in &groups {
            goff.push(acc);
            acc += g.entries;
        }
        goff.push(acc);
        Some(Layout {
            k: q.num_features(),
            groups,
            goff,
        })
    }

    /// Number of groups (entries per sample and side).
    pub(super) fn num_groups(&self) -> usize {
        self.groups.len()
    }

    /// Bytes of one stored entry.
    pub(super) fn entry_bytes(&self) -> usize {
        let max = self.groups.iter().map(|g| g.entries).max().unwrap_or(0);
        if max <= u8::CAP {
            1
        } else if max <= u16::CAP {
            2
        } else {
            4
        }
    }

    /// Σ_g E_g: length of a projected vector.
    pub(super) fn total_entries(&self) -> usize {
        *self.goff.last().unwrap_or(&0)
    }

    /// Doubles held by the groups' dense rows.
    pub(super) fn row_values(&self) -> usize {
        self.groups.iter().map(|g| g.rows.len()).sum()
    }

    /// Writes every group's entry of (state, action) into `out` (valid state and action).
    fn entries_into<I: Idx>(&self, state: &[usize], action: &[usize], out: &mut [I]) {
        for (g, o) in self.groups.iter().zip(out) {
            *o = I::put(g.entry(state, action));
        }
    }

    /// P_g[e] = φ_g(e) · v.
    fn project(&self, v: &[f64], p: &mut [f64]) {
        let mut vg = Vec::new();
        for (g, grp) in self.groups.iter().enumerate() {
            vg.clear();
            vg.extend(grp.features.iter().map(|&f| v[f]));
            let pg = &mut p[self.goff[g]..self.goff[g + 1]];
            for (pe, row) in pg.iter_mut().zip(grp.rows.chunks_exact(grp.m().max(1))) {
                *pe = row.iter().zip(&vg).map(|(a, b)| a * b).sum::<f64>();
            }
        }
    }

    /// y = Σ_g Σ_e φ_g(e) H_g[e] (overwrites y).
    fn back_project(&self, h: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let mut yg = Vec::new();
        for (g, grp) in self.groups.iter().enumerate() {
            let hg = &h[self.goff[g]..self.goff[g + 1]];
            yg.clear();
            yg.resize(grp.m(), 0.0);
            for (he, row) in hg.iter().zip(grp.rows.chunks_exact(grp.m().max(1))) {
                if *he != 0.0 {
                    for (ye, t) in yg.iter_mut().zip(row) {
                        *ye += he * t;
                    }
                }
            }
            for (&f, v) in grp.features.iter().zip(&yg) {
                y[f] += v;
            }
        }
    }

    /// Adds scale · φ_f(e) φ_f(e2) for every feature f of group g into `diag`.
    fn add_diag_product(&self, g: usize, e: usize, e2: usize, scale: f64, diag: &mut [f64]) {
        let grp = &self.groups[g];
        let m = grp.m();
        let r1 = &grp.rows[e * m..(e + 1) * m];
        let r2 = &grp.rows[e2 * m..(e2 + 1) * m];
        for ((&f, a), b) in grp.features.iter().zip(r1).zip(r2) {
            diag[f] += scale * a * b;
        }
    }
}

/// Entries of the union of `members`' scopes.
fn build_group_size(q: &LinearQFunction, members: &[usize]) -> usize {
    let basis = q.basis();
    let mut vars: Vec<usize> = Vec::new();
    let mut agents: Vec<usize> = Vec::new();
    for &b in members {
        vars.extend(basis.blocks()[b].state_scope().iter().map(|v| v.index()));
        agents.extend(basis.blocks()[b].agent_scope().iter().map(|a| a.index()));
    }
    vars.sort_unstable();
    vars.dedup();
    agents.sort_unstable();
    agents.dedup();
    let mut e: usize = 1;
    for &v in &vars {
        e = e.saturating_mul(basis.state_cards()[v]);
    }
    for &a in &agents {
        e = e.saturating_mul(basis.action_counts()[a]);
    }
    e
}

/// A shard's sample range and its φ' entries.
pub(super) type ShardSlice<'a, I> = (std::ops::Range<usize>, &'a mut [I]);

/// The entries of every sample, for φ(x, a) and for φ(x', π(x')).
#[derive(Clone, Debug)]
pub(super) struct Tape<I> {
    layout: Layout,
    cur: Vec<I>,
    next: Vec<I>,
    terminal: Vec<bool>,
    rewards: Vec<f64>,
    /// Shard boundaries (fixed: they set the summation order).
    ranges: Vec<std::ops::Range<usize>>,
}

/// Predicted bytes of a tape of `samples` samples over `layout` with `shards` shards.
pub(super) fn tape_estimate(layout: &Layout, samples: usize, shards: usize) -> MemoryEstimate {
    let mut e = MemoryEstimate::new("LSPI feature tape");
    let g = layout.num_groups() as u128;
    e.add_bytes(2 * g * samples as u128 * layout.entry_bytes() as u128);
    e.add::<f64>(samples);
    e.add::<bool>(samples);
    // Per shard a histogram H, plus the projection, the groups' rows and the operator's
    // k-vectors.
    e.add_u128::<f64>((shards as u128 + 1) * layout.total_entries() as u128);
    e.add::<f64>(layout.row_values());
    e.add_u128::<f64>(4 * layout.k as u128);
    e
}

impl<I: Idx> Tape<I> {
    /// An empty tape with room for `samples` samples.
    pub(super) fn with_capacity(layout: Layout, samples: usize, shards: usize) -> Self {
        let g = layout.num_groups();
        let shards = shards.clamp(1, samples.max(1));
        let ranges = (0..shards)
            .map(|s| s * samples / shards..(s + 1) * samples / shards)
            .collect();
        Tape {
            cur: Vec::with_capacity(samples * g),
            next: Vec::with_capacity(samples * g),
            terminal: Vec::with_capacity(samples),
            rewards: Vec::with_capacity(samples),
            layout,
            ranges,
        }
    }

    /// Appends a sample (valid state and action; φ' is set by [`set_next`](Self::set_next)).
    pub(super) fn push(&mut self, state: &[usize], action: &[usize], reward: f64, terminal: bool) {
        let g = self.layout.num_groups();
        let start = self.cur.len();
        self.cur.resize(start + g, I::default());
        self.next.resize(start + g, I::default());
        let Tape { layout, cur, .. } = self;
        layout.entries_into(state, action, &mut cur[start..]);
        self.terminal.push(terminal);
        self.rewards.push(reward);
    }

    pub(super) fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Re-cuts the shards for the samples actually pushed.
    pub(super) fn reshard(&mut self, shards: usize) {
        let n = self.len();
        let shards = shards.clamp(1, n.max(1));
        self.ranges = (0..shards)
            .map(|s| s * n / shards..(s + 1) * n / shards)
            .collect();
    }

    pub(super) fn num_features(&self) -> usize {
        self.layout.k
    }

    /// Length of a projected vector (Σ_g E_g).
    pub(super) fn projection_len(&self) -> usize {
        self.layout.total_entries()
    }

    pub(super) fn ranges(&self) -> &[std::ops::Range<usize>] {
        &self.ranges
    }

    pub(super) fn is_terminal(&self, i: usize) -> bool {
        self.terminal[i]
    }

    /// Writes φ(x', a') of sample `i`'s entries into `out`, returns whether they changed.
    pub(super) fn next_entries(
        layout: &Layout,
        state: &[usize],
        action: &[usize],
        out: &mut [I],
    ) -> bool {
        let mut changed = false;
        for (grp, o) in layout.groups.iter().zip(out) {
            let e = I::put(grp.entry(state, action));
            changed |= o.get() != e.get();
            *o = e;
        }
        changed
    }

    /// The layout and the φ' entries split by shard, for a greedy pass to rewrite.
    pub(super) fn next_by_shard(&mut self) -> (&Layout, Vec<ShardSlice<'_, I>>) {
        let g = self.layout.num_groups();
        let mut rest: &mut [I] = &mut self.next;
        let mut parts = Vec::with_capacity(self.ranges.len());
        for r in &self.ranges {
            let (head, tail) = rest.split_at_mut(r.len() * g);
            parts.push((r.clone(), head));
            rest = tail;
        }
        (&self.layout, parts)
    }

    /// b = Σ φ r.
    pub(super) fn rhs(&self) -> Vec<f64> {
        let l = &self.layout;
        let g = l.num_groups();
        let mut h = vec![0.0; l.total_entries()];
        for (s, &r) in self.rewards.iter().enumerate() {
            for (j, e) in self.cur[s * g..(s + 1) * g].iter().enumerate() {
                h[l.goff[j] + e.get()] += r;
            }
        }
        let mut b = vec![0.0; l.k];
        l.back_project(&h, &mut b);
        b
    }

    /// diag(A) = Σ φ_i (φ_i − γ φ'_i), summed over shards in order.
    pub(super) fn diagonal(&self, gamma: f64) -> Vec<f64> {
        let l = &self.layout;
        let g = l.num_groups();
        let parts: Vec<Vec<f64>> = self
            .ranges
            .par_iter()
            .map(|r| {
                let mut d = vec![0.0; l.k];
                for s in r.clone() {
                    let cur = &self.cur[s * g..(s + 1) * g];
                    let next = &self.next[s * g..(s + 1) * g];
                    for j in 0..g {
                        let e = cur[j].get();
                        l.add_diag_product(j, e, e, 1.0, &mut d);
                        if !self.terminal[s] {
                            l.add_diag_product(j, e, next[j].get(), -gamma, &mut d);
                        }
                    }
                }
                d
            })
            .collect();
        let mut d = vec![0.0; l.k];
        for p in parts {
            d.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
        }
        d
    }

    /// y = A v (no ridge), with `p` a projection buffer and `hs` one histogram per shard.
    pub(super) fn apply(
        &self,
        gamma: f64,
        v: &[f64],
        y: &mut [f64],
        p: &mut [f64],
        hs: &mut [Vec<f64>],
    ) {
        let l = &self.layout;
        let g = l.num_groups();
        l.project(v, p);
        let p: &[f64] = p;
        let goff = &l.goff[..g];
        hs.par_iter_mut()
            .zip(self.ranges.par_iter())
            .for_each(|(h, r)| {
                h.fill(0.0);
                for s in r.clone() {
                    let cur = &self.cur[s * g..(s + 1) * g];
                    let mut t = 0.0;
                    for (o, e) in goff.iter().zip(cur) {
                        t += p[o + e.get()];
                    }
                    if !self.terminal[s] {
                        let next = &self.next[s * g..(s + 1) * g];
                        let mut t2 = 0.0;
                        for (o, e) in goff.iter().zip(next) {
                            t2 += p[o + e.get()];
                        }
                        t -= gamma * t2;
                    }
                    for (o, e) in goff.iter().zip(cur) {
                        h[o + e.get()] += t;
                    }
                }
            });
        // No shard (an empty corpus) leaves the product at zero.
        let Some((first, rest)) = hs.split_first_mut() else {
            y.fill(0.0);
            return;
        };
        for h in rest.iter() {
            first.iter_mut().zip(h).for_each(|(a, b)| *a += b);
        }
        l.back_project(first, y);
    }
}

/// [`Error::ResourceLimit`] unless every entry of the layout fits `I`.
pub(super) fn fits<I: Idx>(layout: &Layout) -> Result<()> {
    let max = layout.groups.iter().map(|g| g.entries).max().unwrap_or(0);
    if max > I::CAP {
        return Err(Error::ResourceLimit {
            what: "LSPI feature tape (entries of one scope)".into(),
            needed: max as u128,
            cap: I::CAP as u128,
        });
    }
    Ok(())
}
