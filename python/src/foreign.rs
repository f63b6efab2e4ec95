//! The learners on environments that are not built in: a [`Basis`] declared from Python over
//! a flattened observation, and a [`Simulator`] that steps a Python environment (the
//! `coordinated_rl.learn` adapter of a PettingZoo `ParallelEnv`) from inside the Rust
//! training loops, which call back into Python only for resets and steps.

use std::sync::Mutex;

use coordinated_rl::Learner;
use coordinated_rl::basis::{Basis as RustBasis, QState, RbfGrid, RealFeatures};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::eval::{EvalConfig, evaluate_sequential, stream_rng};
use coordinated_rl::learn::fit::{RoundsLspi, SampledLspi};
use coordinated_rl::learn::independent::independent_q_learning;
use coordinated_rl::learn::lspi::LspiConfig;
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{AgentId, StateVar, StepStatus};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::{Error, Simulator};
use numpy::{IntoPyArray, PyReadonlyArray1};
use pyo3::prelude::*;

use crate::envs::config_with_discount;
use crate::errors::{IntoPyResult, exclusive, shared, value_error};
use crate::learners::QFunction;

/// A basis of local features declared block by block, for a Q-function over an environment
/// that is not built in: `action_counts` per agent, `state_cards` the cardinalities of the
/// discrete state variables, `real_inputs` the length of the real observation.
#[pyclass(module = "coordinated_rl._core", name = "Basis")]
#[derive(Clone)]
pub struct PyBasis {
    pub(crate) basis: RustBasis,
}

fn agents(ids: &[usize]) -> Vec<AgentId> {
    ids.iter().map(|&a| AgentId::new(a)).collect()
}

impl PyBasis {
    fn name(&self, given: Option<String>, kind: &str) -> String {
        given.unwrap_or_else(|| format!("{kind}{}", self.basis.blocks().len()))
    }
}

/// Adds a real block of `features` (named `name`, else `kind` and its index).
fn add_real(
    slf: &Bound<'_, PyBasis>,
    owner: usize,
    inputs: Vec<usize>,
    agent_ids: Vec<usize>,
    features: RealFeatures,
    name: Option<String>,
    kind: &str,
) -> PyResult<()> {
    let mut this = exclusive(slf)?;
    let name = this.name(name, kind);
    this.basis
        .add_real(
            name,
            AgentId::new(owner),
            inputs,
            agents(&agent_ids),
            features,
        )
        .py()?;
    Ok(())
}

#[pymethods]
impl PyBasis {
    #[new]
    #[pyo3(signature = (action_counts, state_cards=Vec::new(), real_inputs=0))]
    fn new(
        action_counts: Vec<usize>,
        state_cards: Vec<usize>,
        real_inputs: usize,
    ) -> PyResult<Self> {
        Ok(PyBasis {
            basis: RustBasis::with_real_inputs(state_cards, real_inputs, action_counts).py()?,
        })
    }

    /// A constant feature (one weight), owned by agent `owner`.
    #[pyo3(signature = (owner, name=None))]
    fn add_constant(slf: &Bound<'_, Self>, owner: usize, name: Option<String>) -> PyResult<()> {
        let mut this = exclusive(slf)?;
        let name = this.name(name, "constant");
        this.basis.add_constant(name, AgentId::new(owner)).py()?;
        Ok(())
    }

    /// Indicators of the joint values of the discrete state variables `state_vars` and the
    /// actions of `agents` (one feature per joint value), owned by agent `owner`.
    #[pyo3(signature = (owner, state_vars, agents, name=None))]
    fn add_indicator(
        slf: &Bound<'_, Self>,
        owner: usize,
        state_vars: Vec<usize>,
        agents: Vec<usize>,
        name: Option<String>,
    ) -> PyResult<()> {
        let mut this = exclusive(slf)?;
        let name = this.name(name, "indicator");
        let vars = state_vars.iter().map(|&v| StateVar::new(v)).collect();
        this.basis
            .add_indicator(name, AgentId::new(owner), vars, self::agents(&agents))
            .py()?;
        Ok(())
    }

