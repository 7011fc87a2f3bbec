"""Learning-module speed: qpdual vs movement_primitives, side by side, same demonstration, one run.

    python benchmarks/bench_skills.py [--repeats 30] [--json out.json]

Phases: fit of a 1000-sample 3-D demonstration (50 basis functions per dimension), a full
roll-out (1000 steps of 2 ms), and one DMP step with the obstacle coupling term (one point
obstacle). movement_primitives (pip ``movement-primitives``, the ``bench`` extra) is imported
lazily. Reports medians and p95 in microseconds, and the ratio movement_primitives / qpdual
(> 1: qpdual is faster). Targets: fit no slower than movement_primitives; step <= 20 us.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np

from qpdual.skills.demonstrator import minimum_jerk
from qpdual.skills.dmp import DMP
from qpdual.skills.obstacle_avoidance import ObstacleAvoidance

N, DURATION, N_BASIS = 1000, 2.0, 50
OBSTACLE = np.array([0.31, 0.0, 0.12])


def demonstration() -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, DURATION, N)
    mj = minimum_jerk(t / DURATION)
    start, goal = np.array([0.30, -0.15, 0.05]), np.array([0.30, 0.15, 0.05])
    y = start + mj[:, None] * (goal - start) + (np.sin(np.pi * mj) ** 2)[:, None] * np.array([0.0, 0.0, 0.06])
    return t, y


def timed(fn, repeats: int, inner: int = 1) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner * 1e6)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--json", help="also save the results here")
    args = parser.parse_args()
    t, y = demonstration()
    dt = float(t[1] - t[0])
    results: dict[str, dict[str, list[float]]] = {}

    # --- qpdual
    dmp = DMP(3, N_BASIS)
    results["fit"] = {"qpdual": timed(lambda: dmp.fit(t, y), args.repeats)}
    dmp.fit(t, y)
    results["rollout"] = {"qpdual": timed(lambda: dmp.rollout(dt, DURATION), args.repeats)}
    coupling = ObstacleAvoidance(1000.0, 20.0 / math.pi).coupling_for(OBSTACLE)
    dmp.reset()

    def q_step() -> None:
        if dmp.t > 0.9 * DURATION:
            dmp.reset()
        dmp.step(dt, coupling=coupling)

    results["step+obstacle"] = {"qpdual": timed(q_step, args.repeats, inner=1000)}

    # --- movement_primitives
    try:
        from movement_primitives.dmp import DMP as MPDMP
        from movement_primitives.dmp import CouplingTermObstacleAvoidance3D
    except ImportError:
        print("movement_primitives not installed (pip install movement-primitives): qpdual figures only")
        mp = None
    else:
        mp = MPDMP(n_dims=3, execution_time=DURATION, dt=dt, n_weights_per_dim=N_BASIS)
        results["fit"]["movement_primitives"] = timed(lambda: mp.imitate(t, y), args.repeats)
        mp.imitate(t, y)
        mp.configure(start_y=y[0], goal_y=y[-1])
        results["rollout"]["movement_primitives"] = timed(lambda: mp.open_loop(), args.repeats)
        mp_coupling = CouplingTermObstacleAvoidance3D(OBSTACLE, gamma=1000.0, beta=20.0 / math.pi)
        mp.reset()
        state = {"y": y[0].copy(), "yd": np.zeros(3), "i": 0}

        def m_step() -> None:
            if state["i"] > 0.9 * N:
                mp.reset()
                state.update(y=y[0].copy(), yd=np.zeros(3), i=0)
            state["y"], state["yd"] = mp.step(state["y"], state["yd"], coupling_term=mp_coupling)
            state["i"] += 1

        results["step+obstacle"]["movement_primitives"] = timed(m_step, args.repeats, inner=200)

    print(f"DMP benchmark: {N}-sample 3-D demonstration, {N_BASIS} basis functions/dim, dt {dt * 1e3:.2f} ms, "
          f"{args.repeats} repeats (times in microseconds)")
    print(f"{'phase':<15}{'qpdual median':>15}{'p95':>10}{'m_p median':>14}{'p95':>10}{'ratio m_p/qpdual':>18}")
    summary = {}
    for phase, by_lib in results.items():
        q = by_lib["qpdual"]
        qm, qp = statistics.median(q), float(np.percentile(q, 95))
        row = f"{phase:<15}{qm:>15.1f}{qp:>10.1f}"
        summary[phase] = {"qpdual_median_us": qm, "qpdual_p95_us": qp}
        if "movement_primitives" in by_lib:
            m = by_lib["movement_primitives"]
            mm, mp95 = statistics.median(m), float(np.percentile(m, 95))
            row += f"{mm:>14.1f}{mp95:>10.1f}{mm / qm:>17.1f}x"
            summary[phase].update(movement_primitives_median_us=mm, movement_primitives_p95_us=mp95, ratio=mm / qm)
        print(row)
    step = summary["step+obstacle"]["qpdual_median_us"]
    print(f"target: step with obstacle coupling <= 20 us: {'met' if step <= 20 else 'NOT met'} ({step:.1f} us)")
    if "ratio" in summary["fit"]:
        print(f"target: fit no slower than movement_primitives: {'met' if summary['fit']['ratio'] >= 1 else 'NOT met'}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(summary, f, indent=1)


if __name__ == "__main__":
    main()
