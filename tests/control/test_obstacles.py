"""Obstacle clearance inside the QP: the distance Jacobian and the velocity damper."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, StatusCode
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER

DT = 1e-3
PARCEL_SIZE = (0.12, 0.24, 0.12)


def all_pairs(backend, q, obstacle):
    """Every (body, ``obstacle``) pair at q, however far (influence and capacity lifted)."""
    model, data, clearance = backend.model, backend.data, backend.clearance
    pin.computeJointJacobians(model, data, q)
    hand = pin.updateFramePlacement(model, data, backend.frame_ids[0]).homogeneous
    saved, clearance.influence, clearance.capacity = (clearance.influence, clearance.capacity), 10.0, 10_000
    try:
        return clearance.pairs_in_range(data, np.asarray([obstacle]), hand)
    finally:
        clearance.influence, clearance.capacity = saved


def pair_distance(backend, q, obstacle, name):
    """Distance (m) of ``obstacle`` to the body ``name`` at q."""
    return next(p[0] for p in all_pairs(backend, q, obstacle) if p[5] == name)


def closest_distance(backend, q, obstacle):
    """Distance (m) of ``obstacle`` to the closest body (every capsule and the parcel) at q:
    one pass over all pairs."""
    pairs = all_pairs(backend, q, obstacle)
    assert {p[5] for p in pairs} == {c[4] for c in backend.clearance.capsules} | {"parcel"}  # every body
    return min(p[0] for p in pairs)


@pytest.mark.parametrize("body_index", [0, 1, 2], ids=["closest", "second", "third"])
def test_distance_jacobian_matches_finite_differences(grasp, grasp_configuration, body_index):
    backend = PinocchioQPBackend(ControllerConfig(obstacle_influence_distance=0.3),
                                 grasp_axis=np.array([0.0, 0.0, -1.0]))
    backend.clearance.set_parcel(PARCEL_SIZE, np.linalg.inv(grasp.left_in_object))
    rng = np.random.default_rng(5 + body_index)
    model, data = backend.model, backend.data
    for trial in range(6):
        q = grasp_configuration + rng.normal(scale=0.05, size=17)
        pin.computeJointJacobians(model, data, q)
        hand = pin.updateFramePlacement(model, data, backend.frame_ids[0]).homogeneous
        # an obstacle a few cm outside the left palm (near the forearm, the palm or the
        # parcel's left end), or above the parcel
        offset = [0.0, -0.08, 0.0] if trial % 2 else [0.0, 0.1, 0.12]
        anchor = hand[:3, 3] + offset + rng.normal(scale=0.02, size=3)
        obstacle = np.r_[anchor, 0.03]
        d, row, name = backend.clearance.distance_jacobian(model, data, obstacle, hand, body_index)
        step = 1e-6
        numeric = np.array([
            (pair_distance(backend, q + step * e, obstacle, name)
             - pair_distance(backend, q - step * e, obstacle, name)) / (2 * step)
            for e in np.eye(17)])
        np.testing.assert_allclose(row, numeric, atol=1e-6), name
        assert d == pytest.approx(pair_distance(backend, q, obstacle, name), abs=1e-12)


def run(grasp, q0, obstacle, clearance_on, ticks=2000):
    carry = MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + np.array([0.0, 0.12, 0.04]), 1.5)
    controller = DualArmController(grasp=grasp, skills=[(carry, 1.0)],
                                   config=ControllerConfig(dt=DT, obstacle_clearance=clearance_on))
    controller.set_parcel(PARCEL_SIZE)
    probe = PinocchioQPBackend(ControllerConfig(), grasp_axis=np.array([0.0, 0.0, -1.0]))
    probe.clearance.set_parcel(PARCEL_SIZE, np.linalg.inv(grasp.left_in_object))
    q, dq = q0.copy(), np.zeros(17)
    sensors = {"obstacles": np.array([obstacle, [np.nan] * 4])}  # one empty slot
    closest = np.inf
    codes = set()
    for k in range(ticks):
        command, status = controller.step(q, dq, sensors, k * DT)
        assert np.all(np.isfinite(command.velocity))
        codes.add(status.code)
        q, dq = command.position, command.velocity
        closest = min(closest, closest_distance(probe, q, obstacle)) \
            if k % 10 == 0 or closest < 0.05 else closest
    return closest, codes


def test_obstacle_on_the_path_of_the_parcel_is_never_penetrated(grasp, grasp_configuration):
    backend = PinocchioQPBackend(ControllerConfig(), grasp_axis=np.array([0.0, 0.0, -1.0]))
    _, TR = backend.hand_poses(grasp_configuration)
    # 8 cm beside the right hand, on the carried parcel's path (it moves 12 cm along +y)
    obstacle = np.r_[TR.translation + [0.0, 0.08, 0.04], 0.03]
    safety = ControllerConfig().obstacle_safety_distance
    without, _ = run(grasp, grasp_configuration, obstacle, clearance_on=False)
    assert without < 0.0  # without the constraint the hand or the parcel goes through it
    with_clearance, codes = run(grasp, grasp_configuration, obstacle, clearance_on=True)
    assert with_clearance >= safety - 1e-4, with_clearance
    assert StatusCode.SAFE_STOP not in codes


def test_obstacle_sensor_format_is_validated(grasp, grasp_configuration):
    controller = DualArmController(grasp=grasp)
    for bad, message in ((np.zeros((2, 3)), r"shape \(m, 4\)"),
                         (np.array([[0.0, np.nan, 0.0, 0.1]]), "partly NaN"),
                         (np.array([[0.0, 0.0, 0.0, -0.1]]), "negative radius")):
        with pytest.raises(ValueError, match=message):
            controller.step(grasp_configuration, np.zeros(17), {"obstacles": bad}, 0.0)
    with pytest.raises(ValueError, match=r"sensors\['force'\]"):
        controller.step(grasp_configuration, np.zeros(17), {"force": np.nan}, 0.0)
    # all-NaN rows and no rows mean no obstacle
    command, status = controller.step(grasp_configuration, np.zeros(17),
                                      {"obstacles": np.full((3, 4), np.nan)}, 0.0)
    assert status.ok and controller.backend.clearance.rows_used == 0


def test_an_obstacle_coming_at_a_body_raises_the_bound_by_its_approach_speed_and_one_leaving_does_not(
        grasp, grasp_configuration):
    """Rows ``[x, y, z, r, vx, vy, vz]``: the damper bounds the *relative* speed, so the body
    must give way at the obstacle's approach speed along the pair normal; an obstacle moving
    away leaves the bound of a still one (never loosened)."""
    backend = PinocchioQPBackend(ControllerConfig(obstacle_influence_distance=0.1, max_obstacle_rows=1),
                                 grasp_axis=np.array([0.0, 0.0, -1.0]))
    model, data, clearance = backend.model, backend.data, backend.clearance
    q = grasp_configuration
    pin.computeJointJacobians(model, data, q)
    hand = pin.updateFramePlacement(model, data, backend.frame_ids[0]).homogeneous
    obstacle = np.array([*(hand[:3, 3] + [0.0, 0.0, 0.09]), 0.02])  # above the left hand
    dt = 0.01

    def bound(row):
        count = clearance.fill(model, data, np.asarray([row]), hand, dt, backend._obstacle_rows,
                               backend._obstacle_lower, backend._obstacle_upper, backend.active, q=q)
        assert count == 1
        return float(backend._obstacle_lower[0])

    still = bound(obstacle)
    d, gradient, _ = clearance.distance_jacobian(model, data, obstacle, hand)
    # the pair normal from the obstacle to the body: d grows along it
    eps = 1e-6
    pair_point_moved = obstacle.copy()
    pair_point_moved[:3] += eps * np.array([0.0, 0.0, 1.0])
    d_up, _, _ = clearance.distance_jacobian(model, data, pair_point_moved, hand)
    n_z = -(d_up - d) / eps  # moving the obstacle by +z changes d by -n_z
    speed = 0.04
    coming = bound(np.r_[obstacle, 0.0, 0.0, speed * np.sign(n_z)])  # along n: toward the hand (down)
    leaving = bound(np.r_[obstacle, 0.0, 0.0, -speed * np.sign(n_z)])
    assert coming == pytest.approx(still + speed * abs(n_z), abs=1e-7)  # n_z by finite differences
    assert abs(n_z) > 0.5  # the normal is mostly vertical here: a real test of the term
    assert leaving == pytest.approx(still, abs=1e-12)
