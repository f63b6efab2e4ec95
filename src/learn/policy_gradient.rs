//! Softmax policy search (Guestrin, Lagoudakis & Parr 2002, Section 6): the policy
//! π_w(a|x) ∝ exp(β Σ_j Q_j(x, a)) with Q linear in w, trained on the discounted return with a
//! per-time baseline (GPOMDP-style credit: each score is weighted by the return from its own
//! step on).
//!
//! Everything runs through the coordination graph: actions are drawn by the sample pass, and
//! ∇_w ln π(a|x) = β (φ(x, a) − E_π[φ(x, ·)]) takes the expectation from the sum pass's
//! marginals — the joint action space is never enumerated.
//!
//! # The step ([`PgStep`])
//! The default is the natural gradient (Kakade 2002) with a step derived from a trust region:
//! the direction solves F v = g, with g the estimated gradient and F = E[ψ ψᵀ] the Fisher
//! matrix of the policy (ψ the scores of the iteration's steps, already stored), by conjugate
//! gradients on Fisher–vector products Ψᵀ(Ψ v)/N — F is never formed. The step length makes
//! the policy's predicted change ½ Δwᵀ F Δw equal to [`PolicyGradientConfig::kl_per_agent`]
//! × n, a KL divergence per step that does not depend on the scale of the rewards, of the
//! features or of β. A fixed step on the plain gradient ([`PgStep::Vanilla`], the only step
//! before) moved SysAdmin's weights so little in 30 iterations from zero that the greedy
//! policy stayed at q = 0.45–0.49, and on a chain of pumps it overshot (q = −0.1 to 0.7).
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::Simulator;
use crate::memory::{MemoryCap, MemoryEstimate};
use crate::qfunction::{LinearQFunction, ScoreLayout, SparseFeatures, SparseScore};

/// Most entries of the score buffer one policy-gradient iteration keeps (2^27 f64, 1 GiB).
pub const MAX_SCORE_ENTRIES: usize = 1 << 27;

/// How a policy-gradient iteration turns its gradient estimate into a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum PgStep {
    /// The natural gradient by conjugate gradients on the Fisher matrix of the iteration's
    /// scores, scaled to a predicted KL divergence of
    /// [`PolicyGradientConfig::kl_per_agent`] × n × (the policy's mean entropy over the
    /// iteration's states ÷ the uniform policy's) per iteration (see the module docs).
    #[default]
    Natural,
    /// w ← w + [`PolicyGradientConfig::step_size`] · g (every release before this one).
    Vanilla,
}

