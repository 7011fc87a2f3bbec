r"""Load-aware, sensor-loss-tolerant grasp maintenance: eq:grasp_m with a squeeze that follows
the load, and eq:grasp_m_d as a fallback whose :math:`D_d` is measured, blended without a jump.

**Load-aware squeeze.** ``eq:grasp_m`` regulates the palms' normal force :math:`F_r` to the
demonstrated :math:`F_d`. This module keeps that law, :math:`v = K(F_c - F_r)`, and only
replaces the set-point :math:`F_d` by the *commanded* squeeze :math:`F_c \ge F_d`. Each palm
carries half the tangential load :math:`L` [N] (the parcel's weight plus its inertia, i.e.
the palms' total force on the parcel across the grasp axis) and half the moment
:math:`L\,\ell` about the grasp axis (the grasp holds the parcel a lever :math:`\ell` [m]
off its centre of mass). With the elliptic friction cone of the contact (sliding
coefficient :math:`\mu`, torsional coefficient :math:`\mu_t` [m]), no slip needs
:math:`(f_t/\mu)^2 + (\tau/\mu_t)^2 \le f_n^2`, hence per palm, with a safety factor
:math:`s`:

.. math::

    F_{req} = s\,\frac{L}{2}\sqrt{\frac{1}{\mu^2} + \frac{\ell^2}{\mu_t^2}}, \qquad
    F_c = \min\!\big(F_{max},\ \max(F_d,\ F_{req})\big)\,\cdot\,\sigma_{slip}

(:func:`required_normal_force`). :math:`L = \max(L_{declared}, L_{measured})`: the declared
load (a parcel mass :math:`m`: :math:`m (g + a_{max})`) and the measured one
(``sensors[LOAD_KEY]``, which includes the transport's accelerations). :math:`s = 2` is the
inverse of the force band's lower factor (0.5, :data:`qpdual.evaluation.log.FORCE_BAND_FACTORS`):
a force that stays in its band still holds the load. Slip (``sensors[SLIP_KEY]``: the
parcel's largest drift in the palms since the grasp) raises the squeeze before any safe stop:
:math:`\sigma_{slip} = 1 + \max(0, \delta - \delta_0)/\delta_s`, ratcheted (it never falls
while the parcel is held), and the product is again bounded by :math:`F_{max}`, the largest
squeeze the arms may press (a robot property: the caller passes it). :math:`F_c` moves
toward its target at most ``force_rate`` N/s (``slip_force_rate`` once slip is seen), so the
closing speed changes by at most :math:`K` times that per second.

**Sensor loss.** Each palm's reading (``sensors[FORCE_LEFT_KEY]``, ``sensors[FORCE_RIGHT_KEY]``, N) is checked every
tick (:class:`ForceReadingCheck`): missing (or NaN), negative beyond ``negative_tolerance``,
above ``max_plausible``, a jump of more than ``max_jump`` since the previous reading, or
stale (its time stamp ``sensors[FORCES_TIME_KEY]`` older than ``stale_after``, or, when
``stale_ticks`` is set, the same non-zero value repeated that many times: a frozen sensor;
a real or simulated contact force never repeats bit for bit while the arms move). With one palm lost, the
other one gives :math:`F_r` (corrected by the palms' mean difference while both were
valid). With both lost, ``eq:grasp_m_d`` takes over, :math:`v = 2K_D(D_r - D_d)`, with

.. math:: D_d = D_{F_d} - (F_c - F_d)/k

where :math:`D_{F_d}` is the contact distance at which the squeeze reached :math:`F_d`
(captured at grasp time, then tracked while the force is sensed: :math:`D_r - (F_d - F_r)/k`
low-passed), and :math:`k` [N/m] the grasp's stiffness per palm (the servo compression per
unit force; the caller passes it). Without any force reading, :math:`D_{F_d}` comes from the
declared parcel half width :math:`w/2 - F_d/k`; only when neither is known does the learned
constant :math:`D_d` of the distance skill stand. The speed is the blend
:math:`v = \alpha\,v_F + (1-\alpha)\,v_D`, with :math:`\alpha` moving toward 1 (force
sensed) or 0 (lost) by at most ``dt / blend_time`` per tick; while :math:`\alpha > 0` with
the force lost, :math:`v_F` holds its last value. So a loss or a return of the readings
changes the closing speed by a bounded amount per tick.

Sensor keys (all optional; the controller runs on whatever is given):

- :data:`FORCE_LEFT_KEY` ``"grasp_force_left"``, :data:`FORCE_RIGHT_KEY`
  ``"grasp_force_right"``: each palm's normal force [N]; absent = lost (the controller
  refuses NaN sensors). With neither given, :data:`qpdual.dual_arm.rollout.FORCE_KEY` (the
  mean, as ``force_closing_speed`` reads it) stands for both palms.
- :data:`FORCES_TIME_KEY` ``"grasp_forces_time"``: time stamp [s] of those readings.
- :data:`LOAD_KEY` ``"grasp_load"``: tangential load the palms carry [N]; absent = not sensed.
- :data:`SLIP_KEY` ``"grasp_slip"``: largest parcel drift in the palms since the grasp [m].
- :data:`qpdual.dual_arm.rollout.DISTANCE_KEY`: :math:`D_r` [m], as for ``eq:grasp_m_d``.

Everything here runs without MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from qpdual.dual_arm.rollout import DISTANCE_KEY, FORCE_KEY

#: Sensor keys read by :class:`LoadAwareGrasp` (module doc).
FORCE_LEFT_KEY = "grasp_force_left"
FORCE_RIGHT_KEY = "grasp_force_right"
FORCES_TIME_KEY = "grasp_forces_time"
LOAD_KEY = "grasp_load"
SLIP_KEY = "grasp_slip"

GRAVITY = 9.81  # m/s^2


def required_normal_force(load: float, friction: float, torsional_friction: float, lever: float,
                          safety_factor: float = 2.0) -> float:
    r"""Normal force [N] each of the two palms needs to carry ``load`` [N] (module doc):
    :math:`s\,\tfrac{L}{2}\sqrt{1/\mu^2 + \ell^2/\mu_t^2}`; ``friction`` :math:`\mu` (-),
    ``torsional_friction`` :math:`\mu_t` [m], ``lever`` :math:`\ell` [m]."""
    if not (friction > 0 and torsional_friction > 0 and lever >= 0 and safety_factor > 0):
        raise ValueError(f"friction > 0, torsional_friction > 0 m, lever >= 0 m, safety_factor > 0 expected; got "
                         f"{friction}, {torsional_friction}, {lever}, {safety_factor}")
    load = max(0.0, float(load))
    return safety_factor * 0.5 * load * math.sqrt(1.0 / friction ** 2 + (lever / torsional_friction) ** 2)


def holdable_load(max_force: float, friction: float, torsional_friction: float, lever: float,
                  safety_factor: float = 2.0) -> float:
    """The largest load [N] :func:`required_normal_force` lets two palms carry at ``max_force`` [N]."""
    return max_force / required_normal_force(1.0, friction, torsional_friction, lever, safety_factor)


def slip_factor(drift: float, deadband: float, scale: float) -> float:
    r""":math:`\sigma_{slip} = 1 + \max(0, \delta - \delta_0)/\delta_s` for a drift :math:`\delta` [m]."""
    if not math.isfinite(drift):
        return 1.0
    return 1.0 + max(0.0, drift - deadband) / scale


def commanded_force(nominal: float, load: float, grip: "GripModel", slip: float = 1.0) -> float:
    """The squeeze target [N]: ``max(F_d, F_req(load))`` times the slip factor, at most ``grip.max_force``."""
    need = required_normal_force(load, grip.friction, grip.torsional_friction, grip.lever, grip.safety_factor)
    return min(grip.max_force, max(nominal, need) * slip)


@dataclass(frozen=True)
class GripModel:
    """What the squeeze law knows of the grip (module doc). ``friction`` (-) and
    ``torsional_friction`` (m): the pad-parcel contact (declared, or a conservative guess);
    ``lever`` (m): centre of mass off the grasp axis; ``max_force`` (N): the largest squeeze
    per palm the arms may press; ``stiffness`` (N/m): squeeze force per metre of commanded
    compression per palm; ``declared_load`` (N) or ``None``; ``declared_half_width`` (m) or
    ``None``: half the parcel's width along the grasp axis."""

    friction: float
    torsional_friction: float
    lever: float
    max_force: float
    stiffness: float
    safety_factor: float = 2.0
    declared_load: float | None = None
    declared_half_width: float | None = None

    def __post_init__(self) -> None:
        required_normal_force(1.0, self.friction, self.torsional_friction, self.lever, self.safety_factor)
        if not (self.max_force > 0 and self.stiffness > 0):
            raise ValueError(f"max_force > 0 N and stiffness > 0 N/m expected; got {self.max_force}, {self.stiffness}")

    def required_force(self, load: float) -> float:
        return required_normal_force(load, self.friction, self.torsional_friction, self.lever, self.safety_factor)


