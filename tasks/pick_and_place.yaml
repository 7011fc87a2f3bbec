# The paper's pick-and-place as demonstrated: the parcel moves from the robot's left to
# its right (y from -0.07 to +0.07 m, 0.14 m), held between the palms, on the table.
# Positions in root_link (x backward, y right, z up; forward is x < 0), SI units.
# Schema: qpdual.sim.tasks.
name: pick_and_place
kind: pick_and_place
description: Pick-and-place of a parcel from left to right, obstacle-free, as demonstrated.
seed: 0
control_rate: 100          # Hz (the iCub Cartesian controller's 10 ms period)
physics_step: 0.002        # s (MuJoCo step; 2 ms holds the parcel as well as 1 ms, twice as fast)
force_sensing: true        # force-based grasp maintenance on the palm contact force
skills:
  task_dynamics: pick_and_place
  obstacle_avoidance: avoid_conservative
  grasp_force: hold
  grasp_distance: hold_distance
table: {top: -0.08}
parcel:
  size: [0.12, 0.24, 0.10]   # depth x, width y, height z
  mass: 0.3
  friction: 1.0
  start: {position: [-0.28, -0.07, -0.03]}   # resting: z = top + 0.05
goal: {position: [-0.28, 0.07, -0.03]}
phases:
  - {name: approach,  duration: 1.0, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 0}}
  - {name: grasp,     duration: 0.5, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 1}}
  - {name: transport, duration: 2.5, weights: {task_dynamics: 1, obstacle_avoidance: 1, grasp_maintenance: 1}}
  - {name: place,     duration: 0.5, weights: {task_dynamics: 1, obstacle_avoidance: 0, grasp_maintenance: 1}}
  - {name: release,   duration: 0.5, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 0}}
  - {name: retreat,   duration: 1.0, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 0}}
