"""Turn a robot maker's URDF into a qpdual robot model: reduce it, cover it with capsules.

Three steps, each a plain function (no MuJoCo here; numpy, ``xml.etree``, scipy's qhull
and, for checks, Pinocchio):

1. :func:`reduce_urdf` keeps the kinematic subtree the controller needs: the root frame,
   the controlled joints and the frames named in ``keep_links`` (hand frames), with every
   link on the way. Everything else hanging off a kept link through a fixed joint or a
   *locked* movable joint (held at ``fixed_values``, default 0) is *folded* into that
   link: its visuals (and mesh geometry, for the cover) move into the kept link's frame,
   its inertia is added to the kept link's (parallel-axis theorem). Subtrees under
   ``drop_links`` disappear altogether. A locked joint on the way to a kept frame becomes
   a ``fixed`` joint whose origin includes the joint's motion at its fixed value:

   .. math::  {}^{p}T_{c} = T_{\\text{origin}}\\; M(\\text{axis}, q_{\\text{fixed}}),

   :math:`M` a rotation about the axis (revolute) or a translation along it (prismatic).
   Kinematics of the kept frames are thereby exactly those of the full URDF with the other
   joints at their fixed values (``tests/robot/test_robot_descriptions.py``).

2. :func:`fit_capsules` covers a link's surface (the vertices and triangles of its meshes
   and primitive shapes, in the link frame) with one or a few capsules
   :math:`\\mathcal C = \\{x : \\operatorname{dist}(x, [a, b]) \\le r\\}` such that every
   vertex lies inside (hence every triangle: each piece of the surface lies in one convex
   capsule with all its corners). For one capsule with unit axis :math:`u` through a point
   :math:`c`, a vertex :math:`x_i` has axial coordinate :math:`t_i = u^\\top (x_i - c)` and
   radial distance :math:`\\rho_i = \\|x_i - c - t_i u\\|`. The radius is
   :math:`r = \\max_i \\rho_i` and the segment :math:`[c + t_a u, c + t_b u]` is trimmed as
   far as the caps still cover:

   .. math::  t_b = \\max_i \\big(t_i - \\sqrt{r^2 - \\rho_i^2}\\big),\\qquad
              t_a = \\min_i \\big(t_i + \\sqrt{r^2 - \\rho_i^2}\\big)

   (a vertex beyond :math:`t_b` is inside the end sphere iff
   :math:`(t_i - t_b)^2 + \\rho_i^2 \\le r^2`). If :math:`t_a > t_b` the shape is a blob
   and the capsule a sphere. The axis is the principal axis (PCA of the convex hull's
   vertices, each of the three tried, the smallest capsule volume kept) and :math:`c` the
   centre of the smallest circle enclosing the vertices projected on the plane normal to
   :math:`u` (Welzl), which minimises :math:`r` for that axis. Several capsules: the
   surface is cut by planes normal to the axis into :math:`k` slabs of equal length (the
   triangles crossing a plane are clipped, so each slab's piece is closed), each slab gets
   its own capsule, and the smallest :math:`k \\le` ``max_count`` whose bulge is at most
   ``max_bulge`` is taken.

   The *bulge* is how far the cover sticks out beyond the shape's convex hull:
   :math:`\\max_{p \\in \\partial \\mathcal C} \\max_f (n_f^\\top p + d_f)` over capsule surface
   samples :math:`p` and hull facets :math:`n_f^\\top x + d_f \\le 0` (the facet-plane
   distance, exact where the nearest hull point is inside a facet, a lower bound near
   hull edges).

3. :func:`write_reduced_urdf` writes the reduced URDF: visuals as they were (mesh URIs
   such as ``package://iCub/...`` unchanged, so the files stay small and the meshes come
   from the installed package), the collisions replaced by the fitted capsules, each
   spelled as a cylinder and a sphere on each end (``<name>_cyl``, ``<name>_sph0``,
   ``<name>_sph1``, the same radius, the spheres' centres exactly at the cylinder's ends):
   the form :meth:`qpdual.control.collision_cover.CollisionCover.from_urdf` reads back as
   that capsule, exact (bulge 0). A zero-length capsule is one sphere.

Meshes are read with numpy only: STL (binary and ASCII), Wavefront OBJ and COLLADA
(``.dae``: triangles, polylist and polygons, node transforms and ``<unit meter>``;
``<up_axis>`` ignored, as ROS tools do for URDF meshes). Errors name the file and the field
(:class:`qpdual.errors.InputError`).
"""

from __future__ import annotations

import functools
import math
import re
import struct
import sys
import sysconfig
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from qpdual.errors import InputError

#: Default largest bulge (m) before a link's cover is split into more capsules.
MAX_BULGE = 0.015
#: Default largest number of capsules per link.
MAX_CAPSULES = 4
#: Sides of the polygon standing in for a cylinder's or sphere's circles (circumscribed,
#: so the polygon's prism contains the round shape).
ROUND_SIDES = 32
#: Collision spheres at most this radius (m) are placeholders (Baxter's 1 mm dummies) and
#: are ignored by the cover.
PLACEHOLDER_RADIUS = 0.001


# -- small geometry helpers ----------------------------------------------------------
def fmt(x: float) -> str:
    """Shortest text that reads back as the same double (``"0"`` for zero, no ``-0``)."""
    x = float(x)
    if x == 0.0:
        return "0"
    return repr(x)


def vec(v: Iterable[float]) -> str:
    return " ".join(fmt(x) for x in v)


