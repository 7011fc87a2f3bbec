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

Hostile or absurd files are refused early, with bounded memory, by the limits of
:class:`DemonstrationLimits` (all configurable; ``qpdual learn --max-file-mb`` etc.): the file
size is checked before anything is read (an NPZ's uncompressed size from its zip directory),
a CSV is parsed in chunks of about 1 MiB so that a broken row fails as soon as its chunk is
read, every line and the JSON metadata have a length and nesting-depth limit, and the values
must be plausible for a demonstration of one primitive skill (a duration of minutes, not
hours; positions within an order of magnitude of any arm's reach, which also catches
millimetres labelled as metres; finite, non-absurd forces). Error messages never echo the
content of a file reached through a symbolic link (it may be any file on the system), and
echo at most a short, plain token of a file's own bad cell.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import zipfile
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
_CHUNK_BYTES = 1 << 20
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


@dataclass(frozen=True)
class DemonstrationLimits:
    """What a demonstration file and its content may be (see the module doc).

    ``max_bytes``: file size (an NPZ: also its uncompressed content) [bytes];
    ``max_line_chars``: longest line of a CSV, and the NPZ metadata string [characters];
    ``max_json_depth``: nesting depth of the JSON metadata; ``max_samples``: rows;
    ``max_duration_s``: last minus first timestamp [s]; ``max_position_m``: largest |coordinate| [m]
    (an arm reaches about 1 m; 10 m is an order of magnitude beyond any); ``max_force_n`` [N].
    """

    max_bytes: int = 64 * 1024 * 1024
    max_line_chars: int = 65536
    max_json_depth: int = 32
    max_samples: int = 1_000_000
    max_duration_s: float = 600.0
    max_position_m: float = 10.0
    max_force_n: float = 1e4


DEFAULT_LIMITS = DemonstrationLimits()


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
    limits: DemonstrationLimits = field(default=DEFAULT_LIMITS, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate(self, self.limits)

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
        fields: dict[str, Any] = dict(
            t=np.asarray(t_new, dtype=float),
            position=np.asarray(position, dtype=float),
            orientation=self.orientation,
            force=self.force,
            obstacles=self.obstacles,
            metadata=dict(self.metadata),
            source=self.source,
            limits=self.limits,
        )
        fields.update(changes)
        return Demonstration(**fields)


def validate(demo: Demonstration, limits: DemonstrationLimits = DEFAULT_LIMITS) -> None:
    """Check shapes, values and plausibility (``limits``) of a :class:`Demonstration`; raise
    :class:`DemonstrationError`."""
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
        raise DemonstrationError(src, "t", "strictly increasing timestamps",
                                 f"t[{i + 1}]={t[i + 1]} after t[{i}]={t[i]}")
    if t.size > limits.max_samples:
        raise DemonstrationError(src, "t", f"at most {limits.max_samples} samples (limit max_samples)", f"{t.size}")
    duration = float(t[-1] - t[0])
    if duration > limits.max_duration_s:
        raise DemonstrationError(src, "t", f"a duration of at most {limits.max_duration_s:g} s (limit max_duration_s; "
                                 "one primitive skill lasts seconds; milliseconds labelled as seconds? set "
                                 "'units': {\"time\": \"ms\"})", f"{duration:.6g} s")
    demo.t = t
    pos = np.asarray(demo.position, dtype=float)
    if pos.ndim == 1:
        pos = pos[:, None]
    if pos.ndim != 2 or pos.shape[0] != t.size or pos.shape[1] == 0:
        raise DemonstrationError(src, "position", f"shape ({t.size}, n) matching t", f"shape {pos.shape}")
    _finite(src, "position", pos)
    _plausible_positions(src, "position", pos, limits)
    demo.position = pos
    if demo.orientation is not None:
        q = np.asarray(demo.orientation, dtype=float)
        if q.shape != (t.size, 4):
            raise DemonstrationError(src, "orientation", f"shape ({t.size}, 4) (qw, qx, qy, qz)", f"shape {q.shape}")
        _finite(src, "orientation", q)
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise DemonstrationError(src, "orientation", "unit quaternions (|q| = 1 within 1e-3)",
                                     f"|q| in [{norms.min():.4g}, {norms.max():.4g}]")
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
        peak = float(np.max(np.abs(f)))
        if peak > limits.max_force_n:
            raise DemonstrationError(src, "force",
                                     f"|force| at most {limits.max_force_n:g} N (limit max_force_n)",
                                     f"{peak:.3g} N")
        demo.force = f
    if demo.obstacles is not None:
        o = np.asarray(demo.obstacles, dtype=float)
        if o.ndim == 1:
            o = o[None, :]
        if o.ndim != 2 or o.shape[1] != pos.shape[1] or o.shape[0] == 0:
            raise DemonstrationError(src, "obstacles",
                                     f"shape (m, {pos.shape[1]}) matching the position dimension",
                                     f"shape {o.shape}")
        _finite(src, "obstacles", o)
        _plausible_positions(src, "obstacles", o, limits)
        demo.obstacles = o


def _plausible_positions(src: str, name: str, pos: np.ndarray, limits: DemonstrationLimits) -> None:
    """|coordinates| within ``limits.max_position_m`` [m]; suggests millimetres when the data would fit in them."""
    peak = float(np.max(np.abs(pos))) if pos.size else 0.0
    if peak > limits.max_position_m:
        hint = ""
        if peak / 1000.0 <= limits.max_position_m:
            hint = "; millimetres labelled as metres? set 'units': {\"position\": \"mm\"}"
        raise DemonstrationError(src, name,
                                 f"|coordinates| at most {limits.max_position_m:g} m (limit "
                                 f"max_position_m: an order of magnitude beyond any arm's reach){hint}",
                                 f"{peak:.3g} m")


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


def _from_columns(src: str, columns: dict[str, np.ndarray], meta: dict[str, Any],
                  limits: DemonstrationLimits = DEFAULT_LIMITS) -> Demonstration:
    if "t" not in columns:
        raise DemonstrationError(src, "t", "a timestamp column 't'", _column_names(columns))
    if all(c in columns for c in ("x", "y")):
        names = [c for c in _XYZ if c in columns]
        if "z" not in columns and any(c.startswith("p") and c[1:].isdigit() for c in columns):
            raise DemonstrationError(src, "position", "either x, y[, z] or p0..p{n-1}, not both")
    else:
        n = 0
        while f"p{n}" in columns:
            n += 1
        if n == 0:
            raise DemonstrationError(src, "position", "position columns x, y[, z] or p0..p{n-1}",
                                     _column_names(columns))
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
    return _assemble(src, columns["t"], position, orientation, force, meta, limits)


_TOKEN = re.compile(r"[A-Za-z0-9_.+\- ]{0,16}")


def _column_names(columns: dict[str, Any]) -> str:
    """The column names if they look like names (never a line of some other file)."""
    names = sorted(columns)
    if len(names) <= 16 and all(_TOKEN.fullmatch(n) for n in names):
        return f"columns {names}"
    return f"{len(names)} column(s) that are not column names (is this a demonstration file?)"


def _snippet(text: str, echo: bool) -> str:
    """A bad cell for an error message: itself if short and plain and the file is not a link, else its length."""
    if echo and _TOKEN.fullmatch(text):
        return repr(text)
    return f"a {len(text)}-character value"


def _assemble(src: str, t: Any, position: Any, orientation: Any, force: Any, meta: dict[str, Any],
              limits: DemonstrationLimits = DEFAULT_LIMITS) -> Demonstration:
    units = meta.get("units", {}) or {}
    if not isinstance(units, dict):
        raise DemonstrationError(src, "units",
                                 "a JSON object such as {\"time\": \"s\", \"position\": \"m\"}",
                                 repr(units))
    ts = _scale(src, units, "time", _TIME_UNITS, "s")
    ps = _scale(src, units, "position", _POSITION_UNITS, "m")
    fs = _scale(src, units, "force", _FORCE_UNITS, "N")
    obstacles = meta.get("obstacles")
    for name, value in (("t", t), ("position", position), ("orientation", orientation), ("force", force)):
        kind = np.asarray(value).dtype.kind if value is not None else "f"
        if kind not in "iuf":  # bool, complex, text, bytes, objects: not a measurement
            raise DemonstrationError(src, name, "real numbers (an integer or float array)",
                                     f"dtype {np.asarray(value).dtype}")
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
        t=t, position=position, orientation=orientation, force=force, obstacles=obstacles, metadata=extra, source=src,
        limits=limits,
    )


def load_demonstration(path: str | os.PathLike[str], *, limits: DemonstrationLimits = DEFAULT_LIMITS) -> Demonstration:
    """Load and validate a demonstration file (``.csv`` or ``.npz``, see the module doc).

    ``limits``: what the file may be (:class:`DemonstrationLimits`); checked as early as possible.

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
    suffix = p.suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise DemonstrationError(src, "file", "a .csv or .npz file", repr(p.suffix))
    try:
        size = p.stat().st_size
        echo = not p.is_symlink()
    except OSError as exc:
        raise DemonstrationError(src, "file", "a readable file", type(exc).__name__) from None
    if size > limits.max_bytes:
        raise DemonstrationError(src, "file", f"at most {limits.max_bytes} bytes (limit max_bytes, "
                                 f"{limits.max_bytes / 2**20:g} MiB; qpdual learn --max-file-mb)", f"{size} bytes")
    if suffix == ".npz":
        return _load_npz(p, limits)
    return _load_csv(p, limits, echo)


def _json_value(src: str, key: str, text: str, limits: DemonstrationLimits) -> Any:
    """``json.loads`` with a nesting-depth limit checked first (no recursion on hostile input)."""
    stripped = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text)
    codes = np.frombuffer(stripped.encode("utf-8", "replace"), dtype=np.uint8)
    steps = (np.isin(codes, (ord("["), ord("{"))).astype(np.int64) - np.isin(codes, (ord("]"), ord("}"))))
    depth = int(np.max(np.cumsum(steps))) if steps.size else 0
    if depth > limits.max_json_depth:
        raise DemonstrationError(src, key, f"JSON nested at most {limits.max_json_depth} deep (limit max_json_depth)",
                                 f"depth {depth}")
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError, RecursionError):  # ValueError: e.g. an integer of 10^5 digits
        raise DemonstrationError(src, key, "a JSON value after the colon", "invalid JSON") from None


def _load_csv(p: Path, limits: DemonstrationLimits, echo: bool = True) -> Demonstration:
    src = str(p)
    try:
        with open(p, encoding="utf-8", newline="") as f:
            return _parse_csv(src, f, limits, echo)
    except UnicodeDecodeError as exc:
        raise DemonstrationError(src, "file", "a UTF-8 text file", f"byte {exc.start}: {exc.reason}") from None
    except OSError as exc:
        raise DemonstrationError(src, "file", "a readable file", type(exc).__name__) from None


def _parse_csv(src: str, f: Any, limits: DemonstrationLimits, echo: bool) -> Demonstration:
    meta: dict[str, Any] = {}
    header: list[str] | None = None
    lineno = 0
    max_line = limits.max_line_chars

    def too_long(n: int) -> DemonstrationError:
        return DemonstrationError(src, f"line {n}", f"lines of at most {max_line} characters (limit max_line_chars)",
                                  "a longer line")

    def metadata_line(line: str, n: int) -> None:
        content = line[1:].strip()
        if not content:
            return
        key, sep, value = content.partition(":")
        if not sep:
            raise DemonstrationError(src, f"line {n}", "a '# key: <JSON>' metadata line", "a comment without 'key:'")
        meta[key.strip()] = _json_value(src, key.strip(), value, limits)

    # Comment lines and the header row, one bounded line at a time.
    while header is None:
        line = f.readline(max_line + 1)
        if not line:
            break
        lineno += 1
        if len(line.rstrip("\r\n")) > max_line:
            raise too_long(lineno)
        if line.startswith("#"):
            metadata_line(line, lineno)
        elif line.strip():
            header = [h.strip() for h in next(csv.reader([line]))]
    _check_format(src, meta)
    if header is None:
        raise DemonstrationError(src, "header", "a header row of column names and data rows", "an empty file")
    if len(set(header)) != len(header):
        raise DemonstrationError(src, "header", "unique column names", _column_names(dict.fromkeys(header)))
    if "t" not in header:  # before reading any data row: not a demonstration at all
        raise DemonstrationError(src, "t", "a header row with a timestamp column 't'",
                                 _column_names(dict.fromkeys(header)))
    width = len(header)
    blocks: list[np.ndarray] = []
    rows = 0
    t_first = None
    # Data rows: chunks of ~1 MiB, parsed by numpy; a broken chunk is re-read line by line for the message.
    while True:
        chunk = f.readlines(_CHUNK_BYTES)
        if not chunk:
            break
        longest = max(map(len, chunk))
        if longest > max_line + 2:
            k = next(i for i, line in enumerate(chunk) if len(line.rstrip("\r\n")) > max_line)
            raise too_long(lineno + k + 1)
        data, comments = [], []
        for k, line in enumerate(chunk):
            if line.startswith("#"):
                comments.append((lineno + k + 1, line))
            elif line.strip():
                data.append(line)
        lineno += len(chunk)
        for n, line in comments:
            metadata_line(line, n)
        if not data:
            continue
        try:
            block = np.loadtxt(data, delimiter=",", ndmin=2, dtype=float, comments=None)
            if block.shape[1] != width:
                raise ValueError("width")
        except ValueError:
            _raise_row_error(src, header, data, rows, echo)
            raise  # pragma: no cover - _raise_row_error always raises
        rows += block.shape[0]
        if rows > limits.max_samples:
            raise DemonstrationError(src, "t", f"at most {limits.max_samples} samples (limit max_samples)",
                                     f"more than {limits.max_samples} rows")
        if "t" in header:
            tcol = block[:, header.index("t")]
            t_first = tcol[0] if t_first is None else t_first
            _check_running_duration(src, meta, float(tcol[-1] - t_first), limits)
        blocks.append(block)
    if not blocks:
        raise DemonstrationError(src, "t", "at least 2 data rows", "0")
    values = np.vstack(blocks) if len(blocks) > 1 else blocks[0]
    columns = {name: values[:, j] for j, name in enumerate(header)}
    return _from_columns(src, columns, meta, limits)


def _check_running_duration(src: str, meta: dict[str, Any], span: float, limits: DemonstrationLimits) -> None:
    """Reject a recording of hours as soon as its rows say so (before reading the rest)."""
    units = meta.get("units")
    unit = units.get("time", "s") if isinstance(units, dict) else "s"
    scale = _TIME_UNITS.get(unit, 1.0) if isinstance(unit, str) else 1.0
    if span * scale > limits.max_duration_s:
        raise DemonstrationError(src, "t",
                                 f"a duration of at most {limits.max_duration_s:g} s (limit "
                                 "max_duration_s; one primitive skill lasts seconds)",
                                 f"more than {span * scale:.6g} s")


def _raise_row_error(src: str, header: list[str], data: list[str], before: int, echo: bool) -> None:
    """The first unparsable row of a chunk, named by its data-row number (1-based)."""
    for k, row in enumerate(csv.reader(data)):
        n = before + k + 1
        if len(row) != len(header):
            raise DemonstrationError(src, f"row {n}", f"{len(header)} values ({','.join(header)})", f"{len(row)}")
        for j, cell in enumerate(row):
            try:
                float(cell)
            except ValueError:
                name = header[j] if echo and _TOKEN.fullmatch(header[j]) else f"column {j + 1}"
                raise DemonstrationError(src, name, f"a number in row {n}", _snippet(cell.strip(), echo)) from None
    raise DemonstrationError(src, "data", "numeric CSV rows", f"an unparsable row after row {before}")


def _check_format(src: str, meta: dict[str, Any]) -> None:
    if "format" in meta and meta["format"] != FORMAT_NAME:
        raise DemonstrationError(src, "format", repr(FORMAT_NAME), _snippet(str(meta["format"]), True))
    version = meta.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise DemonstrationError(src, "version", f"format version {FORMAT_VERSION}", _snippet(str(version), True))


def _load_npz(p: Path, limits: DemonstrationLimits = DEFAULT_LIMITS) -> Demonstration:
    src = str(p)
    if not zipfile.is_zipfile(p):
        raise DemonstrationError(src, "file", "an NPZ archive (a zip of .npy arrays, numpy.savez)",
                                 "a file that is not a zip archive (text? a CSV named .npz?)")
    try:
        with zipfile.ZipFile(p) as zf:
            unpacked = sum(info.file_size for info in zf.infolist())
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise DemonstrationError(src, "file", "a readable NPZ archive", type(exc).__name__) from None
    if unpacked > limits.max_bytes:
        raise DemonstrationError(src, "file",
                                 f"at most {limits.max_bytes} bytes of arrays once unpacked "
                                 "(limit max_bytes)",
                                 f"{unpacked} bytes")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as exc:  # object arrays would need pickle
        message = "object arrays (pickled data)" if "pickle" in str(exc) else type(exc).__name__
        raise DemonstrationError(src, "file", "an NPZ of plain numeric arrays (no pickled objects)", message) from None
    except Exception as exc:  # noqa: BLE001 - corrupt zip, etc.
        raise DemonstrationError(src, "file", "a readable NPZ archive", type(exc).__name__) from None
    meta: dict[str, Any] = {}
    if "metadata" in arrays:
        text = arrays["metadata"]
        if text.dtype.kind not in "US" or text.size != 1:
            raise DemonstrationError(src, "metadata", "a 0-d string array holding a JSON object",
                                     f"dtype {text.dtype}, shape {text.shape}")
        text = str(text.reshape(())[()] if text.dtype.kind == "U" else text.reshape(())[()].decode("utf-8", "replace"))
        if len(text) > limits.max_line_chars:
            raise DemonstrationError(src, "metadata",
                                     f"at most {limits.max_line_chars} characters "
                                     "(limit max_line_chars)",
                                     f"{len(text)}")
        meta = _json_value(src, "metadata", text, limits)
        if not isinstance(meta, dict):
            raise DemonstrationError(src, "metadata", "a JSON object", type(meta).__name__)
    _check_format(src, meta)
    for name in ("t", "position"):
        if name not in arrays:
            raise DemonstrationError(src, name, f"an array '{name}'", f"arrays {sorted(arrays)[:16]}")
    return _assemble(src, arrays["t"], arrays["position"], arrays.get("orientation"), arrays.get("force"), meta, limits)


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
        np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # (mypy matches **arrays to allow_pickle)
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
