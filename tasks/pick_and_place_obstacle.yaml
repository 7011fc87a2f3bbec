# Pick-and-place with an unexpected obstacle: 0.6 s into the transport a sphere appears
# 1 cm in front of the parcel's front face, at the height of its centre; the parcel is
# 0.24 m wide along the path, so the sphere stays in front of it for the whole transport.
# Positions in root_link (x backward, y right, z up; forward is x < 0), SI units.
# Schema: qpdual.sim.tasks.
name: pick_and_place_obstacle
kind: pick_and_place
description: Pick-and-place with an obstacle that appears in front of the parcel mid-transport (the paper's black trajectory).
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
obstacles:
  - name: ball
    shape: sphere
    size: 0.03               # radius, m
    events:
      - {t: 2.1, action: appear, position: [-0.38, 0.0, -0.02]}
