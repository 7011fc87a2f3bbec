"""The paper's iCub experiments in MuJoCo, closed loop, judged by issue 5's targets.

Each run learns nothing new: the skill library is learned once per module from the bundled
demonstrations (the same path as ``qpdual learn``), then each task is rolled out with
physics (gravity, friction, a 0.3 kg parcel held by the palms alone).
"""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.control.controller import StatusCode
from qpdual.evaluation import compute_metrics
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.runner import load_skills, run_task, task_skill_names
from qpdual.skills.bundled import ensure_library
from qpdual.sim.sensing import ForceFault
from qpdual.sim.tasks import bundled_tasks, load_task

SKILLS = ["pick_and_place", "pick_and_raise", "avoid_conservative", "hold", "hold_distance"]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("skills"), SKILLS)


def run(library, task_name: str, **options):
    task = load_task(task_name)
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(**options))
    result = loop.run()
    return task, result, compute_metrics(result.log)


def assert_issue_targets(task, result, metrics, *, force_band: bool = True) -> None:
    log = result.log
    transport = log.phase_mask("transport")
    # parcel at the goal within 1 cm (and 5 deg), never dropped
    assert metrics["goal_position_error"].value <= 0.01
    assert metrics["goal_angle_error"].value <= np.deg2rad(5.0)
    assert not log.dropped.any()
    # no contact between an obstacle and the robot or the parcel
    assert np.all(log.clearance > 0.0)
    # contact force within [0.5, 2] F_d on >= 99 % of the transport ticks
    if force_band:
        f, band = log.contact_force[transport], log.force_band[transport]
        inside = np.all((f >= band[:, :1]) & (f <= band[:, 1:]), axis=1)
        assert inside.mean() >= 0.99
    # closed-chain error <= 2 mm while the parcel is held
    held = np.isfinite(log.chain_position_err)
    assert held.sum() >= transport.sum()
    assert np.nanmax(log.chain_position_err) <= 0.002
    # joint limits never violated, no NaN, the controller never gave up
    assert np.all(log.joint_margin >= 0.0), log.joint_margin.min()
    assert np.all(np.isfinite(log.q))
    assert np.all(log.status < StatusCode.SKILL_OUTPUT_INVALID)
    assert log.metadata.extra["safe_stop"] is None


def test_pick_and_place_with_an_obstacle_appearing_mid_motion_succeeds(library):
    task, result, metrics = run(library, "pick_and_place_obstacle")
    appear = [e for e in result.log.metadata.obstacle_events if e.kind == "appear"]
    transport = task.phase("transport")
    assert len(appear) == 1 and transport.start < appear[0].t < transport.end
    assert_issue_targets(task, result, metrics)
    # the obstacle bent the path: the parcel moved away from it (toward the robot, +x)
    log = result.log
    assert log.parcel_position[log.phase_mask("transport"), 0].max() > task.parcel.start.position[0] + 0.01


def test_pick_and_raise_follows_the_demonstrated_dynamics_to_the_goal(library):
    task, result, metrics = run(library, "pick_and_raise")
    assert_issue_targets(task, result, metrics)
    # the parcel ends in the air, where the goal is
    assert result.log.parcel_position[-1, 2] > task.parcel.start.position[2] + 0.05


def test_pick_and_raise_with_an_unexpected_obstacle_succeeds(library):
    task, result, metrics = run(library, "pick_and_raise_obstacle")
    assert_issue_targets(task, result, metrics)
    assert np.isfinite(result.log.clearance).any()


def test_distance_based_grasp_maintenance_holds_without_force_sensing(library):
    """The paper's fallback (eq:grasp_m_d): the controller never sees a force; the log
    still records the true palm force, so the evaluation can judge the squeeze."""
    task, result, metrics = run(library, "pick_and_raise", force_sensing=False)
    assert result.log.metadata.force_sensing is False
    assert_issue_targets(task, result, metrics)


def test_force_sensor_dropout_falls_back_to_the_distance_skill(library):
    fault = ForceFault(dropout_windows=((2.0, 3.0),), seed=3)
    task, result, metrics = run(library, "pick_and_raise", force_fault=fault)
    # one second of holding without a force reading, bridged by the distance skill
    t = result.log.t
    assert result.log.metadata.extra["force_fallback_ticks"] == np.sum((t >= 2.0) & (t <= 3.0))
    assert_issue_targets(task, result, metrics)


