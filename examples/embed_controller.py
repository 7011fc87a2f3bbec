"""Embed the controller in your own stack: no simulator, your loop, your joint states.

    python examples/embed_controller.py
"""

import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController
from qpdual.dual_arm.skill_sources import GraspMaintenance
from qpdual.control.reachability import grasp_for
from qpdual.dual_arm.rollout import FORCE_KEY, DMPObjectSkill, force_closing_speed
from qpdual.robot import icub
from qpdual.skills.bundled import ensure_library

library = ensure_library("qpdual-skills", ["pick_and_place", "hold"])
transport = DMPObjectSkill(library.load("pick_and_place"))
squeeze = GraspMaintenance(force_closing_speed(library.load("hold")))

centre = np.array([-0.28, -0.07, 0.02])
controller = DualArmController(grasp=grasp_for(centre, width=0.24), skills=[(transport, 1.0), (squeeze, 1.0)],
                               config=ControllerConfig(dt=0.01))

# Your robot would report q, dq and the palm force; here the commands are integrated.
q, dq = icub.nominal_configuration(), np.zeros(17)
for k in range(200):  # bring the hands onto the grasp first
    command, status = controller.step(q, dq, {FORCE_KEY: 8.0}, 0.01 * k)
    q, dq = command.position.copy(), command.velocity.copy()
transport.start(2.0, centre, centre + [0.0, 0.14, 0.0], tau=2.5)
for k in range(200, 500):
    command, status = controller.step(q, dq, {FORCE_KEY: 8.0}, 0.01 * k)
    q, dq = command.position.copy(), command.velocity.copy()
position, _ = controller.object_reference
print("object reference at", position.round(4), "status:", status.message)
print(f"hand errors: left {1e3 * status.left_position_error:.2f} mm, right {1e3 * status.right_position_error:.2f} mm")
