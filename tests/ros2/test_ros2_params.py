"""The controller node's parameter file, and the core package without ROS 2 (no rclpy needed)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from qpdual.errors import InputError
from qpdual.robot import icub
from qpdual.ros2.params import ControllerParams


def write(tmp_path, body: str):
    path = tmp_path / "controller.yaml"
    path.write_text(body)
    return path


def test_parameter_file_sets_the_node_parameters(tmp_path):
    path = write(tmp_path, "qpdual_controller:\n  ros__parameters:\n    tick: joint_state\n    rate: 100\n"
                           "    use_sim_time: true\n    joints: [" + ", ".join(reversed(icub.JOINT_NAMES)) + "]\n")
    p = ControllerParams.from_yaml(path)
    assert p.tick == "joint_state" and p.use_sim_time is True and p.rate == 100.0
    assert p.joints == list(reversed(icub.JOINT_NAMES))
    assert ControllerParams.from_yaml(path, tick="timer").tick == "timer"  # the command line wins


@pytest.mark.parametrize("body, field", [
    ("qpdual_controller:\n  ros__parameters:\n    rat: 100\n", "field 'ros__parameters.rat': expected one of"),
    ("qpdual_controller:\n  ros__parameters:\n    tick: sometimes\n", "field 'tick': expected 'timer' or 'joint_state'; found 'sometimes'"),
    ("qpdual_controller:\n  ros__parameters:\n    rate: fast\n", "field 'rate': expected a float"),
    ("qpdual_controller:\n  ros__parameters:\n    watchdog_ticks: 0\n", "field 'watchdog_ticks': expected an integer >= 1"),
    ("qpdual_controller:\n  ros__parameters:\n    joints: [torso_pitch]\n", "field 'joints': expected each of the robot's 17"),
    ("qpdual_controller:\n  ros__parameters:\n    robot: ur5\n", "field 'robot': expected a bundled robot"),
    ("qpdual_controller:\n  ros__parameters:\n    self_collision: 1\n", "field 'self_collision': expected a bool; found 1"),
    ("qpdual_controller:\n  ros__parameters:\n    backend: placo\n    self_collision: true\n",
     "field 'self_collision': expected false with backend 'placo'"),
    ("qpdual_controller:\n  ros__parameters:\n    backend: drake\n", "field 'backend': expected 'pinocchio' or 'placo'"),
    ("other_node:\n  ros__parameters: {}\n", "field 'qpdual_controller': expected"),
    ("qpdual_controller: [1, 2\n", "expected valid YAML"),
    ("!!python/object:os.system {}\n", "expected valid YAML"),
])
def test_bad_parameter_file_is_refused_naming_the_file_and_the_parameter(tmp_path, body, field):
    path = write(tmp_path, body)
    with pytest.raises(InputError) as error:
        ControllerParams.from_yaml(path)
    assert str(path) in str(error.value) and field in str(error.value)


def test_self_collision_parameter_reaches_the_controller_config(tmp_path):
    """``self_collision: true`` in the file (or the command line's override) turns the
    controller's self-collision rows on, through the run options the node builds."""
    from qpdual.sim.options import RunOptions, controller_config
    from qpdual.sim.tasks import load_task

    path = write(tmp_path, "qpdual_controller:\n  ros__parameters:\n    self_collision: true\n")
    p = ControllerParams.from_yaml(path)
    assert p.self_collision is True
    assert ControllerParams.from_yaml(write(tmp_path, "qpdual_controller:\n  ros__parameters: {}\n"),
                                      self_collision=True).self_collision is True
    assert ControllerParams().check().self_collision is False  # opt-in
    task = load_task(p.task)
    on = controller_config(task, RunOptions(backend=p.backend, robot=p.robot, self_collision=p.self_collision))
    assert on.self_collision is True
    assert controller_config(task, RunOptions()).self_collision is False
    # the run options refuse what the backend cannot honour, naming the option
    with pytest.raises(ValueError, match="option self_collision: backend 'placo' keeps no self-collision rows"):
        controller_config(load_task("pick_and_place"), RunOptions(backend="placo", self_collision=True))
    with pytest.raises(ValueError, match="option self_collision: expected True or False, got 'yes'"):
        controller_config(task, RunOptions(self_collision="yes"))  # type: ignore[arg-type]


def test_core_package_and_command_line_never_import_rclpy():
    code = ("import sys, qpdual.cli, qpdual.sim.closed_loop, qpdual.sim.runner, qpdual.ros2, qpdual.ros2.env, "
            "qpdual.ros2.params, qpdual.ros2.messages, qpdual.ros2.cli; qpdual.cli.build_parser(); "
            "print('rclpy' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


def test_example_parameter_file_lists_every_parameter_at_its_default():
    from dataclasses import fields
    from pathlib import Path

    import yaml

    path = Path(__file__).resolve().parents[2] / "examples" / "ros2_controller.yaml"
    written = yaml.safe_load(path.read_text())["qpdual_controller"]["ros__parameters"]
    assert set(written) == {f.name for f in fields(ControllerParams)}
    assert ControllerParams.from_yaml(path) == ControllerParams().check()


def test_the_controller_nodes_sequencer_never_imports_mujoco():
    code = "import sys, qpdual.ros2.sequencer, qpdual.control.phases; print('mujoco' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


def test_the_controller_node_builds_its_task_and_controller_with_mujoco_unimportable(tmp_path):
    """The whole controller side of the node (task file, skills, the phase sequencer and
    the controller, one tick) with ``import mujoco`` failing: the MuJoCo scene is the sim
    node's alone. On the official iCub model, given by the ``robot`` parameter."""
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import numpy as np\n"
        "from qpdual.ros2.params import ControllerParams, build_sequencer\n"
        f"params = ControllerParams(library={str(tmp_path / 'skills')!r}, robot='icub-official').check()\n"
        "sequencer = build_sequencer(params)\n"
        "phases = sequencer.phases\n"
        "command, status, phase = phases.step(0.0, phases.q_start.copy(), np.zeros(17), {})\n"
        "assert np.all(np.isfinite(command.velocity)), command\n"
        "print(phases.robot.name, len(params.joints), status.code.name)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    name, joints, _ = done.stdout.split()
    assert (name, joints) == ("icub-official", "17")


def test_an_unknown_robot_parameter_is_refused_naming_it():
    with pytest.raises(InputError, match=r"field 'robot': expected a bundled robot"):
        ControllerParams(robot="atlas").check()


def test_freeze_startup_heap_moves_the_live_objects_out_of_the_collectors_reach():
    """In a fresh process (gc.freeze is process state): the objects alive after loading the
    controller are frozen, and what is allocated afterwards is not."""
    code = ("import gc, qpdual.control\n"
            "from qpdual.ros2.env import freeze_startup_heap\n"
            "n = freeze_startup_heap()\n"
            "young = [[i] for i in range(1000)]\n"
            "print(n, gc.get_freeze_count(), sum(len(gc.get_objects(g)) for g in range(3)) < n)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    frozen, count, fewer_young = out.stdout.split()
    assert int(frozen) == int(count) > 10_000
    assert fewer_young == "True"  # the collector now sees only what came after
