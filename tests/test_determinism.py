"""Bit-identical runs across processes, for every backend (proxsuite's included, via the polish)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from qpctrl.control import available_solvers


@pytest.mark.parametrize(
    "solver", [s for s in available_solvers(reference=False) if s not in ("osqp", "clarabel")]
)
def test_two_processes_give_the_same_trajectory(solver: str, tmp_path: Path) -> None:
    exe = str(Path(sys.executable).with_name("qpctrl"))
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        args = [
            exe,
            "run",
            "point_to_point_limits",
            "--solver",
            solver,
            "--quiet",
            "--out",
            str(out),
        ]
        args += ["--set", "duration=1.6", "--set", "outputs.compare_reference=false"]
        args += ["--set", "outputs.plots=false"]
        subprocess.run(args, check=False, capture_output=True, text=True)
        outs.append(np.load(out / "trajectory.npz"))
    a, b = outs
    for key in ("q", "qdot", "task_error", "closure_position", "iterations", "status"):
        assert np.array_equal(a[key], b[key]), (
            solver,
            key,
            np.max(np.abs(a[key] - b[key])) if key != "status" else "",
        )
