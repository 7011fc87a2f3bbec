"""The paper's synthetic figure: demonstration, new goal, new goal with an obstacle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpdual.dual_arm.object_frame import object_frame_rollouts, write_rollouts
from qpdual.sim.runner import load_skills
from qpdual.skills.bundled import ensure_library
from qpdual.sim.tasks import load_task


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory):
    task = load_task("object_frame_only")
    library = ensure_library(tmp_path_factory.mktemp("skills"), ["pick_and_place", "avoid_conservative"])
    skills = load_skills(task, library)
    return task, object_frame_rollouts(task, skills["task_dynamics"], skills["obstacle_avoidance"])


def test_the_dmp_generalises_to_a_new_start_and_goal(rollouts):
    task, runs = rollouts
    by_name = {r.name: r for r in runs}
    for name in ("demonstration", "new_goal"):
        r = by_name[name]
        assert np.linalg.norm(r.position[0] - task.rollouts[[x.name for x in task.rollouts].index(name)].start) < 1e-12
        assert np.linalg.norm(r.position[-1] - r.goal) < 2e-3


def test_the_obstacle_bends_the_new_goal_roll_out_away_from_it(rollouts):
    _, runs = rollouts
    by_name = {r.name: r for r in runs}
    bent, straight = by_name["new_goal_obstacle"], by_name["new_goal"]
    obstacle = bent.obstacles[0]
    moving = bent.t <= bent.duration  # w_oa = 1 while the roll-out moves; the goal is 72 mm from the obstacle
    closest = lambda r: np.min(np.linalg.norm(r.position[moving] - obstacle, axis=1))  # noqa: E731
    assert closest(bent) > closest(straight) + 0.02
    assert np.linalg.norm(bent.position[-1] - bent.goal) < 1e-3  # and settles on the goal


def test_the_obstacle_roll_out_settles_without_a_hook_once_the_roll_out_has_ended(rollouts):
    """With w_oa = 1 while settling, eq:oa_main (no distance term) kept turning the slow
    final approach around the obstacle 72 mm away: 8 mm off the goal after 4.5 s."""
    _, runs = rollouts
    bent = {r.name: r for r in runs}["new_goal_obstacle"]
    settling = bent.t > bent.duration + 0.5
    error = np.linalg.norm(bent.position[settling] - bent.goal, axis=1)
    assert np.all(np.diff(error) <= 1e-6)  # monotone approach, no hook
    assert error[-1] < 1e-3


def test_the_figure_and_data_are_written(rollouts, tmp_path):
    task, runs = rollouts
    files = write_rollouts(runs, tmp_path)
    assert files["figure"].stat().st_size > 20_000
    doc = json.loads(files["data"].read_text())
    assert set(doc) == {"demonstration", "new_goal", "new_goal_obstacle"}
