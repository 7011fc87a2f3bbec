"""Kinesthetic teaching in simulation, headless: scripted drag forces stand in for a person."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.sim.scene import ParcelSpec, Scene
from qpdual.sim.teaching import KinestheticTeaching
from qpdual.skills.demonstrations import load_demonstration


@pytest.fixture()
def floating() -> Scene:
    return Scene(parcel=None, table=None, gravity_compensation=True)


def test_gravity_compensation_holds_the_released_arms_still(floating):
    teach = KinestheticTeaching(floating)
    teach.enter()
    start = {side: floating.hand_pose(side)[:3, 3] for side in ("left", "right")}
    teach.step(1000)
    for side in ("left", "right"):
        # measured: 5e-16 m over 1 s (gravcomp cancels gravity exactly, servos are off)
        assert np.linalg.norm(floating.hand_pose(side)[:3, 3] - start[side]) < 1e-9
    assert np.abs(floating.data.actuator_force).max() == 0.0


def test_servos_off_without_gravity_compensation_the_arm_falls():
    # the control for the test above: the same servo-free arm drops 0.38 m in 1 s
    scene = Scene(parcel=None, table=None)
    scene.model.actuator_gainprm[:, 0] = 0.0
    scene.model.actuator_biasprm[:, 1:3] = 0.0
    z0 = scene.hand_pose("right")[2, 3]
    scene.step(500)
    assert scene.hand_pose("right")[2, 3] < z0 - 0.05


def test_teaching_needs_a_gravity_compensated_scene():
    with pytest.raises(ValueError, match="gravity_compensation=True"):
        KinestheticTeaching(Scene(parcel=ParcelSpec()))


@pytest.mark.parametrize("force", [[-2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]])
def test_a_drag_force_on_the_hand_moves_it_along_the_force(floating, force):
    teach = KinestheticTeaching(floating, frame="right_hand")
    teach.enter()
    p0 = floating.hand_pose("right")[:3, 3]
    floating.data.xfrc_applied[teach.hand_body("right"), :3] = force
    teach.step(300)
    moved = floating.hand_pose("right")[:3, 3] - p0
    f = np.asarray(force)
    # the arm's mobility is anisotropic, so the motion is not exactly along f (measured
    # cosines 0.63, 0.94, 0.997), but it goes with the pull and by centimetres
    assert moved @ f / (np.linalg.norm(moved) * np.linalg.norm(f)) > 0.5
    assert moved @ f / np.linalg.norm(f) > 0.015


def test_recording_is_written_as_a_loadable_demonstration(floating, tmp_path):
    teach = KinestheticTeaching(floating, frame="right_hand", rate=50.0)
    teach.enter()
    floating.data.xfrc_applied[teach.hand_body("right"), :3] = [0.0, 0.0, 2.0]
    teach.step(1000)  # 1 s at 1 ms
    floating.data.xfrc_applied[:] = 0.0
    teach.exit()
    path = tmp_path / "raise.npz"
    teach.save(path, skill="raise")
    demo = load_demonstration(path)
    assert len(demo.t) == 51  # t = 0, 0.02, ..., 1.0
    np.testing.assert_allclose(np.diff(demo.t), 0.02, atol=1e-9)
    assert demo.position.shape == (51, 3) and demo.orientation.shape == (51, 4)
    np.testing.assert_allclose(demo.position[-1], floating.hand_pose("right")[:3, 3], atol=1e-12)
    assert demo.position[-1, 2] - demo.position[0, 2] > 0.02  # the pull raised the hand
    assert demo.metadata["source"] == "kinesthetic_sim" and demo.metadata["frame"] == "root_link"
    assert demo.metadata["skill"] == "raise"
    # after exit the servos hold where the teacher left the arm
    q = floating.joint_positions()
    floating.step(500)
    assert np.abs(floating.joint_positions() - q).max() < 0.02
