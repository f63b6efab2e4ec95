//! The matrix-free LSTDQ operator over a compact feature tape.
//!
//! Every indicator or tables block's features are a fixed function of one *entry* of its
//! scope, e = state_index · |A| + action_index. Blocks of one owner are merged over the union
//! of their scopes into a feature *group* (its dense rows φ_g(e)); neighbouring groups whose
//! scopes overlap are merged further into a *slot* while the union stays small
//! ([`SLOT_MAX_ENTRIES`]): a slot entry fixes the entry of each of its groups, so the tape
//! stores one entry per slot and sample for φ(x, a) (fixed) and one for φ(x', π(x'))
//! (rewritten by each greedy pass), in the narrowest unsigned type that holds every slot's
//! entry count. On a SysAdmin ring with the pair basis a group has 324 entries and a slot of
//! two neighbouring machines 1 944: half the look-ups and half the tape of one entry per group.
//!
//! A product with A = Σ φ (φ − γ φ')ᵀ is then, for a vector v:
//!
//! 1. project: P_g[e] = φ_g(e) · v for every group g and entry e (Σ_g E_g · m_g flops), and
//!    P_s[e] = Σ_{g ∈ s} P_g[e_g(e)] for every slot;
//! 2. per sample: t = Σ_s P_s[e_s] − γ Σ_s P_s[e'_s], and H_s[e_s] += t (3 look-ups per slot);
//! 3. back-project: H_g[e_g(e)] += H_s[e], then (A v)_g = Σ_e φ_g(e) H_g[e].
//!
//! The tape is laid out in blocks of samples ([`BLOCK`]), slot-major within a block: step 2
//! runs slot by slot over a block, so the slot's P and H (a few KB) stay in the L1 cache while
//! the entries stream by. It runs over a fixed number of sample shards (whole blocks), each
//! with its own H, added in shard order: the product does not depend on the number of
//! threads. Across machines, step 2 is local to each shard and the only exchange is the sum of
//! the shards' H (or of their back-projected k-vectors) per product.

use rayon::prelude::*;

use crate::basis::BlockKind;
use crate::error::{Error, Result};
use crate::memory::MemoryEstimate;
use crate::qfunction::LinearQFunction;

/// Blocks of one owner merged over the union of their scopes.
#[derive(Clone, Debug)]
struct Group {
    /// (state variable, stride in entries) of the union state scope.
    state_terms: Vec<(usize, usize)>,
    /// (agent, stride in entries) of the union agent scope, agents ascending.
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
        state_part(&self.state_terms, state) + action_part(&self.action_terms, action)
    }
}

#[inline]
fn state_part(terms: &[(usize, usize)], state: &[usize]) -> usize {
    terms.iter().map(|&(v, s)| state[v] * s).sum()
}

#[inline]
fn action_part(terms: &[(usize, usize)], action: &[usize]) -> usize {
    terms.iter().map(|&(a, s)| action[a] * s).sum()
}

/// Groups merged over the union of their scopes: one tape entry per sample.
#[derive(Clone, Debug)]
struct Slot {
    state_terms: Vec<(usize, usize)>,
    action_terms: Vec<(usize, usize)>,
    entries: usize,
    /// The member groups (indices into `Layout::groups`).
    members: Vec<usize>,
    /// For a slot of several groups, each member's entry of every slot entry
    /// (`members.len() × entries`, member-major); empty for a slot of one group (identity).
    maps: Vec<u32>,
}

impl Slot {
    #[inline]
    fn entry(&self, state: &[usize], action: &[usize]) -> usize {
        state_part(&self.state_terms, state) + action_part(&self.action_terms, action)
    }
}

/// Most entries of a merged group (union of the scopes of one owner's blocks); owners whose
/// union is larger keep one group per distinct scope.
const MERGE_MAX_ENTRIES: usize = 4096;

/// Most entries of a slot of several groups (at 8 192 a slot's projected values and histogram
/// take 64 KB each; on SysAdmin rings a slot has 5 832 entries, 46 KB).
pub(super) const SLOT_MAX_ENTRIES: usize = 8192;

/// Samples per tape block (the last block of a small corpus is shorter).
pub(super) const BLOCK: usize = 512;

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

/// The groups and slots of a Q-function's basis, their dense rows, and the entry layout.
#[derive(Clone, Debug)]
pub(super) struct Layout {
    k: usize,
    groups: Vec<Group>,
    /// Start of each group's entries in a group-projected vector, and the total at the end.
    goff: Vec<usize>,
    slots: Vec<Slot>,
    /// Start of each slot's entries in a slot-projected vector, and the total at the end.
    soff: Vec<usize>,
    /// Start of each group's features in a group-local feature vector (group order).
    moff: Vec<usize>,
}

