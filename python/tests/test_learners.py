"""Learners on the built-in environments; Q-function queries against brute force; Q-function
files round-trip between Python and the Rust crate."""

from __future__ import annotations

import itertools
import json
import os
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

from coordinated_rl import QFunction, learn
from coordinated_rl.envs import firefighting_v0, sysadmin_v0

REPO = pathlib.Path(__file__).resolve().parents[2]


def random_policy_value(env, seed=0, runs=20, steps=100):
    """Mean discounted return per agent of the uniform random policy (the protocol's shape)."""
    rng = np.random.default_rng(seed)
    gamma = env.sim.discount
    values = []
    for r in range(runs):
        env.reset(seed=seed * 1000 + r)
        total, disc = 0.0, 1.0
        for _ in range(steps):
            _, rew, *_ = env.step({a: int(rng.integers(2)) for a in env.agents})
            total += disc * sum(rew.values())
            disc *= gamma
        values.append(total / len(env.possible_agents))
    return float(np.mean(values))


def star(n=4):
    return sysadmin_v0.parallel_env(topology="star", n=n, max_cycles=1000)


@pytest.mark.parametrize(
    "learner", ["lspi", "q_learning", "independent_q_learning", "policy_gradient", "lp"]
)
def test_learners_beat_random_on_sysadmin_star(learner):
    env = star(4)
    result = getattr(learn, learner)(env, seed=1) if learner != "lp" else learn.lp(env)
    assert isinstance(result.q, QFunction) and isinstance(result.report, dict)
    ev = learn.evaluate(env, result.q, seed=2)
    assert len(ev.run_values) == 20
    assert ev.mean > random_policy_value(env) + 0.2


@pytest.mark.parametrize("learner", ["lspi", "lp"])
def test_learners_beat_random_on_firefighting(learner):
    env = firefighting_v0.parallel_env(n=3, max_cycles=1000)
    result = learn.lspi(env, seed=1) if learner == "lspi" else learn.lp(env)
    assert learn.evaluate(env, result.q, seed=2).mean > random_policy_value(env) + 0.2


def test_independent_q_learning_reads_only_own_actions():
    env = star(4)
    single = learn.independent_q_learning(env, seed=1, episodes_per_agent=2)
    # The single basis's blocks already read their owner's action only: the same features.
    assert single.q.weights.size == learn.q_learning(env, seed=1, episodes_per_agent=2).q.weights.size
    # SysAdmin's pair backprojections depend on both machines' actions: no restriction exists.
    with pytest.raises(ValueError, match="only indicator blocks"):
        learn.independent_q_learning(env, basis="pair", seed=1)
    with pytest.raises(ValueError, match="QLearningConfig.credit"):
        learn.independent_q_learning(env, seed=1, credit="team")


def test_q_learning_on_firefighting_uses_the_basis_asked_for():
    env = firefighting_v0.parallel_env(n=3)
    single = learn.q_learning(env, basis="single", seed=1, episodes_per_agent=2)
    pair = learn.q_learning(env, basis="pair", seed=1, episodes_per_agent=2)
    # The pair basis adds the DBN-coupled pairs' indicators (it was silently the single one).
    assert pair.q.weights.size > single.q.weights.size


def test_learners_are_reproducible_and_take_rust_config_fields():
    env = star(3)
    a = learn.lspi(env, seed=5)
    b = learn.lspi(env, seed=5)
    np.testing.assert_array_equal(a.q.weights, b.q.weights)
    assert not np.array_equal(a.q.weights, learn.lspi(env, seed=6).q.weights)
    short = learn.lspi(env, seed=5, max_iterations=1)
    assert len(short.report["iterations"]) == 1
    with pytest.raises(ValueError, match="unknown parameter"):
        learn.lspi(env, max_iteration=1)
    with pytest.raises(ValueError):
        learn.lspi(env, basis="triple")
    with pytest.raises(TypeError):
        learn.lspi(object())


