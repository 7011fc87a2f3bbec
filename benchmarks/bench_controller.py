"""Benchmark of the qpdual controller against pink and mink (and bare PlaCo).

Run:  python benchmarks/bench_controller.py [--ticks 2000] [--repeats 5] [--memory-ticks 100000] [--json out.json]
      python benchmarks/bench_controller.py --memory-only --memory-ticks 1000000   (RSS over 10^6 ticks)

Tables (median / p99 in microseconds, same run, same machine):

1. Full control tick (skill roll-out, eq:merge, kinematics, QP build and solve, safety
   filter) of ``DualArmController.step`` at 17 and 14 DoF, per backend and solver;
   1b driven by the learned skills (with obstacle rows, and with obstacle and
   self-collision rows); 1c the crossing motion held at the self-collision safety distance.
2b. The same IK step with self-collision avoidance at the crossing posture: qpdual's
   rows, pink's SelfCollisionBarrier, mink's CollisionAvoidanceLimit, on the same pairs.
2. One IK step on the identical task set for every library: two hand frame tasks, a
   relative frame task (right hand in left hand), a posture task, joint position and
   velocity limits (no iCub linear rows, no hard closed chain: pink/mink lack them),
   pink and mink solving with DAQP, qpdual with its default solver (goldfarb_idnani, the
   compiled kernels' own) and with DAQP; ratios = library / qpdual (default).
3. The PlaCo backend's IK step vs bare PlaCo on the same tasks.
4. Memory over many ticks (tracemalloc peak growth and RSS).

Solver tolerances are those of ``qpdual.control.qp.SOLVER_SETTINGS`` (printed).
pink and mink are imported lazily (``pip install qpdual[bench]``).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import resource
import time
import tracemalloc

import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController, Grasp, StatusCode
from qpdual.control.qp import SOLVER_SETTINGS, SOLVERS
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.resources import icub_mjcf, icub_urdf
from qpdual.robot import icub

CENTER = np.array([-0.28, 0.0, 0.08])
WIDTH = 0.24
DT = 1e-3


def median_of_runs(runs: list[tuple[float, float]]) -> tuple[float, float]:
    """The median over repeated runs of each run's (median, p99): a burst of the shared
    machine then moves one run, not the row."""
    return float(np.median([r[0] for r in runs])), float(np.median([r[1] for r in runs]))


def stats(samples: list[float]) -> tuple[float, float]:
    array = np.asarray(samples) * 1e6
    return float(np.median(array)), float(np.percentile(array, 99))


def grasp_configuration(grasp: Grasp, lock_torso: bool) -> np.ndarray:
    controller = DualArmController(grasp=grasp, config=ControllerConfig(
        dt=DT, closed_chain="off", hand_gain=20.0, lock_torso=lock_torso))
    q, dq = icub.nominal_configuration(), np.zeros(17)
    for k in range(3000):
        command, _ = controller.step(q, dq, {}, k * DT)
        q, dq = command.position, command.velocity
    return q


def time_full_ticks(grasp, q0, config, ticks):
    trajectory = MinimumJerkObjectTrajectory(CENTER, CENTER + np.array([0.0, 0.12, 0.04]),
                                             ticks * DT)
    controller = DualArmController(grasp=grasp, skills=[(trajectory, 1.0)], config=config)
    q, dq = q0.copy(), np.zeros(17)
    samples = []
    clock = time.perf_counter
    for k in range(ticks):
        start = clock()
        command, status = controller.step(q, dq, {}, k * DT)
        samples.append(clock() - start)
        q, dq = command.position, command.velocity
    return stats(samples[10:])


def learned_skills(ticks: int, library_dir: str, obstacle=None):
    """The task's skills from the bundled library (learned from the bundled demonstrations on
    first use): the pick-and-place position DMP with the learned obstacle-avoidance coupling
    (eq:oa_main, one obstacle near the path) and force grasp maintenance (eq:grasp_m)."""
    from qpdual.dual_arm.skill_sources import GraspMaintenance
    from qpdual.dual_arm.rollout import DMPObjectSkill, force_closing_speed
    from qpdual.skills.bundled import ensure_library

    library = ensure_library(library_dir, ["pick_and_place", "avoid_conservative", "hold"])
    transport = DMPObjectSkill(library.load("pick_and_place"), library.load("avoid_conservative"),
                               max_obstacles=1)
    transport.start(0.0, CENTER, CENTER + np.array([0.0, 0.12, 0.04]), tau=ticks * DT)
    transport.set_obstacle(0, CENTER + np.array([0.0, 0.06, 0.06]) if obstacle is None else obstacle)
    grasp = GraspMaintenance(force_closing_speed(library.load("hold")))
    return [(transport, 1.0), (grasp, 1.0)]


#: An obstacle sphere beside the right forearm [x, y, z, radius] (m, root_link), within the
#: QP's influence distance of the arm: the clearance rows are in use.
FOREARM_OBSTACLE = np.array([[-0.22, 0.26, 0.10, 0.03]])


def palm_forces(library_dir: str, ticks: int) -> list[float]:
    """Sensed palm forces (N) for ``ticks`` ticks around the learned F_d: the squeeze moves
    the hands back and forth along the grasp axis without drifting (1 s period)."""
    from qpdual.skills.library import SkillLibrary

    F_d = SkillLibrary(library_dir).load("hold").F_d
    return [F_d + 0.5 * math.sin(2.0 * math.pi * k * DT) for k in range(ticks)]


def learned_controller(grasp, config, ticks, library_dir, qp_obstacle: bool):
    """A controller on :func:`learned_skills` holding the parcel, and its sensors (the grasp
    force, set per tick, and with ``qp_obstacle`` :data:`FOREARM_OBSTACLE`)."""
    skills = learned_skills(ticks, library_dir)
    controller = DualArmController(grasp=grasp, skills=skills, config=config)
    controller.set_parcel((0.2, 0.24, 0.2))
    sensors = {"grasp_force": 0.0}
    if qp_obstacle:
        sensors["obstacles"] = FOREARM_OBSTACLE
    return controller, skills, sensors


def time_learned_ticks(grasp, q0, config, ticks, library_dir, qp_obstacle: bool):
    """Full ticks driven by the learned skills; sensors: the grasp force and, with
    ``qp_obstacle``, an obstacle sphere beside the right forearm for the QP's clearance rows."""
    controller, _, sensors = learned_controller(grasp, config, ticks, library_dir, qp_obstacle)
    forces = palm_forces(library_dir, ticks)
    q, dq = q0.copy(), np.zeros(17)
    samples = []
    rows = 0
    codes = set()
    clock = time.perf_counter
    for k in range(ticks):
        sensors["grasp_force"] = forces[k]
        start = clock()
        command, status = controller.step(q, dq, sensors, k * DT)
        samples.append(clock() - start)
        q, dq = command.position, command.velocity
        rows = max(rows, sum(getattr(getattr(controller.backend, name, None), "rows_used", 0)
                             for name in ("clearance", "self_collision")))
        codes.add(status.code.name)
    return stats(samples[10:]), rows, codes


