"""The metrics of one run, each with its pass/fail threshold, and the ``metrics.json`` file.

Definitions (a :class:`~qpdual.evaluation.log.RunLog` with ticks :math:`i = 0..N-1`):

- **goal_position_error** :math:`\\lVert p_{N-1} - g \\rVert` [m], the parcel's last
  position against ``metadata.goal_position``; pass if :math:`\\le` 1 cm.
- **goal_angle_error** :math:`2\\arccos|\\langle q_{N-1}, q_g\\rangle|` [rad]; pass if
  :math:`\\le 5°`.
- **dropped**: any tick flagged ``dropped``; pass if never.
- **obstacle_contact**: MuJoCo reported a contact between an obstacle and a robot geom
  or the parcel on some tick (``metadata.extra["obstacle_contact_count"]``, recorded by
  the closed loop with the first contacts in ``extra["obstacle_contacts"]``); pass if
  never. Not judged when the log does not record contacts.
- **arm_contact**: MuJoCo found the left and the right arm overlapping on some tick
  (``metadata.extra["arm_contact_ticks"]``, the closed loop's self-distance monitor: the
  MJCF lets the robot's geoms pass through each other, so nothing else sees it); pass if
  never. Not judged when the log does not record it.
- **success** = goal_position_error, goal_angle_error and dropped all pass (issue 5:
  "parcel at the goal within 1 cm and 5°, never dropped"), and obstacle_contact and
  arm_contact do not fail (issue 10: a run that touched an obstacle is not a success; nor
  is one whose arms hit each other).
- **min_clearance** :math:`\\min_i c_i` [m] (``inf`` without obstacles); pass if
  :math:`> 0` (no contact between obstacle and robot or parcel).
- **force_*** over the *transport* ticks :math:`\\mathcal T`: per hand mean, min, max [N];
  **force_in_band_fraction** = :math:`|\\{i \\in \\mathcal T: F_{L,i}, F_{R,i} \\in
  [b^{lo}_i, b^{hi}_i]\\}| / |\\mathcal T|` (both palms inside their band; a NaN force on a
  tick where others are sensed counts as outside), pass if :math:`\\ge 0.99`;
  **force_time_outside_band** :math:`\\sum_{i \\in \\mathcal T, \\text{outside}} \\Delta t_i`
  [s] with :math:`\\Delta t_i = t_{i+1} - t_i` and the last tick taking its predecessor's
  step. Not judged when no transport tick has a sensed force.
- **chain_position_error_max / _rms** [m] and **chain_angle_error_max** [rad] over the
  ticks where the closed chain is recorded (finite); max position pass if :math:`\\le`
  2 mm; angle pass if :math:`\\le 2°` (our choice: the targets give none).
- **joint_margin_min** :math:`\\min_{i,j} \\min(q_{ij} - q^{lo}_j, q^{hi}_j - q_{ij})`
  [rad]; pass if :math:`\\ge 0`. The note names the joint.
- **tick_time_median / _p99 / _max** [s] (``numpy.percentile``, linear interpolation);
  p99 pass if :math:`\\le` the control period ``metadata.control_dt`` (not judged without).
- **slip_max** :math:`\\max_{i,k} s_{ik}` [m] and **slip_rate_mean**
  :math:`\\max_k (s_{k,last} - s_{k,first}) / (t_{last} - t_{first})` [m/s] over the ticks
  where slip is recorded; pass if :math:`\\le` 5 mm and :math:`\\le` 1 mm/s (our choice:
  the issue measured 0.2 mm/s creep in MuJoCo).
- **safe_stop**: the closed loop's safety record (``metadata.extra["safe_stop"]``: reason,
  time, phase, detail, culprits); pass if the run did not stop. **tracking_degraded_fraction**:
  fraction of ticks on which the controller reported TRACKING_DEGRADED (informational; the
  note counts every status code).
- **similarity_kl**: :func:`qpdual.evaluation.similarity.kl_similarity` between the
  demonstration(s) and the parcel path over the transport ticks (and the first tick
  after them, where transport ends) [nats]; pass if
  :math:`\\le 1` (about 1.4 bandwidths of mean deviation). Judged only when no obstacle was
  present during transport (an obstacle bends the path by design); not computed without a
  demonstration.

A metric whose threshold is ``None`` is informational; ``passed`` is then ``None``, as it
is when the quantity was not measured (the ``note`` says why).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from qpdual.evaluation.log import (
    SIDES,
    EvaluationError,
    RunLog,
    _atomic_write_text,
    quaternion_angle,
)
from qpdual.evaluation.similarity import Trajectory, kl_similarity

METRICS_FORMAT = "qpdual-metrics"
METRICS_VERSION = 1

Comparison = Literal["<=", ">=", "<", ">"]
#: The controller's status code for a hand short of its reference
#: (``qpdual.control.controller.StatusCode.TRACKING_DEGRADED``; a test checks they agree).
TRACKING_DEGRADED = 2


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail thresholds (SI units). Defaults: issue 5's targets, else documented choices.

    ``tick_time_p99_max = None`` means: use the run's ``control_dt``. Set any threshold to
    ``None`` to make its metric informational.
    """

    goal_position: float | None = 0.01
    goal_angle: float | None = math.radians(5.0)
    min_clearance: float | None = 0.0
    force_in_band_fraction: float | None = 0.99
    chain_position_error_max: float | None = 0.002
    chain_angle_error_max: float | None = math.radians(2.0)
    joint_margin_min: float | None = 0.0
    tick_time_p99_max: float | None = None
    slip_max: float | None = 0.005
    slip_rate_mean: float | None = 0.001
    similarity_kl: float | None = 1.0


