"""Learning one skill from its demonstration file(s): what ``qpdual learn`` and the bundled
library (:func:`qpdual.skills.bundled.ensure_library`) both run. The options arrive as an
``argparse.Namespace`` (the CLI's, or one the bundled library builds)."""

from __future__ import annotations

import argparse
import hashlib
import json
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
    SkillLibrary,
    check_skill_name,
    to_record,
)

#: Low-pass cutoff (Hz) per skill kind when ``--cutoff`` is not given.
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
            raise DemonstrationError("--grasp-points", "grasp_points", "'x,y,z;x,y,z' numbers",
                                     repr(args.grasp_points)) from None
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
                                     f"one demonstration file for {kind} (several: the DMP kinds)",
                                     f"{len(files)} files")
        if kind == "force_grasp":
            demo = load_demonstration(files[0], limits=_limits(args))
            skill = learn_force_grasp(demo, **({} if args.gain is None else {"K": args.gain}))
            diagnostics = skill.diagnostics
        elif kind == "obstacle_avoidance":
            demo, projection = _load(files[0], args)
            if bool(args.reference) == bool(args.reference_skill):
                raise DemonstrationError("arguments", "--reference/--reference-skill",
                                         "exactly one obstacle-free reference")
            if args.reference:
                # the reference is processed as ``qpdual learn dmp`` would (the skill it stands for)
                reference, _ = preprocess_for_kind(
                    "dmp", load_demonstration(args.reference, limits=_limits(args)), args, projection)
                provenance["reference"] = str(args.reference)
                provenance["reference_sha256"] = _sha(args.reference)
            else:
                if args.planar:
                    raise DemonstrationError(
                        "arguments", "--planar",
                        "a --reference demonstration (a stored skill has no plane)")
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


_UNITS = {"gamma": "1/s", "beta": "1/rad", "F_d": "N", "D_d": "m", "tau": "s", "position_tau": "s",
          "orientation_tau": "s"}
