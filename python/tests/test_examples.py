"""The example scripts run and print what they promise (small sizes)."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

from test_learners import pycheck_binary

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def run(script, *args):
    out = subprocess.run([sys.executable, str(EXAMPLES / script), *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_train_lspi_star():
    summary = run("train_lspi_star.py", "--n", "4", "--sets", "1")
    assert summary["config"]["n"] == 4
    assert summary["lspi_value_per_agent"] > summary["random_value_per_agent"]


def test_bench_ring_max_batch_smoke():
    # Small sizes: only that both sides agree (the script checks the checksums) and report times.
    r = run("bench_ring_max_batch.py", "--rust-bin", pycheck_binary(), "--n", "50", "--batch", "8",
            "--rounds", "1", "--reps", "2")
    assert r["rust_seconds"] > 0 and r["python_seconds"] > 0


def test_bad_flags_exit_2():
    p = subprocess.run([sys.executable, str(EXAMPLES / "train_lspi_star.py"), "--n", "1"], capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.startswith("error:")


def test_bench_env_step_smoke():
    # Small sizes: the script checks that the array, dict and former dict steps walk the same
    # trajectory, and reports every side's time.
    r = run("bench_env_step.py", "--rust-bin", pycheck_binary(), "--n", "20", "--steps", "30",
            "--rounds", "1", "--reps", "1")
    assert set(r["seconds_per_step"]) == {"rust", "array", "dict", "dict_before"}
    assert all(v > 0 for v in r["seconds_per_step"].values())
