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
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import qpctrl
from qpctrl.control import Controller
from qpctrl.scenarios import spec
from qpctrl.scenarios.cli import Captured as Cli
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.outputs import JOURNAL, OutputFolder, safe_name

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
    "duration": ["-1.0", "0", "nan", "inf", "true", '"long"', "[1.0]", "2e6"],
    "controller.dt": ["0", "-0.01", "nan", "-inf", '"fast"', "{ a = 1 }", "false"],
    "controller.damping": ["-1e-6", "nan", '"none"'],
    "controller.null_space_gain": ["1.5", "-0.1", "nan"],
    "controller.null_space_weight": ["-1", "inf"],
    "controller.closure_gain": ["0", "1.5", "-1"],
    "controller.closure_corrections": ["-1", "1.5", "1000", "true"],
    "controller.singularity_barrier": ["-0.1", "11", "nan"],
    "task.gain": ["2", "-0.5", "nan", '"max"'],
    "task.weight": ["-1", "inf", "[1, 2]"],
    "task.lm_damping": ["-1", "nan"],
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


@pytest.mark.parametrize(("case", "argv"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_bad_command_line_exits_2_in_one_line(case: str, argv: list[str]) -> None:
    res = cli(argv)
    _one_line_exit_2(res, argv[0])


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


@pytest.mark.slow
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


@pytest.mark.slow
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


def _wait_for(proc: subprocess.Popen[str], text: str, timeout: float) -> str:
    """Read ``proc``'s stderr (progress bars: no newlines) until ``text`` shows; returns it."""
    assert proc.stderr is not None
    fd, seen = proc.stderr.fileno(), b""
    deadline = time.monotonic() + timeout
    while text.encode() not in seen and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.05)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            seen += chunk
    assert text.encode() in seen, seen.decode(errors="replace")[-2000:]
    return seen.decode(errors="replace")


@pytest.mark.slow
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
