"""Which joints of the closed chain are actuated, passive and cut (eq. 8 of 000)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from qpctrl.models import Robot


@dataclass(frozen=True)
class Partition:
    """Indices (in q) of the actuated, passive and cut joints (eq. 8 of 000).

    Every joint is in exactly one group. |passive| + |cut| must equal the number of loop equations
    (6 for a spatial loop) so that G_p and G_c are square.
    """

    actuated: tuple[int, ...]
    passive: tuple[int, ...]
    cut: tuple[int, ...] = ()

    @classmethod
    def from_names(
        cls, robot: Robot, actuated: Sequence[str | int], cut: Sequence[str | int] = ()
    ) -> Partition:
        """The partition with the given actuated and cut joints (by name, or 1-based number as in
        the papers, ``7`` or ``"q7"``: :meth:`Robot.joint_index`); every other joint is passive."""
        a = tuple(robot.joint_index(k, "actuated") for k in actuated)
        c = tuple(robot.joint_index(k, "cut") for k in cut)
        p = tuple(i for i in range(robot.nq) if i not in a and i not in c)
        return cls(a, p, c).checked(robot)

    def checked(self, robot: Robot) -> Partition:
        """This partition, checked on ``robot``: every joint in exactly one group, |passive| + |cut| the loop's equations (ValueError naming what is wrong)."""
        groups = {"actuated": self.actuated, "passive": self.passive, "cut": self.cut}
        everything = [i for g in groups.values() for i in g]
        if sorted(everything) != list(range(robot.nq)):
            dup = sorted({i for i in everything if everything.count(i) > 1})
            missing = sorted(set(range(robot.nq)) - set(everything))
            raise ValueError(
                f"partition: every joint of {robot.name!r} must be in exactly one of actuated/passive/cut; "
                f"repeated {[robot.joint_names[i] for i in dup if 0 <= i < robot.nq]}, "
                f"missing {[robot.joint_names[i] for i in missing]}, out of range {[i for i in everything if not 0 <= i < robot.nq]}"
            )
        m = len(robot.loop_rows)
        if len(self.passive) + len(self.cut) != m:
            raise ValueError(
                f"partition: |passive| + |cut| must equal the {m} loop equations of {robot.name!r}, "
                f"got {len(self.passive)} + {len(self.cut)} (actuated: {len(self.actuated)})"
            )
        return self

    def names(self, robot: Robot) -> dict[str, list[str]]:
        """The joint names of each group (actuated, passive, cut)."""
        n = robot.joint_names
        return {
            "actuated": [n[i] for i in self.actuated],
            "passive": [n[i] for i in self.passive],
            "cut": [n[i] for i in self.cut],
        }
