"""Reliability: every bad input a clear error, interrupts honoured, results written whole, the
reference law guarded (the reproducers of the reliability issue, and a corpus of bad inputs).

- a corpus of bad scenario files (>100) and bad command lines (>50): each exits 2 with one line on
  stderr naming the field, never a traceback, nothing written;
- output folders: a name never leaves ``--out``, ``--out`` checked before the first step, one run a
  folder at a time, files written whole (a kill, a full disk or an interrupted commit leaves the
  previous set or the new one, never a mix);
- interrupts: the first Ctrl-C stops the whole command (comparison runs included) and writes what
  was done as "interrupted" (exit 1), the second stops at once (exit 130), leaving whole files;
- the reference law's random-grasp episodes; a closure conflict softened; zero-step scenarios.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

import qpctrl
from qpctrl.control import Controller
from qpctrl.scenarios import spec
from qpctrl.scenarios.cli import Captured as Cli
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.outputs import JOURNAL, OutputFolder, safe_name

if TYPE_CHECKING:
    from hypothesis.strategies import DataObject, SearchStrategy

ROOT = Path(__file__).resolve().parents[1]
QPCTRL = [sys.executable, "-m", "qpctrl.scenarios.cli"]


@pytest.fixture(autouse=True)
def _in_a_scratch_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Commands that (wrongly) ran would write ``out/`` here, never into the checkout."""
    monkeypatch.chdir(tmp_path)


BASE = """\
name = "base"
model = "nao_t14"
duration = 0.3

[initial]
RElbowRoll = 0.8
LElbowRoll = -0.8

[controller]
dt = 0.01

[task]
type = "point_to_point"

[[task.waypoints]]
offset = [0.0, 0.01, 0.0]
duration = 0.2

[checks]
target_tolerance = 1e-3

[outputs]
plots = false
compare_reference = false
"""


def _with(key: str, value: str, base: str = BASE) -> str:
    """BASE with ``key = value`` put in its section (dotted key: section.key; top level: key)."""
    section, _, name = key.rpartition(".")
    lines = base.splitlines()
    header = {
        "": 0, "initial": lines.index("[initial]"), "controller": lines.index("[controller]"),
        "task": lines.index("[task]"), "task.waypoints": lines.index("[[task.waypoints]]"),
        "checks": lines.index("[checks]"), "outputs": lines.index("[outputs]"),
    }[section]  # fmt: skip
    end = next((i for i in range(header + 1, len(lines)) if lines[i].startswith("[")), len(lines))
    body = [line for line in lines[header:end] if not line.startswith(f"{name} =")]
    body.insert(1 if section else 0, f"{name} = {value}")
    return "\n".join([*lines[:header], *body, *lines[end:]]) + "\n"


#: (field, bad TOML values): out of range, wrong type, non-finite, nested
NUMBERS = {
    "duration": ["-1.0", "0", "nan", "inf", "true", '"long"', "[1.0]", "2e6", "20000"],
    "controller.dt": ["0", "-0.01", "nan", "-inf", '"fast"', "{ a = 1 }", "false"],
    "controller.damping": ["-1e-6", "nan", '"none"', "1e308", "2e6"],
    "controller.null_space_gain": ["1.5", "-0.1", "nan"],
    "controller.null_space_weight": ["-1", "inf", "0", "1e-9"],
    "controller.closure_gain": ["0", "1.5", "-1"],
    "controller.closure_corrections": ["-1", "1.5", "1000", "true"],
    "controller.singularity_barrier": ["-0.1", "11", "nan"],
    "task.gain": ["2", "-0.5", "nan", '"max"'],
    "task.weight": ["-1", "inf", "[1, 2]", "0", "1e308", "1e-9", "2e6"],
    "task.lm_damping": ["-1", "nan", "1e7"],
    "task.sr_damping": ["-1", "1e308"],
    "task.waypoints.duration": ["0.0", "-1", "nan", "1e7"],
    "task.waypoints.hold": ["-1.0", "inf"],
    "task.waypoints.offset": ["[0.0, 0.01]", '[0.0, "y", 0.0]', "[1e300, 0.0, 0.0]", "[0, 0, nan]",
                              "0.01", "[[0.0], 0.0, 0.0]"],
    "task.waypoints.rotation": ["[0.0, 0.0, 1e4]", "[0.0, 0.0]"],
    "task.waypoints.normal": ["[0.0, 0.0, 0.0]", "[nan, 0.0, 1.0]", "[1.0, 1.0]"],
    "task.waypoints.height": ["1e4", "nan"],
    "checks.target_tolerance": ["0", "-1e-4", "nan"],
    "checks.closure_position": ["0", "-1"],
    "checks.closure_rotation": ["-1e-5"],
    "checks.max_violations": ["-1", "0.5", '"none"'],
    "checks.reference_violates": ['"yes"', "1"],
    "outputs.npz": ['"yes"', "0"],
    "outputs.joints": ['["RElbowRol"]', '["q4"]', '["RElbowRoll", "RElbowRoll"]', '"RElbowRoll"'],
    "controller.joint_limits": ['"on"'],
    "initial.RElbowRoll": ['"bent"', "nan", "[0.8]", "1e4", "0.0"],
    "initial.RElboRoll": ["0.8"],
}  # fmt: skip
CHOICES = {
    "task.type": ['"point_to_pont"', "3"],
    "task.priority": ['"urgent"'],
    "controller.on_conflict": ['"ignore"'],
    "controller.solver": ['"daqq"', '"proxqp dense"', "1"],
    "task.waypoints.profile": ['"cubic"'],
    "name": ["3", '""', '"' + "n" * 300 + '"', '"a\\u0000b"', '"a\\nb"', '"   "'],
    "description": ['"' + "d" * 5000 + '"', "[1]"],
    "model": ['"nao_t15"', '{ name = "nao_t14_passive_grasp", axis = "bogus" }',
              '{ name = "planar_5_5", base_distance = nan }',
              '{ name = "planar_5_5", base_distance = -0.4 }', '{ name = "nao_t14", axis = "wrist" }',
              '{ axis = "wrist" }', '{ urdf = "robots/x.urdf" }', '{ urdf = 3, loop = ["a", "b"] }',
              '{ urdf = "none.urdf", loop = ["a", "b"] }', '{ urdf = "x.urdf", loop = ["a"] }',
              '{ urdf = "x.urdf", loop = ["a", "a"] }', "[1, 2]"],
}  # fmt: skip
#: whole files that are wrong in their structure
STRUCTURE = {
    "deep-array": BASE.replace("offset = [0.0, 0.01, 0.0]", "offset = " + "[" * 3000 + "]" * 3000),
    "deep-initial": BASE.replace("RElbowRoll = 0.8", "RElbowRoll = " + "[" * 50 + "]" * 50),
    "deep-inline-table": BASE.replace("dt = 0.01", "dt = " + "{ a = " * 2000 + "1" + " }" * 2000),
    "nested-9": BASE.replace("dt = 0.01", "dt = [[[[[[[[[1]]]]]]]]]"),
    "invalid-toml": BASE.replace("duration = 0.3", "duration = = 0.3"),
    "no-task": BASE.split("[task]")[0],
    "no-waypoints": BASE.replace("[[task.waypoints]]\noffset = [0.0, 0.01, 0.0]\nduration = 0.2\n", ""),
    "waypoints-not-tables": BASE.replace("[task]", '[task]\nwaypoints = [1, 2]').split("[[task")[0]
    + "[checks]\n",
    "unknown-top-key": "speed = 3\n" + BASE,
    "unknown-section-key": BASE.replace("dt = 0.01", "dtt = 0.01"),
    "long-key": BASE.replace("dt = 0.01", "dt = 0.01\n" + "k" * 300 + " = 1"),
    "zero-steps-duration": BASE.replace("duration = 0.3", "duration = 1e-300"),
    "zero-steps-dt": BASE.replace("duration = 0.3", "duration = 0.2").replace("dt = 0.01", "dt = 1e300"),
    "too-many-steps": BASE.replace("dt = 0.01", "dt = 1e-9"),
    "too-many-steps-1e6": BASE.replace("dt = 0.01", "dt = 1e-7"),  # 3e6 steps, 1e7 allowed before
    "big-file": BASE + "# " + "x" * 1_100_000 + "\n",
    "many-waypoints": BASE + "[[task.waypoints]]\noffset = [0.0, 0.0, 0.0]\n" * 0
    + BASE.replace("[[task.waypoints]]", "").split("[checks]")[0][:0]
    + "",
}  # fmt: skip
STRUCTURE["many-waypoints"] = BASE.replace(
    "[[task.waypoints]]\noffset = [0.0, 0.01, 0.0]\nduration = 0.2\n",
    "waypoints = [" + ", ".join(["{ duration = 0.1 }"] * 10001) + "]\n",
)

