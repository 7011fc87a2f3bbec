"""Obstacle contacts are failures, and late obstacles near the palm are not touched.

Scenes: ``pick_and_place_obstacle`` with its obstacle replaced by one that appears during
transport a chosen gap (5-15 mm, MuJoCo's distance to the nearest robot geom or the
parcel) ahead of the leading (right) hand along the parcel's motion, where that hand is
at that time in a first run without obstacle (the run is deterministic up to the
appearance, so the gap is the true one when the obstacle appears).
"""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.config import ControllerConfig
from qpdual.evaluation import compute_metrics
from qpdual.evaluation.report import SUMMARY_METRICS, write_report
from qpdual.sim.closed_loop import MAX_RECORDED_CONTACTS, ClosedLoop, RunOptions
from qpdual.sim.runner import load_skills
from qpdual.sim.sensing import ClearanceMonitor
from qpdual.sim.tasks import Obstacle, ObstacleEvent, load_task
from qpdual.skills.bundled import ensure_library

SKILLS = ["pick_and_place", "avoid_conservative", "hold", "hold_distance"]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("skills"), SKILLS)


@pytest.fixture(scope="module")
def base():
    return load_task("pick_and_place_obstacle")


@pytest.fixture(scope="module")
def nominal(library, base):
    task = dataclasses.replace(base, obstacles=())
    result = ClosedLoop(task, load_skills(task, library), RunOptions()).run()
    assert result.log.metadata.extra["obstacle_contacts"] == []
    assert result.log.metadata.extra["obstacle_contact_count"] == 0
    return result


def late_obstacle(library, base, nominal, t_appear, gap, shape, size, lateral=(0.0, 0.0, 0.0)):
    """The obstacle (an ``Obstacle``) whose surface is ``gap`` m ahead of the leading hand
    (offset by ``lateral`` m) at ``t_appear``, and the robot geom nearest to it then."""
    log = nominal.log
    k = int(np.searchsorted(log.t, t_appear))
    motion = log.parcel_position[k + 1] - log.parcel_position[k - 1]
    motion /= np.linalg.norm(motion)
    hands = log.hand_position[k]
    lead = int(np.argmax((hands - log.parcel_position[k]) @ motion))
    probe = dataclasses.replace(base, obstacles=(
        Obstacle("probe", shape, size, (ObstacleEvent(t=99.0, action="appear", position=(0, 0, 0)),)),))
    scene = ClosedLoop(probe, load_skills(probe, library), RunOptions()).scene
    scene.data.qpos[:] = nominal.qpos_trace[k]
    mujoco.mj_forward(scene.model, scene.data)
    monitor = ClearanceMonitor(scene)
    start = hands[lead] + np.asarray(lateral)
    scene.set_obstacle(0, shape, size[0] if shape == "sphere" else size, start)

    def distance(step):
        scene.move_obstacle(0, start + step * motion)
        c = monitor.compute()[0]
        return min(c.robot, c.parcel), c.robot_geom

    low, high = 0.0, 0.3
    for _ in range(50):  # the surface gap grows along the motion: bisect for it
        middle = 0.5 * (low + high)
        low, high = (middle, high) if distance(middle)[0] < gap else (low, middle)
    placed, geom = distance(high)
    assert placed == pytest.approx(gap, abs=1e-6)
    position = tuple(float(x) for x in start + high * motion)
    nearest = mujoco.mj_id2name(scene.model, mujoco.mjtObj.mjOBJ_GEOM, geom)
    return Obstacle("late", shape, size, (ObstacleEvent(t=t_appear, action="appear", position=position),)), nearest


def run_with(library, base, obstacle, **options):
    task = dataclasses.replace(base, obstacles=(obstacle,))
    result = ClosedLoop(task, load_skills(task, library), RunOptions(**options)).run()
    return result, compute_metrics(result.log)


SCENES = [  # (appear s, gap m, shape, size m, lateral offset m)
    (2.0, 0.005, "sphere", (0.03,), (0.0, 0.0, 0.0)),    # nearest: the right palm pad
    (2.0, 0.015, "box", (0.03, 0.03, 0.03), (0.0, 0.0, 0.03)),
    (2.0, 0.010, "sphere", (0.03,), (-0.03, 0.0, 0.0)),
    (2.5, 0.010, "box", (0.03, 0.03, 0.03), (0.0, 0.0, 0.0)),  # nearest: the back of the hand
    (2.5, 0.005, "box", (0.03, 0.03, 0.03), (0.0, 0.0, -0.03)),
    (3.0, 0.015, "sphere", (0.02,), (0.0, 0.0, 0.03)),
]


@pytest.mark.parametrize("t_appear, gap, shape, size, lateral", SCENES,
                         ids=[f"{s[2]}-{1e3 * s[1]:.0f}mm-t{s[0]}-{i}" for i, s in enumerate(SCENES)])
