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

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from qpdual.evaluation import Metrics, Report, compute_metrics, write_report
from qpdual.sim.closed_loop import ClosedLoop, RunOptions, RunResult
from qpdual.sim.tasks import Task, load_task
from qpdual.skills.bundled import ensure_library
from qpdual.skills.library import SkillLibrary
from qpdual.skills.make_bundled_demos import bundled_demonstration

#: The demonstration each task-dynamics skill was taught from (for the similarity).
SKILL_DEMONSTRATION = {"pick_and_place": "pick_and_place.csv", "pick_and_raise": "pick_and_raise.csv"}

Log = Callable[[str], None]



def task_skill_names(task: Task) -> list[str]:
    s = task.skills
    return [n for n in (s.task_dynamics, s.obstacle_avoidance, s.grasp_force, s.grasp_distance) if n]


def load_skills(task: Task, library: SkillLibrary) -> dict[str, Any]:
    s = task.skills
    return {
        "task_dynamics": library.load(s.task_dynamics),
        "obstacle_avoidance": library.load(s.obstacle_avoidance) if s.obstacle_avoidance else None,
        "grasp_force": library.load(s.grasp_force) if s.grasp_force else None,
        "grasp_distance": library.load(s.grasp_distance) if s.grasp_distance else None,
    }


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
    files = write_rollouts(rollouts, out, title=f"{task.name}: object frame roll-outs")
    lines = [f"qpdual run '{task.name}': {len(rollouts)} object-frame roll-outs (no robot)", "",
             f"{'roll-out':<20}{'final error':>12}{'closest to obstacle':>21}"]
    for r in rollouts:
        clearance = "-" if not np.isfinite(r.min_clearance) else f"{1e3 * r.min_clearance:.1f} mm"
        lines.append(f"{r.name:<20}{1e3 * np.linalg.norm(r.position[-1] - r.goal):>9.2f} mm{clearance:>21}")
    lines += ["", f"figure: {files['figure']}", f"data:   {files['data']}"]
    return "\n".join(lines)


def run_task(task: Task | str | Path, library: str | Path, *, out: str | Path | None = None,
             options: RunOptions | None = None, video: bool = False, plots: bool = True,
             log: Log | None = None) -> TaskOutcome:
    """Run ``task`` (a :class:`Task`, a task file or a bundled task's name) with the skills
    of ``library`` (missing bundled skills are learned first); write the report to ``out``."""
    if not isinstance(task, Task):
        task = load_task(task)
    lib = ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1], log=log)
    loop = ClosedLoop(task, load_skills(task, lib), options)
    result = loop.run()
    demo = None
    demo_name = SKILL_DEMONSTRATION.get(task.skills.task_dynamics)
    if demo_name is not None:
        from qpdual.skills.demonstrations import load_demonstration
        from qpdual.skills.preprocessing import preprocess

        # as the skill learned it: outliers removed, proprioception noise filtered
        demo, _ = preprocess(load_demonstration(bundled_demonstration(demo_name)), cutoff_hz=5.0)
    metrics = compute_metrics(result.log, demonstration=demo, similarity_goal=np.asarray(task.goal.position))
    report = None
    video_path = None
    if out is not None:
        report = write_report(out, result.log, metrics, plots=plots)
        if video:
            video_path = render_video(loop, result, Path(out) / "run")
    return TaskOutcome(result, metrics, report, video_path, loop.scene.model)


def render_video(loop: ClosedLoop, result: RunResult, stem: Path, fps: int = 25) -> Path:
    """Render the run headless (``MUJOCO_GL=egl``) at ``fps`` frames per simulated second."""
    from qpdual.evaluation.video import CameraSpec, render_qpos_frames, write_video

    every = max(1, int(round(1.0 / (fps * loop.dt))))
    snapshots = [(q, m) for q, m in zip(result.qpos_trace[::every], result.mocap_trace[::every])]
    camera = CameraSpec(lookat=(-0.25, 0.0, 0.0), distance=1.0, azimuth=25.0, elevation=-30.0)
    frames = render_qpos_frames(loop.scene.model, snapshots, camera=camera)
    return write_video(frames, stem, fps=fps)
