r"""The MuJoCo model of a robot description: its hand-written MJCF, or one built from its URDF.

:func:`robot_spec` returns an uncompiled :class:`mujoco.MjSpec` holding the robot alone
(the scene adds the world, :class:`qpdual.sim.scene.Scene`). A description with an
``mjcf`` gets that file as is; otherwise the URDF goes through MuJoCo's URDF import and is
completed with what qpdual's scene reads:

- **Meshes**: ``package://<pkg>/<path>`` URIs are rewritten to absolute paths
  (:func:`package_folder` knows the registry packages ``iCub`` (``icub-models``) and
  ``example-robot-data``, plus any ``package_dirs`` of the description); relative paths
  are taken from the URDF's folder. Visuals are kept (``discardvisual="false"``) as
  non-colliding geoms in group 1 (contype/conaffinity 0). A COLLADA visual mesh (which
  MuJoCo does not read) is converted to cached STL files, one per material, each a visual
  geom in its material's colour (:func:`qpdual.sim.mesh_cache.mujoco_meshes`); a visual
  mesh in another format MuJoCo cannot read is dropped, a collision mesh it cannot read
  is an error.
- **Collision geoms** go to group 3 (hidden by default) with the robot's collision bits
  ``contype 2 / conaffinity 1``: they meet the world (:data:`qpdual.sim.scene.WORLD_CONTYPE`
  1 / ``WORLD_CONAFFINITY`` 3) but never each other, so the arms cannot lock the
  simulation by self-contact (the QP keeps them apart). A URDF cylinder with a sphere of
  its radius on each end (how a URDF spells a capsule) becomes a MuJoCo capsule. An
  unnamed collision geom takes the name of its identical visual twin (that one is
  renamed ``<name>_visual``), else ``<body>_collision<k>``.
- **Frames**: static bodies are kept (``fusestatic="false"``), so each URDF link is a body;
  a site named like the description's ``root_frame`` and one per hand ``frame`` is added
  at that frame (for a frame that is not a link, at its Pinocchio placement in its
  parent joint's body). The robot is fixed in the world with ``root_frame`` at the world
  origin, as in the iCub MJCF.
- **Palm pads**: per hand a box ``pad`` of half sizes ``pad_half_size`` (hand axes) in the
  hand frame, its outer face on the frame's palm-side plane: centre
  :math:`-(|n| \cdot h)\, n` for the palm normal :math:`n` (an axis of the hand frame)
  and half sizes :math:`h`. A URDF collision box already there (the iCub's own pads) is
  replaced by it.
- **Joints**: the description's joints get its position limits, armature
  :data:`ARMATURE` and damping :data:`DAMPING`; every other URDF joint is removed and its
  body turned by the description's ``fixed_joints`` value.
- **Actuators**: per joint a position servo named like the joint (ctrl = :math:`q_{ref}`)
  and a velocity actuator ``<joint>_vel`` (ctrl = :math:`\dot q_{ref}`), both limited to
  the URDF effort. Gains (:func:`servo_gains`), from the joint-space inertia
  :math:`M_{jj}` at the nominal pose (the diagonal of the mass matrix, armature
  included) and the effort :math:`\tau_{max}`:

  .. math::

      k_p = \min\left(\frac{\tau_{max}}{\theta_{sat}},\; M_{jj}\,\omega_{max}^2\right), \qquad
      k_v = \max\left(0,\; 2\zeta\sqrt{k_p M_{jj}} - b\right)

  with :math:`\theta_{sat}` = :data:`SATURATION_ERROR` (the servo reaches its full
  effort at that error), :math:`\omega_{max}` = :data:`MAX_BANDWIDTH` (no joint faster
  than that; this is what binds for URDFs whose effort is a placeholder such as
  icub-models' 50000 N m), :math:`\zeta` = :data:`DAMPING_RATIO` and :math:`b` the joint
  damping. For the iCub's URDF this gives the hand-written MJCF's ``kp`` on every arm
  joint but the wrists (100 instead of 80) and the torso (600 instead of 800), and
  ``kv`` within 30 % (wrists 2.5 instead of 1.5).
"""

from __future__ import annotations

