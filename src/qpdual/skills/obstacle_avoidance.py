r"""Obstacle avoidance as a DMP coupling term, and its learning from a demonstration.

Model (section "Obstacle Avoidance", after Fajen & Warren 2003 and Hoffmann et al. 2009)
----------------------------------------------------------------------------------------
For each point obstacle :math:`o`, with :math:`a = o - y` and velocity :math:`v = \dot y`,
the coupling acceleration [m/s²] is ``eq:oa_main``

.. math:: c(y, \dot y) = R\, v\, \dot\theta ,

where :math:`R` rotates by :math:`\pi/2` about :math:`r = a \times v`, which turns
:math:`v` away from the obstacle in the plane of :math:`a` and :math:`v`
(:math:`R v = -|v|\,a_\perp/|a_\perp|`, :math:`a_\perp` the part of :math:`a`
normal to :math:`v`; this form works in 2-D and 3-D alike), :math:`\theta \in [0, \pi]`
[rad] is the angle between :math:`v` and :math:`a`, and ``eq:oa_original``

.. math:: \dot\theta = \gamma\,\theta \exp(-\beta|\theta|)

is the turning rate [rad/s]: :math:`\gamma` [1/s] sets how abrupt the avoidance
is and :math:`\beta` [1/rad] how sensitive (the peak is at :math:`\theta = 1/\beta`).
Several obstacles add up. Moving straight at an obstacle (:math:`a_\perp = 0`)
gives no turn (:math:`\theta = 0`); the slightest offset breaks the tie.

Learning (``eq:oa_complete_learning``)
--------------------------------------
The coupling along a demonstration with an obstacle is the difference between its
acceleration and the obstacle-free DMP's acceleration in the same state,
:math:`c = \ddot y_{obs} - \ddot y_{dmp}(y, \dot y, k)`. Projecting on :math:`Rv/|v|`
gives :math:`\dot\theta` samples, and :math:`\log\dot\theta - \log\theta = \log\gamma - \beta\theta`
is fitted by least squares. On noise-free data this recovers the parameters to a
fraction of a percent. With millimetre noise the twice-differentiated positions
swamp :math:`c`, so :func:`learn_obstacle_avoidance` uses that fit only as the
initial guess (together with a coarse grid) and then refines :math:`(\gamma, \beta)`
by matching the rolled-out path (obstacle-free DMP + coupling) to the demonstrated
positions (nonlinear least squares; positions average the noise out instead of
amplifying it). The goal of that roll-out is the file's (metadata ``goal``); without one
it is fitted too, on the samples up to the skill's duration :math:`\tau`
(:func:`estimate_goal`), never taken as the last sample: the fit is so sensitive to the
goal that a hand drifting 3.5 mm after :math:`\tau` would move the reckless
:math:`\gamma` by +6 % to +1600 % depending on the drift's direction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qpdual import kernels as kernel_modules
from qpdual.skills.demonstrations import Demonstration, DemonstrationError
from qpdual.skills.dmp import DMP, canonical_phase, transformation_acceleration


class ObstacleAvoidance:
    """Parameters of ``eq:oa_original``: ``gamma`` [1/s] > 0, ``beta`` [1/rad] > 0."""

    def __init__(self, gamma: float, beta: float) -> None:
        if not (math.isfinite(gamma) and gamma > 0):
            raise ValueError(f"gamma: expected a positive finite gain [1/s]; got {gamma}")
        if not (math.isfinite(beta) and beta > 0):
            raise ValueError(f"beta: expected a positive finite sensitivity [1/rad]; got {beta}")
        self.gamma = float(gamma)
        self.beta = float(beta)

    def __repr__(self) -> str:
        return f"ObstacleAvoidance(gamma={self.gamma:.6g}, beta={self.beta:.6g})"

    def turning_rate(self, theta: np.ndarray | float) -> np.ndarray | float:
        """``eq:oa_original``: :math:`\\dot\\theta = \\gamma\\theta\\exp(-\\beta|\\theta|)` [rad/s]."""
        return self.gamma * theta * np.exp(-self.beta * np.abs(theta))

    def acceleration(self, y: np.ndarray, yd: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
        """Coupling acceleration ``eq:oa_main`` [m/s²], summed over obstacles.

        ``y``, ``yd``: (n,) or (T, n) positions [m] and velocities [m/s], n = 2 or 3 (any n >= 2 works);
        ``obstacles``: (m, n) [m]. Returns the shape of ``y``. Reference (vectorised) implementation;
        the per-tick path is :meth:`coupling_for`.
        """
        y = np.asarray(y, dtype=float)
        yd = np.asarray(yd, dtype=float)
        single = y.ndim == 1
        y2 = np.atleast_2d(y)
        v = np.atleast_2d(yd)
        obs = np.atleast_2d(np.asarray(obstacles, dtype=float))
        if obs.shape[1] != y2.shape[1]:
            raise ValueError(f"obstacles: expected shape (m, {y2.shape[1]}); got {obs.shape}")
        total = np.zeros_like(y2)
        speed = np.linalg.norm(v, axis=1)
        for o in obs:
            theta, away = steering_geometry(y2, v, o)
            total += (self.turning_rate(theta) * speed)[:, None] * away
        return total[0] if single else total

    def coupling_for(self, obstacles: np.ndarray | Sequence[Sequence[float]]) -> ObstacleCoupling:
        """A :class:`~qpdual.skills.dmp.Coupling` for these obstacles (array kept, update it in place)."""
        return ObstacleCoupling(self, obstacles)


def steering_geometry(y: np.ndarray, yd: np.ndarray, obstacle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle ``theta`` [rad] between velocity and obstacle direction, and the unit direction ``Rv/|v|``.

    Rows where the speed or the normal offset vanish get ``theta`` (0 or π) and a zero direction.
    """
    a = np.asarray(obstacle, dtype=float) - y
    speed = np.linalg.norm(yd, axis=1)
    dist = np.linalg.norm(a, axis=1)
    denom = np.maximum(speed * dist, 1e-300)
    cos_t = np.clip(np.sum(a * yd, axis=1) / denom, -1.0, 1.0)
    theta = np.where(speed * dist > 1e-15, np.arccos(cos_t), 0.0)
    along = np.sum(a * yd, axis=1) / np.maximum(speed**2, 1e-300)
    a_perp = a - along[:, None] * yd
    n_perp = np.linalg.norm(a_perp, axis=1)
    ok = (n_perp > 1e-12) & (speed > 1e-12)
    away = np.where(ok[:, None], -a_perp / np.maximum(n_perp, 1e-300)[:, None], 0.0)
    return theta, away


