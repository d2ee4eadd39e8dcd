"""The kinematic tree in depth-first order, as pinocchio's CRBA needs it.

pinocchio's CRBA (and what rests on it: ``constraintDynamics``' Cholesky) fills the mass matrix by
blocks ``[idx_v, idx_v + nvSubtree)``: it assumes each joint's subtree holds consecutive velocity
indices, i.e. joints numbered depth first. Models whose joints follow an MDH table need not be:
``nao_t14_passive_grasp`` numbers RGrasp 11 though its parent is RWristYaw 5, so the right arm's
subtree is {1..5, 11}. With a mass on that link (the held object), CRBA's matrix is not RNEA's
(8.9e-3 kg·m² apart on RGrasp's column), while RNEA, the kinematics and the energies, which only
need parents numbered before children, are right. :func:`depth_first` renumbers a copy of the
model depth first (same joints, frames, inertias and limits), which the dynamics then works in.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def depth_first_order(model: pin.Model) -> list[int]:
    """The model's joint ids (1 … njoints − 1) in depth-first pre-order, children by id."""
    order: list[int] = []
    stack = sorted((int(c) for c in model.children[0]), reverse=True)
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(sorted((int(c) for c in model.children[j]), reverse=True))
    return order


def depth_first(model: pin.Model) -> tuple[pin.Model, np.ndarray]:
    """(a copy of ``model`` numbered depth first, ``tree``): ``tree[k]`` is the configuration index
    (in ``model``) of the new model's k-th coordinate, so ``q_new = q[tree]``. The copy is the
    model itself (``tree`` the identity) when it already is depth first. One-DOF joints only."""
    order = depth_first_order(model)
    if order == list(range(1, model.njoints)):
        return pin.Model(model), np.arange(model.nq)
    new = pin.Model()
    new.name = model.name
    new.gravity = model.gravity
    joint_of = {0: 0}
    for j in order:
        i = int(model.idx_qs[j])
        k = slice(i, i + 1)
        joint_of[j] = new.addJoint(
            joint_of[int(model.parents[j])],
            model.joints[j],
            model.jointPlacements[j],
            str(model.names[j]),
            model.effortLimit[k],
            model.velocityLimit[k],
            model.lowerPositionLimit[k],
            model.upperPositionLimit[k],
            model.friction[k],
            model.damping[k],
        )
        new.appendBodyToJoint(joint_of[j], model.inertias[j], pin.SE3.Identity())
    tree = np.array([int(model.idx_qs[j]) for j in order], dtype=np.intp)
    new.armature = np.asarray(model.armature)[tree]
    new.rotorInertia = np.asarray(model.rotorInertia)[tree]
    new.rotorGearRatio = np.asarray(model.rotorGearRatio)[tree]
    frame_of = {0: 0}
    for f in range(1, model.nframes):
        frame = model.frames[f]
        frame_of[f] = new.addFrame(
            pin.Frame(
                str(frame.name),
                joint_of[int(frame.parentJoint)],
                frame_of.get(int(frame.parentFrame), 0),
                frame.placement,
                frame.type,
                frame.inertia,
            ),
            False,  # the joints' inertias already hold the frames'
        )
    return new, tree
