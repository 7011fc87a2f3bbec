"""Self-collision rows (issue 17): velocity dampers between the robot's own capsules.

The crossing motion: two independent hand targets (closed chain off), each on the other
side of the body (the left hand 12 cm to the robot's right of the sagittal plane, the
right hand 12 cm to its left), so that the forearms and hands would pass through each
other. Kinematic roll-outs: q follows the command exactly (the closed loop through
MuJoCo is in tests/sim/test_self_collision_closed_loop.py).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.collision_cover import SelfCollisionPairs, segment_closest_points
from qpdual.control.config import ControllerConfig
from qpdual.control.constraints import SelfCollisionAvoidance, self_collision_lower_bound
from qpdual.control.controller import DualArmController, Grasp, StatusCode
from qpdual.dual_arm.grasp import PALMS_FACING_ROTATION
from qpdual.dual_arm.skill_sources import GraspMaintenance
from qpdual.robot import icub

SAFETY = ControllerConfig().self_collision_safety_distance
INFLUENCE = ControllerConfig().self_collision_influence_distance


def crossing_grasp(center=(-0.25, 0.0, 0.08), reach: float = 0.12) -> Grasp:
    """Palms-facing hand targets swapped: the left hand at +reach y (the robot's right),
    the right hand at -reach y."""
    hands = []
    for y in (reach, -reach):
        T = np.eye(4)
        T[:3, :3] = PALMS_FACING_ROTATION
        T[:3, 3] = (0.0, y, 0.0)
        hands.append(T)
    return Grasp(np.asarray(center, dtype=float), np.eye(3), hands[0], hands[1])


def probe(urdf_model=None) -> SelfCollisionAvoidance:
    """Every checked pair, however far (distances of the whole robot, for the checks)."""
    config = ControllerConfig(dt=1e-3, self_collision=True, self_collision_influence_distance=1.0,
                              max_self_collision_rows=10_000)
    return DualArmController(grasp=crossing_grasp(), config=config).backend.self_collision


def roll_out(controller: DualArmController, ticks: int, q=None, check=None, every: int = 10):
    """Kinematic roll-out from ``q`` (default nominal); ``check(k, q, command, status)``."""
    q = icub.nominal_configuration() if q is None else q.copy()
    dq = np.zeros(17)
    commands = []
    status = None
    for k in range(ticks):
        command, status = controller.step(q, dq, {}, k * 1e-3)
        q, dq = command.position, command.velocity
        commands.append(dq)
        if check is not None and k % every == 0:
            check(k, q, command, status)
    return q, np.array(commands), status


def closest_pairs(sc: SelfCollisionAvoidance, model, data, q) -> dict[str, float]:
    """Smallest surface distance (m) per shape pair at q, exact (every checked capsule
    pair, by the segment distance)."""
    pin.forwardKinematics(model, data, q)
    out: dict[str, float] = {}
    names = sc.capsule_names
    for i, j in zip(sc._pi.tolist(), sc._pj.tolist()):
        a_i, b_i, r_i, s_i = sc.capsule_in_world(data, i)
        a_j, b_j, r_j, s_j = sc.capsule_in_world(data, j)
        d = segment_closest_points(a_i.tolist(), b_i.tolist(), a_j.tolist(), b_j.tolist())[0] - r_i - r_j
        key = f"{s_i}|{s_j}"
        out[key] = min(out.get(key, math.inf), d)
    assert names  # the table is not empty
    return out


@pytest.fixture(scope="module", params=[None, "daqp"], ids=["default_solver", "daqp"])
def crossing_runs(request):
    """The crossing motion with and without self-collision rows, on the default solver
    (:func:`qpdual.control.config.default_solver`: the compiled goldfarb_idnani with the
    kernels) and on DAQP: the smallest distance per arm-arm shape pair over the run, and
    the final posture. Held at d_s from ~1.3 s on, the roll-out grows a rounding-level
    difference ~3x per 0.1 s (a 1e-15 rad change of the start moves the final posture by
    3e-5 rad with DAQP alone): the two solvers end in different postures, so the tests
    compare distances and rates at each run's own posture, never the postures."""
    sc = probe()
    model = sc.model
    data = model.createData()
    runs = {}
    for on in (False, True):
        controller = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(
            dt=1e-3, closed_chain="off", hand_gain=5.0, self_collision=on, solver=request.param))
        worst: dict[str, float] = {}

        def check(k, q, command, status, worst=worst):
            for name, d in closest_pairs(sc, model, data, q).items():
                worst[name] = min(worst.get(name, math.inf), d)

        q, commands, status = roll_out(controller, 3000, check=check)
        runs[on] = (worst, q, commands, status, controller)
    return runs


