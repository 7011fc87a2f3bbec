"""The controller node's parameters: a ROS 2 parameter file (YAML), checked before start.

The file is the standard ``--params-file`` layout::

    qpdual_controller:            # or /** (any node)
      ros__parameters:
        task: pick_and_place_obstacle
        library: qpdual-skills
        rate: 100.0               # Hz; must be the task's control rate
        tick: timer               # or joint_state
        use_sim_time: true
        joints: [torso_pitch, ...]
        joint_states: /joint_states
        command: /qpdual/joint_commands

It is read with ``yaml.safe_load`` (no Python tags); an unknown key, a wrong type or a bad
value raises :class:`qpdual.errors.InputError` naming the file and the parameter. The
values then become the node's ROS parameters (``ros2 param get`` shows them).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from qpdual.errors import InputError
from qpdual.robot.description import bundled_robots, load_robot

NODE_KEYS = ("qpdual_controller", "/qpdual_controller", "/**")


@dataclass
class ControllerParams:
    task: str = "pick_and_place_obstacle"
    library: str = "qpdual-skills"
    robot: str = "icub"
    rate: float = 100.0
    tick: str = "timer"
    use_sim_time: bool = False
    autostart: bool = False
    watchdog_ticks: int = 3
    #: with use_sim_time: steady-clock seconds without a joint state before the watchdog trips
    watchdog_wall_timeout: float = 1.0
    reject_unknown_joints: bool = False
    #: obstacles the avoidance skill and the QP track at once (0: as many as the task has)
    max_obstacles: int = 0
    backend: str = "pinocchio"
    #: the QP solver ("": the controller's default, goldfarb_idnani with the C kernels)
    solver: str = ""
    #: self-collision rows in the QP (arms, hands, torso, held parcel; backend pinocchio)
    self_collision: bool = False
    #: the command's joint order (empty: the robot description's ``joint_names``)
    joints: list[str] = field(default_factory=list)
    joint_states: str = "/joint_states"
    left_wrench: str = "/left_palm/wrench"
    right_wrench: str = "/right_palm/wrench"
    obstacles: str = "/qpdual/obstacles"
    parcel_pose: str = "/qpdual/parcel_pose"
    command: str = "/qpdual/joint_commands"
    #: joint velocity commands (rad/s, the servos' feed-forward); "" publishes none
    velocity_command: str = "/qpdual/joint_velocity_commands"

    def check(self, source: str = "parameters") -> "ControllerParams":
        def bad(name: str, expected: str, got: Any) -> InputError:
            return InputError(source, name, expected, repr(got))

        for f in fields(self):
            value = getattr(self, f.name)
            kind = type(f.default) if f.default is not dataclasses.MISSING else list
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
                setattr(self, f.name, value)
            if kind is list:
                if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                    raise bad(f.name, "a list of joint names", value)
            elif not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
                raise bad(f.name, f"a {kind.__name__}", value)
        try:
            robot = load_robot(self.robot)
        except ValueError:
            raise bad("robot", f"a bundled robot ({', '.join(bundled_robots())}) or a robot "
                      "description .yaml file", self.robot) from None
        names = robot.joint_names
        if not self.joints:
            self.joints = list(names)
        if self.tick not in ("timer", "joint_state"):
            raise bad("tick", "'timer' or 'joint_state'", self.tick)
        if not self.rate > 0:
            raise bad("rate", "a rate > 0 Hz", self.rate)
        if self.watchdog_ticks < 1:
            raise bad("watchdog_ticks", "an integer >= 1 (control periods)", self.watchdog_ticks)
        if not 0 <= self.max_obstacles <= 8:
            raise bad("max_obstacles", "an integer in [0, 8] (0: the task's obstacle count)", self.max_obstacles)
        if not self.watchdog_wall_timeout > 0:
            raise bad("watchdog_wall_timeout", "a time > 0 s", self.watchdog_wall_timeout)
        if self.backend not in ("pinocchio", "placo"):
            raise bad("backend", "'pinocchio' or 'placo'", self.backend)
        if self.self_collision and self.backend != "pinocchio":
            raise InputError(source, "self_collision", "false with backend 'placo' (it keeps no "
                             "self-collision rows; use backend 'pinocchio')", "true")
        unknown = [j for j in self.joints if j not in names]
        missing = [j for j in names if j not in self.joints]
        if unknown or missing or len(set(self.joints)) != len(self.joints):
            raise bad("joints", f"each of the robot's {len(names)} joints once "
                      f"(unknown {unknown}, missing {missing})", self.joints)
        for name in ("joint_states", "left_wrench", "right_wrench", "obstacles", "parcel_pose", "command"):
            if not getattr(self, name):
                raise bad(name, "a topic name", getattr(self, name))
        return self

    def ros_parameters(self) -> list:
        from rclpy.parameter import Parameter

        return [Parameter(f.name, value=getattr(self, f.name)) for f in fields(self)]

    @classmethod
    def from_yaml(cls, path: str | Path, **overrides: Any) -> "ControllerParams":
        path = Path(path)
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise InputError(str(path), "(file)", "a readable ROS 2 parameter file", exc.strerror) from None
        except yaml.YAMLError as exc:
            raise InputError(str(path), "(file)", "valid YAML (safe subset, no Python tags)",
                             str(exc).splitlines()[0]) from None
        if not isinstance(doc, dict):
            raise InputError(str(path), "(top level)", f"a mapping with the node's name ({NODE_KEYS[0]})")
        node = next((doc[k] for k in NODE_KEYS if k in doc), None)
        if not isinstance(node, dict) or not isinstance(node.get("ros__parameters"), dict):
            raise InputError(str(path), NODE_KEYS[0], f"'{NODE_KEYS[0]}: {{ros__parameters: {{...}}}}' (or '/**')")
        values = dict(node["ros__parameters"])
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(str(path), f"ros__parameters.{unknown[0]}", f"one of {sorted(known)}",
                             f"unknown parameters {unknown}")
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values).check(str(path))


def build_sequencer(params: ControllerParams):
    """The task, its skills (learned first if missing and bundled) and the sequencer."""
    from qpdual.ros2.sequencer import TaskSequencer
    from qpdual.sim.options import RunOptions
    from qpdual.sim.tasks import load_skills, load_task, task_skill_names
    from qpdual.skills.bundled import ensure_library

    task = load_task(params.task)
    if params.max_obstacles > len(task.obstacles):  # never-present stand-ins: more skill slots
        from qpdual.sim.tasks import Obstacle

        spare = tuple(Obstacle(f"perceived_{i}", "sphere", (0.05,), ()) for i in range(
            params.max_obstacles - len(task.obstacles)))
        task = dataclasses.replace(task, obstacles=(*task.obstacles, *spare))
    if abs(params.rate * task.control_period - 1.0) > 1e-9:
        raise InputError("parameters", "rate", f"the task's control rate {1 / task.control_period:g} Hz "
                         f"(task {task.name})", f"{params.rate:g}")
    library = ensure_library(params.library, task_skill_names(task), parcel_width=task.parcel.size[1])
    options = RunOptions(backend=params.backend, solver=params.solver or None, robot=params.robot,
                         self_collision=params.self_collision)
    return TaskSequencer(task, load_skills(task, library), options)
