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
# The ready pose: Baxter's 'untucked' arms (baxter_tools tuck_arms.py, rounded)
nominal_deg:
  left_s0: -5.0
  left_s1: -57.0
  left_e0: -68.0
  left_e1: 111.0
  left_w0: 38.0
  left_w1: 59.0
  left_w2: -29.0
  right_s0: 5.0
  right_s1: -57.0
  right_e0: 68.0
  right_e1: 111.0
  right_w0: -38.0
  right_w1: 59.0
  right_w2: 29.0
self_collision:
  # The shoulders hang from the world-fixed torso (no rows there); nothing always touches.
  disabled_pairs: []
# A 30 cm box squeezed 60 cm in front of the robot, 10 cm above the arm mounts; both grippers
# reach it within the joint limits (tests/robot/test_robot_descriptions.py, IK check)
demo_grasp: {center: [0.6, 0.0, 0.1], width: 0.3}