def crossing_grasp(reach: float = 0.12) -> Grasp:
    """Hand targets swapped across the sagittal plane (the left hand ``reach`` m to the
    robot's right, the right hand to its left): the forearms would cross."""
    from qpdual.dual_arm.grasp import PALMS_FACING_ROTATION

    hands = []
    for y in (reach, -reach):
        T = np.eye(4)
        T[:3, :3] = PALMS_FACING_ROTATION
        T[:3, 3] = (0.0, y, 0.0)
        hands.append(T)
    return Grasp(np.array([-0.25, 0.0, 0.08]), np.eye(3), hands[0], hands[1])


def time_crossing_ticks(lock_torso: bool, ticks: int):
    """Full ticks of the crossing motion (closed chain off), from the start until the palms
    and forearms are held at d_s, with an obstacle sphere near the right forearm: obstacle
    and self-collision rows in use. Returns ((median, p99) µs, largest rows in use)."""
    config = ControllerConfig(closed_chain="off", hand_gain=5.0, self_collision=True,
                              lock_torso=lock_torso)
    controller = DualArmController(grasp=crossing_grasp(), config=config)
    sensors = {"obstacles": np.array([[-0.2, 0.1, 0.0, 0.03]])}
    q, dq = icub.nominal_configuration(), np.zeros(17)
    samples, rows = [], [0, 0]
    clock = time.perf_counter
    for k in range(ticks):
        start = clock()
        command, _ = controller.step(q, dq, sensors, k * DT)
        samples.append(clock() - start)
        q, dq = command.position, command.velocity
        rows[0] = max(rows[0], controller.backend.clearance.rows_used)
        rows[1] = max(rows[1], controller.backend.self_collision.rows_used)
    return stats(samples[10:]), rows


