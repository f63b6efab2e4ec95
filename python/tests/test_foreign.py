"""The learners on a PettingZoo ParallelEnv that is not one of ours: a pure-Python environment
defined here, with continuous (Box) or discrete observations."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test

from coordinated_rl import Basis
from coordinated_rl import learn


class Relay(ParallelEnv):
    """Agents on a line, each with a backlog level in [0, 1] that grows by a random amount each
    step. Serving clears the backlog and earns its level, unless a neighbour serves at the same
    step: then both collide, keep their backlogs and pay 0.3. Idling costs 0.1 · level. Serving
    alone when the backlog is high is what pays: a coordination problem along the line's edges.
    ``discrete`` observes the level in 5 bins instead of as a float."""

    metadata = {"name": "relay_v0"}

    def __init__(self, n: int = 3, discrete: bool = False, max_cycles: int = 100, fail_at: int | None = None):
        self.n = n
        self.discrete = discrete
        self.max_cycles = max_cycles
        self.fail_at = fail_at
        self.possible_agents = [f"relay_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._rng = np.random.default_rng(0)
        self._level = np.zeros(n)
        self._t = 0
        self._steps = 0

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        if self.discrete:
            return spaces.Discrete(5)
        return spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return spaces.Discrete(2)

    def _obs(self):
        if self.discrete:
            return {a: int(min(4, self._level[i] * 5)) for i, a in enumerate(self.possible_agents)}
        return {a: np.array([self._level[i]]) for i, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._level = self._rng.uniform(0.0, 0.5, self.n)
        self._t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self._steps += 1
        if self.fail_at is not None and self._steps >= self.fail_at:
            raise RuntimeError("relay broke down")
        serve = np.array([actions[a] for a in self.possible_agents]) == 1
        rewards = np.zeros(self.n)
        for i in range(self.n):
            if serve[i]:
                left = i > 0 and serve[i - 1]
                right = i + 1 < self.n and serve[i + 1]
                if left or right:
                    rewards[i] = -0.3
                else:
                    rewards[i] = self._level[i]
                    self._level[i] = 0.0
            else:
                rewards[i] = -0.1 * self._level[i]
        self._level = np.minimum(1.0, self._level + self._rng.uniform(0.0, 0.25, self.n))
        self._t += 1
        trunc = self._t >= self.max_cycles
        agents = self.agents
        out = (
            self._obs(),
            {a: float(rewards[i]) for i, a in enumerate(self.possible_agents)},
            {a: False for a in agents},
            {a: trunc for a in agents},
            {a: {} for a in agents},
        )
        if trunc:
            self.agents = []
        return out


EDGES = [(0, 1), (1, 2)]


def random_value(env, runs=20, horizon=100, discount=0.95, seed=0):
    """The uniform random policy's value per agent, by the protocol of `learn.evaluate`."""
    rng = np.random.default_rng(seed)
    total = []
    for k in range(runs):
        env.reset(seed=1000 + k)
        ret, g = 0.0, 1.0
        for _ in range(horizon):
            acts = {a: int(rng.integers(2)) for a in env.agents}
            _, rew, _, _, _ = env.step(acts)
            ret += g * sum(rew.values())
            g *= discount
            if not env.agents:
                break
        total.append(ret / env.n)
    return float(np.mean(total))


def test_the_test_environment_is_a_parallel_env():
    parallel_api_test(Relay(), num_cycles=50)
    parallel_api_test(Relay(discrete=True), num_cycles=50)


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("learner", ["lspi", "lspi_rounds", "q_learning", "policy_gradient", "independent_q_learning"])
def test_learners_beat_random_on_a_foreign_env(learner, discrete):
    env = Relay(discrete=discrete)
    basis = learn.local_basis(env, [] if learner == "independent_q_learning" else EDGES)
    q, report = getattr(learn, learner)(env, basis=basis, seed=3, discount=0.95)
    assert q.num_features == basis.num_features
    value = learn.evaluate(env, q, seed=5, discount=0.95).mean
    rand = random_value(Relay(discrete=discrete))
    # Measured on seeds 0-2: random -0.40; coordinated learners 2.09-2.34 per agent,
    # independent Q-learning 0.99-1.11 (it cannot avoid its neighbours' collisions).
    margin = 1.0 if learner == "independent_q_learning" else 2.0
    assert value > rand + margin, (learner, value, rand)


