"""Headless video of a run: MuJoCo renders frames, imageio/ffmpeg or Pillow writes them.

The only MuJoCo importer in :mod:`qpdual.evaluation`; import this module only when a video
is wanted. Rendering runs offscreen (set ``MUJOCO_GL=egl`` before MuJoCo is first
imported). Measured here (2 shared cores, EGL): see the README's video figure.

Two ways to feed frames:

- :func:`render_qpos_frames`: a list of state snapshots (``qpos`` arrays, or
  ``(qpos, mocap_pos)`` pairs so that moving obstacles are drawn where they were);
  kinematics only (``mj_forward``), recorded during the run and rendered afterwards;
- :func:`render_callback_frames`: an ``advance(frame_index)`` callback that moves the
  simulation on (e.g. ``lambda k: scene.step(33)``), rendered live after each call.

:func:`write_video` picks the container: MP4 through ``imageio`` + ffmpeg when both are
installed, otherwise an animated GIF through Pillow (always there: matplotlib needs it),
or a folder of PNG frames on request. :func:`render_video_file` renders snapshots straight
into it, so that ffmpeg (a process of its own) encodes while MuJoCo renders.

What a frame costs here is the robot's triangles (llvmpipe shades every vertex on the
CPU): the official iCub's visual meshes have 147 000, and draw at ~25 frames/s whatever the
frame size; the capsule iCub's primitives at MuJoCo's 28 slices by 16 stacks cost half its
frame. Videos therefore render a copy of the model with less geometry,
:data:`VIDEO_DETAIL` (:func:`render_model`: visual meshes decimated to 20 000 triangles
in all by :func:`simplify_meshes`, quadric decimation by ``fast-simplification``, the
``video`` extra; primitives at 16 by 8); the figures keep :data:`FULL_DETAIL` (a few
frames only). benchmarks/bench_video.py measures both.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import math
import os
import time
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import qpdual.sim  # noqa: F401  (chooses MUJOCO_GL=egl without a display, before mujoco's import)

# isort: split
import mujoco
import numpy as np

from qpdual.evaluation.log import EvaluationError

VideoFormat = Literal["auto", "mp4", "gif", "png"]


@dataclass(frozen=True)
class CameraSpec:
    """A free camera: looks at ``lookat`` [m, world] from ``distance`` [m].

    ``azimuth`` and ``elevation`` in degrees (MuJoCo's convention: azimuth 0 looks along
    +x, i.e. from in front of the iCub, whose root_link x points backward).
    """

    lookat: tuple[float, float, float] = (-0.25, 0.0, 0.0)
    distance: float = 1.3
    azimuth: float = 0.0
    elevation: float = -25.0

    def in_frame(self, rotation: np.ndarray, offset: np.ndarray) -> "CameraSpec":
        """The same view of a scene placed by a rotation about z and an offset
        (``rotation`` (3, 3), ``offset`` (3,) m: a point ``x`` of the preset's scene is at
        ``rotation @ x + offset``): the look-at point moved, the azimuth turned with it.
        The presets are written for the iCub; a task mapped onto a robot that faces the
        other way (:func:`qpdual.sim.tasks.task_frame`) keeps its view of the robot."""
        R = np.asarray(rotation, dtype=float)
        lookat = R @ np.asarray(self.lookat, dtype=float) + np.asarray(offset, dtype=float)
        turn = math.degrees(math.atan2(R[1, 0], R[0, 0]))
        azimuth = self.azimuth + turn
        azimuth += -360.0 if azimuth > 180.0 else 360.0 if azimuth <= -180.0 else 0.0
        x, y, z = (float(v) for v in lookat)
        return dataclasses.replace(self, lookat=(x, y, z), azimuth=azimuth)

    def mjv_camera(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        return cam


#: ``--camera`` presets (lookat in world = root_link, m; MuJoCo azimuth/elevation, deg).
CAMERAS: dict[str, CameraSpec] = {
    # in front of the robot, a little to its right, looking back at it and down at the table
    "front": CameraSpec(lookat=(-0.27, 0.0, -0.02), distance=0.95, azimuth=20.0, elevation=-28.0),
    # from the robot's left (y < 0): the raise and the reach in profile
    "side": CameraSpec(lookat=(-0.27, 0.0, 0.0), distance=0.85, azimuth=90.0, elevation=-12.0),
    # from above, forward at the top of the image
    "top": CameraSpec(lookat=(-0.25, 0.0, 0.0), distance=1.0, azimuth=180.0, elevation=-89.0),
}
#: Largest frame ``--video-size`` accepts (the offscreen buffer is grown up to this).
MAX_SIZE = (1920, 1080)
#: Colours that separate what the video must show (RGB; alpha is kept): a pale table, a
#: cardboard-brown parcel, blue obstacles and green palm pads (the contacts).
PALETTE: dict[str, tuple[float, float, float]] = {
    "table": (0.86, 0.86, 0.82), "floor": (0.35, 0.38, 0.42), "parcel": (0.60, 0.36, 0.12),
    "obstacle": (0.15, 0.35, 0.90), "palm_pad": (0.10, 0.80, 0.30),
}


def camera_spec(camera: "str | CameraSpec", model: mujoco.MjModel | None = None) -> "CameraSpec | str":
    """A preset name (:data:`CAMERAS`), a camera of ``model`` (by name), or a :class:`CameraSpec`."""
    if isinstance(camera, CameraSpec):
        return camera
    if camera in CAMERAS:
        return CAMERAS[camera]
    names = [] if model is None else [model.camera(i).name for i in range(model.ncam)]
    if camera in names:
        return camera
    raise EvaluationError("video", "--camera", f"one of {sorted(CAMERAS)} or a camera of the model "
                          f"({', '.join(names) or 'it has none'})", repr(camera))


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` -> (width, height) in pixels, each in [16, :data:`MAX_SIZE`], even (H.264)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise EvaluationError("video", "--video-size", "WIDTHxHEIGHT in pixels, e.g. 640x480", repr(text)) from None
    if not (16 <= w <= MAX_SIZE[0] and 16 <= h <= MAX_SIZE[1]) or w % 2 or h % 2:
        raise EvaluationError("video", "--video-size",
                              f"even sizes from 16x16 to {MAX_SIZE[0]}x{MAX_SIZE[1]}", repr(text))
    return w, h


#: ``--video-fps`` range: frames per simulated second (the closed loop ticks at 100 Hz).
FPS_RANGE = (1, 100)


def parse_fps(text: "str | int") -> int:
    """``--video-fps``: frames per simulated second, an integer in :data:`FPS_RANGE`. Each
    frame costs the same render time, so 12 halves the cost of the default 25."""
    try:
        fps = int(str(text))
    except ValueError:
        raise EvaluationError("video", "--video-fps", "a whole number of frames per second, e.g. 25",
                              repr(text)) from None
    if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        raise EvaluationError("video", "--video-fps", f"{FPS_RANGE[0]} to {FPS_RANGE[1]} frames per second", repr(text))
    return fps


def apply_palette(model: mujoco.MjModel) -> None:
    """Recolour the scene's geoms by :data:`PALETTE` (by name; alpha, hence visibility, kept)."""
    for i in range(model.ngeom):
        name = model.geom(i).name
        key = ("obstacle" if name.startswith("obstacle_") else "palm_pad" if name.endswith("palm_pad") else name)
        if key in PALETTE:
            model.geom_rgba[i, :3] = PALETTE[key]


