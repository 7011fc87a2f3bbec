"""The task files (written for the iCub) on another robot: positions mapped to its root
frame, the task DMP rolled out in the task files' frame, and the closed loop on Baxter.

Measured (``qpdual run pick_and_place --robot baxter``, seed 0): SUCCESS, every metric
passed: goal error 2.86 mm / 0.38 deg, chain error 1.92 mm / 1.60 deg, force in band
above 99 %, slip within 5 mm, similarity 0.268 nats; 6 s simulated in 0.7 s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qpdual.robot.description import load_robot
from qpdual.sim.faults import Push
from qpdual.sim.options import RunOptions
from qpdual.sim.runner import run_task
from qpdual.sim.tasks import (
    FramedDMP,
    ObstacleEvent,
    load_task,
    skills_for_robot,
    task_for_robot,
    task_frame,
)
from qpdual.skills.bundled import ensure_library

SKILLS = ["pick_and_place", "avoid_conservative", "hold", "hold_distance"]
HALF_TURN = np.diag([-1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("skills"), SKILLS)


@pytest.mark.parametrize("name", ["icub", "icub-official"])
def test_the_icub_models_run_the_task_files_as_written(name):
    A, p = task_frame(name)
    np.testing.assert_array_equal(A, np.eye(3))
    np.testing.assert_array_equal(p, np.zeros(3))
    task = load_task("pick_and_place_obstacle")
    mapped = task_for_robot(task, name)
    assert mapped.frame == name
    assert dataclasses.replace(mapped, frame=None) == task  # nothing else changed
    assert task_for_robot(mapped, name) is mapped
    skills = {"task_dynamics": object()}
    assert skills_for_robot(skills, name) is skills


def test_baxter_gets_the_task_turned_half_about_z_around_its_demo_grasp():
    baxter = load_robot("baxter")
    A, p = task_frame(baxter)
    np.testing.assert_array_equal(A, HALF_TURN)  # its left hand is at +y, the iCub's at -y
    # the iCub's demo grasp centre lands on Baxter's
    np.testing.assert_allclose(A @ load_robot("icub").demo_grasp_center + p, baxter.demo_grasp_center,
                               atol=1e-15)
    task = load_task("pick_and_place_obstacle")
    ball = task.obstacles[0]
    task = dataclasses.replace(
        task, obstacles=(dataclasses.replace(ball, events=(
            ObstacleEvent(t=1.8, action="appear", position=(-0.39, -0.05, -0.02)),
            ObstacleEvent(t=2.2, action="move", velocity=(0.01, 0.1, -0.02)),
            ObstacleEvent(t=3.0, action="vanish"))),),
        faults=(Push(body="parcel", force=((1.0, 3.0), -2.0, -30.0), start=2.5, duration=0.2),))
    mapped = task_for_robot(task, baxter)
    assert mapped.frame == "baxter"
    # parcel (-0.28, -0.07, -0.03): x -> 0.3 + 0.28, y -> +0.07 (the robot's left), z + 0.05
    np.testing.assert_allclose(mapped.parcel.start.position, [0.58, 0.07, 0.02], atol=1e-15)
    np.testing.assert_allclose(mapped.goal.position, [0.58, -0.07, 0.02], atol=1e-15)
    assert mapped.parcel.start.orientation == (1.0, -0.0, -0.0, 0.0)
    assert mapped.parcel.size == task.parcel.size and mapped.phases == task.phases
    assert mapped.table.top == pytest.approx(task.table.top + 0.05, abs=1e-15)
    np.testing.assert_allclose(mapped.table.centre_xy, [0.65, 0.0], atol=1e-15)
    assert mapped.table.half_extent_xy == baxter.task_table_half_extent_xy == (0.2, 0.08)
    events = mapped.obstacles[0].events
    np.testing.assert_allclose(events[0].position, [0.69, 0.05, 0.03], atol=1e-15)
    np.testing.assert_allclose(events[1].velocity, [-0.01, -0.1, -0.02], atol=1e-15)
    assert events[2].position is None and events[2].velocity is None
    assert mapped.faults[0].force == ((-3.0, -1.0), 2.0, -30.0)  # a range stays lo <= hi
    assert task_for_robot(mapped, baxter) is mapped
    with pytest.raises(ValueError, match="robot 'baxter''s frame"):
        task_for_robot(mapped, "icub")


def test_the_framed_dmp_is_the_task_frame_roll_out_mapped_to_the_robot(library):
    baxter = load_robot("baxter")
    A, p = task_frame(baxter)
    framed = skills_for_robot({"task_dynamics": library.load("pick_and_place")}, baxter)["task_dynamics"]
    assert isinstance(framed, FramedDMP)
    from qpdual.dual_arm.rollout import DMPObjectSkill

    assert framed.dmp._table is None
    DMPObjectSkill(framed)  # the roll-out skill tabulates the wrapped DMP before the run
    assert framed.dmp._table is not None
    inner = library.load("pick_and_place")
    inner = getattr(inner, "position", inner)
    start_task, goal_task = np.array([-0.28, -0.07, -0.03]), np.array([-0.28, 0.07, -0.03])
    framed.reset(A @ start_task + p, A @ goal_task + p, tau=2.5)
    inner.reset(start_task, goal_task, tau=2.5)
    acc_robot = np.array([0.3, -0.2, 0.1])  # a coupling acceleration in the robot frame
    worst = 0.0
    for k in range(260):
        if k == 100:  # a goal moved mid-run, given in the robot frame
            framed.set_goal(A @ (goal_task + [0.0, 0.02, 0.01]) + p)
            inner.set_goal(goal_task + [0.0, 0.02, 0.01])
        framed.step(0.01, coupling_acc=acc_robot if 50 <= k < 80 else None)
        inner.step(0.01, coupling_acc=A.T @ acc_robot if 50 <= k < 80 else None)
        worst = max(worst, float(np.abs(framed.y - (A @ inner.y + p)).max()),
                    float(np.abs(framed.yd - A @ inner.yd).max()))
        assert framed._y == framed.y.tolist() and framed._yd == framed.yd.tolist()
    assert worst < 1e-12
    np.testing.assert_allclose(framed.goal, A @ (goal_task + [0.0, 0.02, 0.01]) + p, atol=1e-12)
    # the learned shape goes to the robot's right (-y on Baxter), as the demonstration went
    # to the iCub's right (+y): y decreases monotonically to the goal's
    assert framed.y[1] < 0.07 - 0.13


def test_pick_and_place_on_baxter_succeeds_in_the_closed_loop(library, tmp_path):
    outcome = run_task("pick_and_place", library.folder, out=None, plots=False,
                       options=RunOptions(robot="baxter"))
    result, metrics = outcome.result, outcome.metrics
    assert result.task.frame == "baxter"
    stop = result.log.metadata.extra["safe_stop"]
    assert stop is None, stop
    # the iCub tasks' thresholds, every judged metric but the wall-clock one (tick time
    # p99, which a loaded machine fails: 12 ms with a test run beside it, 0.18 ms alone)
    failed = {name: m.value for name, m in metrics.items.items()
              if m.passed is False and name != "tick_time_p99"}
    assert not failed, failed
    assert metrics.success
    assert metrics["goal_position_error"].value <= 0.005
    assert metrics["similarity_kl"].value < 1.0
    # the parcel went from the robot's left (+y) to its right, on the table at the goal
    log = result.log
    assert log.parcel_position[0, 1] == pytest.approx(0.07, abs=2e-3)
    assert log.parcel_position[-1, 1] == pytest.approx(-0.07, abs=5e-3)


def test_a_pre_grasp_inside_the_table_is_refused_with_the_depth_and_the_link(library, tmp_path):
    """Baxter without its narrower task table: the arms would start inside the tasks' table."""
    from qpdual.control.phases import UnreachableStart
    from qpdual.sim.closed_loop import ClosedLoop
    from qpdual.sim.tasks import load_skills

    text = (load_robot("baxter").source.read_text()
            .replace("urdf: baxter.urdf", f"urdf: {load_robot('baxter').urdf}")
            .replace("task_table_half_extent_xy: [0.2, 0.08]", ""))
    wide = tmp_path / "baxter_wide.yaml"
    wide.write_text(text)
    task = load_task("pick_and_place")
    with pytest.raises(UnreachableStart, match=r"pick_and_place.yaml: field 'parcel.start': the pre-grasp "
                       r"posture .* puts robot 'baxter''s geom '\w+_collision\d' \d+\.\d mm into the table "
                       r"\(top at z = -0.030 m, 50 mm below the grasp\)") as refused:
        ClosedLoop(task, load_skills(task, library), RunOptions(robot=wide))
    assert refused.value.reason == "unreachable_start"
    depth = float(str(refused.value).split(" mm into")[0].rsplit(" ", 1)[1])
    assert 40.0 < depth < 55.0  # the right lower forearm, 48 mm