FILES: list[tuple[str, str, str]] = []  # (id, text, the field the message must name)
for key, values in {**NUMBERS, **CHOICES}.items():
    for k, value in enumerate(values):
        field = key.replace("task.waypoints.", "task.waypoints[0].")
        FILES.append((f"{key}-{k}", _with(key, value), field.split(".")[0]))
for key, text in STRUCTURE.items():
    FILES.append((key, text, ""))
#: a URDF robot's grasp (TALOS's arms, talos_lift): the hands apart at the start (no [initial]: the
#: default posture; or not as far apart as the object's width), a loop frame on a locked body
TALOS = (ROOT / "scenarios" / "talos_lift.toml").read_text()
_TALOS_INITIAL = TALOS[TALOS.index("[initial]") : TALOS.index("[controller]")]
_LEFT_ARM = "joints = [" + ", ".join(f'"arm_left_{i}_joint"' for i in range(1, 8)) + "]"
URDF_FILES = {
    "urdf-no-initial": (TALOS.replace(_TALOS_INITIAL, ""),
                        "initial: the loop frames 'gripper_left_base_link' and "
                        "'gripper_right_base_link' are 0.588 m and 3.142 rad apart at the default "
                        "posture"),
    "urdf-apart-no-width": (TALOS[: TALOS.index("[model.object]")] + TALOS[TALOS.index("[initial]") :],
                            "initial: the loop frames 'gripper_left_base_link' and "
                            "'gripper_right_base_link' are 0.2813 m and 2.805 rad apart at [initial], "
                            "so the hands hold no object there unless it is that wide: say so with "
                            "[model.object] width = 0.2813 (m)"),
    "urdf-width": (re.sub(r"width = [0-9.]+", "width = 0.35", TALOS),
                   "initial: the loop frames 'gripper_left_base_link' and 'gripper_right_base_link' "
                   "are 0.2813 m and 2.805 rad apart at [initial], not model.object.width = 0.35 m"),
    "urdf-width-negative": (re.sub(r"width = [0-9.]+", "width = -1", TALOS),
                            "model.object.width: expected a finite number in [0, 10] (m)"),
    "urdf-locked-loop-frame": (re.sub(r"joints = \[.*?\]", _LEFT_ARM, TALOS, flags=re.S),
                               "model.loop: frame 'gripper_right_base_link' is on a body no kept "
                               "joint moves, fixed to the base by its locked joints (torso_1_joint"),
}  # fmt: skip
for key, (text, fragment) in URDF_FILES.items():
    FILES.append((key, text, fragment))


def _one_line_exit_2(res: Cli, command: str = "run") -> None:
    assert res.code == 2, res.out + res.err
    assert res.err.startswith(f"qpctrl {command}: ") and res.err.count("\n") == 1, res.err[:2000]
    assert "Traceback" not in res.err and len(res.err) < 1500, res.err[:2000]


def test_the_corpus_is_large_and_its_base_runs(tmp_path: Path) -> None:
    assert len(FILES) >= 100 and len(COMMANDS) >= 50
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    assert cli(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]).code == 0


