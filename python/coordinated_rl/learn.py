"""Learners on the built-in environments, returning a :class:`QFunction`.

Each takes a ``coordinated_rl.envs`` environment (or its ``Simulator``), a basis ("single" or
"pair"), a seed (every draw derives from it) and keyword overrides of the Rust learner's config
fields (``LspiConfig``, ``QLearningConfig``, ``PolicyGradientConfig``, ``LpConfig``).
"""

from __future__ import annotations

import json
from typing import Any, NamedTuple

from coordinated_rl._core import QFunction, Simulator
from coordinated_rl._core import evaluate as _evaluate
from coordinated_rl._core import train as _train


class TrainResult(NamedTuple):
    """A learned Q-function and its learner's report (the Rust report as a dict)."""

    q: QFunction
    report: dict[str, Any]


class EvalResult(NamedTuple):
    """The evaluation protocol's result: mean and spread of the value per agent over runs."""

    mean: float
    std: float
    std_error: float
    run_values: list[float]


def _sim(env: Any) -> Simulator:
    sim = getattr(env, "sim", env)
    if not isinstance(sim, Simulator):
        raise TypeError(f"expected a coordinated_rl environment or Simulator, got {type(env).__name__}")
    return sim


def _train_with(learner: str, env: Any, basis: str, seed: int, config: dict[str, Any]) -> TrainResult:
    q, report = _train(_sim(env), learner, basis, seed, json.dumps(config) if config else None)
    return TrainResult(q, json.loads(report))


def lspi(env: Any, basis: str = "pair", seed: int = 0, **config: Any) -> TrainResult:
    """Multiagent LSPI on the spec's sample protocol (40·n random episodes of 15 steps)."""
    return _train_with("lspi", env, basis, seed, config)


def q_learning(env: Any, basis: str = "single", seed: int = 0, **config: Any) -> TrainResult:
    """Coordinated Q-learning, online (one-hot indicator basis)."""
    return _train_with("qlearning", env, basis, seed, config)


def independent_q_learning(env: Any, basis: str = "single", seed: int = 0, **config: Any) -> TrainResult:
    """Independent Q-learning, the uncoordinated baseline: every agent its own linear Q over its
    own action, learned from its own reward (the one-hot basis with each block restricted to
    its owner's action; ``QLearningConfig`` fields as for :func:`q_learning`). A basis whose
    blocks' values depend on another agent's action (e.g. SysAdmin's "pair" backprojections)
    cannot be restricted and raises ``ValueError`` naming the block."""
    return _train_with("independent", env, basis, seed, config)


def policy_gradient(env: Any, basis: str = "pair", seed: int = 0, **config: Any) -> TrainResult:
    """Softmax policy gradient, started from LSPI's weights."""
    return _train_with("policy_gradient", env, basis, seed, config)


def lp(env: Any, basis: str = "pair", **config: Any) -> TrainResult:
    """The factored approximate linear program on the environment's model (deterministic)."""
    return _train_with("lp", env, basis, 0, config)


def evaluate(env: Any, q: QFunction, seed: int = 0, **config: Any) -> EvalResult:
    """The Monte-Carlo evaluation protocol of ``q``'s greedy policy (default: 20 runs of 100
    steps; value per agent); keyword overrides of ``EvalConfig`` fields."""
    r = json.loads(_evaluate(_sim(env), q, seed, json.dumps(config) if config else None))
    return EvalResult(r["mean"], r["std"], r["std_error"], r["run_values"])
