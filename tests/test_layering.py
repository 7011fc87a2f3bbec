"""Layers import one way: robot facts and plumbing, then skills -> dual_arm -> control ->
sim and evaluation (one layer: the simulator writes the evaluation's run log, the figures
run the simulator) -> the command lines and the ROS 2 transport. A module named ``cli`` in
any package belongs to the command-line layer."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

from qpdual.robot import icub
from qpdual.robot.description import load_robot

SRC = Path(__file__).resolve().parents[1] / "src"
LAYERS = {
    "errors": 0, "files": 0, "resources": 0, "kernels": 0, "robot": 0, "_kernels": 0,
    "skills": 1, "dual_arm": 2, "control": 3, "sim": 4, "evaluation": 4,
    "cli": 5, "__main__": 5, "ros2": 5, "top": 5,
}


def layer(module: str) -> int:
    parts = module.split(".")
    if parts[-1] == "cli":
        return LAYERS["cli"]
    return LAYERS[parts[1] if len(parts) > 1 else "top"]


def imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("qpdual"):
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("qpdual")]
    return found


def test_every_import_goes_to_the_same_or_a_lower_layer():
    upward = []
    for path in sorted((SRC / "qpdual").rglob("*.py")):
        module = ".".join(path.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        for line, target in imports(path):
            if target != "qpdual" and layer(target) > layer(module):
                upward.append(f"{path.relative_to(SRC)}:{line}: {module} imports {target}")
    assert upward == []


def test_the_checker_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from qpdual.sim.scene import Scene\n")
    assert [t for _, t in imports(bad) if layer(t) > layer("qpdual.control.tasks")] == ["qpdual.sim.scene"]


def test_no_robot_constant_is_left_under_control():
    """control/ names no iCub joint, frame or module (docstrings may mention the iCub)."""
    names = set(icub.JOINT_NAMES) | {"l_hand", "r_hand", "root_link"}
    found = []
    for path in sorted((SRC / "qpdual" / "control").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                found.append(f"{path.name}:{node.lineno}: {node.value!r}")
        found += [f"{path.name}:{line}: imports {t}" for line, t in imports(path) if t.startswith("qpdual.robot.icub")]
    assert found == []


def test_the_icub_description_carries_the_icub_module_facts():
    robot = load_robot("icub")
    lower, upper = icub.joint_limits()
    np.testing.assert_array_equal(robot.lower, lower)
    np.testing.assert_array_equal(robot.upper, upper)
    np.testing.assert_allclose(robot.nominal, icub.nominal_configuration(), atol=1e-15)
    assert robot.joint_names == icub.JOINT_NAMES
    assert set(robot.self_collision_disabled) == set(icub.SELF_COLLISION_DISABLED)
    C, lb, ub = icub.additional_arm_constraints()
    np.testing.assert_allclose(robot.linear.matrix[:7, 3:8], C)
    np.testing.assert_allclose(robot.linear.matrix[7:, 10:15], C)
    finite = np.isfinite(lb)
    np.testing.assert_allclose(robot.linear.lower[:7][finite], lb[finite], atol=1e-12)
    np.testing.assert_allclose(robot.velocity_limit, icub.VELOCITY_LIMIT)
