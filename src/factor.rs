//! Discrete variables and dense factors over them.
//!
//! A [`Factor`] is a table of `f64` over a *sorted* scope of variables, laid out row-major: the
//! last variable of the scope varies fastest. A factor also remembers the order in which its
//! scope was *declared* ([`Factor::declared_scope`]): the layout its table was given in, and the
//! layout [`Workspace::set_factor_values`](crate::elimination::Workspace::set_factor_values)
//! expects when the factor is refilled, so a table refilled in the order it was declared in is
//! never silently transposed. Values live in log space — a Q-value, a utility or
//! a log-potential — so that the same numbers serve max-sum (maximise Σ f) and sum-product
//! (ln Σ exp Σ f). Entries are finite or −∞ (an impossible assignment); NaN and +∞ are refused.
//!
//! The operations here are the reference versions of what elimination does: [`Factor::add`],
//! [`Factor::max_out`], [`Factor::log_sum_exp_out`] and [`Factor::reduce`]. They allocate their
//! result; the compiled engine in [`crate::elimination`] does the same arithmetic without
//! allocating.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Index of a variable (an agent's action, or a state variable) in a graph or model.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct VarId(usize);

impl VarId {
    /// The variable with index `index`.
    pub const fn new(index: usize) -> Self {
        VarId(index)
    }

    /// Its index.
    pub const fn index(self) -> usize {
        self.0
    }
}

impl std::fmt::Display for VarId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "x{}", self.0)
    }
}

/// Largest cardinality a variable may have (table offsets are computed in `usize`; weights in
/// the ordering heuristics in `u128`, which this bound keeps exact).
pub const MAX_CARDINALITY: usize = u32::MAX as usize;

/// Checks a cardinality list and returns the product (the table size).
pub(crate) fn table_size(vars: &[usize], cards: &[usize]) -> Result<usize> {
    let mut size: usize = 1;
    for (&v, &c) in vars.iter().zip(cards) {
        if c == 0 {
            return Err(Error::ZeroCardinality { var: v });
        }
        if c > MAX_CARDINALITY {
            return Err(Error::CardinalityTooLarge {
                var: v,
                card: c,
                max: MAX_CARDINALITY,
            });
        }
        size = size.checked_mul(c).ok_or(Error::TableTooLarge {
            entries: u128::MAX,
            cap: usize::MAX as u64,
            width: vars.len(),
        })?;
    }
    Ok(size)
}

/// Row-major strides for `cards` (last fastest).
pub(crate) fn row_major_strides(cards: &[usize]) -> Vec<usize> {
    let mut strides = vec![0; cards.len()];
    let mut s = 1;
    for (st, &c) in strides.iter_mut().zip(cards).rev() {
        *st = s;
        s *= c;
    }
    strides
}

/// Calls `f(flat_index, assignment)` for every assignment of `cards` in row-major order.
pub(crate) fn for_each_assignment(cards: &[usize], mut f: impl FnMut(usize, &[usize])) {
    let size: usize = cards.iter().product();
    let mut a = vec![0usize; cards.len()];
    for flat in 0..size {
        f(flat, &a);
        for j in (0..cards.len()).rev() {
            a[j] += 1;
            if a[j] < cards[j] {
                break;
            }
            a[j] = 0;
        }
    }
}

/// Natural log of Σ exp(x) over `xs`, stable for large magnitudes and exact for −∞ entries.
pub fn log_sum_exp(xs: impl IntoIterator<Item = f64> + Clone) -> f64 {
    let m = xs.clone().into_iter().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY || m.is_nan() {
        return m;
    }
    let s: f64 = xs.into_iter().map(|x| (x - m).exp()).sum();
    m + s.ln()
}

fn check_entries(values: &[f64]) -> Result<()> {
    match values
        .iter()
        .position(|v| v.is_nan() || *v == f64::INFINITY)
    {
        Some(entry) => Err(Error::InvalidEntry {
            entry,
            value: values[entry],
        }),
        None => Ok(()),
    }
}

