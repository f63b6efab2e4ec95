//! Softmax policy search (Guestrin, Lagoudakis & Parr 2002, Section 6): the policy
//! π_w(a|x) ∝ exp(β Σ_j Q_j(x, a)) with Q linear in w, trained by REINFORCE with a per-time
//! baseline (GPOMDP-style credit: each score is weighted by the return from its own step on).
//!
//! Everything runs through the coordination graph: actions are drawn by the sample pass, and
//! ∇_w ln π(a|x) = β (φ(x, a) − E_π[φ(x, ·)]) takes the expectation from the sum pass's
//! marginals — the joint action space is never enumerated.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::Simulator;
use crate::memory::{MemoryCap, MemoryEstimate};
use crate::qfunction::{LinearQFunction, SparseFeatures};

/// Most entries of the score buffer one policy-gradient iteration keeps (2^27 f64, 1 GiB).
pub const MAX_SCORE_ENTRIES: usize = 1 << 27;

/// Policy-gradient settings.
///
/// Defaults: 30 iterations of 10 episodes of 100 steps, γ = 0.95, β = 5, step size 0.02 applied
/// to the gradient of the per-agent return, per-time baseline on, `memory_cap =`
/// [`MemoryCap::DEFAULT`] (4 GiB).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PolicyGradientConfig {
    /// Gradient steps.
    pub iterations: usize,
    /// Episodes per gradient estimate.
    pub episodes_per_iteration: usize,
    /// Steps per episode.
    pub episode_length: usize,
    /// Discount γ in [0, 1).
    pub discount: f64,
    /// Inverse temperature β > 0 of the softmax policy.
    pub beta: f64,
    /// Gradient-ascent step size.
    pub step_size: f64,
    /// Subtract the mean return-to-go at each time step (across the iteration's episodes).
    pub baseline: bool,
    /// Cap on the predicted memory of a run ([`PolicyGradientConfig::memory_estimate`]),
    /// checked before anything is allocated.
    pub memory_cap: MemoryCap,
}

impl Default for PolicyGradientConfig {
    fn default() -> Self {
        PolicyGradientConfig {
            iterations: 30,
            episodes_per_iteration: 10,
            episode_length: 100,
            discount: 0.95,
            beta: 5.0,
            step_size: 0.02,
            baseline: true,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl PolicyGradientConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: String, reason: &str| {
            Err(Error::InvalidConfig {
                field: format!("PolicyGradientConfig.{name}"),
                value,
                reason: reason.into(),
            })
        };
        for (name, v) in [
            ("iterations", self.iterations),
            ("episodes_per_iteration", self.episodes_per_iteration),
            ("episode_length", self.episode_length),
        ] {
            if v == 0 {
                return bad(name, "0".into(), "must be at least 1");
            }
        }
        if !(0.0..1.0).contains(&self.discount) {
            return bad("discount", self.discount.to_string(), "must be in [0, 1)");
        }
        if !(self.beta > 0.0 && self.beta.is_finite()) {
            return bad("beta", self.beta.to_string(), "must be positive and finite");
        }
        if !(self.step_size > 0.0 && self.step_size.is_finite()) {
            return bad(
                "step_size",
                self.step_size.to_string(),
                "must be positive and finite",
            );
        }
        Ok(())
    }

    /// The predicted dominant allocations of a run with `features` features: the score buffer
    /// (episodes × length × features `f64`), per-step rewards and returns-to-go (2 × episodes
    /// × length `f64`), the gradient and the best weights (2 × features `f64`) and the
    /// learning curve (2 × iterations `f64`).
    pub fn memory_estimate(&self, features: usize) -> MemoryEstimate {
        let steps =
            (self.episodes_per_iteration as u128).saturating_mul(self.episode_length as u128);
        let mut need = MemoryEstimate::new("policy gradient");
        need.add_u128::<f64>(steps.saturating_mul(features as u128))
            .add_u128::<f64>(steps.saturating_mul(2))
            .add::<usize>(self.episodes_per_iteration)
            .add_u128::<f64>((features as u128).saturating_mul(2))
            .add_u128::<f64>((self.iterations as u128).saturating_mul(2));
        need
    }
}

/// The learning curve of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyGradientReport {
    /// Per iteration, the mean over its episodes of (1/n) Σ_t γ^t r_t under the softmax policy.
    pub iteration_returns: Vec<f64>,
    /// Norm of each gradient estimate.
    pub gradient_norms: Vec<f64>,
    /// The iteration whose weights were kept (see [`policy_gradient`]); 0 means the initial
    /// weights.
    pub best_iteration: usize,
}

/// ∇_w ln π(a|x) = β (φ(x, a) − E_π[φ(x, ·)]) for a = the action just drawn, into `out`.
///
/// # Errors
/// As [`LinearQFunction::expected_features`] and [`LinearQFunction::features`].
pub fn score_function(
    q: &LinearQFunction,
    ws: &mut crate::qfunction::QWorkspace,
    state: &[usize],
    action: &[usize],
    beta: f64,
    phi: &mut SparseFeatures,
    out: &mut [f64],
) -> Result<()> {
    q.expected_features(ws, state, beta, out)?;
    for o in out.iter_mut() {
        *o *= -beta;
    }
    q.features_into(ws, state, action, phi)?;
    for (&i, &v) in phi.indices.iter().zip(&phi.values) {
        out[i] += beta * v;
    }
    Ok(())
}

