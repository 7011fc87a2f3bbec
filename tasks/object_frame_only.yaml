# The paper's synthetic pick-and-place figure, object frame only (no robot): the
# demonstration (red), a roll-out to a new start and goal (blue), and the same with an
# obstacle in the way (black). Positions in root_link (m); the obstacle-avoidance skill
# steers around the obstacle's centre. Schema: qpdual.sim.tasks.
name: object_frame_only
kind: object_frame_only
description: Synthetic roll-outs of the object frame - demonstration, new goal, new goal with obstacle.
seed: 0
control_rate: 100
physics_step: 0.002
skills:
  task_dynamics: pick_and_place
  obstacle_avoidance: avoid_conservative
table: null
parcel:
  size: [0.12, 0.24, 0.10]
  mass: 0.3
  start: {position: [-0.28, -0.07, -0.03]}
goal: {position: [-0.28, 0.07, -0.03]}
obstacles:
  - name: prism
    shape: box
    size: [0.015, 0.015, 0.03]     # half extents, m
    events:
      - {t: 0.0, action: appear, position: [-0.30, 0.04, 0.0]}
rollouts:
  - {name: demonstration, start: [-0.28, -0.07, -0.03], goal: [-0.28, 0.07, -0.03], duration: 2.5}
  - {name: new_goal, start: [-0.30, -0.05, -0.03], goal: [-0.26, 0.10, 0.0], duration: 2.5}
  - {name: new_goal_obstacle, start: [-0.30, -0.05, -0.03], goal: [-0.26, 0.10, 0.0], duration: 2.5, obstacles: [prism]}
