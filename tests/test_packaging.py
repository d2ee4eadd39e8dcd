"""The package layout: an editable install and a built wheel both import every subpackage."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = {
    "qpctrl": "qpctrl",
    "qpctrl.tasks": "tasks",
    "qpctrl.constraints": "constraints",
    "qpctrl.models": "models",
    "qpctrl.scenarios": "scenarios",
}
CHECK = """
import json, sys

def step_implementation():
    import qpctrl.scenarios.benchmark as b
    from qpctrl.control import Controller
    from qpctrl.kinematics import ObjectFrame
    from qpctrl.tasks import ObjectPointTask
    nao = b.robot()
    return Controller(nao, [ObjectPointTask(ObjectFrame(nao))]).step(
        b.start_configuration(nao)).implementation

import qpctrl, qpctrl.tasks, qpctrl.constraints, qpctrl.models, qpctrl.scenarios
from qpctrl.analysis import mobility_rank as mobility
robot = qpctrl.models.load("nao_t14")
print(json.dumps({
    "files": {m: sys.modules[m].__file__ for m in %r},
    "nq": robot.nq,
    "mobility": mobility(robot, samples=3).mobility,
    "compiled": step_implementation(),
}))
"""


def test_editable_install_maps_the_folders() -> None:
    for module, folder in SUBPACKAGES.items():
        path = Path(importlib.import_module(module).__file__ or "").resolve()
        assert path == ROOT / folder / "__init__.py", module


# the slow tier (``make test-all``, CI): a wheel built and installed, ~10 s and more under load;
# ``make test`` keeps the editable install's check above
@pytest.mark.slow
def test_wheel_installs_and_imports(tmp_path: Path) -> None:
    import json

    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheels),
            str(ROOT),
        ],
        check=True,
        cwd=tmp_path,
    )
    (wheel,) = wheels.glob("qpctrl-*.whl")
    site = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(site),
            str(wheel),
        ],
        check=True,
        cwd=tmp_path,
    )
    out = subprocess.run(
        [sys.executable, "-c", CHECK % (list(SUBPACKAGES),)],
        check=True,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    )
    result = json.loads(out.stdout.strip().splitlines()[-1])
    for module, file in result["files"].items():
        assert Path(file).resolve().is_relative_to(site.resolve()), (module, file)
    assert result["nq"] == 10 and result["mobility"] == 4
    assert result["compiled"] == "compiled"  # the wheel's compiled step (qpctrl/_step*.so) ran
    assert list((site / "qpctrl").glob("_step*.so"))
    assert (site / "qpctrl" / "models" / "nao_arm_inertia.csv").is_file()
    assert (site / "qpctrl" / "py.typed").is_file()
    entry_points = next(site.glob("qpctrl-*.dist-info")) / "entry_points.txt"
    assert "qpctrl = qpctrl.scenarios.cli:main" in entry_points.read_text()


def test_the_build_pins_are_the_constraints() -> None:
    """The compiled step's build requirements and daqp's sources are the pinned versions: the pin
    it links is the one installed, daqp's sources (its fallback) are the daqp wheel's version."""
    import re
    import tomllib

    pins = dict(
        line.strip().split("==")
        for line in (ROOT / "constraints.txt").read_text().splitlines()
        if "==" in line
    )
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    pinned = [r.split("==") for r in build if "==" in r]
    assert {name for name, _ in pinned} >= {"pin", "pybind11", "cmeel-eigen"}
    for name, version in pinned:
        assert pins[name] == version, name
    daqp = re.search(r'DAQP_VERSION = "([^"]+)"', (ROOT / "setup.py").read_text())
    assert daqp is not None and pins["daqp"] == daqp.group(1)
