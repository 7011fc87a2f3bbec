# The paper's iCub experiment: pick the parcel from the table and raise it with the
# demonstrated dynamics to a goal 7 cm higher and 2 cm closer to the robot.
# Positions in root_link (x backward, y right, z up; forward is x < 0), SI units.
# Schema: qpdual.sim.tasks.
name: pick_and_raise
kind: pick_and_raise
description: Pick the parcel from the table and raise it with the demonstrated dynamics.
seed: 0
control_rate: 100
physics_step: 0.002
force_sensing: true
skills:
  task_dynamics: pick_and_raise
  obstacle_avoidance: avoid_conservative
  grasp_force: hold
  grasp_distance: hold_distance
table: {top: -0.08}
parcel:
  size: [0.12, 0.24, 0.10]
  mass: 0.3
  friction: 1.0
  start: {position: [-0.28, 0.0, -0.03]}
goal: {position: [-0.26, 0.0, 0.04]}
phases:
  - {name: approach,  duration: 1.0, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 0}}
  - {name: grasp,     duration: 0.5, weights: {task_dynamics: 0, obstacle_avoidance: 0, grasp_maintenance: 1}}
  - {name: transport, duration: 2.5, weights: {task_dynamics: 1, obstacle_avoidance: 1, grasp_maintenance: 1}}
