"""The built-in environments as PettingZoo ``ParallelEnv``\\ s, in PettingZoo's module style:

>>> from coordinated_rl.envs import sysadmin_v0, firefighting_v0
>>> env = sysadmin_v0.parallel_env(topology="star", n=10)
>>> env = firefighting_v0.parallel_env(n=5)

``factored_v0.parallel_env(state_cards, action_counts, transitions, rewards)`` wraps a factored
MDP given as tables. Besides the dict API, every environment has an array API
(``env.step_array(actions)``, ``env.reset_array(seed)``, ``env.observations_array()``), and
:class:`vector.ArrayVectorEnv` steps B copies together.
"""

from coordinated_rl.envs import factored_v0, firefighting_v0, sysadmin_v0, vector

__all__ = ["factored_v0", "firefighting_v0", "sysadmin_v0", "vector"]
