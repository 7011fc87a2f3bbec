"""Merging absolute and relative primitive skills into hand references (``eq:merge``).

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

The pieces, each a function (``out=`` buffers, so that a control loop allocates nothing):

1. :func:`merge_object_velocities`: the absolute half, :math:`\\dot x_o = \\sum_j w_j
   \\dot x_{o_j}`.
2. :func:`merge_relative_velocities`: the relative half, :math:`\\dot x_C = \\sum_k w_k
   \\dot x_{C_k}` (12,).
3. :func:`project_on_grasp_axis`: with the closed chain, the hands may only move along
   the grasp axis relative to the object.
4. :func:`integrate_grasp_offsets`: the relative motion moves the contact points on the
   object, :math:`r_i \\leftarrow r_i + \\Delta t\\, R_o^T v_{C_i}`.
5. :func:`hand_twist`: :math:`\\dot x_i = G_i^T \\dot x_o + \\dot x_{C_i}`.

:class:`GraspMerge` chains 3-5 on one grasp's state and writes the hands' reference poses
and twists; it is the specification of the C kernel ``references`` (``_kernels.c``),
which reads and updates the same state buffer :attr:`GraspMerge.data`
(``tests/control/test_kernels.py`` checks both to 1e-12).

All twists follow the convention of :mod:`qpdual.dual_arm.grasp_matrix`: linear first
(m/s), angular second (rad/s), root-frame axes, velocity of the frame origin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from qpdual.dual_arm.grasp_matrix import contact_velocity

#: Layout of :attr:`GraspMerge.data` (30,), the grasp state the C kernel ``references``
#: reads and updates: the grasp offsets :math:`r_L, r_R` (object frame, m), the hands'
#: rotations in the object frame :math:`{}^oR_L, {}^oR_R` (row-major), the grasp axis in
#: the object frame, and 3 unused entries.
GRASP_DATA_FIELDS = {"offsets": (0, (2, 3)), "rotations": (6, (2, 3, 3)),
                     "axis": (24, (3,))}
GRASP_DATA_SIZE = 30



@dataclass(frozen=True)
class MergeWeights:
    """The eq:merge weights of a phase: absolute :math:`w_j` of ``task_dynamics`` and of the
    ``obstacle_avoidance`` coupling, relative :math:`w_k` of ``grasp_maintenance`` (all >= 0)."""

    task_dynamics: float = 0.0
    obstacle_avoidance: float = 0.0
    grasp_maintenance: float = 0.0


class HandTargets(Protocol):
    """Where :meth:`GraspMerge.hand_references` writes (in place): the hands' reference
    positions (3,) m, rotations (3, 3) and eq:merge twists (6,), root frame. A
    :class:`qpdual.control.config.HandReferences` is one."""

    left_position: np.ndarray
    left_rotation: np.ndarray
    left_velocity: np.ndarray
    right_position: np.ndarray
    right_rotation: np.ndarray
    right_velocity: np.ndarray


def merge_object_velocities(object_velocities: Sequence[np.ndarray], weights: Sequence[float],
                            out: np.ndarray | None = None) -> np.ndarray:
    """:math:`\\dot x_o = \\sum_j w_j \\dot x_{o_j}` (6,), the absolute half of eq:merge
    (zero without skill)."""
    if len(object_velocities) != len(weights):
        raise ValueError(
            f"weights: expected one weight per absolute skill ({len(object_velocities)}), "
            f"got {len(weights)}"
        )
    return _weighted_sum(object_velocities, weights, np.zeros(6) if out is None else out)


def merge_relative_velocities(relative_velocities: Sequence[np.ndarray],
                              weights: Sequence[float],
                              out: np.ndarray | None = None) -> np.ndarray:
    """:math:`\\dot x_C = \\sum_k w_k [\\dot x_{C_{L,k}};\\, \\dot x_{C_{R,k}}]` (12,), the
    relative half of eq:merge (zero without skill)."""
    if len(relative_velocities) != len(weights):
        raise ValueError(
            f"relative_weights: expected one weight per relative skill "
            f"({len(relative_velocities)}), got {len(weights)}"
        )
    return _weighted_sum(relative_velocities, weights, np.zeros(12) if out is None else out)


def _weighted_sum(velocities: Sequence[np.ndarray], weights: Sequence[float],
                  out: np.ndarray) -> np.ndarray:
    if not velocities:
        out.fill(0.0)
        return out
    if weights[0] == 1.0:  # the common case: a copy
        out[:] = velocities[0]
    else:
        np.multiply(velocities[0], weights[0], out=out)
    for index in range(1, len(velocities)):
        out += weights[index] * velocities[index]
    return out


def project_on_grasp_axis(relative_twist: np.ndarray, grasp_axis: np.ndarray,
                          out: np.ndarray | None = None) -> np.ndarray:
    """The closed chain's relative motion (12,): each hand's linear velocity projected on
    the unit grasp axis :math:`a` (root axes), its angular velocity dropped,

    .. math:: v_{C_i} \\leftarrow a\\, a^T v_{C_i}, \\qquad \\omega_{C_i} \\leftarrow 0,

    since the hard closed chain only lets the hands move along :math:`a` relative to each
    other. ``out`` may be ``relative_twist`` itself (in place)."""
    if out is None:
        out = np.empty(12)
    hands = relative_twist.reshape(2, 6)
    projected = out.reshape(2, 6)
    along = hands[:, :3] @ grasp_axis  # (a^T v_{C_L}, a^T v_{C_R})
    np.multiply(along[:, None], grasp_axis, out=projected[:, :3])
    projected[:, 3:] = 0.0
    return out


def integrate_grasp_offsets(offsets: np.ndarray, relative_twist: np.ndarray,
                            object_rotation: np.ndarray, dt: float) -> np.ndarray:
    """Move the contact points on the object by the relative motion over ``dt`` (s), in
    place: :math:`r_i \\leftarrow r_i + \\Delta t\\, R_o^T v_{C_i}` with ``offsets`` (2, 3)
    the rows :math:`r_L, r_R` in the object frame (m) and :math:`v_{C_i}` the linear parts
    of ``relative_twist`` (12,, root axes). Returns ``offsets``."""
    linear = relative_twist.reshape(2, 6)[:, :3]
    offsets += dt * (linear @ object_rotation)  # row i: (R_o^T v_{C_i})^T
    return offsets


def hand_twist(object_twist: np.ndarray, relative_twist: np.ndarray, offset: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
    """eq:merge for hand :math:`i` with the sums done: :math:`\\dot x_i = G_i^T \\dot x_o +
    \\dot x_{C_i}` (6,). ``object_twist`` :math:`\\dot x_o` (6,), ``relative_twist``
    :math:`\\dot x_{C_i}` (6,), ``offset`` :math:`r_i`, object origin to contact point,
    root axes (m)."""
    out = contact_velocity(object_twist, offset, out)
    out += relative_twist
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
    if out is None:
        out = np.empty(12)
    object_twist = merge_object_velocities(object_velocities, object_weights)
    relative = merge_relative_velocities(relative_velocities, relative_weights)
    hand_twist(object_twist, relative[:6], left_offset, out[:6])
    hand_twist(object_twist, relative[6:], right_offset, out[6:])
    return out


class GraspMerge:
    """eq:merge on one grasp: the hands' reference poses and twists from the object's.

    The state is the grasp: the contact offsets :math:`r_L, r_R` and the hands' rotations
    :math:`{}^oR_L, {}^oR_R` in the object frame, and the grasp axis :math:`a_o` (unit, left
    to right contact, object frame). The relative skills move the offsets
    (:func:`integrate_grasp_offsets`); the rotations and the axis stay those of the grasp.
    One tick (:meth:`hand_references`), with the object's reference pose
    :math:`(p_o, R_o)` and the summed twists :math:`\\dot x_o`, :math:`\\dot x_C`:

    .. math::

        \\dot x_C &\\leftarrow \\text{closed chain: } v_{C_i} \\leftarrow a a^T v_{C_i},\\;
                   \\omega_{C_i} \\leftarrow 0, \\quad a = R_o a_o \\\\
        r_i &\\leftarrow r_i + \\Delta t\\, R_o^T v_{C_i} \\\\
        p_i &= p_o + R_o r_i, \\qquad R_i = R_o\\, {}^oR_i \\\\
        \\dot x_i &= G_i^T \\dot x_o + \\dot x_{C_i}
                  \\quad (G_i \\text{ built on } R_o r_i) \\qquad \\text{(eq:merge)}

    Parameters
    ----------
    left_in_object, right_in_object:
        (4, 4) poses of the hands (contact frames) in the object frame (m).
    grasp_axis:
        (3,) unit grasp axis in the object frame.
    closed_chain:
        Project the relative motion on the grasp axis (``config.closed_chain`` not
        ``"off"``).

    :attr:`data` (30,) holds the state in the layout :data:`GRASP_DATA_FIELDS` (what the C
    kernel ``references`` reads and updates in place); :attr:`offsets`,
    :attr:`rotations` and :attr:`axis` are views into it.
    """

    def __init__(self, left_in_object: np.ndarray, right_in_object: np.ndarray,
                 grasp_axis: np.ndarray, *, closed_chain: bool = True):
        self.data = np.zeros(GRASP_DATA_SIZE)
        views = {name: self.data[start:start + int(np.prod(shape))].reshape(shape)
                 for name, (start, shape) in GRASP_DATA_FIELDS.items()}
        #: :math:`r_L, r_R` (2, 3), object frame (m).
        self.offsets: np.ndarray = views["offsets"]
        #: :math:`{}^oR_L, {}^oR_R` (2, 3, 3).
        self.rotations: np.ndarray = views["rotations"]
        #: :math:`a_o` (3,), object frame.
        self.axis: np.ndarray = views["axis"]
        self.closed_chain = bool(closed_chain)
        self._grasp = (np.array(left_in_object, dtype=float), np.array(right_in_object, dtype=float))
        self.axis[:] = grasp_axis
        self._axis_root = np.zeros(3)
        self._relative = np.zeros(12)
        self._offsets_root = np.zeros((2, 3))
        self.reset()

    def reset(self) -> None:
        """Back to the grasp's offsets (the relative skills' integration restarts)."""
        for hand, pose in enumerate(self._grasp):
            self.offsets[hand] = pose[:3, 3]
            self.rotations[hand] = pose[:3, :3]

    def grasp_axis(self, object_rotation: np.ndarray) -> np.ndarray:
        """:math:`a = R_o a_o` (3,), root axes: a buffer of this object, rewritten by the
        next call."""
        return np.dot(object_rotation, self.axis, out=self._axis_root)

    def hand_references(self, object_position: np.ndarray, object_rotation: np.ndarray,
                        object_twist: np.ndarray, relative_twist: np.ndarray, dt: float,
                        out: HandTargets) -> None:
        """One tick of eq:merge into ``out`` (see the class): ``object_position`` (3,) m and
        ``object_rotation`` (3, 3) the object's reference pose, ``object_twist`` (6,)
        :math:`\\sum_j w_j \\dot x_{o_j}`, ``relative_twist`` (12,) :math:`\\sum_k w_k \\dot
        x_{C_k}` (not modified), ``dt`` (s) the integration step of the offsets (0 on the
        first tick: the offsets stay the grasp's)."""
        relative = self._relative
        if self.closed_chain:
            project_on_grasp_axis(relative_twist, self.grasp_axis(object_rotation), out=relative)
        else:
            relative[:] = relative_twist
        if dt > 0.0:
            integrate_grasp_offsets(self.offsets, relative, object_rotation, dt)
        offsets = np.matmul(self.offsets, object_rotation.T, out=self._offsets_root)  # R_o r_i
        hands = ((out.left_position, out.left_rotation, out.left_velocity),
                 (out.right_position, out.right_rotation, out.right_velocity))
        for hand, (position, rotation, twist) in enumerate(hands):
            np.add(object_position, offsets[hand], out=position)
            np.matmul(object_rotation, self.rotations[hand], out=rotation)
            hand_twist(object_twist, relative[6 * hand:6 * hand + 6], offsets[hand], out=twist)
