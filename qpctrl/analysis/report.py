"""The closed chain's kinematic analysis as one report (what ``qpctrl analyze`` prints).

:func:`analyze` gathers 001's analysis of a robot at one configuration into a JSON-serialisable dict:
the mobility four ways (§4.1-4.4), the object's motion mode (§4.4.2), the limb, constraint and
actuation singularity checks (§5), the singular loci and scheme conditions the robot's model
declares (``robot.facts``: the NAO's, derived in its own joint convention), the table of every
actuation scheme (§5.2.2) with its counts when there are not too many, and the schemes with as many
actuators on each arm (§5.2.2's "one hundred" symmetric schemes on the NAO) beside the paper's
statement. :func:`format_report` turns that dict into text.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from qpctrl.linalg import RTOL
from qpctrl.models import Robot
from qpctrl.records import to_jsonable

from .loci import constraint_loci, limb_loci, scheme_conditions
from .mobility_methods import mobility, motion_mode
from .schemes import actuation_schemes, per_arm_schemes, scheme_count
from .screws import chain_screws
from .singularity import singularities

#: largest number of schemes the table enumerates (C(nq, n_a)); beyond it the table is skipped
MAX_SCHEMES = 5000
#: the text lists every scheme up to this many, beyond it the inadmissible ones only
MAX_LISTED = 300
#: 001 §5.2.2's statement the per-arm section is printed beside
PAPER_SYMMETRIC = (
    '001 §5.2.2: "Since it is possible to actuate any four of the ten joints there are 210 possible '
    "actuation schemes. By excluding non-symmetrical actuation schemes, one hundred actuation "
    'schemes remain."'
)


def analyze(
    robot: Robot,
    q: Sequence[float] | np.ndarray | None = None,
    scheme: Sequence[str | int] | None = None,
    samples: int = 5,
    seed: int = 0,
    rtol: float = RTOL,
    table: bool = True,
    max_schemes: int = MAX_SCHEMES,
    per_arm: int | None = None,
) -> dict[str, Any]:
    """The analysis of ``robot`` at ``q`` (default: its grasp configuration; where the loop does not
    close at q the grasp is re-taken there) as a JSON-serialisable dict.

    Keys: ``model``, ``joint_names``, ``q`` (the closed configuration analysed), ``inside_limits``,
    ``settings``; ``mobility`` (``cgk``, ``rank``, ``gogu``, ``screw``, ``agree``; the sampled
    methods use ``samples`` random closed configurations from ``seed``); ``motion_mode``;
    ``singularities`` (``limb`` per chain, ``constraint``, ``actuation`` for ``scheme``: joint names,
    1-based numbers or "q7"; by default the scheme the model declares, ``robot.facts``, none for a
    URDF robot); ``loci`` (the singular sets the model declares, each verified on the model; None
    without); ``scheme_conditions`` (the model's singularity conditions of the scheme, if it declares
    them); ``schemes`` (every actuation scheme classified, with ``counts``; None when ``table`` is
    False or there are more than ``max_schemes``: ``scheme_count`` says how many, and ``--scheme``
    checks one); ``per_arm``: the schemes with ``per_arm`` actuators on each arm
    (:func:`~.schemes.per_arm_schemes`: 001's one hundred symmetric schemes, two per arm on the
    NAO, and the mirrored ones among them), by default (None) for the count that makes G_p square
    where there is one ((nq − 6) / 2), skipped where not or without ``table``; an explicit count
    that does not fit is a ValueError naming ``per_arm``.
    """
    q0 = robot.q_grasp if q is None else robot.check_configuration(q)
    cs = chain_screws(robot, q0, rtol)
    held, qc = cs.robot, cs.q
    facts = robot.facts
    if scheme is None and facts.default_scheme is not None:
        scheme = facts.default_scheme
    act = None if scheme is None else held.joint_indices(scheme, "scheme")
    sing = singularities(held, qc, None if act is None else [i + 1 for i in act], rtol)
    mode = motion_mode(held, qc, rtol)
    count = scheme_count(robot)
    out: dict[str, Any] = {
        "model": robot.name,
        "joint_names": held.joint_names,
        "q": qc,
        "q_deg": np.degrees(qc),
        "inside_limits": bool(
            np.all(qc >= held.lower - 1e-12) and np.all(qc <= held.upper + 1e-12)
        ),
        "settings": {"samples": samples, "seed": seed, "rtol": rtol},
        "mobility": mobility(robot, samples, seed, rtol),
        "motion_mode": mode,
        "singularities": sing,
        "loci": None,
        "scheme": None if act is None else [i + 1 for i in act],
        "scheme_conditions": None,
        "scheme_count": count,
        "n_actuated": robot.nq - len(robot.loop_rows),
        "schemes": None,
        "per_arm": None,
    }
    if facts.limb_loci:
        loci = limb_loci(held)
        out["loci"] = {"limb": loci, "constraint": constraint_loci(held, loci)}
    if act is not None:
        out["scheme_conditions"] = scheme_conditions(held, qc, [i + 1 for i in act])
    out["schemes_skipped"] = (
        None if not table or count <= max_schemes else f"{count} schemes, more than {max_schemes}"
    )
    if table and 0 < count <= max_schemes:
        out["schemes"] = actuation_schemes(robot, samples, seed, rtol=rtol)
    k = per_arm
    if k is None and table and (robot.nq - len(robot.loop_rows)) % 2 == 0:
        k = (robot.nq - len(robot.loop_rows)) // 2
    if k is not None:
        try:
            split = per_arm_schemes(robot, k, samples, seed, rtol, table=out["schemes"],
                                    max_schemes=max_schemes)  # fmt: skip
        except ValueError:
            if per_arm is not None:  # asked for: the caller hears why
                raise
        else:
            out["per_arm"] = {"paper": PAPER_SYMMETRIC, "table": split}
    return dict(to_jsonable(out))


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


def label(joints: Sequence[int]) -> str:
    """The papers' "[q1 q2 q3 q7]" for 1-based joint numbers."""
    return "[" + " ".join(f"q{j}" for j in joints) + "]"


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
        add(f"  {'':<34} the model's conditions of {label(d['scheme'])} (signed distances, m; "
            "singular where one is 0):")  # fmt: skip
        add(f"  {'':<34} " + ", ".join(f"{k} {_f(v)}" for k, v in c.items()))
    if d["loci"]:
        add("\nSingular loci the model declares (robot's joint convention; any value of the other "
            "joints; measure on the locus):")  # fmt: skip
        for x in d["loci"]["limb"]:
            where = "inside" if x["inside_limits"] else f"outside by {x['margin_deg']:.2f}°"
            ok = "" if x["verified"] else "  NOT VERIFIED on the model"
            add(f"  limb        {x['joint']:<14} = {x['value_deg']:+8.2f}° (θ {x['theta_deg']:+8.2f}°)"
                f"  {where} [{math.degrees(x['lower']):+.1f}°, {math.degrees(x['upper']):+.1f}°]"
                f"  measure {_f(x['measure'])}  {x['condition']} ({x['source']}){ok}")  # fmt: skip
        for c in d["loci"]["constraint"]:
            on = " and ".join(f"{j} = {c['values_deg'][j][0]:+.2f}°" for j in c["joints"])
            add(f"  constraint  {on}  {'inside' if c['inside_limits'] else 'outside'} the limits"
                f"  ({c['condition']})")  # fmt: skip
    t = d["schemes"]
    if t is None and d["schemes_skipped"]:
        example = ",".join(str(k) for k in range(1, d["n_actuated"] + 1))
        add(f"\nActuation schemes (001 §5.2.2): {d['scheme_count']} choices of {d['n_actuated']} "
            f"actuated joints, more than the table enumerates ({MAX_SCHEMES}); check one with "
            f"--scheme (e.g. --scheme {example}) or qpctrl.analysis.actuation_scheme")  # fmt: skip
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
        rows = t["schemes"]
        listed = rows if len(rows) <= MAX_LISTED else [e for e in rows if not e["admissible"]]
        if len(listed) < len(rows):
            add(
                f"  (the {len(rows) - len(listed)} admissible schemes are not listed; --json has all)"
            )
        width = max([22, *(len(e["label"]) + 2 for e in listed)])
        add(f"  {'scheme':<{width}}{'verdict':<14}{'G_p':>5}{'W':>4}{'W^c':>5}{'W^a':>5}")
        for e in listed:
            verdict = "admissible" if e["admissible"] else "inadmissible"
            add(f"  {e['label']:<{width}}{verdict:<14}{e['rank_G_p']:>5}{e['rank_W']:>4}"
                f"{e['rank_W_c']:>5}{e['rank_W_a']:>5}")  # fmt: skip
    if d.get("per_arm"):
        lines.extend(_per_arm_lines(d["per_arm"], d["schemes"]))
    return "\n".join(lines)


