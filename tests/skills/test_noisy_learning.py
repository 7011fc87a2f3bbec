"""Learning from noisy demonstrations (issue 15, item 1): the minimum-jerk smoothing fit.

Targets: with 1 mm noise at 100 Hz, the commanded peak acceleration <= 1.2x and peak jerk <= 2x
those of the DMP fitted to the noise-free recording, no acceleration step at t = 0 above the
noise-free fit's, and reproduction error well below movement_primitives' on the same raw data.
All demonstrations synthetic and seeded; shapes and seeds differ from the benchmark's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qpdual.skills.demonstrations import Demonstration
from qpdual.skills.demonstrator import SyntheticDemonstrator, reach_path
from qpdual.skills.dmp import DMP, learn_dmp
from qpdual.skills.preprocessing import noise_std, smooth_derivatives
from qpdual.skills.quaternion_dmp import QuaternionDMP, quat_multiply, rotvec_to_quat

RATE = 100.0


def _t(duration: float) -> np.ndarray:
    return np.arange(int(round(duration * RATE)) + 1) / RATE


def shapes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    t = _t(2.2)
    out["lift_rise"] = (t, reach_path(t, np.array([-0.28, -0.09, -0.03]), np.array([-0.26, 0.08, -0.03]), 2.2,
                                      np.array([0.0, 0.0, 0.07]), 0.25))
    t = _t(1.8)
    out["arc"] = (t, reach_path(t, np.array([0.25, -0.12, 0.0]), np.array([0.33, 0.14, 0.02]), 1.8, np.array([0.0, 0.0, 0.05])))
    t = _t(3.0)
    out["slow_raise"] = (t, reach_path(t, np.array([0.3, 0.0, 0.0]), np.array([0.24, 0.02, 0.2]), 3.0, np.array([0.04, 0.0, 0.0])))
    t = _t(1.0)
    out["fast_short"] = (t, reach_path(t, np.array([0.1, 0.1, 0.1]), np.array([0.2, 0.05, 0.15]), 1.0))
    demo, _, _ = SyntheticDemonstrator(7).obstacle_avoidance("conservative", np.array([0.31, 0.02, 0.11]), rate_hz=RATE)
    out["detour"] = (demo.t, demo.position)
    return out


SHAPES = shapes()


def commanded(dmp: DMP, dt: float = 2e-3) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Roll-out (t, y), peak |acceleration| [m/s²], peak |jerk| [m/s³] and |acceleration| after the first tick."""
    t, y, _, ydd = dmp.rollout(dt)
    acc = np.linalg.norm(ydd, axis=1)
    jerk = np.linalg.norm(np.diff(ydd, axis=0), axis=1) / dt
    return t, y, float(acc.max()), float(jerk.max()), float(acc[1])


def rmse(t_ref: np.ndarray, y_ref: np.ndarray, t: np.ndarray, y: np.ndarray) -> float:
    at = np.column_stack([np.interp(t_ref, t, y[:, j]) for j in range(y.shape[1])])
    return float(np.sqrt(np.mean(np.sum((at - y_ref) ** 2, axis=1))))


@pytest.mark.parametrize("shape", sorted(SHAPES))
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_one_mm_noise_commands_no_more_acceleration_jerk_or_start_step_than_the_noise_free_fit(shape, seed):
    t, truth = SHAPES[shape]
    clean = learn_dmp(Demonstration(t=t, position=truth))
    _, _, acc0, jerk0, step0 = commanded(clean)
    noisy = truth + np.random.default_rng(seed).normal(0.0, 1e-3, truth.shape)
    dmp = learn_dmp(Demonstration(t=t, position=noisy, source=f"{shape}-{seed}"))
    rt, ry, acc, jerk, step = commanded(dmp)
    assert acc <= 1.2 * acc0
    assert jerk <= 2.0 * jerk0
    assert step <= step0 + 1e-9  # both start at rest: f(0) = 0 exactly
    assert rmse(t, truth, rt, ry) < 2e-3  # well inside the noise-free path's neighbourhood


def test_the_plain_differences_that_the_smoothing_replaces_do_amplify_the_noise():
    """The same noisy file without smoothing (the old fit): the noise reaches the command."""
    t, truth = SHAPES["arc"]
    clean = DMP(3, 50).fit(t, truth, smoothing="none")
    _, _, acc0, jerk0, _ = commanded(clean)
    noisy = truth + np.random.default_rng(3).normal(0.0, 1e-3, truth.shape)
    _, _, acc, jerk, step = commanded(DMP(3, 50).fit(t, noisy, smoothing="none"))
    assert acc > 2 * acc0 and jerk > 5 * jerk0 and step > 0.1


def test_fit_without_preprocessing_reproduces_better_than_movement_primitives_on_the_same_raw_file():
    mp_dmp = pytest.importorskip("movement_primitives.dmp")
    for shape in ("arc", "slow_raise", "detour"):
        t, truth = SHAPES[shape]
        noisy = truth + np.random.default_rng(5).normal(0.0, 1e-3, truth.shape)
        dmp = learn_dmp(Demonstration(t=t, position=noisy))
        rt, ry, _, _, _ = commanded(dmp)
        mp = mp_dmp.DMP(n_dims=3, execution_time=float(t[-1]), dt=float(t[1] - t[0]), n_weights_per_dim=50)
        mp.imitate(t, noisy)
        mp.configure(start_y=noisy[0], goal_y=noisy[-1])
        mt, my = mp.open_loop()
        ours, theirs = rmse(t, truth, rt, ry), rmse(t, truth, mt, my)
        assert ours < 0.5 * theirs, (shape, ours, theirs)


