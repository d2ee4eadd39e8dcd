"""002's weighted least-squares design of the joint stiffness (eq. 34-40) on the closed chain's own
statics, for any robot: spatial arms, rigid grasps, points anywhere on the links.

002 solves C_tr = β C_j βᵀ (eq. 29) with the transmission maps of eq. (1)-(27), which exist for
planar contacts (:class:`~qpctrl.compliance.MultiPointCompliance`) and whose realised compliance
(eq. 50) is the physical one only where the solution is exact. Here the map is the chain's statics
(:func:`~qpctrl.compliance.static_compliance`): over the closure's null space N (dq = N z, m motions)
the points' displacements are dX = A z with A = J N (J: the chosen rows of each point's twist
Jacobian, base axes [v; ω]), and a stiffness Kr = Nᵀ K N on the motions gives them the compliance
C = A Kr⁻¹ Aᵀ. So eq. (34) becomes

    min over X = Kr⁻¹ (symmetric, m × m) of ‖W (C* − A X Aᵀ) Wᵀ‖,

whose minimum-norm solution is X = (W A)⁺ W C* Wᵀ (W A)⁺ᵀ (eq. 36-39 with β_a β_b = W A's own
factors), positive semi-definite as eq. (44) says. Motions no target sees (A's null space) get
``free_stiffness``; the joint stiffness on the driven joints is K_j = N_d⁺ᵀ X⁻¹ N_d⁺ (N_d: N's rows of
those joints, eq. 40's inverse taken on the motions). Its realised compliance A X Aᵀ is what a force
measures: exact (= C*) where C* is realisable, the weighted least-squares fit otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import block_diag, null_space

from qpctrl.checks import Range
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot

from .statics import Point, point_jacobian
from .stiffness import ROW_WEIGHT, check_compliance

#: a target's rows of the twist [v; ω] (base axes): names for the usual choices
ROWS = {"translation": (0, 1, 2), "rotation": (3, 4, 5), "pose": (0, 1, 2, 3, 4, 5),
        "plane": (0, 1, 5)}  # fmt: skip


@dataclass(frozen=True)
class Target:
    """A point's desired compliance: ``point`` (a frame's name, or (a joint's name, a point in its
    frame)), ``compliance`` (r × r: m/N for translations, rad/(N·m) for rotations) on ``rows`` of
    its twist [v; ω] in base axes (a name of :data:`ROWS` or row indices), and the weight of its
    rows in eq. (34)."""

    point: Point
    compliance: np.ndarray
    rows: str | tuple[int, ...] = "translation"
    weight: float = 1.0
    name: str = ""

    def row_indices(self, field_name: str) -> tuple[int, ...]:
        if isinstance(self.rows, str):
            if self.rows not in ROWS:
                raise ValueError(
                    f"{field_name}.rows: expected one of {tuple(ROWS)} or row indices, got {self.rows!r}"
                )
            return ROWS[self.rows]
        rows = tuple(int(r) for r in self.rows)
        if not rows or len(set(rows)) != len(rows) or min(rows) < 0 or max(rows) > 5:
            raise ValueError(
                f"{field_name}.rows: expected distinct indices in 0..5, got {self.rows!r}"
            )
        return rows


@dataclass(frozen=True)
class Design:
    """The design at one configuration: K_j (driven joints, N·m/rad), the realised compliance of
    the targets' rows (A X Aᵀ, the physical one), the desired C*, eq. (34)'s residual, whether C*
    is realised exactly (residual ≤ 1e-9 ‖W C* Wᵀ‖), the number of motions no target sees."""

    K_j: np.ndarray
    C_real: np.ndarray
    C_desired: np.ndarray
    residual: float
    exact: bool
    free_motions: int
    joints: list[int] = field(default_factory=list)


def design_stiffness(
    robot: Robot,
    q: np.ndarray,
    targets: Sequence[Target],
    free_stiffness: float,
    joints: Sequence[int] | None = None,
) -> Design:
    """K_j for ``targets`` at q (module docstring). ``joints``: the driven joints (indices into q;
    default the non-passive ones), which must hold every motion of the chain; ``free_stiffness``
    (N·m/rad) on the motions no target sees."""
    qv = robot.check_configuration(q)
    k_free = Range(0.0, low_open=True, meaning="a stiffness (N·m/rad)").check(
        free_stiffness, "free_stiffness"
    )
    if not targets:
        raise ValueError("targets: expected at least one Target")
    driven = ([i for i, n in enumerate(robot.joint_names) if n not in robot.passive]
              if joints is None else [int(i) for i in joints])  # fmt: skip
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, qv)
    pin.updateFramePlacements(model, data)
    chain = ClosedChain(robot)
    chain.update(qv)
    N = null_space(np.array(chain.J_c))
    blocks, Cs, ws = [], [], []
    for k, t in enumerate(targets):
        where = f"targets[{k}]"
        if not isinstance(t, Target):
            raise ValueError(f"{where}: expected a Target, got {type(t).__name__}")
        rows = list(t.row_indices(where))
        C = check_compliance(t.compliance, len(rows), f"{where}.compliance", definite=True)
        w = ROW_WEIGHT.check(t.weight, f"{where}.weight")
        blocks.append(point_jacobian(robot, data, t.point, f"{where}.point")[rows] @ N)
        Cs.append(C)
        ws.append(np.full(len(rows), w))
    A = np.vstack(blocks)
    C_star = block_diag(*Cs)
    W = np.diag(np.concatenate(ws))
    WA_pinv = np.linalg.pinv(W @ A, rcond=1e-10)
    X = WA_pinv @ W @ C_star @ W.T @ WA_pinv.T
    X = 0.5 * (X + X.T)
    lam, V = np.linalg.eigh(X)
    held = lam > 1e-12 * max(float(lam.max(initial=0.0)), 1e-300)
    Kr = (V[:, held] / lam[held]) @ V[:, held].T + k_free * V[:, ~held] @ V[:, ~held].T
    N_d = N[driven]
    if np.linalg.matrix_rank(N_d) < N.shape[1]:
        raise ValueError(
            f"joints: {driven} do not hold every motion of the closed chain (it moves with them "
            "fixed): no stiffness on them can give a finite compliance"
        )
    P = np.linalg.pinv(N_d)
    K_j = P.T @ Kr @ P
    C_real = A @ np.linalg.solve(Kr, A.T)
    residual = float(np.linalg.norm(W @ (C_star - C_real) @ W.T))
    scale = float(np.linalg.norm(W @ C_star @ W.T))
    return Design(
        K_j=0.5 * (K_j + K_j.T),
        C_real=0.5 * (C_real + C_real.T),
        C_desired=C_star,
        residual=residual,
        exact=residual <= 1e-9 * scale,
        free_motions=int(np.sum(~held)),
        joints=driven,
    )
