//! Where each input factor lives in a workspace, and how its declared layout maps to the stored
//! one.
//!
//! A factor's table is *stored* row-major over its sorted scope (that is what the elimination
//! loops index), but the user *declared* the scope in some order and thinks of the table in that
//! order. For every factor declared unsorted, the plan precomputes at compile time the map from
//! declared entry to stored entry, so refilling in declared order
//! ([`Workspace::set_factor_values`](super::Workspace::set_factor_values)) is one gather loop
//! with no allocation and no index arithmetic.

use crate::error::{Error, Result};
use crate::factor::VarId;
use crate::graph::{CoordinationGraph, FactorId};

/// Marks a factor whose declared and stored layouts coincide.
const SORTED: usize = usize::MAX;

/// The input-table layout shared (through an `Arc`) by a plan and its workspaces.
#[derive(Clone, Debug)]
pub(super) struct InputLayout {
    /// Start of each factor's stored table in the arena.
    pub offsets: Vec<usize>,
    /// Number of entries of each factor.
    pub lens: Vec<usize>,
    /// Declared scopes, concatenated: factor k's in `declared[scope_at[k]..scope_at[k + 1]]`.
    declared: Vec<VarId>,
    /// Cardinalities aligned with `declared`.
    declared_cards: Vec<usize>,
    /// Sorted (stored) scopes, concatenated, with the same `scope_at`.
    sorted: Vec<VarId>,
    scope_at: Vec<usize>,
    /// Start of factor k's map in `maps`, or [`SORTED`].
    map_at: Vec<usize>,
    /// `maps[map_at[k] + i]`: stored index (within the factor) of declared entry `i`.
    maps: Vec<usize>,
}

impl InputLayout {
    /// The layout of `graph`'s factors, stored back to back in factor order.
    pub fn new(graph: &CoordinationGraph) -> Self {
        let n = graph.num_factors();
        let mut l = InputLayout {
            offsets: Vec::with_capacity(n),
            lens: Vec::with_capacity(n),
            declared: Vec::new(),
            declared_cards: Vec::new(),
            sorted: Vec::new(),
            scope_at: Vec::with_capacity(n + 1),
            map_at: Vec::with_capacity(n),
            maps: Vec::new(),
        };
        l.scope_at.push(0);
        let mut offset = 0;
        for f in graph.factors() {
            l.offsets.push(offset);
            l.lens.push(f.num_entries());
            offset += f.num_entries();
            l.declared.extend_from_slice(f.declared_scope());
            l.declared_cards.extend(f.declared_cards());
            l.sorted.extend_from_slice(f.scope());
            l.scope_at.push(l.declared.len());
            match f.declared_to_stored() {
                None => l.map_at.push(SORTED),
                Some(map) => {
                    l.map_at.push(l.maps.len());
                    l.maps.extend(map);
                }
            }
        }
        l
    }

    /// Total number of input entries.
    pub fn total_len(&self) -> usize {
        match (self.offsets.last(), self.lens.last()) {
            (Some(&o), Some(&l)) => o + l,
            _ => 0,
        }
    }

    /// Index of `id`, or [`Error::UnknownFactor`].
    pub fn check_id(&self, id: FactorId) -> Result<usize> {
        let k = id.index();
        if k < self.offsets.len() {
            Ok(k)
        } else {
            Err(Error::UnknownFactor {
                factor: k,
                num_factors: self.offsets.len(),
            })
        }
    }

    /// Arena range of factor `k` (in range).
    pub fn range(&self, k: usize) -> std::ops::Range<usize> {
        self.offsets[k]..self.offsets[k] + self.lens[k]
    }

    /// Declared-to-stored map of factor `k`, `None` when it was declared sorted.
    pub fn map(&self, k: usize) -> Option<&[usize]> {
        match self.map_at[k] {
            SORTED => None,
            start => Some(&self.maps[start..start + self.lens[k]]),
        }
    }

    /// The arena range of factor `id` for direct (stored-layout) access: refused for a factor
    /// declared unsorted.
    pub fn direct_range(&self, id: FactorId) -> Result<std::ops::Range<usize>> {
        let k = self.check_id(id)?;
        if self.map_at[k] != SORTED {
            let s = self.scope_at[k]..self.scope_at[k + 1];
            return Err(Error::UnsortedScope {
                factor: k,
                declared: self.declared[s.clone()].iter().map(|v| v.index()).collect(),
                sorted: self.sorted[s].iter().map(|v| v.index()).collect(),
            });
        }
        Ok(self.range(k))
    }

    /// [`Error::TableLength`] unless `got` is factor `k`'s size.
    pub fn check_len(&self, k: usize, got: usize) -> Result<()> {
        if got == self.lens[k] {
            Ok(())
        } else {
            Err(Error::TableLength {
                scope: self.declared[self.scope_at[k]..self.scope_at[k + 1]]
                    .iter()
                    .map(|v| v.index())
                    .collect(),
                expected: self.lens[k],
                got,
            })
        }
    }

