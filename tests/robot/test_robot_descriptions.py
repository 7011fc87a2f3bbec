"""Every bundled robot description: loads, matches the maker's full URDF, is covered by
its capsules, regenerates byte for byte, rejects broken fields, reaches its demo grasp."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from qpdual.control.collision_cover import CollisionCover
from qpdual.errors import InputError
from qpdual.resources import robots_dir
from qpdual.robot import urdf_tools
from qpdual.robot.description import bundled_robots, load_robot, read_description

REPO = Path(__file__).resolve().parents[2]
GENERATED = {"icub-official": "icub_official.urdf", "baxter": "baxter.urdf"}


def _generator(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"gen_{name.replace('-', '_')}",
                                                  REPO / "robots" / name / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_bundled_robots():
    assert {"icub", "icub-official", "baxter"} <= set(bundled_robots())


@pytest.mark.parametrize("name", sorted(bundled_robots()))
def test_every_bundled_description_loads(name):
    robot = load_robot(name)
    assert robot.n_joints >= 14
    model = robot.build_model()
    assert tuple(model.names[1:]) == robot.joint_names
    assert np.all(robot.lower <= robot.nominal) and np.all(robot.nominal <= robot.upper)


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_hand_frames_equal_the_full_urdf(name):
    """The reduced model's hand frames are Pinocchio's on the maker's full URDF (the other
    joints at their fixed values) to 1e-9 m / 1e-9 rad, at random configurations."""
    robot = load_robot(name)
    reduced = robot.build_model()
    full = pin.buildModelFromUrdf(str(_generator(name).source_urdf()))
    rd, fd = reduced.createData(), full.createData()
    rng = np.random.default_rng(7)
    for _ in range(25):
        q = rng.uniform(robot.lower, robot.upper)
        q_full = pin.neutral(full)
        for k, joint in enumerate(robot.joint_names):
            q_full[full.joints[full.getJointId(joint)].idx_q] = q[k]
        pin.framesForwardKinematics(reduced, rd, q)
        pin.framesForwardKinematics(full, fd, q_full)
        for side in ("left", "right"):
            frame = robot.hand_frame(side)
            a, b = rd.oMf[reduced.getFrameId(frame)], fd.oMf[full.getFrameId(frame)]
            assert np.linalg.norm(a.translation - b.translation) < 1e-9
            assert np.linalg.norm(pin.log3(a.rotation.T @ b.rotation)) < 1e-9


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_the_cover_contains_every_mesh_vertex(name):
    """Every vertex (a sample of 4000 per link) of every covered link's meshes and
    primitives lies inside one of the link's capsules, as the committed URDF spells them."""
    generator = _generator(name)
    reduction = urdf_tools.reduce_urdf(generator.source_urdf(), generator.JOINTS,
                                       keep_links=generator.KEEP, drop_links=generator.DROP)
    committed = urdf_tools.reduce_urdf(robots_dir() / name / GENERATED[name],
                                       generator.JOINTS, keep_links=generator.KEEP)
    rng = np.random.default_rng(3)
    covered = 0
    for link in reduction.links:
        surface = urdf_tools.link_surface(reduction, link, generator.package_dirs())
        if not len(surface.vertices):
            continue
        parts = committed.collisions[link]
        spheres = {p.element.get("name"): p for p in parts
                   if p.element.find("geometry")[0].tag == "sphere"}
        capsules = []
        for label, part in spheres.items():
            if label.endswith("_sph0"):
                other = spheres.get(label[:-1] + "1", part)
                radius = float(part.element.find("geometry")[0].get("radius"))
                capsules.append((part.placement[:3, 3], other.placement[:3, 3], radius))
        assert capsules, f"{name}: link {link} has geometry but no capsule"
        points = surface.vertices
        if len(points) > 4000:
            points = points[rng.choice(len(points), 4000, replace=False)]
        inside = np.zeros(len(points), dtype=bool)
        for a, b, r in capsules:
            inside |= urdf_tools._segment_distance(points, a, b) <= r + 1e-9
        assert inside.all(), f"{name}: {np.count_nonzero(~inside)} vertices of {link} outside"
        covered += 1
    assert covered >= 14


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_regenerating_reproduces_the_committed_urdf(name, tmp_path):
    subprocess.run([sys.executable, str(REPO / "robots" / name / "generate.py"), "--out",
                    str(tmp_path)], check=True, capture_output=True)
    from test_generated_models import same_up_to_rounding

    produced = (tmp_path / GENERATED[name]).read_text()
    assert same_up_to_rounding(produced, (robots_dir() / name / GENERATED[name]).read_text()), \
        f"{GENERATED[name]} is stale: run robots/{name}/generate.py"


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_the_cover_has_capsules_on_every_arm_link(name):
    robot = load_robot(name)
    model = robot.build_model()
    cover = CollisionCover.from_urdf(model, str(robot.urdf))
    joints = {c.joint for c in cover.capsules}
    for k in range(1, model.njoints):
        assert k in joints, f"{name}: no capsule on joint {model.names[k]}"
    assert all(s.kind in ("capsule", "sphere") and s.bulge == 0.0 for s in cover.shapes)


