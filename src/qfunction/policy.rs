//! The greedy policy of a linear Q-function, as a [`Policy`].

use std::borrow::Borrow;
use std::sync::Mutex;

use rand::{Rng, RngExt};

use super::{LinearQFunction, QWorkspace};
use crate::error::{Error, Result};
use crate::mdp::{Policy, check_same_action_counts};

/// The greedy policy of a [`LinearQFunction`], usable wherever a [`Policy`] is (evaluation,
/// sample collection), also from several threads: each call borrows a workspace from a small
/// pool.
///
/// `Q` is anything that borrows a Q-function: the Q-function itself (owned), a reference
/// `&LinearQFunction`, or an `Arc<LinearQFunction>` shared with other owners.
///
/// # Examples
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::mdp::Policy;
/// use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let ring6 = SysAdmin::new(Topology::Ring { n: 6 }, SysAdminParams::default())?;
/// let q = LinearQFunction::new(local_basis(&ring6.to_factored_mdp()?, BasisKind::Single)?, &PlanOptions::default())?;
/// let pi = GreedyPolicy::new(&q); // borrows q
/// let mut a = vec![0; 6];
/// pi.act(&ring6.initial_state(), &mut a, &mut Xoshiro256PlusPlus::seed_from_u64(0))?;
/// // A 4-machine star is another shape: refused, not silently evaluated.
/// let star4 = SysAdmin::new(Topology::Star { n: 4 }, SysAdminParams::default())?;
/// assert!(pi.act(&star4.initial_state(), &mut a[..4], &mut Xoshiro256PlusPlus::seed_from_u64(0)).is_err());
/// assert!(Policy::<Vec<usize>>::check_action_counts(&pi, &[2; 4]).is_err());
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Debug)]
pub struct GreedyPolicy<Q = LinearQFunction> {
    q: Q,
    pool: Mutex<Vec<QWorkspace>>,
}

impl<Q: Borrow<LinearQFunction>> GreedyPolicy<Q> {
    /// Wraps a Q-function (owned, borrowed or shared).
    pub fn new(q: Q) -> Self {
        GreedyPolicy {
            q,
            pool: Mutex::new(Vec::new()),
        }
    }

    /// The Q-function.
    pub fn q(&self) -> &LinearQFunction {
        self.q.borrow()
    }

    /// Unwraps the Q-function.
    pub fn into_inner(self) -> Q {
        self.q
    }

    /// Greedy joint action for `state` into `out`.
    ///
    /// # Errors
    /// As [`LinearQFunction::greedy`], and [`Error::ShapeMismatch`] when `out` does not have
    /// one slot per agent of the Q-function.
    pub fn action_into<S: crate::basis::QState + ?Sized>(
        &self,
        state: &S,
        out: &mut [usize],
    ) -> Result<()> {
        let q = self.q.borrow();
        let n = q.basis().action_counts().len();
        if out.len() != n {
            return Err(Error::ShapeMismatch {
                what: "joint-action buffer length (number of agents of the Q-function)".into(),
                expected: n.to_string(),
                got: out.len().to_string(),
            });
        }
        let mut ws = self
            .pool
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_else(|| q.workspace());
        let r = q.greedy(&mut ws, state);
        if r.is_ok() {
            out.copy_from_slice(ws.action());
        }
        if let Ok(mut p) = self.pool.lock() {
            p.push(ws);
        }
        r.map(|_| ())
    }
}

/// Any state the Q-function reads ([`crate::basis::QState`]: `Vec<usize>`, `Vec<f64>`, a
/// tile-coded state, a state type of your own): its greedy joint action.
impl<S, Q> Policy<S> for GreedyPolicy<Q>
where
    S: crate::basis::QState + ?Sized,
    Q: Borrow<LinearQFunction>,
{
    /// The greedy joint action.
    fn act(&self, state: &S, joint_action: &mut [usize], _rng: &mut dyn Rng) -> Result<()> {
        self.action_into(state, joint_action)
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        check_same_action_counts(self.q.borrow().basis().action_counts(), action_counts)
    }
}

/// The ε-greedy policy of a [`LinearQFunction`]: the greedy joint action, then each agent
/// independently replaced by a uniform random action with probability ε. Collects samples
/// near a learned policy while still trying every action (used by
/// [`lspi_rounds`](crate::learn::lspi::lspi_rounds)).
///
/// # Examples
/// ```
/// use coordinated_rl::basis::{BasisKind, local_basis};
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
/// use coordinated_rl::elimination::PlanOptions;
/// use coordinated_rl::mdp::Policy;
/// use coordinated_rl::qfunction::{EpsilonGreedyPolicy, LinearQFunction};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let ring = SysAdmin::new(Topology::Ring { n: 4 }, SysAdminParams::default())?;
/// let q = LinearQFunction::new(local_basis(&ring.to_factored_mdp()?, BasisKind::Single)?, &PlanOptions::default())?;
/// let pi = EpsilonGreedyPolicy::new(&q, 0.2)?;
/// let mut a = vec![0; 4];
/// pi.act(&ring.initial_state(), &mut a, &mut Xoshiro256PlusPlus::seed_from_u64(0))?;
/// assert!(a.iter().all(|&x| x < 2));
/// assert!(EpsilonGreedyPolicy::new(&q, 1.5).is_err());
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Debug)]
pub struct EpsilonGreedyPolicy<Q = LinearQFunction> {
    greedy: GreedyPolicy<Q>,
    epsilon: f64,
}

impl<Q: Borrow<LinearQFunction>> EpsilonGreedyPolicy<Q> {
    /// Wraps a Q-function (owned, borrowed or shared) with exploration probability `epsilon`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when `epsilon` is not in [0, 1].
    pub fn new(q: Q, epsilon: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&epsilon) {
            return Err(Error::InvalidConfig {
                field: "EpsilonGreedyPolicy.epsilon".into(),
                value: epsilon.to_string(),
                reason: "must lie in [0, 1]".into(),
            });
        }
        Ok(EpsilonGreedyPolicy {
            greedy: GreedyPolicy::new(q),
            epsilon,
        })
    }

    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// The Q-function.
    pub fn q(&self) -> &LinearQFunction {
        self.greedy.q()
    }
}

/// Any state the Q-function reads: the greedy joint action with each agent's action
/// resampled uniformly with probability ε (one uniform draw per agent, then one more for
/// each agent that explores).
impl<S, Q> Policy<S> for EpsilonGreedyPolicy<Q>
where
    S: crate::basis::QState + ?Sized,
    Q: Borrow<LinearQFunction>,
{
    fn act(&self, state: &S, joint_action: &mut [usize], rng: &mut dyn Rng) -> Result<()> {
        self.greedy.action_into(state, joint_action)?;
        let counts = self.greedy.q().basis().action_counts();
        for (a, &k) in joint_action.iter_mut().zip(counts) {
            if rng.random::<f64>() < self.epsilon {
                *a = rng.random_range(0..k.max(1));
            }
        }
        Ok(())
    }

    fn check_action_counts(&self, action_counts: &[usize]) -> Result<()> {
        check_same_action_counts(self.greedy.q().basis().action_counts(), action_counts)
    }
}
