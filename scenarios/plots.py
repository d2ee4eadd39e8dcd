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


def errors(runs: Sequence[RunResult], path: Path) -> Drawn:
    """Task error and closure errors against time (what was drawn: panels "task error",
    "closure position", "closure rotation")."""
    drawn = Drawn(path, {"task error": {}, "closure position": {}, "closure rotation": {}})
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    for run in runs:
        color, ls = _style(run.label)
        ls = "-" if run.label == "qp" else ls  # (dotted only over the joint curves)
        drawn.curves["task error"][run.label] = (run.t, run.task_error)
        drawn.curves["closure position"][run.label] = (run.t, run.closure_position)
        drawn.curves["closure rotation"][run.label] = (run.t, run.closure_rotation)
        a.semilogy(run.t, run.task_error + 1e-16, ls, color=color, label=_name(run))
        b.semilogy(
            run.t,
            run.closure_position + 1e-16,
            ls,
            color=color,
            label=f"{_name(run)}: position (m)",
        )
        b.semilogy(
            run.t,
            run.closure_rotation + 1e-16,
            ls,
            color=color,
            alpha=0.5,
            label=f"{_name(run)}: rotation (rad)",
        )
    pose = runs[0].scenario.task.type == "object_pose"
    a.set_title("task error (m; a pose: √(‖e_p‖² + L²‖e_r‖²))" if pose else "task error (m)")
    b.set_title("closure error")
    for ax in (a, b):
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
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
    segments from joint to joint, the object between the contacts), the obstacles as rectangles,
    the force as an arrow on the object; in the plane's axes, or for a spatial robot the force's
    main axis and the base axis along which the robot spreads most besides it (what was drawn: per run the joints' coordinates on them at
    the start and the end, and ``lines["gain"]``, the end's magnification)."""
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
    fig, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 5.2), squeeze=False)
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
        for o in plant.scenario.compliance.obstacles:
            ax.add_patch(
                plt.Rectangle(
                    o.min, o.max[0] - o.min[0], o.max[1] - o.min[1], color="0.2", alpha=0.6
                )
            )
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