def test_checked_pairs_cross_branches_and_the_disabled_ones_are_adjacent_own_arm_or_listed():
    sc = probe()
    pairs: SelfCollisionPairs = sc.pair_set
    branches = pairs.branches
    assert set(branches) == {"chain:torso_pitch", "chain:l_shoulder_pitch", "chain:r_shoulder_pitch",
                             "hand:l_wrist_yaw", "hand:r_wrist_yaw"}
    assert all(branches[i] != branches[j] for i, j in pairs.pairs)
    names = {frozenset((d.a, d.b)): d.reason for d in pairs.disabled}
    assert names[frozenset(("chest_trunk", "l_shoulder_pitch_link"))] == "adjacent"
    assert names[frozenset(("l_palm_pad", "l_wrist_pitch_link"))] == "adjacent"
    assert names[frozenset(("l_palm_pad", "l_elbow_link"))] == "same_chain"
    assert names[frozenset(("chest_trunk", "r_shoulder_roll_link"))] == "listed"
    assert names[frozenset(("l_shoulder_pitch_link", "r_shoulder_pitch_link"))] == "touching"
    cover = sc.cover
    checked = {frozenset((cover.capsules[i].shape, cover.capsules[j].shape)) for i, j in pairs.pairs}
    assert frozenset(("l_wrist_prosup_link", "r_wrist_prosup_link")) in checked
    assert frozenset(("l_palm_pad", "r_palm_pad")) in checked
    assert frozenset(("chest_trunk", "l_wrist_prosup_link")) in checked
    assert not checked & set(names)  # a disabled shape pair has no capsule pair checked
    with pytest.raises(ValueError, match="'no_such_link' is no link, shape or capsule"):
        SelfCollisionPairs.from_cover(cover, sc.model, icub.nominal_configuration(),
                                      hand_joints=(10, 17), touching=SAFETY,
                                      listed=(("chest_trunk", "no_such_link"),))


@pytest.mark.parametrize("robot", ["icub", "icub-official", "baxter"])
def test_every_bundled_robot_builds_its_rows_and_its_listed_link_pairs_are_off(robot):
    """``self_collision.disabled_pairs`` names links (robot.yaml): every shape on them is
    left out. icub-official's cover names its shapes ``<link>_cap<k>``: its listed
    [chest, l_shoulder_2] disables each chest capsule against each l_shoulder_2 one (the
    description once crashed every self-collision controller of that robot)."""
    from qpdual.robot.description import load_robot

    description = load_robot(robot)
    grasp = Grasp.palms_facing(list(description.demo_grasp_center), description.demo_grasp_width)
    sc = DualArmController(grasp=grasp, config=ControllerConfig(dt=1e-3, self_collision=True),
                           robot=description).backend.self_collision
    cover, pairs = sc.cover, sc.pair_set
    assert pairs.pairs
    checked = {frozenset((cover.capsules[i].link, cover.capsules[j].link)) for i, j in pairs.pairs}
    for a, b in description.self_collision_disabled:
        assert frozenset((a, b)) not in checked
        shapes_a = {s.name for s in cover.shapes if s.link == a} or {a}
        shapes_b = {s.name for s in cover.shapes if s.link == b} or {b}
        listed = {frozenset((d.a, d.b)) for d in pairs.disabled if d.reason == "listed"}
        # each shape pair of the two links is disabled (as listed, or for an earlier reason)
        off = {frozenset((d.a, d.b)) for d in pairs.disabled}
        assert all(frozenset((x, y)) in off for x in shapes_a for y in shapes_b)
        assert any(frozenset((x, y)) in listed for x in shapes_a for y in shapes_b)
    if robot == "icub-official":
        assert len([d for d in pairs.disabled if d.reason == "listed"]) >= 2 * 4 * 3  # 4 chest x 3 shoulder caps


