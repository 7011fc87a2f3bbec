"""The paper's synthetic figure: object-frame roll-outs only, no robot, no MuJoCo.

    python examples/object_frame_only.py
"""

from qpdual.sim.runner import run_object_frame
from qpdual.sim.tasks import load_task

print(run_object_frame(load_task("object_frame_only"), "qpdual-skills", "reports/object_frame_only"))