def qpdual_ik_step(grasp, q0, ticks, lock_torso, backend="pinocchio", solver=None):
    """backend.solve only (kinematics + QP build + solve) on the comparison task set."""
    config = ControllerConfig(dt=DT, relative_task=True, closed_chain="off", linear_constraints=False,
                              lock_torso=lock_torso, backend=backend, solver=solver)
    controller = DualArmController(grasp=grasp, config=config)
    controller.step(q0, np.zeros(17), {}, 0.0)  # references set from the grasp
    refs = controller.references
    solve = controller.backend.solve
    q = q0.copy()
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = solve(q, refs)
        samples.append(clock() - start)
        q = q + DT * velocity
    return stats(samples[10:])


def pink_ik_step(q0, ticks, lock_torso):
    import pinocchio as pin
    import pink
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask, RelativeFrameTask

    model = pin.buildModelFromUrdf(str(icub_urdf()))
    lower, upper = icub.joint_limits()
    model.lowerPositionLimit[:] = lower
    model.upperPositionLimit[:] = upper
    model.velocityLimit[:] = icub.VELOCITY_LIMIT
    if lock_torso:
        model = pin.buildReducedModel(model, [1, 2, 3], q0)
        q = q0[3:].copy()
    else:
        q = q0.copy()
    data = model.createData()
    configuration = pink.Configuration(model, data, q)
    left = FrameTask("l_hand", position_cost=1.0, orientation_cost=0.1)
    right = FrameTask("r_hand", position_cost=1.0, orientation_cost=0.1)
    relative = RelativeFrameTask("r_hand", "l_hand", position_cost=1.0, orientation_cost=0.1)
    posture = PostureTask(cost=1e-2)
    for task in (left, right, relative, posture):
        task.set_target_from_configuration(configuration)
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    tasks = [left, right, relative, posture]
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = pink.solve_ik(configuration, tasks, DT, solver="daqp", damping=1e-3,
                                 limits=limits, safety_break=False)
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - start)
    return stats(samples[10:])


def mink_ik_step(q0, ticks, lock_torso):
    import mink
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    configuration = mink.Configuration(model)
    q = q0.copy()
    configuration.update(q)
    names = list(icub.JOINT_NAMES)
    left = mink.FrameTask("l_hand", "site", position_cost=1.0, orientation_cost=0.1)
    right = mink.FrameTask("r_hand", "site", position_cost=1.0, orientation_cost=0.1)
    relative = mink.RelativeFrameTask("r_hand", "site", "l_hand", "site",
                                      position_cost=1.0, orientation_cost=0.1)
    posture = mink.PostureTask(model, cost=1e-2)
    for task in (left, right, relative, posture):
        task.set_target_from_configuration(configuration)
    velocities = {name: icub.VELOCITY_LIMIT for name in (names[3:] if lock_torso else names)}
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, velocities)]
    tasks = [left, right, relative, posture]
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = mink.solve_ik(configuration, tasks, DT, solver="daqp", damping=1e-3,
                                 limits=limits)
        if lock_torso:
            velocity[:3] = 0.0
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - start)
    return stats(samples[10:])


def checked_shape_pairs() -> list[tuple[str, str]]:
    """The shape pairs qpdual's self-collision rows check (names shared by the URDF's
    collisions, the MJCF's geoms and the cover), for the peers' pair lists."""
    controller = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(self_collision=True))
    sc = controller.backend.self_collision
    capsules = sc.cover.capsules
    return sorted({tuple(sorted((capsules[i].shape, capsules[j].shape))) for i, j in sc.pair_set.pairs})