def test_culling_keeps_exactly_the_pairs_of_the_full_check(crossing_runs):
    """The per-pair bound drops only pairs that are beyond d_i: the rows found with it
    equal those of the exact distance over every checked capsule pair."""
    worst, q_final, *_ = crossing_runs[True]
    sc = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(dt=1e-3,
        self_collision=True, max_self_collision_rows=10_000)).backend.self_collision
    model, data = sc.model, sc.model.createData()
    rng = np.random.default_rng(17)
    lower, upper = icub.joint_limits()
    for q in [icub.nominal_configuration(), q_final] + [rng.uniform(lower, upper) for _ in range(5)]:
        pin.computeJointJacobians(model, data, q)
        candidates = sc.pairs_in_range(data)
        found = {(i, j) for _, i, j, *_ in candidates}
        assert all(d < INFLUENCE for d, *_ in candidates)
        exact = []
        for i, j in zip(sc._pi.tolist(), sc._pj.tolist()):
            a_i, b_i, r_i, _ = sc.capsule_in_world(data, i)
            a_j, b_j, r_j, _ = sc.capsule_in_world(data, j)
            distance = segment_closest_points(a_i.tolist(), b_i.tolist(), a_j.tolist(), b_j.tolist())[0]
            if distance - r_i - r_j < INFLUENCE:
                exact.append((i, j))
        assert found == set(exact)
        assert len(exact) < len(sc._pi) / 2  # far-apart pairs: culled


def test_pair_distance_jacobian_matches_finite_differences(crossing_runs):
    """At the stopped crossing posture (hands, palms and forearms within d_i), the row of
    every candidate (closest points and end points) is the rate of its distance: central
    differences of the same feature, the points moving with their bodies.

    There the two palm pads lie parallel (0.001 deg on the default solver) with their ends
    aligned to 0.3 um, so an end point's closest point on the other pad is within a micron
    of that pad's own end: the feature (which end point a row follows) is recognised by
    identity (``rtol=0``); with np.allclose's default ``rtol=1e-5`` (3 um at 0.28 m) the
    test took the other pad's end and differentiated another distance (2.6e-6 apart)."""
    q0 = crossing_runs[True][1]
    every = probe()
    palms = closest_pairs(every, every.model, every.model.createData(), q0)["l_palm_pad|r_palm_pad"]
    assert palms < SAFETY + 1e-3  # the palms are held at d_s
    sc = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(dt=1e-3,
        self_collision=True, max_self_collision_rows=40)).backend.self_collision
    model, data = sc.model, sc.model.createData()
    pin.computeJointJacobians(model, data, q0)
    candidates = sc.pairs_in_range(data)
    moving = ends = 0
    for index, (d, i, j, p, r, _) in enumerate(candidates[:40]):
        pin.computeJointJacobians(model, data, q0)
        d_row, row, name = sc.distance_jacobian(model, data, index)
        assert d_row == d
        # the feature: which end point (or none) of which segment the row follows
        seg = [sc.capsule_in_world(data, k) for k in (i, j)]
        feature = None
        for side, k in ((0, 0), (0, 1), (1, 0), (1, 1)):
            if np.allclose((p, r)[side], seg[side][k], rtol=0.0, atol=1e-12):
                feature = (side, k)
        ends += feature is not None

        def feature_distance(q, i=i, j=j, feature=feature):
            pin.forwardKinematics(model, data, q)
            (a_i, b_i, r_i, _), (a_j, b_j, r_j, _) = (sc.capsule_in_world(data, k) for k in (i, j))
            if feature is None:
                return segment_closest_points(a_i.tolist(), b_i.tolist(), a_j.tolist(), b_j.tolist())[0] - r_i - r_j
            side, k = feature
            point = ((a_i, b_i), (a_j, b_j))[side][k].tolist()
            other = ((a_j, b_j), (a_i, b_i))[side]
            return segment_closest_points(point, point, other[0].tolist(), other[1].tolist())[0] - r_i - r_j

        h = 1e-6
        fd = np.array([(feature_distance(q0 + h * e) - feature_distance(q0 - h * e)) / (2 * h)
                       for e in np.eye(17)])
        np.testing.assert_allclose(row, fd, atol=1e-7, err_msg=name)
        moving += np.abs(row).max() > 1e-2
    # end-point rows among them: more rows than capsule pairs (parallel palm pads)
    assert len(candidates[:40]) > len({(i, j) for _, i, j, *_ in candidates[:40]})
    assert ends >= len(candidates[:40]) - len({(i, j) for _, i, j, *_ in candidates[:40]})
    assert moving >= 20  # (a chest-shoulder pair turns about its own axis: a zero row)


