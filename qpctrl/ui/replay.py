"""Replay in the UI: a recording of this session, or a ``qpctrl run`` output folder's
trajectory.npz (named with ``app.py --replay DIR``, or a file a client uploads).

A file is untrusted input: :func:`read_npz` checks the archive before reading it (its size, the
size of its arrays unpacked, no pickled objects) and then every key it uses, naming the key and
what was expected (in words) when it is wrong: ``t`` (s, one per step, finite, increasing), ``q``
and ``qdot`` (one row per step, one column per joint), ``joint_names`` (distinct names),
``lower`` and ``upper`` (one per joint, lower ≤ upper); ``status`` (one text per step) and ``q0``
are checked when present. :func:`check_robot` then refuses a trajectory whose joints are not the
robot's in force (names, order and limits), naming the first difference and the recording's
scenario when it is known (the folder's metrics.json ``scenario``).

:class:`Player` plays one :class:`Trajectory` against the wall clock (play, pause, a speed of
:data:`SPEED`, a time to seek to) and gives the row to draw: **the recorded row nearest the
replay's time** (never an interpolation: the configuration drawn is one the controller produced,
its loop closed), with the object's pose computed from it.
"""

from __future__ import annotations

import io
import json
import math
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Range, shorten, shorten_path
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.models import Robot

if TYPE_CHECKING:
    from .session import JointRow, Recording

MAX_UPLOAD_BYTES = 32 * 1024 * 1024  #: an uploaded file's size (B): ~10 min of 30 joints at 100 Hz
MAX_FOLDER_BYTES = 512 * 1024 * 1024  #: a --replay folder's trajectory.npz (B)
MAX_NAME = 120  #: characters of a name shown (an uploaded file's, a folder's)
#: the replay's speeds offered (× wall time)
SPEEDS = ("0.1×", "0.25×", "0.5×", "1×", "2×", "5×", "10×")
SPEED = Range(0.1, 10.0, unit="×", meaning="the replay's speed against wall time")
LAST_RECORDING = "last recording"  #: the replay source of the session's own recording
#: the keys a trajectory.npz must have, and what each holds
REQUIRED = {
    "t": "the time of each step (s)",
    "q": "the joint positions (rad), one row per step",
    "qdot": "the joint velocities (rad/s), one row per step",
    "joint_names": "the joints' names",
    "lower": "the joints' lower limits (rad)",
    "upper": "the joints' upper limits (rad)",
}


class ReplayError(ValueError):
    """A trajectory that cannot be replayed (its text names the file, the key and what was
    expected)."""


@dataclass(frozen=True)
class Trajectory:
    """A recorded trajectory to replay: one row per step (``t`` increasing, s)."""

    name: str  #: as the panel shows it
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    status: tuple[str, ...] = ()
    target: np.ndarray | None = None  #: (steps, 3) m: the target in force (a UI recording's)
    target_rotation: np.ndarray | None = None  #: (steps, 3, 3)
    scenario: str | None = None  #: the scenario recorded, where known
    mode: str | None = None  #: the task mode recorded (a UI recording's)

    @property
    def steps(self) -> int:
        return len(self.t)

    @property
    def start(self) -> float:
        return float(self.t[0])

    @property
    def end(self) -> float:
        return float(self.t[-1])

    def index(self, t: float) -> int:
        """The row nearest the time ``t`` (s; the earlier of two as near)."""
        i = int(np.searchsorted(self.t, t))
        if i <= 0:
            return 0
        if i >= self.steps:
            return self.steps - 1
        return i - 1 if t - self.t[i - 1] <= self.t[i] - t else i


def from_recording(rec: Recording) -> Trajectory:
    """The session's recording ``rec`` (with its target at each step)."""
    world = rec.world
    if world is None or not len(rec):
        raise ReplayError("replay: nothing recorded yet (tick Record, then play)")
    return Trajectory(
        name=rec.name,
        t=rec.column("t"),
        q=rec.column("q"),
        qdot=rec.column("qdot"),
        joint_names=tuple(world.robot.joint_names),
        lower=np.array(world.robot.lower),
        upper=np.array(world.robot.upper),
        status=tuple(rec.status),
        target=rec.column("target"),
        target_rotation=rec.column("target_rotation"),
        scenario=world.base.name,
        mode=world.mode,
    )


