"""The report of a run: which skill to reteach, the report folder, and the summary table.

This is the paper's evaluation stage (Pairet et al. 2018, Fig. "bigpicture"): an evaluator
inspects the run and decides whether a skill must be retaught. Since the skills are taught
one at a time, each failed metric points at the one skill whose behaviour it measures:

========================================  ====================  ===========================
failed metric                             skill role            why
========================================  ====================  ===========================
goal_position_error, goal_angle_error     task_dynamics         the DMP sets where the
                                                                object goes
similarity_kl                             task_dynamics         the DMP sets how it goes
min_clearance                             obstacle_avoidance    its (gamma, beta) set how
                                                                far paths steer away
dropped, force_in_band_fraction,          grasp_maintenance     F_d (or D_d) and the gain
slip_max, slip_rate_mean                                        keep the parcel held
chain_position_error_max,                 grasp_maintenance     the relative skill keeps
chain_angle_error_max                                           the hands in step
========================================  ====================  ===========================

When the parcel was dropped, a missed goal is a consequence of the drop and is attributed
to grasp maintenance alone. A skill is named only when nothing else explains its failed
metric: a safe stop that no skill causes (a target out of reach, a failed or infeasible QP:
:data:`STOP_NOT_A_SKILL`) explains the missed goal, and an injected fault explains the
metrics it disturbs; the report then says what happened instead. The safe stop itself
(reason, time, phase, culprits) heads the table. ``joint_margin_min`` and ``tick_time_p99`` are not skills'
failures (task geometry outside the reachable workspace; controller speed): the report
lists them under "not a skill". Advice is ordered grasp maintenance, obstacle avoidance,
task dynamics: the first is the root cause most often (a lost grasp spoils everything).

:func:`write_report` writes into a folder: ``metrics.json``, the run log (``run.npz`` +
``run.json``), ``paths_3d.png``, ``force.png``, ``clearance.png``, ``chain_error.png``
(matplotlib's Agg canvas, no pyplot state), and returns a :class:`Report` whose ``summary``
is the plain-text table the CLI prints.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.evaluation.log import PHASES, SKILL_ROLES, EvaluationError, RunLog
from qpdual.evaluation.metrics import Metric, Metrics, write_metrics_json

#: Failed metric -> the skill role to reteach (module docstring).
RETEACH_MAP: dict[str, str] = {
    "goal_position_error": "task_dynamics",
    "goal_angle_error": "task_dynamics",
    "similarity_kl": "task_dynamics",
    "min_clearance": "obstacle_avoidance",
    "dropped": "grasp_maintenance",
    "force_in_band_fraction": "grasp_maintenance",
    "slip_max": "grasp_maintenance",
    "slip_rate_mean": "grasp_maintenance",
    "chain_position_error_max": "grasp_maintenance",
    "chain_angle_error_max": "grasp_maintenance",
}
#: Failed metrics that no skill's reteaching fixes, with what to look at instead.
NOT_A_SKILL: dict[str, str] = {
    "joint_margin_min": "task geometry: a pose outside the reachable workspace (see the reachability map)",
    "tick_time_p99": "controller speed: the tick exceeds the control period",
    "obstacle_contact": "safety: an obstacle touched the robot or the parcel (the QP's clearance rows, "
                        "not a learned skill, keep the collision cover clear; see the contacts in run.json)",
    "arm_contact": "safety: the arms hit each other (the QP's self-collision rows, not a learned skill, "
                   "keep them apart: run with --self-collision)",
}
_ROLE_ORDER = ("grasp_maintenance", "obstacle_avoidance", "task_dynamics")
_ROLE_WHY = {
    "task_dynamics": "the learned task dynamics (DMP) set where and how the parcel moves",
    "obstacle_avoidance": "the learned steering (gamma, beta) sets how far the path keeps from obstacles",
    "grasp_maintenance": "the learned F_d / D_d and gain keep the parcel held between the palms",
}
#: Rows of the summary table, in order.
SUMMARY_METRICS: tuple[str, ...] = (
    "safe_stop", "goal_position_error", "goal_angle_error", "dropped", "obstacle_contact", "arm_contact",
    "min_clearance",
    "force_in_band_fraction",
    "force_time_outside_band", "chain_position_error_max", "chain_angle_error_max", "joint_margin_min",
    "tick_time_p99", "slip_max", "slip_rate_mean", "similarity_kl", "tracking_degraded_fraction",
)
#: Safe-stop reasons that no skill causes, with what to look at instead. A run that
#: stopped for one of them does not blame a skill for the goal it then missed.
STOP_NOT_A_SKILL: dict[str, str] = {
    "unreachable": "task geometry: a target out of the robot's reach or blocked (see 'qpdual reachability')",
    "solver_failure": "the QP solver gave no usable solution (try another --solver; see the culprits)",
    "infeasible": "the constraints conflict (see the culprits): the task asks what the limits forbid",
    "controller_safe_stop": "the controller stopped (see the culprits)",
}
#: Metrics a stop explains: the goal it never reached and the path it never finished.
_EXPLAINED_BY_STOP = ("goal_position_error", "goal_angle_error", "similarity_kl")
#: Metrics a fault of each kind can explain (faults recorded in ``extra["faults"]``).
_EXPLAINED_BY_FAULT = {
    "force": ("dropped", "force_in_band_fraction", "slip_max", "slip_rate_mean", "chain_position_error_max",
              "chain_angle_error_max", "goal_position_error", "goal_angle_error"),
    "push": ("dropped", "force_in_band_fraction", "slip_max", "slip_rate_mean", "chain_position_error_max",
             "chain_angle_error_max", "goal_position_error", "goal_angle_error", "similarity_kl"),
    "solver": tuple(RETEACH_MAP),
}


@dataclass(frozen=True)
class ReteachAdvice:
    """Reteach skill ``skill`` (its role ``role``) because ``metrics`` failed."""

    role: str
    skill: str
    metrics: tuple[str, ...]
    reason: str


def _fault_family(fault: Any) -> str:
    """``force``, ``push`` or ``solver`` for a recorded fault (a dict ``{kind: ...}`` or
    ``{"kind": ...}``, or its name)."""
    if isinstance(fault, dict):
        kind = str(fault.get("kind") or next(iter(fault), ""))
    else:
        kind = str(fault)
    return "solver" if kind.startswith("solver") else "push" if kind.startswith("push") else "force"


def reteach_advice(metrics: Metrics, skills: dict[str, str] | None = None, *,
                   safe_stop: dict[str, Any] | None = None,
                   faults: list[Any] | None = None) -> tuple[list[ReteachAdvice], list[tuple[str, str]]]:
    """Map failed metrics to skills (module docstring).

    Returns ``(advice, not_a_skill)``: one :class:`ReteachAdvice` per skill to reteach,
    in priority order, and ``(metric, what to look at)`` for failures no skill explains.
    ``skills`` maps role -> skill name (default: the role itself).

    A skill is named only when its own metric failed and nothing else explains it:
    ``safe_stop`` (the run's record) for a reason in :data:`STOP_NOT_A_SKILL` explains the
    missed goal; injected ``faults`` explain the metrics they disturb (force faults the
    grasp, pushes the grasp and the path, a failing solver everything). Those failures are
    listed under ``not_a_skill`` with what happened instead.
    """
    skills = skills or {}
    failed = [m.name for m in metrics.failed if m.name != "safe_stop"]
    dropped = "dropped" in failed
    by_role: dict[str, list[str]] = {}
    others: list[tuple[str, str]] = []
    stop_reason = (safe_stop or {}).get("reason")
    if stop_reason in STOP_NOT_A_SKILL:
        stop_note = f"the run stopped ({stop_reason}): {STOP_NOT_A_SKILL[stop_reason]}"
        others += [(name, stop_note) for name in failed if name in _EXPLAINED_BY_STOP]
        failed = [name for name in failed if name not in _EXPLAINED_BY_STOP]
    for fault in faults or ():
        family = _fault_family(fault)
        explained = [name for name in failed if name in _EXPLAINED_BY_FAULT[family]]
        others += [(name, f"an injected {family} fault ({fault}) explains it; reteach only if it fails "
                          f"without the fault") for name in explained]
        failed = [name for name in failed if name not in explained]
    for name in failed:
        role = RETEACH_MAP.get(name)
        if role == "task_dynamics" and dropped and name.startswith("goal_"):
            role = "grasp_maintenance"
        if role is not None:
            by_role.setdefault(role, []).append(name)
        else:
            others.append((name, NOT_A_SKILL.get(name, "no skill mapped to this metric")))
    advice = [
        ReteachAdvice(role, skills.get(role, role), tuple(by_role[role]), _ROLE_WHY[role])
        for role in _ROLE_ORDER
        if role in by_role
    ]
    return advice, others


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote, the advice, and the summary table text."""

    folder: Path
    metrics_path: Path
    log_paths: tuple[Path, Path] | None
    plots: dict[str, Path]
    advice: list[ReteachAdvice]
    not_a_skill: list[tuple[str, str]]
    summary: str
    extra_files: dict[str, Path] = field(default_factory=dict)


def write_report(
    folder: str | os.PathLike[str],
    log: RunLog,
    metrics: Metrics,
    *,
    skills: dict[str, str] | None = None,
    plots: bool = True,
    save_log: bool = True,
    demonstration: Any = None,
    html: bool | None = None,
) -> Report:
    """Write the report folder of a run and return the :class:`Report`.

    ``skills`` (role -> name) defaults to ``log.metadata.skills``. ``plots=False`` skips
    the PNGs (fast); ``save_log=False`` skips ``run.npz``/``run.json``. ``demonstration``
    (a Demonstration or (T, 3) positions [m]) is overlaid on the paths; ``html`` (default:
    as ``plots``) writes ``report.html`` (:func:`qpdual.evaluation.html_report.write_html_report`).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    skills = dict(log.metadata.skills if skills is None else skills)
    unknown = sorted(set(skills) - set(SKILL_ROLES))
    if unknown:
        raise EvaluationError("write_report", "skills", f"roles among {SKILL_ROLES}", f"unknown roles {unknown}")
    metrics_path = write_metrics_json(metrics, folder / "metrics.json")
    log_paths = log.save(folder / "run") if save_log else None
    plot_paths: dict[str, Path] = {}
    if plots:
        from qpdual.evaluation import plots as plotting

        plot_paths = {
            "paths_3d": plotting.plot_paths_3d(log, folder / "paths_3d.png", demonstration),
            "paths_views": plotting.plot_path_views(log, folder / "paths_views.png", demonstration),
            "force": plotting.plot_force(log, folder / "force.png"),
            "clearance": plotting.plot_clearance(log, folder / "clearance.png",
                                                 threshold=_threshold(metrics, "min_clearance")),
            "chain_error": plotting.plot_chain_error(log, folder / "chain_error.png",
                                                     threshold=_threshold(metrics, "chain_position_error_max"),
                                                     angle_threshold=_threshold(metrics, "chain_angle_error_max")),
        }
    extra = log.metadata.extra
    advice, others = reteach_advice(metrics, skills, safe_stop=extra.get("safe_stop"), faults=extra.get("faults"))
    summary = summary_table(log, metrics, advice, others, folder)
    extra_files: dict[str, Path] = {}
    if plots if html is None else html:
        from qpdual.evaluation.html_report import write_html_report

        extra_files["html"] = write_html_report(folder, log=log, metrics=metrics, summary=summary)
    return Report(folder, metrics_path, log_paths, plot_paths, advice, others, summary, extra_files)


def _threshold(metrics: Metrics, name: str) -> float | None:
    return metrics[name].threshold if name in metrics else None


# --------------------------------------------------------------------------- the table
_TICK_TIME = ("tick_time_median", "tick_time_p99", "tick_time_max")


def _display(metric: Metric, value: Any) -> str:
    """Value in a readable unit: mm, mm/s, deg, %, ms for tick times."""
    if value is None:
        return "-"
    if metric.unit == "bool":
        return "yes" if value else "no"
    v = float(value)
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    unit = metric.unit
    if unit == "m":
        return f"{v * 1e3:.2f} mm"
    if unit == "m/s":
        return f"{v * 1e3:.3f} mm/s"
    if unit == "rad":
        return f"{math.degrees(v):.2f} deg"
    if unit == "1":
        return f"{v * 100:.2f} %"
    if unit == "s":
        return f"{v * 1e3:.3f} ms" if metric.name in _TICK_TIME else f"{v:.3f} s"
    return f"{v:.3g} {unit}"


def _result(metric: Metric) -> str:
    if metric.passed is None:
        not_judged = metric.threshold is not None or metric.value is None or "not judged" in metric.note
        return "n/a" if not_judged else "info"
    return "pass" if metric.passed else "FAIL"


def summary_table(
    log: RunLog,
    metrics: Metrics,
    advice: list[ReteachAdvice],
    not_a_skill: list[tuple[str, str]],
    folder: str | os.PathLike[str] | None,
) -> str:
    """Plain-text summary with aligned columns: what happened, what to reteach, where."""
    meta = log.metadata
    verdict = "SUCCESS" if metrics.success else "FAILED"
    failed = metrics.failed
    head = (f"qpdual run '{meta.task}' (seed {meta.seed}): {verdict}"
            + (", all metrics passed" if not failed else
               f" (the parcel was placed), but {len(failed)} metric(s) failed" if metrics.success else
               f", {len(failed)} metric(s) failed"))
    phases = [PHASES[p] for p in np.unique(log.phase)]
    lines = [head, f"{log.size} ticks over {log.t[-1] - log.t[0]:.2f} s; phases: {', '.join(phases)}; "
             f"obstacle events: {len(meta.obstacle_events)}"]
    stop = meta.extra.get("safe_stop")
    if stop:
        lines.append(f"SAFE STOP: {metrics['safe_stop'].note}" if "safe_stop" in metrics else f"SAFE STOP: {stop}")
    if meta.extra.get("faults"):
        lines.append("faults injected: " + "; ".join(map(str, meta.extra["faults"])))
    lines.append("")
    rows = [("metric", "value", "threshold", "result", "note")]
    for name in SUMMARY_METRICS:
        if name not in metrics:
            continue
        m = metrics[name]
        thr = "-" if m.threshold is None else f"{m.comparison} {_display(m, m.threshold)}"
        if m.unit == "bool":
            thr = "no"
        rows.append((name.replace("_", " "), _display(m, m.value), thr, _result(m), m.note))
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    for r in rows:
        lines.append("  ".join(r[c].ljust(widths[c]) for c in range(4)) + ("  " + r[4] if r[4] else "").rstrip())
    lines.append("")
    if advice:
        for a in advice:
            lines.append(f"reteach: {a.skill} ({a.role.replace('_', ' ')}) because "
                         f"{', '.join(a.metrics)} failed: {a.reason}")
    else:
        lines.append("reteach: none")
    for name, cause in not_a_skill:
        lines.append(f"not a skill: {name} failed: {cause}")
    if folder is not None:
        lines.append(f"report: {Path(folder).resolve()}")
    return "\n".join(line.rstrip() for line in lines)
