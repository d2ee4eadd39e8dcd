"""URDF export: the exported file, read back by pinocchio, placo and yourdfpy (viser), has the
model's forward kinematics, limits and inertias; unsupported joints are refused by name."""

from __future__ import annotations

import re
import socket
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.errors import ModelError
from qpctrl.models import Robot, from_urdf, load

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*Scene.dump.*:DeprecationWarning"  # trimesh, called by yourdfpy
)

MODELS = ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"]
N_CONFIGS = 20
TOL = 1e-9  # m and rad, against the independent loaders


@dataclass(frozen=True)
class Exported:
    robot: Robot
    path: Path
    text: str


@pytest.fixture(scope="module", params=MODELS)
def exported(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Exported:
    robot = load(request.param)
    path = tmp_path_factory.mktemp("urdf") / f"{request.param}.urdf"
    text = robot.to_urdf(path)
    return Exported(robot, path, text)


def _configs(robot: Robot, seed: int = 7) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [robot.random_configuration(rng) for _ in range(N_CONFIGS)]


def _named_frames(model: Any) -> list[tuple[str, bool]]:
    """(name, is_joint) of every frame of ours except the universe: joints, bodies, OP_FRAMEs."""
    kinds = (pin.FrameType.JOINT, pin.FrameType.BODY, pin.FrameType.OP_FRAME)
    return [
        (str(f.name), f.type == pin.FrameType.JOINT)
        for i, f in enumerate(model.frames)
        if i > 0 and f.type in kinds
    ]


def _world_frames(model: Any, q: np.ndarray) -> dict[tuple[str, bool], np.ndarray]:
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return {
        (str(f.name), f.type == pin.FrameType.JOINT): np.array(data.oMf[i].homogeneous)
        for i, f in enumerate(model.frames)
    }


def _assert_close(name: str, T_ref: np.ndarray, T: np.ndarray, tol: float) -> None:
    dp = float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
    dr = float(np.linalg.norm(pin.log3(T_ref[:3, :3].T @ T[:3, :3])))
    assert dp <= tol, f"frame {name!r}: translation differs by {dp:.3e} m"
    assert dr <= tol, f"frame {name!r}: rotation differs by {dr:.3e} rad"


def _reordered(robot: Robot, model: Any, q: np.ndarray) -> np.ndarray:
    """``q`` (in ``robot``'s joint order) as a configuration of ``model``, mapped by joint name."""
    out = pin.neutral(model)
    for name, value in zip(robot.joint_names, q, strict=True):
        out[model.joints[model.getJointId(name)].idx_q] = value
    return out


def _attr(element: ET.Element | None, key: str) -> str:
    assert element is not None
    value = element.get(key)
    assert value is not None, key
    return value


def _xyz(element: ET.Element | None) -> np.ndarray:
    return np.array([float(x) for x in _attr(element, "xyz").split()])


def _child(joint: ET.Element, tag: str) -> str:
    return _attr(joint.find(tag), "link")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- pinocchio -----------------------------------------------------------------------------------
def test_pinocchio_structure_limits_and_inertias(exported: Exported) -> None:
    model = exported.robot.model
    ref = pin.buildModelFromUrdf(str(exported.path))
    assert ref.nq == model.nq and ref.njoints == model.njoints
    assert sorted(str(n) for n in ref.names) == sorted(str(n) for n in model.names)
    for j in range(1, model.njoints):
        name = str(model.names[j])
        k = ref.getJointId(name)
        assert ref.joints[k].shortname() == model.joints[j].shortname(), name
        assert str(ref.names[ref.parents[k]]) == str(model.names[model.parents[j]]), name
        iq, kq = model.joints[j].idx_q, ref.joints[k].idx_q
        assert ref.lowerPositionLimit[kq] == model.lowerPositionLimit[iq], name
        assert ref.upperPositionLimit[kq] == model.upperPositionLimit[iq], name
        iv, kv = model.joints[j].idx_v, ref.joints[k].idx_v
        assert ref.velocityLimit[kv] == model.velocityLimit[iv], name
        assert ref.effortLimit[kv] == model.effortLimit[iv], name
        mine, theirs = model.inertias[j], ref.inertias[k]
        assert theirs.mass == pytest.approx(mine.mass, abs=2e-9), name
        if mine.mass > 0.0:
            np.testing.assert_allclose(theirs.lever, mine.lever, rtol=0, atol=1e-15, err_msg=name)
            np.testing.assert_allclose(
                theirs.inertia, mine.inertia, rtol=0, atol=1e-15, err_msg=name
            )
        np.testing.assert_array_equal(
            ref.jointPlacements[k].translation, model.jointPlacements[j].translation
        )


def test_pinocchio_forward_kinematics(exported: Exported) -> None:
    robot = exported.robot
    ref = pin.buildModelFromUrdf(str(exported.path))
    frames = _named_frames(robot.model)
    for name in ("r_gripper", "l_gripper", "grasp", "tip_1", "r_wrist"):
        if robot.model.existFrame(name):
            assert ref.existFrame(name), name
    for q in _configs(robot):
        mine = _world_frames(robot.model, q)
        theirs = _world_frames(ref, _reordered(robot, ref, q))
        for key in frames:
            # a joint stays a JOINT frame; bodies and OP_FRAMEs come back as BODY frames (links)
            assert key in theirs, f"frame {key[0]!r} missing from the reloaded model"
            _assert_close(key[0], mine[key], theirs[key], 1e-12)


# -- placo ---------------------------------------------------------------------------------------
def test_placo_forward_kinematics(exported: Exported) -> None:
    placo = pytest.importorskip("placo")
    robot = exported.robot
    wrapper = placo.RobotWrapper(str(exported.path), placo.Flags.ignore_collisions)
    assert sorted(str(n) for n in wrapper.joint_names()) == sorted(robot.joint_names)
    frames = {name for name, _ in _named_frames(robot.model)}
    for q in _configs(robot, seed=11):
        for name, value in zip(robot.joint_names, q, strict=True):
            wrapper.set_joint(name, float(value))
        wrapper.update_kinematics()
        mine = _world_frames(robot.model, q)
        for name in frames:
            key = (name, name in robot.joint_names)
            # placo names a frame by name only; a joint's frame and its child link coincide
            _assert_close(name, mine[key], np.asarray(wrapper.get_T_world_frame(name)), TOL)


# -- yourdfpy and viser --------------------------------------------------------------------------
def test_yourdfpy_forward_kinematics(exported: Exported) -> None:
    yourdfpy = pytest.importorskip("yourdfpy")
    robot = exported.robot
    urdf = yourdfpy.URDF.load(str(exported.path))
    root = str(urdf.base_link)
    assert root == str(robot.model.frames[robot.model.getFrameId(root)].name)
    assert sorted(urdf.actuated_joint_names) == sorted(robot.joint_names)
    child_of = {name: str(j.child) for name, j in urdf.joint_map.items()}
    for q in _configs(robot, seed=13):
        urdf.update_cfg({name: float(v) for name, v in zip(robot.joint_names, q, strict=True)})
        mine = _world_frames(robot.model, q)
        for name, is_joint in _named_frames(robot.model):
            link = child_of[name] if is_joint else name
            T = np.asarray(urdf.get_transform(frame_to=link, frame_from=root))
            _assert_close(name, mine[(name, is_joint)], T, TOL)


def test_viser_loads_the_urdf(exported: Exported) -> None:
    viser = pytest.importorskip("viser")
    from viser.extras import ViserUrdf

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        viser_urdf = ViserUrdf(server, urdf_or_path=exported.path, load_collision_meshes=True)
        # every <visual> element becomes a viser mesh named after it, under its link's node
        doc = ET.fromstring(exported.text)
        visuals = {
            str(v.get("name")): str(link.get("name"))
            for link in doc.findall("link")
            for v in link.findall("visual")
        }
        assert len(visuals) == exported.text.count("<visual") > 0
        shown = {
            str(m.name).rsplit("/", 1)[-1]: str(m.name)
            for m in viser_urdf._meshes
            if str(m.name).startswith("/visual/")
        }
        assert set(shown) == set(visuals)
        children = {str(c.get("link")) for c in doc.iter("child")}
        (root,) = {str(link.get("name")) for link in doc.findall("link")} - children
        for name, link in visuals.items():
            # viser hangs a link's meshes on the node of that link (the root's on the root)
            assert link == root or shown[name].split("/")[-2] == link, shown[name]
        # identical collision primitives may share a mesh, so only bound their number
        n_collision = sum(str(m.name).startswith("/collision/") for m in viser_urdf._meshes)
        assert 0 < n_collision <= exported.text.count("<collision")
        viser_urdf.update_cfg(exported.robot.random_configuration(np.random.default_rng(3)))
    finally:
        server.stop()


# -- the file itself -----------------------------------------------------------------------------
def test_geometry_and_inertial_blocks(exported: Exported) -> None:
    model = exported.robot.model
    doc = ET.fromstring(exported.text)
    links = {link.get("name"): link for link in doc.findall("link")}
    joints = {joint.get("name"): joint for joint in doc.findall("joint")}
    assert doc.get("name") == exported.robot.name
    for j in range(1, model.njoints):
        joint = joints[str(model.names[j])]
        assert joint.get("type") == "revolute"
        assert _attr(joint.find("axis"), "xyz") == "0.0 0.0 1.0"
        # the joint's child link is its pinocchio body
        body = model.frames[model.getFrameId(_child(joint, "child"))]
        assert body.type == pin.FrameType.BODY and body.parentJoint == j
        mass = float(_attr(links[body.name].find("inertial/mass"), "value"))
        assert mass == (model.inertias[j].mass if model.inertias[j].mass > 0 else 1e-9)
        if model.inertias[j].mass == 0:
            pattern = rf'<link name="{body.name}">\s*<inertial>\s*<!-- massless body'
            assert re.search(pattern, exported.text), body.name
    for f in model.frames:
        if f.type == pin.FrameType.OP_FRAME and f.parentJoint > 0:
            assert joints[f"{f.name}_joint"].get("type") == "fixed"
            assert _child(joints[f"{f.name}_joint"], "child") == f.name
            assert _child(joints[f"{f.name}_joint"], "parent") == _child(
                joints[str(model.names[f.parentJoint])], "child"
            )
            assert links[f.name].find("inertial") is None
    # one cylinder per non-zero segment from a link's origin to a child joint's origin, except to
    # the loop's cut frame; visual and collision cylinders are the same
    cut = f"{exported.robot.loop[0]}_joint" if exported.robot.loop else None
    n_segments = 0
    for link in links.values():
        ends = [
            _xyz(joint.find("origin"))
            for name, joint in joints.items()
            if _child(joint, "parent") == link.get("name") and name != cut
        ]
        ends = [e for e in ends if np.linalg.norm(e) > 1e-9]
        for tag in ("visual", "collision"):
            far = []
            for element in link.findall(tag):
                cyl = element.find("geometry/cylinder")
                if cyl is None:
                    continue
                assert float(cyl.get("radius", "nan")) == 0.012
                origin = element.find("origin")
                R = pin.rpy.rpyToMatrix(np.array([float(x) for x in _attr(origin, "rpy").split()]))
                half = R[:, 2] * float(cyl.get("length", "nan")) / 2.0
                mid = _xyz(origin)
                assert np.linalg.norm(mid - half) < 1e-12  # one end at the link origin
                far.append(mid + half)
            assert len(far) == len(ends), (link.get("name"), tag)
            for e in ends:  # the other end at each child joint origin, once
                assert min(np.linalg.norm(f - e) for f in far) < 1e-12, (link.get("name"), e)
        n_segments += len(ends)
    assert 2 * n_segments == exported.text.count("<cylinder") > 0


def test_radius_keyword_and_returned_text(tmp_path: Path) -> None:
    from qpctrl.models.urdf import to_urdf

    robot = load("planar_5_5")
    path = tmp_path / "planar.urdf"
    text = to_urdf(robot, path, radius=0.05)
    assert path.read_text(encoding="utf-8") == text
    assert 'radius="0.05"' in text and 'radius="0.07500000000000001"' in text  # spheres: 1.5 r
    assert 'radius="0.012"' not in text
    # only the radii differ from the default export
    radii = re.compile(r'radius="[^"]*"')
    assert radii.sub("", to_urdf(robot)) == radii.sub("", text)
    with pytest.raises(ValueError, match="radius"):
        to_urdf(robot, radius=0.0)


# -- round trip through qpctrl.models.from_urdf --------------------------------------------------
def test_from_urdf_round_trip_grasp(exported: Exported) -> None:
    robot = exported.robot
    assert robot.contacts is not None
    a, b = robot.contacts
    rng = np.random.default_rng(5)
    # open: the contacts are apart at its default posture (0, or mid-range where 0 is outside a
    # joint's limits: the NAO's elbow rolls)
    back = from_urdf(exported.path, contacts=(a, b))
    lo, hi = back.model.lowerPositionLimit, back.model.upperPositionLimit
    default = np.where((lo > 0) | (hi < 0), 0.5 * (lo + hi), 0.0)
    np.testing.assert_allclose(back.q_grasp, default)
    with pytest.raises(ModelError) as info:  # a loop that is open at the grasp posture
        from_urdf(exported.path, loop=(a, b))
    frames = _world_frames(back.model, default)
    d0 = float(np.linalg.norm(frames[(a, False)][:3, 3] - frames[(b, False)][:3, 3]))
    message = str(info.value)
    assert f"{d0:.4g} m" in message and " rad apart at its grasp posture" in message
    assert "Give q_grasp=" in message and "robot.grasp(q)" in message
    q = back.random_configuration(rng)
    held = from_urdf(exported.path, loop=(a, b), q_grasp=q)
    assert held.loop == ("grasp", b)
    frames = _world_frames(held.model, q)
    grasp = next(T for (n, _), T in frames.items() if n == "grasp")
    target = next(T for (n, _), T in frames.items() if n == b)
    _assert_close("grasp", target, grasp, 1e-12)
    # the reloaded robot's contacts are where the original's are, at the same joint values
    q_ours = np.array([q[back.joint_index(n)] for n in robot.joint_names])
    ours = _world_frames(robot.model, q_ours)
    for name in (a, b):
        T = next(T for (n, _), T in frames.items() if n == name)
        _assert_close(name, ours[(name, False)], T, 1e-12)
    # the grasp frame rides on A's body: its placement relative to A does not change with q
    q2 = held.random_configuration(rng)
    frames2 = _world_frames(held.model, q2)
    A1 = next(T for (n, _), T in frames.items() if n == a)
    A2 = next(T for (n, _), T in frames2.items() if n == a)
    G2 = next(T for (n, _), T in frames2.items() if n == "grasp")
    _assert_close("A^-1 grasp", np.linalg.inv(A1) @ grasp, np.linalg.inv(A2) @ G2, 1e-12)


def test_reexport_of_a_loaded_urdf_is_stable(exported: Exported, tmp_path: Path) -> None:
    back = from_urdf(exported.path)
    path = tmp_path / "again.urdf"
    back.to_urdf(path)
    again = pin.buildModelFromUrdf(str(path))
    names = {str(f.name) for f in back.model.frames}
    assert {str(f.name) for f in again.frames} == names
    for q in _configs(back, seed=17)[:5]:
        mine = _world_frames(back.model, q)
        theirs = _world_frames(again, _reordered(back, again, q))
        for key, T in mine.items():
            _assert_close(key[0], T, theirs[key], 1e-12)


# -- other joint types and errors ----------------------------------------------------------------
def _generic_robot() -> Robot:
    """A chain with every supported joint type, and a frame whose parent is another frame."""
    model = pin.Model()
    model.name = "generic"
    base = model.addFrame(pin.Frame("base", 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    rng = np.random.default_rng(1)
    joints = [
        pin.JointModelRX(),
        pin.JointModelRY(),
        pin.JointModelPX(),
        pin.JointModelPY(),
        pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])),
        pin.JointModelPrismaticUnaligned(np.array([0.3, -0.4, 1.2]) / 1.3),
        pin.JointModelRZ(),
        pin.JointModelPZ(),
    ]
    parent, parent_frame = 0, base
    for k, joint in enumerate(joints):
        placement = pin.SE3(pin.rpy.rpyToMatrix(rng.uniform(-3, 3, 3)), rng.uniform(-0.2, 0.2, 3))
        parent = model.addJoint(
            parent,
            joint,
            placement,
            f"j{k}",
            np.array([2.0 + k]),
            np.array([3.0 + k]),
            np.array([-1.0]),
            np.array([1.0]),
        )
        parent_frame = model.addJointFrame(parent, parent_frame)
        model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        parent_frame = model.addBodyFrame(f"b{k}", parent, pin.SE3.Identity(), parent_frame)
    # a frame on a frame: placements are relative to the parent joint
    p1 = pin.SE3(pin.rpy.rpyToMatrix(np.array([0.1, 0.2, 0.3])), np.array([0.1, 0.0, 0.0]))
    f1 = model.addFrame(pin.Frame("tool", parent, parent_frame, p1, pin.FrameType.OP_FRAME))
    p2 = p1 * pin.SE3(pin.rpy.rpyToMatrix(np.array([1.0, 0.0, 0.5])), np.array([0.0, 0.05, 0.0]))
    model.addFrame(pin.Frame("tool_tip", parent, f1, p2, pin.FrameType.OP_FRAME))
    model.damping[:] = 0.25
    return Robot(name="generic", model=model)


