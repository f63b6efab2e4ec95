"""The PettingZoo ``ParallelEnv`` shared by the built-in environments, on top of the Rust
simulator :class:`coordinated_rl._core.Simulator`."""

from __future__ import annotations

import json
import math
import operator
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coordinated_rl._core import Simulator

OBSERVATIONS = ("local", "global")

#: Python memory of one agent's name, spaces and dictionary entries, rounded up from 0.92–0.97 KB
#: measured with ``tracemalloc`` (CPython 3.11, gymnasium spaces; SysAdmin and
#: FireFightingGraph at 10^4 and 10^5 agents).
SPACE_BYTES_PER_AGENT = 1024
#: The crate's default memory cap (``MemoryCap::DEFAULT``, 4 GiB).
DEFAULT_MEMORY_CAP = 4 * 2**30


def check_agents(n: Any, params: dict[str, Any], what: str) -> None:
    """Refuses, before the simulator or any per-agent object is built, a number of agents
    that is not an integer (``TypeError``; the simulator refuses zero) or whose names and
    spaces would exceed the memory cap (``memory_cap`` of the parameters, else 4 GiB):
    ``MemoryError`` naming the bytes."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{what}: the number of agents must be an integer, got {n!r}")
    cap = params.get("memory_cap", DEFAULT_MEMORY_CAP)
    need = int(n) * SPACE_BYTES_PER_AGENT
    if isinstance(cap, (int, np.integer)) and need > cap:
        raise MemoryError(
            f"{what} with {int(n)} agents: its per-agent names and spaces would need about {need} bytes, "
            f"above the cap of {int(cap)} (the memory_cap parameter)"
        )


def params_json(params: dict[str, Any], what: str) -> str | None:
    """Keyword parameters of an environment as JSON for the Rust side (``None`` when there are
    none): each a number — a Python or numpy integer or float, or a 0-d array of one, not a
    bool — and finite, so that a bad value is named here instead of failing in the JSON
    encoder or parser."""
    if not params:
        return None
    out: dict[str, int | float] = {}
    for key, value in params.items():
        if isinstance(value, np.ndarray) and value.shape == ():
            value = value[()]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise TypeError(f"{what} parameter {key} must be a number, got {value!r} ({type(value).__name__})")
        if isinstance(value, (int, np.integer)):
            out[key] = int(value)
        else:
            number = float(value)
            if not math.isfinite(number):
                raise ValueError(f"{what} parameter {key} must be finite, got {number}")
            out[key] = number
    return json.dumps(out)


def _action(agent: str, value: Any, count: int) -> int:
    """An action of ``Discrete(count)`` as a Python int: anything with ``__index__`` (int and
    its subclasses, numpy integer scalars and 0-d integer arrays, other libraries' integer
    scalars), never a bool, a float or a string (which ``int()`` would truncate or parse)."""
    if type(value) is int and 0 <= value < count:
        return value
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, np.ndarray) and value.dtype == np.bool_):
        raise TypeError(f"the action of {agent} must be an integer, got {value!r} ({type(value).__name__})")
    try:
        action = operator.index(value)
    except TypeError:
        raise TypeError(
            f"the action of {agent} must be an integer, got {value!r} ({type(value).__name__})"
        ) from None
    if not 0 <= action < count:
        raise ValueError(f"the action of {agent} must lie in 0..{count - 1}, got {action}")
    return action


def _int64_actions(joint: np.ndarray, agents: list[str]) -> np.ndarray:
    """An integer array of actions as int64; a value beyond int64 (a large unsigned one) is a
    ValueError naming the agent and the value, any other dtype a TypeError."""
    if joint.dtype.kind not in "iu":
        raise TypeError(
            f"actions must be an integer array, got dtype {joint.dtype}"
            + (" (numpy's conversion of the sequence given)" if joint.dtype.kind == "f" else "")
        )
    if joint.dtype.kind == "u" and joint.size and joint.max() > np.iinfo(np.int64).max:
        i = int(np.argmax(joint > np.iinfo(np.int64).max))
        name = agents[i] if joint.shape == (len(agents),) else f"entry {i}"
        raise ValueError(f"the action of {name} is {int(joint.flat[i])}, beyond any action count")
    return joint.astype(np.int64)


#: Python's int and every numpy integer scalar type (not bool, not np.bool_).
_INT_TYPES = frozenset([int] + [t for t in set(np.sctypeDict.values()) if isinstance(t, type) and issubclass(t, np.integer)])


def _joint_action(values: list[Any], agents: list[str], counts: list[int], counts_array: np.ndarray) -> np.ndarray:
    """The joint action as an int64 array: one vectorised check when every value is a Python
    int or a numpy integer scalar (the common case), else :func:`_action` agent by agent (which
    accepts anything with ``__index__`` and names the first bad agent)."""
    if set(map(type, values)) <= _INT_TYPES:
        try:
            joint = np.asarray(values, dtype=np.int64)
        except OverflowError:  # beyond int64: out of range anyway, named below
            joint = None
        if joint is not None and not ((joint < 0) | (joint >= counts_array)).any():
            return joint
    return np.asarray([_action(a, v, counts[i]) for i, (a, v) in enumerate(zip(agents, values))], dtype=np.int64)


def _observation_index(local: list[np.ndarray], num_vars: int, observation: str) -> Any:
    """How :func:`_observe` gathers every agent's observation from the state: ``("global", n)``,
    ``("reshape", n, w)`` when agent i's variables are ``w·i … w·i + w − 1`` (SysAdmin), else
    ``("gather", index)`` with an ``(n, w_max)`` index array (padded rows point at an extra -1)."""
    n = len(local)
    if observation == "global":
        return ("global", n)
    widths = {len(v) for v in local}
    if len(widths) == 1:
        w = widths.pop()
        index = np.asarray(local, dtype=np.int64).reshape(n, w)
        if w > 0 and n * w == num_vars and np.array_equal(index.ravel(), np.arange(num_vars)):
            return ("reshape", n, w)
        return ("gather", index, False)
    w = max(widths)
    index = np.full((n, w), num_vars, dtype=np.int64)
    for i, v in enumerate(local):
        index[i, : len(v)] = v
    return ("gather", index, True)


def _observe(state: np.ndarray, how: Any) -> np.ndarray:
    """Every agent's observation from ``state`` (a new array; see :func:`_observation_index`)."""
    if how[0] == "reshape":
        return state.reshape(how[1], how[2]).copy()
    if how[0] == "global":
        return np.tile(state, (how[1], 1))
    _, index, padded = how
    if padded:
        return np.append(state, -1)[index]
    return state[index]


