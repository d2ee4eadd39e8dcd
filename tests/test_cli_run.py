"""``qpctrl run|compare|list`` end to end (scenarios/cli.py, runner.py, plots.py).

Every shipped scenario is run headless on a short horizon (``--set duration=...``) and its outputs
are checked from the files alone: the closure (distance and angle of the two loop frames), the
limits (q within [lower, upper], |q̇| ≤ the model's velocity limits) and the target (the held
object's frame carried rigidly by the loop frames from the start) are recomputed here with pinocchio
at the NPZ's configurations; the CSV is read back and compared with the NPZ to the last bit; the PNG
figures are written and their axes' lines (as matplotlib held them at savefig) are the NPZ's arrays. Bad scenario files and overrides exit 2 with a message
naming the field and write nothing.
"""

from __future__ import annotations

import csv
import json
import re
import signal
import tomllib
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import matplotlib.figure
import matplotlib.image
import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

from qpctrl.control import Controller, StepResult, available_solvers
from qpctrl.models import Robot, available, from_urdf, load, resolve_path
from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.cli import Captured as Cli
from qpctrl.scenarios.cli import capture as cli

Array = npt.NDArray[np.float64]
StopQp = Callable[[int, str], None]  #: the conftest fixture ``stop_qp_at``

pytestmark = [  # qpsolvers' "exited with status ...", osqp's notices
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::PendingDeprecationWarning"),
]

#: shipped scenario -> (--set duration, [(a time at which its reference rests on a waypoint, which)])
SHORT: dict[str, tuple[float, list[tuple[float, int]]]] = {
    "point_to_point": (2.3, [(2.3, 0)]),  # 2 s move + 2 s hold
    "point_to_point_limits": (2.3, [(2.3, 0)]),  # 2 s move + 2 s hold
    "point_on_plane": (1.8, [(1.8, 0)]),  # 1.5 s move + 1.5 s hold
    "point_on_plane_tilting": (4.2, [(1.0, 0), (2.5, 1), (4.2, 2)]),  # 1 + 1.5 + 1.5 s, 1 s hold
    "passive_grasp_6dof": (1.8, [(1.8, 0)]),  # 1.5 s move + 0.5 s hold
    "benchmark": (2.6, [(2.5, 0)]),  # the first 1 s move and its 1.5 s hold
    # the barrier stops the first move short of its target (by design): the whole run, back home
    "limb_singularity": (5.0, [(5.0, 1)]),
    "fast_move": (0.6, [(0.6, 0)]),  # 0.1 s move + 0.5 s hold
    "talos_lift": (2.0, [(2.0, 0)]),  # 1.5 s lift + 0.5 s hold (TALOS's arms, a URDF robot)
    "joint_limit_optimisation": (3.0, [(3.0, 0)]),  # 2 s move + 1 s hold (000 Fig. 4-8)
}
#: shipped dynamic scenario -> (comparison runs, [(a time its reference rests on a waypoint, which,
#: the pose error there: m and rad)])
DYNAMIC: dict[str, tuple[set[str], list[tuple[float, int, float]]]] = {
    "dynamic_pid_step": ({"pd", "computed_torque"}, [(3.0, 0, 1e-6)]),  # a 1 cm step, 3 s
    # 1.5 s moves, 1 s and 1.5 s holds: 1.7e-5 rad left at the end of the first, still decaying
    "dynamic_pid_trajectory": ({"pd", "computed_torque"}, [(2.5, 0, 3e-5), (5.5, 1, 1e-5)]),
    "torque_limits": ({"computed_torque"}, [(2.0, 0, 1e-5)]),  # a 2 cm step at K_p = 1e4
}
CLOSURE_M = 1e-6  # 0.001 mm
CLOSURE_RAD = 1e-5
LIMIT_TOL = 1e-9  # runner.VIOLATION_TOL


# -- running the command line ---------------------------------------------------------------------
def sets(*items: str) -> list[str]:
    """``--set`` options."""
    return [arg for item in items for arg in ("--set", item)]


def run_args(scenario: str, out: Path, *overrides: str, quiet: bool = True) -> list[str]:
    args = ["run", scenario, "--out", str(out), *sets(*overrides)]
    return [*args, "--quiet"] if quiet else args


@dataclass
class DrawnAxes:
    """One matplotlib axes of a figure as it was written: its title and its lines (label, x, y)."""

    title: str
    lines: list[tuple[str, Array, Array]]


@dataclass
class ShippedRun:
    name: str
    out: Path
    result: Cli
    #: each figure the run wrote (by its file name): its axes' titles and line data at savefig
    drawn: dict[str, list[DrawnAxes]] = field(default_factory=dict)


_RUNS: dict[str, ShippedRun] = {}


@contextmanager
def figures_drawn() -> Iterator[dict[str, list[DrawnAxes]]]:
    """Record each figure matplotlib saves meanwhile (``Figure.savefig``): its axes' titles and
    lines, by the name of the file it becomes (a staged ``.joints.png.<token>.tmp``: joints.png)."""
    drawn: dict[str, list[DrawnAxes]] = {}
    original = matplotlib.figure.Figure.savefig

    def savefig(fig: matplotlib.figure.Figure, fname: Any, *args: Any, **kwargs: Any) -> None:
        found = re.match(r"^\.?(.*?\.png)", Path(str(fname)).name)
        drawn[found.group(1) if found else Path(str(fname)).name] = [
            DrawnAxes(
                ax.get_title(),
                [
                    (
                        str(line.get_label()),
                        np.asarray(line.get_xdata(), float),
                        np.asarray(line.get_ydata(), float),
                    )
                    for line in ax.get_lines()
                ],
            )
            for ax in fig.axes
        ]
        original(fig, fname, *args, **kwargs)

    matplotlib.figure.Figure.savefig = savefig  # type: ignore[method-assign,assignment]
    try:
        yield drawn
    finally:
        matplotlib.figure.Figure.savefig = original  # type: ignore[method-assign]


def shipped_run(name: str, factory: pytest.TempPathFactory) -> ShippedRun:
    """``qpctrl run NAME --set duration=...`` once per session (several tests read its outputs)."""
    if name not in _RUNS:
        out = factory.mktemp(name)
        overrides = [f"duration={SHORT[name][0]}"] if name in SHORT else []  # a dynamic one: whole
        with figures_drawn() as drawn:
            result = cli(run_args(name, out, *overrides))
        _RUNS[name] = ShippedRun(name, out, result, drawn)
    return _RUNS[name]


