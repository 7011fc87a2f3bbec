"""The MuJoCo model built from a robot description's URDF (qpdual.sim.robot_model).

The iCub is built from its URDF alone (its description with ``mjcf`` removed) and compared
with the hand-written MJCF generated from the same DH table. Measured (seed 0, 20 random
postures; ``tests/sim/test_robot_model.py``):

- hand sites and palm pads: equal to the MJCF's within 1.5e-15 m (and rotation entries);
  hand sites equal Pinocchio's frames within 1.2e-15;
- a 0.1 rad step on every joint, gravity compensated, settles into a 2 % band in 0.143 s
  at worst (both models: 0.143 s), residual below 1e-9 rad after 1 s;
- the palms squeezing a 0.4 kg parcel (``place_in_grasp(squeeze=0.95 mm)``, as in
  ``test_contact_settings.py``): 5.47 N per palm (hand-written: 5.30 N), creep 1.0e-4
  mm/s, drift of the parcel in the hands 2.5 um and 3.3e-5 rad over 3 s.
"""

from __future__ import annotations

import dataclasses
import textwrap

import mujoco
import numpy as np
import pytest

from qpdual.errors import InputError
from qpdual.robot.description import load_robot
from qpdual.sim.placement import place_in_grasp
from qpdual.sim.robot_model import (
    ARMATURE,
    DAMPING,
    frame_placement,
    package_folder,
    prepared_urdf,
    robot_spec,
    servo_gains,
)
from qpdual.sim.scene import ParcelSpec, Scene
from qpdual.sim.sensing import PalmContactForce, SlipMonitor, hand_geoms

ICUB = load_robot("icub")
FROM_URDF = dataclasses.replace(ICUB, mjcf=None)


@pytest.fixture(scope="module")
def pair():
    return Scene(parcel=None, table=None), Scene(parcel=None, table=None, robot=FROM_URDF)


def _set(scene: Scene, q: np.ndarray) -> None:
    scene.data.qpos[scene.qpos_index] = q
    mujoco.mj_forward(scene.model, scene.data)


def test_the_icub_built_from_its_urdf_has_every_joint_actuator_site_and_pad(pair):
    _, built = pair
    m = built.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(j)) for j in built.joint_ids]
    assert tuple(names) == ICUB.joint_names
    assert m.nu == 2 * ICUB.n_joints
    np.testing.assert_array_equal(m.jnt_range[built.joint_ids], np.column_stack([ICUB.lower, ICUB.upper]))
    np.testing.assert_array_equal(m.dof_armature[built.qvel_index], ARMATURE)
    np.testing.assert_array_equal(m.dof_damping[built.qvel_index], DAMPING)
    # the robot is welded to the world: no free joint, the root site at the origin
    assert m.njnt == ICUB.n_joints
    np.testing.assert_allclose(built.data.site_xpos[built.root_site], 0.0, atol=1e-15)
    # visuals do not collide (group 1), collision geoms are hidden (group 3) and meet only the world
    robot = m.body_rootid[m.geom_bodyid] == m.body_rootid[m.site_bodyid[built.root_site]]
    visual = robot & (m.geom_contype == 0) & (m.geom_conaffinity == 0)
    solid = robot & ~visual
    assert visual.any() and np.all(m.geom_group[visual] == 1)
    pads = set(built.pad_geom.values())
    assert np.all(m.geom_group[[g for g in np.flatnonzero(solid) if g not in pads]] == 3)
    assert np.all(m.geom_contype[solid] == 2) and np.all(m.geom_conaffinity[solid] == 1)
    # the URDF's cylinder-and-two-spheres capsules are capsules again, named as in the MJCF
    assert m.geom_type[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "l_fingers")] == mujoco.mjtGeom.mjGEOM_CAPSULE


def test_joint_order_maps_the_description_onto_mujoco(pair):
    _, built = pair
    q = np.random.default_rng(3).uniform(ICUB.lower, ICUB.upper)
    built.reset(q)
    for k, name in enumerate(ICUB.joint_names):
        assert built.data.joint(name).qpos[0] == q[k]
    np.testing.assert_array_equal(built.joint_positions(), q)


