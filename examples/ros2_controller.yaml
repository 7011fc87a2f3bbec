# Parameters of `qpdual ros2 controller --params examples/ros2_controller.yaml`
# (the standard ROS 2 parameter-file layout; read with yaml.safe_load and checked first).
qpdual_controller:
  ros__parameters:
    task: pick_and_place_obstacle      # task file or bundled task name
    library: qpdual-skills             # skill library folder (missing bundled skills are learned)
    robot: icub                        # a bundled robot (icub, icub-official, baxter) or a robot.yaml
    rate: 100.0                        # Hz; must be the task's control rate
    tick: timer                        # timer: own timer at `rate`; joint_state: one tick per joint state
    use_sim_time: false                # true: follow /clock
    autostart: false                   # true: start the task at the first joint state (if at its start posture)
    watchdog_ticks: 3                  # stop commanding when joint states are older than 2.5 periods
    watchdog_wall_timeout: 1.0         # with use_sim_time: s without a joint state (steady clock)
    reject_unknown_joints: false       # false: joints not listed below are ignored
    max_obstacles: 0                   # obstacles tracked at once (0: as many as the task has)
    backend: pinocchio
    solver: ""                         # "": the default (goldfarb_idnani with the C kernels, else daqp)
    self_collision: false              # true: self-collision rows (arms, hands, torso, parcel; pinocchio only)
    joints: [torso_pitch, torso_roll, torso_yaw,
             l_shoulder_pitch, l_shoulder_roll, l_shoulder_yaw, l_elbow, l_wrist_prosup, l_wrist_pitch, l_wrist_yaw,
             r_shoulder_pitch, r_shoulder_roll, r_shoulder_yaw, r_elbow, r_wrist_prosup, r_wrist_pitch, r_wrist_yaw]
    joint_states: /joint_states
    left_wrench: /left_palm/wrench
    right_wrench: /right_palm/wrench
    obstacles: /qpdual/obstacles
    parcel_pose: /qpdual/parcel_pose                     # the held parcel's measured pose
    command: /qpdual/joint_commands                      # positions, in the order of `joints`
    velocity_command: /qpdual/joint_velocity_commands    # "" for none