def size_text(n: int) -> str:
    """A size in bytes in words: "17.2 KiB", "32 MiB"."""
    if n < 2**20:
        return f"{n / 1024:.3g} KiB"
    return f"{n / 2**20:.3g} MiB"


def _rows(n: int) -> str:
    return f"{n} row" + ("" if n == 1 else "s")


def _shape_text(a: np.ndarray) -> str:
    """An array's shape in words: "a single value", "49 values", "49 rows × 10 columns"."""
    if a.ndim == 0:
        return "a single value"
    if a.ndim == 1:
        return f"{a.shape[0]} value" + ("" if a.shape[0] == 1 else "s")
    if a.ndim == 2:
        return f"{_rows(a.shape[0])} × {a.shape[1]} columns"
    return "an array of " + " × ".join(str(d) for d in a.shape)


_KINDS = {"b": "true/false values", "U": "texts", "S": "bytes", "O": "objects", "c": "complex numbers",
          "M": "dates", "m": "durations", "V": "records"}  # fmt: skip


def _numbers(
    a: np.ndarray, where: str, key: str, shape: tuple[int, ...], meaning: str
) -> np.ndarray:
    """``a`` as floats of ``shape`` (-1: any length), finite; ReplayError naming ``key``."""
    expected = (
        f"{shape[0]} values" if len(shape) == 1 and shape[0] >= 0
        else "a list of values" if len(shape) == 1
        else f"{_rows(shape[0])} × {shape[1]} columns"
    )  # fmt: skip
    if a.dtype.kind not in "iuf":
        got = _KINDS.get(a.dtype.kind, str(a.dtype))
        raise ReplayError(f"{where}: key {key!r} ({meaning}): expected numbers, got {got}")
    if a.ndim != len(shape) or any(s >= 0 and d != s for d, s in zip(a.shape, shape, strict=False)):
        raise ReplayError(
            f"{where}: key {key!r} ({meaning}): expected {expected}, got {_shape_text(a)}"
        )
    out = np.asarray(a, dtype=float)
    bad = ~np.isfinite(out)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise ReplayError(
            f"{where}: key {key!r} ({meaning}): expected finite numbers, got a "
            f"{'NaN' if np.isnan(out[bad]).any() else 'infinite value'} at row {row + 1}"
        )
    return out


def _texts(a: np.ndarray, where: str, key: str, n: int, meaning: str) -> tuple[str, ...]:
    if a.dtype.kind != "U":
        got = _KINDS.get(a.dtype.kind, "numbers")
        raise ReplayError(f"{where}: key {key!r} ({meaning}): expected texts, got {got}")
    if a.ndim != 1 or (n >= 0 and len(a) != n):
        raise ReplayError(
            f"{where}: key {key!r} ({meaning}): expected "
            f"{f'{n} texts' if n >= 0 else 'a list of texts'}, got {_shape_text(a)}"
        )
    return tuple(str(v) for v in a)