def test_hand_sites_and_pads_match_the_hand_written_mjcf_and_pinocchio(pair):
    written, built = pair
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(ICUB.lower, ICUB.upper)
        _set(written, q)
        _set(built, q)
        for side in ("left", "right"):
            T = built.hand_pose(side)
            np.testing.assert_allclose(T, written.hand_pose(side), atol=1e-9)
            np.testing.assert_allclose(T, frame_placement(ICUB, q, ICUB.hands[side].frame), atol=1e-9)
            g0, g1 = written.pad_geom[side], built.pad_geom[side]
            np.testing.assert_allclose(built.data.geom_xpos[g1], written.data.geom_xpos[g0], atol=1e-6)
            np.testing.assert_allclose(built.data.geom_xmat[g1], written.data.geom_xmat[g0], atol=1e-6)
            np.testing.assert_array_equal(built.model.geom_size[g1], ICUB.hands[side].pad_half_size)
    # the hand's collision geoms (pad, back, fingers) are found on both models
    for scene in pair:
        assert len(hand_geoms(scene.model, scene.pad_geom["left"])) == 3


def test_servo_gains_follow_the_effort_and_inertia_rule():
    # the hand-written iCub's shoulder and elbow kp are effort / 0.1 rad; wrists hit the bandwidth cap
    inertia = np.array([0.0772, 0.0369, 0.0217, 0.5])
    kp, kv = servo_gains(inertia, np.array([40.0, 30.0, 50000.0, 0.0]))
    np.testing.assert_allclose(kp, [400.0, 300.0, 0.0217 * 1e4, 0.5 * 1e4])
    np.testing.assert_allclose(kv, 2.0 * np.sqrt(kp * inertia) - DAMPING)


def test_a_position_step_settles_like_the_hand_written_model():
    scene = Scene(parcel=None, table=None, robot=FROM_URDF, gravity_compensation=True)
    q0 = scene.joint_positions()
    q1 = np.clip(q0 + 0.1, ICUB.lower, ICUB.upper)
    scene.set_position_targets(q1)
    error = np.empty((1000, ICUB.n_joints))
    for k in range(1000):
        scene.step(1)
        error[k] = np.abs(scene.joint_positions() - q1)
    outside = error > 0.02 * np.abs(q1 - q0)
    settle = max((np.flatnonzero(outside[:, j]).max() + 1) * 1e-3 for j in range(ICUB.n_joints))
    assert settle < 0.2  # measured 0.143 s (hand-written model: 0.143 s)
    assert error[-1].max() < 1e-9


def test_the_palms_of_the_urdf_built_icub_hold_a_squeezed_parcel():
    scene = Scene(parcel=ParcelSpec(mass=0.4, position=(-0.28, 0.0, 0.0)), table=None, robot=FROM_URDF)
    place_in_grasp(scene, squeeze=0.00095)
    force = PalmContactForce.from_scene(scene)
    slip = SlipMonitor.from_scene(scene)
    scene.step(1000)
    slip.capture()
    z0 = scene.parcel_pose()[2, 3]
    scene.step(3000)
    reading = slip.update()
    creep = (scene.parcel_pose()[2, 3] - z0) / 3.0 * 1e3
    assert force.read() == pytest.approx([5.5, 5.5], abs=0.5)  # measured 5.47 N
    assert abs(creep) < 0.002  # mm/s, measured 1.0e-4
    assert reading.drift.max() < 1e-5
    assert reading.rotation.max() < 2e-4


def _with_hand(description, side, **change):
    hands = dict(description.hands)
    hands[side] = dataclasses.replace(hands[side], **change)
    return dataclasses.replace(description, hands=hands)


@pytest.mark.parametrize("change, field", [
    (dict(frame="l_no_such_frame"), "hands.left.frame"),
    (dict(palm_normal=np.array([0.0, 0.6, 0.8])), "hands.left.palm_normal"),
])
def test_bad_hands_are_errors_naming_the_field(change, field):
    with pytest.raises(InputError) as error:
        robot_spec(_with_hand(FROM_URDF, "left", **change))
    assert error.value.field == field


def test_a_root_frame_below_a_controlled_joint_is_an_error_naming_the_field():
    with pytest.raises(InputError) as error:
        robot_spec(dataclasses.replace(FROM_URDF, root_frame="chest"))
    assert error.value.field == "root_frame"


def test_a_model_without_the_described_pad_is_an_error_naming_the_field():
    with pytest.raises(ValueError, match=r"hands\.left\.pad"):
        Scene(parcel=None, table=None, robot=_with_hand(ICUB, "left", pad="l_no_pad"))


