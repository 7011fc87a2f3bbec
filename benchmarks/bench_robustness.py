"""Robustness targets of the grasp and the run outcome, one campaign per row, in one run.

    python benchmarks/bench_robustness.py --scenes 100     # every row, 400 default scenes
    python benchmarks/bench_robustness.py --rows default,widened --scenes 100

Each row is an ordinary ``qpdual campaign`` (the same code, the same seeds: the command it
equals is printed beside it), so a failing scene can be replayed with
``qpdual campaign TASK --scene-seed S --out DIR`` plus the row's options. The table gives,
per row: feasible successes, drops, obstacle contacts, NaN commands, crashes, and the safe
stops and refusals by reason; a row's target is printed next to it, and a row that misses
its target says so.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass

from qpdual.sim.campaign import parse_range_option, run_campaign
from qpdual.sim.faults import parse_fault_option

TASK = "pick_and_place_obstacle"
WIDE = ("parcel_mass=0.05:0.8", "parcel_width=0.18:0.30", "parcel_friction=0.4:1.2")


@dataclass(frozen=True)
class Row:
    name: str
    what: str
    ranges: tuple[str, ...] = ()
    faults: tuple[str, ...] = ()
    task: str = TASK
    min_success: float | None = None  # target success rate (None: not judged)
    note: str = ""


ROWS = (
    Row("default", "default ranges", min_success=0.995),
    Row("widened", "mass 0.05-0.8 kg, width 0.18-0.30 m, friction 0.4-1.2", WIDE, min_success=0.95),
    Row("beyond", "mass 0.8-1.5 kg, width 0.12-0.36 m, friction 0.2-0.4",
        ("parcel_mass=0.8:1.5", "parcel_width=0.12:0.36", "parcel_friction=0.2:0.4"),
        note="no drop, no contact: a refusal or a safe stop with its reason"),
    Row("dropout", "30 % random force dropout", faults=("force_dropout: {probability: 0.3}",), min_success=0.95),
    Row("loss", "both force readings lost 0.5 s mid-transport",
        faults=("force_loss: {start: [2.0, 3.0], duration: 0.5, palms: both}",), min_success=0.95),
    Row("dead", "force sensor dead from grasp to release",
        faults=("force_loss: {start: 1.0, duration: 3.5, palms: both}",), min_success=0.95),
    Row("qp_outage", "QP failing 0.5 s mid-transport", faults=("solver_failure: {start: [2.0, 3.0], duration: 0.5}",),
        note="0 drops; a recorded safe stop"),
    Row("qp_dead", "QP failing for good from mid-transport",
        faults=("solver_failure: {start: [2.0, 3.0], duration: 100.0}",),
        note="a recorded safe stop, the parcel held still, never dropped"),
    Row("late_obstacle", "obstacle appearing 5-15 mm ahead of the leading hand", ("obstacle_hand_gap=0.005:0.015",),
        note="0 contacts; a safe stop when avoidance is impossible"),
)


def command(row: Row, scenes: int, seed: int) -> str:
    parts = [f"qpdual campaign {row.task} --scenes {scenes} --seed {seed}"]
    parts += [f"--range {r}" for r in row.ranges]
    parts += [f"--fault '{f}'" for f in row.faults]
    return " ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=200, help="scenes per row (but the default row)")
    parser.add_argument("--default-scenes", type=int, default=400, help="scenes of the default row")
    parser.add_argument("--seed", type=int, default=11, help="campaign seed of every row")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rows", default=",".join(r.name for r in ROWS), help="comma-separated row names")
    parser.add_argument("--library", default="qpdual-skills", help="skill library (missing skills are learned)")
    parser.add_argument("--out", default="reports/bench_robustness", help="one campaign folder per row in here")
    args = parser.parse_args(argv)
    wanted = args.rows.split(",")
    unknown = sorted(set(wanted) - {r.name for r in ROWS})
    if unknown:
        parser.error(f"--rows: unknown {unknown}; expected names among {[r.name for r in ROWS]}")
    missed = 0
    print(f"| row | scenes | success | drops | contacts | NaN | crashes | stops and refusals | target |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in ROWS:
        if row.name not in wanted:
            continue
        scenes = args.default_scenes if row.name == "default" else args.scenes
        faults = tuple(parse_fault_option(f) for f in row.faults)
        ranges = tuple(parse_range_option(text) for text in row.ranges)
        start = time.perf_counter()
        result = run_campaign(row.task, scenes=scenes, seed=args.seed, library=args.library,
                              out=os.path.join(args.out, row.name), workers=args.workers, faults=faults,
                              cli_ranges=ranges)
        s = result.summary
        f = s["feasible"]
        stops = {**s.get("safe_stops_by_reason", {})}
        stops_text = ", ".join(f"{reason} {sum(by_phase.values())}" for reason, by_phase in sorted(stops.items())) or "none"
        ok = f["success_rate"]
        judged = row.min_success is not None
        hit = (not judged or ok >= row.min_success) and s["drops"] == 0 and s["collisions"] == 0 \
            and s["nan_commands"] == 0 and s["crashes"] == 0
        missed += not hit
        target = (f">= {100 * row.min_success:.1f} %, " if judged else "") + (row.note or "0 drops, contacts, NaN, crashes")
        print(f"| {row.name}: {row.what} | {s['scenes']} | {f['successes']}/{f['scenes']} = {100 * ok:.1f} % | "
              f"{s['drops']} | {s['collisions']} | {s['nan_commands']} | {s['crashes']} | {stops_text} | "
              f"{target}{'' if hit else ' **MISSED**'} |", flush=True)
        print(f"|   `{command(row, scenes, args.seed)}` ({time.perf_counter() - start:.0f} s) | | | | | | | | |",
              flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