def test_a_few_millimetres_of_finger_in_the_table_are_not_refused(library, monkeypatch):
    """A low parcel on icub-official (scene 2001025171 of `campaign pick_and_place_obstacle
    --robot icub-official --seed 2`): the finger capsule sits 1.8 mm in the table at the
    pre-grasp, which the contacts absorb; the run succeeds. The 1 mm limit the refusal first
    had turned it (and 34 more of those 60 scenes, up to 9 mm) away."""
    import qpdual.sim.closed_loop as closed_loop
    from qpdual.control.phases import UnreachableStart
    from qpdual.sim.campaign import sample_scene
    from qpdual.sim.tasks import load_skills

    scene = sample_scene(load_task("pick_and_place_obstacle"), 2001025171)
    options = RunOptions(seed=2001025171, robot="icub-official")
    skills = load_skills(scene.task, library)
    with monkeypatch.context() as patch:
        patch.setattr(closed_loop, "TABLE_PENETRATION", 0.001)
        with pytest.raises(UnreachableStart, match=r"'l_hand_collision2' 1\.\d mm into the table"):
            closed_loop.ClosedLoop(scene.task, skills, options)
    from qpdual.evaluation import compute_metrics

    result = closed_loop.ClosedLoop(scene.task, skills, options).run()
    metrics = compute_metrics(result.log)
    assert metrics.success, metrics.failed
    assert not result.log.dropped.any()