def crossing_posture() -> np.ndarray:
    """The crossing motion after 2.5 s: palms and forearms held at d_s (qpdual's rows)."""
    controller = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(
        closed_chain="off", hand_gain=5.0, self_collision=True))
    q, dq = icub.nominal_configuration(), np.zeros(17)
    for k in range(2500):
        command, _ = controller.step(q, dq, {}, k * DT)
        q, dq = command.position, command.velocity
    return q


def qpdual_self_collision_ik_step(q0, ticks):
    """backend.solve with self-collision rows on the comparison task set, at ``q0``; returns
    ((median, p99) µs, rows in use)."""
    config = ControllerConfig(relative_task=True, closed_chain="off", linear_constraints=False,
                              self_collision=True, obstacle_clearance=False, max_obstacle_rows=0)
    controller = DualArmController(grasp=crossing_grasp(), config=config)
    controller.step(q0, np.zeros(17), {}, 0.0)
    refs, solve = controller.references, controller.backend.solve
    q = q0.copy()
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = solve(q, refs)
        samples.append(clock() - start)
        q = q + DT * velocity
    return stats(samples[10:]), controller.backend.self_collision.rows_used


def pink_self_collision_ik_step(q0, ticks, pairs, n_pairs: int = 16):
    """pink's IK step on the comparison task set with its SelfCollisionBarrier (hpp-fcl
    distances over the same shape pairs, the ``n_pairs`` closest kept), at ``q0``."""
    import pinocchio as pin
    import pink
    from pink.barriers import SelfCollisionBarrier
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask, RelativeFrameTask

    model = pin.buildModelFromUrdf(str(icub_urdf()))
    lower, upper = icub.joint_limits()
    model.lowerPositionLimit[:] = lower
    model.upperPositionLimit[:] = upper
    model.velocityLimit[:] = icub.VELOCITY_LIMIT
    geometry = pin.buildGeomFromUrdf(model, str(icub_urdf()), pin.GeometryType.COLLISION)
    from qpdual.control.collision_cover import _urdf_collision_names

    labels = _urdf_collision_names(str(icub_urdf()))
    shapes = {name for pair in pairs for name in pair}

    def shape_of(obj):
        label = labels.get(obj.name, obj.name)
        return max((s for s in shapes if label.startswith(s)), key=len, default=None)

    objects = [shape_of(obj) for obj in geometry.geometryObjects]
    wanted = {frozenset(p) for p in pairs}
    for a in range(len(objects)):
        for b in range(a + 1, len(objects)):
            if objects[a] and objects[b] and frozenset((objects[a], objects[b])) in wanted:
                geometry.addCollisionPair(pin.CollisionPair(a, b))
    data, collision_data = model.createData(), pin.GeometryData(geometry)
    configuration = pink.Configuration(model, data, q0.copy(), collision_model=geometry,
                                       collision_data=collision_data)
    left = FrameTask("l_hand", position_cost=1.0, orientation_cost=0.1)
    right = FrameTask("r_hand", position_cost=1.0, orientation_cost=0.1)
    relative = RelativeFrameTask("r_hand", "l_hand", position_cost=1.0, orientation_cost=0.1)
    posture = PostureTask(cost=1e-2)
    for task in (left, right, relative, posture):
        task.set_target_from_configuration(configuration)
    barrier = SelfCollisionBarrier(n_collision_pairs=min(n_pairs, len(geometry.collisionPairs)),
                                   d_min=0.01)
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = pink.solve_ik(configuration, [left, right, relative, posture], DT,
                                 solver="daqp", damping=1e-3, limits=limits,
                                 barriers=[barrier], safety_break=False)
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - start)
    return stats(samples[10:]), len(geometry.collisionPairs)


