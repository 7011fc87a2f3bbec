"""The MuJoCo scene: parcel from its spec, obstacles that appear, move and vanish at run time."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.robot import icub
from qpdual.sim.scene import ParcelSpec, Scene, TableSpec


@pytest.fixture()
def scene() -> Scene:
    return Scene(parcel=ParcelSpec(size=(0.1, 0.22, 0.1), mass=0.4, friction=0.8))


def test_parcel_takes_size_mass_and_friction_from_its_spec(scene):
    m = scene.model
    assert m.body_mass[scene.parcel_body] == pytest.approx(0.4)
    np.testing.assert_allclose(m.geom_size[scene.parcel_geom], [0.05, 0.11, 0.05])
    assert m.geom_friction[scene.parcel_geom][0] == pytest.approx(0.8)


def test_parcel_rests_on_the_table_under_gravity(scene):
    top = TableSpec().top
    scene.set_parcel_pose([-0.3, 0.0, top + 0.05 + 0.01])  # dropped from 1 cm
    scene.step(1500)
    p = scene.parcel_pose()[:3, 3]
    assert p[2] == pytest.approx(top + 0.05, abs=1.5e-3)  # soft contact penetrates a little
    assert np.linalg.norm(scene.data.qvel[scene.parcel_qvel:scene.parcel_qvel + 3]) < 1e-3


def test_joint_order_mapping_round_trips(scene):
    rng = np.random.default_rng(7)
    lower, upper = icub.joint_limits()
    q = rng.uniform(lower, upper)
    scene.reset(q)
    np.testing.assert_array_equal(scene.joint_positions(), q)
    for i, name in enumerate(icub.JOINT_NAMES):
        assert scene.model.joint(int(scene.joint_ids[i])).name == name
        assert scene.model.actuator(int(scene.actuator_index[i])).name == name
    np.testing.assert_array_equal(scene.data.ctrl[scene.actuator_index], q)


def test_hand_poses_are_expressed_in_root_link(scene):
    q = icub.nominal_configuration()
    scene.reset(q)
    table = icub.load_dh_table()
    T = scene.hand_pose("right")
    T_ref = icub.dh_forward_kinematics(table, "right", q[:3], q[10:])
    assert np.abs(T - T_ref).max() < 1e-12


def test_obstacle_appears_moves_and_vanishes_while_the_simulation_runs(scene):
    scene.step(200)
    parcel = scene.parcel_pose()[:3, 3]
    obstacle_geoms = set()
    # appear: a sphere overlapping the parcel's top makes contact with it (larger than
    # the compiled placeholder, so the bounding volumes must follow the new size)
    scene.set_obstacle(0, "sphere", 0.12, parcel + [0.0, 0.0, 0.05 + 0.12 - 0.004])
    obstacle_geoms.add(scene.obstacle_geom(0))
    scene.step(1)
    assert scene.contacts_between(obstacle_geoms, {scene.parcel_geom})
    # move: away from everything, no contact
    scene.move_obstacle(0, parcel + [0.0, 0.0, 0.5])
    scene.step(1)
    assert not scene.contacts_between(obstacle_geoms, {scene.parcel_geom})
    np.testing.assert_allclose(scene.data.geom_xpos[scene.obstacle_geom(0)], parcel + [0, 0, 0.5])
    # a box replaces it in the same slot and touches the parcel
    scene.set_obstacle(0, "box", [0.02, 0.02, 0.02], parcel + [0.0, 0.0, 0.065])
    box = {scene.obstacle_geom(0)}
    scene.step(1)
    assert scene.contacts_between(box, {scene.parcel_geom})
    # vanish: no collision, invisible, parked far away
    scene.remove_obstacle(0)
    scene.step(1)
    assert not scene.contacts_between(box | obstacle_geoms, {scene.parcel_geom})
    assert scene.model.geom_rgba[list(box)[0]][3] == 0.0
    assert 0 not in scene.obstacles


def test_robot_links_collide_with_obstacles_but_not_with_each_other(scene):
    scene.step(1)
    hand = scene.hand_pose("left")[:3, 3]
    scene.set_obstacle(1, "sphere", 0.03, hand)
    scene.step(1)
    robot_geoms = {g for g in range(scene.model.ngeom) if scene.model.geom_contype[g] == 2}
    assert scene.contacts_between(robot_geoms, {scene.obstacle_geom(1)})
    assert not scene.contacts_between(robot_geoms, robot_geoms)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(slot=9, shape="box", size=[0.1, 0.1, 0.1], position=[0, 0, 0]), "slot"),
        (dict(slot=0, shape="cone", size=[0.1], position=[0, 0, 0]), "shape"),
        (dict(slot=0, shape="box", size=[0.1, -0.1, 0.1], position=[0, 0, 0]), "half extents"),
        (dict(slot=0, shape="sphere", size=[0.1], position=[0, np.nan, 0]), "finite"),
    ],
)
def test_bad_obstacle_arguments_are_rejected(scene, kwargs, message):
    with pytest.raises(ValueError, match=message):
        scene.set_obstacle(**kwargs)


def test_bad_parcel_spec_is_rejected():
    with pytest.raises(ValueError, match="parcel.mass"):
        ParcelSpec(mass=0.0)


def test_an_obstacle_appearing_leaves_every_other_contact_in_place(scene):
    """Regression: resizing a slot once wrote another body's bounding volume, and every
    contact of the scene (the parcel on the table, the palms on the parcel) vanished."""
    scene.step(50)
    table = {scene.model.geom("table").id}
    before = len(scene.contacts_between({scene.parcel_geom}, table))
    assert before > 0
    for slot, (shape, size) in enumerate([("sphere", 0.2), ("box", [0.1, 0.3, 0.05])]):
        scene.set_obstacle(slot, shape, size, [0.3, 0.5 * slot, 0.4])
        scene.step(5)
        assert len(scene.contacts_between({scene.parcel_geom}, table)) == before
    bodies = [scene.model.geom_bodyid[scene.obstacle_geom(k)] for k in (0, 1)]
    assert all(scene.model.body_bvhadr[b] >= 0 for b in bodies)
