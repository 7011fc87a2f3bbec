"""RunLog: preallocated per-tick recording, joint margins, NPZ+JSON round trip, clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from runlog_fixtures import DT, F_D, PHASE_DURATIONS, make_log
from qpdual.evaluation.log import (
    FORMAT_VERSION,
    PHASES,
    EvaluationError,
    ObstacleEvent,
    RunLog,
    RunMetadata,
    quaternion_angle,
    quaternion_from_matrix,
)
from qpdual.robot import icub


def _meta(**kw) -> RunMetadata:
    return RunMetadata(task="t", seed=0, goal_position=(0.0, 0.1, 0.0), desired_force=F_D, **kw)


def _tick(log: RunLog, t: float, **kw) -> int:
    args = dict(t=t, phase="transport", parcel_pose=np.eye(4), hand_poses=(np.eye(4), np.eye(4)),
                q=icub.nominal_configuration())
    args.update(kw)
    return log.record(**args)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_record_writes_rows_in_place_and_trim_drops_unused_capacity():
    log = RunLog(_meta(), capacity=10)
    buffer = log._arrays["t"]
    for i in range(4):
        assert _tick(log, 0.1 * i) == i
    assert log._arrays["t"] is buffer  # no reallocation within capacity
    assert log.size == 4 and log.capacity == 10
    np.testing.assert_array_equal(log.t, [0.0, 0.1, 0.2, 0.30000000000000004])
    log.trim()
    assert log.capacity == 4 and log.t.shape == (4,)


def test_capacity_doubles_when_exceeded_and_keeps_earlier_rows():
    log = RunLog(_meta(), capacity=2)
    for i in range(5):
        _tick(log, float(i), clearance=float(i))
    assert log.capacity == 8
    np.testing.assert_array_equal(log.clearance, [0.0, 1.0, 2.0, 3.0, 4.0])


def test_defaults_mean_not_sensed_no_obstacle_and_band_from_desired_force():
    log = RunLog(_meta(), capacity=3)
    _tick(log, 0.0)
    assert np.all(np.isnan(log.contact_force)) and np.all(np.isnan(log.slip))
    assert log.clearance[0] == math.inf
    assert math.isnan(log.chain_position_err[0]) and math.isnan(log.desired_position[0, 0])
    np.testing.assert_array_equal(log.force_band[0], [0.5 * F_D, 2.0 * F_D])


def test_joint_margin_is_distance_to_the_nearer_limit():
    lower, upper = icub.joint_limits()
    q = icub.nominal_configuration()
    q[3] = lower[3] + 0.01  # l_shoulder_pitch 0.01 rad above its lower limit
    q[4] = upper[4] + 0.02  # l_shoulder_roll 0.02 rad beyond its upper limit
    log = RunLog(_meta(), capacity=1)
    _tick(log, 0.0, q=q)
    np.testing.assert_allclose(log.joint_margin[0], np.minimum(q - lower, upper - q), atol=1e-15)
    assert log.joint_margin[0, 3] == pytest.approx(0.01, abs=1e-12)
    assert log.joint_margin[0, 4] == pytest.approx(-0.02, abs=1e-12)


def test_poses_as_matrices_become_position_and_scalar_first_quaternion():
    T = np.eye(4)
    T[:3, :3] = _rotation_z(0.3)
    T[:3, 3] = [0.1, -0.2, 0.3]
    log = RunLog(_meta(), capacity=1)
    _tick(log, 0.0, parcel_pose=T)
    np.testing.assert_allclose(log.parcel_position[0], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(log.parcel_quaternion[0], [math.cos(0.15), 0.0, 0.0, math.sin(0.15)], atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1.0, math.pi - 1e-3, math.pi])
@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 2.0, -2.0)])
def test_quaternion_from_matrix_inverts_the_axis_angle_rotation(axis, angle):
    u = np.asarray(axis) / np.linalg.norm(axis)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K  # Rodrigues
    q = quaternion_from_matrix(R)
    expected = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * u])
    assert quaternion_angle(q, expected) == pytest.approx(0.0, abs=1e-7)
    assert q[0] >= 0.0


def test_quaternion_angle_treats_q_and_minus_q_as_the_same_rotation():
    q = np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0])
    assert quaternion_angle(q, -q) == pytest.approx(0.0, abs=1e-7)
    assert quaternion_angle(q, np.array([1.0, 0.0, 0.0, 0.0])) == pytest.approx(0.4, abs=1e-12)


def test_save_load_round_trips_every_array_and_the_metadata(tmp_path):
    log = make_log(drop_at=3.0, clearance=lambda t: 0.04 if t > 1.0 else math.inf)
    log.obstacle_event(1.0, 0, "appear", "sphere", 0.04, (-0.35, 0.0, 0.1))
    log.obstacle_event(1.5, 0, "move", "box", (0.02, 0.03, 0.04), (-0.35, 0.02, 0.1))
    npz, js = log.save(tmp_path / "run")
    assert npz.name == "run.npz" and js.name == "run.json"
    back = RunLog.load(tmp_path / "run.json")
    assert back.size == log.size
    for name in log.field_names:
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name), err_msg=name)
        assert getattr(back, name).dtype == getattr(log, name).dtype
    assert back.metadata == log.metadata
    assert back.metadata.obstacle_events[1] == ObstacleEvent(1.5, 0, "move", "box", (0.02, 0.03, 0.04), (-0.35, 0.02, 0.1))


def test_load_rejects_a_wrong_version_naming_the_file_and_field(tmp_path):
    make_log().save(tmp_path / "run")
    doc = json.loads((tmp_path / "run.json").read_text())
    doc["version"] = FORMAT_VERSION + 1
    (tmp_path / "run.json").write_text(json.dumps(doc))
    with pytest.raises(EvaluationError, match=r"run\.json: field 'version': expected 1; found 2"):
        RunLog.load(tmp_path / "run")


def test_load_rejects_a_missing_array_naming_it(tmp_path):
    log = make_log()
    log.save(tmp_path / "run")
    with np.load(tmp_path / "run.npz") as npz:
        arrays = {k: npz[k] for k in npz.files if k != "contact_force"}
    np.savez(tmp_path / "run.npz", **arrays)
    with pytest.raises(EvaluationError, match=r"run\.npz: field 'contact_force': expected an array of shape \(401, 2\); found missing"):
        RunLog.load(tmp_path / "run")


def test_load_rejects_a_missing_metadata_field(tmp_path):
    make_log().save(tmp_path / "run")
    doc = json.loads((tmp_path / "run.json").read_text())
    del doc["metadata"]["goal_position"]
    (tmp_path / "run.json").write_text(json.dumps(doc))
    with pytest.raises(EvaluationError, match=r"field 'metadata.goal_position': expected present; found missing"):
        RunLog.load(tmp_path / "run")


def test_load_rejects_a_wrong_shape_and_pickled_objects(tmp_path):
    make_log().save(tmp_path / "run")
    with np.load(tmp_path / "run.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["q"] = arrays["q"][:, :16]
    np.savez(tmp_path / "run.npz", **arrays)
    with pytest.raises(EvaluationError, match=r"field 'q': expected shape \(401, 17\); found shape \(401, 16\)"):
        RunLog.load(tmp_path / "run")
    arrays["q"] = np.array([{"evil": 1}] * 401, dtype=object)
    np.savez(tmp_path / "run.npz", **arrays)
    with pytest.raises(EvaluationError, match=r"run\.npz: field '(file|q)'"):
        RunLog.load(tmp_path / "run")


def test_load_rejects_nan_in_a_field_that_must_be_finite(tmp_path):
    make_log().save(tmp_path / "run")
    with np.load(tmp_path / "run.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["parcel_position"][7, 2] = np.nan
    np.savez(tmp_path / "run.npz", **arrays)
    with pytest.raises(EvaluationError, match=r"field 'parcel_position': expected finite values; found NaN or inf at index \(7, 2\)"):
        RunLog.load(tmp_path / "run")


def test_record_rejects_bad_shapes_time_going_back_and_unknown_phases():
    log = RunLog(_meta(), capacity=4)
    with pytest.raises(EvaluationError, match=r"RunLog.record: field 'q/"):
        _tick(log, 0.0, q=np.zeros(16))
    with pytest.raises(EvaluationError, match=r"field 'parcel_pose': expected a 4x4 pose matrix or"):
        _tick(log, 0.0, parcel_pose=np.zeros(3))
    with pytest.raises(EvaluationError, match=r"field 'phase': expected one of"):
        _tick(log, 0.0, phase="lift")
    with pytest.raises(EvaluationError, match=r"field 't': expected a finite time"):
        _tick(log, math.nan)
    _tick(log, 1.0)
    with pytest.raises(EvaluationError, match=r"field 't': expected a finite time not before the previous tick 1.0"):
        _tick(log, 0.5)


def test_validate_names_the_first_non_unit_quaternion():
    log = RunLog(_meta(), capacity=2)
    _tick(log, 0.0, parcel_pose=np.array([0, 0, 0, 2.0, 0, 0, 0]))
    with pytest.raises(EvaluationError, match=r"field 'parcel_quaternion': expected unit quaternions"):
        log.trim()


def test_metadata_rejects_unknown_skill_roles_and_unordered_obstacle_events():
    with pytest.raises(EvaluationError, match=r"field 'skills': expected roles among"):
        _meta(skills={"grasping": "g"})
    ev = [ObstacleEvent(1.0, 0, "appear", "sphere", 0.05, (0, 0, 0)), ObstacleEvent(0.5, 0, "vanish", "sphere", 0.05, (0, 0, 0))]
    with pytest.raises(EvaluationError, match=r"field 'obstacle_events': expected events in time order"):
        _meta(obstacle_events=ev)
    with pytest.raises(EvaluationError, match=r"field 'size': expected 3 positive half extents"):
        ObstacleEvent(0.0, 0, "appear", "box", 0.05, (0, 0, 0))


def test_phase_mask_selects_the_synthetic_transport_ticks():
    log = make_log()
    transport = log.phase_mask("transport")
    assert transport.sum() == round(PHASE_DURATIONS[2] / DT)
    assert PHASES[log.phase[np.argmax(transport)]] == "transport"


def test_vectorised_and_scalar_matrix_to_quaternion_agree_on_random_rotations():
    from scipy.spatial.transform import Rotation

    from qpdual.evaluation.log import quaternions_from_matrices

    R = Rotation.random(200, random_state=4).as_matrix()
    bulk = quaternions_from_matrices(R)
    for k in range(200):
        np.testing.assert_allclose(bulk[k], quaternion_from_matrix(R[k]), atol=1e-12)
    xyzw = Rotation.from_matrix(R).as_quat()
    assert np.max(quaternion_angle(bulk, np.column_stack([xyzw[:, 3], xyzw[:, :3]]))) < 1e-7


def test_matrix_poses_recorded_across_a_growth_come_out_as_quaternions():
    from scipy.spatial.transform import Rotation

    R = Rotation.random(7, random_state=9).as_matrix()
    log = RunLog(_meta(), capacity=2)
    for k in range(7):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R[k], [k, 0.0, 0.0]
        _tick(log, float(k), hand_poses=(T, np.concatenate([[0.0, k, 0.0], [1.0, 0.0, 0.0, 0.0]])))
    np.testing.assert_allclose(log.hand_position[:, 0, 0], np.arange(7.0))
    np.testing.assert_allclose(log.hand_position[:, 1, 1], np.arange(7.0))
    for k in range(7):
        np.testing.assert_allclose(log.hand_quaternion[k, 0], quaternion_from_matrix(R[k]), atol=1e-12)
    np.testing.assert_array_equal(log.hand_quaternion[:, 1], np.tile([1.0, 0.0, 0.0, 0.0], (7, 1)))
