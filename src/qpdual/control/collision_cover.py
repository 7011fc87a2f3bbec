"""The collision cover: what the QP keeps clear of obstacles, as explicit data.

Every collision shape of the robot is covered by capsules (a sphere is a capsule of zero
length) fixed in the frame of the joint that moves it:

.. math::

    \\mathcal C_k = \\{x : \\operatorname{dist}(x, [a_k, b_k]) \\le r_k\\},\\qquad
    \\text{shape} \\subseteq \\bigcup_k \\mathcal C_k .

Capsules only, so that every distance the controller needs (obstacle sphere to cover, and
later cover to cover for self-collision rows) is a segment-to-point or segment-to-segment
distance. Conversions, each conservative (every point of the shape lies in the cover):

- a cylinder with a sphere of its radius on each end (how a URDF spells a capsule) or a
  capsule: that capsule, exact (bulge 0);
- a sphere: a zero-length capsule, exact;
- a lone cylinder (radius :math:`R`, half length :math:`L`): one capsule inset by
  :math:`a = \\min(R, L)` with radius :math:`\\sqrt{R^2 + a^2}`;
- a box with half extents :math:`h_1 \\ge h_2 \\ge h_3`: a grid of :math:`k_2 \\times k_3`
  capsules along :math:`h_1`, each covering a cell of half sizes :math:`w_2 = h_2/k_2`,
  :math:`w_3 = h_3/k_3`, inset by :math:`a = \\min(w_2, w_3, h_1)` from the end faces,
  radius :math:`r = \\sqrt{a^2 + w_2^2 + w_3^2}` (the distance from the segment's end to
  the cell's corner). The smallest grid whose bulge is at most ``box_bulge`` is taken.

The *bulge* of a shape is the largest distance from a point of its cover to the shape (m),
:math:`r - \\min(a, w_2, w_3)` for a box cell (the cap tip or the side, whichever is
farther out), reported per shape in :attr:`CoveredShape.bulge`.

The held parcel is not part of this cover: it is an exact box (bulge 0) attached to the
left hand by :meth:`qpdual.control.constraints.ObstacleClearance.set_parcel`.

Shapes attached to the world (joint 0) never move and are not covered (an obstacle row on
them would have a zero Jacobian).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass

import numpy as np

Vector3 = tuple[float, float, float]

#: The default largest bulge (m) of a box's cover (the iCub's 70 x 60 x 8 mm palm pad then
#: takes 4 capsules and bulges 5.4 mm; one capsule left its corners 12.6 mm outside).
BOX_BULGE = 0.006
#: The largest grid per box side (a 8 x 8 grid is 64 capsules: a box that needs more is
#: better described by capsules in the robot model).
MAX_BOX_CELLS = 8


@dataclass(frozen=True)
class Capsule:
    """One primitive of the cover: the points within ``radius`` (m) of the segment
    [``a``, ``b``] (m, in the frame of joint ``joint``, which is the frame of its child
    link ``link``);
    ``a == b``: a sphere. ``shape`` names the collision shape it (partly) covers."""

    joint: int
    link: str
    a: Vector3
    b: Vector3
    radius: float
    name: str
    shape: str


@dataclass(frozen=True)
class CoveredShape:
    """A collision shape of the robot and how it is covered: its ``kind`` (``capsule``,
    ``sphere``, ``box``, ``cylinder``), the indices of its capsules in
    :attr:`CollisionCover.capsules` and the cover's ``bulge`` (m) beyond it."""

    name: str
    kind: str
    joint: int
    link: str
    capsules: tuple[int, ...]
    bulge: float


