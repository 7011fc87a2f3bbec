"""Joint names, limits, masses and the palm side of the generated models equal the facts."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import placo
import pytest

from qpdual.resources import icub_mjcf, icub_urdf
from qpdual.robot import icub

SHARED_TABLE = Path(__file__).resolve().parents[3] / "shared" / "icub" / "arm_dh_v2.yaml"


@pytest.fixture(scope="module")
def pin_model():
    return pin.buildModelFromUrdf(str(icub_urdf()))


@pytest.fixture(scope="module")
def mj_model():
    return mujoco.MjModel.from_xml_path(str(icub_mjcf()))


def test_joint_names_are_torso_then_left_then_right():
    assert icub.JOINT_NAMES[:3] == ("torso_pitch", "torso_roll", "torso_yaw")
    assert icub.JOINT_NAMES[3:10] == tuple(
        "l_" + j for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
                           "wrist_prosup", "wrist_pitch", "wrist_yaw"))
    assert icub.JOINT_NAMES[10:] == tuple("r_" + j[2:] for j in icub.JOINT_NAMES[3:10])


def test_every_engine_lists_the_canonical_joints_in_canonical_order(pin_model, mj_model):
    pin_names = tuple(pin_model.names[i] for i in range(1, pin_model.njoints))
    mj_names = tuple(mj_model.joint(i).name for i in range(mj_model.njnt))
    placo_names = tuple(placo.RobotWrapper(str(icub_urdf()), placo.Flags.ignore_collisions).joint_names())
    assert pin_names == icub.JOINT_NAMES
    assert mj_names == icub.JOINT_NAMES
    assert placo_names == icub.JOINT_NAMES
    # one degree of freedom each, contiguous, in the same order
    assert list(pin_model.idx_qs[1:]) == list(range(17))
    assert list(mj_model.jnt_qposadr) == list(range(17))


def test_joint_limits_equal_the_dh_table(pin_model, mj_model):
    table = icub.load_dh_table()
    lower_deg, upper_deg = [], []
    for side in ("left",):
        for link in table.chain(side)[:3]:
            lower_deg.append(np.rad2deg(link.lower)); upper_deg.append(np.rad2deg(link.upper))
    for side in ("left", "right"):
        for link in table.chain(side)[3:]:
            lower_deg.append(np.rad2deg(link.lower)); upper_deg.append(np.rad2deg(link.upper))
    lower, upper = np.deg2rad(lower_deg), np.deg2rad(upper_deg)
    np.testing.assert_allclose(pin_model.lowerPositionLimit, lower, atol=1e-15)
    np.testing.assert_allclose(pin_model.upperPositionLimit, upper, atol=1e-15)
    np.testing.assert_allclose(mj_model.jnt_range[:, 0], lower, atol=1e-15)
    np.testing.assert_allclose(mj_model.jnt_range[:, 1], upper, atol=1e-15)
    # spot-check against the raw YAML numbers (degrees): right elbow is [5.5, 106]
    k = icub.JOINT_NAMES.index("r_elbow")
    assert np.rad2deg(upper[k]) == pytest.approx(106.0, abs=1e-12)
    assert np.rad2deg(lower[k]) == pytest.approx(5.5, abs=1e-12)


def test_velocity_limits_are_100_deg_per_s(pin_model):
    np.testing.assert_allclose(pin_model.velocityLimit, np.deg2rad(100.0), rtol=1e-15)


def test_masses_follow_the_icub_models_inertials(pin_model, mj_model):
    arm = sum(icub.ARM_LINK_MASSES)
    assert arm == pytest.approx(2.645, abs=1e-9)
    total = sum(icub.TORSO_LINK_MASSES) + 2 * arm
    assert pin.computeTotalMass(pin_model) == pytest.approx(total, abs=1e-9)
    assert float(np.sum(mj_model.body_mass)) == pytest.approx(total, abs=1e-9)
    # inertias are physical: positive definite, triangle inequality on the principal moments
    for i in range(1, pin_model.njoints):
        moments = np.linalg.eigvalsh(pin_model.inertias[i].inertia)
        assert moments.min() > 0
        assert moments[0] + moments[1] >= moments[2] * (1 - 1e-9)


def test_every_joint_has_a_position_servo_and_a_velocity_actuator(mj_model):
    assert mj_model.nu == 2 * len(icub.JOINT_NAMES)
    for k, name in enumerate(icub.JOINT_NAMES):
        pos, vel = mj_model.actuator(name), mj_model.actuator(name + "_vel")
        assert pos.trnid[0] == vel.trnid[0] == k
        assert pos.gainprm[0] > 0 and pos.biasprm[1] == -pos.gainprm[0] and pos.biasprm[2] == 0
        assert vel.gainprm[0] > 0 and vel.biasprm[2] == -vel.gainprm[0]


def test_every_moving_link_has_collision_geometry(pin_model):
    geom = pin.buildGeomFromUrdf(pin_model, str(icub_urdf()), pin.GeometryType.COLLISION)
    per_joint = {}
    for g in geom.geometryObjects:
        per_joint.setdefault(g.parentJoint, []).append(g)
    assert set(per_joint) >= set(range(1, pin_model.njoints))
    text = icub_urdf().read_text()
    assert "<capsule" not in text  # the URDF parser would drop it silently


def test_palm_pads_sit_on_the_palm_side_with_their_face_at_the_hand_frame(mj_model):
    data = mujoco.MjData(mj_model)
    rng = np.random.default_rng(3)
    lower, upper = icub.joint_limits()
    data.qpos[:] = rng.uniform(lower, upper)
    mujoco.mj_kinematics(mj_model, data)
    for side, frame in icub.HAND_FRAMES.items():
        site = mj_model.site(frame).id
        R_hand = data.site_xmat[site].reshape(3, 3)
        p_hand = data.site_xpos[site]
        pad = mj_model.geom(f"{icub.PREFIX[side]}palm_pad").id
        centre = R_hand.T @ (data.geom_xpos[pad] - p_hand)
        normal = icub.PALM_NORMAL[side]
        half_thickness = mj_model.geom_size[pad][2]
        # the pad lies behind the palm plane, its outer face on it
        assert centre @ normal == pytest.approx(-half_thickness, abs=1e-12)
        assert np.linalg.norm(centre - (centre @ normal) * normal) < 1e-12
        # no other hand geometry pokes out of the palm plane
        body = mj_model.geom_bodyid[pad]
        for g in range(mj_model.ngeom):
            if mj_model.geom_bodyid[g] != body or g == pad:
                continue
            c = R_hand.T @ (data.geom_xpos[g] - p_hand)
            r = mj_model.geom_size[g][0]
            axis = R_hand.T @ data.geom_xmat[g].reshape(3, 3)[:, 2]
            half_len = mj_model.geom_size[g][1]
            for end in (c + half_len * axis, c - half_len * axis):
                assert end @ normal + r < 0.0


def test_nominal_pose_satisfies_limits_and_the_extra_constraints_but_zero_does_not():
    q = icub.nominal_configuration()
    lower, upper = icub.joint_limits()
    assert np.all(q >= lower) and np.all(q <= upper)
    assert icub.arm_constraint_violation(q[3:10]) == 0.0
    assert icub.arm_constraint_violation(q[10:17]) == 0.0
    # q = 0: shoulder roll 0 < 26.42 deg, the arm would sit in the torso
    assert icub.arm_constraint_violation(np.zeros(7)) == pytest.approx(np.deg2rad(26.42), rel=1e-12)


def test_extra_constraints_match_the_published_rows_in_degrees():
    C, lb, ub = icub.additional_arm_constraints()
    q_deg = np.array([10.0, 40.0, 20.0, 60.0, 30.0])
    row = C @ q_deg
    assert row[0] == pytest.approx(1.71 * (10 - 40))
    assert row[3] == pytest.approx(40 + 0.0427 * 20)
    assert row[5] == pytest.approx(2.5 * 60 + 30)
    assert np.rad2deg(lb[1]) == pytest.approx(-366.57) and np.rad2deg(ub[1]) == pytest.approx(112.42)


@pytest.mark.skipif(not SHARED_TABLE.exists(), reason="shared/icub not beside the checkout")
def test_bundled_dh_table_is_the_shared_one_verbatim():
    bundled = Path(icub.default_dh_path()).read_bytes()
    assert bundled == SHARED_TABLE.read_bytes()


@pytest.mark.parametrize(
    "text, field",
    [
        ("[1, 2]", "mapping"),
        ("left: []\nright: []\n", "H0"),
        ("H0: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\nleft: [[1,2,3]]\nright: []\n", "left"),
    ],
)
def test_a_malformed_dh_table_is_rejected_with_the_field_named(tmp_path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=field) as err:
        icub.load_dh_table(path)
    assert str(path) in str(err.value)
