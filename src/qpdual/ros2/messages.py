"""Safety at the boundary: ROS messages in, checked arrays out (and the reverse).

Every message from the outside is checked here before anything of it reaches the
controller; a bad one raises :class:`MessageRejected` naming the topic, the message field
and what was expected, and the node logs that and drops the message. Nothing here imports
``rclpy``: messages are read by attribute (``msg.name``, ``msg.position``, ...), so the
same checks serve any transport whose messages have those fields.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Sequence

import numpy as np

#: visualization_msgs/Marker types and actions (the numbers of the message definition)
MARKER_CUBE, MARKER_SPHERE = 1, 2
MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3


class MessageRejected(ValueError):
    """A message that must not reach the controller: ``topic``, ``field``, what is wrong."""

    def __init__(self, topic: str, field: str, message: str) -> None:
        super().__init__(f"{topic}: {field}: {message}")
        self.topic, self.field, self.reason = topic, field, message


def stamp_seconds(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` as seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


class JointStateReader:
    """``sensor_msgs/JointState`` -> positions and velocities in ``joints`` order.

    Joints are matched by name, in any order; names not in ``joints`` are ignored, or
    rejected when ``reject_unknown``. Rejected (:class:`MessageRejected`): a missing or
    repeated joint name, ``position`` (or a non-empty ``velocity``) not one value per name,
    a NaN or infinite value (named by joint), a stamp not later than the last accepted
    one. An empty ``velocity`` reads as zeros. The name->index map is cached while the
    publisher keeps its name list, so the per-message cost is two gathers.
    """

    def __init__(self, joints: Sequence[str], topic: str = "joint_states", *, reject_unknown: bool = False) -> None:
        self.joints = tuple(joints)
        self.topic = topic
        self.reject_unknown = reject_unknown
        self.q = np.zeros(len(self.joints))
        self.dq = np.zeros(len(self.joints))
        self.stamp: float | None = None
        self._names: tuple[str, ...] | None = None
        self._index = np.zeros(len(self.joints), dtype=np.intp)

    def _map(self, names: tuple[str, ...]) -> None:
        where: dict[str, int] = {}
        for i, n in enumerate(names):
            if n in where:
                raise MessageRejected(self.topic, "name", f"joint {n!r} appears twice")
            where[n] = i
        missing = [j for j in self.joints if j not in where]
        if missing:
            raise MessageRejected(self.topic, "name", f"missing joints {missing} (expected all of the "
                                  f"'joints' parameter)")
        if self.reject_unknown:
            unknown = [n for n in names if n not in set(self.joints)]
            if unknown:
                raise MessageRejected(self.topic, "name", f"unknown joints {unknown}")
        self._index[:] = [where[j] for j in self.joints]
        self._names = names

    def read(self, msg: Any) -> float:
        """Check ``msg`` and, when it is good, take it; returns its stamp (s)."""
        names = tuple(msg.name)
        if names != self._names:
            self._names = None
            self._map(names)
        stamp = stamp_seconds(msg.header.stamp)
        if self.stamp is not None and stamp <= self.stamp:
            raise MessageRejected(self.topic, "header.stamp", f"not later than the previous message's "
                                  f"({stamp:.6f} s after {self.stamp:.6f} s)")
        position = np.asarray(msg.position, dtype=float)
        if position.shape != (len(names),):
            raise MessageRejected(self.topic, "position", f"expected {len(names)} values (one per name), "
                                  f"got {position.size}")
        velocity = np.asarray(msg.velocity, dtype=float)
        if velocity.size and velocity.shape != (len(names),):
            raise MessageRejected(self.topic, "velocity", f"expected 0 or {len(names)} values (one per "
                                  f"name), got {velocity.size}")
        q = position[self._index]
        dq = velocity[self._index] if velocity.size else np.zeros(len(self.joints))
        for field, values in (("position", q), ("velocity", dq)):
            if not np.all(np.isfinite(values)):
                bad = [self.joints[i] for i in np.flatnonzero(~np.isfinite(values))]
                raise MessageRejected(self.topic, f"{field}[{bad[0]}]", f"not finite ({len(bad)} joints: {bad})")
        self.q[:] = q
        self.dq[:] = dq
        self.stamp = stamp
        return stamp


class WrenchReader:
    """``geometry_msgs/WrenchStamped`` of a palm -> the contact force magnitude (N).

    The magnitude :math:`\\lVert f \\rVert` of the force part (the palm's normal force
    :math:`F_{r,i}` of eq:grasp_m when, as on the iCub's palm, the sensed force is the
    contact's normal one). Rejected: a NaN/infinite component, a non-monotonic stamp."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.force: float | None = None
        self.stamp: float | None = None

    def read(self, msg: Any) -> float:
        stamp = stamp_seconds(msg.header.stamp)
        if self.stamp is not None and stamp <= self.stamp:
            raise MessageRejected(self.topic, "header.stamp", f"not later than the previous message's "
                                  f"({stamp:.6f} s after {self.stamp:.6f} s)")
        f = msg.wrench.force
        values = (float(f.x), float(f.y), float(f.z))
        for axis, v in zip("xyz", values):
            if not math.isfinite(v):
                raise MessageRejected(self.topic, f"wrench.force.{axis}", f"not finite ({v})")
        self.force = math.sqrt(values[0] ** 2 + values[1] ** 2 + values[2] ** 2)
        self.stamp = stamp
        return stamp


class Obstacle(NamedTuple):
    """An obstacle as the controller sees it (the fields :func:`obstacle_spheres` reads):
    ``shape`` "sphere" (``size`` = (radius,)) or "box" (``size`` = half extents), m."""

    shape: str
    size: tuple[float, ...]
    position: np.ndarray


@dataclass
class ObstacleTable:
    """Obstacles from ``visualization_msgs/MarkerArray`` (spheres and cubes; add, modify,
    delete, delete all), keyed by ``(ns, id)``, in the controller's frame ``frame``.

    Rejected (the whole array, nothing applied): a marker in another frame, a type other
    than sphere or cube, a non-finite or non-positive scale, a non-finite position, more
    obstacles than ``capacity`` (the skill's slots)."""

    frame: str
    capacity: int
    topic: str = "obstacles"

    def __post_init__(self) -> None:
        self.items: dict[tuple[str, int], Obstacle] = {}
        self.version = 0

    def apply(self, msg: Any) -> None:
        items = dict(self.items)
        for k, m in enumerate(msg.markers):
            where = f"markers[{k}]"
            key = (str(m.ns), int(m.id))
            if m.action == MARKER_DELETEALL:
                items.clear()
                continue
            if m.action == MARKER_DELETE:
                items.pop(key, None)
                continue
            if m.action != MARKER_ADD:
                raise MessageRejected(self.topic, f"{where}.action", f"expected ADD/MODIFY (0), DELETE (2) or "
                                      f"DELETEALL (3), got {m.action}")
            if m.header.frame_id != self.frame:
                raise MessageRejected(self.topic, f"{where}.header.frame_id",
                                      f"expected {self.frame!r}, got {m.header.frame_id!r}")
            p = m.pose.position
            position = np.array([p.x, p.y, p.z], dtype=float)
            if not np.all(np.isfinite(position)):
                raise MessageRejected(self.topic, f"{where}.pose.position", f"not finite ({position.tolist()})")
            scale = np.array([m.scale.x, m.scale.y, m.scale.z], dtype=float)
            if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
                raise MessageRejected(self.topic, f"{where}.scale", f"expected finite extents > 0 m, "
                                      f"got {scale.tolist()}")
            if m.type == MARKER_SPHERE:
                items[key] = Obstacle("sphere", (0.5 * float(scale.max()),), position)
            elif m.type == MARKER_CUBE:
                items[key] = Obstacle("box", tuple(0.5 * scale), position)
            else:
                raise MessageRejected(self.topic, f"{where}.type", f"expected SPHERE (2) or CUBE (1), got {m.type}")
        if len(items) > self.capacity:
            raise MessageRejected(self.topic, "markers", f"{len(items)} obstacles, more than the "
                                  f"{self.capacity} the obstacle-avoidance skill has slots for")
        self.items = items
        self.version += 1


def matrix_to_quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    from qpdual.evaluation.log import quaternion_from_matrix

    w, x, y, z = quaternion_from_matrix(R).tolist()
    return x, y, z, w


def quaternion_xyzw_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