def test_late_obstacle_ahead_of_the_leading_hand_is_never_touched(library, base, nominal, t_appear, gap,
                                                                   shape, size, lateral):
    """Issue 10's target: an obstacle appearing 5-15 mm ahead of the leading hand during
    transport causes no contact; the run either succeeds or ends in a recorded safe stop
    (avoidance through the obstacle is impossible), never a contact counted as success."""
    obstacle, nearest = late_obstacle(library, base, nominal, t_appear, gap, shape, size, lateral)
    assert nearest.startswith("r_")  # the leading hand is the right one (+y transport)
    result, metrics = run_with(library, base, obstacle)
    extra = result.log.metadata.extra
    assert extra["obstacle_contact_count"] == 0, extra["obstacle_contacts"][:3]
    assert metrics["obstacle_contact"].passed is True
    after = result.log.t >= t_appear
    assert np.all(result.log.clearance[after] > 0.0)
    # the distance the obstacle appeared at is kept (the rows hold it from d_s = 10 mm in),
    # less the real arm catching up with its reference (measured: 2.9 mm left of a 5 mm
    # gap, over 72 such scenes)
    assert np.min(result.log.clearance[after]) >= min(gap, 0.01) - 0.0025
    assert metrics.success or extra["safe_stop"] is not None


def test_a_contact_fails_the_run_in_metrics_report_and_metrics_json(library, base, nominal, tmp_path):
    """Without the clearance rows the right hand runs into a late obstacle: MuJoCo's
    contacts are recorded (time, obstacle slot, geom name, depth), the obstacle_contact
    metric fails, the run is no success, and the table and metrics.json say so."""
    obstacle, _ = late_obstacle(library, base, nominal, 2.5, 0.005, "sphere", (0.03,))
    result, metrics = run_with(library, base, obstacle, controller={"obstacle_clearance": False})
    extra = result.log.metadata.extra
    contacts = extra["obstacle_contacts"]
    assert extra["obstacle_contact_count"] >= len(contacts) > 0
    assert len(contacts) <= MAX_RECORDED_CONTACTS
    first = contacts[0]
    assert set(first) == {"t", "slot", "geom", "depth"}
    assert first["slot"] == 0 and first["geom"].startswith("r_") and first["t"] >= 2.5
    assert all(c["depth"] >= 0.0 for c in contacts)  # MuJoCo contacts: touching or penetrating
    m = metrics["obstacle_contact"]
    assert m.value is True and m.passed is False and first["geom"] in m.note
    assert not metrics.success
    assert "obstacle_contact" in SUMMARY_METRICS
    report = write_report(tmp_path / "report", result.log, metrics, plots=False)
    assert any(line.startswith("obstacle contact") and "FAIL" in line for line in report.summary.splitlines())
    doc = json.loads(report.metrics_path.read_text())
    assert doc["success"] is False and doc["metrics"]["obstacle_contact"]["passed"] is False
    # the metadata survives the run log's round trip
    assert json.loads(json.dumps(extra["obstacle_contacts"])) == contacts


def test_obstacle_touching_the_palm_pad_corner_is_seen_touching_by_the_clearance_rows(nominal):
    """Regression (issue 10): a sphere touching a corner of the right palm pad in MuJoCo
    (distance 0 there, at the robot's posture mid-transport) was believed several mm away
    by the QP (3.6 mm for the worst corner here, on main; the pad's one capsule alone left
    the corners 12.6 mm outside); with the cover the rows see it at <= 0 (the distance
    they keep clear), in Python and in the C kernel."""
    from qpdual.resources import icub_mjcf

    m = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    d = mujoco.MjData(m)
    k = int(np.searchsorted(nominal.log.t, 2.5))
    q = nominal.log.q[k]
    backends = [PinocchioQPBackend(ControllerConfig(kernels=kernels, obstacle_influence_distance=0.08,
                                                    max_obstacle_rows=16),
                                   grasp_axis=np.array([0.0, 0.0, -1.0])) for kernels in ("python", "c")]
    pm = backends[0].model
    adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, pm.names[j])] for j in range(1, pm.njoints)]
    d.qpos[adr] = q
    mujoco.mj_kinematics(m, d)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "r_palm_pad")
    R, centre, half = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
    radius = 0.03
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    for sign in signs:
        # outward from the corner, inside its normal cone: the corner is the pad's nearest point
        outward = R @ (sign * np.array([1.0, 1.0, 0.2]))
        outward /= np.linalg.norm(outward)
        corner = centre + R @ (sign * half)
        obstacle = np.array([[*(corner + radius * outward), radius]])
        local = R.T @ (obstacle[0, :3] - centre)
        assert np.linalg.norm(local - np.clip(local, -half, half)) == pytest.approx(radius, abs=1e-12)
        beliefs = []
        for b in backends:
            pin.computeJointJacobians(b.model, b.data, q)
            hand = pin.updateFramePlacement(b.model, b.data, b.frame_ids[0]).homogeneous
            b.clearance.fill(b.model, b.data, obstacle, hand, 0.01, b._obstacle_rows, b._obstacle_lower,
                             b._obstacle_upper, b.active, q=q)
            beliefs.append(min(dist for dist, _ in b.clearance.pairs))
            # the row holds the approach: at d <= 0 < d_s the distance may not shrink
            assert np.all(b._obstacle_lower[:b.clearance.rows_used][
                np.array([dist for dist, _ in b.clearance.pairs]) <= b.clearance.safety] == 0.0)
        assert max(beliefs) <= 1e-9, beliefs
        assert beliefs[0] == pytest.approx(beliefs[1], abs=1e-12)


