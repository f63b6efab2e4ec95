"""SysAdmin (Guestrin, Koller & Parr 2001) as a PettingZoo ``ParallelEnv``: one agent per
machine, actions 0 = noop, 1 = reboot; machine i's state is (status, load), each in {0, 1, 2}.

Keyword arguments are named like the Rust ``Topology`` and ``SysAdminParams``: ``topology``
("chain", "ring", "star", "ring-of-rings", "star-and-ring", "custom") with ``n`` (or ``rings``
for ring-of-rings, ``parents`` for custom), and the parameters ``p_fail_base``,
``p_fail_bonus``, ``p_dead_base``, ``p_dead_bonus``, ``p_job_arrival``, ``p_done_good``,
``p_done_faulty``, ``success_reward``, ``discount`` (the Rust defaults when omitted).
"""

from __future__ import annotations

from coordinated_rl._core import Simulator
from coordinated_rl.envs._parallel import CoordinatedParallelEnv, params_json


class SysAdminEnv(CoordinatedParallelEnv):
    """The SysAdmin network; see the module docstring for the arguments."""


def parallel_env(
    topology: str = "star",
    n: int | None = 10,
    rings: int | None = None,
    parents: list[list[int]] | None = None,
    max_cycles: int = 100,
    observation: str = "local",
    render_mode: str | None = None,
    **params: float,
) -> SysAdminEnv:
    """A SysAdmin ``ParallelEnv`` (agents ``machine_0`` … ``machine_{n-1}``)."""
    if not isinstance(topology, str):
        raise TypeError(f"topology must be a string, got {topology!r}")
    if topology.replace("_", "-") == "ring-of-rings" and rings is None:
        raise ValueError('topology "ring-of-rings" needs rings')
    sim = Simulator.sysadmin(topology, n, rings, parents, params_json(params, "SysAdmin"))
    return SysAdminEnv(sim, "machine", "sysadmin_v0", max_cycles, observation, render_mode)


env = parallel_env
