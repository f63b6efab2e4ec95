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
