"""Run a compliance scenario (``type = "compliance"``): 002 §4's simulation (Fig. 5-7) on a planar
two-arm robot holding an object, once with the multi-point compliance (the object's and the virtual
objects') and once with the object's compliance only.

Each run designs the joint stiffness at the start posture θ(0) and simulates 002's PD (eq. 51),
τ = K (θ(0) − θ) − B θ̇ on the arm joints, with the scenario's force on the object's centre from
t = 0 (:class:`~qpctrl.dynamics.JointPD` on :class:`~qpctrl.dynamics.ClosedLoopDynamics`, RK4 at
``controller.dt``, no gravity: the robot lies in a horizontal plane):

- K (``design = "transmission"``, the plane only) = 002's K_j (eq. 32-49,
  :class:`~qpctrl.compliance.MultiPointCompliance`, with the rows' weights of eq. 34) plus
  ``free_stiffness`` on the chain's motions K_j does not resist
  (:func:`~qpctrl.compliance.stiffen_free_motions`: K_j is singular, against the claim after
  eq. 49, and the chain would drift along them), which leaves the designed points' compliance as
  it was; or (``design = "statics"``, any robot, ``space = "plane"`` or ``"translation"``) eq.
  (34)-(40) on the chain's statics (:func:`~qpctrl.compliance.design_stiffness`, the free motions
  given ``free_stiffness`` there);
- B, which 002 does not give: every mode of K damped at ``damping_ratio`` at θ(0)
  (:func:`~qpctrl.dynamics.critical_damping`).

A run records, at every step, the object's displacement (x, y in m, φ in rad, base axes: the
``object_a`` frame from its start; x, y, z in translation), each virtual object's displacement in its
own frame Σ_vo at the start (x_vo along the link, y_vo across it, φ_vo: 002 Fig. 6(b), 7(b); the
base's axes for ``axes = "base"``), and each virtual object's
link's clearance from each obstacle (m: the distance from the link's segment, joint to next joint,
to the rectangle; where it crosses the rectangle, minus the depth of its deepest point). The
steady state is the last sample. A run that fails (a diverged simulation: RK4 at a ``dt`` too long
for the stiffest mode) keeps its rows and says so.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.compliance import (
    ROWS,
    MultiPointCompliance,
    Target,
    VirtualObject,
    buckling_load,
    design_stiffness,
    stiffen_free_motions,
)
from qpctrl.dynamics import (
    ClosedLoopDynamics,
    JointPD,
    SingularSchemeError,
    box_inertia,
    critical_damping,
    simulate,
)
from qpctrl.kinematics import ClosedChain, well_conditioned_scheme
from qpctrl.models import Robot

from .spec import ComplianceSpec, Scenario, ScenarioError

RUNS = ("mpcc", "object_only")  #: the two runs of 002 §4 (Fig. 6 and Fig. 7)
TITLES = {"mpcc": "multi-point compliance (002 Fig. 6)", "object_only": "object only (002 Fig. 7)"}
#: a step of dt is stable for RK4 with the PD held over it while ω_max dt stays below this
OMEGA_DT = 0.5
OBJECT_FRAME = "object_a"  #: the object's centre, where the force acts
#: the displacement's components (name, unit) in each space: the object's, and a virtual object's
#: in its link's frame (suffix _vo)
COMPONENTS = {
    "plane": (("dx", "m"), ("dy", "m"), ("dphi", "rad")),
    "translation": (("dx", "m"), ("dy", "m"), ("dz", "m")),
}


def _matrix(values: tuple[float, ...]) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(3, 3)


def virtual_objects(spec: ComplianceSpec) -> list[VirtualObject]:
    return [
        VirtualObject(
            v.link,
            (v.point[0], v.point[1], v.point[2]),
            _matrix(v.compliance),
            v.weight,
            v.name or v.link,
            v.axes,
        )
        for v in spec.virtual_objects
    ]


@dataclass
class Design:
    """One run's PD: K and B on the arm joints (N·m/rad, N·m·s/rad, ``joints`` order), the
    design's own K_j (002's, before ``free_stiffness`` was added; the statics design's K itself),
    whether the desired compliance is realised exactly, the stiffest mode's ω (rad/s), and
    ``critical_load``: the multiple of the scenario's force at which K stops holding the chain (the
    linear buckling estimate, :func:`~qpctrl.compliance.buckling_load`; ``inf`` if none, 0 if a
    motion has no stiffness). Below 1 the design cannot hold the force: 002's design is a
    small-displacement one, and the force's curvature on the chain (its geometric stiffness)
    overcomes K."""

    label: str
    K: np.ndarray
    B: np.ndarray
    K_j: np.ndarray
    exact: bool
    omega_max: float
    joints: list[int]
    critical_load: float = float("inf")


class CompliancePlant:
    """The robot, its closed-loop dynamics with the scenario's object, and both runs' designs: what
    a run and the browser UI share. ``force`` (3 numbers in the scenario's space: f_x, f_y, m_z in
    the plane; f_x, f_y, f_z in translation) is read by the PD at every step."""

    def __init__(self, scenario: Scenario, robot: Robot, q0: np.ndarray) -> None:
        spec = scenario.compliance
        self.scenario, self.robot, self.q0 = scenario, robot, np.asarray(q0, dtype=float).copy()
        if not spec.virtual_objects:
            raise ScenarioError(
                "compliance.virtual_objects: expected at least one virtual object (the runs "
                "compare the object's compliance with and without them)"
            )
        if spec.space != "plane" and (spec.design == "transmission" or spec.obstacles):
            what = (
                'design = "transmission" (002\'s eq. 20 maps)'
                if spec.design == "transmission"
                else "obstacles (rectangles)"
            )
            raise ScenarioError(
                f"compliance.space: {spec.space!r}, but {what} exist in the plane only; give "
                'space = "plane"'
                + (', or design = "statics"' if spec.design == "transmission" else "")
            )
        self.virtual = virtual_objects(spec)
        for k, v in enumerate(self.virtual):
            if v.link not in robot.joint_names:
                raise ScenarioError(
                    f"compliance.virtual_objects[{k}].link: unknown joint {v.link!r} of {robot.name!r}"
                )
        if spec.design == "transmission":
            C_o = _matrix(spec.object_compliance)
            try:
                multi = MultiPointCompliance(
                    robot, C_o, self.virtual, object_weight=spec.object_weight
                )
                alone = MultiPointCompliance(robot, C_o, object_weight=spec.object_weight)
            except ValueError as exc:
                text = str(exc)
                raise ScenarioError(
                    f"compliance.{text}"
                    if "objects[" in text or "object_" in text
                    else f"model: {text}"
                ) from None
            self.joints = list(multi.arm_joints)
        else:
            self.joints = [i for i, n in enumerate(robot.joint_names) if n not in robot.passive]
        self.dynamics = self._plant(self.joints)
        if spec.design == "transmission":
            self.designs = {
                "mpcc": self._transmission("mpcc", multi),
                "object_only": self._transmission("object_only", alone),
            }
        else:
            self.designs = {
                "mpcc": self._statics("mpcc", with_virtual=True),
                "object_only": self._statics("object_only", with_virtual=False),
            }
        self.force = np.array(spec.force, dtype=float)

    def _plant(self, joints: list[int]) -> ClosedLoopDynamics:
        """The closed-loop dynamics on a scheme of as many driven joints as the mobility (the PD
        drives all of them through the scheme's equivalent torques): the best-conditioned set at
        the start, by a column-pivoted QR of the closure's null space on the driven joints."""
        spec, robot = self.scenario.compliance, self.robot
        chain = ClosedChain(robot)
        chain.update(self.q0)
        scheme = [j + 1 for j in well_conditioned_scheme(chain, joints)]
        if spec.space == "plane":
            inertia = np.diag(
                [spec.object_inertia / 2, spec.object_inertia / 2, spec.object_inertia]
            )
        else:
            inertia = box_inertia(spec.object_mass)
        try:
            return ClosedLoopDynamics(robot, scheme, object_mass=spec.object_mass,
                                      object_inertia=inertia, gravity=(0.0, 0.0, 0.0))  # fmt: skip
        except SingularSchemeError as exc:
            raise ScenarioError(f"model: {robot.name!r} at its start: {exc}") from None

    def _transmission(self, label: str, mp: MultiPointCompliance) -> Design:
        """002's own design (eq. 32-49 on eq. 20's maps), with ``free_stiffness`` added."""
        spec = self.scenario.compliance
        sol = mp.solve(self.q0)
        K = stiffen_free_motions(self.robot, self.q0, sol.K_j, spec.free_stiffness, self.joints)
        return self._finish(label, K, sol.K_j, sol.exact)

    def _statics(self, label: str, with_virtual: bool) -> Design:
        """002's eq. (34)-(40) on the chain's statics (qpctrl.compliance.design_stiffness)."""
        spec = self.scenario.compliance
        rows = ROWS[spec.space]
        targets = [
            Target(
                OBJECT_FRAME, _matrix(spec.object_compliance), rows, spec.object_weight, "object"
            )
        ]
        if with_virtual:
            targets += [
                Target((v.link, v.point), self._in_base(v), rows, v.weight, v.name)
                for v in self.virtual
            ]
        try:
            d = design_stiffness(self.robot, self.q0, targets, spec.free_stiffness, self.joints)
        except ValueError as exc:
            raise ScenarioError(self._field(str(exc))) from None
        return self._finish(label, d.K_j, d.K_j, d.exact)

    def _field(self, text: str) -> str:
        """A design's message in the scenario's words: its targets are the object
        (``compliance.object_*``) and the virtual objects (``compliance.virtual_objects[k]``); its
        driven joints the model's non-passive ones."""
        for prefix, name in (("targets[0].compliance", "compliance.object_compliance"),
                             ("targets[0].weight", "compliance.object_weight")):  # fmt: skip
            if text.startswith(prefix):
                return name + text[len(prefix) :]
        if text.startswith("targets["):
            k = int(text[len("targets[") : text.index("]")])
            return f"compliance.virtual_objects[{k - 1}]" + text[text.index("]") + 1 :]
        if text.startswith("joints:") and " do not" in text:
            return (f"model: the actuated joints of {self.robot.name!r} (all but its passive "
                    f"{list(self.robot.passive)}){text[text.index(' do not') :]}; choose a model "
                    "whose actuated joints hold the chain")  # fmt: skip
        return f"compliance: {text}"

    def _in_base(self, v: VirtualObject) -> np.ndarray:
        """A virtual object's compliance in base axes (turned from its link's at the start)."""
        C = np.asarray(v.compliance, dtype=float)
        if v.axes == "base":
            return C
        model = self.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, self.q0)
        R = np.asarray(data.oMi[model.getJointId(v.link)].rotation)
        if self.scenario.compliance.space == "plane":
            R = np.block([[R[:2, :2], np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]])
        return np.asarray(R @ C @ R.T)

    def _finish(self, label: str, K: np.ndarray, K_j: np.ndarray, exact: bool) -> Design:
        spec = self.scenario.compliance
        B = critical_damping(self.dynamics, self.q0, K, self.joints, spec.damping_ratio)
        T = self.dynamics.terms(self.q0, np.zeros(self.robot.nq))
        S = T.S[self.joints]
        w, V = np.linalg.eigh(T.M_a)
        inv_root = (V / np.sqrt(w)) @ V.T
        top = float(np.linalg.eigvalsh(inv_root @ S.T @ K @ S @ inv_root).max())
        try:
            critical = buckling_load(self.robot, self.q0, K, self._wrench(spec.force), OBJECT_FRAME,
                                     self.joints).factor  # fmt: skip
        except ValueError:  # a motion no joint resists: the chain gives way under any load
            critical = 0.0
        return Design(label, K, B, K_j, exact, float(np.sqrt(max(top, 0.0))), list(self.joints),
                      critical)  # fmt: skip

    def _wrench(self, f: Any) -> np.ndarray:
        if self.scenario.compliance.space == "plane":
            return np.array([f[0], f[1], 0.0, 0.0, 0.0, f[2]], dtype=float)
        return np.array([f[0], f[1], f[2], 0.0, 0.0, 0.0], dtype=float)

    @property
    def length(self) -> float:
        """ℓ (m): the mean length of the arms' links at the start (joint to next joint), which
        makes an object's rotation commensurate with its translation in :func:`claims` (ℓ φ)."""
        model, data = self.robot.model, self.robot.model.createData()
        pin.forwardKinematics(model, data, self.q0)
        ids = {int(model.getJointId(self.robot.joint_names[j])) for j in self.joints}
        gaps = [float(np.linalg.norm(data.oMi[j].translation - data.oMi[model.parents[j]].translation))
                for j in ids if model.parents[j] in ids]  # fmt: skip
        return float(np.mean(gaps)) if gaps else 1.0

    def wrench(self) -> np.ndarray:
        """The force as the wrench [f; m] (N, N·m, base axes) on the object's centre."""
        return self._wrench(self.force)

    def pd(self, label: str, force: Callable[[float], np.ndarray] | None = None) -> JointPD:
        """The run's PD, its wrench ``force(t)`` (default: this plant's ``force``, read each step)."""
        d = self.designs[label]
        wrench = force or (lambda t: self.wrench())
        return JointPD(self.dynamics, d.K, d.B, self.q0[d.joints], d.joints, OBJECT_FRAME, wrench)

    def preflight(self, dt: float) -> None:
        """ScenarioError if ``dt`` is too long for a run's stiffest mode (RK4 would diverge)."""
        for d in self.designs.values():
            if d.omega_max * dt > OMEGA_DT:
                raise ScenarioError(
                    f"controller.dt: {dt:g} s is too long for the {d.label} run's stiffest mode "
                    f"(ω = {d.omega_max:.4g} rad/s); expected at most {OMEGA_DT / d.omega_max:.3g} s "
                    f"(ω dt ≤ {OMEGA_DT})"
                )