import copy
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from qpdual.errors import InputError
from qpdual.robot.description import SIDES, RobotDescription
from qpdual.robot.urdf_tools import PACKAGE_RESOLVERS, mesh_path, package_folder  # noqa: F401 (re-exported)
from qpdual.sim.mesh_cache import CONVERTED_SUFFIXES, MUJOCO_MESH_SUFFIXES, mujoco_meshes

LOGGER = logging.getLogger("qpdual.sim.robot_model")

#: Joint armature (kg m^2) and viscous damping (N m s/rad) of every controlled joint (the
#: iCub MJCF's values, robots/icub/generate.py).
ARMATURE, DAMPING = 0.02, 0.5
#: Joint error (rad) at which a servo reaches its full effort.
SATURATION_ERROR = 0.1
#: Largest closed-loop bandwidth of a joint servo (rad/s) about the nominal pose.
MAX_BANDWIDTH = 100.0
#: Damping ratio of the joint servos.
DAMPING_RATIO = 1.0
#: Collision bits of the robot's geoms (they meet the world's, not each other).
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
#: Geom groups: visuals shown, collision geoms hidden by default.
VISUAL_GROUP, COLLISION_GROUP = 1, 3
#: Contact settings of the robot's collision geoms (the iCub MJCF's ``robot`` class).
ROBOT_CONDIM, ROBOT_FRICTION = 4, (1.0, 0.005, 0.0001)
#: Mesh formats MuJoCo reads.
MESH_SUFFIXES = MUJOCO_MESH_SUFFIXES

_TOL = 1e-9


# -- URDF text ---------------------------------------------------------------------------
def prepared_urdf(description: RobotDescription, mesh_cache: str | Path | None = None) -> str:
    """The description's URDF with absolute mesh paths, COLLADA visual meshes replaced by
    converted STL files (cached in ``mesh_cache``, default
    :func:`qpdual.sim.mesh_cache.cache_folder`), other unreadable visual meshes dropped and
    the MuJoCo compiler options that keep visuals and static bodies."""
    urdf = description.urdf
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as error:
        raise InputError(str(description.source), "urdf", "a readable URDF (XML)", str(error)) from None
    for link in root.iter("link"):
        for element in link.findall("collision"):
            element.attrib.pop("name", None)  # named after their visual twins (robot_spec)
        for tag in ("visual", "collision"):
            for element in list(link.findall(tag)):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                path = mesh_path(mesh.get("filename", ""), urdf, description.package_dirs)
                readable = path.suffix.lower() in MESH_SUFFIXES and path.is_file()
                if readable:
                    mesh.set("filename", str(path))
                elif tag == "visual" and path.suffix.lower() in CONVERTED_SUFFIXES and path.is_file():
                    _replace_visual(link, element, mujoco_meshes(path, mesh_cache))
                elif tag == "visual":
                    LOGGER.warning("%s: link %r: visual mesh %s dropped (MuJoCo reads %s files)",
                                   urdf, link.get("name"), path, "/".join(MESH_SUFFIXES))
                    link.remove(element)
                else:
                    raise InputError(str(urdf), f"link {link.get('name')!r} collision mesh",
                                     f"an existing {'/'.join(MESH_SUFFIXES)} file", str(path))
    for old in root.findall("mujoco"):
        root.remove(old)
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(extension, "compiler", fusestatic="false", discardvisual="false", strippath="false",
                  angle="radian")
    return ET.tostring(root, encoding="unicode")


def _replace_visual(link: ET.Element, visual: ET.Element, parts) -> None:
    """Replace URDF ``visual`` of ``link`` by one visual per converted mesh part (same
    origin and scale; the part's colour as its material, else the visual's own material)."""
    at = list(link).index(visual)
    link.remove(visual)
    name = visual.get("name")
    for k, part in enumerate(parts):
        element = copy.deepcopy(visual)
        if name:
            element.set("name", name if len(parts) == 1 else f"{name}_{k}")
        element.find("geometry/mesh").set("filename", str(part.path))  # type: ignore[union-attr]
        if part.rgba is not None:
            for old in element.findall("material"):
                element.remove(old)
            material = ET.SubElement(element, "material", name=f"{part.path.stem}")
            ET.SubElement(material, "color", rgba=" ".join(f"{x:.6g}" for x in part.rgba))
        link.insert(at + k, element)


