"""Pick-and-place with an obstacle that appears mid-transport, with a headless video.

    MUJOCO_GL=egl python examples/pick_and_place_obstacle.py
"""

import numpy as np

from qpdual.sim.runner import run_task

outcome = run_task("pick_and_place_obstacle", "qpdual-skills", out="reports/pick_and_place_obstacle", video=True)
log = outcome.result.log
for event in log.metadata.obstacle_events:
    print(f"t = {event.t:.2f} s: obstacle {event.kind} at {np.round(event.position, 3)}")
print(f"closest approach {1e3 * np.min(log.clearance):.1f} mm; video: {outcome.video}")
print(outcome.report.summary)
