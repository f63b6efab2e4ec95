"""A factored MDP given as tables: the simulator follows the tables, the PettingZoo API holds,
and every learner runs on it (the same entry points as the built-in environments)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test
from test_learners import random_policy_value

from coordinated_rl import learn
from coordinated_rl.envs import factored_v0

P_BREAK, P_SPREAD = 0.1, 0.4


def repair_chain(n: int, **kw):
    """n machines in a chain, each ok (0) or broken (1); agent i works (0) or repairs (1).
    A working machine breaks w.p. 0.1 + 0.4·[its left neighbour is broken]; a broken one stays
    broken until repaired; a repair fixes it. Agent i earns 1 when its machine is ok and it works."""
    transitions = []
    for i in range(n):
        parents = [i - 1, i] if i > 0 else [i]
        probs = []
        for values in itertools.product(range(2), repeat=len(parents)):
            left = values[0] if i > 0 else 0
            own = values[-1]
            for a in range(2):
                if a == 1:
                    probs.append([1.0, 0.0])
                elif own == 1:
                    probs.append([0.0, 1.0])
                else:
                    p = P_BREAK + P_SPREAD * left
                    probs.append([1.0 - p, p])
        transitions.append((i, parents, [i], np.array(probs)))
    rewards = [(i, [i], [i], np.array([[1.0, 0.0], [0.0, 0.0]])) for i in range(n)]
    return factored_v0.parallel_env([2] * n, [2] * n, transitions, rewards, **kw)


def test_parallel_api():
    parallel_api_test(repair_chain(4), num_cycles=300)
    parallel_api_test(repair_chain(3, observation="global", uniform_initial=True), num_cycles=100)


def test_simulator_follows_the_tables():
    env = repair_chain(2, initial_state=[1, 0], max_cycles=10**6)
    count, trials = 0, 4000
    for t in range(trials):
        env.reset(seed=t)
        _, rew, *_ = env.step({"agent_0": 0, "agent_1": 0})
        assert rew == {"agent_0": 0.0, "agent_1": 1.0}
        s = env.state()
        assert s[0] == 1  # broken stays broken
        count += s[1]
    p = P_BREAK + P_SPREAD
    assert abs(count / trials - p) < 5 * np.sqrt(p * (1 - p) / trials)


@pytest.mark.parametrize("learner", ["lspi", "q_learning", "policy_gradient", "lp"])
def test_learners_on_a_model_given_as_tables(learner):
    env = repair_chain(4, max_cycles=10**6, discount=0.9)
    result = getattr(learn, learner)(env, basis="single") if learner == "lp" else getattr(learn, learner)(env, seed=2)
    ev = learn.evaluate(env, result.q, seed=3)
    assert ev.mean > random_policy_value(env) + 0.5
    # The greedy policy repairs a broken machine and keeps an ok one working.
    a, _ = result.q.greedy([1, 0, 0, 1])
    assert list(a) == [1, 0, 0, 1]


def test_bad_models_raise():
    with pytest.raises(ValueError):
        factored_v0.parallel_env([2], [2], [(0, [0], [0], np.full((4, 2), 0.7))], [])
    with pytest.raises(ValueError):
        factored_v0.parallel_env([2], [2], [(0, [5], [0], np.full((4, 2), 0.5))], [])
    with pytest.raises(ValueError):
        factored_v0.parallel_env([2], [2], [], [])
    with pytest.raises(TypeError):
        factored_v0.parallel_env([2], [2], [(0, [0], [0], np.full((4, 2), "x"))], [])


def _flat_model(n):
    """The repair chain's flat transition tensor P[x, a, x'] and team reward R[x, a] (states and
    joint actions as tuples in itertools.product order, agent / machine 0 first), by numpy."""
    states = list(itertools.product(range(2), repeat=n))
    actions = list(itertools.product(range(2), repeat=n))
    P = np.zeros((len(states), len(actions), len(states)))
    R = np.zeros((len(states), len(actions)))
    for si, x in enumerate(states):
        for ai, a in enumerate(actions):
            R[si, ai] = sum(1.0 for i in range(n) if x[i] == 0 and a[i] == 0)
            for ti, y in enumerate(states):
                p = 1.0
                for i in range(n):
                    if a[i] == 1:
                        q = 1.0 if y[i] == 0 else 0.0
                    elif x[i] == 1:
                        q = 1.0 if y[i] == 1 else 0.0
                    else:
                        b = P_BREAK + P_SPREAD * (x[i - 1] if i > 0 else 0)
                        q = b if y[i] == 1 else 1.0 - b
                    p *= q
                P[si, ai, ti] = p
    return states, actions, P, R


def test_exact_values_match_numpy_value_iteration():
    n = 3
    env = repair_chain(n, initial_state=[0] * n)
    gamma = env.sim.discount
    states, actions, P, R = _flat_model(n)
    V = np.zeros(len(states))
    for _ in range(3000):
        V = (R + gamma * P @ V).max(axis=1)
    x0 = states.index((0,) * n)
    P_rand, R_rand = P.mean(axis=1), R.mean(axis=1)
    V_rand = np.linalg.solve(np.eye(len(states)) - gamma * P_rand, R_rand)
    q = learn.lspi(env, basis="pair", seed=0).q
    pi = [actions.index(tuple(int(v) for v in q.greedy(list(x))[0])) for x in states]
    P_pi = P[np.arange(len(states)), pi]
    R_pi = R[np.arange(len(states)), pi]
    V_pi = np.linalg.solve(np.eye(len(states)) - gamma * P_pi, R_pi)
    r = learn.exact(env, q)
    assert r.optimal == pytest.approx(V[x0], rel=1e-6)
    assert r.random == pytest.approx(V_rand[x0], rel=1e-6)
    assert r.value == pytest.approx(V_pi[x0], rel=1e-6)
    assert r.score == pytest.approx((V_pi[x0] - V_rand[x0]) / (V[x0] - V_rand[x0]), rel=1e-5)
    assert learn.exact(env).value is None
    with pytest.raises(ValueError, match="ExactConfig"):
        learn.exact(env, no_such_field=1)


def test_exact_refuses_large_models_before_allocating():
    from coordinated_rl.envs import sysadmin_v0

    with pytest.raises((ValueError, MemoryError)):
        learn.exact(sysadmin_v0.parallel_env(topology="ring", n=40))
