"""Learners returning a :class:`QFunction`, on the built-in environments and on any PettingZoo
``ParallelEnv`` with discrete actions.

Each takes an environment, a basis, a seed (every draw derives from it, including the seeds
given to a foreign environment's ``reset``) and keyword overrides of the Rust learner's config
fields (``LspiConfig``, ``QLearningConfig``, ``PolicyGradientConfig``, ``LpConfig``).

- On a ``coordinated_rl.envs`` environment (or its ``Simulator``) the basis is a name, "single"
  or "pair": the model's local bases.
- On any other ``ParallelEnv`` the basis is a :class:`Basis` over the environment's flattened
  observation (see :class:`ParallelEnvAdapter` for the layout; :func:`local_basis` builds one
  from a list of edges), and ``discount=`` is required (a PettingZoo environment declares none).
  The training loops run in Rust and call back into Python only for ``reset`` and ``step``.
"""

from __future__ import annotations

import contextlib
import json
import threading
from typing import Any, NamedTuple

import numpy as np

from coordinated_rl._core import Basis, LocalPolicy, QFunction, Simulator
from coordinated_rl._core import evaluate as _evaluate
from coordinated_rl._core import evaluate_foreign as _evaluate_foreign
from coordinated_rl._core import exact as _exact
from coordinated_rl._core import train_local as _train_local
from coordinated_rl._core import train as _train
from coordinated_rl._core import train_foreign as _train_foreign


class TrainResult(NamedTuple):
    """A learned Q-function and its learner's report (the Rust report as a dict)."""

    q: QFunction
    report: dict[str, Any]


class LocalResult(NamedTuple):
    """A distributed tabular baseline's policy and its report (``scheme``, ``steps``, per
    episode ``episode_returns`` and ``epsilons``)."""

    policy: LocalPolicy
    report: dict[str, Any]


class ExactResult(NamedTuple):
    """Exact values under the initial-state distribution (totals over the agents): the optimum,
    the uniform random policy, and, for a Q-function, its greedy policy and its score
    (value − random) / (optimal − random). ``value`` and ``score`` are ``None`` without a
    Q-function; ``score`` also when optimal = random (every policy is then optimal)."""

    optimal: float
    random: float
    value: float | None
    score: float | None


class EvalResult(NamedTuple):
    """The evaluation protocol's result: mean and spread of the value per agent over runs."""

    mean: float
    std: float
    std_error: float
    run_values: list[float]


def _sim(env: Any) -> Simulator:
    sim = getattr(env, "sim", env)
    if not isinstance(sim, Simulator):
        raise TypeError(f"expected a coordinated_rl environment or Simulator, got {type(env).__name__}")
    return sim