def test_forearms_driven_across_the_body_stop_short_at_the_safety_distance(crossing_runs):
    without, *_ = crossing_runs[False]
    with_rows, q_final, commands, status, controller = crossing_runs[True]
    # Without rows the forearms pass through each other (the test can fail).
    assert min(without.values()) < -0.03
    assert without["l_wrist_prosup_link|r_wrist_prosup_link"] < -0.03
    # With them, no checked pair ever comes closer than d_s (0.1 mm of integration slack).
    worst_pair = min(with_rows, key=with_rows.get)
    assert with_rows[worst_pair] >= SAFETY - 1e-4, worst_pair
    # ... and the closest one does reach it: stopped short, not kept far away.
    assert with_rows[worst_pair] < SAFETY + 1e-3
    assert status.code == StatusCode.TRACKING_DEGRADED  # the targets are honestly out of reach
    assert np.all(np.isfinite(commands)) and np.abs(commands[-200:]).max() < 0.05


def test_the_held_parcel_counts_as_part_of_both_hands_and_is_kept_off_the_torso(grasp, grasp_configuration):
    """The parcel (0.3 m deep, 0.24 m wide, 0.2 m high between the palms) is pulled toward
    the chest; it stops at d_s from the torso, and no parcel-hand (or parcel-wrist) pair
    ever gets a row, so holding it does not fight the grasp."""
    from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory

    size = (0.3, 0.24, 0.2)
    goal = grasp.object_position + np.array([0.3, 0.0, 0.0])  # 0.3 m toward the body
    config = ControllerConfig(dt=1e-3, self_collision=True, hand_gain=20.0)
    controller = DualArmController(grasp=grasp, config=config, skills=[
        (MinimumJerkObjectTrajectory(grasp.object_position, goal, 2.0), 1.0)])
    controller.set_parcel(size)
    sc = controller.backend.self_collision
    names = sc.capsule_names
    parcel = [k for k, name in enumerate(names) if name.startswith("parcel")]
    assert parcel and not any(i in parcel for i in sc._pi.tolist())  # parcel pairs: (robot, parcel)
    partners = {sc.capsule_in_world(sc.model.createData(), i)[3]
                for i, j in zip(sc._pi.tolist(), sc._pj.tolist()) if j in parcel}
    assert partners & {"chest_trunk", "chest_shoulders", "l_elbow_link", "r_elbow_link"}
    assert not partners & {"l_palm_pad", "r_palm_pad", "l_hand_back", "r_fingers",
                           "l_wrist_prosup_link", "r_wrist_pitch_link"}
    model, data = sc.model, sc.model.createData()
    torso = {"chest_trunk", "chest_shoulders", "torso_pitch_link", "torso_roll_link"}
    closest = [math.inf]

    def check(k, q, command, status):
        pin.forwardKinematics(model, data, q)
        for i, j in zip(sc._pi.tolist(), sc._pj.tolist()):
            if j in parcel and sc.capsule_in_world(data, i)[3] in torso:
                a_i, b_i, r_i, _ = sc.capsule_in_world(data, i)
                a_j, b_j, r_j, _ = sc.capsule_in_world(data, j)
                closest[0] = min(closest[0], segment_closest_points(
                    a_i.tolist(), b_i.tolist(), a_j.tolist(), b_j.tolist())[0] - r_i - r_j)
        assert not any(name.startswith("parcel") and ("palm" in name or "hand" in name
                                                       or "finger" in name)
                       for _, name in sc.pairs)

    q, commands, status = roll_out(controller, 3000, q=grasp_configuration, check=check)
    assert SAFETY - 1e-4 <= closest[0] < SAFETY + 2e-3
    assert status.relative_position_error < 1e-3  # the grasp held all along
    # Without the parcel declared the same motion drives the box cover into the chest.
    bare = DualArmController(grasp=grasp, config=config, skills=[
        (MinimumJerkObjectTrajectory(grasp.object_position, goal, 2.0), 1.0)])
    closest[0] = math.inf
    roll_out(bare, 3000, q=grasp_configuration, check=check)
    assert closest[0] < 0.0


