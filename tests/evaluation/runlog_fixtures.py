"""Synthetic runs for the evaluation tests: every quantity is known in closed form."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from qpdual.evaluation.log import PHASES, RunLog, RunMetadata
from qpdual.robot import icub

DT = 0.01
#: Phase durations [s] of the synthetic run, in PHASES order.
PHASE_DURATIONS = (0.5, 0.3, 2.0, 0.5, 0.2, 0.5)
START = np.array([-0.28, -0.10, 0.0])
GOAL = np.array([-0.28, 0.10, 0.0])
LIFT = np.array([0.0, 0.0, 0.06])
HAND_OFFSET = np.array([0.0, 0.13, 0.0])
F_D = 5.0
SKILLS = {"task_dynamics": "pick_and_place", "obstacle_avoidance": "reckless", "grasp_maintenance": "grasp_5N"}


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def phase_of(t: float) -> int:
    edges = np.cumsum(PHASE_DURATIONS)
    return int(min(np.searchsorted(edges, t + 1e-9, side="right"), len(PHASES) - 1))


def transport_window() -> tuple[float, float]:
    t0 = sum(PHASE_DURATIONS[:2])
    return t0, t0 + PHASE_DURATIONS[2]


def planned_path(t: np.ndarray, goal: np.ndarray = GOAL, lift: np.ndarray = LIFT) -> np.ndarray:
    """The parcel's planned path: still, then minimum jerk with a sin^2 lift, then still."""
    t0, t1 = transport_window()
    s = minimum_jerk((np.asarray(t) - t0) / (t1 - t0))
    return START + s[:, None] * (goal - START) + (np.sin(np.pi * s) ** 2)[:, None] * lift


def make_log(
    *,
    goal_reached: np.ndarray = GOAL,
    force: Callable[[float, int], float] | None = lambda t, k: F_D,
    drop_at: float | None = None,
    clearance: Callable[[float], float] | None = None,
    chain_error: Callable[[float], tuple[float, float]] = lambda t: (0.5e-3, 0.002),
    slip_rate: float = 0.2e-3,
    tick_time_seed: int = 3,
    q_offset: float = 0.0,
    control_dt: float | None = DT,
    parcel_angle: float = 0.0,
) -> RunLog:
    """A run whose parcel follows :func:`planned_path` towards ``goal_reached``.

    ``force(t, k)`` is palm k's force while held (None: not sensed); ``drop_at`` [s] sets
    the dropped flag from then on and the parcel falls 0.3 m; ``clearance(t)`` [m] or inf.
    """
    meta = RunMetadata(task="synthetic_pick_and_place", seed=11, goal_position=tuple(GOAL),
                       desired_force=F_D, skills=dict(SKILLS), control_dt=control_dt,
                       force_sensing=force is not None)
    n = int(round(sum(PHASE_DURATIONS) / DT)) + 1
    log = RunLog(meta, capacity=n // 3)  # forces the arrays to grow twice
    t_all = np.arange(n) * DT
    path = planned_path(t_all, goal=goal_reached)
    rng = np.random.default_rng(tick_time_seed)
    ticks = rng.uniform(0.2e-3, 0.6e-3, size=n)
    q_nominal = icub.nominal_configuration() + q_offset
    half = parcel_angle / 2
    t_grasp, _ = transport_window()
    t_grasp -= PHASE_DURATIONS[1]
    t_release = sum(PHASE_DURATIONS[:4])
    for i, t in enumerate(t_all):
        ph = phase_of(t)
        held = PHASES[ph] in ("grasp", "transport", "place")
        dropped = drop_at is not None and t >= drop_at
        p = path[i] - (np.array([0.0, 0.0, 0.3]) if dropped else 0.0)
        parcel = np.concatenate([p, [np.cos(half), 0.0, 0.0, np.sin(half)]])
        hands = [np.concatenate([path[i] + sgn * HAND_OFFSET, [1.0, 0.0, 0.0, 0.0]]) for sgn in (-1.0, 1.0)]
        f = None if force is None else [force(t, k) if held and not dropped else 0.0 for k in range(2)]
        closed = PHASES[ph] in ("transport", "place") and not dropped
        log.record(
            t=t, phase=PHASES[ph], parcel_pose=parcel, hand_poses=hands, q=q_nominal,
            desired_pose=np.concatenate([planned_path(np.array([t]))[0], [1.0, 0.0, 0.0, 0.0]]),
            contact_force=f,
            clearance=np.inf if clearance is None else clearance(t),
            chain_error=chain_error(t) if closed else None,
            tick_time=ticks[i], status=0,
            slip=[slip_rate * (t - t_grasp)] * 2 if held and not dropped else None,
            dropped=dropped,
        )
    return log.trim()


@pytest.fixture()
def good_log() -> RunLog:
    return make_log()
