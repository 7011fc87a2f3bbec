"""The skill library: named absolute and relative skills in a folder (JSON + NPZ, never pickle).

Layout (format ``qpdual-skill-library``, version 1; user doc in ``FORMAT.md``)::

    <folder>/library.json                 {"format": "qpdual-skill-library", "version": 1}
    <folder>/<name>.skill.json            one per skill (below)
    <folder>/<name>.<sha12>.npz           its arrays, if any (np.savez, no object arrays)

``<name>.skill.json``::

    {"format": "qpdual-skill", "version": 1, "name": "...", "kind": "dmp",
     "role": "absolute" | "relative", "parameters": {scalar parameters},
     "arrays": "<name>.<sha12>.npz" | null, "arrays_sha256": "...",
     "provenance": {"demonstration": "...", "demonstration_sha256": "...", ...}}

Kinds: ``dmp`` (position, arrays ``weights`` (N, n) [m], ``y0``, ``goal`` (n,) [m]; parameters
``tau`` [s], ``alpha``, ``beta``, ``alpha_k``, ``alpha_g``), ``quaternion_dmp`` (``weights`` (N, 3)
[rad], ``q0``, ``goal`` (4,)), ``pose_dmp`` (both, prefixed ``position_`` / ``orientation_``),
``obstacle_avoidance`` (``gamma`` [1/s], ``beta`` [1/rad]), ``force_grasp`` (``K`` [m/(s·N)],
``F_d`` [N]), ``distance_grasp`` (``K`` [1/s], ``D_d`` [m]). The DMP kinds learned by ``qpdual learn``
also store their demonstrations' spread (``spread_position`` (K, M, n) [m], ``spread_duration`` (K,)
[s], :mod:`qpdual.skills.spread`).

Writes are atomic: each file is written to a temporary name in the folder, fsynced and
renamed over. A skill's arrays get a content-addressed name, written first; the JSON that
points to them is renamed in last, so a reader sees the old skill or the new one, never a
mix; the old arrays file is then removed. Saving one skill touches only that skill's files:
reteaching leaves every other skill byte for byte the same.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.files import atomic_write_bytes  # noqa: F401 (also part of this module's API)
from qpdual.skills.dmp import DMP, DMPParameters
from qpdual.skills.grasp_maintenance import DistanceGraspSkill, ForceGraspSkill
from qpdual.skills.obstacle_avoidance import ObstacleAvoidance
from qpdual.skills.quaternion_dmp import PoseDMP, QuaternionDMP, QuaternionDMPParameters
from qpdual.skills.spread import DemonstrationSpread

LIBRARY_FORMAT = "qpdual-skill-library"
SKILL_FORMAT = "qpdual-skill"
FORMAT_VERSION = 1
KINDS = ("dmp", "quaternion_dmp", "pose_dmp", "obstacle_avoidance", "force_grasp", "distance_grasp")
ROLES = ("absolute", "relative")
_DEFAULT_ROLE = {
    "dmp": "absolute", "quaternion_dmp": "absolute", "pose_dmp": "absolute",
    "obstacle_avoidance": "absolute", "force_grasp": "relative", "distance_grasp": "relative",
}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")


class LibraryError(ValueError):
    """A library folder or skill file is unusable (names the file, the field and what was expected)."""


def skill_kind(skill: Any) -> str:
    """The library kind of a skill object."""
    for kind, cls in (("dmp", DMP), ("quaternion_dmp", QuaternionDMP), ("pose_dmp", PoseDMP),
                      ("obstacle_avoidance", ObstacleAvoidance), ("force_grasp", ForceGraspSkill),
                      ("distance_grasp", DistanceGraspSkill)):
        if isinstance(skill, cls):
            return kind
    raise LibraryError(f"skill: expected one of {', '.join(KINDS)}; got {type(skill).__name__}")


def _dmp_record(d: DMP, prefix: str = "") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not d.fitted:
        raise LibraryError("skill: expected a fitted DMP (call fit first)")
    p = d.parameters
    params = {f"{prefix}tau": p.tau, f"{prefix}alpha": p.alpha, f"{prefix}beta": p.beta,
              f"{prefix}alpha_k": p.alpha_k, f"{prefix}alpha_g": p.alpha_g}
    return params, {f"{prefix}weights": p.weights, f"{prefix}y0": p.y0, f"{prefix}goal": p.goal}


def _qdmp_record(d: QuaternionDMP, prefix: str = "") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not d.fitted:
        raise LibraryError("skill: expected a fitted quaternion DMP (call fit first)")
    p = d.parameters
    params = {f"{prefix}tau": p.tau, f"{prefix}alpha": p.alpha, f"{prefix}beta": p.beta,
              f"{prefix}alpha_k": p.alpha_k, f"{prefix}alpha_g": p.alpha_g}
    return params, {f"{prefix}weights": p.weights, f"{prefix}q0": p.q0, f"{prefix}goal": p.goal}


def to_record(skill: Any) -> tuple[str, dict[str, Any], dict[str, np.ndarray]]:
    """(kind, scalar parameters, arrays) of a skill."""
    kind = skill_kind(skill)
    if kind == "dmp":
        params, arrays = _dmp_record(skill)
    elif kind == "quaternion_dmp":
        params, arrays = _qdmp_record(skill)
    elif kind == "pose_dmp":
        params, arrays = _dmp_record(skill.position, "position_")
        p2, a2 = _qdmp_record(skill.orientation, "orientation_")
        params.update(p2)
        arrays.update(a2)
    elif kind == "obstacle_avoidance":
        params, arrays = {"gamma": skill.gamma, "beta": skill.beta}, {}
    elif kind == "force_grasp":
        params, arrays = {"K": skill.K, "F_d": skill.F_d}, {}
    else:
        params, arrays = {"K": skill.K, "D_d": skill.D_d}, {}
    return kind, {k: float(v) for k, v in params.items()}, {k: np.asarray(v, dtype=float) for k, v in arrays.items()}


def from_record(kind: str, params: dict[str, Any], arrays: dict[str, np.ndarray]) -> Any:
    """Inverse of :func:`to_record`."""
    def dmp(prefix: str = "") -> DMP:
        return DMP.from_parameters(DMPParameters(
            arrays[f"{prefix}weights"], arrays[f"{prefix}y0"], arrays[f"{prefix}goal"], params[f"{prefix}tau"],
            params[f"{prefix}alpha"], params[f"{prefix}beta"], params[f"{prefix}alpha_k"], params[f"{prefix}alpha_g"]))

    def qdmp(prefix: str = "") -> QuaternionDMP:
        return QuaternionDMP.from_parameters(QuaternionDMPParameters(
            arrays[f"{prefix}weights"], arrays[f"{prefix}q0"], arrays[f"{prefix}goal"], params[f"{prefix}tau"],
            params[f"{prefix}alpha"], params[f"{prefix}beta"], params[f"{prefix}alpha_k"], params[f"{prefix}alpha_g"]))

    if kind == "dmp":
        return dmp()
    if kind == "quaternion_dmp":
        return qdmp()
    if kind == "pose_dmp":
        return PoseDMP(dmp("position_"), qdmp("orientation_"))
    if kind == "obstacle_avoidance":
        return ObstacleAvoidance(params["gamma"], params["beta"])
    if kind == "force_grasp":
        return ForceGraspSkill(params["K"], params["F_d"])
    if kind == "distance_grasp":
        return DistanceGraspSkill(params["K"], params["D_d"])
    raise LibraryError(f"kind: expected one of {', '.join(KINDS)}; got {kind!r}")


def check_skill_name(name: Any) -> str:
    """``name`` if it is a valid skill name, else a :class:`LibraryError` saying what is."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise LibraryError(f"name: expected letters, digits, '_' or '-' (1-64, starting alphanumeric); got {name!r}")
    return name


