"""``qpdual ros2 controller | sim | demo``: the ROS 2 subcommands.

Each first makes sure the process has the ROS 2 wheels' library folders on its loader path
(:func:`qpdual.ros2.env.reexec_with_ros_libraries`: one re-exec), then imports ``rclpy``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

DEFAULT_TASK = "pick_and_place_obstacle"


def set_realtime_priority(priority: int | None, who: str) -> str | None:
    """SCHED_FIFO at ``priority`` (1-99) for this process, as a robot's control loop runs
    (needs root or CAP_SYS_NICE); ``None`` when done or not asked, else why not."""
    if priority is None:
        return None
    if not 1 <= priority <= 99:
        return f"--rt-priority: expected 1 to 99, got {priority}"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"--rt-priority: cannot run {who} at SCHED_FIFO {priority} ({exc.strerror}; needs root or CAP_SYS_NICE)"
    return None


def _prepare() -> str | None:
    from qpdual.ros2.env import reexec_with_ros_libraries

    reexec_with_ros_libraries()
    try:
        import rclpy  # noqa: F401
    except ImportError as exc:
        return f"ROS 2 is not installed here ({exc}); install the extra: pip install 'qpdual[ros2]'"
    return None


def _cmd_controller(args: argparse.Namespace) -> int:
    from qpdual.errors import InputError
    from qpdual.ros2.params import ControllerParams

    problem = _prepare()
    if problem:
        print(f"qpdual ros2 controller: error: {problem}", file=sys.stderr)
        return 2
    problem = set_realtime_priority(args.rt_priority, "the controller")
    if problem:
        print(f"qpdual ros2 controller: error: {problem}", file=sys.stderr)
        return 2
    overrides = {"task": args.task, "library": str(args.library) if args.library else None, "tick": args.tick,
                 "use_sim_time": True if args.use_sim_time else None, "autostart": True if args.autostart else None,
                 "max_obstacles": args.max_obstacles, "robot": args.robot,
                 "self_collision": True if args.self_collision else None}
    try:
        if args.params:
            params = ControllerParams.from_yaml(args.params, **overrides)
        else:
            params = ControllerParams(**{k: v for k, v in overrides.items() if v is not None}).check("arguments")
        from qpdual.ros2.controller_node import main

        return main(params, stats_out=args.stats_out, duration=args.duration)
    except (InputError, ValueError) as exc:
        print(f"qpdual ros2 controller: error: {exc}", file=sys.stderr)
        return 2


def _cmd_sim(args: argparse.Namespace) -> int:
    problem = _prepare()
    if problem:
        print(f"qpdual ros2 sim: error: {problem}", file=sys.stderr)
        return 2
    problem = set_realtime_priority(args.rt_priority, "the sim")
    if problem:
        print(f"qpdual ros2 sim: error: {problem}", file=sys.stderr)
        return 2
    from qpdual.ros2.sim_node import run

    try:
        return run(args.task, str(args.library), args.out, realtime=args.realtime, duration=args.duration,
                   startup_timeout=args.startup_timeout, inject_slots=args.inject_slots, robot=args.robot)
    except ValueError as exc:
        print(f"qpdual ros2 sim: error: {exc}", file=sys.stderr)
        return 2


def node_command(*args: str) -> list[str]:
    """The command line that runs ``qpdual ros2 ARGS`` as a child process."""
    return [sys.executable, "-m", "qpdual.cli", "ros2", *args]


def _cmd_demo(args: argparse.Namespace) -> int:
    problem = _prepare()
    if problem:
        print(f"qpdual ros2 demo: error: {problem}", file=sys.stderr)
        return 2
    from qpdual.ros2.env import node_environment
    from qpdual.sim.runner import task_skill_names
    from qpdual.sim.tasks import load_task
    from qpdual.skills.bundled import ensure_library

    task = load_task(args.task)
    ensure_library(args.library, task_skill_names(task), parcel_width=task.parcel.size[1],
                   log=lambda m: print("    " + m, file=sys.stderr))
    domain = args.domain_id if args.domain_id is not None else 1 + os.getpid() % 100
    env = node_environment(domain)
    print(f"qpdual ros2 demo: {task.name} over ROS 2 topics (domain {domain}, discovery on this machine only): "
          f"controller node + MuJoCo sim node", file=sys.stderr)
    robot = ("--robot", args.robot) if args.robot else ()
    controller = subprocess.Popen(node_command("controller", "--task", args.task, "--library", str(args.library),
                                               "--tick", "joint_state", "--use-sim-time", "--autostart", *robot),
                                  env=env)
    try:
        sim = subprocess.run(node_command("sim", args.task, "--library", str(args.library), "--out", str(args.out),
                                          *robot), env=env)
        code = sim.returncode
    finally:
        controller.terminate()
        try:
            controller.wait(timeout=10)
        except subprocess.TimeoutExpired:
            controller.kill()
            controller.wait()
    print(f"report folder: {args.out}/", file=sys.stderr)
    return code


def add_parser(sub: argparse._SubParsersAction, parents: Sequence[argparse.ArgumentParser] = ()) -> None:
    """Register ``qpdual ros2 ...`` on the main parser's subcommands (``parents``: the
    options every subcommand shares, ``-v``/``-q``)."""
    ros2 = sub.add_parser("ros2", parents=list(parents),
                          help="the controller as a ROS 2 node, the MuJoCo iCub as its robot",
                          description="The controller as a ROS 2 node (controller), the MuJoCo iCub as its "
                                      "robot (sim), or both running the pick-and-place over topics (demo). "
                                      "Needs the ros2 extra: pip install 'qpdual[ros2]'.",
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    group = ros2.add_subparsers(dest="ros2_command", required=True)

    c = group.add_parser("controller", help="run the task's skills and the QP controller as a ROS 2 node")
    c.add_argument("--params", type=Path, help="ROS 2 parameter file (YAML, qpdual_controller: ros__parameters:)")
    c.add_argument("--task", help=f"task file or bundled name (default {DEFAULT_TASK})")
    c.add_argument("--library", type=Path, help="skill library folder (default qpdual-skills)")
    c.add_argument("--tick", choices=("timer", "joint_state"), help="tick on a timer (default) or per joint state")
    c.add_argument("--robot", help="robot description: bundled name or robot.yaml (default: the parameter's, icub)")
    c.add_argument("--use-sim-time", action="store_true", help="follow /clock")
    c.add_argument("--autostart", action="store_true", help="start the task at the first joint state")
    c.add_argument("--max-obstacles", type=int, help="obstacles the avoidance skill tracks (default: the task's)")
    c.add_argument("--self-collision", action="store_true",
                   help="self-collision rows in the QP (the parameter self_collision; backend pinocchio)")
    c.add_argument("--rt-priority", type=int, help="run at SCHED_FIFO with this priority (1-99; root)")
    c.add_argument("--stats-out", type=Path, help="write per-tick latency and joint-state age (CSV) at exit")
    c.add_argument("--duration", type=float, help="exit after this many seconds (wall clock)")
    c.set_defaults(func=_cmd_controller)

    s = group.add_parser("sim", help="the MuJoCo scene as a ROS 2 robot, running a task")
    s.add_argument("task", nargs="?", default=DEFAULT_TASK, help="task file or bundled name")
    s.add_argument("--library", type=Path, default=Path("qpdual-skills"), help="skill library folder")
    s.add_argument("--out", type=Path, help="report folder (metrics, plots, run log)")
    s.add_argument("--robot", help="robot description: bundled name or robot.yaml (default icub)")
    s.add_argument("--realtime", action="store_true", help="step at wall-clock rate (default: lockstep)")
    s.add_argument("--duration", type=float, help="run this long (s; the last phase is extended)")
    s.add_argument("--inject-slots", type=int, default=0,
                   help="scene slots for obstacles injected on /qpdual/sim/inject_obstacles")
    s.add_argument("--rt-priority", type=int, help="run at SCHED_FIFO with this priority (1-99; root)")
    s.add_argument("--startup-timeout", type=float, default=120.0, help="wait this long for a controller (s)")
    s.set_defaults(func=_cmd_sim)

    d = group.add_parser("demo", help="both nodes: the pick-and-place with an obstacle, entirely over topics")
    d.add_argument("--robot", help="robot description: bundled name or robot.yaml (default icub)")
    d.add_argument("--task", default=DEFAULT_TASK, help="task file or bundled name")
    d.add_argument("--library", type=Path, default=Path("qpdual-skills"), help="skill library folder")
    d.add_argument("--out", type=Path, default=Path("reports") / "ros2_demo", help="report folder")
    d.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: from the process id)")
    d.set_defaults(func=_cmd_demo)