def _per_arm_lines(section: dict[str, Any], full: dict[str, Any] | None) -> list[str]:
    """The per-arm schemes' section (001 §5.2.2's hundred symmetric schemes) beside the paper;
    ``full``: the full table, for the paper's examples outside the section."""
    t = section["table"]
    k, cnt, mc = t["per_arm"], t["counts"], t["mirrored_counts"]
    rows = t["schemes"]
    nao = t["model"] == "nao_t14"  # (001's robot: its counts and examples)
    out = [
        f"\nActuation schemes with {k} actuators on each arm (001 §5.2.2's symmetric schemes), "
        f"{t['samples']} random closed configurations:",
        f"  {section['paper']}",
        f'  we read "symmetric" as {k} actuators on each arm: {cnt["total"]} schemes'
        + (
            " (C(5, 2)² = 100, the paper's count: the only reading that gives it; the mirrored "
            f"reading, the same joints of both arms, gives {mc['total']}; a scheme and its mirror "
            "image counted once, (210 + 10) / 2 = 110)"
            if nao
            else ""
        ),
        f"  admissible {cnt['admissible']}, inadmissible {cnt['inadmissible']}",
    ]
    for key, v in cnt.items():
        if key not in ("total", "admissible", "inadmissible"):
            out.append(f"    {v:>4}  {key}")
    reasons: dict[str, list[str]] = {}
    for e in rows:
        if not e["admissible"]:
            reasons.setdefault(e["reason"], []).append(e["label"])
    for reason, labels in reasons.items():
        shown = " ".join(labels[:4]) + (f" … (+{len(labels) - 4})" if len(labels) > 4 else "")
        out.append(f"  {shown}: {reason}")
    mirrored = {tuple(m) for m in t["mirrored"]}
    good = [e["label"] for e in rows if e["admissible"] and tuple(e["actuated"]) in mirrored]
    out.append(
        f"  mirrored (the same joints of both arms): {mc['total']}, admissible {mc['admissible']}"
        + (f" ({' '.join(good)})" if good else "")
        + f", inadmissible {mc['inadmissible']}"
    )
    by = {e["label"]: e for e in rows}
    every = {e["label"]: e for e in full["schemes"]} if full else {}
    for example, which in (("[q1 q2 q6 q7]", "Example 1"), ("[q1 q2 q3 q7]", "Example 2")):
        if nao:
            e = by.get(example)
            f = every.get(example)
            out.append(
                f"  001's {which} {example}: "
                + (f"among them, {e['verdict']}" if e else f"not among them (not {k} per arm")
                + ("" if e else f"; in the full table {f['verdict']})" if f else ")")
            )
    return out