# -- the model ---------------------------------------------------------------------------
def robot_spec(description: RobotDescription, use_mjcf: bool = True,
               mesh_cache: str | Path | None = None) -> mujoco.MjSpec:
    """The robot of ``description`` as an uncompiled MuJoCo spec (module docstring).

    ``use_mjcf=False`` builds it from the URDF even when the description has an MJCF.
    ``mesh_cache``: the folder of converted visual meshes (default
    :func:`qpdual.sim.mesh_cache.cache_folder`).
    """
    if use_mjcf and description.mjcf is not None:
        return mujoco.MjSpec.from_file(str(description.mjcf))
    return _UrdfBuilder(description, mesh_cache).build()


class _UrdfBuilder:
    def __init__(self, description: RobotDescription, mesh_cache: str | Path | None = None) -> None:
        import pinocchio as pin

        self.mesh_cache = mesh_cache
        self.pin = pin
        self.d = description
        self.src = str(description.source)
        self.full = pin.buildModelFromUrdf(str(description.urdf))
        self.reduced = description.build_model()

    def build(self) -> mujoco.MjSpec:
        try:
            spec = mujoco.MjSpec.from_string(prepared_urdf(self.d, self.mesh_cache))
        except ValueError as error:
            raise InputError(str(self.d.urdf), "urdf", "a URDF MuJoCo can import", str(error)) from None
        spec.modelname = self.d.name
        self.spec = spec
        self.bodies = {b.name: b for b in spec.bodies}
        tops = list(spec.worldbody.bodies)
        if len(tops) != 1:
            raise InputError(str(self.d.urdf), "urdf", "one root link", f"{len(tops)} top-level bodies")
        self.top = tops[0]
        self._lock_joints()
        self._classify_geoms()
        self._fuse_capsules()
        self._name_collision_geoms()
        self._place_root()
        self._add_sites_and_pads()
        self._add_actuators()
        return spec

    # joints
    def _lock_joints(self) -> None:
        controlled = set(self.d.joint_names)
        for joint in list(self.spec.joints):
            if joint.name in controlled:
                continue
            value = self.d.fixed_joints.get(joint.name, 0.0)
            body = joint.parent
            axis = np.asarray(joint.axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
            if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
                turn = np.empty(4)
                mujoco.mju_axisAngle2Quat(turn, axis, value)
                quat = np.empty(4)
                mujoco.mju_mulQuat(quat, np.asarray(body.quat, dtype=float), turn)
                body.quat = quat
            elif joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
                R = np.empty(9)
                mujoco.mju_quat2Mat(R, np.asarray(body.quat, dtype=float))
                body.pos = np.asarray(body.pos) + R.reshape(3, 3) @ (axis * value)
            else:
                raise InputError(self.src, "joints", "a fixed-base URDF (revolute/prismatic joints only)",
                                 f"joint {joint.name!r} of type {joint.type}")
            self.spec.delete(joint)
        for k, name in enumerate(self.d.joint_names):
            joint = self.spec.joint(name)
            joint.range = [self.d.lower[k], self.d.upper[k]]
            joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            joint.armature = ARMATURE
            joint.damping = [DAMPING, 0.0, 0.0]

    # geoms
    def _classify_geoms(self) -> None:
        """URDF import: visuals come with contype 0 and group 1, collisions with group 0."""
        self.visual, self.collision = [], []
        for geom in self.spec.geoms:
            if geom.contype == 0 and geom.conaffinity == 0:
                geom.group = VISUAL_GROUP
                geom.density = 0.0
                self.visual.append(geom)
            else:
                self._collision_geom(geom)
                self.collision.append(geom)
        # A visual mesh adds no mass (density 0), but MuJoCo still computes its inertia and
        # refuses an open or thin one (a converted material part, e.g. a 1 mm decal): as a
        # shell its inertia is defined for any surface.
        collision_meshes = {g.meshname for g in self.collision}
        for geom in self.visual:
            if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.meshname not in collision_meshes:
                self.spec.mesh(geom.meshname).inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL

    @staticmethod
    def _collision_geom(geom) -> None:
        geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        geom.group = COLLISION_GROUP
        geom.condim = ROBOT_CONDIM
        geom.friction = list(ROBOT_FRICTION)
        geom.rgba = [0.85, 0.85, 0.8, 1.0]

    def _fuse_capsules(self) -> None:
        for bucket in (self.visual, self.collision):
            spheres = [g for g in bucket if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
            removed = set()
            for cyl in [g for g in bucket if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER]:
                r, half = float(cyl.size[0]), float(cyl.size[1])
                R = np.empty(9)
                mujoco.mju_quat2Mat(R, np.asarray(cyl.quat, dtype=float))
                axis = R.reshape(3, 3)[:, 2]
                ends = [np.asarray(cyl.pos) + s * half * axis for s in (-1.0, 1.0)]
                caps = []
                for end in ends:
                    match = next((s for s in spheres if id(s) not in removed and s.parent.name == cyl.parent.name
                                  and abs(s.size[0] - r) < _TOL and np.linalg.norm(np.asarray(s.pos) - end) < _TOL),
                                 None)
                    caps.append(match)
                if all(c is not None for c in caps):
                    for c in caps:
                        removed.add(id(c))
                    cyl.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                    if cyl.name.endswith("_cyl"):
                        cyl.name = cyl.name[: -len("_cyl")]
            for s in spheres:
                if id(s) in removed:
                    bucket.remove(s)
                    self.spec.delete(s)

    def _name_collision_geoms(self) -> None:
        counts: dict[str, int] = {}
        for geom in self.collision:
            if geom.name:
                continue
            twin = next((v for v in self.visual if v.name and v.parent.name == geom.parent.name and v.type == geom.type
                         and np.allclose(v.size, geom.size, atol=_TOL) and np.allclose(v.pos, geom.pos, atol=_TOL)
                         and np.allclose(v.quat, geom.quat, atol=_TOL) and v.meshname == geom.meshname), None)
            if twin is not None:
                name = twin.name
                twin.name = name + "_visual"
                geom.name = name
            else:
                k = counts.get(geom.parent.name, 0)
                counts[geom.parent.name] = k + 1
                geom.name = f"{geom.parent.name}_collision{k}"

    # frames
    def _frame_in_body(self, frame: str, field: str):
        """(MuJoCo body, 4x4 placement in it) of the URDF frame ``frame``."""
        if frame in self.bodies:
            return self.bodies[frame], np.eye(4)
        if not self.full.existFrame(frame):
            raise InputError(self.src, field, f"a frame of {self.d.urdf.name}", repr(frame))
        f = self.full.frames[self.full.getFrameId(frame)]
        placement = f.placement.homogeneous
        if f.parentJoint == 0:
            return self.top, placement
        joint = self.full.names[f.parentJoint]
        body = next((b for b in self.spec.bodies if any(j.name == joint for j in b.joints)), None)
        if body is None:  # a locked joint: its body keeps the joint's name via the child link
            body = self.bodies.get(self.full.frames[self.full.getFrameId(joint)].name)
        if body is None:
            raise InputError(self.src, field, "a frame MuJoCo's URDF import keeps", repr(frame))
        return body, placement

    def _place_root(self) -> None:
        root = self.d.root_frame
        fid = self.reduced.getFrameId(root)
        f = self.reduced.frames[fid]
        if f.parentJoint != 0:
            raise InputError(self.src, "root_frame", "a frame fixed to the URDF root (no controlled joint "
                             "between them)", repr(root))
        T = np.linalg.inv(f.placement.homogeneous)
        self.top.pos = T[:3, 3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
        self.top.quat = quat

    def _add_sites_and_pads(self) -> None:
        body, T = self._frame_in_body(self.d.root_frame, "root_frame")
        self._site(body, T, self.d.root_frame, [0, 0, 1, 1])
        for side in SIDES:
            hand = self.d.hands[side]
            body, T = self._frame_in_body(hand.frame, f"hands.{side}.frame")
            self._site(body, T, hand.frame, [1, 0, 0, 1])
            n = np.asarray(hand.palm_normal, dtype=float)
            if np.count_nonzero(np.abs(n) > _TOL) != 1:
                raise InputError(self.src, f"hands.{side}.palm_normal", "an axis of the hand frame "
                                 "(the pad's half sizes are along the hand's axes)", repr(n.tolist()))
            half = np.asarray(hand.pad_half_size, dtype=float)
            centre = -float(np.abs(n) @ half) * n
            for geom in list(self.collision):
                if geom.name == hand.pad:
                    self.collision.remove(geom)
                    self.spec.delete(geom)
            for geom in list(self.visual):
                if geom.name in (hand.pad, hand.pad + "_visual"):
                    geom.name = hand.pad + "_visual"
            pad = body.add_geom()
            pad.name = hand.pad
            pad.type = mujoco.mjtGeom.mjGEOM_BOX
            pad.size = half
            pad.pos = T[:3, :3] @ centre + T[:3, 3]
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
            pad.quat = quat
            self._collision_geom(pad)
            pad.group = VISUAL_GROUP  # the pads are the hands' contact surfaces: shown
            pad.rgba = [0.2, 0.2, 0.2, 1.0]
            self.collision.append(pad)

    @staticmethod
    def _site(body, T: np.ndarray, name: str, rgba) -> None:
        site = body.add_site()
        site.name = name
        site.size = [0.01, 0.01, 0.01]
        site.rgba = rgba
        site.pos = T[:3, 3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
        site.quat = quat

    # actuators
    def _add_actuators(self) -> None:
        d = self.d
        inertia = joint_inertia(self.spec, d)
        effort = np.array([d.effort_limit.get(name, self.reduced.effortLimit[self.reduced.joints[k + 1].idx_v])
                           for k, name in enumerate(d.joint_names)])
        kp, kv = servo_gains(inertia, effort)
        for k, name in enumerate(d.joint_names):
            limited = bool(np.isfinite(effort[k]) and effort[k] > 0)
            position = self.spec.add_actuator()
            position.name = name
            position.target = name
            position.trntype = mujoco.mjtTrn.mjTRN_JOINT
            position.set_to_position(kp=float(kp[k]))
            position.ctrlrange = [d.lower[k], d.upper[k]]
            position.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            velocity = self.spec.add_actuator()
            velocity.name = name + "_vel"
            velocity.target = name
            velocity.trntype = mujoco.mjtTrn.mjTRN_JOINT
            velocity.set_to_velocity(kv=float(kv[k]))
            velocity.ctrlrange = [-d.velocity_limit[k], d.velocity_limit[k]]
            velocity.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            for actuator in (position, velocity):
                if limited:
                    actuator.forcerange = [-effort[k], effort[k]]
                    actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def joint_inertia(spec: mujoco.MjSpec, description: RobotDescription) -> np.ndarray:
    """:math:`M_{jj}` (kg m^2): the mass matrix's diagonal at the nominal pose, in the
    description's joint order (armature included)."""
    model = spec.copy().compile()
    data = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in description.joint_names]
    data.qpos[model.jnt_qposadr[ids]] = description.nominal
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    dof = model.jnt_dofadr[ids]
    return M[dof, dof].copy()


def servo_gains(inertia: np.ndarray, effort: np.ndarray, damping: float = DAMPING) -> tuple[np.ndarray, np.ndarray]:
    r"""Position and velocity gains (N m/rad, N m s/rad) of the joint servos (module
    docstring): :math:`k_p = \min(\tau_{max}/\theta_{sat}, M\omega_{max}^2)`,
    :math:`k_v = \max(0, 2\zeta\sqrt{k_p M} - b)`; without an effort limit (0 or inf),
    :math:`k_p = M\omega_{max}^2`."""
    inertia = np.asarray(inertia, dtype=float)
    effort = np.asarray(effort, dtype=float)
    bandwidth = inertia * MAX_BANDWIDTH**2
    by_effort = np.where(np.isfinite(effort) & (effort > 0), effort / SATURATION_ERROR, np.inf)
    kp = np.minimum(by_effort, bandwidth)
    kv = np.maximum(0.0, 2.0 * DAMPING_RATIO * np.sqrt(kp * inertia) - damping)
    return kp, kv


def frame_placement(description: RobotDescription, q: np.ndarray, frame: str) -> np.ndarray:
    """4x4 pose of URDF frame ``frame`` in ``root_frame`` at ``q`` (Pinocchio), for checks."""
    import pinocchio as pin

    model = description.build_model()
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    root = data.oMf[model.getFrameId(description.root_frame)]
    return (root.inverse() * data.oMf[model.getFrameId(frame)]).homogeneous


__all__ = ["robot_spec", "prepared_urdf", "package_folder", "mesh_path", "servo_gains", "joint_inertia",
           "frame_placement", "PACKAGE_RESOLVERS", "ARMATURE", "DAMPING", "MAX_BANDWIDTH", "SATURATION_ERROR"]