def parcel_outside_declared(library, task, declare: bool):
    """Largest distance (m) of a real parcel corner outside the box the clearance rows
    used on the tick before, over transport and place, with the closed loop's per-tick
    declaration (``declare``) or with the grasp's planned pose kept."""
    loop = ClosedLoop(task, load_skills(task, library), RunOptions())
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    corners = signs * np.asarray(task.parcel.size) / 2
    declare_parcel, worst = loop._declare_parcel, [0.0]

    def checked(q_ref, T_parcel):
        clearance = loop.controller.backend.clearance
        if loop.task.phase_at(loop.scene.data.time - 1e-9).name in ("transport", "place"):
            box = loop._parcel_kinematics.pose(q_ref) @ clearance.parcel_in_hand
            local = (corners @ T_parcel[:3, :3].T + T_parcel[:3, 3] - box[:3, 3]) @ box[:3, :3]
            half = np.asarray(clearance.parcel_half)
            worst[0] = max(worst[0], float(np.max(np.linalg.norm(local - np.clip(local, -half, half), axis=1))))
        if declare:
            declare_parcel(q_ref, T_parcel)

    loop._declare_parcel = checked
    assert loop.run().log.metadata.extra["safe_stop"] is None
    return worst[0]


@pytest.mark.parametrize("mass", [0.3, 0.6])
def test_the_held_parcel_the_rows_keep_clear_is_where_the_real_parcel_is(library, base, mass):
    """The grasp's planned parcel pose is off the real one by the servos' compression and
    the sag in the palms (real corners 3.1 mm outside it at 0.3 kg, 5.1 mm at 0.6 kg,
    measured); declared each held tick from the measured pose, the real parcel stays
    within a tick's motion (< 0.5 mm) of the box the rows keep clear."""
    task = dataclasses.replace(base, obstacles=(), parcel=dataclasses.replace(base.parcel, mass=mass))
    planned = parcel_outside_declared(library, task, declare=False)
    assert planned > 0.0025
    assert parcel_outside_declared(library, task, declare=True) < 0.0005


@pytest.mark.parametrize("half", [(0.015, 0.03, 0.03), (0.03, 0.03, 0.03), (0.015, 0.015, 0.015), (0.1, 0.02, 0.05)])
def test_a_box_obstacle_is_covered_by_its_cell_spheres_with_a_small_bulge(half):
    """Sampled points of the box (corners, faces, inside) lie in some cell sphere; the
    spheres bulge at most (sqrt 3 - 1) x the cell size past the faces (5.5 mm for the
    campaign's boxes, half extents 15-30 mm; the octant spheres bulged 15 mm)."""
    from qpdual.sim.closed_loop import BOX_CELL, box_cells

    half = np.asarray(half)
    centres, radius = box_cells(half)
    rng = np.random.default_rng(3)
    points = rng.uniform(-half, half, (4000, 3))
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    faces = points.copy()
    axis = rng.integers(0, 3, len(faces))
    faces[np.arange(len(faces)), axis] = np.sign(rng.normal(size=len(faces))) * half[axis]
    for p in (points, corners, faces):
        gaps = np.linalg.norm(p[:, None, :] - centres[None], axis=2).min(axis=1)
        assert gaps.max() <= radius + 1e-12
    # bulge past each face: the spheres' reach beyond the box along each axis
    bulge = (np.abs(centres) + radius).max(axis=0) - half
    cell = half / np.minimum(np.maximum(np.ceil(half / BOX_CELL - 1e-9), 1), 4)
    assert np.all(bulge <= np.linalg.norm(cell) - cell.min() + 1e-12)
    if np.all(half <= 4 * BOX_CELL):
        assert bulge.max() <= (np.sqrt(3) - 1) * BOX_CELL + 1e-9
