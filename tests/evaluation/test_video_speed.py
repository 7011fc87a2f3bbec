"""What makes videos fast enough: the official iCub's visual meshes decimated for the video
(with the picture kept: silhouette, parcel, table, obstacle and palms), frames streamed into
the encoder, and the frame rate asked for is the one written."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

mujoco = pytest.importorskip("mujoco")

from qpdual.evaluation.log import EvaluationError  # noqa: E402
from qpdual.evaluation.video import (  # noqa: E402
    CAMERAS,
    FULL_DETAIL,
    PALETTE,
    VIDEO_DETAIL,
    VIDEO_MESH_FACES,
    RenderDetail,
    mp4_available,
    render_model,
    render_qpos_frames,
    render_video_file,
    simplification_available,
    simplify_meshes,
    write_video,
)
from qpdual.sim.scene import ParcelSpec, Scene  # noqa: E402

needs_simplification = pytest.mark.skipif(
    not simplification_available(),
    reason="the 'video' extra (fast-simplification) is not installed")
needs_mp4 = pytest.mark.skipif(not mp4_available(), reason="the 'video' extra (imageio-ffmpeg) is not installed")


def _visual_faces(model) -> int:
    meshes = {int(model.geom_dataid[g]) for g in range(model.ngeom)
              if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and not model.geom_contype[g]}
    return int(sum(model.mesh_facenum[i] for i in meshes))


@pytest.fixture(scope="module")
def official() -> Scene:
    """The official iCub's meshes at the ready pose, the parcel between the palms, a blue box beside it."""
    scene = Scene(parcel=ParcelSpec(position=(-0.28, 0.0, -0.03)), obstacle_slots=1, robot="icub-official")
    scene.set_obstacle(0, "box", (0.04, 0.04, 0.04), (-0.45, 0.22, 0.0))
    mujoco.mj_forward(scene.model, scene.data)
    return scene


def _snapshot(scene: Scene):
    return scene.data.qpos.copy(), scene.data.mocap_pos.copy()


@needs_simplification
def test_the_official_icubs_meshes_are_decimated_to_the_budget_on_a_copy(official):
    model = official.model
    before = model.mesh_facenum.copy(), model.mesh_vert.copy()
    assert _visual_faces(model) > 100_000  # what made a frame cost ~30 ms here
    drawn = simplify_meshes(model)
    assert drawn is not model
    assert 0.7 * VIDEO_MESH_FACES < _visual_faces(drawn) < 1.1 * VIDEO_MESH_FACES
    # the hands' small meshes (the palms) are kept whole; the original model is untouched
    hands = [i for i in range(model.nmesh) if model.mesh_facenum[i] < 1000]
    assert hands and all(drawn.mesh_facenum[i] == model.mesh_facenum[i] for i in hands)
    assert np.array_equal(model.mesh_facenum, before[0]) and np.array_equal(model.mesh_vert, before[1])
    again = simplify_meshes(model)
    assert np.array_equal(again.mesh_face, drawn.mesh_face) and np.array_equal(again.mesh_vert, drawn.mesh_vert)
    # a budget above what is there, or a robot of primitives only: the model itself
    assert simplify_meshes(model, 10 ** 7) is model
    capsules = Scene(parcel=None, obstacle_slots=1)
    assert simplify_meshes(capsules.model) is capsules.model
    with pytest.raises(EvaluationError, match="max_faces"):
        simplify_meshes(model, 0)


@needs_simplification
def test_a_decimated_frame_keeps_the_silhouette_and_parcel_table_obstacle_apart(official):
    snap = [_snapshot(official)]
    full, = render_qpos_frames(official.model, snap, width=320, height=240, camera="front")
    fast, = render_qpos_frames(official.model, snap, width=320, height=240, camera="front",
                               detail=VIDEO_DETAIL)
    again, = render_qpos_frames(official.model, snap, width=320, height=240, camera="front",
                                detail=VIDEO_DETAIL)
    assert np.array_equal(fast, again)  # deterministic
    # the robot's silhouette (MuJoCo's segmentation: pixels of its mesh geoms) moves by a
    # pixel or two at most
    def robot(model):
        with mujoco.Renderer(model, height=240, width=320) as renderer:
            renderer.enable_segmentation_rendering()
            renderer.update_scene(official.data, camera=CAMERAS["front"].mjv_camera())
            ids = renderer.render()
        geom = np.where(ids[..., 1] == mujoco.mjtObj.mjOBJ_GEOM, ids[..., 0], -1)
        return np.isin(geom, np.flatnonzero(model.geom_type == mujoco.mjtGeom.mjGEOM_MESH))
    a, b = robot(official.model), robot(simplify_meshes(official.model))
    assert a.mean() > 0.05
    assert (a & b).sum() / (a | b).sum() > 0.97
    assert np.mean(np.abs(full.astype(int) - fast.astype(int)).max(axis=2) > 40) < 0.02
    # each of parcel, table and obstacle is on screen in its palette colour, and they differ
    for name, least in (("parcel", 0.01), ("table", 0.10), ("obstacle", 0.002)):
        colour = np.asarray(PALETTE[name]) * 255
        # lit surfaces: the pixel is the colour scaled by the shading (hue kept)
        rgb = fast.reshape(-1, 3).astype(float)
        scale = (rgb @ colour) / (colour @ colour)
        close = (np.linalg.norm(rgb - scale[:, None] * colour, axis=1) < 18) & (scale > 0.35)
        assert close.mean() > least, name