@dataclass(frozen=True)
class CollisionCover:
    """Capsules per joint (link frame) covering every collision shape of the robot."""

    capsules: tuple[Capsule, ...]
    shapes: tuple[CoveredShape, ...]

    def __post_init__(self) -> None:
        for c in self.capsules:
            if c.joint < 1 or not (c.radius > 0.0 and math.isfinite(c.radius)):
                raise ValueError(f"collision cover: capsule {c.name!r}: expected joint >= 1 "
                                 f"and a finite radius > 0 m, got joint {c.joint}, radius {c.radius}")
            if not all(math.isfinite(x) for x in (*c.a, *c.b)):
                raise ValueError(f"collision cover: capsule {c.name!r}: non-finite end points")

    @property
    def joints(self) -> list[int]:
        return sorted({c.joint for c in self.capsules})

    def table(self) -> np.ndarray:
        """``(n, 8)`` rows ``[joint, a (3), b (3), radius]`` (the C kernel's layout)."""
        return np.array([[c.joint, *c.a, *c.b, c.radius] for c in self.capsules],
                        dtype=float).reshape(-1, 8)

    @classmethod
    def from_urdf(cls, model, urdf: str, *, box_bulge: float = BOX_BULGE) -> "CollisionCover":
        """The cover of every collision shape of ``urdf`` (``model`` its Pinocchio model)."""
        import pinocchio as pin

        geometry = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.COLLISION)
        names = _urdf_collision_names(urdf)
        builder = _Builder(box_bulge)
        spheres, cylinders = [], []
        for obj in geometry.geometryObjects:
            if obj.parentJoint == 0:
                continue  # fixed to the world: never moves
            kind = type(obj.geometry).__name__
            label = names.get(obj.name, obj.name)
            item = (obj, label)
            if kind == "Sphere":
                spheres.append(item)
            elif kind == "Cylinder":
                cylinders.append(item)
            elif kind == "Box":
                builder.box(obj, label, model)
            elif kind == "Capsule":
                M, s = obj.placement, obj.geometry
                axis = M.rotation[:, 2] * s.halfLength
                builder.add_exact(obj, label, "capsule", model, M.translation - axis,
                                  M.translation + axis, float(s.radius))
            else:
                raise ValueError(f"{urdf}: collision geometry {obj.name!r}: {kind} is not "
                                 "supported by the collision cover (expected box, cylinder, "
                                 "sphere or capsule)")
        used: set[int] = set()
        for obj, label in cylinders:
            M, s = obj.placement, obj.geometry
            axis = M.rotation[:, 2] * s.halfLength
            a, b = M.translation - axis, M.translation + axis
            caps = [k for k, (o, _) in enumerate(spheres) if k not in used
                    and o.parentJoint == obj.parentJoint
                    and abs(float(o.geometry.radius) - float(s.radius)) < 1e-12
                    and min(np.linalg.norm(o.placement.translation - a),
                            np.linalg.norm(o.placement.translation - b)) < 1e-9]
            ends = {int(np.linalg.norm(spheres[k][0].placement.translation - b) < 1e-9) for k in caps}
            if ends == {0, 1}:  # a capsule spelled as a cylinder and two spheres
                used.update(caps)
                builder.add_exact(obj, _strip(label, "_cyl"), "capsule", model, a, b, float(s.radius))
            else:
                builder.cylinder(obj, label, model, a, b, float(s.radius), float(s.halfLength))
        for k, (obj, label) in enumerate(spheres):
            if k not in used:
                c = obj.placement.translation
                builder.add_exact(obj, _strip(label, "_sph0"), "sphere", model, c, c,
                                  float(obj.geometry.radius))
        return cls(tuple(builder.capsules), tuple(builder.shapes))


