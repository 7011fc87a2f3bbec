"""Quaternion DMPs (Ude 2014): reproduction, new goal, unit norm, goal change."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.skills.demonstrations import DemonstrationError
from qpdual.skills.demonstrator import minimum_jerk
from qpdual.skills.quaternion_dmp import QuaternionDMP, quat_angle, rotvec_to_quat


@pytest.fixture(scope="module")
def orientation_demo() -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 2.0, 1000)
    mj = minimum_jerk(t / 2.0)
    r0, r1 = np.array([0.1, 0.2, -0.1]), np.array([1.0, -0.5, 0.8])
    rv = r0 + mj[:, None] * (r1 - r0) + (0.3 * np.sin(np.pi * mj) ** 2)[:, None] * np.array([0.0, 0.0, 1.0])
    return t, rotvec_to_quat(rv)


def test_quaternion_dmp_reproduces_its_demonstration_within_half_a_degree(orientation_demo):
    t, q = orientation_demo
    dmp = QuaternionDMP(50).fit(t, q)
    _, out, _ = dmp.rollout(t[1] - t[0])
    err = np.degrees(quat_angle(out[: t.size], q))
    assert err.max() <= 0.5
    assert np.degrees(quat_angle(q[0], q[-1])) > 50  # a real rotation was learned


@pytest.mark.parametrize("goal_rotvec", [[-1.0, 1.0, 2.0], [0.1, 0.2, -0.1], [2.5, 0.0, 0.0]])
def test_quaternion_dmp_reaches_a_new_goal_within_a_tenth_of_a_degree_on_the_unit_sphere(orientation_demo, goal_rotvec):
    t, q = orientation_demo
    dmp = QuaternionDMP(50).fit(t, q)
    goal = rotvec_to_quat(np.array(goal_rotvec))
    _, out, omega = dmp.rollout(0.002, duration=6.0, goal=goal)
    assert np.degrees(quat_angle(out[-1], goal)) <= 0.1
    assert np.max(np.abs(np.linalg.norm(out, axis=1) - 1.0)) <= 1e-9
    assert np.linalg.norm(omega[-1]) <= 1e-3


def test_quaternion_goal_change_mid_run_is_continuous(orientation_demo):
    t, q = orientation_demo
    dmp = QuaternionDMP(50).fit(t, q)
    dmp.reset()
    goal = rotvec_to_quat(np.array([0.0, 1.2, 0.0]))
    omegas = []
    for i in range(3000):
        if i == 300:
            dmp.set_goal(goal)
        omegas.append(dmp.step(0.002)[1].copy())
    domega = np.linalg.norm(np.diff(omegas, axis=0), axis=1)
    assert domega[298:302].max() <= 2.0 * domega[250:298].max() + 1e-9
    assert np.degrees(quat_angle(dmp.q, goal)) <= 0.1


def test_quaternion_dmp_rejects_non_unit_quaternions():
    t = np.linspace(0, 1, 200)
    q = np.tile([2.0, 0.0, 0.0, 0.0], (200, 1))
    with pytest.raises(DemonstrationError) as info:
        QuaternionDMP(20).fit(t, q, source="rot.csv")
    assert info.value.field == "orientation" and "rot.csv" in str(info.value)
