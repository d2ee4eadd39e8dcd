"""MDH tables (eq. 2 of 000) and their pinocchio models, checked against an independent product.

Every expected value here is computed in this file, from the 4×4 elementary matrices, never with the
library's own ``mdh_transform``, ``MDHRow.transform`` or ``MDHTable.forward``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

import qpctrl.models as models
from qpctrl.models import FIXED, PRISMATIC, REVOLUTE, LinkInertia, MDHRow, MDHTable, TableError
from qpctrl.models.mdh import build_model, mdh_from_transform, mdh_transform

TOL = 1e-12
SHIPPED = ("nao_t14", "nao_t14_passive_grasp", "planar_5_5")


# -- independent elementary matrices ---------------------------------------------------------------
def Rz(a: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 0], T[0, 1], T[1, 0], T[1, 1] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
    return T


def Rx(a: float) -> np.ndarray:
    T = np.eye(4)
    T[1, 1], T[1, 2], T[2, 1], T[2, 2] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
    return T


def Tz(length: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = length
    return T


def Tx(length: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = length
    return T


def product(gamma: float, b: float, alpha: float, d: float, theta: float, r: float) -> np.ndarray:
    """Rz(γ) Tz(b) Rx(α) Tx(d) Rz(θ) Tz(r), as the plain product."""
    return Rz(gamma) @ Tz(b) @ Rx(alpha) @ Tx(d) @ Rz(theta) @ Tz(r)


def row_product(row: MDHRow, q: float) -> np.ndarray:
    theta = row.theta + (q if row.sigma == 0 else 0.0)
    r = row.r + (q if row.sigma == 1 else 0.0)
    return product(row.gamma, row.b, row.alpha, row.d, theta, r)


def chain(rows: tuple[MDHRow, ...], qmap: dict[str, float]) -> dict[str, np.ndarray]:
    """⁰T_j of every row by name, chained along the antecedents (any row order)."""
    by_j = {row.j: row for row in rows}
    memo: dict[int, np.ndarray] = {0: np.eye(4)}

    def pose(j: int) -> np.ndarray:
        if j not in memo:
            row = by_j[j]
            memo[j] = pose(row.antecedent) @ row_product(row, qmap.get(row.name, 0.0))
        return memo[j]

    return {row.name: pose(row.j) for row in rows}


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def assert_pose(A: npt.ArrayLike, B: npt.ArrayLike, tol: float = TOL) -> None:
    np.testing.assert_allclose(np.asarray(A), np.asarray(B), rtol=0.0, atol=tol)


# -- tables under test -----------------------------------------------------------------------------
def random_inertia(rng: np.random.Generator) -> LinkInertia:
    A = rng.normal(size=(3, 3)) * 0.01
    M = A @ A.T
    M = 0.5 * (M + M.T)  # exactly symmetric
    return LinkInertia(
        mass=float(rng.uniform(0.1, 2.0)),
        com=tuple(float(v) for v in rng.normal(size=3) * 0.1),
        inertia=tuple(tuple(float(v) for v in line) for line in M),
    )


def random_tree(seed: int) -> MDHTable:
    """A branching tree: mixed revolute / prismatic / fixed rows, a fixed frame on a fixed frame,
    a joint after two fixed frames, several children of one frame and two roots."""
    rng = np.random.default_rng(seed)
    spec = [  # (j, antecedent, sigma)
        (1, 0, REVOLUTE),
        (2, 1, PRISMATIC),
        (3, 1, REVOLUTE),  # branch at 1
        (4, 3, FIXED),
        (5, 4, FIXED),  # fixed on fixed
        (6, 5, REVOLUTE),  # joint after two fixed frames
        (7, 0, PRISMATIC),  # second root
        (8, 2, FIXED),
        (9, 8, REVOLUTE),
        (10, 0, FIXED),  # fixed on the base
        (11, 7, REVOLUTE),
        (12, 7, FIXED),  # branch at 7: a joint and a fixed frame
        (13, 1, FIXED),  # third child of 1
    ]
    rows = []
    for j, ant, sigma in spec:
        lower = float(rng.uniform(-2.0, -0.1))
        rows.append(
            MDHRow(
                j=j,
                name=f"f{j}",
                antecedent=ant,
                sigma=sigma,
                gamma=float(rng.uniform(-math.pi, math.pi)),
                b=float(rng.uniform(-0.5, 0.5)),
                alpha=float(rng.uniform(-math.pi, math.pi)),
                d=float(rng.uniform(-0.5, 0.5)),
                theta=float(rng.uniform(-math.pi, math.pi)),
                r=float(rng.uniform(-0.5, 0.5)),
                lower=lower,
                upper=float(rng.uniform(0.1, 2.0)),
                velocity=float(rng.uniform(0.5, 10.0)),
                effort=float(rng.uniform(0.0, 50.0)),
                inertia=random_inertia(rng) if sigma != FIXED and j % 3 else None,
            )
        )
    return MDHTable(name=f"tree{seed}", rows=tuple(rows), base="ground", loops=(("f6", "f9"),))


def table_by_key(key: str) -> MDHTable:
    if key.startswith("tree"):
        return random_tree(int(key[4:]))
    table = models.load(key).table
    assert table is not None
    return table


TABLES = [*SHIPPED, "tree0", "tree1", "tree2"]


def random_qmap(table: MDHTable, rng: np.random.Generator) -> dict[str, float]:
    out = {}
    for row in table.joint_rows:
        if row.sigma == REVOLUTE:
            out[row.name] = float(rng.uniform(-math.pi, math.pi))
        else:
            out[row.name] = float(rng.uniform(-0.5, 0.5))
    return out


def pin_q(model: pin.Model, qmap: dict[str, float]) -> np.ndarray:
    """q for the pinocchio model, placed by joint name (independent of the model's joint order)."""
    q = np.zeros(model.nq)
    for name, value in qmap.items():
        q[model.joints[model.getJointId(name)].idx_q] = value
    return q


# -- forward kinematics ----------------------------------------------------------------------------
@pytest.mark.parametrize("key", TABLES)
def test_pinocchio_fk_is_the_mdh_product(key: str) -> None:
    table = table_by_key(key)
    model = build_model(table)
    data = model.createData()
    rng = np.random.default_rng(42)
    assert model.nq == model.nv == len(table.joint_rows)
    for _ in range(25):
        qmap = random_qmap(table, rng)
        expected = chain(table.rows, qmap)
        pin.framesForwardKinematics(model, data, pin_q(model, qmap))
        assert_pose(data.oMf[model.getFrameId(table.base)].homogeneous, np.eye(4))
        for row in table.rows:
            assert model.existFrame(row.name), row.name
            assert_pose(data.oMf[model.getFrameId(row.name)].homogeneous, expected[row.name])
            if row.is_joint:
                jid = model.getJointId(row.name)
                assert_pose(data.oMi[jid].homogeneous, expected[row.name])
                # the body frame of the moved link is the joint frame
                assert_pose(
                    data.oMf[model.getFrameId(row.link_name)].homogeneous, expected[row.name]
                )


@pytest.mark.parametrize("key", TABLES)
def test_table_forward_is_the_mdh_product(key: str) -> None:
    table = table_by_key(key)
    rng = np.random.default_rng(7)
    for _ in range(25):
        qmap = random_qmap(table, rng)
        q = [qmap[row.name] for row in table.joint_rows]
        expected = chain(table.rows, qmap)
        got = table.forward(q)
        assert_pose(got[table.base], np.eye(4))
        for row in table.rows:
            assert_pose(got[row.name], expected[row.name])
            assert_pose(
                row.transform(qmap.get(row.name, 0.0)), row_product(row, qmap.get(row.name, 0.0))
            )


@pytest.mark.parametrize("key", TABLES)
def test_joint_types_and_fixed_frames(key: str) -> None:
    table = table_by_key(key)
    model = build_model(table)
    for row in table.rows:
        if row.sigma == REVOLUTE:
            assert model.joints[model.getJointId(row.name)].shortname() == "JointModelRZ"
        elif row.sigma == PRISMATIC:
            assert model.joints[model.getJointId(row.name)].shortname() == "JointModelPZ"
        else:
            assert not model.existJointName(row.name)
            assert model.frames[model.getFrameId(row.name)].type == pin.FrameType.OP_FRAME
    assert model.njoints - 1 == len(table.joint_rows)


def test_mdh_transform_is_the_product() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        p = rng.uniform(-math.pi, math.pi, 6) * np.array([1, 0.3, 1, 0.3, 1, 0.3])
        assert_pose(mdh_transform(*p), product(*p))
    # hand-made value: Tx(1) Rz(π/2) Tz(2) puts the origin at (1, 0, 2)
    T = mdh_transform(0.0, 0.0, 0.0, 1.0, math.pi / 2, 2.0)
    assert_pose(T[:3, 3], [1.0, 0.0, 2.0])
    assert_pose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    # Rz(π/2) Tz(1) Rx(π/2): origin (0, 0, 1); Rx(π/2) turns z to −y, Rz(π/2) turns −y to +x
    T = mdh_transform(math.pi / 2, 1.0, math.pi / 2, 0.0, 0.0, 0.0)
    assert_pose(T[:3, 3], [0.0, 0.0, 1.0])
    assert_pose(T[:3, 2], [1.0, 0.0, 0.0])


def test_row_before_its_antecedent_keeps_q_order_consistent() -> None:
    """A joint listed before its antecedent: q follows table.joint_rows, which is the model's order."""
    table = MDHTable(
        name="out_of_order",
        rows=(
            MDHRow(j=1, name="a", antecedent=2, sigma=REVOLUTE, d=0.3),
            MDHRow(j=2, name="b", antecedent=0, sigma=REVOLUTE, d=0.5),
        ),
    )
    model = build_model(table)
    values = {"a": 0.3, "b": 1.0}
    assert [row.name for row in table.joint_rows] == ["b", "a"]
    q = np.array([values[row.name] for row in table.joint_rows])
    expected = chain(table.rows, values)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    assert [str(n) for n in model.names[1:]] == [row.name for row in table.joint_rows]
    assert_pose(data.oMf[model.getFrameId("a")].homogeneous, expected["a"])
    assert_pose(table.forward(q)["a"], expected["a"])


# -- mdh_from_transform ----------------------------------------------------------------------------
def random_transform(rng: np.random.Generator) -> np.ndarray:
    w, x, y, z = rng.normal(size=4)
    quat = pin.Quaternion(w, x, y, z)
    quat.normalize()
    T = np.eye(4)
    T[:3, :3] = quat.toRotationMatrix()
    T[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    return T


def check_convention(params: tuple[float, ...]) -> None:
    gamma, _b, alpha, _d, theta, _r = params
    assert 0.0 <= alpha <= math.pi
    assert -math.pi < gamma <= math.pi
    assert -math.pi < theta <= math.pi


def test_from_transform_round_trip_random() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        T = random_transform(rng)
        params = mdh_from_transform(T)
        check_convention(params)
        assert_pose(product(*params), T)
        assert_pose(mdh_transform(*params), T)


def test_from_transform_gives_back_known_parameters() -> None:
    rng = np.random.default_rng(12)
    for _ in range(200):
        gamma, theta = rng.uniform(-math.pi, math.pi, 2)
        alpha = rng.uniform(0.05, math.pi - 0.05)
        b, d, r = rng.uniform(-1.0, 1.0, 3)
        if rng.random() < 0.5:
            d = abs(d)
        got = mdh_from_transform(product(gamma, b, alpha, d, theta, r))
        check_convention(got)
        np.testing.assert_allclose(
            [wrap(got[0] - gamma), got[1], got[2], got[3], wrap(got[4] - theta), got[5]],
            [0.0, b, alpha, d, 0.0, r],
            rtol=0.0,
            atol=TOL,
        )


def test_from_transform_negative_alpha_flips_to_the_convention() -> None:
    # α < 0 is the same frame as α' = −α with u reversed: γ' = γ + π, d' = −d, θ' = θ + π
    gamma, b, alpha, d, theta, r = 0.3, 0.2, -1.0, 0.4, -0.7, 0.1
    got = mdh_from_transform(product(gamma, b, alpha, d, theta, r))
    check_convention(got)
    np.testing.assert_allclose(
        [
            wrap(got[0] - gamma - math.pi),
            got[1],
            got[2],
            got[3],
            wrap(got[4] - theta - math.pi),
            got[5],
        ],
        [0.0, b, 1.0, -d, 0.0, r],
        atol=TOL,
    )


@pytest.mark.parametrize(
    ("alpha", "seed"), [(0.0, 13), (math.pi, 14)], ids=["parallel", "antiparallel"]
)
def test_from_transform_parallel_and_antiparallel_axes_with_offset(alpha: float, seed: int) -> None:
    """α = 0: the common normal through the origin of a(j) (b = 0), directed towards z_j (d > 0);
    α = π: z_j = −z_a(j), p_z = b − r, so with b' = 0 the offset r' = r − b."""
    rng = np.random.default_rng(seed)
    for _ in range(50):
        gamma, theta = rng.uniform(-math.pi, math.pi, 2)
        b, r = rng.uniform(-1.0, 1.0, 2)
        d = rng.uniform(0.05, 1.0)
        T = product(gamma, b, alpha, d, theta, r)
        got = mdh_from_transform(T)
        check_convention(got)
        assert_pose(mdh_transform(*got), T)
        offset = b + r if alpha == 0.0 else r - b
        np.testing.assert_allclose(
            [wrap(got[0] - gamma), got[1], got[2], got[3], wrap(got[4] - theta), got[5]],
            [0.0, 0.0, alpha, d, 0.0, offset],
            atol=TOL,
        )


@pytest.mark.parametrize("flip", [False, True])
def test_from_transform_coaxial(flip: bool) -> None:
    rng = np.random.default_rng(15)
    for _ in range(50):
        phi = rng.uniform(-math.pi, math.pi)
        h = rng.uniform(-1.0, 1.0)
        T = Tz(h) @ (Rx(math.pi) if flip else np.eye(4)) @ Rz(phi)
        got = mdh_from_transform(T)
        check_convention(got)
        assert_pose(mdh_transform(*got), T)
        # u_j = x_a(j): γ = 0 and d = 0, b = 0, the whole offset in r
        r_expected = -h if flip else h
        np.testing.assert_allclose(
            [got[0], got[1], got[2], got[3], wrap(got[4] - phi), got[5]],
            [0.0, 0.0, math.pi if flip else 0.0, 0.0, 0.0, r_expected],
            atol=TOL,
        )


def test_from_transform_identity() -> None:
    got = mdh_from_transform(np.eye(4))
    assert got == pytest.approx((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), abs=TOL)
    assert_pose(mdh_transform(*got), np.eye(4))


@pytest.mark.parametrize("T", [np.eye(3), np.full((4, 4), np.nan), np.zeros((4,))])
def test_from_transform_rejects_bad_input(T: np.ndarray) -> None:
    with pytest.raises(ValueError, match="T: expected a finite 4×4"):
        mdh_from_transform(T)


# -- table validation ------------------------------------------------------------------------------
def good_rows() -> list[MDHRow]:
    return [
        MDHRow(j=1, name="r1", antecedent=0, sigma=REVOLUTE, d=0.1),
        MDHRow(j=2, name="r2", antecedent=1, sigma=PRISMATIC, r=0.2, lower=-0.1, upper=0.1),
        MDHRow(j=3, name="r3", antecedent=2, sigma=FIXED, d=0.05),
    ]


def with_row(index: int, **changes: Any) -> tuple[MDHRow, ...]:
    rows = good_rows()
    rows[index] = dataclasses.replace(rows[index], **changes)
    return tuple(rows)


def test_good_table_is_accepted() -> None:
    table = MDHTable(name="bad", rows=tuple(good_rows()), loops=(("r3", "base"),))
    assert [row.name for row in table.joint_rows] == ["r1", "r2"]
    assert issubclass(TableError, ValueError)


def test_unknown_antecedent() -> None:
    with pytest.raises(
        TableError,
        match=r"table 'bad', row j=2 \('r2'\): field 'antecedent' names unknown frame 7; valid frames: 0, 1, 2, 3",
    ):
        MDHTable(name="bad", rows=with_row(1, antecedent=7))


def test_cycle() -> None:
    rows = (
        MDHRow(j=1, name="r1", antecedent=0, sigma=REVOLUTE),
        MDHRow(j=2, name="r2", antecedent=3, sigma=REVOLUTE),
        MDHRow(j=3, name="r3", antecedent=2, sigma=REVOLUTE),
    )
    with pytest.raises(
        TableError, match=r"row j=2 \('r2'\): field 'antecedent' makes a cycle 2 -> 3 -> 2"
    ):
        MDHTable(name="bad", rows=rows)


def test_self_antecedent_is_a_cycle() -> None:
    with pytest.raises(
        TableError, match=r"row j=2 \('r2'\): field 'antecedent' makes a cycle 2 -> 2"
    ):
        MDHTable(name="bad", rows=with_row(1, antecedent=2))


def test_bad_sigma() -> None:
    with pytest.raises(
        TableError,
        match=r"row j=2 \('r2'\): field 'sigma' must be 0 \(revolute\), 1 \(prismatic\) or 2 \(fixed\), got 3",
    ):
        MDHTable(name="bad", rows=with_row(1, sigma=3))


NUMERIC = ("gamma", "b", "alpha", "d", "theta", "r", "lower", "upper", "velocity", "effort")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("fname", NUMERIC)
@pytest.mark.parametrize("index", [0, 2], ids=["joint", "fixed"])
def test_non_finite_field(fname: str, value: float, index: int) -> None:
    j, name = index + 1, f"r{index + 1}"
    with pytest.raises(
        TableError,
        match=rf"row j={j} \('{name}'\): field '{fname}' must be a finite number, got {value!r}",
    ):
        MDHTable(name="bad", rows=with_row(index, **{fname: value}))


def test_lower_above_upper() -> None:
    with pytest.raises(
        TableError,
        match=r"row j=1 \('r1'\): field 'lower' \(1\.0\) is above field 'upper' \(-1\.0\)",
    ):
        MDHTable(name="bad", rows=with_row(0, lower=1.0, upper=-1.0))


def test_duplicate_name() -> None:
    with pytest.raises(
        TableError, match=r"row j=3 \('r2'\): field 'name' duplicates the name 'r2'"
    ):
        MDHTable(name="bad", rows=with_row(2, name="r2"))


def test_name_of_the_base_is_taken() -> None:
    with pytest.raises(
        TableError, match=r"row j=3 \('base'\): field 'name' duplicates the name 'base'"
    ):
        MDHTable(name="bad", rows=with_row(2, name="base"))


def test_duplicate_j() -> None:
    with pytest.raises(TableError, match=r"row j=2 \('r3'\): field 'j' duplicates row 2 \('r2'\)"):
        MDHTable(name="bad", rows=with_row(2, j=2))


@pytest.mark.parametrize("j", [0, -1])
def test_non_positive_j(j: int) -> None:
    with pytest.raises(
        TableError, match=rf"row j={j} \('r1'\): field 'j' must be a positive integer"
    ):
        MDHTable(name="bad", rows=with_row(0, j=j))


@pytest.mark.parametrize("velocity", [0.0, -1.0])
def test_non_positive_velocity(velocity: float) -> None:
    with pytest.raises(
        TableError, match=rf"row j=2 \('r2'\): field 'velocity' must be > 0, got {velocity}"
    ):
        MDHTable(name="bad", rows=with_row(1, velocity=velocity))


def test_negative_effort() -> None:
    with pytest.raises(TableError, match=r"row j=1 \('r1'\): field 'effort' must be ≥ 0"):
        MDHTable(name="bad", rows=with_row(0, effort=-0.5))


def test_duplicate_link_name() -> None:
    with pytest.raises(TableError, match=r"row j=2 \('r2'\): field 'link' duplicates the name 'L'"):
        MDHTable(name="bad", rows=(*with_row(0, link="L")[:1], *with_row(1, link="L")[1:]))


@pytest.mark.parametrize(
    ("inertia", "pattern"),
    [
        (LinkInertia(mass=-1.0), r"field 'inertia\.mass' must be a finite number ≥ 0, got -1\.0"),
        (LinkInertia(mass=math.nan), r"field 'inertia\.mass' must be a finite number ≥ 0, got nan"),
        (
            LinkInertia(mass=1.0, com=(0.0, math.nan, 0.0)),
            r"field 'inertia\.com' must be 3 finite numbers",
        ),
        (LinkInertia(mass=1.0, com=(0.0, 0.0)), r"field 'inertia\.com' must be 3 finite numbers"),
        (
            LinkInertia(mass=1.0, inertia=((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
            r"field 'inertia\.inertia' must be symmetric",
        ),
        (
            LinkInertia(mass=1.0, inertia=((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))),
            r"field 'inertia\.inertia' must be positive semi-definite",
        ),
        (
            LinkInertia(mass=1.0, inertia=((1.0, 0.0), (0.0, 1.0))),
            r"field 'inertia\.inertia' must be a finite 3×3 matrix",
        ),
    ],
    ids=["negative-mass", "nan-mass", "nan-com", "short-com", "non-symmetric", "not-psd", "2x2"],
)
def test_bad_inertia(inertia: LinkInertia, pattern: str) -> None:
    with pytest.raises(TableError, match=r"row j=2 \('r2'\): " + pattern):
        MDHTable(name="bad", rows=with_row(1, inertia=inertia))


def test_loop_naming_an_unknown_frame() -> None:
    with pytest.raises(
        TableError, match=r"table 'bad', loop 0: unknown frame 'nope'; valid frames: \["
    ):
        MDHTable(name="bad", rows=tuple(good_rows()), loops=(("r3", "nope"),))


def test_loop_of_one_frame() -> None:
    with pytest.raises(TableError, match=r"table 'bad', loop 0: expected two distinct frame names"):
        MDHTable(name="bad", rows=tuple(good_rows()), loops=(("r3", "r3"),))


def test_with_rows_validates() -> None:
    table = MDHTable(name="bad", rows=tuple(good_rows()))
    with pytest.raises(
        TableError, match=r"row j=4 \('r4'\): field 'antecedent' names unknown frame 9"
    ):
        table.with_rows([MDHRow(j=4, name="r4", antecedent=9, sigma=FIXED)])


def test_row_lookup() -> None:
    table = MDHTable(name="bad", rows=tuple(good_rows()))
    assert table.row(2).name == "r2"
    assert table.row("r3").j == 3
    with pytest.raises(KeyError, match=r"no row 'x' in table 'bad'; valid rows: 1:r1, 2:r2, 3:r3"):
        table.row("x")


def test_forward_rejects_wrong_shape() -> None:
    table = MDHTable(name="bad", rows=tuple(good_rows()))
    with pytest.raises(ValueError, match=r"q: expected shape \(2,\), got \(3,\)"):
        table.forward([0.0, 0.0, 0.0])


# -- inertias and limits ---------------------------------------------------------------------------
@pytest.mark.parametrize("key", TABLES)
def test_model_inertias_are_the_rows(key: str) -> None:
    table = table_by_key(key)
    model = build_model(table)
    for row in table.joint_rows:
        Y = model.inertias[model.getJointId(row.name)]
        if row.inertia is None:
            assert Y.mass == 0.0
            np.testing.assert_array_equal(Y.inertia, np.zeros((3, 3)))
            continue
        # pinocchio stores the body as a sum onto a zero inertia: equal up to the last bit or so
        assert Y.mass == row.inertia.mass
        np.testing.assert_allclose(Y.lever, row.inertia.com, rtol=1e-15, atol=1e-18)
        np.testing.assert_allclose(Y.inertia, row.inertia.inertia, rtol=1e-14, atol=1e-18)


@pytest.mark.parametrize("key", TABLES)
def test_model_limits_are_the_rows(key: str) -> None:
    table = table_by_key(key)
    model = build_model(table)
    for row in table.joint_rows:
        i = model.joints[model.getJointId(row.name)].idx_q
        assert model.lowerPositionLimit[i] == row.lower
        assert model.upperPositionLimit[i] == row.upper
        assert model.velocityLimit[i] == row.velocity
        assert model.effortLimit[i] == row.effort