def test_rows_switching_at_the_influence_distance_add_no_chatter():
    """The palms oscillate (4 Hz, +-15 mm, closing up to 0.38 m/s) about the influence
    distance, so the palm rows enter and leave the active set 8 times a second: the
    command's second difference stays what it is without any self-collision row (the
    bound is -inf at d_i, continuous). The brief's stepped damper, -xi (d - d_s)/(d_i - d_s)
    from d_i on, makes it 1.7-5x larger in the same motion (the test can fail)."""
    grasp = Grasp.palms_facing([-0.25, 0.0, 0.08], 0.12)
    sc = probe()
    model, data = sc.model, sc.model.createData()
    q_start, _, _ = roll_out(DualArmController(grasp=grasp, config=ControllerConfig(dt=1e-3,
        closed_chain="off", hand_gain=20.0)), 2000)
    offset = closest_pairs(sc, model, data, q_start)["l_palm_pad|r_palm_pad"] - INFLUENCE
    omega, amplitude = 2 * math.pi * 4.0, 0.015

    def speed(t, sensors):  # close (or open) to d_i in 0.5 s, then oscillate about it
        return offset / 0.5 if t < 0.5 else omega * amplitude * math.cos(omega * (t - 0.5))

    def stepped(d, safety, influence, xi):
        return -math.inf if d >= influence else min(0.0, -xi * (d - safety) / (influence - safety))

    results = {}
    for variant in ("off", "smooth", "stepped"):
        controller = DualArmController(grasp=grasp, config=ControllerConfig(dt=1e-3,
            closed_chain="off", hand_gain=20.0, self_collision=variant != "off",
            kernels="python"), skills=[(GraspMaintenance(speed), 1.0)])
        if variant == "stepped":
            controller.backend.self_collision.lower_bound = stepped
        gaps = []

        def hovering(k, q, c, s, gaps=gaps):
            if k >= 500:
                gaps.append(closest_pairs(sc, model, data, q)["l_palm_pad|r_palm_pad"])

        _, commands, _ = roll_out(controller, 2500, q=q_start, check=hovering)
        second = np.abs(np.diff(commands[500:], n=2, axis=0)).max()
        results[variant] = (np.array(gaps), second)
    gaps, second = results["smooth"]
    assert gaps.min() < INFLUENCE - 0.01 and gaps.max() > INFLUENCE + 0.01  # it hovered
    assert second <= 1.05 * results["off"][1] + 1e-9
    # measured: stepped 1.7x off (daqp 0.11, numpy 2.3; 5x with older builds)
    assert results["stepped"][1] > 1.5 * results["off"][1]


def test_the_damper_bound_is_continuous_at_the_influence_distance_and_zero_at_safety():
    speed = 0.25

    def bound(d):
        return self_collision_lower_bound(d, SAFETY, INFLUENCE, speed)

    assert bound(INFLUENCE) == -math.inf and bound(INFLUENCE - 1e-9) < -1e6
    assert bound(SAFETY) == 0.0 and bound(SAFETY - 0.005) == 0.0  # inside: may not get closer
    # near d_s: the classic damper -xi (d - d_s)/(d_i - d_s)
    d = SAFETY + 1e-4
    assert bound(d) == pytest.approx(-speed * 1e-4 / (INFLUENCE - SAFETY), rel=1e-2)
    values = [bound(d) for d in np.linspace(SAFETY, INFLUENCE - 1e-6, 200)]
    assert all(b1 < b0 for b0, b1 in zip(values, values[1:]))  # monotone


def test_an_infeasible_squeeze_names_the_pair_of_palm_pads(grasp, grasp_configuration):
    """Both hands squeezed together along the grasp axis (5 cm/s, closed chain hard, no
    parcel): the palms reach d_s, the closed chain's width rate conflicts with the palm
    rows, and the status names the pair."""
    controller = DualArmController(grasp=grasp, config=ControllerConfig(dt=1e-3, self_collision=True),
                                   skills=[(GraspMaintenance(lambda t, s: 0.05), 1.0)])
    seen = []
    roll_out(controller, 6000, q=grasp_configuration,
             check=lambda k, q, c, status: seen.append((status.code, status.culprits)), every=1)
    softened = [culprits for code, culprits in seen if code == StatusCode.CLOSED_CHAIN_SOFTENED]
    assert softened, "the squeeze never conflicted"
    named = {c for culprits in softened for c in culprits if c.startswith("self_collision:")}
    assert named and all("palm_pad" in c or "hand_back" in c or "fingers" in c for c in named)
    assert any(c == "self_collision:l_palm_pad|r_palm_pad" for c in named)
    assert all(culprits[0] == "closed_chain" for culprits in softened)


