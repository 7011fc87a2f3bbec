"""Pick-and-place to a new start and goal: the same DMP, generalised (no reteaching).

    python examples/pick_and_place_new_goal.py
"""

from qpdual.sim.runner import run_task
from qpdual.sim.tasks import load_task

task = load_task("pick_and_place_new_goal")
print("start", task.parcel.start.position, "-> goal", task.goal.position)
outcome = run_task(task, "qpdual-skills", out="reports/pick_and_place_new_goal")
error = outcome.metrics["goal_position_error"].value
print(f"parcel {1e3 * error:.1f} mm from the new goal; success: {outcome.metrics.success}")