def _tiny_urdf(tmp_path, visual: str, collision: str = '<sphere radius="0.05"/>'):
    path = tmp_path / "tiny.urdf"
    path.write_text(textwrap.dedent(f"""\
        <robot name="tiny">
          <link name="base"/>
          <link name="arm">
            <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
            <visual><geometry>{visual}</geometry></visual>
            <collision><geometry>{collision}</geometry></collision>
          </link>
          <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
            <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
        </robot>"""))
    return dataclasses.replace(ICUB, urdf=path, source=path)


def test_package_uris_of_the_registry_packages_resolve_to_their_folders():
    assert (package_folder("iCub") / "robots" / "iCubGazeboV2_5" / "model.urdf").is_file()
    assert (package_folder("example-robot-data") / "robots" / "baxter_description" / "urdf" / "baxter.urdf").is_file()
    assert package_folder("no-such-package") is None


def test_mesh_visuals_are_kept_visible_and_never_collide(tmp_path):
    mesh = "package://iCub/meshes/simmechanics/sim_sea_2-5_root_link_prt-binary.stl"
    description = _tiny_urdf(tmp_path, f'<mesh filename="{mesh}" scale="0.001 0.001 0.001"/>')
    model = mujoco.MjSpec.from_string(prepared_urdf(description)).compile()
    meshes = np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert meshes.size == 1
    assert model.geom_contype[meshes[0]] == 0 and model.geom_conaffinity[meshes[0]] == 0
    assert model.geom_group[meshes[0]] == 1


def test_collada_visuals_are_converted_other_unreadable_meshes_drop_a_visual_and_refuse_a_collision(tmp_path):
    dae = "package://example-robot-data/robots/baxter_description/meshes/torso/base_link.DAE"
    description = _tiny_urdf(tmp_path, f'<mesh filename="{dae}"/>')
    model = mujoco.MjSpec.from_string(prepared_urdf(description, mesh_cache=tmp_path / "cache")).compile()
    assert model.ngeom == 2 and model.nmesh == 1  # the collision sphere and the converted mesh
    assert model.mesh_facenum[0] == 34479  # every triangle of the COLLADA file
    (tmp_path / "a.ply").write_text("ply\n")
    description = _tiny_urdf(tmp_path, f'<mesh filename="{tmp_path / "a.ply"}"/>')
    model = mujoco.MjSpec.from_string(prepared_urdf(description)).compile()
    assert model.ngeom == 1  # the collision sphere alone
    with pytest.raises(InputError, match="collision mesh"):
        prepared_urdf(_tiny_urdf(tmp_path, '<sphere radius="0.05"/>', f'<mesh filename="{dae}"/>'))
    with pytest.raises(InputError, match="package"):
        prepared_urdf(_tiny_urdf(tmp_path, '<mesh filename="package://nowhere/a.stl"/>'))


# -- icub-official: icub-models' iCubGazeboV2_5 (mesh visuals, capsule collisions) ----------
def _bundled(name: str):
    from qpdual.robot.description import bundled_robots

    if name not in bundled_robots():
        pytest.skip(f"robot description {name!r} is not bundled on this branch")
    return load_robot(name)


def test_the_official_icub_scene_compiles_with_visible_meshes_and_sites_on_pinocchio_frames():
    official = _bundled("icub-official")
    scene = Scene(parcel=None, table=None, robot=official)
    m = scene.model
    meshes = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert meshes.size > 0
    visual = meshes[(m.geom_contype[meshes] == 0) & (m.geom_conaffinity[meshes] == 0)]
    assert visual.size > 0 and np.all(m.geom_group[visual] == 1)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(official.lower, official.upper)
        _set(scene, q)
        for side in ("left", "right"):
            np.testing.assert_allclose(scene.hand_pose(side), frame_placement(official, q, official.hands[side].frame),
                                       atol=1e-9)


def test_the_official_icub_renders_a_frame_that_is_not_blank():
    official = _bundled("icub-official")
    scene = Scene(parcel=None, table=None, robot=official)
    try:
        renderer = mujoco.Renderer(scene.model, height=120, width=160)
    except Exception as error:  # noqa: BLE001 - no GL context on this machine
        pytest.skip(f"no offscreen OpenGL (MUJOCO_GL=egl): {error}")
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.0, 0.0, -0.1]
    camera.distance, camera.azimuth, camera.elevation = 1.2, 0.0, -20.0
    renderer.update_scene(scene.data, camera=camera)
    image = renderer.render()
    renderer.close()
    assert image.shape == (120, 160, 3)
    assert image.std() > 10.0 and len(np.unique(image.reshape(-1, 3), axis=0)) > 50