def test_self_collision_is_opt_in_validated_and_refused_by_placo():
    assert ControllerConfig().self_collision is False
    assert DualArmController(grasp=crossing_grasp()).backend.self_collision is None
    with pytest.raises(ValueError, match="config.self_collision.*backend 'placo'"):
        ControllerConfig(dt=1e-3, backend="placo", self_collision=True)
    with pytest.raises(ValueError, match="config.self_collision_safety_distance"):
        ControllerConfig(dt=1e-3, self_collision_safety_distance=0.07, self_collision_influence_distance=0.06)
    with pytest.raises(ValueError, match="config.max_self_collision_rows"):
        ControllerConfig(dt=1e-3, max_self_collision_rows=0)
    with pytest.raises(ValueError, match="config.self_collision_speed"):
        ControllerConfig(dt=1e-3, self_collision_speed=-1.0)


def test_the_vectorised_segment_distance_equals_the_scalar_one_including_degenerate_segments():
    from qpdual.control.collision_cover import segment_closest_points_batch

    rng = np.random.default_rng(3)
    k = 4000
    a0, a1, b0, b1 = (rng.normal(size=(k, 3)) for _ in range(4))
    a1[:400] = a0[:400]  # points
    b1[400:800] = b0[400:800]
    a1[800:900], b1[800:900] = a0[800:900], b0[800:900]
    b0[900:1300] = a0[900:1300] + (0.1, 0.0, 0.0)  # parallel, overlapping
    b1[900:1300] = a1[900:1300] + (0.1, 0.0, 0.0)
    distance, p, q = segment_closest_points_batch(a0, a1, b0, b1)
    for n in range(k):
        d, p_n, q_n = segment_closest_points(a0[n].tolist(), a1[n].tolist(), b0[n].tolist(), b1[n].tolist())
        assert distance[n] == pytest.approx(d, abs=1e-12)
        np.testing.assert_allclose(np.linalg.norm(p[n] - q[n]), d, atol=1e-12)
        if not 900 <= n < 1300:  # parallel segments: many closest pairs, any one will do
            np.testing.assert_allclose(p[n], p_n, atol=1e-12)
            np.testing.assert_allclose(q[n], q_n, atol=1e-12)
    # the distance is the minimum: no sampled pair of points is closer
    s = np.linspace(0.0, 1.0, 41)
    for n in rng.choice(k, 50, replace=False):
        pa = a0[n] + s[:, None] * (a1[n] - a0[n])
        pb = b0[n] + s[:, None] * (b1[n] - b0[n])
        sampled = np.linalg.norm(pa[:, None] - pb[None], axis=2).min()
        assert distance[n] <= sampled + 1e-12


