"""How similar the robot's behaviour is to the demonstrator's: a KL divergence.

Pairet et al. 2018 (end of "Framework on Humanoid Robot") propose to record samples of the
human's and the robot's approach and to quantify their deviation with the Kullback-Leibler
divergence, and leave the study for future work. This module makes that measure concrete
for object paths (the task-dynamics skill's output).

Formulation
-----------
**Features.** A path :math:`x(t) \\in \\mathbb{R}^n`, :math:`t \\in [t_0, t_1]`, with start
:math:`x_0 = x(t_0)` and goal :math:`g` (its last sample unless given), is described at
normalised time :math:`s = (t - t_0)/(t_1 - t_0) \\in [0, 1]` by three dimensionless
features, with :math:`L = \\lVert g - x_0 \\rVert` and :math:`u = (g - x_0)/L`:

.. math::

    p(s) = \\frac{(x(s) - x_0)^\\top u}{L}                  \\quad\\text{(progress to the goal)}

    d(s) = \\frac{\\lVert (x(s) - x_0) - L\\,p(s)\\,u \\rVert}{L}  \\quad\\text{(lateral deviation)}

    v(s) = \\frac{\\lVert \\mathrm{d}x/\\mathrm{d}s \\rVert}{L}      \\quad\\text{(speed profile)}

so a straight minimum-jerk reach has :math:`p = 10s^3 - 15s^4 + 6s^5`, :math:`d = 0`,
:math:`v = 30 s^2 (1-s)^2`. The features are invariant to translating, rotating and
uniformly scaling the start-goal pair, to the duration and to the sampling rate; they keep
the shape of the path (how far it bends away from the straight line, e.g. around an
obstacle) and its timing (a jerky, stop-and-go or late profile). The path is resampled by
linear interpolation on :math:`M` uniform values :math:`s_j = j/(M-1)` (default
:math:`M = 101`), and :math:`\\mathrm{d}x/\\mathrm{d}s` is taken by central differences
(``numpy.gradient``) on that grid.

**Distributions.** Each agent's behaviour at :math:`s_j` is a Gaussian over the feature
vector :math:`z_j = (p, d, v)(s_j)`. With :math:`K \\ge 1` recorded samples (several
demonstrations or runs), its mean is the sample mean and its covariance the sample
covariance (:math:`K - 1` normalisation; zero for :math:`K = 1`) plus the bandwidth
:math:`\\Sigma_0 = \\mathrm{diag}(\\sigma_p^2, \\sigma_d^2, \\sigma_v^2)`, the resolution below
which behaviours count as the same, like a kernel density estimate's bandwidth. Defaults:
:math:`\\sigma_p = \\sigma_d = 0.05` (5 % of the start-goal distance) and
:math:`\\sigma_v = 0.2` (about 10 % of a minimum-jerk reach's peak speed 1.875).

**Divergence.** The behaviour over the whole motion is the product of the per-time
Gaussians; its KL divergence, divided by :math:`M` so that it does not grow with the
resolution, is the mean of the closed-form Gaussian divergences

.. math::

    D(P \\Vert Q) = \\frac{1}{M} \\sum_{j=1}^{M} \\frac{1}{2}\\Big[
        \\mathrm{tr}(\\Sigma_{Q,j}^{-1} \\Sigma_{P,j})
        + (\\mu_{Q,j} - \\mu_{P,j})^\\top \\Sigma_{Q,j}^{-1} (\\mu_{Q,j} - \\mu_{P,j})
        - 3 + \\ln \\frac{\\det \\Sigma_{Q,j}}{\\det \\Sigma_{P,j}} \\Big],

reported in both directions (demonstrated :math:`\\Vert` robot and robot :math:`\\Vert`
demonstrated) and symmetrised, :math:`J = \\tfrac{1}{2}[D(P\\Vert Q) + D(Q \\Vert P)]` (nats).
With one sample each, :math:`J = \\frac{1}{2M}\\sum_j \\sum_f (\\Delta f_j / \\sigma_f)^2`: half
the mean squared deviation in bandwidth units, so :math:`J = 0.5` means the behaviours
differ by one bandwidth on average. Everything is deterministic (no sampling).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np

from qpdual.evaluation.log import EvaluationError

FEATURE_NAMES: tuple[str, str, str] = ("progress", "lateral", "speed")
#: Default bandwidth (sigma_p, sigma_d, sigma_v), dimensionless (see the module docstring).
DEFAULT_BANDWIDTH: tuple[float, float, float] = (0.05, 0.05, 0.2)
DEFAULT_SAMPLES = 101


class Trajectory(NamedTuple):
    """A recorded path: times ``t`` (T,) [s] and positions ``position`` (T, n) [m]."""

    t: np.ndarray
    position: np.ndarray


@dataclass(frozen=True)
class BehaviourFeatures:
    """The features of one path on the normalised-time grid ``s`` (M,).

    ``values[:, k]`` is feature :data:`FEATURE_NAMES` ``[k]``; ``length`` is the start-goal
    distance L [m], ``duration`` the path's duration [s].
    """

    s: np.ndarray
    values: np.ndarray
    length: float
    duration: float


@dataclass(frozen=True)
class Similarity:
    """KL divergences (nats, per normalised-time sample) between two behaviours.

    ``symmetric`` = (``demo_to_robot`` + ``robot_to_demo``) / 2; ``per_sample`` (M,) is
    the symmetrised divergence at each :math:`s_j` (its mean is ``symmetric``).
    """

    symmetric: float
    demo_to_robot: float
    robot_to_demo: float
    per_sample: np.ndarray
    bandwidth: tuple[float, float, float]
    n_samples: int


def behaviour_features(
    t: Any,
    position: Any,
    *,
    goal: Any | None = None,
    n_samples: int = DEFAULT_SAMPLES,
    source: str = "path",
) -> BehaviourFeatures:
    """Progress, lateral deviation and speed of a path on ``n_samples`` normalised times.

    ``goal`` defaults to the last position. Raises :class:`EvaluationError` for fewer than
    two samples, non-increasing or non-finite times, non-finite positions, or a goal
    closer than 1e-6 m to the start (the features are relative to the start-goal line).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    x = np.asarray(position, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if t.size < 2:
        raise EvaluationError(source, "t", "at least 2 samples", f"{t.size}")
    if x.shape[0] != t.size or x.ndim != 2:
        raise EvaluationError(source, "position", f"shape ({t.size}, n) matching t", f"shape {x.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise EvaluationError(source, "t", "finite, strictly increasing times", "NaN/inf or a non-increasing step")
    if not np.all(np.isfinite(x)):
        raise EvaluationError(source, "position", "finite positions", "NaN or inf")
    if int(n_samples) < 3:
        raise EvaluationError(source, "n_samples", "at least 3", str(n_samples))
    x0 = x[0]
    g = x[-1] if goal is None else np.asarray(goal, dtype=float).reshape(-1)
    if g.shape != x0.shape or not np.all(np.isfinite(g)):
        raise EvaluationError(source, "goal", f"{x0.size} finite coordinates", repr(goal))
    length = float(np.linalg.norm(g - x0))
    if length < 1e-6:
        raise EvaluationError(source, "goal",
                              "a goal at least 1e-6 m from the start (features are relative to the "
                              "start-goal line)", f"distance {length:.3g} m")
    u = (g - x0) / length
    duration = float(t[-1] - t[0])
    s_data = (t - t[0]) / duration
    s = np.linspace(0.0, 1.0, int(n_samples))
    xs = np.column_stack([np.interp(s, s_data, x[:, k]) for k in range(x.shape[1])])
    rel = xs - x0
    along = rel @ u
    progress = along / length
    lateral = np.linalg.norm(rel - along[:, None] * u[None, :], axis=1) / length
    speed = np.linalg.norm(np.gradient(xs, s, axis=0), axis=1) / length
    return BehaviourFeatures(s=s, values=np.column_stack([progress, lateral, speed]), length=length, duration=duration)


def _as_trajectories(paths: Any, name: str) -> list[Any]:
    if hasattr(paths, "t") and hasattr(paths, "position"):
        return [paths]
    if isinstance(paths, (list, tuple)) and paths and all(hasattr(p, "t") and hasattr(p, "position") for p in paths):
        return list(paths)
    raise EvaluationError(name, "paths",
                          "an object with .t and .position (Trajectory, Demonstration) or a "
                          "non-empty list of them", type(paths).__name__)


def _gaussians(features: list[BehaviourFeatures], bandwidth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-time mean (M, 3) and covariance (M, 3, 3) of K feature samples, plus Sigma_0."""
    z = np.stack([f.values for f in features])  # (K, M, 3)
    mean = z.mean(axis=0)
    cov = np.zeros((z.shape[1], 3, 3))
    if z.shape[0] > 1:
        dz = z - mean[None]
        cov = np.einsum("kmi,kmj->mij", dz, dz) / (z.shape[0] - 1)
    cov += np.diag(bandwidth**2)[None]
    return mean, cov


def gaussian_kl(mean_p: np.ndarray, cov_p: np.ndarray, mean_q: np.ndarray, cov_q: np.ndarray) -> np.ndarray:
    """Closed-form :math:`D(\\mathcal N(\\mu_P, \\Sigma_P) \\Vert \\mathcal N(\\mu_Q, \\Sigma_Q))` (nats).

    Batched over leading axes: means (..., k), covariances (..., k, k).
    """
    k = mean_p.shape[-1]
    inv_q = np.linalg.inv(cov_q)
    diff = mean_q - mean_p
    trace = np.einsum("...ij,...ji->...", inv_q, cov_p)
    maha = np.einsum("...i,...ij,...j->...", diff, inv_q, diff)
    _, logdet_q = np.linalg.slogdet(cov_q)
    _, logdet_p = np.linalg.slogdet(cov_p)
    # clip the round-off of identical distributions (KL >= 0 exactly)
    return np.maximum(0.5 * (trace + maha - k + logdet_q - logdet_p), 0.0)


def kl_similarity(
    demonstrated: Any,
    executed: Any,
    *,
    executed_goal: Any | None = None,
    bandwidth: Sequence[float] = DEFAULT_BANDWIDTH,
    n_samples: int = DEFAULT_SAMPLES,
) -> Similarity:
    """The KL divergence between demonstrated and executed behaviour (module docstring).

    Parameters
    ----------
    demonstrated, executed
        One path or a list of paths each: objects with ``t`` (T,) [s] and ``position``
        (T, n) [m], e.g. :class:`Trajectory` or :class:`qpdual.skills.demonstrations.Demonstration`.
    executed_goal
        The goal the executed paths were sent to (default: each path's last sample). Pass
        the task's goal so that a run that stops short shows as a different behaviour.
    bandwidth
        :math:`(\\sigma_p, \\sigma_d, \\sigma_v)`, dimensionless, all > 0.
    n_samples
        M, the normalised-time resolution.
    """
    bw = np.asarray(bandwidth, dtype=float).reshape(-1)
    if bw.shape != (3,) or not np.all(np.isfinite(bw)) or np.any(bw <= 0):
        raise EvaluationError("kl_similarity", "bandwidth",
                              "3 positive numbers (sigma_p, sigma_d, sigma_v)", repr(bandwidth))
    demos = _as_trajectories(demonstrated, "kl_similarity: demonstrated")
    runs = _as_trajectories(executed, "kl_similarity: executed")
    f_demo = [behaviour_features(d.t, d.position, n_samples=n_samples, source=f"demonstrated[{i}]")
              for i, d in enumerate(demos)]
    f_run = [behaviour_features(r.t, r.position, goal=executed_goal, n_samples=n_samples,
                                source=f"executed[{i}]") for i, r in enumerate(runs)]
    mean_d, cov_d = _gaussians(f_demo, bw)
    mean_r, cov_r = _gaussians(f_run, bw)
    d_to_r = gaussian_kl(mean_d, cov_d, mean_r, cov_r)
    r_to_d = gaussian_kl(mean_r, cov_r, mean_d, cov_d)
    per_sample = 0.5 * (d_to_r + r_to_d)
    return Similarity(
        symmetric=float(per_sample.mean()),
        demo_to_robot=float(d_to_r.mean()),
        robot_to_demo=float(r_to_d.mean()),
        per_sample=per_sample,
        bandwidth=(float(bw[0]), float(bw[1]), float(bw[2])),
        n_samples=int(n_samples),
    )