class SkillLibrary:
    """A folder of named skills (module doc for the format).

    ``save(name, skill, role=None, provenance=None)``, ``load(name)``, ``names()``,
    ``info(name)`` (the JSON record), ``role(name)``.
    """

    def __init__(self, folder: str | os.PathLike[str], *, create: bool = True) -> None:
        self.folder = Path(folder)
        marker = self.folder / "library.json"
        if marker.exists():
            try:
                head = json.loads(marker.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise LibraryError(f"{marker}: field 'format': expected JSON "
                                   f"{{\"format\": \"{LIBRARY_FORMAT}\"}}") from None
            if (not isinstance(head, dict) or head.get("format") != LIBRARY_FORMAT
                    or head.get("version") != FORMAT_VERSION):
                raise LibraryError(f"{marker}: field 'format'/'version': expected "
                                   f"{LIBRARY_FORMAT!r} version {FORMAT_VERSION}; got {head!r}")
        elif create:
            if self.folder.exists() and not self.folder.is_dir():
                raise LibraryError(f"{self.folder}: expected a folder")
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(marker, (
                json.dumps({"format": LIBRARY_FORMAT, "version": FORMAT_VERSION}, indent=1) + "\n"
            ).encode())
        else:
            raise LibraryError(f"{marker}: expected an existing skill library")

    def _json_path(self, name: str) -> Path:
        return self.folder / f"{check_skill_name(name)}.skill.json"

    def names(self) -> list[str]:
        """Sorted skill names."""
        return sorted(p.name[: -len(".skill.json")] for p in self.folder.glob("*.skill.json"))

    def __contains__(self, name: str) -> bool:
        return self._json_path(name).exists()

    def save(self, name: str, skill: Any, *, role: str | None = None, provenance: dict[str, Any] | None = None,
             spread: DemonstrationSpread | None = None) -> Path:
        """Save (or replace) one skill atomically; returns its JSON path. Other skills are untouched.

        ``spread``: the demonstrations' spread (:mod:`qpdual.skills.spread`), stored in the skill's NPZ
        (``spread_position``, ``spread_duration``) and returned by :meth:`spread`."""
        path = self._json_path(name)
        kind, params, arrays = to_record(skill)
        if spread is not None:
            arrays.update(spread.to_arrays())
        role = _DEFAULT_ROLE[kind] if role is None else role
        if role not in ROLES:
            raise LibraryError(f"role: expected one of {ROLES}; got {role!r}")
        for key, value in params.items():
            if not np.isfinite(value):
                raise LibraryError(f"skill {name!r}: field {key!r}: expected a finite value; got {value}")
        for key, value in arrays.items():
            if not np.all(np.isfinite(value)):
                raise LibraryError(f"skill {name!r}: field {key!r}: expected finite values")
        record: dict[str, Any] = {
            "format": SKILL_FORMAT, "version": FORMAT_VERSION, "name": name, "kind": kind, "role": role,
            "parameters": params, "arrays": None, "arrays_sha256": None,
            "provenance": json.loads(json.dumps(provenance or {})),
        }
        old = self.info(name) if path.exists() else None
        if arrays:
            buf = io.BytesIO()
            np.savez(buf, **arrays)  # type: ignore[arg-type]  # (mypy matches **arrays to allow_pickle)
            data = buf.getvalue()
            digest = hashlib.sha256(data).hexdigest()
            record["arrays"] = f"{name}.{digest[:12]}.npz"
            record["arrays_sha256"] = digest
            atomic_write_bytes(self.folder / record["arrays"], data)
        atomic_write_bytes(path, (json.dumps(record, indent=1, sort_keys=True) + "\n").encode("utf-8"))
        if old and old.get("arrays") and old["arrays"] != record["arrays"]:
            try:
                (self.folder / old["arrays"]).unlink()
            except FileNotFoundError:
                pass
        return path

    def info(self, name: str) -> dict[str, Any]:
        """The JSON record of a skill (kind, role, parameters, provenance)."""
        path = self._json_path(name)
        if not path.exists():
            raise LibraryError(f"{path}: expected a saved skill {name!r}; the library has {self.names()}")
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LibraryError(f"{path}: expected valid UTF-8 JSON ({exc})") from None
        if not isinstance(record, dict):
            raise LibraryError(f"{path}: expected a JSON object (a skill record); got {type(record).__name__}")
        if record.get("format") != SKILL_FORMAT or record.get("version") != FORMAT_VERSION:
            raise LibraryError(f"{path}: field 'format'/'version': expected {SKILL_FORMAT!r} version {FORMAT_VERSION}")
        if record.get("kind") not in KINDS:
            raise LibraryError(f"{path}: field 'kind': expected one of {KINDS}; got {record.get('kind')!r}")
        if not isinstance(record.get("parameters"), dict):
            raise LibraryError(f"{path}: field 'parameters': expected a JSON object of numbers")
        arrays = record.get("arrays")
        # the arrays file is the skill's own, in this folder: <name>.<sha12>.npz (no other path)
        if arrays is not None and not (
                isinstance(arrays, str)
                and re.fullmatch(re.escape(name) + r"\.[0-9a-f]{12}\.npz", arrays)):
            raise LibraryError(f"{path}: field 'arrays': expected null or "
                               f"'{name}.<12 hex digits>.npz' in the library folder; got {arrays!r}")
        return record

    def role(self, name: str) -> str:
        return str(self.info(name)["role"])

    def load(self, name: str) -> Any:
        """Rebuild the skill object saved under ``name``."""
        return self._load(name)[0]

    def spread(self, name: str) -> DemonstrationSpread | None:
        """The spread of the demonstrations ``name`` was learned from (None if not stored).

        Pass ``library.spread(name).trajectories()`` as the ``demonstrated`` paths of
        :func:`qpdual.evaluation.similarity.kl_similarity`: a run inside the spread is similar."""
        arrays = self._load(name)[1]
        try:
            return DemonstrationSpread.from_arrays(arrays)
        except (KeyError, ValueError) as exc:
            raise LibraryError(f"{self._json_path(name)}: arrays field 'spread_*': expected a valid demonstration "
                               f"spread ({exc})") from None

    def _load(self, name: str) -> tuple[Any, dict[str, np.ndarray]]:
        record = self.info(name)
        arrays: dict[str, np.ndarray] = {}
        if record.get("arrays"):
            apath = self.folder / record["arrays"]
            try:
                data = apath.read_bytes()
            except FileNotFoundError:
                raise LibraryError(f"{apath}: expected the arrays of skill {name!r}") from None
            if hashlib.sha256(data).hexdigest() != record.get("arrays_sha256"):
                raise LibraryError(f"{apath}: field 'arrays_sha256': expected the checksum "
                                   f"recorded in {name}.skill.json")
            try:
                with np.load(io.BytesIO(data), allow_pickle=False) as z:
                    arrays = {k: z[k] for k in z.files}
            except Exception as exc:  # noqa: BLE001 - a corrupt archive (zip, header, pickled objects)
                raise LibraryError(f"{apath}: expected an NPZ of plain float arrays ({type(exc).__name__})") from None
        source = self._json_path(name)
        for key, value in record["parameters"].items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise LibraryError(f"{source}: field 'parameters.{key}': expected a finite number; got {value!r}")
        for key, value in arrays.items():
            if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf" or not np.all(np.isfinite(value)):
                raise LibraryError(f"{source}: arrays field {key!r}: expected finite real numbers")
        _check_shapes(source, record["kind"], arrays)
        try:
            return from_record(record["kind"], record["parameters"], arrays), arrays
        except KeyError as exc:
            raise LibraryError(f"{source}: field {exc.args[0]!r}: expected it for kind {record['kind']!r}") from None
        except (TypeError, ValueError, IndexError) as exc:
            raise LibraryError(f"{source}: expected valid {record['kind']} parameters ({exc})") from None


def _check_shapes(source: Path, kind: str, arrays: dict[str, np.ndarray]) -> None:
    """Array shapes of a stored DMP: ``weights`` (N, n) with N >= 1, start and goal (n,)
    (quaternion DMPs: weights (N, 3), q0 and goal (4,))."""
    prefixes = {"dmp": [("", "y0")], "quaternion_dmp": [("", "q0")],
                "pose_dmp": [("position_", "y0"), ("orientation_", "q0")]}.get(kind, [])
    for prefix, start in prefixes:
        names = (f"{prefix}weights", f"{prefix}{start}", f"{prefix}goal")
        missing = [n for n in names if n not in arrays]
        if missing:
            raise LibraryError(f"{source}: arrays field {missing[0]!r}: expected it for kind {kind!r}")
        weights = arrays[names[0]]
        n = 3 if start == "q0" else (weights.shape[1] if weights.ndim == 2 else -1)
        width = 4 if start == "q0" else n
        if weights.ndim != 2 or weights.shape[0] < 1 or weights.shape[1] != n or n < 1:
            raise LibraryError(f"{source}: arrays field {names[0]!r}: expected shape (N, {n if n > 0 else 'n'}), "
                               f"N >= 1; got {weights.shape}")
        for key in names[1:]:
            if arrays[key].shape != (width,):
                raise LibraryError(f"{source}: arrays field {key!r}: expected shape ({width},); "
                                   f"got {arrays[key].shape}")