class ObstacleCoupling:
    """Per-tick obstacle coupling (the :class:`~qpdual.skills.dmp.Coupling` protocol).

    ``obstacles`` is a float array (m, n) [m] the caller may update in place between
    ticks (moving obstacles); ``active`` is a boolean array (m,) to make obstacles
    appear or disappear mid-run. :meth:`coupling` does float arithmetic only and
    returns a preallocated list.
    """

    def __init__(self, avoidance: ObstacleAvoidance, obstacles: np.ndarray | Sequence[Sequence[float]]) -> None:
        obs = np.array(obstacles, dtype=float)
        if obs.ndim == 1:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[1] < 2 or not np.all(np.isfinite(obs)):
            raise ValueError(f"obstacles: expected a finite (m, n) array with n >= 2; got shape {obs.shape}")
        self.avoidance = avoidance
        self.obstacles = obs
        self.active = np.ones(obs.shape[0], dtype=bool)
        self._out = [0.0] * obs.shape[1]

    #: The compiled kernels (:mod:`qpdual.kernels`) for the 3-D case, or ``None`` (set on an
    #: instance) for the float loop below, the specification (tested equal).
    kernels = kernel_modules.resolve("auto")

    def coupling(self, y: Sequence[float], yd: Sequence[float]) -> list[float]:
        """Acceleration ``eq:oa_main`` [m/s²] at position ``y`` [m], velocity ``yd`` [m/s]."""
        out = self._out
        gamma, beta = self.avoidance.gamma, self.avoidance.beta
        n = len(out)
        if n == 3 and self.kernels is not None:
            return self.kernels.oa_coupling(y, yd, self.obstacles, self.active, gamma, beta, out)
        obstacles = self.obstacles.tolist()
        active = self.active.tolist()
        if n == 3:
            y0, y1, y2 = y[0], y[1], y[2]
            v0, v1, v2 = yd[0], yd[1], yd[2]
            vv = v0 * v0 + v1 * v1 + v2 * v2
            c0 = c1 = c2 = 0.0
            if vv > 1e-24:
                speed = math.sqrt(vv)
                for m, (o0, o1, o2) in enumerate(obstacles):
                    if not active[m]:
                        continue
                    a0, a1, a2 = o0 - y0, o1 - y1, o2 - y2
                    av = a0 * v0 + a1 * v1 + a2 * v2
                    r = av / vv
                    p0, p1, p2 = a0 - r * v0, a1 - r * v1, a2 - r * v2
                    pn = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                    if pn < 1e-12:
                        continue
                    theta = math.atan2(pn * speed, av)  # angle between a and v, robust near 0 and π
                    g = -gamma * theta * math.exp(-beta * theta) * speed / pn
                    c0 += g * p0
                    c1 += g * p1
                    c2 += g * p2
            out[0], out[1], out[2] = c0, c1, c2
            return out
        for j in range(n):
            out[j] = 0.0
        vv = 0.0
        for j in range(n):
            vv += yd[j] * yd[j]
        if vv <= 1e-24:
            return out
        speed = math.sqrt(vv)
        for m, o in enumerate(obstacles):
            if not active[m]:
                continue
            av = 0.0
            for j in range(n):
                av += (o[j] - y[j]) * yd[j]
            r = av / vv
            pn2 = 0.0
            perp = [0.0] * n
            for j in range(n):
                p = (o[j] - y[j]) - r * yd[j]
                perp[j] = p
                pn2 += p * p
            pn = math.sqrt(pn2)
            if pn < 1e-12:
                continue
            theta = math.atan2(pn * speed, av)
            g = -gamma * theta * math.exp(-beta * theta) * speed / pn
            for j in range(n):
                out[j] += g * perp[j]
        return out