/// A dense table of log-space values over a sorted scope of variables.
///
/// Two layouts matter: the *stored* one, row-major over the sorted [`scope`](Factor::scope)
/// (what [`values`](Factor::values) returns and what the elimination engine works on), and the
/// *declared* one, row-major over [`declared_scope`](Factor::declared_scope) (the order the
/// scope was given to [`Factor::new`] or [`Factor::from_fn`]; what
/// [`declared_values`](Factor::declared_values) returns). They coincide when the scope was
/// declared sorted.
///
/// # Invariants
/// The scope is strictly increasing, every cardinality is at least 1, the table has exactly
/// Π cardinalities entries, and no entry is NaN or +∞. The declared scope is a permutation of
/// the scope.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "FactorData", into = "FactorData")]
pub struct Factor {
    scope: Vec<VarId>,
    cards: Vec<usize>,
    values: Vec<f64>,
    /// The declared order of the scope, when it is not the sorted one.
    declared: Option<Vec<VarId>>,
}

/// Serialised form of a [`Factor`]; validated on the way in. `scope`, `cards` and `values` are
/// the stored (sorted) layout; `declared` is present only for a scope declared unsorted.
#[derive(Serialize, Deserialize)]
struct FactorData {
    scope: Vec<VarId>,
    cards: Vec<usize>,
    values: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    declared: Option<Vec<VarId>>,
}

impl TryFrom<FactorData> for Factor {
    type Error = Error;
    fn try_from(d: FactorData) -> Result<Self> {
        let mut f = Factor::new(d.scope, d.cards, d.values)?;
        if let Some(declared) = d.declared {
            let mut sorted = declared.clone();
            sorted.sort_unstable();
            if sorted != f.scope {
                return Err(Error::DeclaredScopeMismatch {
                    declared: declared.iter().map(|v| v.0).collect(),
                    scope: f.scope.iter().map(|v| v.0).collect(),
                });
            }
            f.declared = (declared != f.scope).then_some(declared);
        }
        Ok(f)
    }
}

impl From<Factor> for FactorData {
    fn from(f: Factor) -> Self {
        FactorData {
            scope: f.scope,
            cards: f.cards,
            values: f.values,
            declared: f.declared,
        }
    }
}

/// The result of [`Factor::max_out`]: the maximised factor and, for each of its entries, the
/// value of the eliminated variable that attains the maximum (lowest index on ties).
#[derive(Clone, Debug, PartialEq)]
pub struct MaxOut {
    /// max over the eliminated variable.
    pub factor: Factor,
    /// Maximising value of the eliminated variable, per entry of `factor`.
    pub argmax: Vec<usize>,
}