#: Triangles of the visual meshes, all together, in a video's render model
#: (:func:`simplify_meshes`). The official iCub's 147 000 become ~20 000: its frames render
#: 3.1x faster at 320x240 and 2.2x at 640x480 here, the silhouette's IoU stays above 0.98
#: (10 000 would be 1.2x faster again, with visibly coarser shells; benchmarks/bench_video.py).
VIDEO_MESH_FACES = 20_000
#: Meshes with fewer triangles than this are kept whole (the hands: the palms stay exact).
_KEEP_MESH_FACES = 1_000
#: x264 preset of the MP4s: ``veryfast`` encodes 640x480 about twice as fast as the
#: default ``medium``, for a file of about the same size (benchmarks/bench_video.py).
X264_PRESET = "veryfast"


@dataclass(frozen=True)
class RenderDetail:
    """How much geometry a frame draws (:func:`render_model`).

    ``mesh_faces``: the visual meshes decimated to about that many triangles in all
    (:func:`simplify_meshes`); ``slices``, ``stacks``: MuJoCo's tessellation of capsules,
    spheres, cylinders and ellipsoids around and along their axis (``vis.quality.numslices``
    and ``numstacks``; MuJoCo's defaults 28 and 16). ``None``: as the model has it.
    """

    mesh_faces: int | None = None
    slices: int | None = None
    stacks: int | None = None