class ForceReadingCheck:
    """Per-palm validity of the force readings (module doc). :meth:`update` returns the
    validity of ``[left, right]`` for this tick and remembers what it needs for the next."""

    def __init__(self, *, negative_tolerance: float = 0.5, max_plausible: float = 200.0, max_jump: float = 25.0,
                 stale_after: float = 0.05, stale_ticks: int | None = None) -> None:
        self.negative_tolerance = float(negative_tolerance)
        self.max_plausible = float(max_plausible)
        self.max_jump = float(max_jump)
        self.stale_after = float(stale_after)
        self.stale_ticks = None if stale_ticks is None else int(stale_ticks)
        self._previous = [math.nan, math.nan]
        self._repeats = [0, 0]
        self.valid = [False, False]

    def update(self, forces: Sequence[float], t: float, stamp: float | None = None) -> tuple[bool, bool]:
        stale_stamp = stamp is not None and (not math.isfinite(stamp) or t - stamp > self.stale_after)
        for k in (0, 1):
            f = float(forces[k])
            previous = self._previous[k]
            ok = math.isfinite(f) and -self.negative_tolerance <= f <= self.max_plausible and not stale_stamp
            if ok and math.isfinite(previous) and abs(f - previous) > self.max_jump:
                ok = False
            if math.isfinite(f) and f == previous and f != 0.0:
                self._repeats[k] += 1
                if self.stale_ticks is not None and self._repeats[k] >= self.stale_ticks:
                    ok = False
            else:
                self._repeats[k] = 0
            self._previous[k] = f
            self.valid[k] = ok
        return self.valid[0], self.valid[1]