def read_npz(
    data: bytes, name: str, max_bytes: int = MAX_UPLOAD_BYTES, scenario: str | None = None
) -> Trajectory:
    """A trajectory.npz's bytes (untrusted: see the module docstring), named ``name`` in the
    panel and the messages; ReplayError naming the file and the key when anything is wrong."""
    where = shorten(name)[1:-1] if name else "the file"
    where = where[:MAX_NAME]
    if len(data) > max_bytes:
        raise ReplayError(
            f"{where}: {size_text(len(data))}, more than the {size_text(max_bytes)} a replay takes"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            unpacked = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ReplayError(
            f"{where}: not a readable .npz (a zip of arrays, as qpctrl run writes "
            f"trajectory.npz): {exc} (cut short?)"
        ) from None
    if unpacked > 4 * max_bytes:
        raise ReplayError(
            f"{where}: its arrays unpack to {size_text(unpacked)}, more than the "
            f"{size_text(4 * max_bytes)} a replay takes"
        )
    try:
        archive_npz = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ReplayError(f"{where}: not a readable .npz: {exc}") from None
    with archive_npz as npz:
        missing = [k for k in REQUIRED if k not in npz.files]
        if missing:
            listed = ", ".join(repr(k) for k in missing)
            raise ReplayError(
                f"{where}: no key {listed} ({REQUIRED[missing[0]]}); a qpctrl run "
                f"trajectory.npz has {', '.join(REQUIRED)}"
            )
        arrays: dict[str, np.ndarray] = {}
        for key in [*REQUIRED, *(k for k in ("status", "q0") if k in npz.files)]:
            try:
                arrays[key] = np.asarray(npz[key])
            except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
                raise ReplayError(f"{where}: key {key!r}: unreadable ({exc})") from None
    names = _texts(arrays["joint_names"], where, "joint_names", -1, REQUIRED["joint_names"])
    if not names or any(not n or len(n) > 200 for n in names) or len(set(names)) != len(names):
        raise ReplayError(
            f"{where}: key 'joint_names' ({REQUIRED['joint_names']}): expected at least one "
            "name, each distinct and non-empty"
        )
    nq = len(names)
    t = _numbers(arrays["t"], where, "t", (-1,), REQUIRED["t"])
    if not len(t):
        raise ReplayError(
            f"{where}: key 't' ({REQUIRED['t']}): expected at least one step, got none"
        )
    steps = np.diff(t)
    if (steps <= 0).any():
        k = int(np.argmax(steps <= 0))
        raise ReplayError(
            f"{where}: key 't' ({REQUIRED['t']}): expected increasing times, got "
            f"{t[k]:g} s then {t[k + 1]:g} s at rows {k + 1} and {k + 2}"
        )
    n = len(t)
    q = _numbers(arrays["q"], where, "q", (n, nq), REQUIRED["q"] + f" ({n} steps, {nq} joints)")
    qdot = _numbers(arrays["qdot"], where, "qdot", (n, nq),
                    REQUIRED["qdot"] + f" ({n} steps, {nq} joints)")  # fmt: skip
    limits = []
    for key in ("lower", "upper"):
        a = arrays[key]
        if a.dtype.kind not in "iuf" or a.shape != (nq,) or np.isnan(np.asarray(a, float)).any():
            got = _KINDS.get(a.dtype.kind, "") or _shape_text(a)
            raise ReplayError(
                f"{where}: key {key!r} ({REQUIRED[key]}): expected {nq} numbers (one per joint), "
                f"got {got if a.dtype.kind not in 'iuf' or a.shape != (nq,) else 'a NaN'}"
            )
        limits.append(np.asarray(a, dtype=float))
    if (limits[0] > limits[1]).any():
        j = int(np.argmax(limits[0] > limits[1]))
        raise ReplayError(
            f"{where}: keys 'lower', 'upper': expected lower ≤ upper, got {names[j]}'s lower "
            f"{math.degrees(limits[0][j]):.4g}° above its upper {math.degrees(limits[1][j]):.4g}°"
        )
    status: tuple[str, ...] = ()
    if "status" in arrays:
        status = _texts(arrays["status"], where, "status", n, "each step's status")
    if "q0" in arrays:
        _numbers(arrays["q0"], where, "q0", (nq,), "the start configuration (rad)")
    return Trajectory(name=where, t=t, q=q, qdot=qdot, joint_names=names, lower=limits[0],
                      upper=limits[1], status=status, scenario=scenario)  # fmt: skip


def read_folder(path: str | Path) -> Trajectory:
    """A ``qpctrl run`` output folder: its trajectory.npz (checked as :func:`read_npz`), named by
    the folder, with the scenario its metrics.json names (when it has one)."""
    folder = Path(path)
    field = f"--replay {shorten_path(folder)}"
    file = folder / "trajectory.npz"
    if not folder.is_dir():
        raise ReplayError(f"{field}: expected a qpctrl run output folder, got no such folder")
    if not file.is_file():
        raise ReplayError(f"{field}: no trajectory.npz in it (expected a qpctrl run output folder)")
    size = file.stat().st_size
    if size > MAX_FOLDER_BYTES:
        raise ReplayError(
            f"{field}: trajectory.npz is {size_text(size)}, more than the "
            f"{size_text(MAX_FOLDER_BYTES)} a replay takes"
        )
    scenario = None
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
        if isinstance(metrics, dict) and isinstance(metrics.get("scenario"), str):
            scenario = metrics["scenario"]
    except (OSError, ValueError):
        pass  # (no metrics.json: the world in force must have the same joints)
    name = (folder.resolve().name or "run")[:MAX_NAME]
    try:
        traj = read_npz(file.read_bytes(), f"{name}/trajectory.npz", MAX_FOLDER_BYTES, scenario)
    except OSError as exc:
        raise ReplayError(f"{field}: trajectory.npz unreadable: {exc.strerror or exc}") from None
    return Trajectory(**{**traj.__dict__, "name": name})


def check_robot(traj: Trajectory, robot: Robot, in_force: str) -> None:
    """ReplayError unless ``traj``'s joints are ``robot``'s (the world in force, scenario
    ``in_force``): the same names in the same order and the same limits (to 1e-6 rad)."""
    names = tuple(robot.joint_names)
    recorded = f" (scenario {traj.scenario})" if traj.scenario else ""
    way = (
        f"; load {traj.scenario} first (Scenario, Load) and replay again"
        if traj.scenario and traj.scenario != in_force
        else ""
    )
    if traj.joint_names != names:
        if len(traj.joint_names) != len(names):
            diff = f"{len(traj.joint_names)} joints against {len(names)}"
        else:
            j = next(
                i for i, (a, b) in enumerate(zip(traj.joint_names, names, strict=True)) if a != b
            )
            diff = f"joint {j + 1} is {traj.joint_names[j]}, not {names[j]}"
        raise ReplayError(
            f"replay {traj.name}: its robot{recorded} is not the one in force ({in_force}): "
            f"{diff}{way}"
        )
    for key, mine, theirs in (
        ("lower", traj.lower, robot.lower),
        ("upper", traj.upper, robot.upper),
    ):
        off = np.abs(mine - np.asarray(theirs)) > 1e-6
        if off.any():
            j = int(np.argmax(off))
            raise ReplayError(
                f"replay {traj.name}: its robot{recorded} is not the one in force ({in_force}): "
                f"{names[j]}'s {key} limit is {math.degrees(mine[j]):.4g}° against "
                f"{math.degrees(float(theirs[j])):.4g}°{way}"
            )


def speed_of(speed: Any) -> float:
    """A replay speed (× wall time): a label of :data:`SPEEDS` ("2×") or a number of
    :data:`SPEED`; ValueError naming the field and the range."""
    if isinstance(speed, str) and speed in SPEEDS:
        speed = float(speed.removesuffix("×"))
    return SPEED.check(speed, "Replay speed")


@dataclass(frozen=True)
class Frame:
    """What the replay shows now: its time, the recorded row's index and its values."""

    time: float  #: s, the replay's time
    index: int  #: the row drawn (the nearest)
    q: np.ndarray
    qdot: np.ndarray
    target: pin.SE3 | None
    status: str
    playing: bool


class Player:
    """One trajectory replayed on ``robot`` (its joints checked by :func:`check_robot`): the
    replay's time moves with the wall clock × :attr:`speed` while playing and stops at the end
    (finished); :meth:`seek` sets it. Thread-safe (the loop advances it; the panel seeks)."""

    def __init__(self, traj: Trajectory, robot: Robot) -> None:
        self.traj = traj
        self.robot = robot
        self.chain = ClosedChain(robot)
        self.obj = ObjectFrame(robot)
        self._lock = threading.Lock()
        self.time = traj.start
        self.playing = False
        self.speed = 1.0
        self._wall: float | None = None  #: perf_counter() of the last advance while playing
        self._shown = -1  #: the row the chain is at

    @property
    def finished(self) -> bool:
        return self.time >= self.traj.end

    def play(self, on: bool) -> None:
        """Play (from the start again when finished) or pause."""
        with self._lock:
            if on and self.time >= self.traj.end:
                self.time = self.traj.start
            self.playing = bool(on)
            self._wall = None

    def set_speed(self, speed: Any) -> float:
        """The speed (× wall time): :func:`speed_of`."""
        value = speed_of(speed)
        with self._lock:
            self.speed = value
        return value

    def seek(self, t: Any) -> float:
        """The replay's time (s, within the recording's: ValueError naming the range)."""
        rng = Range(self.traj.start, self.traj.end, unit="s", meaning="the recording's time")
        value = rng.check(t, "Replay time (s)")
        with self._lock:
            self.time = value
            self._wall = None
        return value

    def step(self) -> None:
        """One recorded row on (paused)."""
        with self._lock:
            i = min(self.traj.index(self.time) + 1, self.traj.steps - 1)
            self.time = float(self.traj.t[i])
            self.playing = False

    def advance(self, now: float | None = None) -> None:
        """The replay's time after the wall time since the last call (``now``: perf_counter())."""
        now = time.perf_counter() if now is None else now
        with self._lock:
            if not self.playing:
                return
            if self._wall is not None:
                self.time = min(self.time + self.speed * (now - self._wall), self.traj.end)
            self._wall = now
            if self.time >= self.traj.end:
                self.playing = False

    def frame(self) -> Frame:
        """The row to draw now; the chain and the object updated to it."""
        with self._lock:
            t, playing = self.time, self.playing
        traj = self.traj
        i = traj.index(t)
        if i != self._shown:
            self.chain.update(traj.q[i])
            self.obj.update(self.chain)
            self._shown = i
        target = None
        if traj.target is not None and traj.target_rotation is not None:
            target = pin.SE3(traj.target_rotation[i], traj.target[i])
        status = traj.status[i] if traj.status else ""
        return Frame(t, i, traj.q[i], traj.qdot[i], target, status, playing)

    def joint_rows(self, frame: Frame) -> list[JointRow]:
        """The joint table's rows for the recorded row of ``frame``."""
        from .session import NEAR_LIMIT, JointRow

        r = self.robot
        margins = np.minimum(frame.q - r.lower, r.upper - frame.q)
        return [
            JointRow(name, float(frame.q[i]), float(frame.qdot[i]), float(r.lower[i]),
                     float(r.upper[i]), float(margins[i]), bool(margins[i] < NEAR_LIMIT))
            for i, name in enumerate(r.joint_names)
        ]  # fmt: skip

    def headline(self, frame: Frame) -> str:
        """The first line: "replaying <name>, t = 1.23 s of 4.56 s"."""
        return f"replaying {self.traj.name}, t = {frame.time:.2f} s of {self.traj.end:.2f} s"

    def readout_rows(self, frame: Frame) -> list[tuple[str, str]]:
        """The readouts while replaying, (label, value) (first: :meth:`headline`)."""
        traj = self.traj
        state = (
            f"playing at {self.speed:g}×" if frame.playing
            else "finished (Play starts again)" if frame.time >= traj.end else "paused"
        )  # fmt: skip
        closure = self.chain.closure_error()
        p = self.obj.position
        rows = [
            ("replay", self.headline(frame)),
            ("state", state),
            ("row drawn", f"step {frame.index + 1} of {traj.steps} (recorded at "
                          f"{traj.t[frame.index]:.3f} s, the nearest)"),
            ("recorded status", frame.status.replace("|", "/") or "–"),
            ("object", "(" + ", ".join(f"{v:+.4f}" for v in p) + ") m"),
            ("closure error", f"{float(np.linalg.norm(closure[:3])) * 1e6:.3g} µm"),
        ]  # fmt: skip
        if frame.target is not None:
            gap = float(np.linalg.norm(frame.target.translation - p)) * 1e3
            rows.append(("target recorded", "(" + ", ".join(f"{v:+.4f}" for v in frame.target.translation)
                         + f") m, the object {gap:.3f} mm from it"))  # fmt: skip
        else:
            rows.append(("target recorded", "none (a qpctrl run trajectory has no target)"))
        rows.append(("live control", "paused where it was; Leave (Replay) goes back to it"))
        return rows
