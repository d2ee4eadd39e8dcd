"""The compliance a closed chain shows at points under given joint stiffness: its statics, the
physical reference for 002's design (what a small force measures).

With the joint stiffness K_j on the driven joints (zero on passive ones: point contacts, passive
grasp joints) and the loop closed, a set of forces F on points p_i moves the chain by the dq that
minimises ½ dqᵀ K dq − Fᵀ J dq subject to J_c dq = 0 (J: the points' Jacobians on the loop's rows,
J_c the loop closure's). Over the closure's null space N (dq = N z): (Nᵀ K N) z = Nᵀ Jᵀ F, so

    dX = J dq = C F,   C = J N (Nᵀ K N)⁺ Nᵀ Jᵀ.

Motions K does not resist (Nᵀ K N singular: internal motions of a rank-deficient K_j) are allowed
as long as they move no point (else a point's compliance is infinite: ValueError).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from scipy.linalg import null_space

from qpctrl.checks import Range, check_vector
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: a motion K does not resist "moves a point" beyond this (m or rad per unit motion)
FLOPPY_TOL = 1e-8

Point = (
    str | tuple[str, Sequence[float]]
)  #: a frame's name, or (a joint's name, a point in its frame)


def point_jacobian(robot: Robot, data: pin.Data, point: Point, field: str = "points") -> np.ndarray:
    """The twist Jacobian [v; ω] (base axes, 6 × nq) of a point: a frame's origin, or a point
    fixed in a joint's frame (``data`` holding that configuration's joint Jacobians and
    placements)."""
    model = robot.model
    if isinstance(point, str):
        fid = robot.frame_id(point, field)
        return np.asarray(pin.getFrameJacobian(model, data, fid, LWA))
    if not (isinstance(point, tuple) and len(point) == 2 and isinstance(point[0], str)):
        raise ValueError(
            f"{field}: expected a frame name or (joint name, [x, y, z]), got {point!r}"
        )
    name, offset = point
    if name not in robot.joint_names:
        raise ValueError(f"{field}: unknown joint {name!r} of {robot.name!r}")
    local = check_vector(offset, (3,), f"{field}[{name!r}]")
    jid = model.getJointId(name)
    J = np.array(pin.getJointJacobian(model, data, jid, LWA))
    r = data.oMi[jid].rotation @ local  # from the joint's origin to the point, base axes
    J[:3] += np.cross(J[3:].T, r).T  # v_p = v_o + ω × r
    return J


def _reduced(
    robot: Robot, q: np.ndarray, K_j: object, joints: Sequence[int] | None
) -> tuple[np.ndarray, list[int], np.ndarray, np.ndarray]:
    """(q, the driven joints, K on all of q's joints, an orthonormal basis N of J_c's null space)."""
    qv = robot.check_configuration(q)
    driven = (
        [i for i, n in enumerate(robot.joint_names) if n not in robot.passive]
        if joints is None
        else [int(i) for i in joints]
    )
    K_small = check_vector(K_j, (len(driven), len(driven)), "K_j")
    chain = ClosedChain(robot)
    chain.update(qv)
    N = null_space(np.array(chain.J_c))
    K = np.zeros((robot.nq, robot.nq))
    K[np.ix_(driven, driven)] = 0.5 * (K_small + K_small.T)
    return qv, driven, K, N


def stiffen_free_motions(
    robot: Robot,
    q: np.ndarray,
    K_j: np.ndarray,
    stiffness: float,
    joints: Sequence[int] | None = None,
) -> np.ndarray:
    """K_j plus ``stiffness`` (N·m/rad) on the closed chain's motions K_j does not resist.

    002's K_j = C_j⁺ (eq. 40-49) is singular wherever β's rank is below the joints' count (the
    object alone on ``planar_5_5``: rank 3 of 10), so "K_j is always non-singular" (after eq. 49)
    does not hold and a PD on it lets the chain drift along those motions. Over the closure's
    null space N (orthonormal, dq = N z) let V₀ span the null space of Nᵀ K N; the returned
    matrix is K_j + N_d⁺ᵀ (k V₀ V₀ᵀ) N_d⁺ (N_d: N's rows of the driven joints), whose reduced
    stiffness is Nᵀ K N + k V₀ V₀ᵀ. Where the free motions move none of the points a compliance was
    designed for (what :func:`static_compliance` requires), those points' compliance is unchanged:
    C = J N (Nᵀ K N)⁺ Nᵀ Jᵀ with J N V₀ = 0."""
    k = Range(0.0, low_open=True, meaning="a stiffness (N·m/rad)").check(stiffness, "stiffness")
    _, driven, K, N = _reduced(robot, q, K_j, joints)
    Kr = N.T @ K @ N
    w, V = np.linalg.eigh(0.5 * (Kr + Kr.T))
    free = V[:, w <= 1e-10 * max(float(w.max(initial=0.0)), 1e-300)]
    N_d = np.linalg.pinv(N[driven])
    added = N_d.T @ (k * free @ free.T) @ N_d
    out = K[np.ix_(driven, driven)] + added
    return np.asarray(0.5 * (out + out.T))


def static_compliance(
    robot: Robot,
    q: np.ndarray,
    K_j: np.ndarray,
    points: Sequence[Point],
    joints: Sequence[int] | None = None,
) -> np.ndarray:
    """C (len(points)·r × len(points)·r, r = the loop's rows) of the closed chain at q under the
    joint stiffness ``K_j`` on ``joints`` (indices into q; default the non-passive joints, in q's
    order): the module docstring. ValueError if a point is not held (infinite compliance)."""
    if not points:
        raise ValueError("points: expected at least one point")
    qv, _, K, N = _reduced(robot, q, K_j, joints)
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, qv)
    pin.updateFramePlacements(model, data)
    rows = list(robot.loop_rows)
    J = np.vstack([point_jacobian(robot, data, p)[rows] for p in points])
    Kr = N.T @ K @ N
    w, V = np.linalg.eigh(0.5 * (Kr + Kr.T))
    held = w > 1e-10 * max(float(w.max(initial=0.0)), 1e-300)
    JN = J @ N
    loose = JN @ V[:, ~held]
    if loose.size and float(np.abs(loose).max()) > FLOPPY_TOL:
        raise ValueError(
            f"K_j: the chain can move the points with no joint resisting (by up to "
            f"{float(np.abs(loose).max()):.3g} per unit motion): their compliance is infinite"
        )
    inv = (V[:, held] / w[held]) @ V[:, held].T
    C = JN @ inv @ JN.T
    return np.asarray(0.5 * (C + C.T))
