"""The PlaCo backend (b) in the MuJoCo closed loop, judged by the same targets as backend (a).

Every bundled task without obstacles (backend "placo" keeps no obstacle clearance: a task
with obstacles is refused before the robot moves), a parcel outside the tuned range, the
distance-based fallback, and the two backends side by side on the same run.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qpdual.evaluation import compute_metrics
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.outcome import RunRefused
from qpdual.sim.runner import load_skills
from qpdual.sim.tasks import load_task
from qpdual.skills.bundled import ensure_library

from test_closed_loop import SKILLS, assert_issue_targets


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("skills"), SKILLS)


def run(library, task, **options):
    task = load_task(task) if isinstance(task, str) else task
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(backend="placo", **options))
    result = loop.run()
    return task, result, compute_metrics(result.log)


def palm_force_chatter(log) -> float:
    """99th percentile of the tick-to-tick change of the palms' contact force (N) while
    transporting (backend (a): 1.1-3.2 N on these tasks)."""
    force = log.contact_force[log.phase_mask("transport")]
    return float(np.percentile(np.abs(np.diff(force, axis=0)), 99))


@pytest.mark.parametrize("name", ["pick_and_place", "pick_and_place_new_goal", "pick_and_raise"])
def test_placo_backend_passes_every_bundled_task_without_obstacles(library, name):
    task, result, metrics = run(library, name)
    assert result.log.metadata.extra["backend"] == "placo"
    assert_issue_targets(task, result, metrics)
    # The old PlaCo backend's palms alternated 0 / 15 N every tick from the grasp on.
    assert palm_force_chatter(result.log) < 5.0


def test_placo_backend_holds_a_heavier_wider_parcel_than_it_was_tuned_on(library):
    task = load_task("pick_and_place")
    parcel = dataclasses.replace(task.parcel, mass=0.5, size=(0.12, 0.26, 0.10))
    task, result, metrics = run(library, dataclasses.replace(task, parcel=parcel))
    assert_issue_targets(task, result, metrics)


def test_placo_backend_holds_with_the_distance_based_fallback(library):
    task, result, metrics = run(library, "pick_and_raise", force_sensing=False)
    assert result.log.metadata.force_sensing is False
    assert_issue_targets(task, result, metrics)


def test_placo_and_pinocchio_backends_carry_the_parcel_along_the_same_path(library):
    task = load_task("pick_and_place")
    _, placo, _ = run(library, task)
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(backend="pinocchio"))
    pinocchio = loop.run()
    gap = np.linalg.norm(placo.log.parcel_position - pinocchio.log.parcel_position, axis=1)
    assert gap.max() <= 1e-3, gap.max()
    assert gap.max() > 0.0  # two solvers, not one run twice
    transport = placo.log.phase_mask("transport")
    force_gap = np.abs(placo.log.contact_force - pinocchio.log.contact_force)[transport]
    # F_d is about 8 N; the contact force is noisy tick to tick (MuJoCo contacts)
    assert force_gap.max() <= 1.0 and force_gap.mean() <= 0.05, (force_gap.max(), force_gap.mean())


def test_a_task_with_obstacles_is_refused_on_the_placo_backend_naming_the_option(library):
    task = load_task("pick_and_place_obstacle")
    with pytest.raises(RunRefused, match="option backend 'placo' keeps no obstacle clearance") as error:
        ClosedLoop(task, load_skills(task, library), RunOptions(backend="placo"))
    assert (error.value.reason, error.value.field) == ("unsupported_by_backend", "obstacles")


def test_a_qp_solver_asked_of_the_placo_backend_is_an_error_not_ignored(library):
    task = load_task("pick_and_place")
    with pytest.raises(ValueError, match="config.solver.*backend 'placo'"):
        ClosedLoop(task, load_skills(task, library), RunOptions(backend="placo", solver="osqp"))
