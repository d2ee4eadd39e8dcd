"""A catalogue of dual-arm robots from example-robot-data, each ready to hold an object.

``qpctrl.load("romeo")`` (and ``model = "romeo"`` in a scenario) gives the robot with its loop
frames, its arm joints (every other joint locked at its default posture) and a grasp found once by
the grasp finder (:func:`qpctrl.kinematics.grasp.find_grasp`: the two frames facing each other, the
object in front, away from the limits and the singularities) and stored in ``catalogue.toml``
beside this module. Romeo's and iCub's loop frames are wrist frames whose offset from the wrist
points along the forearm, so their approach axes are given (``Entry.approach``), chosen among
each frame's ±x, ±y, ±z by the grasp finder's score, the same axis on both sides; and no start of
the finder reached a side-to-side grasp (``direction="across"``) within their joint limits at the
default centres, so theirs hold the object along a direction the finder chose (``"free"``).
``qpctrl robots`` lists them; ``qpctrl robots --find-grasps`` finds the
grasps again and rewrites that file (for maintainers: the stored values are what every run uses).

The robots need example-robot-data (``pip install -c constraints.txt .[robots]``; ``make setup``
installs it). The two-Panda cell is composed here from its Panda: two copies of the URDF, their
names prefixed ``left_`` and ``right_``, on one base 0.6 m apart, both facing +x.
"""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import pinocchio as pin

from qpctrl.errors import ModelError

from .loading import from_urdf, resolve_path
from .robot import Robot

#: the stored grasps (``qpctrl robots --find-grasps`` writes it)
GRASPS = Path(__file__).with_name("catalogue.toml")
PANDA = "package://example-robot-data/robots/panda_description/urdf/panda.urdf"
#: m: the two Pandas' bases apart (along y), both facing +x
PANDA_SPACING = 0.6


@dataclass(frozen=True)
class Entry:
    """A catalogue robot: where its model comes from, its loop frames and its arm joints."""

    name: str
    description: str
    source: str  #: the URDF (package://...), or what composes the model
    loop: tuple[str, str]
    joints: tuple[str, ...]
    width: float  #: m: the object's size the stored grasp holds
    compose: Callable[[], pin.Model] | None = None
    #: the composed model's URDF text (its meshes drawn by the UI), with ``compose``
    urdf_text: Callable[[], str] | None = None
    #: the loop frames' approach axes (None: the grasp finder's default, the way the hand points)
    approach: tuple[str, str] | None = None
    #: the object's direction from A to B the grasp finder asks ("across": side to side)
    direction: str = "across"

    def model_source(self) -> str | pin.Model:
        """The URDF's path, or the composed model."""
        return self.compose() if self.compose is not None else self.source


def _arm(prefix: str, names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{prefix}{n}" for n in names)


@cache
def two_pandas() -> pin.Model:
    """Two Pandas on one base: the Panda URDF twice, every link and joint name prefixed
    ``left_`` / ``right_``, their bases at y = ±PANDA_SPACING/2 (the left one at +y)."""
    return pin.buildModelFromXML(two_pandas_urdf())


@cache
def two_pandas_urdf() -> str:
    """:func:`two_pandas`'s URDF text (its meshes the Panda's ``package://`` files: the UI draws
    them)."""
    path = resolve_path(PANDA, "urdf")
    robot = ET.Element("robot", name="two_pandas")
    ET.SubElement(robot, "link", name="world")
    for prefix, y in (("left_", PANDA_SPACING / 2), ("right_", -PANDA_SPACING / 2)):
        tree = ET.parse(path).getroot()
        for el in tree:
            if el.tag in ("link", "joint") and "name" in el.attrib:
                el.attrib["name"] = prefix + el.attrib["name"]
            for sub in el:
                if sub.tag in ("parent", "child") and "link" in sub.attrib:
                    sub.attrib["link"] = prefix + sub.attrib["link"]
                if sub.tag == "mimic" and "joint" in sub.attrib:
                    sub.attrib["joint"] = prefix + sub.attrib["joint"]
            if el.tag in ("link", "joint"):
                robot.append(el)
        mount = ET.SubElement(robot, "joint", name=f"{prefix}mount", type="fixed")
        ET.SubElement(mount, "parent", link="world")
        ET.SubElement(mount, "child", link=f"{prefix}panda_link0")
        ET.SubElement(mount, "origin", xyz=f"0 {y} 0", rpy="0 0 0")
    return ET.tostring(robot, encoding="unicode")


_PANDA_ARM = tuple(f"panda_joint{i}" for i in range(1, 8))
_ICUB_ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_prosup",
             "wrist_pitch", "wrist_yaw")  # fmt: skip
_ROMEO_ARM = ("ShoulderPitch", "ShoulderYaw", "ElbowRoll", "ElbowYaw", "WristRoll", "WristYaw",
              "WristPitch")  # fmt: skip
_BAXTER_ARM = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
_PR2_ARM = ("shoulder_pan_joint", "shoulder_lift_joint", "upper_arm_roll_joint", "elbow_flex_joint",
            "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")  # fmt: skip

