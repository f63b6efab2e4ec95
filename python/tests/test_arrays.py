"""The array API of the environments and the vector env against the dict API."""

from __future__ import annotations

import numpy as np
import pytest

from coordinated_rl.envs import factored_v0, firefighting_v0, sysadmin_v0
from coordinated_rl.envs.vector import ArrayVectorEnv


def ragged():
    """A factored MDP whose agents read different numbers of variables: agent 0's action moves
    x0 and x1, agent 1's only x2."""
    return factored_v0.parallel_env(
        state_cards=[2, 3, 2],
        action_counts=[2, 3],
        transitions=[
            (0, [0], [0], [[0.9, 0.1], [0.2, 0.8], [0.5, 0.5], [0.1, 0.9]]),
            (1, [1], [0], [[0.6, 0.3, 0.1], [0.1, 0.8, 0.1], [0.3, 0.3, 0.4], [0.2, 0.2, 0.6], [0.5, 0.5, 0.0], [0.0, 0.1, 0.9]]),
            (2, [2], [1], [[0.7, 0.3], [0.3, 0.7], [0.5, 0.5], [0.6, 0.4], [0.2, 0.8], [0.9, 0.1]]),
        ],
        rewards=[(0, [0], [], [0.0, 1.0]), (1, [2], [1], [0.0, -0.1, 0.2, 1.0, 0.9, 0.5])],
        uniform_initial=True,
        max_cycles=7,
    )


MAKERS = {
    "sysadmin-ring": lambda: sysadmin_v0.parallel_env(topology="ring", n=7, max_cycles=9),
    "sysadmin-global": lambda: sysadmin_v0.parallel_env(topology="star", n=4, observation="global", max_cycles=9),
    "ffg": lambda: firefighting_v0.parallel_env(n=5, max_cycles=9),
    "factored-ragged": ragged,
}


@pytest.mark.parametrize("name", list(MAKERS))
def test_step_array_is_the_dict_step(name):
    a, b = MAKERS[name](), MAKERS[name]()
    obs_a, _ = a.reset(seed=5)
    obs_b = b.reset_array(seed=5)
    counts = [a.action_space(x).n for x in a.possible_agents]
    assert obs_b.shape[0] == len(a.possible_agents)
    for i, agent in enumerate(a.possible_agents):
        row = obs_b[i][obs_b[i] >= 0] if name == "factored-ragged" else obs_b[i]
        np.testing.assert_array_equal(row, obs_a[agent])
    rng = np.random.default_rng(0)
    while a.agents:
        acts = np.array([rng.integers(c) for c in counts])
        o1, r1, te1, tr1, _ = a.step(dict(zip(a.possible_agents, acts.tolist())))
        o2, r2, te2, tr2 = b.step_array(acts)
        np.testing.assert_array_equal(a.state(), b.state())
        assert o2.dtype == np.int64 and r2.dtype == np.float64 and te2.dtype == tr2.dtype == np.bool_
        for i, agent in enumerate(a.possible_agents):
            row = o2[i][o2[i] >= 0] if name == "factored-ragged" else o2[i]
            np.testing.assert_array_equal(row, o1[agent])
            assert r2[i] == r1[agent] and te2[i] == te1[agent] and tr2[i] == tr1[agent]
    assert not b.agents and tr2.all()
    with pytest.raises(RuntimeError, match="reset"):
        b.step_array(acts)


def test_observations_are_copies():
    env = sysadmin_v0.parallel_env(topology="ring", n=4)
    env.reset(seed=1)
    state = env.state()
    obs = env.observations_array()
    obs[:] = 2
    np.testing.assert_array_equal(env.state(), state)  # the array is a copy
    obs_d, *_ = env.step({a: 0 for a in env.agents})
    before = env.state()
    obs_d["machine_0"][:] = 0
    np.testing.assert_array_equal(env.state(), before)
    assert state.shape == (8,) and obs.shape == (4, 2)


def test_ragged_rows_are_padded_with_minus_one():
    env = ragged()
    obs = env.reset_array(seed=0)
    assert obs.shape == (2, 2)
    assert obs[1, 1] == -1 and (obs[0] >= 0).all()