    /// Gaussian radial basis functions on a grid over the observation entries `inputs`
    /// (`centres` per input, evenly spaced from `low` to `high`; `width` in grid spacings;
    /// normalised to a partition of unity unless `normalized=False`), one copy per joint
    /// action of `agents`, owned by agent `owner`.
    #[pyo3(signature = (owner, inputs, agents, low, high, centres=8, width=0.5, normalized=true, name=None))]
    #[allow(clippy::too_many_arguments)]
    fn add_rbf(
        slf: &Bound<'_, Self>,
        owner: usize,
        inputs: Vec<usize>,
        agents: Vec<usize>,
        low: Vec<f64>,
        high: Vec<f64>,
        centres: usize,
        width: f64,
        normalized: bool,
        name: Option<String>,
    ) -> PyResult<()> {
        let features = RealFeatures::rbf(RbfGrid {
            centres: vec![centres; low.len()],
            low,
            high,
            width,
            normalized,
        })
        .py()?;
        add_real(slf, owner, inputs, agents, features, name, "rbf")
    }

    /// The monomials of total degree ≤ `degree` of the observation entries `inputs`, each
    /// scaled from [`low`, `high`] to [−1, 1], one copy per joint action of `agents`, owned by
    /// agent `owner`.
    #[pyo3(signature = (owner, inputs, agents, degree, low, high, name=None))]
    #[allow(clippy::too_many_arguments)]
    fn add_polynomial(
        slf: &Bound<'_, Self>,
        owner: usize,
        inputs: Vec<usize>,
        agents: Vec<usize>,
        degree: usize,
        low: Vec<f64>,
        high: Vec<f64>,
        name: Option<String>,
    ) -> PyResult<()> {
        let features = RealFeatures::polynomial(degree, low, high).py()?;
        add_real(slf, owner, inputs, agents, features, name, "polynomial")
    }

    /// Number of features (weights).
    #[getter]
    fn num_features(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(shared(slf)?.basis.num_features())
    }

    /// Number of blocks.
    #[getter]
    fn num_blocks(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(shared(slf)?.basis.blocks().len())
    }

    /// The actions per agent.
    #[getter]
    fn action_counts(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        Ok(shared(slf)?.basis.action_counts().to_vec())
    }

    /// The cardinalities of the discrete state variables.
    #[getter]
    fn state_cards(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        Ok(shared(slf)?.basis.state_cards().to_vec())
    }

    /// The length of the real observation.
    #[getter]
    fn real_inputs(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(shared(slf)?.basis.real_inputs())
    }

    /// A Q-function over this basis, every weight 0.
    fn q_function(slf: &Bound<'_, Self>) -> PyResult<QFunction> {
        let basis = shared(slf)?.basis.clone();
        Ok(
            QFunction::new(LinearQFunction::new(basis, &PlanOptions::default()).py()?)
                .with_layout("adapter"),
        )
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let this = shared(slf)?;
        Ok(format!(
            "Basis(agents={}, state_vars={}, real_inputs={}, blocks={}, features={})",
            this.basis.action_counts().len(),
            this.basis.state_cards().len(),
            this.basis.real_inputs(),
            this.basis.blocks().len(),
            this.basis.num_features()
        ))
    }
}

/// A state of a Python environment: its discrete values, its real observation, and the step
/// of the environment it belongs to (a stateful environment steps only from its latest one).
#[derive(Clone, Debug, Default)]
pub struct ForeignState {
    discrete: Vec<usize>,
    real: Vec<f64>,
    epoch: u64,
}

impl QState for ForeignState {
    fn discrete(&self) -> &[usize] {
        &self.discrete
    }
    fn real(&self) -> &[f64] {
        &self.real
    }
}

struct Progress {
    /// The epoch of the environment's current state (0: none yet).
    epoch: u64,
    /// The first Python exception a callback raised (re-raised when the learner stops).
    error: Option<PyErr>,
}

/// The Python adapter as a [`Simulator`]: `reset(seed)` returns `(discrete, real)`,
/// `step(actions)` returns `(discrete, real, rewards, terminated, truncated)`.
struct ForeignSim {
    adapter: Py<PyAny>,
    counts: Vec<usize>,
    cards: usize,
    real: usize,
    discount: f64,
    progress: Mutex<Progress>,
}