class _Builder:
    def __init__(self, box_bulge: float) -> None:
        if not box_bulge > 0.0:
            raise ValueError(f"box_bulge: expected > 0 m, got {box_bulge}")
        self.box_bulge = float(box_bulge)
        self.capsules: list[Capsule] = []
        self.shapes: list[CoveredShape] = []

    def _add(self, obj, label: str, kind: str, model, segments, radius: float, bulge: float) -> None:
        import pinocchio as pin

        joint = int(obj.parentJoint)
        link = next((f.name for f in model.frames if f.parentJoint == joint
                     and f.type == pin.FrameType.BODY), model.names[joint])
        first = len(self.capsules)
        for k, (a, b) in enumerate(segments):
            name = label if len(segments) == 1 else f"{label}[{k}]"
            self.capsules.append(Capsule(joint, link, _vec(a), _vec(b), radius, name, label))
        self.shapes.append(CoveredShape(label, kind, joint, link,
                                        tuple(range(first, len(self.capsules))), float(bulge)))

    def add_exact(self, obj, label, kind, model, a, b, radius) -> None:
        self._add(obj, label, kind, model, [(a, b)], radius, 0.0)

    def cylinder(self, obj, label, model, a, b, radius, half_length) -> None:
        inset = min(radius, half_length)
        direction = (b - a) / (2.0 * half_length)
        r = math.hypot(radius, inset)
        self._add(obj, label, "cylinder", model, [(a + inset * direction, b - inset * direction)],
                  r, r - inset)

    def box(self, obj, label, model) -> None:
        half = np.asarray(obj.geometry.halfSide, dtype=float)
        segments, radius, bulge = box_capsules(half, self.box_bulge)
        R, t = obj.placement.rotation, obj.placement.translation
        self._add(obj, label, "box", model, [(R @ a + t, R @ b + t) for a, b in segments],
                  radius, bulge)


def box_capsules(half, max_bulge: float = BOX_BULGE) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, float]:
    """Capsules covering the box ``[-half, half]`` (m, box frame) with bulge at most
    ``max_bulge`` if a grid up to :data:`MAX_BOX_CELLS` per side achieves it (else the
    finest grid): ``(segments [(a, b)], radius, bulge)`` (module docstring)."""
    half = np.asarray(half, dtype=float)
    if half.shape != (3,) or not np.all(half > 0) or not np.all(np.isfinite(half)):
        raise ValueError(f"box half extents: expected 3 finite values > 0 m, got {half}")
    order = np.argsort(-half, kind="stable")  # long, middle, short axis
    h1, h2, h3 = half[order]
    best = None
    for cells in range(1, 2 * MAX_BOX_CELLS + 1):
        for k2 in range(1, min(cells, MAX_BOX_CELLS) + 1):
            k3 = cells // k2
            if k2 * k3 != cells or k3 > MAX_BOX_CELLS:
                continue
            w2, w3 = h2 / k2, h3 / k3
            inset = min(w2, w3, h1)
            radius = math.sqrt(inset * inset + w2 * w2 + w3 * w3)
            bulge = radius - min(inset, w2, w3)
            if best is None or bulge < best[4] - 1e-15:
                best = (k2, k3, inset, radius, bulge)
        if best is not None and best[4] <= max_bulge:
            break
    assert best is not None  # the loop runs at least once and sets it
    k2, k3, inset, radius, bulge = best
    w2, w3 = h2 / k2, h3 / k3
    axes = np.eye(3)[order]
    segments = []
    for i2 in range(k2):
        for i3 in range(k3):
            centre = (-h2 + w2 * (2 * i2 + 1)) * axes[1] + (-h3 + w3 * (2 * i3 + 1)) * axes[2]
            reach = (h1 - inset) * axes[0]
            segments.append((centre - reach, centre + reach))
    return segments, float(radius), float(bulge)


def _vec(v) -> Vector3:
    x, y, z = (float(e) for e in v)
    return (x, y, z)


def _strip(label: str, suffix: str) -> str:
    return label[: -len(suffix)] if label.endswith(suffix) else label


def _urdf_collision_names(urdf: str) -> dict[str, str]:
    """Pinocchio's collision object names (``<link>_<k>``) -> the URDF's ``<collision
    name=...>`` (so that a covered shape is named as in the MJCF). The URDF is the robot's
    own model file (trusted, local)."""
    try:
        root = ElementTree.parse(urdf).getroot()
    except (OSError, ElementTree.ParseError):
        return {}
    out = {}
    for link in root.iter("link"):
        for k, element in enumerate(link.findall("collision")):
            name = element.get("name")
            if name:
                out[f"{link.get('name')}_{k}"] = name
    return out


