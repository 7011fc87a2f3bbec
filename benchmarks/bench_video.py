"""Benchmark of the video: render rate, encoding, render time against the closed loop's.

Run:  MUJOCO_GL=egl python benchmarks/bench_video.py [--robot icub-official --robot icub]
      [--repeats 3] [--task pick_and_place] [--figures] [--json out.json]

For each ``--robot`` (default: icub-official, then icub): the closed-loop run of ``--task``
(``--repeats`` times: its wall time is the median), then its video at 25 frames per
simulated second, as ``qpdual run --video`` writes it, at 320x240 and 640x480, each way
``--repeats`` times, interleaved (the machine is shared: medians, not means):

- ``before``: :data:`FULL_DETAIL` (the model's meshes and primitives as they are), all
  frames rendered first, then encoded with x264's default preset (medium): how qpdual
  rendered until this benchmark's changes;
- ``after``: what ``qpdual run --video`` does now (:func:`render_video_file`):
  :data:`VIDEO_DETAIL` (meshes decimated to 20 000 triangles, primitives at 16 slices by 8
  stacks), frames streamed into ffmpeg while it encodes, x264 ``veryfast``;
- ``after, 10k triangles``: a smaller mesh budget (render only; robots with meshes);
- ``robot meshes not drawn``: the rest of the frame alone (render only; the lower bound of
  decimation; robots with meshes);
- ``MuJoCo defaults``: shadows, reflections, 4x multisampling, full detail (10 frames).

Columns: frames/s of rendering alone; render [s] of the whole video; video [s] until the
file is closed (render + what the encoding adds); video / closed loop. ``--figures`` also
times ``qpdual figures`` from an empty skill library (the first ``--robot`` for
fig:icub_results).

Tried and left out (measured with one-off scripts on this machine, icub-official, 151
frames): rendering in a thread beside Python work does not overlap (MuJoCo's rendering
holds the GIL: 1.6 s + 1.7 s took 3.3 s); splitting the frames over two processes renders
1.4-1.5x faster at load average < 1 but not at all at 4.5-5.5, and each process costs
0.6 s to start; rendering in a child process while ``qpdual run`` draws the report's plots
took 11.2 s against 11.2 s in-process at load 5.7 (12.6 s against 11.3 s at 5.5, 640x480).
MuJoCo's skybox, haze and fog flags, a coarser floor grid and one light less changed a
640x480 frame by 10-15 %, within the machine's noise. 10 000 mesh triangles instead of
20 000 render 1.2-1.3x faster, with visibly coarser shells.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from qpdual.evaluation.video import (  # noqa: E402
    CAMERAS,
    FULL_DETAIL,
    VIDEO_DETAIL,
    X264_PRESET,
    RenderDetail,
    render_qpos_frames,
    render_video_file,
    simplification_available,
    write_video,
)
from qpdual.sim.options import RunOptions  # noqa: E402
from qpdual.sim.runner import VideoOptions, run_task, snapshot_stride  # noqa: E402

SIZES = ((320, 240), (640, 480))


def _before(model, snaps, width, height, path) -> tuple[float, float]:
    """Full meshes, frames collected, then encoded with x264's default preset."""
    start = time.perf_counter()
    frames = render_qpos_frames(model, snaps, width=width, height=height, camera="front", detail=FULL_DETAIL)
    rendered = time.perf_counter()
    write_video(frames, path, fps=25.0, preset="medium")
    return rendered - start, time.perf_counter() - start


def _after(model, snaps, width, height, path) -> tuple[float, float]:
    written = render_video_file(model, snaps, path, width=width, height=height, camera="front", fps=25.0)
    return written.render_s, written.total_s


def _render_only(model, snaps, width, height, detail: RenderDetail) -> tuple[float, float]:
    start = time.perf_counter()
    render_qpos_frames(model, snaps, width=width, height=height, camera="front", detail=detail)
    elapsed = time.perf_counter() - start
    return elapsed, elapsed


def _mujoco_defaults(model, snaps, width, height) -> tuple[float, float]:
    """MuJoCo's default render settings (shadows, reflections, 4x multisampling), full meshes."""
    saved = model.vis.quality.offsamples
    model.vis.quality.offsamples = 4
    model.vis.global_.offwidth, model.vis.global_.offheight = (max(model.vis.global_.offwidth, width),
                                                              max(model.vis.global_.offheight, height))
    data = mujoco.MjData(model)
    cam = CAMERAS["front"].mjv_camera()
    try:
        with mujoco.Renderer(model, height=height, width=width) as renderer:
            start = time.perf_counter()
            for q, m in snaps:
                data.qpos[:], data.mocap_pos[:] = q, m
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                renderer.render()
            elapsed = time.perf_counter() - start
    finally:
        model.vis.quality.offsamples = saved
    return elapsed, elapsed


def _meshes_hidden(model, snaps, width, height) -> tuple[float, float]:
    """qpdual's settings with the robot's visual meshes (geom group 1) not drawn: what the
    rest of the frame costs (table, floor, parcel, the collision-free pads; the lower bound)."""
    from qpdual.evaluation.video import _renderer

    data = mujoco.MjData(model)
    cam = CAMERAS["front"].mjv_camera()
    option = mujoco.MjvOption()
    option.geomgroup[1] = 0
    with _renderer(model, width, height) as renderer:
        start = time.perf_counter()
        for q, m in snaps:
            data.qpos[:], data.mocap_pos[:] = q, m
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam, scene_option=option)
            renderer.render()
        elapsed = time.perf_counter() - start
    return elapsed, elapsed


