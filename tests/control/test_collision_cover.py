"""The collision cover: every collision shape of the robot (MuJoCo's geoms, the URDF's
shapes) and the held parcel lie inside what the QP's clearance rows keep clear."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.collision_cover import BOX_BULGE, CollisionCover, box_capsules
from qpdual.control.config import ControllerConfig
from qpdual.resources import icub_mjcf, icub_urdf

ROBOT_CONTYPE = 2  # the robot's collision group in the MJCF (ClearanceMonitor's too)


@pytest.fixture(scope="module")
def model():
    return pin.buildModelFromUrdf(str(icub_urdf()))


@pytest.fixture(scope="module")
def cover(model):
    return CollisionCover.from_urdf(model, str(icub_urdf()))


def cover_distance(capsules, points):
    """Signed distance (m) of each point (n, 3) to the union of capsules [(a, b, r)]."""
    best = np.full(len(points), np.inf)
    for a, b, r in capsules:
        a, b = np.asarray(a), np.asarray(b)
        u = b - a
        length2 = u @ u
        t = np.zeros(len(points)) if length2 == 0 else np.clip((points - a) @ u / length2, 0, 1)
        best = np.minimum(best, np.linalg.norm(points - a - t[:, None] * u, axis=1) - r)
    return best


def box_points(half, rng, n=300):
    """Corners, edge midpoints, face centres and random face points of [-half, half]."""
    half = np.asarray(half)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    pts = [signs * half]
    for axis in range(3):
        mid = signs.copy()
        mid[:, axis] = 0.0
        pts.append(mid * half)  # edge midpoints (and face centres when two are 0)
        face = rng.uniform(-1, 1, (n // 3, 3))
        face[:, axis] = rng.choice([-1.0, 1.0], n // 3)
        pts.append(face * half)
    return np.vstack(pts)


def capsule_points(a, b, r, rng, n=200):
    """Points on the capsule's surface: both tips, rims of the ends, random cylinder and
    cap points (a == b: a sphere)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    u = b - a
    length = np.linalg.norm(u)
    axis = u / length if length > 0 else np.array([0.0, 0.0, 1.0])
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    ends = np.where((directions @ axis)[:, None] > 0, b, a)
    pts = [ends + r * directions, [a - r * axis, b + r * axis]]
    if length > 0:
        phi = rng.uniform(0, 2 * np.pi, n)
        s = rng.uniform(0, 1, n)[:, None]
        ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        pts.append(a + s * u + r * ring)
    return np.vstack(pts)


def mujoco_geom_points(m, d, g, rng):
    """Surface points (world, m) of MuJoCo geom ``g`` at the current kinematics."""
    kind, size = m.geom_type[g], m.geom_size[g]
    R, p = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        local = box_points(size, rng)
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = capsule_points(np.zeros(3), np.zeros(3), size[0], rng)
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        local = capsule_points([0, 0, -size[1]], [0, 0, size[1]], size[0], rng)
    elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        phi = rng.uniform(0, 2 * np.pi, 300)
        z = np.r_[np.full(100, -size[1]), np.full(100, size[1]), rng.uniform(-size[1], size[1], 100)]
        rho = np.r_[np.sqrt(rng.uniform(0, 1, 200)), np.ones(100)] * size[0]
        local = np.c_[rho * np.cos(phi), rho * np.sin(phi), z]
    else:
        raise AssertionError(f"geom {g}: type {kind} not sampled by this test")
    return local @ R.T + p


def test_palm_pad_corners_lie_inside_the_cover_not_12_mm_outside(model, cover):
    """Regression (issue 10): the one capsule of radius |(h_y, h_z)| that stood for the
    70 x 60 x 8 mm palm pad left its corners 12.6 mm outside; the grid of capsules holds
    every corner, and bulges at most BOX_BULGE past the pad."""
    geometry = pin.buildGeomFromUrdf(model, str(icub_urdf()), pin.GeometryType.COLLISION)
    boxes = [o for o in geometry.geometryObjects if type(o.geometry).__name__ == "Box"]
    assert len(boxes) == 2  # both palm pads
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    for obj in boxes:
        half = np.asarray(obj.geometry.halfSide)
        corners = (signs * half) @ obj.placement.rotation.T + obj.placement.translation
        # main's conversion, for the record of what was wrong
        radius = float(np.hypot(half[1], half[2]))
        e = obj.placement.rotation[:, 0] * (half[0] - radius)
        old = cover_distance([(obj.placement.translation - e, obj.placement.translation + e, radius)], corners)
        assert old.max() == pytest.approx(0.0126, abs=2e-4)
        mine = [(c.a, c.b, c.radius) for c in cover.capsules if c.joint == obj.parentJoint]
        assert cover_distance(mine, corners).max() <= 1e-9
    pads = [s for s in cover.shapes if s.kind == "box"]
    assert sorted(s.name for s in pads) == ["l_palm_pad", "r_palm_pad"]
    for s in pads:
        assert len(s.capsules) == 4 and 0.0 < s.bulge <= BOX_BULGE
        assert s.bulge == pytest.approx(0.0054, abs=1e-4)