def segment_closest_points(a0, a1, b0, b1) -> tuple[float, list[float], list[float]]:
    """Distance (m) between the segments [a0, a1] and [b0, b1] and their closest points
    (Ericson, *Real-Time Collision Detection*, 5.1.9): minimise
    :math:`\\|a_0 + s u - b_0 - t v\\|` over :math:`s, t \\in [0, 1]` (a segment of zero
    length is a point). Floats in, floats out (no numpy: a few dozen per tick)."""
    ux, uy, uz = a1[0] - a0[0], a1[1] - a0[1], a1[2] - a0[2]
    vx, vy, vz = b1[0] - b0[0], b1[1] - b0[1], b1[2] - b0[2]
    wx, wy, wz = a0[0] - b0[0], a0[1] - b0[1], a0[2] - b0[2]
    a = ux * ux + uy * uy + uz * uz
    e = vx * vx + vy * vy + vz * vz
    f = vx * wx + vy * wy + vz * wz
    eps = 1e-18
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = ux * wx + uy * wy + uz * wz
        if e <= eps:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = ux * vx + uy * vy + uz * vz
            denominator = a * e - b * b
            s = min(max((b * f - c * e) / denominator, 0.0), 1.0) if denominator > eps * a * e else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    p = [a0[0] + s * ux, a0[1] + s * uy, a0[2] + s * uz]
    q = [b0[0] + t * vx, b0[1] + t * vy, b0[2] + t * vz]
    return math.dist(p, q), p, q


@dataclass(frozen=True)
class DisabledPair:
    """Two shapes (or capsules) the self-collision rows ignore, and why: ``adjacent``
    (their joints are parent and child, or the same), ``same_chain`` (a hand and the
    arm it ends), ``touching`` (closer than the safety distance at the nominal posture:
    always in contact by design) or ``listed`` (the robot's explicit list)."""

    a: str
    b: str
    reason: str