def test_every_supported_joint_type_round_trips(tmp_path: Path) -> None:
    robot = _generic_robot()
    path = tmp_path / "generic.urdf"
    text = robot.to_urdf(path)
    assert 'type="prismatic"' in text and 'xyz="0.0 0.6 0.8"' in text
    ref = pin.buildModelFromUrdf(str(path))
    np.testing.assert_array_equal(ref.damping, robot.model.damping)
    for j in range(1, robot.model.njoints):
        k = ref.getJointId(str(robot.model.names[j]))
        assert ref.inertias[k].mass == robot.model.inertias[j].mass
        assert ref.effortLimit[ref.joints[k].idx_v] == 2.0 + j - 1
    for q in _configs(robot):
        mine = _world_frames(robot.model, q)
        theirs = _world_frames(ref, _reordered(robot, ref, q))
        for key in _named_frames(robot.model):
            _assert_close(key[0], mine[key], theirs[key], 1e-12)


@pytest.mark.parametrize(
    ("joint", "kind"),
    [
        (pin.JointModelSphericalZYX(), "SphericalZYX"),
        (pin.JointModelTranslation(), "Translation"),
    ],
)
def test_unsupported_joint_is_named(joint: Any, kind: str) -> None:
    model = pin.Model()
    elbow = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "elbow")
    model.addJoint(elbow, joint, pin.SE3.Identity(), "odd_wrist")
    robot = Robot(name="odd", model=model)
    with pytest.raises(ValueError, match=rf"joint 'odd_wrist' \(index 2\) is a JointModel{kind}"):
        robot.to_urdf()


def test_free_flyer_is_refused_by_name() -> None:
    from qpctrl.models.urdf import to_urdf

    humanoid = pin.buildSampleModelHumanoid()
    root = str(humanoid.names[1])

    class Fake:  # Robot refuses nq != nv itself; the exporter must refuse it too
        name = "humanoid"
        model = humanoid
        loop = None

    with pytest.raises(ValueError, match=rf"joint {root!r} \(index 1\) is a JointModelFreeFlyer"):
        to_urdf(Fake())  # type: ignore[arg-type]


def test_non_finite_limit_is_refused(tmp_path: Path) -> None:
    model = pin.Model()
    model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "spin")
    model.upperPositionLimit[:] = np.inf
    with pytest.raises(ValueError, match="joint 'spin': upper limit is inf"):
        Robot(name="spin", model=model).to_urdf(tmp_path / "spin.urdf")
    assert not (tmp_path / "spin.urdf").exists()
