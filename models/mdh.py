"""Khalil-Kleinfinger modified Denavit-Hartenberg (MDH) tables and their pinocchio models.

One row of a table describes frame j relative to its antecedent frame a(j) (eq. 2 of 000):

    a(j)T_j = Rz(γ_j) · Tz(b_j) · Rx(α_j) · Tx(d_j) · Rz(θ_j) · Tz(r_j)

For a revolute joint (σ_j = 0) the joint variable adds to θ_j (the table's θ is the offset at q_j = 0);
for a prismatic joint (σ_j = 1) it adds to r_j; a fixed frame (σ_j = 2) has no variable. Frame 0 is the
base; rows may have any antecedent (a tree), and loop closures are pairs of frames that must coincide.

Because Rz(θ) and Tz(r) commute, a(j)T_j(q_j) = a(j)T_j(0) · Rz(q_j) (revolute) or a(j)T_j(0) · Tz(q_j)
(prismatic): the pinocchio joint placement is the MDH matrix at q_j = 0 and the joint is a RZ or PZ
joint. The model's forward kinematics is therefore the exact product of the MDH matrices.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

REVOLUTE, PRISMATIC, FIXED = 0, 1, 2
_SIGMA_NAMES = {REVOLUTE: "revolute", PRISMATIC: "prismatic", FIXED: "fixed"}


class TableError(ValueError):
    """A bad MDH table; the message names the row and the field."""


@dataclass(frozen=True)
class LinkInertia:
    """Inertia of the link moved by a joint, in that joint's MDH frame.

    ``com`` is the centre of mass and ``inertia`` the 3×3 inertia tensor about the centre of mass, both
    expressed in the MDH frame j of the row.
    """

    mass: float
    com: tuple[float, ...] = (0.0, 0.0, 0.0)
    inertia: tuple[tuple[float, ...], ...] = ((0.0, 0.0, 0.0),) * 3

    def to_pinocchio(self) -> pin.Inertia:
        return pin.Inertia(self.mass, np.asarray(self.com, float), np.asarray(self.inertia, float))


@dataclass(frozen=True)
class MDHRow:
    """One row of an MDH table: frame ``j`` with antecedent ``antecedent`` (0 is the base frame).

    ``theta`` and ``r`` are the offsets at zero joint position. Limits are in rad (m for prismatic
    joints), rad/s (m/s) and N·m (N); fixed frames ignore them. ``link`` names the body the joint moves
    (defaults to ``name + "_link"``).
    """

    j: int
    name: str
    antecedent: int
    sigma: int
    gamma: float = 0.0
    b: float = 0.0
    alpha: float = 0.0
    d: float = 0.0
    theta: float = 0.0
    r: float = 0.0
    lower: float = -math.pi
    upper: float = math.pi
    velocity: float = 10.0
    effort: float = 10.0
    inertia: LinkInertia | None = None
    link: str | None = None

    @property
    def is_joint(self) -> bool:
        return self.sigma != FIXED

    @property
    def link_name(self) -> str:
        return self.link if self.link is not None else f"{self.name}_link"

    def transform(self, q: float = 0.0) -> np.ndarray:
        """a(j)T_j at joint position q (eq. 2 of 000)."""
        theta = self.theta + (q if self.sigma == REVOLUTE else 0.0)
        r = self.r + (q if self.sigma == PRISMATIC else 0.0)
        return mdh_transform(self.gamma, self.b, self.alpha, self.d, theta, r)


@dataclass(frozen=True)
class MDHTable:
    """A tree of MDH rows rooted at the base frame ``base`` (frame 0), plus loop closures.

    ``loops`` lists pairs of frame names that must coincide when the chain is closed (the cut joint of
    000 §2: frame 11 on link 5 and frame 10 on link 10 for the NAO).
    """

    name: str
    rows: tuple[MDHRow, ...]
    base: str = "base"
    loops: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        validate_table(self)

    @property
    def joint_rows(self) -> tuple[MDHRow, ...]:
        """The moving rows in q order: table order, except that no row comes before its antecedent
        (the order of the pinocchio model's joints)."""
        return tuple(row for row in _topological(self.rows) if row.is_joint)

    def row(self, key: int | str) -> MDHRow:
        for row in self.rows:
            if row.j == key or row.name == key:
                return row
        valid = ", ".join(f"{row.j}:{row.name}" for row in self.rows)
        raise KeyError(f"no row {key!r} in table {self.name!r}; valid rows: {valid}")

    def forward(self, q: Sequence[float] | np.ndarray) -> dict[str, np.ndarray]:
        """0T_j of every frame, by name, as the plain product of the MDH matrices.

        ``q`` is ordered as :attr:`joint_rows`. This is the reference the pinocchio model is tested
        against; it is not used in hot paths.
        """
        qv = np.asarray(q, dtype=float).reshape(-1)
        joints = self.joint_rows
        if qv.shape != (len(joints),):
            raise ValueError(f"q: expected shape ({len(joints)},), got {qv.shape}")
        value = {row.j: float(qv[i]) for i, row in enumerate(joints)}
        frames: dict[int, np.ndarray] = {0: np.eye(4)}
        for row in _topological(self.rows):
            frames[row.j] = frames[row.antecedent] @ row.transform(value.get(row.j, 0.0))
        out = {self.base: frames[0]}
        out.update({row.name: frames[row.j] for row in self.rows})
        return out

    def with_rows(
        self, rows: Iterable[MDHRow], loops: Iterable[tuple[str, str]] | None = None
    ) -> MDHTable:
        """A copy with ``rows`` appended (and ``loops`` replacing the loops if given)."""
        return MDHTable(
            name=self.name,
            rows=self.rows + tuple(rows),
            base=self.base,
            loops=self.loops if loops is None else tuple(loops),
        )


def mdh_transform(
    gamma: float, b: float, alpha: float, d: float, theta: float, r: float
) -> np.ndarray:
    """Rz(γ) Tz(b) Rx(α) Tx(d) Rz(θ) Tz(r) as a 4×4 matrix (eq. 2 of 000), in closed form."""
    cg, sg = math.cos(gamma), math.sin(gamma)
    ca, sa = math.cos(alpha), math.sin(alpha)
    ct, st = math.cos(theta), math.sin(theta)
    T = np.empty((4, 4))
    T[0, 0] = cg * ct - sg * ca * st
    T[0, 1] = -cg * st - sg * ca * ct
    T[0, 2] = sg * sa
    T[1, 0] = sg * ct + cg * ca * st
    T[1, 1] = -sg * st + cg * ca * ct
    T[1, 2] = -cg * sa
    T[2, 0] = sa * st
    T[2, 1] = sa * ct
    T[2, 2] = ca
    T[0, 3] = d * cg + r * sg * sa
    T[1, 3] = d * sg - r * cg * sa
    T[2, 3] = b + r * ca
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def mdh_from_transform(
    T: np.ndarray, tol: float = 1e-12
) -> tuple[float, float, float, float, float, float]:
    """The six MDH parameters (γ, b, α, d, θ, r) of a frame j given a(j)T_j (solves eq. 2 of 000).

    Convention (000 §2, Khalil-Kleinfinger): u_j is the common normal of z_a(j) and z_j, directed as
    z_a(j) × z_j, so α ∈ [0, π]. When the two z axes are parallel (α = 0 or π) the common normal is not
    unique: we take the one through the origin of frame a(j) (b = 0), directed from z_a(j) towards
    z_j; when they are also coaxial we take u_j = x_a(j) (γ = 0, d = 0), so that b = 0 and the whole
    offset is in r. Angles are returned in (−π, π].
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T: expected a finite 4×4 homogeneous matrix, got shape {T.shape}")
    R, p = T[:3, :3], T[:3, 3]
    z = R[:, 2]
    x = R[:, 0]
    cross = np.array([-z[1], z[0], 0.0])  # e_z × z_j
    sin_alpha = float(np.linalg.norm(cross))
    if sin_alpha > tol:
        u = cross / sin_alpha
        alpha = math.atan2(sin_alpha, float(z[2]))
        # p = b e_z + d u + r z_j: u ⊥ e_z and u ⊥ z_j, so the system is well posed.
        b, d, r = np.linalg.solve(np.column_stack((np.array([0.0, 0.0, 1.0]), u, z)), p)
    else:
        alpha = 0.0 if z[2] > 0.0 else math.pi
        dxy = math.hypot(float(p[0]), float(p[1]))
        u = np.array([p[0] / dxy, p[1] / dxy, 0.0]) if dxy > tol else np.array([1.0, 0.0, 0.0])
        b, d, r = 0.0, dxy if dxy > tol else 0.0, float(p[2]) * (1.0 if z[2] > 0.0 else -1.0)
    gamma = math.atan2(float(u[1]), float(u[0]))
    theta = math.atan2(float(np.dot(np.cross(u, x), z)), float(np.dot(u, x)))
    return (gamma, float(b), alpha, float(d), theta, float(r))


def _topological(rows: Sequence[MDHRow]) -> list[MDHRow]:
    """Rows in table order, except that a row never comes before its antecedent."""
    order: list[MDHRow] = []
    placed = {0}
    pending = list(rows)
    while pending:
        row = next((r for r in pending if r.antecedent in placed), None)
        if (
            row is None
        ):  # pragma: no cover - validate_table rejects cycles and unknown antecedents first
            raise TableError(f"cycle through rows {[r.j for r in pending]}")
        order.append(row)
        placed.add(row.j)
        pending.remove(row)
    return order


def validate_table(table: MDHTable) -> None:
    """Raise :class:`TableError` naming the row and the field of the first problem found."""
    seen_j: dict[int, str] = {}
    seen_names: set[str] = {table.base}
    links: set[str] = set()
    for row in table.rows:
        where = f"table {table.name!r}, row j={row.j} ({row.name!r})"
        if not isinstance(row.j, int) or row.j <= 0:
            raise TableError(
                f"{where}: field 'j' must be a positive integer (0 is the base), got {row.j!r}"
            )
        if row.j in seen_j:
            raise TableError(f"{where}: field 'j' duplicates row {row.j} ({seen_j[row.j]!r})")
        seen_j[row.j] = row.name
        if not row.name:
            raise TableError(f"{where}: field 'name' is empty")
        if row.name in seen_names:
            raise TableError(f"{where}: field 'name' duplicates the name {row.name!r}")
        seen_names.add(row.name)
        if row.sigma not in _SIGMA_NAMES:
            raise TableError(
                f"{where}: field 'sigma' must be 0 (revolute), 1 (prismatic) or 2 (fixed), got {row.sigma!r}"
            )
        for fname in (
            "gamma",
            "b",
            "alpha",
            "d",
            "theta",
            "r",
            "lower",
            "upper",
            "velocity",
            "effort",
        ):
            value = getattr(row, fname)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TableError(f"{where}: field {fname!r} must be a finite number, got {value!r}")
        if row.is_joint:
            if row.lower > row.upper:
                raise TableError(
                    f"{where}: field 'lower' ({row.lower}) is above field 'upper' ({row.upper})"
                )
            if row.velocity <= 0.0:
                raise TableError(f"{where}: field 'velocity' must be > 0, got {row.velocity}")
            if row.effort < 0.0:
                raise TableError(
                    f"{where}: field 'effort' must be ≥ 0 (0 for a passive joint), got {row.effort}"
                )
            if row.link_name in links or row.link_name in seen_names - {row.name}:
                raise TableError(f"{where}: field 'link' duplicates the name {row.link_name!r}")
            links.add(row.link_name)
        if row.inertia is not None:
            _validate_inertia(row.inertia, where)
    for row in table.rows:
        if row.antecedent != 0 and row.antecedent not in seen_j:
            where = f"table {table.name!r}, row j={row.j} ({row.name!r})"
            valid = ", ".join(str(j) for j in [0, *seen_j])
            raise TableError(
                f"{where}: field 'antecedent' names unknown frame {row.antecedent}; valid frames: {valid}"
            )
    parent = {row.j: row.antecedent for row in table.rows}
    for row in table.rows:
        path = [row.j]
        node = row.antecedent
        while node != 0:
            if node in path:
                raise TableError(
                    f"table {table.name!r}, row j={row.j} ({row.name!r}): field 'antecedent' makes a cycle "
                    f"{' -> '.join(str(n) for n in [*path, node])}; loops are declared in 'loops', not in the tree"
                )
            path.append(node)
            node = parent[node]
    names = seen_names | links
    for k, loop in enumerate(table.loops):
        if len(loop) != 2 or loop[0] == loop[1]:
            raise TableError(
                f"table {table.name!r}, loop {k}: expected two distinct frame names, got {loop!r}"
            )
        for name in loop:
            if name not in names:
                raise TableError(
                    f"table {table.name!r}, loop {k}: unknown frame {name!r}; valid frames: {sorted(names)}"
                )


def _validate_inertia(inertia: LinkInertia, where: str) -> None:
    if not math.isfinite(inertia.mass) or inertia.mass < 0.0:
        raise TableError(
            f"{where}: field 'inertia.mass' must be a finite number ≥ 0, got {inertia.mass!r}"
        )
    com = np.asarray(inertia.com, dtype=float)
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise TableError(
            f"{where}: field 'inertia.com' must be 3 finite numbers, got {inertia.com!r}"
        )
    tensor = np.asarray(inertia.inertia, dtype=float)
    if tensor.shape != (3, 3) or not np.all(np.isfinite(tensor)):
        raise TableError(
            f"{where}: field 'inertia.inertia' must be a finite 3×3 matrix, got {inertia.inertia!r}"
        )
    if not np.allclose(tensor, tensor.T, atol=1e-15):
        raise TableError(f"{where}: field 'inertia.inertia' must be symmetric")
    if np.min(np.linalg.eigvalsh(tensor)) < -1e-12:
        raise TableError(f"{where}: field 'inertia.inertia' must be positive semi-definite")


def build_model(table: MDHTable) -> pin.Model:
    """The exact pinocchio model of an MDH table.

    Each moving row j becomes a joint named ``row.name`` (RZ or PZ) whose placement in the frame of its
    nearest moving antecedent is the product of the fixed MDH matrices along the way; its body is
    named ``row.link_name``. Each fixed row becomes an ``OP_FRAME`` named ``row.name``. Joints are added
    in table order except that a joint never precedes its antecedent, so ``q`` is ordered as
    ``table.joint_rows``.
    """
    model = pin.Model()
    model.name = table.name
    # frame index 0 is "universe"; expose the base frame under the table's name too.
    base_frame = model.addFrame(
        pin.Frame(table.base, 0, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME)
    )
    # for each MDH frame: (pinocchio parent joint, frame id, placement of the MDH frame in that joint)
    where: dict[int, tuple[int, int, pin.SE3]] = {0: (0, base_frame, pin.SE3.Identity())}
    for row in _topological(table.rows):
        parent_joint, parent_frame, parent_placement = where[row.antecedent]
        placement = parent_placement * pin.SE3(row.transform(0.0))
        if row.is_joint:
            joint_model = pin.JointModelRZ() if row.sigma == REVOLUTE else pin.JointModelPZ()
            joint_id = model.addJoint(
                parent_joint,
                joint_model,
                placement,
                row.name,
                np.array([row.effort]),
                np.array([row.velocity]),
                np.array([row.lower]),
                np.array([row.upper]),
            )
            joint_frame = model.addJointFrame(joint_id, parent_frame)
            inertia = row.inertia.to_pinocchio() if row.inertia is not None else pin.Inertia.Zero()
            model.appendBodyToJoint(joint_id, inertia, pin.SE3.Identity())
            body_frame = model.addBodyFrame(
                row.link_name, joint_id, pin.SE3.Identity(), joint_frame
            )
            where[row.j] = (joint_id, body_frame, pin.SE3.Identity())
        else:
            frame_id = model.addFrame(
                pin.Frame(row.name, parent_joint, parent_frame, placement, pin.FrameType.OP_FRAME)
            )
            where[row.j] = (parent_joint, frame_id, placement)
    return model