#: As the model is: the figures (a few frames each).
FULL_DETAIL = RenderDetail()
#: Videos: frames of the official iCub 3.1x (320x240) and 2.2x (640x480) faster, of the
#: capsule iCub 1.6x and 1.1x; under 0.1 % of the capsule robot's pixels change by more
#: than 40/255 (benchmarks/bench_video.py).
VIDEO_DETAIL = RenderDetail(mesh_faces=VIDEO_MESH_FACES, slices=16, stacks=8)


def render_model(model: mujoco.MjModel, detail: RenderDetail = VIDEO_DETAIL) -> mujoco.MjModel:
    """The model to draw frames of ``model`` with, at ``detail``: ``model`` itself at
    :data:`FULL_DETAIL`, otherwise a copy (``model`` is left as it is). Render it with the
    original model's ``MjData``; do not simulate it (see :func:`simplify_meshes`)."""
    if detail == FULL_DETAIL:
        return model
    for name in ("mesh_faces", "slices", "stacks"):
        value = getattr(detail, name)
        if value is not None and int(value) < (1 if name == "mesh_faces" else 3):
            raise EvaluationError("render_model", f"detail.{name}", "a positive number of triangles" if
                                  name == "mesh_faces" else "at least 3", str(value))
    out = model if detail.mesh_faces is None else simplify_meshes(model, detail.mesh_faces)
    if out is model:
        out = copy.deepcopy(model)
    q = out.vis.quality
    q.numslices = q.numslices if detail.slices is None else int(detail.slices)
    q.numstacks = q.numstacks if detail.stacks is None else int(detail.stacks)
    return out


def simplification_available() -> bool:
    """True when ``fast-simplification`` (the ``video`` extra) can decimate meshes."""
    return importlib.util.find_spec("fast_simplification") is not None


def simplify_meshes(model: mujoco.MjModel, max_faces: int = VIDEO_MESH_FACES) -> mujoco.MjModel:
    r"""A copy of ``model`` to render with, whose visual meshes have about ``max_faces``
    triangles in all; ``model`` itself when they have fewer already, or when
    ``fast-simplification`` is not installed.

    Only meshes drawn by visual geoms alone (contype = conaffinity = 0, as a URDF's visuals
    are imported) are decimated, each with the same ratio
    :math:`r = M / \sum_i F_i` (``max_faces`` M, mesh i's F_i triangles; quadric error
    decimation, Garland and Heckbert 1997); meshes under 1000 triangles are kept. The
    copy's mesh arrays hold the decimated vertices, faces and area-weighted vertex normals
    at the front of each mesh's block, with the counts shortened: fit for drawing, not for
    physics (its collision data are not updated). Render it with the original model's
    ``MjData`` (its kinematics are the same). Deterministic: the same model gives the same
    copy.
    """
    if int(max_faces) < 1:
        raise EvaluationError("simplify_meshes", "max_faces", "a positive number of triangles", str(max_faces))
    colliding = {int(model.geom_dataid[g]) for g in range(model.ngeom)
                 if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
                 and (model.geom_contype[g] or model.geom_conaffinity[g])}
    visual = sorted({int(model.geom_dataid[g]) for g in range(model.ngeom)
                     if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH} - colliding)
    total = int(sum(model.mesh_facenum[i] for i in visual))
    if total <= max_faces or not simplification_available():
        return model
    import fast_simplification

    ratio = max_faces / total
    out = copy.deepcopy(model)
    for i in visual:
        nf = int(model.mesh_facenum[i])
        target = int(nf * ratio)
        if nf < _KEEP_MESH_FACES or target >= nf or model.mesh_texcoordnum[i]:
            continue
        va, nv, fa = model.mesh_vertadr[i], model.mesh_vertnum[i], model.mesh_faceadr[i]
        vert, face = fast_simplification.simplify(model.mesh_vert[va:va + nv].astype(np.float64),
                                                  model.mesh_face[fa:fa + nf], target_count=max(target, 4))
        if len(face) >= nf or len(vert) > nv or len(vert) > model.mesh_normalnum[i]:
            continue
        corner = vert[face]
        area_normal = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
        normal = np.zeros_like(vert)
        for k in range(3):
            np.add.at(normal, face[:, k], area_normal)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        na = model.mesh_normaladr[i]
        out.mesh_vert[va:va + len(vert)] = vert
        out.mesh_normal[na:na + len(vert)] = normal
        out.mesh_face[fa:fa + len(face)] = face
        out.mesh_facenormal[fa:fa + len(face)] = face
        out.mesh_vertnum[i] = out.mesh_normalnum[i] = len(vert)
        out.mesh_facenum[i] = len(face)
    return out


