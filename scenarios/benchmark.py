"""The benchmark task of the controller issue, used as is by every solver and peer so figures compare.

``nao_t14`` starts at ShoulderPitch 0.3 rad on both arms, LShoulderRoll 0.2, RShoulderRoll −0.2,
LElbowYaw −1.0, RElbowYaw 1.0, LElbowRoll −0.8, RElbowRoll 0.8, WristYaw 0 (``GRASP_POSTURE``); the
grippers hold one object rigidly (hard closure at the start); the object point is the midpoint of the
grippers at the start, rigidly attached to the hands; it moves 3 cm towards (0, 1, 1)/√2 and back, over
and over, each move a 1 s min-jerk reference followed by a 1.5 s hold; dt = 0.01 s; joint position and
velocity limits on; 2500 steps.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from qpctrl.models import GRASP_POSTURE, Robot, load
from qpctrl.tasks.trajectory import Segment, Trajectory

DT = 0.01
STEPS = 2500
AMPLITUDE = 0.03
DIRECTION = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
MOVE = 1.0
HOLD = 1.5
SETTLE_STEPS = 93  #: within this many steps of each move's start the object is within TOLERANCE
TOLERANCE = 1e-4  #: m
CLOSURE_POSITION_TOL = 1e-6  #: m (0.001 mm)
CLOSURE_ROTATION_TOL = 1e-5  #: rad (0.01 mrad)


def robot() -> Robot:
    """``nao_t14`` grasping at the benchmark's start posture."""
    return load("nao_t14")


def start_configuration(robot: Robot) -> np.ndarray:
    return robot.configuration(GRASP_POSTURE)


def object_point(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Midpoint of the two grippers at q (the object point at the start)."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = robot.contacts or ("r_gripper", "l_gripper")
    return 0.5 * (data.oMf[robot.frame_id(a)].translation + data.oMf[robot.frame_id(b)].translation)


def reference(p0: np.ndarray, steps: int = STEPS, dt: float = DT) -> Trajectory:
    """Out and back moves of AMPLITUDE along DIRECTION, each MOVE s min-jerk then HOLD s, covering
    ``steps`` × ``dt``."""
    p1 = p0 + AMPLITUDE * DIRECTION
    period = 2 * (MOVE + HOLD)
    count = int(np.ceil(steps * dt / period)) + 1
    segments = []
    for _ in range(count):
        segments.append(Segment(p0.copy(), p1.copy(), MOVE, HOLD))
        segments.append(Segment(p1.copy(), p0.copy(), MOVE, HOLD))
    return Trajectory(segments)
