"""Metrics of synthetic runs against hand-computed values, and their thresholds."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from runlog_fixtures import DT, F_D, GOAL, PHASE_DURATIONS, make_log, planned_path, transport_window
from qpdual.evaluation.log import EvaluationError
from qpdual.evaluation.metrics import Thresholds, compute_metrics, read_metrics_json, tick_durations, write_metrics_json
from qpdual.evaluation.similarity import Trajectory

N_TRANSPORT = 200  # 2.0 s at 10 ms: ticks 80..279
N_CLOSED = 250  # transport + place (0.5 s)


def _tick(t: float) -> int:
    return int(round(t / DT))


def _demo() -> Trajectory:
    t0, t1 = transport_window()
    t = np.linspace(0.0, 3.0, 151)  # slower, sampled differently, same behaviour
    return Trajectory(t, planned_path(t0 + t * (t1 - t0) / 3.0) + np.array([0.3, 0.1, -0.2]))


def test_a_run_that_reaches_the_goal_holding_the_parcel_succeeds_and_passes_everything():
    m = compute_metrics(make_log(), demonstration=_demo())
    assert m.success and m.all_passed and m.failed == []
    assert m["goal_position_error"].value == pytest.approx(0.0, abs=1e-12)
    assert m["goal_angle_error"].value == pytest.approx(0.0, abs=1e-7)
    assert m["dropped"].value is False and m["dropped"].passed is True
    assert m["min_clearance"].value == math.inf and m["min_clearance"].passed is True
    assert m["force_in_band_fraction"].value == 1.0
    assert m["force_time_outside_band"].value == 0.0
    assert m["similarity_kl"].value < 1e-3 and m["similarity_kl"].passed is True


@pytest.mark.parametrize(("miss", "passed"), [(0.02, False), (0.009, True)])
def test_goal_position_error_is_the_final_distance_and_fails_beyond_1_cm(miss, passed):
    m = compute_metrics(make_log(goal_reached=GOAL + np.array([0.0, miss, 0.0])))
    assert m["goal_position_error"].value == pytest.approx(miss, abs=1e-12)
    assert m["goal_position_error"].passed is passed
    assert m.success is passed


@pytest.mark.parametrize(("degrees", "passed"), [(6.0, False), (4.0, True)])
def test_goal_angle_error_is_the_final_rotation_angle_and_fails_beyond_5_degrees(degrees, passed):
    m = compute_metrics(make_log(parcel_angle=math.radians(degrees)))
    assert m["goal_angle_error"].value == pytest.approx(math.radians(degrees), abs=1e-7)
    assert m["goal_angle_error"].passed is passed


def test_a_drop_fails_success_even_before_the_goal_is_checked():
    m = compute_metrics(make_log(drop_at=2.0))
    assert m["dropped"].value is True and m["dropped"].passed is False
    assert "first at t = 2.000 s" in m["dropped"].note
    assert m["goal_position_error"].value == pytest.approx(0.3, abs=1e-12)  # fell 0.3 m
    assert not m.success


def test_force_statistics_and_band_fraction_over_transport_match_hand_counts():
    low = set(range(100, 105))  # 5 transport ticks at 1 N on the left palm (band [2.5, 10] N)
    m = compute_metrics(make_log(force=lambda t, k: 1.0 if k == 0 and _tick(t) in low else F_D))
    assert m["force_left_mean"].value == pytest.approx((5 * 1.0 + 195 * F_D) / N_TRANSPORT, abs=1e-12)
    assert m["force_left_min"].value == 1.0 and m["force_left_max"].value == F_D
    assert m["force_right_mean"].value == pytest.approx(F_D, abs=1e-12)
    assert m["force_in_band_fraction"].value == pytest.approx(195 / 200, abs=1e-15)
    assert m["force_time_outside_band"].value == pytest.approx(5 * DT, abs=1e-12)
    assert m["force_in_band_fraction"].passed is False
    assert m.success  # the parcel still got there: success is goal + no drop only
    assert not m.all_passed


@pytest.mark.parametrize(("n_out", "passed"), [(2, True), (3, False)])
def test_force_band_threshold_is_99_percent_of_transport_ticks(n_out, passed):
    high = set(range(150, 150 + n_out))  # above 2 F_d on the right palm
    m = compute_metrics(make_log(force=lambda t, k: 2.01 * F_D if k == 1 and _tick(t) in high else F_D))
    assert m["force_in_band_fraction"].value == pytest.approx(1 - n_out / N_TRANSPORT, abs=1e-15)
    assert m["force_in_band_fraction"].passed is passed


def test_force_outside_transport_is_not_counted():
    m = compute_metrics(make_log(force=lambda t, k: 0.1 if t < transport_window()[0] - 1e-9 else F_D))
    assert m["force_in_band_fraction"].value == 1.0


def test_without_force_sensing_the_force_metrics_are_not_judged():
    m = compute_metrics(make_log(force=None))
    for name in ("force_in_band_fraction", "force_left_mean", "force_time_outside_band"):
        assert m[name].value is None and m[name].passed is None
        assert m[name].note == "force not sensed"
    assert m.all_passed  # not judged is not failed


@pytest.mark.parametrize(("closest", "passed"), [(-0.001, False), (0.0, False), (0.004, True)])
def test_min_clearance_fails_on_contact_with_an_obstacle(closest, passed):
    m = compute_metrics(make_log(clearance=lambda t: closest if _tick(t) == 150 else (0.02 if 1.0 <= t <= 2.0 else math.inf)))
    assert m["min_clearance"].value == closest
    assert m["min_clearance"].passed is passed


def test_closed_chain_error_max_and_rms_over_the_held_ticks():
    def chain(t: float) -> tuple[float, float]:
        return (3e-3, math.radians(1.0)) if _tick(t) == 200 else (1e-3, math.radians(0.5))

    m = compute_metrics(make_log(chain_error=chain))
    assert m["chain_position_error_max"].value == 3e-3
    assert m["chain_position_error_rms"].value == pytest.approx(math.sqrt((249 * 1e-6 + 9e-6) / N_CLOSED), rel=1e-12)
    assert m["chain_angle_error_max"].value == pytest.approx(math.radians(1.0), abs=1e-15)
    assert m["chain_position_error_max"].passed is False
    assert m["chain_angle_error_max"].passed is True


def test_joint_margin_min_names_the_joint_nearest_its_limit():
    m = compute_metrics(make_log())
    # nominal wrist pitch is 0 with limits [-65, 10] deg: the tightest joint
    assert m["joint_margin_min"].value == pytest.approx(math.radians(10.0), abs=1e-12)
    assert m["joint_margin_min"].note.startswith("l_wrist_pitch")
    m = compute_metrics(make_log(q_offset=0.2))
    assert m["joint_margin_min"].value == pytest.approx(math.radians(10.0) - 0.2, abs=1e-12)
    assert m["joint_margin_min"].passed is False


def test_tick_time_statistics_and_the_control_period_budget():
    ticks = np.random.default_rng(3).uniform(0.2e-3, 0.6e-3, size=401)  # as make_log draws them
    m = compute_metrics(make_log(tick_time_seed=3))
    assert m["tick_time_median"].value == np.median(ticks)
    # linear interpolation at rank 0.99 * (401 - 1) = 396 lands exactly on a sample
    assert m["tick_time_p99"].value == pytest.approx(np.sort(ticks)[396], abs=1e-15)
    assert m["tick_time_max"].value == ticks.max()
    assert m["tick_time_p99"].threshold == DT and m["tick_time_p99"].passed is True
    m = compute_metrics(make_log(control_dt=0.5e-3))
    assert m["tick_time_p99"].passed is False
    m = compute_metrics(make_log(control_dt=None))
    assert m["tick_time_p99"].passed is None


def test_slip_max_and_mean_rate_over_the_held_ticks():
    m = compute_metrics(make_log(slip_rate=0.2e-3))
    t_grasp, t_last_held = PHASE_DURATIONS[0], 3.29
    assert m["slip_max"].value == pytest.approx(0.2e-3 * (t_last_held - t_grasp), abs=1e-12)
    assert m["slip_rate_mean"].value == pytest.approx(0.2e-3, rel=1e-9)
    assert m["slip_rate_mean"].passed is True
    m = compute_metrics(make_log(slip_rate=2e-3))
    assert m["slip_rate_mean"].passed is False and m["slip_max"].passed is False


def test_similarity_fails_for_a_path_unlike_the_demonstration_without_obstacles():
    t0, t1 = transport_window()
    t = np.linspace(0.0, 2.0, 201)
    straight = Trajectory(t, planned_path(t0 + t, lift=np.zeros(3)))  # no lift arc
    m = compute_metrics(make_log(), demonstration=straight)
    assert m["similarity_kl"].value > 3.0 and m["similarity_kl"].passed is False


def test_similarity_is_reported_but_not_judged_when_an_obstacle_was_present():
    t = np.linspace(0.0, 2.0, 201)
    straight = Trajectory(t, planned_path(transport_window()[0] + t, lift=np.zeros(3)))
    m = compute_metrics(make_log(clearance=lambda t: 0.05), demonstration=straight)
    assert m["similarity_kl"].value > 3.0 and m["similarity_kl"].passed is None
    assert "not judged: an obstacle was present" in m["similarity_kl"].note


def test_thresholds_are_configurable_and_none_makes_a_metric_informational():
    log = make_log(goal_reached=GOAL + np.array([0.0, 0.02, 0.0]))
    assert compute_metrics(log, thresholds=Thresholds(goal_position=0.03)).success
    m = compute_metrics(log, thresholds=Thresholds(goal_position=None))
    assert m["goal_position_error"].passed is None and not m.success


def test_tick_durations_give_the_last_tick_its_predecessors_step():
    np.testing.assert_allclose(tick_durations(np.array([0.0, 0.1, 0.3, 0.6])), [0.1, 0.2, 0.3, 0.3])


def test_metrics_json_round_trips_including_infinite_clearance(tmp_path):
    m = compute_metrics(make_log(force=None), demonstration=_demo())
    path = write_metrics_json(m, tmp_path / "metrics.json")
    text = path.read_text()
    assert '"inf"' in text and "Infinity" not in text and "NaN" not in text
    doc = json.loads(text)
    assert doc["success"] is True and doc["metrics"]["min_clearance"]["value"] == "inf"
    back = read_metrics_json(path)
    assert back.items == m.items and back.success == m.success
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed away


def test_reading_a_metrics_file_of_another_version_fails_clearly(tmp_path):
    m = compute_metrics(make_log())
    path = write_metrics_json(m, tmp_path / "metrics.json")
    doc = json.loads(path.read_text())
    doc["version"] = 99
    path.write_text(json.dumps(doc))
    with pytest.raises(EvaluationError, match=r"metrics\.json: field 'version': expected 1; found 99"):
        read_metrics_json(path)


@pytest.mark.parametrize(("ticks", "passed"), [(3, False), (0, True), (None, None)])
def test_arm_contact_fails_success_and_is_not_blamed_on_a_skill(ticks, passed):
    """The closed loop's self-distance monitor counts the ticks with the arms overlapping in
    MuJoCo: one such tick fails the run (the goal was still reached) and the advice points
    at the self-collision rows, not at a skill; a log without the record is not judged."""
    from qpdual.evaluation.report import reteach_advice

    log = make_log()
    if ticks is not None:
        log.metadata.extra["arm_contact_ticks"] = ticks
        log.metadata.extra["self_distance_min_m"] = {"arms": -0.004 if ticks else 0.03,
                                                     "arm_torso": 0.02}
    m = compute_metrics(log, demonstration=_demo())
    assert m["arm_contact"].passed is passed
    assert m["goal_position_error"].passed is True
    assert m.success is (passed is not False)
    advice, others = reteach_advice(m)
    if passed is False:
        assert m["arm_contact"].note == "3 tick(s) with the arms overlapping, deepest 4.0 mm"
        assert advice == [] and [name for name, _ in others] == ["arm_contact"]
        assert "--self-collision" in others[0][1]
    else:
        assert m.all_passed and advice == [] and others == []