@dataclass(frozen=True)
class Metric:
    """One measured quantity, its unit and its verdict.

    ``value`` is in SI units (``unit``); ``passed`` is ``None`` when not judged.
    """

    name: str
    value: float | bool | None
    unit: str
    description: str
    threshold: float | None = None
    comparison: Comparison | None = None
    passed: bool | None = None
    note: str = ""


def _judge(value: float | None, threshold: float | None, comparison: Comparison) -> bool | None:
    if value is None or threshold is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return bool({"<=": value <= threshold, ">=": value >= threshold,
                 "<": value < threshold, ">": value > threshold}[comparison])


def _metric(name: str, value: float | None, unit: str, description: str, threshold: float | None = None,
            comparison: Comparison = "<=", note: str = "") -> Metric:
    v = None if value is None else float(value)
    return Metric(name, v, unit, description, threshold, comparison if threshold is not None else None,
                  _judge(v, threshold, comparison), note)


@dataclass
class Metrics:
    """All metrics of a run, by name, in a stable order; ``success`` per issue 5."""

    task: str
    seed: int
    items: dict[str, Metric] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Metric:
        return self.items[name]

    def __contains__(self, name: str) -> bool:
        return name in self.items

    @property
    def success(self) -> bool:
        contacts = (self.items.get("obstacle_contact"), self.items.get("arm_contact"))
        return (all(self.items[n].passed is True for n in ("goal_position_error", "goal_angle_error", "dropped"))
                and all(c is None or c.passed is not False for c in contacts))

    @property
    def failed(self) -> list[Metric]:
        """Metrics whose threshold was not met (not-judged ones excluded)."""
        return [m for m in self.items.values() if m.passed is False]

    @property
    def all_passed(self) -> bool:
        return self.success and not self.failed

    def to_json(self) -> dict[str, Any]:
        return {
            "format": METRICS_FORMAT,
            "version": METRICS_VERSION,
            "task": self.task,
            "seed": self.seed,
            "success": self.success,
            "all_passed": self.all_passed,
            "metrics": {n: {k: _encode(v) for k, v in asdict(m).items()} for n, m in self.items.items()},
        }

    @classmethod
    def from_json(cls, doc: Any, source: str = "metrics.json") -> "Metrics":
        if not isinstance(doc, dict) or doc.get("format") != METRICS_FORMAT:
            raise EvaluationError(source, "format", repr(METRICS_FORMAT),
                                  repr(doc.get("format") if isinstance(doc, dict) else doc))
        if doc.get("version") != METRICS_VERSION:
            raise EvaluationError(source, "version", str(METRICS_VERSION), repr(doc.get("version")))
        for key in ("task", "seed", "metrics"):
            if key not in doc:
                raise EvaluationError(source, key, "present", "missing")
        items = {}
        for name, d in doc["metrics"].items():
            try:
                items[name] = Metric(**{k: _decode(v) if k in ("value", "threshold") else v for k, v in d.items()})
            except TypeError as exc:
                raise EvaluationError(source, f"metrics.{name}",
                                      f"keys {list(Metric.__dataclass_fields__)}", str(exc)) from None
        return cls(task=doc["task"], seed=int(doc["seed"]), items=items)


