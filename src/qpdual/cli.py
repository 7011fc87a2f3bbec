"""The ``qpdual`` command line: one subcommand per stage."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _cmd_demo(args: argparse.Namespace) -> int:
    from qpdual.sim.scene import Scene

    scene = Scene.from_defaults()
    scene.step(args.steps)
    print(f"stepped the MuJoCo scene {args.steps} times ({scene.time:.3f} s simulated)")
    for side in ("left", "right"):
        pose = scene.hand_pose(side)
        p = pose[:3, 3]
        print(f"{side:>5} hand in root_link: position [{p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f}] m")
        print("       rotation " + " ".join(f"[{r[0]:+.3f} {r[1]:+.3f} {r[2]:+.3f}]" for r in pose[:3, :3]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="qpdual", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main demonstration")
    demo.add_argument("--steps", type=int, default=500, help="physics steps to run")
    demo.set_defaults(func=_cmd_demo)
    __import__("qpdual.skills.cli", fromlist=["add_learn_parser"]).add_learn_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