_ENTRIES = (
        Entry("talos", "PAL's TALOS: its two 7-DOF arms, the torso locked",
              "package://talos_data/robots/talos_reduced.urdf",
              ("gripper_left_base_link", "gripper_right_base_link"),
              tuple(f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)), 0.28),
        Entry("romeo", "SoftBank's Romeo: its two 7-DOF arms, legs, trunk and head locked",
              "package://example-robot-data/robots/romeo_description/urdf/romeo_small.urdf",
              ("l_wrist", "r_wrist"), _arm("L", _ROMEO_ARM) + _arm("R", _ROMEO_ARM), 0.2,
              approach=("z", "z"), direction="free"),
        Entry("baxter", "Rethink's Baxter: its two 7-DOF arms, head and grippers locked",
              "package://example-robot-data/robots/baxter_description/urdf/baxter.urdf",
              ("left_gripper", "right_gripper"),
              _arm("left_", _BAXTER_ARM) + _arm("right_", _BAXTER_ARM), 0.25),
        Entry("icub", "IIT's iCub: its two 7-DOF arms, legs, torso and head locked",
              "package://example-robot-data/robots/icub_description/robots/icub_reduced.urdf",
              ("l_hand", "r_hand"), _arm("l_", _ICUB_ARM) + _arm("r_", _ICUB_ARM), 0.1,
              approach=("-x", "-x"), direction="free"),
        Entry("pr2", "Willow Garage's PR2: its two 7-DOF arms (forearm and wrist rolls "
              "continuous), base, torso lift, head and grippers locked",
              "package://pr2_description/urdf/pr2.urdf",
              ("l_gripper_tool_frame", "r_gripper_tool_frame"),
              _arm("l_", _PR2_ARM) + _arm("r_", _PR2_ARM), 0.2),
        Entry("two_pandas", "two Franka Pandas 0.6 m apart on one base (the Panda of "
              "example-robot-data, composed), fingers locked", PANDA + " ×2",
              ("left_panda_hand_tcp", "right_panda_hand_tcp"),
              _arm("left_", _PANDA_ARM) + _arm("right_", _PANDA_ARM), 0.2, two_pandas,
              urdf_text=two_pandas_urdf),
)  # fmt: skip
#: the catalogue by robot name
ENTRIES: dict[str, Entry] = {e.name: e for e in _ENTRIES}


def names() -> list[str]:
    """The catalogue's robot names."""
    return sorted(ENTRIES)


def stored_grasps() -> dict[str, Any]:
    """The stored grasps by robot name (``catalogue.toml``): each ``q`` by joint name and what
    the grasp finder reported."""
    if not GRASPS.exists():
        return {}
    return tomllib.loads(GRASPS.read_text())


def load_catalogue(name: str, **kwargs: Any) -> Robot:
    """The catalogue robot ``name`` closed at its stored grasp (``q_grasp=`` by name or vector
    takes another, as :func:`~qpctrl.models.from_urdf` takes it). ModelError naming what is
    missing: example-robot-data, or a stored grasp."""
    entry = ENTRIES[name]
    unknown = sorted(set(kwargs) - {"q_grasp"})
    if unknown:
        raise ModelError(f"model: {name!r} takes q_grasp= only, got {', '.join(unknown)}")
    q = kwargs.get("q_grasp")
    if q is None:
        stored = stored_grasps().get(name)
        if stored is None:
            raise ModelError(
                f"model: {name!r} has no stored grasp in {GRASPS.name} (qpctrl robots "
                "--find-grasps finds and stores them)"
            )
        q = {str(k): float(v) for k, v in stored["q"].items()}
    try:
        source = entry.model_source()
    except ModelError as exc:
        raise ModelError(
            f"model: {name!r} needs example-robot-data (pip install -c constraints.txt '.[robots]'"
            f"): {exc}"
        ) from None
    return from_urdf(source, loop=entry.loop, joints=list(entry.joints), q_grasp=q, name=name)


def open_catalogue(name: str) -> Robot:
    """The catalogue robot before its grasp (its loop frames as contacts), for the grasp finder."""
    entry = ENTRIES[name]
    return from_urdf(
        entry.model_source(), contacts=entry.loop, joints=list(entry.joints), name=name
    )


def grasps_text(found: dict[str, Any]) -> str:
    """``catalogue.toml``'s text from the grasp finder's results (name -> Grasp, or a grasp as
    :func:`stored_grasps` reads it back)."""
    lines = [
        "# The catalogue robots' grasps, found by qpctrl's grasp finder (qpctrl robots",
        "# --find-grasps writes this file): q by joint name (rad), and what the finder reported.",
    ]
    for name in sorted(found):
        g = found[name]
        if not isinstance(g, dict):
            g = {"width": g.width, "score": g.score, "margin": g.margin,
                 "margin_joint": g.margin_joint, "centre": g.centre, "q": g.values}  # fmt: skip
        lines += ["", f"[{name}]", f"width = {float(g['width'])!r}",
                  f"score = {float(g['score'])!r}", f"margin = {float(g['margin'])!r}",
                  f"margin_joint = \"{g['margin_joint']}\"",
                  f"centre = [{', '.join(repr(float(x)) for x in g['centre'])}]", f"[{name}.q]"]  # fmt: skip
        lines += [f'"{k}" = {float(v)!r}' for k, v in g["q"].items()]
    return "\n".join(lines) + "\n"