impl Factor {
    /// Builds a factor from a table laid out over `scope` *in the order given* (last variable
    /// fastest). The scope may be in any order; the table is permuted so that the stored scope is
    /// sorted, and the given order is kept as the [declared scope](Factor::declared_scope).
    ///
    /// # Errors
    /// [`Error::CardinalityCount`], [`Error::DuplicateVariable`], [`Error::ZeroCardinality`],
    /// [`Error::TableLength`] or [`Error::InvalidEntry`] (NaN or +∞).
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::{Factor, VarId};
    /// // f(x1, x0) written with x1 outer: f(0,0)=1, f(0,1)=2, f(1,0)=3, f(1,1)=4.
    /// let f = Factor::new(vec![VarId::new(1), VarId::new(0)], vec![2, 2], vec![1., 2., 3., 4.])?;
    /// assert_eq!(f.scope(), &[VarId::new(0), VarId::new(1)]);
    /// assert_eq!(f.values(), &[1., 3., 2., 4.]); // now x0 outer
    /// assert_eq!(f.declared_scope(), &[VarId::new(1), VarId::new(0)]);
    /// assert_eq!(f.declared_values(), vec![1., 2., 3., 4.]); // as given
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn new(scope: Vec<VarId>, cards: Vec<usize>, values: Vec<f64>) -> Result<Self> {
        if scope.len() != cards.len() {
            return Err(Error::CardinalityCount {
                scope_len: scope.len(),
                cards_len: cards.len(),
            });
        }
        let raw: Vec<usize> = scope.iter().map(|v| v.0).collect();
        let size = table_size(&raw, &cards)?;
        let mut perm: Vec<usize> = (0..scope.len()).collect();
        perm.sort_by_key(|&i| scope[i]);
        if let Some(w) = perm.windows(2).find(|w| scope[w[0]] == scope[w[1]]) {
            return Err(Error::DuplicateVariable {
                var: scope[w[0]].0,
                scope: raw,
            });
        }
        if values.len() != size {
            return Err(Error::TableLength {
                scope: raw,
                expected: size,
                got: values.len(),
            });
        }
        check_entries(&values)?;
        if perm.iter().enumerate().all(|(i, &p)| i == p) {
            return Ok(Factor {
                scope,
                cards,
                values,
                declared: None,
            });
        }
        let sorted_scope: Vec<VarId> = perm.iter().map(|&i| scope[i]).collect();
        let sorted_cards: Vec<usize> = perm.iter().map(|&i| cards[i]).collect();
        let sorted_strides = row_major_strides(&sorted_cards);
        // Stride, in the sorted layout, of each variable in the given order.
        let mut given_strides = vec![0; scope.len()];
        for (pos, &i) in perm.iter().enumerate() {
            given_strides[i] = sorted_strides[pos];
        }
        let mut out = vec![0.0; size];
        for_each_assignment(&cards, |flat, a| {
            let dst: usize = a.iter().zip(&given_strides).map(|(x, s)| x * s).sum();
            out[dst] = values[flat];
        });
        Ok(Factor {
            scope: sorted_scope,
            cards: sorted_cards,
            values: out,
            declared: Some(scope),
        })
    }

    /// A factor over the empty scope: the constant `value`.
    ///
    /// # Errors
    /// [`Error::InvalidEntry`] for NaN or +∞.
    pub fn constant(value: f64) -> Result<Self> {
        Factor::new(Vec::new(), Vec::new(), vec![value])
    }

    /// A factor whose entry for each assignment (given in the order of `scope`) is `f(assignment)`.
    ///
    /// # Errors
    /// As [`Factor::new`].
    pub fn from_fn(
        scope: Vec<VarId>,
        cards: Vec<usize>,
        mut f: impl FnMut(&[usize]) -> f64,
    ) -> Result<Self> {
        if scope.len() != cards.len() {
            return Err(Error::CardinalityCount {
                scope_len: scope.len(),
                cards_len: cards.len(),
            });
        }
        let raw: Vec<usize> = scope.iter().map(|v| v.0).collect();
        let size = table_size(&raw, &cards)?;
        let mut values = Vec::with_capacity(size);
        for_each_assignment(&cards, |_, a| values.push(f(a)));
        Factor::new(scope, cards, values)
    }

    /// The sorted scope (the stored layout's order).
    pub fn scope(&self) -> &[VarId] {
        &self.scope
    }

    /// The scope in the order it was declared to [`Factor::new`] or [`Factor::from_fn`]: the
    /// order of [`declared_values`](Factor::declared_values) and of
    /// [`Workspace::set_factor_values`](crate::elimination::Workspace::set_factor_values).
    /// The results of [`add`](Factor::add) are declared sorted; [`max_out`](Factor::max_out),
    /// [`log_sum_exp_out`](Factor::log_sum_exp_out) and [`reduce`](Factor::reduce) keep the
    /// declared order of the variables that remain.
    pub fn declared_scope(&self) -> &[VarId] {
        self.declared.as_deref().unwrap_or(&self.scope)
    }

