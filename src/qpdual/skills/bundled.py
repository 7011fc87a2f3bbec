"""The bundled skill library: every skill the bundled tasks use, learned from the bundled
(synthetic) demonstrations with the same code path as ``qpdual learn``.

>>> library = ensure_library("qpdual-skills", ["pick_and_place", "hold"])  # learns what is missing
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any, Callable

from qpdual.skills.library import SkillLibrary
from qpdual.skills.make_bundled_demos import bundled_demonstration

Log = Callable[[str], None]

#: How each bundled skill is learned: name -> (kind, demonstration, extra ``qpdual learn``
#: options). The grasp-maintenance gain is set for the iCub's servo stiffness (a palm
#: squeezes about 3.5 N per mm: K = 0.003 m/(s N) gives a force loop time constant of about
#: 0.2 s; twice that gain chatters against the table at the 100 Hz control rate).
BUNDLED_SKILLS: dict[str, tuple[str, str | None, dict[str, Any]]] = {
    "pick_and_place": ("dmp", "pick_and_place.csv", {}),
    "pick_and_raise": ("dmp", "pick_and_raise.csv", {}),
    "avoid_conservative": ("obstacle_avoidance", "obstacle_conservative.npz", {"reference": "pick_and_place.csv"}),
    "avoid_reckless": ("obstacle_avoidance", "obstacle_reckless.npz", {"reference": "pick_and_place.csv"}),
    "hold": ("force_grasp", "grasp_hold.csv", {"gain": 0.003}),
    "hold_distance": ("distance_grasp", None, {}),
}
def learn_args(kind: str, demonstration: str | None, library: Path, name: str, **extra: Any) -> argparse.Namespace:
    """The argument namespace ``qpdual learn`` would parse (defaults included)."""
    args = argparse.Namespace(
        kind=kind, demonstration=demonstration, library=str(library), name=name, role=None, basis=50,
        cutoff=None, no_outliers=False, planar=False, reference=None, reference_skill=None, gain=None,
        parcel_width=None, grasp_points=None, squeeze_depth=0.0, json=False, max_file_mb=None, max_duration=None,
        max_position=None, gamma_max=1e5,
    )
    for key, value in extra.items():
        setattr(args, key, value)
    return args


def ensure_library(folder: str | os.PathLike[str], names: list[str], *, parcel_width: float = 0.24,
                   log: Log | None = None, force: bool = False) -> SkillLibrary:
    """Make sure the library at ``folder`` has ``names``, learning missing bundled skills.

    ``force`` relearns them all. The distance grasp skill takes ``parcel_width`` (m) and
    squeezes 2 mm inside each face.
    """
    from qpdual.skills.learning import learn

    library = SkillLibrary(folder)
    for name in names:
        if name in library and not force:
            if log is not None:
                log(f"reused '{name}' already in {library.folder} (kept as taught; delete its files to relearn it)")
            continue
        if name not in BUNDLED_SKILLS:
            raise ValueError(f"skill {name!r} is not in {folder} and no bundled demonstration teaches it; "
                             f"teach it with 'qpdual learn ... --library {folder} --name {name}'")
        kind, demo, extra = BUNDLED_SKILLS[name]
        extra = dict(extra)
        if "reference" in extra:
            extra["reference"] = str(bundled_demonstration(extra["reference"]))
        if kind == "distance_grasp":
            h = parcel_width / 2
            extra.update(parcel_width=parcel_width, grasp_points=f"0,{-h},0;0,{h},0", squeeze_depth=0.002)
        report = learn(learn_args(kind, None if demo is None else str(bundled_demonstration(demo)), library.folder,
                                  name, **extra))
        if log is not None:
            params = ", ".join(f"{k}={v:.4g}" for k, v in report["parameters"].items() if isinstance(v, float))
            log(f"learned {kind} '{name}' from {demo or 'the parcel geometry'}: {params}")
    return library
