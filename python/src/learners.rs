//! Q-functions and the learners on the built-in environments.

use coordinated_rl::Learner;
use coordinated_rl::basis::{BasisKind, IndicatorCoding, StateParts, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::firefighting::{firefighting_basis, firefighting_state_basis};
use coordinated_rl::env::sysadmin::{sysadmin_basis_coded, sysadmin_state_basis};
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::baselines::{
    DistributedConfig, DistributedScheme, LocalGreedyPolicy, train_distributed,
};
use coordinated_rl::learn::fit::{RoundsLspi, SampledLspi};
use coordinated_rl::learn::independent::independent_q_learning;
use coordinated_rl::learn::lspi::LspiConfig;
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{ExactConfig, ExactSolver, FactoredLocalView, Policy};
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction, QWorkspace};
use numpy::{IntoPyArray, PyArray1};
use pyo3::prelude::*;

use crate::arrays::{f64_array, usize_vec};
use crate::envs::{Env, Simulator, config_with_discount, split_rounds};
use crate::errors::{IntoPyResult, exclusive, shared, value_error};

/// A linear factored Q-function Q(x, a) = Σ_j w_j φ_j(x, a): greedy joint actions and softmax
/// samples by variable elimination, JSON files in the Rust crate's format.
#[pyclass(module = "coordinated_rl._core")]
pub struct QFunction {
    pub(crate) q: LinearQFunction,
    ws: QWorkspace,
    /// Which state its basis reads, when known: "simulator" (trained on a built-in
    /// environment's model state) or "adapter" (a `Basis` over a `ParallelEnvAdapter`'s state).
    layout: Option<&'static str>,
}

/// The arguments of [`_restore_qfunction`] a pickled [`QFunction`] carries: its JSON and its
/// layout.
type RestoreArgs = (String, Option<&'static str>);

/// What `q` reads of a Python state: an integer sequence (the discrete values) for a basis
/// without real inputs, a float sequence (the real observation) for one with real inputs and no
/// discrete state variables, else a pair `(discrete, real)`.
fn q_state(q: &LinearQFunction, ob: &Bound<'_, PyAny>) -> PyResult<StateParts> {
    let b = q.basis();
    if b.real_inputs() == 0 {
        return Ok(StateParts {
            discrete: usize_vec(ob, "state")?,
            real: Vec::new(),
        });
    }
    let real = |ob: &Bound<'_, PyAny>| -> PyResult<Vec<f64>> {
        let a = f64_array(ob.py(), ob, "state (real observation)")?;
        Ok(a.as_array().iter().copied().collect())
    };
    if b.state_cards().is_empty() {
        return Ok(StateParts {
            discrete: Vec::new(),
            real: real(ob)?,
        });
    }
    let (d, r): (Bound<'_, PyAny>, Bound<'_, PyAny>) = ob.extract().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(
            "state: this Q-function reads discrete values and a real observation: pass a pair \
             (discrete, real)",
        )
    })?;
    Ok(StateParts {
        discrete: usize_vec(&d, "state (discrete values)")?,
        real: real(&r)?,
    })
}

impl QFunction {
    pub(crate) fn new(q: LinearQFunction) -> Self {
        let ws = q.workspace();
        QFunction {
            q,
            ws,
            layout: None,
        }
    }

    /// With the state layout its basis reads (see `layout`).
    pub(crate) fn with_layout(mut self, layout: &'static str) -> Self {
        self.layout = Some(layout);
        self
    }
}

