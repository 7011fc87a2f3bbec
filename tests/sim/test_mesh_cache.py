"""COLLADA visual meshes converted to cached STL files MuJoCo reads (qpdual.sim.mesh_cache).

A small hand-written COLLADA file (two materials, a node transform, a unit) checks the
conversion exactly; Baxter's own meshes (example-robot-data) check the scene: every arm
link has mesh geoms in its materials' colours, and they are visible in a rendered frame.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from qpdual.errors import InputError
from qpdual.robot.description import load_robot
from qpdual.robot.urdf_tools import load_mesh, load_mesh_parts
from qpdual.sim.mesh_cache import (
    CACHE_ENVIRONMENT_VARIABLE,
    binary_stl,
    cache_folder,
    mujoco_meshes,
)
from qpdual.sim.robot_model import robot_spec
from qpdual.sim.scene import Scene

# Two triangles in red (effect diffuse), one in grey; node: translate (1, 2, 3) then a
# 90 deg rotation about z; unit: centimetres.
DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="centimeter" meter="0.01"/><up_axis>Y_UP</up_axis></asset>
  <library_effects>
    <effect id="red-fx"><profile_COMMON><technique sid="t"><phong>
      <diffuse><color>0.8 0.1 0.1 1</color></diffuse></phong></technique></profile_COMMON></effect>
    <effect id="grey-fx"><profile_COMMON><technique sid="t"><lambert>
      <diffuse><color>0.5 0.5 0.5</color></diffuse></lambert></technique></profile_COMMON></effect>
  </library_effects>
  <library_materials>
    <material id="red"><instance_effect url="#red-fx"/></material>
    <material id="grey"><instance_effect url="#grey-fx"/></material>
  </library_materials>
  <library_geometries><geometry id="g"><mesh>
    <source id="g-pos"><float_array id="g-arr" count="15">0 0 0 1 0 0 0 1 0 1 1 0 0 0 1</float_array>
      <technique_common><accessor source="#g-arr" count="5" stride="3"/></technique_common></source>
    <vertices id="g-v"><input semantic="POSITION" source="#g-pos"/></vertices>
    <triangles material="RedSymbol" count="2"><input semantic="VERTEX" source="#g-v" offset="0"/>
      <p>0 1 2 1 3 2</p></triangles>
    <polylist material="GreySymbol" count="1"><input semantic="VERTEX" source="#g-v" offset="0"/>
      <vcount>3</vcount><p>0 1 4</p></polylist>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="s"><node id="n">
    <translate>1 2 3</translate><rotate>0 0 1 90</rotate>
    <instance_geometry url="#g"><bind_material><technique_common>
      <instance_material symbol="RedSymbol" target="#red"/>
      <instance_material symbol="GreySymbol" target="#grey"/>
    </technique_common></bind_material></instance_geometry>
  </node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""


@pytest.fixture
def dae(tmp_path):
    path = tmp_path / "part.dae"
    path.write_text(DAE)
    return path


def _triangles(surface) -> np.ndarray:
    """Triangles (k, 3, 3), each with its corners in a canonical order, sorted."""
    tris = np.round(surface.vertices[surface.faces], 6)
    tris = np.array([t[np.lexsort(t.T[::-1])] for t in tris])
    return tris[np.lexsort(tris.reshape(len(tris), -1).T[::-1])]


def test_a_collada_file_splits_into_one_coloured_part_per_material_in_metres(dae):
    parts = load_mesh_parts(dae)
    assert [p.rgba for p in parts] == [(0.8, 0.1, 0.1, 1.0), (0.5, 0.5, 0.5, 1.0)]
    assert [len(p.surface.faces) for p in parts] == [2, 1]
    # vertex (1, 0, 0) cm: rotated to (0, 1, 0), then translated by (1, 2, 3): metres * 0.01
    red = parts[0].surface.vertices[parts[0].surface.faces]
    assert np.any(np.all(np.abs(red - np.array([0.01, 0.03, 0.03])) < 1e-12, axis=-1))
    whole = load_mesh(dae)
    joined = np.vstack([p.surface.vertices[p.surface.faces] for p in parts])
    np.testing.assert_allclose(_triangles(type(whole)(joined.reshape(-1, 3), np.arange(9).reshape(3, 3))),
                               _triangles(whole), atol=1e-12)


def test_conversion_writes_stl_parts_and_a_manifest_once_and_reuses_them(dae, tmp_path):
    cache = tmp_path / "cache"
    first = mujoco_meshes(dae, cache)
    assert [m.rgba for m in first] == [(0.8, 0.1, 0.1, 1.0), (0.5, 0.5, 0.5, 1.0)]
    for mesh, part in zip(first, load_mesh_parts(dae)):
        assert mesh.path.suffix == ".stl" and mesh.path.parent == cache
        np.testing.assert_allclose(_triangles(load_mesh(mesh.path)), _triangles(part.surface), atol=1e-7)
    files = sorted(p.name for p in cache.iterdir())
    assert len(files) == 3 and sum(f.endswith(".json") for f in files) == 1  # no temporary left
    stamps = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    again = mujoco_meshes(dae, cache)
    assert again == first
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == stamps  # nothing rewritten
    # the same bytes under another name: the same cache entry
    twin = tmp_path / "twin.dae"
    twin.write_bytes(dae.read_bytes())
    assert [m.path for m in mujoco_meshes(twin, cache)] == [m.path for m in first]
    # a changed file: a new entry
    dae.write_text(DAE.replace("0.8 0.1 0.1 1", "0.1 0.8 0.1 1"))
    changed = mujoco_meshes(dae, cache)
    assert changed[0].rgba == (0.1, 0.8, 0.1, 1.0) and changed[0].path != first[0].path


def test_an_incomplete_cache_entry_is_converted_again(dae, tmp_path):
    cache = tmp_path / "cache"
    first = mujoco_meshes(dae, cache)
    manifest = next(cache.glob("*.json"))
    first[1].path.unlink()  # a part gone: the entry is incomplete
    assert mujoco_meshes(dae, cache) == first and first[1].path.is_file()
    manifest.write_text(manifest.read_text()[:20])  # a half-written manifest (not ours)
    assert mujoco_meshes(dae, cache) == first
    assert json.loads(manifest.read_text())["parts"][0]["triangles"] == 2


def test_cache_folder_errors_and_choice(dae, tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(InputError, match=f"mesh cache folder.*{CACHE_ENVIRONMENT_VARIABLE}"):
        mujoco_meshes(dae, blocker / "cache")
    other = tmp_path / "mesh.ply"
    other.write_text("ply")
    with pytest.raises(InputError, match="mesh.ply.*converts"):
        mujoco_meshes(other, tmp_path / "cache")
    monkeypatch.setenv(CACHE_ENVIRONMENT_VARIABLE, str(tmp_path / "env"))
    assert cache_folder() == tmp_path / "env" / "meshes"
    monkeypatch.delenv(CACHE_ENVIRONMENT_VARIABLE)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_folder() == tmp_path / "xdg" / "qpdual" / "meshes"
    assert cache_folder(tmp_path / "x") == tmp_path / "x"


def test_binary_stl_round_trips_through_the_stl_reader(dae):
    surface = load_mesh(dae)
    path = dae.with_suffix(".stl")
    path.write_bytes(binary_stl(surface))
    np.testing.assert_allclose(_triangles(load_mesh(path)), _triangles(surface), atol=1e-7)


# -- Baxter -----------------------------------------------------------------------------
BAXTER_LINKS = [f"{side}_{link}" for side in ("left", "right") for link in (
    "upper_shoulder", "lower_shoulder", "upper_elbow", "lower_elbow", "upper_forearm",
    "lower_forearm", "wrist", "gripper_base_link")] + ["torso"]


@pytest.fixture(scope="module")
def baxter(tmp_path_factory):
    cache = tmp_path_factory.mktemp("meshes")
    spec = robot_spec(load_robot("baxter"), mesh_cache=cache)
    return spec.compile(), cache


def test_baxter_has_visual_mesh_geoms_on_every_link_in_its_colours(baxter):
    m, cache = baxter
    meshes = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    visual = meshes[(m.geom_contype[meshes] == 0) & (m.geom_conaffinity[meshes] == 0)]
    assert np.all(m.geom_group[visual] == 1) and visual.size == meshes.size
    by_body = {m.body(int(b)).name for b in m.geom_bodyid[visual]}
    assert set(BAXTER_LINKS) <= by_body
    # the arms' COLLADA materials: Baxter red on the lower shoulder, dark grey joints
    for side in ("left", "right"):
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{side}_lower_shoulder")
        rgba = m.geom_rgba[visual[m.geom_bodyid[visual] == body]]
        np.testing.assert_allclose(rgba, [[0.64, 0.0, 0.0, 1.0]], atol=1e-6)
    # each file converted once (both arms share theirs)
    assert m.nmesh == len(list(cache.glob("*.stl")))


def test_baxter_renders_its_meshes(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENVIRONMENT_VARIABLE, str(tmp_path))
    scene = Scene(parcel=None, table=None, robot="baxter")
    m = scene.model
    try:
        renderer = mujoco.Renderer(m, height=120, width=160)
    except Exception as error:  # noqa: BLE001 - no GL context on this machine
        pytest.skip(f"no offscreen OpenGL (MUJOCO_GL=egl): {error}")
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.3, 0.0, 0.2]
    camera.distance, camera.azimuth, camera.elevation = 2.2, 180.0, -15.0
    renderer.update_scene(scene.data, camera=camera)
    image = renderer.render().astype(float)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(scene.data, camera=camera)
    segment = renderer.render()
    hidden = mujoco.MjvOption()
    hidden.geomgroup[1] = 0  # the visuals off: what is behind the robot
    renderer.disable_segmentation_rendering()
    renderer.update_scene(scene.data, camera=camera, scene_option=hidden)
    behind = renderer.render().astype(float)
    renderer.close()
    ids, kinds = segment[..., 0], segment[..., 1]
    geoms = np.where(kinds == mujoco.mjtObj.mjOBJ_GEOM, ids, -1)
    mesh = (geoms >= 0) & (m.geom_type[np.maximum(geoms, 0)] == mujoco.mjtGeom.mjGEOM_MESH)
    assert mesh.mean() > 0.05  # the robot's meshes fill more than 5 % of the frame
    seen = {m.body(int(b)).name for b in np.unique(m.geom_bodyid[geoms[mesh]])}
    assert {"torso", "left_upper_elbow", "right_upper_elbow", "left_wrist", "right_wrist"} <= seen
    # where the meshes are, the frame is drawn: shaded (not one flat colour) and unlike
    # the frame without them
    assert image[mesh].std() > 5.0
    assert np.abs(image[mesh] - behind[mesh]).mean() > 10.0
