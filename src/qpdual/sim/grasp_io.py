r"""The simulated iCub's grasp: its grip model and the sensors the grasp skill reads each tick.

:func:`grip_model` describes the grip to :class:`qpdual.dual_arm.grasp_regulation.LoadAwareGrasp`
from the task (parcel mass, friction, width) and the scene (contact settings), with two
properties of the simulated arms, both measured in the iCub scene (``pick_and_place``, 0.3 kg,
force-regulated grasp, steady state over transport):

- :data:`SQUEEZE_STIFFNESS` (N/m per palm): squeeze force per metre of commanded
  compression (the controller's reference half-distance below the parcel's half width):
  8 N at 1.0-1.5 mm, 20 N at 2.8-3.7 mm, 40 N at 5.8-7.4 mm, 80 N at 11-15 mm: about
  6 N/mm, the servos' Cartesian stiffness along the grasp axis.
- :data:`MAX_SQUEEZE` (N per palm): 40 N. The arm actuators' force ranges are not what
  limits the squeeze in this model: the most loaded one (shoulder yaw, 30 N m) reaches 20 %
  of its range at 40 N, 40 % at 80 N and 60 % at 120 N. The bound is set where the squeeze
  takes at most a fifth of any arm actuator's range (the rest is kept for carrying and
  moving the arms) and needs a commanded compression of at most ~7 mm (a hand that loses
  the parcel then closes by at most that before the grasp skill notices).

Friction: the parcel geom has ``priority = 1`` (:class:`qpdual.sim.scene.ContactSpec`), so
MuJoCo takes the parcel's friction vector for every pad-parcel contact, not the maximum of the
two geoms': sliding :math:`\mu` = the task's ``parcel.friction``, torsional :math:`\mu_t` =
``ContactSpec.torsional_friction``. The lever is the grasp's offset from the parcel centre
(the robot description's ``grasp_offset_x``). The declared load is
:math:`m (g + a_{max})` with :data:`TRANSPORT_ACCELERATION` (measured, see there).

:class:`GraspSensing` turns the palms' readings into the controller's ``sensors`` each tick
(keys in :mod:`qpdual.dual_arm.grasp_regulation`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from qpdual.dual_arm.grasp_regulation import (
    FORCE_LEFT_KEY,
    FORCE_RIGHT_KEY,
    GRAVITY,
    LOAD_KEY,
    SLIP_KEY,
    ForceReadingCheck,
    GripModel,
    LoadAwareGrasp,
)
from qpdual.dual_arm.rollout import FORCE_KEY
from qpdual.evaluation.log import FORCE_BAND_FACTORS
from qpdual.sim.outcome import RunRefused

#: Squeeze force per metre of commanded compression per palm (N/m), measured (module doc).
SQUEEZE_STIFFNESS = 6000.0
#: Largest squeeze per palm the arms may press (N), measured (module doc).
MAX_SQUEEZE = 40.0
#: Largest parcel acceleration of the bundled transports (m/s^2): measured peak 1.3 m/s^2
#: (5-tick mean of the parcel's second difference; 1.5 raw) on pick_and_place,
#: pick_and_place_obstacle and pick_and_place_new_goal, 0.7-0.8 on pick_and_raise (0.3-0.8 kg).
TRANSPORT_ACCELERATION = 1.5


def grip_model(task: Any, torsional_friction: float, lever: float) -> GripModel:
    """The grip of ``task``'s parcel in the simulated palms (module doc); ``lever`` (m): the
    hands' offset from the parcel centre (the robot description's ``grasp_offset_x``)."""
    parcel = task.parcel
    return GripModel(
        friction=float(parcel.friction), torsional_friction=float(torsional_friction), lever=lever,
        max_force=MAX_SQUEEZE, stiffness=SQUEEZE_STIFFNESS,
        declared_load=float(parcel.mass) * (GRAVITY + TRANSPORT_ACCELERATION),
        declared_half_width=0.5 * float(parcel.size[1]),
    )


#: Ticks of a bit-identical non-zero palm force after which the reading counts as frozen.
FROZEN_TICKS = 10


def reading_check() -> ForceReadingCheck:
    """The palm-force checks of the simulated sensor: the defaults, and a frozen value counts
    as stale after :data:`FROZEN_TICKS` (MuJoCo's contact force does not repeat bit for bit
    while a parcel is held: not once in runs of the six bundled robot tasks, 0.3-0.8 kg)."""
    return ForceReadingCheck(stale_ticks=FROZEN_TICKS)


def check_grip(task: Any, grip: GripModel) -> None:
    """Refuse a parcel the arms cannot hold with any allowed squeeze (``RunRefused``)."""
    need = grip.required_force(grip.declared_load or 0.0)
    if need > grip.max_force:
        parcel = task.parcel
        raise RunRefused(
            task.source, "parcel.mass", "grasp_too_weak",
            f"a {parcel.mass:g} kg parcel at friction {parcel.friction:g} needs {need:.1f} N of squeeze per palm "
            f"(safety factor {grip.safety_factor:g}), the arms may press {grip.max_force:.1f} N")


class PadSlip:
    r"""How far each palm pad has slid over the parcel's surface since :meth:`capture` (m).

    The pad centre :math:`c_i` in the parcel frame, :math:`{}^{p}c_i = R_p^\top (c_i - p_p)`,
    compared with its value at capture, without the component along the parcel's width axis
    (the squeeze's penetration): :math:`\lVert (I - e_y e_y^\top)({}^{p}c_i(t) - {}^{p}c_i(t_g))\rVert`.
    Unlike :class:`qpdual.sim.sensing.SlipMonitor`'s drift of the parcel centre in the hand
    frame, a hand that turns on its compliant wrist while the pad sticks reads (almost) zero
    here. Measured on pick_and_place (0.3 kg), largest over the run: squeezing at 8 N, centre
    drift 1.05 mm, pad slide 0.27 mm; at 40 N, centre drift 2.9 mm, pad slide 0.36 mm. The
    drift grows with the squeeze itself, so it cannot drive the squeeze up (it did: a
    feedback to 40 N on a parcel that was not sliding).
    """

    def __init__(self, scene: Any) -> None:
        self.data = scene.data
        self.pads = (int(scene.pad_geom["left"]), int(scene.pad_geom["right"]))
        self.parcel_body = int(scene.parcel_body)
        self._at_capture = np.zeros((2, 3))
        self._now = np.zeros((2, 3))
        self.captured = False

    def _pads_in_parcel(self, out: np.ndarray) -> np.ndarray:
        d = self.data
        R = d.xmat[self.parcel_body].reshape(3, 3)
        for k, g in enumerate(self.pads):
            out[k] = R.T @ (d.geom_xpos[g] - d.xpos[self.parcel_body])
        return out

    def capture(self) -> None:
        self._pads_in_parcel(self._at_capture)
        self.captured = True

    def update(self) -> float:
        """The larger slide of the two pads since capture (m)."""
        moved = self._pads_in_parcel(self._now) - self._at_capture
        moved[:, 1] = 0.0  # along the width axis: penetration, not slip
        return float(np.max(np.linalg.norm(moved, axis=1)))


class GraspSensing:
    """Fills the grasp's sensor keys each tick and keeps the grasp's run record.

    ``regulator``: the run's :class:`LoadAwareGrasp`; ``force_sensing``: whether the
    controller gets the palm forces at all; ``scene``: for the pads' slip (:class:`PadSlip`).
    """

    def __init__(self, regulator: LoadAwareGrasp, force_sensing: bool, scene: Any) -> None:
        self.regulator = regulator
        self.force_sensing = force_sensing
        self.pad_slip = PadSlip(scene)
        self._axis = np.zeros(3)
        self._band = [math.nan, math.nan]
        self.fallback_ticks = 0  # holding ticks with no palm's force usable
        self.single_palm_ticks = 0  # holding ticks with one palm's force usable
        self.slip = 0.0

    def fill(self, sensors: dict[str, Any], sensed: np.ndarray, world_forces: np.ndarray | None,
             left: np.ndarray, right: np.ndarray) -> None:
        """``sensed``: (2,) palm normal forces as the sensor reads them (NaN = lost);
        ``world_forces``: (2, 3) forces the palms exert on the parcel (world), or ``None``;
        ``left``, ``right``: hand positions (world, m), for the grasp axis."""
        for key in (FORCE_KEY, FORCE_LEFT_KEY, FORCE_RIGHT_KEY, LOAD_KEY):
            sensors.pop(key, None)  # a lost reading is an absent key (the controller refuses NaN)
        if self.force_sensing:
            # (the forces are not named left/right: those are the hand positions, used below)
            force_left, force_right = float(sensed[0]), float(sensed[1])
            if math.isfinite(force_left):
                sensors[FORCE_LEFT_KEY] = force_left
            if math.isfinite(force_right):
                sensors[FORCE_RIGHT_KEY] = force_right
            finite = math.isfinite(force_left) and math.isfinite(force_right)
            if finite:
                sensors[FORCE_KEY] = 0.5 * (force_left + force_right)
            if world_forces is not None and finite:
                # the load the palms carry: their total force on the parcel across the grasp axis
                np.subtract(right, left, out=self._axis)
                span = float(np.linalg.norm(self._axis))
                if span > 0.0:  # hand positions known (not before the first forward pass)
                    self._axis /= span
                    total = world_forces[0] + world_forces[1]
                    sensors[LOAD_KEY] = float(np.linalg.norm(total - (total @ self._axis) * self._axis))
        sensors[SLIP_KEY] = self.slip

    def note_tick(self, holding: bool) -> None:
        """Count the tick's sensor state (after the controller step)."""
        if holding and self.force_sensing:
            valid = self.regulator.check.valid
            if not self.regulator.force_available:
                self.fallback_ticks += 1
            elif not (valid[0] and valid[1]):
                self.single_palm_ticks += 1

    def note_slip(self, drift: np.ndarray | None) -> None:
        """After the physics of a tick: ``drift`` is the slip monitor's reading (``None`` while
        it does not watch the parcel); the pads' slide (:class:`PadSlip`) since the monitor's
        capture is the controller's ``SLIP_KEY`` on the next tick."""
        if drift is None:
            self.pad_slip.captured = False
            self.slip = 0.0
            return
        if not self.pad_slip.captured:
            self.pad_slip.capture()
        self.slip = self.pad_slip.update()

    def force_band(self) -> list[float]:
        """The tick's force band [N]: :data:`FORCE_BAND_FACTORS` times the commanded squeeze."""
        f = self.regulator.commanded_force
        self._band[0], self._band[1] = FORCE_BAND_FACTORS[0] * f, FORCE_BAND_FACTORS[1] * f
        return self._band

    def record(self, extra: dict[str, Any]) -> None:
        """The grasp's run record in ``log.metadata.extra``."""
        r = self.regulator
        extra["force_fallback_ticks"] = self.fallback_ticks
        extra["force_single_palm_ticks"] = self.single_palm_ticks
        extra["nominal_force"] = r.nominal_force
        extra["commanded_force_max"] = r.commanded_force_max
        extra["grasp_distance_measured"] = r.distance_measured
