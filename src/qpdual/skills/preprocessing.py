"""Preprocessing of demonstrations, as in the paper's iCub obstacle-avoidance experiment.

"The data has been preprocessed in two steps: (i) filtering to remove outliers and
high-frequency noise, and (ii) projecting the filtered information to the 2D space
composed of the two principal components of the data." Here:

- :func:`remove_outliers`: Hampel filter (running median ± k·MAD), outliers replaced by
  linear interpolation of their neighbours;
- :func:`lowpass`: zero-phase Butterworth filter; uneven sampling is resampled to the
  median step, filtered, and interpolated back;
- :func:`project_to_principal_plane`: PCA onto the first two principal components
  (a :class:`PlaneProjection` maps points, obstacles and goals both ways);
- :func:`derivatives`: velocities and accelerations by local polynomial regression on
  the actual (possibly uneven) timestamps, a Savitzky–Golay filter generalised to uneven
  sampling; ``half_window=0`` gives plain second-order finite differences.

All functions are pure: they return new arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qpdual.skills.demonstrations import Demonstration, DemonstrationError


def remove_outliers(
    y: np.ndarray, *, window: int = 7, threshold: float = 4.0, floor: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Hampel filter. A sample is an outlier if any coordinate is further than
    ``threshold * 1.4826 * MAD`` (and more than ``floor`` [m]) from the running median of
    ``2*window+1`` samples. Returns (cleaned copy, boolean outlier mask (T,))."""
    y = np.asarray(y, dtype=float)
    squeeze = y.ndim == 1
    y2 = y[:, None] if squeeze else y
    T = y2.shape[0]
    if T < 3:
        return y.copy(), np.zeros(T, dtype=bool)
    w = min(window, (T - 1) // 2)
    padded = np.pad(y2, ((w, w), (0, 0)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1, axis=0)  # (T, n, 2w+1)
    # the median of an odd window is its middle order statistic (a partition, not a sort)
    med = np.partition(windows, w, axis=2)[:, :, w]
    mad = np.partition(np.abs(windows - med[:, :, None]), w, axis=2)[:, :, w]
    limit = np.maximum(threshold * 1.4826 * mad, floor)
    mask = np.any(np.abs(y2 - med) > limit, axis=1)
    out = y2.copy()
    if np.any(mask) and np.count_nonzero(~mask) >= 2:
        idx = np.arange(T)
        for j in range(y2.shape[1]):
            out[mask, j] = np.interp(idx[mask], idx[~mask], y2[~mask, j])
    return (out[:, 0] if squeeze else out), mask


def lowpass(t: np.ndarray, y: np.ndarray, cutoff_hz: float, *, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``y`` (T, n) sampled at ``t`` [s], cutoff [Hz]."""
    from scipy.signal import butter, sosfiltfilt

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    dt = float(np.median(np.diff(t)))
    nyquist = 0.5 / dt
    if not 0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff_hz: expected a cutoff in (0, {nyquist:.4g}) Hz (Nyquist); got {cutoff_hz}")
    uneven = np.max(np.abs(np.diff(t) - dt)) > 1e-3 * dt
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt) if uneven else t
    y2 = y[:, None] if y.ndim == 1 else y
    yu = np.column_stack([np.interp(grid, t, y2[:, j]) for j in range(y2.shape[1])]) if uneven else y2
    sos = butter(order, cutoff_hz / nyquist, output="sos")
    # Even (mirror) padding over ~one cutoff period: a demonstration starts and ends at rest, so the
    # filtered end points become local averages instead of being pinned to one noisy sample.
    padlen = min(max(3 * (2 * order + 1), int(2.0 / (cutoff_hz * dt))), yu.shape[0] - 1)
    yf = sosfiltfilt(sos, yu, axis=0, padtype="even", padlen=padlen)
    if uneven:
        yf = np.column_stack([np.interp(t, grid, yf[:, j]) for j in range(yf.shape[1])])
    return yf[:, 0] if y.ndim == 1 else yf


def derivatives(t: np.ndarray, y: np.ndarray, *, half_window: int = 0, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Velocity [m/s] and acceleration [m/s²] of ``y`` (T, n) at timestamps ``t`` [s].

    ``half_window = 0``: second-order finite differences (``np.gradient`` on uneven ``t``).
    ``half_window = h > 0``: fit a polynomial of ``order`` to the ``2h+1`` samples around each
    sample (shifted inwards at the ends) on the true timestamps, and differentiate it.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if half_window <= 0:
        yd = np.gradient(y, t, axis=0, edge_order=2)
        return yd, np.gradient(yd, t, axis=0, edge_order=2)
    y2 = y[:, None] if y.ndim == 1 else y
    T = t.size
    w = 2 * half_window + 1
    if T < w or order + 1 > w:
        raise ValueError(f"half_window: expected 2*half_window+1 <= {T} samples and > order {order}; got {half_window}")
    start = np.clip(np.arange(T) - half_window, 0, T - w)
    idx = start[:, None] + np.arange(w)[None, :]
    span = t[idx[:, -1]] - t[idx[:, 0]]
    dt = (t[idx] - t[:, None]) / span[:, None]  # scaled for conditioning
    V = dt[:, :, None] ** np.arange(order + 1)[None, None, :]  # (T, w, p+1)
    gram = np.einsum("twi,twj->tij", V, V)
    rhs = np.einsum("twi,twn->tin", V, y2[idx])
    coef = np.linalg.solve(gram, rhs)  # (T, p+1, n)
    yd = coef[:, 1, :] / span[:, None]
    ydd = 2.0 * coef[:, 2, :] / span[:, None] ** 2
    if y.ndim == 1:
        return yd[:, 0], ydd[:, 0]
    return yd, ydd


@dataclass(frozen=True)
class PlaneProjection:
    """Affine map to the plane of the first principal components: ``coords = (p - mean) @ basis.T``."""

    mean: np.ndarray  # (n,)
    basis: np.ndarray  # (k, n), orthonormal rows
    explained: np.ndarray  # fraction of variance per component (k,)

    def project(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.mean) @ self.basis.T

    def lift(self, coords: np.ndarray) -> np.ndarray:
        return np.asarray(coords, dtype=float) @ self.basis + self.mean


def project_to_principal_plane(y: np.ndarray, n_components: int = 2) -> tuple[np.ndarray, PlaneProjection]:
    """PCA projection of ``y`` (T, n) onto its first ``n_components`` principal components."""
    y = np.asarray(y, dtype=float)
    mean = y.mean(axis=0)
    _, sv, vt = np.linalg.svd(y - mean, full_matrices=False)
    basis = vt[:n_components].copy()
    # Deterministic sign: largest component of each axis positive.
    for i in range(basis.shape[0]):
        if basis[i, np.argmax(np.abs(basis[i]))] < 0:
            basis[i] = -basis[i]
    var = sv**2
    proj = PlaneProjection(mean, basis, var[:n_components] / max(var.sum(), 1e-300))
    return proj.project(y), proj


def preprocess(
    demo: Demonstration,
    *,
    outliers: bool = True,
    cutoff_hz: float | None = None,
    planar: bool = False,
    projection: PlaneProjection | None = None,
) -> tuple[Demonstration, PlaneProjection | None]:
    """The iCub pipeline: outlier removal, low-pass at ``cutoff_hz``, and (``planar``) PCA projection.

    ``projection`` reuses a plane (e.g. the obstacle demonstration's, for its obstacle-free reference).
    Obstacles are projected with the positions. Returns (new demonstration, projection or None).
    """
    y = demo.position
    if outliers:
        y, _ = remove_outliers(y)
    if cutoff_hz is not None:
        rate = (len(demo.t) - 1) / (demo.t[-1] - demo.t[0])
        if not 0.0 < cutoff_hz < 0.5 * rate:
            raise DemonstrationError(demo.source, "t", f"a sampling rate above twice the cutoff {cutoff_hz:g} Hz "
                                     "(the low-pass cutoff, --cutoff)",
                                     f"{rate:.4g} Hz: the cutoff must be in (0, {0.5 * rate:.4g}) Hz")
        try:
            y = lowpass(demo.t, y, cutoff_hz)
        except ValueError as exc:
            raise DemonstrationError(demo.source, "t",
                                     f"a sampling rate above twice the cutoff {cutoff_hz} Hz",
                                     str(exc)) from None
    obstacles = demo.obstacles
    if planar or projection is not None:
        if demo.dim < 3 and projection is None:
            raise DemonstrationError(demo.source, "position",
                                     "3-D or higher positions to project onto a plane",
                                     f"{demo.dim}-D")
        if projection is None:
            y, projection = project_to_principal_plane(y)
        else:
            y = projection.project(y)
        if obstacles is not None:
            obstacles = projection.project(obstacles)
    meta = dict(demo.metadata)
    meta["preprocessed"] = {"outliers": outliers, "cutoff_hz": cutoff_hz, "planar": projection is not None}
    return demo.with_position(y, obstacles=obstacles, metadata=meta), projection


# ----------------------------------------------------------------------------- smoothing differentiator


def noise_std(y: np.ndarray) -> np.ndarray:
    r"""Robust estimate of white measurement noise [units of ``y``] per column of ``y`` (T, n).

    The third difference :math:`\Delta^3 y_i = y_{i+3} - 3y_{i+2} + 3y_{i+1} - y_i` of white noise of
    standard deviation :math:`\sigma` has variance :math:`20\sigma^2`, while a smooth motion's is
    :math:`\dddot y\,\Delta t^3` (about 2 µm for a 2 s, 0.3 m reach at 100 Hz), so
    :math:`\hat\sigma = 1.4826\,\mathrm{MAD}(\Delta^3 y)/\sqrt{20}` (median absolute deviation:
    unaffected by a few outliers).
    """
    y = np.asarray(y, dtype=float)
    y2 = y[:, None] if y.ndim == 1 else y
    if y2.shape[0] < 8:
        return np.zeros(y2.shape[1])
    d3 = np.diff(y2, n=3, axis=0)
    mad = np.median(np.abs(d3 - np.median(d3, axis=0)), axis=0)
    return 1.4826 * mad / math.sqrt(20.0)


@dataclass(frozen=True)
class Smoothed:
    """Result of :func:`smooth_derivatives`: smoothed position, velocity, acceleration (T, n) and
    what was done: the noise estimate ``noise_std`` (n,) [m], the penalty ``lam`` [s^6]
    (0: no smoothing) and whether each end was treated as a rest (``rest_start``, ``rest_end``)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    noise_std: np.ndarray
    lam: float
    rest_start: bool
    rest_end: bool


def _gradient_stencil(t: np.ndarray) -> tuple[np.ndarray | float, np.ndarray, np.ndarray]:
    """Coefficients of ``np.gradient(y, t, axis=0, edge_order=2)`` (second order on uneven ``t``, T >= 3):
    interior rows ``y'_i = cm_i y_{i-1} + c0_i y_i + cp_i y_{i+1}`` as one (3, T-2, 1) array (on a grid
    uniform to 1e-12 of its step ``h``: the float ``1/(2h)`` of the central difference), and the one-sided
    three-point rows of the first and last sample, (3,) each (see :func:`_apply_gradient`)."""
    h0, h1 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    h = float(t[-1] - t[0]) / (t.size - 1)
    inner: np.ndarray | float
    if float(np.abs(h0 - h).max()) <= 1e-12 * h and abs(float(h1[-1]) - h) <= 1e-12 * h:
        inner = 0.5 / h
        return inner, np.array([-1.5 / h, 2.0 / h, -0.5 / h]), np.array([0.5 / h, -2.0 / h, 1.5 / h])
    inner = np.stack([-h1 / (h0 * (h0 + h1)), (h1 - h0) / (h0 * h1), h0 / (h1 * (h0 + h1))])[:, :, None]
    edges = []
    for sign, a, b in ((1.0, t[1] - t[0], t[2] - t[1]), (-1.0, t[-1] - t[-2], t[-2] - t[-3])):
        # one-sided second order: y'(x0) from y(x0), y(x0 + a), y(x0 + a + b)
        edges.append(sign * np.array([-(2 * a + b) / (a * (a + b)), (a + b) / (a * b), -a / (b * (a + b))]))
    return inner, edges[0], edges[1][::-1].copy()


def _apply_gradient(stencil: tuple[np.ndarray | float, np.ndarray, np.ndarray], y: np.ndarray) -> np.ndarray:
    """The derivative of (T, n) ``y`` by the stencil of :func:`_gradient_stencil`."""
    inner, first, last = stencil
    out = np.empty_like(y)
    if isinstance(inner, float):
        np.subtract(y[2:], y[:-2], out=out[1:-1])
        out[1:-1] *= inner
    else:
        out[1:-1] = inner[0] * y[:-2] + inner[1] * y[1:-1] + inner[2] * y[2:]
    out[0] = first @ y[:3]
    out[-1] = last @ y[-3:]
    return out


def _gradient(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``np.gradient(y, t, axis=0, edge_order=2)`` for (T, n) ``y``, T >= 3 (second-order on uneven ``t``)."""
    return _apply_gradient(_gradient_stencil(t), y)


def _at_rest(t: np.ndarray, y: np.ndarray) -> tuple[bool, bool]:
    """Whether the motion rests at its start and at its end.

    It does unless it is clearly under way there: the slope of a straight-line fit over the first
    (last) 5 % of the samples (at least 8) is compared with the peak speed, estimated as the
    largest chord slope over windows of the same length. A minimum-jerk reach gives about 0.02, a
    lift that rises over the first third about 0.1, a motion already under way about 1; the
    threshold is 0.3 (kinesthetic demonstrations start and end at rest; noise of 1 mm at 100 Hz
    moves the ratio by about 0.05).
    """
    T = t.size
    w = min(max(8, T // 20), T)
    chord = y[w - 1:] - y[: T - w + 1]
    span = t[w - 1:] - t[: T - w + 1]
    peak2 = float(((chord * chord).sum(axis=1) / (span * span)).max()) if span.size else 0.0
    if not peak2 > 0:
        return True, True
    # least-squares slope over each end window (both at once): sum (t - mean t) y / sum (t - mean t)^2
    tt = np.array([t[:w], t[T - w:]])
    tt -= tt.sum(axis=1)[:, None] / w
    slope = (tt[:, None, :] @ np.array([y[:w], y[T - w:]]))[:, 0, :]  # (2, n), times sum tt^2
    speed2 = (slope * slope).sum(axis=1) / (tt * tt).sum(axis=1) ** 2
    limit2 = 0.09 * peak2  # (0.3 peak)^2
    return bool(speed2[0] <= limit2), bool(speed2[1] <= limit2)


# Index maps of the corner folds in _jerk_penalty_band: the upper band (offset <= 3) of a 6 x 6 corner
# (3 ghost samples + 3 real ones), and the maps of ghosts onto the end sample.
_CORNER_ROW, _CORNER_COL = (np.array(v) for v in zip(*[(r, c) for c in range(6) for r in range(max(0, c - 3), c + 1)]))
_CORNER_OFF = _CORNER_COL - _CORNER_ROW
_FOLD_START = np.array([[1, 0, 0]] * 4 + [[0, 1, 0], [0, 0, 1]], dtype=float)  # ghosts, y0 -> y0
_FOLD_END = np.array([[1, 0, 0], [0, 1, 0]] + [[0, 0, 1]] * 4, dtype=float)  # y_{T-1}, ghosts -> y_{T-1}
_SMALL_I, _SMALL_J = (np.array(v) for v in zip(*[(i, j) for i in range(3) for j in range(i, 3)]))


def _jerk_penalty_band_general(t: np.ndarray, rest_start: bool, rest_end: bool) -> np.ndarray:
    """Upper banded form (4, T) of :math:`E^\\top D_3^\\top W D_3 E` (see :func:`smooth_derivatives`), any grid."""
    T = t.size
    h = float(t[-1] - t[0]) / (T - 1)  # mean step (the ghost spacing)
    pre = 3 if rest_start else 0
    post = 3 if rest_end else 0
    te = np.concatenate([t[0] - h * np.arange(pre, 0, -1), t, t[-1] + h * np.arange(1, post + 1)])
    rows = te.size - 3
    ne = te.size
    ext = np.zeros((4, ne))  # upper band of D3^T W D3 on the extended grid
    steps = np.diff(t)
    if float(np.max(np.abs(steps - h))) <= 1e-6 * h:
        # uniform grid: D3 = [-1, 3, -3, 1] / h^3 on every row, each row spanning 3h
        coef_u = np.array([-1.0, 3.0, -3.0, 1.0]) / h**3
        for a in range(4):
            for b in range(a, 4):
                ext[3 - (b - a), b: b + rows] += 3.0 * h * coef_u[a] * coef_u[b]
    else:
        # third divided difference times 3! on te[j..j+3]: sum_k 6 y_k / prod_{m != k} (t_k - t_m)
        pts = np.stack([te[k: k + rows] for k in range(4)], axis=1)  # (rows, 4)
        coef = np.empty((rows, 4))
        for k in range(4):
            prod = np.ones(rows)
            for m in range(4):
                if m != k:
                    prod *= pts[:, k] - pts[:, m]
            coef[:, k] = 6.0 / prod
        weight = pts[:, 3] - pts[:, 0]  # each jerk sample stands for the interval it spans
        for a in range(4):
            for b in range(a, 4):
                ext[3 - (b - a), b: b + rows] += weight * coef[:, a] * coef[:, b]
    # E: the ghost samples repeat the end samples; fold the two 6 x 6 corners (constant index maps).
    band = ext[:, pre: pre + T].copy()
    for ghosts, lo, fold, c0 in ((pre, 0, _FOLD_START, 0), (post, ne - post - 3, _FOLD_END, T - 3)):
        if not ghosts:
            continue
        dense = np.zeros((6, 6))
        values = ext[3 - _CORNER_OFF, lo + _CORNER_COL]
        dense[_CORNER_ROW, _CORNER_COL] = values
        dense[_CORNER_COL, _CORNER_ROW] = values
        small = fold.T @ dense @ fold
        band[3 - (_SMALL_J - _SMALL_I), c0 + _SMALL_J] = small[_SMALL_I, _SMALL_J]
    return band



# The uniform grid's penalty in units of 3/h^5: the Toeplitz interior [20, -15, 6, -1] (the upper band's
# rows hold offsets 3, 2, 1, 0) and, per rest flag, the first and last _EDGE columns, which differ from it
# (taken once from the general construction on a grid of unit step).
_EDGE = 6
_INTERIOR = np.array([-1.0, 6.0, -15.0, 20.0])
def _unit_edge_bands(rest_start: bool, rest_end: bool) -> tuple[np.ndarray, np.ndarray]:
    band = _jerk_penalty_band_general(np.arange(4.0 * _EDGE), rest_start, rest_end) / 3.0
    return np.rint(band[:, :_EDGE]), np.rint(band[:, -_EDGE:])


_EDGE_BANDS = {(a, b): _unit_edge_bands(a, b) for a in (False, True) for b in (False, True)}


def _jerk_penalty_band(t: np.ndarray, rest_start: bool, rest_end: bool) -> np.ndarray:
    """Upper banded form (4, T) of :math:`E^\\top D_3^\\top W D_3 E` (see :func:`smooth_derivatives`).

    On a uniform grid (steps within 1e-6 of the mean step :math:`h`, where the general construction
    also uses :math:`h`) every jerk row is :math:`[-1, 3, -3, 1]/h^3` weighted by :math:`3h`, so the
    matrix is :math:`3/h^5` times integers: Toeplitz inside, fixed end columns (:data:`_EDGE_BANDS`);
    it is written directly. Other grids: :func:`_jerk_penalty_band_general`.
    """
    T = t.size
    h = float(t[-1] - t[0]) / (T - 1)
    steps = t[1:] - t[:-1]
    if T < 2 * _EDGE or float(np.max(np.abs(steps - h))) > 1e-6 * h:
        return _jerk_penalty_band_general(t, rest_start, rest_end)
    first, last = _EDGE_BANDS[(bool(rest_start), bool(rest_end))]
    band = np.empty((4, T))
    band[:] = _INTERIOR[:, None]
    band[:, :_EDGE] = first
    band[:, -_EDGE:] = last
    band *= 3.0 / h**5
    return band


#: 16 equally spaced points on [0, 1] (the GCV grids of :func:`smooth_derivatives`).
_GRID16 = np.arange(16) / 15.0


def smooth_derivatives(
    t: np.ndarray,
    y: np.ndarray,
    *,
    noise: float | np.ndarray | None = None,
    rest: tuple[bool, bool] | None = None,
    smoothing_factor: float = 1.0,
    lam: float | None = None,
) -> Smoothed:
    r"""Positions, velocities and accelerations of a noisy demonstration by a penalised smoother.

    The fit of a DMP needs :math:`\dot y` and :math:`\ddot y` (``eq:dmp_1_c`` solved for the forcing
    term); differentiating noisy positions twice amplifies noise by :math:`1/\Delta t^2` (1 mm at
    100 Hz: 10 m/s²), most of all at the one-sided ends. Instead we estimate the motion as the
    discrete *minimum-jerk smoothing spline* (Whittaker-Henderson smoother of order 3):

    .. math::

        \hat z = \arg\min_z \sum_i (y_i - z_i)^2 + \lambda \sum_j w_j\,(D_3 E z)_j^2
               = (I + \lambda E^\top D_3^\top W D_3 E)^{-1} y ,

    with :math:`D_3` the third divided differences on the true timestamps (so :math:`D_3 z` is the
    jerk [m/s³]), :math:`w_j` the interval each spans, and :math:`E` appending three *ghost* samples
    equal to the first (last) sample before (after) the demonstration when it starts (ends) at rest:
    the jerk penalty then also penalises any velocity or acceleration at a resting end, so the
    smoothed motion starts and ends at rest exactly when the demonstration does.

    Why this smoother: minimum jerk is how people move (Flash & Hogan 1985), so the penalty removes
    what is *not* human motion (white noise has its power at high frequency, where jerk grows as
    :math:`f^3`) and keeps the smooth reach; it is a global fit, so it has no one-sided edge stencils
    (a Savitzky-Golay filter's end windows amplify noise); and its system matrix is banded (7
    diagonals), so one solve is O(T).

    The penalty :math:`\lambda` [s^6] minimises generalised cross-validation,
    :math:`\mathrm{GCV}(\lambda) = T\,\lVert y - \hat z_\lambda\rVert^2 / (T - \mathrm{tr}\,H_\lambda)^2`
    (Craven & Wahba 1979; :math:`H_\lambda` the smoother matrix, :math:`\mathrm{tr}\,H_\lambda` its
    degrees of freedom): it needs no noise level, and it is evaluated in the cosine basis, where
    the penalty of a uniform grid is diagonal (eigenvalues
    :math:`\mu_k = \tfrac{3h}{h^6}(2\sin\tfrac{\pi k}{2T})^6`, :math:`h` the median step), on a grid of
    :math:`\lambda` (cut-offs from 0.3 to 0.005 of the sampling rate) refined once; the smoothing itself
    is then one banded solve with the exact penalty. The noise :math:`\hat\sigma` (:func:`noise_std`, or
    ``noise`` [m]) only decides whether there is anything to smooth: below 1e-7 of the motion's
    extent (noise-free data; a quick upper bound, the RMS third difference over :math:`\sqrt{20}`, is
    used when ``noise`` is not given) nothing is. Velocities and accelerations are second-order
    differences of the smooth :math:`\hat z`, set to exactly 0 at a resting end.

    ``rest``: (start, end) at rest, default detected by :func:`_at_rest`. ``Smoothed.noise_std`` is
    then the residual's standard deviation over its degrees of freedom, :math:`\sqrt{r_k^\top r_k/(T -
    \mathrm{tr}\,H)}` per column (``noise`` if given). ``lam`` [s^6]: use this
    penalty instead of choosing one (e.g. to smooth another path exactly as a demonstration was).
    """
    from scipy.linalg.lapack import dpbsv

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    squeeze = y.ndim == 1
    y2 = y[:, None] if squeeze else y
    T = t.size
    if noise is None:
        # a quick upper bound of the noise (RMS third difference / sqrt 20): is there anything to smooth?
        if T >= 8:
            d3 = np.diff(y2, n=3, axis=0)
            sigma = np.sqrt(np.einsum("ij,ij->j", d3, d3) / (20.0 * (T - 3)))
        else:
            sigma = np.zeros(y2.shape[1])
    else:
        sigma = np.broadcast_to(np.asarray(noise, dtype=float), (y2.shape[1],)).copy()
    extent = max(float(np.max(y2.max(axis=0) - y2.min(axis=0))), 1e-300)
    if rest is None:
        rest = _at_rest(t, y2) if T >= 10 else (False, False)
    z = y2.copy()
    if lam is not None:
        if lam > 0 and T >= 8:
            ab = _jerk_penalty_band(t, rest[0], rest[1]) * lam
            ab[-1] += 1.0
            _, z, info = dpbsv(ab, y2, lower=0, overwrite_ab=1)
            if info != 0:  # cannot happen: I + lambda P is positive definite
                raise np.linalg.LinAlgError(f"smoothing system: LAPACK dpbsv info {info}")
    elif T >= 8 and float(np.max(sigma)) > 1e-7 * extent:
        band = _jerk_penalty_band(t, rest[0], rest[1])
        h = float(t[-1] - t[0]) / (T - 1)  # mean step
        # Choose lambda by generalised cross-validation, GCV(lambda) = T |y - z|^2 / (T - edf)^2,
        # evaluated in the cosine basis where the penalty is diagonal for a uniform grid
        # (eigenvalues mu_k = 3h/h^6 (2 sin(pi k / 2T))^6, DCT-II coefficients Y_k): a grid of
        # 64 values costs microseconds; the final smoothing is one banded solve with the true
        # (uneven-time, ghost-rest) penalty.
        from scipy.fft import dct

        coeffs = dct(y2, type=2, norm="ortho", axis=0)
        coeff2 = np.einsum("ij,ij->i", coeffs, coeffs)  # (T,)
        mu = (2.0 * np.sin(np.arange(T) * (np.pi / (2.0 * T)))) ** 6 * (3.0 / h**5)
        lo, hi = (math.log(h**5 / (3.0 * (2.0 * math.sin(math.pi * fh)) ** 6)) for fh in (0.3, 0.005))

        def gcv(log_lam: np.ndarray) -> np.ndarray:
            x = np.exp(log_lam)[:, None] * mu  # (grid, T): lambda mu_k
            shrink = 1.0 / (1.0 + x)
            rss = (x * shrink) ** 2 @ coeff2  # 1 - shrink = lambda mu / (1 + lambda mu)
            return rss / np.maximum(T - shrink.sum(axis=1), 1e-9) ** 2  # (the factor T changes no argmin)

        coarse = lo + (hi - lo) * _GRID16  # steps of ~1.6 in log lambda, then 16 around the best
        i = int(np.argmin(gcv(coarse)))
        a, b = float(coarse[max(i - 1, 0)]), float(coarse[min(i + 1, 15)])
        fine = a + (b - a) * _GRID16
        best = float(fine[int(np.argmin(gcv(fine)))]) + math.log(smoothing_factor)
        lam = math.exp(best)
        ab = band * lam
        ab[-1] += 1.0
        _, z, info = dpbsv(ab, y2, lower=0, overwrite_ab=1)
        if info != 0:  # cannot happen: I + lambda P is positive definite
            raise np.linalg.LinAlgError(f"smoothing system: LAPACK dpbsv info {info}")
        if noise is None:  # the noise the fit found: residual variance over the residual degrees of freedom
            edf = float(np.sum(1.0 / (1.0 + lam * mu)))
            r = y2 - z
            sigma = np.sqrt(np.einsum("ij,ij->j", r, r) / max(T - edf, 1.0))
    stencil = _gradient_stencil(t)
    yd = _apply_gradient(stencil, z)
    ydd = _apply_gradient(stencil, yd)
    for at_rest, i in ((rest[0], 0), (rest[1], -1)):
        if at_rest:
            yd[i] = 0.0
            ydd[i] = 0.0
    if squeeze:
        z, yd, ydd = z[:, 0], yd[:, 0], ydd[:, 0]
    return Smoothed(z, yd, ydd, sigma, 0.0 if lam is None else float(lam), bool(rest[0]), bool(rest[1]))