def _renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    if width > MAX_SIZE[0] or height > MAX_SIZE[1]:
        raise EvaluationError("video", "width/height", f"at most {MAX_SIZE[0]}x{MAX_SIZE[1]}", f"{width}x{height}")
    g = model.vis.global_
    g.offwidth, g.offheight = max(g.offwidth, width), max(g.offheight, height)
    # Software OpenGL here (EGL on Mesa): shadows cost 15x, multisampling 3x; without them
    # 640x480 renders at ~70 frames/s instead of ~4.
    model.vis.quality.offsamples = 0
    renderer = mujoco.Renderer(model, height=height, width=width)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        renderer.scene.flags[flag] = 0
    return renderer


def _camera(camera: "CameraSpec | str", model: mujoco.MjModel):
    spec = camera_spec(camera, model)
    return spec.mjv_camera() if isinstance(spec, CameraSpec) else spec


def render_qpos_frames(
    model: mujoco.MjModel,
    snapshots: Sequence[Any],
    *,
    width: int = 320,
    height: int = 240,
    camera: "CameraSpec | str" = CameraSpec(),
    data: mujoco.MjData | None = None,
    palette: bool = True,
    detail: RenderDetail = FULL_DETAIL,
) -> list[np.ndarray]:
    """Render one RGB frame (height, width, 3) uint8 per snapshot.

    A snapshot is ``qpos`` (``model.nq``,) or ``(qpos, mocap_pos)`` with mocap_pos
    (``model.nmocap``, 3). ``data`` is used as scratch (a fresh ``MjData`` by default).
    ``camera``: a :class:`CameraSpec`, a preset of :data:`CAMERAS` or a model camera's name;
    ``palette``: recolour the model by :data:`PALETTE` first (it changes ``model``'s colours);
    ``detail``: how much geometry to draw (:class:`RenderDetail`; videos use
    :data:`VIDEO_DETAIL`).
    """
    return list(iter_qpos_frames(model, snapshots, width=width, height=height, camera=camera, data=data,
                                 palette=palette, detail=detail))


def iter_qpos_frames(
    model: mujoco.MjModel,
    snapshots: Iterable[Any],
    *,
    width: int = 320,
    height: int = 240,
    camera: "CameraSpec | str" = CameraSpec(),
    data: mujoco.MjData | None = None,
    palette: bool = True,
    detail: RenderDetail = FULL_DETAIL,
) -> Generator[np.ndarray, None, None]:
    """:func:`render_qpos_frames` one frame at a time (one renderer for all of them)."""
    data = mujoco.MjData(model) if data is None else data
    cam = _camera(camera, model)
    if palette:
        apply_palette(model)
    with _renderer(render_model(model, detail), width, height) as renderer:
        for i, snap in enumerate(snapshots):
            qpos, mocap = (snap if isinstance(snap, tuple) else (snap, None))
            qpos = np.asarray(qpos, dtype=float)
            if qpos.shape != (model.nq,):
                raise EvaluationError("render_qpos_frames", f"snapshots[{i}]",
                                      f"qpos of shape ({model.nq},)", f"shape {qpos.shape}")
            data.qpos[:] = qpos
            if mocap is not None:
                mocap = np.asarray(mocap, dtype=float)
                if mocap.shape != (model.nmocap, 3):
                    raise EvaluationError("render_qpos_frames", f"snapshots[{i}]",
                                          f"mocap_pos of shape ({model.nmocap}, 3)",
                                          f"shape {mocap.shape}")
                data.mocap_pos[:] = mocap
            mujoco.mj_forward(model, data)  # the original model: its collision data are intact
            renderer.update_scene(data, camera=cam)
            yield renderer.render()