class CoordinatedParallelEnv(ParallelEnv):
    """A fully observable cooperative environment backed by a Rust simulator.

    Every agent acts at every step; each gets its own local reward. Episodes never end by
    themselves (the simulators have no terminal states): they are truncated after
    ``max_cycles`` steps (100, the evaluation protocol's episode length).

    Observations: ``observation="local"`` (default) gives agent i its local state variables
    (SysAdmin: its status and load; FireFightingGraph: the levels of its two houses),
    ``"global"`` gives every agent the whole state. :meth:`state` is always the whole state
    (for centralised training), as a ``MultiDiscrete`` vector.
    """

    metadata = {"render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        sim: Simulator,
        agent_prefix: str,
        name: str,
        max_cycles: int = 100,
        observation: str = "local",
        render_mode: str | None = None,
    ) -> None:
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        if not isinstance(max_cycles, int) or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        self.metadata = {**type(self).metadata, "name": name}
        self.sim = sim
        self.render_mode = render_mode
        self.max_cycles = max_cycles
        self.observation_kind = observation
        n = sim.num_agents
        params = json.loads(sim.params_json)
        check_agents(n, params if isinstance(params, dict) else {}, name)
        self.possible_agents = [f"{agent_prefix}_{i}" for i in range(n)]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._cards = np.asarray(sim.state_cards, dtype=np.int64)
        self._local = [np.asarray(v, dtype=np.int64) for v in sim.local_state_vars]
        counts = sim.action_counts
        self._counts = list(counts)
        self._action_spaces = {a: spaces.Discrete(counts[i]) for i, a in enumerate(self.possible_agents)}
        if observation == "local":
            self._observation_spaces = {
                a: spaces.MultiDiscrete(self._cards[self._local[i]]) for i, a in enumerate(self.possible_agents)
            }
        else:
            self._observation_spaces = {a: spaces.MultiDiscrete(self._cards) for a in self.possible_agents}
        self.state_space = spaces.MultiDiscrete(self._cards)
        self._state = np.asarray(sim.state, dtype=np.int64)
        self._steps = 0
        self._obs_index = _observation_index(self._local, len(self._cards), observation)
        self._counts_array = np.asarray(counts, dtype=np.int64)
        self._action_shape = (n,)
        self._make_flags()
        self._false_by_agent = dict.fromkeys(self.possible_agents, False)
        self._true_by_agent = dict.fromkeys(self.possible_agents, True)

    def _make_flags(self) -> None:
        # The flags `step_array` returns on every step: arrays over immutable bytes, which
        # cannot be made writable, so a caller cannot change what later steps return.
        n = len(self.possible_agents)
        self._no_terms = np.frombuffer(bytes(n), dtype=np.bool_)
        self._no_truncs = self._no_terms
        self._all_truncs = np.frombuffer(b"\x01" * n, dtype=np.bool_)

    def __getstate__(self) -> dict[str, Any]:
        # Copies (deepcopy, pickle) rebuild the flags: a copied broadcast view would be an
        # ordinary, writable array shared by every later step of the copy.
        state = dict(self.__dict__)
        for k in ("_no_terms", "_no_truncs", "_all_truncs"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_flags()

    # PettingZoo's API: spaces per agent (the same objects on every call).
    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    @property
    def params(self) -> dict[str, Any]:
        """The simulator's parameters (the Rust field names)."""
        return json.loads(self.sim.params_json)

    def observations_array(self) -> np.ndarray:
        """Every agent's observation as one int64 array, agents in ``possible_agents`` order:
        ``(n, w)`` local observations (``w`` the agents' number of local variables; a model whose
        agents have different numbers pads each row with -1 after its own), or ``(n, S)`` copies
        of the state with ``observation="global"``. A new array on every call."""
        return _observe(self._state, self._obs_index)

    def _observations(self) -> dict[str, np.ndarray]:
        # One gather for all agents, then a row (a view of that new array) per agent; padded
        # rows cut to the agent's own variables (its observation space).
        if self._obs_index[0] == "global":
            # One copy of the state per agent, as before the array API (rows of one (n, S)
            # array would keep every agent's copy alive with any one of them).
            return {a: self._state.copy() for a in self.agents}
        rows = self.observations_array()
        if self._obs_index[0] == "gather" and self._obs_index[2]:
            return {a: rows[i, : len(self._local[i])] for i, a in enumerate(self.agents)}
        return dict(zip(self.agents, rows))

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts an episode; ``seed`` reseeds the simulator's stream (reproducible)."""
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self._state = np.asarray(self.sim.reset(None if seed is None else int(seed)), dtype=np.int64)
        self._state.flags.writeable = False
        self.agents = list(self.possible_agents)
        self._steps = 0
        self._rewards = np.zeros(len(self.possible_agents))
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One joint step: ``actions`` maps every live agent to its action; returns
        ``(observations, rewards, terminations, truncations, infos)``."""
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        try:
            values = [actions[a] for a in self.possible_agents]
        except KeyError:
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"actions missing for agents {missing[:5]}{'...' if len(missing) > 5 else ''}") from None
        if len(actions) != len(self.agents):
            live = set(self.agents)
            unknown = [a for a in actions if a not in live]
            raise ValueError(f"actions for unknown agents {unknown[:5]}{'...' if len(unknown) > 5 else ''}")
        joint = _joint_action(values, self.possible_agents, self._counts, self._counts_array)
        self._advance(joint)
        truncated = self._steps >= self.max_cycles
        agents = self.agents
        obs = self._observations()
        rew = dict(zip(agents, self._rewards.tolist()))
        # Copies of prebuilt dicts (a few µs) instead of building 2 × n entries.
        terms = self._false_by_agent.copy()
        truncs = (self._true_by_agent if truncated else self._false_by_agent).copy()
        infos: dict[str, dict] = {a: {} for a in agents}
        if truncated:
            self.agents = []
        return obs, rew, terms, truncs, infos

    def _advance(self, joint: np.ndarray) -> None:
        state, self._rewards = self.sim.step_arrays(joint)
        # Read-only: `step_array` hands out views of it; `state()` and the dict API copy.
        state.flags.writeable = False
        self._state = state
        self._steps += 1

    def step_array(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One joint step without per-agent dictionaries: ``actions`` is an integer array (or
        sequence) of one action per agent in ``possible_agents`` order; returns
        ``(observations, rewards, terminations, truncations)``: the observations as
        :meth:`observations_array` gives them, ``(n,)`` float64 rewards and ``(n,)`` bool flags
        (read-only). The same transition as :meth:`step` with the same actions."""
        if not self.agents:
            raise RuntimeError("step_array() called on a finished episode: call reset() first")
        joint = np.asarray(actions)
        if joint.dtype != np.int64:
            joint = _int64_actions(joint, self.possible_agents)
        if joint.shape != self._action_shape:
            raise ValueError(f"actions must have shape {self._action_shape}, got {joint.shape}")
        # The simulator checks the ranges (a ValueError naming the agent).
        self._advance(joint)
        state = self._state
        truncated = self._steps >= self.max_cycles
        if truncated:
            self.agents = []
        how = self._obs_index
        if how[0] == "reshape":
            obs = state.reshape(how[1], how[2])
        elif how[0] == "global":
            obs = np.broadcast_to(state, (how[1], state.shape[0]))
        else:
            obs = _observe(state, how)
            obs.flags.writeable = False
        return obs, self._rewards, self._no_terms, self._all_truncs if truncated else self._no_truncs

    def reset_array(self, seed: int | None = None) -> np.ndarray:
        """:meth:`reset`, returning :meth:`observations_array`."""
        self.reset(seed)
        return self.observations_array()

    def state(self) -> np.ndarray:
        """The whole state (for centralised training)."""
        return self._state.copy()

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None
