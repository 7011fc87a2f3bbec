#!/usr/bin/env python3
"""The controller on every bundled robot description, side by side with bare PlaCo.

Per robot (icub, icub-official, baxter; or ``--robot NAME``), in one run:

- full tick: ``DualArmController.step`` carrying the description's demo box along a
  minimum-jerk path (closed chain hard, the robot's linear rows), and the same with an
  obstacle sphere near the hands (obstacle rows on);
- IK step: ``backend.solve`` alone on the pink/mink comparison task set (two hand tasks,
  the soft relative task, no linear rows), as ``bench_controller.py`` times it for the iCub;
- bare PlaCo: PlaCo's own solver on the same URDF and tasks (state in, kinematics, targets,
  solve), and the ratio qpdual / PlaCo;
- pink and mink (the ``bench`` extra) on the same tasks, limits and model (mink on the
  robot's MuJoCo model, :func:`qpdual.sim.robot_model.robot_spec`), and the ratios.

Medians of per-tick times over ``--repeats`` runs (the machine is shared: quote ratios).

    python benchmarks/bench_robots.py [--ticks 2000] [--repeats 3] [--robot NAME]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import DualArmController
from qpdual.control.reachability import converge_to, grasp_for
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.robot.description import bundled_robots, load_robot

#: The control period of the timed loops (s), as in bench_controller.py.
DT = 1e-3


def start_posture(robot, grasp):
    start = converge_to(grasp, robot.nominal.copy(), lock_torso=False, ticks=800, robot=robot,
                        config=ControllerConfig(dt=0.01, closed_chain="off"))
    return start.q


def full_tick(robot, grasp, q0, ticks: int, obstacle: bool) -> float:
    centre = robot.demo_grasp_center
    trajectory = MinimumJerkObjectTrajectory(centre, centre + np.array([0.0, 0.06, 0.04]),
                                             ticks * DT)
    controller = DualArmController(grasp=grasp, skills=[(trajectory, 1.0)], robot=robot,
                                   config=ControllerConfig(dt=DT))
    sensors = {}
    if obstacle:  # a sphere 12 cm above the box: inside the influence distance of the arms
        sensors = {"obstacles": np.array([[*(centre + [0.0, 0.0, 0.12]), 0.03]])}
    q, dq = q0.copy(), np.zeros(robot.n_joints)
    samples = []
    clock = time.perf_counter
    for k in range(ticks):
        begin = clock()
        command, _ = controller.step(q, dq, sensors, k * DT)
        samples.append(clock() - begin)
        q, dq = command.position, command.velocity
    return statistics.median(samples[10:])


def ik_step(robot, grasp, q0, ticks: int) -> float:
    config = ControllerConfig(dt=DT, relative_task=True, closed_chain="off",
                              linear_constraints=False)
    controller = DualArmController(grasp=grasp, config=config, robot=robot)
    controller.step(q0, np.zeros(robot.n_joints), {}, 0.0)
    refs, solve = controller.references, controller.backend.solve
    q = q0.copy()
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        begin = clock()
        velocity = solve(q, refs)
        samples.append(clock() - begin)
        q = q + DT * velocity
    return statistics.median(samples[10:])


def bare_placo(robot, q0, ticks: int) -> float:
    import os

    import placo

    from qpdual.sim.robot_model import package_folder

    # PlaCo resolves package:// mesh URIs through ROS_PACKAGE_PATH (the packages' parents)
    folders = [package_folder(p) for p in ("iCub", "example-robot-data")]
    os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(str(f.parent) for f in folders if f)

    wrapper = placo.RobotWrapper(str(robot.urdf), placo.Flags.ignore_collisions)
    solver = placo.KinematicsSolver(wrapper)
    solver.mask_fbase(True)
    solver.dt = DT
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    state = np.zeros(wrapper.model.nq)
    state[6] = 1.0
    offset = wrapper.get_joint_offset(robot.joint_names[0])
    state[offset:offset + robot.n_joints] = q0
    wrapper.state.q = state
    wrapper.update_kinematics()
    lf, rf = robot.hand_frame("left"), robot.hand_frame("right")
    TL, TR = wrapper.get_T_world_frame(lf), wrapper.get_T_world_frame(rf)
    left = solver.add_frame_task(lf, TL)
    left.configure("left", "soft", 1.0, 0.1)
    right = solver.add_frame_task(rf, TR)
    right.configure("right", "soft", 1.0, 0.1)
    T_relative = np.linalg.inv(TL) @ TR
    relative = solver.add_relative_frame_task(lf, rf, T_relative)
    relative.configure("relative", "soft", 1e3, 1e3)
    posture = solver.add_joints_task()
    posture.set_joints({n: float(v) for n, v in zip(robot.joint_names, robot.nominal)})
    posture.configure("posture", "soft", 1e-7)
    solver.add_regularization_task(1e-3)
    samples = []
    clock = time.perf_counter
    q = q0.copy()
    for _ in range(ticks):
        begin = clock()
        state[offset:offset + robot.n_joints] = q
        wrapper.state.q = state
        wrapper.update_kinematics()
        left.T_world_frame = TL
        right.T_world_frame = TR
        relative.T_a_b = T_relative
        solver.solve(True)
        samples.append(clock() - begin)
        q = wrapper.state.q[offset:offset + robot.n_joints].copy()
    return statistics.median(samples[10:])


def pink_ik_step(robot, q0, ticks: int) -> float:
    import pink
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, PostureTask, RelativeFrameTask

    model = robot.build_model()
    model.lowerPositionLimit[:] = robot.lower
    model.upperPositionLimit[:] = robot.upper
    model.velocityLimit[:] = robot.velocity_limit
    data = model.createData()
    configuration = pink.Configuration(model, data, q0.copy())
    lf, rf = robot.hand_frame("left"), robot.hand_frame("right")
    tasks = [FrameTask(lf, position_cost=1.0, orientation_cost=0.1),
             FrameTask(rf, position_cost=1.0, orientation_cost=0.1),
             RelativeFrameTask(rf, lf, position_cost=1.0, orientation_cost=0.1),
             PostureTask(cost=1e-2)]
    for task in tasks:
        task.set_target_from_configuration(configuration)
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        begin = clock()
        velocity = pink.solve_ik(configuration, tasks, DT, solver="daqp", damping=1e-3,
                                 limits=limits, safety_break=False)
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - begin)
    return statistics.median(samples[10:])


def mink_ik_step(robot, q0, ticks: int) -> float:
    import mink
    import mujoco

    from qpdual.sim.robot_model import robot_spec

    model = robot_spec(robot).compile()
    configuration = mink.Configuration(model)
    configuration.update(q0.copy())
    lf, rf = robot.hand_frame("left"), robot.hand_frame("right")
    tasks = [mink.FrameTask(lf, "site", position_cost=1.0, orientation_cost=0.1),
             mink.FrameTask(rf, "site", position_cost=1.0, orientation_cost=0.1),
             mink.RelativeFrameTask(rf, "site", lf, "site", position_cost=1.0,
                                    orientation_cost=0.1),
             mink.PostureTask(model, cost=1e-2)]
    for task in tasks:
        task.set_target_from_configuration(configuration)
    velocities = dict(zip(robot.joint_names, robot.velocity_limit.tolist()))
    limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, velocities)]
    assert model.nq == robot.n_joints, mujoco.mj_versionString()
    samples = []
    clock = time.perf_counter
    for _ in range(ticks):
        begin = clock()
        velocity = mink.solve_ik(configuration, tasks, DT, solver="daqp", damping=1e-3,
                                 limits=limits)
        configuration.integrate_inplace(velocity, DT)
        samples.append(clock() - begin)
    return statistics.median(samples[10:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robot", action="append", help="robot (repeatable; default: all bundled)")
    args = parser.parse_args()
    names = args.robot or sorted(bundled_robots())
    rows = []
    for name in names:
        robot = load_robot(name)
        grasp = grasp_for(robot.demo_grasp_center, robot.demo_grasp_width, robot=robot)
        q0 = start_posture(robot, grasp)
        runs: dict[str, list[float]] = {"tick": [], "obstacle": [], "ik": [], "placo": [],
                                        "pink": [], "mink": []}
        for _ in range(args.repeats):
            runs["tick"].append(full_tick(robot, grasp, q0, args.ticks, obstacle=False))
            runs["obstacle"].append(full_tick(robot, grasp, q0, args.ticks, obstacle=True))
            runs["ik"].append(ik_step(robot, grasp, q0, args.ticks))
            try:
                runs["placo"].append(bare_placo(robot, q0, args.ticks))
            except ValueError as error:  # PlaCo resolves mesh URIs itself
                runs["placo"].append(float("nan"))
                print(f"{name}: bare PlaCo could not load the URDF: {error}")
            for peer, step in (("pink", pink_ik_step), ("mink", mink_ik_step)):
                try:
                    runs[peer].append(step(robot, q0, args.ticks))
                except ImportError:  # the bench extra is not installed
                    runs[peer].append(float("nan"))
        med = {k: 1e6 * statistics.median(v) for k, v in runs.items()}
        rows.append((name, robot.n_joints, med))
    print(f"per-tick medians (us) over {args.repeats} runs of {args.ticks} ticks")
    print(f"{'robot':<15}{'DoF':>4}{'full tick':>11}{'+obstacle':>11}{'IK step':>10}"
          f"{'bare PlaCo':>12}{'IK/PlaCo':>10}{'pink':>9}{'mink':>9}{'pink/IK':>9}{'mink/IK':>9}")
    for name, n, m in rows:
        print(f"{name:<15}{n:>4}{m['tick']:>11.1f}{m['obstacle']:>11.1f}{m['ik']:>10.1f}"
              f"{m['placo']:>12.1f}{m['ik'] / m['placo']:>9.2f}x{m['pink']:>9.1f}{m['mink']:>9.1f}"
              f"{m['pink'] / m['ik']:>8.1f}x{m['mink'] / m['ik']:>8.1f}x")


if __name__ == "__main__":
    main()
