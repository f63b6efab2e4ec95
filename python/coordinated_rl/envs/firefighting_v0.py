"""FireFightingGraph (Oliehoek et al. 2008), fully observable, as a PettingZoo
``ParallelEnv``: ``n`` firefighters between ``n + 1`` houses; agent i fights house i
(action 0) or house i + 1 (action 1). Keyword arguments as the Rust ``FireFightingParams``:
``fire_levels`` (3) and ``discount`` (0.95).
"""

from __future__ import annotations

from coordinated_rl._core import Simulator
from coordinated_rl.envs._parallel import CoordinatedParallelEnv, check_agents, params_json


class FireFightingEnv(CoordinatedParallelEnv):
    """The FireFightingGraph line; see the module docstring for the arguments."""


def parallel_env(
    n: int = 5,
    max_cycles: int = 100,
    observation: str = "local",
    render_mode: str | None = None,
    **params: float,
) -> FireFightingEnv:
    """A FireFightingGraph ``ParallelEnv`` (agents ``firefighter_0`` … ``firefighter_{n-1}``)."""
    check_agents(n, params, "FireFightingGraph")
    sim = Simulator.firefighting(n, params_json(params, "FireFightingGraph"))
    return FireFightingEnv(sim, "firefighter", "firefighting_v0", max_cycles, observation, render_mode)


env = parallel_env
