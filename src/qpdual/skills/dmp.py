r"""Position dynamic movement primitives (task dynamics, section "Skill Dynamics").

Formulation
-----------
The paper writes the transformation system as ``eq:dmp_1_c``,
:math:`\tau \ddot y = \alpha(\beta(g - y) - \dot y) + f`, critically damped
with :math:`\beta = \alpha/4`, driven by the canonical system
``eq:canonicalsystem`` :math:`\tau \dot k = -\alpha_k k`, :math:`k(0) = 1`,
and the RBF forcing term ``eq:dmp_rbf``
:math:`f(k) = \frac{\sum_i w_i \Psi_i(k)}{\sum_i \Psi_i(k)} k`,
:math:`\Psi_i(k) = \exp(-h_i (k - c_i)^2)`.

We implement it per degree of freedom in the time-scaled form of Pastor et
al. 2009 ("Learning and generalization of motor skills by learning from
demonstration"), with :math:`\tau` scaling both velocity and acceleration:

.. math::

    \tau^2 \ddot y = \alpha\,(\beta\,(g - y) - \tau \dot y)
                     - \alpha\beta\,(g - y_0)\,k + f(k) + \tau^2 c ,

where :math:`c` is an external coupling acceleration [m/s²] (obstacle
avoidance, ``eq:oa_main``) added at every step.

Why Pastor 2009 and not Ijspeert 2013: Ijspeert et al. 2013 multiply the
forcing term by :math:`(g - y_0)`. Its weights are learned divided by the
demonstration's :math:`g - y_0`, so a DMP of a motion whose start and goal
nearly coincide in one axis (a lift that comes back down, a pick-and-raise
with no sideways net motion) learns huge weights, and generalising to a goal
on the other side of the start flips the whole shape (the path mirrors
through the start), while a goal near the start flattens the shape to
nothing. Pastor's form keeps :math:`f` in absolute units (m): the shape is
preserved and simply blended towards the new goal, whatever the sign or size
of :math:`g - y_0`; the :math:`-\alpha\beta(g - y_0)k` term cancels the jump of
the spring at :math:`t = 0`. ``tests/skills/test_dmp.py`` tests exactly
these cases.

A goal changed during execution (:meth:`DMP.set_goal`) moves the attractor
through a first-order filter :math:`\tau \dot g = \alpha_g (g_{new} - g)`
(Ijspeert 2013, sec. 3.1.2), so position, velocity *and* acceleration stay
continuous.

Units: positions [m] (any consistent unit works), time [s], ``tau`` [s] is
the movement duration: the canonical system reaches :math:`k = 0.01` at
:math:`t = \tau` by default (``alpha_k = ln 100``).

Hot path: :meth:`DMP.step` uses plain float arithmetic on preallocated
Python lists, and the forcing term is read from a table of :math:`f` over
normalised time :math:`s = t/\tau` precomputed once per fit (linear
interpolation, grid ``1/2000``; relative error ~1e-5 of the forcing
amplitude, checked in the tests). Beyond ``s = 3`` (:math:`k < 10^{-6}`) the
forcing term is taken as zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, overload

import numpy as np

from qpdual import kernels as kernel_modules
from qpdual.skills.demonstrations import DemonstrationError

DEFAULT_ALPHA = 25.0
DEFAULT_ALPHA_K = math.log(100.0)
TABLE_STEPS_PER_UNIT = 2000
TABLE_S_MAX = 3.0
REST_PAD = 0.5
#: Largest |position| a fit accepts (any unit): beyond it the data is not a physical motion.
MAX_MAGNITUDE = 1e6


#: Most sub-steps :func:`stable_substeps` allows per tick.
MAX_SUBSTEPS = 1000


def stable_substeps(alpha: float, beta: float, dt: float, tau: float) -> int:
    r"""Sub-steps that keep one tick of the transformation system stable.

    Semi-implicit Euler on :math:`\ddot y = -k y - c \dot y`, :math:`k = \alpha\beta/\tau^2`,
    :math:`c = \alpha/\tau` (``eq:dmp_1_c``) is stable iff :math:`c h < 2` and
    :math:`k h^2 < 4 - 2 c h`; sub-steps :math:`h = \Delta t / n` with :math:`c h \le 1` and
    :math:`k h^2 \le 1` satisfy both with margin. 1 for the usual gains (e.g. alpha = 25 at
    10 ms for tau >= 0.25 s); raises ``ValueError`` past :data:`MAX_SUBSTEPS`.
    """
    ratio = dt / tau
    need = max(alpha * ratio, math.sqrt(alpha * beta) * ratio)
    if need <= 1.0:
        return 1
    if not need <= MAX_SUBSTEPS:
        raise ValueError(f"dmp step: alpha = {alpha:g}, beta = {beta:g} at dt = {dt:g} s, tau = "
                         f"{tau:g} s needs {need:.3g} sub-steps (more than {MAX_SUBSTEPS}): the "
                         "gains are too stiff for this tick")
    return math.ceil(need)


class Coupling(Protocol):
    """Anything that perturbs a DMP: ``coupling(y, yd) -> acceleration``.

    ``y`` and ``yd`` are the current position [m] and velocity [m/s] as
    sequences of floats (Python lists on the hot path); the return value is
    a sequence of ``len(y)`` floats, the acceleration [m/s²] added to the
    transformation system at this step. Implementations should return a
    preallocated buffer (no allocation per step).
    """

    def coupling(self, y: Sequence[float], yd: Sequence[float]) -> Sequence[float]: ...


# ----------------------------------------------------------------------------- pure functions


@overload
def canonical_phase(s: np.ndarray, alpha_k: float = ...) -> np.ndarray: ...
@overload
def canonical_phase(s: float, alpha_k: float = ...) -> float: ...
def canonical_phase(s: np.ndarray | float, alpha_k: float = DEFAULT_ALPHA_K) -> np.ndarray | float:
    r"""Phase :math:`k = \exp(-\alpha_k s)` solving ``eq:canonicalsystem`` at normalised time :math:`s = t/\tau`."""
    return np.exp(-alpha_k * np.asarray(s, dtype=float))


def basis_centres_widths(n_basis: int, alpha_k: float = DEFAULT_ALPHA_K) -> tuple[np.ndarray, np.ndarray]:
    """Centres :math:`c_i` (equally spaced in time, so exponentially in phase) and widths
    :math:`h_i` of ``eq:dmp_rbf``."""
    if n_basis < 2:
        raise ValueError(f"n_basis: expected at least 2 basis functions; got {n_basis}")
    centres = np.exp(np.arange(n_basis) * (-alpha_k / (n_basis - 1)))
    gaps = np.abs(np.diff(centres))
    widths = np.empty(n_basis)
    widths[:-1] = 1.0 / gaps**2
    widths[-1] = widths[-2]
    return centres, widths


def rbf_design(k: np.ndarray, centres: np.ndarray, widths: np.ndarray, *, local: bool = False) -> np.ndarray:
    r"""Design matrix of ``eq:dmp_rbf``: row :math:`t` is :math:`\Psi_i(k_t)\,k_t / \sum_j \Psi_j(k_t)`; shape (T, N).

    ``local`` (for N >= 30): evaluate only the 13 basis functions nearest each row, the others 0.
    With the centres of :func:`basis_centres_widths` a basis function is, in normalised time, a
    Gaussian of standard deviation :math:`\Delta s/\sqrt2` (:math:`\Delta s` the centres' spacing),
    so those beyond :math:`6\Delta s` weigh below :math:`e^{-36} \approx 2\cdot10^{-16}` of the
    nearest: the same matrix to round-off, for a quarter of the exponentials (the fit's hot spot).
    """
    n = centres.size
    if local and n >= 30:
        k1 = np.asarray(k, dtype=float).reshape(-1)
        # nearest centre in phase: centres decrease, so search the reversed array
        first = np.minimum(np.maximum(n - 7 - np.searchsorted(centres[::-1], k1), 0), n - 13)
        cols = first[:, None] + _WINDOW13  # (T, 13)
        d = k1[:, None] - centres[cols]
        d *= d
        d *= widths[cols]
        np.negative(d, out=d)
        psi = np.exp(d, out=d)
        psi *= (k1 / np.maximum(psi.sum(axis=1), 1e-300))[:, None]
        out = np.zeros((k1.size, n))
        cols += (np.arange(k1.size) * n)[:, None]  # flat indices
        out.reshape(-1)[cols.reshape(-1)] = psi.reshape(-1)
        return out
    k = np.asarray(k, dtype=float).reshape(-1, 1)
    psi = np.exp(-widths * (k - centres) ** 2)
    return psi * (k / np.maximum(psi.sum(axis=1, keepdims=True), 1e-300))


_WINDOW13 = np.arange(13)


def forcing_targets(
    s: np.ndarray,
    y: np.ndarray,
    yd: np.ndarray,
    ydd: np.ndarray,
    y0: np.ndarray,
    goal: np.ndarray,
    tau: float,
    alpha: float = DEFAULT_ALPHA,
    beta: float | None = None,
    alpha_k: float = DEFAULT_ALPHA_K,
) -> np.ndarray:
    r"""The forcing term that makes the transformation system follow ``(y, yd, ydd)``:

    :math:`f = \tau^2 \ddot y - \alpha(\beta(g-y) - \tau\dot y) + \alpha\beta(g-y_0)k`. Shape (T, n).
    """
    beta = alpha / 4.0 if beta is None else beta
    k = canonical_phase(s, alpha_k)[:, None]
    return tau**2 * ydd - alpha * (beta * (goal - y) - tau * yd) + alpha * beta * (goal - y0) * k


def fit_weights(design: np.ndarray, targets: np.ndarray, regularization: float = 1e-10,
                *, constraint: np.ndarray | None = None) -> np.ndarray:
    """Ridge least squares ("LMS" in the paper): ``W = argmin |design W - targets|² + λ|W|²``; shape (N, n).

    ``constraint`` (N,): a row ``c`` with ``c W = 0`` imposed exactly (Lagrange multiplier), e.g.
    the forcing term at ``k = 1`` for a demonstration that starts at rest.
    """
    n = design.shape[1]
    if constraint is None:
        gram = design.T @ design
        rhs = design.T @ targets
    else:  # the KKT system [[G, c^T], [c, 0]] [W; m] = [D^T F; 0], assembled in place
        kkt = np.zeros((n + 1, n + 1))
        rhs = np.zeros((n + 1, targets.shape[1]))
        gram = kkt[:n, :n]
        np.matmul(design.T, design, out=gram)
        np.matmul(design.T, targets, out=rhs[:n])
    trace = float(gram.trace())
    lam = regularization * max(trace / n, 1e-300)
    gram.flat[:: gram.shape[1] + 1] += lam  # (a view: its strides step along the diagonal)
    if constraint is None:
        return np.linalg.solve(gram, rhs)
    kkt[:n, n] = kkt[n, :n] = constraint * (
        math.sqrt(trace + 2.0 * n * lam) / max(math.sqrt(float(constraint @ constraint)), 1e-300))
    # LAPACK directly: np.linalg.solve's checks cost as much as this small solve
    from scipy.linalg.lapack import dgesv

    _, _, solution, info = dgesv(kkt, rhs, overwrite_a=1, overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"fit_weights: singular KKT system (LAPACK dgesv info {info})")
    return solution[:n]


def transformation_acceleration(
    y: np.ndarray,
    yd: np.ndarray,
    goal: np.ndarray,
    y0: np.ndarray,
    k: np.ndarray | float,
    forcing: np.ndarray,
    tau: float,
    alpha: float = DEFAULT_ALPHA,
    beta: float | None = None,
) -> np.ndarray:
    """Acceleration [m/s²] of the transformation system (module doc) without coupling; vectorised over rows."""
    beta = alpha / 4.0 if beta is None else beta
    k = np.asarray(k, dtype=float)
    if k.ndim == 1:
        k = k[:, None]
    return (alpha * (beta * (goal - y) - tau * yd) - alpha * beta * (goal - y0) * k + forcing) / tau**2


def differentiate(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration by second-order finite differences on (possibly uneven) ``t``.

    For noisy data, smooth first (:mod:`qpdual.skills.preprocessing`).
    """
    yd = np.gradient(y, t, axis=0, edge_order=2)
    ydd = np.gradient(yd, t, axis=0, edge_order=2)
    return yd, ydd


# ----------------------------------------------------------------------------- class


@dataclass
class DMPParameters:
    """Learned content of a position DMP (everything the library stores)."""

    weights: np.ndarray  # (N, n) [m]
    y0: np.ndarray  # demonstrated start (n,) [m]
    goal: np.ndarray  # demonstrated goal (n,) [m]
    tau: float  # demonstrated duration [s]
    alpha: float = DEFAULT_ALPHA
    beta: float = DEFAULT_ALPHA / 4.0
    alpha_k: float = DEFAULT_ALPHA_K
    alpha_g: float = DEFAULT_ALPHA / 2.0


class RBFForcing:
    """The forcing term ``eq:dmp_rbf`` shared by the position and quaternion DMPs.

    Needs ``alpha``, ``beta``, ``alpha_k``, ``centres``, ``widths``, ``weights`` (N, n),
    ``_tau``, ``_table`` (``None`` until the first step after a fit) and ``_step(dt, ...)``.
    """

    alpha_k: float
    centres: np.ndarray
    widths: np.ndarray
    weights: np.ndarray
    _table: list[float] | None
    # set by the subclass (annotations only, for the type checker)
    fitted: bool
    alpha: float
    beta: float
    _tau: float
    _step: Callable[..., Any]

    def forcing(self, s: np.ndarray | float) -> np.ndarray:
        """Exact forcing term ``eq:dmp_rbf`` at normalised times ``s``; shape (len(s), n)."""
        k = canonical_phase(np.atleast_1d(s), self.alpha_k)
        return rbf_design(k, self.centres, self.widths) @ self.weights

    def prepare(self) -> None:
        """Tabulate the forcing term now (a fitted skill), so that the first :meth:`step`
        does not: the table of a 50-basis 3-D DMP took 12 ms here, more than a 100 Hz period,
        and the first step of a run's transport is mid-run. A roll-out skill calls it when it
        is built (:class:`~qpdual.dual_arm.rollout.DMPObjectSkill`); calling it again is free."""
        if self.fitted:
            self._forcing_table()

    def _forcing_table(self) -> list[float]:
        """The forcing term on the grid ``s = i / TABLE_STEPS_PER_UNIT``, flattened (built once)."""
        if self._table is None:
            s = np.arange(int(TABLE_S_MAX * TABLE_STEPS_PER_UNIT) + 2) / TABLE_STEPS_PER_UNIT
            self._table = self.forcing(s).reshape(-1).tolist()
        return self._table

    #: (tau, alpha, beta, the longest tick one step integrates stably) of the last tick.
    _stable_dt: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, 0.0)

    def _substepped(self, dt: float, *args: Any):
        """``self._step(h, *args)`` over one tick of ``dt`` [s], split into the equal
        sub-steps :func:`stable_substeps` asks for (one for the usual gains); returns the
        last sub-step's result. The one-step bound is kept until tau or the gains change."""
        bound = self._stable_dt
        if bound[0] != self._tau or bound[1] != self.alpha or bound[2] != self.beta:
            bound = self._stable_dt = (self._tau, self.alpha, self.beta, self._tau / max(
                self.alpha, math.sqrt(self.alpha * self.beta)))
        if dt <= bound[3]:
            return self._step(dt, *args)
        substeps = stable_substeps(self.alpha, self.beta, dt, self._tau)
        if substeps > 1:
            dt /= substeps
            for _ in range(substeps - 1):
                self._step(dt, *args)
        return self._step(dt, *args)


class DMP(RBFForcing):
    """A position DMP of any dimension ``n`` (module doc for the equations).

    Typical use::

        dmp = DMP(n_dims=3, n_basis=50).fit(t, y)
        dmp.reset(y0=start, goal=goal, tau=2.0)
        for _ in range(steps):
            y, yd, ydd = dmp.step(0.002, coupling=avoidance)

    :meth:`step` advances the preallocated state in place and returns the
    arrays ``(y, yd, ydd)`` owned by the DMP (overwritten on the next step;
    copy them to keep them). ``yd`` is the object-frame velocity command the
    controller's absolute skill uses.
    """

    #: The compiled kernels (:mod:`qpdual.kernels`) :meth:`step` runs on, or ``None`` (set
    #: on an instance) for the Python loop, the specification (tested equal).
    kernels = kernel_modules.resolve("auto")

    def __init__(
        self,
        n_dims: int,
        n_basis: int = 50,
        *,
        alpha: float = DEFAULT_ALPHA,
        alpha_k: float = DEFAULT_ALPHA_K,
        alpha_g: float | None = None,
        regularization: float = 1e-10,
    ) -> None:
        if n_dims < 1:
            raise ValueError(f"n_dims: expected a positive dimension; got {n_dims}")
        if n_basis < 2:
            raise ValueError(f"n_basis: expected at least 2; got {n_basis}")
        if alpha <= 0 or alpha_k <= 0:
            raise ValueError("alpha, alpha_k: expected positive gains")
        self.n_dims = int(n_dims)
        self.n_basis = int(n_basis)
        self.alpha = float(alpha)
        self.beta = self.alpha / 4.0  # critically damped
        self.alpha_k = float(alpha_k)
        self.alpha_g = self.alpha / 2.0 if alpha_g is None else float(alpha_g)
        self.regularization = float(regularization)
        self.centres, self.widths = basis_centres_widths(self.n_basis, self.alpha_k)
        self.weights = np.zeros((self.n_basis, self.n_dims))
        self.demo_y0 = np.zeros(self.n_dims)
        self.demo_goal = np.zeros(self.n_dims)
        self.demo_tau = 1.0
        self.fitted = False
        #: What the last fit did (smoothing, noise estimate, rests); see :meth:`fit`.
        self.fit_info: dict[str, Any] = {}
        self._table: list[float] | None = None
        # Execution state: plain float lists for the hot path, mirrored into arrays.
        n = self.n_dims
        self.y = np.zeros(n)
        self.yd = np.zeros(n)
        self.ydd = np.zeros(n)
        self.t = 0.0
        self._y = [0.0] * n
        self._yd = [0.0] * n
        self._ydd = [0.0] * n
        self._y0 = [0.0] * n
        self._g = [0.0] * n
        self._g_target = [0.0] * n
        self._tau = 1.0
        self._s = 0.0
        self._coupling_buf = [0.0] * n

    # -- learning -------------------------------------------------------------------------
    def fit(
        self,
        t: np.ndarray,
        y: np.ndarray,
        yd: np.ndarray | None = None,
        ydd: np.ndarray | None = None,
        *,
        source: str = "argument y",
        smoothing: str = "auto",
        noise: float | np.ndarray | None = None,
    ) -> DMP:
        """Fit the weights to one demonstration by least squares.

        Parameters
        ----------
        t : (T,) timestamps [s], strictly increasing; ``tau`` becomes ``t[-1] - t[0]``.
        y : (T, n) positions [m].
        yd, ydd : optional (T, n) velocities/accelerations (then used as given, no smoothing).
        source : name used in error messages (the demonstration file).
        smoothing : ``"auto"`` (default): positions, velocities and accelerations from the
            minimum-jerk smoothing spline :func:`qpdual.skills.preprocessing.smooth_derivatives`
            (penalty by generalised cross-validation, rest kept at resting ends), robust to
            measurement noise; ``"none"``: second-order finite differences of the raw positions
            (exact on noise-free data, amplifies noise).
        noise : measurement noise [m] if known (scalar or per axis); default estimated.

        After the fit, :attr:`fit_info` says what was done (noise estimate, penalty, rests).

        Raises
        ------
        DemonstrationError
            Too few samples for the basis functions, NaN/inf, bad shapes,
            non-increasing time, or no motion.
        """
        return self.fit_many([(t, y, yd, ydd)], sources=[source], smoothing=smoothing, noise=noise)

    def fit_many(
        self,
        demonstrations: Sequence[tuple[np.ndarray | None, ...]],
        *,
        sources: Sequence[str] | None = None,
        smoothing: str = "auto",
        noise: float | np.ndarray | None = None,
    ) -> DMP:
        r"""Fit one DMP to several demonstrations ``[(t, y) or (t, y, yd, ydd), ...]`` of one skill.

        Each is time-normalised (:math:`s = (t - t_0)/\tau_d`, its own duration :math:`\tau_d`)
        and turned into forcing-term samples with its own start, goal and duration (the
        Pastor-form :math:`f` is in absolute units, so the demonstrations' shapes are averaged,
        not their goals); one least-squares fit of ``eq:dmp_rbf`` over all samples. The DMP's
        demonstrated start, goal and duration are the demonstrations' means. Speeds and
        durations may differ; so may the sampling rates (each demonstration's rows are
        weighted by ``1 / T_d`` so that each counts equally).
        """
        if len(demonstrations) == 0:
            raise DemonstrationError("demonstrations", "demonstrations", "at least one demonstration", "none")
        sources = list(sources) if sources is not None else [f"demonstration {i}" for i in range(len(demonstrations))]
        if smoothing not in ("auto", "none"):
            raise ValueError(f"smoothing: expected 'auto' or 'none'; got {smoothing!r}")
        rows, starts, goals, taus, infos = [], [], [], [], []
        for demo, source in zip(demonstrations, sources):
            t, y, yd, ydd = (tuple(demo) + (None, None))[:4]
            part = self._forcing_rows(t, y, yd, ydd, source, smoothing, noise)
            rows.append(part[:3])
            starts.append(part[3])
            goals.append(part[4])
            taus.append(part[5])
            infos.append(part[6])
        if len(rows) == 1:
            design, targets = rows[0][0], rows[0][1]
        else:
            # each demonstration counts equally, whatever its number of samples (one: unweighted)
            weight = np.concatenate([r[2] for r in rows])[:, None]
            design = np.vstack([r[0] for r in rows]) * weight
            targets = np.vstack([r[1] for r in rows]) * weight
        constraint = None
        if all(info["rest_start"] for info in infos):
            # Starting at rest, f(0) = tau^2 ydd(0) + alpha tau yd(0) = 0 exactly: no acceleration
            # step at t = 0 (eq:dmp_1_c at y = y0, yd = 0 is f(0) / tau^2).
            constraint = rbf_design(np.ones(1), self.centres, self.widths)[0]
        self.weights = fit_weights(design, targets, self.regularization, constraint=constraint)
        if len(rows) == 1:
            self.demo_y0, self.demo_goal, self.demo_tau = starts[0], goals[0], float(taus[0])
        else:
            self.demo_y0 = np.mean(starts, axis=0)
            self.demo_goal = np.mean(goals, axis=0)
            self.demo_tau = float(np.mean(taus))
        self.fit_info = infos[0] if len(infos) == 1 else {"demonstrations": infos}
        self.fitted = True
        self._table = None
        # (the fit checked the start, goal and duration it stores: reset() without its checks)
        self._start(self.demo_y0, self.demo_goal, np.zeros(self.n_dims), self.demo_tau)
        return self

    def _forcing_rows(
        self, t: Any, y: Any, yd: Any, ydd: Any, source: str, smoothing: str, noise: Any,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, dict[str, Any]]:
        """Design rows, forcing targets and row weights of one demonstration (and its start, goal, tau, info)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        if t.size == 0:
            raise DemonstrationError(source, "t", "a non-empty demonstration", "0 samples")
        if y.shape != (t.size, self.n_dims):
            raise DemonstrationError(source, "position", f"shape ({t.size}, {self.n_dims})", f"shape {y.shape}")
        min_samples = 2 * self.n_basis
        if t.size < min_samples:
            raise DemonstrationError(
                source, "t", f"at least {min_samples} samples for {self.n_basis} basis functions", f"{t.size}"
            )
        if not (np.isfinite(t).all() and np.isfinite(y).all()):
            raise DemonstrationError(source, "position", "finite values", "NaN or inf")
        if (t[1:] <= t[:-1]).any():
            raise DemonstrationError(source, "t", "strictly increasing timestamps")
        y_max, y_min = y.max(axis=0), y.min(axis=0)
        scale = max(float(y_max.max()), -float(y_min.min()))
        if not scale < MAX_MAGNITUDE:
            raise DemonstrationError(source, "position", f"magnitudes below {MAX_MAGNITUDE:g} (a physical motion)",
                                     f"|position| up to {scale:.3g}")
        extent = float((y_max - y_min).max())
        if extent < 1e-6:
            raise DemonstrationError(source, "position", "some motion (range > 1 µm in some axis)",
                                     f"range {extent:.3g} m")
        info: dict[str, Any] = {"smoothing": "given derivatives" if yd is not None and ydd is not None else smoothing}
        rest_start = rest_end = False
        if yd is None or ydd is None:
            if smoothing == "auto":
                from qpdual.skills.preprocessing import smooth_derivatives

                sm = smooth_derivatives(t, y, noise=noise)
                y, yd_fd, ydd_fd = sm.position, sm.velocity, sm.acceleration
                rest_start, rest_end = sm.rest_start, sm.rest_end
                info.update(noise_std_m=sm.noise_std.tolist(), smoothing_lambda_s6=sm.lam)
            else:
                yd_fd, ydd_fd = differentiate(t, y)  # no rest constraint: exactly the data's differences
            yd = yd_fd if yd is None else np.asarray(yd, dtype=float)
            ydd = ydd_fd if ydd is None else np.asarray(ydd, dtype=float)
        info.update(rest_start=rest_start, rest_end=rest_end)
        tau = float(t[-1] - t[0])
        y0, goal = y[0].copy(), y[-1].copy()
        # Pad with a rest phase at the goal (s in (1, 1 + REST_PAD]): it pins the last basis
        # functions, so the DMP stays at rest after t = tau instead of drifting on whatever the
        # last (noisy) accelerations made them. There y = g and yd = ydd = 0, so the forcing
        # target (forcing_targets) is alpha beta (g - y0) k.
        T, n_rest = t.size, max(2, int(REST_PAD * t.size))
        s_all = np.empty(T + n_rest)
        s_all[:T] = (t - t[0]) / tau
        s_all[T:] = 1.0 + np.arange(1, n_rest + 1) * (REST_PAD / n_rest)
        k = canonical_phase(s_all, self.alpha_k)
        targets = np.empty((s_all.size, self.n_dims))
        spring = self.alpha * self.beta * (goal - y0)
        targets[:T] = tau**2 * ydd - self.alpha * (self.beta * (goal - y) - tau * yd) + spring * k[:T, None]
        targets[T:] = spring * k[T:, None]
        # (the exact design for smoothing="none", which must stay bit-for-bit the plain fit)
        design = rbf_design(k, self.centres, self.widths, local=smoothing == "auto")
        weight = np.full(s_all.size, 1.0 / math.sqrt(s_all.size))
        return design, targets, weight, y0, goal, tau, info

    @property
    def parameters(self) -> DMPParameters:
        """The learned parameters (copies)."""
        return DMPParameters(
            weights=self.weights.copy(),
            y0=self.demo_y0.copy(),
            goal=self.demo_goal.copy(),
            tau=self.demo_tau,
            alpha=self.alpha,
            beta=self.beta,
            alpha_k=self.alpha_k,
            alpha_g=self.alpha_g,
        )

    @classmethod
    def from_parameters(cls, p: DMPParameters, *, regularization: float = 1e-10) -> DMP:
        """Rebuild a fitted DMP from stored parameters."""
        w = np.asarray(p.weights, dtype=float)
        dmp = cls(w.shape[1], w.shape[0], alpha=p.alpha, alpha_k=p.alpha_k, alpha_g=p.alpha_g,
                  regularization=regularization)
        dmp.weights = w.copy()
        dmp.demo_y0 = np.asarray(p.y0, dtype=float).copy()
        dmp.demo_goal = np.asarray(p.goal, dtype=float).copy()
        dmp.demo_tau = float(p.tau)
        dmp.fitted = True
        dmp.reset()
        return dmp

    # -- execution ------------------------------------------------------------------------
    def reset(
        self,
        y0: Sequence[float] | np.ndarray | None = None,
        goal: Sequence[float] | np.ndarray | None = None,
        *,
        tau: float | None = None,
        yd0: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Start a new execution from ``y0`` [m] (with velocity ``yd0`` [m/s], default 0) towards ``goal``.

        Defaults are the demonstrated start, goal and duration ``tau`` [s]
        (temporal scaling: a larger ``tau`` is a slower execution of the same path).
        """
        n = self.n_dims
        y0 = self.demo_y0 if y0 is None else np.asarray(y0, dtype=float).reshape(-1)
        goal = self.demo_goal if goal is None else np.asarray(goal, dtype=float).reshape(-1)
        yd0 = np.zeros(n) if yd0 is None else np.asarray(yd0, dtype=float).reshape(-1)
        for name, v in (("y0", y0), ("goal", goal), ("yd0", yd0)):
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected {n} finite values; got {v!r}")
        tau = self.demo_tau if tau is None else float(tau)
        if not (tau > 0 and math.isfinite(tau)):
            raise ValueError(f"tau: expected a positive duration in seconds; got {tau}")
        self._start(y0, goal, yd0, tau)

    def _start(self, y0: np.ndarray, goal: np.ndarray, yd0: np.ndarray, tau: float) -> None:
        """The state of :meth:`reset` from checked (n,) arrays and a positive ``tau`` [s]."""
        n = self.n_dims
        self._tau = tau
        self._s = 0.0
        self.t = 0.0
        self._y[:] = y0.tolist()
        self._yd[:] = yd0.tolist()
        self._y0[:] = y0.tolist()
        self._g[:] = goal.tolist()
        self._g_target[:] = goal.tolist()
        self._ydd[:] = [0.0] * n
        self.y[:] = y0
        self.yd[:] = yd0
        self.ydd[:] = 0.0

    def set_goal(self, goal: Sequence[float] | np.ndarray, *, immediate: bool = False) -> None:
        """Change the goal [m] mid-run. The attractor follows the filtered goal (module doc),
        so position, velocity and acceleration stay continuous; ``immediate=True`` moves it at once
        (position and velocity still continuous, acceleration steps)."""
        g = np.asarray(goal, dtype=float).reshape(-1)
        if g.shape != (self.n_dims,) or not np.all(np.isfinite(g)):
            raise ValueError(f"goal: expected {self.n_dims} finite values; got {goal!r}")
        self._g_target[:] = g.tolist()
        if immediate:
            self._g[:] = g.tolist()

    @property
    def goal(self) -> np.ndarray:
        """The target goal [m] (the attractor converges to it through the goal filter)."""
        return np.array(self._g_target)

    @property
    def tau(self) -> float:
        """Duration [s] of the current execution."""
        return self._tau

    @property
    def phase(self) -> float:
        """Current value of the canonical system ``k``."""
        return math.exp(-self.alpha_k * self._s)

    def step(
        self,
        dt: float,
        coupling_acc: Sequence[float] | np.ndarray | None = None,
        coupling: Coupling | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one tick of ``dt`` [s] (semi-implicit Euler) in place.

        ``coupling_acc``: an extra acceleration [m/s²] for this tick;
        ``coupling``: an object of the :class:`Coupling` protocol, called with
        the current ``(y, yd)``. Both are added to the transformation system.
        Returns the DMP's own ``(y, yd, ydd)`` arrays.

        A tick too long for the gains is split into equal sub-steps
        (:func:`stable_substeps`), so a stiff DMP stays stable at any control rate.
        """
        return self._substepped(dt, coupling_acc, coupling)

    def _step(
        self,
        dt: float,
        coupling_acc: Sequence[float] | np.ndarray | None,
        coupling: Coupling | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n_dims
        y, yd, ydd, g, gt, y0 = self._y, self._yd, self._ydd, self._g, self._g_target, self._y0
        tau = self._tau
        kernels = self.kernels
        if kernels is not None and coupling is None:
            table = self._table
            if table is None and self.fitted:
                table = self._forcing_table()
            self._s = kernels.dmp_step(y, yd, ydd, g, gt, y0, table, self._s, dt, tau, self.alpha,
                                       self.beta, self.alpha_k, self.alpha_g,
                                       TABLE_STEPS_PER_UNIT, TABLE_S_MAX, coupling_acc,
                                       self.y, self.yd, self.ydd)
            self.t += dt
            return self.y, self.yd, self.ydd
        alpha, beta = self.alpha, self.beta
        s = self._s
        k = math.exp(-self.alpha_k * s)
        table = self._table
        if table is None and self.fitted:
            table = self._forcing_table()  # built once per fit, on the first tick
        pos = s * TABLE_STEPS_PER_UNIT
        i = int(pos)
        if table is not None and i < TABLE_S_MAX * TABLE_STEPS_PER_UNIT:
            frac = pos - i
            base = i * n
        else:
            table = None
        extra = coupling.coupling(y, yd) if coupling is not None else None
        inv_tau2 = 1.0 / (tau * tau)
        ab = alpha * beta
        gain_g = 1.0 - math.exp(-self.alpha_g * dt / tau)
        for j in range(n):
            f = 0.0
            if table is not None:
                a = table[base + j]
                f = a + (table[base + n + j] - a) * frac
            acc = (alpha * (beta * (g[j] - y[j]) - tau * yd[j]) - ab * (g[j] - y0[j]) * k + f) * inv_tau2
            if extra is not None:
                acc += extra[j]
            if coupling_acc is not None:
                acc += coupling_acc[j]
            ydd[j] = acc
            v = yd[j] + acc * dt
            yd[j] = v
            y[j] += v * dt
            g[j] += (gt[j] - g[j]) * gain_g
        self._s = s + dt / tau
        self.t += dt
        self.y[:] = y
        self.yd[:] = yd
        self.ydd[:] = ydd
        return self.y, self.yd, self.ydd

    def rollout(
        self,
        dt: float,
        duration: float | None = None,
        *,
        y0: Sequence[float] | np.ndarray | None = None,
        goal: Sequence[float] | np.ndarray | None = None,
        tau: float | None = None,
        coupling: Coupling | None = None,
        on_step: Callable[[int, DMP], Any] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Reset and integrate for ``duration`` [s] (default ``tau``) with ticks of ``dt`` [s].

        ``on_step(i, dmp)`` is called before tick ``i`` (e.g. to move obstacles or the goal).
        Returns ``(t, y, yd, ydd)``, with ``y[0]`` the start state; shapes (S+1,), (S+1, n).
        """
        self.reset(y0, goal, tau=tau)
        duration = self._tau if duration is None else float(duration)
        steps = int(round(duration / dt))
        out_y = np.empty((steps + 1, self.n_dims))
        out_yd = np.empty_like(out_y)
        out_ydd = np.empty_like(out_y)
        out_y[0], out_yd[0], out_ydd[0] = self.y, self.yd, self.ydd
        for i in range(steps):
            if on_step is not None:
                on_step(i, self)
            self.step(dt, coupling=coupling)
            out_y[i + 1] = self._y
            out_yd[i + 1] = self._yd
            out_ydd[i + 1] = self._ydd
        out_ydd[0] = out_ydd[1]
        return np.arange(steps + 1) * dt, out_y, out_yd, out_ydd


def learn_dmp(demo: Any, n_basis: int = 50, **kwargs: Any) -> DMP:
    """Fit a position DMP to a :class:`~qpdual.skills.demonstrations.Demonstration` (errors name its file),
    or to a list of them (:meth:`DMP.fit_many`). ``smoothing`` and ``noise`` go to the fit."""
    fit_args = {k: kwargs.pop(k) for k in ("smoothing", "noise") if k in kwargs}
    demos = list(demo) if isinstance(demo, (list, tuple)) else [demo]
    dmp = DMP(demos[0].dim, n_basis, **kwargs)
    for d in demos[1:]:
        if d.dim != demos[0].dim:
            raise DemonstrationError(d.source, "position", f"{demos[0].dim}-D like {demos[0].source}", f"{d.dim}-D")
    return dmp.fit_many([(d.t, d.position) for d in demos], sources=[d.source for d in demos], **fit_args)
