"""The planar 5+5-DOF dual arm of 002 (§4, Table 1), placed in the x-y plane of 3-D space.

Each arm has five revolute joints about z; links are 0.2 m long, 0.5 kg, with the centre of mass at
0.1 m along the link and 0.0015 kg·m² about z (the paper's one moment of inertia; we use it also about
the link's normal y, and 1e-6 kg·m² about the link's own axis x). The bases are ``base_distance``
apart on the x axis (0.4 m by default; the paper does not state it). Arm 1 is joints 1-5 (``q1_1`` ..),
arm 2 joints 6-10; the tips are frames ``tip_1`` and ``tip_2``; the grasp is taken at 002's initial
posture, arm 1 (90, 30, −30, −30, −30)° and arm 2 (90, −30, 30, 30, 30)° (the OCR lists a sixth angle
for arm 1, which we drop).
"""

from __future__ import annotations

import math

import numpy as np

from qpctrl.checks import Range

from .mdh import FIXED, REVOLUTE, LinkInertia, MDHRow, MDHTable, build_model, mdh_from_transform
from .robot import GRASP_FRAME, Robot

#: the distance between the two bases: more than 0 (the arms apart), at most twice their reach
BASE_DISTANCE = Range(0.0, 2.0, low_open=True, unit="m")

LINK_LENGTH = 0.2
LINK_MASS = 0.5
LINK_COM = 0.1
LINK_INERTIA = 0.0015
INITIAL_POSTURE_DEG = ((90.0, 30.0, -30.0, -30.0, -30.0), (90.0, -30.0, 30.0, 30.0, 30.0))


def planar_table(base_distance: float = 0.4) -> MDHTable:
    """The two open planar arms and their tip frames."""
    base_distance = BASE_DISTANCE.check(base_distance, "base_distance")
    inertia = LinkInertia(
        mass=LINK_MASS,
        com=(LINK_COM, 0.0, 0.0),
        inertia=((1e-6, 0.0, 0.0), (0.0, LINK_INERTIA, 0.0), (0.0, 0.0, LINK_INERTIA)),
    )
    rows: list[MDHRow] = []
    for arm, x0 in ((1, -base_distance / 2), (2, base_distance / 2)):
        first = 1 + 5 * (arm - 1)
        for k in range(5):
            rows.append(
                MDHRow(
                    j=first + k,
                    name=f"q{arm}_{k + 1}",
                    antecedent=0 if k == 0 else first + k - 1,
                    sigma=REVOLUTE,
                    d=x0 if k == 0 else LINK_LENGTH,
                    lower=-math.pi,
                    upper=math.pi,
                    velocity=3.0,
                    effort=20.0,
                    inertia=inertia,
                    link=f"link{arm}_{k + 1}",
                )
            )
        rows.append(
            MDHRow(j=20 + arm, name=f"tip_{arm}", antecedent=first + 4, sigma=FIXED, d=LINK_LENGTH)
        )
    return MDHTable(name="planar_5_5", rows=tuple(rows), base="world")


def planar_5_5(q_grasp: np.ndarray | None = None, base_distance: float = 0.4) -> Robot:
    """``planar_5_5``: the grasp frame on arm 1's last link coincides with ``tip_2`` at ``q_grasp``."""
    base = planar_table(base_distance)
    if q_grasp is None:
        q = np.radians(np.concatenate(INITIAL_POSTURE_DEG))
    else:
        q = np.asarray(q_grasp, dtype=float)
    frames = base.forward(q)
    g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(frames["q1_5"], frames["tip_2"]))
    grasp = MDHRow(
        j=11, name=GRASP_FRAME, antecedent=5, sigma=FIXED, gamma=g, b=b, alpha=a, d=d, theta=t, r=r
    )
    table = base.with_rows([grasp], loops=[(GRASP_FRAME, "tip_2")])
    return Robot(
        name="planar_5_5",
        model=build_model(table),
        loop=(GRASP_FRAME, "tip_2"),
        contacts=("tip_1", "tip_2"),
        q_grasp=q.copy(),
        table=table,
        loop_rows=(0, 1, 5),
        regrasp=lambda qq: planar_5_5(qq, base_distance),
    )
