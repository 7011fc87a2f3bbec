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

from dataclasses import dataclass

import numpy as np

from qpdual.skills.demonstrations import Demonstration, DemonstrationError


def remove_outliers(y: np.ndarray, *, window: int = 7, threshold: float = 4.0, floor: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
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
    med = np.median(windows, axis=2)
    mad = np.median(np.abs(windows - med[:, :, None]), axis=2)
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
        try:
            y = lowpass(demo.t, y, cutoff_hz)
        except ValueError as exc:
            raise DemonstrationError(demo.source, "t", f"a sampling rate above twice the cutoff {cutoff_hz} Hz", str(exc)) from None
    obstacles = demo.obstacles
    if planar or projection is not None:
        if demo.dim < 3 and projection is None:
            raise DemonstrationError(demo.source, "position", "3-D or higher positions to project onto a plane", f"{demo.dim}-D")
        if projection is None:
            y, projection = project_to_principal_plane(y)
        else:
            y = projection.project(y)
        if obstacles is not None:
            obstacles = projection.project(obstacles)
    meta = dict(demo.metadata)
    meta["preprocessed"] = {"outliers": outliers, "cutoff_hz": cutoff_hz, "planar": projection is not None}
    return demo.with_position(y, obstacles=obstacles, metadata=meta), projection
