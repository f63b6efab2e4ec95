//! The Rust simulators (SysAdmin, FireFightingGraph) as one Python class; the PettingZoo
//! environments of `coordinated_rl.envs` are written in Python on top of it.

use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams};
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
use coordinated_rl::eval::stream_rng;
use coordinated_rl::mdp::{AgentId, FactoredMdp, FactoredMdpBuilder, Simulator as _, StateVar};
use coordinated_rl::rand::rngs::Xoshiro256PlusPlus;
use numpy::{PyArray1, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::arrays::f64_array;
use crate::errors::{IntoPyResult, exclusive, shared, value_error};

/// A built-in environment.
#[derive(Clone, Debug)]
pub(crate) enum Env {
    SysAdmin(SysAdmin),
    FireFighting(FireFightingGraph),
    /// A factored MDP given as tables.
    Factored(FactoredMdp),
}

impl Env {
    /// The discount factor γ.
    pub(crate) fn discount(&self) -> f64 {
        match self {
            Env::SysAdmin(e) => e.discount(),
            Env::FireFighting(e) => e.discount(),
            Env::Factored(e) => e.discount(),
        }
    }

    /// Number of values of every state variable.
    pub(crate) fn state_cards(&self) -> Vec<usize> {
        match self {
            Env::SysAdmin(e) => vec![3; 2 * e.num_machines()],
            Env::FireFighting(e) => vec![e.params().fire_levels; e.num_houses()],
            Env::Factored(e) => e.state_cards().to_vec(),
        }
    }

    /// The environment's factored model.
    pub(crate) fn factored_mdp(&self) -> coordinated_rl::Result<FactoredMdp> {
        match self {
            Env::SysAdmin(e) => e.to_factored_mdp(),
            Env::FireFighting(e) => e.to_factored_mdp(),
            Env::Factored(e) => Ok(e.clone()),
        }
    }

    /// Number of actions of every agent.
    pub(crate) fn action_counts(&self) -> &[usize] {
        match self {
            Env::SysAdmin(e) => e.action_counts(),
            Env::FireFighting(e) => e.action_counts(),
            Env::Factored(e) => e.action_counts(),
        }
    }
}

/// Deserialises `json` (an object of field overrides) into `T`, starting from `T::default()`,
/// refusing keys `T` does not have (a misspelt parameter must not be silently ignored).
pub(crate) fn config_from_json<T>(json: Option<&str>, what: &str) -> PyResult<T>
where
    T: Serialize + DeserializeOwned + Default,
{
    config_with_discount(json, what, None)
}

/// Splits the collection rounds' fields (`rounds`, `exploration`, `random_share`) off the
/// keyword arguments of `lspi_rounds`: the rounds, and the JSON of the remaining
/// (`LspiConfig`) fields.
pub(crate) fn split_rounds(
    json: Option<&str>,
) -> PyResult<(coordinated_rl::learn::lspi::LspiRounds, Option<String>)> {
    use coordinated_rl::learn::lspi::LspiRounds;
    let Some(json) = json else {
        return Ok((LspiRounds::default(), None));
    };
    let mut over: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| value_error(format!("lspi_rounds keyword arguments: {e}")))?;
    let Some(map) = over.as_object_mut() else {
        return Err(value_error("lspi_rounds: expected keyword arguments"));
    };
    let mut rounds = LspiRounds::default();
    // Each field with its own type check, named (JSON booleans are not numbers).
    if let Some(v) = map.remove("rounds") {
        rounds.rounds = v
            .as_u64()
            .and_then(|r| usize::try_from(r).ok())
            .ok_or_else(|| {
                value_error(format!(
                    "LspiRounds.rounds must be a positive integer, got {v}"
                ))
            })?;
    }
    for key in ["exploration", "random_share"] {
        if let Some(v) = map.remove(key) {
            let x = v.as_f64().ok_or_else(|| {
                value_error(format!("LspiRounds.{key} must be a number, got {v}"))
            })?;
            if key == "exploration" {
                rounds.exploration = x;
            } else {
                rounds.random_share = x;
            }
        }
    }
    rounds.validate().py()?;
    let rest = if map.is_empty() {
        None
    } else {
        Some(over.to_string())
    };
    Ok((rounds, rest))
}