/// Policy-gradient settings.
///
/// Defaults: 30 iterations of 20 episodes of 100 steps, γ the simulator's, β = 5, the natural-gradient
/// step ([`PgStep::Natural`]) with a KL of 0.01 per agent and iteration, at most 10 conjugate
/// gradient steps, Fisher damping 1 (relative to the mean diagonal: the direction is
/// (F + tr(F)/k · I)⁻¹ g), per-time baseline on, `memory_cap =` [`MemoryCap::DEFAULT`]
/// (4 GiB). `step_size` (0.02) applies to [`PgStep::Vanilla`] only.
///
/// How they were chosen: from zero weights on SysAdmin star, the supply line, the pumps, the
/// ring of relays, FireFightingGraph and the repair crew (n = 3, 5 seeds, exact q of the greedy
/// policy), KL 0.05 with damping 1e-3 overshot (q < 0 on three models), KL 0.01 with damping
/// 0.1 left single seeds at q = 0.29–0.44, and KL 0.01 with damping 1 and 20 episodes per
/// iteration reached q ≥ 0.74 on every seed (means 0.91–0.995); the former default (a fixed
/// step 0.02 on 10 episodes) stayed at q = 0.45–0.49 on SysAdmin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
#[non_exhaustive]
pub struct PolicyGradientConfig {
    /// Gradient steps.
    pub iterations: usize,
    /// Episodes per gradient estimate.
    pub episodes_per_iteration: usize,
    /// Steps per episode.
    pub episode_length: usize,
    /// Discount γ in [0, 1); `None` (the default) takes the simulator's. A set value must
    /// equal the simulator's ([`Error::DiscountMismatch`]).
    pub discount: Option<f64>,
    /// Inverse temperature β > 0 of the softmax policy.
    pub beta: f64,
    /// Gradient-ascent step size of [`PgStep::Vanilla`].
    pub step_size: f64,
    /// How the gradient becomes a step.
    pub step: PgStep,
    /// Predicted KL divergence between the policies before and after a natural step, per
    /// agent, > 0. The step's budget is this × the number of agents × the entropy share
    /// H(π)/H(uniform) of the current policy (mean over the iteration's states): full steps
    /// from zero weights, small ones from a sharp seed such as LSPI's weights.
    pub kl_per_agent: f64,
    /// Most conjugate-gradient steps of the natural direction, at least 1. The default 10
    /// (as in TRPO, Schulman et al. 2015) leaves a relative residual of about 0.05–0.1 on
    /// FireFightingGraph n = 50 under the default damping (0.01 after 20 steps, which cost
    /// twice the Fisher products for the same q in the learner matrix).
    pub cg_iterations: usize,
    /// Damping of the Fisher matrix, relative to its mean diagonal (F + d · tr(F)/k · I), ≥ 0.
    pub fisher_damping: f64,
    /// Subtract the mean return-to-go at each time step (across the iteration's episodes).
    pub baseline: bool,
    /// Cap on the predicted memory of a run ([`PolicyGradientConfig::memory_estimate_of`]),
    /// checked before anything is allocated.
    pub memory_cap: MemoryCap,
}

crate::builder::builder_steps!(PolicyGradientConfig {
    with_iterations => iterations: usize,
    with_episodes_per_iteration => episodes_per_iteration: usize,
    with_episode_length => episode_length: usize,
    with_beta => beta: f64,
    with_step_size => step_size: f64,
    with_step => step: PgStep,
    with_kl_per_agent => kl_per_agent: f64,
    with_cg_iterations => cg_iterations: usize,
    with_fisher_damping => fisher_damping: f64,
    with_baseline => baseline: bool,
    with_memory_cap => memory_cap: MemoryCap,
} optional {
    with_discount => discount: f64,
});

impl Default for PolicyGradientConfig {
    fn default() -> Self {
        PolicyGradientConfig {
            iterations: 30,
            episodes_per_iteration: 20,
            episode_length: 100,
            discount: None,
            beta: 5.0,
            step_size: 0.02,
            step: PgStep::default(),
            kl_per_agent: 0.01,
            cg_iterations: 10,
            fisher_damping: 1.0,
            baseline: true,
            memory_cap: MemoryCap::DEFAULT,
        }
    }
}

