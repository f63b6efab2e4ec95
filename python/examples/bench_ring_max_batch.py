"""Batched max on a ring of 1 000 agents with 2 actions each, B = 256 instances, from Python
with numpy input, against the same call from Rust, measured in one run.

    python python/examples/bench_ring_max_batch.py [--rust-bin PATH] [--rounds 5] [--reps 15]

The Rust side is `crl-pycheck ring-max-batch` (python/rust-check): the same procedure the
bindings run (scatter the packed declared-order tables of each instance into the stored
layout with the entry check, `BatchWorkspace::set_sorted_tables`, `EliminationPlan::max_batch`,
copy maxima and assignments out), on the same table values. The Python side times
`EliminationPlan.max_batch(tables)` with `tables` a (256, 4000) float64 array, including the
conversion of the results to numpy arrays. Rounds alternate Rust and Python so that both see
the same machine load; each round reports the median over `--reps` calls, and the summary the
median over rounds. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

import _pycheck

from coordinated_rl import CoordinationGraph


def ring_tables(n: int, batch: int) -> np.ndarray:
    """ring_table_value(b, k, i) of crl-pycheck, packed (B, 4n): factor k over (k, k+1 mod n)."""
    b = np.arange(batch)[:, None, None]
    k = np.arange(n)[None, :, None]
    i = np.arange(4)[None, None, :]
    return (((b * 7919 + k * 104_729 + i * 31) % 1000) / 1000.0).reshape(batch, 4 * n)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rust-bin", help="path of crl-pycheck (default: built with cargo)")
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--reps", type=int, default=15)
    args = parser.parse_args()
    if min(args.n, args.batch, args.rounds, args.reps) < 1 or args.n < 3:
        print("error: --n must be >= 3 and --batch, --rounds, --reps >= 1", file=sys.stderr)
        return 2
    rust_bin = _pycheck.rust_bin(args.rust_bin)

    n, batch = args.n, args.batch
    plan = CoordinationGraph([2] * n, [[k, (k + 1) % n] for k in range(n)]).compile()
    tables = ring_tables(n, batch)
    values, assign = plan.max_batch(tables)  # warm-up, and the checksum
    checksum = float(values.sum() + assign.sum())

    rust_rounds, py_rounds = [], []
    for _ in range(args.rounds):
        out = subprocess.run([rust_bin, "ring-max-batch", str(n), str(batch), str(args.reps)], check=True,
                             capture_output=True, text=True)
        rust = json.loads(out.stdout)
        if abs(rust["checksum"] - checksum) > 1e-6 * max(1.0, abs(checksum)):
            print(f"error: Rust and Python disagree (checksums {rust['checksum']} and {checksum})", file=sys.stderr)
            return 1
        rust_rounds.append(rust["median_seconds"])
        times = []
        for _ in range(args.reps):
            t = time.perf_counter()
            plan.max_batch(tables)
            times.append(time.perf_counter() - t)
        py_rounds.append(float(np.median(times)))
    rust_s, py_s = float(np.median(rust_rounds)), float(np.median(py_rounds))
    print(json.dumps({
        "n": n, "batch": batch, "rounds": args.rounds, "reps": args.reps,
        "rust_seconds": rust_s, "python_seconds": py_s, "ratio": py_s / rust_s,
        "rust_rounds": rust_rounds, "python_rounds": py_rounds,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
