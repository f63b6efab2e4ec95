"""Max-plus and UAI files from Python: against the exact max pass, numpy brute force and the
format's own example."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import brute_scores, random_graph

from coordinated_rl import CoordinationGraph


@pytest.mark.parametrize("case", range(10))
def test_max_plus_is_exact_on_chains(case):
    rng = np.random.default_rng(100 + case)
    n = int(rng.integers(2, 9))
    cards = [int(c) for c in rng.integers(2, 4, n)]
    scopes = [[i, i + 1] for i in range(n - 1)] + [[i] for i in range(n)]
    tables = [rng.normal(size=[cards[v] for v in s]) for s in scopes]
    g = CoordinationGraph(cards, scopes, tables)
    exact, _ = g.compile().max()
    value, x, iterations, converged = g.max_plus(damping=0.0)
    assert converged and 1 <= iterations <= 200
    assert value == pytest.approx(exact, abs=1e-9)
    assert g.eval(x) == pytest.approx(value, abs=1e-12)


@pytest.mark.parametrize("case", range(10))
def test_max_plus_on_loops_is_a_lower_bound_with_its_exact_value(case):
    rng = np.random.default_rng(200 + case)
    cards, scopes, tables = random_graph(rng, int(rng.integers(3, 6)), int(rng.integers(3, 7)))
    g = CoordinationGraph(cards, scopes, tables)
    _, scores = brute_scores(cards, scopes, tables)
    value, x, _, _ = g.max_plus()
    assert value <= scores.max() + 1e-9
    assert g.eval(x) == pytest.approx(value, abs=1e-12)


def test_max_plus_refuses_bad_options():
    g = CoordinationGraph([2, 2], [[0, 1]], [np.zeros((2, 2))])
    for kw in ({"damping": 1.0}, {"max_iterations": 0}, {"tolerance": float("nan")}):
        with pytest.raises(ValueError, match="MaxPlusOptions"):
            g.max_plus(**kw)


@pytest.mark.parametrize("case", range(10))
def test_uai_round_trip(case):
    rng = np.random.default_rng(300 + case)
    cards, scopes, tables = random_graph(rng, int(rng.integers(1, 6)), int(rng.integers(1, 6)))
    g = CoordinationGraph(cards, scopes, tables)
    back = CoordinationGraph.from_uai(g.to_uai())
    assert back.cards == g.cards and back.scopes == g.scopes
    xs, scores = brute_scores(cards, scopes, tables)
    for x, s in zip(xs, scores):
        assert back.eval(x) == pytest.approx(s, rel=1e-12, abs=1e-12)


def test_uai_reads_the_formats_example():
    # Two variables (cardinalities 2, 3), one function over (x1, x0) with x1 the outer index.
    text = "MARKOV\n2\n2 3\n1\n2 1 0\n\n6\n1 2\n3 4\n5 6\n"
    g = CoordinationGraph.from_uai(text)
    assert g.cards == [2, 3] and g.scopes == [[1, 0]]
    for x1 in range(3):
        for x0 in range(2):
            assert g.eval([x0, x1]) == pytest.approx(np.log(1 + 2 * x1 + x0))
    value, x = g.compile().max()
    assert list(x) == [1, 2] and value == pytest.approx(np.log(6))


@pytest.mark.parametrize(
    "text, needle",
    [
        ("MARKOV\n2\n2 3\n1\n2 1 0\n5\n1 2 3 4 5\n", "line"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n1 -1\n", "line"),
        ("NOT A MODEL", "line"),
    ],
)
def test_uai_malformed_files_name_the_line(text, needle):
    with pytest.raises(ValueError, match=needle):
        CoordinationGraph.from_uai(text)
