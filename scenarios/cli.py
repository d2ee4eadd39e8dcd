"""The ``qpctrl`` command line.

``qpctrl demo`` prints the closed-chain analysis of the NAO T14 dual arm (the README's main job until
the browser UI exists): mobility of ``nao_t14`` and ``nao_t14_passive_grasp`` by the rank of J_c over
random closed configurations (eq. 15 of 000) and the verdicts on the actuation schemes of 001 §5.2.2.
``qpctrl models`` lists the shipped models. Exit codes: 0 ok, 1 a check failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from qpctrl.analysis import actuation_scheme, mobility
from qpctrl.models import available, load

_EXPECTED_MOBILITY = {"nao_t14": 4, "nao_t14_passive_grasp": 6}
_SCHEMES = (((1, 2, 3, 7), True), ((1, 2, 6, 7), False))


def demo(samples: int, seed: int) -> int:
    """Print the analysis; return 1 if a result differs from the papers' (000 eq. 16, 001 §5.2.2)."""
    ok = True
    print("qpctrl: closed-chain analysis of the NAO T14 dual arm holding one object")
    print(
        f"(rank of J_c = [0J11 -0J10] over {samples} random closed configurations, seed {seed})\n"
    )
    print(f"{'model':<24}{'joints l':>9}{'rank J_c':>10}{'mobility n':>12}   paper")
    for name, expected in _EXPECTED_MOBILITY.items():
        mob = mobility(load(name), samples=samples, seed=seed)
        ok &= mob.mobility == expected
        print(f"{name:<24}{mob.l:>9}{mob.generic_rank:>10}{mob.mobility:>12}   {expected}")
    print(
        "\nActuation schemes of nao_t14 (q_p = the other joints; G = -G_p^-1 G_a, eq. 11 of 000):"
    )
    robot = load("nao_t14")
    for scheme, usable in _SCHEMES:
        rep = actuation_scheme(robot, scheme, samples=samples, seed=seed)
        ok &= rep.usable == usable
        label = "q_a = [" + " ".join(f"q{j}" for j in scheme) + "]"
        print(
            f"  {label:<22} {rep.verdict:<34} G_p invertible at {rep.invertible}/{rep.samples}, "
            f"rank G_p {rep.rank_G_p}/{rep.size_G_p}   ({', '.join(rep.actuated)})"
        )
    if not ok:
        print("\nMISMATCH with the papers' results", file=sys.stderr)
    return 0 if ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="qpctrl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_demo = sub.add_parser(
        "demo", help="print the NAO closed chain's mobility and actuation verdicts"
    )
    p_demo.add_argument(
        "--samples", type=int, default=50, help="random closed configurations (default 50)"
    )
    p_demo.add_argument("--seed", type=int, default=0)
    sub.add_parser("models", help="list the shipped models")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad input already
        return int(exc.code or 0)
    if args.command == "demo":
        if args.samples < 1:
            print(f"qpctrl demo: --samples must be ≥ 1, got {args.samples}", file=sys.stderr)
            return 2
        return demo(args.samples, args.seed)
    for name in available():
        robot = load(name)
        print(
            f"{name:<24} {robot.nq} joints, loop {robot.loop}, passive {list(robot.passive) or '-'}"
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