def render_callback_frames(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    advance: Callable[[int], Any],
    n_frames: int,
    *,
    width: int = 320,
    height: int = 240,
    camera: "CameraSpec | str" = CameraSpec(),
    detail: RenderDetail = FULL_DETAIL,
) -> list[np.ndarray]:
    """Call ``advance(k)`` then render ``data``, for k = 0 .. n_frames - 1 (``detail``:
    as in :func:`render_qpos_frames`)."""
    if int(n_frames) < 1:
        raise EvaluationError("render_callback_frames", "n_frames", "at least 1", str(n_frames))
    cam = _camera(camera, model)
    frames = []
    with _renderer(render_model(model, detail), width, height) as renderer:
        for k in range(int(n_frames)):
            advance(k)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render())
    return frames


@dataclass(frozen=True)
class GeomTracks:
    """The scene's visible geoms and their world poses over time (for a 3-D replay).

    ``name`` (G,), ``type`` (G,) MuJoCo ``mjtGeom`` codes, ``size`` (G, 3) MuJoCo's geom
    sizes [m], ``rgba`` (G, 4) after :func:`apply_palette`, ``position`` (F, G, 3) [m] and
    ``quaternion`` (F, G, 4) (w, x, y, z) per frame, ``visible`` (F, G).
    """

    name: np.ndarray
    type: np.ndarray
    size: np.ndarray
    rgba: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    visible: np.ndarray


#: Obstacle slots not in use are parked this far below the floor (sim.scene's _PARKED).
_PARKED_BELOW = -10.0


def geom_tracks(model: mujoco.MjModel, snapshots: Sequence[Any], data: mujoco.MjData | None = None) -> GeomTracks:
    """Forward kinematics of each snapshot (as :func:`render_qpos_frames`); the floor is left out."""
    data = mujoco.MjData(model) if data is None else data
    keep = [i for i in range(model.ngeom) if model.geom_type[i] != mujoco.mjtGeom.mjGEOM_PLANE]
    rgba = model.geom_rgba[keep].copy()
    apply_palette(model)
    rgba[:, :3] = model.geom_rgba[keep, :3]
    n = len(snapshots)
    pos = np.empty((n, len(keep), 3))
    quat = np.empty((n, len(keep), 4))
    for f, snap in enumerate(snapshots):
        qpos, mocap = (snap if isinstance(snap, tuple) else (snap, None))
        data.qpos[:] = qpos
        if mocap is not None:
            data.mocap_pos[:] = mocap
        mujoco.mj_forward(model, data)
        pos[f] = data.geom_xpos[keep]
        for j, g in enumerate(keep):
            mujoco.mju_mat2Quat(quat[f, j], data.geom_xmat[g])
    names = np.array([model.geom(i).name for i in keep])
    # an obstacle's alpha is its state at the end of the run; where it is parked says more
    rgba[np.char.startswith(names.astype(str), "obstacle_"), 3] = 1.0
    visible = (pos[:, :, 2] > _PARKED_BELOW) & (rgba[None, :, 3] > 0)
    return GeomTracks(names, model.geom_type[keep].astype(np.int32), model.geom_size[keep].copy(), rgba, pos, quat,
                      visible)


