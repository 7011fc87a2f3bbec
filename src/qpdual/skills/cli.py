"""``qpdual learn``: teach one skill from a demonstration file into a skill library folder.

Examples::

    qpdual learn dmp pick_and_place.csv --library skills/ --name pick_and_place
    qpdual learn pose_dmp pick_and_raise.csv --library skills/ --name pick_and_raise
    qpdual learn obstacle_avoidance obstacle_reckless.npz --reference pick_and_place.csv \\
        --library skills/ --name avoid_reckless --json
    qpdual learn force_grasp grasp_hold.csv --library skills/ --name hold
    qpdual learn distance_grasp --parcel-width 0.2 --grasp-points "0,-0.1,0;0,0.1,0" \\
        --library skills/ --name hold_distance

Demonstrations are preprocessed as in the paper's iCub experiment (outlier removal, low-pass
at ``--cutoff`` Hz, ``--planar`` PCA projection for obstacle avoidance). Errors name the file,
the field and what was expected, and leave the library untouched (exit status 2).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.skills.demonstrations import DemonstrationError, load_demonstration
from qpdual.skills.library import KINDS, ROLES, LibraryError, SkillLibrary, to_record


def add_learn_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``learn`` subcommand on an argparse subparsers object."""
    p = sub.add_parser("learn", help="learn a skill from a demonstration into a skill library",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=KINDS, help="skill kind")
    p.add_argument("demonstration", nargs="?", help="demonstration file (.csv or .npz); not for distance_grasp")
    p.add_argument("--library", required=True, help="skill library folder (created if missing)")
    p.add_argument("--name", required=True, help="skill name (letters, digits, _ and -)")
    p.add_argument("--role", choices=ROLES, help="absolute or relative (default by kind)")
    p.add_argument("--basis", type=int, default=50, help="number of RBF basis functions (default 50)")
    p.add_argument("--cutoff", type=float, default=5.0, help="low-pass cutoff [Hz]; 0 disables (default 5)")
    p.add_argument("--no-outliers", action="store_true", help="skip the outlier filter")
    p.add_argument("--planar", action="store_true", help="project onto the first two principal components")
    p.add_argument("--reference", help="obstacle_avoidance: the obstacle-free demonstration")
    p.add_argument("--reference-skill", help="obstacle_avoidance: an obstacle-free dmp skill already in the library")
    p.add_argument("--gain", type=float, help="grasp skills: K (force [m/(s*N)], default 0.002; distance [1/s], default 5)")
    p.add_argument("--parcel-width", type=float, help="distance_grasp: parcel width along the grasp axis [m]")
    p.add_argument("--grasp-points", help="distance_grasp: 'x,y,z;x,y,z' left and right grasp points in the object frame [m]")
    p.add_argument("--squeeze-depth", type=float, default=0.0, help="distance_grasp: D_d this far inside the surface [m]")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="PNG",
                   help="obstacle_avoidance: also draw the demonstration against the learned behaviour "
                   "(default <library>/<name>_learned.png)")
    p.set_defaults(func=run_learn)
    return p


def _load(path: str, args: argparse.Namespace, projection: Any = None) -> tuple[Any, Any]:
    from qpdual.skills.preprocessing import preprocess

    demo = load_demonstration(path)
    cutoff = args.cutoff if args.cutoff and args.cutoff > 0 else None
    return preprocess(demo, outliers=not args.no_outliers, cutoff_hz=cutoff, planar=args.planar and projection is None,
                      projection=projection)