#[pymethods]
impl QFunction {
    /// Number of features (weights).
    #[getter]
    fn num_features(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.q.num_features())
    }

    /// The weights.
    #[getter]
    fn weights<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.q.weights().to_vec().into_pyarray(py))
    }

    /// Replaces the weights (one per feature, finite).
    fn set_weights(slf: &Bound<'_, Self>, weights: Vec<f64>) -> PyResult<()> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        this.q.set_weights(&weights).py()
    }

    /// Which state its basis reads, when known: "simulator" (a learner on a built-in
    /// environment with a basis name) or "adapter" (a `Basis` over a `ParallelEnvAdapter`'s
    /// state); `None` for one read from a file or a pickle.
    #[getter]
    fn layout(slf: &Bound<'_, Self>) -> PyResult<Option<&'static str>> {
        Ok(shared(slf)?.layout)
    }

    /// The cardinalities of the discrete state variables its basis reads.
    #[getter]
    fn state_cards(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        Ok(shared(slf)?.q.basis().state_cards().to_vec())
    }

    /// The length of the real observation its basis reads (0: none).
    #[getter]
    fn real_inputs(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(shared(slf)?.q.basis().real_inputs())
    }

    /// Induced width of the coordination graph of the Q-function's action scopes.
    #[getter]
    fn induced_width(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.q.induced_width())
    }

    /// The greedy joint action argmax_a Q(state, a) (int64 array) and its value.
    fn greedy<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<i64>>, f64)> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let x = q_state(&this.q, state)?;
        let (q, ws) = (&this.q, &mut this.ws);
        let (a, v) = py.detach(|| -> PyResult<(Vec<i64>, f64)> {
            let v = q.greedy(ws, &x).py()?;
            Ok((ws.action().iter().map(|&a| a as i64).collect(), v))
        })?;
        Ok((a.into_pyarray(py), v))
    }

    /// A joint action drawn from the softmax (Boltzmann) policy π(a|x) ∝ exp(β Q(x, a)),
    /// exactly, reproducible from `seed` (`stream_rng(seed, 0)`).
    #[pyo3(signature = (state, beta, seed))]
    fn softmax_sample<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        beta: f64,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let x = q_state(&this.q, state)?;
        let (q, ws) = (&this.q, &mut this.ws);
        let a = py.detach(|| -> PyResult<Vec<i64>> {
            let mut rng = stream_rng(seed, 0);
            let a = q.sample_action(ws, &x, beta, &mut rng).py()?;
            Ok(a.iter().map(|&a| a as i64).collect())
        })?;
        Ok(a.into_pyarray(py))
    }

    /// Q(state, action).
    fn value(
        slf: &Bound<'_, Self>,
        state: &Bound<'_, PyAny>,
        action: &Bound<'_, PyAny>,
    ) -> PyResult<f64> {
        let guard = shared(slf)?;
        let this = &*guard;
        let x = q_state(&this.q, state)?;
        let a = usize_vec(action, "action")?;
        this.q.value(&x, &a).py()
    }

    /// ln Σ_a exp(β Q(state, a)).
    fn ln_partition(slf: &Bound<'_, Self>, state: &Bound<'_, PyAny>, beta: f64) -> PyResult<f64> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let x = q_state(&this.q, state)?;
        this.q.ln_partition(&mut this.ws, &x, beta).py()
    }

    /// The file contents (the Rust crate's JSON format: structure, weights, format version).
    fn to_json(slf: &Bound<'_, Self>) -> PyResult<String> {
        let guard = shared(slf)?;
        let this = &*guard;
        this.q.to_json().py()
    }

    /// Reads a Q-function from JSON (as written by `to_json`, `save`, or the Rust crate).
    #[staticmethod]
    fn from_json(json: &str) -> PyResult<Self> {
        Ok(Self::new(
            LinearQFunction::from_json(json, &PlanOptions::default()).py()?,
        ))
    }

    /// Pickling (and `copy.deepcopy`): the Q-function's JSON (structure and weights), rebuilt
    /// by `from_json` on unpickling.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, RestoreArgs)> {
        let this = shared(slf)?;
        let json = this.q.to_json().py()?;
        let restore = py
            .import("coordinated_rl._core")?
            .getattr("_restore_qfunction")?;
        Ok((restore, (json, this.layout)))
    }

    /// Writes the JSON file atomically (a temporary file next to `path`, then a rename).
    fn save(slf: &Bound<'_, Self>, path: std::path::PathBuf) -> PyResult<()> {
        let guard = shared(slf)?;
        let this = &*guard;
        let json = this.q.to_json().py()?;
        let mut tmp = path.clone().into_os_string();
        tmp.push(".tmp");
        std::fs::write(&tmp, json)?;
        std::fs::rename(&tmp, &path)?;
        Ok(())
    }

    /// Reads a JSON file written by `save` or by the Rust crate.
    #[staticmethod]
    fn load(path: std::path::PathBuf) -> PyResult<Self> {
        let json = std::fs::read_to_string(&path)?;
        Self::from_json(&json)
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(format!(
            "QFunction(num_features={}, induced_width={})",
            this.q.num_features(),
            this.q.induced_width()
        ))
    }
}