# ----------------------------------------------------------------------------- learning


@dataclass
class ObstacleAvoidanceFit:
    """Result of :func:`learn_obstacle_avoidance`."""

    gamma: float
    beta: float
    initial_gamma: float  # log-linear least squares (eq:oa_complete_learning); nan if it had no usable samples
    initial_beta: float
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def skill(self) -> ObstacleAvoidance:
        return ObstacleAvoidance(self.gamma, self.beta)


def log_linear_fit(theta: np.ndarray, theta_dot: np.ndarray) -> tuple[float, float]:
    """Least squares of ``eq:oa_complete_learning``: ``log θ̇ - log θ = log γ - β θ``; returns (γ, β)."""
    theta = np.asarray(theta, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    A = np.column_stack([np.ones_like(theta), -theta])
    b = np.log(theta_dot) - np.log(theta)
    (log_gamma, beta), *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(math.exp(log_gamma)), float(beta)


def coupling_samples(
    demo_t: np.ndarray,
    y: np.ndarray,
    yd: np.ndarray,
    ydd: np.ndarray,
    reference: DMP,
    obstacles: np.ndarray,
    tau: float,
    goal: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of θ and θ̇ along a demonstration (``eq:oa_main`` inverted); also the coupling (T, n).

    The reference DMP runs from the demonstration's start to ``goal`` with tempo ``tau`` [s];
    per sample, the obstacle with the smallest steering angle is credited.
    """
    s = (demo_t - demo_t[0]) / tau
    forcing = reference.forcing(s)
    acc_ref = transformation_acceleration(
        y, yd, goal, y[0], canonical_phase(s, reference.alpha_k), forcing, tau, reference.alpha, reference.beta
    )
    c = ydd - acc_ref
    speed = np.linalg.norm(yd, axis=1)
    best_theta = np.full(y.shape[0], np.inf)
    best_dir = np.zeros_like(y)
    for o in obstacles:
        theta, away = steering_geometry(y, yd, o)
        better = theta < best_theta
        best_theta = np.where(better, theta, best_theta)
        best_dir = np.where(better[:, None], away, best_dir)
    theta_dot = np.sum(c * best_dir, axis=1) / np.maximum(speed, 1e-12)
    return best_theta, theta_dot, c


def learn_obstacle_avoidance(
    demo: Demonstration,
    reference: DMP | Demonstration,
    *,
    n_basis: int = 50,
    refine: bool = True,
    dt: float = 1e-3,
    min_deviation: float = 3e-3,
    tau: float | None = None,
    goal: np.ndarray | None = None,
    identify: bool = True,
    tolerance: float = 0.05,
    gamma_bounds: tuple[float, float] = (1.0, 1e5),
    beta_bounds: tuple[float, float] = (0.2, 200.0),
) -> ObstacleAvoidanceFit:
    """Learn γ and β from a demonstration with obstacles (``eq:oa_complete_learning``, then refined).

    Parameters
    ----------
    demo : demonstration whose ``obstacles`` bent the motion (smooth it first if noisy,
        :func:`qpdual.skills.preprocessing.preprocess`).
    reference : the obstacle-free DMP of the same skill, or its demonstration (fitted with ``n_basis``).
        It is rolled out from the obstacle demonstration's start to its goal over its duration.
    refine : match the roll-out to the demonstrated positions (robust to noise); otherwise return
        the log-linear fit alone.
    dt : integration step [s] of the roll-outs used by the refinement.
    min_deviation : [m] the demonstration must leave the obstacle-free path by more than this.
    tau : tempo [s] of the skill; default the reference's demonstrated duration (a detour takes
        longer than ``tau``, the demonstration should continue until the hand rests at the goal).
    goal : [m] the goal of the demonstrated motion; default the metadata's ``goal``, else estimated
        (:func:`estimate_goal`: fitted with γ, β to the samples up to ``tau``), not the last sample: a hand
        that drifts after the motion would move the goal, and the fit's γ is very sensitive to the goal
        (0.26 mm of error moves the reckless γ by +50 %). ``diagnostics["goal"]`` says which.
    gamma_bounds, beta_bounds : the optimiser's search box [1/s], [1/rad].
    identify : after the refinement, profile the cost (:func:`identifiability`): report how well γ and β
        are determined (``diagnostics["identifiability"]``) and return, among equally good fits
        (RMS within ``tolerance``), one whose steering is no more abrupt than the demonstration's.
        An optimiser bound is never returned silently: ``diagnostics["at_bound"]`` lists it and
        ``diagnostics["warning"]`` says so.

    Raises
    ------
    DemonstrationError
        No obstacles in the demonstration, dimension mismatch, or an obstacle that never bends
        the motion (nothing to fit).
    """
    src = demo.source
    if demo.obstacles is None:
        raise DemonstrationError(src, "obstacles", "obstacle positions in the metadata ('obstacles')", "none")
    if isinstance(reference, Demonstration):
        ref_dmp = DMP(reference.dim, n_basis).fit(reference.t, reference.position, source=reference.source)
    else:
        ref_dmp = reference
    if ref_dmp.n_dims != demo.dim:
        raise DemonstrationError(src, "position",
                                 f"{ref_dmp.n_dims}-D like the obstacle-free reference",
                                 f"{demo.dim}-D")
    if demo.dim < 2:
        raise DemonstrationError(src, "position", "at least 2-D motion to steer around an obstacle", f"{demo.dim}-D")
    from qpdual.skills.preprocessing import derivatives

    t = demo.t - demo.t[0]
    y = demo.position
    duration = float(t[-1])
    tau = float(demo.metadata.get("tau_s", ref_dmp.demo_tau)) if tau is None else float(tau)
    goal_source = "argument" if goal is not None else "metadata" if "goal" in demo.metadata else "estimated"
    if goal is None and "goal" in demo.metadata:
        goal = np.asarray(demo.metadata["goal"], dtype=float)
    obstacles = demo.obstacles
    goal_report: dict[str, Any] = {"source": goal_source}
    if goal is None:
        if not (0 < gamma_bounds[0] < gamma_bounds[1] < math.inf and 0 < beta_bounds[0] < beta_bounds[1] < math.inf):
            raise ValueError(f"gamma_bounds, beta_bounds: expected 0 < low < high; got {gamma_bounds}, {beta_bounds}")
        goal, goal_report = estimate_goal(ref_dmp, t, y, obstacles, tau, dt=dt, gamma_bounds=gamma_bounds,
                                          beta_bounds=beta_bounds)
    goal = np.asarray(goal, dtype=float).reshape(-1)
    if goal.shape != (demo.dim,):
        raise DemonstrationError(src, "goal", f"{demo.dim} coordinates", f"shape {goal.shape}")
    goal_report.update(goal_m=goal.tolist(), distance_from_last_sample_m=float(np.linalg.norm(goal - y[-1])))
    # Is there anything to fit? Compare with the obstacle-free roll-out.
    free_t, free_y, _, _ = ref_dmp.rollout(dt, duration, y0=y[0], goal=goal, tau=tau)
    free_at_demo = _interp_rows(t, free_t, free_y)
    deviation = float(np.max(np.linalg.norm(free_at_demo - y, axis=1)))
    if deviation < min_deviation:
        raise DemonstrationError(
            src, "obstacles",
            f"an obstacle that bends the motion (deviation from the obstacle-free path > "
            f"{min_deviation * 1e3:.3g} mm)",
            f"max deviation {deviation * 1e3:.3g} mm: nothing to fit",
        )
    # 1. The paper's log-linear least squares on derivative-based samples.
    yd, ydd = derivatives(demo.t, y)
    theta, theta_dot, _ = coupling_samples(demo.t, y, yd, ydd, ref_dmp, obstacles, tau, goal)
    speed = np.linalg.norm(yd, axis=1)
    usable = (
        (speed > 0.05 * speed.max()) & (theta > 1e-3) & (theta < 0.5 * np.pi) & (theta_dot > 0.0)
    )
    if np.any(usable):
        usable &= theta_dot > 0.02 * theta_dot[usable].max()
    initial_gamma = initial_beta = float("nan")
    if np.count_nonzero(usable) >= 3:
        initial_gamma, initial_beta = log_linear_fit(theta[usable], theta_dot[usable])
    diagnostics: dict[str, Any] = {
        "samples": int(np.count_nonzero(usable)),
        "max_deviation_from_obstacle_free_m": deviation,
        "goal": goal_report,
    }
    if not refine:
        if not (initial_gamma > 0 and initial_beta > 0):
            raise DemonstrationError(
                src, "position", "coupling samples with a positive turning rate for the log-linear fit",
                f"gamma={initial_gamma:.3g}, beta={initial_beta:.3g} (noisy? use refine=True)",
            )
        return ObstacleAvoidanceFit(initial_gamma, initial_beta, initial_gamma, initial_beta, diagnostics)

    # 2. Refinement: roll-out vs demonstrated positions.
    from scipy.optimize import least_squares

    skill = ObstacleAvoidance(1.0, 1.0)
    coupling = skill.coupling_for(obstacles)
    scale = max(float(np.max(np.ptp(y, axis=0))), 1e-6)

    def residual(p: np.ndarray) -> np.ndarray:
        skill.gamma, skill.beta = math.exp(p[0]), math.exp(p[1])
        rt, ry, _, _ = ref_dmp.rollout(dt, duration, y0=y[0], goal=goal, tau=tau, coupling=coupling)
        return ((_interp_rows(t, rt, ry) - y) / scale).reshape(-1)

    def cost(p: np.ndarray) -> float:
        r = residual(p)
        return float(r @ r)

    if not (0 < gamma_bounds[0] < gamma_bounds[1] < math.inf and 0 < beta_bounds[0] < beta_bounds[1] < math.inf):
        raise ValueError(f"gamma_bounds, beta_bounds: expected 0 < low < high; got {gamma_bounds}, {beta_bounds}")
    bounds = (np.log([gamma_bounds[0], beta_bounds[0]]), np.log([gamma_bounds[1], beta_bounds[1]]))
    starts = [np.clip(np.array([math.log(g), math.log(b)]), bounds[0] + 1e-6, bounds[1] - 1e-6)
              for g in (200.0, 1500.0, 6000.0) for b in (2.0, 5.0, 12.0)]
    if (initial_gamma > 0 and initial_beta > 0
            and math.isfinite(initial_gamma) and math.isfinite(initial_beta)):
        starts.insert(0, np.clip(np.array([math.log(initial_gamma), math.log(initial_beta)]),
                                 bounds[0] + 1e-6, bounds[1] - 1e-6))
    costs = [cost(p) for p in starts]
    x0 = starts[int(np.argmin(costs))]
    result = least_squares(residual, x0, bounds=bounds, x_scale=1.0, diff_step=1e-4,
                           xtol=1e-10, ftol=1e-12, max_nfev=200)
    gamma, beta = math.exp(result.x[0]), math.exp(result.x[1])
    diagnostics.update(
        rms_position_residual_m=float(np.sqrt(np.mean(result.fun**2) * demo.dim)) * scale,
        refinement_evaluations=int(result.nfev),
        refinement_start=(math.exp(x0[0]), math.exp(x0[1])),
    )
    at_bound = [f"{name} {side}" for i, name in enumerate(("gamma", "beta"))
                for side, b in (("lower", bounds[0][i]), ("upper", bounds[1][i])) if abs(result.x[i] - b) < 1e-3]
    if not identify:
        diagnostics["at_bound"] = at_bound
        if at_bound:
            diagnostics["warning"] = _bound_warning(at_bound, bounds)
        return ObstacleAvoidanceFit(gamma, beta, initial_gamma, initial_beta, diagnostics)
    report = identifiability(ref_dmp, demo, (gamma, beta), goal=goal, tau=tau, duration=duration, tolerance=tolerance,
                             bounds=(np.exp(bounds[0]), np.exp(bounds[1])))
    report["at_bound"] = at_bound
    if at_bound:
        report["warning"] = _bound_warning(at_bound, bounds) + (
            f"; returned {report['selected_by']} instead" if report["selected_by"] != "least squares" else "")
    diagnostics["least_squares_gamma"], diagnostics["least_squares_beta"] = gamma, beta
    diagnostics["identifiability"] = report
    diagnostics["at_bound"] = at_bound
    if at_bound:
        diagnostics["warning"] = report["warning"]
    gamma, beta = report["selected"]
    return ObstacleAvoidanceFit(gamma, beta, initial_gamma, initial_beta, diagnostics)


def estimate_goal(
    reference: DMP,
    t: np.ndarray,
    y: np.ndarray,
    obstacles: np.ndarray,
    tau: float,
    *,
    dt: float = 1e-3,
    gamma_bounds: tuple[float, float] = (1.0, 1e5),
    beta_bounds: tuple[float, float] = (0.2, 200.0),
) -> tuple[np.ndarray, dict[str, Any]]:
    r"""The goal [m] of an obstacle demonstration without one, fitted with :math:`(\gamma, \beta)`.

    The DMP's attractor :math:`g` shapes the whole reach (``eq:dmp_1_c``), so it is a parameter of the
    same position fit as :math:`\gamma, \beta` (:func:`learn_obstacle_avoidance`): the roll-out of
    ``reference`` plus the coupling from ``y[0]`` to :math:`g` with tempo ``tau`` [s] is matched to the
    samples with :math:`t \le \tau` (``t`` from 0), by least squares over
    :math:`(\log\gamma, \log\beta, g)`. Only up to :math:`\tau`: by then the hand is at the goal
    (the canonical phase is at 1 %), and what it does after (a drift, a sag) is not the skill's.
    The last sample is neither the goal nor the start of the search when the hand drifts; the
    search starts at the position at :math:`\tau`. Returns (goal, report).
    """
    from scipy.optimize import least_squares

    window = t <= tau * (1.0 + 1e-9)
    if np.count_nonzero(window) < 10:
        window = np.ones(t.size, dtype=bool)
    tw, yw = t[window], y[window]
    scale = max(float(np.max(np.ptp(y, axis=0))), 1e-6)
    skill = ObstacleAvoidance(1.0, 1.0)
    coupling = skill.coupling_for(obstacles)
    anchor = yw[-1]

    def residual(p: np.ndarray) -> np.ndarray:
        skill.gamma, skill.beta = math.exp(p[0]), math.exp(p[1])
        with np.errstate(all="ignore"):
            rt, ry, _, _ = reference.rollout(dt, float(tw[-1]), y0=y[0], goal=anchor + p[2:] * scale, tau=tau,
                                             coupling=coupling)
            r = ((_interp_rows(tw, rt, ry) - yw) / scale).reshape(-1)
        return np.where(np.isfinite(r), r, 1e3)

    low = np.concatenate([np.log([gamma_bounds[0], beta_bounds[0]]), np.full(y.shape[1], -1.0)])
    high = np.concatenate([np.log([gamma_bounds[1], beta_bounds[1]]), np.full(y.shape[1], 1.0)])
    starts = [np.clip(np.concatenate([[math.log(g), math.log(b)], np.zeros(y.shape[1])]), low + 1e-6, high - 1e-6)
              for g in (200.0, 1500.0, 6000.0) for b in (2.0, 5.0, 12.0)]
    costs = [float(r @ r) for r in map(residual, starts)]
    result = least_squares(residual, starts[int(np.argmin(costs))], bounds=(low, high), diff_step=1e-4, xtol=1e-10,
                           ftol=1e-12, max_nfev=300)
    goal = anchor + result.x[2:] * scale
    return goal, {"source": "estimated", "fitted_until_s": float(tw[-1]),
                  "rms_position_residual_m": float(np.sqrt(np.mean(result.fun**2) * y.shape[1])) * scale,
                  "evaluations": int(result.nfev)}


def _bound_warning(at_bound: list[str], bounds: tuple[np.ndarray, np.ndarray]) -> str:
    limits = {"gamma lower": math.exp(bounds[0][0]), "gamma upper": math.exp(bounds[1][0]),
              "beta lower": math.exp(bounds[0][1]), "beta upper": math.exp(bounds[1][1])}
    parts = [f"{name} ({limits[name]:g})" for name in at_bound]
    return ("the least-squares fit stopped at the optimiser's bound " + ", ".join(parts)
            + ": this demonstration does not determine it")


#: The identifiability profile: gamma at these factors of the least-squares optimum (within the bounds).
PROFILE_GAMMA_FACTORS = 2.0 ** np.arange(-4, 5)  # 1/16 .. 16


def identifiability(
    reference: DMP,
    demo: Demonstration,
    optimum: tuple[float, float],
    *,
    goal: np.ndarray,
    tau: float,
    duration: float,
    tolerance: float = 0.05,
    clearance_tolerance: float = 0.1,
    dt: float = 2e-3,
    bounds: tuple[np.ndarray, np.ndarray] = (np.array([1.0, 0.2]), np.array([1e5, 200.0])),
) -> dict[str, Any]:
    r"""How well a demonstration determines :math:`(\gamma, \beta)`, and which of the equally good
    values to use.

    The fit's cost is the RMS distance :math:`\rho(\gamma, \beta)` [m] between the roll-out
    (obstacle-free ``reference`` DMP plus the ``eq:oa_main`` coupling, ticks of ``dt`` [s]) and the
    demonstrated positions. Its *profile* over :math:`\gamma` is
    :math:`\rho_p(\gamma) = \min_\beta \rho(\gamma, \beta)`, computed at :math:`\gamma^* \times 2^{-4..4}`
    (within ``bounds``) by a bounded scalar search over :math:`\log\beta`, continued outwards from the
    least-squares optimum :math:`(\gamma^*, \beta^*)`; the profile follows the cost's valley, along which
    :math:`\gamma` and :math:`\beta` trade off (a larger gain with a narrower angular sensitivity).
    Reported:

    - the *equally good* set: the profile points with :math:`\rho_p \le (1 + \text{tolerance})\,\rho_{min}`;
      the range of :math:`\gamma` (and of the matching :math:`\beta`) over it and whether the range reaches
      the end of the profile (``open_below``/``open_above``: the data does not bound :math:`\gamma` on that
      side; ``bounded`` is then false; ``gamma_range_factor`` is max/min over the set);
    - the *clearance-equivalent* set: the profile points whose roll-out passes the obstacles at the
      demonstration's minimum clearance within ``clearance_tolerance`` (relative);
    - the steering abruptness, the peak :math:`\max_t \lVert \ddot y - \ddot y_{free} \rVert` [m/s²] (how
      sharply the avoidance bends the obstacle-free motion), of the demonstration and of each
      profile point, both measured alike: the path sampled at the demonstration's times and
      differentiated by the demonstration's minimum-jerk smoothing spline (same penalty,
      :func:`qpdual.skills.preprocessing.smooth_derivatives`).

    Selection: the least-squares optimum, unless it is at a bound or steers more abruptly than the
    demonstration (by more than 10 %); then the equally good profile point (inside the bounds)
    nearest to it whose steering is not, or if none is, the least abrupt equally good point.
    ``selected_by`` says which.
    """
    from scipy.optimize import minimize_scalar

    from qpdual.skills.preprocessing import smooth_derivatives

    t = demo.t - demo.t[0]
    y = demo.position
    obstacles = demo.obstacles
    if obstacles is None:  # (as learn_obstacle_avoidance says it; a None would fail below)
        raise DemonstrationError(demo.source, "obstacles", "obstacle positions in the metadata ('obstacles')", "none")
    skill = ObstacleAvoidance(*optimum)
    coupling = skill.coupling_for(obstacles)
    free_t, free_y, _, free_ydd = reference.rollout(dt, duration, y0=y[0], goal=goal, tau=tau)

    smooth = smooth_derivatives(demo.t, y)
    free_acc = _interp_rows(t, free_t, free_ydd)
    rest = (smooth.rest_start, smooth.rest_end)

    def steering(path: np.ndarray) -> float:
        """Peak |y'' - y''_free| [m/s²] of a path sampled at the demonstration's times, smoothed exactly
        as the demonstration was (same penalty): the same yardstick for the demonstration and a fit."""
        acc = smooth_derivatives(demo.t, path, lam=smooth.lam, rest=rest).acceleration
        return float(np.max(np.linalg.norm(acc - free_acc, axis=1)))

    def evaluate(gamma: float, beta: float) -> tuple[float, float, float]:
        skill.gamma, skill.beta = gamma, beta
        with np.errstate(all="ignore"):
            rt, ry, _, rdd = reference.rollout(dt, duration, y0=y[0], goal=goal, tau=tau, coupling=coupling)
            if not (np.all(np.isfinite(ry)) and np.all(np.isfinite(rdd)) and np.max(np.abs(ry)) < 1e3):
                return math.inf, math.nan, math.inf  # a roll-out that diverges: no fit at all
            at_demo = _interp_rows(t, rt, ry)
            rms = float(np.sqrt(np.mean(np.sum((at_demo - y) ** 2, axis=1))))
        return rms, min_clearance(ry, obstacles), steering(at_demo)

    demo_steer = steering(y)
    demo_clearance = min_clearance(smooth.position, obstacles)
    g_lo, g_hi = float(bounds[0][0]), float(bounds[1][0])
    b_lo, b_hi = math.log(float(bounds[0][1])), math.log(float(bounds[1][1]))
    g0, b0 = optimum
    gammas = sorted({float(np.clip(g0 * f, g_lo, g_hi)) for f in PROFILE_GAMMA_FACTORS})
    profile: dict[float, tuple[float, float, float, float]] = {}  # gamma -> (beta, rms, clearance, steering)
    centre = int(np.argmin([abs(math.log(g / g0)) for g in gammas]))
    for order in (range(centre, len(gammas)), range(centre - 1, -1, -1)):
        log_b = math.log(b0)
        for k in order:
            g = gammas[k]
            res = minimize_scalar(lambda lb, g=g: evaluate(g, math.exp(lb))[0], method="bounded",
                                  bounds=(max(b_lo, log_b - 1.2), min(b_hi, log_b + 1.2)),
                                  options={"xatol": 0.03, "maxiter": 14})
            log_b = float(res.x)
            profile[g] = (math.exp(log_b), *evaluate(g, math.exp(log_b)))
    opt_rms, opt_clear, opt_steer = evaluate(g0, b0)
    g_centre = gammas[centre]
    if abs(math.log(g_centre / g0)) < 1e-9 and opt_rms <= profile[g_centre][1]:
        profile[g_centre] = (b0, opt_rms, opt_clear, opt_steer)  # the optimum itself is on the profile
    g_arr = np.array(gammas)
    b_arr = np.array([profile[g][0] for g in gammas])
    values = np.array([profile[g][1:] for g in gammas])  # rms, clearance, steering
    best = min(opt_rms, float(values[:, 0].min()))
    good = values[:, 0] <= (1.0 + tolerance) * best
    with np.errstate(invalid="ignore"):
        clear_ok = np.abs(values[:, 1] - demo_clearance) <= clearance_tolerance * demo_clearance

    def span(mask: np.ndarray) -> dict[str, Any]:
        if not np.any(mask):
            return {"gamma_min": None, "gamma_max": None, "beta_min": None, "beta_max": None,
                    "open_below": False, "open_above": False}
        idx = np.flatnonzero(mask)
        return {"gamma_min": float(g_arr[idx].min()), "gamma_max": float(g_arr[idx].max()),
                "beta_min": float(b_arr[idx].min()), "beta_max": float(b_arr[idx].max()),
                "open_below": bool(idx.min() == 0), "open_above": bool(idx.max() == len(gammas) - 1)}

    good_span = span(good)
    selected, selected_by = (g0, b0), "least squares"
    sel_rms, sel_clear, sel_steer = opt_rms, opt_clear, opt_steer
    at_bound = not (g_lo * 1.001 < g0 < g_hi / 1.001 and b_lo + 1e-3 < math.log(b0) < b_hi - 1e-3)
    limit = 1.1 * demo_steer
    candidates = good.copy()
    if at_bound:
        candidates &= (g_arr > g_lo * 1.001) & (g_arr < g_hi / 1.001)
        candidates &= (np.log(b_arr) > b_lo + 1e-3) & (np.log(b_arr) < b_hi - 1e-3)
    if (at_bound or opt_steer > limit) and np.any(candidates):
        gentle = candidates & (values[:, 2] <= limit)
        pool = gentle if np.any(gentle) else candidates
        # the change of least consequence: nearest the least-squares fit (in log gamma) if gentle
        # enough, else the least abrupt
        idx = np.flatnonzero(pool)
        i = (int(idx[np.argmin(np.abs(np.log(g_arr[idx] / g0)))]) if np.any(gentle)
             else int(idx[np.argmin(values[idx, 2])]))
        selected = (float(g_arr[i]), float(b_arr[i]))
        sel_rms, sel_clear, sel_steer = values[i]
        why = ("the least-squares fit is at a bound" if at_bound
               else "the least-squares fit steers more abruptly than the demonstration")
        selected_by = (f"the equally good fit nearest the least-squares one whose steering is no more abrupt than the "
                       f"demonstration's ({why})" if np.any(gentle) else
                       f"the least abrupt equally good fit ({why}; none is as gentle as the demonstration)")
    return {
        "rms_tolerance": tolerance,
        "best_rms_m": best,
        "profile": [{"gamma": float(g), "beta": float(profile[g][0]), "rms_m": float(profile[g][1]),
                     "clearance_m": float(profile[g][2]), "steering_peak_mps2": float(profile[g][3])} for g in gammas],
        "equally_good": {"count": int(good.sum()), "of": len(gammas), **good_span},
        "clearance_equivalent": {"demonstration_clearance_m": demo_clearance, "tolerance": clearance_tolerance,
                                 "count": int(clear_ok.sum()), **span(clear_ok)},
        "bounded": not (good_span["open_below"] or good_span["open_above"]),
        "gamma_range_factor": (good_span["gamma_max"] / good_span["gamma_min"]) if good_span["gamma_min"] else None,
        "steering_peak_demonstration_mps2": demo_steer,
        "steering_peak_least_squares_mps2": float(opt_steer),
        "steering_peak_selected_mps2": float(sel_steer),
        "clearance_selected_m": float(sel_clear),
        "rms_selected_m": float(sel_rms),
        "selected": (float(selected[0]), float(selected[1])),
        "selected_by": selected_by,
    }


def _interp_rows(t: np.ndarray, tp: np.ndarray, yp: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, tp, yp[:, j]) for j in range(yp.shape[1])])


def min_clearance(path: np.ndarray, obstacles: np.ndarray) -> float:
    """Smallest distance [m] from any point of ``path`` (T, n) to any obstacle (m, n)."""
    path = np.asarray(path, dtype=float)
    obs = np.atleast_2d(np.asarray(obstacles, dtype=float))
    return float(min(np.min(np.linalg.norm(path - o, axis=1)) for o in obs))