@pytest.mark.parametrize(("case", "text", "field"), FILES, ids=[f[0] for f in FILES])
def test_bad_file_exits_2_in_one_line(case: str, text: str, field: str, tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    out = tmp_path / "out"
    res = cli(["run", str(path), "--out", str(out), "--quiet"])
    _one_line_exit_2(res)
    assert field in res.err
    assert not out.exists()  # refused before any folder is made


def _set(key: str, value: str) -> list[str]:
    short = [] if key == "duration" else ["--set", "duration=0.2"]
    return ["run", "point_to_point", "--set", f"{key}={value}", *short, "--quiet"]


COMMANDS: list[tuple[str, list[str]]] = []
for key, values in NUMBERS.items():
    if key.startswith(("task.waypoints.", "initial.")):
        key = key.replace("task.waypoints.", "task.waypoints.0.")
    for k, value in enumerate(values[:3]):
        COMMANDS.append((f"set-{key}-{k}", _set(key, value)))
COMMANDS += [
    ("set-no-equals", ["run", "point_to_point", "--set", "duration"]),
    ("set-index", ["run", "point_to_point", "--set", "task.waypoints.9.duration=1"]),
    ("set-not-table", ["run", "point_to_point", "--set", "duration.x=1"]),
    ("set-item-not-table", ["run", "mpcc_planar", "--set", "compliance.virtual_objects=[0.0, 0.0]",
                            "--set", "compliance.virtual_objects.0.compliance=1.0"]),  # (a traceback)
    ("set-deep", ["run", "point_to_point", "--set", "duration=" + "[" * 3000 + "]" * 3000]),
    ("set-long-key", ["run", "point_to_point", "--set", "x" * 5000 + "=1"]),
    ("set-name-nul", ["run", "point_to_point", "--set", 'name="a\\u0000b"']),
    ("set-name-long", ["run", "point_to_point", "--set", f"name={'n' * 300}"]),
    ("set-zero-steps", ["run", "point_to_point", "--set", "duration=1e-300"]),
    ("bad-solver", ["run", "point_to_point", "--solver", "daqq"]),
    ("unknown-scenario", ["run", "point_to_pint"]),
    ("missing-file", ["run", "/nowhere/x.toml"]),
    ("nul-scenario", ["run", "a\x00b"]),
    ("out-proc", ["run", "point_to_point", "--out", "/proc/qpctrl/x", "--set", "duration=0.1"]),
    ("out-dev-null", ["run", "point_to_point", "--out", "/dev/null", "--set", "duration=0.1"]),
    ("out-a-file", ["run", "point_to_point", "--out", str(ROOT / "README.md")]),
    ("compare-empty", ["compare", "point_to_point", "--solvers", ","]),
    ("compare-twice", ["compare", "point_to_point", "--solvers", "osqp,osqp"]),
    ("compare-bogus", ["compare", "point_to_point", "--solvers", "daqp-direct,nope"]),
    ("compare-out-file", ["compare", "point_to_point", "--solvers", "osqp", "--out", str(ROOT / "README.md")]),
    ("analyze-model", ["analyze", "--model", "nao_t15"]),
    ("analyze-q", ["analyze", "--q", "RElbowRoll=bent"]),
    ("analyze-q-joint", ["analyze", "--q", "Elbow=0.1"]),
    ("analyze-scheme", ["analyze", "--scheme", "q1,q1,q2,q3"]),
    ("analyze-scheme-range", ["analyze", "--scheme", "q0,q1,q2,q3"]),
    ("analyze-samples", ["analyze", "--samples", "0"]),
    ("analyze-urdf-missing", ["analyze", "--urdf", "/nowhere.urdf", "--loop", "a,b"]),
    ("analyze-urdf-no-loop", ["analyze", "--urdf", "/nowhere.urdf"]),
    ("analyze-two", ["analyze", "--model", "nao_t14", "--scenario", "point_to_point"]),
    ("demo-samples", ["demo", "--samples", "0"]),
]  # fmt: skip
#: `qpctrl run SCENARIO --set ITEM` beyond a class's range (qpctrl.checks) or shape, and the
#: field its message names
RANGES = [
    ("set-task-weight-0", "point_to_point", "task.weight=0", "task.weight"),
    ("set-task-weight-1e308", "point_to_point", "task.weight=1e308", "task.weight"),
    ("set-damping-1e308", "point_to_point", "controller.damping=1e308", "controller.damping"),
    ("set-dt-1e-9", "point_to_point", "controller.dt=1e-9", "controller.dt"),
    ("set-steps-2e6", "point_to_point", "duration=20000", "duration"),
    ("set-outputs-joint", "point_to_point", 'outputs.joints=["RElbowRol"]', "outputs.joints[0]"),
    ("dynamic-mass-1e300", "dynamic_pid_step", "dynamics.object_mass=1e300", "dynamics.object_mass"),
    ("dynamic-model-mass", "dynamic_pid_step", "dynamics.model_object_mass=2e4", "dynamics.model_object_mass"),
    ("dynamic-gravity-1000", "dynamic_pid_step", "dynamics.gravity=[0, 0, -1000]", "dynamics.gravity"),
    ("dynamic-gravity-huge", "dynamic_pid_step", "dynamics.gravity=[1e300, 1e300, 0]", "dynamics.gravity"),
    ("dynamic-gravity-nan", "dynamic_pid_step", "dynamics.gravity=[0, nan, 0]", "dynamics.gravity[1]"),
    ("dynamic-kp", "dynamic_pid_step", "dynamics.kp=1e7", "dynamics.kp"),
    ("dynamic-weight", "dynamic_pid_step", "task.weight=0", "task.weight"),
    ("compliance-asymmetric", "mpcc_planar", "compliance.object_compliance=[[0.01, 0.001, 0], [0, 0.001, 0], [0, 0, 0.1]]", "compliance.object_compliance: expected a symmetric matrix"),
    ("compliance-zero", "mpcc_planar", "compliance.object_compliance=[0, 0, 0]", "compliance.object_compliance[0]: expected a finite number in [1e-09, 1000]"),
    ("compliance-zero-matrix", "mpcc_planar", "compliance.object_compliance=[[0, 0, 0], [0, 0, 0], [0, 0, 0]]", "compliance.object_compliance: expected a positive definite compliance"),
    ("compliance-indefinite", "mpcc_planar", "compliance.object_compliance=[[0.01, 0.02, 0], [0.02, 0.001, 0], [0, 0, 0.1]]", "compliance.object_compliance: expected a positive semi-definite"),
    ("compliance-statics-zero", "mpcc_nao", "compliance.object_compliance=[0, 0, 0]", "compliance.object_compliance[0]: expected a finite number"),
    ("compliance-statics-zero-matrix", "mpcc_nao", "compliance.object_compliance=[[0, 0, 0], [0, 0, 0], [0, 0, 0]]", "compliance.object_compliance: expected a positive definite"),
    ("compliance-statics-indefinite", "mpcc_nao", "compliance.object_compliance=[[0.01, 0.02, 0], [0.02, 0.001, 0], [0, 0, 0.1]]", "compliance.object_compliance: expected a positive semi"),
    ("compliance-virtual-tiny", "mpcc_nao", "compliance.virtual_objects.0.compliance=[1e-12, 1, 1]", "compliance.virtual_objects[0].compliance[0]: expected a finite number in [1e-09"),
    ("compliance-virtual-huge", "mpcc_planar", "compliance.virtual_objects.0.compliance=[1e4, 1, 1]", "compliance.virtual_objects[0].compliance"),
    ("compliance-object-weight", "mpcc_planar", "compliance.object_weight=0", "compliance.object_weight"),
    ("compliance-virtual-weight", "mpcc_planar", "compliance.virtual_objects.0.weight=1e7", "compliance.virtual_objects[0].weight"),
    ("compliance-mass", "mpcc_planar", "compliance.object_mass=1e300", "compliance.object_mass"),
    ("compliance-passive-model", "mpcc_nao", 'model="nao_t14_passive_grasp"', "model: the actuated joints of 'nao_t14_passive_grasp'"),
]  # fmt: skip
#: ``qpctrl compare point_to_point --solvers daqp-direct FLAG PATH``: checked before any run (the
#: table is printed after the runs: none is)
FILES_OUT = [
    ("compare-csv-proc", "--csv", "/proc/qpctrl/x.csv", "--csv: '/proc/qpctrl/x.csv'"),
    ("compare-csv-no-folder", "--csv", "/nowhere/x.csv", "its folder '/nowhere' does not exist"),
    ("compare-csv-a-folder", "--csv", str(ROOT), "is a folder"),
    ("compare-csv-empty", "--csv", "", "--csv: expected a file's path"),
    ("compare-plot-under-a-file", "--plot", str(ROOT / "README.md" / "x.png"), "is not a folder"),
    ("compare-plot-proc", "--plot", "/proc/x.png", "--plot: '/proc/x.png'"),
]  # fmt: skip
#: other commands' options: unbounded work, options given without theirs, the ranges elsewhere
OPTIONS = [
    ("analyze-samples-1e8", ["analyze", "--samples", "100000000"], "--samples: expected ≥ 1 and at most 100000"),
    ("analyze-seed", ["analyze", "--seed", "-1"], "--seed: expected ≥ 0"),
    ("analyze-q-huge", ["analyze", "--q", "RElbowRoll=1e300"], "--q RElbowRoll: expected a finite"),
    ("analyze-q-nan", ["analyze", "--q", "RElbowRoll=nan"], "--q RElbowRoll"),
    ("analyze-lock-alone", ["analyze", "--lock", "torso_1_joint=0"], "--lock: "),
    ("analyze-joints-alone", ["analyze", "--joints", "a,b"], "--joints: "),
    ("analyze-set-alone", ["analyze", "--set", "duration=1"], "--set: "),
    ("analyze-loop-alone", ["analyze", "--loop", "a,b"], "--loop: "),
    ("demo-samples-1e8", ["demo", "--samples", "100000000"], "--samples: expected ≥ 1 and at most 100000"),
    ("demo-seed", ["demo", "--seed", "-1"], "--seed"),
    ("compare-dynamic-mass", ["compare", "dynamic_pid_step", "--solvers", "daqp-direct", "--set",
                              "dynamics.object_mass=1e300"], "dynamics.object_mass"),
    ("analyze-dynamic-mass", ["analyze", "--scenario", "dynamic_pid_step", "--set",
                              "dynamics.object_mass=1e300"], "dynamics.object_mass"),
]  # fmt: skip
_COMPARE = ["compare", "point_to_point", "--solvers", "daqp-direct"]
COMMANDS += [(case, ["run", scenario, "--set", item]) for case, scenario, item, _ in RANGES]
COMMANDS += [(case, [*_COMPARE, flag, path]) for case, flag, path, _ in FILES_OUT]
COMMANDS += [(case, argv) for case, argv, _ in OPTIONS]
#: the field each command's message names, as the user wrote it
NAMED: dict[str, str] = {row[0]: row[-1] for row in [*RANGES, *FILES_OUT]}
NAMED.update({case: field for case, _, field in OPTIONS})


@pytest.mark.parametrize(("case", "argv"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_bad_command_line_exits_2_in_one_line(case: str, argv: list[str]) -> None:
    res = cli(argv)
    _one_line_exit_2(res, argv[0])
    assert NAMED.get(case, "") in res.err
    assert res.out == "" and not Path("out").exists()  # refused before any run (cwd: a scratch)


def test_an_unwritable_folder_is_refused_before_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A read-only folder: refused at once, nothing run (as root, who writes anywhere, the refusal
    the kernel would give is simulated at the folder's first write)."""
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    if os.geteuid() == 0:
        write_text = Path.write_text

        def refuse(self: Path, *args: object, **kwargs: object) -> int:
            if self.parent == ro:
                raise PermissionError(13, "Permission denied", str(self))
            return write_text(self, *args, **kwargs)  # type: ignore[arg-type]

        monkeypatch.setattr(Path, "write_text", refuse)
    res = cli(["run", "point_to_point", "--out", str(ro), "--quiet"])
    _one_line_exit_2(res)
    assert "--out: " in res.err and "cannot be written: Permission denied" in res.err
    assert list(ro.iterdir()) == []


def test_a_second_ctrl_c_during_the_commit_waits_for_it(tmp_path: Path) -> None:
    """The second Ctrl-C's KeyboardInterrupt arrives mid-commit: it is held back until the set is
    whole, then raised."""
    from qpctrl.scenarios.cli import Interrupts

    out = tmp_path / "out"
    with OutputFolder(out, "first") as folder:
        folder.stage("a.csv").write_text("old")
        folder.commit({"status": "ok"})
    replace = os.replace
    sent: list[int] = []

    def replace_and_interrupt(src: object, dst: object) -> None:
        replace(src, dst)  # type: ignore[arg-type]
        if not sent and str(dst).endswith("a.csv"):
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)  # mid-commit: a.csv in, metrics.json not yet

    with Interrupts() as stop, pytest.raises(KeyboardInterrupt):
        stop.set()  # the first Ctrl-C came already: the next raises
        with OutputFolder(out, "second") as folder:
            folder.stage("a.csv").write_text("new")
            folder.stage("b.csv").write_text("new b")
            os.replace = replace_and_interrupt  # type: ignore[assignment]
            try:
                folder.commit({"status": "interrupted at step 7"})
            finally:
                os.replace = replace
    assert sent
    files = _set_of(out)
    assert set(files) == {"a.csv", "b.csv", "metrics.json"}
    m = json.loads(files["metrics.json"])
    assert files["a.csv"] == b"new" and m["status"] == "interrupted at step 7"


# -- output folders -------------------------------------------------------------------------------
def test_a_name_never_leaves_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("../../x", "/elsewhere/x", "a/../../b", ".."):
        res = cli(["run", "point_to_point", "--quiet", "--set", f'name="{name}"',
                   "--set", "duration=0.1", "--set", "outputs.plots=false"])  # fmt: skip
        assert res.code in (0, 1), res.err
    made = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("metrics.json"))
    assert len(made) == 4 and all(m.startswith("out/") for m in made), made
    assert all(".." not in Path(m).parts for m in made), made
    assert all((tmp_path / m).resolve().is_relative_to(tmp_path / "out") for m in made), made
    assert not (tmp_path.parent / "x").exists() and not Path("/elsewhere").exists()
    assert safe_name("../../x") == "_.._x" and safe_name("") == "scenario"
    assert safe_name("/" * 300) == "_" * 64 and safe_name("..") == "scenario"


def test_a_second_run_into_a_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with OutputFolder(out, "qpctrl run first"):
        res = cli(["run", "point_to_point", "--out", str(out), "--quiet", "--set", "duration=0.1"])
        _one_line_exit_2(res)
        assert "is in use by another run (pid" in res.err and "qpctrl run first" in res.err
    res = cli(["run", "point_to_point", "--out", str(out), "--quiet", "--set", "duration=0.1",
               "--set", "outputs.plots=false"])  # fmt: skip
    assert res.code == 0, res.err  # the first let it go
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["metrics.json", "trajectory.csv", "trajectory.npz", *(
            f"trajectory_{n}.{e}" for n in ("pseudo", "joint_limit_motion") for e in ("csv", "npz")
        )]
    )  # fmt: skip


def _set_of(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_a_commit_cut_short_is_completed_by_the_next_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The process dies between two renames of a commit: the folder is unmarked (no
    metrics.json); the next folder opened there completes the commit from its journal."""
    out = tmp_path / "out"
    with OutputFolder(out, "first") as folder:
        folder.stage("a.csv").write_text("old a")
        folder.stage("b.csv").write_text("old b")
        folder.commit({"status": "ok", "n": 1})
    replace, calls = os.replace, [0]

    def dies_after_one(src: object, dst: object) -> None:
        calls[0] += 1
        if calls[0] == 3:  # the journal, then a.csv: then the process "dies"
            raise SystemExit("killed")
        replace(src, dst)  # type: ignore[arg-type]

    folder = OutputFolder(out, "second")
    folder.open()
    folder.stage("a.csv").write_text("new a")
    folder.stage("b.csv").write_text("new b")
    monkeypatch.setattr(os, "replace", dies_after_one)
    with pytest.raises(SystemExit):
        folder.commit({"status": "ok", "n": 2})
    monkeypatch.setattr(os, "replace", replace)
    os.close(folder._lock_fd)  # type: ignore[arg-type]  # the dead process's lock goes with it
    assert (out / JOURNAL).exists() and not (out / "metrics.json").exists()  # unmarked
    with OutputFolder(out, "third"):
        pass
    files = _set_of(out)
    assert files["a.csv"] == b"new a" and files["b.csv"] == b"new b"
    m = json.loads(files["metrics.json"])
    assert m["n"] == 2 and m["files"] == ["a.csv", "b.csv", "metrics.json"]
    assert not any(name.startswith(".") for name in files)


def test_a_new_set_replaces_the_old_one_whole(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with OutputFolder(out, "first") as folder:
        for name in ("trajectory.npz", "joints.png", "extra.csv"):
            folder.stage(name).write_text(name)
        folder.commit({"status": "ok"})
    with OutputFolder(out, "second") as folder:
        folder.stage("trajectory.npz").write_text("new")
        folder.commit({"status": "interrupted at step 3"})
    files = _set_of(out)
    assert set(files) == {"trajectory.npz", "metrics.json"}  # the old set's other files are gone
    assert json.loads(files["metrics.json"])["status"] == "interrupted at step 3"


def _spawn(args: list[str], cwd: Path, limit_fsize: int | None = None) -> subprocess.Popen[str]:
    def limits() -> None:
        if limit_fsize is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (limit_fsize, limit_fsize))

    return subprocess.Popen(
        [*QPCTRL, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=limits if limit_fsize is not None else None,
    )  # fmt: skip


def _first_run(out: Path, cwd: Path) -> dict[str, bytes]:
    args = ["run", "point_to_point", "--out", str(out), "--quiet", "--set", "duration=0.5"]
    assert subprocess.run([*QPCTRL, *args], cwd=cwd, capture_output=True).returncode == 0
    return _set_of(out)


def test_a_full_disk_leaves_the_previous_set(tmp_path: Path) -> None:
    """``ulimit -f`` (the files' size limit) below the new set's size: the run fails to write,
    exits 1 naming the folder, and the folder keeps its previous complete set."""
    out = tmp_path / "out"
    before = _first_run(out, tmp_path)
    proc = _spawn(["run", "point_to_point", "--out", str(out), "--quiet", "--set", "duration=1"],
                  tmp_path, limit_fsize=4096)  # fmt: skip
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "could not write the outputs in" in err and "keeps its previous outputs" in err
    assert err.count("\n") <= 2 and "Traceback" not in err
    assert _set_of(out) == before


def test_a_killed_rerun_leaves_the_previous_set(tmp_path: Path) -> None:
    """``kill -9`` while a rerun writes its files: the previous set is as it was, and the next run
    finds no temporary file of the dead one and no stale lock."""
    out = tmp_path / "out"
    before = _first_run(out, tmp_path)
    proc = _spawn(["run", "benchmark", "--out", str(out), "--quiet"], tmp_path)
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:  # kill it while it stages
        if any(p.name.startswith(".trajectory") for p in out.iterdir()):
            break
        time.sleep(0.001)
    assert proc.poll() is None, "the rerun ended before it was killed"
    proc.kill()
    proc.wait(timeout=30)
    assert any(p.name.endswith(".tmp") for p in out.iterdir())  # it was cut while staging
    assert {k: v for k, v in _set_of(out).items() if not k.startswith(".")} == before
    with OutputFolder(out, "after"):  # the lock went with the process
        pass
    assert _set_of(out) == before  # and the dead run's temporary files with the next run


def _wait_for(proc: subprocess.Popen[str], text: str | re.Pattern[bytes], timeout: float) -> str:
    """Read ``proc``'s stderr (progress bars: no newlines) until ``text`` (or the pattern) shows;
    returns it."""
    assert proc.stderr is not None
    wanted = re.compile(re.escape(text.encode())) if isinstance(text, str) else text
    fd, seen = proc.stderr.fileno(), b""
    deadline = time.monotonic() + timeout
    while not wanted.search(seen) and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.05)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            seen += chunk
    assert wanted.search(seen), seen.decode(errors="replace")[-2000:]
    return seen.decode(errors="replace")


def test_ctrl_c_during_the_comparison_runs_stops_the_command(tmp_path: Path) -> None:
    """SIGINT while the reference runs: exit 1, metrics.json says interrupted and not passed, no
    further comparison run; a second SIGINT right after: exit 130 with whole files only."""
    out = tmp_path / "out"
    args = ["run", "point_to_point", "--out", str(out), "--set", "duration=60",
            "--set", "outputs.plots=false"]  # fmt: skip
    proc = _spawn(args, tmp_path)
    seen = _wait_for(proc, "pseudo:", timeout=300)  # its progress bar: the reference runs
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, seen + err
    assert "interrupted; finishing the step" in err
    m = json.loads((out / "metrics.json").read_text())
    assert (
        m["status"] == "interrupted during the comparison run 'pseudo' (the run itself completed)"
    )
    assert m["passed"] is False
    assert m["steps"] == m["steps_planned"]  # the QP run itself was whole
    assert list(m["comparisons"]) == ["pseudo"]  # the one running stopped, the next never started
    assert m["comparisons"]["pseudo"]["status"].startswith("interrupted at step")
    assert m["comparisons"]["pseudo"]["steps"] < m["steps_planned"]
    assert sorted(m["files"]) == sorted(["trajectory.npz", "trajectory.csv", "metrics.json",
                                         "trajectory_pseudo.npz", "trajectory_pseudo.csv"])  # fmt: skip
    # a second Ctrl-C (the first one's message seen) stops at once: exit 130, whole files only
    proc = _spawn(args, tmp_path)
    _wait_for(proc, "qp:", timeout=300)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode in (1, 130), err  # 1 if the first one was done with before the second
    assert "Traceback" not in err
    assert not any(p.name.endswith(".tmp") for p in out.iterdir())
    m2 = json.loads((out / "metrics.json").read_text())
    assert all((out / f).is_file() for f in m2["files"])
    if proc.returncode == 130:
        assert "interrupted again: stopped at once" in err
        # the previous set, or (the second Ctrl-C held back until the commit was done) the new one
        assert m2["run_id"] == m["run_id"] or m2["status"].startswith("interrupted at step")


# -- the reference law ----------------------------------------------------------------------------
def test_the_reference_law_on_random_grasps() -> None:
    """40 random grasps, a 2 cm target, gain 1, dt 0.01 (the issue's episodes: 37 opened the loop
    by more than 1 mm, one to 0.88 m by step 2, q̇ up to 9e181): now q̇ stays finite and within the
    velocity bounds, the loop within 1 mm, and a step is "solved" only when the law ran unguarded."""
    base = qpctrl.load("nao_t14")
    rng = np.random.default_rng(0)
    guarded, worst = 0, 0.0
    for _ in range(40):
        robot = base.grasp(base.random_configuration(rng, margin=0.05))
        obj = qpctrl.ObjectFrame(robot)
        task = qpctrl.ObjectPointTask(obj, gain=1.0, priority="hard")
        d = rng.normal(size=3)
        task.set_target(obj.initial.translation + 0.02 * d / np.linalg.norm(d))
        ctrl = Controller(robot, [task, qpctrl.JointLimitCriterion(robot)], solver="reference")
        q, previous = robot.q_grasp, None
        for _ in range(60):
            res = ctrl.step(q)
            q = res.q
            assert np.isfinite(res.qdot).all()
            assert np.all(np.abs(res.qdot) <= robot.velocity_limit)
            assert res.closure_position_error <= 1e-3
            margin = np.minimum(q - robot.lower, robot.upper - q).min()  # at the step's end
            if previous is not None and previous.status == "solved":  # its end is this start
                assert res.closure_position_error <= max(1e-5, 2 * previous.closure_position_error)
            previous = res
            if res.status == "solved":
                assert margin >= 0.0
            else:
                guarded += 1
                assert res.status.startswith(("damped", "task scaled", "scaled", "opens the loop",
                                              "beyond the joint limits"))  # fmt: skip
                if margin < 0.0:  # the paper's law ignores the limits; the status says so
                    assert "beyond the joint limits: " in res.status
            worst = max(worst, res.closure_position_error)
        assert res.closure_position_error <= 1e-4  # the loop kept closed to the end
    assert guarded > 0 and worst <= 1e-3


def test_the_guards_are_the_papers_law_on_well_conditioned_rows() -> None:
    """Unguarded (σ_min above the floor, q̇ within the bounds) the prioritised form is eq. 33 as
    printed (numpy's pinv of the stacked rows), Z included."""
    from qpctrl.control.reference import guarded_law, reference_law

    rng = np.random.default_rng(3)
    for _ in range(20):
        A, B = rng.normal(size=(6, 10)), rng.normal(size=(3, 10))
        r, v, Z = rng.normal(size=6), rng.normal(size=3), rng.normal(size=10)
        step = guarded_law(B, v, A, r, Z)
        assert step.damping == 0.0 and step.scale == step.task_scale == 1.0
        stacked = reference_law(np.vstack((B, A)), np.concatenate((v, r)), Z)
        assert np.abs(step.qdot - stacked).max() <= 1e-10
    # ill-conditioned: damped, bounded; onto the bounds: the closure's part kept whole
    A = np.eye(2, 4)
    B = np.array([[1.0, 0.0, 1e-9, 0.0]])
    step = guarded_law(B, np.array([1.0]), A, np.zeros(2), vmax=np.full(4, 2.0))
    assert step.damping > 0.0 and np.abs(step.qdot).max() <= 2.0
    step = guarded_law(np.zeros((0, 4)), np.zeros(0), A, np.array([5.0, 0.0]), vmax=np.full(4, 2.0))
    assert step.scale == pytest.approx(0.4) and step.qdot[0] == pytest.approx(2.0)


# -- a closure that conflicts with the bounds --------------------------------------------------------
@pytest.mark.parametrize("solver", ["daqp-direct", "quadprog", "clarabel", "proxqp-dense"])
def test_soften_a_closure_conflict_instead_of_raising(solver: str) -> None:
    """The passive-grasp model started with its grasp joints 1.2 and −0.4 rad off: the loop cannot
    close within one step's bounds. "raise" names the closure; "soften" returns the bounded q̇
    that closes it best (scipy's bounded least squares of the closure rows, an independent
    solver, finds no better), says so with the residual, and the loop is closed a few steps later."""
    from scipy.optimize import lsq_linear

    if solver not in qpctrl.available_solvers():
        pytest.skip(f"{solver} is not installed")
    robot = qpctrl.load("nao_t14_passive_grasp")
    q = robot.q_grasp.copy()
    q[10:] = (1.2, -0.4)
    task = qpctrl.ObjectPointTask(qpctrl.ObjectFrame(robot))
    with pytest.raises(qpctrl.InfeasibleError, match="the loop closure conflicts"):
        Controller(robot, [task], dt=0.01, solver=solver).step(q)
    ctrl = Controller(robot, [task], dt=0.01, solver=solver, on_conflict="soften")
    res = ctrl.step(q)
    assert res.status.startswith(
        "softened: loop_closure (closest closure within the bounds: leaves "
    )
    assert res.softened == ("loop_closure",) and res.violation == 0.0 and res.iterations >= 0
    qp = ctrl.assembly.qp  # type: ignore[union-attr]  # the step's QP: the closure's rows first
    A, b = qp.A[:6], qp.b[:6]
    best = lsq_linear(A, b, bounds=(qp.lb, qp.ub), tol=1e-12, lsmr_tol="auto").x
    ours = float(np.linalg.norm(A @ res.qdot - b))
    assert ours <= float(np.linalg.norm(A @ best - b)) * (1 + 1e-3) + 1e-9
    assert ours > 1e-3  # a real conflict: the closure cannot hold this step
    assert f"residual {float(np.abs(A @ res.qdot - b).max()):.3g}" in res.status
    assert np.all(res.qdot >= qp.lb - 1e-12) and np.all(res.qdot <= qp.ub + 1e-12)
    rotation = [res.closure_rotation_error]
    for _ in range(15):
        res = ctrl.step(res.q)
        rotation.append(res.closure_rotation_error)
    assert rotation[1] < rotation[0] and rotation[-1] < 1e-12 and res.status == "solved"


# -- the edges of issue 26: ranges, grasps, files, headlines, NaN, SIGTERM ---------------------------
def test_each_class_of_number_has_one_range_for_the_library_and_the_files() -> None:
    """The weights', dampings', masses', gravity's, compliances' and steps' ranges are one object
    each (qpctrl.checks), which the library's arguments and the scenario files are checked with: a
    Python call refuses what a file refuses."""
    from qpctrl import checks, priority
    from qpctrl.compliance import Target, design_stiffness, stiffness
    from qpctrl.control import controller
    from qpctrl.dynamics import ClosedLoopDynamics, closed_loop, simulate, simulation
    from qpctrl.tasks import base

    assert priority.WEIGHT is checks.WEIGHTS and spec.WEIGHT is checks.WEIGHTS
    assert stiffness.ROW_WEIGHT.low == checks.WEIGHTS.low and stiffness.ROW_WEIGHT.high == 1e6
    assert controller.DAMPING is checks.DAMPINGS
    assert base.LM_DAMPING.high == base.SR_DAMPING_RANGE.high == checks.DAMPINGS.high == 1e6
    assert closed_loop.OBJECT_MASS is checks.MASSES and closed_loop.GRAVITY is checks.GRAVITY
    assert spec.OBJECT_MASS is checks.MASSES and spec.GRAVITY is checks.GRAVITY
    assert spec.MAX_STEPS is simulation.MAX_STEPS is checks.MAX_STEPS
    nao = qpctrl.load("nao_t14")
    obj = qpctrl.ObjectFrame(nao)
    task = qpctrl.ObjectPointTask(obj)
    passive = qpctrl.load("nao_t14_passive_grasp", axis="wrist")
    scheme = [1, 2, 3, 6, 7, 8]
    calls = [
        (lambda: qpctrl.ObjectPointTask(obj, weight=0.0), "object_point.weight: expected a finite number in [1e-06, 1e+06]"),
        (lambda: task.configure(weight=1e308), "object_point.weight"),
        (lambda: qpctrl.ObjectPointTask(obj, lm_damping=1e7), "object_point.lm_damping"),
        (lambda: Controller(nao, [task], damping=1e308), "damping: expected a finite number in [0, 1e+06]"),
        (lambda: ClosedLoopDynamics(passive, scheme, object_mass=1e300), "object_mass: expected a finite number in [0, 10000] (kg)"),
        (lambda: ClosedLoopDynamics(passive, scheme, gravity=(0.0, 0.0, -1000.0)), "gravity: expected 3 numbers of magnitude in [0, 100]"),
        (lambda: design_stiffness(nao, nao.q_grasp, [Target("object_a", np.zeros((3, 3)))], 5.0), "targets[0].compliance: expected a positive definite"),
        (lambda: design_stiffness(nao, nao.q_grasp, [Target("object_a", 1e-3 * np.eye(3), weight=0.0)], 5.0), "targets[0].weight"),
        (lambda: simulate(ClosedLoopDynamics(passive, scheme), passive.q_grasp, np.zeros(passive.nq),
                          lambda t, q, qd: np.zeros(6), 2.0, 1e-6), "more than 1000000"),
    ]  # fmt: skip
    for call, message in calls:
        with pytest.raises(ValueError) as info:
            call()
        assert message in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_the_headline_says_failed_when_a_check_failed(tmp_path: Path) -> None:
    """Exit 1 with every check listed: the headline says FAILED and which (it said "ok" above a
    FAILED check); exit 0: the status. A compliance run's the same."""
    strict = tmp_path / "strict.toml"
    strict.write_text(_with("checks.target_tolerance", "1e-12"))
    res = cli(["run", str(strict), "--out", str(tmp_path / "a"), "--quiet"])
    assert res.code == 1, res.err
    head = res.out.splitlines()[0]
    assert (
        head == "scenario base with daqp-direct: FAILED (check target_reached failed), 30/30 steps"
    )
    assert "  check target_reached       FAILED" in res.out
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["passed"] is False
    ok = tmp_path / "ok.toml"
    ok.write_text(BASE)
    res = cli(["run", str(ok), "--out", str(tmp_path / "b"), "--quiet"])
    assert (
        res.code == 0
        and res.out.splitlines()[0] == "scenario base with daqp-direct: ok, 30/30 steps"
    )
    res = cli(["run", "mpcc_planar", "--set", "duration=0.001", "--set", "outputs.plots=false",
               "--out", str(tmp_path / "c"), "--quiet"])  # fmt: skip
    assert res.code == 1  # 5 steps: the virtual object has not settled, its claims fail
    assert res.out.splitlines()[0].startswith(
        "scenario mpcc_planar: FAILED (checks virtual_y_reduced"
    )


def test_metrics_never_hold_a_nan_and_no_check_passes_on_one() -> None:
    """A NaN or an infinity in a run's record fails the check "finite" (and a NaN violation
    counts as one: the limit is not known to be kept); metrics.json makes any non-finite figure
    null and says where, so it parses as strict JSON and never reads "nan"."""
    from qpctrl.scenarios import runner

    result = runner.run(spec.parse(__import__("tomllib").loads(BASE)))
    runner.check(result)
    assert result.passed and result.checks["finite"]["ok"] is True
    result.violation[3] = np.nan
    result.qdot[5, 2] = np.inf
    checks = runner.check(result)
    assert checks["finite"] == {"ok": False, "value": ["qdot (step 6)", "violation (step 4)"]}
    assert checks["limit_violations"] == {"ok": False, "value": 1, "limit": 0}
    assert not result.passed
    data = runner.metrics_of(result)
    text = json.dumps(data, allow_nan=False)  # strict JSON: no NaN, no Infinity
    assert '"nan"' not in text and '"inf"' not in text and '"-inf"' not in text
    assert data["passed"] is False and data["max_violation"] is None
    assert data["checks"]["finite"]["value"] == [
        "qdot (step 6)",
        "violation (step 4)",
        "max_violation",
    ]
    nested = {"checks": {"a": {"ok": True}}, "passed": True, "x": [1.0, float("nan")],
              "y": {"z": np.float64("-inf")}}  # fmt: skip
    assert runner.finite_metrics(nested) == {
        "checks": {"a": {"ok": True}, "finite": {"ok": False, "value": ["x[1]", "y.z"]}},
        "passed": False, "x": [1.0, None], "y": {"z": None},
    }  # fmt: skip


def test_compare_keeps_its_table_when_a_file_cannot_be_written_at_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--csv and --plot are checked before any run; a write that fails anyway after the runs (a
    disk full then) is exit 1 in one line, with the table printed (what was computed) and no
    partial or temporary file."""
    from qpctrl.scenarios import plots

    def disk_full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "errors", disk_full)
    table, plot = tmp_path / "t.csv", tmp_path / "e.png"
    res = cli(["compare", "point_to_point", "--solvers", "daqp-direct", "--set", "duration=0.1",
               "--csv", str(table), "--plot", str(plot), "--quiet"])  # fmt: skip
    assert res.code == 1, res.err
    assert res.err == (f"qpctrl compare: --plot: could not write {str(plot)!r}: No space left on "
                       "device; the table above is what was computed\n")  # fmt: skip
    assert any(line.startswith("daqp-direct   ok") for line in res.out.splitlines()), res.out
    assert table.read_text().startswith("solver,status,final_task_error")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def test_a_grasp_refused_by_from_urdf_is_refused_by_a_scenario_alike(tmp_path: Path) -> None:
    """TALOS's grippers are 0.588 m and π rad apart at the default posture: from_urdf(loop) refuses
    the loop, and a scenario with no [initial] is refused with the same check and distances; with
    [model.object] width the start must put the grippers that far apart (1 mm); a loop frame on
    a locked body is refused naming it (it gave "object DOF 0")."""
    from qpctrl.errors import ModelError
    from qpctrl.scenarios import runner

    urdf = "package://talos_data/robots/talos_reduced.urdf"
    loop = ("gripper_left_base_link", "gripper_right_base_link")
    arms = [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)]
    with pytest.raises(ModelError) as info:
        qpctrl.from_urdf(urdf, loop=loop, joints=arms)
    assert f"the loop frames {loop[0]!r} and {loop[1]!r} are 0.588 m and 3.142 rad apart at" in str(
        info.value
    )
    with pytest.raises(
        ModelError, match=r"loop: frame 'gripper_right_base_link' is on a body no kept"
    ):
        qpctrl.from_urdf(urdf, loop=loop, joints=arms[:7])
    with pytest.raises(
        ModelError, match=r"contacts: frame 'gripper_left_base_link' is on a body no"
    ):
        qpctrl.from_urdf(urdf, contacts=loop, joints=arms[7:])
    path = tmp_path / "held.toml"  # the grippers where talos_lift's [initial] puts them: it loads
    path.write_text(TALOS)  # (its [model.object] width, 0.2813 m)
    robot, q0 = runner.build_robot(spec.load(path))
    assert robot.loop_gap(q0) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_a_virtual_objects_base_axes_start_at_zero_and_turn_with_the_link() -> None:
    """``axes = "base"`` reported a rotation of π/2 at t = 0 (the link's heading, measured from the
    base's x axis, not from the start): φ_vo is the link's rotation since the start in either axes,
    and x_vo, y_vo the same displacement turned by the link's start angle."""
    from qpctrl.scenarios import runner
    from qpctrl.scenarios.compliance import CompliancePlant, Recorder

    at = {}
    for axes in ("link", "base"):
        sc = spec.load("mpcc_planar", [f'compliance.virtual_objects.0.axes="{axes}"'])
        robot, q0 = runner.build_robot(sc)
        rec = Recorder(CompliancePlant(sc, robot, q0))
        assert np.array_equal(rec.at(q0)[1], np.zeros((1, 3)))  # no displacement at the start
        at[axes] = rec.at(q0 + 0.01)[1][0]
    assert at["base"][2] == at["link"][2] != 0.0
    assert np.linalg.norm(at["base"][:2]) == pytest.approx(
        np.linalg.norm(at["link"][:2]), rel=1e-12
    )
    assert abs(at["base"][0] - at["link"][0]) > 1e-3  # the axes differ


def test_sigterm_stops_analyze_as_ctrl_c(monkeypatch: pytest.MonkeyPatch) -> None:
    """A command that keeps nothing (analyze): SIGTERM stops it as Ctrl-C does, exit 130 in one
    line; the handler is given back when main returns."""
    import qpctrl.analysis

    def terminated(*args: object, **kwargs: object) -> None:
        signal.raise_signal(signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the command")

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(qpctrl.analysis, "analyze", terminated)
    res = cli(["analyze", "--samples", "2"])
    assert res.code == 130 and res.err == "qpctrl analyze: interrupted\n", res.err
    assert signal.getsignal(signal.SIGTERM) is before


def _wait_for_steps(proc: subprocess.Popen[str], label: str, timeout: float) -> str:
    """Read ``proc``'s stderr until the progress bar ``label`` shows a step done."""
    return _wait_for(
        proc, re.compile(re.escape(label).encode() + rb": +\d+%\|[^|]*\| *[1-9]\d*/"), timeout
    )


def test_sigterm_stops_a_run_keeping_what_it_had(tmp_path: Path) -> None:
    """``kill PID`` (SIGTERM) at step k of a long run: what it had is written as "interrupted at
    step k" (exit 1), the folder's lock let go (no .qpctrl.run left), no temporary file."""
    out = tmp_path / "out"
    proc = _spawn(["run", "benchmark", "--out", str(out), "--set", "duration=1000",
                   "--set", "outputs.compare_reference=false", "--set", "outputs.plots=false"],
                  tmp_path)  # fmt: skip
    seen = _wait_for_steps(proc, "qp", timeout=300)
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, seen + err
    assert "terminated (SIGTERM); finishing the step" in err and "Traceback" not in seen + err
    m = json.loads((out / "metrics.json").read_text())
    k = m["steps"]
    assert 0 < k < m["steps_planned"] == 100_000
    assert m["status"] == f"interrupted at step {k}" and m["passed"] is False
    assert stdout.startswith(
        f"scenario benchmark with daqp-direct: FAILED (interrupted at step {k})"
    )
    assert sorted(p.name for p in out.iterdir()) == sorted(m["files"])  # no lock, no .tmp
    with np.load(out / "trajectory.npz") as z:
        assert len(z["t"]) == k and np.isfinite(z["q"]).all()


def test_sigterm_stops_a_comparison_keeping_its_table(tmp_path: Path) -> None:
    """SIGTERM during compare's first solver: the table of what was run is printed and written
    (--csv, --out's metrics.json), the next solver never started, exit 1, no lock left."""
    out, table = tmp_path / "out", tmp_path / "t.csv"
    proc = _spawn(["compare", "benchmark", "--solvers", "daqp-direct,quadprog",
                   "--set", "duration=1000", "--out", str(out), "--csv", str(table)],
                  tmp_path)  # fmt: skip
    seen = _wait_for_steps(proc, "daqp-direct", timeout=300)
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, seen + err
    assert "Traceback" not in seen + err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted during 'daqp-direct' (0 of 2 solvers run whole)"
    assert [r["solver"] for r in m["compare"]] == ["daqp-direct"]
    assert m["compare"][0]["status"].startswith("interrupted at step")
    rows = table.read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("daqp-direct,interrupted at step")
    assert "daqp-direct   FAILED" in stdout and "quadprog" not in stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(m["files"])


# -- property-based: scenario files and MDH tables ----------------------------------------------------
hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

_atoms = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=40),
)  # fmt: skip
_values = st.recursive(_atoms, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(st.text(max_size=12), inner, max_size=4), max_leaves=12)  # fmt: skip
_keys = st.sampled_from(["duration", "controller.dt", "controller.closure_gain", "task.gain",
                         "task.type", "task.waypoints.0.offset", "task.waypoints.0.duration",
                         "initial.RElbowRoll", "model", "name", "checks.max_violations",
                         "controller.solver", "task.waypoints", "outputs.npz"])  # fmt: skip


@hypothesis.settings(max_examples=300, deadline=None)
@hypothesis.given(changes=st.lists(st.tuples(_keys, _values), max_size=3))
def test_any_scenario_data_parses_or_is_refused_in_one_line(
    changes: list[tuple[str, object]],
) -> None:
    import tomllib

    data = tomllib.loads(BASE)
    for key, value in changes:
        node: object = data
        parts = key.split(".")
        for part in parts[:-1]:
            if isinstance(node, dict):
                node = node.setdefault(part, {})
            elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
                node = node[int(part)]
        if isinstance(node, dict):
            node[parts[-1]] = value
    try:
        spec.check_shape(data)
        scenario = spec.parse(data)
    except spec.ScenarioError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 1500
        return
    assert scenario.steps >= 1 and np.isfinite(scenario.duration)


#: short bases of each type (a few steps, no comparison run, no figure), edited through --set
_SHORT = ["--set", "outputs.plots=false", "--set", "outputs.compare_reference=false"]
TYPE_BASES = {
    "kinematic": ("base", ["--set", "duration=0.03"]),
    "dynamic": ("dynamic_pid_step", ["--set", "duration=0.003"]),
    "compliance-plane": ("mpcc_planar", ["--set", "duration=0.0006"]),
    "compliance-translation": ("mpcc_nao", ["--set", "duration=0.003"]),
}
TYPE_KEYS = {
    "kinematic": ["task.weight", "task.lm_damping", "task.sr_damping", "task.gain", "task.priority",
                  "task.type", "task.length", "task.waypoints.0.offset", "task.waypoints.0.normal",
                  "task.waypoints.0.height", "task.waypoints.0.rotation", "task.waypoints.0.profile",
                  "controller.damping", "controller.max_step", "controller.null_space_weight",
                  "controller.on_conflict", "controller.closure_corrections", "controller.solver",
                  "controller.singularity_barrier", "outputs.joints", "initial.RElbowRoll",
                  "checks.target_tolerance", "model"],
    "dynamic": ["dynamics.object_mass", "dynamics.model_object_mass", "dynamics.gravity",
                "dynamics.kp", "dynamics.kd", "dynamics.ki", "dynamics.closure_kp",
                "dynamics.closure_kd", "dynamics.baumgarte", "dynamics.actuated", "dynamics.compare",
                "checks.law_saturates", "task.weight", "task.type", "task.priority",
                "initial.RWristYaw", "controller.solver", "outputs.joints", "model"],
    "compliance": ["compliance.object_compliance", "compliance.virtual_objects.0.compliance",
                   "compliance.virtual_objects.0.weight", "compliance.virtual_objects.0.axes",
                   "compliance.virtual_objects.0.link", "compliance.virtual_objects.0.point",
                   "compliance.force", "compliance.object_mass", "compliance.object_inertia",
                   "compliance.free_stiffness", "compliance.damping_ratio", "compliance.design",
                   "compliance.space", "compliance.object_weight", "compliance.obstacles",
                   "compliance.virtual_objects", "model"],
}  # fmt: skip
#: numbers of every scale and sign, vectors and 3 × 3 matrices of them: the physical edits
_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10),
                     st.sampled_from([0.0, 1e-12, 1e-6, 0.01, 1.0, 100.0, 1e4, 1e6, 1e300]))  # fmt: skip
_physical = st.one_of(_numbers, st.lists(_numbers, min_size=3, max_size=3),
                      st.lists(st.lists(_numbers, min_size=3, max_size=3), min_size=3, max_size=3))  # fmt: skip
#: plausible values (most of them valid somewhere): a run goes on with them
_sane = st.one_of(st.floats(1e-3, 2.0), st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
                  st.lists(st.floats(1e-3, 0.1), min_size=3, max_size=3), st.booleans(),
                  st.sampled_from(["soft", "hard", "base", "link", "statics", "plane", "q1_3",
                                   "RElbowRoll", "point_on_plane", "object_pose", "reference"]))  # fmt: skip
_CHOICES: dict[str, list[object]] = {
    "priority": ["soft", "hard"], "type": ["point_on_plane", "point_to_point", "object_pose"],
    "axes": ["link", "base"], "design": ["transmission", "statics"], "space": ["plane", "translation"],
    "on_conflict": ["raise", "soften"], "profile": ["min_jerk", "linear", "step"],
    "solver": ["daqp-direct", "quadprog", "reference", "osqp"], "link": ["q1_3", "q2_2", "RElbowRoll"],
    "model": ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"],
    "joints": [["RElbowRoll"], ["RShoulderPitch", "LShoulderPitch"], ["q1_3"], []],
    "actuated": [[1, 2, 3, 6, 7, 8], [1, 2, 3, 7, 8, 9], ["RShoulderPitch"]],
    "compare": [["pd"], ["computed_torque"], ["torque_qp"], []],
    "virtual_objects": [[], [{"link": "q1_3"}]], "obstacles": [[], [{"min": [0, 0], "max": [0.1, 0.1]}]],
}  # fmt: skip


def _plausible(key: str) -> SearchStrategy[object]:
    """Values of the kind ``key`` takes (most of them valid): a run goes on with them."""
    last = key.rsplit(".", 1)[-1]
    if last in _CHOICES:
        return st.sampled_from(_CHOICES[last])
    if last in ("gravity", "force"):
        return st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3)
    if last in ("offset", "point", "normal", "rotation"):
        return st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3)
    if last.endswith("compliance"):
        return st.lists(st.floats(1e-3, 0.1), min_size=3, max_size=3)
    if last in ("law_saturates",):
        return st.booleans()
    return st.one_of(st.floats(0.0, 2.0), st.sampled_from([1e-3, 0.5, 1.0, 50.0, 400.0]))


