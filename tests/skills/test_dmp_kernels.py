"""The compiled DMP step and obstacle coupling (qpdual._kernels) against their Python twins.

Same DMP, same demonstration, rolled out side by side: states equal to 1e-12 (the two
paths run the same floating-point operations in the same order; exp and atan2 come from
the same C library).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from qpdual import kernels
from qpdual.skills.dmp import DMP
from qpdual.skills.obstacle_avoidance import ObstacleAvoidance

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason=kernels.UNAVAILABLE_REASON)


def demonstration(seed: int = 0):
    t = np.linspace(0.0, 2.0, 401)
    s = t / t[-1]
    sigma = 10 * s**3 - 15 * s**4 + 6 * s**5
    rng = np.random.default_rng(seed)
    bump = 0.05 * np.sin(np.pi * s)[:, None] * rng.normal(size=3)
    y = np.array([-0.28, -0.1, 0.08]) + sigma[:, None] * np.array([0.0, 0.25, 0.05]) + bump
    return t, y


def pair(n_basis: int = 30):
    t, y = demonstration()
    dmp = DMP(3, n_basis)
    dmp.fit(t, y)
    python = copy.deepcopy(dmp)
    python.kernels = None
    assert type(dmp).kernels is kernels._module
    return dmp, python


@pytest.mark.parametrize("coupled", [False, True], ids=["plain", "coupling_acc"])
def test_dmp_step_equals_python_through_goal_change_and_past_the_table(coupled):
    fast, slow = pair()
    start, goal = np.array([-0.3, -0.1, 0.1]), np.array([-0.25, 0.2, 0.15])
    for d in (fast, slow):
        d.reset(start, goal, tau=1.5)
    rng = np.random.default_rng(1)
    worst = 0.0
    for k in range(6000):  # 9 s at 1.5 ms ticks: s runs past TABLE_S_MAX
        if k == 800:
            for d in (fast, slow):
                d.set_goal(goal + np.array([0.02, -0.03, 0.01]))
        dt = 1e-3 * (1.0 + 0.5 * rng.random())
        acc = rng.normal(0.0, 0.5, 3).tolist() if coupled else None
        a = fast.step(dt, coupling_acc=acc)
        b = slow.step(dt, coupling_acc=acc)
        for x, z in zip(a, b):
            worst = max(worst, float(np.abs(x - z).max()))
        assert fast._s == pytest.approx(slow._s, abs=1e-15)
        assert fast.t == slow.t
    assert worst < 1e-12
    if not coupled:  # converged on the moved goal
        np.testing.assert_allclose(fast.y, goal + np.array([0.02, -0.03, 0.01]), atol=1e-4)
    assert fast._y == pytest.approx(fast.y.tolist(), abs=0)  # lists mirrored into arrays


def test_dmp_step_kernel_checks_its_state():
    fast, _ = pair()
    fast.reset(np.zeros(3), np.ones(3), tau=1.0)
    fast._y.append(0.0)  # a corrupted state is an error, not a wrong answer
    with pytest.raises(ValueError, match="yd: expected a list of 4 floats"):
        fast.step(1e-3)


def test_obstacle_coupling_equals_python_with_moving_and_vanishing_obstacles():
    avoidance = ObstacleAvoidance(gamma=1000.0, beta=20.0 / np.pi)
    fast = avoidance.coupling_for(np.zeros((3, 3)))
    slow = avoidance.coupling_for(np.zeros((3, 3)))
    slow.kernels = None
    rng = np.random.default_rng(2)
    nonzero = 0
    for k in range(500):
        obstacles = rng.normal(0.0, 0.1, (3, 3))
        active = rng.random(3) < 0.7
        for c in (fast, slow):
            c.obstacles[:] = obstacles
            c.active[:] = active
        y = rng.normal(0.0, 0.1, 3).tolist()
        yd = (rng.normal(0.0, 0.2, 3) * (k % 50 != 0)).tolist()  # sometimes at rest
        a = list(fast.coupling(y, yd))
        b = list(slow.coupling(np.array(y), np.array(yd)))
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
        nonzero += any(a)
    assert nonzero > 300


def test_a_stiff_dmp_is_split_into_stable_substeps():
    """alpha = 6870 at 10 ms ticks (found by fuzzing a stored skill: it diverged): the tick is
    split, the roll-out stays bounded and matches a fine-step roll-out; absurd gains are a
    clear error, not a hang."""
    from qpdual.skills.dmp import MAX_SUBSTEPS, stable_substeps

    assert stable_substeps(25.0, 6.25, 0.01, 1.0) == 1
    assert stable_substeps(6870.0, 6870.0 / 4, 0.01, 2.0) == 35
    t, y = demonstration()
    stiff = DMP(3, 30, alpha=6870.0)
    stiff.fit(t, y)
    fine = copy.deepcopy(stiff)
    start, goal = y[0], y[-1] + np.array([0.0, 0.05, 0.0])
    for d in (stiff, fine):
        d.reset(start, goal, tau=2.0)
    for k in range(300):
        a = stiff.step(0.01)[0].copy()
        for _ in range(100):
            b = fine.step(1e-4)[0]
        assert np.all(np.abs(a) < 1.0)
        np.testing.assert_allclose(a, b, atol=2e-3)
    with pytest.raises(ValueError, match="too stiff for this tick"):
        DMP(3, 5, alpha=1e12).step(0.01)
    assert MAX_SUBSTEPS == 1000


def test_a_stiff_quaternion_dmp_is_split_into_stable_substeps():
    from qpdual.skills.quaternion_dmp import QuaternionDMP

    stiff, fine = QuaternionDMP(10, alpha=6870.0), QuaternionDMP(10, alpha=6870.0)
    goal = np.array([np.cos(0.4), 0.0, np.sin(0.4), 0.0])  # (w, x, y, z): 0.8 rad about y
    for d in (stiff, fine):
        d.reset(np.array([1.0, 0.0, 0.0, 0.0]), goal, tau=2.0)
    for k in range(600):
        a = stiff.step(0.01)[0].copy()
        for _ in range(100):
            b = fine.step(1e-4)[0]
        assert abs(np.linalg.norm(a) - 1.0) < 1e-12
        np.testing.assert_allclose(a, b, atol=2e-3)
    assert min(np.linalg.norm(a - goal), np.linalg.norm(a + goal)) < 1e-3