def _visual_faces(model) -> int:
    meshes = {int(model.geom_dataid[g]) for g in range(model.ngeom)
              if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and not model.geom_contype[g]}
    return int(sum(model.mesh_facenum[i] for i in meshes))


def _bench_robot(robot: str, task: str, repeats: int, tmp_path: Path) -> dict:
    walls = []
    for _ in range(repeats):
        outcome = run_task(task, tmp_path / "skills", plots=False, options=RunOptions(robot=robot))
        walls.append(outcome.result.wall_time)
    r = outcome.result
    closed_loop = statistics.median(walls)
    model = outcome.model
    dt = float(r.log.t[1] - r.log.t[0])
    every, _ = snapshot_stride(dt, VideoOptions().fps)  # as qpdual run --video takes them
    snaps = list(zip(r.qpos_trace[::every], r.mocap_trace[::every]))
    faces = _visual_faces(model)
    ways = {
        "before (full detail, collect, x264 medium)": lambda w, h, p: _before(model, snaps, w, h, p),
        f"after (video detail, streamed, x264 {X264_PRESET})": lambda w, h, p: _after(model, snaps, w, h, p),
    }
    if faces:
        ways["after, 10k triangles (render only)"] = lambda w, h, p: _render_only(
            model, snaps, w, h, RenderDetail(mesh_faces=10_000, slices=16, stacks=8))
        ways["robot meshes not drawn (render only; lower bound)"] = lambda w, h, p: _meshes_hidden(model, snaps, w, h)
    ways["MuJoCo defaults (shadows, 4x MSAA; 10 frames)"] = lambda w, h, p: _mujoco_defaults(model, snaps[:10], w, h)
    times: dict[tuple[str, int, int], list[tuple[float, float]]] = {}
    for rep in range(repeats):
        for width, height in SIZES:
            for name, way in ways.items():  # interleaved: a load burst hits every way alike
                times.setdefault((name, width, height), []).append(way(width, height, tmp_path / f"v{rep}"))
    rows = []
    for (name, width, height), runs in times.items():
        n = 10 if name.startswith("MuJoCo") else len(snaps)
        render_s = statistics.median(t[0] for t in runs)
        total_s = statistics.median(t[1] for t in runs)
        whole = name.startswith(("before", "after ("))
        rows.append({"way": name, "size": f"{width}x{height}", "frames_per_s": round(n / render_s, 1),
                     "render_s": round(render_s, 2), "video_s": round(total_s, 2) if whole else None,
                     "video_over_closed_loop": round(total_s / closed_loop, 2) if whole else None})
    return {"robot": robot, "closed_loop_wall_s": [round(w, 3) for w in walls], "closed_loop_median_s":
            round(closed_loop, 3), "simulated_s": round(r.sim_time, 3), "frames": len(snaps),
            "visual_mesh_triangles": faces, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--robot", action="append", help="robot description (repeatable; default icub-official, icub)")
    parser.add_argument("--task", default="pick_and_place")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--figures", action="store_true", help="also time qpdual figures from an empty library")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args()
    robots = args.robot or ["icub-official", "icub"]
    results: dict = {"task": args.task, "repeats": args.repeats, "video_detail": VIDEO_DETAIL.__dict__,
                     "x264_preset": X264_PRESET, "decimation_installed": simplification_available(),
                     "load_average_start": os.getloadavg(), "robots": []}
    with tempfile.TemporaryDirectory() as tmp:
        for robot in robots:
            results["robots"].append(_bench_robot(robot, args.task, args.repeats, Path(tmp)))
        if args.figures:
            from qpdual.evaluation.figures import write_figures

            t0 = time.perf_counter()
            write_figures(Path(tmp) / "figures", Path(tmp) / "fresh_skills", robot=robots[0])
            results["figures_from_empty_library_s"] = round(time.perf_counter() - t0, 1)
    results["load_average_end"] = os.getloadavg()
    for res in results["robots"]:
        print(f"\n{args.task} on {res['robot']}: {res['simulated_s']} s simulated, closed loop "
              f"{res['closed_loop_median_s']:.2f} s (median of {args.repeats}: {res['closed_loop_wall_s']}), "
              f"{res['frames']} video frames at 25 fps, {res['visual_mesh_triangles']} visual mesh triangles")
        print(f"{'way':<52} {'size':>8} {'frames/s':>9} {'render s':>9} {'video s':>8} {'video/loop':>10}")
        for row in res["rows"]:
            video = "-" if row["video_s"] is None else f"{row['video_s']:.2f}"
            ratio = "-" if row["video_over_closed_loop"] is None else f"{row['video_over_closed_loop']:.2f}"
            print(f"{row['way']:<52} {row['size']:>8} {row['frames_per_s']:>9.1f} {row['render_s']:>9.2f} "
                  f"{video:>8} {ratio:>10}")
    if "figures_from_empty_library_s" in results:
        print(f"\nqpdual figures --robot {robots[0]} from an empty library: {results['figures_from_empty_library_s']} s")
    print(f"load average (1, 5, 15 min) at start {results['load_average_start']}, end {results['load_average_end']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
