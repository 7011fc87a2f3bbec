"""One safety outcome per run (issue 10, item 3): every stop and every refusal is recorded
once, with its reason, time, phase and culprits, and a solver failure is reported as one.

Real MuJoCo, real Pinocchio + DAQP. Solver failures are raised from inside the backend's
real QP call (the solver's own failure types), for a time window or for good.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import qpdual.control.backends.pinocchio_qp as pinocchio_qp
from qpdual.control.controller import StatusCode
from qpdual.control.qp import InfeasibleQPError, SolverFailedError
from qpdual.evaluation import compute_metrics
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.outcome import RunRefused, SafeStop
from qpdual.sim.runner import load_skills
from qpdual.sim.tasks import Pose, load_task


class FailingFrom:
    """Wraps the backend's real ``solve_qp``: from the tick at ``start`` (s) on, every call
    raises ``error`` (the solver's own failure types). The tick time comes from an
    ``on_tick`` hook (the next solve belongs to the next tick)."""

    def __init__(self, real, start: float, error: type = SolverFailedError, end: float = np.inf) -> None:
        self.real, self.start, self.end, self.error = real, start, end, error
        self.t = -1.0
        self.failed = 0

    def hook(self, loop: ClosedLoop, t: float) -> None:
        self.t = round(t + loop.dt, 9)

    def __call__(self, problem, *args, **kwargs):
        if self.start <= self.t < self.end:
            self.failed += 1
            if self.error is InfeasibleQPError:
                raise InfeasibleQPError("injected: infeasible", problem=problem, solver="daqp",
                                        constraints=("closed_chain",))
            raise self.error("injected: daqp exit flag -3 (iteration limit)", problem=problem, solver="daqp")
        return self.real(problem, *args, **kwargs)


def _run(library, task, failing: FailingFrom | None = None):
    task = load_task(task) if isinstance(task, str) else task
    loop = ClosedLoop(task, load_skills(task, library),
                      RunOptions(on_tick=failing.hook if failing is not None else None))
    result = loop.run()
    return loop, result, compute_metrics(result.log)


def test_a_solver_failing_for_good_mid_transport_is_recorded_as_a_solver_failure_stop_and_the_parcel_is_held(
        library, monkeypatch):
    failing = FailingFrom(pinocchio_qp.solve_qp, 2.5)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    loop, result, metrics = _run(library, "pick_and_place", failing)
    log = result.log
    stop = SafeStop.from_json(log.metadata.extra["safe_stop"])
    assert stop.reason == "solver_failure" and stop.phase == "transport"
    assert "solver" in stop.culprits
    # recorded once the outage lasted stop_on_controller_stop (0.1 s), not at the end of the run
    assert 2.5 + 0.09 <= stop.t <= 2.5 + 0.11
    assert "SAFE_STOP" in stop.detail
    counts = log.metadata.extra["status_ticks"]
    after = log.t >= 2.5 - 1e-9
    assert counts["SAFE_STOP"] == int(np.sum(log.status == StatusCode.SAFE_STOP)) == int(after.sum())
    # held still, never dropped: the parcel stays between the palms where it stopped
    assert not log.dropped.any()
    held = log.parcel_position[after]
    assert np.max(np.linalg.norm(held - held[0], axis=1)) < 0.01
    assert held[:, 2].min() > log.parcel_position[0, 2] + 0.01  # still lifted off the table
    assert not metrics.success  # it never got to the goal, and says why


def test_an_infeasible_qp_for_good_is_recorded_as_infeasible_naming_the_constraint(library, monkeypatch):
    failing = FailingFrom(pinocchio_qp.solve_qp, 2.5, error=InfeasibleQPError)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    _, result, _ = _run(library, "pick_and_place", failing)
    stop = result.log.metadata.extra["safe_stop"]
    assert stop["reason"] == "infeasible" and stop["phase"] == "transport"
    assert stop["culprits"][0] == "infeasible" and "closed_chain" in stop["culprits"]
    assert not result.log.dropped.any()


def test_a_short_solver_outage_is_ridden_through_counted_and_not_a_stop(library, monkeypatch):
    """5 ticks of SAFE_STOP (0.05 s, under the 0.1 s limit): the loop resumes and places the
    parcel; the outage is counted in status_ticks, never hidden."""
    failing = FailingFrom(pinocchio_qp.solve_qp, 2.5, end=2.55)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    _, result, metrics = _run(library, "pick_and_place", failing)
    extra = result.log.metadata.extra
    assert extra["safe_stop"] is None and metrics.success
    assert extra["status_ticks"]["SAFE_STOP"] == 5


def test_a_solver_failing_from_the_first_tick_is_refused_as_a_solver_failure_not_as_out_of_reach(
        library, monkeypatch):
    failing = FailingFrom(pinocchio_qp.solve_qp, -1.0)
    monkeypatch.setattr(pinocchio_qp, "solve_qp", failing)
    with pytest.raises(RunRefused) as refused:
        _run(library, "pick_and_place")
    assert refused.value.reason == "solver_failure" and refused.value.field == "backend"
    assert "solver failed" in str(refused.value) and "reach" not in str(refused.value).split("(")[0]


@pytest.mark.parametrize("goal", [(-0.28, 5.0, -0.03), (-0.28, 0.30, -0.03), (-0.28, 0.0, 0.40)])
def test_a_goal_out_of_reach_is_refused_before_the_start_naming_the_goal_field(library, goal):
    task = load_task("pick_and_place")
    far = dataclasses.replace(task, goal=Pose(goal))
    with pytest.raises(RunRefused) as refused:
        ClosedLoop(far, load_skills(far, library))
    assert refused.value.reason == "unreachable_goal"
    assert refused.value.field == "goal.position"
    assert f"{task.source}: field 'goal.position'" in str(refused.value)


def test_a_run_without_stop_records_no_stop_and_every_tick_in_status_ticks(library):
    _, result, metrics = _run(library, "pick_and_raise")
    extra = result.log.metadata.extra
    assert extra["safe_stop"] is None and metrics.success
    assert sum(extra["status_ticks"].values()) == result.log.size
    assert extra["tracking_degraded_fraction"] == pytest.approx(
        float(np.mean(result.log.status == StatusCode.TRACKING_DEGRADED)), abs=1e-12)


def test_a_lasting_solver_failure_brakes_along_the_last_command_and_keeps_the_parcel_held(library):
    """Campaign scene 213907198 (0.41 kg, 0.245 m): the QP fails for 0.5 s from t = 2.76 s.
    Braking each joint on its own (a wrist clipped at its bound stopped at once, the rest
    slowly) turned the hands 1.4 mm apart in height and dropped the parcel (5 of 100
    campaign scenes); braking the whole last command keeps the hands' relative motion: the
    palms keep squeezing and the parcel stays where it stopped."""
    from qpdual.sim.campaign import sample_scene
    from qpdual.sim.faults import SolverFailure

    task = sample_scene(load_task("pick_and_place_obstacle"), 213907198).task
    loop = ClosedLoop(task, load_skills(task, library),
                      RunOptions(faults=(SolverFailure(start=2.759846728986667, duration=0.5),)))
    log = loop.run().log
    assert log.metadata.extra["safe_stop"]["reason"] == "solver_failure"
    assert not log.dropped.any()
    during = (log.t >= 2.76) & (log.t < 3.25)
    assert np.all(log.status[during] == StatusCode.SAFE_STOP)
    assert log.contact_force[during].min() > 4.0  # both palms keep pressing (F_d ~ 8 N)
    held = log.parcel_position[during]
    assert np.max(np.linalg.norm(held - held[0], axis=1)) < 0.003


def test_the_braking_factor_keeps_the_command_inside_its_bounds_and_its_direction():
    from qpdual.control.controller import _braking_scale

    rng = np.random.default_rng(4)
    for _ in range(200):
        previous = rng.normal(0.0, 0.5, 17)
        lower, upper = -rng.uniform(0.0, 1.0, 17), rng.uniform(0.0, 1.0, 17)
        matrix = rng.normal(size=(5, 17))
        row_lower, row_upper = -rng.uniform(0.0, 2.0, 5), rng.uniform(0.0, 2.0, 5)
        bounds = np.vstack([np.concatenate([lower, row_lower]), np.concatenate([upper, row_upper])])
        alpha = _braking_scale(previous, bounds, matrix, decay=0.1, step=0.05)
        braked = alpha * previous
        assert 0.0 <= alpha <= 1.0
        assert np.all(braked >= lower - 1e-12) and np.all(braked <= upper + 1e-12)
        assert np.all(matrix @ braked >= row_lower - 1e-12) and np.all(matrix @ braked <= row_upper + 1e-12)
    inside = np.full((2, 17), [[-10.0], [10.0]])
    assert _braking_scale(np.full(17, 0.2), inside, None, decay=0.1, step=1.0) == pytest.approx(0.9)
    # the anti-jump step slows the decay of a fast command (no velocity jump)
    assert _braking_scale(np.full(17, 2.0), inside, None, decay=0.1, step=0.05) == pytest.approx(1 - 0.05 / 2.0)
