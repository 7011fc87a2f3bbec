"""What the simulation senses for the controller and the metrics: palm contact force,
parcel slip in the palms, clearance to obstacles, and a fault model for the force sensor.

Every reader here is built once (geom tables, buffers) and then called every control
tick; a tick allocates only a few small arrays. Readers work on any MuJoCo model (the
tests use small rigs); :meth:`from_scene` builds them for a :class:`~qpdual.sim.scene.Scene`.

Timing: after ``mj_step`` the contacts and geom poses in ``data`` are those computed at
the *start* of that step (MuJoCo integrates after the collision pass), so a reading lags
the integrated state by one physics step (1 ms); call ``mj_forward`` first for an exact
reading of the current state.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from qpdual.robot.description import SIDES

if TYPE_CHECKING:
    from qpdual.sim.scene import Scene

#: Collision bits of the robot's geoms (``qpdual.sim.robot_model``, the iCub MJCF's classes).
ROBOT_CONTYPE = 2
#: :class:`SelfDistanceMonitor` measures exactly below this distance (m), reports it above.
SELF_DISTANCE_MAX = 0.03


def hand_geoms(model: mujoco.MjModel, pad_geom: int) -> np.ndarray:
    """All collision geoms rigidly attached to the body that carries ``pad_geom`` (palm
    pad, hand back, fingers): the geoms of every body welded to it (MuJoCo's
    ``body_weldid``: static child bodies such as a hand frame count); visual-only geoms
    (contype and conaffinity 0) are left out."""
    weld = model.body_weldid[model.geom_bodyid[pad_geom]]
    collides = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    return np.flatnonzero((model.body_weldid[model.geom_bodyid] == weld) & collides)


# ---------------------------------------------------------------------------- force
class PalmContactForce:
    r"""Normal contact force between each hand and the parcel, from MuJoCo's contacts.

    For hand :math:`i`, the reading is the sum over the active contacts :math:`c` between
    a geom of the hand and the parcel geom of the normal component of the contact force
    (``mj_contactForce``, contact frame, first row):

    .. math:: F_{r,i} = \sum_{c \in \mathcal{C}(i, \text{parcel})} f_{c,n} \quad [\mathrm{N}],

    the :math:`\mathbf{F}_r` of the paper's grasp-maintenance skill (eq:grasp_m).
    :meth:`read_world` gives the full force each hand exerts on the parcel (world frame).

    Parameters
    ----------
    model, data:
        The MuJoCo model and data.
    hand_geoms:
        For each side, the geom ids that belong to that hand.
    parcel_geom:
        The parcel's geom id.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        hand_geoms: Mapping[str, Iterable[int]],
        parcel_geom: int,
    ) -> None:
        if not 0 <= parcel_geom < model.ngeom:
            raise ValueError(f"parcel_geom must be a geom id in [0, {model.ngeom}), got {parcel_geom}")
        self.model = model
        self.data = data
        self.parcel_geom = int(parcel_geom)
        # side index per geom; the extra last entry (-1) absorbs "no other geom" (-1)
        self._side_of_geom = np.full(model.ngeom + 1, -1, dtype=np.int64)
        for k, side in enumerate(SIDES):
            ids = np.asarray(list(hand_geoms[side]), dtype=np.int64)
            if ids.size == 0 or ids.min() < 0 or ids.max() >= model.ngeom:
                raise ValueError(f"hand_geoms[{side!r}] must be geom ids in [0, {model.ngeom}), got {ids}")
            if self.parcel_geom in ids:
                raise ValueError(f"hand_geoms[{side!r}] must not contain the parcel geom")
            self._side_of_geom[ids] = k
        self._wrench = np.zeros(6)
        self._force = np.zeros(2)

    @classmethod
    def from_scene(cls, scene: "Scene", whole_hand: bool = True) -> "PalmContactForce":
        """Reader for a scene: the whole hand (pad, back, fingers) or the palm pad only."""
        if scene.parcel_geom < 0:
            raise ValueError("this scene has no parcel")
        geoms = {
            side: hand_geoms(scene.model, scene.pad_geom[side]) if whole_hand else [scene.pad_geom[side]]
            for side in SIDES
        }
        return cls(scene.model, scene.data, geoms, scene.parcel_geom)

    def _contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Indices of hand-parcel contacts and the side (0 left, 1 right) of each."""
        ncon = self.data.ncon
        if ncon == 0:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
        geom = self.data.contact.geom[:ncon]
        p = self.parcel_geom
        other = np.where(geom[:, 0] == p, geom[:, 1], np.where(geom[:, 1] == p, geom[:, 0], -1))
        side = self._side_of_geom[other]
        index = np.flatnonzero(side >= 0)
        return index, side[index]

    def read(self, out: np.ndarray | None = None) -> np.ndarray:
        """Normal force per hand, ``[left, right]`` in N (>= 0; 0 without contact)."""
        out = self._force if out is None else out
        out[:] = 0.0
        index, side = self._contacts()
        for i, k in zip(index.tolist(), side.tolist()):
            mujoco.mj_contactForce(self.model, self.data, i, self._wrench)
            out[k] += self._wrench[0]
        return out.copy() if out is self._force else out

    def read_world(self, out: np.ndarray | None = None) -> np.ndarray:
        """Force (2, 3) that each hand exerts *on the parcel*, world frame, N.

        ``mj_contactForce`` gives the force in the contact frame (rows of
        ``contact.frame``: normal first, pointing from geom1 to geom2), as exerted by
        geom1 on geom2; the sign is flipped when the parcel is geom1.
        """
        out = np.zeros((2, 3)) if out is None else out
        out[:] = 0.0
        index, side = self._contacts()
        for i, k in zip(index.tolist(), side.tolist()):
            mujoco.mj_contactForce(self.model, self.data, i, self._wrench)
            c = self.data.contact[i]
            f = c.frame.reshape(3, 3).T @ self._wrench[:3]
            out[k] += -f if c.geom[0] == self.parcel_geom else f
        return out


# ---------------------------------------------------------------------------- slip
@dataclass(frozen=True)
class SlipReading:
    """Parcel slip in each palm since the grasp, ``[left, right]``.

    Attributes
    ----------
    drift:
        Distance (m) between the parcel centre's position in the hand frame now and at
        grasp time.
    rate:
        Speed (m/s) of that position over the last update interval.
    rotation:
        Angle (rad) between the parcel's orientation in the hand frame now and at grasp.
    """

    drift: np.ndarray
    rate: np.ndarray
    rotation: np.ndarray


class SlipMonitor:
    r"""Slip of the parcel relative to each palm.

    At grasp time (:meth:`capture`) it stores, per hand :math:`i`, the parcel pose in the
    hand frame :math:`{}^{h_i}T_p(t_g) = T_{h_i}^{-1}(t_g)\, T_p(t_g)`. An :meth:`update`
    then reports the drift :math:`\lVert {}^{h_i}p_p(t) - {}^{h_i}p_p(t_g)\rVert`, its rate
    over the update interval and the rotation angle of
    :math:`{}^{h_i}R_p(t_g)^\top\, {}^{h_i}R_p(t)`. A rigid grasp reads zero for any
    motion of the hands; sliding in the palms does not.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        hand_sites: Mapping[str, int],
        parcel_body: int,
    ) -> None:
        self.model = model
        self.data = data
        self.hand_sites = [int(hand_sites[s]) for s in SIDES]
        self.parcel_body = int(parcel_body)
        self._p_grasp = np.zeros((2, 3))
        self._R_grasp = np.zeros((2, 3, 3))
        self._p_last = np.zeros((2, 3))
        self._t_last = 0.0
        self.captured = False

    @classmethod
    def from_scene(cls, scene: "Scene") -> "SlipMonitor":
        if scene.parcel_body < 0:
            raise ValueError("this scene has no parcel")
        return cls(scene.model, scene.data, scene.hand_site, scene.parcel_body)

    def _relative(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        p_world = d.xpos[self.parcel_body]
        R_world = d.xmat[self.parcel_body].reshape(3, 3)
        p = np.empty((2, 3))
        R = np.empty((2, 3, 3))
        for k, site in enumerate(self.hand_sites):
            R_hand = d.site_xmat[site].reshape(3, 3)
            p[k] = R_hand.T @ (p_world - d.site_xpos[site])
            R[k] = R_hand.T @ R_world
        return p, R

    def capture(self) -> None:
        """Store the parcel pose in each hand frame as the grasp reference."""
        self._p_grasp[:], self._R_grasp[:] = self._relative()
        self._p_last[:] = self._p_grasp
        self._t_last = float(self.data.time)
        self.captured = True

    def update(self) -> SlipReading:
        """Slip since :meth:`capture`; the rate is over the time since the last update."""
        if not self.captured:
            raise RuntimeError("SlipMonitor.update() before capture(): call capture() at grasp time")
        p, R = self._relative()
        drift = np.linalg.norm(p - self._p_grasp, axis=1)
        dt = float(self.data.time) - self._t_last
        rate = np.linalg.norm(p - self._p_last, axis=1) / dt if dt > 0 else np.zeros(2)
        # angle of R_g^T R: trace = 1 + 2 cos(angle)
        cos = (np.einsum("kij,kij->k", self._R_grasp, R) - 1.0) / 2.0
        rotation = np.arccos(np.clip(cos, -1.0, 1.0))
        self._p_last[:] = p
        self._t_last = float(self.data.time)
        return SlipReading(drift=drift, rate=rate, rotation=rotation)


# ---------------------------------------------------------------------------- clearance
@dataclass(frozen=True)
class Clearance:
    """Closest approach of one obstacle.

    ``robot``/``parcel`` are signed distances in m (negative = penetration), capped at
    the monitor's ``distmax``; ``robot_geom`` is the robot geom closest to the obstacle
    (-1 when nothing is within ``distmax``).
    """

    slot: int
    robot: float
    robot_geom: int
    parcel: float

    @property
    def minimum(self) -> float:
        return min(self.robot, self.parcel)


@dataclass(frozen=True)
class ObstacleContact:
    """A contact between an obstacle and the robot or the parcel."""

    slot: int
    geom: int
    geom_name: str
    distance: float


class ClearanceMonitor:
    r"""Signed distance between each active obstacle and every robot geom and the parcel.

    Uses ``mj_geomDistance`` (MuJoCo's collision functions with margin ``distmax``): the
    exact signed distance when it is below ``distmax``, ``distmax`` otherwise. A
    bounding-sphere test, :math:`\lVert c_a - c_b\rVert - r_a - r_b > d_{max}`, skips the
    geom pairs that cannot be closer than ``distmax`` before any call into MuJoCo.
    """

    def __init__(
        self,
        scene: "Scene",
        distmax: float = 0.3,
        robot_geoms: Sequence[int] | None = None,
    ) -> None:
        if not distmax > 0:
            raise ValueError(f"distmax must be > 0 m, got {distmax}")
        self.scene = scene
        self.distmax = float(distmax)
        m = scene.model
        geoms = (np.flatnonzero(m.geom_contype == ROBOT_CONTYPE)  # robot collision geoms
                 if robot_geoms is None else robot_geoms)
        self.robot_geoms = np.asarray(geoms, dtype=np.int64)
        self._robot_rbound = m.geom_rbound[self.robot_geoms].copy()
        self._fromto = np.zeros(6)

    def _distance(self, g1: int, g2: int) -> float:
        return float(mujoco.mj_geomDistance(self.scene.model, self.scene.data, g1, g2, self.distmax, None))

    def compute(self) -> list[Clearance]:
        """One :class:`Clearance` per active obstacle, in slot order."""
        s = self.scene
        m, d = s.model, s.data
        result = []
        for slot in sorted(s.obstacles):
            og = s.obstacle_geom(slot)
            centre = d.geom_xpos[og]
            rb = m.geom_rbound[og]
            lower = np.linalg.norm(d.geom_xpos[self.robot_geoms] - centre, axis=1) - self._robot_rbound - rb
            best, best_geom = self.distmax, -1
            for g in self.robot_geoms[lower < self.distmax].tolist():
                dist = self._distance(og, g)
                if dist < best:
                    best, best_geom = dist, g
            parcel = self.distmax
            if s.parcel_geom >= 0:
                parcel = self._distance(og, s.parcel_geom)
            result.append(Clearance(slot=slot, robot=best, robot_geom=best_geom, parcel=parcel))
        return result

    def minimum(self) -> float:
        """Smallest clearance over all active obstacles (m); ``distmax`` without obstacles."""
        values = [c.minimum for c in self.compute()]
        return min(values) if values else self.distmax

    def contacts(self) -> list[ObstacleContact]:
        """Current contacts between an active obstacle and a robot geom or the parcel."""
        s = self.scene
        d = s.data
        if not s.obstacles or d.ncon == 0:
            return []
        slot_of = {s.obstacle_geom(k): k for k in s.obstacles}
        targets = set(self.robot_geoms.tolist())
        if s.parcel_geom >= 0:
            targets.add(s.parcel_geom)
        found = []
        geom = d.contact.geom[: d.ncon]
        for i, (g1, g2) in enumerate(geom.tolist()):
            for ob, other in ((g1, g2), (g2, g1)):
                if ob in slot_of and other in targets:
                    name = mujoco.mj_id2name(s.model, mujoco.mjtObj.mjOBJ_GEOM, other) or str(other)
                    found.append(ObstacleContact(slot_of[ob], other, name, float(d.contact.dist[i])))
        return found


# ---------------------------------------------------------------------------- self distance
class SelfDistanceMonitor:
    r"""Smallest signed distance (m) between the robot's own geoms: the left arm against
    the right arm (hands included), and either arm against the torso.

    The MJCF lets the robot's geoms pass through each other (no robot-robot contact), so
    this is how a run sees its arms touch: ``mj_geomDistance`` (exact below ``distmax``,
    ``distmax`` otherwise) after the bounding-sphere test of :class:`ClearanceMonitor`,
    over every pair at once. The arms are the two subtrees that hold the hands, below the
    hands' deepest common ancestor body; every other robot geom is the torso. Pairs of
    parent and child bodies, or closer than ``touching`` in the posture the monitor is
    built in (the robot's nominal: the shoulders sit on the chest, and on the simplified
    iCub the two shoulder pitch links overlap, by design), are left out.

    :meth:`update` reads this tick's distances and keeps their minima over the run
    (:attr:`arms`, :attr:`torso`, m) and the ticks with an arm-arm overlap
    (:attr:`arm_contact_ticks`, distance below 0).
    """

    def __init__(self, scene: "Scene", distmax: float = SELF_DISTANCE_MAX, touching: float = 0.005) -> None:
        if not distmax > 0:
            raise ValueError(f"distmax must be > 0 m, got {distmax}")
        self.scene = scene
        self.distmax = float(distmax)
        m, d = scene.model, scene.data
        robot = np.flatnonzero(m.geom_contype == ROBOT_CONTYPE)

        def path(body: int) -> list[int]:  # body up to the world
            out = [body]
            while body != 0:
                body = int(m.body_parentid[body])
                out.append(body)
            return out

        left, right = (path(int(m.site_bodyid[scene.hand_site[side]])) for side in SIDES)
        common = next(b for b in left if b in set(right))
        tops = [p[p.index(common) - 1] for p in (left, right)]  # each arm's first body

        def below(body: int, top: int) -> bool:
            return top in path(body)

        side = np.array([0 if below(int(m.geom_bodyid[g]), tops[0]) else
                         1 if below(int(m.geom_bodyid[g]), tops[1]) else 2 for g in robot.tolist()])
        arm = {k: robot[side == k] for k in (0, 1)}
        torso = robot[side == 2]
        bodies = m.geom_bodyid

        def kept(a: int, b: int) -> bool:
            ba, bb = int(bodies[a]), int(bodies[b])
            if ba == bb or m.body_parentid[ba] == bb or m.body_parentid[bb] == ba:
                return False
            return mujoco.mj_geomDistance(m, d, a, b, touching, None) >= touching

        pairs = [(a, b) for a in arm[0].tolist() for b in arm[1].tolist() if kept(a, b)]
        self._n_arm_pairs = len(pairs)
        pairs += [(a, b) for k in (0, 1) for a in arm[k].tolist() for b in torso.tolist() if kept(a, b)]
        table = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self._a, self._b = table[:, 0].copy(), table[:, 1].copy()
        self._bound = m.geom_rbound[self._a] + m.geom_rbound[self._b]
        self.reset()

    def reset(self) -> None:
        """Forget the minima (a new run)."""
        self.arms = self.torso = self.distmax
        self.arm_contact_ticks = 0

    @property
    def pair_count(self) -> tuple[int, int]:
        """(arm-arm, arm-torso) geom pairs checked."""
        return self._n_arm_pairs, len(self._a) - self._n_arm_pairs

    def distances(self) -> tuple[float, float]:
        """This tick's smallest (arm-arm, arm-torso) distance (m, ``distmax`` when farther)."""
        m, d = self.scene.model, self.scene.data
        xpos = d.geom_xpos
        lower = np.linalg.norm(xpos[self._a] - xpos[self._b], axis=1) - self._bound
        best = [self.distmax, self.distmax]
        for slot, (start, stop) in enumerate(((0, self._n_arm_pairs), (self._n_arm_pairs, len(lower)))):
            part = lower[start:stop]
            near = np.flatnonzero(part < self.distmax)
            # closest bound first: a pair whose bound is past the best distance so far
            # cannot be closer (the bounding spheres hold their geoms)
            for k in near[np.argsort(part[near])].tolist():
                if part[k] >= best[slot]:
                    break
                g1, g2 = int(self._a[start + k]), int(self._b[start + k])
                best[slot] = min(best[slot], float(mujoco.mj_geomDistance(m, d, g1, g2, self.distmax, None)))
        return best[0], best[1]

    def update(self) -> tuple[float, float]:
        """:meth:`distances`, kept in the run's minima."""
        arms, torso = self.distances()
        self.arms, self.torso = min(self.arms, arms), min(self.torso, torso)
        self.arm_contact_ticks += arms < 0.0
        return arms, torso


# ---------------------------------------------------------------------------- faults
@dataclass(frozen=True)
class ForceFault:
    """A force-sensor fault model for robustness tests (all forces in N).

    Attributes
    ----------
    bias:
        Added to every reading (per hand if a pair).
    noise_std:
        Standard deviation of additive zero-mean Gaussian noise.
    dropout_probability:
        Probability, per reading and hand, that the reading is lost (NaN).
    dropout_windows:
        Time windows ``(start, end)`` in s during which both readings are lost.
    seed:
        Seed of the noise and dropout generator (reproducible runs).
    """

    bias: float | tuple[float, float] = 0.0
    noise_std: float = 0.0
    dropout_probability: float = 0.0
    dropout_windows: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0 N, got {self.noise_std}")
        if not 0.0 <= self.dropout_probability <= 1.0:
            raise ValueError(f"dropout_probability must be in [0, 1], got {self.dropout_probability}")
        for w in self.dropout_windows:
            if len(w) != 2 or not w[0] <= w[1]:
                raise ValueError(f"dropout window must be (start, end) with start <= end, got {w}")


class FaultyForceSensor:
    """Wraps a :class:`PalmContactForce` and applies a :class:`ForceFault` to its readings.

    ``read(time)`` returns ``[left, right]`` N with NaN for a lost reading;
    :meth:`read_or_none` returns ``None`` when both are lost.
    """

    def __init__(self, sensor: PalmContactForce, fault: ForceFault) -> None:
        self.sensor = sensor
        self.fault = fault
        self._rng = np.random.default_rng(fault.seed)
        self._bias = np.broadcast_to(np.asarray(fault.bias, dtype=float), (2,)).copy()

    def read(self, time: float | None = None, out: np.ndarray | None = None) -> np.ndarray:
        f = self.fault
        t = float(self.sensor.data.time) if time is None else float(time)
        out = self.sensor.read(out)
        out += self._bias
        if f.noise_std > 0:
            out += self._rng.normal(0.0, f.noise_std, 2)
        if f.dropout_probability > 0:
            out[self._rng.random(2) < f.dropout_probability] = np.nan
        if any(a <= t <= b for a, b in f.dropout_windows):
            out[:] = np.nan
        return out

    def read_or_none(self, time: float | None = None) -> np.ndarray | None:
        out = self.read(time)
        return None if np.all(np.isnan(out)) else out
