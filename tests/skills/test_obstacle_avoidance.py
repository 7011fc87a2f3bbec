"""Obstacle avoidance: the coupling term (eq:oa_main, eq:oa_original) and learning gamma, beta."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpdual.skills.demonstrations import DemonstrationError
from qpdual.skills.demonstrator import STYLES, SyntheticDemonstrator, minimum_jerk
from qpdual.skills.dmp import DMP
from qpdual.skills.obstacle_avoidance import (
    ObstacleAvoidance,
    learn_obstacle_avoidance,
    min_clearance,
)
from qpdual.skills.preprocessing import preprocess

OBSTACLE = np.array([0.30, 0.0, 0.135])
DRIFT_OBSTACLE = np.array([0.31, 0.0, 0.12])  # the obstacle of benchmarks/bench_skills.py


def test_coupling_turns_the_velocity_away_from_the_obstacle_in_3d():
    oa = ObstacleAvoidance(1000.0, 20.0 / math.pi)
    y, v, o = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([[1.0, 0.1, 0.0]])
    acc = oa.acceleration(y, v, o)
    theta = math.atan2(0.1, 1.0)
    assert acc @ v == pytest.approx(0.0, abs=1e-12)  # R v is normal to v
    assert acc[1] < 0 and acc[2] == pytest.approx(0.0, abs=1e-15)  # away from the obstacle, in its plane
    assert np.linalg.norm(acc) == pytest.approx(1000.0 * theta * math.exp(-20.0 / math.pi * theta), rel=1e-12)


def test_fast_coupling_matches_the_reference_in_2d_and_3d_with_several_obstacles():
    rng = np.random.default_rng(0)
    oa = ObstacleAvoidance(3000.0, 30.0 / math.pi)
    for dim in (2, 3):
        obstacles = rng.normal(size=(4, dim))
        coupling = oa.coupling_for(obstacles)
        for _ in range(20):
            y, v = rng.normal(size=dim), rng.normal(size=dim)
            ref = oa.acceleration(y, v, obstacles)
            assert np.allclose(coupling.coupling(y.tolist(), v.tolist()), ref, rtol=1e-9, atol=1e-9)


def test_obstacles_can_move_and_appear_mid_run():
    oa = ObstacleAvoidance(1000.0, 20.0 / math.pi)
    coupling = oa.coupling_for(np.array([[1.0, 0.1, 0.0], [5.0, 5.0, 5.0]]))
    coupling.active[1] = False
    y, v = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    first = list(coupling.coupling(y, v))
    coupling.obstacles[0] = [1.0, -0.1, 0.0]  # moved to the other side, in place
    second = list(coupling.coupling(y, v))
    assert second[1] == pytest.approx(-first[1]) and first[1] < 0
    coupling.obstacles[0] = [100.0, 100.0, 0.0]
    coupling.obstacles[1] = [1.0, 0.0, 0.1]
    coupling.active[1] = True  # appears
    third = coupling.coupling(y, v)
    assert third[2] < 0 and abs(third[2]) > 1.0


def test_dmp_with_obstacle_coupling_steers_around_obstacles_in_2d():
    t = np.linspace(0.0, 1.0, 400)
    s = t
    y = np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, [0.3, 0.0])
    dmp = DMP(2, 30).fit(t, y)
    obstacles = np.array([[0.10, 0.004], [0.22, -0.006]])
    _, free, _, _ = dmp.rollout(0.001, 2.0)
    _, avoid, _, _ = dmp.rollout(0.001, 2.0, coupling=ObstacleAvoidance(1000.0, 20 / math.pi).coupling_for(obstacles))
    assert min_clearance(free, obstacles) < 0.007
    assert min_clearance(avoid, obstacles) > 2 * min_clearance(free, obstacles)
    assert np.linalg.norm(avoid[-1] - [0.3, 0.0]) < 1e-3  # still reaches the goal


@pytest.mark.parametrize(
    ("gamma", "beta"), [(1000.0, 20 / math.pi), STYLES["reckless"], STYLES["conservative"]]
)
def test_gamma_beta_from_noise_free_demonstration_come_back_within_five_percent(gamma, beta):
    demonstrator = SyntheticDemonstrator(5)
    free = demonstrator.reach()
    demo, _, _ = demonstrator.obstacle_avoidance("reckless", OBSTACLE, gamma_beta=(gamma, beta))
    fit = learn_obstacle_avoidance(demo, free)
    assert fit.gamma == pytest.approx(gamma, rel=0.05)
    assert fit.beta == pytest.approx(beta, rel=0.05)


def test_paper_log_linear_fit_alone_recovers_parameters_from_clean_1khz_data():
    demonstrator = SyntheticDemonstrator(5)
    free = demonstrator.reach(rate_hz=1000.0)
    demo, _, _ = demonstrator.obstacle_avoidance("reckless", OBSTACLE, gamma_beta=(1000.0, 20 / math.pi), rate_hz=1000.0)
    fit = learn_obstacle_avoidance(demo, free, refine=False)
    assert fit.gamma == pytest.approx(1000.0, rel=0.05)
    assert fit.beta == pytest.approx(20 / math.pi, rel=0.05)


@pytest.mark.parametrize(("drift", "direction", "keep_goal"), [
    (0.0035, [0.0, 0.0, 1.0], False),  # the 3.5 mm, upwards (was +1567 % with the last sample as goal)
    (0.0035, [1.0, 0.0, 0.0], False),  # sideways (was -98 %)
    (0.010, [0.0, 1.0, 0.0], False),  # 10 mm, beyond it, along the reach
    (0.010, [0.0, 0.0, 1.0], True),  # with the goal in the file: the drift itself never mattered
])
def test_a_hand_that_drifts_after_tau_leaves_the_clean_reckless_gamma_within_five_percent(drift, direction, keep_goal):
    """After the skill's duration tau the hand creeps ``drift`` [m] (a minimum-jerk ramp over the
    2 s of settling); a file without a goal then used to give its drifted last sample as the goal."""
    demonstrator = SyntheticDemonstrator(5)
    free = demonstrator.reach()
    demo, true, _ = demonstrator.obstacle_avoidance("reckless", DRIFT_OBSTACLE)
    ramp = minimum_jerk(np.clip((demo.t - 2.0) / 2.0, 0.0, 1.0))
    meta = dict(demo.metadata) if keep_goal else {k: v for k, v in demo.metadata.items() if k != "goal"}
    drifted = demo.with_position(demo.position + drift * ramp[:, None] * np.asarray(direction), metadata=meta)
    fit = learn_obstacle_avoidance(drifted, free)
    assert fit.gamma == pytest.approx(true.gamma, rel=0.05)
    assert fit.beta == pytest.approx(true.beta, rel=0.05)
    goal = fit.diagnostics["goal"]
    assert goal["source"] == ("metadata" if keep_goal else "estimated")
    assert np.linalg.norm(np.array(goal["goal_m"]) - demo.metadata["goal"]) < 2e-5  # 20 um; the last sample is `drift` off
    assert goal["distance_from_last_sample_m"] == pytest.approx(drift, rel=0.01)


NEW_OBSTACLES = [np.array([0.30, -0.06, 0.125]), np.array([0.30, 0.05, 0.13]), np.array([0.30, 0.0, 0.14])]


@pytest.mark.parametrize("seed", [11, 12])
def test_learning_with_2mm_noise_keeps_clearances_and_style_order_on_new_obstacles(seed):
    demonstrator = SyntheticDemonstrator(seed)
    noisy_free = demonstrator.reach(noise_std=0.002, outlier_rate=0.01)
    free, _ = preprocess(noisy_free, cutoff_hz=3.0)  # an obstacle-free reach is slow: smooth harder
    reference = DMP(3, 50).fit(free.t, free.position)
    clearances = {}
    for style in ("reckless", "conservative"):
        demo, true, true_reference = demonstrator.obstacle_avoidance(style, OBSTACLE, noise_std=0.002, outlier_rate=0.01)
        fit = learn_obstacle_avoidance(preprocess(demo, cutoff_hz=5.0)[0], reference)
        learned = fit.skill
        for i, obstacle in enumerate(NEW_OBSTACLES):
            obs = obstacle[None, :]
            want = min_clearance(SyntheticDemonstrator.true_rollout(true_reference, true, obs, 2.0, 100.0, total=4.0), obs)
            got = min_clearance(SyntheticDemonstrator.true_rollout(reference, learned, obs, 2.0, 100.0, total=4.0), obs)
            assert abs(got - want) <= max(0.15 * want, 3e-3), (style, i, got, want, fit)
            clearances[style, i] = got
    for i in range(len(NEW_OBSTACLES)):
        assert clearances["reckless", i] < clearances["conservative", i]


def test_obstacle_that_never_bends_the_motion_is_rejected():
    demonstrator = SyntheticDemonstrator(5)
    free = demonstrator.reach()
    far = np.array([0.30, -3.0, 0.05])  # far behind the start: theta ~ pi, no steering to speak of
    demo, _, _ = demonstrator.obstacle_avoidance("conservative", far)
    with pytest.raises(DemonstrationError) as info:
        learn_obstacle_avoidance(demo, free)
    assert info.value.field == "obstacles" and "nothing to fit" in str(info.value)


def test_demonstration_without_obstacles_is_rejected():
    demonstrator = SyntheticDemonstrator(5)
    free = demonstrator.reach()
    with pytest.raises(DemonstrationError) as info:
        learn_obstacle_avoidance(free, free)
    assert info.value.field == "obstacles"
