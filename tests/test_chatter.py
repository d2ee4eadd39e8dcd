"""No chatter on unreachable targets (issue 26, item 1): the arms come to rest at the closest point.

**Chatter** (docs/reliability.md): a joint *reverses* at step k of a hold when its q̇ changes sign
from step k − 1 with |q̇| > 0.05 rad/s on both sides; a hold chatters when some joint reverses on
more than 10 % of its steps. Before the soft tasks' adaptive damping (``Controller(adaptive_damping=True)``, the
default), 48 of 100 unreachable targets chattered at up to 9 rad/s.

Each of the three task kinds (object point, point on plane, object pose on the passive-grasp
model) is driven to 200 random targets out of reach (the soak, in the slow tier: ``make test-all``;
``make test`` runs the first 16 of each, every combination of the cycled choices), cycling through soft and hard priority (a
hard one is softened where it conflicts, ``on_conflict="soften"``), the compiled and the Python
step, the scenario's damping and the UI's (Levenberg-Marquardt 0.1), the target set at once or
followed as the UI's drag moves it (at most 0.2 m/s and 2 rad/s, the step fed forward), at 100 Hz
(the UI's default rate) and, for one target in ten, 500 Hz. Every run is checked for chatter in
its hold, a NaN, a joint limit or velocity bound passed, and the closure.

**The closest point**, computed independently of the controller: scipy's SLSQP minimises the task's
squared error over q with pinocchio's forward kinematics (the object frame from the model's two
object frames, as eq. 30 defines it), the loop closure as an equality (log₆ of the loop frames'
relative placement against the grasp's) and the joint limits as bounds, started from where the
controller came to rest and converged to 1e-14 in the objective. A hard pose that kept its position
and yielded its rotation is checked the same way with its priority: the rotation's error least with
the position as an equality. The object's least distance to its target found there is the one the
run ends at, to 1 mm. (The distance, not the point: a plane's closest points form a set along the
plane, and along a flat valley of the reach the point itself is ill-defined, the distance changing
by micrometres over millimetres; the printed figures give how far the object lies from the
reference's point.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
import scipy.optimize

from qpctrl.models import Robot
from qpctrl.scenarios import runner, spec
from qpctrl.tasks import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask, Task

#: the chatter definition (docs/reliability.md)
SPEED = 0.05  # rad/s
SHARE = 0.10
TARGETS = 200  # per task kind: the soak (the slow tier), on which "0 of 600" rests
#: per task kind in ``make test``: targets 0-15, every combination of the four cycled choices
#: (priority, step, set at once or followed, damping) once, target 9 at 500 Hz
FAST_TARGETS = 16
RESTING = 1e-4  # m/s: the object at rest
BASE = {"point": "point_to_point", "plane": "point_on_plane", "pose": "passive_grasp_6dof"}
MAX_SPEED, MAX_TURN = 0.2, 2.0  # the UI's drag (App.MAX_SPEED, App.MAX_TURN)


@dataclass
class Case:
    kind: str
    index: int

    @property
    def priority(self) -> str:
        return ("soft", "hard")[self.index % 2]

    @property
    def implementation(self) -> str:
        return ("auto", "python")[(self.index // 2) % 2]

    @property
    def follow(self) -> bool:
        return (self.index // 4) % 2 == 1

    @property
    def lm_damping(self) -> float:
        return (0.0, 0.1)[(self.index // 8) % 2]

    @property
    def dt(self) -> float:
        return 0.002 if self.index % 10 == 9 else 0.01


def reversal_share(qdot: np.ndarray) -> float:
    """The largest share of a hold's steps on which one joint reverses faster than SPEED."""
    a, b = qdot[1:], qdot[:-1]
    reversals = (a * b < 0.0) & (np.minimum(np.abs(a), np.abs(b)) > SPEED)
    return float(reversals.sum(axis=0).max() / len(qdot))


def _goal(case: Case, task: Task, rng: np.random.Generator) -> tuple[np.ndarray, pin.SE3 | None]:
    """A target out of the NAO's reach: 0.3-0.6 m from the object's start (a plane 0.4-0.7 m)."""
    p0 = task.obj.initial.translation  # type: ignore[attr-defined]
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    far = rng.uniform(0.3, 0.6)
    if case.kind == "point":
        return p0 + far * d, None
    if case.kind == "plane":  # (a plane 0.3 m away can pass through the reach)
        return np.array([*d, float(d @ p0) + far + 0.1]), None
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    R0 = task.obj.initial.rotation  # type: ignore[attr-defined]
    turned = pin.exp3(w * rng.uniform(0.6, 2.5)) @ R0
    return p0, pin.SE3(turned, p0 + rng.uniform(0.0, 0.4) * d)