/// Sorted, deduplicated union of the state and agent scopes of `members` (block indices).
fn union_scope(q: &LinearQFunction, members: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let blocks = q.basis().blocks();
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
    (vars, agents)
}

/// Entries of a scope (saturating).
fn scope_entries(q: &LinearQFunction, vars: &[usize], agents: &[usize]) -> usize {
    let basis = q.basis();
    let mut e: usize = 1;
    for &v in vars {
        e = e.saturating_mul(basis.state_cards()[v]);
    }
    for &a in agents {
        e = e.saturating_mul(basis.action_counts()[a]);
    }
    e
}

/// Row-major (state, action) terms of a scope: entry = state_index · |A| + action_index.
type Terms = (Vec<(usize, usize)>, Vec<(usize, usize)>, usize);

fn scope_terms(q: &LinearQFunction, vars: &[usize], agents: &[usize]) -> Terms {
    let basis = q.basis();
    let scards: Vec<usize> = vars.iter().map(|&v| basis.state_cards()[v]).collect();
    let acards: Vec<usize> = agents.iter().map(|&a| basis.action_counts()[a]).collect();
    let ae: usize = acards.iter().product();
    let se: usize = scards.iter().product();
    let sstr = crate::factor::row_major_strides(&scards);
    let astr = crate::factor::row_major_strides(&acards);
    let state_terms = vars.iter().zip(&sstr).map(|(&v, &s)| (v, s * ae)).collect();
    let action_terms = agents.iter().copied().zip(astr).collect();
    (state_terms, action_terms, se * ae)
}

/// Writes the state and action values of `entry` of a scope into `state` and `action`.
fn decode(
    entry: usize,
    state_terms: &[(usize, usize)],
    action_terms: &[(usize, usize)],
    state: &mut [usize],
    action: &mut [usize],
) {
    let mut rest = entry;
    for &(v, s) in state_terms {
        state[v] = rest / s;
        rest %= s;
    }
    for &(a, s) in action_terms {
        action[a] = rest / s;
        rest %= s;
    }
}

