r"""Grasp maintenance: relative skills that keep both hands in contact with the parcel.

Force form, ``eq:grasp_m`` (section "Grasp Maintenance", after Gams et al. 2014):

.. math:: v_{C_i} = K\,(F_d - F_r)

with the measured contact force :math:`F_r` [N] along the grasp axis, the desired force
:math:`F_d` [N] learned from a demonstration that records contact force, and the gain
:math:`K` [m/(s·N)]. The velocity is along the grasp axis, positive = squeeze inward.

Distance form, ``eq:grasp_m_d`` (when no force is sensed, as in the simulated iCub):

.. math:: v_{C_i} = K\,(D_{d_i} - D_{r_i})

with :math:`D` the distance [m] from the object frame {O} to the contact point :math:`C_i`
and :math:`K` [1/s]; :math:`v` in the paper's sense is along the outward axis {O}→C_i. To give
the controller one convention for both skills, :meth:`DistanceGraspSkill.velocity` returns the
inward velocity :math:`K(D_{r} - D_{d})` (the same equation, sign flipped with the axis):
positive = squeeze inward. :math:`D_d` comes from the parcel geometry and the grasp points;
``squeeze_depth`` [m] sets it slightly inside the surface so the hands press.

These are the learned skills. In the closed loop, :class:`qpdual.dual_arm.grasp_regulation.LoadAwareGrasp`
runs them with the set-point of ``eq:grasp_m`` raised from :math:`F_d` when the parcel's
load needs more squeeze, and with :math:`D_d` of ``eq:grasp_m_d`` measured on the held
parcel (the learned constant only when nothing is measured or declared).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qpdual.skills.demonstrations import Demonstration, DemonstrationError


@dataclass
class ForceGraspSkill:
    """``eq:grasp_m``: ``K`` [m/(s·N)] > 0, ``F_d`` [N] > 0."""

    K: float
    F_d: float
    diagnostics: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.K) and self.K > 0):
            raise ValueError(f"K: expected a positive gain [m/(s*N)]; got {self.K}")
        if not (math.isfinite(self.F_d) and self.F_d > 0):
            raise ValueError(f"F_d: expected a positive desired force [N]; got {self.F_d}")

    def velocity(self, measured_force: float) -> float:
        """Velocity [m/s] along the grasp axis, positive = squeeze inward."""
        return self.K * (self.F_d - measured_force)


@dataclass
class DistanceGraspSkill:
    """``eq:grasp_m_d``: ``K`` [1/s] > 0, ``D_d`` [m] > 0 (distance {O} to contact point)."""

    K: float
    D_d: float
    diagnostics: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.K) and self.K > 0):
            raise ValueError(f"K: expected a positive gain [1/s]; got {self.K}")
        if not (math.isfinite(self.D_d) and self.D_d > 0):
            raise ValueError(f"D_d: expected a positive desired distance [m]; got {self.D_d}")

    def velocity(self, measured_distance: float) -> float:
        """Velocity [m/s] along the grasp axis, positive = squeeze inward (module doc for the sign)."""
        return self.K * (measured_distance - self.D_d)


def learn_force_grasp(demo: Demonstration, *, K: float = 0.002, contact_fraction: float = 0.5) -> ForceGraspSkill:
    """Learn ``F_d`` [N] from a demonstration recording contact force.

    The holding phase is the longest run of samples with force above ``contact_fraction`` times
    the 95th percentile of the force; its middle 80% (away from the squeeze and release ramps)
    gives ``F_d`` as the median force (robust to tremor and spikes).

    Raises
    ------
    DemonstrationError
        No ``force`` column, or no holding phase (no contact / too short).
    """
    src = demo.source
    if demo.force is None:
        raise DemonstrationError(src, "force", "a contact force column 'force' [N]", "none")
    f = demo.force
    peak = float(np.percentile(f, 95))
    if not peak > 0:
        raise DemonstrationError(src, "force", "a positive contact force during the hold",
                                 f"95th percentile {peak:.3g} N")
    on = f > contact_fraction * peak
    best_start, best_len, start = 0, 0, None
    for i, flag in enumerate(np.append(on, False)):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start > best_len:
                best_start, best_len = start, i - start
            start = None
    if best_len < 5:
        raise DemonstrationError(src, "force", "a holding phase of at least 5 samples in contact", f"{best_len}")
    trim = best_len // 10
    hold = f[best_start + trim : best_start + best_len - trim]
    F_d = float(np.median(hold))
    diag = {
        "hold_start_s": float(demo.t[best_start]),
        "hold_duration_s": float(demo.t[best_start + best_len - 1] - demo.t[best_start]),
        "hold_force_std_n": float(np.std(hold)),
    }
    return ForceGraspSkill(K=K, F_d=F_d, diagnostics=diag)


def learn_distance_grasp(
    parcel_width: float,
    grasp_points: np.ndarray,
    *,
    K: float = 5.0,
    squeeze_depth: float = 0.0,
    tolerance: float = 2e-3,
) -> DistanceGraspSkill:
    """``D_d`` [m] from the parcel width [m] along the grasp axis and the grasp points (2, 3) [m]
    in the object frame {O} (left, right). By symmetry :math:`D_{d_L} = D_{d_R}` = half the width
    minus ``squeeze_depth``; the grasp points must lie on the two faces within ``tolerance``.

    Raises
    ------
    DemonstrationError
        Non-positive width, grasp points not (2, 3) finite, not on opposite faces, or asymmetric.
    """
    if not (math.isfinite(parcel_width) and parcel_width > 0):
        raise DemonstrationError("parcel_width", "parcel_width", "a positive width [m]", repr(parcel_width))
    pts = np.asarray(grasp_points, dtype=float)
    if pts.shape != (2, 3) or not np.all(np.isfinite(pts)):
        raise DemonstrationError("grasp_points", "grasp_points",
                                 "a finite (2, 3) array (left, right) in the object frame [m]",
                                 f"shape {pts.shape}")
    if not 0 <= squeeze_depth < parcel_width / 2:
        raise DemonstrationError("squeeze_depth", "squeeze_depth",
                                 f"a depth in [0, {parcel_width / 2}) m", repr(squeeze_depth))
    axis = pts[1] - pts[0]
    span = float(np.linalg.norm(axis))
    if abs(span - parcel_width) > tolerance:
        raise DemonstrationError(
            "grasp_points", "grasp_points",
            f"points on opposite faces, {parcel_width:.4g} m apart (within {tolerance * 1e3:.3g} mm)",
            f"{span:.4g} m apart",
        )
    distances = np.linalg.norm(pts, axis=1)
    if abs(distances[0] - distances[1]) > tolerance:
        raise DemonstrationError(
            "grasp_points", "grasp_points", "symmetric grasp points about the object frame (D_dL = D_dR)",
            f"distances {distances[0]:.4g} m and {distances[1]:.4g} m",
        )
    D_d = 0.5 * parcel_width - squeeze_depth
    diag = {"grasp_axis": (axis / span).tolist(), "grasp_point_distances_m": distances.tolist()}
    return DistanceGraspSkill(K=K, D_d=D_d, diagnostics=diag)