def save_geom_tracks(path: str | os.PathLike[str], t: np.ndarray, tracks: GeomTracks) -> Path:
    """``replay.npz`` (compressed; no pickles): ``t`` (F,) s and the :class:`GeomTracks` fields."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, t=np.asarray(t, dtype=float), name=tracks.name.astype(str), type=tracks.type,
                        size=tracks.size, rgba=tracks.rgba, position=tracks.position.astype(np.float32),
                        quaternion=tracks.quaternion.astype(np.float32), visible=tracks.visible)
    return path


def mp4_available() -> bool:
    """True when imageio with an ffmpeg binary (imageio-ffmpeg) can write MP4."""
    return importlib.util.find_spec("imageio") is not None and importlib.util.find_spec("imageio_ffmpeg") is not None


def write_video(
    frames: Iterable[np.ndarray],
    path: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    format: VideoFormat = "auto",
    preset: str = X264_PRESET,
) -> Path:
    """Write frames; return the path written (its suffix says the format chosen).

    ``frames``: a sequence, or an iterator (e.g. :func:`iter_qpos_frames`) consumed as the
    MP4 is encoded. ``auto``: MP4 when :func:`mp4_available`, else GIF. ``path``'s suffix is
    replaced by the format's (``.mp4``, ``.gif``); ``png`` writes
    ``<path stem>/frame_00000.png``... and returns the folder. ``preset``: x264's speed
    preset of the MP4 (``ultrafast`` ... ``veryslow``). A frame that is not uint8 RGB of the
    first frame's shape is refused, and a partly written file removed.
    """
    if not fps > 0:
        raise EvaluationError("write_video", "fps", "a positive frame rate", str(fps))
    stream = iter(frames)
    head = next(stream, None)
    if head is None:
        raise EvaluationError("write_video", "frames", "at least one frame", "none")
    first = np.asarray(head)

    def checked() -> Iterator[np.ndarray]:
        for i, f in enumerate(_chain(first, stream)):
            f = np.asarray(f)
            if f.shape != first.shape or first.ndim != 3 or first.shape[2] != 3 or f.dtype != np.uint8:
                raise EvaluationError("write_video", f"frames[{i}]", f"uint8 RGB of shape {first.shape} like frames[0]",
                                      f"{f.dtype} {f.shape}")
            yield f

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if format == "auto":
        format = "mp4" if mp4_available() else "gif"
    if format == "mp4":
        import imageio.v2 as imageio  # optional dependency

        out = path.with_suffix(".mp4")
        # imageio's stubs type it as a reader-or-writer base without append_data
        writer: Any = imageio.get_writer(out, fps=fps, codec="libx264", macro_block_size=1,
                                         output_params=["-preset", preset])
        try:
            for f in checked():
                writer.append_data(f)
        except BaseException:
            # imageio's context manager leaves the writer open on an error (ffmpeg would
            # write the file later): close it, ffmpeg done, then remove the partial file
            try:
                writer.close()
            finally:
                out.unlink(missing_ok=True)
            raise
        writer.close()
        return out
    from PIL import Image

    if format == "gif":
        out = path.with_suffix(".gif")
        images = [Image.fromarray(f) for f in checked()]
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)), loop=0)
        return out
    if format == "png":
        folder = path.with_suffix("")
        folder.mkdir(parents=True, exist_ok=True)
        for k, f in enumerate(checked()):
            Image.fromarray(f).save(folder / f"frame_{k:05d}.png")
        return folder
    raise EvaluationError("write_video", "format", "'auto', 'mp4', 'gif' or 'png'", repr(format))


def _chain(first: np.ndarray, rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    yield first
    yield from rest


@dataclass(frozen=True)
class VideoWritten:
    """What :func:`render_video_file` wrote: ``path``, ``frames``, ``render_s`` [s] spent in
    MuJoCo (kinematics, scene, drawing, reading the pixels back) and ``total_s`` [s] until
    the file was closed (the encoding runs in ffmpeg's process meanwhile; the rest waits for it)."""

    path: Path
    frames: int
    render_s: float
    total_s: float

    @property
    def frames_per_second(self) -> float:
        """Frames rendered per second of rendering."""
        return self.frames / max(self.render_s, 1e-9)


def render_video_file(
    model: mujoco.MjModel,
    snapshots: Sequence[Any],
    path: str | os.PathLike[str],
    *,
    width: int = 640,
    height: int = 480,
    camera: "CameraSpec | str" = "front",
    fps: float = 25.0,
    format: VideoFormat = "auto",
    detail: RenderDetail = VIDEO_DETAIL,
    preset: str = X264_PRESET,
) -> VideoWritten:
    """Render ``snapshots`` (as :func:`render_qpos_frames`) straight into a video file
    (:func:`write_video`), one frame rendered while ffmpeg encodes the previous ones. One
    snapshot per frame: ``fps`` is the rate they were taken at."""
    start = time.perf_counter()
    spent = [0.0]
    frames = iter_qpos_frames(model, snapshots, width=width, height=height, camera=camera, detail=detail)
    count = [0]

    def timed() -> Iterator[np.ndarray]:
        while True:
            t0 = time.perf_counter()
            frame = next(frames, None)
            spent[0] += time.perf_counter() - t0
            if frame is None:
                return
            count[0] += 1
            yield frame

    try:
        out = write_video(timed(), path, fps=fps, format=format, preset=preset)
    finally:
        frames.close()  # the renderer, also when the writer stopped early
    return VideoWritten(out, count[0], spent[0], time.perf_counter() - start)