@dataclass
class ComplianceRun:
    """One run: the samples t_k (s), q, the object's displacement (k × 3), each virtual object's
    (k × n × 3, its Σ_vo), each (virtual object, obstacle) pair's clearance (k × n × m, m), the
    arm torques (k × joints), the simulation's status and message, and its design."""

    label: str
    design: Design
    t: np.ndarray
    q: np.ndarray
    object: np.ndarray
    virtual: np.ndarray
    clearance: np.ndarray
    tau: np.ndarray
    status: str
    message: str
    names: list[str] = field(default_factory=list)  #: the virtual objects'
    space: str = "plane"  #: the displacements' components (:data:`COMPONENTS`)
    #: ℓ (m): :attr:`CompliancePlant.length`, rotations as ℓ φ in :func:`claims`
    length: float = 1.0

    @property
    def steps(self) -> int:
        return max(0, len(self.t) - 1)

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    def metrics(self) -> dict[str, Any]:
        last = -1
        tail = max(1, len(self.t) // 10)
        settled = (
            float(np.abs(self.object[-tail:] - self.object[last]).max()) if len(self.t) else None
        )
        return {
            "status": self.status,
            "message": self.message,
            "steps": self.steps,
            "object_displacement": self.object[last].tolist() if len(self.t) else None,
            "virtual_object_displacement": {
                n: self.virtual[last, i].tolist() for i, n in enumerate(self.names)
            }
            if len(self.t)
            else None,
            "min_clearance_m": float(self.clearance.min()) if self.clearance.size else None,
            "settled_within": settled,
            "exact": self.design.exact,
            "omega_max": self.design.omega_max,
            "critical_load": _finite(self.design.critical_load),
            "K_j_rank": int(
                np.linalg.matrix_rank(
                    self.design.K_j, tol=1e-9 * max(float(np.abs(self.design.K_j).max()), 1e-300)
                )
            ),
        }


class Recorder:
    """What a run measures at its samples (module docstring): :meth:`measure` over a run's q rows
    (displacements from the first row), :meth:`at` for one configuration (from the plant's start)."""

    def __init__(self, plant: CompliancePlant) -> None:
        robot = plant.robot
        model = robot.model
        self.model, self.data = model, model.createData()
        self.object = robot.frame_id(OBJECT_FRAME)
        self.links = []
        self.plane = plant.scenario.compliance.space == "plane"
        for v in plant.virtual:
            jid = int(model.getJointId(v.link))
            child = next((k for k in range(1, model.njoints) if model.parents[k] == jid), None)
            self.links.append((jid, np.asarray(v.point, dtype=float), child, v.axes == "link"))
        self.obstacles = [
            (np.array(o.min), np.array(o.max)) for o in plant.scenario.compliance.obstacles
        ]
        self.q0 = plant.q0

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(the object's displacement (3), each virtual object's (n × 3), each clearance (n × m))
        at q from the plant's start."""
        obj, virt, clear = self.measure(np.vstack((self.q0, q)))
        return obj[1], virt[1], clear[1]

    def measure(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Over q rows: the object's displacement (x, y, φ in the plane; x, y, z in translation,
        base axes), each virtual object's in its axes (its link's frame at the first row, or the
        base's: x_vo, y_vo, φ_vo in the plane, three translations otherwise), each clearance."""
        model, data = self.model, self.data
        n, nv, no = len(qs), len(self.links), len(self.obstacles)
        obj, virt, clear = np.zeros((n, 3)), np.zeros((n, nv, 3)), np.zeros((n, nv, no))
        start: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        o0 = np.zeros(3)
        for k, q in enumerate(qs):  # one forward kinematics a sample (post-processing)
            pin.framesForwardKinematics(model, data, q)
            M = data.oMf[self.object]
            pose = (
                np.array([M.translation[0], M.translation[1], _angle(M.rotation)])
                if self.plane
                else np.array(M.translation)
            )
            if k == 0:
                o0 = pose
            obj[k] = pose - o0
            for i, (jid, point, child, in_link) in enumerate(self.links):
                L = data.oMi[jid]
                if k == 0:  # Σ_vo: the link's frame at the start (or the base's axes)
                    R_link = np.asarray(L.rotation).copy()
                    start.append(
                        (np.asarray(L.act(point)), R_link if in_link else np.eye(3), R_link)
                    )
                p0, R0, R_start = start[i]
                local = R0.T @ (np.asarray(L.act(point)) - p0)
                # φ_vo: the link's rotation since the start (about the plane's normal, the same in
                # either axes; measured against the base's axes it would be the link's heading)
                virt[k, i] = (
                    (local[0], local[1], _angle(R_start.T @ L.rotation)) if self.plane else local
                )
                if not self.obstacles:
                    continue
                end = (np.asarray(data.oMi[child].translation) if child is not None
                       else np.asarray(L.act(2.0 * point)))[:2]  # fmt: skip
                start_point = np.asarray(L.translation)[:2]
                for j, (lo, hi) in enumerate(self.obstacles):
                    clear[k, i, j] = _clearance(start_point, end, lo, hi)
        if n and self.plane:
            obj[:, 2] = _wrap(obj[:, 2])
        return obj, virt, clear


def _angle(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _wrap(a: Any) -> Any:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _clearance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Segment ab's clearance from the rectangle [lo, hi] (m): the distance when it does not cross
    it (the least of the ends' distances to the rectangle and the corners' to the segment), else
    minus its deepest point's depth (the depth, min of the four faces' distances, is concave and
    piecewise linear along the segment: its maximum is at an end of the part inside or where two
    faces' distances cross)."""
    d = b - a
    t0, t1 = 0.0, 1.0  # Liang-Barsky: the part of the segment inside the rectangle's slabs
    for axis in range(2):
        if abs(d[axis]) < 1e-300:
            if not lo[axis] <= a[axis] <= hi[axis]:
                t0, t1 = 1.0, 0.0
            continue
        ta, tb = (lo[axis] - a[axis]) / d[axis], (hi[axis] - a[axis]) / d[axis]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if t0 <= t1:
        # the faces' distances along the segment: c + g t (x − lo, hi − x, y − lo, hi − y)
        c = np.array([a[0] - lo[0], hi[0] - a[0], a[1] - lo[1], hi[1] - a[1]])
        g = np.array([d[0], -d[0], d[1], -d[1]])
        i, j = np.triu_indices(4, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = (c[j] - c[i]) / (g[i] - g[j])
        ts = np.concatenate(([t0, t1], cross[np.isfinite(cross) & (cross >= t0) & (cross <= t1)]))
        return -float((c[:, None] + g[:, None] * ts[None, :]).min(axis=0).max())
    corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
    u = np.clip((corners - a) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    to_corners = np.linalg.norm(a + u[:, None] * d - corners, axis=1)
    ends = np.linalg.norm(
        np.maximum(np.maximum(lo - np.vstack((a, b)), np.vstack((a, b)) - hi), 0.0), axis=1
    )
    return float(min(to_corners.min(), ends.min()))


def run_compliance(
    scenario: Scenario,
    robot: Robot,
    q0: np.ndarray,
    stop: threading.Event | None = None,
    progress: Callable[[str], None] | None = None,
    plant: CompliancePlant | None = None,
) -> tuple[CompliancePlant, list[ComplianceRun]]:
    """Both runs of the scenario (see the module docstring), the multi-point one first."""
    if plant is None:
        plant = CompliancePlant(scenario, robot, q0)
    plant.preflight(scenario.controller.dt)
    recorder = Recorder(plant)
    names = [v.name or v.link for v in plant.virtual]
    length = plant.length
    runs = []
    for label in RUNS:
        if stop is not None and stop.is_set():
            break
        if progress:
            progress(
                f"{label}: simulating {scenario.duration:g} s at dt {scenario.controller.dt:g} s"
            )
        pd = plant.pd(label)
        torques: list[np.ndarray] = []

        def law(
            t: float,
            q: np.ndarray,
            qd: np.ndarray,
            pd: JointPD = pd,
            out: list[np.ndarray] = torques,
        ) -> np.ndarray:
            tau = pd(t, q, qd)
            out.append(pd.last.copy())
            return tau

        rec = simulate(plant.dynamics, plant.q0, np.zeros(robot.nq), law, scenario.duration,
                       scenario.controller.dt, stop=stop.is_set if stop is not None else None)  # fmt: skip
        obj, virt, clear = recorder.measure(rec.q)
        n = len(rec.t)
        tau = np.array(torques[:n]) if torques else np.zeros((0, len(plant.designs[label].joints)))
        runs.append(ComplianceRun(label, plant.designs[label], rec.t, rec.q, obj, virt, clear, tau,
                                  rec.status, rec.message, names, scenario.compliance.space,
                                  length))  # fmt: skip
    return plant, runs


def claims(runs: list[ComplianceRun]) -> dict[str, dict[str, Any]]:
    """002 §4's claims, measured (both runs completed), at the tolerance its words allow:

    - "the displacements of the object in the steady state … are almost the same": the object's
      steady displacement with multi-point compliance within 10 % of the object-only run's, as a
      whole (``object_agrees``: ‖Δ‖ over the object-only run's norm, the rotation counted as ℓ φ
      with ℓ the arms' mean link length, :attr:`ComplianceRun.length`, so that translation and
      rotation are commensurate) and in its rotation alone (``object_rotation_agrees``: ℓ |Δφ|
      over the same norm); in translation (3-D) the translation's;
    - "in terms of the virtual object, however, the effect of the MPCC appears clearly": the
      first virtual object's y_vo and φ_vo steady displacements reduced (``virtual_y_reduced``,
      ``virtual_rotation_reduced``: the multi-point run's over the object-only run's, below 1; in
      translation the displacement's norm, ``virtual_reduced``);
    - the multi-point run's links clear of every obstacle (Fig. 6a: the collision avoided);
    - ``holds_the_force``: each design's linear buckling load (:attr:`Design.critical_load`, the
      force's multiple) above 1, the condition for either claim at the force (002 designs for
      small displacements: beyond it the chain buckles and the first claim cannot hold); when it
      fails, the virtual objects' and the clearance's claims fail too, with the reason (``why``):
      a buckled run's numbers there are no evidence for them."""
    by = {r.label: r for r in runs}
    if set(by) != set(RUNS) or not all(r.completed for r in runs):
        missing = [r.label + f" ({r.status})" for r in runs if not r.completed]
        return {"runs_completed": {"ok": False, "value": missing or "a run is missing"}}
    m, o = by["mpcc"], by["object_only"]
    plane = m.space == "plane"
    scale = np.array([1.0, 1.0, m.length]) if plane else np.ones(3)
    moved = float(np.linalg.norm(o.object[-1] * scale))
    if not moved > 0.0:  # nothing to compare (a zero force): no claim holds vacuously
        return {"object_moved": {"ok": False, "value": moved, "limit": "> 0 (a non-zero force)"}}
    diff = (m.object[-1] - o.object[-1]) * scale
    obj = float(np.linalg.norm(diff) / moved)
    out: dict[str, dict[str, Any]] = {
        "object_agrees": {"ok": obj <= 0.1, "value": obj, "limit": 0.1}
    }
    if plane:
        rot = float(abs(diff[2]) / moved)
        out["object_rotation_agrees"] = {"ok": rot <= 0.1, "value": rot, "limit": 0.1}

    def ratio(a: Any, b: Any) -> float:
        return float(np.linalg.norm(a) / max(float(np.linalg.norm(b)), 1e-300))

    if plane:
        for key, k in (("virtual_y_reduced", 1), ("virtual_rotation_reduced", 2)):
            r = ratio(m.virtual[-1, 0, k], o.virtual[-1, 0, k])
            out[key] = {"ok": r < 1.0, "value": r, "limit": 1.0}
    else:
        r = ratio(m.virtual[-1, 0], o.virtual[-1, 0])
        out["virtual_reduced"] = {"ok": r < 1.0, "value": r, "limit": 1.0}
    if m.clearance.size:
        c = float(m.clearance.min())
        out["clear_of_obstacles"] = {"ok": c > 0.0, "value": c, "limit": 0.0}
    crit = {r.label: r.design.critical_load for r in runs}
    low = min(crit.values())
    out["holds_the_force"] = {"ok": low > 1.0, "value": _finite(low), "limit": 1.0,
                              "critical_load": {k: _finite(v) for k, v in crit.items()}}  # fmt: skip
    if not low > 1.0:  # a buckled run's virtual objects and clearances show no claim of 002's
        why = (f"not shown: a design buckles at {low:.3g} of the force (holds_the_force), so the "
               "run is not 002's small-displacement regime")  # fmt: skip
        for key in ("virtual_y_reduced", "virtual_rotation_reduced", "virtual_reduced",
                    "clear_of_obstacles"):  # fmt: skip
            if key in out:
                out[key] = {**out[key], "ok": False, "why": why}
    return out


def _finite(x: float) -> float | None:
    """x, or None where it is not finite (an infinite buckling load: none; metrics.json is strict
    JSON)."""
    return float(x) if np.isfinite(x) else None


def save_run(run: ComplianceRun, folder: Any, scenario: Scenario, robot: Robot) -> list[str]:
    """Stage a run's samples as ``compliance_<label>.npz`` and ``.csv`` (t, q, the object's and the
    virtual objects' displacements, the clearances, the arm torques)."""
    import csv

    from .outputs import interrupts_held

    names = []
    stem = f"compliance_{run.label}"
    if scenario.outputs.npz:
        with folder.stage(f"{stem}.npz").open("wb") as fh, interrupts_held():
            np.savez(fh, t=run.t, q=run.q, object=run.object, virtual=run.virtual,
                     clearance=run.clearance, tau=run.tau, K=run.design.K, B=run.design.B,
                     K_j=run.design.K_j, joint_names=np.array(robot.joint_names, dtype=str),
                     virtual_names=np.array(run.names, dtype=str), status=np.array(run.status))  # fmt: skip
        names.append(f"{stem}.npz")
    if scenario.outputs.csv:
        arm = [robot.joint_names[j] for j in run.design.joints]
        with folder.stage(f"{stem}.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            parts = [c for c, _ in COMPONENTS[run.space]]
            w.writerow(["t", *(f"q:{n}" for n in robot.joint_names), *(f"object_{c}" for c in parts),
                        *(f"{v}:{c}_vo" for v in run.names for c in parts),
                        *(f"clearance:{v}:{k}" for v in run.names for k in range(run.clearance.shape[2])),
                        *(f"tau:{n}" for n in arm)])  # fmt: skip
            for k in range(len(run.t)):
                tau = run.tau[k] if k < len(run.tau) else np.full(len(arm), np.nan)
                w.writerow([repr(float(x)) for x in (run.t[k], *run.q[k], *run.object[k],
                            *run.virtual[k].ravel(), *run.clearance[k].ravel(), *tau)])  # fmt: skip
        names.append(f"{stem}.csv")
    return names


def metrics(
    scenario: Scenario, runs: list[ComplianceRun], checks: dict[str, dict[str, Any]]
) -> dict[str, Any]:
    """metrics.json of a compliance run: its status, the claims as checks, each run's steady state
    under ``comparisons`` and the design's settings."""
    from .runner import versions

    spec = scenario.compliance
    incomplete = [r for r in runs if not r.completed]
    status = "ok" if not incomplete and len(runs) == len(RUNS) else (
        "; ".join(f"{r.label}: {r.status} ({r.message})" for r in incomplete) or "interrupted"
    )  # fmt: skip
    return {
        "scenario": scenario.name,
        "type": "compliance",
        "status": status,
        "passed": status == "ok" and all(c["ok"] for c in checks.values()),
        "checks": checks,
        "comparisons": {r.label: r.metrics() for r in runs},
        "design": {
            "force": list(spec.force),
            "object_weight": spec.object_weight,
            "virtual_object_weights": [v.weight for v in spec.virtual_objects],
            "free_stiffness": spec.free_stiffness,
            "damping_ratio": spec.damping_ratio,
            "dt": scenario.controller.dt,
            "duration": scenario.duration,
        },
        "versions": versions(),
    }
