# The paper's synthetic pick-and-place figure: the object frame alone (no robot, no
# physics), rolled out three times from the learned skills: as demonstrated, to a new
# start and goal, and to the new goal with an obstacle on the way. Positions are in the
# frame of the bundled demonstrations (pick_and_place.csv: y from -0.15 to +0.15 m).
name: object_frame_only
kind: object_frame_only
description: Synthetic roll-outs of the object frame - demonstration, new goal, new goal with obstacle.
seed: 0
control_rate: 100
physics_step: 0.001
skills:
  task_dynamics: pick_and_place
  obstacle_avoidance: avoid_conservative
table: null
parcel:
  size: [0.12, 0.24, 0.10]
  mass: 0.3
  start: {position: [0.30, -0.15, 0.05]}
goal: {position: [0.30, 0.15, 0.05]}
obstacles:
  - name: prism
    shape: box
    size: [0.03, 0.03, 0.05]     # half extents, m
    events:
      - {t: 0.0, action: appear, position: [0.32, 0.05, 0.10]}
rollouts:
  - {name: demonstration, start: [0.30, -0.15, 0.05], goal: [0.30, 0.15, 0.05], duration: 2.0}
  - {name: new_goal, start: [0.28, -0.10, 0.05], goal: [0.35, 0.20, 0.08], duration: 2.0}
  - {name: new_goal_obstacle, start: [0.28, -0.10, 0.05], goal: [0.35, 0.20, 0.08], duration: 2.0, obstacles: [prism]}
