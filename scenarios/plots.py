"""Figures of a run (matplotlib, written as PNG without a display)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .compliance import COMPONENTS
from .compliance import TITLES as TITLE

if TYPE_CHECKING:
    from .compliance import CompliancePlant, ComplianceRun
    from .runner import RunResult

#: 000 Fig. 4-8: "pseudo" dashed, "joint limit motion" solid; the QP dotted over them
_STYLE = {
    "pseudo": ("tab:red", "--"),
    "joint limit motion": ("tab:green", "-"),
    "qp": ("tab:blue", ":"),
    # dynamic runs: the PID (qp) against the PD and the computed-torque law
    "pd": ("tab:orange", "--"),
    "computed torque": ("tab:red", "--"),
    "torque qp": ("tab:purple", "-"),
}


def _name(run: RunResult) -> str:
    """The run's name in a legend (a dynamic run's controller and law in words: "PID, torque QP",
    "PD, computed torque (motors clip)")."""
    if not run.dynamic:
        return run.label
    pid = "PID" if run.dynamics.get("gains", {}).get("ki", 0.0) > 0.0 else "PD"
    law = "computed torque (motors clip)" if run.solver == "reference" else "torque QP"
    return f"{pid}, {law}"


def _style(label: str) -> tuple[str, str]:
    return _STYLE.get(label, ("tab:blue", "-"))


@dataclass
class Drawn:
    """What a figure drew, for the tests: per panel (a joint's name) per curve (a run's label)
    the (t, q) arrays, and each panel's horizontal lines (the limits)."""

    path: Path
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict)
    lines: dict[str, tuple[float, ...]] = field(default_factory=dict)


def joints(
    runs: Sequence[RunResult], path: Path, title: str = "", joints: Sequence[str] = ()
) -> Drawn:
    """One panel per joint (``joints``: these, in this order; default all) with its limits as
    lines, one curve per run (000 Fig. 4-8: "pseudo" dashed, "joint limit motion" solid, the QP
    dotted). Panels are titled q_j (the joint's 1-based index, 000's numbering) and its name."""
    first = runs[0]
    names = list(joints) or list(first.joint_names)
    index = [first.joint_names.index(n) for n in names]
    n = len(names)
    cols = 5 if n % 5 == 0 else 4
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols, 2.6 * rows), sharex=True, squeeze=False
    )
    drawn = Drawn(path)
    for k, (name, i) in enumerate(zip(names, index, strict=True)):
        ax = axes[k // cols][k % cols]
        drawn.curves[name] = {}
        for run in runs:
            color, ls = _style(run.label)
            t = np.concatenate(([0.0], run.t))
            q = np.concatenate(([run.q0[i]], run.q[:, i]))
            lw = 2.2 if run.label == "qp" else 1.4
            ax.plot(t, q, ls, color=color, lw=lw, label=_name(run))
            drawn.curves[name][run.label] = (t, q)
        for limit in (first.lower[i], first.upper[i]):
            ax.axhline(limit, color="0.3", lw=1.0)
        drawn.lines[name] = (float(first.lower[i]), float(first.upper[i]))
        _panel(ax, f"q{i + 1} ({name})")
    title = (
        title or f"{first.scenario.name[:60]}: joint angles (rad) and limits (lines) vs time (s)"
    )
    _finish(fig, axes, n, title, path, right=0.92)
    return drawn


def _panel(ax: Any, title: str) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t (s)", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


def _finish(
    fig: Any, axes: Any, n: int, title: str, path: Path, right: float, below: bool = False
) -> None:
    """Blank the grid's unused panels, one legend (the first panel's: at the right, or ``below``
    the panels in a row), the title; write the PNG."""
    rows, cols = axes.shape
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    handles, labels = axes[0][0].get_legend_handles_labels()
    if below:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8)
    else:
        fig.legend(handles, labels, loc="upper right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    bottom = 0.04 + 0.035 * math.ceil(len(labels) / 3) if below else 0.0
    fig.tight_layout(rect=(0, bottom, right, 0.95))
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def _write_against_time(fig: Any, axes: Sequence[Any], path: Path) -> None:
    """Panels against time: their axis, grid and legend; the PNG written."""
    for ax in axes:
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


#: the solvers' colours (tab10, then darker ones; past them: evenly spaced hues) and markers
SOLVER_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                 "#7f7f7f", "#bcbd22", "#17becf", "#000000", "#393b79", "#637939", "#8c6d31",
                 "#843c39", "#7b4173")  # fmt: skip
