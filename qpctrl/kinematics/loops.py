"""The loop's two chains, closed configurations, and random closed samples (000 §3.2).

Configurations are sampled at random inside the joint limits and the grasp is re-taken at each one
(``robot.grasp(q)``), so every sample is a closed configuration of some grasp: the "random
configurations" of 000 §3.2.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from qpctrl.errors import ClosureError
from qpctrl.models import Robot

from .chain import ClosedChain
from .partition import Partition


@dataclass(frozen=True)
class LoopChains:
    """The joints (q indices) of the loop's two serial chains: ``a`` from the trunk to loop frame A
    (the right arm of the NAO, the chain of eq. 4), ``b`` to loop frame B (the left arm, eq. 5),
    ``common`` the joints that move both (a trunk: TALOS's torso; none on the NAO), and ``other``
    the joints that move neither (a head)."""

    a: tuple[int, ...]
    b: tuple[int, ...]
    common: tuple[int, ...]
    other: tuple[int, ...] = ()


def frame_chains(model: pin.Model, fa: int, fb: int, nq: int) -> LoopChains:
    """The joints (q indices) of the chains to frames ``fa`` and ``fb`` (ids of ``model``), from
    pinocchio's supports of their parent joints: each frame's own, the common ones, the others."""

    def support(fid: int) -> set[int]:
        joint = model.frames[fid].parentJoint
        return {int(model.joints[j].idx_q) for j in model.supports[joint] if j > 0}

    sa, sb = support(fa), support(fb)
    other = set(range(nq)) - sa - sb
    return LoopChains(
        tuple(sorted(sa - sb)), tuple(sorted(sb - sa)), tuple(sorted(sa & sb)), tuple(sorted(other))
    )


def loop_chains(robot: Robot) -> LoopChains:
    """The two chains of ``robot.loop`` from pinocchio's supports of the loop frames' parent joints."""
    fa, fb = (robot.frame_id(n) for n in robot.loop_frames)
    return frame_chains(robot.model, fa, fb, robot.nq)


def chain_joints(model: pin.Model, own: Sequence[int]) -> list[int]:
    """The joint ids of ``model`` whose q index is in ``own``, in the model's order."""
    return [j for j in range(1, model.njoints) if model.joints[j].idx_q in own]


def chain_length(model: pin.Model, data: pin.Data, own: Sequence[int], fid: int) -> float:
    """m: the chain ``own`` (q indices) summed joint origin to joint origin and on to frame ``fid``,
    at the placements ``data`` holds (after framesForwardKinematics)."""
    points = [data.oMi[j].translation for j in chain_joints(model, own)]
    points.append(data.oMf[fid].translation)
    return sum(float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(points))


def reach(robot: Robot, q: np.ndarray | None = None) -> float:
    """m: the length of the loop's chain to frame B, summed joint origin to joint origin and on to
    the frame, at ``q`` (default: the grasp posture): the length that turns a joint-space quantity
    (rad) into a closure error (m); the NAO's is 0.22 m, TALOS's arm 0.78 m, Baxter's 1.41 m. B's
    chain, as its frame is the robot's own (A's is the grasp frame the loop adds, as far again as
    the object is wide); A's where B has no joint of its own."""
    if q is None:  # (the grasp posture's: computed once per robot)
        return robot.memo(("reach",), lambda: reach(robot, robot.q_grasp))
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    chains = loop_chains(robot)
    lengths = [
        chain_length(model, data, own, robot.frame_id(frame))
        for frame, own in zip(robot.loop_frames, (chains.a, chains.b), strict=True)
    ]
    return max(lengths[1] if lengths[1] > 0 else lengths[0], 1e-3)


def closed_configuration(
    robot: Robot, q: np.ndarray, tol: float = 1e-9
) -> tuple[Robot, np.ndarray]:
    """``(robot, q)`` if the loop closes at ``q`` (‖log₆(ᴮM_A)‖ ≤ ``tol``), else the robot with the
    grasp re-taken at q and its ``q_grasp`` (for the passive-grasp model the grasp joints are then 0).

    The screws of the arms do not depend on the grasp, but those of passive grasp joints do, so every
    screw computation is made on a closed configuration.
    """
    qv = robot.check_configuration(q)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, qv)
    fa, fb = (robot.frame_id(n) for n in robot.loop_frames)
    err = float(np.linalg.norm(pin.log6(data.oMf[fb].actInv(data.oMf[fa])).vector))
    if err <= tol:
        return robot, qv
    held = robot.grasp(qv)
    return held, held.q_grasp.copy()


def closed_samples(
    robot: Robot, samples: int, seed: int = 0, margin: float = 0.05
) -> list[ClosedChain]:
    """``samples`` closed chains at random configurations (each with its grasp re-taken there)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples: expected an integer ≥ 1, got {samples!r}")
    rng = np.random.default_rng(seed)
    chains = []
    for _ in range(samples):
        q = robot.random_configuration(rng, margin)
        held = robot.grasp(q)
        chain = ClosedChain(held)
        chain.update(held.q_grasp)
        chains.append(chain)
    return chains


def closed_state_near(
    robot: Robot,
    rng: np.random.Generator,
    fixed: Sequence[int],
    spread: float = 0.05,
    fixed_spread: float = 0.02,
    attempts: int = 1000,
) -> tuple[np.ndarray, np.ndarray]:
    """A random closed state of ``robot`` near its grasp (its grasp kept, unlike
    :func:`closed_samples`): q = q_grasp + N(0, ``spread``) on every joint (``fixed_spread`` on
    ``fixed``, q indices), closed by the Newton projection of the other joints (a draw it cannot
    close is drawn again, at most ``attempts`` times: else ClosureError); q̇ = N z with N an
    orthonormal basis of J_c's null space and z ~ N(0, I) (a closed-loop velocity)."""
    from scipy.linalg import null_space  # 0.3 s to import: on first use, not at `import qpctrl`

    fix = [int(i) for i in fixed]
    chain = ClosedChain(robot, Partition.from_names(robot, [i + 1 for i in fix]))
    for _ in range(attempts):
        q = robot.q_grasp + rng.normal(0.0, spread, robot.nq)
        q[fix] = robot.q_grasp[fix] + rng.normal(0.0, fixed_spread, len(fix))
        try:
            q = chain.close(q)
        except ClosureError:
            continue
        chain.update(q)
        N = null_space(chain.J_c)
        return q, N @ rng.normal(size=N.shape[1])
    raise ClosureError(
        f"no closed state near the grasp of {robot.name!r} in {attempts} draws", "unreachable", 0.0
    )


def well_conditioned_scheme(chain: ClosedChain, joints: Sequence[int] | None = None) -> list[int]:
    """As many of ``joints`` (q indices; default the non-passive ones) as the chain's mobility,
    the best conditioned at the chain's last update: the first pivots of a column-pivoted QR of
    the closure's null space restricted to them (sorted). A scheme to actuate, or to draw random
    closed states on."""
    from scipy.linalg import null_space, qr  # 0.3 s to import: on first use, not at `import qpctrl`

    robot = chain.robot
    driven = ([i for i, n in enumerate(robot.joint_names) if n not in robot.passive]
              if joints is None else [int(j) for j in joints])  # fmt: skip
    N = null_space(np.array(chain.J_c))
    _, _, order = qr(N[driven].T, pivoting=True)
    return sorted(driven[i] for i in order[: N.shape[1]])