fn stopped(reason: String) -> Error {
    Error::InvalidInput {
        what: "Python environment".into(),
        reason,
    }
}

impl ForeignSim {
    fn progress(&self) -> std::sync::MutexGuard<'_, Progress> {
        self.progress.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Reads `(discrete, real)` into `out`, checking their lengths.
    fn read_state(
        &self,
        d: &Bound<'_, PyAny>,
        r: &Bound<'_, PyAny>,
        out: &mut ForeignState,
    ) -> PyResult<()> {
        let d: PyReadonlyArray1<'_, i64> = d.extract()?;
        let r: PyReadonlyArray1<'_, f64> = r.extract()?;
        let (d, r) = (d.as_slice()?, r.as_slice()?);
        if d.len() != self.cards || r.len() != self.real {
            return Err(value_error(format!(
                "the environment's observation has {} discrete and {} real entries; the basis reads {} and {}",
                d.len(),
                r.len(),
                self.cards,
                self.real
            )));
        }
        out.discrete.clear();
        for (i, &v) in d.iter().enumerate() {
            out.discrete.push(usize::try_from(v).map_err(|_| {
                value_error(format!(
                    "discrete observation entry {i} is {v} (must be non-negative)"
                ))
            })?);
        }
        out.real.clear();
        out.real.extend_from_slice(r);
        Ok(())
    }

    /// Records `e` (the first one) and returns the crate error the learner stops with.
    fn fail(&self, e: PyErr) -> Error {
        let msg = e.to_string();
        let mut p = self.progress();
        if p.error.is_none() {
            p.error = Some(e);
        }
        stopped(format!("a callback raised: {msg}"))
    }
}

impl Simulator for ForeignSim {
    type State = ForeignState;

    fn num_agents(&self) -> usize {
        self.counts.len()
    }

    fn action_counts(&self) -> &[usize] {
        &self.counts
    }

    fn discount(&self) -> f64 {
        self.discount
    }

    fn state_heap_bytes(&self) -> usize {
        8 * (self.cards + self.real)
    }

    fn reset(&self, rng: &mut dyn rand::Rng) -> ForeignState {
        // The environment's own seed, drawn from the learner's stream (63 bits: any Python
        // seeding accepts it).
        let seed = rng.next_u64() >> 1;
        let mut state = ForeignState::default();
        let done = Python::attach(|py| -> PyResult<()> {
            let out = self.adapter.bind(py).call_method1("reset", (seed,))?;
            let (d, r): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out.extract()?;
            self.read_state(&d, &r, &mut state)
        });
        let mut p = self.progress();
        match done {
            Ok(()) => {
                p.epoch += 1;
                state.epoch = p.epoch;
            }
            // The next step refuses a state of epoch 0 and the learner stops with the error.
            Err(e) => {
                if p.error.is_none() {
                    p.error = Some(e);
                }
            }
        }
        state
    }

    fn step_into(
        &self,
        state: &ForeignState,
        joint_action: &[usize],
        next_state: &mut ForeignState,
        rewards: &mut [f64],
        _rng: &mut dyn rand::Rng,
    ) -> coordinated_rl::Result<StepStatus> {
        {
            let p = self.progress();
            if let Some(e) = &p.error {
                return Err(stopped(format!("a callback raised: {e}")));
            }
            if state.epoch == 0 || state.epoch != p.epoch {
                return Err(stopped(
                    "a Python environment is stateful: it steps only from the state it returned \
                     last (a learner stepped from an older one)"
                        .into(),
                ));
            }
        }
        coordinated_rl::error::check_domain("joint action", joint_action, &self.counts)?;
        if rewards.len() != self.counts.len() {
            return Err(Error::ShapeMismatch {
                what: "reward buffer".into(),
                expected: self.counts.len().to_string(),
                got: rewards.len().to_string(),
            });
        }
        let status = Python::attach(|py| -> PyResult<StepStatus> {
            let actions: Vec<i64> = joint_action.iter().map(|&a| a as i64).collect();
            let out = self
                .adapter
                .bind(py)
                .call_method1("step", (actions.into_pyarray(py),))?;
            let (d, r, rew, terminated, truncated): (
                Bound<'_, PyAny>,
                Bound<'_, PyAny>,
                PyReadonlyArray1<'_, f64>,
                bool,
                bool,
            ) = out.extract()?;
            self.read_state(&d, &r, next_state)?;
            let rew = rew.as_slice()?;
            if rew.len() != rewards.len() {
                return Err(value_error(format!(
                    "the environment returned {} rewards for {} agents",
                    rew.len(),
                    rewards.len()
                )));
            }
            if let Some(i) = rew.iter().position(|r| !r.is_finite()) {
                return Err(value_error(format!(
                    "the reward of agent {i} is {}",
                    rew[i]
                )));
            }
            rewards.copy_from_slice(rew);
            Ok(StepStatus {
                terminated,
                truncated: truncated && !terminated,
            })
        })
        .map_err(|e| self.fail(e))?;
        let mut p = self.progress();
        p.epoch += 1;
        next_state.epoch = p.epoch;
        Ok(status)
    }
}

