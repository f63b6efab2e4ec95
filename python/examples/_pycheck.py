"""Where the measurement scripts find `crl-pycheck` (python/rust-check), building it if needed."""

from __future__ import annotations

import json
import pathlib
import subprocess


def rust_bin(given: str | None) -> str:
    """`given`, or the release `crl-pycheck` of this checkout, built with cargo first."""
    if given is not None:
        return given
    repo = pathlib.Path(__file__).resolve().parents[2]
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "coordinated-rl-pycheck"], cwd=repo, check=True)
    meta = json.loads(
        subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps"], cwd=repo, check=True,
                       capture_output=True, text=True).stdout
    )
    return str(pathlib.Path(meta["target_directory"]) / "release" / "crl-pycheck")
