"""000 Figs. 4-8 on both arms: docs/figures/joint_limits.png, and the shipped runs' own figures.

For each of the mirrored targets (``point_to_point_limits``: the left arm; ``joint_limit_optimisation``:
the right arm) the three laws from the same start, as ``qpctrl run`` runs them: "pseudo" (000
eq. 33 without Z), "joint limit motion" (with the criterion Z, the scenario's settings) and the QP
(the limits as inequalities). One row per arm: the arm's q1-q5 (000's numbering of the arm's
joints) in degrees with the limits as lines, and a last panel zoomed on the joint the move drives
to its limit: the region past the limit shaded, the limit and the 1° margin of the criterion's
settings (docs/scripts/joint_limit_study.py) as lines, each law's smallest margin (°) by its curve.

Also rewrites the runs' ``qpctrl run`` figures the docs show (qpctrl.scenarios.plots.joints and
.errors of the same runs): docs/point_to_point_limits_joints.png, docs/point_to_point_limits_errors.png,
docs/joint_limit_optimisation_joints.png, docs/figures/joint_limit_optimisation_errors.png.

Run: .venv/bin/python docs/scripts/joint_limit_figures.py
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from qpctrl.scenarios import plots, runner, spec

DOCS = Path(__file__).resolve().parents[1]
OUT = DOCS / "figures" / "joint_limits.png"
#: arm -> (its shipped scenario, its q1-q5, the joint the move drives to its limit)
ARMS = {
    "left": ("point_to_point_limits",
             ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw"), "LElbowRoll"),
    "right": ("joint_limit_optimisation",
              ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw"), "RElbowRoll"),
}  # fmt: skip
#: the legend's names of the runs
NAMES = {"pseudo": "pseudo (eq. 33, Z = 0)", "joint limit motion": "joint limit motion (Z)",
         "qp": "QP (limits as inequalities)"}  # fmt: skip
#: the shipped runs' ``qpctrl run`` figures the docs show (where they show them)
RUN_FIGURES = {
    "point_to_point_limits": (DOCS / "point_to_point_limits_joints.png",
                              DOCS / "point_to_point_limits_errors.png"),
    "joint_limit_optimisation": (DOCS / "joint_limit_optimisation_joints.png",
                                 DOCS / "figures" / "joint_limit_optimisation_errors.png"),
}  # fmt: skip
MARGIN_DEG = 1.0  # the criterion's settings keep every joint this far inside (the study's rule)
ZOOM_DEG = (-6.0, 8.0)  # the zoomed panel: this much past / inside the limit (°)


def runs(name: str) -> list[runner.RunResult]:
    """The three laws on a shipped scenario, labelled as ``qpctrl run`` labels them."""
    scenario = spec.load(name)
    return [runner.run(scenario, solver="reference", label="pseudo", null_space=False),
            runner.run(scenario, solver="reference", label="joint limit motion", null_space=True),
            runner.run(scenario, label="qp")]  # fmt: skip


def _margin_deg(run: runner.RunResult, joint: str) -> float:
    return math.degrees(run.joint_margins()[joint])


def figure(arms: Mapping[str, Sequence[runner.RunResult]], path: Path = OUT) -> plots.Drawn:
    """The figure (see the module docstring) of each arm's three runs; what it drew, in degrees:
    per panel ("<arm> <joint>", and "<arm> <joint> zoom") per run label the (t, q) curves, and the
    panel's lines (the limits; the zoom's: the limit and the limit moved 1° inside)."""
    fig, axes = plt.subplots(len(arms), 6, figsize=(19.5, 3.1 * len(arms)), squeeze=False)
    drawn = plots.Drawn(path)
    for row, (arm, results) in enumerate(arms.items()):
        _, joints, near = ARMS[arm]
        first = results[0]
        for col, joint in enumerate((*joints, near)):
            zoom = col == len(joints)
            ax = axes[row][col]
            key = f"{arm} {joint}" + (" zoom" if zoom else "")
            drawn.curves[key] = {}
            i = first.joint_names.index(joint)
            lower, upper = math.degrees(first.lower[i]), math.degrees(first.upper[i])
            for run in results:
                color, ls = plots._style(run.label)
                t = np.concatenate(([0.0], run.t))
                q = np.degrees(np.concatenate(([run.q0[i]], run.q[:, i])))
                label = NAMES.get(run.label, run.label)
                ax.plot(t, q, ls, color=color, lw=2.2 if run.label == "qp" else 1.5, label=label)
                drawn.curves[key][run.label] = (t, q)
            if not zoom:
                for limit in (lower, upper):
                    ax.axhline(limit, color="0.25", lw=1.0)
                drawn.lines[key] = (lower, upper)
                ax.set_title(f"q{col + 1} ({joint}), °", fontsize=9)
            else:
                # the limit the move drives the joint to: the one the pseudoinverse run came nearer
                ends = np.degrees(np.concatenate(([first.q0[i]], first.q[:, i])))
                at_lower = float(np.min(ends - lower)) < float(np.min(upper - ends))
                limit, inside = (lower, 1.0) if at_lower else (upper, -1.0)
                past, deep = limit - inside * abs(ZOOM_DEG[0]), limit + inside * ZOOM_DEG[1]
                ax.axhspan(min(limit, past), max(limit, past), color="tab:red", alpha=0.12,
                           label="past the limit")  # fmt: skip
                ax.axhline(limit, color="0.25", lw=1.2)
                ax.axhline(limit + inside * MARGIN_DEG, color="0.25", lw=0.8, ls=(0, (1, 2)),
                           label=f"{MARGIN_DEG:g}° inside")  # fmt: skip
                ax.set_ylim(min(past, deep), max(past, deep))
                drawn.lines[key] = (limit, limit + inside * MARGIN_DEG)
                ax.set_title(f"q4 ({joint}) at its limit {limit:.2f}°, zoomed", fontsize=9)
                # each law's smallest margin written by its curve's end (past its line for the
                # pseudoinverse's, inside it for the others': the QP's in the 1° band)
                for run in results:
                    color, _ = plots._style(run.label)
                    end = math.degrees(run.q[-1, i])
                    shift = {"pseudo": -0.9, "joint limit motion": 0.9, "qp": 0.45}[run.label]
                    ax.text(1.9, end + inside * shift, f"{run.label}: {_margin_deg(run, joint):+.2f}°",
                            color=color, fontsize=7, va="center", ha="left")  # fmt: skip
            ax.set_xlabel("t (s)", fontsize=7)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        axes[row][0].set_ylabel(f"{arm} arm ({ARMS[arm][0]})", fontsize=9)
    handles, labels = axes[0][-1].get_legend_handles_labels()  # the runs, the band, the margin
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle("000 Figs. 4-8 on each arm: joint angles (°) and limits (lines) vs time (s); "
                 "last panel: the elbow near its limit", fontsize=10)  # fmt: skip
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return drawn


def main() -> None:
    arms = {arm: runs(name) for arm, (name, _, _) in ARMS.items()}
    drawn = figure(arms)
    print(f"wrote {drawn.path}")
    for arm, results in arms.items():
        name, _, near = ARMS[arm]
        margins = ", ".join(f"{r.label} {_margin_deg(r, near):+.2f}°" for r in results)
        print(f"  {arm} ({name}), {near}'s smallest margin: {margins}")
        joints_png, errors_png = RUN_FIGURES[name]
        plots.joints(results, joints_png, joints=results[0].scenario.outputs.joints)
        plots.errors(results, errors_png)
        print(f"wrote {joints_png}, {errors_png}")


if __name__ == "__main__":
    main()
