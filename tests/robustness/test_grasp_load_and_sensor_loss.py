"""Issue 10, items 1-2, closed loop (real MuJoCo, Pinocchio + DAQP): the squeeze follows the
parcel's load and friction, and force-sensor loss never drops the parcel. Each case failed on
the code before (noted per test: a slip stop or a drop) and is placed now.

Scenes are the bundled tasks with the parcel changed by ``dataclasses.replace``; widths and
masses outside the default campaign ranges (0.22-0.26 m, 0.15-0.45 kg) on purpose.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from qpdual.evaluation import compute_metrics
from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.outcome import RunRefused
from qpdual.sim.runner import load_skills
from qpdual.sim.sensing import FaultyForceSensor, ForceFault
from qpdual.sim.tasks import load_task

#: Phase starts of pick_and_place (s): grasp 1.0, transport 1.5, place 4.0, release 4.5.
GRASP, TRANSPORT, RELEASE_END = 1.0, 1.5, 5.0


def scene(name: str = "pick_and_place", *, mass=None, friction=None, width=None):
    task = load_task(name)
    p = task.parcel
    changes = {}
    if mass is not None:
        changes["mass"] = mass
    if friction is not None:
        changes["friction"] = friction
    if width is not None:
        changes["size"] = (p.size[0], width, p.size[2])
    return dataclasses.replace(task, parcel=dataclasses.replace(p, **changes))


def run(library, task, *, prepare=None, **options):
    loop = ClosedLoop(task, load_skills(task, library), RunOptions(**options))
    if prepare is not None:
        prepare(loop)
    result = loop.run()
    assert np.all(np.isfinite(result.log.q))
    return loop, result, compute_metrics(result.log)


def assert_placed(result, metrics, *, slip: float = 0.005) -> None:
    log = result.log
    assert log.metadata.extra["safe_stop"] is None, log.metadata.extra["safe_stop"]
    assert metrics.success, metrics["goal_position_error"].value
    assert metrics["goal_position_error"].value <= 0.01
    assert not log.dropped.any()
    assert np.nanmax(log.slip) <= slip


# ---------------------------------------------------------------------------- load
@pytest.mark.parametrize("friction", [0.8, 1.2])
def test_a_0_8_kg_parcel_is_held_by_a_raised_squeeze_and_placed(library, friction):
    """Was: a slip stop at t = 1.8 s (F_d = 8 N; the grasp 3 cm off the parcel's centre makes
    the torsional friction the limit). The squeeze is raised above F_d, bounded by 40 N, and
    the force band follows the commanded squeeze."""
    loop, result, metrics = run(library, scene(mass=0.8, friction=friction))
    assert_placed(result, metrics)
    extra = result.log.metadata.extra
    F_d = extra["nominal_force"]
    assert F_d == pytest.approx(result.log.metadata.desired_force)
    need = loop.grasp_regulator.grip.required_force(0.8 * (9.81 + 1.5))
    assert need > 1.35 * F_d
    assert need - 1e-9 <= extra["commanded_force_max"] <= 40.0
    # the band the metrics judge is the commanded one, per tick: a raised squeeze is in band
    transport = result.log.phase_mask("transport")
    band = result.log.force_band[transport]
    assert band[:, 0].max() >= 0.5 * need - 1e-9 and band[:, 0].min() >= 0.5 * F_d - 1e-9
    assert metrics["force_in_band_fraction"].value >= 0.99
    # the palms really press harder: mean transport force above F_d, near the command
    mean_force = np.nanmean(result.log.contact_force[transport])
    assert mean_force > 1.3 * F_d


def test_a_light_parcel_keeps_the_demonstrated_squeeze(library):
    _, result, metrics = run(library, scene(mass=0.05, friction=0.4))
    assert_placed(result, metrics)
    extra = result.log.metadata.extra
    assert extra["commanded_force_max"] <= extra["nominal_force"] * 1.05


def test_a_slippery_0_8_kg_parcel_at_friction_0_4_is_placed_on_pick_and_raise(library):
    """Was: a slip stop. Needs about 23 N per palm (declared friction 0.4)."""
    _, result, metrics = run(library, scene("pick_and_raise", mass=0.8, friction=0.4))
    assert_placed(result, metrics)
    assert result.log.metadata.extra["commanded_force_max"] > 20.0


def overestimate_friction(loop, *, slip_deadband=None):
    """The grip model believes friction 2.0 while the parcel's is lower (a wrong declaration)."""
    reg = loop.grasp_regulator
    reg.grip = dataclasses.replace(reg.grip, friction=2.0)
    reg.commanded_force = reg.nominal_force
    if slip_deadband is not None:
        reg.slip_deadband = slip_deadband


