"""SO(3) and 3x3 arithmetic on Python floats, for the per-tick hot path.

A 3x3 numpy product costs ~1-3 us of dispatch for 27 multiplications; the same on
Python floats costs ~0.5 us. Matrices here are nested row lists ``[[r00, r01, r02], ...]``
(what ``ndarray.tolist()`` gives), vectors are 3-lists. Tested against pinocchio's
``log3`` / ``Jlog3`` / ``exp3`` in ``tests/control/test_tasks.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

Mat3 = list  # [[float]*3]*3
Vec3 = list  # [float]*3

#: Below this angle (rad) the series expansions are used: the closed forms lose ~1e-16 /
#: theta^2 to cancellation, the series' truncation error is ~theta^6 (both ~1e-12 here).
_SMALL_ANGLE = 1e-2
#: Above pi minus this (rad) the log falls back to pinocchio's robust branch.
_NEAR_PI = 1e-3


def matmul(a: Mat3, b: Mat3) -> Mat3:
    """:math:`A B`."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return [[a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
             a00 * b02 + a01 * b12 + a02 * b22],
            [a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21,
             a10 * b02 + a11 * b12 + a12 * b22],
            [a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
             a20 * b02 + a21 * b12 + a22 * b22]]


def matmul_bt(a: Mat3, b: Mat3) -> Mat3:
    """:math:`A B^T`."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return [[a00 * b00 + a01 * b01 + a02 * b02, a00 * b10 + a01 * b11 + a02 * b12,
             a00 * b20 + a01 * b21 + a02 * b22],
            [a10 * b00 + a11 * b01 + a12 * b02, a10 * b10 + a11 * b11 + a12 * b12,
             a10 * b20 + a11 * b21 + a12 * b22],
            [a20 * b00 + a21 * b01 + a22 * b02, a20 * b10 + a21 * b11 + a22 * b12,
             a20 * b20 + a21 * b21 + a22 * b22]]


def matmul_at(a: Mat3, b: Mat3) -> Mat3:
    """:math:`A^T B`."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return [[a00 * b00 + a10 * b10 + a20 * b20, a00 * b01 + a10 * b11 + a20 * b21,
             a00 * b02 + a10 * b12 + a20 * b22],
            [a01 * b00 + a11 * b10 + a21 * b20, a01 * b01 + a11 * b11 + a21 * b21,
             a01 * b02 + a11 * b12 + a21 * b22],
            [a02 * b00 + a12 * b10 + a22 * b20, a02 * b01 + a12 * b11 + a22 * b21,
             a02 * b02 + a12 * b12 + a22 * b22]]


def matvec(a: Mat3, v: Vec3) -> Vec3:
    """:math:`A v`."""
    x, y, z = v
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    return [a00 * x + a01 * y + a02 * z, a10 * x + a11 * y + a12 * z,
            a20 * x + a21 * y + a22 * z]


def matvec_t(a: Mat3, v: Vec3) -> Vec3:
    """:math:`A^T v`."""
    x, y, z = v
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    return [a00 * x + a10 * y + a20 * z, a01 * x + a11 * y + a21 * z,
            a02 * x + a12 * y + a22 * z]


def log3_jlog3(R: Mat3) -> tuple[Vec3, Mat3]:
    """:math:`\\theta u = \\log_3(R)` and :math:`J_{\\log}(R)` (pinocchio's ``Jlog3``):

    .. math::

        J_{\\log} = I + \\tfrac12 [\\omega]_\\times
        + \\left(\\frac{1}{\\theta^2} - \\frac{1 + \\cos\\theta}{2\\theta\\sin\\theta}\\right)
        [\\omega]_\\times^2,\\qquad \\omega = \\log_3(R),\\ \\theta = \\|\\omega\\|.
    """
    r0, r1, r2 = R
    cos = 0.5 * (r0[0] + r1[1] + r2[2] - 1.0)
    if cos < -1.0 + 0.5 * _NEAR_PI * _NEAR_PI:  # near pi: pinocchio's robust branch
        array = np.array(R)
        return pin.log3(array).tolist(), pin.Jlog3(array).tolist()
    vx, vy, vz = r2[1] - r1[2], r0[2] - r2[0], r1[0] - r0[1]
    theta = math.acos(cos if cos < 1.0 else 1.0)
    if theta < _SMALL_ANGLE:
        t2 = theta * theta
        half_over_sinc = 0.5 + t2 * (1.0 / 12.0 + t2 * (7.0 / 720.0))  # theta / (2 sin theta)
        coefficient = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0))
    else:
        sin = math.sin(theta)
        half_over_sinc = 0.5 * theta / sin
        coefficient = 1.0 / (theta * theta) - (1.0 + cos) / (2.0 * theta * sin)
    wx, wy, wz = half_over_sinc * vx, half_over_sinc * vy, half_over_sinc * vz
    # [w]x^2 = w w^T - |w|^2 I
    n2 = wx * wx + wy * wy + wz * wz
    c = coefficient
    jlog = [[1.0 + c * (wx * wx - n2), -0.5 * wz + c * wx * wy, 0.5 * wy + c * wx * wz],
            [0.5 * wz + c * wy * wx, 1.0 + c * (wy * wy - n2), -0.5 * wx + c * wy * wz],
            [-0.5 * wy + c * wz * wx, 0.5 * wx + c * wz * wy, 1.0 + c * (wz * wz - n2)]]
    return [wx, wy, wz], jlog


def exp3(w: Vec3) -> Mat3:
    """Rodrigues: :math:`\\exp_3(\\omega) = I + \\frac{\\sin\\theta}{\\theta}[\\omega]_\\times
    + \\frac{1 - \\cos\\theta}{\\theta^2}[\\omega]_\\times^2`."""
    wx, wy, wz = w
    t2 = wx * wx + wy * wy + wz * wz
    if t2 < _SMALL_ANGLE * _SMALL_ANGLE:
        a = 1.0 - t2 * (1.0 / 6.0 - t2 / 120.0)
        b = 0.5 - t2 * (1.0 / 24.0 - t2 / 720.0)
    else:
        theta = math.sqrt(t2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / t2
    return [[1.0 + b * (wx * wx - t2), -a * wz + b * wx * wy, a * wy + b * wx * wz],
            [a * wz + b * wy * wx, 1.0 + b * (wy * wy - t2), -a * wx + b * wy * wz],
            [-a * wy + b * wz * wx, a * wx + b * wz * wy, 1.0 + b * (wz * wz - t2)]]