@pytest.mark.parametrize("kernels", ["python", "c"])
def test_every_mujoco_robot_geom_and_the_parcel_lie_inside_the_controller_cover(kernels):
    """At random joint configurations, points on every MuJoCo geom of the robot's collision
    group (surfaces, tips, corners) and on the held parcel are inside the controller's own
    distance function: the clearance rows' signed distance to a zero-radius obstacle there
    is <= 1e-9 m for some body (Python rows, and the C kernel's own kinematics)."""
    backend = PinocchioQPBackend(
        ControllerConfig(kernels=kernels, obstacle_influence_distance=5.0, max_obstacle_rows=64),
        grasp_axis=np.array([0.0, 0.0, -1.0]))
    clearance, pm, pd = backend.clearance, backend.model, backend.data
    assert (clearance._kernel_module is not None) == (kernels == "c")
    m = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    d = mujoco.MjData(m)
    robot = np.flatnonzero(m.geom_contype == ROBOT_CONTYPE)
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in robot}
    kinds = {int(m.geom_type[g]) for g in robot}
    assert {"l_palm_pad", "r_palm_pad", "chest_trunk", "torso_pitch_link", "l_fingers"} <= names
    assert kinds == {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE}
    assert names == {s.name for s in clearance.cover.shapes}  # one covered shape per geom
    qadr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, pm.names[j])]
            for j in range(1, pm.njoints)]
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "root_link")
    rng = np.random.default_rng(17)
    rows, lower, upper = backend._obstacle_rows, backend._obstacle_lower, backend._obstacle_upper
    parcel_half = np.array([0.06, 0.12, 0.05])
    worst = {}
    for trial in range(5):
        q = rng.uniform(pm.lowerPositionLimit, pm.upperPositionLimit)
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        R_root, p_root = d.xmat[root].reshape(3, 3), d.xpos[root]
        pin.computeJointJacobians(pm, pd, q)
        hand = pin.updateFramePlacement(pm, pd, backend.frame_ids[0]).homogeneous
        # a parcel held somewhere in front of the left palm, a random tilt
        T = np.eye(4)
        T[:3, :3] = pin.exp3(rng.normal(scale=0.3, size=3))
        T[:3, 3] = rng.normal(scale=0.05, size=3) + [0.0, 0.0, -0.12]
        clearance.set_parcel(2 * parcel_half, T)
        samples = [(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g),
                    (mujoco_geom_points(m, d, g, rng) - p_root) @ R_root) for g in robot]
        # (parcel points pushed 1e-10 m outward: a point exactly on a face is at distance 0,
        # where the row has no normal and the pair is skipped)
        parcel = box_points(parcel_half, rng) * (1.0 + 1e-9)
        samples.append(("parcel", parcel @ (hand @ T)[:3, :3].T + (hand @ T)[:3, 3]))
        for name, points in samples:
            for point in points[:: 1 if trial < 2 else 3]:
                obstacle = np.array([[*point, 0.0]])
                if kernels == "c":
                    clearance.fill(pm, pd, obstacle, hand, 0.01, rows, lower, upper, backend.active, q=q)
                    distances = [dist for dist, _ in clearance.pairs]
                else:
                    distances = [p[0] for p in clearance.pairs_in_range(pd, obstacle, hand)]
                inside = min(distances)
                worst[name] = max(worst.get(name, -np.inf), inside)
    assert set(worst) == names | {"parcel"}
    assert max(worst.values()) <= 1e-9, {k: v for k, v in worst.items() if v > 1e-9}


def test_reported_bulge_is_the_largest_distance_from_the_cover_to_its_shape(cover):
    """Each shape's bulge is what sampled points on its cover's surface show (capsules and
    spheres are their own cover, bulge 0; the palm pad's grid is within 1e-4 m tight)."""
    rng = np.random.default_rng(3)
    m = mujoco.MjModel.from_xml_path(str(icub_mjcf()))
    for shape in cover.shapes:
        caps = [cover.capsules[i] for i in shape.capsules]
        if shape.kind in ("capsule", "sphere"):
            assert len(caps) == 1 and shape.bulge == 0.0
            continue
        # distance of each capsule-surface point to the pad box (in the pad's frame: the
        # capsules lie along its long axis, centred about its centre)
        centre = np.mean([np.add(c.a, c.b) / 2 for c in caps], axis=0)
        axis = np.subtract(caps[0].b, caps[0].a)
        axis /= np.linalg.norm(axis)
        offsets = np.array([np.add(c.a, c.b) / 2 - centre for c in caps])
        side = offsets[np.argmax(np.linalg.norm(offsets, axis=1))]
        side /= np.linalg.norm(side)
        frame = np.array([axis, side, np.cross(axis, side)])
        half = np.sort(m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, shape.name)])[::-1]
        outside = []
        for c in caps:
            pts = (capsule_points(c.a, c.b, c.radius, rng, 2000) - centre) @ frame.T
            pts = pts[cover_distance([(c.a, c.b, c.radius) for c in caps],
                                     pts @ frame + centre) >= -1e-12]  # on the union's surface
            outside.append(np.linalg.norm(pts - np.clip(pts, -half, half), axis=1))
        sampled = float(np.max(np.concatenate(outside)))
        assert sampled <= shape.bulge + 1e-9
        assert sampled >= shape.bulge - 1e-4


def test_box_cover_takes_the_fewest_capsules_for_the_bulge_and_refuses_bad_sizes():
    segments, radius, bulge = box_capsules([0.035, 0.03, 0.004], 0.006)
    assert len(segments) == 4 and bulge <= 0.006
    assert len(box_capsules([0.035, 0.03, 0.004], 0.008)[0]) == 3  # 7.5 mm with 3
    rng = np.random.default_rng(0)
    for half in ([0.05, 0.05, 0.05], [0.1, 0.01, 0.02], [0.02, 0.03, 0.01]):
        segments, radius, bulge = box_capsules(half, 0.01)
        points = box_points(half, rng)
        assert cover_distance([(a, b, radius) for a, b in segments], points).max() <= 1e-12
    for bad in ([0.1, 0.0, 0.1], [0.1, 0.1], [np.inf, 0.1, 0.1]):
        with pytest.raises(ValueError, match="box half extents"):
            box_capsules(bad)