class ParallelEnvAdapter:
    """A PettingZoo ``ParallelEnv`` as the learners see it: one flat state and one joint action.

    Agents are taken in ``possible_agents`` order; agent i's action space must be ``Discrete``
    (its action ``start + a`` for the learners' a in 0..n). The state concatenates the agents'
    observations: ``Discrete``, ``MultiDiscrete`` and ``MultiBinary`` entries become discrete
    state variables (values counted from the space's ``start``), ``Box`` entries (flattened)
    the real observation. :meth:`observation_indices` says which are agent i's. An agent that
    leaves the episode early keeps its last observation, takes no action and earns 0; the
    episode ends when no agent is left (terminated when every last agent terminated, else
    truncated)."""

    def __init__(self, env: Any):
        self.env = env
        self.agents = list(env.possible_agents)
        if not self.agents:
            raise ValueError("the environment has no agents")
        self.action_counts: list[int] = []
        self._action_start: list[int] = []
        for a in self.agents:
            sp = env.action_space(a)
            if not hasattr(sp, "n") or getattr(sp, "shape", ()) not in ((), None):
                raise TypeError(f"agent {a!r}: the learners need a Discrete action space, got {sp!r}")
            self.action_counts.append(int(sp.n))
            self._action_start.append(int(getattr(sp, "start", 0)))
        self.state_cards: list[int] = []
        self.real_inputs = 0
        self._disc: list[tuple[np.ndarray, np.ndarray]] = []  # per agent: state-var indices, starts
        self._real: list[np.ndarray] = []  # per agent: real entry indices
        self._box: list[tuple[np.ndarray, np.ndarray]] = []  # per agent: low, high (flattened)
        for a in self.agents:
            sp = env.observation_space(a)
            name = type(sp).__name__
            if name == "Discrete":
                cards, starts = [int(sp.n)], [int(getattr(sp, "start", 0))]
            elif name == "MultiDiscrete":
                nvec = np.asarray(sp.nvec).ravel()
                start = np.asarray(getattr(sp, "start", np.zeros_like(nvec))).ravel()
                cards, starts = [int(c) for c in nvec], [int(s) for s in start]
            elif name == "MultiBinary":
                k = int(np.prod(sp.shape))
                cards, starts = [2] * k, [0] * k
            elif name == "Box":
                k = int(np.prod(sp.shape))
                self._real.append(np.arange(self.real_inputs, self.real_inputs + k))
                self._box.append((np.asarray(sp.low, float).ravel(), np.asarray(sp.high, float).ravel()))
                self._disc.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
                self.real_inputs += k
                continue
            else:
                raise TypeError(f"agent {a!r}: observation space {sp!r} is not Discrete, MultiDiscrete, MultiBinary or Box")
            first = len(self.state_cards)
            self.state_cards.extend(cards)
            self._disc.append((np.arange(first, first + len(cards)), np.asarray(starts, np.int64)))
            self._real.append(np.zeros(0, np.int64))
            self._box.append((np.zeros(0), np.zeros(0)))
        self._d = np.zeros(len(self.state_cards), np.int64)
        self._r = np.zeros(self.real_inputs, np.float64)
        self._live: list[str] = []

    def observation_indices(self, agent: int) -> tuple[list[int], list[int]]:
        """Agent ``agent``'s discrete state variables and real observation entries."""
        return self._disc[agent][0].tolist(), self._real[agent].tolist()

    def observation_bounds(self, agent: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``Box`` bounds of agent ``agent``'s real entries (flattened)."""
        return self._box[agent]

    def _write(self, obs: dict[str, Any]) -> None:
        for i, a in enumerate(self.agents):
            if a not in obs:
                continue
            o = obs[a]
            idx, starts = self._disc[i]
            if len(idx):
                self._d[idx] = np.asarray(o, dtype=np.int64).ravel() - starts
            if len(self._real[i]):
                self._r[self._real[i]] = np.asarray(o, dtype=np.float64).ravel()

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._d.copy(), self._r.copy()

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Resets the environment with ``seed``; the state."""
        obs, _ = self.env.reset(seed=int(seed))
        self._live = list(self.env.agents)
        # An agent absent at the start reads zeros, not the last episode's observation.
        self._d.fill(0)
        self._r.fill(0.0)
        self._write(obs)
        return self._state()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, bool]:
        """One joint step (one action per agent, in order): state, rewards, terminated, truncated."""
        live = set(self._live)
        act = {a: self._action_start[i] + int(actions[i]) for i, a in enumerate(self.agents) if a in live}
        obs, rew, term, trunc, _ = self.env.step(act)
        self._write(obs)
        rewards = np.fromiter((float(rew.get(a, 0.0)) for a in self.agents), np.float64, len(self.agents))
        ended = not self.env.agents
        terminated = ended and all(bool(term.get(a, False)) for a in live)
        truncated = ended and not terminated
        self._live = list(self.env.agents)
        d, r = self._state()
        return d, r, rewards, terminated, truncated


def local_basis(
    env: Any,
    edges: list[tuple[int, int]] = (),
    centres: int = 5,
    width: float = 0.5,
) -> Basis:
    """A local basis of a ``ParallelEnv`` (or its :class:`ParallelEnvAdapter`): a constant, per
    agent i a block over its own observation and its own action, and per edge (i, j) a block
    over both agents' observations and actions (the coordination graph's edges). Discrete
    entries give indicators of their joint values; ``Box`` entries Gaussian radial basis
    functions (``centres`` per entry on the space's bounds, which must be finite; normalised).
    A block mixing both kinds gets one of each. Blocks too large to tabulate raise
    ``ValueError`` naming them: declare such blocks yourself on a :class:`Basis`."""
    ad = env if isinstance(env, ParallelEnvAdapter) else ParallelEnvAdapter(env)
    basis = Basis(ad.action_counts, ad.state_cards, ad.real_inputs)
    basis.add_constant(0)

    def block(owner: int, members: list[int], kind: str) -> None:
        d = [v for m in members for v in ad.observation_indices(m)[0]]
        r = [v for m in members for v in ad.observation_indices(m)[1]]
        if d or not r:
            basis.add_indicator(owner, d, members, name=f"{kind}-indicator")
        if r:
            low = np.concatenate([ad.observation_bounds(m)[0] for m in members])
            high = np.concatenate([ad.observation_bounds(m)[1] for m in members])
            if not (np.isfinite(low).all() and np.isfinite(high).all()):
                raise ValueError(
                    f"{kind}: the Box observation of agents {members} has infinite bounds; declare its "
                    "blocks on a Basis with explicit low/high"
                )
            basis.add_rbf(owner, r, members, low.tolist(), high.tolist(), centres=centres, width=width, name=f"{kind}-rbf")

    for i in range(len(ad.agents)):
        block(i, [i], f"agent {i}")
    seen: set[tuple[int, int]] = set()
    for i, j in edges:
        if i == j or not (0 <= i < len(ad.agents) and 0 <= j < len(ad.agents)):
            raise ValueError(f"edge ({i}, {j}): agents must be two different indices below {len(ad.agents)}")
        key = (min(i, j), max(i, j))
        if key in seen:  # (i, j) and (j, i) are one edge: one block
            continue
        seen.add(key)
        block(i, list(key), f"edge ({i}, {j})")
    return basis


def _adapter_is_the_state(env: Any) -> bool:
    """Whether one of our environments' adapter state is its simulator's state: every agent
    observes its local variables and, taken in agent order, they are the state variables in
    order (SysAdmin's local observations)."""
    local = getattr(env, "_local", None)
    index = getattr(env, "_obs_index", None)
    if local is None or index is None or index[0] == "global":
        return False
    flat = np.concatenate(local) if len(local) else np.zeros(0, np.int64)
    return np.array_equal(flat, np.arange(len(env.sim.state_cards)))


def _is_foreign(env: Any, q: QFunction) -> bool:
    """Whether ``q`` on ``env`` goes through the adapter: a foreign environment or an explicit
    adapter always; one of ours when ``q`` reads the adapter's state (``q.layout == "adapter"``:
    trained with a :class:`Basis`), or, for a Q-function of unknown layout (read from a file),
    when it fits the adapter's state and not the simulator's."""
    if isinstance(env, ParallelEnvAdapter):
        return True
    sim = getattr(env, "sim", env)
    if not isinstance(sim, Simulator):
        return True
    if env is sim:
        if q.layout == "adapter":
            raise TypeError(
                "this Q-function reads a ParallelEnvAdapter's state: pass the environment (or its "
                "adapter), not its Simulator"
            )
        return False
    if q.layout is not None:
        return q.layout == "adapter"
    if q.real_inputs != 0:
        return True
    if _adapter_is_the_state(env) or list(q.state_cards) == list(sim.state_cards):
        return False
    return list(q.state_cards) == ParallelEnvAdapter(env).state_cards


def _adapter(env: Any) -> ParallelEnvAdapter:
    if isinstance(env, ParallelEnvAdapter):
        return env
    if isinstance(env, Simulator):
        raise TypeError(
            "a Basis is declared over a PettingZoo environment's observations: pass the environment "
            "(or its ParallelEnvAdapter), not its Simulator, which takes a basis name"
        )
    return ParallelEnvAdapter(env)


# Environments a foreign-environment call is stepping (by id): a stateful environment serves
# one training or evaluation at a time.
_IN_USE: set[int] = set()
_IN_USE_LOCK = threading.Lock()


@contextlib.contextmanager
def _using(adapter: ParallelEnvAdapter):
    key = id(adapter.env)
    with _IN_USE_LOCK:
        if key in _IN_USE:
            raise RuntimeError(
                "this environment is in use by another coordinated_rl.learn call (another thread, "
                "or a callback of that call): a stateful environment serves one call at a time; "
                "give each call its own environment"
            )
        _IN_USE.add(key)
    try:
        yield adapter
    finally:
        with _IN_USE_LOCK:
            _IN_USE.discard(key)


def _foreign_discount(config: dict[str, Any], env: Any) -> float:
    """``discount=`` from the keywords; for one of ours (or its adapter) the simulator's, which a
    given discount must equal."""
    discount = config.pop("discount", None)
    base = env.env if isinstance(env, ParallelEnvAdapter) else env
    sim = getattr(base, "sim", None)
    if isinstance(sim, Simulator):
        if discount is not None and float(discount) != float(sim.discount):
            raise ValueError(f"discount {discount} differs from the environment's {sim.discount}")
        return float(sim.discount)
    if discount is None:
        raise ValueError("a PettingZoo environment declares no discount: pass discount=... (e.g. 0.99)")
    return float(discount)


def _train_with(learner: str, env: Any, basis: Any, seed: int, config: dict[str, Any]) -> TrainResult:
    if isinstance(basis, Basis):
        config = dict(config)
        adapter = _adapter(env)
        discount = _foreign_discount(config, env)
        with _using(adapter):
            q, report = _train_foreign(adapter, learner, basis, discount, seed, json.dumps(config) if config else None)
        return TrainResult(q, json.loads(report))
    if isinstance(env, ParallelEnvAdapter):
        raise TypeError("a ParallelEnvAdapter takes a Basis (basis=...), not a basis name")
    q, report = _train(_sim(env), learner, basis, seed, json.dumps(config) if config else None)
    return TrainResult(q, json.loads(report))


def lspi(env: Any, basis: str | Basis = "pair", seed: int = 0, **config: Any) -> TrainResult:
    """Multiagent LSPI on the spec's sample protocol (40·n random episodes of 15 steps)."""
    return _train_with("lspi", env, basis, seed, config)


def lspi_rounds(
    env: Any,
    basis: str | Basis = "pair",
    seed: int = 0,
    rounds: int = 6,
    exploration: float = 0.2,
    random_share: float = 0.5,
    **config: Any,
) -> TrainResult:
    """Multiagent LSPI that collects its own samples: the spec's budget (40·n episodes of 15
    steps), a share ``random_share`` of it from the uniform random policy, the rest in
    ``rounds - 1`` rounds from the ε-greedy policy (ε = ``exploration``) of the weights fitted
    on everything collected before (Rust: ``learn::lspi::lspi_rounds``). Other keywords are
    ``LspiConfig`` fields. The report holds one LSPI report per round."""
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)):
        raise TypeError(f"rounds must be an integer, got {rounds!r}")
    for name, value in (("exploration", exploration), ("random_share", random_share)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} must be a number, got {value!r}")
        if not np.isfinite(value):
            raise ValueError(f"LspiRounds.{name} must be finite, got {value!r}")
    config = dict(config, rounds=int(rounds), exploration=float(exploration), random_share=float(random_share))
    return _train_with("lspi_rounds", env, basis, seed, config)


