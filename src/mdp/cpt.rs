//! Conditional probability tables of next-state variables.

use crate::error::{Error, Result};
use crate::mdp::ids::{AgentId, StateVar};

/// Row-major strides (last fastest).
pub(in crate::mdp) fn strides_of(cards: &[usize]) -> Vec<usize> {
    let mut strides = vec![0; cards.len()];
    let mut s = 1;
    for (st, &c) in strides.iter_mut().zip(cards).rev() {
        *st = s;
        s *= c;
    }
    strides
}

/// Product of `cards`, or an error naming `what` on overflow.
pub(in crate::mdp) fn checked_product(
    cards: &[usize],
    what: impl FnOnce() -> Error,
) -> Result<usize> {
    cards
        .iter()
        .try_fold(1usize, |acc, &c| acc.checked_mul(c))
        .ok_or_else(what)
}

/// Calls `f(assignment)` for every assignment of `cards` in row-major order.
pub(in crate::mdp) fn for_each_assignment(cards: &[usize], mut f: impl FnMut(&[usize])) {
    let size: usize = cards.iter().product();
    let mut a = vec![0usize; cards.len()];
    for _ in 0..size {
        f(&a);
        for j in (0..cards.len()).rev() {
            a[j] += 1;
            if a[j] < cards[j] {
                break;
            }
            a[j] = 0;
        }
    }
}

/// The conditional probability table P(x'_i | parents) of one next-state variable.
///
/// The parents are some state variables at time t (in the order given, see
/// [`Cpt::state_parents`]) followed by some agents' actions ([`Cpt::agent_parents`]). Rows are
/// laid out row-major over that parent list (the last agent fastest); each row holds
/// [`Cpt::card`] probabilities, one per value of x'_i. The table covers the parent scope only,
/// never the full state.
///
/// # Invariants
/// Parents exist and are not repeated, the table has Π parent cardinalities rows, and every row
/// is a distribution (entries ≥ 0, not NaN, summing to 1 within [`CPT_ROW_SUM_TOLERANCE`](crate::mdp::CPT_ROW_SUM_TOLERANCE)).
#[derive(Clone, Debug, PartialEq)]
pub struct Cpt {
    pub(in crate::mdp) var: StateVar,
    pub(in crate::mdp) card: usize,
    pub(in crate::mdp) state_parents: Vec<StateVar>,
    pub(in crate::mdp) agent_parents: Vec<AgentId>,
    pub(in crate::mdp) parent_cards: Vec<usize>,
    pub(in crate::mdp) row_strides: Vec<usize>,
    pub(in crate::mdp) probs: Vec<f64>,
}

impl Cpt {
    /// The next-state variable this table predicts.
    pub fn var(&self) -> StateVar {
        self.var
    }

    /// Number of values of the predicted variable (the row length).
    pub fn card(&self) -> usize {
        self.card
    }

    /// Parent state variables (at time t), in row-layout order.
    pub fn state_parents(&self) -> &[StateVar] {
        &self.state_parents
    }

    /// Parent agents (their actions at time t), in row-layout order, after the state parents.
    pub fn agent_parents(&self) -> &[AgentId] {
        &self.agent_parents
    }

    /// Cardinalities of the parents: state parents first, then agents' action counts.
    pub fn parent_cards(&self) -> &[usize] {
        &self.parent_cards
    }

    /// Number of rows (parent assignments).
    pub fn num_rows(&self) -> usize {
        self.probs.len() / self.card
    }

    /// The whole table, `num_rows() × card()` row-major.
    pub fn probs(&self) -> &[f64] {
        &self.probs
    }

    /// Row `row` (the distribution of x'_i for that parent assignment), if it exists.
    pub fn row(&self, row: usize) -> Option<&[f64]> {
        self.probs.get(row * self.card..(row + 1) * self.card)
    }