@needs_mp4
def test_a_streamed_mp4_has_the_frame_rate_and_the_frames_asked_for(official, tmp_path):
    import imageio.v2 as imageio

    q0, m0 = _snapshot(official)
    snaps = []
    for k in range(7):
        q = q0.copy()
        q[official.qpos_index[3]] -= 0.1 * k  # l_shoulder_pitch: the left arm rises frame by frame
        snaps.append((q, m0))
    written = render_video_file(official.model, snaps, tmp_path / "run", width=96, height=72, fps=10.0)
    assert written.path == tmp_path / "run.mp4" and written.frames == 7
    assert 0 < written.render_s <= written.total_s
    with imageio.get_reader(written.path) as reader:
        assert reader.get_meta_data()["fps"] == pytest.approx(10.0)
        frames = [f for f in reader]
    assert len(frames) == 7 and frames[0].shape == (72, 96, 3)
    assert np.abs(frames[0].astype(int) - frames[6].astype(int)).mean() > 1.0  # the arm moved
    gif = render_video_file(official.model, snaps[:3], tmp_path / "small", width=48, height=36, fps=4.0,
                            format="gif", detail=FULL_DETAIL)
    from PIL import Image

    with Image.open(gif.path) as image:
        assert image.n_frames == 3 and image.info["duration"] == 250


@needs_mp4
def test_a_bad_frame_in_the_stream_is_refused_and_leaves_no_partial_mp4(tmp_path):
    def frames():
        yield np.zeros((16, 16, 3), np.uint8)
        yield np.zeros((16, 16, 3), np.uint8)
        yield np.zeros((16, 18, 3), np.uint8)

    with pytest.raises(EvaluationError, match=r"field 'frames\[2\]': expected uint8 RGB of shape \(16, 16, 3\)"):
        write_video(frames(), tmp_path / "run", format="mp4")
    assert not (tmp_path / "run.mp4").exists()
    with pytest.raises(EvaluationError, match="at least one frame"):
        write_video(iter(()), tmp_path / "run", format="mp4")


def test_the_capsule_icub_at_video_detail_is_drawn_with_fewer_slices_and_looks_the_same():
    scene = Scene(parcel=ParcelSpec(position=(-0.28, 0.0, -0.03)), obstacle_slots=1)
    scene.set_obstacle(0, "sphere", 0.04, (-0.45, 0.22, 0.0))
    mujoco.mj_forward(scene.model, scene.data)
    model = scene.model
    slices = model.vis.quality.numslices, model.vis.quality.numstacks
    drawn = render_model(model, VIDEO_DETAIL)
    assert drawn is not model and (drawn.vis.quality.numslices, drawn.vis.quality.numstacks) == (16, 8)
    assert (model.vis.quality.numslices, model.vis.quality.numstacks) == slices  # the caller's model is kept
    assert render_model(model, FULL_DETAIL) is model
    snap = [_snapshot(scene)]
    full, = render_qpos_frames(model, snap, width=320, height=240, camera="front")
    fast, = render_qpos_frames(model, snap, width=320, height=240, camera="front", detail=VIDEO_DETAIL)
    assert np.any(full != fast)  # drawn otherwise ...
    assert np.mean(np.abs(full.astype(int) - fast.astype(int)).max(axis=2) > 40) < 0.005  # ... alike
    coarse, = render_qpos_frames(model, snap, width=320, height=240, camera="front",
                                 detail=RenderDetail(slices=4, stacks=3))  # outside the useful range: visibly cruder
    assert np.mean(np.abs(full.astype(int) - coarse.astype(int)).max(axis=2) > 40) > 0.005
    with pytest.raises(EvaluationError, match=r"detail\.slices.*at least 3"):
        render_model(model, RenderDetail(slices=2))