def test_noise_estimate_matches_the_added_noise_and_ignores_the_motion():
    """On 1000 samples the estimator's spread is 5 % (10 % on 220): 20 % is four of its sigmas."""
    t = _t(10.0)[:1000]
    truth = reach_path(t, np.array([-0.28, -0.09, -0.03]), np.array([-0.26, 0.08, -0.03]), 10.0, np.array([0.0, 0.0, 0.07]), 0.25)
    assert np.all(noise_std(truth) < 2e-5)
    for sigma in (5e-4, 2e-3):
        est = noise_std(truth + np.random.default_rng(1).normal(0.0, sigma, truth.shape))
        assert est == pytest.approx(np.full(3, sigma), rel=0.2)


def test_smoothed_motion_rests_exactly_at_both_ends_and_keeps_the_shape():
    t, truth = SHAPES["slow_raise"]
    noisy = truth + np.random.default_rng(2).normal(0.0, 1e-3, truth.shape)
    sm = smooth_derivatives(t, noisy)
    assert sm.rest_start and sm.rest_end
    assert np.all(sm.velocity[[0, -1]] == 0.0) and np.all(sm.acceleration[[0, -1]] == 0.0)
    assert np.sqrt(np.mean(np.sum((sm.position - truth) ** 2, axis=1))) < 0.6e-3  # below the 1.7 mm noise norm
    assert sm.lam > 0


def test_a_recording_that_starts_mid_motion_is_not_forced_to_rest():
    t = _t(2.0)
    truth = np.column_stack([0.2 * t / 2.0 + 0.05 * np.sin(np.pi * t / 2.0), 0.03 * np.sin(2 * np.pi * t / 2.0)])
    sm = smooth_derivatives(t, truth + np.random.default_rng(4).normal(0.0, 1e-3, truth.shape))
    assert not sm.rest_start and not sm.rest_end
    true_v0 = np.array([0.1 + 0.05 * np.pi / 2.0, 0.03 * np.pi])
    assert np.linalg.norm(sm.velocity[0] - true_v0) < 0.25 * np.linalg.norm(true_v0)


def test_uneven_timestamps_are_smoothed_on_their_true_times():
    t0, truth0 = SHAPES["arc"]
    rng = np.random.default_rng(8)
    t = np.sort(np.concatenate([[0.0], t0[1:-1] + rng.uniform(-0.003, 0.003, t0.size - 2), [t0[-1]]]))
    truth = reach_path(t, np.array([0.25, -0.12, 0.0]), np.array([0.33, 0.14, 0.02]), 1.8, np.array([0.0, 0.0, 0.05]))
    clean = learn_dmp(Demonstration(t=t0, position=truth0))
    _, _, acc0, jerk0, _ = commanded(clean)
    dmp = learn_dmp(Demonstration(t=t, position=truth + rng.normal(0.0, 1e-3, truth.shape)))
    _, _, acc, jerk, _ = commanded(dmp)
    assert acc <= 1.2 * acc0 and jerk <= 2.0 * jerk0


def test_fit_info_says_what_the_fit_did():
    t, truth = SHAPES["arc"]
    dmp = learn_dmp(Demonstration(t=t, position=truth + np.random.default_rng(0).normal(0.0, 1e-3, truth.shape)))
    info = dmp.fit_info
    assert info["smoothing"] == "auto" and info["rest_start"] and info["rest_end"]
    assert np.allclose(info["noise_std_m"], 1e-3, rtol=0.25) and info["smoothing_lambda_s6"] > 0


def _orientation_path(t: np.ndarray) -> np.ndarray:
    s = np.clip(t / t[-1], 0, 1)
    mj = s**3 * (10 - 15 * s + 6 * s**2)
    angle = np.radians(30.0) * mj
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    return quat_multiply(rotvec_to_quat(angle[:, None] * axis), np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)]))


def _angular(dmp: QuaternionDMP, dt: float = 2e-3) -> tuple[float, float, float]:
    dmp.reset()
    wd = []
    for _ in range(int(round(dmp.demo_tau / dt))):
        wd.append(dmp.step(dt)[2].copy())
    wd = np.array(wd)
    acc = np.linalg.norm(wd, axis=1)
    return float(acc.max()), float((np.linalg.norm(np.diff(wd, axis=0), axis=1) / dt).max()), float(acc[0])


@pytest.mark.parametrize("seed", [1, 2])
def test_quaternion_dmp_from_noisy_orientations_commands_no_more_angular_acceleration_than_the_clean_fit(seed):
    t = _t(2.0)
    q = _orientation_path(t)
    acc0, jerk0, step0 = _angular(QuaternionDMP(50).fit(t, q))
    noise = np.random.default_rng(seed).normal(0.0, 5e-3, (t.size, 3))  # 5 mrad rotation noise
    noisy = quat_multiply(rotvec_to_quat(noise), q)
    dmp = QuaternionDMP(50).fit(t, noisy)
    acc, jerk, step = _angular(dmp)
    assert acc <= 1.2 * acc0 and jerk <= 2.0 * jerk0 and step <= step0 + 1e-9
    assert dmp.fit_info["rest_start"] and dmp.fit_info["rest_end"]
    raw_acc, _, _ = _angular(QuaternionDMP(50).fit(t, noisy, smoothing="none"))
    assert raw_acc > 2 * acc0  # what the smoothing removes