    /// The public view of factor `k` (in range).
    pub fn view(&self, k: usize) -> FactorLayout<'_> {
        let s = self.scope_at[k]..self.scope_at[k + 1];
        FactorLayout {
            declared_scope: &self.declared[s.clone()],
            declared_cards: &self.declared_cards[s.clone()],
            stored_scope: &self.sorted[s],
            offset: self.offsets[k],
            map: self.map(k),
            len: self.lens[k],
        }
    }
}

/// How one input factor's table is laid out in a [`Workspace`](super::Workspace), from
/// [`EliminationPlan::factor_layout`](super::EliminationPlan::factor_layout).
///
/// Two layouts exist. The *declared* one is row-major over the scope in the order it was given
/// to [`Factor::new`](crate::Factor::new) (last variable fastest): the layout of
/// [`Workspace::set_factor_values`](super::Workspace::set_factor_values) and
/// [`Workspace::copy_factor_values`](super::Workspace::copy_factor_values). The *stored* one is
/// row-major over the sorted scope: the layout of the factor's block of
/// [`Workspace::sorted_factor_tables`](super::Workspace::sorted_factor_tables), starting at
/// [`offset`](FactorLayout::offset). Use [`stored_index`](FactorLayout::stored_index) to write
/// declared entries straight into that block.
///
/// # Examples
/// ```
/// use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};
/// use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
/// let v = VarId::new;
/// // Declared (x1, x0) with cards (3, 2): x1 outer.
/// let f = Factor::new(vec![v(1), v(0)], vec![3, 2], vec![0.0; 6])?;
/// let graph = CoordinationGraph::new(vec![2, 3], vec![f])?;
/// let plan = EliminationPlan::new(&graph, &PlanOptions::default())?;
/// let layout = plan.factor_layout(FactorId::new(0))?;
/// assert_eq!(layout.declared_scope(), &[v(1), v(0)]);
/// assert_eq!(layout.stored_scope(), &[v(0), v(1)]);
/// // Declared entry 1 is (x1 = 0, x0 = 1), stored (x0 outer) at 1 * 3 + 0.
/// assert_eq!(layout.stored_index(1), Some(3));
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct FactorLayout<'a> {
    declared_scope: &'a [VarId],
    declared_cards: &'a [usize],
    stored_scope: &'a [VarId],
    offset: usize,
    map: Option<&'a [usize]>,
    len: usize,
}

impl<'a> FactorLayout<'a> {
    /// The scope in declared order.
    pub fn declared_scope(&self) -> &'a [VarId] {
        self.declared_scope
    }

    /// Cardinalities aligned with [`declared_scope`](FactorLayout::declared_scope).
    pub fn declared_cards(&self) -> &'a [usize] {
        self.declared_cards
    }

    /// The scope in stored (sorted) order.
    pub fn stored_scope(&self) -> &'a [VarId] {
        self.stored_scope
    }

    /// Whether the declared and stored layouts coincide (the scope was declared sorted); only
    /// such factors are accessible through
    /// [`Workspace::factor_values_mut`](super::Workspace::factor_values_mut).
    pub fn is_sorted(&self) -> bool {
        self.map.is_none()
    }

    /// Number of table entries.
    pub fn num_entries(&self) -> usize {
        self.len
    }

    /// Start of this factor's stored table in
    /// [`Workspace::sorted_factor_tables`](super::Workspace::sorted_factor_tables).
    pub fn offset(&self) -> usize {
        self.offset
    }

    /// Stored index (within the factor's table) of declared entry `declared`; `None` when out
    /// of range.
    pub fn stored_index(&self, declared: usize) -> Option<usize> {
        if declared >= self.len {
            return None;
        }
        Some(self.map.map_or(declared, |m| m[declared]))
    }

    /// The declared-to-stored map (`map[i]` is the stored index of declared entry `i`); `None`
    /// when the layouts coincide.
    pub fn declared_to_stored(&self) -> Option<&'a [usize]> {
        self.map
    }

    /// Stored index of an assignment given in declared order.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for an assignment of the wrong length,
    /// [`Error::InvalidAssignment`] for a value out of range.
    pub fn index_of(&self, assignment: &[usize]) -> Result<usize> {
        crate::error::check_domain(
            "assignment to a factor's scope",
            assignment,
            self.declared_cards,
        )?;
        let flat = assignment
            .iter()
            .zip(self.declared_cards)
            .fold(0, |flat, (&x, &c)| flat * c + x);
        Ok(self.map.map_or(flat, |m| m[flat]))
    }
}
