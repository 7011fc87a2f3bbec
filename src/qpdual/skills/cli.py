"""``qpdual learn``: teach one skill from a demonstration file into a skill library folder.

Examples::

    qpdual learn dmp pick_and_place.csv --library skills/ --name pick_and_place
    qpdual learn dmp take1.csv take2.csv take3.npz --library skills/ --name pick_and_place
    qpdual learn pose_dmp pick_and_raise.csv --library skills/ --name pick_and_raise
    qpdual learn obstacle_avoidance obstacle_reckless.npz --reference pick_and_place.csv \\
        --library skills/ --name avoid_reckless --json
    qpdual learn force_grasp grasp_hold.csv --library skills/ --name hold
    qpdual learn distance_grasp --parcel-width 0.2 --grasp-points "0,-0.1,0;0,0.1,0" \\
        --library skills/ --name hold_distance

Demonstrations are preprocessed as in the paper's iCub experiment (outlier removal, low-pass
at ``--cutoff`` Hz, by default only for obstacle avoidance, ``--planar`` PCA projection); the DMP
fit smooths by itself (a minimum-jerk smoothing spline). Several files for one ``dmp`` skill are
time-normalised and fitted together; their spread is stored with the skill. Files beyond the
limits (``--max-file-mb``, ``--max-duration``, ``--max-position``) are refused early. Errors name
the file, the field and what was expected, and leave the library untouched (exit status 2).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.skills.demonstrations import (
    DEFAULT_LIMITS,
    DemonstrationError,
    DemonstrationLimits,
    load_demonstration,
)
from qpdual.skills.library import (
    KINDS,
    ROLES,
    LibraryError,
    SkillLibrary,
    check_skill_name,
    to_record,
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written, and every option's default in ``--help`` (``(default:
    X)``) unless its help already names it; flags and options without a default say none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text or default is None or default is argparse.SUPPRESS
                or isinstance(default, bool) or not action.option_strings
                or isinstance(action, argparse._CountAction)):
            return text
        return text + " (default: %(default)s)"


def add_learn_parser(sub: Any, parents: Any = ()) -> argparse.ArgumentParser:
    """Register the ``learn`` subcommand on an argparse subparsers object."""
    p = sub.add_parser("learn", help="learn a skill from a demonstration into a skill library",
                       description=__doc__, formatter_class=HelpFormatter, parents=list(parents))
    p.add_argument("kind", choices=KINDS, help="skill kind")
    p.add_argument("demonstration", nargs="*", metavar="DEMONSTRATION",
                   help="demonstration file(s) (.csv or .npz); several for one dmp skill (time-normalised, their "
                        "spread is stored); none for distance_grasp")
    p.add_argument("--library", required=True, help="skill library folder (created if missing)")
    p.add_argument("--name", required=True, help="skill name (letters, digits, _ and -)")
    p.add_argument("--role", choices=ROLES, help="absolute or relative (default by kind)")
    p.add_argument("--basis", type=int, default=50, help="number of RBF basis functions (default 50)")
    p.add_argument("--cutoff", type=float, default=None,
                   help="low-pass cutoff [Hz]; 0 disables (default: 5 for obstacle_avoidance, none for the DMP "
                        "kinds, whose fit smooths by itself)")
    p.add_argument("--no-outliers", action="store_true", help="skip the outlier filter")
    p.add_argument("--planar", action="store_true", help="project onto the first two principal components")
    p.add_argument("--reference", help="obstacle_avoidance: the obstacle-free demonstration")
    p.add_argument("--reference-skill", help="obstacle_avoidance: an obstacle-free dmp skill already in the library")
    p.add_argument("--gamma-max", type=float, default=1e5,
                   help="obstacle_avoidance: upper bound of gamma for the fit [1/s] (default 1e5); a fit that stops "
                        "there is flagged (at_bound, warning)")
    p.add_argument("--gain", type=float, help="grasp skills: K (force [m/(s*N)], default 0.002; distance [1/s], default 5)")
    p.add_argument("--parcel-width", type=float, help="distance_grasp: parcel width along the grasp axis [m]")
    p.add_argument("--grasp-points", help="distance_grasp: 'x,y,z;x,y,z' left and right grasp points in the object frame [m]")
    p.add_argument("--squeeze-depth", type=float, default=0.0, help="distance_grasp: D_d this far inside the surface [m]")
    p.add_argument("--max-file-mb", type=float, default=DEFAULT_LIMITS.max_bytes / 2**20,
                   help=f"refuse demonstration files above this size [MiB] (default {DEFAULT_LIMITS.max_bytes / 2**20:g})")
    p.add_argument("--max-duration", type=float, default=DEFAULT_LIMITS.max_duration_s,
                   help=f"refuse demonstrations longer than this [s] (default {DEFAULT_LIMITS.max_duration_s:g})")
    p.add_argument("--max-position", type=float, default=DEFAULT_LIMITS.max_position_m,
                   help=f"refuse coordinates beyond this [m] (default {DEFAULT_LIMITS.max_position_m:g}: an order of "
                        "magnitude beyond any arm's reach)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", nargs="?", const="", default=None, metavar="PNG",
                   help="obstacle_avoidance: also draw the demonstration against the learned behaviour "
                   "(default <library>/<name>_learned.png)")
    p.set_defaults(func=run_learn)
    return p


#: Default low-pass cutoff [Hz] per kind when ``--cutoff`` is not given. The DMP kinds need none:
#: their fit smooths by itself (minimum-jerk smoothing spline, :func:`qpdual.skills.preprocessing.
#: smooth_derivatives`), which a low-pass in front would only hinder (it leaves correlated noise that
#: cross-validation cannot tell from motion). Obstacle avoidance matches positions and keeps 5 Hz.
DEFAULT_CUTOFF_HZ = {"obstacle_avoidance": 5.0}


def preprocess_for_kind(kind: str, demo: Any, args: argparse.Namespace, projection: Any = None) -> tuple[Any, Any]:
    """The default preprocessing of ``qpdual learn KIND`` (module doc): outliers, low-pass, plane."""
    from qpdual.skills.preprocessing import preprocess

    cutoff = DEFAULT_CUTOFF_HZ.get(kind) if args.cutoff is None else args.cutoff
    cutoff = cutoff if cutoff and cutoff > 0 else None
    return preprocess(demo, outliers=not args.no_outliers, cutoff_hz=cutoff, planar=args.planar and projection is None,
                      projection=projection)


def _load(path: str, args: argparse.Namespace, projection: Any = None) -> tuple[Any, Any]:
    return preprocess_for_kind(args.kind, load_demonstration(path, limits=_limits(args)), args, projection)


def _limits(args: argparse.Namespace) -> DemonstrationLimits:
    """The file limits ``qpdual learn`` applies (its ``--max-*`` options)."""
    values = {"max_bytes": getattr(args, "max_file_mb", None), "max_duration_s": getattr(args, "max_duration", None),
              "max_position_m": getattr(args, "max_position", None)}
    for option, value in (("--max-file-mb", values["max_bytes"]), ("--max-duration", values["max_duration_s"]),
                          ("--max-position", values["max_position_m"])):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise DemonstrationError("arguments", option, "a positive number", repr(value))
    return DemonstrationLimits(
        max_bytes=DEFAULT_LIMITS.max_bytes if values["max_bytes"] is None else int(values["max_bytes"] * 2**20),
        max_duration_s=values["max_duration_s"] or DEFAULT_LIMITS.max_duration_s,
        max_position_m=values["max_position_m"] or DEFAULT_LIMITS.max_position_m,
    )


def _sha(path: str) -> str:
    """SHA-256 of a file (read in chunks; called only once the file has loaded within the limits)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def learn(args: argparse.Namespace) -> dict[str, Any]:
    """Learn the skill described by ``args`` and save it; returns the report (raises on bad input)."""
    from qpdual.skills.dmp import learn_dmp
    from qpdual.skills.grasp_maintenance import learn_distance_grasp, learn_force_grasp
    from qpdual.skills.obstacle_avoidance import learn_obstacle_avoidance
    from qpdual.skills.quaternion_dmp import learn_pose_dmp, learn_quaternion_dmp
    from qpdual.skills.spread import DemonstrationSpread

    kind = args.kind
    check_skill_name(args.name)
    basis = getattr(args, "basis", 50)
    if isinstance(basis, bool) or not isinstance(basis, int) or basis < 2:
        raise DemonstrationError("arguments", "--basis", "an integer number of basis functions >= 2", repr(basis))
    cutoff = getattr(args, "cutoff", None)
    if cutoff is not None and not (np.isfinite(cutoff) and cutoff >= 0):
        raise DemonstrationError("arguments", "--cutoff", "a cutoff >= 0 Hz (0 disables the low-pass)", repr(cutoff))
    diagnostics: dict[str, Any] = {}
    provenance: dict[str, Any] = {}
    spread = None
    if kind == "distance_grasp":
        if args.parcel_width is None or args.grasp_points is None:
            raise DemonstrationError("arguments", "--parcel-width/--grasp-points", "both, for distance_grasp")
        try:
            points = np.array([[float(v) for v in row.split(",")] for row in args.grasp_points.split(";")])
        except ValueError:
            raise DemonstrationError("--grasp-points", "grasp_points", "'x,y,z;x,y,z' numbers", repr(args.grasp_points)) from None
        skill: Any = learn_distance_grasp(args.parcel_width, points, squeeze_depth=args.squeeze_depth,
                                     **({} if args.gain is None else {"K": args.gain}))
        diagnostics = skill.diagnostics
        provenance = {"parcel_width_m": args.parcel_width, "grasp_points_m": points.tolist()}
    else:
        files = [args.demonstration] if isinstance(args.demonstration, str) else list(args.demonstration or [])
        if not files:
            raise DemonstrationError("arguments", "demonstration", f"a demonstration file for {kind}")
        if len(files) > 1 and kind not in ("dmp", "quaternion_dmp", "pose_dmp"):
            raise DemonstrationError("arguments", "demonstration",
                                     f"one demonstration file for {kind} (several: the DMP kinds)", f"{len(files)} files")
        if kind == "force_grasp":
            demo = load_demonstration(files[0], limits=_limits(args))
            skill = learn_force_grasp(demo, **({} if args.gain is None else {"K": args.gain}))
            diagnostics = skill.diagnostics
        elif kind == "obstacle_avoidance":
            demo, projection = _load(files[0], args)
            if bool(args.reference) == bool(args.reference_skill):
                raise DemonstrationError("arguments", "--reference/--reference-skill", "exactly one obstacle-free reference")
            if args.reference:
                # the reference is processed as ``qpdual learn dmp`` would (the skill it stands for)
                reference, _ = preprocess_for_kind("dmp", load_demonstration(args.reference, limits=_limits(args)), args,
                                                   projection)
                provenance["reference"] = str(args.reference)
                provenance["reference_sha256"] = _sha(args.reference)
            else:
                if args.planar:
                    raise DemonstrationError("arguments", "--planar", "a --reference demonstration (a stored skill has no plane)")
                lib = SkillLibrary(args.library, create=False)
                reference = lib.load(args.reference_skill)
                provenance["reference_skill"] = args.reference_skill
            gamma_max = 1e5 if getattr(args, "gamma_max", None) is None else args.gamma_max
            if not (np.isfinite(gamma_max) and gamma_max > 1.0):
                raise DemonstrationError("arguments", "--gamma-max", "a finite bound above 1 1/s", repr(gamma_max))
            fit = learn_obstacle_avoidance(demo, reference, n_basis=args.basis, gamma_bounds=(1.0, gamma_max))
            skill = fit.skill
            diagnostics = {"initial_gamma": fit.initial_gamma, "initial_beta": fit.initial_beta, **fit.diagnostics}
        else:
            demos = [_load(f, args)[0] for f in files]
            several = demos if len(demos) > 1 else demos[0]
            if kind == "dmp":
                skill = learn_dmp(several, args.basis)
            elif kind == "quaternion_dmp":
                skill = learn_quaternion_dmp(several, args.basis)
            else:
                skill = learn_pose_dmp(several, args.basis)
            spread = DemonstrationSpread.from_demonstrations(demos)
            diagnostics = {"demonstrations": len(demos), "durations_s": spread.duration.tolist(),
                           "spread_max_std_m": float(np.max(spread.std()))}
        provenance["demonstration" if len(files) == 1 else "demonstrations"] = files[0] if len(files) == 1 else files
        provenance["demonstration_sha256" if len(files) == 1 else "demonstrations_sha256"] = (
            _sha(files[0]) if len(files) == 1 else [_sha(f) for f in files])
    # Only now, with a learned skill, touch the library; a save that fails leaves no new
    # library behind (no folder holding only library.json).
    folder = Path(args.library)
    folder_existed, marker_existed = folder.exists(), (folder / "library.json").exists()
    try:
        library = SkillLibrary(args.library)
        path = library.save(args.name, skill, role=args.role, provenance=provenance, spread=spread)
    except BaseException:
        if not marker_existed:
            (folder / "library.json").unlink(missing_ok=True)
            if not folder_existed and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        raise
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
        if key == "identifiability":
            print(_identifiability_line(value))
        elif key == "warning":
            print(f"  WARNING: {value}")
        else:
            print(f"  {key:>18} ~ {value}")
    if "plot" in report:
        print(f"  plot: {report['plot']}")
    return 0


def _identifiability_line(r: dict[str, Any]) -> str:
    """One line on how well gamma and beta are determined (the JSON has the whole profile)."""
    good = r["equally_good"]
    if good["gamma_min"] is None:
        return "  identifiability ~ no equally good fit on the profile"
    ends = [side for side, key in (("below", "open_below"), ("above", "open_above")) if good[key]]
    gamma = f"gamma in [{good['gamma_min']:.4g}, {good['gamma_max']:.4g}] 1/s, beta in [{good['beta_min']:.4g}, " \
            f"{good['beta_max']:.4g}] 1/rad fit equally well (RMS within {100 * r['rms_tolerance']:g} %)"
    bound = "; not bounded " + " and ".join(ends) + " by this demonstration" if ends else ""
    return f"  identifiability ~ {gamma}{bound}; selected: {r['selected_by']}"
