"""The KL similarity: ~0 for the same behaviour however it is placed, timed or sampled;
clearly larger for a different path shape or timing; closed form where it can be checked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpdual.evaluation.log import EvaluationError
from qpdual.evaluation.similarity import (
    DEFAULT_BANDWIDTH,
    Trajectory,
    behaviour_features,
    gaussian_kl,
    kl_similarity,
)

START = np.array([0.30, -0.15, 0.05])
GOAL = np.array([0.30, 0.15, 0.05])
LIFT = np.array([0.0, 0.0, 0.06])


def minimum_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def reach(duration=2.0, rate=100.0, start=START, goal=GOAL, lift=LIFT, profile=minimum_jerk, bend=None):
    t = np.arange(int(round(duration * rate)) + 1) / rate
    s = profile(t / duration)
    x = start + s[:, None] * (goal - start) + (np.sin(np.pi * s) ** 2)[:, None] * lift
    if bend is not None:
        x = x + np.exp(-(((s - 0.5) / 0.15) ** 2))[:, None] * bend
    return Trajectory(t, x)


def test_identical_behaviour_gives_zero():
    demo = reach()
    sim = kl_similarity(demo, demo)
    assert sim.symmetric == 0.0 and sim.demo_to_robot == 0.0 and sim.robot_to_demo == 0.0


def test_a_translated_time_scaled_resampled_copy_gives_near_zero():
    demo = reach()
    shift = np.array([-0.6, 0.05, -0.1])
    copy = reach(duration=3.7, rate=270.0, start=START + shift, goal=GOAL + shift)
    assert kl_similarity(demo, copy).symmetric < 1e-4


def test_a_rotated_and_uniformly_scaled_copy_gives_near_zero():
    demo = reach()
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t, x = demo
    copy = Trajectory(t * 0.5, 1.5 * (x - START) @ R.T + np.array([0.1, 0.2, 0.3]))
    assert kl_similarity(demo, copy).symmetric < 1e-12


def test_a_path_bent_around_an_obstacle_gives_a_clearly_larger_value():
    demo = reach()
    bent = reach(bend=np.array([0.06, 0.0, 0.0]))
    value = kl_similarity(demo, bent).symmetric
    assert value > 1.0  # above the metric's default threshold
    assert value > 1e4 * kl_similarity(demo, reach(duration=3.0, rate=50.0)).symmetric


def test_a_jerky_or_late_speed_profile_gives_a_clearly_larger_value():
    demo = reach()
    stop_and_go = reach(profile=lambda s: minimum_jerk(s) + 0.08 * np.sin(4 * np.pi * s))  # surges and pauses
    late = reach(profile=lambda s: minimum_jerk(np.clip(2 * s - 1, 0, 1)))  # waits, then hurries
    assert kl_similarity(demo, stop_and_go).symmetric > 1.0
    assert kl_similarity(demo, late).symmetric > 10.0


def test_the_measure_is_deterministic():
    demo, run = reach(), reach(bend=np.array([0.03, 0.0, 0.0]))
    a, b = kl_similarity(demo, run), kl_similarity(demo, run)
    assert a.symmetric == b.symmetric
    np.testing.assert_array_equal(a.per_sample, b.per_sample)


def test_one_sample_each_reduces_to_half_the_mean_squared_deviation_in_bandwidths():
    # straight constant-speed path vs one whose progress is s^2 (starts slow, ends fast)
    t = np.linspace(0.0, 1.0, 101)
    line = Trajectory(t, np.outer(t, [1.0, 0.0]))
    accelerating = Trajectory(t, np.outer(t**2, [1.0, 0.0]))
    sim = kl_similarity(line, accelerating)
    s = np.linspace(0.0, 1.0, 101)
    h = s[1]
    dp = s - s**2
    speed = 2 * s
    speed[0], speed[-1] = h, 2 - h  # numpy.gradient's one-sided differences at the ends
    dv = 1.0 - speed
    sp, _, sv = DEFAULT_BANDWIDTH
    expected = np.mean(0.5 * ((dp / sp) ** 2 + (dv / sv) ** 2))
    assert sim.symmetric == pytest.approx(expected, rel=1e-12)
    assert sim.demo_to_robot == pytest.approx(sim.robot_to_demo, rel=1e-12)


def test_gaussian_kl_matches_the_one_dimensional_closed_form():
    m0, s0, m1, s1 = 0.3, 0.5, -0.2, 1.5
    expected = math.log(s1 / s0) + (s0**2 + (m0 - m1) ** 2) / (2 * s1**2) - 0.5
    got = gaussian_kl(np.array([m0]), np.array([[s0**2]]), np.array([m1]), np.array([[s1**2]]))
    assert float(got) == pytest.approx(expected, rel=1e-12)


def test_variability_across_several_demonstrations_widens_what_counts_as_similar():
    rng = np.random.default_rng(5)
    demos = [reach(lift=LIFT * (1 + 0.3 * rng.standard_normal()), duration=2 + 0.2 * rng.standard_normal()) for _ in range(6)]
    run = reach(lift=LIFT * 1.4)
    one = kl_similarity(demos[0], run).symmetric
    many = kl_similarity(demos, run).symmetric
    assert many < one


def test_progress_lateral_and_speed_of_a_straight_minimum_jerk_reach():
    f = behaviour_features(*reach(lift=np.zeros(3)))
    s = f.s
    np.testing.assert_allclose(f.values[:, 0], minimum_jerk(s), atol=1e-3)  # resampling error only
    np.testing.assert_allclose(f.values[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(f.values[1:-1, 2], 30 * s[1:-1] ** 2 * (1 - s[1:-1]) ** 2, atol=5e-3)
    assert f.length == pytest.approx(0.3, abs=1e-12) and f.duration == pytest.approx(2.0, abs=1e-12)


def test_an_executed_path_that_stops_short_of_its_goal_is_dissimilar():
    demo = reach()
    short = reach(goal=START + 0.8 * (GOAL - START), lift=0.8 * LIFT)  # the demo shrunk by 0.8
    assert kl_similarity(demo, short).symmetric < 1e-4  # alone, it looks like the demo scaled
    assert kl_similarity(demo, short, executed_goal=GOAL).symmetric > 1.0


def test_bad_paths_raise_errors_naming_the_field():
    demo = reach()
    with pytest.raises(EvaluationError, match=r"executed\[0\]: field 'goal': expected a goal at least 1e-6 m"):
        kl_similarity(demo, Trajectory(demo.t, np.zeros_like(demo.position)))
    with pytest.raises(EvaluationError, match=r"field 't': expected finite, strictly increasing times"):
        kl_similarity(demo, Trajectory(demo.t[::-1], demo.position))
    with pytest.raises(EvaluationError, match=r"field 'position': expected finite positions"):
        kl_similarity(demo, Trajectory(demo.t, np.where(demo.t[:, None] > 1.0, np.nan, demo.position)))
    with pytest.raises(EvaluationError, match=r"field 'bandwidth': expected 3 positive numbers"):
        kl_similarity(demo, demo, bandwidth=(0.05, 0.0, 0.2))
    with pytest.raises(EvaluationError, match=r"field 'paths'"):
        kl_similarity(demo, np.zeros((10, 3)))