def test_slip_raises_the_squeeze_before_a_safe_stop_when_the_friction_was_overestimated(library):
    """A 0.8 kg parcel at friction 0.4 declared as 2.0: without the slip reaction it slips
    10 mm and stops; with it, the squeeze rises as soon as the pads slide and it is placed."""
    task = scene(mass=0.8, friction=0.4)
    _, blind, _ = run(library, task, prepare=lambda loop: overestimate_friction(loop, slip_deadband=1.0))
    assert blind.log.metadata.extra["safe_stop"]["reason"] == "slip"
    loop, result, metrics = run(library, task, prepare=overestimate_friction)
    assert_placed(result, metrics, slip=0.0095)
    believed = loop.grasp_regulator.grip.required_force(loop.grasp_regulator.grip.declared_load)
    assert result.log.metadata.extra["commanded_force_max"] > 2.0 * believed  # raised by the slip


def test_a_load_no_allowed_squeeze_holds_is_refused_before_the_robot_moves(library):
    task = scene(mass=1.5, friction=0.2)
    with pytest.raises(RunRefused) as err:
        ClosedLoop(task, load_skills(task, library), RunOptions())
    e = err.value
    assert (e.field, e.reason) == ("parcel.mass", "grasp_too_weak")
    assert str(task.source) in str(e)
    # 1.5 kg (g + 1.5 m/s^2) / 2 * sqrt(1/0.2^2 + (0.03/0.03)^2) * 2, against 40 N
    need = 1.5 * (9.81 + 1.5) / 2 * math.sqrt(25.0 + 1.0) * 2.0
    assert f"needs {need:.1f} N" in str(e) and "may press 40.0 N" in str(e)


# ---------------------------------------------------------------------------- sensor loss
@pytest.mark.parametrize("width", [0.18, 0.22, 0.28])
def test_distance_grasping_without_force_sensing_holds_narrow_and_wide_parcels(library, width):
    """Was (0.22, 0.28 m): a slip stop, the learned D_d (0.118 m, for a 0.24 m parcel) opens
    the hands on a narrower parcel and never presses a wider one. D_d now comes from the
    declared width and the squeeze's stiffness."""
    loop, result, metrics = run(library, scene(width=width), force_sensing=False)
    assert_placed(result, metrics)
    desired = loop.grasp_regulator.desired_distance()
    assert width / 2 - 0.003 < desired < width / 2
    assert np.nanmean(result.log.contact_force[result.log.phase_mask("transport")]) > 3.0


@pytest.mark.parametrize("width", [0.22, 0.26])
def test_a_force_sensor_dead_from_grasp_to_release_falls_back_without_dropping(library, width):
    window = ForceFault(dropout_windows=((GRASP, RELEASE_END),))
    loop, result, metrics = run(library, scene(width=width), force_fault=window)
    assert_placed(result, metrics)
    held = result.log.phase_mask("grasp", "transport", "place")
    assert result.log.metadata.extra["force_fallback_ticks"] == held.sum()
    assert not loop.grasp_regulator.distance_measured


def test_both_readings_lost_for_half_a_second_mid_transport_on_a_narrow_parcel(library):
    """Was: dropped (0.22 m). D_d is the contact distance measured when the squeeze reached F_d."""
    fault = ForceFault(dropout_windows=((2.0, 2.5),))
    loop, result, metrics = run(library, scene(width=0.22), force_fault=fault)
    assert_placed(result, metrics)
    reg = loop.grasp_regulator
    assert reg.distance_measured
    assert 0.11 - 0.003 < reg.distance_at_nominal < 0.11
    t = result.log.t
    assert result.log.metadata.extra["force_fallback_ticks"] == np.sum((t >= 2.0) & (t <= 2.5))
    # no jump: the palm force stays within the band through the loss and the return
    transport = result.log.phase_mask("transport")
    assert compute_metrics(result.log)["force_in_band_fraction"].value >= 0.99
    assert np.all(result.log.contact_force[transport] > 0.5 * result.log.metadata.desired_force)


def test_30_percent_dropout_on_a_narrow_parcel_is_placed(library):
    """Was: a slip stop (every tick with one palm lost ran the fallback on the learned D_d)."""
    fault = ForceFault(dropout_probability=0.3, seed=1)
    _, result, metrics = run(library, scene(width=0.22), force_fault=fault)
    assert_placed(result, metrics)


class DeadLeftPalm(FaultyForceSensor):
    """The left palm's sensor reads nothing (NaN) from ``start`` on."""

    def __init__(self, sensor, start: float) -> None:
        super().__init__(sensor, ForceFault())
        self.start = start

    def read(self, time=None, out=None):
        out = super().read(time, out)
        if time is not None and time >= self.start:
            out[0] = math.nan
        return out


def test_one_palm_dead_the_other_regulates_the_squeeze(library):
    """Was: every tick on the fallback. The right palm's force alone keeps the squeeze in band."""
    def kill_left(loop):
        loop.faulty = DeadLeftPalm(loop.force_sensor, GRASP)

    _, result, metrics = run(library, scene(width=0.22), prepare=kill_left)
    assert_placed(result, metrics)
    extra = result.log.metadata.extra
    held = result.log.phase_mask("grasp", "transport", "place")
    assert extra["force_fallback_ticks"] == 0
    assert extra["force_single_palm_ticks"] == held.sum()
    assert metrics["force_in_band_fraction"].value >= 0.99
