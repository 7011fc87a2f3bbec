"""Learning module vs movement_primitives, side by side, same demonstrations, one run.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_skills.py [--repeats 30]
        [--seeds 5] [--json out.json]

Part 1, speed (below). Part 2, learning from noisy data (:func:`noise_benchmark`): five
demonstration shapes recorded at 100 Hz with 1 mm Gaussian noise, ``--seeds`` noise seeds each.
For each: the DMP fitted to the noise-free recording (the reference), qpdual without
preprocessing (``learn_dmp`` on the raw file), qpdual with the default preprocessing of
``qpdual learn dmp``, and movement_primitives 0.9.1 (``DMP.imitate`` on the raw file). Reported:
commanded peak acceleration and peak jerk of the roll-out (2 ms ticks) relative to the
reference's (targets <= 1.2x, <= 2x), the acceleration step at t = 0 (target: no more than the
reference's), reproduction RMSE against the noise-free path and against the recorded samples
(target: raw qpdual no worse than movement_primitives, default qpdual better), and fit time
(target <= 0.5x movement_primitives'; single-threaded BLAS, set the variables above).

Phases: fit of a 1000-sample 3-D demonstration (50 basis functions per dimension), a full
roll-out (1000 steps of 2 ms), and one DMP step with the obstacle coupling term (one point
obstacle). movement_primitives (pip ``movement-primitives``, the ``bench`` extra) is imported
lazily. Reports medians and p95 in microseconds, and the ratio movement_primitives / qpdual
(> 1: qpdual is faster). Targets: fit <= 0.5x movement_primitives' time; step <= 20 us.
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


# ----------------------------------------------------------------------------- noisy demonstrations
NOISE_STD, RATE_HZ = 1e-3, 100.0


def demonstration_shapes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Five noise-free demonstrations (t, y) at 100 Hz, at rest at both ends."""
    from qpdual.skills.demonstrator import ICUB_LIFT, ICUB_PICK_GOAL, ICUB_PICK_START, SyntheticDemonstrator, reach_path

    shapes = {}
    t = np.arange(int(2.5 * RATE_HZ) + 1) / RATE_HZ
    shapes["pick_and_place"] = (t, reach_path(t, ICUB_PICK_START, ICUB_PICK_GOAL, 2.5, ICUB_LIFT, 0.3))
    t = np.arange(int(2.0 * RATE_HZ) + 1) / RATE_HZ
    shapes["arc_lift"] = (t, reach_path(t, np.array([0.30, -0.15, 0.05]), np.array([0.30, 0.15, 0.05]), 2.0,
                                        np.array([0.0, 0.0, 0.06])))
    shapes["pick_and_raise"] = (t, reach_path(t, np.array([0.30, 0.0, 0.02]), np.array([0.25, 0.0, 0.17]), 2.0,
                                              np.array([0.03, 0.0, 0.0])))
    t = np.arange(int(1.2 * RATE_HZ) + 1) / RATE_HZ
    shapes["fast_straight"] = (t, reach_path(t, np.array([0.2, -0.1, 0.0]), np.array([0.35, 0.1, 0.1]), 1.2))
    demo, _, _ = SyntheticDemonstrator(0).obstacle_avoidance("reckless", np.array([0.31, 0.0, 0.12]), rate_hz=RATE_HZ)
    shapes["obstacle_detour"] = (demo.t, demo.position)
    return shapes


def _qpdual_rollout(dmp, dt: float = 2e-3):
    t, y, _, ydd = dmp.rollout(dt, dmp.demo_tau)
    acc = np.linalg.norm(ydd, axis=1)
    jerk = np.linalg.norm(np.diff(ydd, axis=0), axis=1) / dt
    return t, y, float(acc.max()), float(jerk.max()), float(acc[1])


def _rmse(t_ref: np.ndarray, y_ref: np.ndarray, t: np.ndarray, y: np.ndarray) -> float:
    at = np.column_stack([np.interp(t_ref, t, y[:, j]) for j in range(y.shape[1])])
    return float(np.sqrt(np.mean(np.sum((at - y_ref) ** 2, axis=1))))


def interleaved_best_ms(fns: dict, repeats: int) -> dict:
    """Best-of-``repeats`` time [ms] of each function, called in turn (so that a load on the machine
    hits all of them alike; the minimum is the least load-dependent estimate)."""
    best = {k: math.inf for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], (time.perf_counter() - t0) * 1e3)
    return best


