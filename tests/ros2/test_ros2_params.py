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
    ("qpdual_controller:\n  ros__parameters:\n    robot: ur5\n", "field 'robot': expected 'icub'"),
    ("other_node:\n  ros__parameters: {}\n", "field 'qpdual_controller': expected"),
    ("qpdual_controller: [1, 2\n", "expected valid YAML"),
    ("!!python/object:os.system {}\n", "expected valid YAML"),
])
def test_bad_parameter_file_is_refused_naming_the_file_and_the_parameter(tmp_path, body, field):
    path = write(tmp_path, body)
    with pytest.raises(InputError) as error:
        ControllerParams.from_yaml(path)
    assert str(path) in str(error.value) and field in str(error.value)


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
    assert ControllerParams.from_yaml(path) == ControllerParams()


def test_the_controller_nodes_sequencer_never_imports_mujoco():
    code = "import sys, qpdual.ros2.sequencer, qpdual.control.phases; print('mujoco' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