def test_step_array_refuses_bad_actions():
    env = sysadmin_v0.parallel_env(topology="ring", n=3)
    env.reset(seed=1)
    before = env.state()
    with pytest.raises(TypeError, match="integer array"):
        env.step_array(np.array([0.0, 1.0, 0.0]))
    with pytest.raises(TypeError, match="integer array"):
        env.step_array(np.array([True, False, True]))
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step_array(np.array([0, 1]))
    with pytest.raises(ValueError, match="agent 2 must lie in 0..1, got 5"):
        env.step_array(np.array([0, 1, 5]))
    with pytest.raises(ValueError, match="agent 0 must lie in 0..1, got -1"):
        env.step_array([-1, 0, 0])
    # A refused step changes nothing: the state, the step count and the stream are as before.
    np.testing.assert_array_equal(env.state(), before)
    ref = sysadmin_v0.parallel_env(topology="ring", n=3)
    ref.reset(seed=1)
    o1, r1, *_ = env.step_array(np.array([1, 0, 1], dtype=np.uint8))  # any integer dtype
    o2, r2, *_ = ref.step_array(np.array([1, 0, 1]))
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    with pytest.raises(ValueError, match="machine_1 must lie in 0..1"):
        env.step({"machine_0": 0, "machine_1": np.uint64(2**64 - 1), "machine_2": 0})


def test_vector_env_matches_independent_copies_with_autoreset():
    make = lambda: sysadmin_v0.parallel_env(topology="ring", n=5, max_cycles=4)  # noqa: E731
    vec = ArrayVectorEnv(make, 3)
    singles = [make() for _ in range(3)]
    obs = vec.reset(seed=10)
    assert obs.shape == (3, 5, 2)
    for b, e in enumerate(singles):
        np.testing.assert_array_equal(obs[b], e.reset_array(seed=10 + b))
    rng = np.random.default_rng(1)
    done = [False] * 3
    for t in range(11):
        acts = rng.integers(0, 2, size=(3, 5))
        o, r, te, tr = vec.step(acts)
        assert o.shape == (3, 5, 2) and r.shape == te.shape == tr.shape == (3, 5)
        for b, e in enumerate(singles):
            if done[b]:
                # Next-step autoreset: the first observation, zero rewards, no flags.
                np.testing.assert_array_equal(o[b], e.reset_array())
                assert (r[b] == 0).all() and not te[b].any() and not tr[b].any()
                done[b] = False
                continue
            o1, r1, te1, tr1 = e.step_array(acts[b])
            np.testing.assert_array_equal(o[b], o1)
            np.testing.assert_array_equal(r[b], r1)
            np.testing.assert_array_equal(tr[b], tr1)
            done[b] = bool(tr1.all())
        # max_cycles = 4: every copy ends at steps 4 and 9 (t = 3, 8) and restarts after.
        assert bool(tr.all()) == (t in (3, 8))
    with pytest.raises(ValueError, match=r"shape \(3, 5\)"):
        vec.step(np.zeros((2, 5), dtype=np.int64))
    with pytest.raises(ValueError, match="num_envs"):
        ArrayVectorEnv(make, 0)


def test_step_array_flags_stay_read_only_in_copies():
    import copy
    import pickle

    env = sysadmin_v0.parallel_env(topology="ring", n=3, max_cycles=50)
    env.reset(seed=0)
    for e in (env, copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        e.reset(seed=0)
        _, _, te, tr = e.step_array(np.zeros(3, dtype=np.int64))
        for flags in (te, tr):
            with pytest.raises(ValueError):
                flags[0] = True
            with pytest.raises(ValueError):
                flags.flags.writeable = True
        assert not e.step_array(np.zeros(3, dtype=np.int64))[2].any()


def test_large_unsigned_actions_are_named_with_their_value():
    env = sysadmin_v0.parallel_env(topology="ring", n=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="machine_0 is 9223372036854775808"):
        env.step_array(np.array([2**63, 0, 0], dtype=np.uint64))
    with pytest.raises(ValueError, match="machine_1 is 18446744073709551615"):
        env.step_array(np.array([0, 2**64 - 1, 0], dtype=np.uint64))
    with pytest.raises(TypeError, match="numpy's conversion"):
        env.step_array([2**63, 0, 0])


def test_global_dict_observations_are_separate_copies():
    env = sysadmin_v0.parallel_env(topology="ring", n=4, observation="global")
    obs, _ = env.reset(seed=0)
    a, b = obs["machine_0"], obs["machine_1"]
    assert a.base is None and b.base is None  # not rows of one shared array
    a[:] = 0
    np.testing.assert_array_equal(b, env.state())


def test_vector_env_refuses_a_bad_row_before_stepping_any_copy():
    make = lambda: sysadmin_v0.parallel_env(topology="ring", n=3, max_cycles=10)  # noqa: E731
    vec, ref = ArrayVectorEnv(make, 2), ArrayVectorEnv(make, 2)
    vec.reset(seed=3)
    ref.reset(seed=3)
    with pytest.raises(ValueError, match="copy 1: the action of machine_2 must lie in 0..1, got 9"):
        vec.step([[0, 0, 0], [0, 0, 9]])
    assert [e._steps for e in vec.envs] == [0, 0]
    good = np.array([[1, 0, 1], [0, 1, 0]])
    for (o1, *r1), (o2, *r2) in zip([vec.step(good)], [ref.step(good)]):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1[0], r2[0])