def mink_self_collision_ik_step(q0, ticks, pairs):
    """mink's IK step on the comparison task set with its CollisionAvoidanceLimit over the
    same geom pairs (detection at 6 cm, minimum 1 cm), at ``q0``. The MJCF excludes
    robot-robot contacts (contype 2, conaffinity 1), which mink's limit honours: the
    robot geoms get conaffinity 3 here so that the pairs are checked at all."""
    import mink
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    robot = model.geom_contype == 2
    model.geom_conaffinity[robot] |= 2
    configuration = mink.Configuration(model)
    configuration.update(q0.copy())
    left = mink.FrameTask("l_hand", "site", position_cost=1.0, orientation_cost=0.1)
    right = mink.FrameTask("r_hand", "site", position_cost=1.0, orientation_cost=0.1)
    relative = mink.RelativeFrameTask("r_hand", "site", "l_hand", "site",
                                      position_cost=1.0, orientation_cost=0.1)
    posture = mink.PostureTask(model, cost=1e-2)
    for task in (left, right, relative, posture):
        task.set_target_from_configuration(configuration)
    velocities = {name: icub.VELOCITY_LIMIT for name in icub.JOINT_NAMES}
    collision = mink.CollisionAvoidanceLimit(model, geom_pairs=[([a], [b]) for a, b in pairs],
                                             minimum_distance_from_collisions=0.01,
                                             collision_detection_distance=0.06)
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, velocities), collision]
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        start = clock()
        velocity = mink.solve_ik(configuration, [left, right, relative, posture], DT,
                                 solver="daqp", damping=1e-3, limits=limits)
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - start)
    return stats(samples[10:]), len(collision.geom_id_pairs)


def bare_placo_ik_step(grasp, q0, ticks, lock_torso):
    """PlaCo alone on the same tasks, each tick: set the state, update the kinematics, set
    the targets, solve."""
    import placo

    robot = placo.RobotWrapper(str(icub_urdf()), placo.Flags.ignore_collisions)
    robot.set_velocity_limits(icub.VELOCITY_LIMIT)
    solver = placo.KinematicsSolver(robot)
    solver.mask_fbase(True)
    solver.dt = DT
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    if lock_torso:
        for name in icub.TORSO_JOINTS:
            solver.mask_dof(name)
    state = np.zeros(robot.model.nq)
    state[6] = 1.0
    state[7:] = q0
    robot.state.q = state
    robot.update_kinematics()
    TL, TR = robot.get_T_world_frame("l_hand"), robot.get_T_world_frame("r_hand")
    left = solver.add_frame_task("l_hand", TL)
    left.configure("left", "soft", 1.0, 0.1)
    right = solver.add_frame_task("r_hand", TR)
    right.configure("right", "soft", 1.0, 0.1)
    relative = solver.add_relative_frame_task("l_hand", "r_hand", np.linalg.inv(TL) @ TR)
    relative.configure("relative", "soft", 1e3, 1e3)
    posture = solver.add_joints_task()
    posture.set_joints({n: float(v) for n, v in zip(icub.JOINT_NAMES, icub.nominal_configuration())})
    posture.configure("posture", "soft", 1e-7)
    solver.add_regularization_task(1e-3)
    T_relative = np.linalg.inv(TL) @ TR
    samples = []
    clock = time.perf_counter
    q = q0.copy()
    for _ in range(ticks):
        # A real step, as the backend's: the measured q in, kinematics, the three targets,
        # solve (PlaCo integrates); the next q is read outside the timing.
        start = clock()
        state[7:] = q
        robot.state.q = state
        robot.update_kinematics()
        left.T_world_frame = TL
        right.T_world_frame = TR
        relative.T_a_b = T_relative
        solver.solve(True)
        samples.append(clock() - start)
        q = robot.state.q[7:].copy()
    return stats(samples[10:])


