"""Dual-arm grasping geometry (paper section "Dual-arm Grasping Geometry").

Velocity convention used everywhere in qpdual
----------------------------------------------
A 6-D velocity (twist) is ``[v, omega]``: **linear first (m/s), angular second (rad/s)**,
both expressed in the robot's root frame axes (``root_link``, world-aligned). ``v`` is
the velocity of the frame's *origin* (the object centre for an object twist, the contact
point / hand origin for a hand twist). This is Pinocchio's ``LOCAL_WORLD_ALIGNED``
convention.

With ``r_i`` the vector from the object frame origin :math:`\\{o\\}` to the contact
point :math:`C_i` (root axes, m), the grasp matrix of end-effector ``i`` is

.. math::

    G_i = \\begin{bmatrix} I_3 & 0 \\\\ \\mathbb{S}(r_i) & I_3 \\end{bmatrix}
    \\in \\mathbb{R}^{6\\times 6}, \\qquad
    \\dot x_{C_i} = G_i^T \\dot x_o,

so :math:`v_{C_i} = v_o - \\mathbb{S}(r_i)\\,\\omega_o = v_o + \\omega_o \\times r_i` and
:math:`\\omega_{C_i} = \\omega_o` (rigid grasp). The global grasp map is
:math:`G = [G_L\\; G_R] \\in \\mathbb{R}^{6\\times 12}`.
"""

from __future__ import annotations

import numpy as np


def skew(vector: np.ndarray) -> np.ndarray:
    """:math:`\\mathbb{S}(r)` with :math:`\\mathbb{S}(r)\\,x = r \\times x` (3x3)."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _as_offset(name: str, offset) -> np.ndarray:
    r = np.asarray(offset, dtype=float)
    if r.shape != (3,):
        raise ValueError(f"{name}: expected a 3-vector (m, root axes), got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{name}: contains NaN or inf: {r}")
    return r


def grasp_matrix(contact_offset) -> np.ndarray:
    """:math:`G_i = [[I, 0], [\\mathbb{S}(r_i), I]]` for one contact (6x6).

    ``contact_offset`` is :math:`r_i`, object origin to contact point, root axes (m).
    """
    r = _as_offset("contact_offset", contact_offset)
    G = np.eye(6)
    G[3:, :3] = skew(r)
    return G


def dual_grasp_matrix(left_offset, right_offset) -> np.ndarray:
    """:math:`G = [G_L\\; G_R]` (6x12), offsets as in :func:`grasp_matrix`."""
    return np.hstack(
        [
            grasp_matrix(_as_offset("left_offset", left_offset)),
            grasp_matrix(_as_offset("right_offset", right_offset)),
        ]
    )


def contact_velocity(object_velocity: np.ndarray, contact_offset: np.ndarray,
                     out: np.ndarray | None = None) -> np.ndarray:
    """:math:`\\dot x_{C_i} = G_i^T \\dot x_o` without forming :math:`G_i` (6,).

    Cheap form for the control loop: :math:`v_C = v_o + \\omega_o \\times r_i`,
    :math:`\\omega_C = \\omega_o`. ``out`` (shape (6,)) is written in place if given.
    """
    if out is None:
        out = np.empty(6)
    vx, vy, vz, wx, wy, wz = object_velocity.tolist()  # scalar math: cheaper than ufuncs
    rx, ry, rz = contact_offset.tolist()
    out[:] = (vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx,
              wx, wy, wz)
    return out