impl PolicyGradientConfig {
    /// The discount of a run whose config was resolved (`policy_gradient` sets it from the
    /// simulator when `None`); NaN, which the run would report as divergence, if it was not.
    fn gamma(&self) -> f64 {
        self.discount.unwrap_or(f64::NAN)
    }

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
        if let Some(g) = self.discount
            && !(0.0..1.0).contains(&g)
        {
            return bad("discount", g.to_string(), "must be in [0, 1)");
        }
        if !(self.beta > 0.0 && self.beta.is_finite()) {
            return bad("beta", self.beta.to_string(), "must be positive and finite");
        }
        if !(self.kl_per_agent > 0.0 && self.kl_per_agent.is_finite()) {
            return bad(
                "kl_per_agent",
                self.kl_per_agent.to_string(),
                "must be positive and finite",
            );
        }
        if self.cg_iterations == 0 {
            return bad("cg_iterations", "0".into(), "must be at least 1");
        }
        if !(self.fisher_damping >= 0.0 && self.fisher_damping.is_finite()) {
            return bad(
                "fisher_damping",
                self.fisher_damping.to_string(),
                "must be finite and >= 0",
            );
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

    /// The predicted dominant allocations of a run with `features` features, besides the
    /// Q-function's workspace: the score buffer (episodes × length × features `f64` and as
    /// many segment starts), per-step rewards and returns-to-go (2 × episodes × length
    /// `f64`), the feature-sized vectors (the gradient, the initial and the best weights, the
    /// natural step's conjugate-gradient vectors and the step: at most 9 × features `f64`) and
    /// the learning curve (2 × iterations `f64`).
    ///
    /// An upper bound for any Q-function of `features` features: the scores are stored
    /// sparsely, at most `features` values per step (the run itself checks
    /// [`memory_estimate_of`](Self::memory_estimate_of)).
    pub fn memory_estimate(&self, features: usize) -> MemoryEstimate {
        self.estimate(features, features, features)
    }

    /// The predicted memory of a run on `q`: as [`memory_estimate`](Self::memory_estimate),
    /// with the score buffer at its sparse size (one value per action entry of each block that
    /// reads an action, one start per such block, per step; see [`policy_gradient`]).
    pub fn memory_estimate_of(&self, q: &LinearQFunction) -> MemoryEstimate {
        self.estimate_with(&q.score_layout(), q.num_features())
    }

    /// [`memory_estimate_of`](Self::memory_estimate_of) for a Q-function of `features`
    /// features whose scores are laid out by `layout`.
    fn estimate_with(&self, layout: &ScoreLayout, features: usize) -> MemoryEstimate {
        self.estimate(layout.len(), layout.segments(), features)
    }

    /// Scores of `values` f64 and `starts` usize per step, `features` weights.
    fn estimate(&self, values: usize, starts: usize, features: usize) -> MemoryEstimate {
        let steps =
            (self.episodes_per_iteration as u128).saturating_mul(self.episode_length as u128);
        let mut need = MemoryEstimate::new("policy gradient");
        need.add_u128::<f64>(steps.saturating_mul(values as u128))
            .add_u128::<usize>(steps.saturating_mul(starts as u128))
            .add_u128::<f64>(steps.saturating_mul(2))
            .add::<usize>(self.episodes_per_iteration)
            .add_u128::<f64>((features as u128).saturating_mul(9))
            .add_u128::<f64>((self.iterations as u128).saturating_mul(2));
        need
    }
}

/// The learning curve of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyGradientReport {
    /// Per iteration, the mean over its episodes of (1/n) Σ_t γ^t r_t under the softmax policy
    /// of the weights before its step; one entry more than `iterations`: the last measures the
    /// final weights (their episodes take no step).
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
    state: &(impl crate::basis::QState + ?Sized),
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
/// After every iteration the weights whose iteration return has the best lower confidence
/// bound so far (mean − one standard error over the iteration's episodes; the initial weights
/// included, estimated by the first iteration's episodes) are kept in `q`, so a run seeded
/// with good weights does not end on a noisy worse step. When that is a trained iterate, its
/// greedy policy and the seed's are then run on the same 2 × `episodes_per_iteration`
/// episodes (shared simulator streams) and the seed is restored if its greedy return is
/// higher ([`PolicyGradientReport::best_iteration`] is then 0): the iteration returns measure
/// the softmax policy, while a seed from LSPI is usually used greedily.
///
/// `env` may have any state type the Q-function reads ([`crate::basis::QState`]):
/// `Vec<usize>` for factored models, `Vec<f64>` for real feature blocks
/// ([`crate::basis::real`]), a [`TiledState`](crate::basis::TiledState) of a simulator with
/// tile-coded observations ([`crate::basis::tiles`]), or a state type of the user's own.
///
/// # Errors
/// [`Error::InvalidConfig`] for a bad config; [`Error::ResourceLimit`] when
/// [`PolicyGradientConfig::memory_estimate_of`] exceeds `config.memory_cap` or the score
/// buffer exceeds [`MAX_SCORE_ENTRIES`] (both checked before allocating); [`Error::Diverged`]
/// for a diverging gradient; errors of the environment or of `q`.
///
/// # Complexity
/// Per step: one conditioning, one sum pass with marginals and one draw from its forward
/// messages over the coordination graph. The step's score ∇ ln π(a|x) is stored sparsely: a
/// state-only feature's score is zero, and an indicator block's is zero outside the row of the
/// current local state, so a step keeps Σ over blocks that read an action of their action
/// entries (indicators) or features (tables, custom) — not k values. Each conjugate-gradient
/// product of the natural step costs O(steps × that sum).
pub fn policy_gradient<E, R>(
    env: &E,
    q: &mut LinearQFunction,
    config: &PolicyGradientConfig,
    rng: &mut R,
) -> Result<PolicyGradientReport>
where
    E: Simulator,
    E::State: crate::basis::QState,
    R: Rng + ?Sized,
{
    config.validate()?;
    let gamma = crate::mdp::resolve_discount(
        "PolicyGradientConfig.discount",
        config.discount,
        env.discount(),
    )?;
    // The run's config, its discount resolved (read through `PolicyGradientConfig::gamma`).
    let resolved = PolicyGradientConfig {
        discount: Some(gamma),
        ..config.clone()
    };
    let config = &resolved;
    let mut rng = rng;
    crate::mdp::check_same_action_counts(q.basis().action_counts(), env.action_counts())?;
    let n = env.num_agents().max(1);
    let k = q.num_features();
    let (m, h) = (config.episodes_per_iteration, config.episode_length);
    let layout = q.score_layout();
    config.memory_cap.check(&config.estimate_with(&layout, k))?;
    let (sl, ns) = (layout.len(), layout.segments());
    let score_entries = m
        .checked_mul(h)
        .and_then(|mh| mh.checked_mul(sl))
        .filter(|&e| e <= MAX_SCORE_ENTRIES)
        .ok_or_else(|| Error::ResourceLimit {
            what: "policy-gradient score buffer (episodes x length x score entries)".into(),
            needed: (m as u128)
                .saturating_mul(h as u128)
                .saturating_mul(sl as u128),
            cap: MAX_SCORE_ENTRIES as u128,
        })?;
    let mut ws = q.workspace();
    let mut scores = vec![0.0; score_entries];
    let mut starts = vec![0usize; m * h * ns];
    let mut rewards_t = vec![0.0; m * h];
    let mut lengths = vec![0usize; m];
    let mut rewards = vec![0.0; env.num_agents()];
    // The next state's buffer, made from the first state and reused.
    let mut spare: Option<E::State> = None;
    let mut grad = vec![0.0; k];
    let mut report = PolicyGradientReport {
        iteration_returns: Vec::new(),
        gradient_norms: Vec::new(),
        best_iteration: 0,
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    let initial = q.weights().to_vec();
    let mut episode_returns = vec![0.0; m];
    let mut action = Vec::with_capacity(env.num_agents());
    let mut togo = vec![0.0; m * h];
    let mut alive = Vec::with_capacity(m);
    // The entropy of the uniform joint policy, Σ_i ln |A_i|.
    let max_entropy: f64 = env.action_counts().iter().map(|&c| (c as f64).ln()).sum();
    // Iteration `config.iterations` only measures the final weights (no step).
    for it in 0..=config.iterations {
        let mut mean_return = 0.0;
        let (mut entropy, mut visited) = (0.0, 0usize);
        for e in 0..m {
            let mut state = env.reset(&mut rng);
            let mut next_state = spare.take().unwrap_or_else(|| state.clone());
            let mut t = 0;
            while t < h {
                let i = e * h + t;
                entropy += q.sample_with_score(
                    &mut ws,
                    crate::basis::Obs::of(&state),
                    config.beta,
                    rng,
                    &layout,
                    &mut starts[i * ns..(i + 1) * ns],
                    &mut scores[i * sl..(i + 1) * sl],
                )?;
                action.clear();
                action.extend_from_slice(ws.action());
                visited += 1;
                let status =
                    env.step_into(&state, &action, &mut next_state, &mut rewards, &mut rng)?;
                rewards_t[e * h + t] = rewards.iter().sum::<f64>() / n as f64;
                std::mem::swap(&mut state, &mut next_state);
                t += 1;
                if status.terminated || status.truncated {
                    break;
                }
            }
            spare = Some(next_state);
            lengths[e] = t;
            let mut ret = 0.0;
            for t in (0..t).rev() {
                ret = rewards_t[e * h + t] + config.gamma() * ret;
            }
            mean_return += ret / m as f64;
            episode_returns[e] = ret;
        }
        // Keep the weights with the best lower confidence bound on their return, mean − one
        // standard error over the iteration's episodes: the best mean of noisy estimates
        // favours a lucky iteration over the seed weights (policy gradient from LSPI's
        // weights lost 0.08 of q on FireFightingGraph that way).
        let var = if m > 1 {
            episode_returns
                .iter()
                .map(|r| (r - mean_return).powi(2))
                .sum::<f64>()
                / (m - 1) as f64
        } else {
            0.0
        };
        let lower = mean_return - (var / m as f64).sqrt();
        if best.as_ref().is_none_or(|(b, _)| lower > *b) {
            best = Some((lower, q.weights().to_vec()));
            report.best_iteration = it;
        }
        report.iteration_returns.push(mean_return);
        if it == config.iterations {
            break;
        }
        // Returns-to-go G_t (discounted from t), per-time baseline, gradient.
        togo.fill(0.0);
        for e in 0..m {
            let mut g = 0.0;
            for t in (0..lengths[e]).rev() {
                g = rewards_t[e * h + t] + config.gamma() * g;
                togo[e * h + t] = g;
            }
        }
        grad.fill(0.0);
        for t in 0..h {
            alive.clear();
            alive.extend((0..m).filter(|&e| t < lengths[e]));
            if alive.is_empty() {
                break;
            }
            let base = if config.baseline {
                alive.iter().map(|&e| togo[e * h + t]).sum::<f64>() / alive.len() as f64
            } else {
                0.0
            };
            let disc = config.gamma().powi(t as i32);
            for &e in &alive {
                let c = disc * (togo[e * h + t] - base) / m as f64;
                score_at(&scores, &starts, &layout, e * h + t).add_to(&layout, c, &mut grad);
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
        match config.step {
            PgStep::Vanilla => {
                for (w, g) in q.weights_mut().iter_mut().zip(&grad) {
                    *w += config.step_size * g;
                }
            }
            _ => {
                let steps: usize = lengths.iter().sum();
                let psi = Scores {
                    scores: &scores,
                    starts: &starts,
                    layout: &layout,
                    h,
                    k,
                    lengths: &lengths,
                    steps,
                };
                // The KL budget shrinks with the policy's entropy (relative to the uniform
                // policy's): from zero weights the steps are large, from a sharp seed (LSPI's
                // weights) small, so a good seed is refined rather than overwritten.
                let share = if max_entropy > 0.0 {
                    (entropy / visited.max(1) as f64 / max_entropy).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                if let Some(step) = natural_step(&psi, &grad, config, n as f64 * share) {
                    for (w, d) in q.weights_mut().iter_mut().zip(&step) {
                        *w += d;
                    }
                }
            }
        }
    }
    if let Some((_, w)) = best {
        // The returns above are the softmax policy's; a user of the seed weights (LSPI's)
        // acts greedily. Keep the seed unless the trained weights' greedy policy does at
        // least as well on the same episodes (common random numbers: every episode's
        // simulator stream is shared by both policies).
        // Not from zero weights: their greedy policy is the tie-break "action 0 everywhere",
        // not a seed anyone chose.
        if report.best_iteration > 0 && initial.iter().any(|&v| v != 0.0) {
            let episodes = 2 * m;
            let base: u64 = rng.random();
            let mut total = [0.0; 2];
            for (slot, weights) in [&initial, &w].into_iter().enumerate() {
                q.set_weights(weights)?;
                for e in 0..episodes {
                    let mut erng = crate::rng::stream_rng(base, e as u64);
                    total[slot] += greedy_return(env, q, &mut ws, config, &mut erng)?;
                }
            }
            q.set_weights(if total[1] >= total[0] { &w } else { &initial })?;
            if total[1] < total[0] {
                report.best_iteration = 0;
            }
        } else {
            q.set_weights(&w)?;
        }
    }
    Ok(report)
}

/// The discounted per-agent return of one episode of `q`'s greedy policy.
fn greedy_return<E>(
    env: &E,
    q: &LinearQFunction,
    ws: &mut crate::qfunction::QWorkspace,
    config: &PolicyGradientConfig,
    rng: &mut dyn Rng,
) -> Result<f64>
where
    E: Simulator,
    E::State: crate::basis::QState,
{
    let n = env.num_agents().max(1) as f64;
    let mut state = env.reset(rng);
    let mut next_state = state.clone();
    let mut rewards = vec![0.0; env.num_agents()];
    let (mut ret, mut disc) = (0.0, 1.0);
    let mut action = Vec::with_capacity(env.num_agents());
    for _ in 0..config.episode_length {
        q.greedy(ws, &state)?;
        action.clear();
        action.extend_from_slice(ws.action());
        let status = env.step_into(&state, &action, &mut next_state, &mut rewards, rng)?;
        ret += disc * rewards.iter().sum::<f64>() / n;
        disc *= config.gamma();
        std::mem::swap(&mut state, &mut next_state);
        if status.terminated || status.truncated {
            break;
        }
    }
    Ok(ret)
}

/// Step `i`'s score in the iteration's buffers.
fn score_at<'a>(
    scores: &'a [f64],
    starts: &'a [usize],
    layout: &ScoreLayout,
    i: usize,
) -> SparseScore<'a> {
    let (sl, ns) = (layout.len(), layout.segments());
    SparseScore {
        starts: &starts[i * ns..(i + 1) * ns],
        values: &scores[i * sl..(i + 1) * sl],
    }
}

/// The scores ψ of one iteration: episode e's step t is step e · h + t of the buffers (see
/// [`score_at`]); `k` features.
struct Scores<'a> {
    scores: &'a [f64],
    starts: &'a [usize],
    layout: &'a ScoreLayout,
    h: usize,
    k: usize,
    lengths: &'a [usize],
    steps: usize,
}

impl Scores<'_> {
    /// y = F v = (1/N) Σ ψ (ψ · v) over the iteration's N steps.
    fn fisher_times(&self, v: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for (e, &len) in self.lengths.iter().enumerate() {
            for t in 0..len {
                let psi = score_at(self.scores, self.starts, self.layout, e * self.h + t);
                psi.add_to(self.layout, psi.dot(self.layout, v), y);
            }
        }
        let n = self.steps.max(1) as f64;
        y.iter_mut().for_each(|y| *y /= n);
    }

    /// tr(F) / k.
    fn mean_diagonal(&self) -> f64 {
        let mut tr = 0.0;
        for (e, &len) in self.lengths.iter().enumerate() {
            for t in 0..len {
                tr +=
                    score_at(self.scores, self.starts, self.layout, e * self.h + t).squared_norm();
            }
        }
        tr / (self.steps.max(1) as f64 * self.k.max(1) as f64)
    }
}

/// The natural step: v ≈ (F + d·I)⁻¹ g by conjugate gradients, scaled so that
/// ½ Δwᵀ F Δw = kl_per_agent · n. `None` when the gradient or the Fisher matrix vanishes.
fn natural_step(
    psi: &Scores<'_>,
    grad: &[f64],
    config: &PolicyGradientConfig,
    n: f64,
) -> Option<Vec<f64>> {
    let k = grad.len();
    let damping = config.fisher_damping * psi.mean_diagonal();
    let apply = |v: &[f64], y: &mut [f64]| {
        psi.fisher_times(v, y);
        for (y, v) in y.iter_mut().zip(v) {
            *y += damping * v;
        }
    };
    // Conjugate gradients from v = 0.
    let mut v = vec![0.0; k];
    let mut r = grad.to_vec();
    let mut p = r.clone();
    let mut ap = vec![0.0; k];
    let mut rr: f64 = r.iter().map(|x| x * x).sum();
    let stop = 1e-10 * rr;
    if rr.is_nan() || rr <= 0.0 {
        return None;
    }
    for _ in 0..config.cg_iterations {
        apply(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap.is_nan() || pap <= 0.0 {
            break;
        }
        let alpha = rr / pap;
        for ((v, r), (p, ap)) in v.iter_mut().zip(r.iter_mut()).zip(p.iter().zip(&ap)) {
            *v += alpha * p;
            *r -= alpha * ap;
        }
        let rr_new: f64 = r.iter().map(|x| x * x).sum();
        if rr_new <= stop {
            break;
        }
        let beta = rr_new / rr;
        rr = rr_new;
        for (p, r) in p.iter_mut().zip(&r) {
            *p = r + beta * *p;
        }
    }
    // vᵀ F v without another product: CG keeps r = g − (F + d·I) v, so
    // vᵀ F v = vᵀ g − vᵀ r − d · vᵀ v.
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let mut vfv = dot(&v, grad) - dot(&v, &r) - damping * dot(&v, &v);
    if vfv.is_nan() || vfv <= 1e-6 * dot(&v, grad).abs() {
        // A difference this small may be cancellation (damping far above F along v): one
        // Fisher product instead.
        let mut fv = vec![0.0; k];
        psi.fisher_times(&v, &mut fv);
        vfv = dot(&v, &fv);
    }
    if !(vfv > 0.0 && vfv.is_finite()) {
        return None;
    }
    let scale = (2.0 * config.kl_per_agent * n / vfv).sqrt();
    Some(v.into_iter().map(|x| x * scale).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The natural step solves (F + d·I) v = g (F from the stored scores) and is scaled to the
    /// KL budget: ½ Δwᵀ F Δw = kl_per_agent · n.
    #[test]
    fn natural_step_solves_the_fisher_system_and_meets_the_kl_budget() {
        let (m, h, k) = (3, 4, 5);
        let scores: Vec<f64> = (0..m * h * k)
            .map(|i| ((i * 37 % 23) as f64 - 11.0) / 7.0)
            .collect();
        let lengths = [4, 2, 3];
        let starts = vec![0; m * h];
        let layout = ScoreLayout::dense(k);
        let psi = Scores {
            scores: &scores,
            starts: &starts,
            layout: &layout,
            h,
            k,
            lengths: &lengths,
            steps: 9,
        };
        let grad = [0.3, -1.0, 0.5, 0.0, 2.0];
        let config = PolicyGradientConfig {
            fisher_damping: 0.1,
            cg_iterations: 50,
            ..PolicyGradientConfig::default()
        };
        let n = 4.0;
        let step = natural_step(&psi, &grad, &config, n).unwrap();
        let mut f_step = vec![0.0; k];
        psi.fisher_times(&step, &mut f_step);
        let kl: f64 = 0.5 * step.iter().zip(&f_step).map(|(a, b)| a * b).sum::<f64>();
        assert!((kl - config.kl_per_agent * n).abs() < 1e-12, "{kl}");
        // Direction: (F + dI) step ∥ g.
        let d = config.fisher_damping * psi.mean_diagonal();
        let lhs: Vec<f64> = f_step.iter().zip(&step).map(|(f, s)| f + d * s).collect();
        let ratio = lhs[1] / grad[1];
        for (l, g) in lhs.iter().zip(&grad) {
            assert!(
                (l - ratio * g).abs() < 1e-8 * ratio.abs().max(1.0),
                "{lhs:?} {grad:?}"
            );
        }
        assert!(natural_step(&psi, &[0.0; 5], &config, n).is_none());
    }
}