impl ForeignSim {
    /// The simulator of `adapter` for a Q-function over `basis`: its action counts and
    /// observation must be the basis's.
    fn new(adapter: Bound<'_, PyAny>, basis: &RustBasis, discount: f64) -> PyResult<Self> {
        if !(0.0..1.0).contains(&discount) {
            return Err(value_error(format!(
                "discount must lie in [0, 1), got {discount}"
            )));
        }
        let counts: Vec<usize> = adapter.getattr("action_counts")?.extract()?;
        let cards: Vec<usize> = adapter.getattr("state_cards")?.extract()?;
        let real: usize = adapter.getattr("real_inputs")?.extract()?;
        if counts != basis.action_counts() {
            return Err(value_error(format!(
                "the environment's action counts {counts:?} differ from the basis's {:?}",
                basis.action_counts()
            )));
        }
        if cards != basis.state_cards() || real != basis.real_inputs() {
            return Err(value_error(format!(
                "the environment's observation ({} discrete variables of cardinalities {cards:?}, \
                 {real} real entries) differs from the basis's ({:?}, {})",
                cards.len(),
                basis.state_cards(),
                basis.real_inputs()
            )));
        }
        Ok(ForeignSim {
            adapter: adapter.unbind(),
            counts,
            cards: cards.len(),
            real,
            discount,
            progress: Mutex::new(Progress {
                epoch: 0,
                error: None,
            }),
        })
    }

    /// The Python exception a callback raised, if any (taken).
    fn take_error(&self) -> Option<PyErr> {
        self.progress().error.take()
    }
}

fn json<T: serde::Serialize>(r: &T) -> PyResult<String> {
    serde_json::to_string(r).map_err(|e| value_error(e.to_string()))
}