def matrix_from_rpy(rpy: Sequence[float] | np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw: :math:`R = R_z(y) R_y(p) R_x(r)`."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`matrix_from_rpy` (pitch in [-pi/2, pi/2], exact at gimbal lock)."""
    if abs(R[2, 0]) >= 1.0 - 1e-12:
        pitch = -math.copysign(math.pi / 2, R[2, 0])
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    else:
        pitch = math.asin(-R[2, 0])
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def transform(R: np.ndarray | None = None, t: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is ``direction`` (URDF cylinders lie along their z)."""
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _numbers(text: str | None, count: int, default: float, source: str, where: str) -> np.ndarray:
    if text is None:
        return np.full(count, default)
    try:
        values = np.array([float(x) for x in text.split()])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise InputError(source, where, f"{count} finite numbers", repr(text))
    return values


def origin_matrix(element: ElementTree.Element | None, source: str = "urdf",
                  where: str = "origin") -> np.ndarray:
    """The 4x4 transform of a URDF ``<origin xyz rpy>`` (identity when absent)."""
    if element is None:
        return np.eye(4)
    xyz = _numbers(element.get("xyz"), 3, 0.0, source, f"{where}.xyz")
    rpy = _numbers(element.get("rpy"), 3, 0.0, source, f"{where}.rpy")
    return transform(matrix_from_rpy(rpy), xyz)


def origin_element(T: np.ndarray, tag: str = "origin") -> ElementTree.Element:
    return ElementTree.Element(tag, {"xyz": vec(T[:3, 3]), "rpy": vec(rpy_from_matrix(T[:3, :3]))})


# -- meshes ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Surface:
    """Triangles: ``vertices`` (n, 3) m and ``faces`` (k, 3) vertex indices."""

    vertices: np.ndarray
    faces: np.ndarray

    @staticmethod
    def empty() -> "Surface":
        return Surface(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))

    def transformed(self, T: np.ndarray) -> "Surface":
        return Surface(self.vertices @ T[:3, :3].T + T[:3, 3], self.faces)

    @staticmethod
    def join(parts: Sequence["Surface"]) -> "Surface":
        vertices, faces, offset = [], [], 0
        for part in parts:
            vertices.append(part.vertices)
            faces.append(part.faces + offset)
            offset += len(part.vertices)
        if not vertices:
            return Surface.empty()
        return Surface(np.vstack(vertices), np.vstack(faces).astype(np.int64))


def load_mesh(path: str | Path) -> Surface:
    """The triangles of a mesh file (STL binary or ASCII, OBJ, COLLADA ``.dae``), in the
    file's units (COLLADA: metres via ``<unit meter>``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(str(path), "(file)", "a readable mesh file", str(error)) from None
    if suffix == ".stl":
        return _read_stl(data, str(path))
    if suffix == ".obj":
        return _read_obj(data.decode("utf-8", errors="replace"), str(path))
    if suffix == ".dae":
        return _read_dae(data, str(path))
    raise InputError(str(path), "(file)", "a mesh file .stl, .obj or .dae", repr(path.suffix))


def _read_stl(data: bytes, source: str) -> Surface:
    if len(data) >= 84:
        count = struct.unpack_from("<I", data, 80)[0]
        if len(data) == 84 + 50 * count:
            record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            triangles = np.frombuffer(data, dtype=record, count=count, offset=84)["v"]
            return _triangle_soup(triangles.astype(float))
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().startswith("solid"):
        raise InputError(source, "(file)", "a binary STL (84 + 50 n bytes) or an ASCII STL "
                         "('solid ...')", f"{len(data)} bytes")
    values = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    try:
        points = np.array(values, dtype=float).reshape(-1, 3, 3)
    except ValueError:
        raise InputError(source, "vertex", "three numbers per vertex, three vertices per "
                         "facet", f"{len(values)} vertices") from None
    return _triangle_soup(points)


def _triangle_soup(triangles: np.ndarray) -> Surface:
    """Deduplicate the corners of separate triangles (k, 3, 3)."""
    flat = triangles.reshape(-1, 3)
    vertices, inverse = np.unique(flat, axis=0, return_inverse=True)
    return Surface(vertices, inverse.reshape(-1, 3).astype(np.int64))


def _read_obj(text: str, source: str) -> Surface:
    vertices: list[list[float]] = []
    faces: list = []
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            try:
                vertices.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise InputError(source, f"line {number}", "v x y z", line) from None
        elif parts[0] == "f":
            try:
                ids = [int(p.split("/")[0]) for p in parts[1:]]
            except ValueError:
                raise InputError(source, f"line {number}", "f i j k ...", line) from None
            ids = [i - 1 if i > 0 else len(vertices) + i for i in ids]
            faces.extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
    return Surface(np.array(vertices, dtype=float).reshape(-1, 3),
                   np.array(faces, dtype=np.int64).reshape(-1, 3))


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _children(element: ElementTree.Element, name: str) -> list[ElementTree.Element]:
    return [c for c in element if _local(c.tag) == name]


def _child(element: ElementTree.Element, name: str) -> ElementTree.Element | None:
    found = _children(element, name)
    return found[0] if found else None


def _read_dae(data: bytes, source: str) -> Surface:
    """COLLADA 1.4/1.5: every ``<instance_geometry>`` of the scene's node tree, with the
    node transforms (matrix, translate, rotate, scale), the unit and the up axis."""
    return Surface.join([part.surface for part in _read_dae_parts(data, source, by_material=False)])


@dataclass(frozen=True)
class MeshPart:
    """One material's triangles of a mesh file: ``surface`` (m, the file's frame) and the
    material's diffuse colour ``rgba`` (``None``: no colour, e.g. a texture or no material)."""

    surface: Surface
    rgba: tuple[float, float, float, float] | None


def load_mesh_parts(path: str | Path) -> list[MeshPart]:
    """The triangles of a mesh file split by material, with each material's diffuse colour:
    COLLADA ``.dae`` (``<bind_material>`` -> ``<material>`` -> ``<effect>``'s ``diffuse``
    colour); an STL or OBJ file is one part without colour. The parts together are
    :func:`load_mesh`'s surface. Parts of the same colour are merged."""
    path = Path(path)
    if path.suffix.lower() != ".dae":
        return [MeshPart(load_mesh(path), None)]
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(str(path), "(file)", "a readable mesh file", str(error)) from None
    parts = _read_dae_parts(data, str(path))
    merged: dict[tuple[float, float, float, float] | None, list[Surface]] = {}
    for part in parts:
        if len(part.surface.faces):
            merged.setdefault(part.rgba, []).append(part.surface)
    return [MeshPart(Surface.join(surfaces), rgba) for rgba, surfaces in merged.items()]


def _dae_colour(material_id: str | None, ids: dict) -> tuple[float, float, float, float] | None:
    """The diffuse colour of COLLADA material ``material_id`` (its effect's
    ``profile_COMMON`` technique), or ``None``."""
    material = ids.get((material_id or "").lstrip("#"))
    if material is None or _local(material.tag) != "material":
        return None
    instance = _child(material, "instance_effect")
    effect = ids.get(instance.get("url", "").lstrip("#")) if instance is not None else None
    if effect is None:
        return None
    for element in effect.iter():
        if _local(element.tag) == "diffuse":
            colour = _child(element, "color")
            if colour is None:
                return None  # a texture
            values = [float(x) for x in (colour.text or "").split()]
            if len(values) == 3:
                values.append(1.0)
            if len(values) != 4 or not all(math.isfinite(v) for v in values):
                return None
            r, g, b, a = (min(1.0, max(0.0, v)) for v in values)
            return (r, g, b, a)
    return None


def _read_dae_parts(data: bytes, source: str, by_material: bool = True) -> list[MeshPart]:
    """:func:`_read_dae`, one part per primitive with its material's colour
    (``by_material=False``: one part per geometry instance, without colour)."""
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as error:
        raise InputError(source, "(file)", "well-formed COLLADA XML", str(error)) from None
    ids = {e.get("id"): e for e in root.iter() if e.get("id")}
    asset = _child(root, "asset")
    scale, up = 1.0, "Y_UP"
    if asset is not None:
        unit = _child(asset, "unit")
        meter = unit.get("meter") if unit is not None else None
        if meter:
            scale = float(meter)
        axis = _child(asset, "up_axis")
        if axis is not None and axis.text:
            up = axis.text.strip()
    # ``<up_axis>`` is ignored, as ROS tools (RViz, Gazebo) do for URDF meshes: the
    # coordinates are taken as the link frame's (Baxter's torso mesh says Y_UP but is z up)
    del up
    base = np.diag([scale, scale, scale, 1.0])

    cache: dict[str, list[tuple[str | None, Surface]]] = {}

    def geometry(url: str) -> list[tuple[str | None, Surface]]:
        if url not in cache:
            element = ids.get(url.lstrip("#"))
            if element is None:
                raise InputError(source, "instance_geometry.url", "the id of a <geometry>", repr(url))
            cache[url] = _dae_primitives(element, ids, source)
        return cache[url]

    def whole(url: str) -> Surface:
        primitives = geometry(url)
        if not primitives:
            return Surface.empty()
        return Surface(primitives[0][1].vertices, np.vstack([s.faces for _, s in primitives]))

    parts: list[MeshPart] = []

    def bindings(instance: ElementTree.Element) -> dict[str, str]:
        """``<instance_material symbol target>`` of an ``<instance_geometry>``."""
        out = {}
        for element in instance.iter():
            if _local(element.tag) == "instance_material" and element.get("symbol"):
                out[element.get("symbol", "")] = element.get("target", "")
        return out

    def visit(node: ElementTree.Element, T: np.ndarray, depth: int) -> None:
        if depth > 64:
            raise InputError(source, "node", "a node tree (no cycles)", "deeper than 64")
        for item in node:
            kind = _local(item.tag)
            values = [float(x) for x in (item.text or "").split()] if kind in (
                "matrix", "translate", "rotate", "scale") else []
            if kind == "matrix":
                T = T @ np.array(values).reshape(4, 4)
            elif kind == "translate":
                T = T @ transform(t=values)
            elif kind == "rotate":
                T = T @ transform(axis_angle(np.array(values[:3]), math.radians(values[3])))
            elif kind == "scale":
                T = T @ np.diag([*values, 1.0])
        for item in node:
            kind = _local(item.tag)
            if kind == "instance_geometry" and not by_material:
                parts.append(MeshPart(whole(item.get("url", "")).transformed(T), None))
            elif kind == "instance_geometry":
                bound = bindings(item)
                for symbol, surface in geometry(item.get("url", "")):
                    material = bound.get(symbol or "", symbol)
                    parts.append(MeshPart(surface.transformed(T), _dae_colour(material, ids)))
            elif kind == "node":
                visit(item, T, depth + 1)
            elif kind == "instance_node":
                target = ids.get(item.get("url", "").lstrip("#"))
                if target is not None:
                    visit(target, T, depth + 1)

    scene = _child(root, "scene")
    instance = _child(scene, "instance_visual_scene") if scene is not None else None
    visual = ids.get(instance.get("url", "").lstrip("#")) if instance is not None else None
    if visual is None:  # no scene: all geometries, untransformed
        for element in root.iter():
            if _local(element.tag) == "geometry" and not by_material:
                parts.append(MeshPart(_dae_geometry(element, ids, source).transformed(base), None))
            elif _local(element.tag) == "geometry":
                parts.extend(MeshPart(surface.transformed(base), _dae_colour(symbol, ids))
                             for symbol, surface in _dae_primitives(element, ids, source))
    else:
        visit(visual, base, 0)
    return parts


def _dae_geometry(element: ElementTree.Element, ids: dict, source: str) -> Surface:
    """All the triangles of COLLADA ``<geometry>`` ``element`` (its vertices once)."""
    primitives = _dae_primitives(element, ids, source)
    if not primitives:
        return Surface.empty()
    return Surface(primitives[0][1].vertices, np.vstack([s.faces for _, s in primitives]))


def _dae_primitives(element: ElementTree.Element, ids: dict,
                    source: str) -> list[tuple[str | None, Surface]]:
    """The primitives (triangles, polylist, polygons, trifans, tristrips) of COLLADA
    ``<geometry>`` ``element``: (material symbol, triangles) each."""
    mesh = _child(element, "mesh")
    if mesh is None:
        return []
    name = element.get("id", "?")
    vertices_element = _child(mesh, "vertices")
    position_source = None
    if vertices_element is not None:
        for put in _children(vertices_element, "input"):
            if put.get("semantic") == "POSITION":
                position_source = ids.get(put.get("source", "").lstrip("#"))
    if position_source is None:
        raise InputError(source, f"geometry {name}: vertices", "a POSITION input")
    array = _child(position_source, "float_array")
    accessor = None
    common = _child(position_source, "technique_common")
    if common is not None:
        accessor = _child(common, "accessor")
    stride = int(accessor.get("stride", "3")) if accessor is not None else 3
    values = np.array((array.text or "").split(), dtype=float) if array is not None else np.zeros(0)
    points = values.reshape(-1, stride)[:, :3]
    out: list[tuple[str | None, Surface]] = []
    for primitive in mesh:
        kind = _local(primitive.tag)
        if kind not in ("triangles", "polylist", "polygons", "trifans", "tristrips"):
            continue
        faces: list = []
        inputs = _children(primitive, "input")
        offsets = [int(i.get("offset", "0")) for i in inputs]
        width = max(offsets) + 1 if offsets else 1
        vertex_offset = next((int(i.get("offset", "0")) for i in inputs
                              if i.get("semantic") == "VERTEX"), 0)
        lists = _children(primitive, "p")
        if kind == "polylist":
            vcount = _child(primitive, "vcount")
            if vcount is None:
                raise InputError(source, "polylist", "a <vcount> element", "none")
            counts = [int(x) for x in (vcount.text or "").split()]
            indices = np.array((lists[0].text or "").split(), dtype=np.int64).reshape(-1, width)[:, vertex_offset]
            at = 0
            for n in counts:
                poly = indices[at:at + n]
                faces.extend([poly[0], poly[k], poly[k + 1]] for k in range(1, n - 1))
                at += n
        else:
            for p in lists:
                indices = np.array((p.text or "").split(), dtype=np.int64).reshape(-1, width)[:, vertex_offset]
                if kind == "triangles":
                    faces.extend(indices.reshape(-1, 3).tolist())
                elif kind == "tristrips":
                    faces.extend([indices[k], indices[k + 1], indices[k + 2]] for k in range(len(indices) - 2))
                else:  # polygons, trifans: a fan
                    faces.extend([indices[0], indices[k], indices[k + 1]] for k in range(1, len(indices) - 1))
        faces_array = np.array(faces, dtype=np.int64).reshape(-1, 3)
        if len(faces_array) and (faces_array.max() >= len(points) or faces_array.min() < 0):
            raise InputError(source, f"geometry {name}: p", f"vertex indices < {len(points)}",
                             str(int(faces_array.max())))
        out.append((primitive.get("material"), Surface(points, faces_array)))
    return out


def box_surface(size: Sequence[float] | np.ndarray) -> Surface:
    h = np.asarray(size, dtype=float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Surface(corners, faces)


def cylinder_surface(radius: float, length: float, sides: int = ROUND_SIDES) -> Surface:
    """A prism on a regular polygon circumscribing the circle (contains the cylinder)."""
    rho = radius / math.cos(math.pi / sides)
    angles = 2 * math.pi * np.arange(sides) / sides
    ring = np.column_stack([rho * np.cos(angles), rho * np.sin(angles)])
    vertices = np.vstack([np.column_stack([ring, np.full(sides, -length / 2)]),
                          np.column_stack([ring, np.full(sides, length / 2)]),
                          [[0, 0, -length / 2], [0, 0, length / 2]]])
    faces = []
    for k in range(sides):
        n = (k + 1) % sides
        faces += [[k, n, sides + n], [k, sides + n, sides + k],
                  [2 * sides, n, k], [2 * sides + 1, sides + k, sides + n]]
    return Surface(vertices, np.array(faces, dtype=np.int64))


def sphere_surface(radius: float, sides: int = ROUND_SIDES) -> Surface:
    """A polyhedron containing the sphere: the prism of :func:`cylinder_surface` of the
    sphere's radius and diameter (coarse but conservative)."""
    return cylinder_surface(radius, 2.0 * radius, sides)


# -- packages ----------------------------------------------------------------------------
def _icub_models_root() -> Path | None:
    try:
        import icub_models
    except ImportError:
        return None
    # get_models_path() is <prefix>/share/iCub/robots; package://iCub/<rest> is under share/iCub
    return Path(icub_models.get_models_path()).parent


def _share_folder(name: str) -> Callable[[], Path | None]:
    def find() -> Path | None:
        roots = [Path(sys.prefix) / "share", Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"]
        for root in roots:
            if (root / name).is_dir():
                return root / name
        return None

    return find


#: Registry packages a URDF's ``package://<name>/`` may name, and how to find their folder.
PACKAGE_RESOLVERS: dict[str, Callable[[], Path | None]] = {
    "iCub": _icub_models_root,
    "example-robot-data": _share_folder("example-robot-data"),
}


@functools.lru_cache(maxsize=None)
def _registry_folder(name: str) -> Path | None:
    resolver = PACKAGE_RESOLVERS.get(name, _share_folder(name))
    return resolver()


def package_folder(name: str, package_dirs: Sequence[Path] = ()) -> Path | None:
    """The folder of package ``name`` (``package://<name>/...``): ``<dir>/<name>`` for a
    ``package_dirs`` entry that has it, else the registry package (:data:`PACKAGE_RESOLVERS`,
    then ``<prefix>/share/<name>``); ``None`` when not found."""
    for folder in package_dirs:
        if (Path(folder) / name).is_dir():
            return Path(folder) / name
    return _registry_folder(name)


def mesh_path(uri: str, urdf: Path, package_dirs: Sequence[Path] = ()) -> Path:
    """Absolute path of a URDF mesh ``filename`` (``package://``, ``file://`` or relative to
    ``urdf``'s folder); the file may not exist (callers decide). An unknown package is an
    ``InputError``."""
    if uri.startswith("package://"):
        name, _, rest = uri[len("package://"):].partition("/")
        folder = package_folder(name, package_dirs)
        if folder is None:
            raise InputError(str(urdf), "mesh filename", f"a package qpdual can find ({sorted(PACKAGE_RESOLVERS)} "
                             "or a description package_dirs entry)", repr(uri))
        return folder / rest
    if uri.startswith("file://"):
        uri = uri[len("file://"):]
    path = Path(uri)
    return path if path.is_absolute() else (urdf.parent / path).resolve()


# -- the URDF tree and its reduction --------------------------------------------------
def resolve_uri(uri: str, package_dirs: Sequence[Path], base: Path, source: str = "urdf",
                where: str = "mesh.filename") -> Path:
    """A mesh URI as an existing file (:func:`mesh_path`: ``package://<pkg>/<rest>`` under
    ``<dir>/<pkg>`` of the first of ``package_dirs`` holding it, else the registry package;
    ``file://`` or a path relative to ``base``); a missing file is an ``InputError``."""
    try:
        path = mesh_path(uri, base / "model.urdf", package_dirs)
    except InputError:
        path = None
    if path is None or not path.is_file():
        raise InputError(source, where, "an existing mesh file (package:// under one of "
                         f"{[str(p) for p in package_dirs]} or a registry package)", repr(uri))
    return path


@dataclass
class _Joint:
    element: ElementTree.Element
    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class Part:
    """A piece of a kept link's geometry: a ``<visual>``/``<collision>`` ``element`` of the
    original link ``source_link``, placed in the kept link's frame by ``placement``
    (the element's own ``<origin>`` included)."""

    element: ElementTree.Element
    source_link: str
    placement: np.ndarray


@dataclass
class Reduction:
    """The result of :func:`reduce_urdf`: the kept ``links`` and ``joints`` (original
    elements; ``locked`` maps a kept locked joint to its fixed value), per kept link the
    original links folded into it, their ``visuals`` and ``collisions`` (:class:`Part`) and
    the folded ``inertial`` (mass, com, inertia at the com, link frame)."""

    name: str
    source: Path
    root_link: str
    links: list[str]
    joints: list[_Joint]
    locked: dict[str, float]
    folded: dict[str, list[str]]
    visuals: dict[str, list[Part]]
    collisions: dict[str, list[Part]]
    inertial: dict[str, tuple[float, np.ndarray, np.ndarray] | None]
    link_elements: dict[str, ElementTree.Element] = field(repr=False, default_factory=dict)


def _parse_tree(urdf: Path) -> tuple[ElementTree.Element, dict[str, ElementTree.Element], list[_Joint]]:
    source = str(urdf)
    try:
        root = ElementTree.parse(urdf).getroot()
    except (OSError, ElementTree.ParseError) as error:
        raise InputError(source, "(file)", "a readable URDF (XML)", str(error)) from None
    if root.tag != "robot":
        raise InputError(source, "(root element)", "<robot>", f"<{root.tag}>")
    links = {}
    for element in root.findall("link"):
        name = element.get("name")
        if not name:
            raise InputError(source, "link.name", "a name on every <link>")
        links[name] = element
    joints = []
    for element in root.findall("joint"):
        name = element.get("name") or ""
        where = f"joint {name!r}"
        parent, child = element.find("parent"), element.find("child")
        if not name or parent is None or child is None:
            raise InputError(source, where, "a name, a <parent link> and a <child link>")
        kind = element.get("type", "")
        if kind not in ("fixed", "revolute", "continuous", "prismatic"):
            raise InputError(source, f"{where}.type", "fixed, revolute, continuous or "
                             "prismatic", repr(kind))
        axis_element = element.find("axis")
        axis = _numbers(axis_element.get("xyz") if axis_element is not None else None, 3, 0.0,
                        source, f"{where}.axis.xyz")
        if axis_element is None:
            axis = np.array([1.0, 0.0, 0.0])
        joints.append(_Joint(element, name, kind, parent.get("link", ""), child.get("link", ""),
                             origin_matrix(element.find("origin"), source, f"{where}.origin"), axis))
    return root, links, joints


def _motion(joint: _Joint, value: float) -> np.ndarray:
    if joint.kind in ("revolute", "continuous"):
        return transform(axis_angle(joint.axis, value))
    if joint.kind == "prismatic":
        return transform(t=joint.axis / np.linalg.norm(joint.axis) * value)
    return np.eye(4)


def reduce_urdf(urdf: str | Path, joints: Sequence[str], *, root_link: str | None = None,
                keep_links: Sequence[str] = (), drop_links: Sequence[str] = (),
                fixed_values: Mapping[str, float] | None = None) -> Reduction:
    """Reduce ``urdf`` to the subtree of ``joints`` and ``keep_links`` (module docstring).

    ``root_link`` defaults to the URDF's root; ``fixed_values`` (rad or m) holds locked
    joints (not in ``joints``) away from 0; ``drop_links`` name subtrees to leave out
    entirely (their geometry and inertia are lost). Raises ``InputError`` naming the file
    and the joint or link at fault.
    """
    urdf = Path(urdf)
    source = str(urdf)
    root, link_elements, all_joints = _parse_tree(urdf)
    fixed_values = dict(fixed_values or {})
    by_child = {j.child: j for j in all_joints}
    by_name = {j.name: j for j in all_joints}
    children: dict[str, list[_Joint]] = {}
    for j in all_joints:
        if j.parent not in link_elements or j.child not in link_elements:
            raise InputError(source, f"joint {j.name!r}", "parent and child links that exist",
                             f"{j.parent!r} -> {j.child!r}")
        children.setdefault(j.parent, []).append(j)
    roots = [name for name in link_elements if name not in by_child]
    if len(roots) != 1:
        raise InputError(source, "(tree)", "one root link", repr(roots))
    root_link = root_link or roots[0]
    if root_link not in link_elements:
        raise InputError(source, "root_link", "a link of the URDF", repr(root_link))
    for name in joints:
        if name not in by_name:
            raise InputError(source, "joints", "joints of the URDF", f"no joint {name!r}")
        if by_name[name].kind == "fixed":
            raise InputError(source, "joints", "movable joints", f"{name!r} is fixed")
    for name in fixed_values:
        if name not in by_name:
            raise InputError(source, f"fixed_values.{name}", "a joint of the URDF")
        if name in joints:
            raise InputError(source, f"fixed_values.{name}", "a joint not in 'joints'")
    for name in (*keep_links, *drop_links):
        if name not in link_elements:
            raise InputError(source, "keep_links/drop_links", "links of the URDF", repr(name))

    def path_to_root(link: str) -> list[str]:
        out = [link]
        while link != root_link:
            if link not in by_child:
                raise InputError(source, "root_link", f"an ancestor of {out[0]!r}",
                                 repr(root_link))
            link = by_child[link].parent
            out.append(link)
        return out

    kept: set[str] = {root_link}
    for target in [by_name[j].child for j in joints] + list(keep_links):
        kept.update(path_to_root(target))
    dropped = set(drop_links)
    if dropped & kept:
        raise InputError(source, "drop_links", "links not needed by the kept joints",
                         repr(sorted(dropped & kept)[0]))

    reduction = Reduction(name=root.get("name", "robot"), source=urdf, root_link=root_link,
                          links=[n for n in link_elements if n in kept], joints=[], locked={},
                          folded={n: [n] for n in kept}, visuals={n: [] for n in kept},
                          collisions={n: [] for n in kept}, inertial={}, link_elements=link_elements)
    masses: dict[str, list[tuple[float, np.ndarray, np.ndarray]]] = {n: [] for n in kept}

    def absorb(owner: str, link: str, T: np.ndarray) -> None:
        element = link_elements[link]
        for tag, store in (("visual", reduction.visuals), ("collision", reduction.collisions)):
            for part in element.findall(tag):
                store[owner].append(Part(part, link, T @ origin_matrix(
                    part.find("origin"), source, f"link {link!r}.{tag}.origin")))
        inertial = element.find("inertial")
        if inertial is not None:
            masses[owner].append(_inertial(inertial, T, source, link))

    def fold(owner: str, link: str, T: np.ndarray) -> None:
        absorb(owner, link, T)
        for j in children.get(link, []):
            if j.child in dropped:
                continue
            if j.child in kept:
                raise InputError(source, f"joint {j.name!r}", "a tree whose kept links hang "
                                 "from kept links", repr(j.child))
            reduction.folded[owner].append(j.child)
            fold(owner, j.child, T @ j.origin @ _motion(j, fixed_values.get(j.name, 0.0)))

    for link in reduction.links:
        absorb(link, link, np.eye(4))
        for j in children.get(link, []):
            if j.child in dropped:
                continue
            if j.child in kept:
                reduction.joints.append(j)
                if j.kind != "fixed" and j.name not in joints:
                    reduction.locked[j.name] = fixed_values.get(j.name, 0.0)
            else:
                reduction.folded[link].append(j.child)
                fold(link, j.child, j.origin @ _motion(j, fixed_values.get(j.name, 0.0)))
    reduction.joints.sort(key=lambda j: all_joints.index(j))
    for link in reduction.links:
        reduction.inertial[link] = _combine(masses[link])
    return reduction


def _inertial(element: ElementTree.Element, T: np.ndarray, source: str,
              link: str) -> tuple[float, np.ndarray, np.ndarray]:
    where = f"link {link!r}.inertial"
    mass_element, inertia_element = element.find("mass"), element.find("inertia")
    try:
        mass = float(mass_element.get("value", "")) if mass_element is not None else 0.0
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        v = {k: float(inertia_element.get(k, "0")) if inertia_element is not None else 0.0 for k in keys}
    except (TypeError, ValueError):
        raise InputError(source, where, "numbers in <mass value> and <inertia>") from None
    inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                        [v["ixz"], v["iyz"], v["izz"]]])
    M = T @ origin_matrix(element.find("origin"), source, f"{where}.origin")
    R = M[:3, :3]
    return mass, M[:3, 3].copy(), R @ inertia @ R.T


def _combine(items: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Sum rigid inertias (parallel-axis theorem): :math:`m = \\sum m_i`,
    :math:`c = \\sum m_i c_i / m`, :math:`I = \\sum I_i + m_i (\\|d_i\\|^2 E - d_i d_i^\\top)`,
    :math:`d_i = c_i - c`."""
    items = [it for it in items if it[0] > 0]
    if not items:
        return None
    if len(items) == 1:
        return items[0]
    mass = float(sum(m for m, _, _ in items))
    com: np.ndarray = sum((m * c for m, c, _ in items), np.zeros(3)) / mass
    inertia = np.zeros((3, 3))
    for m, c, inertia_c in items:
        d = c - com
        inertia += inertia_c + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


def part_surface(part: Part, package_dirs: Sequence[Path], base: Path, source: str) -> Surface | None:
    """A visual or collision part as triangles in its kept link's frame (``None`` for a
    placeholder sphere or a part without geometry)."""
    geometry = part.element.find("geometry")
    if geometry is None or len(geometry) == 0:
        return None
    shape = geometry[0]
    where = f"link {part.source_link!r}.{part.element.tag}.geometry.{shape.tag}"
    if shape.tag == "mesh":
        path = resolve_uri(shape.get("filename", ""), package_dirs, base, source, f"{where}.filename")
        scale = _numbers(shape.get("scale"), 3, 1.0, source, f"{where}.scale")
        surface = load_mesh(path)
        surface = Surface(surface.vertices * scale, surface.faces)
    elif shape.tag == "box":
        surface = box_surface(_numbers(shape.get("size"), 3, 0.0, source, f"{where}.size"))
    elif shape.tag == "cylinder":
        radius = _numbers(shape.get("radius"), 1, 0.0, source, f"{where}.radius")[0]
        length = _numbers(shape.get("length"), 1, 0.0, source, f"{where}.length")[0]
        surface = cylinder_surface(radius, length)
    elif shape.tag == "sphere":
        radius = _numbers(shape.get("radius"), 1, 0.0, source, f"{where}.radius")[0]
        if radius <= PLACEHOLDER_RADIUS:
            return None
        surface = sphere_surface(radius)
    else:
        raise InputError(source, where, "mesh, box, cylinder or sphere", shape.tag)
    return surface.transformed(part.placement)


def link_surface(reduction: Reduction, link: str, package_dirs: Sequence[Path], *,
                 use: Sequence[str] = ("visual", "collision")) -> Surface:
    """Everything ``link`` (a kept link) carries, folded links included, as triangles in
    its frame: the parts of the kinds in ``use``."""
    parts, seen = [], set()
    for kind in use:
        store = reduction.visuals if kind == "visual" else reduction.collisions
        for part in store[link]:
            geometry = part.element.find("geometry")
            key = (ElementTree.tostring(geometry if geometry is not None else part.element),
                   part.placement.round(12).tobytes())
            if key in seen:  # the same mesh as visual and as collision
                continue
            seen.add(key)
            surface = part_surface(part, package_dirs, reduction.source.parent, str(reduction.source))
            if surface is not None:
                parts.append(surface)
    return Surface.join(parts)


# -- capsule fitting --------------------------------------------------------------------
@dataclass(frozen=True)
class FittedCapsule:
    """A capsule ``[a, b]`` with ``radius`` (m, link frame) covering ``vertices`` points;
    ``bulge`` (m): how far it sticks out beyond their convex hull (module docstring)."""

    a: np.ndarray
    b: np.ndarray
    radius: float
    bulge: float
    vertices: int

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.b - self.a))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of ``points`` (n, 3) to the segment (inside iff ``<= radius``)."""
        return _segment_distance(np.asarray(points, dtype=float), self.a, self.b)


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    length2 = float(d @ d)
    if length2 == 0.0:
        return np.linalg.norm(points - a, axis=1)
    s = np.clip((points - a) @ d / length2, 0.0, 1.0)
    return np.linalg.norm(points - a - s[:, None] * d, axis=1)


def _min_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Smallest circle enclosing 2-D ``points``: Welzl's move-to-front on the vertices of
    their convex hull (a fixed shuffle, so the result is deterministic); the radius is
    then the exact largest distance of any point to the centre."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        support = points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        support = points
    order = np.random.default_rng(0).permutation(len(support))
    pts = [(float(x), float(y)) for x, y in support[order]]

    def circle2(p, q):
        cx, cy = (p[0] + q[0]) / 2, (p[1] + q[1]) / 2
        return cx, cy, math.hypot(p[0] - cx, p[1] - cy)

    def circle3(p, q, r):
        (ax, ay), (bx, by), (cx, cy) = p, q, r
        d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        if abs(d) < 1e-18:
            return max((circle2(p, q), circle2(p, r), circle2(q, r)), key=lambda x: x[2])
        a2, b2, c2 = ax * ax + ay * ay, bx * bx + by * by, cx * cx + cy * cy
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
        return ux, uy, math.hypot(ax - ux, ay - uy)

    def inside(c, p):
        return math.hypot(p[0] - c[0], p[1] - c[1]) <= c[2] * (1 + 1e-12) + 1e-15

    c = (pts[0][0], pts[0][1], 0.0)
    for i in range(1, len(pts)):
        if inside(c, pts[i]):
            continue
        c = (pts[i][0], pts[i][1], 0.0)
        for j in range(i):
            if inside(c, pts[j]):
                continue
            c = circle2(pts[i], pts[j])
            for k in range(j):
                if not inside(c, pts[k]):
                    c = circle3(pts[i], pts[j], pts[k])
    centre = np.array([c[0], c[1]])
    return centre, float(np.max(np.linalg.norm(points - centre, axis=1)))


def _hull(points: np.ndarray):
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(points)
    except (QhullError, ValueError):
        return None  # flat or degenerate: no volume


def _capsule_on_axis(points: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The capsule of ``points`` along direction ``u`` (module docstring, step 2)."""
    helper = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    planar = np.column_stack([points @ e1, points @ e2])
    centre2, radius = _min_circle(planar)
    c = centre2[0] * e1 + centre2[1] * e2
    t = (points - c) @ u
    rho = np.linalg.norm(points - c - np.outer(t, u), axis=1)
    radius = float(max(radius, rho.max(), 1e-6))
    slack = np.sqrt(np.maximum(radius * radius - rho * rho, 0.0))
    t_b, t_a = float(np.max(t - slack)), float(np.min(t + slack))
    if t_a > t_b:  # a blob: a sphere on the axis
        mid = c + 0.5 * (t_a + t_b) * u
        return mid, mid.copy(), float(np.max(np.linalg.norm(points - mid, axis=1)))
    return c + t_a * u, c + t_b * u, radius


def _capsule_samples(a: np.ndarray, b: np.ndarray, radius: float, n: int = 16) -> np.ndarray:
    """Points on the capsule's surface (rings along the segment, two hemispheres)."""
    d = b - a
    length = float(np.linalg.norm(d))
    u = d / length if length > 0 else np.array([0.0, 0.0, 1.0])
    R = rotation_z_to(u)
    phi = 2 * math.pi * np.arange(n) / n
    ring = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    out = [a + (ring * radius) @ R.T + s * d for s in np.linspace(0, 1, 5)]
    for theta in np.linspace(0, math.pi / 2, 5)[1:]:
        cap = np.column_stack([np.cos(phi) * math.cos(theta), np.sin(phi) * math.cos(theta),
                               np.full(n, math.sin(theta))]) * radius
        out.append(b + cap @ R.T)
        out.append(a + (cap * [1, 1, -1]) @ R.T)
    return np.vstack(out)


def _bulge(a: np.ndarray, b: np.ndarray, radius: float, hull) -> float:
    if hull is None:
        return float(radius)
    samples = _capsule_samples(a, b, radius)
    eq = hull.equations  # n . x + d <= 0 inside, |n| = 1
    return float(max(0.0, np.max(np.max(samples @ eq[:, :3].T + eq[:, 3], axis=1))))


def fit_capsule(points: np.ndarray, shape_hull=None) -> FittedCapsule:
    """One capsule containing every point of ``points`` (n, 3) (module docstring); its
    bulge is measured against ``shape_hull`` (a scipy ``ConvexHull``; default the points'
    own hull: pass the whole shape's when ``points`` are one piece of it)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        raise ValueError("fit_capsule: no points")
    hull = _hull(points)
    support = points[hull.vertices] if hull is not None else points
    centred = support - support.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False) if len(support) > 1 else (None, None, np.eye(3))
    axes = [vt[k] for k in range(min(3, len(vt)))] or [np.array([0.0, 0, 1])]
    best = None
    for u in axes:
        u = u / np.linalg.norm(u)
        u = u if u[np.argmax(np.abs(u))] > 0 else -u  # a sign convention: deterministic
        a, b, r = _capsule_on_axis(support, u)
        volume = math.pi * r * r * float(np.linalg.norm(b - a)) + 4.0 / 3.0 * math.pi * r ** 3
        if best is None or volume < best[0] - 1e-15:
            best = (volume, a, b, r)
    assert best is not None  # axes is never empty
    _, a, b, r = best
    # every point inside (the support is the hull's vertices: the rest is inside the hull)
    r = float(max(r, np.max(_segment_distance(points, a, b))))
    return FittedCapsule(a, b, r, _bulge(a, b, r, shape_hull if shape_hull is not None else hull),
                         len(points))


def fit_capsules(surface: Surface, *, max_bulge: float = MAX_BULGE,
                 max_count: int = MAX_CAPSULES) -> tuple[FittedCapsule, ...]:
    """The fewest capsules (at most ``max_count``) covering ``surface`` whose largest bulge
    is at most ``max_bulge`` (m), else the split with the smallest bulge (module
    docstring). Splits: grids of :math:`k_1 \\times k_2 \\times k_3` cells of equal size
    along the principal directions of the hull's vertices (the triangles clipped to each
    cell, so that each cell's piece of the surface is closed under its own capsule),
    fewest cells first."""
    if len(surface.vertices) == 0:
        return ()
    if not max_bulge > 0 or max_count < 1:
        raise ValueError(f"fit_capsules: expected max_bulge > 0 and max_count >= 1, got "
                         f"{max_bulge}, {max_count}")
    one = fit_capsule(surface.vertices)
    if one.bulge <= max_bulge or max_count == 1 or len(surface.faces) == 0:
        return (one,)
    hull = _hull(surface.vertices)
    support = surface.vertices[hull.vertices] if hull is not None else surface.vertices
    _, _, vt = np.linalg.svd(support - support.mean(axis=0), full_matrices=False)
    directions = [v if v[np.argmax(np.abs(v))] > 0 else -v for v in vt]
    soup = surface.vertices[surface.faces]  # (n, 3, 3)
    best: tuple[FittedCapsule, ...] = (one,)

    def worst(caps: tuple[FittedCapsule, ...]) -> float:
        return max(c.bulge for c in caps)

    for cells in range(2, max_count + 1):
        found = None
        grids = [(k1, k2, cells // (k1 * k2)) for k1 in range(cells, 0, -1)
                 for k2 in range(cells, 0, -1) if cells % (k1 * k2) == 0]
        for grid in grids:
            pieces = [soup]
            for u, k in zip(directions, grid):
                if k == 1:
                    continue
                split = []
                for piece in pieces:
                    t = piece.reshape(-1, 3) @ u
                    cuts = np.linspace(float(t.min()), float(t.max()), k + 1)
                    for i in range(k):
                        split.append(_clip(_clip(piece, u, cuts[i], 1.0), u, cuts[i + 1], -1.0))
                pieces = split
            # a soup repeats each vertex in every triangle around it: fit the distinct
            # points (the same hull and capsule, several times less for qhull)
            caps = tuple(fit_capsule(_distinct(p.reshape(-1, 3)), hull)
                         for p in pieces if len(p))
            if found is None or worst(caps) < worst(found):
                found = caps
        assert found is not None  # grids always holds (1, 1, cells)
        if worst(found) < worst(best):
            best = found
        if worst(found) <= max_bulge:
            return found
    return best


def _distinct(points: np.ndarray) -> np.ndarray:
    """The distinct rows of ``points`` (n, 3) in lexicographic order (``np.unique(points,
    axis=0)``, by a numeric lexsort rather than its much slower sort of row bytes)."""
    ordered = points[np.lexsort((points[:, 2], points[:, 1], points[:, 0]))]
    keep = np.ones(len(ordered), dtype=bool)
    keep[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    return ordered[keep]


def _clip(triangles: np.ndarray, u: np.ndarray, plane: float, sign: float) -> np.ndarray:
    """The part of a triangle soup (n, 3, 3) where :math:`s (u^\\top x - c) \\ge 0`, as a
    triangle soup (Sutherland-Hodgman on one plane, vectorised: a triangle with one corner
    inside becomes one triangle, with two a quad, i.e. two triangles)."""
    if len(triangles) == 0:
        return triangles
    d = sign * (triangles @ u - plane)  # (n, 3)
    inside = d >= 0
    count = inside.sum(axis=1)
    out = [triangles[count == 3]]
    for case in (1, 2):
        mask = count == case
        if not np.any(mask):
            continue
        tri, dist, ins = triangles[mask], d[mask], inside[mask]
        odd = np.argmax(ins if case == 1 else ~ins, axis=1)  # the lone inside/outside corner
        order = (odd[:, None] + np.arange(3)) % 3
        rows = np.arange(len(tri))[:, None]
        tri, dist = tri[rows, order], dist[rows, order]
        p0, p1, p2 = tri[:, 0], tri[:, 1], tri[:, 2]
        e1 = p0 + (dist[:, 0] / (dist[:, 0] - dist[:, 1]))[:, None] * (p1 - p0)
        e2 = p0 + (dist[:, 0] / (dist[:, 0] - dist[:, 2]))[:, None] * (p2 - p0)
        if case == 1:
            out.append(np.stack([p0, e1, e2], axis=1))
        else:
            out.append(np.stack([e1, p1, p2], axis=1))
            out.append(np.stack([e1, p2, e2], axis=1))
    return np.concatenate(out, axis=0)


def cover_links(reduction: Reduction, package_dirs: Sequence[Path], *,
                links: Sequence[str] | None = None, max_bulge: float = MAX_BULGE,
                max_count: int | Mapping[str, int] = MAX_CAPSULES,
                use: Sequence[str] = ("visual", "collision")) -> dict[str, tuple[FittedCapsule, ...]]:
    """Fitted capsules of every kept link with geometry (or of ``links``); ``max_count`` a
    number or a per-link mapping (default :data:`MAX_CAPSULES`)."""
    out = {}
    for link in links if links is not None else reduction.links:
        count = max_count.get(link, MAX_CAPSULES) if isinstance(max_count, Mapping) else max_count
        surface = link_surface(reduction, link, package_dirs, use=use)
        if len(surface.vertices):
            out[link] = fit_capsules(surface, max_bulge=max_bulge, max_count=count)
    return out


# -- writing --------------------------------------------------------------------------
def _capsule_elements(name: str, capsule: FittedCapsule) -> list[ElementTree.Element]:
    def collision(label: str, T: np.ndarray, tag: str, attrs: dict) -> ElementTree.Element:
        element = ElementTree.Element("collision", {"name": label})
        element.append(origin_element(T))
        geometry = ElementTree.SubElement(element, "geometry")
        ElementTree.SubElement(geometry, tag, attrs)
        return element

    r = fmt(capsule.radius)
    length = capsule.length
    if length < 1e-9:
        return [collision(f"{name}_sph0", transform(t=capsule.a), "sphere", {"radius": r})]
    mid = (capsule.a + capsule.b) / 2
    R = rotation_z_to(capsule.b - capsule.a)
    # the spheres at the cylinder's ends as Pinocchio reconstructs them (t -/+ R_z L/2)
    rpy = rpy_from_matrix(R)
    R_read = matrix_from_rpy(rpy)
    a = mid - R_read[:, 2] * length / 2
    b = mid + R_read[:, 2] * length / 2
    return [collision(f"{name}_cyl", transform(R, mid), "cylinder", {"radius": r, "length": fmt(length)}),
            collision(f"{name}_sph0", transform(t=a), "sphere", {"radius": r}),
            collision(f"{name}_sph1", transform(t=b), "sphere", {"radius": r})]


def reduced_urdf_text(reduction: Reduction, capsules: Mapping[str, Sequence[FittedCapsule]], *,
                      name: str | None = None, comment: str | None = None) -> str:
    """The reduced URDF as text (deterministic: the same inputs give the same bytes)."""
    robot = ElementTree.Element("robot", {"name": name or reduction.name})
    for link in reduction.links:
        element = ElementTree.SubElement(robot, "link", {"name": link})
        inertial = reduction.inertial.get(link)
        if inertial is not None:
            mass, com, inertia = inertial
            node = ElementTree.SubElement(element, "inertial")
            node.append(origin_element(transform(t=com)))
            ElementTree.SubElement(node, "mass", {"value": fmt(mass)})
            ElementTree.SubElement(node, "inertia", {
                "ixx": fmt(inertia[0, 0]), "ixy": fmt(inertia[0, 1]), "ixz": fmt(inertia[0, 2]),
                "iyy": fmt(inertia[1, 1]), "iyz": fmt(inertia[1, 2]), "izz": fmt(inertia[2, 2])})
        for k, part in enumerate(reduction.visuals[link]):
            geometry = part.element.find("geometry")
            if geometry is None:
                continue
            label = part.element.get("name") or (part.source_link if part.source_link != link
                                                 else f"{link}_visual{k}")
            visual = ElementTree.SubElement(element, "visual", {"name": label})
            visual.append(origin_element(part.placement))
            copy = ElementTree.SubElement(visual, "geometry")
            for shape in geometry:
                ElementTree.SubElement(copy, shape.tag, dict(sorted(shape.attrib.items())))
            material = part.element.find("material")
            if material is not None:
                copy_material = ElementTree.SubElement(visual, "material", dict(material.attrib))
                for item in material:
                    ElementTree.SubElement(copy_material, item.tag, dict(item.attrib))
        for k, capsule in enumerate(capsules.get(link, ())):
            for item in _capsule_elements(f"{link}_cap{k}", capsule):
                element.append(item)
    for joint in reduction.joints:
        locked = joint.name in reduction.locked
        kind = "fixed" if locked else joint.kind
        element = ElementTree.SubElement(robot, "joint", {"name": joint.name, "type": kind})
        origin = joint.origin @ _motion(joint, reduction.locked[joint.name]) if locked else joint.origin
        element.append(origin_element(origin))
        ElementTree.SubElement(element, "parent", {"link": joint.parent})
        ElementTree.SubElement(element, "child", {"link": joint.child})
        if kind != "fixed":
            ElementTree.SubElement(element, "axis", {"xyz": vec(joint.axis)})
            for tag in ("limit", "dynamics"):
                found = joint.element.find(tag)
                if found is not None:
                    ElementTree.SubElement(element, tag, dict(found.attrib))
    ElementTree.indent(robot, space="  ")
    text = ElementTree.tostring(robot, encoding="unicode")
    header = '<?xml version="1.0"?>\n'
    if comment:
        header += f"<!-- {comment} -->\n"
    return header + text + "\n"


def write_reduced_urdf(path: str | Path, reduction: Reduction,
                       capsules: Mapping[str, Sequence[FittedCapsule]], **kwargs) -> Path:
    """Write :func:`reduced_urdf_text` to ``path``."""
    path = Path(path)
    path.write_text(reduced_urdf_text(reduction, capsules, **kwargs), encoding="utf-8")
    return path


def summary_table(capsules: Mapping[str, Sequence[FittedCapsule]]) -> str:
    """Link, capsule count, radii (mm), largest bulge (mm) and length (mm), one line each."""
    lines = [f"{'link':<28} {'caps':>4} {'radius mm':>18} {'bulge mm':>9} {'length mm':>18}"]
    for link, caps in capsules.items():
        radii = "/".join(f"{1000 * c.radius:.1f}" for c in caps)
        lengths = "/".join(f"{1000 * c.length:.1f}" for c in caps)
        lines.append(f"{link:<28} {len(caps):>4} {radii:>18} "
                     f"{1000 * max(c.bulge for c in caps):>9.1f} {lengths:>18}")
    return "\n".join(lines)
