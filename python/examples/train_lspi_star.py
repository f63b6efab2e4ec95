"""Trains multiagent LSPI on SysAdmin star 10 and prints the evaluation.

    python python/examples/train_lspi_star.py [--n 10] [--basis pair] [--seed 1] [--sets 3]

Each sample set follows the spec's protocol (600·n samples from 40·n uniformly random
episodes of 15 steps); each learned greedy policy is evaluated by the protocol (20 runs of 100
steps from the initial state, discounted value per agent). The never-reboot and the uniformly
random policies are evaluated alongside, on the PettingZoo environment, for scale.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from coordinated_rl import learn
from coordinated_rl.envs import sysadmin_v0


def protocol_value(env, act, seed: int, runs: int = 20, steps: int = 100) -> float:
    """Discounted return per agent of the policy `act(state, rng) -> joint action`."""
    rng = np.random.default_rng(seed)
    gamma = env.sim.discount
    values = []
    for r in range(runs):
        env.reset(seed=seed * 1000 + r)
        total, disc = 0.0, 1.0
        for _ in range(steps):
            a = act(env.state(), rng)
            _, rew, *_ = env.step({name: int(a[i]) for i, name in enumerate(env.possible_agents)})
            total += disc * sum(rew.values())
            disc *= gamma
        values.append(total / len(env.possible_agents))
    return float(np.mean(values))


def main() -> int:
    parser = argparse.ArgumentParser(description="LSPI on SysAdmin star")
    parser.add_argument("--n", type=int, default=10, help="number of machines (10)")
    parser.add_argument("--basis", choices=["single", "pair"], default="pair")
    parser.add_argument("--seed", type=int, default=1, help="master seed")
    parser.add_argument("--sets", type=int, default=3, help="independent sample sets")
    args = parser.parse_args()
    if args.n < 2 or args.sets < 1 or args.seed < 0:
        print("error: --n must be >= 2, --sets >= 1 and --seed >= 0", file=sys.stderr)
        return 2
    # Episodes are cut by the protocol here, not by the environment.
    env = sysadmin_v0.parallel_env(topology="star", n=args.n, max_cycles=10**9)
    start = time.perf_counter()
    values = []
    for s in range(args.sets):
        result = learn.lspi(env, basis=args.basis, seed=args.seed * 1000 + s)
        ev = learn.evaluate(env, result.q, seed=args.seed * 1000 + s + 500)
        values.append(ev.mean)
        print(f"set {s}: {len(result.report['iterations'])} LSPI iterations, value per agent {ev.mean:.4f} "
              f"(± {ev.std_error:.4f})")
    seconds = time.perf_counter() - start
    never = protocol_value(env, lambda x, rng: np.zeros(args.n, dtype=int), args.seed)
    random = protocol_value(env, lambda x, rng: rng.integers(0, 2, size=args.n), args.seed)
    summary = {
        "config": {"topology": "star", "n": args.n, "basis": args.basis, "seed": args.seed, "sets": args.sets,
                   "params": env.params},
        "lspi_value_per_agent": float(np.mean(values)),
        "lspi_std_over_sets": float(np.std(values)),
        "never_reboot_value_per_agent": never,
        "random_value_per_agent": random,
        "seconds": seconds,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