/// Trains the softmax policy of `q` by gradient ascent on the discounted per-agent return,
/// starting from `q`'s weights (e.g. LSPI's or Q-learning's, as the paper proposes).
///
/// After every iteration the weights that produced the best iteration return so far (the
/// initial weights included, estimated by the first iteration's episodes) are kept in `q`, so a
/// run seeded with good weights does not end on a noisy worse step.
///
/// # Errors
/// [`Error::InvalidConfig`] for a bad config; [`Error::ResourceLimit`] when
/// [`PolicyGradientConfig::memory_estimate`] exceeds `config.memory_cap` or the score buffer
/// exceeds [`MAX_SCORE_ENTRIES`] (both checked before allocating); [`Error::Diverged`] for a
/// diverging gradient; errors of the environment or of `q`.
///
/// # Complexity
/// Per step: one sample pass and one sum pass with marginals over the coordination graph, plus
/// O(k) for the score vector of k features.
pub fn policy_gradient<E, R>(
    env: &E,
    q: &mut LinearQFunction,
    config: &PolicyGradientConfig,
    rng: &mut R,
) -> Result<PolicyGradientReport>
where
    E: Simulator<State = Vec<usize>>,
    R: Rng + ?Sized,
{
    config.validate()?;
    crate::mdp::check_discount_matches(
        "PolicyGradientConfig.discount",
        config.discount,
        env.discount(),
    )?;
    let mut rng = rng;
    crate::mdp::check_same_action_counts(q.basis().action_counts(), env.action_counts())?;
    let n = env.num_agents().max(1);
    let k = q.num_features();
    let (m, h) = (config.episodes_per_iteration, config.episode_length);
    config.memory_cap.check(&config.memory_estimate(k))?;
    let score_entries = m
        .checked_mul(h)
        .and_then(|mh| mh.checked_mul(k))
        .filter(|&e| e <= MAX_SCORE_ENTRIES)
        .ok_or_else(|| Error::ResourceLimit {
            what: "policy-gradient score buffer (episodes x length x features)".into(),
            needed: (m as u128)
                .saturating_mul(h as u128)
                .saturating_mul(k as u128),
            cap: MAX_SCORE_ENTRIES as u128,
        })?;
    let mut ws = q.workspace();
    let mut phi = SparseFeatures::default();
    let mut scores = vec![0.0; score_entries];
    let mut rewards_t = vec![0.0; m * h];
    let mut lengths = vec![0usize; m];
    let mut rewards = vec![0.0; env.num_agents()];
    let mut next_state = Vec::new();
    let mut grad = vec![0.0; k];
    let mut report = PolicyGradientReport {
        iteration_returns: Vec::new(),
        gradient_norms: Vec::new(),
        best_iteration: 0,
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    for it in 0..config.iterations {
        let mut mean_return = 0.0;
        for e in 0..m {
            let mut state = env.reset(&mut rng);
            let mut t = 0;
            while t < h {
                let action = q.sample_action(&mut ws, &state, config.beta, rng)?.to_vec();
                let out = &mut scores[(e * h + t) * k..(e * h + t + 1) * k];
                score_function(q, &mut ws, &state, &action, config.beta, &mut phi, out)?;
                if next_state.len() != state.len() {
                    next_state = state.clone();
                }
                let status =
                    env.step_into(&state, &action, &mut next_state, &mut rewards, &mut rng)?;
                rewards_t[e * h + t] = rewards.iter().sum::<f64>() / n as f64;
                std::mem::swap(&mut state, &mut next_state);
                t += 1;
                if status.terminated || status.truncated {
                    break;
                }
            }
            lengths[e] = t;
            let mut ret = 0.0;
            for t in (0..t).rev() {
                ret = rewards_t[e * h + t] + config.discount * ret;
            }
            mean_return += ret / m as f64;
        }
        // Keep the best weights seen (their estimate is this iteration's episodes).
        if best.as_ref().is_none_or(|(b, _)| mean_return > *b) {
            best = Some((mean_return, q.weights().to_vec()));
            report.best_iteration = it;
        }
        report.iteration_returns.push(mean_return);
        // Returns-to-go G_t (discounted from t), per-time baseline, gradient.
        let mut togo = vec![0.0; m * h];
        for e in 0..m {
            let mut g = 0.0;
            for t in (0..lengths[e]).rev() {
                g = rewards_t[e * h + t] + config.discount * g;
                togo[e * h + t] = g;
            }
        }
        grad.fill(0.0);
        for t in 0..h {
            let alive: Vec<usize> = (0..m).filter(|&e| t < lengths[e]).collect();
            if alive.is_empty() {
                break;
            }
            let base = if config.baseline {
                alive.iter().map(|&e| togo[e * h + t]).sum::<f64>() / alive.len() as f64
            } else {
                0.0
            };
            let disc = config.discount.powi(t as i32);
            for &e in &alive {
                let c = disc * (togo[e * h + t] - base) / m as f64;
                for (g, s) in grad
                    .iter_mut()
                    .zip(&scores[(e * h + t) * k..(e * h + t + 1) * k])
                {
                    *g += c * s;
                }
            }
        }
        let norm = grad.iter().map(|g| g * g).sum::<f64>().sqrt();
        if !norm.is_finite() {
            return Err(Error::Diverged {
                learner: "policy gradient",
                at: format!("iteration {it}"),
                quantity: "gradient norm".into(),
                value: norm,
            });
        }
        report.gradient_norms.push(norm);
        for (w, g) in q.weights_mut().iter_mut().zip(&grad) {
            *w += config.step_size * g;
        }
    }
    if let Some((_, w)) = best {
        q.set_weights(&w)?;
    }
    Ok(report)
}
