"""The shipped MuJoCo scenarios (scenarios/mujoco/, issue 32) through ``qpctrl run``.

Each run passes its checks, writes plant.xml (which MuJoCo opens, with the object's mass the run
says) and plant.png, and its figures are recomputed here from what it wrote: the object's final
distance from the scenario's last waypoint from MuJoCo's object centre in the npz (the waypoint's
offset from the object's start, not the task's code), the limits from the plant's q, the squeeze
and, for the friction grasp, the least squeeze against m g / (2 μ) (002's internal force with no
slip). The whole runs of TALOS and of the dynamic scenario are the slow tier's; here the dynamic
scenario runs its first 0.5 s.
"""

from __future__ import annotations

import json
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

from qpctrl.plants.contact import holding_squeeze
from qpctrl.scenarios import cli, spec

#: scenario -> (its --set overrides here, slow tier)
NO_COMPARISON = ["outputs.compare_reference=false"]  # (the reference law's runs: the slow tier's)
RUNS: dict[str, tuple[list[str], bool]] = {
    "mujoco/nao_box_welds": (NO_COMPARISON, False),  # 4 s at 100 Hz: ~1.5 s here
    "mujoco/nao_box_friction": (NO_COMPARISON, False),  # the same, held by friction
    "mujoco/talos_lift_mujoco": ([], True),  # ~12 s
    "mujoco/dynamic_pid_mujoco": ([], True),  # 3 s at 1 kHz with pd and computed torque: ~25 s
}


def test_the_table_covers_every_shipped_mujoco_scenario() -> None:
    assert sorted(RUNS) == spec.shipped("mujoco")
    for name in RUNS:
        s = spec.load(name)
        assert s.plant.mujoco and s.name == name.split("/")[1]


def raw(name: str) -> dict[str, Any]:
    return tomllib.loads(resources.files("qpctrl.scenarios").joinpath(f"{name}.toml").read_text())


def run(name: str, out: Path, *overrides: str) -> dict[str, Any]:
    sets = [a for item in [*RUNS[name][0], *overrides] for a in ("--set", item)]
    code = cli.main(["run", name, "--out", str(out), "--quiet", *sets])
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["exit"] = code
    return metrics


def params() -> list[Any]:
    return [
        pytest.param(name, marks=[pytest.mark.slow] if slow else [])
        for name, (_, slow) in sorted(RUNS.items())
    ]


@pytest.mark.parametrize("name", params())
def test_shipped_mujoco_scenario_passes_and_its_figures_recompute(
    name: str, tmp_path: Path
) -> None:
    m = run(name, tmp_path)
    assert m["exit"] == 0 and m["passed"], {k: v for k, v in m["checks"].items() if not v["ok"]}
    s = spec.load(name)
    plant = m["plant"]
    assert plant["engine"] == "mujoco" and plant["grasp"] == s.plant.grasp
    # plant.xml: the model MuJoCo ran, opened by MuJoCo itself
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "plant.xml"))
    body = model.body("qpctrl_object").id
    assert model.body_mass[body] == pytest.approx(plant["object_mass_kg"], rel=1e-12)
    assert model.opt.timestep == pytest.approx(plant["timestep_s"], rel=1e-12)
    assert model.nu == (len(plant["actuated"]) * (2 if plant["actuators"] == "position" else 1))
    assert (tmp_path / "plant.png").stat().st_size > 10_000
    data = np.load(tmp_path / "trajectory.npz")
    steps = m["steps"]
    position = data["plant_object_position"]
    assert position.shape == (steps, 3) and data["plant_object_error"].shape == (steps,)
    # the object's final distance from the last waypoint, from MuJoCo's centre: the waypoints'
    # offsets are from the object's start (row 0: the period's start at t = 0)
    offset = np.array(raw(name)["task"]["waypoints"][-1]["offset"])
    final = float(np.linalg.norm(position[-1] - (position[0] + offset)))
    assert final == pytest.approx(plant["object_error_m"]["final"], abs=1e-12)
    assert final <= s.plant.tracking_tolerance
    # no limit passed, recomputed from the plant's q and q̇
    lower, upper = data["lower"], data["upper"]
    q, qd = data["q"], data["qdot"]
    assert np.all(q >= lower - 1e-9) and np.all(q <= upper + 1e-9)
    robot_limits = m["limit_violations"]
    assert robot_limits == 0
    applied = np.abs(data["plant_torque_applied"])
    effort = np.array([plant["effort_limit"][j] for j in plant["actuated"]])
    assert np.all(applied <= effort * (1 + 1e-9))  # MuJoCo's clamp at the effort limits
    assert np.all(np.isfinite(qd))
    squeeze = data["plant_squeeze"]
    assert squeeze.mean() == pytest.approx(plant["squeeze_N"]["mean"], rel=1e-12)
    if s.plant.grasp == "contact":
        need = holding_squeeze(plant["object_mass_kg"], s.plant.friction)
        assert plant["holding_squeeze_N"] == pytest.approx(need, rel=1e-12)
        # 002's no-slip condition held at every step: the least squeeze above m g / (2 μ), and
        # the pads inside their friction cones (the check grasp_held)
        assert squeeze.min() > need
        assert data["plant_friction_ratio"].max() < 0.999


