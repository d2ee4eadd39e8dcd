"""Issue 32's findings: where the ideal plant and the MuJoCo plant differ, and why, with numbers.

Runs the shipped ``mujoco/nao_box_welds`` scenario (the NAO lifts a 0.2 kg box 3 cm and back at
100 Hz) on the ideal plant and on MuJoCo, varying one thing at a time from the shipped settings:

* the servos' command: the set-point integrating the controller's steps ("integrated") or the
  measured q plus the step ("measured"), and velocity servos instead of position servos;
* the servos' gains: kp × 0.3 and × 3 of the default (effort / 10 mrad), kv critical for each;
* the control rate: 50, 100, 200 and 300 Hz, and 1 kHz measured (the one-period delay: the controller steps from the
  q measured at the period's start, and the servos reach its set-point over the period);
* the object's mass: 0.05, 0.2, 0.3 and 0.4 kg (the kinematic controller knows none).

and the friction scenario ``mujoco/nao_box_friction`` (the box held by the pads' friction alone) at
μ = 0.8 down to 0.1: the squeeze the servos keep against the least friction holds with.

and every shipped MuJoCo scenario whole.

Per run: MuJoCo's object against the target (the largest over the run and at its end, mm), the
hands' largest gap (µm), the squeeze (mean and range, N), the largest servo torque against the
effort limit, and the ideal plant's own largest task error beside it. Writes
docs/data/mujoco_findings.json and prints the table (``--markdown``: as docs/guide/mujoco-plant.md
has it).

Run: .venv/bin/python docs/scripts/mujoco_findings.py [--markdown]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from qpctrl.plants.mujoco import servo_gains
from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.runner import (
    SLIPPING,
)  # (a pad at its friction cone's edge: check grasp_held)

SCENARIO = "mujoco/nao_box_welds"
OUT = Path(__file__).resolve().parents[1] / "data" / "mujoco_findings.json"


def variants() -> list[tuple[str, list[str]]]:
    """(label, --set overrides) of each run."""
    robot, _ = runner.build_robot(spec.load(SCENARIO))
    kp, _ = servo_gains(robot)
    out: list[tuple[str, list[str]]] = [
        ("ideal plant", ["plant.engine=ideal"]),
        ("MuJoCo, shipped (position, integrated, 100 Hz, 0.2 kg)", []),
        ("command measured", ["plant.command=measured"]),
        ("velocity servos", ["plant.actuators=velocity"]),
        ("1 kHz, command measured", ["plant.rate=1000", "plant.command=measured"]),
        ("1 kHz, velocity servos", ["plant.rate=1000", "plant.actuators=velocity"]),
    ]
    for scale in (0.3, 3.0):  # one kp for every joint: the mean default, scaled
        out.append((f"kp × {scale:g} (mean default {kp.mean():.0f} N·m/rad)",
                    [f"plant.kp={scale * kp.mean():.6g}"]))  # fmt: skip
    for rate in (50, 200, 300):
        out.append((f"{rate} Hz", [f"plant.rate={rate}"]))
    for mass in (0.05, 0.3, 0.4):
        out.append((f"object {mass:g} kg", [f"plant.object_mass={mass}"]))
    return out


def measure(label: str, sets: list[str]) -> dict[str, Any]:
    result = runner.run(spec.load(SCENARIO, sets))
    runner.check(result)
    row: dict[str, Any] = {"label": label, "sets": sets, "status": result.status,
                           "passed": result.passed, "max_task_error_m": float(result.task_error.max())}  # fmt: skip
    if result.plant:
        p = result.plant
        row.update({
            "object_error_max_m": p["object_error_m"]["max"],
            "object_error_final_m": p["object_error_m"]["final"],
            "hands_gap_max_m": p["hands_gap_m"]["max"],
            "squeeze_mean_N": p["squeeze_N"]["mean"],
            "squeeze_min_N": p["squeeze_N"]["min"],
            "squeeze_max_N": p["squeeze_N"]["max"],
            "max_torque_ratio": p["max_torque_ratio"],
            "steps_saturated": p["steps_saturated"],
            "rate_hz": p["rate_hz"],
        })  # fmt: skip
    else:
        row["object_error_max_m"] = float(result.task_error.max())
        row["object_error_final_m"] = float(result.task_error[-1])
    return row


FRICTION_SCENARIO = "mujoco/nao_box_friction"
#: the pads' friction coefficients tried on the friction scenario (its own: 0.8)
FRICTIONS = (0.8, 0.4, 0.3, 0.2, 0.1)
#: the box is held while MuJoCo's box stays within this distance of its target (m)
HELD = 2e-3


def friction_rows() -> list[dict[str, Any]]:
    """The friction scenario at each μ of :data:`FRICTIONS`: the squeeze the servos keep (its
    least over the run), the least that friction holds with (m g / 2μ, 002's internal force
    with no slip), the friction cone's use and the slip, and whether the box was held."""
    rows = []
    for mu in FRICTIONS:
        result = runner.run(spec.load(FRICTION_SCENARIO, [f"plant.friction={mu}"]))
        runner.check(result)
        p = result.plant
        rows.append({
            "friction": mu, "status": result.status, "passed": result.passed,
            "holding_squeeze_N": p["holding_squeeze_N"], "squeeze_min_N": p["squeeze_N"]["min"],
            "squeeze_mean_N": p["squeeze_N"]["mean"],
            "friction_ratio_max": p["friction_ratio"]["max"], "slip_max_m_s": p["slip_m_s"]["max"],
            "object_error_final_m": p["object_error_m"]["final"],
            "object_error_max_m": p["object_error_m"]["max"],
        })  # fmt: skip
    return rows