def q_learning(env: Any, basis: str | Basis = "single", seed: int = 0, **config: Any) -> TrainResult:
    """Coordinated Q-learning, online (one-hot indicator basis)."""
    return _train_with("qlearning", env, basis, seed, config)


def independent_q_learning(env: Any, basis: str | Basis = "single", seed: int = 0, **config: Any) -> TrainResult:
    """Independent Q-learning, the uncoordinated baseline: every agent its own linear Q over its
    own action, learned from its own reward (the one-hot basis with each block restricted to
    its owner's action; ``QLearningConfig`` fields as for :func:`q_learning`). A basis whose
    blocks' values depend on another agent's action (e.g. SysAdmin's "pair" backprojections)
    cannot be restricted and raises ``ValueError`` naming the block."""
    return _train_with("independent", env, basis, seed, config)


def policy_gradient(env: Any, basis: str | Basis = "pair", seed: int = 0, **config: Any) -> TrainResult:
    """Softmax policy gradient, started from LSPI's weights."""
    return _train_with("policy_gradient", env, basis, seed, config)


def lp(env: Any, basis: str = "pair", **config: Any) -> TrainResult:
    """The factored approximate linear program on the environment's model (deterministic)."""
    return _train_with("lp", env, basis, 0, config)


def dr(env: Any, seed: int = 0, **config: Any) -> LocalResult:
    """Distributed reward (DR), the tabular baseline of Guestrin, Lagoudakis & Parr (2002):
    every agent Q-learns its own table over its local state from its neighbours' rewards.
    Built-in environments only (the tables are over the model's local states). Keyword
    overrides of ``DistributedConfig`` fields."""
    p, report = _train_local(_sim(env), "dr", seed, json.dumps(config) if config else None)
    return LocalResult(p, json.loads(report))


