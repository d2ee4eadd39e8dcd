"""docs/figures/mpcc_planar_*.png: 002 §4 (Fig. 6-7) as the shipped runs and the force study.

- ``mpcc_planar_postures.png``, ``mpcc_planar_paper_force_postures.png``: the postures figure of
  the scenarios ``mpcc_planar`` (1/50 of 002's force) and ``mpcc_planar_paper_force`` (002's
  f_ext = (-5, -50, 0) N), by ``qpctrl.scenarios.plots.compliance_postures`` (the arms magnified,
  and a true-scale panel of link 3 between the walls with each run's least clearance);
- ``mpcc_planar_force_study.png``: both designs of ``mpcc_planar`` (the multi-point one and the
  object-only one) under the force's multiples up to 002's, by the chain's static equilibrium
  (``qpctrl.compliance.equilibrium_path``): the object's displacement against the design's
  linear one, the tangent stiffness's least eigenvalue on the chain's motions (0: it buckles),
  and 002's claims along the force (the object's displacements "almost the same", the virtual
  object's y_vo and rotation reduced), with each design's linear buckling load
  (``qpctrl.compliance.buckling_load``). The numbers are printed.

Run: .venv/bin/python docs/scripts/mpcc_planar_figures.py  (about 5 minutes: two 3 s runs each)
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from qpctrl.compliance import buckling_load, equilibrium_path, static_compliance
from qpctrl.scenarios import plots, spec
from qpctrl.scenarios.compliance import OBJECT_FRAME, RUNS, TITLES, CompliancePlant, run_compliance
from qpctrl.scenarios.runner import build_robot

OUT = Path(__file__).resolve().parents[1] / "figures"
#: the force's multiples of 002's (-5, -50, 0) N the study follows
LOADS = np.linspace(0.005, 1.0, 200)


def postures(name: str) -> None:
    scenario = spec.load(name)
    robot, q0 = build_robot(scenario)
    plant, runs = run_compliance(scenario, robot, q0, progress=lambda t: print(f"  {name} {t}"))
    drawn = plots.compliance_postures(plant, runs, OUT / f"{name}_postures.png")
    for r, c in zip(runs, drawn.lines.get("clearance", ()), strict=False):
        print(f"{name} {r.label}: object {np.round(r.object[-1], 5).tolist()}, virtual "
              f"{np.round(r.virtual[-1, 0], 5).tolist()}, least clearance {c * 1e3:+.3f} mm, "
              f"critical load {r.design.critical_load:.4g}")  # fmt: skip


def study() -> None:
    scenario = spec.load("mpcc_planar", ["compliance.force=[-5.0, -50.0, 0.0]"])
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)
    w = plant.wrench()
    ell = plant.length
    v = plant.virtual[0]
    model, data = robot.model, robot.model.createData()
    jid = model.getJointId(v.link)
    fid = robot.frame_id(OBJECT_FRAME)
    pin.framesForwardKinematics(model, data, q0)
    o0, L0 = data.oMf[fid].copy(), data.oMi[jid].copy()

    def measure(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin.framesForwardKinematics(model, data, q)
        M, L = data.oMf[fid], data.oMi[jid]
        obj = np.array(
            [*(M.translation - o0.translation)[:2], pin.log3(o0.rotation.T @ M.rotation)[2]]
        )
        local = L0.rotation.T @ (L.act(np.asarray(v.point)) - L0.act(np.asarray(v.point)))
        return obj, np.array([local[0], local[1], pin.log3(L0.rotation.T @ L.rotation)[2]])

    force = float(np.linalg.norm(w[:2]))
    paths, linear, crit = {}, {}, {}
    for label in RUNS:
        d = plant.designs[label]
        crit[label] = buckling_load(robot, q0, d.K, w, OBJECT_FRAME, d.joints).factor
        paths[label] = equilibrium_path(robot, q0, d.K, w, OBJECT_FRAME, LOADS, d.joints)
        C = static_compliance(robot, q0, d.K, [(v.link, v.point), OBJECT_FRAME], joints=d.joints)
        linear[label] = C[3:, 3:] @ w[[0, 1, 5]]
        p = paths[label]
        last = p.loads[p.stable][-1] if p.stable.any() else 0.0
        print(f"{label}: linear buckling load {crit[label]:.4g} x ({crit[label] * force:.3g} N); "
              f"static path stable to {last:.4g} x ({last * force:.3g} N); tangent stiffness's "
              f"least eigenvalue {p.tangent[0, 0]:.3g} at {p.loads[0]:.3g} x")  # fmt: skip
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    k = min(int(paths[r].stable.sum()) for r in RUNS)
    names = (
        "object agreement",
        "object rotation (ℓ Δφ)",
        "virtual y_vo ratio",
        "virtual φ_vo ratio",
    )
    claims: dict[str, list[float]] = {n: [] for n in names}
    for i in range(k):
        (om, vm), (oo, vo) = (measure(paths[r].q[i]) for r in RUNS)
        s = np.array([1.0, 1.0, ell])
        norm = float(np.linalg.norm(oo * s))
        claims["object agreement"].append(float(np.linalg.norm((om - oo) * s)) / norm)
        claims["object rotation (ℓ Δφ)"].append(ell * abs(om[2] - oo[2]) / norm)
        claims["virtual y_vo ratio"].append(abs(vm[1]) / abs(vo[1]))
        claims["virtual φ_vo ratio"].append(abs(vm[2]) / abs(vo[2]))
    for label, style in (("mpcc", "-"), ("object_only", "--")):
        p = paths[label]
        stable = p.stable
        f = p.loads[stable] * force
        disp = np.array([measure(q)[0] for q in p.q[stable]])
        for c, (name, col) in enumerate(
            (("dx", "tab:blue"), ("dy", "tab:orange"), ("ℓ dφ", "tab:green"))
        ):
            scale = ell if c == 2 else 1.0
            ax[0].plot(f, 1e3 * scale * disp[:, c], style, color=col,
                       label=f"{name}, {TITLES[label].split(' (')[0]}")  # fmt: skip
        ax[1].plot(f, p.tangent[stable, 0], style, color="k", label=TITLES[label])
        ax[1].axvline(crit[label] * force, ls=style, color="tab:red", lw=0.8)
    for c, col in enumerate(("tab:blue", "tab:orange", "tab:green")):
        scale = ell if c == 2 else 1.0
        ax[0].plot([0, force], [0, 1e3 * scale * linear["object_only"][c]], ":", color=col, lw=1)
    ax[0].set_title(
        f"object's displacement (mm; ℓ dφ, ℓ = {ell:.2g} m) vs force; dotted: linear", fontsize=9
    )
    ax[1].set_title(
        "tangent stiffness's least eigenvalue (N·m/rad) vs force;\nred: linear buckling loads",
        fontsize=9,
    )
    ax[1].axhline(0.0, color="0.5", lw=0.8)
    f = LOADS[:k] * force
    for name, values in claims.items():
        ax[2].plot(f, values, label=name)
    ax[2].axhline(0.1, color="tab:red", lw=0.8, ls="--")
    ax[2].axhline(1.0, color="tab:red", lw=0.8, ls=":")
    ax[2].set_ylim(0.0, 1.5)
    ax[2].set_xlim(0.0, 1.2 * float(f[-1]))
    ax[2].set_title("002's claims on both designs' static equilibria vs force, to the\nmulti-point "
                    "path's end (agreement ≤ 0.1 dashed, ratios < 1 dotted)", fontsize=9)  # fmt: skip
    for a in ax:
        a.set_xlabel("|f_ext| (N)  (002: 50.2 N, grey)")
        a.axvline(force, color="0.3", lw=1.0)
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "mpcc_planar_force_study.png", dpi=110)
    plt.close(fig)
    hold = [i for i in range(k) if claims["object agreement"][i] <= 0.1
            and claims["object rotation (ℓ Δφ)"][i] <= 0.1
            and claims["virtual y_vo ratio"][i] < 1 and claims["virtual φ_vo ratio"][i] < 1]  # fmt: skip
    first_fail = next((i for i in range(k) if i not in hold), k)
    print(f"claims hold on the static path up to {LOADS[first_fail - 1] * force if first_fail else 0:.3g} N "
          f"(first failing at {LOADS[first_fail] * force if first_fail < len(LOADS) else float('nan'):.3g} N)")  # fmt: skip
    for i in (0, 3, 9, 19, k - 1):
        if i < k:
            print(
                f"  {LOADS[i] * force:.3g} N: "
                + ", ".join(f"{n} {v[i]:.3g}" for n, v in claims.items())
            )


def main() -> None:
    which = sys.argv[1:] or ["study", "mpcc_planar", "mpcc_planar_paper_force"]
    if "study" in which:
        study()
    for name in ("mpcc_planar", "mpcc_planar_paper_force"):
        if name in which:
            postures(name)


if __name__ == "__main__":
    main()