def memory_check(grasp, q0, ticks, trace: bool = True, library_dir: str | None = None):
    """Traced Python memory and max RSS at 11 checkpoints over ``ticks`` control ticks
    (t keeps increasing). The tick exercises every kernel: the learned skills (DMP with
    obstacle coupling, force grasp maintenance; the DMP restarts every 5 s, shuttling the
    parcel out and back) and an obstacle beside the right forearm in the QP.
    ``trace=False`` skips tracemalloc, which slows every tick about 8x: RSS only, for 10^6
    ticks."""
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        controller, skills, sensors = learned_controller(grasp, ControllerConfig(dt=DT), 5000,
                                                         library_dir or folder, True)
        transport = skills[0][0]
        forces = palm_forces(library_dir or folder, 1000)  # one period
        codes = np.zeros(len(StatusCode), dtype=np.int64)
        out, back = CENTER + np.array([0.0, 0.1, 0.03]), CENTER
        q, dq = q0.copy(), np.zeros(17)
        traced = np.zeros(11, dtype=np.int64)  # preallocated: the check itself must not grow
        rss = np.zeros(11, dtype=np.int64)
        every = max(1, ticks // 10)
        gc.collect()
        if trace:
            tracemalloc.start()
        for k in range(ticks + 1):
            if k % 5000 == 4999:  # next leg: from where the object is to the other end
                transport.start(k * DT, transport.dmp.y.copy(), out if (k // 5000) % 2 else back,
                                tau=5.0)
            sensors["grasp_force"] = forces[k % 1000]
            command, status = controller.step(q, dq, sensors, k * DT)
            codes[status.code] += 1
            q, dq = command.position, command.velocity
            if k % every == 0 and k // every < 11:
                traced[k // every] = tracemalloc.get_traced_memory()[0] if trace else 0
                rss[k // every] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        if trace:
            tracemalloc.stop()
    return traced.tolist(), rss.tolist(), {StatusCode(i).name: int(c) for i, c in enumerate(codes) if c}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--memory-ticks", type=int, default=100_000)
    parser.add_argument("--json", default=None)
    parser.add_argument("--repeats", type=int, default=5,
                        help="repeats of each timing (median of the repeats' medians)")
    parser.add_argument("--memory-only", action="store_true",
                        help="only the memory check, RSS only (no tracemalloc): e.g. --memory-ticks 1000000")
    args = parser.parse_args()
    grasp = Grasp.palms_facing(CENTER, WIDTH)
    args.repeats = max(1, args.repeats)
    results: dict = {"settings": SOLVER_SETTINGS}
    if args.memory_only:
        print(f"Memory over {args.memory_ticks} ticks (RSS only)")
        _, rss, codes = memory_check(grasp, grasp_configuration(grasp, False), args.memory_ticks,
                                     trace=False)
        print("  max RSS (kB) at 11 checkpoints:", rss)
        print("  status codes over the run:", codes)
        print(f"  growth after the first checkpoint: RSS {rss[-1] - rss[1]} kB")
        return
    from qpdual import kernels
    print("C kernels (qpdual._kernels):",
          "compiled, used by every row but 'pure Python'" if kernels.AVAILABLE
          else f"NOT available ({kernels.UNAVAILABLE_REASON}): every row is pure Python")
    print(f"Every timing: the median over {args.repeats} runs of each run's median and p99 "
          "(OSQP, Clarabel, PIQP full ticks: one run)")
    print("Solver settings (qpdual.control.qp.SOLVER_SETTINGS):")
    for name, settings in SOLVER_SETTINGS.items():
        print(f"  {name:9s} {settings}")

    print(f"\n1. Full control tick (DualArmController.step), {args.ticks} ticks, median of "
          f"{args.repeats} repeats (OSQP, Clarabel, PIQP: 1), µs")
    print(f"{'configuration':42s} {'17 DoF med':>10s} {'p99':>8s} {'14 DoF med':>10s} {'p99':>8s}")
    q_grasp = {False: grasp_configuration(grasp, False), True: grasp_configuration(grasp, True)}
    # Warm-up (untimed), 1 s of ticks: for the first ~0.5 s of ticking a fresh process ran
    # the fast configurations at about half speed here (measured: 63 against 35 us).
    start = time.perf_counter()
    while time.perf_counter() - start < 1.0:
        time_full_ticks(grasp, q_grasp[False], ControllerConfig(dt=DT), args.ticks)
    configurations = [("pinocchio + goldfarb_idnani (default)", dict(solver="goldfarb_idnani")),
                      ("pinocchio + daqp (direct)", dict(solver="daqp", direct=True)),
                      ("pinocchio + daqp (direct), pure Python", dict(solver="daqp", direct=True,
                                                                      kernels="python"))]
    configurations += [(f"pinocchio + {s} (qpsolvers)", dict(solver=s, direct=False))
                       for s in SOLVERS if s != "goldfarb_idnani"]  # it has no qpsolvers path
    configurations += [("placo", dict(backend="placo")),
                       ("placo, pure Python", dict(backend="placo", kernels="python"))]
    results["full_tick"] = {}
    for label, options in configurations:
        row = []
        for lock in (False, True):
            ticks = args.ticks if options.get("solver") not in ("osqp", "clarabel", "piqp") else args.ticks // 4
            slow = options.get("solver") in ("osqp", "clarabel", "piqp")
            config = ControllerConfig(dt=DT, lock_torso=lock, **options)
            row.append(median_of_runs([time_full_ticks(grasp, q_grasp[lock], config, ticks)
                                       for _ in range(1 if slow else args.repeats)]))
        results["full_tick"][label] = row
        print(f"{label:42s} {row[0][0]:10.1f} {row[0][1]:8.1f} {row[1][0]:10.1f} {row[1][1]:8.1f}")

    import tempfile
    with tempfile.TemporaryDirectory() as library_dir:
        print(f"\n1b. Full control tick driven by the learned skills (bundled library: position "
              f"DMP + obstacle-avoidance coupling + force grasp maintenance), pinocchio + "
              f"{ControllerConfig().solver} (the default), {args.ticks} ticks, µs")
        print(f"{'configuration':42s} {'17 DoF med':>10s} {'p99':>8s} {'14 DoF med':>10s} {'p99':>8s}")
        results["learned_tick"] = {}
        for label, qp_obstacle, self_collision in (
                ("learned skills", False, False),
                ("learned skills + obstacle rows in the QP", True, False),
                ("full tick with obstacle and self-collision rows", True, True)):
            row, used, codes = [], 0, set()
            for lock in (False, True):
                config = ControllerConfig(dt=DT, lock_torso=lock, self_collision=self_collision)
                runs = [time_learned_ticks(grasp, q_grasp[lock], config,
                                           args.ticks, library_dir, qp_obstacle)
                        for _ in range(args.repeats)]
                timing = median_of_runs([run[0] for run in runs])
                rows, seen = max(run[1] for run in runs), set().union(*(run[2] for run in runs))
                row.append(timing)
                used, codes = max(used, rows), codes | seen
            results["learned_tick"][label] = row
            suffix = (f"  ({used} clearance{' + self-collision' if self_collision else ''} rows)"
                      if qp_obstacle else "") + \
                f"  status: {', '.join(sorted(codes))}"
            print(f"{label:42s} {row[0][0]:10.1f} {row[0][1]:8.1f} {row[1][0]:10.1f} {row[1][1]:8.1f}{suffix}")

    print(f"\n1c. Full tick with obstacle and self-collision rows: the crossing motion (both "
          f"hands driven across the body, held at d_s), {args.ticks} ticks, µs")
    print(f"{'configuration':42s} {'17 DoF med':>10s} {'p99':>8s} {'14 DoF med':>10s} {'p99':>8s}")
    row, used = [], [0, 0]
    for lock in (False, True):
        runs = [time_crossing_ticks(lock, args.ticks) for _ in range(args.repeats)]
        row.append(median_of_runs([run[0] for run in runs]))
        used = [max(used[i], *(run[1][i] for run in runs)) for i in range(2)]
    results["crossing_tick"] = {"full tick with obstacle and self-collision rows": row,
                                "rows_in_use": used}
    print(f"{'full tick with obstacle and self-collision rows':42s} {row[0][0]:10.1f} "
          f"{row[0][1]:8.1f} {row[1][0]:10.1f} {row[1][1]:8.1f}  (up to {used[0]} clearance, "
          f"{used[1]} self-collision rows)")

    print("\n2. IK step on the identical task set (2 frame tasks, relative frame task, posture,"
          " position + velocity limits; pink, mink: DAQP), µs")
    print(f"{'library':20s} {'17 DoF med':>10s} {'p99':>8s} {'ratio':>6s} {'14 DoF med':>10s} {'p99':>8s} {'ratio':>6s}")
    def repeat(measure, *call):
        return median_of_runs([measure(*call) for _ in range(args.repeats)])

    ik = {"qpdual (default)": [repeat(qpdual_ik_step, grasp, q_grasp[l], args.ticks, l)
                               for l in (False, True)],
          "qpdual (daqp)": [repeat(qpdual_ik_step, grasp, q_grasp[l], args.ticks, l, "pinocchio",
                                   "daqp") for l in (False, True)]}
    for name, function in (("pink", pink_ik_step), ("mink", mink_ik_step)):
        try:
            ik[name] = [repeat(function, q_grasp[l], args.ticks, l) for l in (False, True)]
        except ImportError as error:
            print(f"  {name}: not installed ({error}); pip install qpdual[bench]")
    base = ik["qpdual (default)"]
    for name, row in ik.items():
        print(f"{name:20s} {row[0][0]:10.1f} {row[0][1]:8.1f} {row[0][0] / base[0][0]:6.2f} "
              f"{row[1][0]:10.1f} {row[1][1]:8.1f} {row[1][0] / base[1][0]:6.2f}")
    results["ik_step"] = ik

    print("\n2b. IK step on the same task set with self-collision avoidance, at the crossing "
          "posture (palms and forearms at d_s), 17 DoF, µs; ratio = library / qpdual")
    print(f"{'library':20s} {'med':>10s} {'p99':>8s} {'ratio':>6s}  pairs")
    q_cross = crossing_posture()
    pairs = checked_shape_pairs()
    runs = [qpdual_self_collision_ik_step(q_cross, args.ticks) for _ in range(args.repeats)]
    base = median_of_runs([run[0] for run in runs])
    results["self_collision_ik_step"] = {"qpdual": base}
    print(f"{'qpdual':20s} {base[0]:10.1f} {base[1]:8.1f} {1.0:6.2f}  {len(pairs)} shape pairs "
          f"({runs[0][1]} rows in use)")
    for name, step in (("pink", pink_self_collision_ik_step), ("mink", mink_self_collision_ik_step)):
        try:
            runs = [step(q_cross, args.ticks, pairs) for _ in range(args.repeats)]
        except ImportError as error:
            print(f"  {name}: not installed ({error}); pip install qpdual[bench]")
            continue
        row = median_of_runs([run[0] for run in runs])
        results["self_collision_ik_step"][name] = row
        print(f"{name:20s} {row[0]:10.1f} {row[1]:8.1f} {row[0] / base[0]:6.2f}  {runs[0][1]} "
              f"{'geometry' if name == 'pink' else 'geom'} pairs")

    print("\n3. PlaCo backend IK step vs bare PlaCo (same tasks), µs")
    placo_rows = {
        "qpdual placo backend": [repeat(qpdual_ik_step, grasp, q_grasp[l], args.ticks, l, "placo")
                                 for l in (False, True)],
        "bare placo": [repeat(bare_placo_ik_step, grasp, q_grasp[l], args.ticks, l)
                       for l in (False, True)],
    }
    bare = placo_rows["bare placo"]
    for name, row in placo_rows.items():
        print(f"{name:20s} {row[0][0]:10.1f} {row[0][1]:8.1f} {row[0][0] / bare[0][0]:6.2f} "
              f"{row[1][0]:10.1f} {row[1][1]:8.1f} {row[1][0] / bare[1][0]:6.2f}")
    results["placo"] = placo_rows

    if args.memory_ticks:
        print(f"\n4. Memory over {args.memory_ticks} ticks")
        traced, rss, codes = memory_check(grasp, q_grasp[False], args.memory_ticks)
        print("  traced bytes at 11 checkpoints:", traced)
        print("  status codes over the run:", codes)
        print("  max RSS (kB) at the same checkpoints:", rss)
        print(f"  growth after the first checkpoint: traced {traced[-1] - traced[1]} B, "
              f"RSS {rss[-1] - rss[1]} kB")
        results["memory"] = {"traced": traced, "rss_kb": rss}
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            json.dump(results, stream, indent=1, default=str)


if __name__ == "__main__":
    main()