def _encode(v: Any) -> Any:
    """JSON has no inf/NaN: write them as the strings "inf", "-inf", "nan"."""
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def _decode(v: Any) -> Any:
    return float(v) if v in ("nan", "inf", "-inf") else v


def write_metrics_json(metrics: Metrics, path: str | os.PathLike[str]) -> Path:
    """Write ``metrics.json`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    _atomic_write_text(path, json.dumps(metrics.to_json(), indent=2, allow_nan=False) + "\n")
    return path


def read_metrics_json(path: str | os.PathLike[str]) -> Metrics:
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EvaluationError(str(path), "file", "an existing metrics.json", "missing") from None
    except json.JSONDecodeError as exc:
        raise EvaluationError(str(path), "file", "valid JSON", str(exc)) from None
    return Metrics.from_json(doc, str(path))


def tick_durations(t: np.ndarray) -> np.ndarray:
    """:math:`\\Delta t_i = t_{i+1} - t_i`, the last tick taking its predecessor's step [s]."""
    if t.size < 2:
        return np.zeros_like(t)
    dt = np.empty_like(t)
    dt[:-1] = np.diff(t)
    dt[-1] = dt[-2]
    return dt


def compute_metrics(
    log: RunLog,
    *,
    demonstration: Any | None = None,
    thresholds: Thresholds = Thresholds(),
    similarity_goal: Any | None = None,
) -> Metrics:
    """Every metric of the module docstring, judged against ``thresholds``.

    ``demonstration``: one or several demonstrated object paths (objects with ``t`` and
    ``position``) for the similarity; ``similarity_goal``: the goal the executed transport
    path is measured against (default: its own last sample).
    """
    log.validate("compute_metrics")
    meta = log.metadata
    th = thresholds
    out = Metrics(task=meta.task, seed=meta.seed)
    add = lambda m: out.items.__setitem__(m.name, m)  # noqa: E731

    # -- success
    goal = np.asarray(meta.goal_position)
    add(_metric("goal_position_error", float(np.linalg.norm(log.parcel_position[-1] - goal)), "m",
                "parcel position at the last tick vs the goal", th.goal_position))
    add(_metric("goal_angle_error",
                float(quaternion_angle(log.parcel_quaternion[-1], np.asarray(meta.goal_quaternion))),
                "rad", "parcel orientation at the last tick vs the goal", th.goal_angle))
    dropped = bool(np.any(log.dropped))
    first_drop = f"first at t = {log.t[np.argmax(log.dropped)]:.3f} s" if dropped else ""
    add(Metric("dropped", dropped, "bool", "the parcel was lost at some tick", None, None, not dropped, first_drop))
    add(_contact_metric(meta.extra))
    add(_arm_contact_metric(meta.extra))

    # -- clearance
    clearance = float(np.min(log.clearance))
    add(_metric("min_clearance", clearance, "m", "minimum distance between obstacles and robot links / parcel",
                th.min_clearance, ">", "" if math.isfinite(clearance) else "no obstacle during the run"))

    # -- contact force over the transport ticks
    transport = log.phase_mask("transport")
    force = log.contact_force[transport]
    band = log.force_band[transport]
    dt = tick_durations(log.t)[transport]
    sensed = np.isfinite(force)
    if not np.any(transport):
        note = "no transport ticks"
    elif not np.any(sensed):
        note = "force not sensed" if not meta.force_sensing else "no sensed force during transport"
    else:
        note = ""
    for k, side in enumerate(SIDES):
        fk = force[sensed[:, k], k]
        for stat, fn in (("mean", np.mean), ("min", np.min), ("max", np.max)):
            add(_metric(f"force_{side}_{stat}", float(fn(fk)) if fk.size else None, "N",
                        f"{side} palm normal force over transport, {stat}", note=note))
    if note:
        add(_metric("force_in_band_fraction", None, "1", "fraction of transport ticks with both forces in band",
                    th.force_in_band_fraction, ">=", note))
        add(_metric("force_time_outside_band", None, "s",
                    "time with a force outside the band during transport", note=note))
    else:
        with np.errstate(invalid="ignore"):
            inside = np.all((force >= band[:, :1]) & (force <= band[:, 1:]), axis=1)
        if np.any(~np.isfinite(band)):
            note = "no force band (F_d unknown) on some transport ticks: those count as outside"
        add(_metric("force_in_band_fraction", float(np.mean(inside)), "1",
                    "fraction of transport ticks with both forces in [0.5, 2] F "
                    "(F: the squeeze commanded that tick)", th.force_in_band_fraction, ">=", note))
        add(_metric("force_time_outside_band", float(np.sum(dt[~inside])), "s",
                    "time with a force outside the band during transport"))

    # -- closed chain
    pos_err = log.chain_position_err[np.isfinite(log.chain_position_err)]
    ang_err = log.chain_angle_err[np.isfinite(log.chain_angle_err)]
    note = "" if pos_err.size else "closed-chain error not recorded"
    add(_metric("chain_position_error_max", float(pos_err.max()) if pos_err.size else None, "m",
                "closed-chain relative-pose error, position, max", th.chain_position_error_max, note=note))
    add(_metric("chain_position_error_rms", float(np.sqrt(np.mean(pos_err**2))) if pos_err.size else None, "m",
                "closed-chain relative-pose error, position, RMS", note=note))
    add(_metric("chain_angle_error_max", float(ang_err.max()) if ang_err.size else None, "rad",
                "closed-chain relative-pose error, angle, max", th.chain_angle_error_max,
                note="" if ang_err.size else "closed-chain error not recorded"))

    # -- joint limits
    margin = log.joint_margin
    i, j = np.unravel_index(int(np.argmin(margin)), margin.shape)
    add(_metric("joint_margin_min", float(margin[i, j]), "rad", "smallest distance of a joint to its limit",
                th.joint_margin_min, ">=", f"{meta.joint_names[j]} at t = {log.t[i]:.3f} s"))

    # -- tick time
    tt = log.tick_time[np.isfinite(log.tick_time)]
    budget = th.tick_time_p99_max if th.tick_time_p99_max is not None else meta.control_dt
    note = "" if tt.size else "tick time not recorded"
    add(_metric("tick_time_median", float(np.median(tt)) if tt.size else None, "s",
                "controller tick time, median", note=note))
    add(_metric("tick_time_p99", float(np.percentile(tt, 99)) if tt.size else None, "s",
                "controller tick time, 99th percentile", budget,
                note=note or ("" if budget is not None else "no control period to compare with")))
    add(_metric("tick_time_max", float(np.max(tt)) if tt.size else None, "s", "controller tick time, max", note=note))

    # -- slip
    slip = log.slip
    held = np.isfinite(slip)
    if np.any(held):
        rates = []
        for k in range(2):
            idx = np.flatnonzero(held[:, k])
            if idx.size >= 2 and log.t[idx[-1]] > log.t[idx[0]]:
                rates.append((slip[idx[-1], k] - slip[idx[0], k]) / (log.t[idx[-1]] - log.t[idx[0]]))
        add(_metric("slip_max", float(np.max(slip[held])), "m",
                    "parcel displacement relative to a palm, max", th.slip_max))
        add(_metric("slip_rate_mean", float(max(rates)) if rates else None, "m/s",
                    "mean slip rate over the held ticks (worst palm)", th.slip_rate_mean,
                    note="" if rates else "fewer than two held ticks"))
    else:
        add(_metric("slip_max", None, "m", "parcel displacement relative to a palm, max", th.slip_max,
                    note="slip not recorded"))
        add(_metric("slip_rate_mean", None, "m/s", "mean slip rate over the held ticks (worst palm)",
                    th.slip_rate_mean, note="slip not recorded"))

    # -- similarity to the demonstration
    add(_similarity_metric(log, transport, demonstration, th.similarity_kl, similarity_goal))

    # -- the run's safety outcome (the closed loop's record; absent in logs that predate it)
    add(_safe_stop_metric(meta.extra.get("safe_stop")))
    counts = meta.extra.get("status_ticks")
    statuses = np.asarray(log.status)
    degraded = float(np.mean(statuses == TRACKING_DEGRADED)) if statuses.size else None
    add(_metric("tracking_degraded_fraction", degraded, "1",
                "fraction of ticks with a hand short of its reference (TRACKING_DEGRADED)",
                note="" if not counts else "controller status ticks: " + ", ".join(
                    f"{name} {n}" for name, n in counts.items() if n)))
    return out


