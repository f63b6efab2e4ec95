"""The engine from Python against numpy brute force; batched = looped; bad inputs raise."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import brute_scores, log_sum_exp, random_graph

from coordinated_rl import CoordinationGraph

TOL = 1e-9


def compiled(cards, scopes, tables, **kw):
    return CoordinationGraph(cards, scopes, tables).compile(**kw)


def packed(plan, tables):
    """Per-factor tables (declared order) packed into one array."""
    return np.concatenate([np.asarray(t, dtype=np.float64).ravel() for t in tables]) if tables else np.zeros(0)


@pytest.mark.parametrize("case", range(25))
def test_max_ln_z_marginals_match_brute_force(case):
    rng = np.random.default_rng(case)
    cards, scopes, tables = random_graph(rng, int(rng.integers(1, 6)), int(rng.integers(1, 7)))
    plan = compiled(cards, scopes, tables)
    xs, scores = brute_scores(cards, scopes, tables)
    value, x = plan.max()
    assert abs(value - scores.max()) < TOL
    # The returned assignment achieves the maximum (ties allowed).
    assert abs(CoordinationGraph(cards, scopes, tables).eval(x) - value) < TOL
    for beta in (0.5, 1.0, 3.0):
        ln_z = plan.ln_partition(beta)
        assert abs(ln_z - log_sum_exp(beta * scores)) < 1e-8
        ln_z2, var_m, fac_m = plan.marginals(beta)
        assert abs(ln_z2 - ln_z) < 1e-12
        p = np.exp(beta * scores - log_sum_exp(beta * scores))
        for v, c in enumerate(cards):
            ref = np.array([p[xs[:, v] == i].sum() for i in range(c)])
            np.testing.assert_allclose(var_m[v], ref, atol=1e-9)
        for k, s in enumerate(scopes):
            assert fac_m[k].shape == tuple(cards[v] for v in s)
            ref = np.zeros([cards[v] for v in s])
            if s:
                np.add.at(ref, tuple(xs[:, v] for v in s), p)
            else:
                ref = np.array(p.sum())
            np.testing.assert_allclose(fac_m[k], ref, atol=1e-9)


def test_declared_scope_order_is_respected():
    # f over (x1, x0): entry [x1, x0]; f(x1=1, x0=0) = 5 is the unique maximum.
    t = np.zeros((3, 2))
    t[1, 0] = 5.0
    plan = compiled([2, 3], [[1, 0]], [t])
    value, x = plan.max()
    assert value == 5.0 and list(x) == [0, 1]
    np.testing.assert_array_equal(plan.tables(), t.ravel())
    # Refill in declared order, flat or shaped, and the packed read-back is declared order too.
    t2 = np.arange(6.0).reshape(3, 2)
    plan.set_tables([t2.ravel()])
    np.testing.assert_array_equal(plan.tables(), t2.ravel())
    assert list(plan.max()[1]) == [1, 2]


def test_sample_frequencies_match_exact_probabilities():
    rng = np.random.default_rng(7)
    cards, scopes = [2, 3, 2], [[0, 1], [2, 1], [0]]
    tables = [rng.normal(size=[cards[v] for v in s]) for s in scopes]
    plan = compiled(cards, scopes, tables)
    xs, scores = brute_scores(cards, scopes, tables)
    p = np.exp(scores - log_sum_exp(scores))
    n = 20000
    draws = plan.sample(beta=1.0, seed=3, num_samples=n)
    assert draws.shape == (n, 3)
    index = np.ravel_multi_index(draws.T, cards)
    freq = np.bincount(index, minlength=len(p)) / n
    # 5 standard deviations of a binomial frequency.
    assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12)
    # Reproducible from the seed.
    np.testing.assert_array_equal(draws, plan.sample(beta=1.0, seed=3, num_samples=n))
    assert not np.array_equal(draws[:50], plan.sample(beta=1.0, seed=4, num_samples=50))


def test_neg_inf_entries_are_constraints():
    plan = compiled([2, 2], [[0, 1]], [np.array([[0.0, -np.inf], [-np.inf, -np.inf]])])
    value, x = plan.max()
    assert value == 0.0 and list(x) == [0, 0]
    assert abs(plan.ln_partition()) < 1e-12
    assert np.all(plan.sample(seed=1, num_samples=20) == 0)


def test_infeasible_models_raise_in_marginals_as_in_sample():
    dead = [np.full((2, 2), -np.inf)]
    plan = compiled([2, 2], [[0, 1]], dead)
    assert plan.ln_partition() == -np.inf
    with pytest.raises(ValueError, match="infeasible"):
        plan.sample(seed=1)
    with pytest.raises(ValueError, match="infeasible"):
        plan.marginals()
    ok = np.zeros((2, 2))
    with pytest.raises(ValueError, match="instance 1: the model is infeasible"):
        plan.marginals_batch([np.stack([ok, dead[0], ok])])
    ln_z, _, facs = plan.marginals_batch([np.stack([ok, ok])])
    assert np.allclose(ln_z, np.log(4.0)) and np.allclose(facs[0], 0.25)


@pytest.mark.parametrize("case", range(8))
def test_batched_equals_looped(case):
    rng = np.random.default_rng(100 + case)
    cards, scopes, tables = random_graph(rng, int(rng.integers(2, 7)), int(rng.integers(1, 8)))
    plan = compiled(cards, scopes, tables)
    b = int(rng.integers(1, 11))
    batch = [rng.normal(size=(b, *[cards[v] for v in s])) for s in scopes]
    values, assign = plan.max_batch(batch)
    ln_z = plan.ln_partition_batch(batch, beta=0.7)
    ln_z_m, var_m, fac_bm = plan.marginals_batch(batch, beta=0.7)
    samples = plan.sample_batch(batch, beta=0.7, seed=11)
    assert values.shape == (b,) and assign.shape == (b, len(cards)) and samples.shape == (b, len(cards))
    # Packed and flat per-factor inputs give the same results.
    pk = np.stack([packed(plan, [t[i] for t in batch]) for i in range(b)])
    v2, a2 = plan.max_batch(pk)
    np.testing.assert_array_equal(values, v2)
    np.testing.assert_array_equal(assign, a2)
    v3, _ = plan.max_batch([t.reshape(b, -1) for t in batch])
    np.testing.assert_array_equal(values, v3)
    single = compiled(cards, scopes, tables)
    for i in range(b):
        inst = [t[i] for t in batch]
        v, x = single.max(inst)
        assert v == values[i]
        np.testing.assert_array_equal(x, assign[i])
        assert single.ln_partition(0.7) == ln_z[i]
        lz, vm, fm = single.marginals(0.7)
        assert lz == ln_z_m[i]
        for var in range(len(cards)):
            np.testing.assert_array_equal(vm[var], var_m[var][i])
        for k in range(len(scopes)):
            assert fac_bm[k].shape == (b, *fm[k].shape)
            np.testing.assert_array_equal(fm[k], fac_bm[k][i])
    # Instance 0 of a batched sample is the single sample with the same seed.
    single.set_tables([t[0] for t in batch])
    np.testing.assert_array_equal(single.sample(0.7, seed=11)[0], samples[0])
    # Batched calls leave the single-instance tables alone.
    np.testing.assert_array_equal(single.tables(), packed(single, [t[0] for t in batch]))


def test_batched_sample_frequencies():
    cards, scopes = [2, 2], [[0, 1]]
    t = np.array([[0.0, 1.0], [2.0, -1.0]])
    plan = compiled(cards, scopes, [t])
    b = 20000
    draws = plan.sample_batch([np.broadcast_to(t, (b, 2, 2))], beta=1.0, seed=5)
    p = np.exp(t.ravel() - log_sum_exp(t.ravel()))
    freq = np.bincount(draws[:, 0] * 2 + draws[:, 1], minlength=4) / b
    assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / b))


def test_ring_of_1000_batched_max():
    n, b = 1000, 8
    rng = np.random.default_rng(0)
    plan = compiled([2] * n, [[k, (k + 1) % n] for k in range(n)], None)
    assert plan.induced_width == 2 and plan.total_entries == 4 * n
    tables = rng.normal(size=(b, 4 * n))
    values, assign = plan.max_batch(tables)
    for i in range(b):
        t = tables[i].reshape(n, 2, 2)
        # The value of the returned assignment is the returned maximum.
        got = t[np.arange(n), assign[i], np.roll(assign[i], -1)].sum()
        assert abs(got - values[i]) < 1e-8
        # ... and no single flip improves it.
        for k in rng.integers(0, n, size=20):
            y = assign[i].copy()
            y[k] ^= 1
            assert t[np.arange(n), y, np.roll(y, -1)].sum() <= values[i] + 1e-9


def test_integer_and_float32_inputs_are_converted():
    plan = compiled([2, 2], [[0, 1]], [np.array([[1, 2], [3, 4]])])
    assert plan.max()[0] == 4.0
    plan.set_tables([np.array([[1, 9], [3, 4]], dtype=np.float32)])
    assert plan.max()[0] == 9.0
    assert plan.max_batch([np.ones((2, 2, 2), dtype=np.int32)])[0].tolist() == [1.0, 1.0]
    # Non-contiguous views are fine.
    big = np.arange(16.0).reshape(4, 4)
    plan.set_tables([big[::2, ::2]])
    np.testing.assert_array_equal(plan.tables(), [0.0, 2.0, 8.0, 10.0])


class TestBadInputs:
    def setup_method(self):
        self.plan = compiled([2, 3], [[0, 1], [1]], [np.zeros((2, 3)), np.zeros(3)])

    def test_wrong_shapes(self):
        with pytest.raises(ValueError, match="factor 0"):
            self.plan.set_tables([np.zeros((3, 2)), np.zeros(3)])
        with pytest.raises(ValueError, match="2 factors"):
            self.plan.set_tables([np.zeros((2, 3))])
        with pytest.raises(ValueError, match="packed"):
            self.plan.set_tables(np.zeros(8))
        with pytest.raises(ValueError, match="packed"):
            self.plan.max_batch(np.zeros((4, 8)))
        with pytest.raises(ValueError, match="factor 1"):
            self.plan.max_batch([np.zeros((4, 2, 3)), np.zeros((4, 2))])
        with pytest.raises(ValueError, match="batch axis"):
            self.plan.max_batch([np.float64(1.0), np.zeros((2, 3))])

    def test_wrong_dtypes(self):
        with pytest.raises(TypeError, match="complex"):
            self.plan.set_tables([np.zeros((2, 3), dtype=complex), np.zeros(3)])
        with pytest.raises(TypeError, match="dtype"):
            self.plan.set_tables([np.array([["a"] * 3] * 2), np.zeros(3)])
        with pytest.raises(TypeError, match="bool"):
            self.plan.max_batch([np.zeros((1, 2, 3), dtype=bool), np.zeros((1, 3))])

    def test_nan_and_plus_inf_payloads(self):
        before = self.plan.tables().copy()
        bad = np.zeros((2, 3))
        bad[1, 2] = np.nan
        with pytest.raises(ValueError, match="factor 0, entry 5 is NaN"):
            self.plan.set_tables([bad, np.zeros(3)])
        np.testing.assert_array_equal(self.plan.tables(), before)  # unchanged on error
        with pytest.raises(ValueError, match="inf"):
            self.plan.max([np.zeros((2, 3)), np.array([0.0, np.inf, 0.0])])
        batch = np.zeros((3, 9))
        batch[2, 7] = np.nan
        with pytest.raises(ValueError, match="instance 2, factor 1, entry 1"):
            self.plan.max_batch(batch)
        with pytest.raises(ValueError, match="NaN"):
            CoordinationGraph([2], [[0]], [np.array([0.0, np.nan])])

    def test_mismatched_batch_sizes(self):
        with pytest.raises(ValueError, match="mismatched batch sizes"):
            self.plan.max_batch([np.zeros((4, 2, 3)), np.zeros((5, 3))])
        with pytest.raises(ValueError, match="at least one"):
            self.plan.ln_partition_batch(np.zeros((0, 9)))

    def test_bad_graphs_and_options(self):
        with pytest.raises(ValueError, match="variable 5"):
            CoordinationGraph([2, 2], [[0, 5]])
        with pytest.raises(ValueError, match="more than once"):
            CoordinationGraph([2, 2], [[0, 0]])
        with pytest.raises(ValueError, match="cardinality 0"):
            CoordinationGraph([0, 2], [[0, 1]])
        with pytest.raises(ValueError):
            CoordinationGraph([2], [[0]]).compile(heuristic="nope")
        with pytest.raises(ValueError, match="order"):
            CoordinationGraph([2, 2], [[0, 1]]).compile(order=[0, 0])
        with pytest.raises(ValueError, match="beta"):
            self.plan.ln_partition(beta=-1.0)
        with pytest.raises(ValueError, match="beta"):
            self.plan.sample_batch(np.zeros((2, 9)), beta=float("nan"))

    def test_resource_limits(self):
        g = CoordinationGraph([2] * 30, [[i, j] for i in range(30) for j in range(i + 1, 30)])
        with pytest.raises(ValueError):
            g.compile(max_entries=1000)
        small = CoordinationGraph([2, 2], [[0, 1]]).compile(memory_cap_bytes=1024)
        with pytest.raises(MemoryError):
            small.max_batch(np.zeros((100000, 4)))

    def test_sizes_are_checked_before_allocating(self):
        # One variable of 2**40 values, or one factor over 34 binary variables: a MemoryError
        # naming the bytes, not an abort of the interpreter.
        with pytest.raises(MemoryError, match="coordination graph tables"):
            CoordinationGraph([2**40], [[0]])
        with pytest.raises(MemoryError, match="coordination graph tables"):
            CoordinationGraph([2] * 34, [list(range(34))])
        with pytest.raises(MemoryError):
            CoordinationGraph([2, 2], [[0, 1]], memory_cap_bytes=10)
        assert CoordinationGraph([2, 2], [[0, 1]], memory_cap_bytes=10_000).num_factors == 1
        # The plan's workspace is checked against the compile cap: with 100 000 bytes a chain
        # of 169 binary variables compiles, a 13 x 13 grid of them (induced width 13) does not;
        # the grid fits in the default cap.
        n = 13
        chain = CoordinationGraph([2] * (n * n), [[i, i + 1] for i in range(n * n - 1)])
        assert chain.compile(memory_cap_bytes=100_000).max()[0] == 0.0
        grid = [[r * n + c, r * n + c + 1] for r in range(n) for c in range(n - 1)]
        grid += [[r * n + c, (r + 1) * n + c] for r in range(n - 1) for c in range(n)]
        g = CoordinationGraph([2] * (n * n), grid)
        with pytest.raises(MemoryError, match="elimination workspace"):
            g.compile(memory_cap_bytes=100_000)
        assert g.compile().max()[0] == 0.0


def test_batched_calls_release_the_gil():
    import threading

    n = 1000
    plan = compiled([2] * n, [[k, (k + 1) % n] for k in range(n)], None)
    tables = np.random.default_rng(0).normal(size=(512, 4 * n))
    state = {"count": 0, "stop": False}

    def spin():
        while not state["stop"]:
            state["count"] += 1

    thread = threading.Thread(target=spin)
    thread.start()
    try:
        before = state["count"]
        plan.max_batch(tables)
        during = state["count"] - before
    finally:
        state["stop"] = True
        thread.join()
    # With the GIL held for the whole call the other thread could not count at all.
    assert during > 1000
    # One plan used by two threads at once is refused, not raced.
    errors = []

    def use():
        try:
            plan.max_batch(tables)
        except RuntimeError as e:
            errors.append(e)

    threads = [threading.Thread(target=use) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(errors) <= 1


@pytest.mark.parametrize(
    "cards,scopes",
    [([], []), ([2], []), ([], [[]]), ([3], [[0]]), ([2, 2, 2], [[0]]), ([2, 3], [[], [1]])],
)
def test_degenerate_graphs_batched_equals_looped(cards, scopes):
    # No variables, no factors, constants only, isolated variables.
    rng = np.random.default_rng(len(cards) + 10 * len(scopes))
    plan = compiled(cards, scopes, None)
    b = 3
    batch = rng.normal(size=(b, plan.total_entries))
    values, assign = plan.max_batch(batch)
    ln_z = plan.ln_partition_batch(batch)
    ln_z_m, _, _ = plan.marginals_batch(batch)
    assert assign.shape == (b, len(cards)) and plan.sample_batch(batch).shape == (b, len(cards))
    single = compiled(cards, scopes, None)
    for i in range(b):
        v, x = single.max(batch[i])
        assert v == values[i] and list(x) == list(assign[i])
        assert single.ln_partition(1.0) == ln_z[i] == ln_z_m[i]


def test_no_reproducer_aborts_under_a_4_gib_address_space():
    # The reproducers in a child process whose address space is capped at 4 GiB: each
    # must raise MemoryError (an allocation that fails under the cap would abort the child).
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (4 * 2**30, 4 * 2**30))
        from coordinated_rl import CoordinationGraph
        from coordinated_rl.envs import firefighting_v0, sysadmin_v0
        n = 13
        grid = [[r * n + c, r * n + c + 1] for r in range(n) for c in range(n - 1)]
        grid += [[r * n + c, (r + 1) * n + c] for r in range(n - 1) for c in range(n)]
        cases = {
            "huge variable": lambda: CoordinationGraph([2**40], [[0]]),
            "34-variable factor": lambda: CoordinationGraph([2] * 34, [list(range(34))]),
            "plan over its cap": lambda: CoordinationGraph([2] * (n * n), grid).compile(memory_cap_bytes=1000),
            "1e7 firefighters": lambda: firefighting_v0.parallel_env(n=10**7),
            "1e7 machines": lambda: sysadmin_v0.parallel_env(topology="ring", n=10**7),
        }
        for name, make in cases.items():
            try:
                make()
                print(name, "no error")
            except MemoryError:
                print(name, "MemoryError")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 5 and all(line.endswith("MemoryError") for line in lines), out.stdout
