r"""The spread of a skill's demonstrations, stored with the skill so that the evaluation can say
whether a run stays inside what the teacher showed.

Several demonstrations of one skill differ in duration, speed and path. Time-normalised
(:math:`s = (t - t_0)/\tau_d \in [0, 1]`, each by its own duration :math:`\tau_d`) and
resampled on :math:`M` uniform values of :math:`s`, they are an array (K, M, n) of smoothed
positions (the fit's minimum-jerk smoothing spline,
:func:`qpdual.skills.preprocessing.smooth_derivatives`, so that what is stored is the spread of the
*motions*, not the sensor noise) and their durations (K,) [s].

:meth:`DemonstrationSpread.trajectories` gives them back as paths with times, which
:func:`qpdual.evaluation.similarity.kl_similarity` takes as its ``demonstrated`` argument: it
models the demonstrated behaviour at each :math:`s_j` as a Gaussian whose covariance is the
demonstrations' sample covariance plus the bandwidth, so a run that stays inside the
demonstrations' spread is similar by construction (its Mahalanobis distance to their mean is
of the order of one), while a single demonstration would call every other demonstrated
variant dissimilar.

Stored in the skill library as plain float arrays of the skill's NPZ (``spread_position``
(K, M, n) [m], ``spread_duration`` (K,) [s]); never pickle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np

from qpdual.skills.demonstrations import DemonstrationError

DEFAULT_SAMPLES = 101


class DemonstratedPath(NamedTuple):
    """A path with times: ``t`` (M,) [s], ``position`` (M, n) [m] (the similarity's input type)."""

    t: np.ndarray
    position: np.ndarray


@dataclass(frozen=True)
class DemonstrationSpread:
    """K time-normalised demonstrations: ``position`` (K, M, n) [m] on ``s`` (M,), ``duration`` (K,) [s]."""

    position: np.ndarray
    duration: np.ndarray

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=float)
        dur = np.asarray(self.duration, dtype=float).reshape(-1)
        if pos.ndim != 3 or pos.shape[0] < 1 or pos.shape[1] < 3 or pos.shape[2] < 1:
            raise ValueError(f"spread_position: expected shape (K, M >= 3, n); got {pos.shape}")
        if dur.shape != (pos.shape[0],) or not np.all(np.isfinite(dur)) or np.any(dur <= 0):
            raise ValueError(f"spread_duration: expected {pos.shape[0]} positive durations [s]; got shape {dur.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("spread_position: expected finite positions")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "duration", dur)

    @property
    def n_demonstrations(self) -> int:
        return int(self.position.shape[0])

    @property
    def s(self) -> np.ndarray:
        """Normalised times (M,)."""
        return np.linspace(0.0, 1.0, self.position.shape[1])

    def mean(self) -> np.ndarray:
        """Mean time-normalised path (M, n) [m]."""
        return self.position.mean(axis=0)

    def std(self) -> np.ndarray:
        """Per-time standard deviation across the demonstrations (M, n) [m] (0 for one demonstration)."""
        return self.position.std(axis=0, ddof=1) if self.n_demonstrations > 1 else np.zeros(self.position.shape[1:])

    def trajectories(self) -> list[DemonstratedPath]:
        """The demonstrations as paths with times (each over its own duration): the ``demonstrated``
        argument of :func:`qpdual.evaluation.similarity.kl_similarity`."""
        s = self.s
        return [DemonstratedPath(s * d, p) for p, d in zip(self.position, self.duration)]

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"spread_position": self.position.copy(), "spread_duration": self.duration.copy()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> DemonstrationSpread | None:
        if "spread_position" not in arrays:
            return None
        return cls(arrays["spread_position"], arrays["spread_duration"])

    @classmethod
    def from_demonstrations(cls, demos: Sequence[Any], *, n_samples: int = DEFAULT_SAMPLES,
                            smooth: bool = True) -> DemonstrationSpread:
        """Time-normalise and resample ``demos`` (objects with ``t``, ``position``, ``source``)."""
        from qpdual.skills.preprocessing import smooth_derivatives

        if not demos:
            raise DemonstrationError("demonstrations", "demonstrations", "at least one demonstration", "none")
        s = np.linspace(0.0, 1.0, int(n_samples))
        dim = demos[0].position.shape[1]
        out = np.empty((len(demos), s.size, dim))
        durations = np.empty(len(demos))
        for k, demo in enumerate(demos):
            if demo.position.shape[1] != dim:
                raise DemonstrationError(demo.source, "position", f"{dim}-D like the other demonstrations",
                                         f"{demo.position.shape[1]}-D")
            t = np.asarray(demo.t, dtype=float)
            y = smooth_derivatives(t, demo.position).position if smooth and t.size >= 10 else demo.position
            durations[k] = float(t[-1] - t[0])
            sd = (t - t[0]) / durations[k]
            out[k] = np.column_stack([np.interp(s, sd, y[:, j]) for j in range(dim)])
        return cls(out, durations)
