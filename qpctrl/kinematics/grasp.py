"""A grasp finder: a configuration where the two loop frames hold an object, for any robot.

:func:`from_urdf` and :meth:`Robot.grasp` take the grasp where the hands *are*; this module brings
them there first. Given the open robot (its two contact frames A and B), the object's size ``width``
and where its centre should be, it finds q such that

- **B faces A at ``width``**: with d = R_A u_A (A's approach axis in the world),
  p_B = p_A + width · d, and B's approach axis points back at A, R_B u_B = −d (two rows: the two
  axes of B normal to u_B are normal to d). The roll of the object about d is left free;
- **the object's centre** (p_A + p_B)/2 is at ``centre`` (3 rows);
- **the object lies across**, d along the horizontal direction from A's shoulder to B's (two
  rows, d · w_k = 0 for the two axes w_k normal to it; ``direction="free"`` drops them, 3 numbers
  give another direction): held side to side, not one hand above the other;

eight equations in all (ten with the direction), within the joint limits with a margin, and among those solutions the one
farthest from the limits and from the singularities: it maximises the smallest of

- each joint's normalised limit margin, min(q − q_min, q_max − q) / ((q_max − q_min)/2) (1 at the
  middle of its range, 0 at a limit);
- σ_min of each arm's 6×n frame Jacobian (LOCAL_WORLD_ALIGNED, its linear rows divided by the arm's
  length L so that both kinds of row are unitless): a limb singularity (001 §4.1) is σ_min = 0;
- σ_min of the closure's Jacobian J_c = J_A − J_B (eq. 5 of 000, the same scaling): a constraint
  singularity; and with passive joints, σ_min of its passive columns (an actuation singularity of
  001 §4.2: the passive joints no longer follow from the active ones).

The search: ``starts`` configurations drawn uniformly within the limits (seeded) plus the middle of
every range; from each, a bounded least-squares solve of the eight equations (scipy's
``least_squares``, analytic Jacobians from pinocchio); from each converged one (residual
≤ ``tolerance``, B facing A and not away), an SLSQP solve of max t subject to the eight equations,
t ≤ every margin and every σ_min above, the limits; the best t wins. A :class:`Grasp` reports it:
the residuals (m, rad), the smallest margin and its joint, each σ_min.

The approach axis of a frame (``approach``: "x", "-z", ... or 3 numbers, in the frame's own axes)
defaults to the direction from the nearest joint origin at least 1 cm behind the frame to the
frame's origin, in the frame's axes at the middle of the ranges: the way the hand points. The
default centres are in front of the shoulders at about their height (:data:`DEFAULT_CENTRES`, in
units of L, the shorter arm's length), then the same behind; each is scouted with a quarter of the
starts and the best-scoring one is searched with them all. "In front" is the horizontal normal to the shoulders' line on the side that puts
A on the robot's left (TALOS's +x, iCub's −x); the default width 0.3× the shoulders' distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.errors import ModelError
from qpctrl.models import Robot

from .loops import chain_joints, chain_length, frame_chains

__all__ = ["Grasp", "GraspProblem", "find_grasp"]

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: m/rad: the rotation rows' weight in the least-squares stage (1 mrad counts as 0.1 mm)
ROTATION_WEIGHT = 0.1
#: a start's solution is kept when its residual (m, the rotation rows weighted) is at most this
TOLERANCE = 1e-9
#: the margin kept from each limit during the search (a fraction of the joint's range)
SEARCH_MARGIN = 0.02
#: m: the shortest offset that defines a frame's approach axis
MIN_APPROACH = 0.01
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Grasp:
    """A grasp found by :func:`find_grasp` (every length in m, every angle in rad)."""

    q: np.ndarray  #: the kept joints' values, in the robot's order
    joint_names: tuple[str, ...]
    frames: tuple[str, str]  #: the loop frames (A, B)
    width: float  #: the object's size: B's distance from A along A's approach axis
    centre: np.ndarray  #: where the object's centre was asked
    approach: tuple[np.ndarray, np.ndarray]  #: the approach axes used, each in its frame's axes
    position_error: float  #: m: the largest of ‖p_B − p_A − width·d‖ and the centre's error
    facing_error: float  #: rad: the angle between R_B u_B and −d
    margin: float  #: the smallest normalised limit margin (1: middle of the range, 0: a limit)
    margin_joint: str  #: the joint that has it
    sigma: Mapping[str, float]  #: σ_min of "arm A", "arm B", "closure" (and "passive")
    score: float  #: the smallest of the margins and σ_min above: what the search maximised
    starts: int  #: starts tried
    converged: int  #: starts whose least-squares solve met the equations
    robot_name: str = ""
    values: Mapping[str, float] = field(default_factory=dict)  #: q by joint name

    def report(self) -> str:
        """A few lines a user reads: the residuals, the margins and σ_min, the search."""
        sig = ", ".join(f"{k} {v:.3f}" for k, v in self.sigma.items())
        c = ", ".join(f"{x:.3f}" for x in self.centre)
        return "\n".join([
            f"grasp of {self.robot_name or 'the robot'}: {self.frames[0]} and {self.frames[1]} "
            f"{self.width:.3f} m apart, facing each other, the object's centre at [{c}] m",
            f"  residuals: position {self.position_error:.2e} m, facing {self.facing_error:.2e} rad",
            f"  smallest limit margin {self.margin:.3f} of the half range ({self.margin_joint})",
            f"  σ_min (linear rows / arm length): {sig}",
            f"  score {self.score:.3f} (the smallest of those); {self.converged} of {self.starts} "
            "starts met the equations",
        ])  # fmt: skip


class GraspProblem:
    """The eight equations of the module docstring and the score, on an open robot's model.

    ``residual(q)`` and ``jacobian(q)`` are the equations (m; the two facing rows unitless) and
    their derivative (analytic: pinocchio's frame Jacobians); ``score_terms(q)`` the margins and
    σ_min the search maximises the smallest of.
    """

    def __init__(
        self,
        robot: Robot,
        frames: tuple[str, str],
        width: float,
        centre: np.ndarray,
        approach: tuple[np.ndarray, np.ndarray],
        direction: np.ndarray | None = None,
    ) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.fa = robot.frame_id(frames[0], "loop")
        self.fb = robot.frame_id(frames[1], "loop")
        self.width = float(width)
        self.centre = np.asarray(centre, dtype=float)
        self.ua, self.ub = (u / np.linalg.norm(u) for u in approach)
        self.vb = _normals(self.ub)  # two unit axes of B normal to u_B
        #: the search's box: the limits, and one turn [−π, π] for a continuous joint (its angle
        #: covers every posture there); a margin is counted for the limited joints only
        self.limited = robot.limited
        self.lower = np.where(self.limited, robot.lower, -math.pi)
        self.upper = np.where(self.limited, robot.upper, math.pi)
        self.half = 0.5 * (self.upper - self.lower)
        chains = frame_chains(self.model, self.fa, self.fb, robot.nq)
        if not chains.a or not chains.b:
            raise ModelError(
                "loop: each frame needs a joint of its own (one frame's joints all move the other too)"
            )
        self.cols = (list(chains.a), list(chains.b))  # (nq = nv: q indices are velocity columns)
        pin.framesForwardKinematics(self.model, self.data, self.middle)
        self.length = max(
            min(chain_length(self.model, self.data, c, f)
                for c, f in ((chains.a, self.fa), (chains.b, self.fb))),
            MIN_APPROACH,
        )  # fmt: skip
        self.scale = np.array([1 / self.length] * 3 + [1.0] * 3)[:, None]
        self.passive = [robot.joint_names.index(p) for p in robot.passive]
        #: the world direction from A to B the object lies along (None: free), and two unit axes
        #: normal to it (its two rows: d · w_k = 0)
        self.direction = None if direction is None else direction / np.linalg.norm(direction)
        self.wd = None if self.direction is None else _normals(self.direction)
        extra = 0 if self.direction is None else 2
        r = ROTATION_WEIGHT
        self.weights = np.array([1.0, 1.0, 1.0, r, r, 1.0, 1.0, 1.0, *([r] * extra)])
        self.search_weights = np.array([1.0, 1.0, 1.0, r, r, r, 1.0, 1.0, 1.0,
                                        *([r] * (extra + extra // 2))])  # fmt: skip

    @property
    def middle(self) -> np.ndarray:
        return self.robot.middle

    def _kinematics(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3, np.ndarray, np.ndarray]:
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        ja = pin.getFrameJacobian(m, d, self.fa, LWA)
        jb = pin.getFrameJacobian(m, d, self.fb, LWA)
        return d.oMf[self.fa], d.oMf[self.fb], ja, jb

    def residual(self, q: np.ndarray) -> np.ndarray:
        """The eight equations' values at q (m, m, unitless, m)."""
        a, b, _, _ = self._kinematics(q)
        return self._residual(a, b)

    def _residual(self, a: pin.SE3, b: pin.SE3) -> np.ndarray:
        d = a.rotation @ self.ua
        out = np.empty(len(self.weights))
        out[:3] = b.translation - a.translation - self.width * d
        out[3:5] = (b.rotation @ self.vb.T).T @ d
        out[5:8] = 0.5 * (a.translation + b.translation) - self.centre
        if self.wd is not None:
            out[8:] = self.wd @ d
        return out

    def search_residual(self, q: np.ndarray) -> np.ndarray:
        """The least-squares stage's nine rows: the eight equations with the two facing rows
        replaced by the three of R_B u_B + d (zero only when B faces A: the two rows are zero
        when B faces away too)."""
        a, b, _, _ = self._kinematics(q)
        r = self._residual(a, b)
        d = a.rotation @ self.ua
        along = [] if self.direction is None else [d - self.direction]
        return np.concatenate([r[:3], b.rotation @ self.ub + d, r[5:8], *along])

    def search_jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂ search_residual / ∂q (9 × n)."""
        a, b, ja, jb = self._kinematics(q)
        d = a.rotation @ self.ua
        e = b.rotation @ self.ub
        out = np.empty((len(self.search_weights), self.model.nv))
        out[:3] = jb[:3] - ja[:3] + self.width * pin.skew(d) @ ja[3:]
        out[3:6] = -pin.skew(e) @ jb[3:] - pin.skew(d) @ ja[3:]
        out[6:9] = 0.5 * (ja[:3] + jb[:3])
        if self.direction is not None:
            out[9:] = -pin.skew(d) @ ja[3:]
        return out

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂ residual / ∂q (8 × n), from the frame Jacobians J = [v; ω] (LOCAL_WORLD_ALIGNED):
        ∂d = ω_A × d, ∂(R_B v) = ω_B × R_B v."""
        a, b, ja, jb = self._kinematics(q)
        d = a.rotation @ self.ua
        out = np.empty((len(self.weights), self.model.nv))
        out[:3] = jb[:3] - ja[:3] + self.width * pin.skew(d) @ ja[3:]
        for k, v in enumerate(self.vb):
            w = b.rotation @ v
            out[3 + k] = np.cross(w, d) @ jb[3:] + np.cross(d, w) @ ja[3:]
        out[5:8] = 0.5 * (ja[:3] + jb[:3])
        if self.wd is not None:
            for k, w in enumerate(self.wd):
                out[8 + k] = np.cross(d, w) @ ja[3:]
        return out

    def errors(self, q: np.ndarray) -> tuple[float, float, bool]:
        """m: the position equations' largest error; rad: the facing error; B faces A (not away)."""
        a, b, _, _ = self._kinematics(q)
        r = self._residual(a, b)
        d = a.rotation @ self.ua
        back = b.rotation @ self.ub
        angle = math.atan2(float(np.linalg.norm(np.cross(back, -d))), float(back @ -d))
        return (
            max(float(np.linalg.norm(r[:3])), float(np.linalg.norm(r[5:]))),
            angle,
            bool(back @ d < 0.0),
        )

    def margins(self, q: np.ndarray) -> np.ndarray:
        """Each joint's normalised limit margin (1: the middle of its range, 0: a limit; inf for a
        continuous joint, which has none)."""
        m = np.minimum(q - self.lower, self.upper - q) / self.half
        return np.where(self.limited, m, math.inf)

    def sigmas(self, q: np.ndarray) -> dict[str, float]:
        """σ_min of each arm's scaled Jacobian, of the closure's, and of its passive columns."""
        _, _, ja, jb = self._kinematics(q)
        ja, jb = self.scale * ja, self.scale * jb
        out = {
            "arm A": _sigma_min(ja[:, self.cols[0]]),
            "arm B": _sigma_min(jb[:, self.cols[1]]),
            "closure": _sigma_min(ja - jb),
        }
        if self.passive:
            out["passive"] = _sigma_min((ja - jb)[:, self.passive])
        return out

    def score(self, q: np.ndarray) -> float:
        """The smallest of the margins and the σ_min (what the search maximises)."""
        return min(float(np.min(self.margins(q))), *self.sigmas(q).values())


def _normals(u: np.ndarray) -> np.ndarray:
    """Two unit axes normal to the unit vector ``u`` (and to each other)."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(u)))] = 1.0
    v1 = np.cross(u, e)
    v1 /= np.linalg.norm(v1)
    return np.stack([v1, np.cross(u, v1)])


def _sigma_min(J: np.ndarray) -> float:
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[-1]) if J.shape[1] >= J.shape[0] else 0.0


def approach_axis(robot: Robot, frame: str, q: np.ndarray | None = None) -> np.ndarray:
    """The frame's default approach axis, in its own axes: from the nearest joint origin at least
    :data:`MIN_APPROACH` behind it (on its support path) to its origin, at ``q`` (default: the
    middle of the ranges). ModelError when every joint origin is nearer (a frame with no arm)."""
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id(frame, "loop")
    q = robot.middle if q is None else q
    pin.framesForwardKinematics(model, data, q)
    f = data.oMf[fid]
    for j in reversed(list(model.supports[int(model.frames[fid].parentJoint)])):
        offset = f.translation - data.oMi[j].translation
        if np.linalg.norm(offset) >= MIN_APPROACH:
            u = f.rotation.T @ offset
            return u / np.linalg.norm(u)
    raise ModelError(
        f"approach: frame {frame!r} is within {MIN_APPROACH} m of every joint origin behind it; "
        "give its approach axis (approach='z', '-x', ... or 3 numbers)"
    )


def _axis(value: Any, field_name: str) -> np.ndarray:
    if isinstance(value, str):
        text = value.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        key = text.lstrip("+-")
        if key not in _AXES:
            raise ValueError(
                f"{field_name}: expected an axis ('x', '-y', 'z', ...) or 3 numbers, got {value!r}"
            )
        u = np.zeros(3)
        u[_AXES[key]] = sign
        return u
    u = np.asarray(value, dtype=float) if _numeric(value) else np.full(3, np.nan)
    if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
        raise ValueError(
            f"{field_name}: expected an axis ('x', '-y', 'z', ...) or 3 finite numbers not all 0, "
            f"got {value!r}"
        )
    return u / np.linalg.norm(u)


def _numeric(value: Any) -> bool:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.ndim == 1


#: the default object centres, each (forward, up) from the shoulders' midpoint in units of the
#: shorter arm's length L (scouted, the best-scoring one searched: :func:`find_grasp`)
DEFAULT_CENTRES = ((0.35, -0.1), (0.3, 0.0), (0.45, -0.15), (0.25, -0.05), (0.4, 0.05),
                   (0.35, -0.25), (0.45, -0.3))  # fmt: skip


def shoulders(problem: GraspProblem) -> tuple[np.ndarray, np.ndarray]:
    """The first joint origin of each arm (A's, B's) at the middle of the ranges."""
    m, d = problem.model, problem.data
    pin.framesForwardKinematics(m, d, problem.middle)
    a, b = (np.array(d.oMi[chain_joints(m, c)[0]].translation) for c in problem.cols)
    return a, b


def across(problem: GraspProblem) -> np.ndarray:
    """The horizontal unit direction from A's shoulder to B's (the base's y when they are one above
    the other): the default direction of the object from A to B."""
    a, b = shoulders(problem)
    u = b - a
    u[2] = 0.0
    n = float(np.linalg.norm(u))
    return u / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])


def default_centres(problem: GraspProblem) -> tuple[list[np.ndarray], float]:
    """The default object centres (:data:`DEFAULT_CENTRES`: in front of the shoulders, at about
    their height; "in front" the horizontal normal to the shoulders' line on the side that puts
    A on the left, then the other side) and the default width (0.3× the shoulders' distance), at
    the middle of the ranges."""
    sa, sb = shoulders(problem)
    mid = 0.5 * (sa + sb)
    L = problem.length
    width = 0.3 * float(np.linalg.norm(sb - sa))
    # A on the left: the base's z × (B → A) points backwards
    forward = np.cross([0.0, 0.0, 1.0], across(problem))
    centres = [mid + fx * L * sign * forward + np.array([0.0, 0.0, fz * L])
               for sign in (1.0, -1.0) for fx, fz in DEFAULT_CENTRES]  # fmt: skip
    return centres, max(width, 0.02)


def find_grasp(
    robot: Robot | str,
    loop: Sequence[str] | None = None,
    *,
    joints: Sequence[str] | None = None,
    lock: Mapping[str, float] | None = None,
    width: float | None = None,
    centre: Sequence[float] | None = None,
    object_offset: Sequence[float] | None = None,
    approach: tuple[Any, Any] | None = None,
    direction: str | Sequence[float] | None = "across",
    starts: int = 16,
    seed: int = 0,
    tolerance: float = TOLERANCE,
) -> Grasp:
    """A grasp posture of ``robot`` (a :class:`Robot`, or a URDF path with ``loop``, ``joints``
    and ``lock`` as :func:`~qpctrl.models.from_urdf` takes them): the two loop frames ``width``
    apart facing each other, the object from A to B along ``direction`` ("across": horizontal,
    from A's shoulder towards B's, the default; "free"; or 3 numbers, world), its centre at
    ``centre`` (world, m) or at the default centre moved by ``object_offset``, the limits and
    singularities as far as possible (the module docstring says how). ModelError when no start
    meets the equations, naming what to change."""
    from qpctrl.models import from_urdf

    if isinstance(robot, Robot):
        frames = tuple(loop) if loop is not None else robot.contacts
        if frames is None:
            raise ModelError("loop: the robot has no contact frames; give loop=(A, B)")
        open_robot = robot
    else:
        if loop is None:
            raise ModelError("loop: expected the two frames that hold the object, got nothing")
        open_robot = from_urdf(robot, contacts=loop, joints=joints, lock=lock)
        frames = tuple(loop)
    if len(frames) != 2:
        raise ModelError(f"loop: expected two frame names, got {frames!r}")
    fa_name, fb_name = str(frames[0]), str(frames[1])
    if not isinstance(starts, int) or isinstance(starts, bool) or not 1 <= starts <= 1000:
        raise ValueError(f"starts: expected a whole number in [1, 1000], got {starts!r}")
    if approach is None:
        axes = (approach_axis(open_robot, fa_name), approach_axis(open_robot, fb_name))
    else:
        axes = (_axis(approach[0], "approach[0]"), _axis(approach[1], "approach[1]"))
    probe = GraspProblem(open_robot, (fa_name, fb_name), 0.1, np.zeros(3), axes)
    if direction is None or (isinstance(direction, str) and direction == "free"):
        along = None
    elif isinstance(direction, str):
        if direction != "across":
            raise ValueError(
                f"direction: expected 'across', 'free' or 3 numbers, got {direction!r}"
            )
        along = across(probe)
    else:
        along = _axis(direction, "direction")
    defaults, w0 = default_centres(probe)
    if width is None:
        w = w0
    elif isinstance(width, bool) or not isinstance(width, (int, float)) or not 0.0 < width < 10.0:
        raise ValueError(f"width: expected a length in (0, 10) m, got {width!r}")
    else:
        w = float(width)
    if centre is not None and object_offset is not None:
        raise ValueError(
            "centre: give centre= (world) or object_offset= (from the default), not both"
        )
    if centre is not None:
        centres = [_vector(centre, "centre")]
    elif object_offset is not None:
        centres = [defaults[0] + _vector(object_offset, "object_offset")]
    else:
        centres = defaults
    best: np.ndarray | None = None
    converged = 0
    if len(centres) > 1:  # the default centres scouted with a quarter of the starts each: the best
        scores = []
        for c in centres:
            problem = GraspProblem(open_robot, (fa_name, fb_name), w, c, axes, along)
            q, _ = _search(problem, max(2, starts // 4), seed, tolerance)
            scores.append(-math.inf if q is None else problem.score(q))
        if max(scores) > -math.inf:
            centres = [centres[int(np.argmax(scores))]]
    for c in centres:
        problem = GraspProblem(open_robot, (fa_name, fb_name), w, c, axes, along)
        best, converged = _search(problem, starts, seed, tolerance)
        if best is not None:
            break
    if best is None:
        tried = "; ".join(f"[{', '.join(f'{x:.3f}' for x in c)}]" for c in centres)
        raise ModelError(
            f"no grasp found: none of {starts + 1} starts brought {fa_name!r} and {fb_name!r} "
            f"{w:.3f} m apart facing each other with the object's centre at {tried} m within the "
            "joint limits; try another centre (centre= or object_offset=), width, approach axes "
            "(approach=), or more starts"
        )
    pos, facing, _ = problem.errors(best)
    margins = problem.margins(best)
    i = int(np.argmin(margins))
    sig = problem.sigmas(best)
    names = tuple(open_robot.joint_names)
    return Grasp(
        q=best, joint_names=names, frames=(fa_name, fb_name), width=w, centre=c,
        approach=axes, position_error=pos, facing_error=facing, margin=float(margins[i]),
        margin_joint=names[i], sigma=sig, score=problem.score(best), starts=starts + 1,
        converged=converged, robot_name=open_robot.name,
        values={n: float(v) for n, v in zip(names, best, strict=True)},
    )  # fmt: skip


def _vector(value: Any, field_name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float) if _numeric(value) else np.full(1, np.nan)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{field_name}: expected 3 finite numbers (m), got {value!r}")
    return v


def _search(
    problem: GraspProblem, starts: int, seed: int, tolerance: float
) -> tuple[np.ndarray | None, int]:
    """The module docstring's two stages from every start; the best score's q (None if no start
    met the equations) and how many did."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(seed)
    lo = problem.lower + SEARCH_MARGIN * 2 * problem.half
    hi = problem.upper - SEARCH_MARGIN * 2 * problem.half
    weights, search = problem.weights, problem.search_weights
    candidates = [problem.middle, *rng.uniform(lo, hi, size=(starts, len(lo)))]
    best: np.ndarray | None = None
    best_score = -math.inf
    converged = 0
    for q0 in candidates:
        sol = least_squares(
            lambda q: search * problem.search_residual(q),
            q0,
            jac=lambda q: search[:, None] * problem.search_jacobian(q),
            bounds=(lo, hi),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=200,
        )
        q = np.clip(sol.x, lo, hi)
        facing = problem.errors(q)[2]
        if float(np.linalg.norm(weights * problem.residual(q))) > tolerance or not facing:
            continue
        converged += 1
        q = _polish(problem, q, lo, hi, weights, tolerance)
        s = problem.score(q)
        if s > best_score:
            best, best_score = q, s
    return best, converged


def _polish(
    problem: GraspProblem,
    q0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    weights: np.ndarray,
    tolerance: float,
) -> np.ndarray:
    """max t over (q, t): the eight equations, t ≤ every margin and σ_min, q within [lo, hi]
    (SLSQP); q0 itself when the polished q breaks the equations or scores less."""
    from scipy.optimize import minimize

    n = len(q0)
    half = problem.half
    k = np.flatnonzero(problem.limited)  # the margins' rows: a continuous joint has none

    def sig(x: np.ndarray) -> np.ndarray:
        return np.array(list(problem.sigmas(x[:n]).values())) - x[n]

    t0 = problem.score(q0)
    res = minimize(
        lambda x: -x[n],
        np.append(q0, t0),
        jac=lambda x: np.append(np.zeros(n), -1.0),
        method="SLSQP",
        bounds=[*zip(lo, hi, strict=True), (None, None)],
        constraints=[
            {"type": "eq", "fun": lambda x: weights * problem.residual(x[:n]),
             "jac": lambda x: np.hstack([weights[:, None] * problem.jacobian(x[:n]),
                                         np.zeros((len(weights), 1))])},
            {"type": "ineq", "fun": lambda x: ((x[:n] - problem.lower) / half - x[n])[k],
             "jac": lambda x: np.hstack([np.diag(1 / half), -np.ones((n, 1))])[k]},
            {"type": "ineq", "fun": lambda x: ((problem.upper - x[:n]) / half - x[n])[k],
             "jac": lambda x: np.hstack([np.diag(-1 / half), -np.ones((n, 1))])[k]},
            {"type": "ineq", "fun": sig},
        ],
        options={"maxiter": 200, "ftol": 1e-10},
    )  # fmt: skip
    q = np.clip(res.x[:n], lo, hi)
    # the equations met again to the tolerance from the polished point (a Newton step or two)
    for _ in range(20):
        r = weights * problem.residual(q)
        if float(np.linalg.norm(r)) <= tolerance * 1e-2:
            break
        J = weights[:, None] * problem.jacobian(q)
        q = np.clip(q - np.linalg.lstsq(J, r, rcond=None)[0], lo, hi)
    met = float(np.linalg.norm(weights * problem.residual(q))) <= tolerance
    if not met or not problem.errors(q)[2] or problem.score(q) < t0:
        return q0
    return q
