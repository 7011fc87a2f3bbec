"""Headless video of a run: MuJoCo renders frames, imageio/ffmpeg or Pillow writes them.

The only MuJoCo importer in :mod:`qpdual.evaluation`; import this module only when a video
is wanted. Rendering runs offscreen (set ``MUJOCO_GL=egl`` before MuJoCo is first
imported; about 60 ms per 320x240 frame on these machines).

Two ways to feed frames:

- :func:`render_qpos_frames`: a list of state snapshots (``qpos`` arrays, or
  ``(qpos, mocap_pos)`` pairs so that moving obstacles are drawn where they were);
  kinematics only (``mj_forward``), recorded during the run and rendered afterwards;
- :func:`render_callback_frames`: an ``advance(frame_index)`` callback that moves the
  simulation on (e.g. ``lambda k: scene.step(33)``), rendered live after each call.

:func:`write_video` picks the container: MP4 through ``imageio`` + ffmpeg when both are
installed, otherwise an animated GIF through Pillow (always there: matplotlib needs it),
or a folder of PNG frames on request.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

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

    def mjv_camera(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        return cam


def _renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        raise EvaluationError("video", "width/height", f"at most the model's offscreen buffer "
                              f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}", f"{width}x{height}")
    return mujoco.Renderer(model, height=height, width=width)


def render_qpos_frames(
    model: mujoco.MjModel,
    snapshots: Sequence[Any],
    *,
    width: int = 320,
    height: int = 240,
    camera: CameraSpec = CameraSpec(),
    data: mujoco.MjData | None = None,
) -> list[np.ndarray]:
    """Render one RGB frame (height, width, 3) uint8 per snapshot.

    A snapshot is ``qpos`` (``model.nq``,) or ``(qpos, mocap_pos)`` with mocap_pos
    (``model.nmocap``, 3). ``data`` is used as scratch (a fresh ``MjData`` by default).
    """
    data = mujoco.MjData(model) if data is None else data
    cam = camera.mjv_camera()
    frames = []
    with _renderer(model, width, height) as renderer:
        for i, snap in enumerate(snapshots):
            qpos, mocap = (snap if isinstance(snap, tuple) else (snap, None))
            qpos = np.asarray(qpos, dtype=float)
            if qpos.shape != (model.nq,):
                raise EvaluationError("render_qpos_frames", f"snapshots[{i}]", f"qpos of shape ({model.nq},)", f"shape {qpos.shape}")
            data.qpos[:] = qpos
            if mocap is not None:
                mocap = np.asarray(mocap, dtype=float)
                if mocap.shape != (model.nmocap, 3):
                    raise EvaluationError("render_qpos_frames", f"snapshots[{i}]", f"mocap_pos of shape ({model.nmocap}, 3)", f"shape {mocap.shape}")
                data.mocap_pos[:] = mocap
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())
    return frames


def render_callback_frames(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    advance: Callable[[int], Any],
    n_frames: int,
    *,
    width: int = 320,
    height: int = 240,
    camera: CameraSpec = CameraSpec(),
) -> list[np.ndarray]:
    """Call ``advance(k)`` then render ``data``, for k = 0 .. n_frames - 1."""
    if int(n_frames) < 1:
        raise EvaluationError("render_callback_frames", "n_frames", "at least 1", str(n_frames))
    cam = camera.mjv_camera()
    frames = []
    with _renderer(model, width, height) as renderer:
        for k in range(int(n_frames)):
            advance(k)
            renderer.update_scene(data, camera=cam)
            frames.append(renderer.render().copy())
    return frames


def mp4_available() -> bool:
    """True when imageio with an ffmpeg binary (imageio-ffmpeg) can write MP4."""
    return importlib.util.find_spec("imageio") is not None and importlib.util.find_spec("imageio_ffmpeg") is not None


def write_video(
    frames: Sequence[np.ndarray],
    path: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    format: VideoFormat = "auto",
) -> Path:
    """Write frames; return the path written (its suffix says the format chosen).

    ``auto``: MP4 when :func:`mp4_available`, else GIF. ``path``'s suffix is replaced by
    the format's (``.mp4``, ``.gif``); ``png`` writes ``<path stem>/frame_00000.png``...
    and returns the folder.
    """
    if not frames:
        raise EvaluationError("write_video", "frames", "at least one frame", "none")
    first = np.asarray(frames[0])
    for i, f in enumerate(frames):
        if np.asarray(f).shape != first.shape or first.ndim != 3 or first.shape[2] != 3 or np.asarray(f).dtype != np.uint8:
            raise EvaluationError("write_video", f"frames[{i}]", f"uint8 RGB of shape {first.shape} like frames[0]", f"{np.asarray(f).dtype} {np.asarray(f).shape}")
    if not fps > 0:
        raise EvaluationError("write_video", "fps", "a positive frame rate", str(fps))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if format == "auto":
        format = "mp4" if mp4_available() else "gif"
    if format == "mp4":
        import imageio.v2 as imageio  # optional dependency

        out = path.with_suffix(".mp4")
        with imageio.get_writer(out, fps=fps, codec="libx264", macro_block_size=1) as writer:
            for f in frames:
                writer.append_data(np.asarray(f))
        return out
    from PIL import Image

    if format == "gif":
        out = path.with_suffix(".gif")
        images = [Image.fromarray(np.asarray(f)) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)), loop=0)
        return out
    if format == "png":
        folder = path.with_suffix("")
        folder.mkdir(parents=True, exist_ok=True)
        for k, f in enumerate(frames):
            Image.fromarray(np.asarray(f)).save(folder / f"frame_{k:05d}.png")
        return folder
    raise EvaluationError("write_video", "format", "'auto', 'mp4', 'gif' or 'png'", repr(format))