def _safe_stop_metric(stop: dict[str, Any] | None) -> Metric:
    """``safe_stop``: whether the run stopped safely before its end; pass if it did not.
    The note gives the reason, time, phase, detail and culprits."""
    if not stop:
        return Metric("safe_stop", False, "bool", "the run stopped safely before its end", None, None, True, "")
    culprits = stop.get("culprits") or ()
    note = (f"{stop.get('reason')} at t = {float(stop.get('t', math.nan)):.2f} s in {stop.get('phase') or '?'}"
            + (f": {stop['detail']}" if stop.get("detail") else "")
            + (f" (culprits: {', '.join(culprits)})" if culprits else ""))
    return Metric("safe_stop", True, "bool", "the run stopped safely before its end", None, None, False, note)


def _contact_metric(extra: dict[str, Any]) -> Metric:
    """``obstacle_contact`` from the closed loop's record (module docstring)."""
    name, desc = "obstacle_contact", "an obstacle touched the robot or the parcel at some tick"
    count = extra.get("obstacle_contact_count")
    if count is None:
        return Metric(name, None, "bool", desc, None, None, None, "contacts not recorded")
    contacts = extra.get("obstacle_contacts") or []
    touched = int(count) > 0
    note = ""
    if touched:
        first = contacts[0] if contacts else {}
        deepest = max((float(c.get("depth", 0.0)) for c in contacts), default=0.0)
        note = (f"{int(count)} contact(s), first at t = {float(first.get('t', math.nan)):.3f} s on "
                f"{first.get('geom', '?')} (obstacle slot {first.get('slot', '?')}), "
                f"deepest listed {1e3 * deepest:.1f} mm")
    return Metric(name, touched, "bool", desc, None, None, not touched, note)