/// Trains a Q-function over `basis` on the Python environment `adapter` (an object with
/// `reset(seed) -> (discrete, real)`, `step(actions) -> (discrete, real, rewards, terminated,
/// truncated)`, `action_counts`, `state_cards`, `real_inputs`): `learner` "lspi" (on the
/// spec's protocol of random episodes), "lspi_rounds" (the same budget collected in rounds,
/// `rounds` / `exploration` / `random_share` among the keyword arguments), "qlearning", "independent" (each block restricted to
/// its owner's action) or "policy_gradient" (from LSPI's weights); `discount` is the task's.
/// Returns the Q-function and the learner's report as JSON. Every draw, and every seed given
/// to the environment's `reset`, derives from `seed`.
#[pyfunction]
#[pyo3(signature = (adapter, learner, basis, discount, seed=0, config_json=None))]
pub fn train_foreign(
    py: Python<'_>,
    adapter: Bound<'_, PyAny>,
    learner: &str,
    basis: &Bound<'_, PyBasis>,
    discount: f64,
    seed: u64,
    config_json: Option<&str>,
) -> PyResult<(QFunction, String)> {
    let basis = shared(basis)?.basis.clone();
    let sim = ForeignSim::new(adapter, &basis, discount)?;
    let learner = learner.replace('-', "_");
    let run = |py: Python<'_>| -> PyResult<(LinearQFunction, String)> {
        let lspi = |q: &mut LinearQFunction, config: &LspiConfig| {
            SampledLspi::with_config(config.clone())
                .fit(&sim, q, &mut stream_rng(seed, 0))
                .map(|r| r.report)
        };
        match learner.as_str() {
            "lspi" => {
                let config: LspiConfig =
                    config_with_discount(config_json, "LspiConfig", Some(discount))?;
                py.detach(|| {
                    let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
                    let report = lspi(&mut q, &config)?;
                    Ok((q, report))
                })
                .py()
                .and_then(|(q, r)| Ok((q, json(&r)?)))
            }
            "lspi_rounds" => {
                let (rounds, rest) = crate::envs::split_rounds(config_json)?;
                let config: LspiConfig =
                    config_with_discount(rest.as_deref(), "LspiConfig", Some(discount))?;
                let learner = RoundsLspi::with_config(config).with_rounds(rounds);
                py.detach(|| {
                    let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
                    let run = learner.fit(&sim, &mut q, &mut stream_rng(seed, 0))?;
                    Ok((q, run))
                })
                .py()
                .and_then(|(q, r)| Ok((q, json(&r)?)))
            }
            "qlearning" | "independent" => {
                let config: QLearningConfig =
                    config_with_discount(config_json, "QLearningConfig", Some(discount))?;
                let independent = learner == "independent";
                py.detach(|| {
                    let basis = if independent {
                        basis.own_actions()?
                    } else {
                        basis
                    };
                    let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
                    let mut rng = stream_rng(seed, 0);
                    let report = if independent {
                        independent_q_learning(&sim, &mut q, &config, &mut rng)?
                    } else {
                        coordinated_q_learning(&sim, &mut q, &config, &mut rng)?
                    };
                    Ok((q, report))
                })
                .py()
                .and_then(|(q, r)| Ok((q, json(&r)?)))
            }
            "policy_gradient" => {
                let config: PolicyGradientConfig =
                    config_with_discount(config_json, "PolicyGradientConfig", Some(discount))?;
                py.detach(|| {
                    let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
                    let lspi_config = LspiConfig::default()
                        .with_discount(discount)
                        .with_memory_cap(config.memory_cap);
                    lspi(&mut q, &lspi_config)?;
                    let report = policy_gradient(&sim, &mut q, &config, &mut stream_rng(seed, 1))?;
                    Ok((q, report))
                })
                .py()
                .and_then(|(q, r)| Ok((q, json(&r)?)))
            }
            other => Err(value_error(format!(
                "unknown learner {other:?} (lspi, lspi_rounds, qlearning, independent, policy_gradient)"
            ))),
        }
    };
    let out = run(py);
    // A Python exception from a callback is what the user sees, not the learner's error
    // that it caused.
    if let Some(e) = sim.take_error() {
        return Err(e);
    }
    let (q, report) = out?;
    Ok((QFunction::new(q).with_layout("adapter"), report))
}

/// The evaluation protocol of `q`'s greedy policy on the Python environment `adapter` (as for
/// [`train_foreign`]), its runs one after another (`eval::evaluate_sequential`: run k seeded
/// with `stream_rng(seed, k)`); `config_json` overrides `EvalConfig` fields. Returns the
/// result as JSON (`mean`, `std`, `std_error`, `run_values`).
#[pyfunction]
#[pyo3(signature = (adapter, q, discount, seed=0, config_json=None))]
pub fn evaluate_foreign(
    py: Python<'_>,
    adapter: Bound<'_, PyAny>,
    q: &Bound<'_, QFunction>,
    discount: f64,
    seed: u64,
    config_json: Option<&str>,
) -> PyResult<String> {
    let q = shared(q)?.q.clone();
    let sim = ForeignSim::new(adapter, q.basis(), discount)?;
    let config: EvalConfig = config_with_discount(config_json, "EvalConfig", Some(discount))?;
    let policy = GreedyPolicy::new(q);
    let out = py.detach(|| evaluate_sequential(&sim, &policy, &config, seed));
    if let Some(e) = sim.take_error() {
        return Err(e);
    }
    json(&out.py()?)
}
