"""Regenerate the shipped (synthetic) demonstration files from a seed.

    python -m qpdual.skills.make_bundled_demos [folder]

Writes, with :class:`~qpdual.skills.demonstrator.SyntheticDemonstrator` (all data synthetic,
recorded at 100 Hz like the iCub's proprioception, with its ~2 mm noise and outliers):

- ``pick_and_place.csv``: parcel moved left to right over a low arc, no obstacle;
- ``pick_and_raise.csv``: parcel lifted from the table, with its orientation (a pose skill);
- ``obstacle_reckless.npz`` / ``obstacle_conservative.npz``: the same pick-and-place passing an
  obstacle (in the metadata) in the two styles; their obstacle-free reference is ``pick_and_place.csv``;
- ``grasp_hold.csv``: one hand squeezing a parcel side to a holding force, with contact force.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.skills.demonstrations import save_demonstration
from qpdual.skills.demonstrator import (
    ICUB_DURATION,
    ICUB_LIFT,
    ICUB_LIFT_RISE,
    ICUB_PICK_GOAL,
    ICUB_PICK_START,
    ICUB_RAISE_BULGE,
    ICUB_RAISE_GOAL,
    ICUB_RAISE_START,
    SyntheticDemonstrator,
)

BUNDLED_SEED = 2018
BUNDLED_FOLDER = Path(__file__).resolve().parent.parent / "data" / "demonstrations"
#: The obstacle of the obstacle-avoidance demonstrations (root_link, m): 2 cm in front of
#: the obstacle-free path at its highest point. The reckless style passes it at 2.7 cm
#: (1 cm off the obstacle-free path), the conservative one at 6.4 cm (4.9 cm off).
OBSTACLE = np.array([-0.30, 0.0, 0.02])
NOISE_STD = 0.002
OUTLIER_RATE = 0.01
FILES = ("pick_and_place.csv", "pick_and_raise.csv", "obstacle_reckless.npz",
         "obstacle_conservative.npz", "grasp_hold.csv")


def make_bundled_demos(folder: str | Path = BUNDLED_FOLDER, seed: int = BUNDLED_SEED) -> list[Path]:
    """Write the bundled demonstrations into ``folder``; returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    demonstrator = SyntheticDemonstrator(seed, frame="root_link")
    out = []
    pick: dict[str, Any] = dict(start=ICUB_PICK_START, goal=ICUB_PICK_GOAL, duration=ICUB_DURATION, lift=ICUB_LIFT,
                lift_rise=ICUB_LIFT_RISE)
    demo = demonstrator.reach(**pick, noise_std=NOISE_STD, outlier_rate=OUTLIER_RATE, skill="pick_and_place")
    demo.metadata["description"] = "synthetic pick-and-place, left to right, obstacle-free"
    out.append(folder / "pick_and_place.csv")
    save_demonstration(out[-1], demo)
    demo = demonstrator.pick_and_raise(noise_std=0.001, outlier_rate=OUTLIER_RATE, duration=ICUB_DURATION,
                                       start=ICUB_RAISE_START, goal=ICUB_RAISE_GOAL, bulge=ICUB_RAISE_BULGE)
    demo.metadata["description"] = "synthetic pick-and-raise from the table, with orientation"
    out.append(folder / "pick_and_raise.csv")
    save_demonstration(out[-1], demo)
    for style in ("reckless", "conservative"):
        demo, _, _ = demonstrator.obstacle_avoidance(style, OBSTACLE, **pick, noise_std=NOISE_STD,
                                                     outlier_rate=OUTLIER_RATE)
        demo.metadata["description"] = (f"synthetic pick-and-place passing an obstacle, {style} "
                                         "style; reference pick_and_place.csv")
        out.append(folder / f"obstacle_{style}.npz")
        save_demonstration(out[-1], demo)
    demo = demonstrator.grasp_hold()
    demo.metadata["description"] = "synthetic grasp hold: squeeze, hold, release, with contact force"
    out.append(folder / "grasp_hold.csv")
    save_demonstration(out[-1], demo)
    return out


def bundled_demonstration(name: str) -> Path:
    """Path of a shipped demonstration file (one of :data:`FILES`)."""
    if name not in FILES:
        raise ValueError(f"name: expected one of {FILES}; got {name!r}")
    return BUNDLED_FOLDER / name


if __name__ == "__main__":
    for p in make_bundled_demos(sys.argv[1] if len(sys.argv) > 1 else BUNDLED_FOLDER):
        print(p)
