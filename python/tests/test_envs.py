"""SysAdmin and FireFightingGraph as PettingZoo ParallelEnvs."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from coordinated_rl.envs import firefighting_v0, sysadmin_v0

SYSADMIN_CASES = [
    dict(topology="star", n=10),
    dict(topology="chain", n=4),
    dict(topology="ring", n=5, p_fail_base=0.1, p_dead_bonus=0.5),
    dict(topology="ring-of-rings", rings=2),
    dict(topology="star_and_ring", n=6, success_reward=2.0, discount=0.9),
    dict(topology="custom", n=None, parents=[[], [0], [0, 1]]),
    dict(topology="star", n=3, observation="global"),
]


@pytest.mark.parametrize("kwargs", SYSADMIN_CASES)
def test_sysadmin_parallel_api(kwargs):
    parallel_api_test(sysadmin_v0.parallel_env(**kwargs), num_cycles=300)


@pytest.mark.parametrize("kwargs", [dict(n=5), dict(n=2, fire_levels=4), dict(n=3, observation="global")])
def test_firefighting_parallel_api(kwargs):
    parallel_api_test(firefighting_v0.parallel_env(**kwargs), num_cycles=300)


@pytest.mark.parametrize(
    "make",
    [
        lambda: sysadmin_v0.parallel_env(topology="ring", n=5),
        lambda: sysadmin_v0.parallel_env(topology="star", n=4, observation="global"),
        lambda: firefighting_v0.parallel_env(n=4),
    ],
)
def test_parallel_seed_test(make):
    parallel_seed_test(make, num_cycles=50)


def rollout(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [env.state()]
    total = 0.0
    for _ in range(steps):
        acts = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        total += sum(rew.values())
        out.append(env.state())
    return np.array(out), total


def test_reproducible_from_seed():
    for make in (lambda: sysadmin_v0.parallel_env(topology="ring", n=6), lambda: firefighting_v0.parallel_env(n=4)):
        a, ra = rollout(make(), 3)
        b, rb = rollout(make(), 3)
        c, _ = rollout(make(), 4)
        np.testing.assert_array_equal(a, b)
        assert ra == rb
        assert not np.array_equal(a, c)


def test_spaces_state_and_truncation():
    env = sysadmin_v0.parallel_env(topology="star", n=4, max_cycles=5)
    obs, infos = env.reset(seed=0)
    assert env.agents == [f"machine_{i}" for i in range(4)]
    assert env.state().shape == (8,)
    assert env.state_space.contains(env.state())
    # The initial SysAdmin state: every machine (Good, Success).
    np.testing.assert_array_equal(env.state(), [0, 2] * 4)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.action_space("machine_0").n == 2
    for t in range(5):
        obs, rew, term, trunc, info = env.step({a: 0 for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 4)
    assert env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})
    ffg = firefighting_v0.parallel_env(n=3, fire_levels=4)
    ffg.reset(seed=1)
    assert ffg.state().shape == (4,) and ffg.state().max() < 4
    assert list(ffg.observation_space("firefighter_2").nvec) == [4, 4]
    assert ffg.params == {"fire_levels": 4, "discount": 0.95, "memory_cap": ffg.params["memory_cap"]}


def test_rewards_follow_the_model():
    # SysAdmin: a machine pays success_reward exactly when its load is "success" (2).
    env = sysadmin_v0.parallel_env(topology="chain", n=3, success_reward=2.5, observation="global")
    env.reset(seed=5)
    for _ in range(50):
        before = env.state()
        _, rew, *_ = env.step({a: 0 for a in env.agents})
        for i in range(3):
            assert rew[f"machine_{i}"] == (2.5 if before[2 * i + 1] == 2 else 0.0)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="unknown parameter"):
        sysadmin_v0.parallel_env(topology="star", n=3, p_fial_base=0.1)
    with pytest.raises(ValueError, match="unknown topology"):
        sysadmin_v0.parallel_env(topology="torus", n=3)
    with pytest.raises(ValueError, match="rings"):
        sysadmin_v0.parallel_env(topology="ring-of-rings")
    with pytest.raises(ValueError):
        sysadmin_v0.parallel_env(topology="star", n=3, p_fail_base=1.5)
    with pytest.raises(ValueError):
        firefighting_v0.parallel_env(n=3, fire_levels=1)
    with pytest.raises(ValueError, match="render_mode"):
        firefighting_v0.parallel_env(n=3, render_mode="human")
    env = sysadmin_v0.parallel_env(topology="star", n=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"machine_0": 0})
    with pytest.raises(ValueError):
        env.step({a: 5 for a in env.agents})


def test_parameters_are_checked_numbers():
    with pytest.raises(TypeError, match="topology"):
        sysadmin_v0.parallel_env(topology=None, n=3)
    for bad in (float("nan"), float("inf"), np.float64("-inf")):
        with pytest.raises(ValueError, match="p_fail_base must be finite"):
            sysadmin_v0.parallel_env(topology="star", n=3, p_fail_base=bad)
    for bad in ("0.1", True, None, [0.1]):
        with pytest.raises(TypeError, match="p_fail_base must be a number"):
            sysadmin_v0.parallel_env(topology="star", n=3, p_fail_base=bad)
    with pytest.raises(TypeError, match="fire_levels must be a number"):
        firefighting_v0.parallel_env(n=3, fire_levels="3")
    # numpy scalars (and 0-d arrays) are numbers: the same parameters as Python's.
    a = sysadmin_v0.parallel_env(topology="star", n=3, p_fail_base=np.float32(0.25), discount=np.array(0.9))
    b = sysadmin_v0.parallel_env(topology="star", n=3, p_fail_base=float(np.float32(0.25)), discount=0.9)
    assert a.params == b.params
    assert a.params["p_fail_base"] == 0.25 and a.params["discount"] == 0.9
    assert firefighting_v0.parallel_env(n=3, fire_levels=np.int64(4)).params["fire_levels"] == 4


def test_sizes_are_checked_before_building():
    # Refused by the check that runs before the simulator is built (it answered after more
    # than 60 s before; 10^6 agents took 1.5 GB).
    with pytest.raises(MemoryError, match="10000000 agents: its per-agent names and spaces"):
        firefighting_v0.parallel_env(n=10**7)
    with pytest.raises(MemoryError, match="memory_cap"):
        firefighting_v0.parallel_env(n=100, memory_cap=50_000)
    assert len(firefighting_v0.parallel_env(n=100, memory_cap=200_000).possible_agents) == 100
    for bad in (3.0, "3", True):
        with pytest.raises(TypeError, match="number of agents"):
            firefighting_v0.parallel_env(n=bad)


def test_actions_are_strict_integers():
    env = sysadmin_v0.parallel_env(topology="ring", n=3)
    env.reset(seed=1)
    for bad in (0.5, 1.7, 1.0, "1", True, np.bool_(True), np.float64(1.0), None, [1]):
        with pytest.raises(TypeError, match="machine_0"):
            env.step({"machine_0": bad, "machine_1": 0, "machine_2": 0})
    with pytest.raises(TypeError, match="machine_1"):
        env.step({"machine_0": 0, "machine_1": np.array(True), "machine_2": 0})
    for bad in (2, -1, np.int64(7), 2**70):
        with pytest.raises(ValueError, match="machine_2 must lie in 0..1"):
            env.step({"machine_0": 0, "machine_1": 0, "machine_2": bad})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"machine_0": 0, "machine_1": 0, "machine_2": 0, "machine_9": 1})
    # Python ints, numpy integer scalars and 0-d integer arrays are actions; the same step as
    # with plain ints from the same seed.
    a = sysadmin_v0.parallel_env(topology="ring", n=3)
    b = sysadmin_v0.parallel_env(topology="ring", n=3)
    a.reset(seed=4)
    b.reset(seed=4)
    import enum

    class Act(enum.IntEnum):
        NOOP = 0
        REBOOT = 1

    got = a.step({"machine_0": np.int64(1), "machine_1": Act.NOOP, "machine_2": np.array(1)})
    want = b.step({"machine_0": 1, "machine_1": 0, "machine_2": 1})
    for x, y in zip(got[:2], want[:2]):
        assert x.keys() == y.keys()
        for k in x:
            assert np.array_equal(x[k], y[k])
