"""Self-collision rows in the closed loop: MuJoCo's iCub driven to cross its forearms.

The controller reads q and dq from MuJoCo and commands its position servos (gravity
compensated, as in :class:`qpdual.sim.closed_loop.ClosedLoop`). The MJCF excludes
robot-robot contacts (robot geoms: contype 2, conaffinity 1), so contact is measured by
``mj_geomDistance`` between the robot's own geoms of every checked shape pair (geoms and
cover shapes share their names).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, Grasp
from qpdual.dual_arm.grasp import PALMS_FACING_ROTATION
from qpdual.sim.scene import Scene
from qpdual.sim.sensing import SelfDistanceMonitor

SAFETY = ControllerConfig().self_collision_safety_distance


def crossing_grasp(reach: float, center=(-0.25, 0.0, 0.08)) -> Grasp:
    """Hand targets each ``reach`` m on the other side of the sagittal plane."""
    hands = []
    for y in (reach, -reach):
        T = np.eye(4)
        T[:3, :3] = PALMS_FACING_ROTATION
        T[:3, 3] = (0.0, y, 0.0)
        hands.append(T)
    return Grasp(np.asarray(center, dtype=float), np.eye(3), hands[0], hands[1])


def checked_geom_pairs(scene: Scene, controller: DualArmController,
                       arms_only: bool = False) -> list[tuple[int, int]]:
    """MuJoCo geom pairs of the shape pairs the self-collision rows check (``arms_only``:
    left arm or hand against right arm or hand)."""
    sc = controller.backend.self_collision
    cover = sc.cover
    shapes = {frozenset((cover.capsules[i].shape, cover.capsules[j].shape)) for i, j in sc.pair_set.pairs}
    m = scene.model
    robot = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): g
             for g in np.flatnonzero(m.geom_contype == 2).tolist()}
    pairs = []
    for pair in shapes:
        a, b = sorted(pair)
        assert a in robot and b in robot, f"cover shape {a!r} or {b!r} is no MuJoCo geom"
        if not arms_only or {a[:2], b[:2]} == {"l_", "r_"}:
            pairs.append((robot[a], robot[b]))
    return pairs


def smallest_distance(scene: Scene, pairs, distmax: float = 0.05) -> float:
    m, d = scene.model, scene.data
    best = distmax
    for a, b in pairs:
        if np.linalg.norm(d.geom_xpos[a] - d.geom_xpos[b]) - m.geom_rbound[a] - m.geom_rbound[b] < best:
            best = min(best, mujoco.mj_geomDistance(m, d, a, b, distmax, None))
    return best


def run(reach: float, self_collision: bool, ticks: int = 3000) -> tuple[float, float, object, SelfDistanceMonitor]:
    """Smallest MuJoCo distance (m) over the run of every checked pair, of the arm-arm
    pairs, the last status, and the closed loop's own monitor of the robot's distance to
    itself (:class:`~qpdual.sim.sensing.SelfDistanceMonitor`, what run.json records)."""
    scene = Scene(parcel=None, table=None, gravity_compensation=True)
    monitor = SelfDistanceMonitor(scene)  # at the nominal posture, as the closed loop builds it
    substeps = round(1e-3 / scene.model.opt.timestep)
    controller = DualArmController(grasp=crossing_grasp(reach), config=ControllerConfig(dt=1e-3,
        closed_chain="off", hand_gain=5.0, self_collision=True))
    pairs = checked_geom_pairs(scene, controller)  # the pairs, from a controller with rows
    arms = checked_geom_pairs(scene, controller, arms_only=True)
    if not self_collision:
        controller = DualArmController(grasp=crossing_grasp(reach), config=ControllerConfig(dt=1e-3,
            closed_chain="off", hand_gain=5.0))
    worst = worst_arms = np.inf
    status = None
    for k in range(ticks):
        command, status = controller.step(scene.joint_positions(), scene.joint_velocities(), {},
                                          k * 1e-3)
        assert np.all(np.isfinite(command.velocity))
        scene.set_position_targets(command.position, command.velocity)
        scene.step(substeps)
        if k % 5 == 0:
            worst = min(worst, smallest_distance(scene, pairs))
            worst_arms = min(worst_arms, smallest_distance(scene, arms))
            monitor.update()
    return worst, worst_arms, status, monitor


@pytest.mark.parametrize("reach", [0.12, 0.2])
def test_forearms_driven_across_the_body_never_touch_in_mujoco(reach):
    _, without, _, seen = run(reach, self_collision=False)
    assert without < -0.02  # the same motion drives the forearms through each other
    # the closed loop's monitor sees it too (its arm-arm pairs include these)
    assert seen.arms <= without + 1e-12 and seen.arm_contact_ticks > 0
    every, arms, status, seen = run(reach, self_collision=True)
    assert seen.arm_contact_ticks == 0 and seen.arms > 0.5 * SAFETY
    assert seen.arms == pytest.approx(arms, abs=1e-12)  # the closest arm-arm pair is a checked one
    # The MuJoCo geoms lie inside the cover: their distance is at least the cover's,
    # which the rows keep at d_s (less the servos' lag behind the command).
    assert every > 0.5 * SAFETY and arms > 0.5 * SAFETY
    # stopped short of d_s, not kept far away: the palm pads' covers bulge up to 5.4 mm
    # past the boxes on each side
    assert arms < SAFETY + 2 * 0.0054 + 0.003
    assert status.culprits in (("left_hand_task", "right_hand_task"),)  # honestly out of reach
