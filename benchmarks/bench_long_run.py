"""Long run: repeated pick-and-place for a given simulated duration (default 30 min).

    python benchmarks/bench_long_run.py [--minutes 30] [--block 10] [--task pick_and_place] [--json out.json] [--no-heap]

Each run is the full task (approach .. retreat) on a fresh closed loop in the same
process, with the same skill library. Per block of runs it prints the closed-chain error
(max and RMS over the held ticks), the traced Python heap (tracemalloc, current and
peak) and the process RSS, and the tick time (median, p99). A drift shows as a trend
across blocks; the last line fits a line through the per-run figures and prints the
slope per hour of simulated time.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import tempfile
import time
import tracemalloc

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def one_run(task, library):
    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.runner import load_skills

    result = ClosedLoop(task, load_skills(task, library), RunOptions()).run()
    log = result.log
    chain = log.chain_position_err[np.isfinite(log.chain_position_err)]
    return {
        "sim_s": result.sim_time, "wall_s": result.wall_time,
        "chain_max_m": float(chain.max()), "chain_rms_m": float(np.sqrt(np.mean(chain ** 2))),
        "tick_median_s": float(np.median(log.tick_time)), "tick_p99_s": float(np.percentile(log.tick_time, 99)),
        "goal_error_m": float(np.linalg.norm(log.parcel_position[-1] - np.asarray(task.goal.position))),
        "dropped": bool(log.dropped.any()), "safe_stop": log.metadata.extra["safe_stop"],
    }


def long_run(minutes: float, block: int, task_name: str = "pick_and_place", library_folder: str | None = None,
             out=sys.stdout, heap: bool = True) -> dict:
    from qpdual.sim.runner import task_skill_names
    from qpdual.sim.tasks import load_task
    from qpdual.skills.bundled import ensure_library

    task = load_task(task_name)
    folder = library_folder or tempfile.mkdtemp(prefix="qpdual_long_run_")
    library = ensure_library(folder, task_skill_names(task))
    n_runs = max(1, int(np.ceil(minutes * 60.0 / task.duration)))
    if heap:  # tracing every allocation slows the loop about 8x: optional for long runs
        tracemalloc.start()
    runs, blocks = [], []
    print(f"long run: {n_runs} x {task.name} ({task.duration:.1f} s each, {n_runs * task.duration / 60:.1f} min "
          f"simulated), blocks of {block}", file=out)
    print(f"{'runs':>9} {'sim min':>8} {'chain max':>10} {'chain rms':>10} {'heap':>9} {'heap peak':>10} "
          f"{'RSS':>9} {'tick med':>9} {'tick p99':>9} {'fails':>6}", file=out, flush=True)
    start = time.perf_counter()
    for i in range(n_runs):
        r = one_run(task, library)
        gc.collect()
        r["heap_bytes"], r["heap_peak_bytes"] = tracemalloc.get_traced_memory() if heap else (0, 0)
        r["rss_bytes"] = rss_bytes()
        runs.append(r)
        if (i + 1) % block == 0 or i + 1 == n_runs:
            b = runs[-((i % block) + 1):]
            row = {
                "runs": f"{i + 2 - len(b)}-{i + 1}", "sim_min": sum(x["sim_s"] for x in runs) / 60,
                "chain_max_m": max(x["chain_max_m"] for x in b), "chain_rms_m": float(np.mean([x["chain_rms_m"] for x in b])),
                "heap_bytes": b[-1]["heap_bytes"], "heap_peak_bytes": max(x["heap_peak_bytes"] for x in b),
                "rss_bytes": b[-1]["rss_bytes"], "tick_median_s": float(np.median([x["tick_median_s"] for x in b])),
                "tick_p99_s": float(np.median([x["tick_p99_s"] for x in b])),
                "failures": sum(x["dropped"] or x["goal_error_m"] > 0.01 for x in b),
            }
            blocks.append(row)
            print(f"{row['runs']:>9} {row['sim_min']:8.1f} {1e3 * row['chain_max_m']:7.3f} mm {1e3 * row['chain_rms_m']:7.3f} mm "
                  f"{row['heap_bytes'] / 2**20:6.2f} MB {row['heap_peak_bytes'] / 2**20:7.2f} MB {row['rss_bytes'] / 2**20:6.0f} MB "
                  f"{1e3 * row['tick_median_s']:6.3f} ms {1e3 * row['tick_p99_s']:6.3f} ms {row['failures']:>6}",
                  file=out, flush=True)
    if heap:
        tracemalloc.stop()
    hours = np.cumsum([x["sim_s"] for x in runs]) / 3600.0
    trends = {key: trend(hours, [x[key] for x in runs]) for key in
              ("chain_max_m", "chain_rms_m", "heap_bytes", "rss_bytes", "tick_median_s")}
    print("trend per simulated hour (least squares over runs): "
          f"chain max {1e3 * trends['chain_max_m']:+.4f} mm/h, chain rms {1e3 * trends['chain_rms_m']:+.4f} mm/h, "
          f"heap {trends['heap_bytes'] / 2**20:+.3f} MB/h, RSS {trends['rss_bytes'] / 2**20:+.2f} MB/h, "
          f"tick median {1e3 * trends['tick_median_s']:+.4f} ms/h; wall {time.perf_counter() - start:.0f} s", file=out)
    return {"task": task.name, "runs": runs, "blocks": blocks, "trend_per_hour": trends}


def trend(x, y) -> float:
    """Least-squares slope of y over x (0 for fewer than 2 points)."""
    if len(x) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(x, dtype=float), np.asarray(y, dtype=float), 1)[0])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated minutes (default 30)")
    parser.add_argument("--block", type=int, default=10, help="runs per printed block")
    parser.add_argument("--task", default="pick_and_place", help="task file or bundled task name")
    parser.add_argument("--library", help="skill library folder (default: a fresh temporary one)")
    parser.add_argument("--json", help="write the per-run and per-block figures here")
    parser.add_argument("--no-heap", action="store_true",
                        help="skip tracemalloc (RSS only; the loop runs at full speed)")
    args = parser.parse_args(argv)
    if not args.minutes > 0 or args.block < 1:
        parser.error("--minutes must be > 0 and --block >= 1")
    result = long_run(args.minutes, args.block, args.task, args.library, heap=not args.no_heap)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