#: steps: edits that keep a run to a few steps, or are refused
_timing = st.tuples(st.sampled_from(["duration", "controller.dt"]),
                    st.sampled_from([0, -1.0, float("nan"), float("inf"), 1e-300, 1e300, 0.0005,
                                     0.002, "x", [0.001], 2e6]))  # fmt: skip


def _toml(value: object) -> str:
    """``value`` as a TOML literal (for ``--set key=LITERAL``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value != value:
        return "nan"
    if isinstance(value, float) and abs(value) == float("inf"):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"
    return '"none"'  # None: TOML has no null


def _strict(constant: str) -> object:
    raise AssertionError(f"metrics.json holds {constant}")


@pytest.mark.parametrize("kind", sorted(TYPE_BASES))
@hypothesis.settings(max_examples=50, deadline=None,
                     suppress_health_check=[hypothesis.HealthCheck.function_scoped_fixture])  # fmt: skip
@hypothesis.given(data=st.data())
def test_any_scenario_of_any_type_runs_or_is_refused_in_one_line(
    kind: str, data: DataObject, tmp_path: Path
) -> None:
    """Random edits (any value at a key of the type's, physical numbers, vectors, matrices, steps)
    of a kinematic, a dynamic and two compliance scenarios, run through ``qpctrl run``: refused
    in one line (exit 2, nothing written) or run (exit 0, or 1 when a check failed: the headline
    says FAILED), its metrics.json strict JSON whose ``passed`` is the exit code's; never a
    traceback."""
    import tempfile

    scenario, short = TYPE_BASES[kind]
    keys = st.sampled_from(TYPE_KEYS[kind.split("-")[0]])
    edit = st.one_of(st.tuples(keys, _sane), st.tuples(keys, _sane), st.tuples(keys, _values),
                     st.tuples(keys, _physical), _timing)  # fmt: skip
    plausible = keys.flatmap(lambda key: st.tuples(st.just(key), _plausible(key)))
    edits = data.draw(st.one_of(st.lists(plausible, max_size=3),  # runs, mostly
                                st.lists(edit, max_size=3)))  # fmt: skip
    with tempfile.TemporaryDirectory(dir=tmp_path) as scratch:
        if scenario == "base":
            scenario = str(Path(scratch) / "base.toml")
            Path(scenario).write_text(BASE)
        out = Path(scratch) / "out"
        sets = [x for key, value in edits for x in ("--set", f"{key}={_toml(value)}")]
        res = cli(["run", scenario, "--out", str(out), "--quiet", *_SHORT, *short, *sets])
        assert res.code in (0, 1, 2), res.err
        assert "Traceback" not in res.err + res.out
        hypothesis.event(f"exit {res.code}")
        if res.code == 2:
            assert res.err.startswith("qpctrl run: ") and res.err.count("\n") == 1, res.err
            assert len(res.err) < 1500 and not out.exists()
            return
        m = json.loads((out / "metrics.json").read_text(), parse_constant=_strict)
        assert m["passed"] is (res.code == 0)
        head = next(line for line in res.out.splitlines() if line.startswith("scenario "))
        assert ("FAILED" in head) is (res.code == 1), res.out
        assert '"nan"' not in json.dumps(m) and '"inf"' not in json.dumps(m)


@hypothesis.settings(max_examples=60, deadline=None)
@hypothesis.given(
    rows=st.lists(
        st.tuples(
            st.floats(-3.2, 3.2), st.floats(-0.5, 0.5), st.floats(-3.2, 3.2),
            st.floats(-0.5, 0.5), st.floats(-3.2, 3.2), st.floats(-0.5, 0.5),
            st.sampled_from([0, 1, 2]),
        ),
        min_size=1, max_size=6,
    ),
    q=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
)  # fmt: skip
def test_random_mdh_chains_build_the_product_of_their_matrices(
    rows: list[tuple[float, float, float, float, float, float, int]], q: list[float]
) -> None:
    """A random serial MDH table (revolute, prismatic, fixed rows): pinocchio's forward kinematics
    of ``build_model`` is the product of the rows' MDH matrices (eq. 2 of 000), to 1e-9."""
    import pinocchio as pin

    from qpctrl.models import MDHRow, MDHTable, build_model, mdh_transform

    table_rows = []
    for j, (g, b, a, d, t, r, sigma) in enumerate(rows, start=1):
        lim = (-1.0, 1.0) if sigma != 2 else (0.0, 0.0)
        table_rows.append(MDHRow(j=j, name=f"j{j}", antecedent=j - 1, sigma=sigma, gamma=g, b=b,
                                 alpha=a, d=d, theta=t, r=r, lower=lim[0], upper=lim[1],
                                 velocity=1.0, effort=1.0))  # fmt: skip
    table = MDHTable(name="random", rows=tuple(table_rows))
    model = build_model(table)
    movable = [row for row in table_rows if row.sigma != 2]
    qv = np.array(q[: len(movable)])
    data = model.createData()
    pin.framesForwardKinematics(model, data, qv)
    T = np.eye(4)
    k = 0
    for row in table_rows:
        theta, rr = row.theta, row.r
        if row.sigma == 0:
            theta, k = theta + qv[k], k + 1
        elif row.sigma == 1:
            rr, k = rr + qv[k], k + 1
        T = T @ mdh_transform(row.gamma, row.b, row.alpha, row.d, theta, rr)
    last = model.getFrameId(table_rows[-1].name)
    np.testing.assert_allclose(data.oMf[last].homogeneous, T, atol=1e-9)


_corruptions = st.sampled_from([
    ("gamma", float("nan")), ("b", float("inf")), ("alpha", -float("inf")), ("d", float("nan")),
    ("theta", "0.1"), ("r", None), ("lower", float("nan")), ("upper", float("inf")),
    ("velocity", 0.0), ("velocity", -1.0), ("effort", -0.5), ("sigma", 3), ("sigma", -1),
    ("j", 0), ("j", -2), ("name", ""), ("antecedent", 99), ("lower", 5.0),
])  # fmt: skip


@hypothesis.settings(max_examples=80, deadline=None)
@hypothesis.given(size=st.integers(1, 6), where=st.integers(0, 5), bad=_corruptions)
def test_a_corrupt_mdh_row_is_refused_naming_its_row_and_field(
    size: int, where: int, bad: tuple[str, object]
) -> None:
    """One field of one row of a random table made invalid: ``build_model`` refuses it with one
    line naming the table, the row and the field, never a pinocchio error or a NaN model."""
    import dataclasses

    from qpctrl.models import MDHRow, MDHTable, TableError, build_model

    rows = [MDHRow(j=j, name=f"j{j}", antecedent=j - 1, sigma=0, d=0.1, lower=-1.0, upper=1.0)
            for j in range(1, size + 1)]  # fmt: skip
    k = where % size
    field, value = bad
    rows[k] = dataclasses.replace(rows[k], **{field: value})  # type: ignore[arg-type]
    with pytest.raises(TableError) as info:
        build_model(MDHTable(name="random", rows=tuple(rows)))
    message = str(info.value)
    assert "\n" not in message and "table 'random'" in message, message
    assert f"field {field!r}" in message, message
