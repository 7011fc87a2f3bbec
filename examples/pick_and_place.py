"""Pick-and-place as demonstrated: learn the skills, roll out in MuJoCo, read the metrics.

    python examples/pick_and_place.py
"""

from qpdual.sim.runner import run_task

# Skills missing from the library folder are learned from the bundled demonstrations.
outcome = run_task("pick_and_place", "qpdual-skills", out="reports/pick_and_place")
print(outcome.report.summary)
print("similarity to the demonstration (nats):", outcome.metrics["similarity_kl"].value)
