"""B copies of a built-in environment stepped together through the array API, in the style of
Gymnasium's vector environments (stacked arrays, next-step autoreset)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from coordinated_rl.envs._parallel import CoordinatedParallelEnv


class ArrayVectorEnv:
    """``num_envs`` independent copies of an environment (``make()`` builds each), stepped with
    one ``(B, n)`` integer array of actions and returning stacked arrays:
    observations ``(B, n, w)`` (as :meth:`CoordinatedParallelEnv.observations_array`), rewards
    ``(B, n)`` float64, terminations and truncations ``(B, n)`` bool.

    ``reset(seed)`` seeds copy b with ``seed + b`` (unseeded when ``seed`` is None). Autoreset
    is Gymnasium's default ("next step"): the step after copy b's episode ended resets it — its
    stream continues, no reseeding — and returns its first observation with rewards 0 and flags
    False, ignoring that row of the actions. So every result is a function of the seed and the
    actions alone.
    """

    def __init__(self, make: Callable[[], CoordinatedParallelEnv], num_envs: int) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.envs = [make() for _ in range(num_envs)]
        first = self.envs[0]
        if not isinstance(first, CoordinatedParallelEnv):
            raise TypeError(f"make() must build a coordinated_rl environment, got {type(first).__name__}")
        self.num_envs = num_envs
        self.possible_agents = list(first.possible_agents)
        self.num_agents = len(self.possible_agents)
        counts = [[e.action_space(a).n for a in self.possible_agents] for e in self.envs if e.possible_agents == self.possible_agents]
        if len(counts) != num_envs or any(c != counts[0] for c in counts):
            raise ValueError("make() built environments with different agents or action counts")
        self._done = np.zeros(num_envs, dtype=bool)
        self._counts = np.asarray([first.action_space(a).n for a in self.possible_agents], dtype=np.int64)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Resets every copy (copy b with ``seed + b``); returns the stacked observations."""
        obs = [e.reset_array(None if seed is None else seed + b) for b, e in enumerate(self.envs)]
        self._done[:] = False
        return np.stack(obs)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One step of every copy; ``actions`` of shape ``(B, n)``."""
        acts = np.asarray(actions)
        if acts.dtype.kind not in "iu":
            raise TypeError(f"actions must be an integer array, got dtype {acts.dtype}")
        if acts.shape != (self.num_envs, self.num_agents):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.num_agents}), got {acts.shape}")
        # Every row that will step is checked before any copy steps, so that a refused call
        # leaves every copy where it was.
        live = ~self._done
        rows = acts[live]
        bad = (rows < 0) | (rows >= self._counts)
        if bad.any():
            b = int(np.flatnonzero(live)[np.argmax(bad.any(axis=1))])
            i = int(np.argmax((acts[b] < 0) | (acts[b] >= self._counts)))
            raise ValueError(
                f"copy {b}: the action of {self.possible_agents[i]} must lie in 0..{self._counts[i] - 1}, "
                f"got {int(acts[b, i])}"
            )
        n = self.num_agents
        obs, rewards, terms, truncs = [], np.zeros((self.num_envs, n)), np.zeros((self.num_envs, n), bool), np.zeros(
            (self.num_envs, n), bool
        )
        for b, env in enumerate(self.envs):
            if self._done[b]:
                obs.append(env.reset_array())
                self._done[b] = False
                continue
            o, r, te, tr = env.step_array(acts[b])
            obs.append(o)
            rewards[b] = r
            terms[b] = te
            truncs[b] = tr
            self._done[b] = not env.agents
        return np.stack(obs), rewards, terms, truncs

    def close(self) -> None:
        for e in self.envs:
            e.close()
