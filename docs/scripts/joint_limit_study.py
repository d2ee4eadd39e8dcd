"""000 §5.2, Figs. 4-8: the joint-limit criterion's settings (gain × max_step) on the shipped targets.

Runs, for a target on each arm (mirrored: ``point_to_point_limits``, the left arm's LElbowRoll;
``joint_limit_optimisation``, the right arm's RElbowRoll), the reference law of 000 eq. (33)
without Z ("pseudo") once, and with the criterion Z (``qpctrl.tasks.joints.JointLimitCriterion``,
the scenario's kind and zone) on a grid of ``controller.null_space_gain`` × ``null_space_step``;
prints, per cell, the smallest joint-limit margin over the run (°, every joint of both arms,
negative: past a limit) of each arm's run, and the settings the rule below chooses.

The rule (:func:`choose`): the cells whose runs keep every joint at least :data:`MARGIN` inside
its limits on both targets and reach the target (final task error within the scenario's
tolerance); of those, the smallest ``max_step``, then the smallest gain (the least the criterion
asks of the joints per step). The shipped scenarios' ``[controller]`` carry the chosen values.

Run: .venv/bin/python docs/scripts/joint_limit_study.py [--markdown]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from qpctrl.scenarios import runner, spec

#: the side -> its shipped scenario (the same move mirrored: the object point 4 cm towards the
#: body and 3 cm towards that side's arm)
TARGETS = {"left": "point_to_point_limits", "right": "joint_limit_optimisation"}
#: the criterion's gain (a fraction: 0 < gain ≤ 1) and step bound (rad) studied
GAINS = (0.3, 0.5, 0.7, 1.0)
STEPS = (0.01, 0.02, 0.03, 0.05)
#: the margin the chosen settings must keep on every joint of both arms (rad: 1°)
MARGIN = math.radians(1.0)


@dataclass(frozen=True)
class Cell:
    """One run's smallest margin (rad) over the run and its joint; whether it reached the target."""

    margin: float
    joint: str
    reached: bool

    @property
    def degrees(self) -> float:
        return math.degrees(self.margin)


def _cell(result: runner.RunResult) -> Cell:
    margins = result.joint_margins()
    joint = min(margins, key=margins.__getitem__)
    tol = result.scenario.checks.target_tolerance
    reached = result.status == "ok" and bool(result.steps) and result.task_error[-1] <= tol
    return Cell(margins[joint], joint, reached)


def settings(name: str, gain: float, step: float) -> spec.Scenario:
    """The shipped scenario ``name`` with the criterion's gain and step bound set."""
    return spec.load(name, [f"controller.null_space_gain={gain}",
                            f"controller.null_space_step={step}"])  # fmt: skip


def pseudo(side: str) -> Cell:
    """The reference law without Z (000 eq. 33, Z = 0) on that side's target."""
    scenario = spec.load(TARGETS[side])
    return _cell(runner.run(scenario, solver="reference", label="pseudo", null_space=False))


def criterion(side: str, gain: float, step: float) -> Cell:
    """The reference law with the criterion Z at (gain, step) on that side's target."""
    scenario = settings(TARGETS[side], gain, step)
    return _cell(runner.run(scenario, solver="reference", label="joint limit motion",
                            null_space=True))  # fmt: skip


def study(
    gains: tuple[float, ...] = GAINS, steps: tuple[float, ...] = STEPS
) -> dict[tuple[float, float], dict[str, Cell]]:
    """(gain, step) -> side -> the criterion's run on that side's target."""
    return {(g, s): {side: criterion(side, g, s) for side in TARGETS} for g in gains for s in steps}


def passes(cells: dict[str, Cell]) -> bool:
    """Every joint at least :data:`MARGIN` inside on both targets, the target reached on both."""
    return all(c.reached and c.margin >= MARGIN for c in cells.values())


def choose(grid: dict[tuple[float, float], dict[str, Cell]]) -> tuple[float, float] | None:
    """The rule: of the passing cells, the smallest step, then the smallest gain (None: none)."""
    ok = [key for key, cells in grid.items() if passes(cells)]
    return min(ok, key=lambda key: (key[1], key[0])) if ok else None


def table(
    grid: dict[tuple[float, float], dict[str, Cell]], chosen: tuple[float, float] | None
) -> str:
    """The grid as a markdown table: per cell the left / right smallest margin (°), the chosen
    cell in bold."""
    gains = sorted({g for g, _ in grid})
    steps = sorted({s for _, s in grid})
    head = "| gain \\ max_step | " + " | ".join(f"{s:g} rad" for s in steps) + " |"
    rows = [head, "|---|" + "---|" * len(steps)]
    for g in gains:
        out = []
        for s in steps:
            cells = grid[(g, s)]
            text = " / ".join(f"{cells[side].degrees:+.2f}" for side in TARGETS)
            if not all(c.reached for c in cells.values()):
                text += " (target missed)"
            out.append(f"**{text}**" if (g, s) == chosen else text)
        rows.append(f"| {g:g} | " + " | ".join(out) + " |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true", help="print only the markdown table")
    args = parser.parse_args()
    grid = study()
    chosen = choose(grid)
    if not args.markdown:
        for side in TARGETS:
            p = pseudo(side)
            print(f"pseudo, {side} target ({TARGETS[side]}): smallest margin {p.degrees:+.2f}° "
                  f"({p.joint}){'' if p.reached else ', target missed'}")  # fmt: skip
        print("joint limit motion, smallest margin (°) on the left / right target (every joint):")
    print(table(grid, chosen))
    if not args.markdown:
        for (g, s), cells in grid.items():
            joints = ", ".join(f"{side} {c.joint}" for side, c in cells.items())
            print(f"  gain {g:g}, max_step {s:g} rad: {joints}")
        rule = f"≥ {math.degrees(MARGIN):g}° on every joint of both arms, target reached"
        if chosen is None:
            print(f"no cell passes ({rule})")
        else:
            print(f"chosen ({rule}; the smallest step, then gain): gain {chosen[0]:g}, "
                  f"max_step {chosen[1]:g} rad")  # fmt: skip


if __name__ == "__main__":
    main()