def test_coordination_beats_independence_here():
    env = Relay()
    coordinated = learn.q_learning(env, basis=learn.local_basis(env, EDGES), seed=1, discount=0.95).q
    independent = learn.independent_q_learning(env, basis=learn.local_basis(env), seed=1, discount=0.95).q
    vc = learn.evaluate(env, coordinated, seed=2, discount=0.95).mean
    vi = learn.evaluate(env, independent, seed=2, discount=0.95).mean
    assert vc > vi + 0.5, (vc, vi)


def test_training_is_a_function_of_the_seed():
    a = learn.q_learning(Relay(), basis=learn.local_basis(Relay(), EDGES), seed=4, discount=0.95, episodes_per_agent=5).q
    b = learn.q_learning(Relay(), basis=learn.local_basis(Relay(), EDGES), seed=4, discount=0.95, episodes_per_agent=5).q
    c = learn.q_learning(Relay(), basis=learn.local_basis(Relay(), EDGES), seed=5, discount=0.95, episodes_per_agent=5).q
    assert np.array_equal(a.weights, b.weights)
    assert not np.array_equal(a.weights, c.weights)


def test_greedy_queries_take_real_observations():
    env = Relay()
    basis = learn.local_basis(env, EDGES)
    q = learn.q_learning(env, basis=basis, seed=0, discount=0.95, episodes_per_agent=10).q
    state = np.array([0.9, 0.1, 0.8])
    a, v = q.greedy(state)
    # Brute force over the 8 joint actions.
    values = {tuple(x): q.value(state, list(x)) for x in np.ndindex(2, 2, 2)}
    best = max(values, key=values.get)
    assert tuple(a) == best and v == pytest.approx(values[best], abs=1e-9)
    with pytest.raises(ValueError):
        q.greedy(np.array([0.5, np.nan, 0.1]))
    with pytest.raises(ValueError):
        q.greedy(np.array([0.5, 0.1]))


def test_a_basis_declared_by_hand():
    env = Relay()
    b = Basis([2, 2, 2], real_inputs=3)
    b.add_constant(0)
    for i in range(3):
        b.add_rbf(i, [i], [i], [0.0], [1.0], centres=6)
    b.add_polynomial(0, [0, 1], [0, 1], 2, [0.0, 0.0], [1.0, 1.0])
    b.add_polynomial(1, [1, 2], [1, 2], 2, [0.0, 0.0], [1.0, 1.0])
    q = learn.lspi(env, basis=b, seed=0, discount=0.95).q
    assert learn.evaluate(env, q, discount=0.95).mean > random_value(Relay()) + 0.3
    with pytest.raises(ValueError, match="observation entry 3"):
        b.add_rbf(0, [3], [0], [0.0], [1.0])
    with pytest.raises(ValueError):
        b.add_rbf(5, [0], [0], [0.0], [1.0])


def test_bad_use_raises_clear_errors():
    env = Relay()
    basis = learn.local_basis(env, EDGES)
    with pytest.raises(ValueError, match="discount"):
        learn.q_learning(env, basis=basis)
    with pytest.raises(ValueError, match="observation"):
        learn.q_learning(Relay(discrete=True), basis=basis, discount=0.95)
    with pytest.raises(ValueError, match="action counts"):
        learn.q_learning(Relay(n=4), basis=basis, discount=0.95)
    with pytest.raises(ValueError, match="unknown parameter"):
        learn.q_learning(env, basis=basis, discount=0.95, no_such_field=1)
    with pytest.raises(ValueError, match="edge"):
        learn.local_basis(env, [(0, 0)])
    # A callback's exception reaches the caller as itself.
    with pytest.raises(RuntimeError, match="relay broke down"):
        learn.q_learning(Relay(fail_at=50), basis=basis, discount=0.95)
    with pytest.raises(RuntimeError, match="relay broke down"):
        q = basis.q_function()
        learn.evaluate(Relay(fail_at=10), q, discount=0.95)