    /// Cardinalities, aligned with [`Factor::declared_scope`].
    pub fn declared_cards(&self) -> Vec<usize> {
        match &self.declared {
            None => self.cards.clone(),
            Some(d) => d.iter().map(|&v| self.cards[self.pos(v)]).collect(),
        }
    }

    /// Whether the declared scope is the sorted one (then the declared and stored layouts are
    /// the same).
    pub fn is_declared_sorted(&self) -> bool {
        self.declared.is_none()
    }

    /// The table, row-major over the declared scope (what was given to [`Factor::new`]).
    pub fn declared_values(&self) -> Vec<f64> {
        match self.declared_to_stored() {
            None => self.values.clone(),
            Some(map) => map.iter().map(|&i| self.values[i]).collect(),
        }
    }

    /// For a scope declared unsorted: entry `i` of the declared layout is entry `map[i]` of the
    /// stored layout. `None` when the two layouts coincide.
    pub(crate) fn declared_to_stored(&self) -> Option<Vec<usize>> {
        let declared = self.declared.as_ref()?;
        let strides = row_major_strides(&self.cards);
        let d_strides: Vec<usize> = declared.iter().map(|&v| strides[self.pos(v)]).collect();
        let d_cards = self.declared_cards();
        let mut map = Vec::with_capacity(self.values.len());
        for_each_assignment(&d_cards, |_, a| {
            map.push(a.iter().zip(&d_strides).map(|(x, s)| x * s).sum());
        });
        Some(map)
    }

    /// Position of a variable known to be in the scope.
    fn pos(&self, v: VarId) -> usize {
        self.scope.binary_search(&v).unwrap_or(0)
    }

    /// The declared order with `var` removed (for results that drop one variable).
    fn declared_without(&self, var: VarId) -> Option<Vec<VarId>> {
        let d: Vec<VarId> = self
            .declared
            .as_ref()?
            .iter()
            .copied()
            .filter(|&u| u != var)
            .collect();
        d.windows(2).any(|w| w[0] > w[1]).then_some(d)
    }

    /// Cardinalities, aligned with [`Factor::scope`].
    pub fn cards(&self) -> &[usize] {
        &self.cards
    }

    /// The table, row-major over the sorted scope.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Number of table entries (at least 1).
    pub fn num_entries(&self) -> usize {
        self.values.len()
    }

    /// Cardinality of `var` in this factor, if it is in the scope.
    pub fn card_of(&self, var: VarId) -> Option<usize> {
        self.scope
            .binary_search(&var)
            .ok()
            .map(|pos| self.cards[pos])
    }

    /// Flat index of an assignment given over the sorted scope.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for an assignment of the wrong length,
    /// [`Error::InvalidAssignment`] for a value out of range.
    pub fn index_of(&self, assignment: &[usize]) -> Result<usize> {
        crate::error::check_domain("assignment to a factor's scope", assignment, &self.cards)?;
        Ok(assignment
            .iter()
            .zip(&self.cards)
            .fold(0, |idx, (&x, &c)| idx * c + x))
    }

    /// The entry for a *full* assignment, indexed by variable index (`full[v.index()]`).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `full` is too short, [`Error::InvalidAssignment`] when a
    /// value is out of range.
    pub fn eval(&self, full: &[usize]) -> Result<f64> {
        let mut idx = 0;
        for (&v, &c) in self.scope.iter().zip(&self.cards) {
            let x = *full.get(v.0).ok_or_else(|| Error::ShapeMismatch {
                what: format!("length of a full assignment (it has no value for {v})"),
                expected: format!("more than {}", v.0),
                got: full.len().to_string(),
            })?;
            if x >= c {
                return Err(crate::error::out_of_domain("full assignment", v.0, x, c));
            }
            idx = idx * c + x;
        }
        Ok(self.values[idx])
    }