def _arm_contact_metric(extra: dict[str, Any]) -> Metric:
    """``arm_contact`` from the closed loop's self-distance record (module docstring)."""
    name, desc = "arm_contact", "the two arms overlapped in MuJoCo at some tick"
    ticks = extra.get("arm_contact_ticks")
    if ticks is None:
        return Metric(name, None, "bool", desc, None, None, None, "arm-arm distance not recorded")
    touched = int(ticks) > 0
    closest = (extra.get("self_distance_min_m") or {}).get("arms")
    note = ""
    if touched:
        note = f"{int(ticks)} tick(s) with the arms overlapping"
        if closest is not None and math.isfinite(float(closest)):
            note += f", deepest {-1e3 * float(closest):.1f} mm"
    return Metric(name, touched, "bool", desc, None, None, not touched, note)


def _similarity_metric(log: RunLog, transport: np.ndarray, demonstration: Any, threshold: float | None,
                       goal: Any) -> Metric:
    name, unit = "similarity_kl", "nats"
    desc = "symmetrised KL divergence between demonstrated and executed transport behaviour"
    if demonstration is None:
        return _metric(name, None, unit, desc, threshold, note="no demonstration given")
    idx = np.flatnonzero(transport)
    if idx.size and idx[-1] + 1 < log.size:
        # the transport segment ends where the next phase starts: include that sample
        idx = np.append(idx, idx[-1] + 1)
    if idx.size < 3:
        return _metric(name, None, unit, desc, threshold, note="fewer than 3 transport ticks")
    t = log.t[idx]
    keep = np.concatenate([[True], np.diff(t) > 0])  # repeated times carry no motion information
    executed = Trajectory(t[keep], log.parcel_position[idx][keep])
    sim = kl_similarity(demonstration, executed, executed_goal=goal)
    obstacle = bool(np.any(np.isfinite(log.clearance[idx])))
    note = (f"D(demo||robot) = {sim.demo_to_robot:.3g}, D(robot||demo) = {sim.robot_to_demo:.3g}"
            + ("; not judged: an obstacle was present during transport" if obstacle else ""))
    return _metric(name, sim.symmetric, unit, desc, None if obstacle else threshold, note=note)
