"""Cooperative multiagent RL on coordination graphs (Python bindings of the Rust crate
``coordinated-rl``).

- :class:`CoordinationGraph` / :class:`EliminationPlan`: exact max, ln Z, marginals and samples
  by variable elimination, single and batched, from numpy tables.
- :mod:`coordinated_rl.envs`: SysAdmin and FireFightingGraph as PettingZoo ``ParallelEnv``\\ s.
- :mod:`coordinated_rl.learn`: LSPI, coordinated Q-learning, policy gradient and the LP planner,
  returning a :class:`QFunction`, on the built-in environments and (over a :class:`Basis` of
  local features) on any PettingZoo ``ParallelEnv`` with discrete actions.
"""

from coordinated_rl._core import (
    Basis,
    CoordinationGraph,
    EliminationPlan,
    LocalPolicy,
    QFunction,
    Simulator,
    __version__,
)

__all__ = ["Basis", "CoordinationGraph", "EliminationPlan", "LocalPolicy", "QFunction", "Simulator", "__version__"]