    /// Strides of `vars` (any variables, present or not) in this factor's layout: 0 for a variable
    /// outside the scope.
    pub(crate) fn strides_for(&self, vars: &[VarId]) -> Vec<usize> {
        let own = row_major_strides(&self.cards);
        vars.iter()
            .map(|v| self.scope.binary_search(v).map_or(0, |pos| own[pos]))
            .collect()
    }

    /// The sum f + g over the union of the two scopes.
    ///
    /// # Errors
    /// [`Error::ScopeMismatch`] when the two factors disagree about a shared variable's
    /// cardinality.
    pub fn add(&self, other: &Factor) -> Result<Factor> {
        let mut scope = Vec::with_capacity(self.scope.len() + other.scope.len());
        let mut cards = Vec::with_capacity(scope.capacity());
        let (mut i, mut j) = (0, 0);
        while i < self.scope.len() || j < other.scope.len() {
            let take_self =
                j == other.scope.len() || (i < self.scope.len() && self.scope[i] <= other.scope[j]);
            if take_self {
                if j < other.scope.len() && self.scope[i] == other.scope[j] {
                    if self.cards[i] != other.cards[j] {
                        return Err(Error::ScopeMismatch {
                            factor: 1,
                            var: self.scope[i].0,
                            expected: self.cards[i],
                            got: other.cards[j],
                        });
                    }
                    j += 1;
                }
                scope.push(self.scope[i]);
                cards.push(self.cards[i]);
                i += 1;
            } else {
                scope.push(other.scope[j]);
                cards.push(other.cards[j]);
                j += 1;
            }
        }
        let sa = self.strides_for(&scope);
        let sb = other.strides_for(&scope);
        let mut values = Vec::with_capacity(cards.iter().product());
        for_each_assignment(&cards, |_, a| {
            let ia: usize = a.iter().zip(&sa).map(|(x, s)| x * s).sum();
            let ib: usize = a.iter().zip(&sb).map(|(x, s)| x * s).sum();
            values.push(self.values[ia] + other.values[ib]);
        });
        Ok(Factor {
            scope,
            cards,
            values,
            declared: None,
        })
    }

    /// Splits the scope around `var`: (outer cards, card of var, inner size) so that the flat
    /// index is `(outer * card + x) * inner + rest`.
    fn split(&self, var: VarId) -> Result<(usize, usize, usize, usize)> {
        let pos = self
            .scope
            .binary_search(&var)
            .map_err(|_| Error::NotInScope {
                var: var.0,
                scope: self.scope.iter().map(|v| v.0).collect(),
            })?;
        let outer: usize = self.cards[..pos].iter().product();
        let inner: usize = self.cards[pos + 1..].iter().product();
        Ok((pos, outer, self.cards[pos], inner))
    }

    fn without(&self, pos: usize, values: Vec<f64>) -> Factor {
        let mut scope = self.scope.clone();
        let mut cards = self.cards.clone();
        let declared = self.declared_without(self.scope[pos]);
        scope.remove(pos);
        cards.remove(pos);
        Factor {
            scope,
            cards,
            values,
            declared,
        }
    }

    /// max over `var`: the factor g(rest) = max_x f(rest, x), with the maximising x per entry
    /// (lowest index on ties).
    ///
    /// # Errors
    /// [`Error::NotInScope`] if `var` is not in the scope.
    pub fn max_out(&self, var: VarId) -> Result<MaxOut> {
        let (pos, outer, card, inner) = self.split(var)?;
        let mut values = vec![f64::NEG_INFINITY; outer * inner];
        let mut argmax = vec![0usize; outer * inner];
        for o in 0..outer {
            for x in 0..card {
                let src = &self.values[(o * card + x) * inner..][..inner];
                let dst = &mut values[o * inner..][..inner];
                let arg = &mut argmax[o * inner..][..inner];
                for r in 0..inner {
                    if src[r] > dst[r] {
                        dst[r] = src[r];
                        arg[r] = x;
                    }
                }
            }
        }
        Ok(MaxOut {
            factor: self.without(pos, values),
            argmax,
        })
    }