def noise_benchmark(seeds: int, repeats: int) -> dict:
    """Part 2 (module doc); returns per-shape worst cases over the seeds (times: seed 0)."""
    from qpdual.skills.bundled import learn_args
    from qpdual.skills.learning import preprocess_for_kind
    from qpdual.skills.demonstrations import Demonstration
    from qpdual.skills.dmp import learn_dmp

    try:
        from movement_primitives.dmp import DMP as MPDMP
    except ImportError:
        MPDMP = None
    defaults = learn_args("dmp", None, "unused", "unused")
    out = {}
    for name, (t, truth) in demonstration_shapes().items():
        clean = learn_dmp(Demonstration(t=t, position=truth, source=f"{name} (noise-free)"), N_BASIS)
        _, _, acc0, jerk0, step0 = _qpdual_rollout(clean)
        rows = []
        times = {}
        for seed in range(seeds):
            noisy = truth + np.random.default_rng(seed).normal(0.0, NOISE_STD, truth.shape)
            demo = Demonstration(t=t, position=noisy, source=f"{name} seed {seed}")
            pre = preprocess_for_kind("dmp", demo, defaults)[0]
            row = {}
            for label, fitted in (("raw", learn_dmp(demo, N_BASIS)), ("default", learn_dmp(pre, N_BASIS))):
                rt, ry, acc, jerk, step = _qpdual_rollout(fitted)
                row[label] = {"acc_ratio": acc / acc0, "jerk_ratio": jerk / jerk0, "step0": step,
                              "rmse_truth_mm": _rmse(t, truth, rt, ry) * 1e3, "rmse_data_mm": _rmse(t, noisy, rt, ry) * 1e3}
            fns = {"raw": lambda: learn_dmp(demo, N_BASIS), "default": lambda: learn_dmp(pre, N_BASIS),
                   "preprocess": lambda: preprocess_for_kind("dmp", demo, defaults)}
            if MPDMP is not None:
                mp = MPDMP(n_dims=truth.shape[1], execution_time=float(t[-1]), dt=float(t[1] - t[0]), n_weights_per_dim=N_BASIS)
                mp.imitate(t, noisy)
                mp.configure(start_y=noisy[0], goal_y=noisy[-1])
                mt, my = mp.open_loop()
                mdd = np.gradient(np.gradient(my, mt, axis=0), mt, axis=0)
                row["movement_primitives"] = {
                    "acc_ratio": float(np.linalg.norm(mdd, axis=1).max()) / acc0,
                    "rmse_truth_mm": _rmse(t, truth, mt, my) * 1e3, "rmse_data_mm": _rmse(t, noisy, mt, my) * 1e3}
                fns["movement_primitives"] = lambda: mp.imitate(t, noisy)
            if seed == 0:
                times = interleaved_best_ms(fns, repeats)
            rows.append(row)
        worst = {"reference": {"peak_acc": acc0, "peak_jerk": jerk0, "step0": step0}}
        for label in rows[0]:
            worst[label] = {k: max(r[label][k] for r in rows) for k in rows[0][label]}
            worst[label]["fit_ms"] = times.get(label)
        worst["default"]["preprocess_ms"] = times["preprocess"]
        out[name] = worst
    return out


def print_noise_benchmark(res: dict, seeds: int) -> bool:
    """Print the table of part 2; returns whether every target is met."""
    print(f"\nNoisy demonstrations: {NOISE_STD * 1e3:g} mm noise at {RATE_HZ:g} Hz, {seeds} seeds, worst case over seeds; "
          "ratios to the DMP fitted to the noise-free recording")
    print(f"{'shape':<16}{'variant':<10}{'peak acc':>9}{'jerk':>7}{'a(0) m/s2':>11}{'RMSE truth':>11}{'RMSE data':>10}"
          f"{'fit ms':>8}")
    ok = fit_ok = True
    for name, r in res.items():
        ref = r["reference"]
        print(f"{name:<16}{'noise-free':<10}{1.0:>8.2f}x{1.0:>6.2f}x{ref['step0']:>11.2e}{'':>11}{'':>10}{'':>8}")
        for label, v in r.items():
            if label == "reference":
                continue
            short = {"movement_primitives": "m_p"}.get(label, label)
            jerk = f"{v['jerk_ratio']:>6.2f}x" if "jerk_ratio" in v else f"{'':>7}"
            step = f"{v['step0']:>11.2e}" if "step0" in v else f"{'':>11}"
            fit = f"{v['fit_ms']:>8.2f}" if v.get("fit_ms") is not None else f"{'':>8}"
            print(f"{'':<16}{short:<10}{v['acc_ratio']:>8.2f}x{jerk}{step}{v['rmse_truth_mm']:>9.2f}mm"
                  f"{v['rmse_data_mm']:>8.2f}mm{fit}")
        d = r["default"]
        ok &= d["acc_ratio"] <= 1.2 and d["jerk_ratio"] <= 2.0 and d["step0"] <= max(ref["step0"], 1e-9)
        if "movement_primitives" in r:
            m = r["movement_primitives"]
            ok &= r["raw"]["rmse_truth_mm"] <= m["rmse_truth_mm"] and d["rmse_truth_mm"] < m["rmse_truth_mm"]
            fit_ok &= r["raw"]["fit_ms"] <= 0.5 * m["fit_ms"] and d["fit_ms"] <= 0.5 * m["fit_ms"]
            print(f"{'':<16}fit time / m_p: raw {r['raw']['fit_ms'] / m['fit_ms']:.2f}, default {d['fit_ms'] / m['fit_ms']:.2f} "
                  f"(+ preprocessing {d['preprocess_ms']:.2f} ms: outlier filter)")
    print("targets (default: acc <= 1.2x, jerk <= 2x, a(0) <= noise-free fit's; RMSE raw <= m_p, default < m_p): "
          f"{'met' if ok else 'NOT met'}; fit time <= 0.5x m_p (best of the interleaved repeats): "
          f"{'met' if fit_ok else 'NOT met'}")
    return ok and fit_ok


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
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds per shape (part 2)")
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
        best = interleaved_best_ms({"qpdual": lambda: dmp.fit(t, y), "m_p": lambda: mp.imitate(t, y)}, args.repeats)
        share = best["qpdual"] / best["m_p"]
        summary["fit"].update(interleaved_best_qpdual_ms=best["qpdual"], interleaved_best_mp_ms=best["m_p"], share=share)
        print(f"target: fit <= 0.5x movement_primitives' (interleaved best of {args.repeats}: {best['qpdual']:.2f} ms vs "
              f"{best['m_p']:.2f} ms, {share:.2f}x): {'met' if share <= 0.5 else 'NOT met'}")
    noisy = noise_benchmark(args.seeds, max(10, args.repeats))
    print_noise_benchmark(noisy, args.seeds)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"speed": summary, "noisy": noisy}, f, indent=1)


if __name__ == "__main__":
    main()