/// Runs `$body` with `$e` bound to the concrete simulator of `$env` (every variant is a
/// `Simulator<State = Vec<usize>> + Sync`).
macro_rules! with_env {
    ($env:expr, $e:ident => $body:expr) => {
        match $env {
            Env::SysAdmin($e) => $body,
            Env::FireFighting($e) => $body,
            Env::Factored($e) => $body,
        }
    };
}

fn basis_kind(name: &str) -> PyResult<BasisKind> {
    name.parse::<BasisKind>().py()
}

/// A fresh Q-function on `env` with basis `kind` ("single" / "pair"); `one_hot` for gradient
/// learners (coordinated Q-learning).
fn fresh_q(env: &Env, kind: BasisKind, one_hot: bool) -> coordinated_rl::Result<LinearQFunction> {
    let coding = if one_hot {
        IndicatorCoding::OneHot
    } else {
        IndicatorCoding::Independent
    };
    let mdp = env.factored_mdp()?;
    let basis = match env {
        Env::SysAdmin(e) => sysadmin_basis_coded(e, &mdp, kind, coding)?,
        Env::FireFighting(e) => {
            if one_hot {
                local_basis_coded(&mdp, kind, IndicatorCoding::OneHot)?
            } else {
                firefighting_basis(e, &mdp, kind)?
            }
        }
        // The generic local bases of any factored MDP.
        Env::Factored(_) => local_basis_coded(&mdp, kind, coding)?,
    };
    LinearQFunction::new(basis, &PlanOptions::default())
}

fn lspi_on<E>(
    env: &E,
    q: &mut LinearQFunction,
    config: &LspiConfig,
    seed: u64,
) -> coordinated_rl::Result<String>
where
    E: coordinated_rl::Simulator<State = Vec<usize>> + Sync,
{
    // The spec's sample protocol (40·n random episodes of 15 steps), stored as the library's
    // solver choice wants.
    let sampled = SampledLspi::with_config(config.clone());
    let report = sampled.fit(env, q, &mut stream_rng(seed, 0))?.report;
    serde_json::to_string(&report).map_err(|e| coordinated_rl::Error::Format {
        what: "LSPI report",
        reason: e.to_string(),
    })
}

fn lspi_rounds_on<E>(
    env: &E,
    q: &mut LinearQFunction,
    learner: &RoundsLspi,
    seed: u64,
) -> coordinated_rl::Result<String>
where
    E: coordinated_rl::Simulator<State = Vec<usize>> + Sync,
{
    // The spec's budget, half of it random, the rest from the learned ε-greedy policies.
    let run = learner.fit(env, q, &mut stream_rng(seed, 0))?;
    serde_json::to_string(&run).map_err(|e| coordinated_rl::Error::Format {
        what: "LSPI rounds report",
        reason: e.to_string(),
    })
}

fn report_json<T: serde::Serialize>(r: &T) -> PyResult<String> {
    serde_json::to_string(r).map_err(|e| value_error(e.to_string()))
}

