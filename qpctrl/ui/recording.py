"""The browser UI's recordings: :class:`Recording` (the steps of one run in the columns of
``qpctrl run``'s trajectory files, and the target in force at each), the session's
:class:`Recorder` (the Record box, the recording in progress, the last one finished, the limit,
the ends at a limit or a new world) and :func:`export` (a recording as ``qpctrl run`` writes it).
:class:`~qpctrl.ui.session.Session` delegates to them.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Range
from qpctrl.control import StepResult
from qpctrl.scenarios import runner
from qpctrl.scenarios.outputs import OutputFolder, safe_name

from .messages import MessageBoard
from .world import DynamicStep, World

MAX_RECORD_SECONDS = 600.0  #: s: a recording stops after this much simulated time (by default)
#: the recording limit a user may set (s of its own time; ~0.34 kB a step kept for 10 joints)
RECORD_LIMIT = Range(1.0, 1800.0, unit="s", meaning="a recording's length, from its own start")


class Recording:
    """One recording: the steps of one run from its own start (``t`` counted from it, 0 at the
    tick of Record or at the restart that began it), in the columns of ``qpctrl run``'s trajectory
    files, and the target in force at each step (for the replay; not exported: the files keep
    ``qpctrl run``'s columns). ``world``: the world it records (its robot, scenario, settings);
    ``number`` counts the session's recordings (1, 2, ...); ``start_steps``: the session's step
    count at its start. The rows are kept in arrays that double when full (no allocation per step
    but the status's text)."""

    SCALARS = ("t", "task_error", "closure_position", "closure_rotation", "solve_time",
               "step_time", "iterations", "violation", "limit_margin")  # fmt: skip

    def __init__(
        self,
        world: World | None = None,
        number: int = 0,
        start_steps: int = 0,
        limit: float = MAX_RECORD_SECONDS,
    ) -> None:
        self.world = world
        self.number = number
        self.start_steps = start_steps
        self.limit = limit  #: s from its start: it stops there
        self.ended = ""  #: why it ended ("" while it records, or before its first step)
        self.status: list[str] = []
        self._n = 0
        self._buffers: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n

    @property
    def name(self) -> str:
        """How the panel names it: "recording 2 (point_to_point)"."""
        scenario = f" ({self.world.base.name})" if self.world is not None else ""
        return f"recording {self.number}{scenario}"

    @property
    def duration(self) -> float:
        """s: the time of its last row (0 when empty)."""
        return float(self._buffers["t"][self._n - 1]) if self._n else 0.0

    def _grow(self, nq: int, na: int) -> None:
        size = max(256, 2 * len(self._buffers.get("t", ())))
        shapes: dict[str, tuple[int, ...]] = {name: () for name in self.SCALARS}
        shapes.update(q=(nq,), qdot=(nq,), tau=(na,), tau_asked=(na,), target=(3,),
                      target_rotation=(3, 3))  # fmt: skip
        grown = {}
        for name, shape in shapes.items():
            dtype = np.int64 if name == "iterations" else float
            grown[name] = np.empty((size, *shape), dtype=dtype)
            if name in self._buffers:
                grown[name][: self._n] = self._buffers[name][: self._n]
        self._buffers = grown

    def add(
        self, t: float, res: StepResult | DynamicStep, task_error: float, target: pin.SE3
    ) -> None:
        """One row: the step ``res`` ending at ``t`` (s from the recording's start), the task's
        error and the target in force."""
        na = len(res.tau) if isinstance(res, DynamicStep) else 0
        if self._n == len(self._buffers.get("t", ())):
            self._grow(len(res.q), na)
        b, k = self._buffers, self._n
        b["t"][k] = t
        b["q"][k] = res.q
        b["qdot"][k] = res.qdot
        if isinstance(res, DynamicStep) and na == b["tau"].shape[1]:
            b["tau"][k] = res.tau
            b["tau_asked"][k] = res.asked
        b["task_error"][k] = task_error
        runner.store_step(b, k, res)
        b["target"][k] = target.translation
        b["target_rotation"][k] = target.rotation
        self.status.append(res.status)
        self._n += 1

    def column(self, name: str) -> np.ndarray:
        """A copy of one column's rows (``t``, ``q``, ``target``, ...; :data:`runner.PER_STEP`)."""
        if not self._n:
            return np.zeros((0, 0)) if name in ("q", "qdot", "tau", "tau_asked") else np.zeros(0)
        return self._buffers[name][: self._n].copy()

    def result(self, world: World | None = None) -> runner.RunResult:
        """The recording as a :class:`runner.RunResult` (of its own world; ``world`` for a
        recording made without one)."""
        world = self.world if self.world is not None else world
        if world is None:
            raise ValueError("recording: it records no world")
        plant = world.plant
        torques: dict[str, Any] = {}
        if plant is not None and self._n and self._buffers["tau"].shape[1] == len(plant.names):
            torques = {
                "torque_names": list(plant.names),
                "tau": self.column("tau"),
                "tau_asked": self.column("tau_asked"),
                "effort": plant.effort.copy(),
                "dynamics": {"law": plant.law_name, "dt_s": plant.dt},
            }
        arrays: dict[str, Any] = {name: self.column(name) for name in runner.PER_STEP}
        return runner.RunResult(
            scenario=world.scenario,
            solver=world.settings.solver,
            label="ui recording",
            joint_names=world.robot.joint_names,
            lower=world.robot.lower,
            upper=world.robot.upper,
            step_status=list(self.status),
            q0=world.q0,
            **arrays,
            **torques,
        )


class Recorder:
    """A session's recordings (its Record box): :attr:`record`, the one in progress or the last
    begun; :attr:`last_finished`, the last that ended with rows; :attr:`limit`, the next one's
    length (s from its start, :data:`RECORD_LIMIT`). Its methods are called with the session's
    lock held; what they say goes to the session's ``messages``."""

    def __init__(self, messages: MessageBoard) -> None:
        self.messages = messages
        self.on = False  #: the Record box: the steps go into ``record``
        self.record = Recording()  #: the recording in progress, or the last one begun
        self.last_finished: Recording | None = None  #: the last recording that ended with rows
        self.limit = MAX_RECORD_SECONDS  #: s from a recording's start (RECORD_LIMIT)

    def set(self, on: bool, world: World, steps: int) -> None:
        """The Record box: ticked, a new recording begins at the session's step ``steps`` (a
        repeated tick changes nothing); unticked, the one in progress ends (its rows kept)."""
        if on and not self.on:
            self.messages.clear("record.limit")
            self.begin(world, steps)
        elif not on and self.on:
            self.end("unticked")
        self.on = bool(on)

    def set_limit(self, limit: float) -> None:
        """The limit (checked by the caller): the recording in progress takes it when it is not
        yet that long (else it keeps its own, said so: a value typed on the way to another never
        stops it)."""
        self.limit = limit
        rec = self.record
        if self.on and limit != rec.limit:
            if limit > rec.duration:
                rec.limit = limit
            else:  # (never stopped by a value typed on the way to a longer one)
                self.messages.post("event.record.limit", "info",
                                   f"Record limit {limit:g} s: from the next recording on "
                                   f"(recording {rec.number} is {rec.duration:.2f} s long "
                                   f"already; it keeps {rec.limit:g} s)")  # fmt: skip

    def last(self) -> Recording | None:
        """The last recording that ended, else the one in progress so far; None before any row."""
        if self.last_finished is not None:
            return self.last_finished
        return self.record if len(self.record) else None

    def begin(self, world: World, steps: int) -> None:
        """A new recording of ``world`` from the session's step ``steps``."""
        self.record = Recording(world, self.record.number + 1, steps, self.limit)

    def end(self, why: str) -> None:
        """The recording in progress ends; kept as the last finished one if it has rows."""
        rec = self.record
        rec.ended = why
        if len(rec):
            self.last_finished = rec

    def restart(self, why: str, world: World, steps: int) -> None:
        """After a new world (a reset, a load, a mode or dynamics change): the recording in
        progress ends there and, the box still ticked, a new one begins (each recording one run,
        t from its own start). Compliance mode records nothing: the box is unticked."""
        if not self.on:
            return
        old = self.record
        self.end(f"the {why}")
        what = (
            f"recording {old.number} ended at the {why} ({len(old)} steps, {old.duration:.2f} s; "
            "Download and Replay give it)"
            if len(old)
            else f"recording {old.number} ended at the {why} (no steps)"
        )
        if world.compliance is not None:
            self.on = False
            self.messages.post("event.record", "info", f"{what}; compliance mode records nothing")
            return
        self.begin(world, steps)
        self.messages.post(
            "event.record", "info", f"{what}; recording {self.record.number} began, t from 0"
        )

    def add(
        self,
        world: World,
        steps: int,
        res: StepResult | DynamicStep,
        task_error: float,
        target: pin.SE3,
    ) -> None:
        """The session's step ``steps`` into the recording, t counted from its start; at the limit
        the recording stops (the box unticked) and a held message says so, its steps kept."""
        rec = self.record
        t = (steps - rec.start_steps) * world.dt  # (as the runner counts: k·dt)
        rec.add(t, res, task_error, target)
        if t >= rec.limit * (1.0 - 1e-12):
            self.on = False
            self.end("its limit")
            self.messages.hold(
                "record.limit",
                "warning",
                f"recording {rec.number} stopped at its limit, {rec.limit:g} s from its "
                f"start: {len(rec)} steps recorded (Download and Replay give them; tick Record "
                "to record again)",
            )


def export(result: runner.RunResult, name: str, number: int, kind: str) -> tuple[str, bytes]:
    """A recording's ``result`` as ``qpctrl run`` writes it (``kind`` "csv" or "npz", both files
    written whatever the scenario's [outputs] say): (its file name, from the scenario's ``name``
    and the recording's ``number``; its bytes)."""
    result.scenario = replace(
        result.scenario, outputs=replace(result.scenario.outputs, npz=True, csv=True)
    )
    with tempfile.TemporaryDirectory(prefix="qpctrl-ui-") as tmp:
        with OutputFolder(Path(tmp) / "out", "qpctrl app recording", field="recording") as folder:
            runner.save(result, folder)
            folder.commit(runner.metrics_of(result))
        file = f"{safe_name(name)}_recording{number}.{kind}"
        return file, (Path(tmp) / "out" / f"trajectory.{kind}").read_bytes()
