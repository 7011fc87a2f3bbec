"""Locate the files that ship with qpdual: robot descriptions and task definitions.

In a wheel they live inside the package (``qpdual/_resources``); in a source checkout
(editable install) they are the repository's top-level ``robots/`` and ``tasks/``.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


def _resource_root(name: str) -> Path:
    installed = _PACKAGE_DIR / "_resources" / name
    if installed.is_dir():
        return installed
    checkout = _PACKAGE_DIR.parent.parent / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(
        f"qpdual resource folder {name!r} not found: looked in {installed} (wheel) "
        f"and {checkout} (source checkout)"
    )


def robots_dir() -> Path:
    """Folder holding the robot descriptions (``robots/``)."""
    return _resource_root("robots")


def tasks_dir() -> Path:
    """Folder holding the bundled task files (``tasks/``)."""
    return _resource_root("tasks")


def icub_urdf() -> Path:
    """The generated iCub upper-body URDF (Pinocchio, PlaCo)."""
    return robots_dir() / "icub" / "icub_upper_body.urdf"


def icub_mjcf() -> Path:
    """The generated iCub upper-body MJCF (MuJoCo)."""
    return robots_dir() / "icub" / "icub_upper_body.xml"


def data_dir() -> Path:
    """Data shipped inside the package (bundled synthetic demonstrations)."""
    return _PACKAGE_DIR / "data"