def _sha(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def learn(args: argparse.Namespace) -> dict[str, Any]:
    """Learn the skill described by ``args`` and save it; returns the report (raises on bad input)."""
    from qpdual.skills.dmp import learn_dmp
    from qpdual.skills.grasp_maintenance import learn_distance_grasp, learn_force_grasp
    from qpdual.skills.obstacle_avoidance import learn_obstacle_avoidance
    from qpdual.skills.quaternion_dmp import learn_pose_dmp, learn_quaternion_dmp

    kind = args.kind
    diagnostics: dict[str, Any] = {}
    provenance: dict[str, Any] = {}
    if kind == "distance_grasp":
        if args.parcel_width is None or args.grasp_points is None:
            raise DemonstrationError("arguments", "--parcel-width/--grasp-points", "both, for distance_grasp")
        try:
            points = np.array([[float(v) for v in row.split(",")] for row in args.grasp_points.split(";")])
        except ValueError:
            raise DemonstrationError("--grasp-points", "grasp_points", "'x,y,z;x,y,z' numbers", repr(args.grasp_points)) from None
        skill = learn_distance_grasp(args.parcel_width, points, squeeze_depth=args.squeeze_depth,
                                     **({} if args.gain is None else {"K": args.gain}))
        diagnostics = skill.diagnostics
        provenance = {"parcel_width_m": args.parcel_width, "grasp_points_m": points.tolist()}
    else:
        if not args.demonstration:
            raise DemonstrationError("arguments", "demonstration", f"a demonstration file for {kind}")
        provenance = {"demonstration": str(args.demonstration), "demonstration_sha256": _sha(args.demonstration)
                      if Path(args.demonstration).is_file() else None}
        if kind == "force_grasp":
            demo = load_demonstration(args.demonstration)
            skill = learn_force_grasp(demo, **({} if args.gain is None else {"K": args.gain}))
            diagnostics = skill.diagnostics
        elif kind == "obstacle_avoidance":
            demo, projection = _load(args.demonstration, args)
            if bool(args.reference) == bool(args.reference_skill):
                raise DemonstrationError("arguments", "--reference/--reference-skill", "exactly one obstacle-free reference")
            if args.reference:
                reference, _ = _load(args.reference, args, projection)
                provenance["reference"] = str(args.reference)
            else:
                if args.planar:
                    raise DemonstrationError("arguments", "--planar", "a --reference demonstration (a stored skill has no plane)")
                lib = SkillLibrary(args.library, create=False)
                reference = lib.load(args.reference_skill)
                provenance["reference_skill"] = args.reference_skill
            fit = learn_obstacle_avoidance(demo, reference, n_basis=args.basis)
            skill = fit.skill
            diagnostics = {"initial_gamma": fit.initial_gamma, "initial_beta": fit.initial_beta, **fit.diagnostics}
        else:
            demo, _ = _load(args.demonstration, args)
            if kind == "dmp":
                skill = learn_dmp(demo, args.basis)
            elif kind == "quaternion_dmp":
                skill = learn_quaternion_dmp(demo, args.basis)
            else:
                skill = learn_pose_dmp(demo, args.basis)
    # Only now, with a learned skill, touch the library.
    library = SkillLibrary(args.library)
    path = library.save(args.name, skill, role=args.role, provenance=provenance)
    record = library.info(args.name)
    _, params, arrays = to_record(skill)
    return {
        "name": args.name, "kind": kind, "role": record["role"], "library": str(library.folder),
        "file": str(path), "parameters": params, "arrays": {k: list(v.shape) for k, v in arrays.items()},
        "diagnostics": json.loads(json.dumps(diagnostics, default=float)),
    }


_UNITS = {"gamma": "1/s", "beta": "1/rad", "F_d": "N", "D_d": "m", "tau": "s", "position_tau": "s", "orientation_tau": "s"}


def run_learn(args: argparse.Namespace) -> int:
    try:
        report = learn(args)
    except (DemonstrationError, LibraryError) as exc:
        print(f"qpdual learn: error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "plot", None) is not None:
        if args.kind != "obstacle_avoidance":
            print("qpdual learn: error: --plot: only for obstacle_avoidance skills", file=sys.stderr)
            return 2
        from qpdual.evaluation.figures import plot_learned_skill  # the plot lives with the figures

        report["plot"] = str(plot_learned_skill(args, report))
    if args.json:
        print(json.dumps(report, indent=1, sort_keys=True))
        return 0
    print(f"learned {report['kind']} skill '{report['name']}' ({report['role']}) -> {report['file']}")
    for key, value in report["parameters"].items():
        unit = _UNITS.get(key, "")
        if key == "K":
            unit = "m/(s*N)" if report["kind"] == "force_grasp" else "1/s"
        print(f"  {key:>18} = {value:.6g} {unit}".rstrip())
    for key, shape in report["arrays"].items():
        print(f"  {key:>18} : array {tuple(shape)}")
    for key, value in report["diagnostics"].items():
        print(f"  {key:>18} ~ {value}")
    if "plot" in report:
        print(f"  plot: {report['plot']}")
    return 0