def dvf(env: Any, seed: int = 0, **config: Any) -> LocalResult:
    """Distributed value function (DVF): every agent's own table learns from its own reward
    and its neighbours' next values; as :func:`dr` otherwise."""
    p, report = _train_local(_sim(env), "dvf", seed, json.dumps(config) if config else None)
    return LocalResult(p, json.loads(report))


def evaluate(env: Any, q: QFunction | LocalPolicy, seed: int = 0, **config: Any) -> EvalResult:
    """The Monte-Carlo evaluation protocol of ``q``'s greedy policy (default: 20 runs of 100
    steps; value per agent); keyword overrides of ``EvalConfig`` fields. On a foreign
    ``ParallelEnv`` or a :class:`ParallelEnvAdapter` (``discount=`` required) the runs go one
    after another through the adapter, as for a Q-function of ours whose basis reads the
    adapter's state rather than the simulator's (one trained with a :class:`Basis`)."""
    if not isinstance(q, (QFunction, LocalPolicy)):
        raise TypeError(f"expected a QFunction or a LocalPolicy, got {type(q).__name__}")
    if isinstance(q, QFunction) and _is_foreign(env, q):
        config = dict(config)
        adapter = _adapter(env)
        discount = _foreign_discount(config, env)
        with _using(adapter):
            out = _evaluate_foreign(adapter, q, discount, seed, json.dumps(config) if config else None)
    else:
        out = _evaluate(_sim(env), q, seed, json.dumps(config) if config else None)
    r = json.loads(out)
    return EvalResult(r["mean"], r["std"], r["std_error"], r["run_values"])


def exact(env: Any, q: QFunction | None = None, **config: Any) -> ExactResult:
    """Built-in environments only. The exact solution of the model by value iteration over its flat
    states (small models: ``ExactConfig``'s ``max_entries`` and ``memory_cap`` refuse the rest
    before allocating), and with ``q`` the exact value of its greedy policy; keyword overrides
    of ``ExactConfig`` fields."""
    if q is not None and q.layout == "adapter":
        raise TypeError("exact solving reads the model's state; this Q-function reads a ParallelEnvAdapter's")
    r = json.loads(_exact(_sim(env), q, json.dumps(config) if config else None))
    return ExactResult(r["optimal"], r["random"], r.get("value"), r.get("score"))