def test_every_bundled_robot_task_names_skills_the_bundled_library_teaches():
    for name in bundled_tasks():
        task = load_task(name)
        if task.kind != "object_frame_only":
            assert set(task_skill_names(task)) <= set(SKILLS) | {"avoid_reckless"}


def test_run_task_writes_the_report_folder(library, tmp_path):
    outcome = run_task("pick_and_place", library.folder, out=tmp_path / "report", plots=False)
    assert (tmp_path / "report" / "metrics.json").is_file()
    assert "SUCCESS" in outcome.report.summary
    # without an obstacle the similarity to the demonstration is judged, and it is close
    similarity = outcome.metrics["similarity_kl"]
    assert similarity.passed is True


def test_an_obstacle_that_appears_moves_and_vanishes_mid_transport_is_avoided(library):
    import dataclasses

    from qpdual.sim.tasks import ObstacleEvent

    task = load_task("pick_and_place_obstacle")
    ball = task.obstacles[0]
    events = (
        ObstacleEvent(t=1.8, action="appear", position=(-0.39, -0.05, -0.02)),
        ObstacleEvent(t=2.2, action="move", velocity=(0.0, 0.1, 0.0)),  # drifts along the path
        ObstacleEvent(t=3.2, action="vanish"),
    )
    task = dataclasses.replace(task, obstacles=(dataclasses.replace(ball, events=events),))
    loop = ClosedLoop(task, load_skills(task, library), RunOptions())
    result = loop.run()
    metrics = compute_metrics(result.log)
    kinds = [e.kind for e in result.log.metadata.obstacle_events]
    assert kinds[0] == "appear" and "move" in kinds and kinds[-1] == "vanish"
    assert_issue_targets(task, result, metrics)
    # while it moved, it was tracked: the log's clearance is finite from appear to vanish
    t = result.log.t
    assert np.isfinite(result.log.clearance[(t >= 1.8) & (t < 3.2)]).all()
    assert np.isinf(result.log.clearance[t >= 3.25]).all()


def test_a_box_obstacle_reaches_the_controller_as_cell_spheres_that_cover_it():
    from qpdual.sim.closed_loop import box_cells, obstacle_spheres
    from qpdual.sim.scene import Obstacle

    box = Obstacle(0, "box", np.array([0.03, 0.028, 0.024]), np.array([-0.4, 0.0, 0.0]))
    spheres = obstacle_spheres([box])
    centres, radius = box_cells(box.size)
    assert spheres.shape == (len(centres), 4) == (64, 4)  # 4 cells a side of 15/14/12 mm
    np.testing.assert_allclose(spheres[:, :3], box.position + centres)
    # every point of the box lies in some sphere
    rng = np.random.default_rng(0)
    points = box.position + rng.uniform(-1, 1, size=(2000, 3)) * box.size
    inside = np.linalg.norm(points[:, None, :] - spheres[None, :, :3], axis=2) <= spheres[None, :, 3] + 1e-12
    assert inside.any(axis=1).all()
    # a moving box: every sphere carries its velocity
    moving = obstacle_spheres([box], [np.array([0.0, 0.01, 0.0])])
    assert moving.shape == (64, 7) and np.all(moving[:, 5] == 0.01)

@pytest.mark.parametrize("task_name", ["pick_and_place_obstacle", "pick_and_raise"])
def test_the_official_icub_model_runs_the_bundled_tasks(library, task_name):
    """icub-models' iCubGazeboV2_5 (its meshes drawn, its own kinematics: up to 10.5 mm from
    the DH table at the hands, its own limits) through the same tasks and targets."""
    task, result, metrics = run(library, task_name, robot="icub-official")
    assert result.log.metadata.extra["robot"] == "icub-official"
    assert_issue_targets(task, result, metrics)
    assert metrics.success
    # every judged metric but the machine's tick time (shared CI machines)
    assert [m.name for m in metrics.failed if m.name != "tick_time_p99"] == []
