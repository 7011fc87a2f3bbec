"""Merging absolute and relative primitive skills into hand velocities (``eq:merge``).

This module is the one place where the paper's equation lives:

.. math::

    \\begin{bmatrix} \\dot x_L \\\\ \\dot x_R \\end{bmatrix}
    = G^T \\sum_{j=1}^{J} w_j\\, \\dot x_{o_j}
      + \\sum_{k=1}^{K} w_k \\begin{bmatrix} \\dot x_{C_{L,k}} \\\\ \\dot x_{C_{R,k}} \\end{bmatrix}
    \\qquad \\text{(eq:merge)}

- :math:`\\dot x_{o_j}` (6,): object-frame velocity of absolute skill ``j`` (pick-and-place
  dynamics, obstacle avoidance), twist of the object centre.
- :math:`\\dot x_{C_{i,k}}` (6,): velocity of hand ``i`` asked by relative skill ``k``
  (grasp maintenance).
- :math:`w_j, w_k` (dimensionless): skill selection weights.
- :math:`G = [G_L\\; G_R]` from :mod:`qpdual.dual_arm.grasp_matrix`.

All twists follow the convention of :mod:`qpdual.dual_arm.grasp_matrix`: linear first
(m/s), angular second (rad/s), root-frame axes, velocity of the frame origin.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from qpdual.dual_arm.grasp_matrix import contact_velocity


def merge_object_velocities(object_velocities: Sequence[np.ndarray], weights: Sequence[float],
                            out: np.ndarray | None = None) -> np.ndarray:
    """:math:`\\sum_j w_j \\dot x_{o_j}` (6,), the absolute half of eq:merge."""
    if len(object_velocities) != len(weights):
        raise ValueError(
            f"weights: expected one weight per absolute skill ({len(object_velocities)}), "
            f"got {len(weights)}"
        )
    if out is None:
        out = np.zeros(6)
    if len(object_velocities) == 1 and weights[0] == 1.0:  # the common case, no arithmetic
        out[:] = object_velocities[0]
        return out
    out[:] = 0.0
    for velocity, weight in zip(object_velocities, weights):
        out += weight * velocity
    return out


def merge_hand_velocities(object_velocities: Sequence[np.ndarray], object_weights: Sequence[float],
                          relative_velocities: Sequence[np.ndarray], relative_weights: Sequence[float],
                          left_offset: np.ndarray, right_offset: np.ndarray,
                          out: np.ndarray | None = None) -> np.ndarray:
    """eq:merge: the two hands' 6-D velocity commands, stacked ``[x_dot_L, x_dot_R]`` (12,).

    Parameters
    ----------
    object_velocities, object_weights:
        Absolute skills :math:`\\dot x_{o_j}` (each (6,)) and weights :math:`w_j`.
    relative_velocities, relative_weights:
        Relative skills, each (12,) ``[x_dot_{C_L,k}, x_dot_{C_R,k}]``, and weights
        :math:`w_k`.
    left_offset, right_offset:
        :math:`r_L, r_R`: object origin to contact point, root axes (m).
    """
    if len(relative_velocities) != len(relative_weights):
        raise ValueError(
            f"relative_weights: expected one weight per relative skill "
            f"({len(relative_velocities)}), got {len(relative_weights)}"
        )
    if out is None:
        out = np.empty(12)
    object_velocity = merge_object_velocities(object_velocities, object_weights)
    contact_velocity(object_velocity, left_offset, out[:6])
    contact_velocity(object_velocity, right_offset, out[6:])
    for velocity, weight in zip(relative_velocities, relative_weights):
        out += weight * velocity
    return out
