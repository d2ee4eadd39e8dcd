"""Compliance scenarios (scenarios/compliance.py, 002 §4 Fig. 5-7): the ``[compliance]`` table's
validation, the shipped ``mpcc_planar`` against 002's claims (the object's steady state within 10 %
of the object-only run's, its rotation included, the virtual object's y_vo and rotation reduced,
the link clear of the obstacles, the force below each design's buckling load), the steady states
against the chain's static equilibrium under the same stiffness (its nonlinear statics,
qpctrl.compliance.equilibrium_path, and at a small force the linear one,
qpctrl.compliance.static_compliance: independent computations), the weights' rule, the
recorded displacements recomputed from the recorded q with pinocchio, the outputs and figures,
a run that fails keeping its rows, and ``mpcc_planar_paper_force`` (002's own force) failing for
the cause it states."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.compliance import equilibrium_path, static_compliance
from qpctrl.scenarios import cli, plots, spec
from qpctrl.scenarios.compliance import (
    COMPONENTS,
    OBJECT_FRAME,
    RUNS,
    TITLES,
    CompliancePlant,
    ComplianceRun,
    claims,
    run_compliance,
)
from qpctrl.scenarios.runner import build_robot
from qpctrl.scenarios.spec import ScenarioError


def table() -> dict[str, Any]:
    data: dict[str, Any] = spec._toml(
        spec.find("mpcc_planar").read_text(encoding="utf-8"), "mpcc_planar"
    )
    return data


@pytest.fixture(scope="module")
def shipped() -> tuple[CompliancePlant, list[ComplianceRun]]:
    scenario = spec.load("mpcc_planar")
    robot, q0 = build_robot(scenario)
    return run_compliance(scenario, robot, q0)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(task={"type": "point_to_point"}), "task: a compliance scenario holds the object still"),
        (lambda d: d.update(type="kinematic"), "compliance: a compliance scenario's table; give type = \"compliance\""),
        (lambda d: d["compliance"].update(force=[1.0, 2.0]), r"compliance.force: expected a list of 3 numbers"),
        (lambda d: d["compliance"].update(object_compliance=[0.01, -0.001, 0.1]), r"compliance.object_compliance\[1\]"),
        (lambda d: d["compliance"].update(object_weight=0.0), "compliance.object_weight"),
        (lambda d: d["compliance"].update(free_stiffness=-1.0), "compliance.free_stiffness"),
        (lambda d: d["compliance"]["virtual_objects"][0].update(axes="world"), r"compliance.virtual_objects\[0\].axes: expected"),
        (lambda d: d["compliance"]["virtual_objects"][0].update(colour="red"), r"compliance.virtual_objects\[0\]: unknown key 'colour'"),
        (lambda d: d["compliance"]["obstacles"][0].update(min=[0.0]), r"compliance.obstacles\[0\].min: expected a list of 2 numbers"),
        (lambda d: d["compliance"].update(obstacles={"min": [0, 0]}), "compliance.obstacles: expected a list of at most 16 tables"),
    ],
)  # fmt: skip
def test_compliance_table_errors_name_the_field(edit: Any, message: str) -> None:
    data = table()
    edit(data)
    with pytest.raises(ScenarioError, match=message):
        spec.parse(data)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["compliance"]["virtual_objects"][0].update(link="q1_9"), r"compliance.virtual_objects\[0\].link: unknown joint 'q1_9'"),
        (lambda d: d["compliance"].update(virtual_objects=[]), "compliance.virtual_objects: expected at least one"),
        (lambda d: d.update(model="nao_t14"), "compliance.virtual_objects\\[0\\].link: unknown joint 'q1_3' of 'nao_t14'"),
        (lambda d: d.update(model="nao_t14") or d["compliance"]["virtual_objects"][0].update(link="RElbowRoll"), "model: .*planar"),
        (lambda d: d["controller"].update(dt=0.001), r"controller.dt: 0.001 s is too long for the mpcc run's stiffest mode \(ω = 1[12]\d\d rad/s\); expected at most 0.000\d+ s \(ω dt ≤ 0.5\)"),
    ],
)  # fmt: skip
def test_a_design_that_cannot_run_is_refused_before_any_step(edit: Any, message: str) -> None:
    data = table()
    edit(data)
    scenario = spec.parse(data)
    with pytest.raises(ScenarioError, match=message):
        robot, q0 = build_robot(scenario)
        CompliancePlant(scenario, robot, q0).preflight(scenario.controller.dt)


def _measured(plant: CompliancePlant, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the object's displacement (x, y, φ), the virtual object's (x_vo, y_vo, φ_vo) in its link's
    start frame) at q from the plant's start, by pinocchio's placements."""
    robot, v = plant.robot, plant.virtual[0]
    model, data = robot.model, robot.model.createData()
    fid, jid = model.getFrameId(OBJECT_FRAME), model.getJointId(v.link)
    pin.framesForwardKinematics(model, data, plant.q0)
    o0, L0 = data.oMf[fid].copy(), data.oMi[jid].copy()
    pin.framesForwardKinematics(model, data, q)
    M, L = data.oMf[fid], data.oMi[jid]
    p = np.asarray(v.point)
    obj = np.array([*(M.translation - o0.translation)[:2], pin.log3(o0.rotation.T @ M.rotation)[2]])
    local = L0.rotation.T @ (L.act(p) - L0.act(p))
    return obj, np.array([local[0], local[1], pin.log3(L0.rotation.T @ L.rotation)[2]])


