"""Which skill to reteach for each failed metric, the report folder, and the summary table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runlog_fixtures import DT, F_D, GOAL, SKILLS, make_log
from qpdual.evaluation.log import EvaluationError, RunLog
from qpdual.evaluation.metrics import compute_metrics, read_metrics_json
from qpdual.evaluation.report import reteach_advice, summary_table, write_report

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _advice(log):
    return reteach_advice(compute_metrics(log), SKILLS)


def test_a_clean_run_needs_no_reteaching():
    advice, others = _advice(make_log())
    assert advice == [] and others == []


def test_force_out_of_band_names_the_grasp_maintenance_skill():
    advice, _ = _advice(make_log(force=lambda t, k: 1.0 if 1.0 <= t < 1.5 else F_D))
    assert [(a.role, a.skill, a.metrics) for a in advice] == [("grasp_maintenance", "grasp_5N", ("force_in_band_fraction",))]


def test_touching_an_obstacle_names_the_obstacle_avoidance_skill():
    advice, _ = _advice(make_log(clearance=lambda t: -0.002 if 1.0 <= t < 1.2 else 0.03))
    assert [(a.role, a.skill, a.metrics) for a in advice] == [("obstacle_avoidance", "reckless", ("min_clearance",))]


def test_missing_the_goal_names_the_task_dynamics_skill():
    advice, _ = _advice(make_log(goal_reached=GOAL + np.array([0.0, 0.03, 0.0])))
    assert [(a.role, a.skill, a.metrics) for a in advice] == [("task_dynamics", "pick_and_place", ("goal_position_error",))]


def test_a_drop_blames_grasp_maintenance_for_the_missed_goal_too():
    advice, _ = _advice(make_log(drop_at=2.0))
    assert len(advice) == 1
    assert advice[0].role == "grasp_maintenance"
    # after the drop the palms press on nothing: the force leaves its band too
    assert set(advice[0].metrics) == {"dropped", "goal_position_error", "force_in_band_fraction"}


def test_several_failures_are_ordered_grasp_then_obstacle_then_task():
    log = make_log(goal_reached=GOAL + np.array([0.0, 0.03, 0.0]), slip_rate=3e-3,
                   clearance=lambda t: -0.001 if 1.0 <= t < 1.2 else math.inf)
    advice, _ = _advice(log)
    assert [a.role for a in advice] == ["grasp_maintenance", "obstacle_avoidance", "task_dynamics"]
    assert advice[0].metrics == ("slip_max", "slip_rate_mean")


def test_joint_limits_and_slow_ticks_are_reported_as_not_a_skill():
    advice, others = _advice(make_log(q_offset=0.2, control_dt=1e-4))
    assert advice == []
    assert [name for name, _ in others] == ["joint_margin_min", "tick_time_p99"]
    assert "reachable workspace" in others[0][1]


def test_the_skill_name_defaults_to_its_role_when_unknown():
    advice, _ = reteach_advice(compute_metrics(make_log(drop_at=1.0)), {})
    assert advice[0].skill == "grasp_maintenance"


def test_report_folder_holds_metrics_plots_and_the_run_log(tmp_path):
    log = make_log(force=lambda t, k: 1.0 if 1.0 <= t < 1.5 else F_D,
                   clearance=lambda t: 0.03 - 0.02 * math.exp(-(((t - 1.8) / 0.3) ** 2)) if 1.0 <= t <= 3.0 else math.inf)
    log.obstacle_event(1.0, 0, "appear", "sphere", 0.04, (-0.35, 0.0, 0.1))
    log.obstacle_event(1.5, 0, "move", "sphere", 0.04, (-0.35, 0.02, 0.1))
    log.obstacle_event(2.0, 1, "appear", "box", (0.03, 0.03, 0.05), (-0.3, 0.05, 0.15))
    log.obstacle_event(3.0, 0, "vanish", "sphere", 0.04, (-0.35, 0.02, 0.1))
    metrics = compute_metrics(log)
    report = write_report(tmp_path / "report", log, metrics)
    names = sorted(p.name for p in (tmp_path / "report").iterdir())
    assert names == ["chain_error.png", "clearance.png", "force.png", "metrics.json", "paths_3d.png", "paths_views.png",
                     "report.html", "run.json", "run.npz"]
    for path in report.plots.values():
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    assert read_metrics_json(report.metrics_path).items == metrics.items
    back = RunLog.load(tmp_path / "report" / "run")
    np.testing.assert_array_equal(back.contact_force, log.contact_force)
    assert [a.skill for a in report.advice] == ["grasp_5N"]
    assert "reteach: grasp_5N (grasp maintenance) because force_in_band_fraction failed" in report.summary
    assert str((tmp_path / "report").resolve()) in report.summary


def test_summary_table_has_aligned_columns_and_says_what_happened(tmp_path):
    log = make_log(goal_reached=GOAL + np.array([0.0, 0.02, 0.0]))
    metrics = compute_metrics(log)
    advice, others = reteach_advice(metrics, SKILLS)
    text = summary_table(log, metrics, advice, others, tmp_path)
    lines = text.splitlines()
    assert lines[0] == "qpdual run 'synthetic_pick_and_place' (seed 11): FAILED, 1 metric(s) failed"
    header = next(i for i, line in enumerate(lines) if line.startswith("metric "))
    columns = [lines[header].index(c) for c in ("value", "threshold", "result")]
    rows = lines[header + 1 : lines.index("", header)]
    for row in rows:
        # every column starts where its header does
        for c in columns:
            assert row[c - 1] == " " and row[c] != " "
    goal_row = next(r for r in rows if r.startswith("goal position error"))
    assert goal_row.split()[3:7] == ["20.00", "mm", "<=", "10.00"] and "FAIL" in goal_row
    assert "reteach: pick_and_place (task dynamics) because goal_position_error failed" in text
    assert lines[-1] == f"report: {tmp_path.resolve()}"


def test_write_report_without_plots_is_fast_and_rejects_unknown_skill_roles(tmp_path):
    log = make_log()
    report = write_report(tmp_path / "r", log, compute_metrics(log), plots=False, save_log=False)
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["metrics.json"]
    assert "reteach: none" in report.summary and "SUCCESS, all metrics passed" in report.summary
    with pytest.raises(EvaluationError, match=r"write_report: field 'skills': expected roles among"):
        write_report(tmp_path / "r", log, compute_metrics(log), skills={"lifting": "x"}, plots=False)


def test_plots_draw_runs_without_force_sensing_or_obstacles(tmp_path):
    from qpdual.evaluation import plots

    log = make_log(force=None, control_dt=DT)
    assert plots.plot_force(log, tmp_path / "f.png").read_bytes()[:8] == PNG_SIGNATURE
    assert plots.plot_clearance(log, tmp_path / "c.png").read_bytes()[:8] == PNG_SIGNATURE


def test_obstacle_snapshots_draw_appearance_and_last_position_of_each_lifetime():
    from qpdual.evaluation.log import ObstacleEvent
    from qpdual.evaluation.plots import obstacle_snapshots

    ev = [ObstacleEvent(0.0, 0, "appear", "sphere", 0.05, (0, 0, 0)),
          ObstacleEvent(1.0, 0, "move", "sphere", 0.05, (0, 0.1, 0)),
          ObstacleEvent(2.0, 0, "move", "sphere", 0.05, (0, 0.2, 0)),
          ObstacleEvent(2.5, 1, "appear", "box", (0.1, 0.1, 0.1), (1, 1, 1)),
          ObstacleEvent(3.0, 0, "vanish", "sphere", 0.05, (0, 0.2, 0))]
    snaps = obstacle_snapshots(ev)
    assert [(e.slot, e.position, last) for e, last in snaps] == [
        (0, (0.0, 0.0, 0.0), False), (0, (0.0, 0.2, 0.0), True), (1, (1.0, 1.0, 1.0), True)]


# ---------------------------------------------------------------------------- safe stops, faults
def _stopped(log, reason, t=2.6, phase="transport", culprits=()):
    log.metadata.extra["safe_stop"] = {"reason": reason, "t": t, "phase": phase, "detail": "test detail",
                                       "culprits": list(culprits)}
    return log


@pytest.mark.parametrize("reason", ["unreachable", "solver_failure", "infeasible"])
def test_a_goal_missed_because_the_robot_stopped_for_a_non_skill_reason_names_no_skill(reason):
    log = _stopped(make_log(goal_reached=GOAL + np.array([0.0, 0.05, 0.0])), reason, culprits=("solver",))
    metrics = compute_metrics(log)
    assert metrics["safe_stop"].passed is False and metrics["goal_position_error"].passed is False
    advice, others = reteach_advice(metrics, SKILLS, safe_stop=log.metadata.extra["safe_stop"])
    assert advice == []
    assert [name for name, _ in others] == ["goal_position_error"]
    assert f"the run stopped ({reason})" in others[0][1]


def test_a_stop_for_slip_still_names_grasp_maintenance():
    log = _stopped(make_log(drop_at=2.0), "dropped")
    metrics = compute_metrics(log)
    advice, _ = reteach_advice(metrics, SKILLS, safe_stop=log.metadata.extra["safe_stop"])
    assert [a.role for a in advice] == ["grasp_maintenance"]


def test_an_injected_force_fault_explains_the_grasp_failures_instead_of_a_skill():
    log = make_log(force=lambda t, k: 1.0 if 1.0 <= t < 1.5 else F_D)
    metrics = compute_metrics(log)
    advice, others = reteach_advice(metrics, SKILLS, faults=[{"force_dropout": {"probability": 0.3}}])
    assert advice == []
    assert others[0][0] == "force_in_band_fraction" and "injected force fault" in others[0][1]
    # without the fault the same run names the skill
    assert [a.role for a in reteach_advice(metrics, SKILLS)[0]] == ["grasp_maintenance"]


def test_the_summary_table_and_metrics_json_head_with_the_safe_stop_reason_time_and_phase(tmp_path):
    log = _stopped(make_log(goal_reached=GOAL + np.array([0.0, 0.05, 0.0])), "solver_failure", t=2.61,
                   culprits=("solver",))
    metrics = compute_metrics(log)
    report = write_report(tmp_path, log, metrics, plots=False, save_log=False)
    lines = report.summary.splitlines()
    assert lines[0].endswith("FAILED, 2 metric(s) failed")  # the goal and the stop
    assert lines[2] == "SAFE STOP: solver_failure at t = 2.61 s in transport: test detail (culprits: solver)"
    assert "reteach: none" in report.summary
    assert "not a skill: goal_position_error failed: the run stopped (solver_failure)" in report.summary
    saved = read_metrics_json(tmp_path / "metrics.json")
    assert saved["safe_stop"].value is True and saved["safe_stop"].passed is False
    assert saved["safe_stop"].note.startswith("solver_failure at t = 2.61 s in transport")


def test_a_run_without_a_stop_passes_the_safe_stop_metric_and_reports_the_degraded_fraction():
    log = make_log()
    metrics = compute_metrics(log)
    assert metrics["safe_stop"].passed is True and metrics["safe_stop"].value is False
    assert metrics["tracking_degraded_fraction"].value == pytest.approx(float(np.mean(log.status == 2)))


def test_the_evaluation_tracking_degraded_code_is_the_controllers():
    from qpdual.control.controller import StatusCode
    from qpdual.evaluation.metrics import TRACKING_DEGRADED

    assert TRACKING_DEGRADED == StatusCode.TRACKING_DEGRADED