/// Trains a Q-function on a built-in environment: `learner` is "lspi", "lspi_rounds" (the same budget collected in rounds; `rounds`,
/// `exploration`, `random_share` among `config_json`'s fields), "qlearning",
/// "independent" (independent Q-learning on the one-hot basis restricted to each block's
/// owner's action), "policy_gradient" (seeded with LSPI's weights) or "lp" (the factored
/// approximate LP on the model); `basis` "single" or "pair"; `config_json` overrides the learner's Rust config fields.
/// Returns the Q-function and the learner's report as JSON. Every draw derives from `seed`.
#[pyfunction]
#[pyo3(signature = (sim, learner, basis="pair", seed=0, config_json=None))]
pub fn train(
    py: Python<'_>,
    sim: &Bound<'_, Simulator>,
    learner: &str,
    basis: &str,
    seed: u64,
    config_json: Option<&str>,
) -> PyResult<(QFunction, String)> {
    let kind = basis_kind(basis)?;
    // A copy of the model, so that the simulator is free again while the learner runs.
    let env = shared(sim)?.env.clone();
    let learner = learner.replace('-', "_");
    match learner.as_str() {
        "lspi" => {
            let config: LspiConfig =
                config_with_discount(config_json, "LspiConfig", Some(env.discount()))?;
            py.detach(|| -> PyResult<_> {
                let mut q = fresh_q(&env, kind, false).py()?;
                let report = with_env!(&env, e => lspi_on(e, &mut q, &config, seed)).py()?;
                Ok((QFunction::new(q).with_layout("simulator"), report))
            })
        }
        "lspi_rounds" => {
            let (rounds, rest) = split_rounds(config_json)?;
            let config: LspiConfig =
                config_with_discount(rest.as_deref(), "LspiConfig", Some(env.discount()))?;
            let learner = RoundsLspi::with_config(config).with_rounds(rounds);
            py.detach(|| -> PyResult<_> {
                let mut q = fresh_q(&env, kind, false).py()?;
                let report =
                    with_env!(&env, e => lspi_rounds_on(e, &mut q, &learner, seed)).py()?;
                Ok((QFunction::new(q).with_layout("simulator"), report))
            })
        }
        "qlearning" => {
            let config: QLearningConfig =
                config_with_discount(config_json, "QLearningConfig", Some(env.discount()))?;
            py.detach(|| -> PyResult<_> {
                let mut q = fresh_q(&env, kind, true).py()?;
                let mut rng = stream_rng(seed, 0);
                let report =
                    with_env!(&env, e => coordinated_q_learning(e, &mut q, &config, &mut rng))
                        .py()?;
                Ok((
                    QFunction::new(q).with_layout("simulator"),
                    report_json(&report)?,
                ))
            })
        }
        "independent" => {
            let config: QLearningConfig =
                config_with_discount(config_json, "QLearningConfig", Some(env.discount()))?;
            py.detach(|| -> PyResult<_> {
                // The one-hot basis with each block over its owner's action only.
                let coordinated = fresh_q(&env, kind, true).py()?;
                let own = coordinated.basis().own_actions().py()?;
                let mut q = LinearQFunction::new(own, &PlanOptions::default()).py()?;
                let mut rng = stream_rng(seed, 0);
                let report =
                    with_env!(&env, e => independent_q_learning(e, &mut q, &config, &mut rng))
                        .py()?;
                Ok((
                    QFunction::new(q).with_layout("simulator"),
                    report_json(&report)?,
                ))
            })
        }
        "policy_gradient" => {
            let config: PolicyGradientConfig =
                config_with_discount(config_json, "PolicyGradientConfig", Some(env.discount()))?;
            py.detach(|| -> PyResult<_> {
                let mut q = fresh_q(&env, kind, false).py()?;
                let lspi_config = LspiConfig::default()
                    .with_discount(env.discount())
                    .with_memory_cap(config.memory_cap);
                let mut rng = stream_rng(seed, 1);
                let report = with_env!(&env, e => {
                    lspi_on(e, &mut q, &lspi_config, seed).py()?;
                    policy_gradient(e, &mut q, &config, &mut rng)
                })
                .py()?;
                Ok((
                    QFunction::new(q).with_layout("simulator"),
                    report_json(&report)?,
                ))
            })
        }
        "lp" => {
            let config: LpConfig =
                config_with_discount(config_json, "LpConfig", Some(env.discount()))?;
            py.detach(|| -> PyResult<_> {
                let mdp = env.factored_mdp().py()?;
                let sb = match &env {
                    Env::SysAdmin(e) => sysadmin_state_basis(e, &mdp, kind).py()?,
                    Env::FireFighting(e) => firefighting_state_basis(e, &mdp, kind).py()?,
                    Env::Factored(_) => local_state_basis(&mdp, kind).py()?,
                };
                let sol = FactoredLp::new(&mdp, &sb, &config).py()?.solve().py()?;
                let q = lp_q_function(&mdp, &sb, &sol.weights, &PlanOptions::default()).py()?;
                let report = serde_json::json!({
                    "objective": sol.objective,
                    "num_variables": sol.num_variables,
                    "num_constraints": sol.num_constraints,
                });
                Ok((
                    QFunction::new(q).with_layout("simulator"),
                    report.to_string(),
                ))
            })
        }
        other => Err(value_error(format!(
            "unknown learner {other:?} (lspi, lspi_rounds, qlearning, independent, policy_gradient, lp)"
        ))),
    }
}

