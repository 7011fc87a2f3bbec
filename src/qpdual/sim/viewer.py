"""Replay a run in MuJoCo's interactive viewer (needs a display; not used headless)."""

from __future__ import annotations

import time

import mujoco

from qpdual.sim.closed_loop import RunResult


def replay_in_viewer(result: RunResult, model: mujoco.MjModel | None = None, speed: float = 1.0) -> None:
    """Play ``result``'s recorded states at ``speed`` times real time until the window closes."""
    import mujoco.viewer

    if model is None:
        raise ValueError("model: pass the run's MjModel (ClosedLoop.scene.model)")
    data = mujoco.MjData(model)
    dt = float(result.log.t[1] - result.log.t[0]) if result.log.size > 1 else 0.01
    with mujoco.viewer.launch_passive(model, data) as viewer:
        while viewer.is_running():
            for qpos, mocap in zip(result.qpos_trace, result.mocap_trace):
                if not viewer.is_running():
                    return
                data.qpos[:] = qpos
                data.mocap_pos[:] = mocap
                mujoco.mj_forward(model, data)
                viewer.sync()
                time.sleep(dt / speed)
            time.sleep(1.0)
