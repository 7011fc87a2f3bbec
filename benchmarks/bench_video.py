"""Benchmark of the video and the figures: render rate, encoding, and ``qpdual figures``.

Run:  MUJOCO_GL=egl python benchmarks/bench_video.py [--size 640x480] [--frames 100]

- frames per second of :func:`qpdual.evaluation.video.render_qpos_frames` for each camera
  preset, as qpdual renders (no shadows, no reflections, no multisampling) and with
  MuJoCo's defaults (shadows, reflections, 4x multisampling), on the states of one
  ``pick_and_raise_obstacle`` run;
- the closed loop's wall time for the same run (what the render cost is compared with),
  and the MP4 encoding time;
- ``qpdual figures`` from an empty skill library (learning included).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from qpdual.evaluation.video import CAMERAS, parse_size, render_qpos_frames, write_video  # noqa: E402
from qpdual.sim.runner import run_task  # noqa: E402


def _defaults_fps(model, snaps, width, height, camera) -> float:
    """MuJoCo's default render settings (shadows, reflections, 4x multisampling)."""
    model.vis.quality.offsamples = 4
    data = mujoco.MjData(model)
    cam = CAMERAS[camera].mjv_camera()
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        start = time.perf_counter()
        for q, m in snaps:
            data.qpos[:], data.mocap_pos[:] = q, m
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            renderer.render()
        return len(snaps) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    width, height = parse_size(args.size)
    results = {"size": f"{width}x{height}"}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        outcome = run_task("pick_and_raise_obstacle", Path(tmp) / "skills", plots=False)
        r = outcome.result
        results["closed_loop_wall_s"] = round(r.wall_time, 3)
        results["simulated_s"] = round(r.sim_time, 3)
        every = max(1, len(r.qpos_trace) // args.frames)
        snaps = list(zip(r.qpos_trace[::every], r.mocap_trace[::every]))[: args.frames]
        for camera in CAMERAS:
            t0 = time.perf_counter()
            frames = render_qpos_frames(outcome.model, snaps, width=width, height=height, camera=camera)
            results[f"fps_{camera}"] = round(len(frames) / (time.perf_counter() - t0), 1)
        t0 = time.perf_counter()
        path = write_video(frames, Path(tmp) / "run")
        results["encode_s"] = round(time.perf_counter() - t0, 3)
        results["container"] = path.suffix
        results["fps_front_mujoco_defaults"] = round(_defaults_fps(outcome.model, snaps[:20], width, height, "front"), 1)
        results["render_s_per_simulated_s_at_25fps"] = round(25.0 / results["fps_front"], 3)
        from qpdual.evaluation.figures import write_figures

        t0 = time.perf_counter()
        write_figures(Path(tmp) / "figures", Path(tmp) / "fresh_skills")
        results["figures_from_empty_library_s"] = round(time.perf_counter() - t0, 1)
        results["total_s"] = round(time.perf_counter() - start, 1)
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