    /// ln Σ exp over `var`: g(rest) = ln Σ_x exp f(rest, x), computed with the running maximum
    /// subtracted, so entries of ±1e6 neither overflow nor lose precision, and an all −∞ row
    /// gives exactly −∞.
    ///
    /// # Errors
    /// [`Error::NotInScope`] if `var` is not in the scope.
    pub fn log_sum_exp_out(&self, var: VarId) -> Result<Factor> {
        let (pos, outer, card, inner) = self.split(var)?;
        let mut values = Vec::with_capacity(outer * inner);
        for o in 0..outer {
            for r in 0..inner {
                let row = (0..card).map(|x| self.values[(o * card + x) * inner + r]);
                values.push(log_sum_exp(row));
            }
        }
        Ok(self.without(pos, values))
    }

    /// Conditions on evidence: fixes each listed variable in the scope to its value and drops it
    /// from the scope. Evidence on variables outside the scope is ignored.
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when an evidence value is outside its variable's domain,
    /// [`Error::InvalidInput`] when a variable is given two different values.
    pub fn reduce(&self, evidence: &[(VarId, usize)]) -> Result<Factor> {
        let mut fixed: Vec<Option<usize>> = vec![None; self.scope.len()];
        for &(v, x) in evidence {
            if let Ok(pos) = self.scope.binary_search(&v) {
                if x >= self.cards[pos] {
                    return Err(crate::error::out_of_domain(
                        "evidence (entry = variable)",
                        v.0,
                        x,
                        self.cards[pos],
                    ));
                }
                if fixed[pos].is_some_and(|y| y != x) {
                    return Err(Error::InvalidInput {
                        what: "evidence".into(),
                        reason: format!("it gives {v} two different values"),
                    });
                }
                fixed[pos] = Some(x);
            }
        }
        let strides = row_major_strides(&self.cards);
        let mut base = 0;
        let mut scope = Vec::new();
        let mut cards = Vec::new();
        let mut free_strides = Vec::new();
        for pos in 0..self.scope.len() {
            match fixed[pos] {
                Some(x) => base += x * strides[pos],
                None => {
                    scope.push(self.scope[pos]);
                    cards.push(self.cards[pos]);
                    free_strides.push(strides[pos]);
                }
            }
        }
        let mut values = Vec::with_capacity(cards.iter().product());
        for_each_assignment(&cards, |_, a| {
            let i: usize = a.iter().zip(&free_strides).map(|(x, s)| x * s).sum();
            values.push(self.values[base + i]);
        });
        let declared = self.declared.as_ref().and_then(|d| {
            let kept: Vec<VarId> = d
                .iter()
                .copied()
                .filter(|v| scope.binary_search(v).is_ok())
                .collect();
            kept.windows(2).any(|w| w[0] > w[1]).then_some(kept)
        });
        Ok(Factor {
            scope,
            cards,
            values,
            declared,
        })
    }

