//! The Rust simulators (SysAdmin, FireFightingGraph) as one Python class; the PettingZoo
//! environments of `coordinated_rl.envs` are written in Python on top of it.

use coordinated_rl::env::firefighting::{FireFightingGraph, FireFightingParams};
use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, Topology};
use coordinated_rl::eval::stream_rng;
use coordinated_rl::mdp::{AgentId, FactoredMdp, FactoredMdpBuilder, Simulator as _, StateVar};
use coordinated_rl::rand::rngs::Xoshiro256PlusPlus;
use pyo3::prelude::*;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::arrays::f64_array;
use crate::errors::{IntoPyResult, value_error};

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
}

/// Deserialises `json` (an object of field overrides) into `T`, starting from `T::default()`,
/// refusing keys `T` does not have (a misspelt parameter must not be silently ignored).
pub(crate) fn config_from_json<T>(json: Option<&str>, what: &str) -> PyResult<T>
where
    T: Serialize + DeserializeOwned + Default,
{
    config_with_discount(json, what, None)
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
        };
        sim.reset(Some(0));
        sim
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
    fn kind(&self) -> &'static str {
        match self.env {
            Env::SysAdmin(_) => "sysadmin",
            Env::FireFighting(_) => "firefighting",
            Env::Factored(_) => "factored",
        }
    }

    /// Number of agents.
    #[getter]
    fn num_agents(&self) -> usize {
        self.rewards.len()
    }

    /// Number of actions of every agent.
    #[getter]
    fn action_counts(&self) -> Vec<usize> {
        match &self.env {
            Env::SysAdmin(e) => e.action_counts().to_vec(),
            Env::FireFighting(e) => e.action_counts().to_vec(),
            Env::Factored(e) => e.action_counts().to_vec(),
        }
    }

    /// Number of values of every state variable (SysAdmin: status and load of each machine,
    /// interleaved; FireFightingGraph: the n + 1 house levels).
    #[getter]
    fn state_cards(&self) -> Vec<usize> {
        match &self.env {
            Env::SysAdmin(e) => vec![3; 2 * e.num_machines()],
            Env::FireFighting(e) => vec![e.params().fire_levels; e.num_houses()],
            Env::Factored(e) => e.state_cards().to_vec(),
        }
    }

    /// Indices into the state of agent i's local variables (SysAdmin: its status and load;
    /// FireFightingGraph: its two houses; a factored MDP: the variables whose transitions read
    /// the agent's action).
    #[getter]
    fn local_state_vars(&self) -> Vec<Vec<usize>> {
        let n = self.rewards.len();
        match &self.env {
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
        }
    }

    /// The discount factor γ.
    #[getter]
    fn discount(&self) -> f64 {
        self.env.discount()
    }

    /// The parameters as a JSON object (the Rust field names).
    #[getter]
    fn params_json(&self) -> PyResult<String> {
        match &self.env {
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
    fn state(&self) -> Vec<usize> {
        self.state.clone()
    }

    /// Starts an episode: reseeds the stream from `seed` (`stream_rng(seed, 0)`) when given,
    /// draws the initial state and returns it.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<u64>) -> Vec<usize> {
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

    /// One transition under the joint action `actions` (one per agent): returns the new state
    /// and every agent's reward.
    fn step(&mut self, actions: Vec<usize>) -> PyResult<(Vec<usize>, Vec<f64>)> {
        let Simulator {
            env,
            rng,
            state,
            next,
            rewards,
        } = self;
        match env {
            Env::SysAdmin(e) => e.step_into(state, &actions, next, rewards, rng),
            Env::FireFighting(e) => e.step_into(state, &actions, next, rewards, rng),
            Env::Factored(e) => e.step_into(state, &actions, next, rewards, rng),
        }
        .py()?;
        std::mem::swap(state, next);
        Ok((state.clone(), rewards.clone()))
    }

    fn __repr__(&self) -> String {
        format!(
            "Simulator(kind={:?}, num_agents={})",
            self.kind(),
            self.rewards.len()
        )
    }
}
