"""Faults from task files and the command line (qpdual.sim.faults), injected by the closed
loop at its fixed call points: real MuJoCo, real Pinocchio + DAQP, the real
SolverFailedError raised from a wrapped backend (no monkeypatching)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from qpdual.control.controller import StatusCode
from qpdual.evaluation import compute_metrics
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.faults import (
    FailingBackend, FaultInjector, ForceBias, ForceDropout, ForceLoss, Push, SolverFailure, draw_faults,
    parse_fault_option, parse_faults,
)
from qpdual.sim.runner import load_skills
from qpdual.sim.tasks import ObstacleEvent, TaskError, load_task, loads_task


def run(library, task, **options):
    task = load_task(task) if isinstance(task, str) else task
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(**options))
    result = loop.run()
    assert np.all(np.isfinite(result.log.q))
    return loop, result, compute_metrics(result.log)


# ---------------------------------------------------------------------------- parsing
def test_fault_options_parse_into_typed_faults_and_bad_ones_name_the_field():
    assert parse_fault_option("force_dropout: {probability: 0.3}") == ForceDropout(probability=0.3)
    assert parse_fault_option("force_bias: {N: {left: -2, right: 2}}") == ForceBias(left=-2.0, right=2.0)
    assert parse_fault_option("force_bias: {N: [1, 3]}") == ForceBias(left=(1.0, 3.0), right=(1.0, 3.0))
    push = parse_fault_option("push: {body: left_forearm, force: [0, 0, [-40, -20]], start: 2.5, duration: 0.2}")
    assert push == Push(body="left_forearm", force=(0.0, 0.0, (-40.0, -20.0)), start=2.5, duration=0.2)
    cases = {
        "push: {body: head, force: [0, 0, 1], start: 1, duration: 1}": "push.body",
        "push: {force: [0, 1], start: 1, duration: 1}": "push.force",
        "force_noise: {std: -1}": "force_noise.std",
        "force_dropout: {probability: 1.5}": "force_dropout.probability",
        "force_loss: {start: 1}": "force_loss.duration",
        "force_loss: {start: 1, duration: 1, palms: middle}": "force_loss.palms",
        "solver_failure: {start: 2, duration: [1, 0.5]}": "solver_failure.duration",
        "force_noise: {std: 1, mean: 2}": "force_noise.mean",
        "tornado: {}": "(value)",
        "[1": "(value)",
    }
    for text, field in cases.items():
        with pytest.raises(TaskError) as info:
            parse_fault_option(text)
        assert info.value.source == "--fault" and info.value.field == field, (text, str(info.value))


def test_a_task_files_faults_section_is_validated_with_the_file_and_the_field():
    text = load_task("pick_and_place").source
    base = open(text).read()
    task = loads_task(base + "faults:\n  - force_loss: {start: 2.0, duration: 0.5, palms: left}\n", "t.yaml")
    assert task.faults == (ForceLoss(start=2.0, duration=0.5, palms="left"),)
    with pytest.raises(TaskError, match=r"t.yaml: field 'faults\[1\].push.start'"):
        loads_task(base + "faults:\n  - force_noise: {std: 1}\n  - push: {force: [0, 0, 1], start: -1, duration: 1}\n",
                   "t.yaml")
    with pytest.raises(TaskError, match=r"t.yaml: field 'faults'"):
        loads_task(base + "faults: {force_noise: {std: 1}}\n", "t.yaml")


def test_ranged_faults_are_drawn_per_seed_reproducibly_inside_their_ranges():
    faults = (ForceDropout(probability=(0.1, 0.3)), Push(force=(0.0, (-5.0, -1.0), 0.0), start=(2.0, 3.0), duration=0.2))
    a, b = draw_faults(faults, 11), draw_faults(faults, 11)
    assert a == b and all(f.drawn for f in a)
    assert 0.1 <= a[0].probability <= 0.3 and -5.0 <= a[1].force[1] <= -1.0 and 2.0 <= a[1].start <= 3.0
    assert a[1].duration == 0.2 and a[1].force[0] == 0.0
    others = {draw_faults(faults, s)[0].probability for s in range(20)}
    assert len(others) == 20 and min(others) >= 0.1 and max(others) <= 0.3


def test_the_sensed_forces_lose_only_the_named_palm_inside_the_window_and_carry_the_bias():
    injector = FaultInjector((ForceLoss(start=1.0, duration=0.5, palms="left"), ForceBias(left=1.0, right=-2.0)), 0)
    true = np.array([8.0, 9.0])
    out = np.empty(2)
    assert injector.sense(0.99, true, out).tolist() == [9.0, 7.0]
    inside = injector.sense(1.0, true, out)
    assert np.isnan(inside[0]) and inside[1] == 7.0
    assert injector.sense(1.5, true, out).tolist() == [9.0, 7.0]  # the window is [start, start + duration)
    assert true.tolist() == [8.0, 9.0]  # the true reading (logged) is never touched


# ---------------------------------------------------------------------------- closed loop
def test_force_loss_of_both_palms_for_half_a_second_is_bridged_on_exactly_those_ticks(library):
    """Both readings lost for 0.5 s mid-transport: the distance fallback (eq:grasp_m_d)
    runs on exactly those 50 ticks and the parcel is placed."""
    loop, result, metrics = run(library, "pick_and_place",
                                faults=(parse_fault_option("force_loss: {start: 2.5, duration: 0.5, palms: both}"),))
    extra = result.log.metadata.extra
    assert extra["force_fallback_ticks"] == 50
    assert extra["faults"] == [{"force_loss": {"start": 2.5, "duration": 0.5, "palms": "both"}}]
    assert metrics.success and not result.log.dropped.any()


def test_a_push_fault_is_the_same_physics_as_pushing_through_xfrc_applied_by_hand(library):
    """30 N down on the parcel for 0.2 s at t = 2.5 s, once as a ``push`` fault and once
    written into ``xfrc_applied`` by an on_tick hook: the same run to the last digit, and
    the slip stop the robustness tests expect."""
    def by_hand(loop, t):
        body = loop.scene.parcel_body
        loop.scene.data.xfrc_applied[body, :3] = (0.0, 0.0, -30.0) if 2.5 <= t < 2.7 else 0.0

    _, manual, _ = run(library, "pick_and_place", on_tick=by_hand)
    _, fault, metrics = run(library, "pick_and_place",
                            faults=(Push(body="parcel", force=(0.0, 0.0, -30.0), start=2.5, duration=0.2),))
    np.testing.assert_array_equal(fault.log.parcel_position, manual.log.parcel_position)
    stop = fault.log.metadata.extra["safe_stop"]
    assert stop is not None and stop["reason"] == "slip" and 2.5 <= stop["t"] <= 2.7
    assert not metrics.success


def test_a_push_on_the_right_forearm_moves_that_arm_and_stops_at_the_windows_end(library):
    loop, result, metrics = run(library, "pick_and_place",
                                faults=(Push(body="right_forearm", force=(20.0, 0.0, 0.0), start=2.5, duration=0.2),))
    body = mujoco.mj_name2id(loop.scene.model, mujoco.mjtObj.mjOBJ_BODY, "r_wrist_prosup_link")
    assert np.all(loop.scene.data.xfrc_applied[body] == 0.0)  # released after the window
    log = result.log
    during = (log.t >= 2.5) & (log.t < 2.8)
    assert np.nanmax(log.chain_position_err[during]) > 1e-3  # the arm gave way
    assert metrics.success


def test_solver_failure_fault_raises_the_real_solver_error_in_the_backend_and_the_controller_brakes(library):
    """Every solve fails for 0.05 s mid-transport: the wrapped backend raises
    SolverFailedError on both calls of each of the 5 ticks (QP and softened retry), the
    controller returns SAFE_STOP on exactly those ticks, then recovers; placed."""
    loop, result, metrics = run(library, "pick_and_place", faults=(SolverFailure(start=2.5, duration=0.05),))
    backend = loop.controller.backend
    assert isinstance(backend, FailingBackend)
    log = result.log
    window = (log.t >= 2.5 - 1e-9) & (log.t < 2.55 - 1e-9)
    assert window.sum() == 5 and backend.failed_calls == 10
    assert np.all(log.status[window] == StatusCode.SAFE_STOP)
    assert np.all(log.status[~window] < StatusCode.SAFE_STOP)
    assert metrics.success and not log.dropped.any()


def test_the_legacy_force_fault_option_and_a_task_files_faults_combine(library):
    from qpdual.sim.sensing import ForceFault

    base = load_task("pick_and_place")
    task = dataclasses.replace(base, faults=parse_faults([{"force_loss": {"start": 2.0, "duration": 0.2}}], "t"))
    _, result, metrics = run(library, task, force_fault=ForceFault(dropout_windows=((3.0, 3.095),)))
    # 20 ticks of the task's loss + 10 of the legacy window (inclusive end at 3.09)
    assert result.log.metadata.extra["force_fallback_ticks"] == 30
    assert metrics.success


def test_an_obstacle_ahead_of_the_leading_hand_is_placed_there_when_it_appears(library):
    """``ahead_of_hand: 0.01``: at t = 2.6 s (transport, moving right) the sphere appears
    10 mm (to 0.2 mm, MuJoCo's signed distance) ahead of the right hand, which leads."""
    base = load_task("pick_and_place_obstacle")
    (ball,) = base.obstacles
    late = dataclasses.replace(ball, events=(ObstacleEvent(t=2.6, action="appear", ahead_of_hand=0.01),))
    loop, result, metrics = run(library, dataclasses.replace(base, obstacles=(late,)))
    (placed,) = result.log.metadata.extra["obstacle_placements"]
    assert placed["t"] == pytest.approx(2.6) and abs(placed["gap_m"] - 0.01) < 2e-4
    (appear,) = [e for e in result.log.metadata.obstacle_events if e.kind == "appear"]
    np.testing.assert_allclose(appear.position, placed["position"])
    tick = int(round(2.6 / loop.dt))
    right = result.log.hand_position[tick - 1, 1]  # the palm when it appeared (logged a tick before)
    assert placed["position"][1] > right[1] + 0.01  # ahead of the right palm along +y (transport goes right)
    assert not result.log.dropped.any()


def test_ahead_of_hand_is_validated_in_the_task_file():
    text = open(load_task("pick_and_place_obstacle").source).read()
    ok = loads_task(text.replace("{t: 2.1, action: appear, position: [-0.38, 0.0, -0.02]}",
                                 "{t: 2.1, action: appear, ahead_of_hand: 0.01}"), "t.yaml")
    assert ok.obstacles[0].events[0] == ObstacleEvent(t=2.1, action="appear", ahead_of_hand=0.01)
    with pytest.raises(TaskError, match=r"t.yaml: field 'obstacles\[0\].events\[0\]'.*not both"):
        loads_task(text.replace("position: [-0.38, 0.0, -0.02]}", "position: [-0.38, 0.0, -0.02], ahead_of_hand: 0.01}"),
                   "t.yaml")
    with pytest.raises(TaskError, match=r"ahead_of_hand'.*non-negative number in m"):
        loads_task(text.replace("position: [-0.38, 0.0, -0.02]}", "ahead_of_hand: -0.01}"), "t.yaml")
