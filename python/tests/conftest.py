"""Shared helpers: brute-force references over every joint assignment."""

from __future__ import annotations

import itertools

import numpy as np
import pytest


def brute_scores(cards, scopes, tables):
    """Σ_k f_k(x) for every joint assignment x (row-major over the variables, last fastest)."""
    xs = np.array(list(itertools.product(*[range(c) for c in cards])), dtype=np.int64).reshape(-1, len(cards))
    total = np.zeros(len(xs))
    for scope, t in zip(scopes, tables):
        t = np.asarray(t, dtype=np.float64).reshape([cards[v] for v in scope])
        total += t[tuple(xs[:, v] for v in scope)] if scope else t.reshape(())
    return xs, total


def log_sum_exp(v):
    m = np.max(v)
    if m == -np.inf:
        return -np.inf
    return m + np.log(np.sum(np.exp(v - m)))


def random_graph(rng, num_vars, num_factors, max_card=3, max_scope=3):
    """Random cards, scopes in random (unsorted) declared order, random tables."""
    cards = [int(c) for c in rng.integers(1, max_card + 1, size=num_vars)]
    scopes = []
    for _ in range(num_factors):
        size = int(rng.integers(0, min(max_scope, num_vars) + 1))
        scopes.append([int(v) for v in rng.permutation(num_vars)[:size]])
    tables = [rng.normal(size=[cards[v] for v in s]) for s in scopes]
    return cards, scopes, tables


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