def test_one_of_ours_seen_as_a_foreign_env():
    """FireFightingGraph through the adapter (its agents' observations concatenated, not the
    simulator's state): evaluate routes a Q-function over that layout through the adapter."""
    from coordinated_rl.envs import firefighting_v0

    ffg = firefighting_v0.parallel_env(n=5)
    mine = learn.ParallelEnvAdapter(ffg)
    basis = learn.local_basis(mine, edges=[(i, i + 1) for i in range(4)])
    assert basis.state_cards != ffg.sim.state_cards
    q = learn.q_learning(mine, basis=basis, seed=0, episodes_per_agent=50).q
    through = learn.evaluate(mine, q, seed=2)
    assert learn.evaluate(ffg, q, seed=2) == through
    # Measured: -0.89 (the built-in pair basis: -0.79); every weight 0 (action 0 everywhere): -7.1.
    assert through.mean > learn.evaluate(mine, basis.q_function(), seed=2).mean + 3.0


class Reentrant(Relay):
    """A relay whose step calls back into coordinated_rl on itself."""

    def step(self, actions):
        if self._t == 3:
            learn.evaluate(self, learn.local_basis(self, EDGES).q_function(), discount=0.95)
        return super().step(actions)


def test_one_call_at_a_time_per_environment():
    env = Reentrant()
    with pytest.raises(RuntimeError, match="in use"):
        learn.q_learning(env, basis=learn.local_basis(env, EDGES), discount=0.95)
    # Released afterwards.
    q = learn.local_basis(env, EDGES).q_function()
    assert learn.evaluate(Relay(), q, discount=0.95, runs=2).mean < 10


def test_layouts_and_refusals_on_our_environments():
    from coordinated_rl.envs import sysadmin_v0

    env = sysadmin_v0.parallel_env(topology="ring", n=4)
    basis = learn.local_basis(env, [(0, 1), (1, 0), (2, 3)])
    assert basis.num_blocks == learn.local_basis(env, [(0, 1), (2, 3)]).num_blocks
    q = learn.q_learning(env, basis=basis, seed=0, episodes_per_agent=5).q
    assert q.layout == "adapter" and basis.q_function().layout == "adapter"
    assert learn.q_learning(env, seed=0, episodes_per_agent=5).q.layout == "simulator"
    # A Q-function over the adapter's state is evaluated through the adapter.
    assert learn.evaluate(env, q, seed=1) == learn.evaluate(learn.ParallelEnvAdapter(env), q, seed=1)
    with pytest.raises(ValueError, match="differs from the environment's"):
        learn.q_learning(env, basis=basis, discount=0.5)
    with pytest.raises(TypeError, match="Simulator"):
        learn.q_learning(env.sim, basis=basis)
    with pytest.raises(TypeError, match="basis name"):
        learn.q_learning(learn.ParallelEnvAdapter(env), basis="pair")


def test_q_functions_over_real_features_pickle_and_reload(tmp_path):
    import copy
    import pickle

    env = Relay()
    q = learn.q_learning(env, basis=learn.local_basis(env, EDGES), seed=0, discount=0.95, episodes_per_agent=5).q
    state = np.array([0.7, 0.2, 0.9])
    for back in (copy.deepcopy(q), pickle.loads(pickle.dumps(q))):
        assert np.array_equal(back.weights, q.weights)
        assert back.greedy(state) [1] == q.greedy(state)[1]
    q.save(tmp_path / "q.json")
    loaded = type(q).load(tmp_path / "q.json")
    assert loaded.value(state, [1, 0, 1]) == q.value(state, [1, 0, 1])


def test_layout_survives_pickling_and_guards_the_simulator_and_exact_paths():
    import copy
    import pickle

    from coordinated_rl.envs import sysadmin_v0

    env = sysadmin_v0.parallel_env(topology="ring", n=3)
    q = learn.q_learning(env, basis=learn.local_basis(env, [(0, 1)]), seed=0, episodes_per_agent=3).q
    assert copy.deepcopy(q).layout == "adapter" and pickle.loads(pickle.dumps(q)).layout == "adapter"
    builtin = learn.q_learning(env, seed=0, episodes_per_agent=3).q
    assert pickle.loads(pickle.dumps(builtin)).layout == "simulator"
    with pytest.raises(TypeError, match="Simulator"):
        learn.evaluate(env.sim, q)
    with pytest.raises(TypeError, match="exact"):
        learn.exact(env, q)
    assert learn.exact(env, builtin).score is not None
