"""Environment steps on a SysAdmin ring of 1 000 machines, measured in one run: the Rust
simulator called from Rust, the array API (`env.step_array`), the dict API (`env.step`), and the
dict step as the bindings did it before the array API (per-agent Python lists and dicts),
re-implemented here as the baseline.

    python python/examples/bench_env_step.py [--rust-bin PATH] [--n 1000] [--steps 2000]
                                             [--rounds 5] [--reps 3]

Every side runs the same joint actions (agent i at step t takes
``(t * 7919 + i * 104729) % 1000 // 500``, as `crl-pycheck sim-step` computes them) from the
state `reset(seed=0)` draws, so all four run the same trajectory. Actions are prepared before
timing: an int64 ``(steps, n)`` array for `step_array`, a dict of Python ints per step for the
dict APIs. Rounds alternate the four so that they see the same machine load; each round reports
the median over `--reps` runs of `--steps` steps, and the summary the median over rounds, in
seconds per step. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

import _pycheck

from coordinated_rl.envs import sysadmin_v0
from coordinated_rl.envs._parallel import _action


def actions_matrix(steps: int, n: int) -> np.ndarray:
    t = np.arange(steps, dtype=np.int64)[:, None]
    i = np.arange(n, dtype=np.int64)[None, :]
    return (t * 7919 + i * 104_729) % 1000 // 500


def step_before(env, actions):
    """The dict step of the bindings before the array API (commit 5ec1346), for the baseline:
    one `_action` call per agent, `Simulator.step` on Python lists, per-agent fancy indexing
    and per-agent dict entries."""
    joint = [_action(a, actions[a], env._counts[i]) for i, a in enumerate(env.possible_agents)]
    state, rewards = env.sim.step(joint)
    env._state = np.asarray(state, dtype=np.int64)
    env._steps += 1
    truncated = env._steps >= env.max_cycles
    agents = env.agents
    obs = {a: env._state[env._local[env.agent_name_mapping[a]]] for a in agents}
    rew = {a: float(rewards[env.agent_name_mapping[a]]) for a in agents}
    terms = {a: False for a in agents}
    truncs = {a: truncated for a in agents}
    infos = {a: {} for a in agents}
    return obs, rew, terms, truncs, infos


def time_side(env, run, steps: int, reps: int) -> float:
    out = []
    for _ in range(reps):
        env.reset(seed=0)
        t = time.perf_counter()
        run()
        out.append((time.perf_counter() - t) / steps)
    return float(np.median(out))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rust-bin", help="path of crl-pycheck (default: built with cargo)")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    if args.n < 3 or min(args.steps, args.rounds, args.reps) < 1:
        print("error: --n must be >= 3 and --steps, --rounds, --reps >= 1", file=sys.stderr)
        return 2
    rust_bin = _pycheck.rust_bin(args.rust_bin)

    n, steps = args.n, args.steps
    env = sysadmin_v0.parallel_env(topology="ring", n=n, max_cycles=10**9)
    a = actions_matrix(steps, n)
    dicts = [dict(zip(env.possible_agents, row.tolist())) for row in a]

    # The four sides run the same trajectory: checked here for the three Python sides, and by
    # the final state's sum for the Rust one.
    env.reset(seed=0)
    for t in range(steps):
        env.step_array(a[t])
    final_array = env.state()
    env.reset(seed=0)
    for t in range(steps):
        env.step(dicts[t])
    final_dict = env.state()
    env.reset(seed=0)
    for t in range(steps):
        step_before(env, dicts[t])
    if not (np.array_equal(final_array, final_dict) and np.array_equal(final_dict, env.state())):
        print("error: the array, dict and former dict steps disagree", file=sys.stderr)
        return 1

    def run_array():
        for t in range(steps):
            env.step_array(a[t])

    def run_dict():
        for t in range(steps):
            env.step(dicts[t])

    def run_before():
        for t in range(steps):
            step_before(env, dicts[t])

    rounds = {"rust": [], "array": [], "dict": [], "dict_before": []}
    for _ in range(args.rounds):
        out = subprocess.run([rust_bin, "sim-step", str(n), str(steps), str(args.reps)], check=True,
                             capture_output=True, text=True)
        rust = json.loads(out.stdout)
        if rust["final_state_sum"] != int(final_array.sum()):
            print("error: the Rust and Python trajectories disagree", file=sys.stderr)
            return 1
        rounds["rust"].append(rust["median_s"])
        rounds["array"].append(time_side(env, run_array, steps, args.reps))
        rounds["dict"].append(time_side(env, run_dict, steps, args.reps))
        rounds["dict_before"].append(time_side(env, run_before, steps, args.reps))
    med = {k: float(np.median(v)) for k, v in rounds.items()}
    print(json.dumps({
        "n": n, "steps": steps, "rounds": args.rounds, "reps": args.reps,
        "seconds_per_step": med,
        "steps_per_second": {k: 1.0 / v for k, v in med.items()},
        "array_over_rust": med["array"] / med["rust"],
        "dict_speedup_over_before": med["dict_before"] / med["dict"],
        "rounds_seconds_per_step": rounds,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
