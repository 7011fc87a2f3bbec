# qpdual robot description: Rethink Robotics' Baxter (example-robot-data), both 7-joint
# arms, reduced by robots/baxter/generate.py. Field reference: qpdual.robot.description.
#
# Why Baxter as the non-iCub robot: a classic dual-arm robot with 7-DoF arms like the
# iCub's (so the same dual-arm skills apply, with redundancy), a fixed torso (no torso
# joint: nothing to lock), small meshes, a BSD licence, and installable from PyPI
# (example-robot-data) like icub-models: nothing is copied into this repository.
name: baxter
notes: >-
  Baxter's arms from example-robot-data's baxter_description; head and gripper fingers
  locked (fingers closed), pedestal dropped; capsules fitted to the meshes and Baxter's
  collision primitives. The hands are the electric grippers' end points left_gripper /
  right_gripper: the point between the closed finger tips, z the approach axis.
urdf: baxter.urdf
package_dirs: ["pkg:example-robot-data/.."]
root_frame: base
joints: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2, right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2]
# Baxter's torso is fixed: config.lock_torso has nothing to lock
locked_joints: []
# A two-arm squeeze with parallel grippers: each gripper's approach axis (z of its end
# point frame) points at the box, the closed finger pads push on the box's side. The
# 'palm' is the face of the closed finger tips, its normal +z (out of the gripper), the
# same for both hands; the pad is the two closed finger paddles (42 x 40 mm).
hands:
  left: {frame: left_gripper, palm_normal: [0.0, 0.0, 1.0], pad: l_palm_pad, pad_half_size: [0.021, 0.02, 0.004], wrist_joint: left_w2, grasp_side: 1}
  right: {frame: right_gripper, palm_normal: [0.0, 0.0, 1.0], pad: r_palm_pad, pad_half_size: [0.021, 0.02, 0.004], wrist_joint: right_w2, grasp_side: -1}
# Grippers horizontal, fingers' x forward (base x), approach axes facing each other:
# left z = -y of base (the left hand is at +y), right z = +y.
grasp_rotation:
  left: [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]
  right: [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
# velocity limits: the URDF's (1.5 rad/s shoulder and elbow, 4 rad/s wrist)
# position limits: the URDF's
# The ready pose: both grippers horizontal and facing each other, 30 cm apart at the demo
# grasp (the controller converged to it without the closed chain, rounded to degrees).
# From Baxter's 'untucked' arms (baxter_tools tuck_arms.py) the grippers are turned by
# about 180 deg relative to each other, and the controller, whose closed chain holds the
# hands' relative pose, cannot turn them into the grasp (hands 512 mm short of the
# pick_and_place pre-grasp); from this pose it reaches the tasks' pre-grasps.
nominal_deg:
  left_s0: 17.0
  left_s1: 4.0
  left_e0: -51.0
  left_e1: 75.0
  left_w0: -14.0
  left_w1: 80.0
  left_w2: 39.0
  right_s0: -17.0
  right_s1: 4.0
  right_e0: 51.0
  right_e1: 75.0
  right_w0: 14.0
  right_w1: 80.0
  right_w2: -39.0
self_collision:
  # The shoulders hang from the world-fixed torso (no rows there); nothing always touches.
  disabled_pairs: []
# A 30 cm box squeezed 60 cm in front of the robot, 10 cm above the arm mounts; both grippers
# reach it within the joint limits (tests/robot/test_robot_descriptions.py, IK check)
demo_grasp: {center: [0.6, 0.0, 0.1], width: 0.3}
# The bundled tasks (written for the iCub, qpdual.sim.tasks.task_frame) hold a 10 cm tall
# parcel resting on the table at its centre: the hands 50 mm above the table top. Baxter's
# grippers approach horizontally and its wrists are 112 mm thick (W2 mesh, radius 56 mm;
# cover radius 69 mm), so on the tasks' 90 cm wide table the arms start inside it (measured
# at the pre-grasp posture: the right lower forearm's capsule 43 mm deep, the wrists' 14 to
# 17 mm), the table pushes the hands up 21 and 64 mm during the approach and the parcel
# drops at the start of the transport. On a table 16 cm wide (y), narrower than the 24 cm
# parcel, which overhangs it by 4 cm each side with its centre over the table from start
# to goal (y within +-7 cm), they pass beside it.
task_table_half_extent_xy: [0.2, 0.08]
