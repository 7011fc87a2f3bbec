"""Benchmark of the closed loop: MuJoCo physics plus the controller, no rendering.

Run:  python benchmarks/bench_closed_loop.py [--repeats 5] [--task pick_and_place_obstacle]

For each bundled robot task: the wall time of the closed loop (physics steps, sensing,
controller ticks, logging) over the task's simulated duration, as a real-time factor
(simulated seconds per wall second; median of ``--repeats`` runs, one core), and the share
of the wall time spent in ``mj_step`` and in the controller's ``step``. Also the physics
alone (the same number of ``mj_step`` calls on the same scene, no controller) for scale.
The issue's target: at least 10x faster than real time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import mujoco
import numpy as np

from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.runner import ensure_library, load_skills, task_skill_names
from qpdual.sim.tasks import load_task

TASKS = ("pick_and_place", "pick_and_place_obstacle", "pick_and_raise", "pick_and_raise_obstacle")


def run_once(task, library) -> dict[str, float]:
    loop = ClosedLoop(task, load_skills(task, library), RunOptions())
    result = loop.run()
    ticks = result.log.tick_time
    physics_steps = result.log.size * loop.n_sub
    # the physics alone, same scene and step count
    scene = loop.scene
    scene.reset(loop.q_start)
    t0 = time.perf_counter()
    for _ in range(physics_steps):
        mujoco.mj_step(scene.model, scene.data)
    physics = time.perf_counter() - t0
    return {
        "rtf": result.real_time_factor,
        "wall_s": result.wall_time,
        "sim_s": result.sim_time,
        "controller_share": float(np.sum(ticks)) / result.wall_time,
        "controller_tick_median_us": float(np.median(ticks)) * 1e6,
        "physics_only_rtf": result.sim_time / physics,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--task", action="append", help="task name (default: the four robot tasks)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    tasks = args.task or list(TASKS)
    with tempfile.TemporaryDirectory() as folder:
        names = sorted({n for t in tasks for n in task_skill_names(load_task(t))})
        library = ensure_library(folder, names)
        rows = {}
        for name in tasks:
            task = load_task(name)
            runs = [run_once(task, library) for _ in range(args.repeats)]
            rows[name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    print(f"closed loop, no rendering: median of {args.repeats} runs per task (one process, one core)")
    print(f"{'task':<26}{'sim [s]':>8}{'wall [s]':>9}{'x real time':>12}{'physics only':>13}"
          f"{'controller':>11}{'tick median':>12}")
    for name, r in rows.items():
        print(f"{name:<26}{r['sim_s']:>8.1f}{r['wall_s']:>9.2f}{r['rtf']:>11.1f}x{r['physics_only_rtf']:>12.1f}x"
              f"{100 * r['controller_share']:>10.0f}%{r['controller_tick_median_us']:>9.0f} us")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            json.dump(rows, stream, indent=1)


if __name__ == "__main__":
    main()