def test_the_paper_claims_hold_on_the_shipped_scenario(
    shipped: tuple[CompliancePlant, list[ComplianceRun]],
) -> None:
    """002 §4: "the displacements of the object in the steady state … are almost the same", "the
    effect of the MPCC appears clearly" on the virtual object: every check holds at 1 N, and each
    check's value is the one the chain's static equilibrium under each run's K gives (the
    nonlinear statics, qpctrl.compliance.equilibrium_path: an independent computation) to 2 %
    (measured: the object 5.4 % apart, its rotation 4.2 %, y_vo 0.52 and φ_vo 0.023 of the
    object-only run's, the link 0.30 mm clear, the force 1/13.4 of the multi-point design's
    buckling load)."""
    plant, runs = shipped
    assert [r.label for r in runs] == list(RUNS) and all(r.completed for r in runs)
    c = claims(runs)
    assert all(v["ok"] for v in c.values()), c
    eq = {}
    for r in runs:
        path = equilibrium_path(plant.robot, plant.q0, r.design.K, plant.wrench(), OBJECT_FRAME,
                                [0.5, 1.0], r.design.joints)  # fmt: skip
        assert path.holds
        eq[r.label] = _measured(plant, path.q[-1])
    (om, vm), (oo, vo) = eq["mpcc"], eq["object_only"]
    s = np.array([1.0, 1.0, plant.length])
    norm = float(np.linalg.norm(oo * s))
    expected = {
        "object_agrees": float(np.linalg.norm((om - oo) * s)) / norm,
        "object_rotation_agrees": plant.length * abs(om[2] - oo[2]) / norm,
        "virtual_y_reduced": abs(vm[1] / vo[1]),
        "virtual_rotation_reduced": abs(vm[2] / vo[2]),
    }
    for key, value in expected.items():
        assert c[key]["value"] == pytest.approx(value, rel=0.02), key
    assert plant.length == pytest.approx(0.2, abs=1e-12)  # Table 1's link length
    assert c["holds_the_force"]["value"] == pytest.approx(runs[0].design.critical_load)
    m, o = runs
    # the object-only run's link does move across by more than the walls' 1 mm gap allows
    assert abs(o.virtual[-1, 0, 1]) > 1e-3 > abs(m.virtual[-1, 0, 1])
    for r in runs:  # settled: the last 10 % of the run moves the object by < 0.1 % of its shift
        assert r.metrics()["settled_within"] < 1e-3 * float(np.abs(r.object[-1]).max())


