"""Demonstrations: the file format, the loader and its validation.

A demonstration is one recording of one primitive skill, taught on its own
(Pairet et al. 2018, section "Learning for a Dual-arm Manipulator"). Two file
formats carry the same content; both load into :class:`Demonstration`.

CSV (``*.csv``)
    Optional header comment lines first, each ``# key: <JSON value>``; the
    first must be ``# format: "qpdual-demonstration"`` if any are given, and
    ``# version: 1`` names the format version. Recognised keys: ``units``
    (``{"time": "s"|"ms", "position": "m"|"cm"|"mm", "force": "N"}``),
    ``obstacles`` (list of points, one per obstacle, in position units),
    ``frame``, ``skill``, ``synthetic`` and any other JSON-able metadata.
    Then one header row of column names and one row per sample:

    - ``t``: timestamps, strictly increasing (time units);
    - position: ``x``, ``y`` [, ``z``] for 2-D/3-D, or ``p0``..``p{n-1}``
      for any dimension (position units);
    - optional orientation ``qw, qx, qy, qz`` (unit quaternion, scalar first);
    - optional ``force``: contact force along the grasp axis (N, positive =
      pressing on the object).

NPZ (``*.npz``, read with ``allow_pickle=False``)
    Arrays ``t`` (T,), ``position`` (T, n), optional ``orientation`` (T, 4)
    and ``force`` (T,), and ``metadata``: a 0-d unicode array holding the
    same JSON object as the CSV comment lines.

All quantities are converted to SI units (s, m, N) on load. Bad input raises
:class:`DemonstrationError`, which names the file, the field and what was
expected.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.errors import InputError

FORMAT_NAME = "qpdual-demonstration"
FORMAT_VERSION = 1

_TIME_UNITS = {"s": 1.0, "ms": 1e-3}
_POSITION_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
_FORCE_UNITS = {"N": 1.0}
_QUATERNION_COLUMNS = ("qw", "qx", "qy", "qz")
_XYZ = ("x", "y", "z")


class DemonstrationError(InputError):
    """A demonstration (or an argument standing for one) is unusable.

    Attributes
    ----------
    source : str
        The file name, or the argument name when no file is involved.
    field : str
        The field (column, array, metadata key) at fault.
    expected : str
        What was expected instead.
    """


@dataclass
class Demonstration:
    """One recorded demonstration, in SI units.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Timestamps [s], strictly increasing.
    position : ndarray, shape (T, n)
        Object (or hand) position [m].
    orientation : ndarray, shape (T, 4) or None
        Unit quaternions (w, x, y, z), sign-continuous.
    force : ndarray, shape (T,) or None
        Contact force along the grasp axis [N].
    obstacles : ndarray, shape (m, n) or None
        Obstacle positions [m] present during the demonstration.
    metadata : dict
        Everything else from the file (frame, skill, synthetic, ...).
    source : str
        Where it came from (file path, or a description).
    """

    t: np.ndarray
    position: np.ndarray
    orientation: np.ndarray | None = None
    force: np.ndarray | None = None
    obstacles: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        validate(self)

    @property
    def dim(self) -> int:
        """Position dimension n."""
        return int(self.position.shape[1])

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return float(self.t[-1] - self.t[0])

    def with_position(self, position: np.ndarray, t: np.ndarray | None = None, **changes: Any) -> Demonstration:
        """A copy with new positions (e.g. after preprocessing)."""
        t_new = self.t if t is None else t
        fields = dict(
            t=np.asarray(t_new, dtype=float),
            position=np.asarray(position, dtype=float),
            orientation=self.orientation,
            force=self.force,
            obstacles=self.obstacles,
            metadata=dict(self.metadata),
            source=self.source,
        )
        fields.update(changes)
        return Demonstration(**fields)


def validate(demo: Demonstration) -> None:
    """Check shapes and values of a :class:`Demonstration`; raise :class:`DemonstrationError`."""
    src = demo.source
    t = np.asarray(demo.t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise DemonstrationError(src, "t", "a non-empty 1-D array of timestamps", f"shape {t.shape}")
    if t.size < 2:
        raise DemonstrationError(src, "t", "at least 2 samples", f"{t.size}")
    if not np.all(np.isfinite(t)):
        raise DemonstrationError(src, "t", "finite timestamps", "NaN or inf")
    if np.any(np.diff(t) <= 0.0):
        i = int(np.argmax(np.diff(t) <= 0.0))
        raise DemonstrationError(src, "t", "strictly increasing timestamps", f"t[{i + 1}]={t[i + 1]} after t[{i}]={t[i]}")
    demo.t = t
    pos = np.asarray(demo.position, dtype=float)
    if pos.ndim == 1:
        pos = pos[:, None]
    if pos.ndim != 2 or pos.shape[0] != t.size or pos.shape[1] == 0:
        raise DemonstrationError(src, "position", f"shape ({t.size}, n) matching t", f"shape {pos.shape}")
    _finite(src, "position", pos)
    demo.position = pos
    if demo.orientation is not None:
        q = np.asarray(demo.orientation, dtype=float)
        if q.shape != (t.size, 4):
            raise DemonstrationError(src, "orientation", f"shape ({t.size}, 4) (qw, qx, qy, qz)", f"shape {q.shape}")
        _finite(src, "orientation", q)
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise DemonstrationError(src, "orientation", "unit quaternions (|q| = 1 within 1e-3)", f"|q| in [{norms.min():.4g}, {norms.max():.4g}]")
        q = q / norms[:, None]
        # Make the sign continuous: q and -q are the same rotation.
        for i in range(1, q.shape[0]):
            if np.dot(q[i], q[i - 1]) < 0.0:
                q[i] = -q[i]
        demo.orientation = q
    if demo.force is not None:
        f = np.asarray(demo.force, dtype=float).reshape(-1)
        if f.shape != (t.size,):
            raise DemonstrationError(src, "force", f"{t.size} samples matching t", f"{f.size}")
        _finite(src, "force", f)
        demo.force = f
    if demo.obstacles is not None:
        o = np.asarray(demo.obstacles, dtype=float)
        if o.ndim == 1:
            o = o[None, :]
        if o.ndim != 2 or o.shape[1] != pos.shape[1] or o.shape[0] == 0:
            raise DemonstrationError(src, "obstacles", f"shape (m, {pos.shape[1]}) matching the position dimension", f"shape {o.shape}")
        _finite(src, "obstacles", o)
        demo.obstacles = o


def _finite(src: str, name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if np.any(bad):
        idx = np.argwhere(bad)[0]
        raise DemonstrationError(src, name, "finite values", f"NaN or inf at index {tuple(int(i) for i in idx)}")


def _scale(src: str, units: dict[str, Any], key: str, table: dict[str, float], default: str) -> float:
    unit = units.get(key, default)
    if not isinstance(unit, str) or unit not in table:
        raise DemonstrationError(src, f"units.{key}", f"one of {sorted(table)}", repr(unit))
    return table[unit]


def _from_columns(src: str, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> Demonstration:
    if "t" not in columns:
        raise DemonstrationError(src, "t", "a timestamp column 't'", f"columns {sorted(columns)}")
    if all(c in columns for c in ("x", "y")):
        names = [c for c in _XYZ if c in columns]
        if "z" not in columns and any(c.startswith("p") and c[1:].isdigit() for c in columns):
            raise DemonstrationError(src, "position", "either x, y[, z] or p0..p{n-1}, not both")
    else:
        n = 0
        while f"p{n}" in columns:
            n += 1
        if n == 0:
            raise DemonstrationError(src, "position", "position columns x, y[, z] or p0..p{n-1}", f"columns {sorted(columns)}")
        names = [f"p{i}" for i in range(n)]
    position = np.column_stack([columns[c] for c in names])
    orientation = None
    present = [c for c in _QUATERNION_COLUMNS if c in columns]
    if present:
        if len(present) != 4:
            missing = [c for c in _QUATERNION_COLUMNS if c not in columns]
            raise DemonstrationError(src, "orientation", "all of qw, qx, qy, qz", f"missing {missing}")
        orientation = np.column_stack([columns[c] for c in _QUATERNION_COLUMNS])
    force = columns.get("force")
    return _assemble(src, columns["t"], position, orientation, force, meta)


def _assemble(src: str, t: Any, position: Any, orientation: Any, force: Any, meta: dict[str, Any]) -> Demonstration:
    units = meta.get("units", {}) or {}
    if not isinstance(units, dict):
        raise DemonstrationError(src, "units", "a JSON object such as {\"time\": \"s\", \"position\": \"m\"}", repr(units))
    ts = _scale(src, units, "time", _TIME_UNITS, "s")
    ps = _scale(src, units, "position", _POSITION_UNITS, "m")
    fs = _scale(src, units, "force", _FORCE_UNITS, "N")
    obstacles = meta.get("obstacles")
    for name, value in (("t", t), ("position", position), ("orientation", orientation), ("force", force)):
        kind = np.asarray(value).dtype.kind if value is not None else "f"
        if kind not in "iuf":  # bool, complex, text, bytes, objects: not a measurement
            raise DemonstrationError(src, name, "real numbers (an integer or float array)", f"dtype {np.asarray(value).dtype}")
    try:
        t = np.asarray(t, dtype=float) * ts
        position = np.asarray(position, dtype=float) * ps
        force = None if force is None else np.asarray(force, dtype=float) * fs
        obstacles = None if obstacles is None else np.asarray(obstacles, dtype=float) * ps
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(src, "data", "numeric values", str(exc)) from None
    extra = {k: v for k, v in meta.items() if k not in ("obstacles",)}
    extra["units"] = {"time": "s", "position": "m", "force": "N"}
    return Demonstration(
        t=t, position=position, orientation=orientation, force=force, obstacles=obstacles, metadata=extra, source=src
    )


def load_demonstration(path: str | os.PathLike[str]) -> Demonstration:
    """Load and validate a demonstration file (``.csv`` or ``.npz``, see the module doc).

    Raises
    ------
    DemonstrationError
        Naming the file, the field and what was expected, for any unusable content.
    """
    p = Path(path)
    src = str(p)
    try:
        is_file = p.is_file()
    except (OSError, ValueError):  # a name too long for the file system, a NUL byte
        is_file = False
    if not is_file:
        raise DemonstrationError(src, "file", "an existing demonstration file")
    if p.suffix.lower() == ".npz":
        return _load_npz(p)
    if p.suffix.lower() == ".csv":
        return _load_csv(p)
    raise DemonstrationError(src, "file", "a .csv or .npz file", repr(p.suffix))


def _load_csv(p: Path) -> Demonstration:
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DemonstrationError(src, "file", "a UTF-8 text file", f"byte {exc.start}: {exc.reason}") from None
    except OSError as exc:
        raise DemonstrationError(src, "file", "a readable file", type(exc).__name__) from None
    meta: dict[str, Any] = {}
    body: list[str] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.startswith("#"):
            content = line[1:].strip()
            if not content:
                continue
            key, sep, value = content.partition(":")
            if not sep:
                raise DemonstrationError(src, f"line {lineno}", "a '# key: <JSON>' metadata line", repr(line))
            try:
                meta[key.strip()] = json.loads(value)
            except json.JSONDecodeError:
                raise DemonstrationError(src, key.strip(), "a JSON value after the colon", repr(value.strip())) from None
        elif line.strip():
            body.append(line)
    _check_format(src, meta)
    if not body:
        raise DemonstrationError(src, "header", "a header row of column names and data rows", "an empty file")
    reader = csv.reader(io.StringIO("\n".join(body)))
    rows = list(reader)
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise DemonstrationError(src, "header", "unique column names", ",".join(header))
    data = rows[1:]
    if not data:
        raise DemonstrationError(src, "t", "at least 2 data rows", "0")
    values = np.empty((len(data), len(header)))
    for i, row in enumerate(data):
        if len(row) != len(header):
            raise DemonstrationError(src, f"row {i + 1}", f"{len(header)} values ({','.join(header)})", f"{len(row)}")
        for j, cell in enumerate(row):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise DemonstrationError(src, header[j], f"a number in row {i + 1}", repr(cell)) from None
    columns = {name: values[:, j] for j, name in enumerate(header)}
    return _from_columns(src, columns, meta)


def _check_format(src: str, meta: dict[str, Any]) -> None:
    if "format" in meta and meta["format"] != FORMAT_NAME:
        raise DemonstrationError(src, "format", repr(FORMAT_NAME), repr(meta["format"]))
    version = meta.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise DemonstrationError(src, "version", f"format version {FORMAT_VERSION}", repr(version))


def _load_npz(p: Path) -> Demonstration:
    src = str(p)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as exc:  # object arrays would need pickle
        raise DemonstrationError(src, "file", "an NPZ of plain numeric arrays (no pickled objects)", str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - corrupt zip, etc.
        raise DemonstrationError(src, "file", "a readable NPZ archive", type(exc).__name__) from None
    meta: dict[str, Any] = {}
    if "metadata" in arrays:
        try:
            meta = json.loads(str(arrays["metadata"]))
        except json.JSONDecodeError:
            raise DemonstrationError(src, "metadata", "a JSON object string") from None
        if not isinstance(meta, dict):
            raise DemonstrationError(src, "metadata", "a JSON object", type(meta).__name__)
    _check_format(src, meta)
    for name in ("t", "position"):
        if name not in arrays:
            raise DemonstrationError(src, name, f"an array '{name}'", f"arrays {sorted(arrays)}")
    return _assemble(src, arrays["t"], arrays["position"], arrays.get("orientation"), arrays.get("force"), meta)


def save_demonstration(path: str | os.PathLike[str], demo: Demonstration, *, decimals: int = 6) -> None:
    """Write ``demo`` to ``path`` (``.csv`` or ``.npz`` by suffix), atomically, in SI units.

    ``decimals`` sets the number of decimals of CSV cells (1 µm at the default for metres).
    """
    from qpdual.files import atomic_write_bytes

    p = Path(path)
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION}
    meta.update({k: v for k, v in demo.metadata.items() if k not in ("format", "version")})
    meta["units"] = {"time": "s", "position": "m", "force": "N"}
    if demo.obstacles is not None:
        meta["obstacles"] = np.round(demo.obstacles, decimals).tolist()
    if p.suffix.lower() == ".npz":
        buf = io.BytesIO()
        arrays: dict[str, np.ndarray] = {"t": demo.t, "position": demo.position, "metadata": np.array(json.dumps(meta))}
        if demo.orientation is not None:
            arrays["orientation"] = demo.orientation
        if demo.force is not None:
            arrays["force"] = demo.force
        np.savez_compressed(buf, **arrays)
        atomic_write_bytes(p, buf.getvalue())
        return
    if p.suffix.lower() != ".csv":
        raise DemonstrationError(str(p), "file", "a .csv or .npz file name", repr(p.suffix))
    names = ["t"] + (list(_XYZ[: demo.dim]) if demo.dim in (2, 3) else [f"p{i}" for i in range(demo.dim)])
    cols = [demo.t[:, None], demo.position]
    if demo.orientation is not None:
        names += list(_QUATERNION_COLUMNS)
        cols.append(demo.orientation)
    if demo.force is not None:
        names.append("force")
        cols.append(demo.force[:, None])
    table = np.hstack(cols)
    lines = [f"# {k}: {json.dumps(v)}" for k, v in meta.items()]
    lines.append(",".join(names))
    fmt = f"{{:.{decimals}f}}"
    lines += [",".join(fmt.format(v) for v in row) for row in table]
    atomic_write_bytes(p, ("\n".join(lines) + "\n").encode("utf-8"))