def test_lspi_rounds_collects_its_samples_in_rounds():
    env = star(3)
    a = learn.lspi_rounds(env, seed=5, rounds=3)
    b = learn.lspi_rounds(env, seed=5, rounds=3)
    np.testing.assert_array_equal(a.q.weights, b.q.weights)
    report = a.report
    assert len(report["reports"]) == 3
    # 40·n = 120 episodes of 15 steps: half random, then two rounds of 30.
    assert report["round_samples"] == [900, 450, 450]
    assert report["samples"] == 1800
    # One round is LSPI on the spec's random samples, bit for bit.
    one = learn.lspi_rounds(env, seed=5, rounds=1)
    np.testing.assert_array_equal(one.q.weights, learn.lspi(env, seed=5).q.weights)
    # LSPI fields pass through; the rounds' own fields are checked.
    short = learn.lspi_rounds(env, seed=5, rounds=2, max_iterations=1)
    assert all(len(r["iterations"]) == 1 for r in short.report["reports"])
    with pytest.raises(ValueError, match="LspiRounds.rounds"):
        learn.lspi_rounds(env, rounds=0)
    with pytest.raises(ValueError, match="LspiRounds.exploration"):
        learn.lspi_rounds(env, exploration=1.5)
    with pytest.raises(ValueError, match="random_share"):
        learn.lspi_rounds(env, random_share=0.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        learn.lspi_rounds(env, max_iteration=1)
    with pytest.raises(ValueError, match="leave a round empty"):
        learn.lspi_rounds(env, rounds=200)
    with pytest.raises(ValueError, match="LspiRounds.exploration"):
        learn.lspi_rounds(env, exploration=float("nan"))
    with pytest.raises(TypeError, match="rounds"):
        learn.lspi_rounds(env, rounds=True)
    with pytest.raises(TypeError, match="exploration"):
        learn.lspi_rounds(env, exploration="0.1")


def all_states(n):
    """Every SysAdmin state of n machines (status, load interleaved)."""
    return [list(s) for s in itertools.product(range(3), repeat=2 * n)]


def test_greedy_and_softmax_match_brute_force():
    env = star(3)
    q = learn.lspi(env, seed=3).q
    actions = [list(a) for a in itertools.product(range(2), repeat=3)]
    rng = np.random.default_rng(0)
    states = [all_states(3)[i] for i in rng.choice(3**6, size=40, replace=False)]
    for s in states:
        values = np.array([q.value(s, a) for a in actions])
        a, v = q.greedy(s)
        assert abs(v - values.max()) < 1e-9
        assert abs(q.value(s, a) - v) < 1e-9
        beta = 2.0
        m = beta * values
        assert abs(q.ln_partition(s, beta) - (m.max() + np.log(np.exp(m - m.max()).sum()))) < 1e-9
    s = states[0]
    values = np.array([q.value(s, a) for a in actions])
    p = np.exp(values - values.max())
    p /= p.sum()
    n = 4000
    draws = [tuple(q.softmax_sample(s, 1.0, seed)) for seed in range(n)]
    freq = np.array([draws.count(tuple(a)) for a in actions]) / n
    assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12)
    np.testing.assert_array_equal(q.softmax_sample(s, 1.0, 9), q.softmax_sample(s, 1.0, 9))
    with pytest.raises(ValueError):
        q.greedy([0, 0])
    with pytest.raises(ValueError):
        q.greedy([5] * 6)
    with pytest.raises(ValueError, match="beta"):
        q.softmax_sample(s, -1.0, 0)


def test_save_load_round_trip_in_python(tmp_path):
    env = firefighting_v0.parallel_env(n=3)
    q = learn.lspi(env, seed=1).q
    path = tmp_path / "q.json"
    q.save(path)
    assert not (tmp_path / "q.json.tmp").exists()
    back = QFunction.load(path)
    np.testing.assert_array_equal(back.weights, q.weights)
    for s in itertools.product(range(3), repeat=4):
        assert list(back.greedy(s)[0]) == list(q.greedy(s)[0])
    assert json.loads(q.to_json())["format_version"] >= 1
    with pytest.raises(ValueError):
        QFunction.from_json('{"format_version": 1}')
    with pytest.raises(OSError):
        QFunction.load(tmp_path / "missing.json")


