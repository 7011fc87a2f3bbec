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
import json
import sys
from typing import Any

from qpdual.skills.demonstrations import (
    DEFAULT_LIMITS,
    DemonstrationError,
)
from qpdual.skills.learning import _UNITS, learn
from qpdual.skills.library import (
    KINDS,
    ROLES,
    LibraryError,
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
    p.add_argument("--gain", type=float,
                   help="grasp skills: K (force [m/(s*N)], default 0.002; distance [1/s], default 5)")
    p.add_argument("--parcel-width", type=float,
                   help="distance_grasp: parcel width along the grasp axis [m]")
    p.add_argument("--grasp-points",
                   help="distance_grasp: 'x,y,z;x,y,z' left and right grasp points in the object "
                        "frame [m]")
    p.add_argument("--squeeze-depth", type=float, default=0.0,
                   help="distance_grasp: D_d this far inside the surface [m]")
    p.add_argument("--max-file-mb", type=float, default=DEFAULT_LIMITS.max_bytes / 2**20,
                   help=f"refuse demonstration files above this size [MiB] "
                        f"(default {DEFAULT_LIMITS.max_bytes / 2**20:g})")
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
