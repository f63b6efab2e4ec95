"""A factored MDP given as tables, as a PettingZoo ``ParallelEnv`` (and a model the learners
of :mod:`coordinated_rl.learn` accept).

``transitions``: one ``(var, state_parents, agent_parents, probs)`` per state variable, ``probs``
row-major over (state parents, agent parents) with each row the probabilities of the
variable's next value; ``rewards``: ``(agent, state_scope, agent_scope, values)`` local rewards,
row-major over (state scope, agent scope). Initial state: ``initial_state`` (default all
zeros), or independent uniform values with ``uniform_initial=True``.
"""

from __future__ import annotations

from typing import Any, Sequence

from coordinated_rl._core import Simulator
from coordinated_rl.envs._parallel import CoordinatedParallelEnv


class FactoredEnv(CoordinatedParallelEnv):
    """A user-given factored MDP; see the module docstring for the arguments."""


def parallel_env(
    state_cards: Sequence[int],
    action_counts: Sequence[int],
    transitions: Sequence[tuple[int, Sequence[int], Sequence[int], Any]],
    rewards: Sequence[tuple[int, Sequence[int], Sequence[int], Any]],
    discount: float = 0.95,
    initial_state: Sequence[int] | None = None,
    uniform_initial: bool = False,
    max_cycles: int = 100,
    observation: str = "local",
    render_mode: str | None = None,
) -> FactoredEnv:
    """A ``ParallelEnv`` over the model (agents ``agent_0`` … ``agent_{n-1}``)."""
    sim = Simulator.factored_mdp(
        list(state_cards),
        list(action_counts),
        [(int(v), list(sp), list(ap), p) for v, sp, ap, p in transitions],
        [(int(a), list(ss), list(sa), v) for a, ss, sa, v in rewards],
        discount,
        None if initial_state is None else list(initial_state),
        uniform_initial,
    )
    return FactoredEnv(sim, "agent", "factored_v0", max_cycles, observation, render_mode)


env = parallel_env