def _set(case: Case, task: Task, goal: np.ndarray, pose: pin.SE3 | None, dt: float) -> bool:
    """Set this step's target (at once, or a UI drag's step towards it); True while it moves."""
    if isinstance(task, ObjectPointTask):
        d = goal - task.target
        n = float(np.linalg.norm(d))
        if not case.follow or n <= MAX_SPEED * dt:
            task.set_target(goal)
            return False
        step = d * (MAX_SPEED * dt / n)
        task.set_target(task.target + step, step / dt)
        return True
    if isinstance(task, PointOnPlaneTask):
        d = goal[3] - task.offset
        if not case.follow or abs(d) <= MAX_SPEED * dt:
            task.set_plane(goal[:3], goal[3])
            return False
        rate = MAX_SPEED * np.sign(d)
        task.set_plane(goal[:3], task.offset + rate * dt, offset_rate=rate)
        return True
    assert isinstance(task, ObjectPoseTask) and pose is not None
    if not case.follow:
        task.set_target(pose)
        return False
    cur = task.target
    d = pose.translation - cur.translation
    n = float(np.linalg.norm(d))
    w = pin.log3(pose.rotation @ cur.rotation.T)
    a = float(np.linalg.norm(w))
    if n <= MAX_SPEED * dt and a <= MAX_TURN * dt:
        task.set_target(pose)
        return False
    step = d if n <= MAX_SPEED * dt else d * (MAX_SPEED * dt / n)
    turn = w if a <= MAX_TURN * dt else w * (MAX_TURN * dt / a)
    task.set_target(pin.SE3(pin.exp3(turn) @ cur.rotation, cur.translation + step))
    return True


