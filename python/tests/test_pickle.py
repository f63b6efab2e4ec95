"""Pickling and deep copies of environments, plans and Q-functions; one object per thread."""

from __future__ import annotations

import copy
import multiprocessing
import pickle
import threading

import numpy as np
import pytest

from coordinated_rl import CoordinationGraph, QFunction, Simulator, learn
from coordinated_rl.envs import factored_v0, firefighting_v0, sysadmin_v0


def random_actions(env, rng):
    return {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}


def trajectory(env, seed, steps=25):
    """States and rewards of `steps` steps under actions drawn from `seed`."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        _, rew, *_ = env.step(random_actions(env, rng))
        out.append((env.state().tolist(), sorted(rew.items())))
    return out


ENVS = [
    lambda: sysadmin_v0.parallel_env(topology="ring", n=6),
    lambda: sysadmin_v0.parallel_env(topology="ring-of-rings", rings=2, p_fail_base=0.1),
    lambda: firefighting_v0.parallel_env(n=4, fire_levels=4),
    lambda: factored_v0.parallel_env(
        state_cards=[2, 2],
        action_counts=[2, 2],
        transitions=[
            (0, [0], [0], [[0.9, 0.1], [0.2, 0.8], [0.5, 0.5], [0.1, 0.9]]),
            (1, [1], [1], [[0.7, 0.3], [0.3, 0.7], [0.6, 0.4], [0.2, 0.8]]),
        ],
        rewards=[(0, [0], [], [0.0, 1.0]), (1, [1], [1], [0.0, -0.1, 1.0, 0.9])],
        uniform_initial=True,
    ),
]


@pytest.mark.parametrize("make", ENVS)
@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_env_continues_exactly_as_the_original(make, how):
    env = make()
    env.reset(seed=3)
    trajectory(env, seed=1, steps=7)  # mid-episode: the generator has moved
    dup = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    assert dup is not env
    np.testing.assert_array_equal(dup.state(), env.state())
    assert dup.agents == env.agents
    assert trajectory(dup, seed=2) == trajectory(env, seed=2)
    # And they are independent: stepping one leaves the other where it was.
    before = dup.state().copy()
    trajectory(env, seed=5, steps=3)
    np.testing.assert_array_equal(dup.state(), before)


def test_simulator_pickle_round_trip_keeps_stream_and_state():
    sim = Simulator.sysadmin(topology="star", n=5)
    sim.reset(seed=11)
    sim.step([1, 0, 0, 1, 0])
    dup = pickle.loads(pickle.dumps(sim))
    assert dup.state == sim.state and dup.kind == "sysadmin"
    for _ in range(20):
        assert dup.step([0, 1, 0, 0, 1]) == sim.step([0, 1, 0, 0, 1])


def test_a_corrupt_pickled_simulator_is_a_value_error():
    from coordinated_rl import _core

    with pytest.raises(ValueError, match="pickled Simulator"):
        _core._restore_simulator('{"env": {"sysadmin": 3}}')
    sim = Simulator.firefighting(n=3)
    reduce_fn, (state,) = sim.__reduce__()
    bad = state.replace('"state":[', '"state":[0,')
    with pytest.raises(
        ValueError, match="pickled Simulator: number of values of state: expected 4, got 5"
    ):
        reduce_fn(bad)
    import json

    saved = json.loads(state)
    saved["state"][2] = 99
    with pytest.raises(
        ValueError, match=r"pickled Simulator: state: entry 2 is 99, outside its domain 0\.\.3"
    ):
        reduce_fn(json.dumps(saved))
    saved = json.loads(state)
    saved["rng"]["s"] = [0, 0, 0, 0]
    with pytest.raises(ValueError, match="pickled Simulator: its generator state is all zeros"):
        reduce_fn(json.dumps(saved))


def test_plan_pickle_round_trip_keeps_tables_order_and_caps():
    rng = np.random.default_rng(0)
    n = 12
    scopes = [[k, (k + 1) % n] for k in range(n)] + [[0, 6], [3, 9]]
    g = CoordinationGraph([3] * n, scopes, [rng.normal(size=(3, 3)) for _ in scopes])
    plan = g.compile(heuristic="min-degree", memory_cap_bytes=10**8)
    # Tables changed after compiling travel with the plan.
    new = rng.normal(size=plan.total_entries)
    plan.set_tables(new)
    for dup in (copy.deepcopy(plan), pickle.loads(pickle.dumps(plan))):
        assert dup.order == plan.order
        np.testing.assert_array_equal(dup.tables(), plan.tables())
        assert dup.max()[0] == plan.max()[0]
        np.testing.assert_array_equal(dup.max()[1], plan.max()[1])
        assert dup.ln_partition(0.7) == plan.ln_partition(0.7)
        np.testing.assert_array_equal(dup.sample(seed=4, num_samples=5), plan.sample(seed=4, num_samples=5))
        batch = rng.normal(size=(9, plan.total_entries))
        np.testing.assert_array_equal(dup.max_batch(batch)[0], plan.max_batch(batch)[0])
    # The memory cap travels too: a copy refuses what the original refuses.
    small = g.compile(memory_cap_bytes=200_000)
    with pytest.raises(MemoryError):
        small.max_batch(np.zeros((10_000, small.total_entries)))
    with pytest.raises(MemoryError):
        copy.deepcopy(small).max_batch(np.zeros((10_000, small.total_entries)))


def test_qfunction_pickle_round_trip():
    env = sysadmin_v0.parallel_env(topology="star", n=4)
    q = learn.lspi(env, seed=1).q
    dup = pickle.loads(pickle.dumps(q))
    assert isinstance(dup, QFunction)
    np.testing.assert_array_equal(dup.weights, q.weights)
    assert dup.to_json() == q.to_json()
    env.reset(seed=0)
    state = env.state()
    (a1, v1), (a2, v2) = dup.greedy(state), q.greedy(state)
    np.testing.assert_array_equal(a1, a2)
    assert v1 == v2
    np.testing.assert_array_equal(dup.softmax_sample(state, 2.0, 5), q.softmax_sample(state, 2.0, 5))
    np.testing.assert_array_equal(copy.deepcopy(q).weights, q.weights)


def _rollout_return(env):
    """Sum of rewards of 20 steps of a pickled env under fixed actions (a worker process)."""
    total = 0.0
    for _ in range(20):
        _, rew, *_ = env.step({a: 0 for a in env.agents})
        total += sum(rew.values())
    return total


def test_envs_cross_process_boundaries():
    env = sysadmin_v0.parallel_env(topology="ring", n=5)
    env.reset(seed=7)
    expected = _rollout_return(copy.deepcopy(env))
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        got = pool.map(_rollout_return, [env, env])
    assert got == [expected, expected]


def test_a_plan_busy_in_another_thread_says_so():
    n = 1000
    plan = CoordinationGraph([2] * n, [[k, (k + 1) % n] for k in range(n)]).compile()
    tables = np.random.default_rng(0).normal(size=(2048, 4 * n))
    errors = []
    # Try while another thread's batched call (GIL released) is running; the other call may
    # finish before this thread gets in, so try a few times.
    for _ in range(20):
        t = threading.Thread(target=plan.max_batch, args=(tables,))
        t.start()
        while t.is_alive() and not errors:
            try:
                plan.num_vars  # a read
                plan.max()  # a query
            except RuntimeError as e:
                errors.append(str(e))
        t.join()
        if errors:
            break
    assert errors, "never met the other thread's call"
    assert "this EliminationPlan is in use: a call on it is still running" in errors[0]
    assert "copy.deepcopy(plan)" in errors[0]
    assert "Already borrowed" not in errors[0]
    # Once the other call is done the plan answers again.
    assert plan.max()[0] == plan.max()[0]


def test_training_and_evaluating_do_not_hold_the_environment():
    # The learners and the evaluation copy the model and the Q-function before they release
    # the GIL, so the same objects stay usable from another thread meanwhile.
    env = sysadmin_v0.parallel_env(topology="star", n=6)
    q = learn.lspi(env, seed=0).q
    mine = copy.deepcopy(q)  # this thread's own Q-function
    env.reset(seed=0)
    errors, done = [], threading.Event()

    def train():
        try:
            learn.policy_gradient(env, seed=1)
            learn.evaluate(env, q, seed=2, runs=400)
        except Exception as e:  # noqa: BLE001 - reported by the main thread
            errors.append(f"worker: {e}")
        finally:
            done.set()

    t = threading.Thread(target=train)
    t.start()
    steps = 0
    while not done.is_set():
        try:
            env.step({a: 0 for a in env.agents}) if env.agents else env.reset(seed=0)
            mine.greedy(env.state())
            # A write to the very Q-function the worker evaluates: refused if the evaluation
            # held it (a GIL-holding call, so it cannot overlap the worker's brief borrow).
            q.set_weights(q.weights)
            steps += 1
        except RuntimeError as e:
            errors.append(str(e))
            break
    t.join()
    assert not errors and steps > 0