/// The Monte-Carlo evaluation protocol of a policy on `sim`'s environment (default: 20 runs
/// of 100 steps, value per agent), as JSON (`mean`, `std`, `std_error`, `run_values`):
/// `policy` a [`QFunction`] (its greedy policy) or a [`LocalPolicy`]; `config_json` overrides
/// `EvalConfig` fields. Deterministic in `seed`.
#[pyfunction]
#[pyo3(signature = (sim, policy, seed=0, config_json=None))]
pub fn evaluate(
    py: Python<'_>,
    sim: &Bound<'_, Simulator>,
    policy: &Bound<'_, PyAny>,
    seed: u64,
    config_json: Option<&str>,
) -> PyResult<String> {
    // Copies, so that neither object stays borrowed while the evaluation runs.
    let env = shared(sim)?.env.clone();
    let config: EvalConfig = config_with_discount(config_json, "EvalConfig", Some(env.discount()))?;
    let policy: Box<dyn coordinated_rl::mdp::Policy<Vec<usize>> + Send + Sync> =
        if let Ok(q) = policy.cast::<QFunction>() {
            Box::new(GreedyPolicy::new(shared(q)?.q.clone()))
        } else if let Ok(p) = policy.cast::<LocalPolicy>() {
            Box::new(p.get().policy.clone())
        } else {
            return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "expected a QFunction or a LocalPolicy, got {}",
                policy.get_type().name()?
            )));
        };
    py.detach(|| -> PyResult<String> {
        let r = with_env!(&env, e => evaluate_with_seed(e, &policy, &config, seed)).py()?;
        report_json(&r)
    })
}

/// The exact solution of a built-in environment's model (value iteration over the flat
/// states; small models only: `ExactConfig.max_entries` and the memory cap refuse the rest):
/// as JSON, `optimal` = E[V*(x₀)] and `random` = E[V^random(x₀)] (the uniform random policy)
/// under the initial-state distribution, totals over the agents, and with `q` also `value` =
/// E[V^π(x₀)] of its greedy policy and `score` = (value − random) / (optimal − random);
/// `config_json` overrides `ExactConfig` fields.
#[pyfunction]
#[pyo3(signature = (sim, q=None, config_json=None))]
pub fn exact(
    py: Python<'_>,
    sim: &Bound<'_, Simulator>,
    q: Option<&Bound<'_, QFunction>>,
    config_json: Option<&str>,
) -> PyResult<String> {
    let env = shared(sim)?.env.clone();
    let config: ExactConfig = config_with_discount(config_json, "ExactConfig", None)?;
    let q = match q {
        Some(q) => Some(shared(q)?.q.clone()),
        None => None,
    };
    let out = py.detach(|| -> coordinated_rl::Result<serde_json::Value> {
        let mdp = env.factored_mdp()?;
        let solver = ExactSolver::new(&mdp, config)?;
        let optimal = solver.initial_value(&solver.solve()?.values)?;
        let joint = solver.space().num_joint_actions() as f64;
        let random = solver.initial_value(
            &solver
                .evaluate_stochastic_policy(|_, p: &mut [f64]| p.fill(1.0 / joint))?
                .values,
        )?;
        let mut out = serde_json::json!({ "optimal": optimal, "random": random });
        if let Some(q) = q {
            let b = q.basis();
            if b.action_counts() != mdp.action_counts()
                || b.state_cards() != mdp.state_cards()
                || b.real_inputs() != 0
            {
                return Err(coordinated_rl::Error::InvalidInput {
                    what: "Q-function".into(),
                    reason: format!(
                        "it reads {} state variables and {} agents' actions (real inputs: {}); \
                         the model has {} and {}",
                        b.state_cards().len(),
                        b.action_counts().len(),
                        b.real_inputs(),
                        mdp.state_cards().len(),
                        mdp.action_counts().len()
                    ),
                });
            }
            let mut ws = q.workspace();
            let v = solver.evaluate_policy(|x, a: &mut [usize]| -> coordinated_rl::Result<()> {
                q.greedy(&mut ws, x)?;
                a.copy_from_slice(ws.action());
                Ok(())
            })?;
            let value = solver.initial_value(&v.values)?;
            out["value"] = serde_json::json!(value);
            out["score"] = serde_json::json!((value - random) / (optimal - random));
        }
        Ok(out)
    });
    Ok(out.py()?.to_string())
}