/// [`config_from_json`], with the config's `discount` field (if it has one) defaulting to
/// `discount` (the environment's) instead of the Rust default when the caller does not set it:
/// one source for the discount.
pub(crate) fn config_with_discount<T>(
    json: Option<&str>,
    what: &str,
    discount: Option<f64>,
) -> PyResult<T>
where
    T: Serialize + DeserializeOwned + Default,
{
    let mut base = serde_json::to_value(T::default()).map_err(|e| value_error(e.to_string()))?;
    if let (Some(d), Some(map)) = (discount, base.as_object_mut())
        && map.contains_key("discount")
    {
        map.insert("discount".into(), serde_json::json!(d));
    }
    if let Some(json) = json {
        let over: serde_json::Value =
            serde_json::from_str(json).map_err(|e| value_error(format!("{what}: {e}")))?;
        let (Some(base_map), Some(over_map)) = (base.as_object_mut(), over.as_object()) else {
            return Err(value_error(format!("{what}: expected keyword arguments")));
        };
        for (k, v) in over_map {
            if !base_map.contains_key(k) {
                let mut known: Vec<&String> = base_map.keys().collect();
                known.sort();
                return Err(value_error(format!(
                    "{what}: unknown parameter {k:?} (known: {})",
                    known
                        .iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            base_map.insert(k.clone(), v.clone());
        }
    }
    serde_json::from_value(base).map_err(|e| value_error(format!("{what}: {e}")))
}

/// The topology named `name` ("chain", "ring", "star", "ring-of-rings", "star-and-ring",
/// "custom"; underscores accepted for hyphens).
pub(crate) fn topology(
    name: &str,
    n: Option<usize>,
    rings: Option<usize>,
    parents: Option<Vec<Vec<usize>>>,
) -> PyResult<Topology> {
    let need_n = || n.ok_or_else(|| value_error(format!("topology {name:?} needs n")));
    Ok(match name.replace('_', "-").as_str() {
        "chain" => Topology::Chain { n: need_n()? },
        "ring" => Topology::Ring { n: need_n()? },
        "star" => Topology::Star { n: need_n()? },
        "star-and-ring" => Topology::StarAndRing { n: need_n()? },
        "ring-of-rings" => Topology::RingOfRings {
            rings: rings.ok_or_else(|| value_error("topology \"ring-of-rings\" needs rings"))?,
        },
        "custom" => Topology::Custom {
            parents: parents.ok_or_else(|| value_error("topology \"custom\" needs parents"))?,
        },
        other => {
            return Err(value_error(format!(
                "unknown topology {other:?} (chain, ring, star, ring-of-rings, star-and-ring, custom)"
            )));
        }
    })
}

/// What a pickled [`Simulator`] carries: the environment's constructor arguments, the
/// generator's state and the current state (`__reduce__` / `_restore_simulator`).
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum EnvSpec {
    SysAdmin {
        topology: Topology,
        params: SysAdminParams,
    },
    FireFighting {
        n: usize,
        params: FireFightingParams,
    },
    Factored(Box<FactoredMdp>),
}

#[derive(Serialize, Deserialize)]
struct SimulatorState {
    env: EnvSpec,
    rng: Xoshiro256PlusPlus,
    state: Vec<usize>,
}

/// Rebuilds a pickled [`Simulator`] (the inverse of its `__reduce__`): the environment from its
/// checked constructor, then the generator and the state.
#[pyfunction]
pub fn _restore_simulator(json: &str) -> PyResult<Simulator> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| value_error(format!("a pickled Simulator: {e}")))?;
    // Xoshiro256++ never leaves the all-zero state (it would draw zeros forever), and no stream
    // seeded by `reset` reaches it.
    let zero_rng = value
        .pointer("/rng/s")
        .and_then(|s| s.as_array())
        .is_some_and(|s| s.iter().all(|x| x.as_u64() == Some(0)));
    if zero_rng {
        return Err(value_error(
            "a pickled Simulator: its generator state is all zeros (not a state a seeded \
             stream reaches)",
        ));
    }
    let saved: SimulatorState = serde_json::from_value(value)
        .map_err(|e| value_error(format!("a pickled Simulator: {e}")))?;
    let env = match saved.env {
        EnvSpec::SysAdmin { topology, params } => {
            Env::SysAdmin(SysAdmin::new(topology, params).py()?)
        }
        EnvSpec::FireFighting { n, params } => {
            Env::FireFighting(FireFightingGraph::new(n, params).py()?)
        }
        EnvSpec::Factored(mdp) => Env::Factored(*mdp),
    };
    let cards = env.state_cards();
    // The crate's one domain check: a wrong length, or a value outside its variable's domain.
    coordinated_rl::error::check_domain("state", &saved.state, &cards)
        .map_err(|e| value_error(format!("a pickled Simulator: {e}")))?;
    let mut sim = Simulator::from_env(env);
    sim.rng = saved.rng;
    sim.state = saved.state;
    Ok(sim)
}

/// `(state (S,) int64, rewards (n,) float64)` of `Simulator.step_arrays`.
type StepArrays<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f64>>);

/// A Rust simulator with its random stream and current state.
///
/// Build it with `Simulator.sysadmin(...)` or `Simulator.firefighting(...)`; `reset(seed)` and
/// `step(actions)` advance it. Every draw comes from a Xoshiro256++ stream seeded by `reset`.
#[pyclass(module = "coordinated_rl._core")]
pub struct Simulator {
    pub(crate) env: Env,
    rng: Xoshiro256PlusPlus,
    state: Vec<usize>,
    next: Vec<usize>,
    rewards: Vec<f64>,
    /// The joint action of `step_arrays`, converted from int64 (reused).
    actions: Vec<usize>,
}

impl Simulator {
    fn from_env(env: Env) -> Self {
        let n = match &env {
            Env::SysAdmin(e) => e.num_agents(),
            Env::FireFighting(e) => e.num_agents(),
            Env::Factored(e) => e.num_agents(),
        };
        let mut sim = Simulator {
            env,
            rng: stream_rng(0, 0),
            state: Vec::new(),
            next: Vec::new(),
            rewards: vec![0.0; n],
            actions: Vec::with_capacity(n),
        };
        sim.reset_state(Some(0));
        sim
    }

    /// "sysadmin", "firefighting" or "factored".
    fn kind_name(&self) -> &'static str {
        match self.env {
            Env::SysAdmin(_) => "sysadmin",
            Env::FireFighting(_) => "firefighting",
            Env::Factored(_) => "factored",
        }
    }

    /// One transition under `actions` (checked by the simulator): the state moves on and
    /// `rewards` holds the step's rewards.
    fn advance(&mut self, actions: &[usize]) -> PyResult<()> {
        let Simulator {
            env,
            rng,
            state,
            next,
            rewards,
            ..
        } = self;
        match env {
            Env::SysAdmin(e) => e.step_into(state, actions, next, rewards, rng),
            Env::FireFighting(e) => e.step_into(state, actions, next, rewards, rng),
            Env::Factored(e) => e.step_into(state, actions, next, rewards, rng),
        }
        .py()?;
        std::mem::swap(state, next);
        Ok(())
    }

    /// Reseeds the stream from `seed` when given and draws the initial state.
    fn reset_state(&mut self, seed: Option<u64>) -> Vec<usize> {
        if let Some(s) = seed {
            self.rng = stream_rng(s, 0);
        }
        self.state = match &self.env {
            Env::SysAdmin(e) => e.reset(&mut self.rng),
            Env::FireFighting(e) => e.reset(&mut self.rng),
            Env::Factored(e) => e.reset(&mut self.rng),
        };
        self.state.clone()
    }
}