def pycheck_binary() -> str:
    """The Rust companion `crl-pycheck` (python/rust-check): $CRL_PYCHECK, else built here."""
    path = os.environ.get("CRL_PYCHECK")
    if path:
        return path
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.skip("no CRL_PYCHECK and no cargo to build the Rust companion")
    subprocess.run([cargo, "build", "--release", "-q", "-p", "coordinated-rl-pycheck"], cwd=REPO, check=True)
    meta = subprocess.run(
        [cargo, "metadata", "--format-version", "1", "--no-deps"], cwd=REPO, check=True, capture_output=True, text=True
    )
    return str(pathlib.Path(json.loads(meta.stdout)["target_directory"]) / "release" / "crl-pycheck")


def star4_probe_states():
    """The states `crl-pycheck qfile-greedy` prints (statuses over base 3, loads idle)."""
    out = []
    for code in range(81):
        s, c = [0] * 8, code
        for m in range(4):
            s[2 * m] = c % 3
            c //= 3
        out.append(s)
    return out


def rust_greedy(binary, path):
    out = subprocess.run([binary, "qfile-greedy", str(path)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def test_qfunction_files_round_trip_between_python_and_rust(tmp_path):
    binary = pycheck_binary()
    # Rust writes, Python reads: same weights, same greedy actions and values.
    rust_file = tmp_path / "rust.json"
    subprocess.run([binary, "qfile-write", str(rust_file)], check=True)
    q = QFunction.load(rust_file)
    rust = rust_greedy(binary, rust_file)
    np.testing.assert_array_equal(q.weights, rust["weights"])
    for s, g in zip(star4_probe_states(), rust["greedy"]):
        assert g["state"] == s
        a, v = q.greedy(s)
        assert list(a) == g["action"] and v == g["value"]
    # Python trains and writes, Rust reads: the same greedy policy.
    trained = learn.lspi(star(4), seed=4).q
    py_file = tmp_path / "python.json"
    trained.save(py_file)
    rust = rust_greedy(binary, py_file)
    np.testing.assert_array_equal(trained.weights, rust["weights"])
    for s, g in zip(star4_probe_states(), rust["greedy"]):
        a, v = trained.greedy(s)
        assert list(a) == g["action"] and v == g["value"]
    # And Python re-saves a Rust file byte-identically.
    q.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == rust_file.read_text()


def test_learners_take_the_environment_discount():
    # One source for the discount: the configs default to the environment's.
    env = sysadmin_v0.parallel_env(topology="ring", n=3, discount=0.8)
    for learner in (learn.lspi, learn.q_learning, learn.policy_gradient, learn.lp):
        q = learner(env).q
        assert learn.evaluate(env, q).mean > 0
    with pytest.raises(ValueError, match="discount"):
        learn.lspi(env, discount=0.95)


@pytest.mark.parametrize("scheme", ["dr", "dvf"])
def test_distributed_baselines_from_python(scheme):
    from coordinated_rl import LocalPolicy

    env = sysadmin_v0.parallel_env(topology="star", n=4)
    policy, report = getattr(learn, scheme)(env, seed=1, episodes_per_agent=20)
    assert isinstance(policy, LocalPolicy) and policy.num_agents == 4
    assert report["scheme"] and report["steps"] == 20 * 4 * 100
    assert len(report["episode_returns"]) == 80
    again, _ = getattr(learn, scheme)(env, seed=1, episodes_per_agent=20)
    value = learn.evaluate(env, policy, seed=2)
    assert value == learn.evaluate(env, again, seed=2)
    # The protocol's value against a rollout of policy.act from Python (other random streams).
    returns = []
    for k in range(40):
        env.reset(seed=500 + k)
        ret, g = 0.0, 1.0
        for _ in range(100):
            a = policy.act(env.state())
            _, rew, _, _, _ = env.step({ag: int(a[i]) for i, ag in enumerate(env.possible_agents)})
            ret += g * sum(rew.values())
            g *= env.sim.discount
        returns.append(ret / 4)
    se = np.hypot(value.std_error, np.std(returns) / np.sqrt(len(returns)))
    assert abs(value.mean - np.mean(returns)) < 4 * se + 1e-9
    # Measured (seed 1): DR 4.19, DVF 4.25 per agent; random 1.94; LSPI pair 4.25.
    assert value.mean > random_policy_value(env) + 1.5
    with pytest.raises(ValueError, match="unknown parameter"):
        getattr(learn, scheme)(env, no_such_field=1)
    with pytest.raises(TypeError, match="QFunction or a LocalPolicy"):
        learn.evaluate(env, report)
