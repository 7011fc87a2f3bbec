"""The MuJoCo scene of the paper's task: a dual-arm robot (a robot description; the iCub upper
body by default) fixed at its root in front of a table, a parcel on the table, and obstacles
that can appear, move and vanish at run time.

This is the only place (with the rest of :mod:`qpdual.sim`) that imports MuJoCo. The world
frame is chosen equal to the robot's ``root_link`` (waist: x backward, y right, z up), so a
pose in the world is a pose in ``root_link``; :meth:`Scene.hand_pose` nevertheless expresses
poses relative to the ``root_link`` site, so moving the robot's base stays correct.

Obstacles. MuJoCo cannot add bodies to a compiled model without recompiling, which would
reset the simulation. The scene therefore compiles a fixed number of obstacle *slots*:
mocap bodies holding one box and one sphere geom, disabled (no collision, invisible, far
away) until :meth:`Scene.set_obstacle` gives a slot a shape, a size and a position.
Moving an obstacle is a mocap position write; removing it disables the slot again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from qpdual.robot.description import SIDES, RobotDescription, load_robot
from qpdual.sim.robot_model import robot_spec
from qpdual.sim.specs import (  # noqa: F401 (re-exported)
    ContactSpec,
    ObstacleShape,
    ParcelSpec,
    PhysicsSpec,
    TableSpec,
)

#: Where MuJoCo's warnings go (``logging``): not MuJoCo's default ``MUJOCO_LOG.TXT`` in the
#: current folder.
MUJOCO_LOGGER = logging.getLogger("qpdual.mujoco")


def _log_mujoco_warning(message: str) -> None:
    MUJOCO_LOGGER.warning("MuJoCo: %s", message)


# MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory;
# route its warnings to ``logging`` instead, unless the embedding program set its own.
if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_log_mujoco_warning)

# Collision groups: robot geoms have contype 2 / conaffinity 1 (set in the generated
# MJCF), world geoms contype 1 / conaffinity 3: robot-world and world-world collide,
# robot-robot does not (the QP keeps the arms apart, not the physics).
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3
_PARKED = np.array([0.0, 0.0, -50.0])


@dataclass
class Obstacle:
    """An active obstacle slot (sizes: box half extents or sphere radius, m)."""

    slot: int
    shape: ObstacleShape
    size: np.ndarray
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Scene:
    """A compiled MuJoCo model and its data, with handles on the robot, parcel and obstacles.

    ``robot``: the robot description (:func:`qpdual.robot.description.load_robot`: a
    description, a bundled name or a file; ``None`` is the iCub); its MuJoCo model is
    :func:`qpdual.sim.robot_model.robot_spec`, or the MJCF file ``robot_mjcf`` when given
    (it must use the description's joint, site and pad names).

    Joint order: :attr:`qpos_index` and :attr:`qvel_index` map the description's
    :attr:`~qpdual.robot.description.RobotDescription.joint_names` onto MuJoCo's
    ``qpos``/``qvel`` addresses, and :attr:`actuator_index` onto ``ctrl``; nothing assumes
    the two orders coincide.
    """

    def __init__(
        self,
        parcel: ParcelSpec | None = None,
        table: TableSpec | None = TableSpec(),
        physics: PhysicsSpec | None = None,
        obstacle_slots: int = 4,
        robot_mjcf: str | Path | None = None,
        contact: ContactSpec | None = None,
        gravity_compensation: bool = False,
        robot: "RobotDescription | str | Path | None" = None,
    ) -> None:
        """``gravity_compensation``: compile the robot's bodies with ``gravcomp = 1`` (MuJoCo
        applies :math:`-m_b g` at each body's centre of mass), as the iCub does in
        kinesthetic teaching (:mod:`qpdual.sim.teaching`). It must be chosen at build
        time: MuJoCo only evaluates gravity compensation for bodies compiled with it.
        """
        self.robot = load_robot(robot)
        self.gravity_compensation = bool(gravity_compensation)
        self.parcel_spec = parcel
        self.table_spec = table
        self.physics = physics or PhysicsSpec()
        self.contact = contact or ContactSpec()
        self.n_obstacle_slots = int(obstacle_slots)
        spec = mujoco.MjSpec.from_file(str(robot_mjcf)) if robot_mjcf is not None else robot_spec(self.robot)
        self._robot_source = str(robot_mjcf) if robot_mjcf is not None else str(self.robot.mjcf or self.robot.urdf)
        self._configure(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._index_model()
        self.obstacles: dict[int, Obstacle] = {}
        self._offset = np.empty(3)
        self.reset()

    @classmethod
    def from_defaults(cls) -> "Scene":
        return cls(parcel=ParcelSpec())

    # ------------------------------------------------------------------ building
    def _configure(self, spec: mujoco.MjSpec) -> None:
        ph = self.physics
        spec.option.timestep = ph.timestep
        spec.option.impratio = ph.impratio
        spec.option.cone = (
            mujoco.mjtCone.mjCONE_ELLIPTIC if ph.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
        )
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.noslip_iterations = ph.noslip_iterations
        spec.option.gravity = list(ph.gravity)
        world = spec.worldbody
        if self.gravity_compensation:
            stack = list(world.bodies)  # the robot alone, before the world is added
            while stack:
                body = stack.pop()
                body.gravcomp = 1.0
                stack.extend(body.bodies)
        for side in SIDES:
            name = self.robot.hands[side].pad
            pad = spec.geom(name)
            if pad is None:
                raise ValueError(f"robot model {self._robot_source}: geom {name!r} (hands.{side}.pad of "
                                 f"{self.robot.source}) is missing")
            self._contact_geom(pad)
        if self.parcel_spec is not None:
            self._pads_alone_touch_the_parcel(spec)
        light = world.add_light()
        light.pos = [0.0, 0.0, 1.5]
        light.dir = [0.0, 0.0, -1.0]
        floor_z = -0.65
        floor = world.add_geom()
        floor.name = "floor"
        floor.type = mujoco.mjtGeom.mjGEOM_PLANE
        floor.size = [2.0, 2.0, 0.05]
        floor.pos = [0.0, 0.0, floor_z]
        floor.rgba = [0.5, 0.55, 0.6, 1.0]
        self._world_geom(floor)
        if self.table_spec is not None:
            t = self.table_spec
            top = world.add_geom()
            top.name = "table"
            top.type = mujoco.mjtGeom.mjGEOM_BOX
            top.size = [t.half_extent_xy[0], t.half_extent_xy[1], t.thickness / 2]
            top.pos = [t.centre_xy[0], t.centre_xy[1], t.top - t.thickness / 2]
            top.rgba = [0.6, 0.45, 0.3, 1.0]
            self._world_geom(top)
        if self.parcel_spec is not None:
            p = self.parcel_spec
            body = world.add_body()
            body.name = "parcel"
            body.pos = list(p.position)
            body.add_freejoint().name = "parcel_free"
            geom = body.add_geom()
            geom.name = "parcel"
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.size = [s / 2 for s in p.size]
            geom.mass = p.mass
            self._contact_geom(geom, p.friction)
            geom.priority = 1  # the parcel's contact parameters win (ContactSpec)
            geom.rgba = [0.7, 0.5, 0.3, 1.0]
            self._world_geom(geom)
            site = body.add_site()
            site.name = "parcel"
        for k in range(self.n_obstacle_slots):
            # one mocap body per (slot, shape), one geom each: the body-level collision
            # filters and bounding volumes then follow that geom alone (see set_obstacle)
            for shape, gtype in (("box", mujoco.mjtGeom.mjGEOM_BOX), ("sphere", mujoco.mjtGeom.mjGEOM_SPHERE)):
                body = world.add_body()
                body.name = f"obstacle_{k}_{shape}"
                body.mocap = True
                body.pos = list(_PARKED)
                geom = body.add_geom()
                geom.name = f"obstacle_{k}_{shape}"
                geom.type = gtype
                geom.size = [0.05, 0.05, 0.05]
                geom.rgba = [0.5, 0.5, 0.55, 0.0]
                # Compiled collidable, so MuJoCo builds the body's bounding-volume node
                # (a body without collidable geoms gets none, and set_obstacle could not
                # size it); disabled right after compilation (_index_model).
                self._world_geom(geom)

    def _pads_alone_touch_the_parcel(self, spec: mujoco.MjSpec) -> None:
        """When a hand's pad sits in a body of its own (a model built from a URDF: the hand
        frame is a fixed child of the hand link), the hand link's collision capsules (a cover
        fitted to the hand's meshes, fingers included, bulges past the palm plane) do not
        touch the parcel: the pad is the palm's contact surface, as on the hand-written iCub.
        They still meet the table and the obstacles. Every body from the wrist joint's down
        to the pad's is excluded (Baxter's gripper base and finger links sit between them)."""
        for side in SIDES:
            hand = self.robot.hands[side]
            pad_body = spec.geom(hand.pad).parent
            wrist = spec.joint(hand.wrist_joint)
            if wrist is None or pad_body.name == wrist.parent.name:
                continue
            chain, body = [], pad_body.parent
            while body is not None and body.name != wrist.parent.name and body.name != "world":
                chain.append(body.name)
                body = body.parent
            if body is None or body.name != wrist.parent.name:
                chain = []  # the pad is not below the wrist: exclude the wrist's body alone
            for name in (wrist.parent.name, *chain):
                exclude = spec.add_exclude()
                exclude.bodyname1 = "parcel"
                exclude.bodyname2 = name

    def _contact_geom(self, geom, sliding_friction: float | None = None) -> None:
        c = self.contact
        geom.solref = list(c.solref)
        geom.solimp = list(c.solimp)
        geom.condim = c.condim
        sliding = geom.friction[0] if sliding_friction is None else sliding_friction
        geom.friction = [sliding, c.torsional_friction, c.rolling_friction]

    @staticmethod
    def _world_geom(geom) -> None:
        geom.contype = WORLD_CONTYPE
        geom.conaffinity = WORLD_CONAFFINITY

    def _index_model(self) -> None:
        m = self.model
        robot, where = self.robot, f"robot model {self._robot_source}"
        jids = []
        for name in robot.joint_names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise ValueError(f"{where}: joint {name!r} is missing")
            jids.append(jid)
        self.joint_ids = np.array(jids)
        self.qpos_index = m.jnt_qposadr[self.joint_ids].copy()
        self.qvel_index = m.jnt_dofadr[self.joint_ids].copy()
        # Each joint has a position servo (ctrl = q_ref, named like the joint) and a
        # velocity actuator (ctrl = dq_ref, named <joint>_vel): together a PD servo with
        # velocity feed-forward.
        act: list[int] = []
        vel: list[int] = []
        for jid, name in zip(self.joint_ids, robot.joint_names):
            for suffix, bucket in (("", act), ("_vel", vel)):
                aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name + suffix)
                if aid < 0 or m.actuator_trnid[aid, 0] != jid:
                    raise ValueError(f"{where}: joint {name!r} needs an actuator named {name + suffix!r}")
                bucket.append(aid)
        self.actuator_index = np.array(act)
        self.velocity_actuator_index = np.array(vel)
        self.hand_site = {side: self._site_id(robot.hands[side].frame, f"hands.{side}.frame") for side in SIDES}
        self.root_site = self._site_id(robot.root_frame, "root_frame")
        self.parcel_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "parcel")
        self.parcel_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "parcel")
        self.pad_geom = {side: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, robot.hands[side].pad)
                         for side in SIDES}
        self._obstacle_geoms: list[dict[str, int]] = []
        self._obstacle_bodies: list[dict[str, int]] = []
        for k in range(self.n_obstacle_slots):
            names = {s: f"obstacle_{k}_{s}" for s in ("box", "sphere")}
            self._obstacle_geoms.append(
                {s: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for s, n in names.items()}
            )
            self._obstacle_bodies.append(
                {s: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for s, n in names.items()}
            )
            for bid in self._obstacle_bodies[-1].values():
                if m.body_bvhadr[bid] < 0:
                    raise RuntimeError(f"obstacle body {bid} has no bounding-volume node")
            self._disable_slot(k)
        if self.parcel_body >= 0:
            jnt = m.body_jntadr[self.parcel_body]
            self.parcel_qpos = int(m.jnt_qposadr[jnt])
            self.parcel_qvel = int(m.jnt_dofadr[jnt])

    def _site_id(self, name: str, field: str) -> int:
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
        if sid < 0:
            raise ValueError(f"robot model {self._robot_source}: site {name!r} ({field} of "
                             f"{self.robot.source}) is missing")
        return sid

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray | None = None) -> None:
        """Reset the simulation with the robot at ``q`` (canonical order; default nominal)."""
        mujoco.mj_resetData(self.model, self.data)
        n = self.robot.n_joints
        q = np.array(self.robot.nominal) if q is None else np.asarray(q, dtype=float)
        if q.shape != (n,):
            raise ValueError(f"q must have shape ({n},), got {q.shape}")
        self.data.qpos[self.qpos_index] = q
        self.data.ctrl[self.actuator_index] = q
        self.data.ctrl[self.velocity_actuator_index] = 0.0
        for k in list(self.obstacles):
            self.remove_obstacle(k)
        mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            mujoco.mj_step(self.model, self.data)

    def joint_positions(self, out: np.ndarray | None = None) -> np.ndarray:
        """Robot joint positions in canonical order (rad)."""
        if out is None:
            return self.data.qpos[self.qpos_index].copy()
        np.take(self.data.qpos, self.qpos_index, out=out)
        return out

    def joint_velocities(self, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return self.data.qvel[self.qvel_index].copy()
        np.take(self.data.qvel, self.qvel_index, out=out)
        return out

    def set_position_targets(self, q_ref: np.ndarray, dq_ref: np.ndarray | None = None) -> None:
        """Drive every joint's servo to ``q_ref`` (rad) moving at ``dq_ref`` (rad/s; default
        0), canonical order."""
        self.data.ctrl[self.actuator_index] = q_ref
        self.data.ctrl[self.velocity_actuator_index] = 0.0 if dq_ref is None else dq_ref

    def _site_pose(self, site: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[site]
        return T

    def pose_in_root(self, T_world: np.ndarray) -> np.ndarray:
        T_root = self._site_pose(self.root_site)
        out = np.eye(4)
        R = T_root[:3, :3]
        out[:3, :3] = R.T @ T_world[:3, :3]
        out[:3, 3] = R.T @ (T_world[:3, 3] - T_root[:3, 3])
        return out

    def hand_pose(self, side: str) -> np.ndarray:
        """4x4 pose of the hand frame of ``side`` in the root frame (current ``mj_forward``
        state)."""
        return self.pose_in_root(self._site_pose(self.hand_site[side]))

    def fill_pose_in_root(self, out: np.ndarray, xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
        """Write the 4x4 root_link pose of a frame at world ``xpos`` (3,), ``xmat`` (9,) into
        ``out`` without allocating (the per-tick path of the closed loop)."""
        root = self.root_site
        R_root = self.data.site_xmat[root].reshape(3, 3)
        R = xmat.reshape(3, 3)
        np.matmul(R_root.T, R, out=out[:3, :3])
        np.subtract(xpos, self.data.site_xpos[root], out=self._offset)
        np.matmul(R_root.T, self._offset, out=out[:3, 3])
        out[3] = (0.0, 0.0, 0.0, 1.0)
        return out

    def parcel_pose(self) -> np.ndarray:
        """4x4 pose of the parcel's centre in ``root_link``."""
        if self.parcel_body < 0:
            raise ValueError("this scene has no parcel")
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self.parcel_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self.parcel_body]
        return self.pose_in_root(T)

    def set_parcel_pose(self, position, quaternion_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        a = self.parcel_qpos
        self.data.qpos[a : a + 3] = position
        self.data.qpos[a + 3 : a + 7] = quaternion_wxyz
        self.data.qvel[self.parcel_qvel : self.parcel_qvel + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ obstacles
    def set_obstacle(
        self, slot: int, shape: ObstacleShape, size, position
    ) -> Obstacle:
        """Make slot ``slot`` an obstacle (``size``: box half extents (3,) or sphere radius).

        Works while the simulation runs: the geometry, its collision flags and its bounding
        volumes are written into the compiled model, the position into the mocap body.
        """
        if not 0 <= slot < self.n_obstacle_slots:
            raise ValueError(f"obstacle slot must be in [0, {self.n_obstacle_slots}), got {slot}")
        if shape not in ("box", "sphere"):
            raise ValueError(f"obstacle shape must be 'box' or 'sphere', got {shape!r}")
        size = np.atleast_1d(np.asarray(size, dtype=float))
        if shape == "box":
            if size.shape != (3,) or np.any(size <= 0):
                raise ValueError(f"box obstacle size must be 3 positive half extents (m), got {size}")
            half = size
        else:
            if size.shape != (1,) or size[0] <= 0:
                raise ValueError(f"sphere obstacle size must be one positive radius (m), got {size}")
            half = np.repeat(size, 3)
        self._disable_slot(slot)
        m = self.model
        gid = self._obstacle_geoms[slot][shape]
        bid = self._obstacle_bodies[slot][shape]
        m.geom_size[gid] = half if shape == "box" else [size[0], 0.0, 0.0]
        m.geom_rbound[gid] = float(np.linalg.norm(half)) if shape == "box" else float(size[0])
        m.geom_aabb[gid] = [0.0, 0.0, 0.0, *half]
        # MuJoCo filters and bounds collisions per body too, from values compiled with
        # the model: keep them in step with the one geom the body holds.
        m.bvh_aabb[m.body_bvhadr[bid]] = [0.0, 0.0, 0.0, *half]
        self._set_collides(gid, bid, True)
        m.geom_rgba[gid] = [0.45, 0.45, 0.5, 1.0]
        obstacle = Obstacle(slot, shape, size.copy())
        self.obstacles[slot] = obstacle
        self.move_obstacle(slot, position)
        return obstacle

    def _set_collides(self, gid: int, bid: int, on: bool) -> None:
        m = self.model
        m.geom_contype[gid] = m.body_contype[bid] = WORLD_CONTYPE if on else 0
        m.geom_conaffinity[gid] = m.body_conaffinity[bid] = WORLD_CONAFFINITY if on else 0

    def _disable_slot(self, slot: int) -> None:
        for shape, gid in self._obstacle_geoms[slot].items():
            bid = self._obstacle_bodies[slot][shape]
            self._set_collides(gid, bid, False)
            self.model.geom_rgba[gid, 3] = 0.0
            self.data.mocap_pos[self.model.body_mocapid[bid]] = _PARKED

    def move_obstacle(self, slot: int, position) -> None:
        if slot not in self.obstacles:
            raise ValueError(f"obstacle slot {slot} is not active")
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"obstacle position must be 3 finite coordinates (m), got {position}")
        ob = self.obstacles[slot]
        ob.position = p.copy()
        bid = self._obstacle_bodies[slot][ob.shape]
        self.data.mocap_pos[self.model.body_mocapid[bid]] = p
        mujoco.mj_kinematics(self.model, self.data)

    def remove_obstacle(self, slot: int) -> None:
        """Disable slot ``slot``: no collision, invisible, parked far away."""
        if not 0 <= slot < self.n_obstacle_slots:
            raise ValueError(f"obstacle slot must be in [0, {self.n_obstacle_slots}), got {slot}")
        self.obstacles.pop(slot, None)
        self._disable_slot(slot)
        mujoco.mj_kinematics(self.model, self.data)

    def obstacle_geom(self, slot: int) -> int:
        ob = self.obstacles[slot]
        return self._obstacle_geoms[slot][ob.shape]

    def contacts_between(self, geoms_a: set[int], geoms_b: set[int]) -> list[int]:
        """Indices of current contacts between a geom of ``geoms_a`` and one of ``geoms_b``."""
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in geoms_a and g2 in geoms_b) or (g2 in geoms_a and g1 in geoms_b):
                out.append(i)
        return out