#[pymethods]
impl Simulator {
    /// A SysAdmin network: `topology` and its size (`n`, `rings` or `parents`), and a JSON object
    /// of `SysAdminParams` overrides (keys as the Rust fields).
    #[staticmethod]
    #[pyo3(signature = (topology="star", n=None, rings=None, parents=None, params_json=None))]
    fn sysadmin(
        topology: &str,
        n: Option<usize>,
        rings: Option<usize>,
        parents: Option<Vec<Vec<usize>>>,
        params_json: Option<&str>,
    ) -> PyResult<Self> {
        let params: SysAdminParams = config_from_json(params_json, "SysAdmin parameters")?;
        let topo = self::topology(topology, n, rings, parents)?;
        Ok(Self::from_env(Env::SysAdmin(
            SysAdmin::new(topo, params).py()?,
        )))
    }

    /// A FireFightingGraph line of `n` firefighters (n + 1 houses) and a JSON object of
    /// `FireFightingParams` overrides (`fire_levels`, `discount`).
    #[staticmethod]
    #[pyo3(signature = (n=5, params_json=None))]
    fn firefighting(n: usize, params_json: Option<&str>) -> PyResult<Self> {
        let params: FireFightingParams = config_from_json(params_json, "FireFighting parameters")?;
        Ok(Self::from_env(Env::FireFighting(
            FireFightingGraph::new(n, params).py()?,
        )))
    }

