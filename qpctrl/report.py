"""The closed chain's kinematic analysis as one report (what ``qpctrl analyze`` prints).

:func:`analyze` gathers 001's analysis of a robot at one configuration into a JSON-serialisable dict:
the mobility four ways (§4.1-4.4), the object's motion mode (§4.4.2), the limb, constraint and
actuation singularity checks (§5) with the NAO's singular loci derived in its own joint convention,
and the table of every actuation scheme (§5.2.2) with its counts. :func:`format_report` turns that
dict into text.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import comb
from typing import Any

import numpy as np

from qpctrl.models import Robot
from qpctrl.screws import RTOL, chain_screws, mobility_all, motion_mode
from qpctrl.singularities import (
    actuation_schemes,
    nao_1237_conditions,
    nao_constraint_locus,
    nao_limb_loci,
    scheme_indices,
    singularities,
)

#: largest number of schemes the table enumerates (C(nq, n_a)); beyond it the table is skipped
MAX_SCHEMES = 5000
#: the scheme of 000 §3.3, checked by default on the NAO
NAO_SCHEME = (1, 2, 3, 7)


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and lists, tuples as lists, and
    non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"`` (so ``json.dumps`` accepts it
    without ``allow_nan``)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isfinite(v):
            return v
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return value


def analyze(
    robot: Robot,
    q: Sequence[float] | np.ndarray | None = None,
    scheme: Sequence[str | int] | None = None,
    samples: int = 5,
    seed: int = 0,
    rtol: float = RTOL,
    table: bool = True,
) -> dict[str, Any]:
    """The analysis of ``robot`` at ``q`` (default: its grasp configuration; where the loop does not
    close at q the grasp is re-taken there) as a JSON-serialisable dict.

    Keys: ``model``, ``joint_names``, ``q`` (the closed configuration analysed), ``inside_limits``,
    ``settings``; ``mobility`` (``cgk``, ``rank``, ``gogu``, ``screw``, ``agree``; the sampled
    methods use ``samples`` random closed configurations from ``seed``); ``motion_mode``;
    ``singularities`` (``limb`` per chain, ``constraint``, ``actuation`` for ``scheme``: joint names,
    1-based numbers or "q7"; by default [q1 q2 q3 q7] on ``nao_t14``, none elsewhere); ``loci`` (the
    NAO's limb and constraint singular sets, derived; ``nao_t14`` only); ``scheme_conditions`` (the
    signed distances of :func:`~qpctrl.singularities.nao_1237_conditions` when the scheme is
    [q1 q2 q3 q7] on ``nao_t14``); ``schemes`` (every actuation scheme classified, with ``counts``;
    None when ``table`` is False or there are more than :data:`MAX_SCHEMES`).
    """
    q0 = robot.q_grasp if q is None else robot.check_configuration(q)
    cs = chain_screws(robot, q0, rtol)
    held, qc = cs.robot, cs.q
    nao = robot.name == "nao_t14"
    if scheme is None and nao:
        scheme = NAO_SCHEME
    act = None if scheme is None else scheme_indices(held, scheme)
    sing = singularities(held, qc, None if act is None else [i + 1 for i in act], rtol)
    mode = motion_mode(held, qc, rtol)
    out: dict[str, Any] = {
        "model": robot.name,
        "joint_names": held.joint_names,
        "q": qc,
        "q_deg": np.degrees(qc),
        "inside_limits": bool(
            np.all(qc >= held.lower - 1e-12) and np.all(qc <= held.upper + 1e-12)
        ),
        "settings": {"samples": samples, "seed": seed, "rtol": rtol},
        "mobility": mobility_all(robot, samples, seed, rtol).to_dict(),
        "motion_mode": mode.to_dict(),
        "singularities": sing.to_dict(),
        "loci": None,
        "scheme": None if act is None else [i + 1 for i in act],
        "scheme_conditions": None,
        "schemes": None,
    }
    if nao:
        out["loci"] = {
            "limb": [x.to_dict() for x in nao_limb_loci(held)],
            "constraint": nao_constraint_locus(held),
        }
        if act == tuple(i - 1 for i in NAO_SCHEME):
            out["scheme_conditions"] = nao_1237_conditions(held, qc)
    n_act = robot.nq - len(robot.loop_rows)
    if table and 0 <= n_act <= robot.nq and comb(robot.nq, n_act) <= MAX_SCHEMES:
        out["schemes"] = actuation_schemes(robot, samples, seed, rtol=rtol).to_dict()
    return dict(jsonable(out))


def _f(x: Any, digits: int = 3) -> str:
    if isinstance(x, str):
        return x
    return f"{float(x):.{digits}g}"


def _screw_line(s: dict[str, Any]) -> str:
    d = ", ".join(f"{v:+.3f}" for v in s["direction"])
    if s["point"] is None:
        return f"{s['kind']:<11} along ({d})"
    p = ", ".join(f"{v:+.3f}" for v in s["point"])
    pitch = "" if s["pitch"] == 0 else f", pitch {_f(s['pitch'])} m"
    return f"{s['kind']:<11} about ({d}) through ({p}){pitch}"


def _check_line(name: str, c: dict[str, Any]) -> str:
    verdict = "SINGULAR" if c["singular"] else "regular"
    return f"  {name:<34} {verdict:<9} measure {_f(c['measure'])}  rank {c['rank']}/{c['generic_rank']}"


def format_report(d: dict[str, Any]) -> str:
    """The report of :func:`analyze` as text (the way ``qpctrl analyze`` prints it)."""
    lines: list[str] = []
    add = lines.append
    names, q = d["joint_names"], d["q"]
    add(f"qpctrl analyze: {d['model']} ({len(names)} joints)")
    limits = "inside the joint limits" if d["inside_limits"] else "OUTSIDE the joint limits"
    add(f"configuration ({limits}):")
    add("  " + "  ".join(f"{n}={v:+.4f}" for n, v in zip(names, q, strict=True)))
    m = d["mobility"]
    s = d["settings"]
    add(f"\nMobility (001 §4; {s['samples']} random closed configurations, seed {s['seed']}):")
    add(f"  Chebychev-Grübler-Kutzbach  n = l − Σc = {m['cgk']['l']} − {sum(m['cgk']['constraints'])}"
        f" = {m['cgk']['mobility']}   (eq. 14-15)")  # fmt: skip
    add(f"  rank of J_c                 n = l − rank J_c = {m['rank']['l']} − "
        f"{m['rank']['generic_rank']} = {m['rank']['mobility']}   (eq. 16-18)")  # fmt: skip
    g = m["gogu"]
    add(f"  Gogu                        n = l − (dim E1 + dim E2) + dim(E1 ∩ E2) = {g['l']} − "
        f"({g['dim_E'][0]} + {g['dim_E'][1]}) + {g['dim_intersection']} = {g['mobility']}   (eq. 19)")  # fmt: skip
    sc = m["screw"]
    add(f"  screw theory                T^r, T^l {sc['dim_T'][0]}-, {sc['dim_T'][1]}-systems; "
        f"W_r, W_l {sc['dim_W'][0]}-, {sc['dim_W'][1]}-systems; W^c a {sc['dim_W_c']}-system; object "
        f"DOF {sc['object_dof']} + {sc['internal']} internal = {sc['mobility']}   (eq. 24-32)")  # fmt: skip
    add(f"  the four methods {'agree' if m['agree'] else 'DISAGREE'}")
    mm = d["motion_mode"]
    add(f"\nMotion mode (001 §4.4.2): {mm['mode']}, {mm['dof']} DOF; constraint forces "
        f"{mm['relation']}" + (f", meeting at ({', '.join(f'{v:+.3f}' for v in mm['centre'])})"
                               if mm["centre"] else ""))  # fmt: skip
    for w in mm["constraint_wrenches"]:
        add(f"  ζ0  {_screw_line(w)}")
    for t in mm["twists"]:
        add(f"  ε   {_screw_line(t)}")
    sing = d["singularities"]
    add("\nSingularities at this configuration (001 §5; measure = smallest singular value):")
    for c in sing["limb"].values():
        add(_check_line(f"limb, {c['name']}", c))
    add(_check_line("constraint (W^c)", sing["constraint"]))
    add(f"  {'':<34} object DOF here {sing['constraint']['info']['object_dof']}")
    if sing["actuation"] is not None:
        a = sing["actuation"]
        add(_check_line(f"actuation {a['name']}", a))
        i = a["info"]
        add(f"  {'':<34} rank W^c {i['rank_W_c']}, W^a {i['rank_W_a']}, W {i['rank_W']}; "
            f"rank G_p {i['rank_G_p']}, σ_min(G_p) {_f(i['sigma_min_G_p'])}")  # fmt: skip
        for t in a["degenerate"]:
            add(f"  {'':<34} undriven: {_screw_line(t)}")
    if d["scheme_conditions"]:
        c = d["scheme_conditions"]
        add(
            "  [q1 q2 q3 q7] singular iff B ∈ Π45 or A ∈ plane(s6, B): signed distances "
            f"{_f(c['B_in_Pi45'])} m, {_f(c['A_in_plane_s6_B'])} m"
        )
    if d["loci"]:
        add("\nNAO singular loci (robot's joint convention; any value of the other joints):")
        for x in d["loci"]["limb"]:
            where = "inside" if x["inside_limits"] else f"outside by {x['margin_deg']:.2f}°"
            add(f"  limb        {x['joint']:<14} = {x['value_deg']:+8.2f}° (θ {x['theta_deg']:+8.2f}°)"
                f"  {where} [{math.degrees(x['lower']):+.1f}°, {math.degrees(x['upper']):+.1f}°]"
                f"  {x['condition']}")  # fmt: skip
        c = d["loci"]["constraint"]
        add(f"  constraint  RShoulderRoll = {c['RShoulderRoll_deg'][0]:+.2f}° and LShoulderRoll = "
            f"{c['LShoulderRoll_deg'][0]:+.2f}°  "
            f"{'inside' if c['inside_limits'] else 'outside'} the limits  ({c['condition']})")  # fmt: skip
    t = d["schemes"]
    if t is not None:
        cnt = t["counts"]
        add(f"\nActuation schemes (001 §5.2.2): {cnt['total']} choices of {t['n_actuated']} actuated "
            f"joints, {t['samples']} random closed configurations")  # fmt: skip
        add(f"  admissible {cnt['admissible']}, inadmissible {cnt['inadmissible']}")
        for k, v in cnt.items():
            if k not in ("total", "admissible", "inadmissible"):
                add(f"    {v:>4}  {k}")
        reasons: dict[str, list[str]] = {}
        for e in t["schemes"]:
            if not e["admissible"]:
                reasons.setdefault(e["reason"], []).append(e["label"])
        for reason, labels in reasons.items():
            shown = " ".join(labels[:4]) + (f" … (+{len(labels) - 4})" if len(labels) > 4 else "")
            add(f"  {shown}: {reason}")
        add(f"  {'scheme':<22}{'verdict':<14}{'G_p':>5}{'W':>4}{'W^c':>5}{'W^a':>5}")
        for e in t["schemes"]:
            verdict = "admissible" if e["admissible"] else "inadmissible"
            add(f"  {e['label']:<22}{verdict:<14}{e['rank_G_p']:>5}{e['rank_W']:>4}"
                f"{e['rank_W_c']:>5}{e['rank_W_a']:>5}")  # fmt: skip
    return "\n".join(lines)