    /// The rows in layout order; decode a row's parent assignment with [`Cpt::row_parents`].
    pub fn rows(&self) -> std::slice::ChunksExact<'_, f64> {
        self.probs.chunks_exact(self.card)
    }

    /// Row index of a parent assignment: `state_values[j]` is the value of
    /// `state_parents()[j]`, `agent_values[j]` the action of `agent_parents()[j]`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] on a wrong length, [`Error::InvalidAssignment`] on an
    /// out-of-range value.
    pub fn row_index(&self, state_values: &[usize], agent_values: &[usize]) -> Result<usize> {
        if state_values.len() != self.state_parents.len()
            || agent_values.len() != self.agent_parents.len()
        {
            return Err(Error::ShapeMismatch {
                what: format!("state and agent parent values of the CPT of {}", self.var),
                expected: format!(
                    "{} and {}",
                    self.state_parents.len(),
                    self.agent_parents.len()
                ),
                got: format!("{} and {}", state_values.len(), agent_values.len()),
            });
        }
        let mut row = 0;
        for (i, ((&x, &c), &s)) in state_values
            .iter()
            .chain(agent_values)
            .zip(&self.parent_cards)
            .zip(&self.row_strides)
            .enumerate()
        {
            if x >= c {
                return Err(crate::error::out_of_domain(
                    &format!(
                        "parent values of the CPT of {} (state parents, then agents)",
                        self.var
                    ),
                    i,
                    x,
                    c,
                ));
            }
            row += x * s;
        }
        Ok(row)
    }

    /// P(x'_i = `value` | parents), parent values given as in [`Cpt::row_index`].
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] on a wrong length, [`Error::InvalidAssignment`] on an
    /// out-of-range value.
    pub fn prob(
        &self,
        state_values: &[usize],
        agent_values: &[usize],
        value: usize,
    ) -> Result<f64> {
        let row = self.row_index(state_values, agent_values)?;
        if value >= self.card {
            return Err(crate::error::out_of_domain(
                &format!("next value of {}", self.var),
                self.var.0,
                value,
                self.card,
            ));
        }
        Ok(self.probs[row * self.card + value])
    }

    /// Writes the parent assignment of row `row` into `out` (state parents, then agents).
    ///
    /// # Errors
    /// [`Error::InvalidAssignment`] when `row` is out of range, [`Error::ShapeMismatch`] when
    /// `out` has the wrong length.
    pub fn row_parents(&self, row: usize, out: &mut [usize]) -> Result<()> {
        if row >= self.num_rows() {
            return Err(crate::error::out_of_domain(
                &format!("row of the CPT of {}", self.var),
                0,
                row,
                self.num_rows(),
            ));
        }
        if out.len() != self.parent_cards.len() {
            return Err(Error::ShapeMismatch {
                what: format!("buffer of the parents of a row of the CPT of {}", self.var),
                expected: self.parent_cards.len().to_string(),
                got: out.len().to_string(),
            });
        }
        for ((o, &c), &s) in out
            .iter_mut()
            .zip(&self.parent_cards)
            .zip(&self.row_strides)
        {
            *o = (row / s) % c;
        }
        Ok(())
    }

    /// The row selected by a full state and joint action.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when a parent is missing from the vectors,
    /// [`Error::InvalidAssignment`] when its value is out of range.
    pub fn row_given(&self, state: &[usize], joint_action: &[usize]) -> Result<&[f64]> {
        let row = scope_entry(
            state,
            joint_action,
            (&self.state_parents, &self.agent_parents),
            (&self.parent_cards, &self.row_strides),
            || format!("a parent of {}", self.var),
        )?;
        Ok(&self.probs[row * self.card..(row + 1) * self.card])
    }

    /// Row index for a full state and joint action already known to be valid.
    #[inline]
    pub(crate) fn row_unchecked(&self, state: &[usize], joint_action: &[usize]) -> usize {
        let ns = self.state_parents.len();
        let mut row = 0;
        for (p, s) in self.state_parents.iter().zip(&self.row_strides) {
            row += state[p.0] * s;
        }
        for (a, s) in self.agent_parents.iter().zip(&self.row_strides[ns..]) {
            row += joint_action[a.0] * s;
        }
        row
    }
}

/// The row-major entry of the values that `state` and `joint_action` give the variables of
/// `scope` (state variables, then agents), with `cards` and `strides` over that order;
/// `describe` names a scope member for the error of a missing one.
///
/// # Errors
/// [`Error::ShapeMismatch`] when a vector is too short to hold a member of the scope,
/// [`Error::InvalidAssignment`] when a member's value is out of range.
pub(super) fn scope_entry(
    state: &[usize],
    joint_action: &[usize],
    scope: (&[StateVar], &[AgentId]),
    (cards, strides): (&[usize], &[usize]),
    describe: impl Fn() -> String,
) -> Result<usize> {
    let members = scope
        .0
        .iter()
        .map(|p| ("state", p.0, state))
        .chain(scope.1.iter().map(|a| ("joint action", a.0, joint_action)));
    let mut entry = 0;
    for (((what, i, values), &c), &s) in members.zip(cards).zip(strides) {
        match values.get(i) {
            Some(&x) if x < c => entry += x * s,
            Some(&x) => return Err(crate::error::out_of_domain(what, i, x, c)),
            None => {
                return Err(Error::ShapeMismatch {
                    what: format!("length of the {what} ({} is missing)", describe()),
                    expected: format!("more than {i}"),
                    got: values.len().to_string(),
                });
            }
        }
    }
    Ok(entry)
}