/// Builds one group over the union of the scopes of `members` (block indices).
fn build_group(q: &LinearQFunction, members: &[usize]) -> Group {
    let basis = q.basis();
    let blocks = basis.blocks();
    let (vars, agents) = union_scope(q, members);
    let (state_terms, action_terms, entries) = scope_terms(q, &vars, &agents);
    let mut features = Vec::new();
    for &b in members {
        let off = q.feature_offset(b).unwrap_or(0);
        features.extend(off..off + blocks[b].num_features());
    }
    let m = features.len();
    let mut rows = vec![0.0; entries * m];
    // Enumerate the union's assignments, write each member's features of that entry.
    let mut state = vec![0usize; basis.state_cards().len()];
    let mut action = vec![0usize; basis.action_counts().len()];
    for e in 0..entries {
        decode(e, &state_terms, &action_terms, &mut state, &mut action);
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

/// Union (sorted variables, sorted agents) of two groups' scopes.
fn group_union(a: &(Vec<usize>, Vec<usize>), g: &Group) -> (Vec<usize>, Vec<usize>) {
    let mut vars = a.0.clone();
    vars.extend(g.state_terms.iter().map(|t| t.0));
    vars.sort_unstable();
    vars.dedup();
    let mut agents = a.1.clone();
    agents.extend(g.action_terms.iter().map(|t| t.0));
    agents.sort_unstable();
    agents.dedup();
    (vars, agents)
}

/// A slot over `members` (group indices) whose union scope is `scope`.
fn build_slot(
    q: &LinearQFunction,
    groups: &[Group],
    members: Vec<usize>,
    scope: &(Vec<usize>, Vec<usize>),
) -> Slot {
    let (state_terms, action_terms, entries) = scope_terms(q, &scope.0, &scope.1);
    let mut maps = Vec::new();
    if members.len() > 1 {
        let mut state = vec![0usize; q.basis().state_cards().len()];
        let mut action = vec![0usize; q.basis().action_counts().len()];
        maps = vec![0u32; members.len() * entries];
        for e in 0..entries {
            decode(e, &state_terms, &action_terms, &mut state, &mut action);
            for (j, &g) in members.iter().enumerate() {
                // A member's entries are at most the slot's (≤ SLOT_MAX_ENTRIES): they fit u32.
                maps[j * entries + e] = groups[g].entry(&state, &action) as u32;
            }
        }
    }
    Slot {
        state_terms,
        action_terms,
        entries,
        members,
        maps,
    }
}

/// Slots: consecutive groups (in owner order) are merged while their scopes overlap and the
/// union has at most [`SLOT_MAX_ENTRIES`] entries.
fn build_slots(q: &LinearQFunction, groups: &[Group]) -> Vec<Slot> {
    let mut slots = Vec::new();
    let mut members: Vec<usize> = Vec::new();
    let mut scope: (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
    for (g, grp) in groups.iter().enumerate() {
        if !members.is_empty() {
            let overlaps = grp
                .state_terms
                .iter()
                .any(|t| scope.0.binary_search(&t.0).is_ok())
                || grp
                    .action_terms
                    .iter()
                    .any(|t| scope.1.binary_search(&t.0).is_ok());
            let union = group_union(&scope, grp);
            if overlaps && scope_entries(q, &union.0, &union.1) <= SLOT_MAX_ENTRIES {
                members.push(g);
                scope = union;
                continue;
            }
            slots.push(build_slot(q, groups, std::mem::take(&mut members), &scope));
        }
        members.push(g);
        scope = group_union(&(Vec::new(), Vec::new()), grp);
    }
    if !members.is_empty() {
        slots.push(build_slot(q, groups, members, &scope));
    }
    slots
}

fn offsets(sizes: impl Iterator<Item = usize>) -> Vec<usize> {
    let mut off = vec![0];
    let mut acc = 0;
    for s in sizes {
        acc += s;
        off.push(acc);
    }
    off
}

impl Layout {
    /// The layout of `q`'s basis; `None` when a block is custom (a closure: not tabulated).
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
            let (vars, agents) = union_scope(q, members);
            if scope_entries(q, &vars, &agents) <= MERGE_MAX_ENTRIES {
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
        let slots = build_slots(q, &groups);
        Some(Layout {
            k: q.num_features(),
            goff: offsets(groups.iter().map(|g| g.entries)),
            soff: offsets(slots.iter().map(|s| s.entries)),
            moff: offsets(groups.iter().map(Group::m)),
            groups,
            slots,
        })
    }

    /// Number of slots (entries per sample and side).
    pub(super) fn num_slots(&self) -> usize {
        self.slots.len()
    }

    /// Number of feature groups.
    pub(super) fn num_groups(&self) -> usize {
        self.groups.len()
    }

    /// Bytes of one stored entry.
    pub(super) fn entry_bytes(&self) -> usize {
        let max = self.slots.iter().map(|s| s.entries).max().unwrap_or(0);
        if max <= u8::CAP {
            1
        } else if max <= u16::CAP {
            2
        } else {
            4
        }
    }

    /// Σ_s E_s: length of a slot-projected vector.
    pub(super) fn slot_entries(&self) -> usize {
        *self.soff.last().unwrap_or(&0)
    }

    /// Σ_g E_g: length of a group-projected vector.
    pub(super) fn group_entries(&self) -> usize {
        *self.goff.last().unwrap_or(&0)
    }

    /// Doubles held by the groups' dense rows, and u32s by the slots' maps.
    fn table_bytes(&self) -> u128 {
        let rows: usize = self.groups.iter().map(|g| g.rows.len()).sum();
        let maps: usize = self.slots.iter().map(|s| s.maps.len()).sum();
        8 * rows as u128 + 4 * maps as u128
    }

    /// Group g's agent scope (ascending) and the range of its entries in a group-projected
    /// vector.
    pub(super) fn group_agents(&self, g: usize) -> impl Iterator<Item = usize> + '_ {
        self.groups[g].action_terms.iter().map(|t| t.0)
    }

    /// Offset in a group-projected vector of group g's action table at `state`: its
    /// entries for every joint action of its agents, row-major over the ascending agents.
    #[inline]
    pub(super) fn group_table_start(&self, g: usize, state: &[usize]) -> usize {
        self.goff[g] + state_part(&self.groups[g].state_terms, state)
    }

    /// P_g[e] = φ_g(e) · v for every group (`pg`, length [`group_entries`](Self::group_entries)).
    pub(super) fn project_groups(&self, v: &[f64], pg: &mut [f64]) {
        let mut vg = Vec::new();
        for (g, grp) in self.groups.iter().enumerate() {
            vg.clear();
            vg.extend(grp.features.iter().map(|&f| v[f]));
            let out = &mut pg[self.goff[g]..self.goff[g + 1]];
            for (pe, row) in out.iter_mut().zip(grp.rows.chunks_exact(grp.m().max(1))) {
                *pe = row.iter().zip(&vg).map(|(a, b)| a * b).sum::<f64>();
            }
        }
    }

    /// P_s[e] = Σ_{g ∈ s} P_g[e_g(e)] for every slot, from the group projection `pg`.
    fn project_slots(&self, pg: &[f64], ps: &mut [f64]) {
        for (s, slot) in self.slots.iter().enumerate() {
            let out = &mut ps[self.soff[s]..self.soff[s + 1]];
            if slot.maps.is_empty() {
                let g = slot.members[0];
                out.copy_from_slice(&pg[self.goff[g]..self.goff[g + 1]]);
                continue;
            }
            out.fill(0.0);
            for (j, &g) in slot.members.iter().enumerate() {
                let pgg = &pg[self.goff[g]..self.goff[g + 1]];
                let map = &slot.maps[j * slot.entries..(j + 1) * slot.entries];
                for (o, &e) in out.iter_mut().zip(map) {
                    *o += pgg[e as usize];
                }
            }
        }
    }

    /// y = Σ_g Σ_e φ_g(e) H_g[e] with H_g gathered from the slot histogram `hs` (overwrites
    /// `hg` and `y`).
    fn back_project(&self, hs: &[f64], hg: &mut [f64], y: &mut [f64]) {
        self.slots_to_groups(hs, hg);
        y.fill(0.0);
        let mut yg = Vec::new();
        for (g, grp) in self.groups.iter().enumerate() {
            let hgg = &hg[self.goff[g]..self.goff[g + 1]];
            yg.clear();
            yg.resize(grp.m(), 0.0);
            for (he, row) in hgg.iter().zip(grp.rows.chunks_exact(grp.m().max(1))) {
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

    /// H_g[e_g(e)] = Σ over slot entries e of H_s[e] (overwrites `hg`).
    fn slots_to_groups(&self, hs: &[f64], hg: &mut [f64]) {
        hg.fill(0.0);
        for (s, slot) in self.slots.iter().enumerate() {
            let hss = &hs[self.soff[s]..self.soff[s + 1]];
            if slot.maps.is_empty() {
                let g = slot.members[0];
                hg[self.goff[g]..self.goff[g + 1]].copy_from_slice(hss);
                continue;
            }
            for (j, &g) in slot.members.iter().enumerate() {
                let hgg = &mut hg[self.goff[g]..self.goff[g + 1]];
                let map = &slot.maps[j * slot.entries..(j + 1) * slot.entries];
                for (&h, &e) in hss.iter().zip(map) {
                    hgg[e as usize] += h;
                }
            }
        }
    }

    /// Length of a group-local feature vector (k: the groups partition the features).
    pub(super) fn cross_len(&self) -> usize {
        *self.moff.last().unwrap_or(&0)
    }

    /// acc += φ_i(e) (φ_i(e_new) − φ_i(e_old)) for every feature i of slot s's groups, at
    /// slot entries e (φ) and e_old → e_new (φ').
    #[inline]
    fn add_cross_delta(&self, s: usize, e: usize, e_old: usize, e_new: usize, acc: &mut [f64]) {
        for (mi, &gi) in self.slots[s].members.iter().enumerate() {
            let grp = &self.groups[gi];
            let m = grp.m();
            let (ge, go, gn) = (
                self.member_entry(s, mi, e),
                self.member_entry(s, mi, e_old),
                self.member_entry(s, mi, e_new),
            );
            if go == gn {
                continue;
            }
            let r1 = &grp.rows[ge * m..(ge + 1) * m];
            let ro = &grp.rows[go * m..(go + 1) * m];
            let rn = &grp.rows[gn * m..(gn + 1) * m];
            let a = &mut acc[self.moff[gi]..self.moff[gi + 1]];
            for (((a, x), o), n) in a.iter_mut().zip(r1).zip(ro).zip(rn) {
                *a += x * (n - o);
            }
        }
    }

    /// diag(A) = own − γ · cross, from the parts of [`Tape::diagonal_parts`].
    pub(super) fn diagonal(&self, own: &[f64], cross: &[f64], gamma: f64) -> Vec<f64> {
        let mut d = own.to_vec();
        for (gi, grp) in self.groups.iter().enumerate() {
            for (i, &f) in grp.features.iter().enumerate() {
                d[f] -= gamma * cross[self.moff[gi] + i];
            }
        }
        d
    }

    /// Member group j's entry of slot s's entry e.
    #[inline]
    fn member_entry(&self, s: usize, j: usize, e: usize) -> usize {
        let slot = &self.slots[s];
        if slot.maps.is_empty() {
            e
        } else {
            slot.maps[j * slot.entries + e] as usize
        }
    }
}

/// A shard's sample range, its φ' entries and its φ entries (from the shard's first block).
pub(super) type ShardSlice<'a, I> = (std::ops::Range<usize>, &'a mut [I], &'a [I]);

/// What [`Tape::next_by_shard`] hands a greedy pass: the layout, the block length, whether
/// each sample's x' is terminal, and the shards' slices.
pub(super) type NextByShard<'a, I> = (&'a Layout, usize, &'a [bool], Vec<ShardSlice<'a, I>>);

/// The entries of every sample, for φ(x, a) and for φ(x', π(x')).
#[derive(Clone, Debug)]
pub(super) struct Tape<I> {
    layout: Layout,
    /// Samples per block.
    block: usize,
    /// Blocked, slot-major within a block: sample s, slot j at
    /// `(s / block) · block · slots + j · block + s % block` (the last block is padded).
    cur: Vec<I>,
    next: Vec<I>,
    terminal: Vec<bool>,
    rewards: Vec<f64>,
    /// Shard boundaries, whole blocks (fixed: they set the summation order).
    ranges: Vec<std::ops::Range<usize>>,
}

/// Samples per block of a tape built for `samples` samples.
fn block_for(samples: usize) -> usize {
    BLOCK.min(samples.max(1))
}

/// Predicted bytes of a tape of `samples` samples over `layout` with `shards` shards.
pub(super) fn tape_estimate(layout: &Layout, samples: usize, shards: usize) -> MemoryEstimate {
    let mut e = MemoryEstimate::new("LSPI feature tape");
    let g = layout.num_slots() as u128;
    let block = block_for(samples) as u128;
    let padded = (samples as u128).div_ceil(block) * block;
    e.add_bytes(2 * g * padded * layout.entry_bytes() as u128);
    e.add::<f64>(samples);
    e.add::<bool>(samples);
    // Per shard (at most one per block; independent of the thread count) a slot and a group
    // histogram (the product's pool, or the diagonal's counts), three k-vectors (the product's
    // output, the diagonal's and the greedy pass's cross parts) and two block buffers; once the
    // slot and group projections, the projected weights, the groups' rows and the slots' maps,
    // and the operator's k-vectors.
    let shards = (shards as u128).clamp(1, (samples as u128).div_ceil(block).max(1));
    e.add_u128::<f64>((shards + 1) * layout.slot_entries() as u128);
    e.add_u128::<f64>((shards + 2) * layout.group_entries() as u128);
    e.add_bytes(layout.table_bytes());
    e.add_u128::<f64>((4 + 3 * shards) * layout.k as u128 + 2 * shards * block);
    e
}

impl<I: Idx> Tape<I> {
    /// An empty tape with room for `samples` samples.
    pub(super) fn with_capacity(layout: Layout, samples: usize, shards: usize) -> Self {
        let g = layout.num_slots();
        let block = block_for(samples);
        let padded = samples.div_ceil(block) * block;
        let mut t = Tape {
            cur: Vec::with_capacity(padded * g),
            next: Vec::with_capacity(padded * g),
            terminal: Vec::with_capacity(samples),
            rewards: Vec::with_capacity(samples),
            layout,
            block,
            ranges: Vec::new(),
        };
        t.reshard(shards);
        t
    }

    /// Index of sample s's slot-0 entry; slot j is `block` further per slot.
    #[inline]
    fn base(&self, s: usize) -> usize {
        (s / self.block) * self.block * self.layout.num_slots() + s % self.block
    }

    /// Appends a sample (valid state and action; φ' is set by the greedy pass).
    pub(super) fn push(&mut self, state: &[usize], action: &[usize], reward: f64, terminal: bool) {
        let g = self.layout.num_slots();
        let s = self.len();
        if s.is_multiple_of(self.block) {
            let len = self.cur.len() + self.block * g;
            self.cur.resize(len, I::default());
            self.next.resize(len, I::default());
        }
        let base = self.base(s);
        for (j, slot) in self.layout.slots.iter().enumerate() {
            self.cur[base + j * self.block] = I::put(slot.entry(state, action));
        }
        self.terminal.push(terminal);
        self.rewards.push(reward);
    }

    pub(super) fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Re-cuts the shards (whole blocks) for the samples actually pushed.
    pub(super) fn reshard(&mut self, shards: usize) {
        let n = self.len();
        let blocks = n.div_ceil(self.block);
        let shards = shards.clamp(1, blocks.max(1));
        self.ranges = (0..shards)
            .map(|s| {
                let (b0, b1) = (s * blocks / shards, (s + 1) * blocks / shards);
                (b0 * self.block).min(n)..(b1 * self.block).min(n)
            })
            .collect();
    }

    pub(super) fn num_features(&self) -> usize {
        self.layout.k
    }

    pub(super) fn layout(&self) -> &Layout {
        &self.layout
    }

    pub(super) fn is_terminal(&self, i: usize) -> bool {
        self.terminal[i]
    }

    /// Writes φ(x', a') of sample `local` (its index from the start of its shard's slices, as
    /// given by [`next_by_shard`](Self::next_by_shard)) into `next`; returns whether an entry
    /// changed. With `cross`, adds φ_i(e) (φ_i(e'_new) − φ_i(e'_old)) of every changed slot
    /// to it (group-local layout of [`Layout::cross_len`]), `cur` holding the shard's φ entries.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn write_next(
        layout: &Layout,
        block: usize,
        local: usize,
        state: &[usize],
        action: &[usize],
        next: &mut [I],
        cur: &[I],
        mut cross: Option<&mut [f64]>,
    ) -> bool {
        let base = (local / block) * block * layout.num_slots() + local % block;
        let mut changed = false;
        for (j, slot) in layout.slots.iter().enumerate() {
            let e = I::put(slot.entry(state, action));
            let o = &mut next[base + j * block];
            if o.get() != e.get() {
                changed = true;
                if let Some(acc) = cross.as_deref_mut() {
                    layout.add_cross_delta(j, cur[base + j * block].get(), o.get(), e.get(), acc);
                }
            }
            *o = e;
        }
        changed
    }

    /// The layout, the block length, the terminal flags and, per shard, its sample range, its
    /// φ' entries and its φ entries, for a greedy pass to rewrite with
    /// [`write_next`](Self::write_next).
    pub(super) fn next_by_shard(&mut self) -> NextByShard<'_, I> {
        let per_block = self.block * self.layout.num_slots();
        let mut rest: &mut [I] = &mut self.next;
        let mut cur: &[I] = &self.cur;
        let mut parts = Vec::with_capacity(self.ranges.len());
        for r in &self.ranges {
            let len = (r.len().div_ceil(self.block) * per_block).min(rest.len());
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(len);
            let (chead, ctail) = cur.split_at(len);
            parts.push((r.clone(), head, chead));
            rest = tail;
            cur = ctail;
        }
        (&self.layout, self.block, &self.terminal, parts)
    }

    /// b = Σ φ r.
    pub(super) fn rhs(&self) -> Vec<f64> {
        let l = &self.layout;
        let mut h = vec![0.0; l.slot_entries()];
        for (s, &r) in self.rewards.iter().enumerate() {
            let base = self.base(s);
            for j in 0..l.num_slots() {
                h[l.soff[j] + self.cur[base + j * self.block].get()] += r;
            }
        }
        let mut hg = vec![0.0; l.group_entries()];
        let mut b = vec![0.0; l.k];
        l.back_project(&h, &mut hg, &mut b);
        b
    }

    /// The two parts of diag(A) = Σ φ_i (φ_i − γ φ'_i): Σ φ_i² = Σ_e c_g(e) φ_i(e)² with c_g
    /// the count of samples at entry e of group g (global feature order; fixed for the
    /// corpus), and the cross part Σ_s φ_i(e_s) φ_i(e'_s) over non-terminal samples
    /// (group-local layout, see [`Layout::cross_len`]); each summed over shards in order.
    pub(super) fn diagonal_parts(&self) -> (Vec<f64>, Vec<f64>) {
        let l = &self.layout;
        let block = self.block;
        let g = l.num_slots();
        let parts: Vec<(Vec<f64>, Vec<f64>)> = self
            .ranges
            .par_iter()
            .map(|r| {
                let mut counts = vec![0.0; l.slot_entries()];
                let mut cross = vec![0.0; l.cross_len()];
                let mut start = r.start;
                while start < r.end {
                    let len = block.min(r.end - start);
                    let base = (start / block) * block * g;
                    let term = &self.terminal[start..start + len];
                    for (j, slot) in l.slots.iter().enumerate() {
                        let cur = &self.cur[base + j * block..base + j * block + len];
                        let next = &self.next[base + j * block..base + j * block + len];
                        let cj = &mut counts[l.soff[j]..l.soff[j + 1]];
                        for e in cur {
                            cj[e.get()] += 1.0;
                        }
                        for (mi, &gi) in slot.members.iter().enumerate() {
                            let grp = &l.groups[gi];
                            let m = grp.m();
                            let acc = &mut cross[l.moff[gi]..l.moff[gi + 1]];
                            for ((e, e2), &x) in cur.iter().zip(next).zip(term) {
                                if x {
                                    continue;
                                }
                                let ge = l.member_entry(j, mi, e.get());
                                let ge2 = l.member_entry(j, mi, e2.get());
                                let r1 = &grp.rows[ge * m..(ge + 1) * m];
                                let r2 = &grp.rows[ge2 * m..(ge2 + 1) * m];
                                for ((a, x), y) in acc.iter_mut().zip(r1).zip(r2) {
                                    *a += x * y;
                                }
                            }
                        }
                    }
                    start += len;
                }
                (counts, cross)
            })
            .collect();
        let mut counts = vec![0.0; l.slot_entries()];
        let mut cross = vec![0.0; l.cross_len()];
        for (c, x) in parts {
            counts.iter_mut().zip(&c).for_each(|(a, b)| *a += b);
            cross.iter_mut().zip(&x).for_each(|(a, b)| *a += b);
        }
        let mut gcounts = vec![0.0; l.group_entries()];
        l.slots_to_groups(&counts, &mut gcounts);
        let mut own = vec![0.0; l.k];
        for (gi, grp) in l.groups.iter().enumerate() {
            let m = grp.m();
            let cg = &gcounts[l.goff[gi]..l.goff[gi + 1]];
            for (i, &f) in grp.features.iter().enumerate() {
                own[f] = cg
                    .iter()
                    .zip(grp.rows.chunks_exact(m.max(1)))
                    .map(|(c, row)| c * row[i] * row[i])
                    .sum();
            }
        }
        (own, cross)
    }

    /// The rewards of the samples, in order.
    pub(super) fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// A fingerprint of the φ' entries of every non-terminal sample (equal entries, equal
    /// fingerprints): the identity of the policy the next entries were written for, as far as
    /// LSTDQ can tell policies apart.
    pub(super) fn next_fingerprint(&self) -> u64 {
        let g = self.layout.num_slots();
        let entries = (0..self.len())
            .filter(|&s| !self.terminal[s])
            .flat_map(move |s| {
                let base = self.base(s);
                (0..g).map(move |j| self.next[base + j * self.block].get() as u64)
            });
        super::safeguards::fingerprint(entries)
    }

    /// (Σ_i φ(x_i, a_i)·v, Σ_i φ(x'_i, π(x'_i))·v over the non-terminal samples, their count),
    /// summed over shards in order; `scratch` from [`Scratch::new`].
    pub(super) fn value_sums(&self, v: &[f64], scratch: &mut Scratch) -> (f64, f64, usize) {
        let l = &self.layout;
        let g = l.num_slots();
        let block = self.block;
        let Scratch { pg, ps, .. } = scratch;
        l.project_groups(v, pg);
        l.project_slots(pg, ps);
        let p: &[f64] = ps;
        let soff = &l.soff;
        let parts: Vec<(f64, f64, usize)> = self
            .ranges
            .par_iter()
            .map(|r| {
                let (mut cur_sum, mut next_sum, mut live) = (0.0, 0.0, 0);
                let mut t = vec![0.0; block];
                let mut t2 = vec![0.0; block];
                let mut start = r.start;
                while start < r.end {
                    let len = block.min(r.end - start);
                    let base = (start / block) * block * g;
                    let (t, t2) = (&mut t[..len], &mut t2[..len]);
                    t.fill(0.0);
                    t2.fill(0.0);
                    gather_block(t, p, soff, &self.cur[base..base + g * block], block);
                    gather_block(t2, p, soff, &self.next[base..base + g * block], block);
                    let term = &self.terminal[start..start + len];
                    for ((a, b), &x) in t.iter().zip(t2.iter()).zip(term) {
                        cur_sum += a;
                        if !x {
                            next_sum += b;
                            live += 1;
                        }
                    }
                    start += len;
                }
                (cur_sum, next_sum, live)
            })
            .collect();
        parts
            .into_iter()
            .fold((0.0, 0.0, 0), |(a, b, c), (x, y, z)| (a + x, b + y, c + z))
    }

    /// y = A v (no ridge), with `scratch` from [`Scratch::new`].
    pub(super) fn apply(&self, gamma: f64, v: &[f64], y: &mut [f64], scratch: &mut Scratch) {
        let l = &self.layout;
        let g = l.num_slots();
        let block = self.block;
        let Scratch {
            pg,
            ps,
            hs,
            hg,
            blocks,
        } = scratch;
        l.project_groups(v, pg);
        l.project_slots(pg, ps);
        let p: &[f64] = ps;
        let soff = &l.soff;
        // Each shard fills its own slot histogram; the histograms are added in shard order
        // (the result does not depend on the thread count) and back-projected once: the
        // back-projection walks every entry of every slot, which on small corpora over
        // large tables cost more than the samples themselves when each shard did its own.
        hs.par_iter_mut()
            .zip(blocks.par_iter_mut())
            .zip(self.ranges.par_iter())
            .for_each(|((h, (t, t2)), r)| {
                h.fill(0.0);
                let mut start = r.start;
                while start < r.end {
                    let len = block.min(r.end - start);
                    let base = (start / block) * block * g;
                    let t = &mut t[..len];
                    t.fill(0.0);
                    let cur = &self.cur[base..base + g * block];
                    gather_block(t, p, soff, cur, block);
                    let term = &self.terminal[start..start + len];
                    if term.iter().any(|&x| !x) {
                        let t2 = &mut t2[..len];
                        t2.fill(0.0);
                        gather_block(t2, p, soff, &self.next[base..base + g * block], block);
                        for ((ti, t2i), &x) in t.iter_mut().zip(t2.iter()).zip(term) {
                            if !x {
                                *ti -= gamma * t2i;
                            }
                        }
                    }
                    scatter_block(h, t, soff, cur, block);
                    start += len;
                }
            });
        if let Some((first, rest)) = hs.split_first_mut() {
            for h in rest.iter() {
                first.iter_mut().zip(h).for_each(|(a, b)| *a += b);
            }
            l.back_project(first, hg, y);
        } else {
            y.fill(0.0);
        }
    }
}

/// t[i] += Σ_j p_j[e_j(i)] over every slot j of one tape block (`blk`: slot-major, `block`
/// entries per slot, the first `t.len()` of each used), four slots per sweep over t, adding in
/// slot order.
#[inline(never)]
fn gather_block<I: Idx>(t: &mut [f64], p: &[f64], soff: &[usize], blk: &[I], block: usize) {
    let g = soff.len() - 1;
    let len = t.len();
    let es = |j: usize| &blk[j * block..j * block + len];
    let ps = |j: usize| &p[soff[j]..soff[j + 1]];
    let mut j = 0;
    while j + 4 <= g {
        let (p0, p1, p2, p3) = (ps(j), ps(j + 1), ps(j + 2), ps(j + 3));
        let it = t
            .iter_mut()
            .zip(es(j))
            .zip(es(j + 1))
            .zip(es(j + 2))
            .zip(es(j + 3));
        for ((((ti, a), b), c), d) in it {
            *ti = *ti + p0[a.get()] + p1[b.get()] + p2[c.get()] + p3[d.get()];
        }
        j += 4;
    }
    while j < g {
        let p0 = ps(j);
        for (ti, a) in t.iter_mut().zip(es(j)) {
            *ti += p0[a.get()];
        }
        j += 1;
    }
}

/// H_j[e_j(i)] += t[i] for every slot j of one tape block, four slots per sweep over t.
/// (Interleaved copies of each histogram, against the store-to-load chain of consecutive
/// samples at one entry, measured no faster.)
#[inline(never)]
fn scatter_block<I: Idx>(h: &mut [f64], t: &[f64], soff: &[usize], blk: &[I], block: usize) {
    let g = soff.len() - 1;
    let len = t.len();
    let es = |j: usize| &blk[j * block..j * block + len];
    let mut rest: &mut [f64] = &mut h[..soff[g]];
    let mut j = 0;
    while j + 4 <= g {
        let (h0, r) = std::mem::take(&mut rest).split_at_mut(soff[j + 1] - soff[j]);
        let (h1, r) = r.split_at_mut(soff[j + 2] - soff[j + 1]);
        let (h2, r) = r.split_at_mut(soff[j + 3] - soff[j + 2]);
        let (h3, r) = r.split_at_mut(soff[j + 4] - soff[j + 3]);
        rest = r;
        let it = t
            .iter()
            .zip(es(j))
            .zip(es(j + 1))
            .zip(es(j + 2))
            .zip(es(j + 3));
        for ((((ti, a), b), c), d) in it {
            h0[a.get()] += ti;
            h1[b.get()] += ti;
            h2[c.get()] += ti;
            h3[d.get()] += ti;
        }
        j += 4;
    }
    while j < g {
        let (h0, r) = std::mem::take(&mut rest).split_at_mut(soff[j + 1] - soff[j]);
        rest = r;
        for (ti, a) in t.iter().zip(es(j)) {
            h0[a.get()] += ti;
        }
        j += 1;
    }
}

/// Buffers of [`Tape::apply`]: the group and slot projections, one slot histogram and one
/// pair of block sums t (φ · v) and t2 (φ' · v) per shard, and the group histogram of the
/// back-projection.
pub(super) struct Scratch {
    pg: Vec<f64>,
    ps: Vec<f64>,
    hs: Vec<Vec<f64>>,
    hg: Vec<f64>,
    blocks: Vec<(Vec<f64>, Vec<f64>)>,
}

impl Scratch {
    pub(super) fn new<I: Idx>(t: &Tape<I>) -> Scratch {
        let l = &t.layout;
        let shards = t.ranges.len();
        Scratch {
            pg: vec![0.0; l.group_entries()],
            ps: vec![0.0; l.slot_entries()],
            hs: vec![vec![0.0; l.slot_entries()]; shards],
            hg: vec![0.0; l.group_entries()],
            blocks: vec![(vec![0.0; t.block], vec![0.0; t.block]); shards],
        }
    }
}

/// [`Error::ResourceLimit`] unless every entry of the layout fits `I`.
pub(super) fn fits<I: Idx>(layout: &Layout) -> Result<()> {
    let max = layout.slots.iter().map(|s| s.entries).max().unwrap_or(0);
    if max > I::CAP {
        return Err(Error::ResourceLimit {
            what: "LSPI feature tape (entries of one slot)".into(),
            needed: max as u128,
            cap: I::CAP as u128,
        });
    }
    Ok(())
}