/// The greedy joint policy of independent tabular agents (DR or DVF: every agent its own
/// Q-table over its local state, no coordination), trained on a built-in environment.
#[pyclass(module = "coordinated_rl._core", frozen)]
pub struct LocalPolicy {
    policy: LocalGreedyPolicy<FactoredLocalView>,
    agents: usize,
}

#[pymethods]
impl LocalPolicy {
    /// Number of agents.
    #[getter]
    fn num_agents(&self) -> usize {
        self.agents
    }

    /// The joint action at `state` (every agent's argmax on its own table; int64 array).
    fn act<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let x = usize_vec(state, "state")?;
        let mut a = vec![0; self.agents];
        // A deterministic policy: the generator is not drawn from.
        self.policy.act(&x, &mut a, &mut stream_rng(0, 0)).py()?;
        Ok(a.iter()
            .map(|&v| v as i64)
            .collect::<Vec<_>>()
            .into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!("LocalPolicy(num_agents={})", self.agents)
    }
}

/// Trains the distributed tabular baselines of Guestrin et al. on a built-in environment:
/// `scheme` "dr" (distributed reward) or "dvf" (distributed value function), local tables over
/// the model's local states; `config_json` overrides `DistributedConfig` fields. Returns the
/// policy and a JSON report (`scheme`, `steps`, `episode_returns`, `epsilons`).
#[pyfunction]
#[pyo3(signature = (sim, scheme, seed=0, config_json=None))]
pub fn train_local(
    py: Python<'_>,
    sim: &Bound<'_, Simulator>,
    scheme: &str,
    seed: u64,
    config_json: Option<&str>,
) -> PyResult<(LocalPolicy, String)> {
    let env = shared(sim)?.env.clone();
    let scheme = match scheme {
        "dr" => DistributedScheme::Reward,
        "dvf" => DistributedScheme::ValueFunction,
        other => return Err(value_error(format!("unknown scheme {other:?} (dr, dvf)"))),
    };
    let config: DistributedConfig =
        config_with_discount(config_json, "DistributedConfig", Some(env.discount()))?;
    py.detach(|| -> PyResult<(LocalPolicy, String)> {
        let mdp = env.factored_mdp().py()?;
        let view = FactoredLocalView::new(&mdp).py()?;
        let mut rng = stream_rng(seed, 0);
        let r =
            with_env!(&env, e => train_distributed(e, &view, scheme, &config, &mut rng)).py()?;
        let report = serde_json::json!({
            "scheme": r.scheme,
            "steps": r.steps,
            "episode_returns": r.episode_returns,
            "epsilons": r.epsilons,
        });
        let agents = mdp.action_counts().len();
        Ok((
            LocalPolicy {
                policy: r.policy,
                agents,
            },
            report.to_string(),
        ))
    })
}

/// Rebuilds a pickled [`QFunction`] (the inverse of its `__reduce__`).
#[pyfunction]
#[pyo3(signature = (json, layout=None))]
pub fn _restore_qfunction(json: &str, layout: Option<&str>) -> PyResult<QFunction> {
    let q = QFunction::new(LinearQFunction::from_json(json, &PlanOptions::default()).py()?);
    Ok(match layout {
        None => q,
        Some("simulator") => q.with_layout("simulator"),
        Some("adapter") => q.with_layout("adapter"),
        Some(other) => return Err(value_error(format!("unknown layout {other:?}"))),
    })
}