def friction_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| μ | m g / 2μ (N) | squeeze, least [mean] (N) | friction ratio, largest | slip, "
             "largest (mm/s) | object error, largest (mm) | the box |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(
            f"| {r['friction']:g} | {r['holding_squeeze_N']:.3g} | {r['squeeze_min_N']:.3g} "
            f"[{r['squeeze_mean_N']:.3g}] | {r['friction_ratio_max']:.3g} | "
            f"{r['slip_max_m_s'] * 1e3:.3g} | {r['object_error_max_m'] * 1e3:.3g} | "
            f"{'no slip' if r['friction_ratio_max'] < SLIPPING else 'slipped'}, "
            f"{'held' if r['object_error_max_m'] <= HELD else 'dropped'} |"
        )
    return "\n".join(lines)


def shipped_rows() -> list[dict[str, Any]]:
    """Each shipped MuJoCo scenario (scenarios/mujoco/) run whole, with its checks."""
    rows = []
    for name in spec.shipped("mujoco"):
        result = runner.run(spec.load(name))
        runner.check(result)
        p = result.plant
        rows.append({
            "scenario": name, "passed": result.passed, "status": result.status,
            "grasp": p["grasp"], "actuators": p["actuators"], "rate_hz": p["rate_hz"],
            "object_mass_kg": p["object_mass_kg"],
            "object_error_max_m": p["object_error_m"]["max"],
            "object_error_final_m": p["object_error_m"]["final"],
            "hands_gap_max_m": p["hands_gap_m"]["max"], "squeeze_N": p["squeeze_N"],
            "max_torque_ratio": p["max_torque_ratio"], "limit_violations": result.violations,
            "step_us_median": float(np.median(result.step_time) * 1e6),
        })  # fmt: skip
    return rows


def shipped_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| scenario | plant | checks | object error, largest / at the end (mm) | hands' gap "
             "(µm) | squeeze, mean [range] (N) | servo or motor τ/τ_max | limits passed |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        sq = r["squeeze_N"]
        lines.append(
            f"| `{r['scenario']}` | {r['actuators']}, {r['rate_hz']:g} Hz, {r['grasp']}, "
            f"{r['object_mass_kg']:g} kg | {'pass' if r['passed'] else 'FAIL'} | "
            f"{r['object_error_max_m'] * 1e3:.3g} / {r['object_error_final_m'] * 1e3:.3g} | "
            f"{r['hands_gap_max_m'] * 1e6:.3g} | {sq['mean']:.3g} [{sq['min']:.3g}, "
            f"{sq['max']:.3g}] | {r['max_torque_ratio']:.2f} | {r['limit_violations']} |"
        )
    return "\n".join(lines)


def table(rows: list[dict[str, Any]]) -> str:
    head = ("| run | object error, largest (mm) | at the end (mm) | hands' gap (µm) | squeeze, mean "
            "[range] (N) | servo τ/τ_max |\n|---|---|---|---|---|---|")  # fmt: skip
    lines = [head]
    for r in rows:
        if "squeeze_mean_N" in r:
            sq = f"{r['squeeze_mean_N']:.3g} [{r['squeeze_min_N']:.3g}, {r['squeeze_max_N']:.3g}]"
            gap, ratio = f"{r['hands_gap_max_m'] * 1e6:.3g}", f"{r['max_torque_ratio']:.2f}"
        else:
            sq, gap, ratio = "—", "0 (closed by the controller)", "—"
        lines.append(
            f"| {r['label']} | {r['object_error_max_m'] * 1e3:.3g} | "
            f"{r['object_error_final_m'] * 1e3:.3g} | {gap} | {sq} | {ratio} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true")
    args = parser.parse_args()
    rows = [measure(label, sets) for label, sets in variants()]
    friction = friction_rows()
    shipped = shipped_rows()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"scenario": SCENARIO, "runs": rows,
                               "friction_scenario": FRICTION_SCENARIO, "friction": friction,
                               "shipped": shipped}, indent=1) + "\n")  # fmt: skip
    if args.markdown:
        print(shipped_table(shipped))
        print()
        print(table(rows))
        print()
        print(friction_table(friction))
    else:
        for r in rows:
            print({k: (round(v, 9) if isinstance(v, float) else v) for k, v in r.items()})
    assert all(np.isfinite(r["object_error_max_m"]) for r in rows)


if __name__ == "__main__":
    main()
