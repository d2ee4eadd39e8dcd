"""docs/figures/catalogue_grasps.png: each catalogue robot at its stored grasp (qpctrl robots).

Each arm drawn joint origin to joint origin to its loop frame (pinocchio's placements at the
stored q), the object as the segment between the two loop frames, the base's axes at the origin.
Run: .venv/bin/python docs/scripts/catalogue_grasps.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from qpctrl.kinematics.loops import loop_chains
from qpctrl.models import CATALOGUE, load
from qpctrl.models import catalogue as cat

OUT = Path(__file__).resolve().parents[1] / "figures" / "catalogue_grasps.png"


def main() -> None:
    names = sorted(CATALOGUE)
    fig = plt.figure(figsize=(15, 3.6))
    for k, name in enumerate(names):
        robot = load(name)
        open_robot = cat.open_catalogue(name)
        model, data = open_robot.model, open_robot.model.createData()
        pin.framesForwardKinematics(model, data, robot.q_grasp)
        chains = loop_chains(robot)
        ax = fig.add_subplot(1, len(names), k + 1, projection="3d")
        ends = []
        for frame, own, colour in zip(CATALOGUE[name].loop, (chains.a, chains.b),
                                      ("tab:red", "tab:blue"), strict=True):  # fmt: skip
            joints = [j for j in range(1, model.njoints) if model.joints[j].idx_q in own]
            pts = np.array([data.oMi[j].translation for j in joints]
                           + [data.oMf[model.getFrameId(frame)].translation])  # fmt: skip
            ax.plot(*pts.T, "-o", color=colour, ms=3, lw=2)
            ends.append(pts[-1])
        obj = np.array(ends)
        ax.plot(*obj.T, "-", color="tab:green", lw=6, alpha=0.7)
        every = np.vstack([obj, [[0.0, 0.0, 0.0]]])
        centre, span = every.mean(axis=0), max(np.ptp(every, axis=0).max(), 0.3)
        for i, c in enumerate(("r", "g", "b")):
            ax.plot(*np.stack([np.zeros(3), 0.1 * span * np.eye(3)[i]]).T, color=c, lw=1)
        ax.set_xlim(centre[0] - span, centre[0] + span)
        ax.set_ylim(centre[1] - span, centre[1] + span)
        ax.set_zlim(centre[2] - span, centre[2] + span)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=20, azim=-60)
        stored = cat.stored_grasps()[name]
        ax.set_title(f"{name}: width {stored['width']:.2f} m\nscore {stored['score']:.3f}",
                     fontsize=9)  # fmt: skip
        ax.tick_params(labelsize=6)
    fig.suptitle("The catalogue robots at their stored grasps (the arms joint to joint, the "
                 "object green)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
