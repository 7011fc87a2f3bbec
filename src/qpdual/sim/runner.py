"""Run a task end to end: skill library, closed loop, evaluation, report (and video).

The three stages of the paper in one call (:func:`run_task`):

1. **learning**: the task's skills come from a skill library folder; any that is missing
   is learned from the bundled (synthetic) demonstrations first (:func:`ensure_library`),
   with the same code path as ``qpdual learn``;
2. **roll-out**: :class:`qpdual.sim.closed_loop.ClosedLoop` in MuJoCo;
3. **evaluation**: metrics, the similarity to the demonstration, the report folder
   naming the skill to reteach, and on request a headless video.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from qpdual.evaluation import Metrics, Report, compute_metrics, write_report
from qpdual.sim.closed_loop import ClosedLoop, RunOptions, RunResult
from qpdual.sim.tasks import Task, load_skills, load_task, task_skill_names  # noqa: F401 (re-exported)
from qpdual.skills.bundled import ensure_library
from qpdual.skills.make_bundled_demos import bundled_demonstration

#: The demonstration each task-dynamics skill was taught from (for the similarity).
SKILL_DEMONSTRATION = {"pick_and_place": "pick_and_place.csv", "pick_and_raise": "pick_and_raise.csv"}

Log = Callable[[str], None]



@dataclass
class TaskOutcome:
    result: RunResult
    metrics: Metrics
    report: Report | None
    video: Path | None = None
    model: Any = None  # the run's MjModel (for a replay in the viewer)


def run_object_frame(task: Task, library: str | Path, out: str | Path, *, log: Log | None = None) -> str:
    """The object-frame-only task (no robot): roll-outs, figure and data in ``out``;
    returns a summary table."""
    from qpdual.dual_arm.object_frame import object_frame_rollouts, write_rollouts

    lib = ensure_library(library, task_skill_names(task), log=log)
    skills = load_skills(task, lib)
    dmp = getattr(skills["task_dynamics"], "position", skills["task_dynamics"])
    rollouts = object_frame_rollouts(task, dmp, skills["obstacle_avoidance"])
    files = write_rollouts(rollouts, out, title=f"{task.name}: object frame roll-outs", parcel_size=task.parcel.size)
    lines = [f"qpdual run '{task.name}': {len(rollouts)} object-frame roll-outs (no robot)", "",
             f"{'roll-out':<20}{'final error':>12}{'closest to obstacle':>21}"]
    for r in rollouts:
        clearance = "-" if not np.isfinite(r.min_clearance) else f"{1e3 * r.min_clearance:.1f} mm"
        lines.append(f"{r.name:<20}{1e3 * np.linalg.norm(r.position[-1] - r.goal):>9.2f} mm{clearance:>21}")
    lines += ["", f"figure: {files['figure']}", f"data:   {files['data']}"]
    return "\n".join(lines)


#: Files of a previous run in the same folder that this run may not rewrite: removed
#: first, so that a rerun without ``--video`` leaves no old video beside new results.
STALE_OUTPUTS = ("run.mp4", "run.gif", "replay.html", "replay.npz", "report.html", "paths_views.png")


@dataclass(frozen=True)
class VideoOptions:
    """How to render a run's video: ``size`` (width, height) px, ``camera`` (a preset of
    :data:`qpdual.evaluation.video.CAMERAS` or a model camera's name), frames per
    simulated second, container (``auto``: MP4 when imageio-ffmpeg is installed, else GIF)."""

    size: tuple[int, int] = (640, 480)
    camera: str = "front"
    fps: int = 25
    format: str = "auto"


def remove_stale_outputs(out: str | Path) -> list[Path]:
    """Delete :data:`STALE_OUTPUTS` in ``out``; returns what was removed."""
    removed = []
    for name in STALE_OUTPUTS:
        path = Path(out) / name
        if path.is_file():
            path.unlink()
            removed.append(path)
    return removed


def check_offscreen_rendering() -> None:
    """Refuse a video before the run when MuJoCo cannot render: it was imported with the GLFW
    back end (``MUJOCO_GL`` unset) and there is no display. (Importing :mod:`qpdual.sim` first
    chooses EGL by itself; this is for a program that imported ``mujoco`` before.)"""
    import mujoco.gl_context

    backend = getattr(mujoco.gl_context, "GLContext", None)
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if backend is not None and backend.__module__ == "mujoco.glfw" and not display and sys.platform.startswith("linux"):
        raise ValueError("video: MuJoCo was imported with the GLFW back end (MUJOCO_GL unset) and there is no "
                         "display to render on: set MUJOCO_GL=egl (or osmesa) in the environment before "
                         "mujoco is first imported, e.g. MUJOCO_GL=egl python my_script.py")


def run_task(task: Task | str | Path, library: str | os.PathLike[str], *,
             out: str | os.PathLike[str] | None = None,
             options: RunOptions | None = None, video: bool | VideoOptions = False, plots: bool = True,
             log: Log | None = None, replay: bool = False) -> TaskOutcome:
    """Run ``task`` (a :class:`Task`, a task file or a bundled task's name) with the skills
    of ``library`` (missing bundled skills are learned first); write the report to ``out``.

    ``video``: ``True`` (default :class:`VideoOptions`) or the options; ``replay``: also
    write ``replay.html`` (needs the ``replay`` extra, viser) and embed it in report.html.
    ``out`` always gets ``replay.npz`` (the geometry's poses at 25 Hz, for ``qpdual replay``).
    """
    if not isinstance(task, Task):
        task = load_task(task)
    lib = ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1], log=log)
    loop = ClosedLoop(task, load_skills(task, lib), options)
    if video and out is not None:
        from qpdual.evaluation.video import camera_spec

        check_offscreen_rendering()
        camera_spec(video.camera if isinstance(video, VideoOptions) else "front", loop.scene.model)  # before moving
    result = loop.run()
    demo = None
    demo_name = SKILL_DEMONSTRATION.get(task.skills.task_dynamics)
    if demo_name is not None:
        from qpdual.skills.demonstrations import load_demonstration
        from qpdual.skills.preprocessing import preprocess

        # as the skill learned it: outliers removed, proprioception noise filtered
        demo, _ = preprocess(load_demonstration(bundled_demonstration(demo_name)), cutoff_hz=5.0)
    # the similarity is measured against what the skill in the library was taught from
    # (its demonstrations' stored spread: a retaught skill is judged by its own teacher)
    spread = lib.spread(task.skills.task_dynamics)
    similar_to = spread.trajectories() if spread is not None else demo
    metrics = compute_metrics(result.log, demonstration=similar_to,
                              similarity_goal=np.asarray(result.task.goal.position))
    report = None
    video_path = None
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        remove_stale_outputs(out)
        save_replay(loop, result, out / "replay.npz")
        if video:
            video_path = render_video(loop, result, out / "run", video if isinstance(video, VideoOptions) else None,
                                      log=log)
        report = write_report(out, result.log, metrics, plots=plots, demonstration=demo)
        if replay:
            from qpdual.evaluation.html_report import write_html_report
            from qpdual.evaluation.replay import write_replay_html

            write_replay_html(out)
            write_html_report(out)  # again, now with the replay embedded
    return TaskOutcome(result, metrics, report, video_path, loop.scene.model)


def snapshot_stride(dt: float, fps: float) -> tuple[int, float]:
    """Every how many ticks of ``dt`` [s] a frame is taken for ``fps`` frames per simulated
    second, and the rate that gives (the video is written at it, so that it plays in real
    time: 12 fps at 100 Hz is a frame every 8 ticks, 12.5 fps)."""
    every = max(1, int(round(1.0 / (fps * dt))))
    return every, 1.0 / (every * dt)


def _snapshots(
    loop: ClosedLoop,
    result: RunResult,
    fps: float,
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    every, _ = snapshot_stride(loop.dt, fps)
    snaps = [(q, m) for q, m in zip(result.qpos_trace[::every], result.mocap_trace[::every])]
    return result.log.t[::every], snaps


def save_replay(loop: ClosedLoop, result: RunResult, path: Path, fps: float = 25.0) -> Path:
    """The scene's geoms and their poses at ``fps`` (``replay.npz``; see
    :func:`qpdual.evaluation.video.geom_tracks`)."""
    from qpdual.evaluation.video import geom_tracks, save_geom_tracks

    t, snaps = _snapshots(loop, result, fps)
    return save_geom_tracks(path, t, geom_tracks(loop.scene.model, snaps))


def render_video(loop: ClosedLoop, result: RunResult, stem: Path, video: VideoOptions | int | None = None, *,
                 log: Log | None = None) -> Path:
    """Render the run headless (``MUJOCO_GL=egl``) with ``video``'s size, camera and rate
    (an int: the frame rate alone, as before :class:`VideoOptions`)."""
    import dataclasses

    from qpdual.evaluation.video import CAMERAS, render_video_file
    from qpdual.sim.tasks import task_frame

    if isinstance(video, int):
        video = dataclasses.replace(VideoOptions(), fps=video)
    video = video or VideoOptions()
    _, snapshots = _snapshots(loop, result, video.fps)
    camera: Any = video.camera
    if isinstance(camera, str) and camera in CAMERAS:  # the iCub's presets, on this robot
        camera = CAMERAS[camera].in_frame(*task_frame(loop.robot))
    written = render_video_file(loop.scene.model, snapshots, stem, width=video.size[0],
                                height=video.size[1], camera=camera,
                                fps=snapshot_stride(loop.dt, video.fps)[1],
                                format=video.format)  # type: ignore[arg-type]
    if log is not None:
        log(f"video: {written.frames} frames at {video.size[0]}x{video.size[1]} rendered at "
            f"{written.frames_per_second:.0f} frames/s ({written.render_s:.1f} s), written in "
            f"{written.total_s:.1f} s with the encoding")
    return written.path
