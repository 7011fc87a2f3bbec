"""Pick-and-raise with an unexpected obstacle, and the skill the report says to reteach.

    python examples/pick_and_raise_obstacle.py
"""

from qpdual.sim.runner import run_task

outcome = run_task("pick_and_raise_obstacle", "qpdual-skills", out="reports/pick_and_raise_obstacle")
print(outcome.report.summary)
for advice in outcome.report.advice:
    print(f"reteach {advice.skill}: qpdual reteach {advice.skill} NEW_DEMO.csv --library qpdual-skills")