def _broken(tmp_path, name, edit):
    source = bundled_robots()[name]
    raw = yaml.safe_load(source.read_text())
    edit(raw)
    raw["urdf"] = str(source.parent / raw["urdf"])
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.mark.parametrize("name", sorted(GENERATED))
@pytest.mark.parametrize("field, edit", [
    ("joints", lambda raw: raw.update(joints=raw["joints"][:-2] + raw["joints"][:-3:-1])),
    ("hands.left.frame", lambda raw: raw["hands"]["left"].update(frame="no_such_frame")),
    ("hands.right.palm_normal", lambda raw: raw["hands"]["right"].update(palm_normal=[0, 0, 2])),
    ("linear_rows[0].coefficients.no_joint", lambda raw: raw.update(linear_rows=[
        {"name": "row", "coefficients": {"no_joint": 1.0}, "lower_deg": -10, "upper_deg": 10}])),
])
def test_a_broken_description_names_the_field(tmp_path, name, field, edit):
    path = _broken(tmp_path, name, edit)
    with pytest.raises(InputError) as error:
        read_description(path)
    assert error.value.field == field
    assert str(path) in str(error.value)


def _solve_grasp(robot, steps: int = 200):
    """Damped Gauss-Newton (steps at most 0.2 rad) on both hands (position and rotation) toward the demo grasp,
    clamped to the joint limits; returns the final errors (m, rad) and q."""
    model = robot.build_model()
    data = model.createData()
    q = robot.nominal.copy()
    half = robot.demo_grasp_width / 2
    targets = {}
    for side in ("left", "right"):
        R = robot.grasp_rotation[side]
        normal = R @ robot.hands[side].palm_normal
        targets[side] = pin.SE3(R, robot.demo_grasp_center - half * normal)
    frames = {side: model.getFrameId(robot.hand_frame(side)) for side in targets}
    for _ in range(steps):
        pin.framesForwardKinematics(model, data, q)
        pin.computeJointJacobians(model, data, q)
        errors, jacobians = [], []
        for side, target in targets.items():
            M = data.oMf[frames[side]]
            e = pin.log6(M.actInv(target)).vector
            J = pin.getFrameJacobian(model, data, frames[side], pin.ReferenceFrame.LOCAL)
            errors.append(e)
            jacobians.append(pin.Jlog6(M.actInv(target)) @ J)
        e, J = np.concatenate(errors), np.vstack(jacobians)
        dq = np.linalg.solve(J.T @ J + 1e-4 * np.eye(len(q)), J.T @ e)
        norm = np.linalg.norm(dq)
        q = np.clip(q + dq * min(1.0, 0.2 / norm if norm > 0 else 1.0), robot.lower, robot.upper)
    pin.framesForwardKinematics(model, data, q)
    out = {}
    for side, target in targets.items():
        M = data.oMf[frames[side]]
        out[side] = (np.linalg.norm(M.translation - target.translation),
                     np.linalg.norm(pin.log3(M.rotation.T @ target.rotation)))
    return out, q


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_both_hands_reach_the_demo_grasp(name):
    robot = load_robot(name)
    errors, q = _solve_grasp(robot)
    for side, (position, rotation) in errors.items():
        assert position < 1e-4 and rotation < 1e-3, (name, side, position, rotation)
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