    /// Multiplies every entry by `k` (a temperature), keeping −∞ as −∞ for `k > 0`.
    ///
    /// # Errors
    /// [`Error::InvalidBeta`] unless `k` is positive and finite.
    pub fn scaled(&self, k: f64) -> Result<Factor> {
        if !(k > 0.0 && k.is_finite()) {
            return Err(Error::InvalidBeta { beta: k });
        }
        let mut f = self.clone();
        f.values.iter_mut().for_each(|v| *v *= k);
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(i: usize) -> VarId {
        VarId::new(i)
    }

    #[test]
    fn permutes_unsorted_scope() {
        // f(x2, x0) with x2 outer, cards (3, 2).
        let f = Factor::new(
            vec![v(2), v(0)],
            vec![3, 2],
            (0..6).map(f64::from).collect(),
        )
        .unwrap();
        assert_eq!(f.scope(), &[v(0), v(2)]);
        for x2 in 0..3 {
            for x0 in 0..2 {
                let full = [x0, 0, x2];
                assert_eq!(f.eval(&full).unwrap(), (x2 * 2 + x0) as f64);
            }
        }
    }

    #[test]
    fn rejects_bad_tables() {
        assert!(matches!(
            Factor::new(vec![v(0)], vec![2], vec![1.0]),
            Err(Error::TableLength { .. })
        ));
        assert!(matches!(
            Factor::new(vec![v(0), v(0)], vec![2, 2], vec![0.0; 4]),
            Err(Error::DuplicateVariable { .. })
        ));
        assert!(matches!(
            Factor::new(vec![v(0)], vec![0], vec![]),
            Err(Error::ZeroCardinality { var: 0 })
        ));
        assert!(matches!(
            Factor::new(vec![v(0)], vec![2], vec![0.0, f64::NAN]),
            Err(Error::InvalidEntry { entry: 1, .. })
        ));
        assert!(Factor::new(vec![v(0)], vec![2], vec![0.0, f64::NEG_INFINITY]).is_ok());
        assert!(Factor::constant(f64::INFINITY).is_err());
    }

    #[test]
    fn add_max_lse_reduce_agree_with_definitions() {
        let f =
            Factor::from_fn(vec![v(0), v(1)], vec![2, 3], |a| (a[0] * 3 + a[1]) as f64).unwrap();
        let g = Factor::from_fn(vec![v(1), v(2)], vec![3, 2], |a| {
            (a[0] as f64) * 0.5 - a[1] as f64
        })
        .unwrap();
        let h = f.add(&g).unwrap();
        assert_eq!(h.scope(), &[v(0), v(1), v(2)]);
        for_each_assignment(&[2, 3, 2], |_, a| {
            let want = f.eval(a).unwrap() + g.eval(a).unwrap();
            assert_eq!(h.eval(a).unwrap(), want);
        });
        let m = h.max_out(v(1)).unwrap();
        let l = h.log_sum_exp_out(v(1)).unwrap();
        for_each_assignment(&[2, 2], |flat, a| {
            let full = |x1| [a[0], x1, a[1]];
            let row: Vec<f64> = (0..3).map(|x1| h.eval(&full(x1)).unwrap()).collect();
            let best = row.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(m.factor.values()[flat], best);
            assert_eq!(row[m.argmax[flat]], best);
            let lse = row.iter().map(|x| x.exp()).sum::<f64>().ln();
            assert!((l.values()[flat] - lse).abs() < 1e-12);
        });
        let r = h.reduce(&[(v(1), 2), (v(7), 0)]).unwrap();
        assert_eq!(r.scope(), &[v(0), v(2)]);
        for_each_assignment(&[2, 2], |flat, a| {
            assert_eq!(r.values()[flat], h.eval(&[a[0], 2, a[1]]).unwrap());
        });
        assert!(h.reduce(&[(v(1), 3)]).is_err());
    }

    #[test]
    fn log_sum_exp_is_stable() {
        let f = Factor::new(vec![v(0)], vec![3], vec![1e6, 1e6, f64::NEG_INFINITY]).unwrap();
        let g = f.log_sum_exp_out(v(0)).unwrap();
        assert_eq!(g.values()[0], 1e6 + 2f64.ln());
        let f = Factor::new(vec![v(0)], vec![2], vec![-1e6, -1e6]).unwrap();
        assert_eq!(
            f.log_sum_exp_out(v(0)).unwrap().values()[0],
            -1e6 + 2f64.ln()
        );
        let f = Factor::new(vec![v(0)], vec![2], vec![f64::NEG_INFINITY; 2]).unwrap();
        assert_eq!(
            f.log_sum_exp_out(v(0)).unwrap().values()[0],
            f64::NEG_INFINITY
        );
    }

    #[test]
    fn ties_break_to_lowest_index() {
        let f = Factor::new(vec![v(0)], vec![3], vec![1.0, 2.0, 2.0]).unwrap();
        assert_eq!(f.max_out(v(0)).unwrap().argmax, vec![1]);
    }

    #[test]
    fn constant_factor_is_valid() {
        let c = Factor::constant(2.5).unwrap();
        assert!(c.scope().is_empty());
        assert_eq!(c.eval(&[]).unwrap(), 2.5);
        let f = Factor::new(vec![v(0)], vec![2], vec![1.0, 2.0]).unwrap();
        assert_eq!(c.add(&f).unwrap().values(), &[3.5, 4.5]);
    }

    #[test]
    fn serde_round_trip_validates() {
        let f = Factor::new(vec![v(0)], vec![2], vec![1.0, -0.5]).unwrap();
        let s = serde_json::to_string(&f).unwrap();
        assert_eq!(serde_json::from_str::<Factor>(&s).unwrap(), f);
        let bad = r#"{"scope":[0],"cards":[2],"values":[1.0]}"#;
        assert!(serde_json::from_str::<Factor>(bad).is_err());
    }

    #[test]
    fn declared_order_is_kept_and_round_trips() {
        // f(x2, x0, x1) declared with x2 outer, mixed cardinalities.
        let f = Factor::new(
            vec![v(2), v(0), v(1)],
            vec![2, 3, 4],
            (0..24).map(f64::from).collect(),
        )
        .unwrap();
        assert_eq!(f.scope(), &[v(0), v(1), v(2)]);
        assert_eq!(f.declared_scope(), &[v(2), v(0), v(1)]);
        assert_eq!(f.declared_cards(), vec![2, 3, 4]);
        assert!(!f.is_declared_sorted());
        let declared = f.declared_values();
        assert_eq!(declared, (0..24).map(f64::from).collect::<Vec<_>>());
        // Rebuilding from the declared view gives the same factor.
        let g = Factor::new(f.declared_scope().to_vec(), f.declared_cards(), declared).unwrap();
        assert_eq!(g, f);
        // The map agrees with eval: declared entry i is stored at map[i].
        let map = f.declared_to_stored().unwrap();
        for_each_assignment(&[2, 3, 4], |i, a| {
            let full = [a[1], a[2], a[0]];
            assert_eq!(f.values()[map[i]], f.eval(&full).unwrap());
            assert_eq!(f.values()[map[i]], i as f64);
        });
        // Serde keeps the declared order; sorted factors serialise as before.
        let s = serde_json::to_string(&f).unwrap();
        assert!(s.contains("declared"));
        assert_eq!(serde_json::from_str::<Factor>(&s).unwrap(), f);
        let sorted = Factor::new(vec![v(0)], vec![2], vec![1.0, 2.0]).unwrap();
        assert!(!serde_json::to_string(&sorted).unwrap().contains("declared"));
        let bad = r#"{"scope":[0,1],"cards":[2,2],"values":[0,0,0,0],"declared":[1,2]}"#;
        assert!(matches!(
            serde_json::from_str::<Factor>(bad),
            Err(e) if e.to_string().contains("permutation")
        ));
        // Results that drop a variable keep the declared order of the rest.
        let r = f.reduce(&[(v(1), 2)]).unwrap();
        assert_eq!(r.declared_scope(), &[v(2), v(0)]);
        let m = f.max_out(v(0)).unwrap().factor;
        assert_eq!(m.declared_scope(), &[v(2), v(1)]);
        let l = f.log_sum_exp_out(v(2)).unwrap();
        assert!(l.is_declared_sorted());
        let c = Factor::new(vec![v(1)], vec![4], vec![0.5; 4]).unwrap();
        assert!(f.add(&c).unwrap().is_declared_sorted());
    }
}
