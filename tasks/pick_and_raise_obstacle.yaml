# The paper's iCub experiment: pick the parcel from the table and raise it with the
# demonstrated dynamics; 0.5 s into the raise a sphere appears 1.5 cm in front of the goal pose.
# Positions in root_link (x backward, y right, z up; forward is x < 0), SI units.
# Schema: qpdual.sim.tasks.
name: pick_and_raise_obstacle
kind: pick_and_raise
description: Pick-and-raise with an obstacle that appears in front of the raise path (the paper's blue cross).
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
obstacles:
  - name: cross
    shape: sphere
    size: 0.025
    events:
      - {t: 2.0, action: appear, position: [-0.36, 0.0, 0.06]}
