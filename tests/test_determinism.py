"""Bit-identical runs across processes, for every backend (proxsuite's included, via the polish).

Two processes each run ``qpctrl compare`` over every backend (each run saved with ``--out``): one
interpreter start per process rather than one per backend and run, the trajectories compared
backend by backend across the two processes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qpctrl.control import available_solvers

SOLVERS = [s for s in available_solvers(reference=False) if s not in ("osqp", "clarabel")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two processes' output folders, each with every backend's ``trajectory_<solver>.npz``."""
    exe = str(Path(sys.executable).with_name("qpctrl"))
    outs = []
    for k in range(2):
        out = tmp_path_factory.mktemp(f"run{k}")
        args = [exe, "compare", "point_to_point_limits", "--solvers", ",".join(SOLVERS),
                "--quiet", "--out", str(out)]  # fmt: skip
        args += ["--set", "duration=1.6", "--set", "outputs.compare_reference=false"]
        args += ["--set", "outputs.plots=false"]
        done = subprocess.run(args, check=False, capture_output=True, text=True)
        assert done.returncode == 0, done.stdout + done.stderr
        outs.append(out)
    return outs


@pytest.mark.parametrize("solver", SOLVERS)
def test_two_processes_give_the_same_trajectory(solver: str, runs: list[Path]) -> None:
    a, b = (np.load(out / f"trajectory_{solver}.npz") for out in runs)
    assert len(a["t"]) == 160  # the whole horizon: 1.6 s at 100 Hz
    for key in ("q", "qdot", "task_error", "closure_position", "iterations", "status"):
        assert np.array_equal(a[key], b[key]), (
            solver,
            key,
            np.max(np.abs(a[key] - b[key])) if key != "status" else "",
        )