def _compliances(sets: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The chain's compliance at mpcc_planar's virtual object and object under each design's K
    (its linear statics), the multi-point design's and the object-only one's."""
    scenario = spec.load("mpcc_planar", sets)
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)
    v = plant.virtual[0]
    m, o = (static_compliance(robot, q0, d.K, [(v.link, v.point), OBJECT_FRAME], joints=d.joints)
            for d in (plant.designs["mpcc"], plant.designs["object_only"]))  # fmt: skip
    return m, o


def test_the_weights_are_the_objects_priority_taken_to_its_limit() -> None:
    """mpcc_planar's W (object rows 1000, the virtual object's 1: 002's "order of priority", the
    task before the subtask): the chain's compliance at the virtual object and the object under
    the design is the one at 1e5 : 1 to 1e-5 and at 100 : 1 to 1e-3 of its largest entry (the
    limit reached); with W = I the fit moves the object 129 % off the object-only design's
    displacement under the same force (the linear statics: between 1.2 and 1.4)."""
    shipped, alone = _compliances([])
    scale = float(np.abs(shipped).max())
    for weight, tol in (("1e5", 1e-5), ("100.0", 1e-3)):
        other, _ = _compliances([f"compliance.object_weight={weight}"])
        assert float(np.abs(other - shipped).max()) < tol * scale
    equal, _ = _compliances(["compliance.object_weight=1.0"])
    f, s = np.array([-0.1, -1.0, 0.0]), np.array([1.0, 1.0, 0.2])
    off = np.linalg.norm((equal[3:, 3:] - alone[3:, 3:]) @ f * s) / np.linalg.norm(
        alone[3:, 3:] @ f * s
    )
    assert 1.2 < off < 1.4


def test_at_the_papers_force_the_multi_point_design_cannot_hold() -> None:
    """mpcc_planar_paper_force (002's f_ext = (−5, −50, 0) N): its designs' buckling loads (the
    scenario's metrics) are those of mpcc_planar's designs (the same K) rescaled by the force, 0.27
    for the multi-point design (below 1: it cannot hold the force) and 1.41 for the object-only
    one; and the multi-point design's static equilibrium path ends short of the force (its
    turning point below 0.2) where the object-only one reaches it, the object 2.2 times its
    linear displacement along x away."""
    small = spec.load("mpcc_planar")
    big = spec.load("mpcc_planar_paper_force")
    robot, q0 = build_robot(big)
    plant = CompliancePlant(big, robot, q0)
    plant_small = CompliancePlant(small, *build_robot(small))
    ratio = np.linalg.norm(big.compliance.force) / np.linalg.norm(small.compliance.force)
    for label, d in plant.designs.items():
        np.testing.assert_allclose(d.K, plant_small.designs[label].K, rtol=1e-12, atol=1e-9)
        assert d.critical_load == pytest.approx(plant_small.designs[label].critical_load / ratio)
    assert plant.designs["mpcc"].critical_load == pytest.approx(0.27, abs=0.01)
    assert plant.designs["object_only"].critical_load == pytest.approx(1.41, abs=0.02)
    loads = np.linspace(0.02, 1.0, 50)
    paths = {label: equilibrium_path(robot, q0, d.K, plant.wrench(), OBJECT_FRAME, loads, d.joints)
             for label, d in plant.designs.items()}  # fmt: skip
    assert not paths["mpcc"].holds and paths["mpcc"].loads[paths["mpcc"].stable][-1] < 0.2
    assert paths["object_only"].holds
    dx = _measured(plant, paths["object_only"].q[-1])[0][0]
    assert 2.0 < dx / (0.01 * big.compliance.force[0]) < 2.5  # C_x f_x = −5 cm


@pytest.mark.slow
def test_the_paper_force_run_fails_for_the_stated_cause(tmp_path: Path) -> None:
    """`qpctrl run mpcc_planar_paper_force` (3 s, both runs): the verdict FAILED, holds_the_force
    failed with the multi-point design's buckling load 0.27 of the force (and with it the virtual
    objects' and the clearance's claims, not shown by a buckled run), that run's object turned
    by more than a radian (it buckled), the object-only run's object displaced as its static
    equilibrium says (to 15 %: 3 s is not quite settled on its softest mode)."""
    code = cli.main(["run", "mpcc_planar_paper_force", "--out", str(tmp_path)])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == 1 and m["status"] == "ok" and not m["passed"]
    c = m["checks"]
    assert not c["holds_the_force"]["ok"]
    assert c["holds_the_force"]["critical_load"]["mpcc"] == pytest.approx(0.27, abs=0.01)
    assert not c["object_agrees"]["ok"]
    for key in ("virtual_y_reduced", "virtual_rotation_reduced", "clear_of_obstacles"):
        assert not c[key]["ok"] and "holds_the_force" in c[key]["why"]  # not shown by a buckled run
    assert abs(m["comparisons"]["mpcc"]["object_displacement"][2]) > 1.0
    scenario = spec.load("mpcc_planar_paper_force")
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)
    d = plant.designs["object_only"]
    path = equilibrium_path(robot, q0, d.K, plant.wrench(), OBJECT_FRAME,
                            np.linspace(0.05, 1.0, 20), d.joints)  # fmt: skip
    obj = _measured(plant, path.q[-1])[0]
    got = np.array(m["comparisons"]["object_only"]["object_displacement"])
    np.testing.assert_allclose(got[:2], obj[:2], rtol=0.15)


def test_steady_states_are_the_linear_statics_of_each_design() -> None:
    """At 1/100 of the shipped force (0.01 N) the chain's statics under each run's K (the design
    plus the free motions' stiffness) at θ(0), times the force, give the steady displacements to
    1 % of the largest component. (At the shipped 1 N the translations agree to 7 %, but the soft
    object rotation, 0.1 rad/(N·m), picks up the force's moment about the moved contacts: 3e-4 rad
    against 2e-5 in the multi-point run.) Simulated at twice the shipped RK4 step (0.4 ms, ω_max dt
    = 0.48 within the preflight's 0.5): the steady state is the dynamics' equilibrium whatever the
    step, and the run settles alike (the worst component 0.29 of the tolerance, as at 0.2 ms)."""
    scenario = spec.load(
        "mpcc_planar", ["compliance.force=[-0.001, -0.01, 0.0]", "controller.dt=0.0004"]
    )
    robot, q0 = build_robot(scenario)
    plant, runs = run_compliance(scenario, robot, q0)
    f = np.array(plant.scenario.compliance.force)
    v = plant.virtual[0]
    model, data = robot.model, robot.model.createData()
    pin.forwardKinematics(model, data, q0)
    R0 = np.asarray(data.oMi[model.getJointId(v.link)].rotation)[:2, :2]
    for r in runs:
        assert r.completed
        C = static_compliance(
            robot, q0, r.design.K, [(v.link, v.point), "object_a"], joints=r.design.joints
        )
        lin = C[:, 3:] @ f
        np.testing.assert_allclose(
            r.object[-1], lin[3:], rtol=0.0, atol=0.01 * float(np.abs(lin[3:]).max())
        )
        virt = np.array([*(R0.T @ lin[:2]), lin[2]])
        np.testing.assert_allclose(
            r.virtual[-1, 0], virt, rtol=0.0, atol=0.01 * float(np.abs(virt).max())
        )


def _segment_to_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The exact distance between segment ab and a rectangle it does not cross: the least of the
    ends' distances to the rectangle and the corners' distances to the segment."""

    def to_box(p: np.ndarray) -> float:
        return float(np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0)))

    def to_segment(c: np.ndarray) -> float:
        u = np.clip(np.dot(c - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        return float(np.linalg.norm(a + u * (b - a) - c))

    corners = [np.array([x, y]) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
    return min(to_box(a), to_box(b), *(to_segment(c) for c in corners))


def test_recorded_displacements_are_the_recorded_configurations(
    shipped: tuple[CompliancePlant, list[ComplianceRun]],
) -> None:
    """Every 500th sample: the object's frame and the link's middle recomputed from q with
    pinocchio's frame placements (the virtual object in the link's start frame), and the
    clearance from the link's two end joints: the exact segment-to-rectangle distance where the
    link is clear, minus the depth of its deepest point where it enters a wall, at least the deepest of 2001
    points along it and within 1e-6 m of it."""
    plant, runs = shipped
    robot = plant.robot
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId("object_a")
    j3, j4 = model.getJointId("q1_3"), model.getJointId("q1_4")
    walls = plant.scenario.compliance.obstacles
    for r in runs:
        pin.framesForwardKinematics(model, data, r.q[0])
        o0 = data.oMf[fid].copy()
        L0 = data.oMi[j3].copy()
        for k in range(0, len(r.t), 500):
            pin.framesForwardKinematics(model, data, r.q[k])
            d = o0.inverse() * data.oMf[fid]  # (the object's start frame is the base's axes turned)
            moved = data.oMf[fid].translation - o0.translation
            np.testing.assert_allclose(r.object[k, :2], moved[:2], atol=1e-12)
            assert r.object[k, 2] == pytest.approx(pin.log3(d.rotation)[2], abs=1e-12)
            mid = np.array([0.1, 0.0, 0.0])  # L0⁻¹ p − L0⁻¹ p0 = R0ᵀ (p − p0)
            np.testing.assert_allclose(
                r.virtual[k, 0, :2], (L0.inverse().act(data.oMi[j3].act(mid)) - mid)[:2], atol=1e-12
            )
            turned = pin.log3(L0.rotation.T @ data.oMi[j3].rotation)[2]
            assert r.virtual[k, 0, 2] == pytest.approx(turned, abs=1e-12)
            a, b = data.oMi[j3].translation[:2], data.oMi[j4].translation[:2]
            for j, w in enumerate(walls):
                lo, hi = np.array(w.min), np.array(w.max)
                pts = a + np.linspace(0.0, 1.0, 2001)[:, None] * (b - a)
                depth = np.minimum(pts - lo, hi - pts).min(axis=1)  # > 0 inside the wall
                if depth.max() > 0.0:  # the link crosses the wall: minus its deepest point's depth
                    assert (
                        depth.max() - 1e-12 <= -r.clearance[k, 0, j] <= depth.max() + 1e-6
                    )  # (samples: ≤ the true)
                else:
                    assert r.clearance[k, 0, j] == pytest.approx(
                        _segment_to_box(a, b, lo, hi), abs=1e-12
                    )
        if r.label == "mpcc":
            assert r.clearance.min() > 0.0
        else:  # the object-only run's link enters the left wall (002 Fig. 7's collision)
            assert r.clearance[:, 0, 0].min() < -1e-4


def test_qpctrl_run_writes_the_runs_figures_and_metrics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = cli.main(["run", "mpcc_planar", "--out", str(out), "--set", "duration=0.5"])
    text = capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["comparisons"]) == set(RUNS) and m["status"] == "ok"
    assert code == (0 if m["passed"] else 1)
    for label in RUNS:
        got = np.load(out / f"compliance_{label}.npz")
        c = m["comparisons"][label]
        np.testing.assert_allclose(got["object"][-1], c["object_displacement"], rtol=1e-12)
        np.testing.assert_allclose(
            got["virtual"][-1, 0], c["virtual_object_displacement"]["link 3 of arm 1"], rtol=1e-12
        )
        rows = np.loadtxt(out / f"compliance_{label}.csv", delimiter=",", skiprows=1)
        assert len(rows) == len(got["t"]) == 2501
        np.testing.assert_array_equal(rows[:, 0], got["t"])
    for name in ("displacements.png", "postures.png"):
        assert (out / name).stat().st_size > 10_000
    assert "check object_agrees" in text and "mpcc" in text


def _drawn_figures(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Each figure saved from now on (matplotlib's Figure.savefig), by its file name: the figure
    itself, for its axes' lines, patches and titles as they were when it was written."""
    import matplotlib.figure

    saved: dict[str, Any] = {}
    original = matplotlib.figure.Figure.savefig

    def savefig(fig: Any, fname: Any, *args: Any, **kwargs: Any) -> None:
        saved[Path(str(fname)).name] = fig
        original(fig, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    return saved


def _lines(ax: Any) -> list[np.ndarray]:
    return [np.column_stack((line.get_xdata(), line.get_ydata())).astype(float)
            for line in ax.get_lines()]  # fmt: skip


def _has(ax: Any, xy: np.ndarray, atol: float = 1e-12) -> bool:
    """Whether ``ax`` drew a line through exactly the points ``xy`` (n × 2), in order."""
    return any(a.shape == xy.shape and np.allclose(a, xy, rtol=0, atol=atol) for a in _lines(ax))


def test_the_figures_draw_the_runs_arrays(
    shipped: tuple[CompliancePlant, list[ComplianceRun]],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What the two figures drew (matplotlib's artists when the file was written) against the
    runs' arrays. Displacements (002 Fig. 6b/7b): per panel each run's curve is its t and the
    recorded displacement component. Postures (Fig. 6a/7a): in each run's panel the arms at the
    start and at its end, the end's displacements magnified by the factor its title states,
    recomputed here with pinocchio from the run's first and last q (joint origins and the tip, base
    axes); the obstacles as rectangles at their true place; with obstacles, the virtual object's
    link at each run's end at true scale (its two joints' origins)."""
    plant, runs = shipped
    saved = _drawn_figures(monkeypatch)
    plots.compliance_displacements(runs, tmp_path / "d.png")
    fig = saved["d.png"]
    parts = [c.replace("phi", "φ") + f" ({u})" for c, u in COMPONENTS[runs[0].space]]
    expected = {f"{n}: {c.replace(' ', '_vo ', 1)}": (i, k) for i, n in enumerate(runs[0].names)
                for k, c in enumerate(parts)}  # fmt: skip
    expected |= {f"object: {c}": (-1, k) for k, c in enumerate(parts)}
    panels = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    assert set(panels) == set(expected)
    for title, (i, k) in expected.items():
        curves = {str(line.get_label()): line for line in panels[title].get_lines()}
        for r in runs:
            line = curves[TITLES[r.label]]
            np.testing.assert_array_equal(line.get_xdata(), r.t)
            y = r.object[:, k] if i < 0 else r.virtual[:, i, k]
            np.testing.assert_array_equal(line.get_ydata(), y)

    plots.compliance_postures(plant, runs, tmp_path / "p.png")
    fig = saved["p.png"]
    robot = plant.robot
    model, data = robot.model, robot.model.createData()
    tips = [robot.frame_id(n, "contacts") for n in robot.contacts or ()]
    arms = [[j for j in model.supports[model.frames[f].parentJoint] if j > 0
             and model.names[j] not in robot.passive] for f in tips]  # fmt: skip

    def arm_points(q: np.ndarray) -> list[np.ndarray]:
        pin.framesForwardKinematics(model, data, q)
        return [np.array([data.oMi[j].translation[:2] for j in arm] + [data.oMf[f].translation[:2]])
                for arm, f in zip(arms, tips, strict=True)]  # fmt: skip

    title = fig.get_suptitle()
    found = re.search(r"× (\d+(?:\.\d+)?)", title)
    gain = float(found.group(1)) if found else 1.0
    assert gain >= 10.0  # mm displacements on a 0.2 m link: magnified, and the title says by what
    start = arm_points(runs[0].q[0])
    own: dict[str, Any] = {}
    for r in runs:
        ax = next(a for a in fig.axes if a.get_title().startswith(TITLES[r.label]))
        assert ax not in own.values()  # a panel per run
        own[r.label] = ax
        np.testing.assert_array_equal(r.q[0], runs[0].q[0])
        end = arm_points(r.q[-1])
        for s0, e in zip(start, end, strict=True):
            assert _has(ax, s0), r.label  # the start
            assert _has(ax, s0 + gain * (e - s0)), r.label  # the end, magnified
        rects = [p for p in ax.patches if hasattr(p, "get_width")]
        drawn_walls = sorted((*p.get_xy(), p.get_width(), p.get_height()) for p in rects)
        walls = sorted((*o.min, o.max[0] - o.min[0], o.max[1] - o.min[1])
                       for o in plant.scenario.compliance.obstacles)  # fmt: skip
        np.testing.assert_allclose(drawn_walls, walls, rtol=0, atol=1e-15)
    ends = [arm_points(r.q[-1]) for r in runs]
    assert not np.allclose(ends[0][0], ends[1][0], rtol=0, atol=1e-9)  # the runs differ
    if plant.scenario.compliance.obstacles and plant.virtual:  # the link at true scale
        jid = model.getJointId(plant.virtual[0].link)
        child = next(k for k in range(1, model.njoints) if model.parents[k] == jid)
        for r in runs:
            pin.forwardKinematics(model, data, r.q[-1])
            link = np.array([data.oMi[jid].translation[:2], data.oMi[child].translation[:2]])
            assert any(_has(ax, link) for ax in fig.axes if ax not in own.values()), r.label


def test_solver_is_refused_and_a_diverging_run_keeps_its_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["run", "mpcc_planar", "--solver", "osqp", "--out", str(tmp_path / "a")]) == 2
    assert (
        "--solver: 'osqp', but a compliance scenario runs 002's joint PD" in capsys.readouterr().err
    )
    assert not (tmp_path / "a").exists()
    # a stiffer virtual object makes the stiffest mode too fast for dt: refused up front; the
    # preflight's bound bypassed, the simulation diverges and the run keeps its rows
    scenario = spec.load("mpcc_planar", ["duration=0.3"])
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)
    for d in plant.designs.values():
        d.omega_max = 0.0  # (the bound no longer applies)
    scenario_fast = spec.load("mpcc_planar", ["duration=0.3", "controller.dt=0.003"])
    plant.scenario = scenario_fast
    _, runs = run_compliance(scenario_fast, robot, q0, plant=plant)
    mpcc = runs[0]
    assert mpcc.status == "diverged" and 1 < len(mpcc.t) < 101
    assert np.isfinite(mpcc.object).all() and len(mpcc.object) == len(mpcc.t)
    assert not claims(runs)["runs_completed"]["ok"]


def test_a_stop_request_keeps_what_was_run() -> None:
    scenario = spec.load("mpcc_planar", ["duration=0.5"])
    robot, q0 = build_robot(scenario)
    stop = threading.Event()
    calls = []

    def progress(text: str) -> None:
        calls.append(text)
        if len(calls) == 2:  # before the second run
            stop.set()

    _, runs = run_compliance(scenario, robot, q0, stop, progress)
    assert [r.label for r in runs] == ["mpcc", "object_only"][: len(runs)]
    assert runs[0].completed and (len(runs) == 1 or runs[1].status == "interrupted")


def test_the_nao_keeps_its_object_and_stiffens_its_elbow(tmp_path: Path) -> None:
    """mpcc_nao (design = "statics", the rigid grasp's 4 motions): both runs' object steady
    displacements are the designed C_o f = (0, 0, −5 mm) to 2 % of it (1 N: 5 mm on a 0.2 m
    robot), the elbow's displacement with the virtual object is 0.38 of the object-only run's
    (the statics' 0.37 at an infinitesimal force), and the recorded elbow displacement is the
    joint's origin recomputed from q with pinocchio."""
    code = cli.main(["run", "mpcc_nao", "--out", str(tmp_path)])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == 0 and m["passed"] and m["status"] == "ok"
    c = m["checks"]
    assert c["object_agrees"]["value"] < 0.03 and 0.33 < c["virtual_reduced"]["value"] < 0.42
    for label in RUNS:
        got = np.load(tmp_path / f"compliance_{label}.npz")
        np.testing.assert_allclose(got["object"][-1], [0.0, 0.0, -0.005], atol=2e-4)
        robot, _ = build_robot(spec.load("mpcc_nao"))
        model, data = robot.model, robot.model.createData()
        jid = model.getJointId("RElbowRoll")
        pin.forwardKinematics(model, data, got["q"][0])
        p0 = data.oMi[jid].translation.copy()
        pin.forwardKinematics(model, data, got["q"][-1])
        np.testing.assert_allclose(
            got["virtual"][-1, 0], data.oMi[jid].translation - p0, atol=1e-12
        )
    assert (tmp_path / "postures.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["compliance"].update(space="translation"), r"compliance.space: 'translation', but design = \"transmission\""),
        (lambda d: d["compliance"].update(space="translation", design="statics"), r"compliance.space: 'translation', but obstacles"),
        (lambda d: d["compliance"].update(design="exact"), r"compliance.design: expected"),
    ],
)  # fmt: skip
def test_a_design_and_space_that_do_not_go_together_are_refused(edit: Any, message: str) -> None:
    data = table()
    edit(data)
    with pytest.raises(ScenarioError, match=message):
        scenario = spec.parse(data)
        robot, q0 = build_robot(scenario)
        CompliancePlant(scenario, robot, q0)


def test_the_statics_design_of_the_planar_scenario_realises_c_star_at_small_force() -> None:
    """design = "statics" on mpcc_planar: the object's and the virtual object's compliance are
    realisable on the chain's statics (nine motions for six rows): the statics gives C* to 1e-9,
    where 002's transmission maps (rank 7) leave the fit of the shipped weights."""
    scenario = spec.load("mpcc_planar", ['compliance.design="statics"'])
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)
    d = plant.designs["mpcc"]
    assert d.exact
    v = plant.virtual[0]
    C = static_compliance(robot, q0, d.K, [(v.link, v.point), "object_a"], joints=d.joints)
    C_v = plant._in_base(v)
    np.testing.assert_allclose(C[:3, :3], C_v, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(C[3:, 3:], np.diag([0.01, 0.001, 0.1]), rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(C[:3, 3:], 0.0, atol=1e-12)  # no cross compliance asked, none had