def _camera_position(spec) -> np.ndarray:
    """Where MuJoCo puts a free camera: ``distance`` back from ``lookat`` along its view."""
    az, el = np.radians(spec.azimuth), np.radians(spec.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.asarray(spec.lookat) - spec.distance * forward


@pytest.mark.parametrize("preset", ["front", "side", "top"])
def test_camera_presets_keep_their_view_of_a_robot_that_faces_the_other_way(preset):
    """The presets are written for the iCub (forward is -x); on Baxter (forward +x, the task
    turned half a turn) the front camera is in front of Baxter, not behind it, at the same
    place relative to the mapped workspace; on the iCub models nothing moves."""
    from qpdual.evaluation.video import CAMERAS
    from qpdual.sim.tasks import task_frame

    spec = CAMERAS[preset]
    for name in ("icub", "icub-official"):
        assert spec.in_frame(*task_frame(name)) == spec
    A, p = task_frame("baxter")
    mapped = spec.in_frame(A, p)
    np.testing.assert_allclose(_camera_position(mapped), A @ _camera_position(spec) + p,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(mapped.lookat, A @ np.asarray(spec.lookat) + p, rtol=0, atol=1e-12)
    assert (mapped.distance, mapped.elevation) == (spec.distance, spec.elevation)
    if preset == "front":  # in front of each robot: -x of the iCub, +x of Baxter
        assert _camera_position(spec)[0] < -0.5 and _camera_position(mapped)[0] > 0.5
