"""A synthetic demonstrator: human-like demonstrations, seeded. **All data made here is synthetic.**

No recorded human data comes with the paper, so this module stands in for the
human teacher and for the iCub's proprioception:

- reaching follows a minimum-jerk profile (Flash & Hogan 1985) with a lift through a
  via height, and trial-to-trial variability (duration, goal, lift, a slow wobble);
- an obstacle is passed in the paper's model (``eq:oa_main``, ``eq:oa_original``) with the
  demonstrator's own (γ, β): a *reckless* style (passes close) or a *conservative* one
  (keeps away); the path is the obstacle-free DMP of the reach plus that coupling,
  integrated at 1 kHz and recorded at ``rate_hz``;
- recordings get Gaussian noise (``noise_std`` [m], the iCub's is ~2 mm) and occasional
  outliers (spikes of a few centimetres), like the iCub's proprioception;
- a grasp-hold demonstration records contact force: approach, squeeze up to a holding
  force, hold (with tremor and sensor noise), release.

Every random choice comes from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math

import numpy as np

from qpdual.skills.demonstrations import Demonstration
from qpdual.skills.dmp import DMP
from qpdual.skills.obstacle_avoidance import ObstacleAvoidance

#: The demonstrator's true obstacle-avoidance styles (γ [1/s], β [1/rad]).
STYLES: dict[str, tuple[float, float]] = {
    "reckless": (3000.0, 30.0 / math.pi),
    "conservative": (600.0, 10.0 / math.pi),
}

PICK_START = np.array([0.30, -0.15, 0.05])
PICK_GOAL = np.array([0.30, 0.15, 0.05])
LIFT = np.array([0.0, 0.0, 0.06])

#: The bundled demonstrations are kinesthetic (recorded on the robot), so they live in the
#: iCub's ``root_link`` (x backward, y right, z up) and inside its two-hand reach: a parcel
#: centre 0.28 m in front of the waist, resting at z = -0.03 on a table at z = -0.08.
ICUB_PICK_START = np.array([-0.28, -0.07, -0.03])
ICUB_PICK_GOAL = np.array([-0.28, 0.07, -0.03])
ICUB_LIFT = np.array([0.0, 0.0, 0.05])
ICUB_RAISE_START = np.array([-0.28, 0.0, -0.03])
ICUB_RAISE_GOAL = np.array([-0.26, 0.0, 0.04])
ICUB_RAISE_BULGE = np.array([-0.015, 0.0, 0.0])  # the parcel swings slightly forward
ICUB_DURATION = 2.5
#: The kinesthetic pick-and-place lifts the parcel over the first 30 % of the motion (and
#: sets it down over the last 30 %): it leaves the table before it travels (an arc profile
#: dragged heavy parcels along the table at lift-off, see :func:`reach_path`).
ICUB_LIFT_RISE = 0.3


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile :math:`10s^3 - 15s^4 + 6s^5` for ``s`` in [0, 1]."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def reach_path(t: np.ndarray, start: np.ndarray, goal: np.ndarray, duration: float, lift: np.ndarray | None = None,
               lift_rise: float | None = None) -> np.ndarray:
    """Noise-free reach: minimum-jerk from ``start`` to ``goal`` [m] plus the ``lift`` [m]
    (rest at both ends).

    ``lift_rise`` ``None``: an arc, ``lift * sin²(π·mj)``, which grows as :math:`s^6` at the
    start while the travel grows as :math:`s^3` (the hand slides before it rises). A
    fraction ``lift_rise`` in (0, 0.5]: the lift rises by a minimum-jerk over that fraction
    of the duration, holds, and comes down over the last one, as a person lifts a parcel
    clear of the table before carrying it and sets it down last.
    """
    s = np.asarray(t) / duration
    mj = minimum_jerk(s)
    path = start + mj[:, None] * (goal - start)
    if lift is not None:
        if lift_rise is None:
            height = np.sin(np.pi * mj) ** 2
        else:
            if not 0.0 < lift_rise <= 0.5:
                raise ValueError(f"lift_rise: expected a fraction in (0, 0.5], got {lift_rise!r}")
            height = np.minimum(minimum_jerk(s / lift_rise), minimum_jerk((1.0 - s) / lift_rise))
        path = path + height[:, None] * lift
    return path


class SyntheticDemonstrator:
    """Seeded source of synthetic demonstrations (see module doc)."""

    # -- sensor model ---------------------------------------------------------------------
    def _record(self, y: np.ndarray, noise_std: float, outlier_rate: float, outlier_size: float = 0.03) -> np.ndarray:
        y = y + self.rng.normal(0.0, noise_std, size=y.shape) if noise_std > 0 else y.copy()
        if outlier_rate > 0:
            hits = np.flatnonzero(self.rng.random(y.shape[0]) < outlier_rate)
            hits = hits[(hits > 0) & (hits < y.shape[0] - 1)]  # keep the endpoints clean
            y[hits] += self.rng.normal(0.0, outlier_size, size=(hits.size, y.shape[1]))
        return y

    def __init__(self, seed: int, frame: str = "world") -> None:
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)
        #: Name of the frame the positions are in (``root_link`` for the bundled files).
        self.frame = frame

    def _meta(self, skill: str, **extra: object) -> dict[str, object]:
        meta: dict[str, object] = {"skill": skill, "synthetic": True, "demonstrator_seed": self.seed,
                                   "frame": self.frame}
        meta.update(extra)
        return meta

    # -- demonstrations -------------------------------------------------------------------
    def reach(
        self,
        start: np.ndarray = PICK_START,
        goal: np.ndarray = PICK_GOAL,
        duration: float = 2.0,
        *,
        lift: np.ndarray | None = LIFT,
        lift_rise: float | None = None,
        rate_hz: float = 100.0,
        variability: float = 0.0,
        noise_std: float = 0.0,
        outlier_rate: float = 0.0,
        skill: str = "reach",
    ) -> Demonstration:
        """A reach (pick-and-place when ``lift`` is horizontal travel plus an arc, pick-and-raise when
        start and goal differ in height; ``lift_rise``: see :func:`reach_path`). ``variability``
        (0..1) scales trial-to-trial changes."""
        start = np.asarray(start, dtype=float)
        goal = np.asarray(goal, dtype=float)
        if variability > 0:
            duration *= 1.0 + 0.05 * variability * self.rng.standard_normal()
            goal = goal + 0.005 * variability * self.rng.standard_normal(goal.shape)
            if lift is not None:
                lift = np.asarray(lift) * (1.0 + 0.1 * variability * self.rng.standard_normal())
        t = np.arange(int(round(duration * rate_hz)) + 1) / rate_hz
        y = reach_path(t, start, goal, duration, None if lift is None else np.asarray(lift, dtype=float), lift_rise)
        if variability > 0:
            # A slow wobble that vanishes at both ends (the hand is at rest there).
            freq = 1.0 + self.rng.random()
            env = np.sin(np.pi * minimum_jerk(t / t[-1])) ** 2
            y = y + 0.003 * variability * env[:, None] * np.sin(
                2 * np.pi * freq * t[:, None] / t[-1] + self.rng.random(y.shape[1]) * 6.28)
        y = self._record(y, noise_std, outlier_rate)
        return Demonstration(t=t, position=y, metadata=self._meta(skill, noise_std_m=noise_std),
                             source=f"synthetic:{skill}:seed{self.seed}")

    def pick_and_raise(self, *, duration: float = 2.0, rate_hz: float = 100.0,
                       noise_std: float = 0.0, outlier_rate: float = 0.0,
                       start: np.ndarray | None = None, goal: np.ndarray | None = None,
                       bulge: np.ndarray | None = None) -> Demonstration:
        """Lift a parcel from the table (default: up 0.15 m) with a slight ``bulge`` and a level orientation tilt."""
        start = np.array([0.30, 0.0, 0.02]) if start is None else np.asarray(start, dtype=float)
        goal = np.array([0.25, 0.0, 0.17]) if goal is None else np.asarray(goal, dtype=float)
        bulge = np.array([0.03, 0.0, 0.0]) if bulge is None else np.asarray(bulge, dtype=float)
        demo = self.reach(start, goal, duration, lift=bulge, rate_hz=rate_hz, noise_std=noise_std,
                          outlier_rate=outlier_rate, skill="pick_and_raise")
        # Orientation: tilt about y by up to 20 degrees and back to 10 (minimum jerk).
        from qpdual.skills.quaternion_dmp import rotvec_to_quat

        s = minimum_jerk(demo.t / demo.t[-1])
        angle = np.radians(10.0) * s + np.radians(10.0) * np.sin(np.pi * s) ** 2
        demo.orientation = rotvec_to_quat(angle[:, None] * np.array([0.0, 1.0, 0.0]))
        from qpdual.skills.demonstrations import validate

        validate(demo)
        return demo

    def obstacle_avoidance(
        self,
        style: str,
        obstacle: np.ndarray,
        *,
        start: np.ndarray = PICK_START,
        goal: np.ndarray = PICK_GOAL,
        duration: float = 2.0,
        lift: np.ndarray | None = LIFT,
        lift_rise: float | None = None,
        rate_hz: float = 100.0,
        noise_std: float = 0.0,
        outlier_rate: float = 0.0,
        gamma_beta: tuple[float, float] | None = None,
        settle: float = 2.0,
    ) -> tuple[Demonstration, ObstacleAvoidance, DMP]:
        """A reach that passes ``obstacle`` (n,) or (m, n) in ``style`` ("reckless", "conservative")
        or with explicit ``gamma_beta``. The detour takes longer than the obstacle-free reach of
        ``duration`` [s] (same tempo ``tau``), so the recording lasts ``duration + settle`` [s], until
        the hand is at rest at the goal. Returns (demonstration, the true model, the noise-free
        obstacle-free DMP it was generated from)."""
        gamma, beta = STYLES[style] if gamma_beta is None else gamma_beta
        true = ObstacleAvoidance(gamma, beta)
        reference = self.reference_dmp(start, goal, duration, lift, lift_rise=lift_rise)
        obstacles = np.atleast_2d(np.asarray(obstacle, dtype=float))
        y = self.true_rollout(reference, true, obstacles, duration, rate_hz, total=duration + settle)
        t = np.arange(y.shape[0]) / rate_hz
        y = self._record(y, noise_std, outlier_rate)
        meta = self._meta(f"obstacle_avoidance_{style}", style=style, noise_std_m=noise_std,
                          true_gamma=gamma, true_beta=beta,
                          tau_s=duration, goal=np.asarray(goal, dtype=float).tolist())
        demo = Demonstration(t=t, position=y, obstacles=obstacles, metadata=meta,
                             source=f"synthetic:obstacle_{style}:seed{self.seed}")
        return demo, true, reference

    @staticmethod
    def reference_dmp(start: np.ndarray = PICK_START, goal: np.ndarray = PICK_GOAL, duration: float = 2.0,
                      lift: np.ndarray | None = LIFT, n_basis: int = 50, *,
                      lift_rise: float | None = None) -> DMP:
        """The noise-free obstacle-free DMP of a reach (fitted on a 1 kHz minimum-jerk path, exact
        differences: nothing to smooth, and the bundled files stay reproducible from their seed)."""
        t = np.linspace(0.0, duration, int(duration * 1000) + 1)
        return DMP(len(start), n_basis).fit(
            t, reach_path(t, np.asarray(start, float), np.asarray(goal, float), duration,
                          lift, lift_rise),
            smoothing="none")

    @staticmethod
    def true_rollout(reference: DMP, model: ObstacleAvoidance, obstacles: np.ndarray,
                     duration: float, rate_hz: float, *,
                     y0: np.ndarray | None = None, goal: np.ndarray | None = None,
                     total: float | None = None) -> np.ndarray:
        """Integrate reference DMP (tempo ``tau = duration``) + coupling at 1 kHz for ``total`` [s]
        (default ``duration``) and sample at ``rate_hz``; (S+1, n)."""
        dt = 1e-3
        total = duration if total is None else total
        _, y, _, _ = reference.rollout(dt, total, y0=y0, goal=goal, tau=duration,
                                       coupling=model.coupling_for(obstacles))
        every = int(round(1.0 / (rate_hz * dt)))
        return y[::every]

    def grasp_hold(
        self,
        holding_force: float = 8.0,
        *,
        rate_hz: float = 100.0,
        approach: float = 0.8,
        ramp: float = 0.4,
        hold: float = 3.0,
        release: float = 0.4,
        noise_std_n: float = 0.15,
        tremor_n: float = 0.3,
    ) -> Demonstration:
        """A hand closing on a parcel side, squeezing to ``holding_force`` [N], holding, releasing.

        Position: the contact point along the inward grasp axis [m] (1-D). Force: contact force [N].
        """
        total = approach + ramp + hold + release
        t = np.arange(int(round(total * rate_hz)) + 1) / rate_hz
        force = np.zeros_like(t)
        up = (t >= approach) & (t < approach + ramp)
        force[up] = holding_force * minimum_jerk((t[up] - approach) / ramp)
        on = (t >= approach + ramp) & (t < approach + ramp + hold)
        phase = self.rng.random() * 6.28
        force[on] = holding_force + tremor_n * np.sin(2 * np.pi * 1.3 * (t[on] - approach - ramp) + phase)
        down = t >= approach + ramp + hold
        force[down] = holding_force * (1.0 - minimum_jerk((t[down] - approach - ramp - hold) / release))
        force = force + self.rng.normal(0.0, noise_std_n, size=t.shape) * (force > 0)
        force = np.maximum(force, 0.0)
        stiffness = 2000.0  # N/m: the parcel's side gives 4 mm at 8 N
        position = np.minimum(t / approach, 1.0)
        position = 0.04 * minimum_jerk(position) + force / stiffness
        meta = self._meta("grasp_hold", true_holding_force_n=holding_force)
        return Demonstration(t=t, position=position[:, None], force=force, metadata=meta,
                             source=f"synthetic:grasp_hold:seed{self.seed}")