@dataclass(frozen=True)
class SelfCollisionPairs:
    """Which capsule pairs of a :class:`CollisionCover` the self-collision rows check.

    Each capsule belongs to a *branch*: ``hand:<joint>`` for the capsules of a hand's joint,
    else ``chain:<root joint>``, the unbranched chain of the joint tree it lies on (on the
    iCub: the torso up to the chest, each arm from its shoulder). A pair is checked when
    its capsules lie on different branches and it is not disabled (:class:`DisabledPair`):
    adjacent joints, a hand and its own arm, touching at the nominal posture, or listed.

    This is data, computed once from the cover, the joint tree and the nominal posture
    (:meth:`from_cover`), so that it can move into a robot description later.
    """

    #: Capsule index pairs (i < j) that get rows.
    pairs: tuple[tuple[int, int], ...]
    #: The branch of every capsule of the cover.
    branches: tuple[str, ...]
    #: Shape pairs left out and why (one entry per shape pair).
    disabled: tuple[DisabledPair, ...]

    @classmethod
    def from_cover(cls, cover: CollisionCover, model, q_nominal, *, hand_joints: tuple[int, ...],
                   touching: float, listed: tuple[tuple[str, str], ...] = ()) -> "SelfCollisionPairs":
        """The pairs of ``cover`` (``model`` its Pinocchio model) to check: ``hand_joints``
        the joints whose capsules form the hands, ``touching`` (m) the surface distance
        at ``q_nominal`` below which a pair is always in contact, ``listed`` pairs disabled
        explicitly, each name a link (all its shapes), a shape or a capsule."""
        import pinocchio as pin

        children = [0] * model.njoints
        for j in range(1, model.njoints):
            children[model.parents[j]] += 1

        def root(joint: int) -> int:
            while model.parents[joint] != 0 and children[model.parents[joint]] == 1:
                joint = model.parents[joint]
            return joint

        hands = set(int(j) for j in hand_joints)
        branches = tuple(f"hand:{model.names[c.joint]}" if c.joint in hands
                         else f"chain:{model.names[root(c.joint)]}" for c in cover.capsules)
        # a listed name is a link (every shape on it, as robot descriptions give them), a
        # shape or a capsule of the cover
        known = [{c.name, c.shape, c.link} for c in cover.capsules]
        names = set().union(*known) if known else set()
        for a, b in listed:
            for name in (a, b):
                if name not in names:
                    raise ValueError(f"self-collision disabled pairs: {name!r} is no link, shape "
                                     f"or capsule of the collision cover")

        def is_listed(i: int, j: int) -> bool:
            return any((a in known[i] and b in known[j]) or (b in known[i] and a in known[j])
                       for a, b in listed)

        data = model.createData()
        pin.forwardKinematics(model, data, np.asarray(q_nominal, dtype=float))
        world = []
        for c in cover.capsules:
            M = data.oMi[c.joint]
            world.append(((M.act(np.asarray(c.a))).tolist(), (M.act(np.asarray(c.b))).tolist()))
        pairs, disabled, seen = [], [], set()
        capsules = cover.capsules
        for i in range(len(capsules)):
            for j in range(i + 1, len(capsules)):
                ci, cj = capsules[i], capsules[j]
                if branches[i] == branches[j]:
                    continue
                key = frozenset((ci.shape, cj.shape))
                reason = None
                if (ci.joint == cj.joint or model.parents[ci.joint] == cj.joint
                        or model.parents[cj.joint] == ci.joint):
                    reason = "adjacent"
                elif (ci.joint in hands and root(ci.joint) == root(cj.joint)) or (
                        cj.joint in hands and root(cj.joint) == root(ci.joint)):
                    reason = "same_chain"
                elif is_listed(i, j):
                    reason = "listed"
                else:
                    distance = segment_closest_points(*world[i], *world[j])[0]
                    if distance - ci.radius - cj.radius < touching:
                        reason = "touching"
                if reason is None:
                    pairs.append((i, j))
                elif (key, reason) not in seen:
                    seen.add((key, reason))
                    disabled.append(DisabledPair(ci.shape, cj.shape, reason))
        return cls(tuple(pairs), branches, tuple(disabled))


def segment_closest_points_batch(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray,
                                 b1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`segment_closest_points` on ``(k, 3)`` arrays of segments at once: distances
    (k,) and closest points (k, 3), (k, 3) (the same clamping, vectorised; tested equal)."""
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("ki,ki->k", u, u)
    e = np.einsum("ki,ki->k", v, v)
    f = np.einsum("ki,ki->k", v, w)
    c = np.einsum("ki,ki->k", u, w)
    b = np.einsum("ki,ki->k", u, v)
    eps = 1e-18
    point_a, point_b = a <= eps, e <= eps
    safe_a = np.where(point_a, 1.0, a)
    safe_e = np.where(point_b, 1.0, e)
    denominator = a * e - b * b
    general = denominator > eps * a * e
    s = np.where(general, np.clip((b * f - c * e) / np.where(general, denominator, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    low, high = t < 0.0, t > 1.0
    s = np.where(low, np.clip(-c / safe_a, 0.0, 1.0), np.where(high, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate segments (points)
    only_b = point_b & ~point_a
    s = np.where(only_b, np.clip(-c / safe_a, 0.0, 1.0), s)
    t = np.where(only_b, 0.0, t)
    only_a = point_a & ~point_b
    s = np.where(only_a, 0.0, s)
    t = np.where(only_a, np.clip(f / safe_e, 0.0, 1.0), t)
    both = point_a & point_b
    s = np.where(both, 0.0, s)
    t = np.where(both, 0.0, t)
    p = a0 + s[:, None] * u
    q = b0 + t[:, None] * v
    gap = p - q
    return np.sqrt(np.einsum("ki,ki->k", gap, gap)), p, q
