"""Embed the controller in your own stack: no simulator, your loop, your joint states.

    python examples/embed_controller.py                       # the iCub (DH model)
    python examples/embed_controller.py --robot icub-official # icub-models' iCubGazeboV2_5
    python examples/embed_controller.py --robot baxter        # or your own robot.yaml

The robot is a description (a URDF plus a short YAML, :mod:`qpdual.robot.description`):
joint names, limits, hand frames and the ready pose all come from it.
"""

import argparse

import numpy as np

from qpdual import (
    FORCE_KEY,
    ControllerConfig,
    DMPObjectSkill,
    DualArmController,
    GraspMaintenance,
    converge_to,
    ensure_library,
    force_closing_speed,
    grasp_for,
    load_robot,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--robot", default="icub", help="bundled robot name or robot.yaml")
args = parser.parse_args()

robot = load_robot(args.robot)
library = ensure_library("qpdual-skills", ["pick_and_place", "hold"])
transport = DMPObjectSkill(library.load("pick_and_place"))
squeeze = GraspMaintenance(force_closing_speed(library.load("hold")))

centre = robot.demo_grasp_center  # a box the robot reaches with both hands (its description)
grasp = grasp_for(centre, width=robot.demo_grasp_width, robot=robot)
controller = DualArmController(grasp=grasp, skills=[(transport, 1.0), (squeeze, 1.0)],
                               config=ControllerConfig(dt=0.01), robot=robot)

# Your robot would report q, dq and the palm force; here the commands are integrated. It
# starts with its hands at the box: the posture found kinematically from the ready pose,
# hands free (Baxter's grippers turn 180 deg relative to each other on the way).
start = converge_to(grasp, robot.nominal.copy(), lock_torso=False, ticks=800, robot=robot,
                    config=ControllerConfig(dt=0.01, closed_chain="off"))
q, dq = start.q, np.zeros(robot.n_joints)
for k in range(300):  # the grasp settles
    command, status = controller.step(q, dq, {FORCE_KEY: 8.0}, 0.01 * k)
    q, dq = command.position.copy(), command.velocity.copy()
transport.start(3.0, centre, centre + [0.0, 0.06, 0.04], tau=2.5)
for k in range(300, 600):
    command, status = controller.step(q, dq, {FORCE_KEY: 8.0}, 0.01 * k)
    q, dq = command.position.copy(), command.velocity.copy()
position, _ = controller.object_reference
print(f"{robot.name} ({robot.n_joints} joints): object reference at", position.round(4),
      "status:", status.message)
print(f"hand errors: left {1e3 * status.left_position_error:.2f} mm, "
      f"right {1e3 * status.right_position_error:.2f} mm")
