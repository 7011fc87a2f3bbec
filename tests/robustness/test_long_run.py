"""Short version of ``benchmarks/bench_long_run.py``: repeated pick-and-place in one
process shows no drift of the closed-chain error, no memory growth and no tick-time
change from run to run (the 30-minute version is the benchmark)."""

from __future__ import annotations

import gc
import tracemalloc

import numpy as np

from qpdual.sim.closed_loop import ClosedLoop, RunOptions
from qpdual.sim.runner import load_skills
from qpdual.sim.tasks import load_task


def test_four_repeated_pick_and_places_do_not_drift_grow_or_slow_down(library):
    task = load_task("pick_and_place")
    tracemalloc.start()
    chain, heap, tick, goal = [], [], [], []
    try:
        for _ in range(4):
            log = ClosedLoop(task, load_skills(task, library), RunOptions()).run().log
            gc.collect()
            heap.append(tracemalloc.get_traced_memory()[0])
            held = np.isfinite(log.chain_position_err)
            chain.append(float(log.chain_position_err[held].max()))
            tick.append(float(np.median(log.tick_time)))
            goal.append(float(np.linalg.norm(log.parcel_position[-1] - np.asarray(task.goal.position))))
            assert not log.dropped.any()
    finally:
        tracemalloc.stop()
    # deterministic physics and control: the closed-chain error repeats to 1 um
    assert np.ptp(chain) < 1e-6, chain
    assert np.ptp(goal) < 1e-6, goal
    # after the first run (imports, caches) the traced heap stays within 256 kB:
    # a leak of one run's log (6 s x 100 Hz of poses, ~1 MB) would show
    assert max(heap[1:]) - heap[1] < 256 * 1024, heap
    # tick time: the later runs' median within 50 % of the first's (shared, noisy cores)
    assert max(tick[1:]) < 1.5 * tick[0] + 2e-4, tick
