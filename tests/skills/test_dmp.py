"""Position DMPs: reproduction, generalisation, goal change, temporal scaling, coupling, formulation."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.skills.demonstrations import DemonstrationError
from qpdual.skills.demonstrator import minimum_jerk
from qpdual.skills.dmp import DMP


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def test_fitted_dmp_reproduces_its_demonstration_within_one_millimetre(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    _, out, _, _ = dmp.rollout(t[1] - t[0])
    assert _rmse(out[: t.size], y) <= 1e-3
    assert _rmse(out[: t.size], y) > 0.0  # it is a real roll-out, not a copy


@pytest.mark.parametrize(
    "goal",
    [
        np.array([0.30, 0.15, 0.05]),  # demonstrated goal
        np.array([0.45, 0.30, 0.20]),  # further away
        np.array([0.20, -0.30, 0.00]),  # on the other side of the start
        np.array([0.301, -0.149, 0.05]),  # next to the start
    ],
)
def test_dmp_converges_to_any_new_goal(reach_3d, goal):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    _, out, vel, _ = dmp.rollout(0.002, duration=6.0, goal=goal)
    assert np.linalg.norm(out[-1] - goal) <= 0.5e-3
    assert np.linalg.norm(vel[-1]) <= 1e-3


def test_goal_change_during_execution_has_no_jump_and_reaches_the_new_goal(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    dt = 0.002
    new_goal = np.array([0.40, 0.25, 0.12])
    dmp.reset()
    ys, vs, accs = [], [], []
    for i in range(3000):
        if i == 400:
            dmp.set_goal(new_goal)
        p, v, a = dmp.step(dt)
        ys.append(p.copy()), vs.append(v.copy()), accs.append(a.copy())
    ys, vs, accs = map(np.array, (ys, vs, accs))
    # Step-to-step changes around the switch are as small as elsewhere (no jump).
    dv = np.linalg.norm(np.diff(vs, axis=0), axis=1)
    da = np.linalg.norm(np.diff(accs, axis=0), axis=1)
    assert dv[395:405].max() <= 1.5 * dv[300:395].max() + 1e-9
    # Without the goal filter the acceleration would jump by about alpha*beta*|dg|*(1-k)/tau^2.
    unfiltered_jump = dmp.alpha * dmp.beta * np.linalg.norm(new_goal - y[-1]) * (1 - np.exp(-dmp.alpha_k * 0.4)) / 4.0
    assert da[398:402].max() <= 0.02 * unfiltered_jump
    assert np.linalg.norm(np.diff(ys, axis=0), axis=1).max() <= dt * np.linalg.norm(vs, axis=1).max() + 1e-12
    assert np.linalg.norm(ys[-1] - new_goal) <= 0.5e-3


def test_temporal_scaling_replays_the_same_path_slower(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    _, fast, vfast, _ = dmp.rollout(0.001, tau=2.0)
    _, slow, vslow, _ = dmp.rollout(0.001, tau=4.0)
    # Same path: sample k of the fast run matches sample 2k of the slow run.
    assert np.max(np.linalg.norm(slow[::2][: fast.shape[0]] - fast, axis=1)) <= 0.5e-3
    assert np.max(np.linalg.norm(vslow, axis=1)) == pytest.approx(0.5 * np.max(np.linalg.norm(vfast, axis=1)), rel=0.01)


def test_coupling_acceleration_is_added_at_every_step(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    push = np.array([0.0, 0.0, 0.5])  # m/s^2 upwards
    dmp.reset()
    free = DMP.from_parameters(dmp.parameters)
    free.reset()
    dt = 0.002
    _, _, a_free = free.step(dt)
    _, _, a = dmp.step(dt, coupling_acc=push)
    assert np.allclose(a - a_free, push, atol=1e-12)  # same state: the difference is exactly the push
    for _ in range(99):
        free.step(dt)
        dmp.step(dt, coupling_acc=push)
    # After 0.2 s it is higher, by less than free flight (0.5 a t^2 = 10 mm) because the spring reacts.
    assert 0.3 * 0.01 < dmp.y[2] - free.y[2] < 0.01
    assert np.allclose(dmp.y[:2], free.y[:2], atol=1e-12)


def test_forcing_table_matches_the_exact_rbf_forcing_term(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    table = np.array(dmp._forcing_table()).reshape(-1, 3)
    s = np.linspace(0.0, 1.5, 3001)
    exact = dmp.forcing(s)
    idx = s * 2000
    lo = np.floor(idx).astype(int)
    frac = (idx - lo)[:, None]
    interp = table[lo] * (1 - frac) + table[lo + 1] * frac
    assert np.max(np.abs(interp - exact)) <= 1e-4 * np.max(np.abs(exact))


def _lift_and_return() -> tuple[np.ndarray, np.ndarray]:
    """A 1-D motion that goes up 0.1 m and ends 1 mm from where it started (g - y0 almost 0)."""
    t = np.linspace(0.0, 1.0, 500)
    y = 0.1 * np.sin(np.pi * minimum_jerk(t)) ** 2 + 0.001 * minimum_jerk(t)
    return t, y[:, None]


def test_goal_near_the_start_keeps_the_demonstrated_shape():
    # Ijspeert 2013 would scale the forcing term by (g - y0) = 1 mm: huge weights, and a new goal
    # at the start would flatten the motion to nothing. Pastor 2009 keeps the 0.1 m excursion.
    t, y = _lift_and_return()
    dmp = DMP(1, 30).fit(t, y)
    _, out, _, _ = dmp.rollout(0.001, duration=1.0)
    assert np.max(out) == pytest.approx(np.max(y), abs=1e-3)
    assert np.abs(dmp.weights).max() < 1e3  # weights in metres-ish, not divided by 1 mm
    _, same, _, _ = dmp.rollout(0.001, duration=3.0, goal=[0.0])
    assert np.max(same) == pytest.approx(0.1, abs=2e-3)
    assert abs(same[-1, 0]) <= 0.5e-3


def test_goal_on_the_other_side_of_the_start_does_not_mirror_the_shape():
    t, y = _lift_and_return()
    dmp = DMP(1, 30).fit(t, y)
    _, out, _, _ = dmp.rollout(0.001, duration=3.0, goal=[-0.001])
    # With Ijspeert's (g - y0) scaling the lift would flip into a 0.1 m dip; here it still goes up.
    assert np.max(out) == pytest.approx(0.1, abs=2e-3)
    assert np.min(out) >= -0.0015
    assert abs(out[-1, 0] + 0.001) <= 0.5e-3


def test_dmp_of_any_dimension_works():
    t = np.linspace(0.0, 1.0, 300)
    mj = minimum_jerk(t)
    y = np.outer(mj, np.arange(1, 7) * 0.05)
    dmp = DMP(6, 20).fit(t, y)
    _, out, _, _ = dmp.rollout(t[1] - t[0])
    assert out.shape[1] == 6
    assert np.max(np.abs(out[:300] - y)) <= 1e-3


def test_step_state_is_preallocated_and_returned_in_place(reach_3d):
    t, y = reach_3d
    dmp = DMP(3, 50).fit(t, y)
    dmp.reset()
    a = dmp.step(0.002)
    b = dmp.step(0.002)
    assert a[0] is b[0] and a[1] is b[1] and a[2] is b[2] and a[0] is dmp.y


@pytest.mark.parametrize(
    ("t", "y", "field"),
    [
        (np.zeros(0), np.zeros((0, 3)), "t"),
        (np.linspace(0, 1, 50), np.zeros((50, 3)), "t"),  # too short for 50 basis functions
        (np.linspace(0, 1, 200), np.full((200, 3), 0.2), "position"),  # no motion
        (np.linspace(0, 1, 200), np.vstack([np.full((199, 3), 0.1), [[np.nan, 0, 0]]]), "position"),
        (np.r_[np.linspace(0, 1, 199), 0.5], np.outer(np.linspace(0, 1, 200), [1, 0, 0]), "t"),
        (np.linspace(0, 1, 200), np.zeros((200, 2)), "position"),  # mismatched columns
    ],
)
def test_dmp_fit_rejects_bad_demonstrations_naming_the_field(t, y, field):
    with pytest.raises(DemonstrationError) as info:
        DMP(3, 50).fit(t, y, source="demo.csv")
    assert info.value.field == field
    assert "demo.csv" in str(info.value) and "expected" in str(info.value)