def test_the_c_kernel_writes_the_python_rows_to_1e_12(crossing_runs, grasp_configuration):
    """Same rows, bounds and pairs from the C kernel (its own kinematics from q) as from
    the Python path, at the nominal pose, the stopped crossing, the grasp with the parcel
    held, and random postures; rows matched by (capsule pair, distance): symmetric pairs
    tie in distance and may swap places."""
    from qpdual import kernels

    if not kernels.AVAILABLE:
        pytest.skip(f"C kernels not compiled: {kernels.UNAVAILABLE_REASON}")
    config = ControllerConfig(dt=1e-3, self_collision=True, max_self_collision_rows=64)
    controller = DualArmController(grasp=crossing_grasp(), config=config)
    sc = controller.backend.self_collision
    assert sc._kernel_module is not None
    model, data = sc.model, sc.model.createData()
    rng = np.random.default_rng(12)
    lower, upper = icub.joint_limits()
    postures = [(icub.nominal_configuration(), None), (crossing_runs[True][1], None),
                (grasp_configuration, (0.2, 0.24, 0.2))]
    postures += [(rng.uniform(lower, upper), None) for _ in range(20)]
    used = 0
    for q, parcel in postures:
        sc.set_parcel(parcel, np.linalg.inv(Grasp.palms_facing([-0.28, 0, 0.08], 0.24).left_in_object)
                      if parcel else None)
        out = {}
        for path in ("python", "c"):
            rows, lo, up = np.zeros((64, 17)), np.zeros(64), np.zeros(64)
            pin.computeJointJacobians(model, data, q)
            sc.rows_used = 0
            count = sc.fill(model, data, 1e-3, rows, lo, up, slice(0, 17),
                            q=q if path == "c" else None)
            pairs = sc.pairs
            order = sorted(range(count), key=lambda k: (pairs[k][1], round(pairs[k][0], 9), round(lo[k], 6)))
            out[path] = (count, [pairs[k] for k in order], rows[order], lo[order], up[:count])
        (n_p, pairs_p, rows_p, lo_p, up_p), (n_c, pairs_c, rows_c, lo_c, up_c) = out["python"], out["c"]
        assert n_p == n_c
        assert [name for _, name in pairs_p] == [name for _, name in pairs_c]
        np.testing.assert_allclose([d for d, _ in pairs_c], [d for d, _ in pairs_p], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rows_c, rows_p, rtol=0, atol=1e-12)
        # the bound grows as 1/(1 - rho) toward d_i: equal to 1e-12 relative there
        np.testing.assert_allclose(lo_c, lo_p, rtol=1e-12, atol=1e-12)
        assert np.all(np.isinf(up_c)) and np.all(np.isinf(up_p))
        used += n_c
    assert used > 100  # the postures gave rows to compare


def test_the_c_and_python_paths_command_the_same_crossing():
    """The whole controller, kernels on and off, on the crossing motion: equal commands
    (1e-9 rad/s) while the hands close in (rows in use), both held at d_s at the end.
    Beyond ~2.1 s over a hundred nearly parallel palm rows bind at once: DAQP's active set
    on that degenerate set then differs by ~1e-8 between the two (equal to 1e-12) row
    sets, and the trajectories part; the row budget holds every candidate so that no
    tie at the budget's edge decides which row is kept."""
    from qpdual import kernels

    if not kernels.AVAILABLE:
        pytest.skip(f"C kernels not compiled: {kernels.UNAVAILABLE_REASON}")
    commands, finals, rows = {}, {}, {}
    sc = probe()
    model, data = sc.model, sc.model.createData()
    for choice in ("c", "python"):
        controller = DualArmController(grasp=crossing_grasp(), config=ControllerConfig(dt=1e-3,
            closed_chain="off", hand_gain=5.0, self_collision=True, kernels=choice,
            max_self_collision_rows=200))
        used: list[int] = []

        def count(k, q, c, s, used=used, controller=controller):
            used.append(controller.backend.self_collision.rows_used)

        q, commands[choice], _ = roll_out(controller, 3000, check=count, every=100)
        finals[choice] = min(closest_pairs(sc, model, data, q).values())
        rows[choice] = used
        assert max(used) < 200
    assert np.abs(commands["c"][:2000]).max() > 0.05 and max(rows["c"][:20]) > 10
    np.testing.assert_allclose(commands["c"][:2000], commands["python"][:2000], rtol=0, atol=1e-9)
    assert finals["c"] == pytest.approx(finals["python"], abs=1e-4)
    assert finals["c"] >= SAFETY - 1e-4


@pytest.mark.parametrize("lock_torso, center, reach", [(True, (-0.25, 0.0, 0.12), 0.15),
                                                       (False, (-0.22, 0.03, 0.02), 0.2)])
def test_other_crossings_stop_at_the_safety_distance_too(lock_torso, center, reach):
    """Past the tuned motion: higher or lower, off-centre, farther across, torso locked
    (14 DoF: the rows' columns are the arms' only)."""
    sc = probe()
    model, data = sc.model, sc.model.createData()
    controller = DualArmController(grasp=crossing_grasp(center, reach), config=ControllerConfig(dt=1e-3,
        closed_chain="off", hand_gain=5.0, self_collision=True, lock_torso=lock_torso))
    worst = [math.inf]

    def check(k, q, command, status):
        worst[0] = min(worst[0], min(closest_pairs(sc, model, data, q).values()))

    q, _, _ = roll_out(controller, 3000, check=check, every=20)
    assert SAFETY - 1e-4 <= worst[0] < SAFETY + 1e-3
    if lock_torso:
        np.testing.assert_array_equal(q[:3], icub.nominal_configuration()[:3])
