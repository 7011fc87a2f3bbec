"""Pick-and-raise with force-based grasp maintenance, then with the distance fallback.

    python examples/pick_and_raise.py
"""

import numpy as np

from qpdual.sim.closed_loop import RunOptions
from qpdual.sim.runner import run_task

for force_sensing in (True, False):
    outcome = run_task("pick_and_raise", "qpdual-skills", options=RunOptions(force_sensing=force_sensing))
    log = outcome.result.log
    held = log.phase_mask("transport")
    print(f"force sensing {force_sensing}: mean palm force {np.mean(log.contact_force[held]):.2f} N, "
          f"goal error {1e3 * outcome.metrics['goal_position_error'].value:.1f} mm")
