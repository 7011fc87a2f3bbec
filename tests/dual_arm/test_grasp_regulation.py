"""The load-aware squeeze law and the sensor-loss handling of qpdual.dual_arm.grasp_regulation
(pure Python, no MuJoCo): each test name states the behaviour it proves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpdual.dual_arm.grasp_regulation import (
    FORCE_LEFT_KEY,
    FORCE_RIGHT_KEY,
    FORCES_TIME_KEY,
    LOAD_KEY,
    SLIP_KEY,
    ForceReadingCheck,
    GripModel,
    LoadAwareGrasp,
    commanded_force,
    holdable_load,
    required_normal_force,
    slip_factor,
)
from qpdual.dual_arm.rollout import DISTANCE_KEY, FORCE_KEY, force_closing_speed
from qpdual.skills.grasp_maintenance import DistanceGraspSkill, ForceGraspSkill

DT = 0.01
FORCE = ForceGraspSkill(K=0.003, F_d=8.0)
DISTANCE = DistanceGraspSkill(K=5.0, D_d=0.118)  # learned for a 0.24 m parcel


def grip(**kw) -> GripModel:
    base = dict(friction=1.0, torsional_friction=0.03, lever=0.03, max_force=40.0, stiffness=6000.0)
    return GripModel(**{**base, **kw})


# ---------------------------------------------------------------------------- the law
def test_required_force_is_the_elliptic_cone_bound_times_the_safety_factor():
    # 0.8 kg, mu = 1, lever = mu_t: each palm carries L/2 and L*l/2, sqrt(1 + 1) of it
    load = 0.8 * 9.81
    need = required_normal_force(load, 1.0, 0.03, 0.03, safety_factor=2.0)
    assert need == pytest.approx(2.0 * load / 2 * math.sqrt(2.0), rel=1e-12)
    # the force found holds exactly at the cone's edge without the safety factor
    f = need / 2.0
    assert math.hypot((load / 2) / 1.0, (load / 2 * 0.03) / 0.03) == pytest.approx(f, rel=1e-12)
    # no lever: plain Coulomb, 2 mu F = s L
    assert required_normal_force(load, 0.5, 0.03, 0.0, 1.0) == pytest.approx(load, rel=1e-12)


def test_required_force_grows_as_friction_falls_and_refuses_non_physical_inputs():
    forces = [required_normal_force(7.85, mu, 0.03, 0.03) for mu in (1.2, 0.8, 0.4, 0.2)]
    assert forces == sorted(forces)
    assert forces[-1] / forces[0] > 3.0
    for bad in ((7.85, 0.0, 0.03, 0.03), (7.85, 1.0, 0.0, 0.03), (7.85, 1.0, 0.03, -0.01)):
        with pytest.raises(ValueError, match="friction"):
            required_normal_force(*bad)


def test_holdable_load_inverts_the_required_force():
    load = holdable_load(40.0, 0.6, 0.03, 0.03)
    assert required_normal_force(load, 0.6, 0.03, 0.03) == pytest.approx(40.0, rel=1e-12)


def test_commanded_force_is_the_nominal_squeeze_until_the_load_needs_more_and_never_above_the_bound():
    g = grip()
    assert commanded_force(8.0, 0.3 * 9.81, g) == 8.0  # light parcel: F_d from the demonstration
    heavy = commanded_force(8.0, 0.8 * 9.81, g)
    assert heavy == pytest.approx(g.required_force(0.8 * 9.81)) and heavy > 8.0
    assert commanded_force(8.0, 5.0 * 9.81, g) == 40.0
    assert commanded_force(8.0, 0.3 * 9.81, g, slip=1.5) == pytest.approx(12.0)
    assert commanded_force(8.0, 0.3 * 9.81, g, slip=100.0) == 40.0


def test_slip_factor_is_one_inside_the_deadband_and_grows_linearly_past_it():
    assert slip_factor(0.001, 0.0015, 0.003) == 1.0
    assert slip_factor(0.0045, 0.0015, 0.003) == pytest.approx(2.0)
    assert slip_factor(math.nan, 0.0015, 0.003) == 1.0


def run_speed(grasp: LoadAwareGrasp, frames: list[dict]) -> np.ndarray:
    return np.array([grasp(k * DT, s) for k, s in enumerate(frames)])


def test_squeeze_target_rises_to_the_declared_load_at_start_and_follows_a_measured_load_at_a_bounded_rate():
    g = grip(declared_load=0.3 * 9.81)
    grasp = LoadAwareGrasp(FORCE, DISTANCE, g, dt=DT)
    assert grasp.commanded_force == 8.0
    frames = [{FORCE_KEY: 8.0, DISTANCE_KEY: 0.118, LOAD_KEY: 0.8 * 9.81}] * 100
    forces = []
    for k, s in enumerate(frames):
        grasp(k * DT, s)
        forces.append(grasp.commanded_force)
    steps = np.diff(forces)
    assert steps.max() <= 40.0 * DT + 1e-12  # the rate bound, N per tick
    assert forces[-1] == pytest.approx(g.required_force(0.8 * 9.81))
    assert grasp.commanded_force_max == forces[-1]


def test_slip_raises_the_squeeze_and_the_raise_is_kept_while_the_slip_stops():
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(declared_load=0.3 * 9.81), dt=DT)
    slip = [0.0] * 10 + [0.006] * 50 + [0.0] * 40  # slid 6 mm, then the monitor reads 0 again
    for k, d in enumerate(slip):
        grasp(k * DT, {FORCE_KEY: 8.0, DISTANCE_KEY: 0.118, SLIP_KEY: d})
    assert grasp.commanded_force == pytest.approx(8.0 * slip_factor(0.006, 0.0015, 0.003))


# ---------------------------------------------------------------------------- detection
@pytest.mark.parametrize("reading, why", [
    (math.nan, "NaN"), (-3.0, "negative"), (500.0, "absurdly large"),
])
def test_an_implausible_reading_is_rejected_for_that_palm_only(reading, why):
    check = ForceReadingCheck()
    assert check.update([8.0, 8.0], 0.0) == (True, True)
    assert check.update([reading, 8.1], DT) == (False, True), why


def test_a_jump_no_physics_allows_is_rejected_once_and_the_new_level_is_then_accepted():
    check = ForceReadingCheck(max_jump=25.0)
    check.update([8.0, 8.0], 0.0)
    assert check.update([8.0, 60.0], DT) == (True, False)
    assert check.update([8.0, 60.5], 2 * DT) == (True, True)


def test_a_frozen_reading_and_an_old_time_stamp_count_as_stale():
    check = ForceReadingCheck(stale_ticks=5, stale_after=0.05)
    valid = [check.update([7.3, 8.0 + 0.01 * k], k * DT) for k in range(8)]
    assert [v[0] for v in valid] == [True] * 5 + [False] * 3  # the 6th identical value
    assert all(v[1] for v in valid)
    assert check.update([7.0, 8.0], 1.0, stamp=0.9) == (False, False)
    assert check.update([7.1, 8.1], 1.0, stamp=0.99) == (True, True)
    # zero is what a hand out of contact reads: never stale
    zero = ForceReadingCheck(stale_ticks=5)
    assert all(zero.update([0.0, 0.0], k * DT) == (True, True) for k in range(20))


def test_with_one_palm_lost_the_other_palm_regulates_with_the_learned_palm_difference():
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(), dt=DT)
    for k in range(200):  # both valid, right reads 1 N more than left
        v_both = grasp(k * DT, {FORCE_LEFT_KEY: 7.0, FORCE_RIGHT_KEY: 8.0, DISTANCE_KEY: 0.118})
    v_left_only = grasp(2.0, {FORCE_LEFT_KEY: 7.0, DISTANCE_KEY: 0.118})
    v_right_only = grasp(2.01, {FORCE_RIGHT_KEY: 8.0, DISTANCE_KEY: 0.118})
    assert v_both == pytest.approx(FORCE.K * (8.0 - 7.5))
    assert grasp.alpha == 1.0 and grasp.force_available
    assert v_left_only == pytest.approx(v_both, abs=1e-5)  # 1e-5 m/s: the difference is learned
    assert v_right_only == pytest.approx(v_both, abs=1e-5)


# ---------------------------------------------------------------------------- fallback and blend
def test_distance_fallback_uses_the_distance_at_which_the_squeeze_reached_f_d_not_the_learned_constant():
    """A 0.22 m parcel: contact at 0.110 m, F_d reached at 0.1087 m. The learned D_d (0.118 m)
    would open the hands by 2 K (0.1087 - 0.118) = -93 mm/s; the measured one holds them."""
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(), dt=DT)
    d, frames = 0.111, []
    for k in range(100):  # the squeeze builds: force = k (0.110 - d), clipped at 0
        frames.append({FORCE_KEY: max(0.0, 6000.0 * (0.110 - d)), DISTANCE_KEY: d})
        d -= 0.00003
    run_speed(grasp, frames)
    assert grasp.distance_measured
    assert grasp.distance_at_nominal == pytest.approx(0.110 - 8.0 / 6000.0, abs=1e-4)
    assert grasp.desired_distance() == pytest.approx(0.110 - 8.0 / 6000.0, abs=1e-4)


def test_without_any_force_reading_d_d_comes_from_the_declared_width_and_the_squeeze():
    g = grip(declared_half_width=0.11, declared_load=0.8 * 9.81)
    grasp = LoadAwareGrasp(FORCE, DISTANCE, g, dt=DT, force_sensing=False)
    assert grasp.alpha == 0.0
    v = grasp(0.0, {DISTANCE_KEY: 0.11})
    F_c = grasp.commanded_force
    assert F_c == pytest.approx(g.required_force(0.8 * 9.81))
    expected = 0.11 - 8.0 / 6000.0 - (F_c - 8.0) / 6000.0
    assert grasp.desired_distance() == pytest.approx(expected, abs=1e-12)
    assert v == pytest.approx(2 * 5.0 * (0.11 - expected), rel=1e-9)
    # neither measured nor declared: the learned constant, as before
    bare = LoadAwareGrasp(FORCE, DISTANCE, grip(), dt=DT, force_sensing=False)
    assert bare.desired_distance() == 0.118


def holding_frames(n: int, lost: range, force=8.3, distance=0.1086, noise=1.0) -> list[dict]:
    frames = []
    for k in range(n):
        s = {DISTANCE_KEY: distance + noise * 2e-5 * math.sin(0.3 * k)}
        if k not in lost:
            s[FORCE_LEFT_KEY] = force + noise * 0.3 * math.sin(0.7 * k)
            s[FORCE_RIGHT_KEY] = force - noise * 0.2 * math.sin(0.5 * k)
        frames.append(s)
    return frames


@pytest.mark.parametrize("blend_time, bounded", [(0.2, True), (DT, False)], ids=["blend_0.2s", "no_blend"])
def test_loss_and_return_of_both_readings_change_the_closing_speed_by_a_bounded_amount_per_tick(blend_time, bounded):
    """Both palms lost for 0.5 s while the squeeze is still building (6 N of 8 N: eq:grasp_m
    closes at 6 mm/s, eq:grasp_m_d, on D_d from the declared width, opens at 0.67 mm/s), then
    back: with the 0.2 s blend the closing speed changes by at most 1/20 of that 6.7 mm/s
    difference per tick; switched in one tick it jumps by all of it. Force regulation is fully
    back 0.2 s after the readings return."""
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(declared_half_width=0.11), dt=DT, blend_time=blend_time)
    run_speed(grasp, holding_frames(100, range(0), force=6.0, noise=0.0))
    speeds = run_speed(grasp, holding_frames(120, range(10, 60), force=6.0, noise=0.0))
    change = np.abs(np.diff(speeds))
    assert speeds[0] == pytest.approx(FORCE.K * 2.0)
    assert bool(change.max() <= 6.7e-3 / 20 + 1e-6) == bounded, change.max()
    if not bounded:
        assert change.max() > 6e-3
    assert grasp.alpha == 1.0 and speeds[-1] == pytest.approx(speeds[0])


def test_noisy_readings_lost_and_back_change_the_closing_speed_no_more_than_their_own_noise():
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(declared_half_width=0.11), dt=DT)
    run_speed(grasp, holding_frames(100, range(0)))
    steady = np.abs(np.diff(run_speed(grasp, holding_frames(50, range(0)))))
    change = np.abs(np.diff(run_speed(grasp, holding_frames(120, range(10, 60)))))
    assert change.max() <= 1.1 * steady.max()


def test_the_old_switch_jumps_where_the_blend_does_not():
    """The reference behaviour (force_closing_speed with the learned-D_d fallback) on the same
    0.22 m parcel: the first lost tick jumps by tens of mm/s."""
    old = force_closing_speed(FORCE, fallback=lambda t, s: 2.0 * DISTANCE.velocity(s[DISTANCE_KEY]))
    frames = holding_frames(30, range(10, 30))
    speeds = np.array([old(k * DT, {kk: v for kk, v in s.items()} | (
        {FORCE_KEY: 0.5 * (s[FORCE_LEFT_KEY] + s[FORCE_RIGHT_KEY])} if FORCE_LEFT_KEY in s else {}))
        for k, s in enumerate(frames)])
    assert np.abs(np.diff(speeds)).max() > 0.05


def test_a_stale_time_stamp_hands_over_to_the_fallback():
    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(declared_half_width=0.11), dt=DT)
    for k in range(50):
        grasp(k * DT, {FORCE_KEY: 8.0, FORCES_TIME_KEY: k * DT, DISTANCE_KEY: 0.1087})
    for k in range(50, 80):
        grasp(k * DT, {FORCE_KEY: 8.0, FORCES_TIME_KEY: 0.49, DISTANCE_KEY: 0.1087})
    assert not grasp.force_available and grasp.alpha == 0.0


def test_grip_model_and_regulator_refuse_bad_settings():
    with pytest.raises(ValueError, match="max_force"):
        grip(max_force=0.0)
    with pytest.raises(ValueError, match="needs a force skill"):
        LoadAwareGrasp(None, None, grip(), dt=DT)


def test_the_regulator_drives_the_embedded_controller_without_mujoco_on_per_palm_keys():
    """The embedding API of examples/embed_controller.py with LoadAwareGrasp in place of
    force_closing_speed: per-palm forces, a measured load and a lost right palm go through the
    controller's sensors mapping; the hands close while the force is low and the command is
    finite and continuous."""
    from qpdual.control.config import ControllerConfig
    from qpdual.control.controller import DualArmController, StatusCode
    from qpdual.dual_arm.skill_sources import GraspMaintenance
    from qpdual.control.reachability import grasp_for
    from qpdual.robot import icub

    grasp = LoadAwareGrasp(FORCE, DISTANCE, grip(declared_half_width=0.12), dt=DT)
    centre = np.array([-0.28, -0.07, 0.02])
    controller = DualArmController(grasp=grasp_for(centre, width=0.24), skills=[(GraspMaintenance(grasp), 1.0)],
                                   config=ControllerConfig(dt=DT))
    q, dq = icub.nominal_configuration(), np.zeros(17)
    separation = []
    for k in range(150):
        sensors = {FORCE_LEFT_KEY: 4.0, LOAD_KEY: 3.0, DISTANCE_KEY: 0.12}
        if k < 100:
            sensors[FORCE_RIGHT_KEY] = 4.5
        command, status = controller.step(q, dq, sensors, k * DT)
        assert np.all(np.isfinite(command.position)) and status.code < StatusCode.SKILL_OUTPUT_INVALID
        q, dq = command.position.copy(), command.velocity.copy()
        refs = controller.references
        separation.append(float(np.linalg.norm(refs.right_position - refs.left_position)))
    closing = -np.diff(separation) / DT
    # squeezing on the low force, K (F_d - 4.25 N), before and after the right palm is lost
    assert closing[60:140] == pytest.approx(FORCE.K * (8.0 - 4.25), rel=0.05)
    assert np.abs(np.diff(closing[50:])).max() < 2e-3  # the lost palm changes nothing abruptly
