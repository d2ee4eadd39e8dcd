"""Figures of a run (matplotlib, written as PNG without a display)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

if TYPE_CHECKING:
    from .runner import RunResult

_STYLE = {
    "pseudo": ("tab:red", "--"),
    "joint limit motion": ("tab:green", "-."),
    "qp": ("tab:blue", "-"),
}


def _style(label: str) -> tuple[str, str]:
    return _STYLE.get(label, ("tab:blue", "-"))


def joints(runs: Sequence[RunResult], path: Path, title: str = "") -> Path:
    """One panel per joint with its limits, one curve per run (000 Fig. 4-8: "pseudo", "joint limit
    motion" and the QP)."""
    first = runs[0]
    n = len(first.joint_names)
    cols = 5 if n % 5 == 0 else 4
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols, 2.4 * rows), sharex=True, squeeze=False
    )
    for i, name in enumerate(first.joint_names):
        ax = axes[i // cols][i % cols]
        for run in runs:
            color, ls = _style(run.label)
            t = [0.0, *run.t.tolist()]
            ax.plot(t, [run.q0[i], *run.q[:, i].tolist()], ls, color=color, lw=1.4, label=run.label)
        ax.axhline(first.lower[i], color="k", lw=0.8, ls=":")
        ax.axhline(first.upper[i], color="k", lw=0.8, ls=":")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", fontsize=8)
    fig.suptitle(
        title or f"{first.scenario.name[:60]}: joint angles (rad) and limits (dotted) vs time (s)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 0.92, 0.95))
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return path


def errors(runs: Sequence[RunResult], path: Path) -> Path:
    """Task error and closure errors against time."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6))
    for run in runs:
        color, ls = _style(run.label)
        a.semilogy(run.t, run.task_error + 1e-16, ls, color=color, label=run.label)
        b.semilogy(
            run.t, run.closure_position + 1e-16, ls, color=color, label=f"{run.label}: position (m)"
        )
        b.semilogy(
            run.t,
            run.closure_rotation + 1e-16,
            ls,
            color=color,
            alpha=0.5,
            label=f"{run.label}: rotation (rad)",
        )
    a.set_title("task error")
    b.set_title("closure error")
    for ax in (a, b):
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
    return path