    /// A factored MDP given as tables: `state_cards[j]` values of state variable j,
    /// `action_counts[i]` actions of agent i, one transition per state variable
    /// `(var, state_parents, agent_parents, probs)` with `probs` row-major over (state parents,
    /// agent parents) and each row the `state_cards[var]` probabilities of the next value, local
    /// rewards `(agent, state_scope, agent_scope, values)` row-major over (state scope, agent
    /// scope), the discount, and a fixed initial state (default: all zeros) or, with
    /// `uniform_initial`, independent uniform initial values.
    #[staticmethod]
    #[pyo3(signature = (state_cards, action_counts, transitions, rewards, discount=0.95, initial_state=None, uniform_initial=false))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn factored_mdp(
        py: Python<'_>,
        state_cards: Vec<usize>,
        action_counts: Vec<usize>,
        transitions: Vec<(usize, Vec<usize>, Vec<usize>, Bound<'_, PyAny>)>,
        rewards: Vec<(usize, Vec<usize>, Vec<usize>, Bound<'_, PyAny>)>,
        discount: f64,
        initial_state: Option<Vec<usize>>,
        uniform_initial: bool,
    ) -> PyResult<Self> {
        let mut b = FactoredMdpBuilder::new(discount);
        for (j, &c) in state_cards.iter().enumerate() {
            b.add_state_var(format!("x{j}"), c);
        }
        for (i, &c) in action_counts.iter().enumerate() {
            b.add_agent(format!("agent{i}"), c);
        }
        let flat = |ob: &Bound<'_, PyAny>, what: &str| -> PyResult<Vec<f64>> {
            Ok(f64_array(py, ob, what)?
                .as_slice()
                .map_err(|e| value_error(e.to_string()))?
                .to_vec())
        };
        for (var, sp, ap, probs) in &transitions {
            let probs = flat(probs, &format!("transition of state variable {var}"))?;
            b.set_transition(
                StateVar::new(*var),
                sp.iter().map(|&v| StateVar::new(v)).collect(),
                ap.iter().map(|&a| AgentId::new(a)).collect(),
                probs,
            );
        }
        for (k, (agent, ss, asc, values)) in rewards.iter().enumerate() {
            let values = flat(values, &format!("local reward {k}"))?;
            b.add_reward(
                AgentId::new(*agent),
                ss.iter().map(|&v| StateVar::new(v)).collect(),
                asc.iter().map(|&a| AgentId::new(a)).collect(),
                values,
            );
        }
        if uniform_initial {
            b.set_initial_distribution(coordinated_rl::InitialDistribution::uniform(&state_cards));
        } else if let Some(x) = initial_state {
            b.set_initial_state(x);
        }
        Ok(Self::from_env(Env::Factored(b.build().py()?)))
    }

    /// "sysadmin", "firefighting" or "factored".
    #[getter]
    fn kind(slf: &Bound<'_, Self>) -> PyResult<&'static str> {
        Ok(shared(slf)?.kind_name())
    }

    /// Number of agents.
    #[getter]
    fn num_agents(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.rewards.len())
    }