@pytest.fixture(params=sorted(SHORT))
def shipped(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> ShippedRun:
    return shipped_run(str(request.param), tmp_path_factory)


def metrics(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    return data


def npz(path: Path) -> dict[str, npt.NDArray[Any]]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def raw_toml(name: str) -> dict[str, Any]:
    text = resources.files("qpctrl.scenarios").joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text)


def limits_on(name: str, key: str) -> bool:
    """Whether the shipped scenario keeps ``controller.joint_limits`` / ``velocity_limits`` (default on)."""
    return bool(raw_toml(name).get("controller", {}).get(key, True))


# -- kinematics recomputed here -------------------------------------------------------------------
def held_robot(name: str, q0: Array) -> Robot:
    """The scenario's model grasping at the run's start configuration q0 (from the NPZ)."""
    s = spec.load(name)
    if s.urdf is not None:  # its URDF read by pinocchio, the kept joints by name
        u = s.urdf
        return from_urdf(
            resolve_path(u.path), contacts=u.loop, joints=u.joints, lock=u.locked
        ).grasp(q0)
    return load(s.model, **s.model_options).grasp(q0)


def frames(robot: Robot, q: Array) -> tuple[pin.SE3, pin.SE3]:
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = robot.loop_frames
    return data.oMf[model.getFrameId(a)].copy(), data.oMf[model.getFrameId(b)].copy()


def closure_errors(robot: Robot, q: Array) -> tuple[float, float]:
    """Distance (m) and angle (rad) between the two loop frames at q."""
    A, B = frames(robot, q)
    return (
        float(np.linalg.norm(A.translation - B.translation)),
        float(np.linalg.norm(pin.log3(A.rotation.T @ B.rotation))),
    )


def object_frame(robot: Robot, q0: Array, q: Array) -> tuple[Array, Array]:
    """The held object's frame at q: at q0 the contacts' midpoint with the base's orientation, then
    carried rigidly by each loop frame (position: the mean of the two; rotation: through frame A)."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    assert robot.contacts is not None
    ca, cb = (model.getFrameId(f) for f in robot.contacts)
    start = pin.SE3(np.eye(3), 0.5 * (data.oMf[ca].translation + data.oMf[cb].translation))
    A0, B0 = frames(robot, q0)
    A, B = frames(robot, q)
    via_a, via_b = A * A0.actInv(start), B * B0.actInv(start)
    return 0.5 * (via_a.translation + via_b.translation), np.array(via_a.rotation)


def target_error(name: str, robot: Robot, q0: Array, q: Array, waypoint: int) -> float:
    """Distance of the object at q to waypoint ``waypoint`` of the shipped file (read as TOML here)."""
    data = raw_toml(name)
    wp = data["task"]["waypoints"][waypoint]
    p0, R0 = object_frame(robot, q0, q0)
    p, R = object_frame(robot, q0, q)
    kind = data["task"]["type"]
    if kind == "point_to_point":
        return float(np.linalg.norm(p - (p0 + np.array(wp["offset"]))))
    if kind == "point_on_plane":
        u = np.array(wp["normal"]) / np.linalg.norm(wp["normal"])
        return abs(float(u @ (p - p0)) - float(wp.get("height", 0.0)))
    assert kind == "object_pose"
    R_target = pin.exp3(np.array(wp.get("rotation", [0.0, 0.0, 0.0]))) @ R0
    return max(
        float(np.linalg.norm(p - (p0 + np.array(wp["offset"])))),
        float(np.linalg.norm(pin.log3(R @ R_target.T))),
    )


#: compliance scenarios (002 §4), run whole by tests/test_compliance_runs.py
COMPLIANCE = ("mpcc_nao", "mpcc_planar", "mpcc_planar_paper_force")


# -- every shipped scenario -----------------------------------------------------------------------
def test_the_table_covers_every_shipped_scenario() -> None:
    assert sorted([*SHORT, *DYNAMIC, *COMPLIANCE]) == spec.shipped()
    assert all(spec.load(n).type == "kinematic" for n in SHORT)
    assert all(spec.load(n).type == "dynamic" for n in DYNAMIC)
    assert all(spec.load(n).type == "compliance" for n in COMPLIANCE)


def test_shipped_scenario_passes_its_checks(shipped: ShippedRun) -> None:
    res = shipped.result
    assert res.code == 0, res.out + res.err
    assert res.err == ""  # --quiet, no warning
    m = metrics(shipped.out)
    duration = SHORT[shipped.name][0]
    dt = float(raw_toml(shipped.name).get("controller", {}).get("dt", 0.01))
    assert m["passed"] is True and m["status"] == "ok"
    assert m["steps"] == m["steps_planned"] == round(duration / dt)
    assert all(c["ok"] for c in m["checks"].values()), m["checks"]
    expected = {"completed", "finite", "target_reached", "closure_position", "closure_rotation"}
    expected |= {"limit_violations"}
    if raw_toml(shipped.name).get("checks", {}).get("reference_violates"):
        expected |= {"reference_violates"}
    assert set(m["checks"]) == expected
    assert m["final_task_error"] <= 1e-4
    assert m["max_closure_position_error"] <= CLOSURE_M
    if limits_on(shipped.name, "joint_limits"):
        assert m["limit_violations"] == 0
    assert f"scenario {shipped.name} with daqp-direct: ok" in res.out


def test_metrics_agree_with_the_npz(shipped: ShippedRun) -> None:
    m = metrics(shipped.out)
    z = npz(shipped.out / "trajectory.npz")
    assert m["steps"] == len(z["t"])
    assert m["final_task_error"] == float(z["task_error"][-1])
    assert m["max_closure_position_error"] == float(z["closure_position"].max())
    assert m["max_closure_rotation_error"] == float(z["closure_rotation"].max())
    assert m["min_joint_limit_margin"] == float(z["limit_margin"].min())
    assert m["limit_violations"] == int(np.sum(z["violation"] > LIMIT_TOL))
    assert m["solve_time_us"]["median"] == pytest.approx(float(np.median(z["solve_time"])) * 1e6)
    for key, value in (("median", np.median), ("max", np.max)):
        assert m["step_time_us"][key] == pytest.approx(float(value(z["step_time"])) * 1e6)
    assert m["step_time_us"]["p90"] == pytest.approx(float(np.percentile(z["step_time"], 90)) * 1e6)
    assert m["step_time_us"]["median"] > m["solve_time_us"]["median"]  # the step holds the solve


#: scenarios whose moves are too fast for the paper's law (no projection of fast steps): its runs
#: ("pseudo", "joint limit motion") keep the loop within this (m, rad) instead
REFERENCE_FAST = {"fast_move": 1e-4}


def test_closure_recomputed_from_the_npz(shipped: ShippedRun) -> None:
    """≤ 0.001 mm and 0.01 mrad between the loop frames at every saved configuration (the paper's
    law on the fast scenario: 0.1 mm / 0.1 mrad, and more than the QP's 0.001 mm)."""
    for path in sorted(shipped.out.glob("trajectory*.npz")):
        z = npz(path)
        robot = held_robot(shipped.name, z["q0"])
        errors = np.array([closure_errors(robot, q) for q in [z["q0"], *z["q"]]])
        reference = path.name != "trajectory.npz"
        bound_m = REFERENCE_FAST.get(shipped.name, CLOSURE_M) if reference else CLOSURE_M
        bound_rad = REFERENCE_FAST.get(shipped.name, CLOSURE_RAD) if reference else CLOSURE_RAD
        assert errors[:, 0].max() <= bound_m, path.name
        assert errors[:, 1].max() <= bound_rad, path.name
        assert z["closure_position"].max() <= bound_m
        if reference and shipped.name in REFERENCE_FAST and "joint_limit" in path.name:
            assert errors[:, 0].max() > CLOSURE_M  # the projection is what the QP adds here


def test_no_limit_violated_recomputed_from_the_npz(shipped: ShippedRun) -> None:
    z = npz(shipped.out / "trajectory.npz")
    robot = held_robot(shipped.name, z["q0"])
    assert list(z["joint_names"]) == robot.joint_names
    assert np.array_equal(z["lower"], robot.lower) and np.array_equal(z["upper"], robot.upper)
    q, qdot = z["q"], z["qdot"]
    if limits_on(shipped.name, "joint_limits"):
        assert np.all(q >= robot.lower - LIMIT_TOL) and np.all(q <= robot.upper + LIMIT_TOL)
        assert np.all(z["violation"] <= LIMIT_TOL)
    if limits_on(shipped.name, "velocity_limits"):
        assert np.all(np.abs(qdot) <= robot.velocity_limit + LIMIT_TOL)
    margin = np.minimum(q - robot.lower, robot.upper - q).min(axis=1)
    np.testing.assert_allclose(z["limit_margin"], margin, rtol=0, atol=1e-12)
    # q̇ is the step's velocity: q_k = q_{k-1} + q̇_k dt
    dt = float(z["t"][0])
    steps = np.diff(np.vstack((z["q0"], q)), axis=0)
    np.testing.assert_allclose(steps, qdot * dt, rtol=0, atol=1e-12)


def test_target_reached_recomputed_from_the_npz(shipped: ShippedRun) -> None:
    z = npz(shipped.out / "trajectory.npz")
    robot = held_robot(shipped.name, z["q0"])
    tolerance = raw_toml(shipped.name)["checks"]["target_tolerance"]
    for t_rest, waypoint in SHORT[shipped.name][1]:
        k = int(np.argmin(np.abs(z["t"] - t_rest)))
        assert abs(z["t"][k] - t_rest) < 1e-9
        error = target_error(shipped.name, robot, z["q0"], z["q"][k], waypoint)
        assert error <= tolerance, (t_rest, waypoint, error)
    # and the run did move the object
    p0, _ = object_frame(robot, z["q0"], z["q0"])
    moved = max(float(np.linalg.norm(object_frame(robot, z["q0"], q)[0] - p0)) for q in z["q"])
    assert moved > 0.01


def test_csv_reads_back_as_the_npz(shipped: ShippedRun) -> None:
    paths = sorted(shipped.out.glob("trajectory*.csv"))
    names = {p.stem for p in paths}
    assert "trajectory" in names
    if raw_toml(shipped.name).get("outputs", {}).get("compare_reference", True):
        assert names == {"trajectory", "trajectory_pseudo", "trajectory_joint_limit_motion"}
    for path in paths:
        z = npz(path.with_suffix(".npz"))
        with path.open(newline="") as fh:
            header, *rows = list(csv.reader(fh))
        assert len(rows) == len(z["t"])
        col = {h: i for i, h in enumerate(header)}
        joints = [str(n) for n in z["joint_names"]]
        assert header == [
            "t",
            *(f"q:{n}" for n in joints),
            *(f"qdot:{n}" for n in joints),
            *(
                "task_error",
                "closure_position",
                "closure_rotation",
                "step_time_us",
                "solve_time_us",
            ),
            *("iterations", "violation", "limit_margin", "status"),
        ]

        def column(name: str, rows: list[list[str]] = rows, col: dict[str, int] = col) -> Array:
            return np.array([float(r[col[name]]) for r in rows])

        for key in ("t", "task_error", "closure_position", "closure_rotation", "violation"):
            assert np.array_equal(column(key), z[key]), (path.name, key)
        assert np.array_equal(column("limit_margin"), z["limit_margin"])
        for j, n in enumerate(joints):
            assert np.array_equal(column(f"q:{n}"), z["q"][:, j]), (path.name, n)
            assert np.array_equal(column(f"qdot:{n}"), z["qdot"][:, j]), (path.name, n)
        assert np.array_equal(column("solve_time_us"), z["solve_time"] * 1e6)
        assert np.array_equal(column("step_time_us"), z["step_time"] * 1e6)
        assert np.all(z["step_time"] >= z["solve_time"])  # the solve is a part of the step
        assert [int(r[col["iterations"]]) for r in rows] == z["iterations"].tolist()
        assert [r[col["status"]] for r in rows] == z["status"].tolist()


def test_plots_are_written_and_show_curves(shipped: ShippedRun) -> None:
    """joints.png and errors.png are written, and what they drew (each axes' lines as matplotlib
    held them when the file was saved) is the runs' recorded arrays: per joint panel q_j (000's
    numbering) a curve per run, t and q with the start (0, q0) first, and the joint's two limits
    as horizontal lines; the task error and the closure errors (+1e-16, on log axes) per run."""
    labels = ["qp"]
    if raw_toml(shipped.name).get("outputs", {}).get("compare_reference", True):
        labels += ["pseudo", "joint limit motion"]
    for name in ("joints.png", "errors.png"):
        path = shipped.out / name
        assert path.is_file() and path.stat().st_size > 0
        img = np.asarray(matplotlib.image.imread(path), dtype=float)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    runs = {
        label: npz(shipped.out / ("trajectory.npz" if label == "qp" else f"{comparison_stem(label.replace(' ', '_'))}.npz"))
        for label in labels
    }  # fmt: skip
    z = runs["qp"]
    names = [str(n) for n in z["joint_names"]]
    shown = raw_toml(shipped.name).get("outputs", {}).get("joints") or names
    panels = {ax.title: ax for ax in shipped.drawn["joints.png"] if ax.title}
    assert list(panels) == [f"q{names.index(n) + 1} ({n})" for n in shown]
    for n in shown:
        i = names.index(n)
        lines = panels[f"q{i + 1} ({n})"].lines
        curves = {label: (x, y) for label, x, y in lines if not label.startswith("_")}
        assert set(curves) == set(labels), n
        for label, run in runs.items():
            x, y = curves[label]
            np.testing.assert_array_equal(x, np.concatenate(([0.0], run["t"])))
            np.testing.assert_array_equal(y, np.concatenate(([run["q0"][i]], run["q"][:, i])))
        flat = sorted(
            float(y[0]) for label, _, y in lines if label.startswith("_") and np.ptp(y) == 0
        )
        limits = [float(v) for v in (z["lower"][i], z["upper"][i]) if np.isfinite(v)]
        assert flat == limits, n
    axes = {ax.title.split(" ")[0]: ax.lines for ax in shipped.drawn["errors.png"] if ax.title}
    assert set(axes) == {"task", "closure"}
    task = {label: (x, y) for label, x, y in axes["task"]}
    closure = {label: (x, y) for label, x, y in axes["closure"]}
    for label, run in runs.items():
        for curve, key in ((task[label], "task_error"),
                           (closure[f"{label}: position (m)"], "closure_position"),
                           (closure[f"{label}: rotation (rad)"], "closure_rotation")):  # fmt: skip
            np.testing.assert_array_equal(curve[0], run["t"])
            np.testing.assert_array_equal(curve[1], run[key] + 1e-16)


def test_limits_scenario_the_pseudoinverse_violates_and_the_qp_does_not(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    run = shipped_run("point_to_point_limits", tmp_path_factory)
    assert run.result.code == 0
    z = npz(run.out / "trajectory_pseudo.npz")
    robot = held_robot(run.name, z["q0"])
    outside = np.maximum(z["q"] - robot.upper, robot.lower - z["q"]).max(axis=1)
    assert outside.max() > 1e-3  # the pseudoinverse law leaves the range
    assert np.sum(outside > LIMIT_TOL) == int(np.sum(z["violation"] > LIMIT_TOL)) > 0
    qp = npz(run.out / "trajectory.npz")
    assert np.all(qp["q"] >= robot.lower - LIMIT_TOL) and np.all(qp["q"] <= robot.upper + LIMIT_TOL)
    assert np.all(np.abs(qp["qdot"]) <= robot.velocity_limit + LIMIT_TOL)
    m = metrics(run.out)
    assert m["checks"]["reference_violates"] == {
        "ok": True,
        "value": m["comparisons"]["pseudo"]["limit_violations"],
    }
    assert m["comparisons"]["pseudo"]["limit_violations"] > 0
    assert m["limit_violations"] == 0
    assert "pseudo" in run.result.out and "limit violations" in run.result.out


# -- determinism ----------------------------------------------------------------------------------
def test_two_cli_runs_are_bit_identical(tmp_path: Path) -> None:
    first, again = tmp_path / "first", tmp_path / "again"
    for out in (first, again):
        args = run_args("point_to_point_limits", out, "duration=2.3", "outputs.plots=false")
        assert cli(args).code == 0
    files = sorted(p.name for p in first.glob("trajectory*.npz"))
    assert files == sorted(p.name for p in again.glob("trajectory*.npz")) and len(files) == 3
    for name in files:
        a, b = npz(first / name), npz(again / name)
        assert a.keys() == b.keys()
        for key in a.keys() - {"solve_time", "step_time"}:
            assert np.array_equal(a[key], b[key]), (name, key)
    for name in (p.with_suffix(".csv").name for p in first.glob("trajectory*.npz")):
        rows_a = (first / name).read_text().splitlines()
        rows_b = (again / name).read_text().splitlines()
        header = rows_a[0].split(",")
        timed = {header.index("step_time_us"), header.index("solve_time_us")}

        def untimed(rows: list[str], timed: set[int] = timed) -> list[list[str]]:
            return [[v for i, v in enumerate(r.split(",")) if i not in timed] for r in rows]

        assert len(rows_a) > 1 and untimed(rows_a) == untimed(rows_b), name
    ma, mb = metrics(first), metrics(again)
    timed_figures = ("step_us_median", "step_us_p90", "step_us_max")  # (scenarios.stats)
    for m in (ma, mb):
        m.pop("solve_time_us")
        m.pop("step_time_us")
        assert m.pop("run_id")  # each run's own
        for c in (m, *m["comparisons"].values()):
            for key in timed_figures:
                c["figures"].pop(key)
        for c in m["comparisons"].values():
            c.pop("solve_time_us")
            c.pop("step_time_us")
    assert ma == mb


# -- interrupted and failed runs ------------------------------------------------------------------
@pytest.mark.parametrize("action", ["interrupt", "fail"])
def test_a_stopped_run_keeps_its_partial_results(
    action: str, tmp_path: Path, stop_qp_at: StopQp
) -> None:
    full = runner.run(spec.load("point_to_point", ["duration=1.0"]))
    k = 37
    stop_qp_at(k, action)  # a Ctrl-C during step 37 lets it finish: 38 steps are kept
    out = tmp_path / "out"
    overrides = ["duration=1.0"] + (["outputs.plots=false"] if action == "fail" else [])
    res = cli(run_args("point_to_point", out, *overrides))
    assert res.code == 1
    m = metrics(out)
    if action == "interrupt":
        k += 1
        assert m["status"] == f"interrupted at step {k}"
        assert "qpctrl: interrupted; finishing the step" in res.err
    else:
        assert m["status"].startswith(f"failed at step {k}: SolverError: ")
        assert "daqp-direct" in m["status"] and "forced failure" in m["status"]
    assert m["passed"] is False and m["checks"]["completed"]["ok"] is False
    assert m["steps"] == k and m["steps_planned"] == 100
    assert m["status"] in res.out
    z = npz(out / "trajectory.npz")
    assert len(z["t"]) == len(z["q"]) == len(z["status"]) == k
    assert np.array_equal(z["q"], full.q[:k]) and np.array_equal(z["t"], full.t[:k])
    with (out / "trajectory.csv").open(newline="") as fh:
        assert len(list(csv.reader(fh))) == k + 1
    if action == "interrupt":
        assert (out / "joints.png").is_file() and (out / "errors.png").is_file()
    # Ctrl-C stops the whole command: the comparison runs are not started after it
    expected = set() if action == "interrupt" else {"pseudo", "joint limit motion"}
    assert set(m["comparisons"]) == expected


def test_a_second_interrupt_stops_at_once_leaving_whole_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A first run writes its set; a second into the same folder gets Ctrl-C twice (the second
    a KeyboardInterrupt in its step): exit 130 at once, the first run's set as it was, no
    temporary file left."""
    out = tmp_path / "out"
    assert cli(run_args("point_to_point", out, "duration=0.3", "outputs.plots=false")).code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    step = Controller.step
    calls = [0]

    def twice(self: Controller, q: Array, dt: float | None = None) -> StepResult:
        calls[0] += 1
        if calls[0] == 5:
            signal.raise_signal(signal.SIGINT)  # the first: finish the step
            signal.raise_signal(signal.SIGINT)  # the second: stop now
        return step(self, q, dt)

    monkeypatch.setattr(Controller, "step", twice)
    res = cli(run_args("point_to_point", out, "duration=0.3"))
    assert res.code == 130 and "interrupted again: stopped at once" in res.err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("signals", [1, 2], ids=["once", "twice"])
def test_ctrl_c_while_writing_leaves_a_whole_set(
    signals: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C while the CSV is being written (the issue: a traceback, a CSV cut at 1318 of 30001
    lines, no metrics.json): once, the writing goes on and the new set is whole (every CSV row,
    metrics.json listing the files); twice, exit 130 and the previous set as it was."""
    out = tmp_path / "out"
    assert cli(run_args("point_to_point", out, "duration=0.3", "outputs.plots=false")).code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    rows = [0]
    real_writer = csv.writer

    class Interrupted:
        def __init__(self, fh: Any) -> None:
            self.inner = real_writer(fh)

        def writerow(self, row: Any) -> Any:
            rows[0] += 1
            if rows[0] == 50:
                for _ in range(signals):
                    signal.raise_signal(signal.SIGINT)
            return self.inner.writerow(row)

    monkeypatch.setattr(runner.csv, "writer", Interrupted)
    res = cli(run_args("point_to_point", out, "duration=1.0", "outputs.plots=false"))
    assert rows[0] >= 50 and "Traceback" not in res.err
    if signals == 2:
        assert res.code == 130 and "interrupted again: stopped at once" in res.err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
        return
    m = metrics(out)
    assert m["steps"] == m["steps_planned"] == 100
    assert sorted(m["files"]) == sorted(p.name for p in out.iterdir())
    with (out / "trajectory.csv").open() as fh:
        assert sum(1 for _ in fh) == 101  # the header and every step


# -- a target out of reach ------------------------------------------------------------------------
BASE = """\
name = "bad"
model = "nao_t14"
duration = 0.8

[initial]
RShoulderPitch = 0.3
LShoulderPitch = 0.3
RShoulderRoll = -0.2
LShoulderRoll = 0.2
RElbowYaw = 1.0
LElbowYaw = -1.0
RElbowRoll = 0.8
LElbowRoll = -0.8

[controller]
dt = 0.01
null_space = false  # a soft task alone: no compromise with the criterion

[task]
type = "point_to_point"

[[task.waypoints]]
offset = [0.0, 0.01, 0.0]
duration = 0.3
"""


def edited(edits: Sequence[tuple[str, str]]) -> str:
    text = BASE
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


FAR = [
    ("offset = [0.0, 0.01, 0.0]", "offset = [0.2, 0.0, 0.0]"),
    ("duration = 0.8", "duration = 0.7"),
]
FAR += [("duration = 0.3", "duration = 0.5\nhold = 0.2")]


def object_points(out: Path, name: str) -> tuple[Array, Array, Array]:
    """The object point at every step of the run in ``out`` (recomputed), the target and t."""
    z = npz(out / name)
    robot = load("nao_t14").grasp(z["q0"])
    p0, _ = object_frame(robot, z["q0"], z["q0"])
    points = np.array([object_frame(robot, z["q0"], q)[0] for q in z["q"]])
    return points, p0 + np.array([0.2, 0.0, 0.0]), z["t"]


_FAR: list[tuple[Path, Cli]] = []


def far_run(factory: pytest.TempPathFactory) -> tuple[Path, Cli]:
    """``qpctrl run`` on BASE with the target 0.2 m away (out of reach), once per session."""
    if not _FAR:
        root = factory.mktemp("far")
        (root / "far.toml").write_text(edited(FAR))
        out = root / "out"
        args = ["run", str(root / "far.toml"), "--out", str(out), "--quiet"]
        _FAR.append((out, cli([*args, "--set", "outputs.plots=false"])))
    return _FAR[0]


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the pseudoinverse law
def test_a_target_out_of_reach_warns_and_reports_the_closest_point(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    out, res = far_run(tmp_path_factory)
    assert res.code == 1  # the run completed, its checks failed
    assert "warning: target not reached" in res.err and "closest" in res.err
    m = metrics(out)
    assert m["status"] == "ok" and m["steps"] == m["steps_planned"] == 70
    assert m["checks"]["target_reached"]["ok"] is False
    assert m["checks"]["target_reached"]["value"] > 0.1
    assert any(w.startswith("target not reached") for w in m["warnings"])
    closest = m["closest"]
    assert set(closest) == {"distance_to_final_target", "t", "object_point"}
    assert len(closest["object_point"]) == 3
    # the point reported is the object's at the step reported
    points, _, t = object_points(out, "trajectory.npz")
    k = int(np.argmin(np.abs(t - closest["t"])))
    np.testing.assert_allclose(closest["object_point"], points[k], rtol=0, atol=1e-9)
    assert "check target_reached       FAILED" in res.out


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_the_closest_point_reported_is_the_nearest_to_the_target(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    out, res = far_run(tmp_path_factory)
    assert res.code == 1
    points, target, _ = object_points(out, "trajectory.npz")
    distance = np.linalg.norm(points - target, axis=1)
    closest = metrics(out)["closest"]
    reported = float(np.linalg.norm(np.array(closest["object_point"]) - target))
    assert reported <= distance.min() + 1e-6
    assert closest["distance_to_final_target"] == pytest.approx(distance.min(), abs=1e-6)


# -- bad input ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bad:
    id: str
    fragments: tuple[str, ...]
    edits: tuple[tuple[str, str], ...] = ()
    args: tuple[str, ...] = ()
    scenario: str | None = None  # a shipped name instead of the edited file


ELBOW = (f"{np.deg2rad(2.0):.6g}", f"{np.deg2rad(88.5):.6g}")  # RElbowRoll: 2..88.5°
WAYPOINT = "[[task.waypoints]]\noffset = [0.0, 0.01, 0.0]\nduration = 0.3\n"
TASK = '[task]\ntype = "point_to_point"\n\n' + WAYPOINT
BAD = [
    Bad("top-level-typo", ("scenario: unknown key 'duraton'", "did you mean 'duration'"),
        (("duration = 0.8", "duraton = 0.5"),)),
    Bad("controller-typo", ("controller: unknown key 'dtt'", "did you mean 'dt'"),
        (("dt = 0.01", "dtt = 0.01"),)),
    Bad("controller-key-unknown", ("controller: unknown key 'speed'", "valid: solver, dt"),
        (("dt = 0.01", "speed = 2"),)),
    Bad("dt-string", ("controller.dt: expected a finite number > 0 (s)", "'fast'"),
        (("dt = 0.01", 'dt = "fast"'),)),
    Bad("dt-zero", ("controller.dt: expected a finite number > 0 (s)", "got 0"),
        (("dt = 0.01", "dt = 0"),)),
    Bad("dt-negative", ("controller.dt: expected a finite number > 0 (s)", "-0.01"),
        (("dt = 0.01", "dt = -0.01"),)),
    Bad("dt-nan", ("controller.dt: expected a finite number", "nan"), (("dt = 0.01", "dt = nan"),)),
    Bad("duration-negative", ("duration: expected a finite number in (0, 1e+06] (s)", "-1.0"),
        (("duration = 0.8", "duration = -1.0"),)),
    Bad("duration-bool", ("duration: expected a finite number", "True"),
        (("duration = 0.8", "duration = true"),)),
    Bad("name-not-string", ("name: expected a string", "3"), (('name = "bad"', "name = 3"),)),
    Bad("task-type", ("task.type: expected 'point_on_plane' or 'point_to_point' or 'object_pose'",
                      "got 'point_to_pont'; did you mean 'point_to_point'"),
        (('type = "point_to_point"', 'type = "point_to_pont"'),)),
    Bad("task-key", ("task: unknown key 'gian'", "did you mean 'gain'"),
        (('type = "point_to_point"', 'type = "point_to_point"\ngian = 2.0'),)),
    Bad("task-priority", ("task.priority: expected 'hard' or 'soft'", "'urgent'"),
        (('type = "point_to_point"', 'type = "point_to_point"\npriority = "urgent"'),)),
    Bad("task-missing", ("scenario: missing required key 'task'",), ((TASK, ""),)),
    Bad("waypoints-missing", ("task.waypoints: expected at least one",), ((WAYPOINT, ""),)),
    Bad("zero-normal", ("task.waypoints[0].normal: expected a non-zero vector", "[0.0, 0.0, 0.0]"),
        (('type = "point_to_point"', 'type = "point_on_plane"'),
         ("offset = [0.0, 0.01, 0.0]", "normal = [0.0, 0.0, 0.0]"))),
    Bad("waypoint-typo", ("task.waypoints[0]: unknown key 'ofset'", "did you mean 'offset'"),
        (("offset = [0.0, 0.01, 0.0]", "ofset = [0.0, 0.01, 0.0]"),)),
    Bad("offset-length", ("task.waypoints[0].offset: expected a list of 3 numbers", "[0.0, 0.01]"),
        (("offset = [0.0, 0.01, 0.0]", "offset = [0.0, 0.01]"),)),
    Bad("offset-entry", ("task.waypoints[0].offset[1]: expected a finite number", "'y'"),
        (("offset = [0.0, 0.01, 0.0]", 'offset = [0.0, "y", 0.0]'),)),
    Bad("waypoint-duration", ("task.waypoints[0].duration: expected a finite number in (0", "0.0"),
        (("duration = 0.3", "duration = 0.0"),)),
    Bad("waypoint-hold", ("task.waypoints[0].hold: expected a finite number in [0", "-1.0"),
        (("duration = 0.3", "duration = 0.3\nhold = -1.0"),)),
    Bad("waypoint-profile", ("task.waypoints[0].profile: expected 'min_jerk' or 'linear' or 'step'", "'cubic'"),
        (("duration = 0.3", 'duration = 0.3\nprofile = "cubic"'),)),
    Bad("on-conflict", ("controller.on_conflict: expected 'raise' or 'soften'", "'ignore'"),
        (("dt = 0.01", 'dt = 0.01\non_conflict = "ignore"'),)),
    Bad("checks-int", ("checks.max_violations: expected an integer", "0.5"),
        (("duration = 0.3\n", "duration = 0.3\n\n[checks]\nmax_violations = 0.5\n"),)),
    Bad("outputs-bool", ("outputs.npz: expected true or false", "'yes'"),
        (("duration = 0.3\n", 'duration = 0.3\n\n[outputs]\nnpz = "yes"\n'),)),
    Bad("initial-outside-limits",
        ("initial.RElbowRoll: 0 rad is outside the joint's limits", f"[{ELBOW[0]}, {ELBOW[1]}]"),
        (("RElbowRoll = 0.8", "RElbowRoll = 0.0"),)),
    Bad("initial-above-limits", ("initial.RElbowRoll: 2 rad is outside", f"[{ELBOW[0]}, {ELBOW[1]}]"),
        (("RElbowRoll = 0.8", "RElbowRoll = 2.0"),)),
    Bad("initial-unknown-joint", ("initial.RElboRoll: unknown joint", "closest: 'RElbowRoll'"),
        (("RElbowRoll = 0.8", "RElboRoll = 0.8"),)),
    Bad("initial-value-type", ("initial.RElbowRoll: expected a finite number", "'bent'"),
        (("RElbowRoll = 0.8", 'RElbowRoll = "bent"'),)),
    Bad("unknown-model", ("model: unknown model 'nao_t15'", "did you mean 'nao_t14'"),
        (('model = "nao_t14"', 'model = "nao_t15"'),)),
    Bad("model-table-without-name", ("model.name: missing",),
        (('model = "nao_t14"', 'model = { axis = "wrist" }'),)),
    Bad("model-option-typo", ("model: unknown key 'axes'", "did you mean 'axis'"),
        (('model = "nao_t14"', 'model = { name = "nao_t14", axes = "wrist" }'),)),
    Bad("model-option-unsupported", ("model.axis: 'nao_t14' takes no option",
                                     "nao_t14_passive_grasp: axis"),
        (('model = "nao_t14"', 'model = { name = "nao_t14", axis = "wrist" }'),)),
    Bad("invalid-toml", ("not valid TOML",), (("duration = 0.8", "duration = = 0.5"),)),
    Bad("set-without-equals", ("--set: expected key=value", "'duration'"), args=("--set", "duration")),
    Bad("set-index", ("--set task.waypoints.2: expected an index below 1", "'2'"),
        args=("--set", "task.waypoints.2.duration=1.0")),
    Bad("set-not-a-table", ("--set duration.x", "'duration' is not a table"),
        args=("--set", "duration.x=1")),
    Bad("set-unknown-key", ("controller: unknown key 'gain'",), args=("--set", "controller.gain=2")),
    Bad("set-wrong-type", ("controller.dt: expected a finite number > 0", "'fast'"),
        args=("--set", "controller.dt=fast")),
    Bad("unknown-solver", ("--solver: unknown solver 'daqq'", "daqp-direct", "reference"),
        args=("--solver", "daqq")),
    Bad("unknown-scenario", ("unknown scenario 'point_to_pint'", "did you mean 'point_to_point'"),
        scenario="point_to_pint"),
    Bad("missing-file", ("scenario: no file", "missing.toml"), scenario="missing.toml"),
    # a dynamic scenario's scheme: refused before anything runs or is written
    Bad("dynamic-scheme-size", ("dynamics.actuated: expected 6 joints", "got 2"),
        args=("--set", "dynamics.actuated=[1,2]"), scenario="dynamic_pid_step"),
    Bad("dynamic-scheme-singular", ("dynamics.actuated: singular at the initial configuration", "G_p is singular"),
        args=("--set", "initial.RWristYaw=0.0", "--set", "initial.LWristYaw=0.0"), scenario="dynamic_pid_step"),
    Bad("dynamic-table-on-a-kinematic-scenario", ("dynamics: a dynamic scenario's table",),
        args=("--set", "dynamics.kp=1.0"), scenario="point_to_point"),
    Bad("dynamic-baumgarte", ("dynamics.baumgarte: 5000 rad/s with controller.dt 0.001 s",),
        args=("--set", "dynamics.baumgarte=5000.0"), scenario="dynamic_pid_step"),
    # each class of number within its range (qpctrl.checks): a weight, a mass, the gravity, steps
    Bad("task-weight-zero", ("task.weight: expected a finite number in [1e-06, 1e+06]: a cost "
                             "term's weight", "got 0"), args=("--set", "task.weight=0")),
    Bad("damping-huge", ("controller.damping: expected a finite number in [0, 1e+06]", "1e+308"),
        args=("--set", "controller.damping=1e308")),
    Bad("dynamic-mass", ("dynamics.object_mass: expected a finite number in [0, 10000] (kg)",
                         "got 1e+300"), args=("--set", "dynamics.object_mass=1e300"),
        scenario="dynamic_pid_step"),
    Bad("dynamic-gravity", ("dynamics.gravity: expected 3 numbers of magnitude in [0, 100] m/s²",
                            "(magnitude 1000)"), args=("--set", "dynamics.gravity=[0, 0, -1000]"),
        scenario="dynamic_pid_step"),
    Bad("steps", ("controller.dt: 1e-09 s gives more than 1e+06 steps",),
        args=("--set", "controller.dt=1e-9")),
    Bad("outputs-joint-typo", ("outputs.joints[0]: unknown joint 'RElbowRol'",
                               "closest: 'RElbowRoll'"), args=("--set", 'outputs.joints=["RElbowRol"]')),
]  # fmt: skip


def assert_bad(res: Cli, fragments: Sequence[str], out: Path, command: str = "run") -> None:
    assert res.code == 2, res.out + res.err
    assert res.err.startswith(f"qpctrl {command}: ") and res.err.count("\n") == 1, res.err
    for fragment in fragments:
        assert fragment in res.err, (fragment, res.err)
    assert "Traceback" not in res.err and res.out == ""
    assert not out.exists()  # nothing written


def test_the_base_file_of_the_bad_cases_runs(tmp_path: Path) -> None:
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    out = tmp_path / "out"
    res = cli(["run", str(path), "--out", str(out), "--quiet", "--set", "outputs.plots=false"])
    assert res.code == 0, res.out + res.err
    assert metrics(out)["passed"] is True


@pytest.mark.parametrize("case", BAD, ids=[c.id for c in BAD])
def test_bad_input_exits_2_naming_the_field(case: Bad, tmp_path: Path) -> None:
    if case.scenario is None or case.scenario.endswith(".toml"):
        path = tmp_path / (case.scenario or "scenario.toml")
        if case.scenario is None:
            path.write_text(edited(case.edits))
        scenario = str(path)
    else:
        scenario = case.scenario
    out = tmp_path / "out"
    res = cli(["run", scenario, "--out", str(out), "--quiet", *case.args])
    assert_bad(res, case.fragments, out)


def test_a_file_that_is_not_utf8_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace('name = "bad"', 'name = "caf\xe9"').encode("latin-1"))
    out = tmp_path / "out"
    assert_bad(cli(["run", str(path), "--out", str(out), "--quiet"]), ("UTF-8",), out)


def test_a_dt_too_small_to_count_steps_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = cli(run_args("point_to_point", out, "controller.dt=1e-320"))
    assert_bad(res, ("controller.dt",), out)


def test_an_unknown_solver_in_the_file_names_the_field(tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(edited([("dt = 0.01", 'dt = 0.01\nsolver = "daqq"')]))
    out = tmp_path / "out"
    res = cli(["run", str(path), "--out", str(out), "--quiet"])
    assert_bad(res, ("controller.solver", "'daqq'"), out)


def test_the_docstring_example_with_one_initial_joint_runs(tmp_path: Path) -> None:
    text = edited([("RElbowRoll = 0.8\n", ""), ("RShoulderPitch = 0.3\n", "")])
    for joint in ("LShoulderPitch", "RShoulderRoll", "LShoulderRoll", "RElbowYaw", "LElbowYaw"):
        text = "\n".join(line for line in text.splitlines() if not line.startswith(joint)) + "\n"
    text = text.replace("LElbowRoll = -0.8\n", "RShoulderPitch = 0.3\n")
    assert "[initial]\nRShoulderPitch = 0.3\n" in text
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    out = tmp_path / "out"
    res = cli(["run", str(path), "--out", str(out), "--quiet", "--set", "outputs.plots=false"])
    assert res.code == 0, res.err


# -- defaults of run ------------------------------------------------------------------------------
def test_run_writes_under_out_scenario_solver_by_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    overrides = sets("duration=1.8", "outputs.plots=false", "outputs.compare_reference=false")
    res = cli(["run", "point_on_plane", "--quiet", *overrides])
    assert res.code == 0
    out = tmp_path / "out" / "point_on_plane" / "daqp-direct"
    assert {p.name for p in out.iterdir()} == {"trajectory.npz", "trajectory.csv", "metrics.json"}
    assert metrics(out)["files"] == ["trajectory.csv", "trajectory.npz", "metrics.json"]
    assert str(out.relative_to(tmp_path) / "trajectory.npz") in res.out


def test_run_with_the_reference_law(tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    res = cli(
        [
            *run_args("point_to_point", ref, "duration=2.3", "outputs.plots=false"),
            "--solver",
            "reference",
        ]
    )
    assert res.code == 0, res.out
    m = metrics(ref)
    assert m["solver"] == "reference" and m["label"] == "reference" and m["comparisons"] == {}
    assert "limit_violations" not in m["checks"]  # the reference law has no limits to keep
    assert {p.name for p in ref.glob("trajectory*")} == {"trajectory.npz", "trajectory.csv"}


# -- progress bar ---------------------------------------------------------------------------------
def test_progress_bar_on_stderr_unless_quiet(tmp_path: Path) -> None:
    sets = ("duration=1.8", "outputs.plots=false")
    loud = cli(run_args("point_on_plane", tmp_path / "loud", *sets, quiet=False))
    quiet = cli(run_args("point_on_plane", tmp_path / "quiet", *sets))
    assert loud.code == quiet.code == 0
    for label in ("qp", "pseudo", "joint limit motion"):
        assert f"{label}: " in loud.err
    assert "step" in loud.err and "%|" in loud.err and "/180" in loud.err
    assert quiet.err == ""
    checks = [line for line in loud.out.splitlines() if line.startswith("  check")]
    assert len(checks) == 6 and checks == [
        line for line in quiet.out.splitlines() if line.startswith("  check")
    ]


# -- compare --------------------------------------------------------------------------------------
def test_compare_prints_one_row_per_solver_matching_separate_runs(tmp_path: Path) -> None:
    solvers = ["daqp-direct", "osqp", "reference"]
    cmp_out = tmp_path / "compare"
    args = ["compare", "point_to_point", "--solvers", ",".join(solvers), *sets("duration=2.5")]
    res = cli([*args, "--out", str(cmp_out), "--quiet"])
    assert res.code == 0, res.out + res.err
    assert res.err == ""
    lines = res.out.splitlines()
    assert lines[0].startswith("scenario point_to_point (nao_t14): 250 steps, dt 0.01 s; step = ")
    header = lines[1]
    for column in ("solver", "status", "task error", "closure m", "closure rad", "margin rad"):
        assert column in header
    assert "violations" in header and "step µs" in header and "solve µs" in header
    rows = {line.split()[0]: line.split() for line in lines[3:]}
    assert list(rows) == solvers
    for s in solvers:
        out = tmp_path / s
        overrides = ("duration=2.5", "outputs.plots=false", "outputs.compare_reference=false")
        single = cli([*run_args("point_to_point", out, *overrides), "--solver", s])
        assert single.code == 0, single.out
        m = metrics(out)
        row = rows[s]
        assert row[1] == "ok"
        assert row[2] == f"{m['final_task_error']:.3g}"
        assert row[3] == f"{m['max_closure_position_error']:.2e}"
        assert row[4] == f"{m['max_closure_rotation_error']:.2e}"
        assert row[5] == f"{m['min_joint_limit_margin']:.4f}"
        assert int(row[6]) == m["limit_violations"] == 0
        assert float(row[7]) > 0 and float(row[8]) >= float(row[7])  # median, p90 µs per step
        assert 0 < float(row[9]) <= float(row[7])  # the solver's own solve, within the step
        a, b = npz(cmp_out / f"trajectory_{s}.npz"), npz(out / "trajectory.npz")
        for key in a.keys() - {"solve_time", "step_time"}:
            assert np.array_equal(a[key], b[key]), (s, key)


def test_compare_with_a_failing_solver_exits_1(tmp_path: Path, stop_qp_at: StopQp) -> None:
    stop_qp_at(20, "fail")
    args = ["compare", "point_to_point", "--solvers", "daqp-direct,reference", "--quiet"]
    res = cli([*args, *sets("duration=0.5")])
    assert res.code == 1
    rows = {line.split()[0]: line.split() for line in res.out.splitlines()[3:]}
    assert rows["daqp-direct"][1] == "FAILED" and rows["reference"][1] == "ok"
    assert "daqp-direct: failed at step 20: SolverError" in res.err


@pytest.mark.parametrize(
    ("solvers", "fragment"),
    [("daqp-direct,nope", "--solvers: unknown solver 'nope'"), (",", "--solvers: expected")],
)
def test_compare_bad_solvers_exit_2(solvers: str, fragment: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = cli(["compare", "point_to_point", "--solvers", solvers, "--out", str(out), "--quiet"])
    assert_bad(res, (fragment,), out, command="compare")


def test_compare_bad_scenario_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["compare", "point_to_point", "--solvers", "osqp", "--out", str(out)]
    res = cli([*args, *sets("controller.dt=0")])
    assert_bad(res, ("controller.dt: expected a finite number > 0 (s)",), out, command="compare")


# -- list -----------------------------------------------------------------------------------------
def test_list_names_scenarios_models_and_solvers() -> None:
    res = cli(["list"])
    assert res.code == 0 and res.err == ""
    lines = res.out.splitlines()
    models_at, solvers_line = lines.index("models:"), lines[-1]
    assert lines[0] == "scenarios:"
    listed = [line.split()[0] for line in lines[1:models_at]]
    shipped = sorted(p.name[:-5] for p in resources.files("qpctrl.scenarios").iterdir()
                     if p.name.endswith(".toml"))  # fmt: skip
    assert listed == shipped == sorted([*SHORT, *DYNAMIC, *COMPLIANCE])
    assert [line.split()[0] for line in lines[models_at + 1 : -1]] == available()
    assert solvers_line.startswith("solvers: ")
    assert solvers_line[len("solvers: ") :].split(", ") == available_solvers()
    for line in lines[1:models_at]:  # each scenario with its model and description
        name, model = line.split()[:2]
        assert model == spec.load(name).model and spec.load(name).description in line
        assert ("(dynamic)" in line) == (name in DYNAMIC)
        assert ("(compliance)" in line) == (name in COMPLIANCE)


# -- dynamic scenarios (000 §4, Fig. 10): the closed chain simulated under the torques ------------
#: the dynamic scenarios' CLI runs: Fig. 10's step and trajectory (15 s and 27 s of Python
#: torque-level steps) in the slow tier; in the fast tier their runs in process
#: (tests/test_scenarios.py) and torque_limits here
DYNAMIC_RUNS = [pytest.param(n, marks=pytest.mark.slow) if n.startswith("dynamic_pid") else n
                for n in sorted(DYNAMIC)]  # fmt: skip


@pytest.fixture(params=DYNAMIC_RUNS)
def dynamic(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> ShippedRun:
    return shipped_run(str(request.param), tmp_path_factory)


def actuators(name: str) -> tuple[Robot, list[int]]:
    """The scenario's model (its own grasp) and its actuated joints' indices, from the TOML."""
    s = spec.load(name)
    robot = load(s.model, **s.model_options)
    scheme = raw_toml(name)["dynamics"]["actuated"]
    return robot, [int(j) - 1 if isinstance(j, int) else robot.joint_names.index(j) for j in scheme]


def comparison_stem(label: str) -> str:
    return f"trajectory_{label}"


def test_dynamic_scenario_passes_its_checks_with_its_outputs(dynamic: ShippedRun) -> None:
    res = dynamic.result
    assert res.code == 0, res.out + res.err
    assert res.err == ""
    m = metrics(dynamic.out)
    data = raw_toml(dynamic.name)
    assert m["passed"] is True and m["status"] == "ok"
    assert m["steps"] == m["steps_planned"] == round(data["duration"] / data["controller"]["dt"])
    expected = {"completed", "finite", "target_reached", "closure_position", "closure_rotation",
                "limit_violations", "effort_limits"}  # fmt: skip
    if data["checks"].get("law_saturates"):
        expected |= {"law_saturates"}
    assert set(m["checks"]) == expected and all(c["ok"] for c in m["checks"].values())
    runs, _ = DYNAMIC[dynamic.name]
    labels = {"pd": "pd", "computed_torque": "computed torque"}
    assert set(m["comparisons"]) == {labels[r] for r in runs}
    files = {p.name for p in dynamic.out.iterdir()}
    stems = {"trajectory"} | {comparison_stem(r) for r in runs}
    assert files == {"metrics.json", "joints.png", "errors.png", "torques.png"} | {
        f"{s}.{ext}" for s in stems for ext in ("npz", "csv")
    }
    assert f"scenario {dynamic.name} with daqp-direct: ok" in res.out
    assert m["dynamics"]["law"] == "torque QP (daqp-direct)"
    assert (
        m["comparisons"].get(
            "computed torque", {"dynamics": {"law": "computed torque (000 Fig. 10)"}}
        )["dynamics"]["law"]
        == "computed torque (000 Fig. 10)"
    )


def test_dynamic_runs_recomputed_from_the_npz(dynamic: ShippedRun) -> None:
    """The torque QP's run, from its files alone: the loop closed at every saved configuration, the
    joint and velocity limits and the model's effort limits held, the metrics as the arrays give
    them, and the target reached at each rest (the object's frame recomputed with pinocchio)."""
    z = npz(dynamic.out / "trajectory.npz")
    m = metrics(dynamic.out)
    robot, driven = actuators(dynamic.name)
    held = held_robot(dynamic.name, z["q0"])
    assert list(z["torque_names"]) == [robot.joint_names[i] for i in driven]
    effort = robot.effort_limit[driven]
    assert np.array_equal(z["effort"], effort)
    errors = np.array([closure_errors(held, q) for q in z["q"]])
    assert errors[:, 0].max() <= CLOSURE_M and errors[:, 1].max() <= CLOSURE_RAD
    q, qd, tau = z["q"], z["qdot"], z["tau"]
    assert np.all(q >= held.lower - LIMIT_TOL) and np.all(q <= held.upper + LIMIT_TOL)
    assert np.all(np.abs(qd) <= held.velocity_limit + LIMIT_TOL)
    assert np.all(np.abs(tau) <= effort * (1 + 1e-9))
    assert np.array_equal(z["tau_asked"], tau)  # the QP's torques are applied as they are
    ratio = np.abs(tau) / effort
    assert m["max_torque_ratio"] == pytest.approx(float(ratio.max()), rel=1e-12)
    assert m["steps_saturated"] == int(np.sum(np.any(ratio >= 1 - 1e-9, axis=1)))
    assert m["effort_violations"] == 0
    assert m["final_pose_error"] == m["final_task_error"] == float(z["task_error"][-1])
    assert m["max_closure_drift"]["position_m"] == float(z["closure_position"].max())
    # the t column: the samples after the start, at 1 kHz
    np.testing.assert_allclose(z["t"], 1e-3 * np.arange(1, len(z["t"]) + 1), rtol=0, atol=1e-12)
    for t_rest, waypoint, tolerance in DYNAMIC[dynamic.name][1]:
        k = int(np.argmin(np.abs(z["t"] - t_rest)))
        assert abs(z["t"][k] - t_rest) < 1e-9
        error = target_error(dynamic.name, held, z["q0"], q[k], waypoint)
        assert error <= tolerance, (t_rest, waypoint, error)


def test_dynamic_csv_reads_back_as_the_npz(dynamic: ShippedRun) -> None:
    for path in sorted(dynamic.out.glob("trajectory*.csv")):
        z = npz(path.with_suffix(".npz"))
        with path.open(newline="") as fh:
            header, *rows = list(csv.reader(fh))
        joints = [str(n) for n in z["joint_names"]]
        driven = [str(n) for n in z["torque_names"]]
        assert header[: 1 + 2 * len(joints) + 2 * len(driven)] == [
            "t", *(f"q:{n}" for n in joints), *(f"qdot:{n}" for n in joints),
            *(f"tau:{n}" for n in driven), *(f"tau_asked:{n}" for n in driven),
        ]  # fmt: skip
        col = {h: i for i, h in enumerate(header)}
        assert len(rows) == len(z["t"])
        for j, n in enumerate(driven):
            assert np.array_equal([float(r[col[f"tau:{n}"]]) for r in rows], z["tau"][:, j])
            assert np.array_equal(
                [float(r[col[f"tau_asked:{n}"]]) for r in rows], z["tau_asked"][:, j]
            )
        assert np.array_equal([float(r[col["task_error"]]) for r in rows], z["task_error"])


def pose_errors(name: str, z: dict[str, Any], rows: Sequence[int] = (-1,)) -> np.ndarray:
    """The final waypoint's pose error (max of m and rad) at the rows ``rows`` (the last by
    default), recomputed (the checks read two rows at most: not every one of the thousands)."""
    held = held_robot(name, z["q0"])
    last = len(raw_toml(name)["task"]["waypoints"]) - 1
    return np.array([target_error(name, held, z["q0"], z["q"][k], last) for k in rows])


def test_fig10_the_integral_term_removes_the_offset_a_pd_leaves(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """000 Fig. 10 on a step: the controller's model holds 0.09 kg where the plant holds 0.1 kg. The
    PD (K_i = 0) settles with an offset, the PID through the torque QP and through the closed-loop
    inverse model (computed torque) converge to the target: recomputed from the NPZs."""
    run = shipped_run("dynamic_pid_step", tmp_path_factory)
    pid, pd, ct = (
        pose_errors(run.name, npz(run.out / f"{stem}.npz"), rows=(-1000, -1))
        for stem in ("trajectory", "trajectory_pd", "trajectory_computed_torque")
    )
    assert pd[-1] > 5e-4  # the offset: the 10 g the model misses, held by the PD's stiffness
    # (index 0: the row 1 s before the end, 1000 samples at 1 kHz)
    assert abs(pd[-1] - pd[0]) < 1e-2 * pd[-1]  # settled, not converging
    assert pid[-1] < 1e-6 and pid[-1] < 1e-3 * pd[-1]
    assert ct[-1] < 1e-5 and ct[-1] < 1e-2 * pd[-1]
    assert pid[-1] < pid[0] * 0.1  # still decaying (58× over the last second), no offset


def test_fig10_the_computed_torque_law_passes_the_velocity_limits(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """000 Fig. 10's step: metrics.json's ``velocity_excursions`` of each law (the steps at which a
    joint's |q̇| passes the model's velocity limit, the largest excess, per joint) recounted from
    the recorded q̇ and the model's limits: the torque QP and the PD through it keep them, the
    computed-torque law (which does not know them) passes them on 52 steps, by up to 5.05 rad/s."""
    run = shipped_run("dynamic_pid_step", tmp_path_factory)
    robot, _ = actuators(run.name)
    limit = robot.velocity_limit
    m = metrics(run.out)
    for stem, figures in (
        ("trajectory", m),
        ("trajectory_pd", m["comparisons"]["pd"]),
        ("trajectory_computed_torque", m["comparisons"]["computed torque"]),
    ):
        excess = np.abs(npz(run.out / f"{stem}.npz")["qdot"]) - limit
        over = excess > LIMIT_TOL
        got = figures["velocity_excursions"]
        assert got["steps"] == int(np.sum(over.any(axis=1))), stem
        assert got["max_excess_rad_s"] == pytest.approx(max(0.0, float(excess.max())), abs=1e-12)
        assert got["joints"] == {
            robot.joint_names[j]: {
                "steps": int(over[:, j].sum()),
                "max_excess_rad_s": pytest.approx(float(excess[:, j].max()), abs=1e-12),
            }
            for j in np.flatnonzero(over.any(axis=0))
        }, stem
    assert m["velocity_excursions"]["steps"] == 0
    assert m["comparisons"]["pd"]["velocity_excursions"]["steps"] == 0
    law = m["comparisons"]["computed torque"]["velocity_excursions"]
    assert law["steps"] == 52 and law["max_excess_rad_s"] == pytest.approx(5.05, abs=0.01)
    assert set(law["joints"]) == {"RShoulderPitch", "RElbowYaw", "LElbowYaw", "LElbowRoll"}


def test_fig10_a_pose_trajectory_is_tracked_and_converges(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    run = shipped_run("dynamic_pid_trajectory", tmp_path_factory)
    for stem, bound in (("trajectory", 1e-5), ("trajectory_computed_torque", 1e-5)):
        z = npz(run.out / f"{stem}.npz")
        held = held_robot(run.name, z["q0"])
        first_rest = int(np.argmin(np.abs(z["t"] - 2.5)))  # the end of the first hold
        assert target_error(run.name, held, z["q0"], z["q"][first_rest], 0) < 3 * bound, stem
        assert pose_errors(run.name, z)[-1] < bound, stem
        assert float(z["task_error"].max()) < 2e-3  # tracking while the target moves
    pd = pose_errors(run.name, npz(run.out / "trajectory_pd.npz"))
    assert pd[-1] > 5e-4


def test_torque_limits_the_law_saturates_and_fails_the_qp_holds_and_converges(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """The computed-torque law asks orders of magnitude more than the NAO's motors give: clipped,
    it is at its limits nearly throughout and never reaches the target; the torque QP keeps every
    effort, joint and velocity limit and converges."""
    run = shipped_run("torque_limits", tmp_path_factory)
    robot, driven = actuators(run.name)
    effort = robot.effort_limit[driven]
    law = npz(run.out / "trajectory_computed_torque.npz")
    qp = npz(run.out / "trajectory.npz")
    asked = np.abs(law["tau_asked"]) / effort
    assert asked.max() > 1e3
    np.testing.assert_array_equal(law["tau"], np.clip(law["tau_asked"], -effort, effort))
    at_limit = np.any(np.abs(law["tau"]) >= effort * (1 - 1e-12), axis=1)
    assert at_limit.mean() > 0.5
    assert pose_errors(run.name, law)[-1] > 1e-2
    m = metrics(run.out)
    assert m["checks"]["law_saturates"] == {
        "ok": True,
        "value": m["comparisons"]["computed torque"]["max_torque_ratio"],
    }
    assert m["comparisons"]["computed torque"]["max_torque_ratio"] == pytest.approx(
        float(asked.max()), rel=1e-12
    )
    ratio = np.abs(qp["tau"]) / effort
    assert ratio.max() <= 1 + 1e-9 and np.sum(np.any(ratio >= 1 - 1e-9, axis=1)) > 100
    assert pose_errors(run.name, qp)[-1] < 1e-5
    assert "computed torque" in run.result.out and "largest |τ|/τ_max asked" in run.result.out


def test_a_cleanup_failing_on_the_second_ctrl_c_is_the_second_ctrl_c(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A library cut by the second Ctrl-C may fail its own cleanup (numpy's savez: "Can't close the
    ZIP file while there is an open writing handle"): that is the second Ctrl-C, exit 130, one line,
    no traceback; any other error still raises."""
    from qpctrl.scenarios import cli as cli_module

    def cut(args: Any, stop: Any) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ValueError(
                "Can't close the ZIP file while there is an open writing handle"
            ) from None

    monkeypatch.setattr(cli_module, "cmd_run", cut)
    res = cli(["run", "point_to_point"])
    assert (
        res.code == 130
        and "interrupted again: stopped at once" in res.err
        and "Traceback" not in res.err
    )

    def broken(args: Any, stop: Any) -> int:
        raise ValueError("a real bug")

    monkeypatch.setattr(cli_module, "cmd_run", broken)
    with pytest.raises(ValueError, match="a real bug"):
        cli_module.main(["run", "point_to_point"])