class Reference:
    """The closest reachable point by SLSQP on pinocchio's kinematics (see the module docstring)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.frames = [self.model.getFrameId(f) for f in ("object_a", "object_b")]
        self.loop = [self.model.getFrameId(f) for f in robot.loop_frames]
        pin.framesForwardKinematics(self.model, self.data, robot.q_grasp)
        a, b = self.loop
        self.grasp = self.data.oMf[a].actInv(self.data.oMf[b])

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin.framesForwardKinematics(self.model, self.data, q)
        oa, ob = (self.data.oMf[f] for f in self.frames)
        return 0.5 * (oa.translation + ob.translation), oa.rotation.copy()

    def closure(self, q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        a, b = (self.data.oMf[f] for f in self.loop)
        return np.asarray(pin.log6(a.actInv(b) * self.grasp.inverse()).vector)

    def closest(self, task: Task, q: np.ndarray, lexicographic: bool) -> tuple[np.ndarray, float]:
        """q at the least error from ``q``, and that error (m: a pose's as √(‖e_p‖² + L²‖e_r‖²),
        its rotation's alone, L ‖e_r‖, when ``lexicographic``)."""
        error = self.error_function(task)
        if lexicographic:

            def cost(x: np.ndarray) -> float:
                e = error(x)[3:]
                return float(e @ e)

            constraints = [{"type": "eq", "fun": self.closure},
                           {"type": "eq", "fun": lambda x: error(x)[:3]}]  # fmt: skip
        else:

            def cost(x: np.ndarray) -> float:
                e = error(x)
                return float(e @ e)

            constraints = [{"type": "eq", "fun": self.closure}]
        res = scipy.optimize.minimize(cost, q, method="SLSQP",
                                      bounds=list(zip(self.robot.lower, self.robot.upper, strict=True)),
                                      constraints=constraints,
                                      options={"ftol": 1e-14, "maxiter": 5000})  # fmt: skip
        assert np.linalg.norm(self.closure(res.x)) < 1e-9, res.message
        return res.x, float(np.sqrt(cost(res.x)))

    def error_function(self, task: Task):  # type: ignore[no-untyped-def]
        if isinstance(task, ObjectPointTask):
            target = task.target.copy()
            return lambda q: target - self.pose(q)[0]
        if isinstance(task, PointOnPlaneTask):
            u, d = task.normal.copy(), task.offset
            return lambda q: np.array([d - u @ self.pose(q)[0]])
        assert isinstance(task, ObjectPoseTask)
        T, L = task.target, task.length

        def pose_error(q: np.ndarray) -> np.ndarray:
            p, R = self.pose(q)
            return np.concatenate((T.translation - p, L * (R @ pin.log3(R.T @ T.rotation))))

        return pose_error


def run(case: Case, reference: dict[str, Reference]) -> dict[str, float]:
    sc = spec.load(BASE[case.kind], [f'task.priority="{case.priority}"',
                                     f"controller.dt={case.dt}", 'controller.on_conflict="soften"'])  # fmt: skip
    robot, q = runner.build_robot(sc)
    task, _, _ = runner.build_task(sc, robot)
    task.configure(lm_damping=case.lm_damping)
    controller = runner.build_controller(sc, robot, task)
    controller.implementation = case.implementation
    controller.set_solver(controller.solver_name)
    rng = np.random.default_rng([case.index, len(case.kind)])
    goal, pose = _goal(case, task, rng)
    # the hold: at least 1 s after the target stops, then until the object rests (its distance to
    # the target changing by less than RESTING for 0.2 s; the arms may still move in the task's
    # null space, as the joint-limit criterion asks). Where it rests above the least distance (a
    # saddle of the reach, which the run leaves slowly) it goes on: 10 s at most.
    hold, rest, longest = (round(t / case.dt) for t in (1.0, 0.2, 10.0))
    qdots: list[np.ndarray] = []
    moving, held, steps, resting, last, saddles = True, 0, 0, 0, np.inf, 0
    vmax = robot.velocity_limit
    worst_closure = 0.0
    ref = reference.setdefault(case.kind, Reference(robot))
    while True:
        moving = _set(case, task, goal, pose, case.dt)
        res = controller.step(q)
        q = res.q
        steps += 1
        assert np.isfinite(res.qdot).all() and np.isfinite(q).all()
        assert (q >= robot.lower).all() and (q <= robot.upper).all(), "a joint limit passed"
        assert (np.abs(res.qdot) <= vmax + 1e-12).all(), "a velocity bound passed"
        worst_closure = max(worst_closure, res.closure_position_error)
        assert steps < 20 * hold, "the target never stopped"
        if moving:
            continue
        held += 1
        qdots.append(res.qdot)
        distance = task.error_norm()
        resting = resting + 1 if abs(distance - last) < RESTING * case.dt else 0
        last = distance
        assert held <= longest, f"still moving after {longest * case.dt:g} s of hold"
        if held < hold or resting < rest:
            continue
        lexicographic = "(rotation)" in res.status
        q_ref, least = ref.closest(task, q, lexicographic)
        reached = float(np.linalg.norm(ref.error_function(task)(q)[3 if lexicographic else 0 :]))
        if reached - least <= 1e-3 or held + rest > longest:
            break
        saddles += 1
        resting = 0
    moved = float(np.linalg.norm(ref.pose(q)[0] - ref.pose(q_ref)[0]))
    return {"share": reversal_share(np.array(qdots)), "excess": reached - least, "least": least,
            "moved": moved, "closure": worst_closure, "speed": float(np.abs(qdots[-1]).max()),
            "nu": controller.nu, "rest": held * case.dt, "saddles": saddles}  # fmt: skip


@pytest.mark.parametrize(
    "targets",
    [FAST_TARGETS, pytest.param(TARGETS, marks=pytest.mark.slow)],
    ids=["subset", "soak"],
)
@pytest.mark.parametrize("kind", ["point", "plane", "pose"])
def test_unreachable_targets_come_to_rest_at_the_closest_point(kind: str, targets: int) -> None:
    """``targets`` random targets out of reach of one task kind: in ``make test`` the first 16 (each
    combination of the cycled choices once, one at 500 Hz), the 200 of the soak in the slow tier
    (``make test-all``; the documented "0 of 600" is the soak's). The checks are the same."""
    reference: dict[str, Reference] = {}
    rows = [run(Case(kind, i), reference) for i in range(targets)]
    share = np.array([r["share"] for r in rows])
    excess = np.array([r["excess"] for r in rows])
    least = np.array([r["least"] for r in rows])
    print(f"{kind}: {targets} targets, chatter in {int((share > SHARE).sum())} (largest share "
          f"{share.max():.3f}), least distance {least.min():.3f}-{least.max():.3f}, ends "
          f"{excess.max() * 1e3:.3f} mm beyond it at most, {max(r['moved'] for r in rows) * 1e3:.2f}"
          f" mm from its point at most, closure ≤ {max(r['closure'] for r in rows):.1e} m, largest "
          f"ν {max(r['nu'] for r in rows):.3g}, at rest {np.median([r['rest'] for r in rows]):.2f} s "
          f"into the hold (median), {max(r['rest'] for r in rows):.2f} s at most, "
          f"{sum(r['saddles'] > 0 for r in rows)} resting a while at a saddle")  # fmt: skip
    assert (least > 2e-3).all()  # out of reach indeed, by more than the tolerance
    assert (share <= SHARE).all(), np.nonzero(share > SHARE)
    assert (excess <= 1e-3).all(), np.nonzero(excess > 1e-3)
    assert (excess >= -1e-7).all()  # (the reference is the least: the run cannot beat it)
    assert max(r["closure"] for r in rows) < 1e-6