    /// Number of actions of every agent.
    #[getter]
    fn action_counts(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.env.action_counts().to_vec())
    }

    /// Number of values of every state variable (SysAdmin: status and load of each machine,
    /// interleaved; FireFightingGraph: the n + 1 house levels).
    #[getter]
    fn state_cards(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.env.state_cards())
    }

    /// Indices into the state of agent i's local variables (SysAdmin: its status and load;
    /// FireFightingGraph: its two houses; a factored MDP: the variables whose transitions read
    /// the agent's action).
    #[getter]
    fn local_state_vars(slf: &Bound<'_, Self>) -> PyResult<Vec<Vec<usize>>> {
        let guard = shared(slf)?;
        let this = &*guard;
        let n = this.rewards.len();
        Ok(match &this.env {
            Env::SysAdmin(_) => (0..n).map(|i| vec![2 * i, 2 * i + 1]).collect(),
            Env::FireFighting(_) => (0..n).map(|i| vec![i, i + 1]).collect(),
            Env::Factored(e) => (0..n)
                .map(|i| {
                    e.local_state_vars(AgentId::new(i))
                        .iter()
                        .map(|v| v.index())
                        .collect()
                })
                .collect(),
        })
    }

    /// The discount factor γ.
    #[getter]
    fn discount(slf: &Bound<'_, Self>) -> PyResult<f64> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.env.discount())
    }

    /// The parameters as a JSON object (the Rust field names).
    #[getter]
    fn params_json(slf: &Bound<'_, Self>) -> PyResult<String> {
        let guard = shared(slf)?;
        let this = &*guard;
        match &this.env {
            Env::SysAdmin(e) => serde_json::to_string(e.params()),
            Env::FireFighting(e) => serde_json::to_string(e.params()),
            Env::Factored(e) => {
                serde_json::to_string(&serde_json::json!({"discount": e.discount()}))
            }
        }
        .map_err(|e| value_error(e.to_string()))
    }

    /// The current state.
    #[getter]
    fn state(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.state.clone())
    }

    /// Starts an episode: reseeds the stream from `seed` (`stream_rng(seed, 0)`) when given,
    /// draws the initial state and returns it.
    #[pyo3(signature = (seed=None))]
    fn reset(slf: &Bound<'_, Self>, seed: Option<u64>) -> PyResult<Vec<usize>> {
        Ok(exclusive(slf)?.reset_state(seed))
    }

    /// One transition under the joint action `actions` (one per agent): returns the new state
    /// and every agent's reward.
    fn step(slf: &Bound<'_, Self>, actions: Vec<usize>) -> PyResult<(Vec<usize>, Vec<f64>)> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        this.advance(&actions)?;
        Ok((this.state.clone(), this.rewards.clone()))
    }

    /// `step` for arrays: `actions` an int64 array of one action per agent; returns the new
    /// state (int64) and every agent's reward (float64) as numpy arrays, without Python lists.
    /// An action outside its agent's range is a `ValueError` naming the agent.
    fn step_arrays<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepArrays<'py>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let n = this.rewards.len();
        if actions.len() != n {
            return Err(value_error(format!(
                "actions: expected one per agent ({n}), got {}",
                actions.len()
            )));
        }
        let Simulator {
            env,
            actions: joint,
            ..
        } = &mut *this;
        let counts = env.action_counts();
        // A strided view (a column of a larger array) is copied once.
        let copied;
        let given = match actions.as_slice() {
            Ok(s) => s,
            Err(_) => {
                copied = actions.as_array().to_vec();
                &copied[..]
            }
        };
        // A negative action wraps to a huge usize and fails the same comparison; the loops
        // vectorise, and the error path finds the first bad agent.
        joint.clear();
        joint.extend(given.iter().map(|&a| a as usize));
        if !joint.iter().zip(counts).all(|(a, c)| a < c) {
            let i = joint
                .iter()
                .zip(counts)
                .position(|(a, c)| a >= c)
                .unwrap_or(0);
            return Err(value_error(format!(
                "the action of agent {i} must lie in 0..{}, got {}",
                counts[i] - 1,
                given[i]
            )));
        }
        let joint = std::mem::take(joint);
        let stepped = this.advance(&joint);
        this.actions = joint;
        stepped?;
        let state = &this.state;
        let out = PyArray1::from_iter(py, state.iter().map(|&v| v as i64));
        Ok((out, PyArray1::from_slice(py, &this.rewards)))
    }

    /// Pickling (and `copy.deepcopy`): the environment's parameters, the generator's state and
    /// the current state, so that a copy continues exactly as the original would.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let guard = shared(slf)?;
        let this = &*guard;
        let env = match &this.env {
            Env::SysAdmin(e) => EnvSpec::SysAdmin {
                topology: e.topology().clone(),
                params: e.params().clone(),
            },
            Env::FireFighting(e) => EnvSpec::FireFighting {
                n: e.num_agents(),
                params: e.params().clone(),
            },
            Env::Factored(e) => EnvSpec::Factored(Box::new(e.clone())),
        };
        let saved = SimulatorState {
            env,
            rng: this.rng.clone(),
            state: this.state.clone(),
        };
        let json = serde_json::to_string(&saved).map_err(|e| value_error(e.to_string()))?;
        let restore = py
            .import("coordinated_rl._core")?
            .getattr("_restore_simulator")?;
        Ok((restore, (json,)))
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(format!(
            "Simulator(kind={:?}, num_agents={})",
            this.kind_name(),
            this.rewards.len()
        ))
    }
}
