# qpdual robot description: the iCub v2.5 upper body from the official model
# (icub-models iCubGazeboV2_5, reduced by robots/icub-official/generate.py).
# Field reference: qpdual.robot.description.
name: icub-official
notes: >-
  The official iCub model: CAD kinematics, inertias and meshes of icub-models (the meshes
  are read from the installed package, not copied). Torso and both arms, head locked
  (neck at 0) and covered, legs dropped; capsules fitted to the meshes. The hand frames
  l_hand_dh_frame / r_hand_dh_frame are the iKin end-effector frames: their orientation
  equals the DH table's (0.000 deg), their position differs by 7 mm median, 10 mm at
  most (compare_dh.py).
package_dirs: ["pkg:icub_models/../../../../share"]
urdf: icub_official.urdf
root_frame: root_link
joints: [torso_pitch, torso_roll, torso_yaw, l_shoulder_pitch, l_shoulder_roll, l_shoulder_yaw, l_elbow, l_wrist_prosup, l_wrist_pitch, l_wrist_yaw, r_shoulder_pitch, r_shoulder_roll, r_shoulder_yaw, r_elbow, r_wrist_prosup, r_wrist_pitch, r_wrist_yaw]
# config.lock_torso locks these (the leading joints)
locked_joints: [torso_pitch, torso_roll, torso_yaw]
hands:
  left: {frame: l_hand_dh_frame, palm_normal: [0.0, 0.0, -1.0], pad: l_palm_pad, pad_half_size: [0.035, 0.03, 0.004], wrist_joint: l_wrist_yaw}
  right: {frame: r_hand_dh_frame, palm_normal: [0.0, 0.0, 1.0], pad: r_palm_pad, pad_half_size: [0.035, 0.03, 0.004], wrist_joint: r_wrist_yaw}
# The dh frames are oriented as our icub's l_hand/r_hand (compare_dh.py: 0.000 deg), so
# the palm normals and the grasp rotation are the icub's.
# Palms facing, thumbs up (FACTS.md): fingers forward (-x of root_link), hand y down,
# hand z toward the robot's left; the same rotation for both hands.
grasp_rotation: [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]
# 100 deg/s for every joint (iCub Gazebo jntVelMax; FACTS.md): the URDF's velocity
# attribute is a 50000 rad/s placeholder.
velocity_limit_deg: 100.0
# Joint limits: the URDF's (the official model's software limits). They differ from the
# iKin DH table (arm_dh_v2.yaml) on 12 of 17 joints (e.g. torso_pitch -20..70 deg vs
# -22..84, wrist_pitch -80..25 vs -65..10), so dh_limits is not used.
# The iCub's additional linear joint constraints (icub-main iKinIpOpt.cpp,
# iCubAdditionalArmConstraints, robots older than v3), over q0..q4 of each arm.
linear_rows:
  - {name: left_arm_row0, coefficients: {l_shoulder_pitch: 1.71, l_shoulder_roll: -1.71}, lower_deg: -347.0, upper_deg: null}
  - {name: left_arm_row1, coefficients: {l_shoulder_pitch: 1.71, l_shoulder_roll: -1.71, l_shoulder_yaw: -1.71}, lower_deg: -366.57, upper_deg: 112.42}
  - {name: left_arm_row2, coefficients: {l_shoulder_roll: 1.0, l_shoulder_yaw: 1.0}, lower_deg: -66.6, upper_deg: 213.3}
  - {name: left_arm_row3, coefficients: {l_shoulder_roll: 1.0, l_shoulder_yaw: 0.0427}, lower_deg: 26.42, upper_deg: null}
  - {name: left_arm_row4, coefficients: {l_shoulder_roll: 1.0}, lower_deg: null, upper_deg: 100.0}
  - {name: left_arm_row5, coefficients: {l_elbow: 2.5, l_wrist_prosup: 1.0}, lower_deg: null, upper_deg: 302.5}
  - {name: left_arm_row6, coefficients: {l_elbow: -2.5, l_wrist_prosup: 1.0}, lower_deg: -302.5, upper_deg: null}
  - {name: right_arm_row0, coefficients: {r_shoulder_pitch: 1.71, r_shoulder_roll: -1.71}, lower_deg: -347.0, upper_deg: null}
  - {name: right_arm_row1, coefficients: {r_shoulder_pitch: 1.71, r_shoulder_roll: -1.71, r_shoulder_yaw: -1.71}, lower_deg: -366.57, upper_deg: 112.42}
  - {name: right_arm_row2, coefficients: {r_shoulder_roll: 1.0, r_shoulder_yaw: 1.0}, lower_deg: -66.6, upper_deg: 213.3}
  - {name: right_arm_row3, coefficients: {r_shoulder_roll: 1.0, r_shoulder_yaw: 0.0427}, lower_deg: 26.42, upper_deg: null}
  - {name: right_arm_row4, coefficients: {r_shoulder_roll: 1.0}, lower_deg: null, upper_deg: 100.0}
  - {name: right_arm_row5, coefficients: {r_elbow: 2.5, r_wrist_prosup: 1.0}, lower_deg: null, upper_deg: 302.5}
  - {name: right_arm_row6, coefficients: {r_elbow: -2.5, r_wrist_prosup: 1.0}, lower_deg: -302.5, upper_deg: null}
# The ready pose (q = 0 would put the arms inside the torso)
nominal_deg:
  l_shoulder_pitch: -30.0
  l_shoulder_roll: 30.0
  l_elbow: 50.0
  r_shoulder_pitch: -30.0
  r_shoulder_roll: 30.0
  r_elbow: 50.0
self_collision:
  # Link names of this model. The shoulder links l/r_shoulder_2 (after the shoulder roll)
  # turn about the shoulder centre inside the chest's shell: always in contact.
  disabled_pairs:
    - [chest, l_shoulder_2]
    - [chest, r_shoulder_2]
# A box grasp every arm posture of the tasks reaches (examples, tests)
demo_grasp: {center: [-0.3, 0.0, 0.05], width: 0.24}
# The hand frames sit 3 cm toward the robot (root x) from the parcel centre, as on the
# icub (robots/icub/robot.yaml says why).
grasp_offset_x: 0.03
# icub-models' URDF efforts are 50000 N m placeholders: the iCub's actuator torque limits
# (those of robots/icub/generate.py) set the MuJoCo servos' gains and force ranges, as on
# the generated model. With the placeholders the servos came out 3.6x stiffer and the
# squeeze chattered between 4 and 15 N while grasping (force in band 98.4 %), or pushed
# the parcel into one palm (0 N left, 117 N right, a slip stop at 2.6 s).
effort_limit_nm:
  torso_pitch: 60.0
  torso_roll: 60.0
  torso_yaw: 60.0
  l_shoulder_pitch: 40.0
  l_shoulder_roll: 40.0
  l_shoulder_yaw: 30.0
  l_elbow: 30.0
  l_wrist_prosup: 10.0
  l_wrist_pitch: 10.0
  l_wrist_yaw: 10.0
  r_shoulder_pitch: 40.0
  r_shoulder_roll: 40.0
  r_shoulder_yaw: 30.0
  r_elbow: 30.0
  r_wrist_prosup: 10.0
  r_wrist_pitch: 10.0
  r_wrist_yaw: 10.0
