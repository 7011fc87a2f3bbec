"""Visual meshes MuJoCo cannot read (COLLADA ``.dae``), converted once to binary STL.

MuJoCo reads STL, OBJ and MSH meshes only; robot packages such as example-robot-data's
Baxter ship COLLADA. :func:`mujoco_meshes` reads such a file with qpdual's COLLADA reader
(:func:`qpdual.robot.urdf_tools.load_mesh_parts`: the same triangles, node transforms and
units the collision cover is fitted to), splits it by material and writes one binary STL
per material colour into a cache folder, with a small JSON manifest listing the parts and
their colours (MuJoCo ignores mesh files' materials, so the colours go on the geoms).

The cache is keyed by the SHA-256 of the source file's bytes (and :data:`FORMAT`), so a
changed file is converted again and the same file under two paths (Baxter's arms share
their meshes) once. Every file is written atomically (:func:`qpdual.files.atomic_write_bytes`:
a temporary file in the same folder, then a rename) and the manifest last: a manifest
present means all its parts are complete, and an interrupted conversion leaves no
half-written file behind (at most an orphan part, overwritten by the next conversion).
Two processes converting the same file at once write the same bytes.

The folder (:func:`cache_folder`): the argument, else ``$QPDUAL_CACHE_DIR``, else
``$XDG_CACHE_HOME/qpdual`` (default ``~/.cache/qpdual``), with the meshes under ``meshes/``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qpdual.errors import InputError
from qpdual.files import atomic_write_bytes, atomic_write_text
from qpdual.robot.urdf_tools import Surface, load_mesh_parts

#: Mesh formats MuJoCo reads (anything else is converted).
MUJOCO_MESH_SUFFIXES = (".stl", ".obj", ".msh")
#: Mesh formats :func:`mujoco_meshes` converts.
CONVERTED_SUFFIXES = (".dae",)
#: Environment variable naming the cache folder.
CACHE_ENVIRONMENT_VARIABLE = "QPDUAL_CACHE_DIR"
#: Version of the converted files' layout: part of the cache key.
FORMAT = "qpdual-mesh-1"


@dataclass(frozen=True)
class MeshFile:
    """A mesh file MuJoCo reads: ``path`` and the colour of its triangles (``None``: none
    given by the source)."""

    path: Path
    rgba: tuple[float, float, float, float] | None


def cache_folder(folder: str | Path | None = None) -> Path:
    """The mesh cache folder (module docstring), not created."""
    if folder is not None:
        return Path(folder)
    env = os.environ.get(CACHE_ENVIRONMENT_VARIABLE)
    if env:
        return Path(env) / "meshes"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "qpdual" / "meshes"


def readable_by_mujoco(path: str | Path) -> bool:
    return Path(path).suffix.lower() in MUJOCO_MESH_SUFFIXES


def mujoco_meshes(path: str | Path, cache: str | Path | None = None) -> list[MeshFile]:
    """Mesh files MuJoCo reads with the triangles of mesh file ``path``: ``path`` itself
    for STL/OBJ/MSH; for COLLADA, one cached STL per material colour (module docstring),
    converted on the first call. Raises ``InputError`` for another format, or when the
    cache folder cannot be written."""
    path = Path(path)
    if readable_by_mujoco(path):
        return [MeshFile(path, None)]
    if path.suffix.lower() not in CONVERTED_SUFFIXES:
        raise InputError(str(path), "(file)", f"a mesh file MuJoCo reads ({'/'.join(MUJOCO_MESH_SUFFIXES)}) "
                         f"or one qpdual converts ({'/'.join(CONVERTED_SUFFIXES)})", repr(path.suffix))
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(str(path), "(file)", "a readable mesh file", str(error)) from None
    key = hashlib.sha256(FORMAT.encode() + b"\0" + data).hexdigest()[:32]
    folder = cache_folder(cache)
    manifest = folder / f"{key}.json"
    cached = _read_manifest(manifest, folder)
    if cached is not None:
        return cached
    parts = load_mesh_parts(path)
    files = [MeshFile(folder / f"{key}-{k}.stl", part.rgba) for k, part in enumerate(parts)]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for file, part in zip(files, parts):
            atomic_write_bytes(file.path, binary_stl(part.surface))
        entries = [{"file": file.path.name, "rgba": None if file.rgba is None else list(file.rgba),
                    "triangles": int(len(part.surface.faces))} for file, part in zip(files, parts)]
        atomic_write_text(manifest, json.dumps({"format": FORMAT, "source": str(path), "parts": entries},
                                               indent=1) + "\n")
    except OSError as error:
        raise InputError(str(folder), "mesh cache folder", "a writable folder (set "
                         f"{CACHE_ENVIRONMENT_VARIABLE} to choose another)", str(error)) from None
    return files


def _read_manifest(manifest: Path, folder: Path) -> list[MeshFile] | None:
    """The parts listed by a complete cache entry, or ``None`` (missing, unreadable, or a
    part file gone: converted again)."""
    try:
        raw = json.loads(manifest.read_text(encoding="utf-8"))
        parts = [MeshFile(folder / str(e["file"]), None if e["rgba"] is None else _rgba(e["rgba"]))
                 for e in raw["parts"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if raw.get("format") != FORMAT or not all(p.path.is_file() for p in parts):
        return None
    return parts


def _rgba(values) -> tuple[float, float, float, float]:
    r, g, b, a = (float(x) for x in values)
    return (r, g, b, a)


def binary_stl(surface: Surface) -> bytes:
    """``surface`` as a binary STL (float32 corners, facet normals from the corners)."""
    triangles = surface.vertices[surface.faces].astype(np.float32)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    out = np.zeros(len(triangles), dtype=record)
    out["normal"] = normals
    out["v"] = triangles
    header = FORMAT.encode().ljust(80, b"\0")
    return header + np.uint32(len(triangles)).tobytes() + out.tobytes()


__all__ = ["MeshFile", "mujoco_meshes", "cache_folder", "binary_stl", "readable_by_mujoco",
           "CACHE_ENVIRONMENT_VARIABLE", "MUJOCO_MESH_SUFFIXES"]