class LoadAwareGrasp:
    """The closing speed (m/s, > 0 squeezes) of :class:`qpdual.dual_arm.skill_sources.GraspMaintenance`
    from ``eq:grasp_m`` with the load-aware set-point and ``eq:grasp_m_d`` as a blended,
    measured fallback (module doc). Call it as ``closing_speed(t, sensors)``.

    ``force_skill``: ``K`` [m/(s·N)], ``F_d`` [N] (``eq:grasp_m``), or ``None`` (distance
    only; the nominal squeeze is then the load's); ``distance_skill``: ``K`` [1/s], ``D_d`` [m]
    (``eq:grasp_m_d``), or ``None`` (then the hands hold still when no force is sensed);
    ``grip``: :class:`GripModel`; ``dt`` [s]: the control period; ``force_sensing=False``:
    ``eq:grasp_m_d`` only (``F_d`` still sets the nominal squeeze).
    """

    def __init__(self, force_skill: Any | None, distance_skill: Any | None, grip: GripModel, *, dt: float,
                 blend_time: float = 0.2, force_rate: float = 40.0, slip_force_rate: float = 120.0,
                 slip_deadband: float = 0.0015,
                 slip_scale: float = 0.003, track_time: float = 0.5, check: ForceReadingCheck | None = None,
                 force_sensing: bool = True) -> None:
        if force_skill is None and distance_skill is None:
            raise ValueError("LoadAwareGrasp needs a force skill, a distance skill or both")
        if not (dt > 0 and blend_time > 0 and force_rate > 0 and slip_scale > 0 and track_time > 0):
            raise ValueError("dt, blend_time, force_rate, slip_scale and track_time must be > 0")
        self.force_skill, self.distance_skill, self.grip = force_skill, distance_skill, grip
        self.dt = float(dt)
        self.blend_step = self.dt / blend_time
        self.force_step = force_rate * self.dt
        self.slip_force_step = max(force_rate, slip_force_rate) * self.dt
        self.slip_deadband, self.slip_scale = float(slip_deadband), float(slip_scale)
        self.track_gain = min(1.0, self.dt / track_time)
        self.check = check or ForceReadingCheck()
        declared = grip.declared_load or 0.0
        self.nominal_force = float(force_skill.F_d) if force_skill is not None else grip.required_force(declared)
        #: the squeeze commanded now, and the largest so far [N]
        self.commanded_force = min(grip.max_force, max(self.nominal_force, grip.required_force(declared)))
        self.commanded_force_max = self.commanded_force
        #: weight of the force law in the blend (1: eq:grasp_m, 0: eq:grasp_m_d)
        self.use_force = force_sensing and force_skill is not None
        self.alpha = 1.0 if self.use_force else 0.0
        self.force_available = False
        self.lost_ticks = 0  # ticks on which no palm's reading was usable
        #: D_{F_d}: contact distance [m] at which the squeeze is F_d; None until known
        self.distance_at_nominal: float | None = None
        if grip.declared_half_width is not None:
            self.distance_at_nominal = grip.declared_half_width - self.nominal_force / grip.stiffness
        self.distance_measured = False
        self._slip = 1.0
        self._v_force = 0.0
        self._palm_difference: float | None = None  # mean (right - left) while both valid [N]
        self._load_measured = 0.0
        self._forces = [math.nan, math.nan]

    # ---------------------------------------------------------------- parts
    def _read_forces(self, sensors: Mapping[str, Any]) -> list[float]:
        left, right = sensors.get(FORCE_LEFT_KEY), sensors.get(FORCE_RIGHT_KEY)
        if left is not None or right is not None:
            self._forces[0] = math.nan if left is None else float(left)
            self._forces[1] = math.nan if right is None else float(right)
        else:
            mean = sensors.get(FORCE_KEY)
            value = math.nan if mean is None else float(mean)
            self._forces[0] = self._forces[1] = value
        return self._forces

    def _sensed_force(self, forces: list[float], valid: Sequence[bool]) -> float | None:
        """:math:`F_r` [N] from the valid palms, or ``None`` when both are lost."""
        if valid[0] and valid[1]:
            diff = forces[1] - forces[0]
            if self._palm_difference is None:
                self._palm_difference = diff
            self._palm_difference += self.track_gain * (diff - self._palm_difference)
            return 0.5 * (forces[0] + forces[1])
        difference = self._palm_difference or 0.0
        if valid[0]:
            return forces[0] + 0.5 * difference
        if valid[1]:
            return forces[1] - 0.5 * difference
        return None

    def _update_target(self, sensors: Mapping[str, Any]) -> float:
        grip = self.grip
        load = sensors.get(LOAD_KEY)
        if load is not None and math.isfinite(load):
            # peak-hold with a slow decay: the load's dynamic part lasts a fraction of a second
            self._load_measured = max(float(load), self._load_measured * (1.0 - 0.2 * self.track_gain))
        drift = sensors.get(SLIP_KEY)
        if drift is not None:
            self._slip = max(self._slip, slip_factor(float(drift), self.slip_deadband, self.slip_scale))
        load_used = max(grip.declared_load or 0.0, self._load_measured)
        target = commanded_force(self.nominal_force, load_used, grip, self._slip)
        step = self.slip_force_step if self._slip > 1.0 else self.force_step
        self.commanded_force += max(-step, min(step, target - self.commanded_force))
        self.commanded_force_max = max(self.commanded_force_max, self.commanded_force)
        return self.commanded_force

    def desired_distance(self) -> float | None:
        r""":math:`D_d = D_{F_d} - (F_c - F_d)/k` [m] (module doc), or the distance skill's
        learned constant when :math:`D_{F_d}` is unknown, or ``None`` without a distance skill."""
        if self.distance_at_nominal is not None:
            return self.distance_at_nominal - (self.commanded_force - self.nominal_force) / self.grip.stiffness
        return None if self.distance_skill is None else float(self.distance_skill.D_d)

    # ---------------------------------------------------------------- tick
    def __call__(self, t: float, sensors: Mapping[str, Any]) -> float:
        forces = self._read_forces(sensors)
        stamp = sensors.get(FORCES_TIME_KEY)
        valid = self.check.update(forces, t, None if stamp is None else float(stamp))
        force = self._sensed_force(forces, valid) if self.use_force else None
        commanded = self._update_target(sensors)
        distance = sensors.get(DISTANCE_KEY)
        distance = None if distance is None or not math.isfinite(distance) else float(distance)
        self.force_available = force is not None
        if force is not None:
            self.lost_ticks = 0
            assert self.force_skill is not None  # a force is read only with use_force
            self._v_force = self.force_skill.K * (commanded - force)
            if distance is not None and force >= 0.5 * self.nominal_force:
                # D_{F_d} from the contact: captured when the squeeze first reaches F_d, then tracked
                estimate = distance - (self.nominal_force - force) / self.grip.stiffness
                if not self.distance_measured:
                    if force >= self.nominal_force:
                        self.distance_at_nominal, self.distance_measured = estimate, True
                else:
                    assert self.distance_at_nominal is not None  # set when distance_measured
                    self.distance_at_nominal += self.track_gain * (estimate - self.distance_at_nominal)
            self.alpha = min(1.0, self.alpha + self.blend_step)
        else:
            self.lost_ticks += 1
            self.alpha = max(0.0, self.alpha - self.blend_step)
        if self.alpha >= 1.0:
            return self._v_force
        v_distance = 0.0
        desired = self.desired_distance()
        if self.distance_skill is not None and distance is not None and desired is not None:
            v_distance = 2.0 * self.distance_skill.K * (distance - desired)
        return self.alpha * self._v_force + (1.0 - self.alpha) * v_distance