def test_a_dynamic_mujoco_scenario_starts_on_its_horizon(tmp_path: Path) -> None:
    """dynamic_pid_mujoco's first 0.5 s (the whole run is the slow tier's): the torque QP drives
    MuJoCo's motors, nothing past the effort limits, the hands closed to the plant's
    tolerance, the passive grasp joints free hinges (no actuator)."""
    m = run(
        "mujoco/dynamic_pid_mujoco", tmp_path, "duration=0.5", "outputs.compare_reference=false"
    )
    assert m["status"] == "ok" and m["steps"] == 500
    plant = m["plant"]
    assert plant["actuators"] == "motor" and plant["rate_hz"] == pytest.approx(1000.0)
    assert "RGrasp" not in plant["actuated"] and "LGrasp" not in plant["actuated"]
    assert plant["max_applied_ratio"] <= 1.0 + 1e-9
    assert m["checks"]["closure_position"]["ok"] and m["checks"]["limit_violations"]["ok"]
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "plant.xml"))
    assert model.nu == 6
    for joint in ("RGrasp", "LGrasp"):  # hinges with the plant's armature, no motor
        j = model.joint(joint).id
        assert model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.dof_armature[model.jnt_dofadr[j]] > 0.0


def test_the_planar_robot_with_passive_contacts_runs_on_mujoco() -> None:
    """002's planar robot with its point contacts (a passive hinge at each hand: no servo in
    MuJoCo) moves the object 5 cm diagonally in its plane on position servos: MuJoCo's object
    ends within 1e-5 m of the target (the measured command: the arms' own gravity is along their
    joint axes, so no sag), the hands' gap stays below 1e-5 m, no limit passed."""
    data = {
        "name": "planar_on_mujoco", "duration": 2.0,
        "model": {"name": "planar_5_5", "contact": "point"},
        "task": {"type": "point_to_point", "priority": "hard",
                 "waypoints": [{"offset": [0.05, 0.05, 0.0], "duration": 1.0, "hold": 1.0}]},
        "plant": {"engine": "mujoco"},
    }  # fmt: skip
    from qpctrl.scenarios import runner

    result = runner.run(spec.parse(data))
    runner.check(result)
    assert result.status == "ok" and result.violations == 0
    plant = result.plant
    assert set(plant["actuated"]) == set(result.joint_names) - {"contact_1", "contact_2"}
    position = result.plant_series["object_position"]
    final = float(np.linalg.norm(position[-1] - position[0] - np.array([0.05, 0.05, 0.0])))
    assert final == pytest.approx(plant["object_error_m"]["final"], abs=1e-12)
    assert final < 1e-5, final
    assert plant["hands_gap_m"]["max"] < 1e-5


def test_compare_runs_each_solver_on_each_plant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``qpctrl compare --plant ideal,mujoco``: one row per (plant, solver), the MuJoCo rows' object
    error and squeeze those of a single MuJoCo run, the ideal rows those of an ideal run, a peer
    on MuJoCo "not expressible" (it steps its own model), and each run's files in --out."""
    table = tmp_path / "table.csv"
    out = tmp_path / "cmp"
    code = cli.main(["compare", "mujoco/nao_box_welds", "--solvers", "daqp-direct,placo",
                     "--plant", "ideal,mujoco", "--set", "duration=1.0", "--csv", str(table),
                     "--out", str(out), "--quiet"])  # fmt: skip
    capsys.readouterr()
    assert code == 0
    rows = [line.split(",") for line in table.read_text().splitlines()]
    head = rows[0]
    assert head[-3:] == ["plant", "object_error_m", "mean_squeeze_N"]
    got = {(r[0], r[head.index("plant")]): r for r in rows[1:]}
    assert set(got) == {(s, p) for s in ("daqp-direct", "placo") for p in ("ideal", "mujoco")}
    assert got[("placo", "mujoco")][1].startswith("not expressible")
    assert got[("placo", "ideal")][1] == got[("daqp-direct", "mujoco")][1] == "ok"
    single = tmp_path / "single"
    assert cli.main(["run", "mujoco/nao_box_welds", "--set", "duration=1.0", "--set",
                     "outputs.compare_reference=false", "--out", str(single), "--quiet"]) in (0, 1)  # fmt: skip
    capsys.readouterr()
    m = json.loads((single / "metrics.json").read_text())
    row = got[("daqp-direct", "mujoco")]
    assert float(row[head.index("object_error_m")]) == m["plant"]["object_error_m"]["final"]
    assert float(row[head.index("mean_squeeze_N")]) == m["plant"]["squeeze_N"]["mean"]
    ideal = got[("daqp-direct", "ideal")]
    assert ideal[head.index("mean_squeeze_N")] == ""  # no squeeze on the ideal plant
    assert float(ideal[head.index("object_error_m")]) == float(ideal[2])  # its task error
    files = {p.name for p in out.iterdir()}
    assert {"trajectory_daqp-direct_ideal.npz", "trajectory_daqp-direct_mujoco.npz"} <= files
    assert "trajectory_placo_mujoco.npz" not in files  # (a run with no step writes none)


@pytest.mark.parametrize(
    ("value", "fragment"),
    [("ideal,mujo", "--plant: expected 'ideal' or 'mujoco', got 'mujo'; did you mean 'mujoco'?"),
     ("mujoco,mujoco", "--plant: a plant given twice"), (",", "--plant: expected a comma")],
)  # fmt: skip
def test_compare_refuses_a_bad_plant(
    value: str, fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["compare", "point_to_point", "--solvers", "daqp-direct", "--plant", value])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err, err