SOLVER_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*", "<", ">", "h", "p", "d", "8", "H", "1")
MARKS = 10  #: markers a curve carries against time (every n/MARKS-th point, staggered per solver)


def solver_styles(names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Each solver's (colour, marker), a fixed mapping from the sorted names (the same solver the
    same in every figure of a set; ``qpctrl report``'s page and ``qpctrl compare --plot``): every
    colour distinct (past :data:`SOLVER_COLORS`, evenly spaced hues), every marker distinct up to
    the 16 of :data:`SOLVER_MARKERS` (then they repeat, the colours still distinct)."""
    from matplotlib.colors import hsv_to_rgb, to_hex

    ordered = sorted(set(names))
    extra = len(ordered) - len(SOLVER_COLORS)
    colors = list(SOLVER_COLORS) + [
        to_hex(tuple(hsv_to_rgb((k / extra, 0.85, 0.6)))) for k in range(max(extra, 0))
    ]
    return {
        name: (colors[k], SOLVER_MARKERS[k % len(SOLVER_MARKERS)]) for k, name in enumerate(ordered)
    }


def errors(runs: Sequence[RunResult], path: Path) -> Drawn:
    """Task error and closure errors against time (what was drawn: panels "task error",
    "closure position", "closure rotation"). 000's runs ("pseudo", "joint limit motion", "qp"
    and the dynamic laws) keep their styles; any other run (a solver of ``qpctrl compare``) its
    own colour and marker (:func:`solver_styles`), its closure rotation hollow-marked."""
    drawn = Drawn(path, {"task error": {}, "closure position": {}, "closure rotation": {}})
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    solvers = solver_styles([r.label for r in runs if r.label not in _STYLE])
    order = {name: k for k, name in enumerate(solvers)}
    for run in runs:
        color, ls = _style(run.label)
        ls = "-" if run.label == "qp" else ls  # (dotted only over the joint curves)
        marks: dict[str, Any] = {}
        if run.label in solvers:
            color, marker = solvers[run.label]
            every = max(1, len(run.t) // MARKS)
            start = order[run.label] * every // max(len(solvers), 1)
            marks = {"marker": marker, "markevery": (start, every), "markersize": 5}
            ls = "-"
        drawn.curves["task error"][run.label] = (run.t, run.task_error)
        drawn.curves["closure position"][run.label] = (run.t, run.closure_position)
        drawn.curves["closure rotation"][run.label] = (run.t, run.closure_rotation)
        a.semilogy(run.t, run.task_error + 1e-16, ls, color=color, label=_name(run), **marks)
        b.semilogy(
            run.t,
            run.closure_position + 1e-16,
            ls,
            color=color,
            label=f"{_name(run)}: position (m)",
            **marks,
        )
        b.semilogy(
            run.t,
            run.closure_rotation + 1e-16,
            ls,
            color=color,
            alpha=0.5,
            label=f"{_name(run)}: rotation (rad)",
            **({**marks, "markerfacecolor": "none"} if marks else {}),
        )
    pose = runs[0].scenario.task.type == "object_pose"
    a.set_title("task error (m; a pose: √(‖e_p‖² + L²‖e_r‖²))" if pose else "task error (m)")
    b.set_title("closure error")
    _write_against_time(fig, (a, b), path)
    return drawn


def torques(runs: Sequence[RunResult], path: Path) -> Drawn:
    """A dynamic run's torques: one panel per actuator, the torque applied over each step (N·m)
    of every run against the effort limits ±τ_max (lines); where a run's law asked more than was
    applied (the computed-torque law, clipped by the motors), what it asked as a thin line."""
    first = runs[0]
    names = list(first.torque_names)
    n = len(names)
    cols = 3 if n % 3 == 0 else 4 if n > 4 else n
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.6 * cols, 2.7 * rows), sharex=True, squeeze=False
    )
    drawn = Drawn(path)
    for i, name in enumerate(names):
        ax = axes[i // cols][i % cols]
        drawn.curves[name] = {}
        limit = float(first.effort[i])
        for run in runs:
            color, ls = _style(run.label)
            ls = "-" if run.label == "qp" else ls
            ax.plot(run.t, run.tau[:, i], ls, color=color, lw=1.6, label=_name(run))
            drawn.curves[name][run.label] = (run.t, run.tau[:, i])
            if np.any(run.tau_asked[:, i] != run.tau[:, i]):
                ax.plot(run.t, run.tau_asked[:, i], "-", color=color, lw=0.6, alpha=0.6,
                        label=f"{_name(run)}: asked")  # fmt: skip
                drawn.curves[name][f"{run.label}: asked"] = (run.t, run.tau_asked[:, i])
        for line in (-limit, limit):
            ax.axhline(line, color="0.3", lw=1.0)
        drawn.lines[name] = (-limit, limit)
        top = max(limit, *(float(np.abs(r.tau[:, i]).max(initial=0.0)) for r in runs))
        ax.set_ylim(-1.15 * top, 1.15 * top)  # (what the law asked beyond may leave the panel)
        _panel(ax, f"{name} (τ_max {limit:.3g} N·m)")
    title = (
        f"{first.scenario.name[:60]}: actuator torques (N·m) and effort limits (lines) vs time (s)"
    )
    _finish(fig, axes, n, title, path, right=1.0, below=True)
    return drawn


def plant(runs: Sequence[RunResult], path: Path) -> Drawn:
    """What the MuJoCo plant says over each run (issue 32; runs without a plant are left out):
    the object's distance from its target (MuJoCo's body, m) beside the controller's own task
    error; the hands' gap (m) and the welds' violation; the internal force squeezing the object
    (N, along the grasp axis: positive when the hands press on it; a contact grasp's: the pads'
    mean normal force, with the least that friction holds with). Panels "object", "closure",
    "squeeze"."""
    drawn = Drawn(path, {"object": {}, "closure": {}, "squeeze": {}})
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(14, 3.6))
    for run in runs:
        series = run.plant_series
        if not series:
            continue
        color, ls = _style(run.label)
        ls = "-" if run.label == "qp" else ls
        t = run.t - run.scenario.controller.dt  # (the plant's rows are at each period's start)
        drawn.curves["object"][run.label] = (t, series["object_error"])
        a.semilogy(t, series["object_error"] + 1e-16, ls, color=color,
                   label=f"{_name(run)}: MuJoCo's object")  # fmt: skip
        a.semilogy(run.t - run.scenario.controller.dt, run.task_error + 1e-16, ls, color=color,
                   alpha=0.4, label=f"{_name(run)}: controller's task error")  # fmt: skip
        drawn.curves["closure"][run.label] = (t, series["hands_gap"])
        b.semilogy(t, series["hands_gap"] + 1e-16, ls, color=color,
                   label=f"{_name(run)}: hands' gap (m)")  # fmt: skip
        if "weld_gap" in series:
            b.semilogy(t, series["weld_gap"] + 1e-16, ls, color=color, alpha=0.4,
                       label=f"{_name(run)}: welds' violation (m)")  # fmt: skip
        drawn.curves["squeeze"][run.label] = (t, series["squeeze"])
        c.plot(t, series["squeeze"], ls, color=color, label=_name(run))
        holding = run.plant.get("holding_squeeze_N")
        if holding is not None:  # a contact grasp: the least squeeze friction holds with
            c.axhline(holding, color=color, lw=0.8, alpha=0.5,
                      label=f"{_name(run)}: m g / 2μ (holds above)")  # fmt: skip
    a.set_title("object's distance from its target (m)")
    b.set_title("closure as MuJoCo has it")
    c.set_title("squeeze: internal force along the grasp axis (N)")
    _write_against_time(fig, (a, b, c), path)
    return drawn


_COMPLIANCE_STYLE = {"mpcc": ("tab:blue", "-"), "object_only": ("tab:red", "--")}


def compliance_displacements(runs: Sequence[ComplianceRun], path: Path) -> Drawn:
    """002 Fig. 6(b) and 7(b): the virtual objects' displacements in their frames (dx_vo, dy_vo
    in m, dφ_vo in rad) and the object's (dx, dy, dφ, base axes) against time, one curve per run
    (what was drawn: panels "<name>: dx_vo" …, "object: dx" …)."""
    first = runs[0]
    parts = [(c.replace("phi", "φ"), u) for c, u in COMPONENTS[first.space]]
    panels = [(f"{n}: {c}_vo ({u})", i, k) for i, n in enumerate(first.names)
              for k, (c, u) in enumerate(parts)]  # fmt: skip
    panels += [(f"object: {c} ({u})", -1, k) for k, (c, u) in enumerate(parts)]
    rows = len(panels) // 3
    fig, axes = plt.subplots(rows, 3, figsize=(11, 2.8 * rows), sharex=True, squeeze=False)
    drawn = Drawn(path)
    for p, (title, i, k) in enumerate(panels):
        ax = axes[p // 3][p % 3]
        drawn.curves[title] = {}
        for run in runs:
            color, ls = _COMPLIANCE_STYLE.get(run.label, ("tab:green", "-"))
            y = run.object[:, k] if i < 0 else run.virtual[:, i, k]
            ax.plot(run.t, y, ls, color=color, lw=1.4, label=TITLE.get(run.label, run.label))
            drawn.curves[title][run.label] = (run.t, y)
        _panel(ax, title)
    _finish(
        fig,
        axes,
        len(panels),
        f"{first.names and 'virtual object and '}object displacements vs time (s)",
        path,
        right=1.0,
        below=True,
    )
    return drawn


def compliance_postures(plant: CompliancePlant, runs: Sequence[ComplianceRun], path: Path) -> Drawn:
    """002 Fig. 6(a) and 7(a): the arms at the start and at the end of each run (links as
    segments from joint to joint, the object between the contacts; the end's displacements
    magnified by ``gain``, said in the title), the obstacles as outlines (at their true place:
    their gap is not magnified), the force as an arrow on the object; in the plane's axes, or for a
    spatial robot the force's main axis and the base axis along which the robot spreads most
    besides it. With obstacles, a last panel at true scale (no magnification) around the first
    virtual object's link: the walls, the link at the start and at each run's end (the runs in
    their colours and line styles), each run's least clearance (m) in its legend. What was drawn:
    per run the joints' coordinates at the start and the end, ``lines["gain"]``, and with
    obstacles ``curves["zoom"]`` (per run the link's two ends at its end, true scale: x and y),
    ``lines["zoom_limits"]`` (x0, x1, y0, y1 of that panel) and ``lines["clearance"]`` (each
    run's least clearance, in ``runs`` order)."""
    import pinocchio as pin

    robot = plant.robot
    model, data = robot.model, robot.model.createData()
    chains = _arm_chains(robot)

    def points_at(q: np.ndarray) -> list[np.ndarray]:
        pin.framesForwardKinematics(model, data, q)
        return [np.array([data.oMi[j].translation for j in chain]
                         + [data.oMf[tip].translation]) for chain, tip in chains]  # fmt: skip

    start = points_at(runs[0].q[0])
    every = np.vstack(start)
    if plant.scenario.compliance.space == "plane":
        axes_shown = [0, 1]
    else:  # the force's main axis and the one the robot spreads most along besides it
        force_axis = int(np.argmax(np.abs(plant.wrench()[:3])))
        spread = [a for a in np.argsort(np.ptp(every, axis=0))[::-1] if a != force_axis]
        axes_shown = sorted([force_axis, int(spread[0])])
    u, v = axes_shown
    names = "xyz"
    plane = plant.scenario.compliance.space == "plane"
    moved = max(float(np.abs(np.vstack(points_at(r.q[-1])) - np.vstack(start)).max()) for r in runs)
    steps = [m * 10.0**e for e in range(7) for m in (1.0, 2.0, 5.0)]  # 1, 2, 5, 10, …
    gain = max([g for g in steps if g * moved <= 0.05] or [1.0]) if moved > 0 else 1.0
    obstacles = plant.scenario.compliance.obstacles
    zoom = bool(obstacles) and bool(plant.virtual) and plane
    panels = len(runs) + (1 if zoom else 0)
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 5.2), squeeze=False)
    drawn = Drawn(path)
    for ax, run in zip(axes[0], runs, strict=False):
        drawn.curves[run.label] = {}
        for when, q, ls, alpha in (("start", run.q[0], "-", 0.35), ("end", run.q[-1], "-", 1.0)):
            points = points_at(q)
            if when == "end":  # the displacements magnified by ``gain`` (said in the title)
                points = [s0 + gain * (p - s0) for s0, p in zip(start, points, strict=True)]
            for pts in points:
                ax.plot(pts[:, u], pts[:, v], "o" + ls, color="tab:blue" if when == "end" else "0.4",
                        alpha=alpha, ms=3, lw=2)  # fmt: skip
            tips = np.array([p[-1] for p in points])
            ax.plot(tips[:, u], tips[:, v], "-", color="tab:brown", lw=5, alpha=alpha)
            drawn.curves[run.label][when] = (np.vstack(points)[:, u], np.vstack(points)[:, v])
            for vo in plant.virtual:  # each virtual object, a star (magnified as the arms)
                pin.forwardKinematics(model, data, q)
                p_v = np.asarray(data.oMi[model.getJointId(vo.link)].act(np.asarray(vo.point)))
                if when == "end":
                    pin.forwardKinematics(model, data, run.q[0])
                    p0 = np.asarray(data.oMi[model.getJointId(vo.link)].act(np.asarray(vo.point)))
                    p_v = p0 + gain * (p_v - p0)
                ax.plot(p_v[u], p_v[v], "*", color="tab:orange", ms=11, alpha=alpha,
                        label=f"virtual object: {vo.name}" if when == "end" else None)  # fmt: skip
        for o in obstacles:  # outlines: their gap (true scale) is the last panel's
            ax.add_patch(
                plt.Rectangle(
                    o.min, o.max[0] - o.min[0], o.max[1] - o.min[1], facecolor="none",
                    edgecolor="0.2", lw=0.8, hatch="////", alpha=0.6,
                )
            )  # fmt: skip
        f = plant.wrench()[:3]  # the force (N, base axes)
        pin.framesForwardKinematics(model, data, run.q[0])
        c = data.oMf[robot.frame_id("object_a")].translation[[u, v]]
        scale = 0.05 / max(float(np.hypot(f[u], f[v])), 1e-12)
        tip = (c[0] + scale * f[u], c[1] + scale * f[v])
        ax.annotate(
            "", xy=tip, xytext=tuple(c), arrowprops={"arrowstyle": "->", "color": "tab:red"}
        )
        ax.update_datalim([tuple(c), tip])  # (an annotation does not widen the view by itself)
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(f"{TITLE.get(run.label, run.label)}: {run.status}", fontsize=9)
        ax.set_xlabel(f"{names[u]} (m)")
        ax.set_ylabel(f"{names[v]} (m)")
        ax.grid(alpha=0.3)
    drawn.lines["gain"] = (gain,)
    if zoom:
        _zoom(axes[0][-1], plant, runs, drawn)
    shown = f"end (blue, displacements × {gain:g})" if gain > 1.0 else "end (blue)"
    fig.suptitle(
        f"start (grey) and {shown}; force {tuple(plant.scenario.compliance.force)} "
        f"({'N, N, N·m' if plane else 'N'}; arrow)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return drawn


def _zoom(ax: Any, plant: CompliancePlant, runs: Sequence[ComplianceRun], drawn: Drawn) -> None:
    """compliance_postures' last panel: the first virtual object's link (joint to next joint) and
    the obstacles at true scale, the link at the start (grey) and at each run's end."""
    import pinocchio as pin

    robot = plant.robot
    model, data = robot.model, robot.model.createData()
    jid = int(model.getJointId(plant.virtual[0].link))
    child = next((k for k in range(1, model.njoints) if model.parents[k] == jid), None)
    point = np.asarray(plant.virtual[0].point, dtype=float)

    def link(q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model, data, q)
        a = np.asarray(data.oMi[jid].translation)
        b = (np.asarray(data.oMi[child].translation) if child is not None
             else np.asarray(data.oMi[jid].act(2.0 * point)))  # fmt: skip
        return np.array([a[:2], b[:2]])

    walls = plant.scenario.compliance.obstacles
    start = link(runs[0].q[0])
    pin.forwardKinematics(model, data, runs[0].q[0])
    centre = np.asarray(data.oMi[jid].act(point))[:2]
    ends = {r.label: link(r.q[-1]) for r in runs}
    # a square about the virtual object at the start, three times its gap to the nearest wall, or
    # more to hold a run's link that moved further (but not a buckled one's, metres away)
    gap = float(runs[0].clearance[0, 0, :].min()) if runs[0].clearance.size else 0.0
    half = 3.0 * max(gap, 1e-6)
    for e in ends.values():
        moved = float(np.abs(e.mean(axis=0) - start.mean(axis=0)).max())
        if moved <= 3.0 * half:
            half = max(half, 1.3 * moved)
    x0, y0 = centre - half
    x1, y1 = centre + half
    for w in walls:
        ax.add_patch(plt.Rectangle(w.min, w.max[0] - w.min[0], w.max[1] - w.min[1],
                                   color="0.2", alpha=0.6))  # fmt: skip
    ax.plot(start[:, 0], start[:, 1], "-", color="0.5", lw=3, alpha=0.6, label="start")
    drawn.curves["zoom"] = {}
    clear = []
    for r in runs:
        color, ls = _COMPLIANCE_STYLE.get(r.label, ("tab:green", "-"))
        e = ends[r.label]
        c = float(r.clearance[:, 0, :].min()) if r.clearance.size else float("nan")
        clear.append(c)
        ax.plot(e[:, 0], e[:, 1], ls, color=color, lw=2,
                label=f"{TITLE.get(r.label, r.label)}: least clearance {c * 1e3:+.2f} mm")  # fmt: skip
        drawn.curves["zoom"][r.label] = (e[:, 0], e[:, 1])
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_title(f"{plant.virtual[0].name} between the walls: true scale, no magnification",
                 fontsize=9)  # fmt: skip
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    drawn.lines["zoom_limits"] = (float(x0), float(x1), float(y0), float(y1))
    drawn.lines["clearance"] = tuple(clear)


def _arm_chains(robot: Any) -> list[tuple[list[int], int]]:
    """Each arm's joints (ids, base first) and its tip frame."""
    model = robot.model
    out = []
    for name in robot.contacts or ():
        fid = robot.frame_id(name, "contacts")
        chain = [int(j) for j in model.supports[model.frames[fid].parentJoint] if j > 0]
        chain = [j for j in chain if model.names[j] not in robot.passive]
        out.append((chain, fid))
    return out
