"""The ``qpctrl`` command line: the demo prints the papers' mobility and actuation verdicts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from qpctrl.scenarios.cli import main


def test_demo_prints_the_analysis(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--samples", "10"]) == 0
    out = capsys.readouterr().out
    lines = {
        line.split()[0]: line.split() for line in out.splitlines() if line.startswith("nao_t14")
    }
    assert lines["nao_t14"][1:4] == ["10", "6", "4"]
    assert lines["nao_t14_passive_grasp"][1:4] == ["12", "6", "6"]
    scheme_ok = next(line for line in out.splitlines() if "[q1 q2 q3 q7]" in line)
    scheme_bad = next(line for line in out.splitlines() if "[q1 q2 q6 q7]" in line)
    assert " admissible " in scheme_ok and "10/10" in scheme_ok
    assert "inadmissible: line through two joint centres" in scheme_bad
    assert "0/10" in scheme_bad and "rank G_p 5/6" in scheme_bad


def test_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--samples", "0"]) == 2
    assert "--samples must be ≥ 1, got 0" in capsys.readouterr().err
    assert main(["nope"]) == 2


def test_console_script_runs() -> None:
    exe = str(Path(sys.executable).with_name("qpctrl"))
    out = subprocess.run([exe, "models"], check=True, capture_output=True, text=True).stdout
    assert "nao_t14 " in out and "planar_5_5" in out
