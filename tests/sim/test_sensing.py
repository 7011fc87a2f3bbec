"""Sensing: palm contact force, parcel slip in the palms, obstacle clearance, sensor faults."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpdual.sim.placement import place_in_grasp
from qpdual.sim.scene import ParcelSpec, Scene
from qpdual.sim.sensing import (
    ClearanceMonitor,
    FaultyForceSensor,
    ForceFault,
    PalmContactForce,
    SlipMonitor,
)
from sim_rigs import geom_id, squeeze_rig

G = 9.81


@pytest.mark.parametrize("squeeze_force", [2.0, 5.0, 12.0])
def test_palm_force_reads_back_the_known_squeeze_force(squeeze_force):
    model, data = squeeze_rig(squeeze_force=squeeze_force, mass=0.3)
    sensor = PalmContactForce(
        model, data, {"left": [geom_id(model, "left_pad")], "right": [geom_id(model, "right_pad")]}, geom_id(model, "parcel")
    )
    mujoco.mj_step(model, data, nstep=1000)
    mujoco.mj_forward(model, data)
    # in equilibrium each pad's normal force is its motor force (the slide joint carries
    # nothing else); pad-joint damping at the residual creep speed is < 1e-6 N
    np.testing.assert_allclose(sensor.read(), [squeeze_force, squeeze_force], rtol=2e-3)
    world = sensor.read_world()
    np.testing.assert_allclose(world.sum(axis=0), [0.0, 0.0, 0.3 * G], atol=2e-3 * 0.3 * G)
    assert world[0, 1] == pytest.approx(squeeze_force, rel=2e-3)  # left pad pushes toward +y


def test_icub_palm_forces_balance_the_parcel_weight():
    mass = 0.4
    scene = Scene(parcel=ParcelSpec(mass=mass, position=(-0.28, 0.0, 0.0)), table=None)
    place_in_grasp(scene, squeeze=0.002)
    scene.step(1500)
    mujoco.mj_forward(scene.model, scene.data)
    sensor = PalmContactForce.from_scene(scene)
    force = sensor.read()
    assert force[0] == pytest.approx(force[1], rel=0.02)  # symmetric squeeze
    assert force.min() > 3.0
    # the parcel is at rest: on average what both hands exert on it cancels gravity (the
    # soft contacts jitter by about 0.2 N tick to tick, so average over 0.5 s)
    total = np.zeros(3)
    for _ in range(500):
        scene.step(1)
        mujoco.mj_forward(scene.model, scene.data)
        total += sensor.read_world().sum(axis=0)
    np.testing.assert_allclose(total / 500, [0.0, 0.0, mass * G], atol=0.01 * mass * G)
    # only palm pads touch the parcel: the pad-only reading equals the whole-hand one
    np.testing.assert_allclose(PalmContactForce.from_scene(scene, whole_hand=False).read(), sensor.read(), rtol=1e-12)


def test_palm_force_is_zero_without_contact():
    scene = Scene(parcel=ParcelSpec())
    scene.step(10)
    np.testing.assert_array_equal(PalmContactForce.from_scene(scene).read(), [0.0, 0.0])


def test_palm_force_read_allocates_no_new_buffers_with_out():
    scene = Scene(parcel=ParcelSpec())
    sensor = PalmContactForce.from_scene(scene)
    out = np.empty(2)
    assert sensor.read(out) is out


# ---------------------------------------------------------------------------- slip
def _rigid_parcel_in_hand(scene: Scene, side: str, T_hand_parcel: np.ndarray) -> None:
    T = scene.hand_pose(side) @ T_hand_parcel
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
    scene.set_parcel_pose(T[:3, 3], quat)


def test_slip_reads_zero_for_a_parcel_fixed_in_the_palm_and_the_offset_when_moved():
    scene = Scene(parcel=ParcelSpec(), table=None)
    T_rel = scene.hand_pose("left").copy()
    T_rel = np.linalg.inv(T_rel) @ scene.parcel_pose()
    monitor = SlipMonitor.from_scene(scene)
    monitor.capture()
    # the arm moves, the parcel stays fixed in the left hand: no slip in the left palm
    q = scene.joint_positions()
    q[3:7] += [0.2, 0.1, -0.1, 0.3]  # left shoulder and elbow
    scene.data.qpos[scene.qpos_index] = q
    mujoco.mj_forward(scene.model, scene.data)
    _rigid_parcel_in_hand(scene, "left", T_rel)
    scene.data.time += 0.5
    reading = monitor.update()
    assert reading.drift[0] < 1e-12 and reading.rotation[0] < 1e-7
    assert reading.drift[1] > 0.01  # the right hand did not move with it
    # now the parcel slides 3 mm along the palm (hand x) in 0.1 s
    offset = np.eye(4)
    offset[:3, 3] = [0.003, 0.0, 0.0]
    _rigid_parcel_in_hand(scene, "left", T_rel @ offset)
    scene.data.time += 0.1
    reading = monitor.update()
    assert reading.drift[0] == pytest.approx(0.003, abs=1e-12)
    assert reading.rate[0] == pytest.approx(0.03, rel=1e-9)
    assert reading.rotation[0] < 1e-7


def test_slip_update_before_capture_is_an_error():
    scene = Scene(parcel=ParcelSpec())
    with pytest.raises(RuntimeError, match="capture"):
        SlipMonitor.from_scene(scene).update()


# ---------------------------------------------------------------------------- clearance
def _capsule(scene: Scene, name: str) -> tuple[int, np.ndarray, np.ndarray, float]:
    g = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, name)
    radius, half_length = scene.model.geom_size[g][:2]
    axis = scene.data.geom_xmat[g].reshape(3, 3)[:, 2]
    return g, scene.data.geom_xpos[g].copy(), axis, float(radius)


def test_clearance_sphere_to_capsule_matches_the_analytic_distance():
    scene = Scene(parcel=ParcelSpec())
    g, centre, axis, radius = _capsule(scene, "l_wrist_prosup_link")
    # outward from the body: the left forearm's side facing -y, perpendicular to its axis
    out = np.array([0.0, -1.0, 0.0])
    out -= out.dot(axis) * axis
    out /= np.linalg.norm(out)
    gap, sphere_radius = 0.0437, 0.02
    scene.set_obstacle(0, "sphere", sphere_radius, centre + (radius + sphere_radius + gap) * out)
    monitor = ClearanceMonitor(scene, distmax=0.2)
    (clearance,) = monitor.compute()
    assert clearance.robot_geom == g
    assert clearance.robot == pytest.approx(gap, abs=1e-6)
    # beyond distmax the reading is capped, not computed
    assert ClearanceMonitor(scene, distmax=0.03).compute()[0].robot == pytest.approx(0.03)


def test_clearance_to_the_parcel_and_penetration_are_signed():
    scene = Scene(parcel=ParcelSpec(size=(0.12, 0.24, 0.1)))
    top = scene.parcel_pose()[:3, 3] + [0.0, 0.0, 0.05]
    monitor = ClearanceMonitor(scene)
    scene.set_obstacle(1, "sphere", 0.03, top + [0.0, 0.0, 0.03 + 0.0123])
    assert monitor.compute()[0].parcel == pytest.approx(0.0123, abs=1e-6)
    scene.set_obstacle(1, "sphere", 0.03, top + [0.0, 0.0, 0.03 - 0.004])
    assert monitor.compute()[0].parcel == pytest.approx(-0.004, abs=1e-6)
    assert monitor.minimum() == pytest.approx(-0.004, abs=1e-6)


def test_obstacle_contacts_name_the_robot_geom_touched():
    scene = Scene(parcel=ParcelSpec())
    g, centre, axis, radius = _capsule(scene, "l_wrist_prosup_link")
    monitor = ClearanceMonitor(scene)
    assert monitor.contacts() == [] and monitor.minimum() == monitor.distmax
    scene.set_obstacle(2, "sphere", 0.02, centre)  # on the forearm axis
    scene.step(1)
    contacts = monitor.contacts()
    assert contacts and {c.slot for c in contacts} == {2}
    assert "l_wrist_prosup_link" in {c.geom_name for c in contacts}


# ---------------------------------------------------------------------------- faults
def _grasped_sensor() -> PalmContactForce:
    model, data = squeeze_rig(squeeze_force=4.0, mass=0.3)
    mujoco.mj_step(model, data, nstep=500)
    return PalmContactForce(
        model, data, {"left": [geom_id(model, "left_pad")], "right": [geom_id(model, "right_pad")]}, geom_id(model, "parcel")
    )


def test_force_faults_add_bias_and_seeded_noise_and_drop_out():
    sensor = _grasped_sensor()
    clean = sensor.read()
    biased = FaultyForceSensor(sensor, ForceFault(bias=(0.5, -0.25)))
    np.testing.assert_allclose(biased.read(), clean + [0.5, -0.25], rtol=1e-12)
    noisy = [FaultyForceSensor(sensor, ForceFault(noise_std=0.2, seed=3)) for _ in range(2)]
    a = np.array([noisy[0].read() for _ in range(4000)])
    b = np.array([noisy[1].read() for _ in range(4000)])
    np.testing.assert_array_equal(a, b)  # same seed, same noise
    assert (a - clean).std() == pytest.approx(0.2, rel=0.05)
    assert abs((a - clean).mean()) < 0.02
    dropped = FaultyForceSensor(sensor, ForceFault(dropout_windows=((1.0, 1.5),)))
    assert np.all(np.isnan(dropped.read(time=1.2))) and dropped.read_or_none(time=1.2) is None
    np.testing.assert_allclose(dropped.read(time=1.6), clean)
    lossy = FaultyForceSensor(sensor, ForceFault(dropout_probability=0.3, seed=1))
    lost = np.mean([np.isnan(lossy.read()) for _ in range(4000)])
    assert lost == pytest.approx(0.3, abs=0.03)


def test_bad_fault_parameters_are_rejected():
    with pytest.raises(ValueError, match="dropout_probability"):
        ForceFault(dropout_probability=1.5)
    with pytest.raises(ValueError, match="noise_std"):
        ForceFault(noise_std=-1.0)
