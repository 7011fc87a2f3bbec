"""The ``qpdual`` command line: one subcommand per stage.

    qpdual learn KIND DEMO --library DIR --name NAME   teach one skill (learning)
    qpdual run TASK.yaml [--seed N] [--out DIR] [--video] [--viewer]
                                                    roll a task out in MuJoCo (roll-out)
    qpdual demo                                     learn the bundled skills, run the
                                                    pick-and-place with an unexpected
                                                    obstacle, write the report (all three)
    qpdual reteach NAME DEMO --library DIR          replace one skill (evaluation)
    qpdual reachability --width 0.24                map where a parcel can be held
    qpdual teach DEMO.csv                           drag the hand in the viewer, record it
    qpdual campaign TASK.yaml --scenes N --seed S   randomized scenes in parallel, summarized
    qpdual ros2 controller|sim|demo                 the controller as a ROS 2 node (qpdual[ros2])

Errors in files or arguments exit with status 2 and a message naming the file, the field
and what was expected.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

DEFAULT_LIBRARY = Path("qpdual-skills")
DEMO_TASK = "pick_and_place_obstacle"


def _progress_printer(stream=sys.stderr):
    state = {"last": None}

    def progress(phase: str, t: float, duration: float) -> None:
        if not stream.isatty() and state["last"] == phase:
            return
        state["last"] = phase
        end = "\r" if stream.isatty() else "\n"
        print(f"  simulating: {phase:<9} t = {t:4.1f} / {duration:.1f} s", end=end, file=stream, flush=True)

    return progress


def _run(task: str, library: Path, out: Path, *, seed: int | None, video: bool, viewer: bool,
         force_sensing: bool | None, backend: str, solver: str, lock_torso: bool, quiet: bool) -> int:
    from qpdual.sim.closed_loop import RunOptions
    from qpdual.sim.runner import run_task
    from qpdual.sim.tasks import TaskError, load_task
    from qpdual.skills.demonstrations import DemonstrationError
    from qpdual.skills.library import LibraryError

    say = (lambda msg: None) if quiet else (lambda msg: print(msg, file=sys.stderr))
    try:
        spec = load_task(task)
    except TaskError as exc:
        print(f"qpdual: error: {exc}", file=sys.stderr)
        return 2
    say(f"task {spec.name}: {spec.description or spec.kind} ({spec.duration:.1f} s)")
    if spec.kind == "object_frame_only":
        from qpdual.sim.runner import run_object_frame

        print(run_object_frame(spec, library, out, log=say))
        return 0
    options = RunOptions(seed=seed, force_sensing=force_sensing, backend=backend, solver=solver,
                         lock_torso=lock_torso, progress=None if quiet else _progress_printer())
    start = time.perf_counter()
    try:
        outcome = run_task(spec, library, out=out, options=options, video=video, log=say)
    except (DemonstrationError, LibraryError, ValueError) as exc:
        print(f"\nqpdual: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - start
    r = outcome.result
    if not quiet:
        print(file=sys.stderr)
    print(outcome.report.summary)
    print(f"simulated {r.sim_time:.1f} s in {r.wall_time:.1f} s of closed loop "
          f"({r.real_time_factor:.1f}x real time); {wall:.1f} s in all")
    if outcome.video is not None:
        print(f"video: {outcome.video}")
    if viewer:
        from qpdual.sim.viewer import replay_in_viewer

        replay_in_viewer(outcome.result, outcome.model)
    return 0 if outcome.metrics.success else 1


def _cmd_run(args: argparse.Namespace) -> int:
    out = args.out or Path("reports") / Path(args.task).stem
    return _run(args.task, args.library, out, seed=args.seed, video=args.video, viewer=args.viewer,
                force_sensing=args.force_sensing, backend=args.backend, solver=args.solver,
                lock_torso=args.lock_torso, quiet=args.quiet)


def _cmd_demo(args: argparse.Namespace) -> int:
    from qpdual.skills.bundled import ensure_library

    print("qpdual demo: the paper's three stages on the iCub in MuJoCo", file=sys.stderr)
    print(f"1/3 learning: skills from the bundled synthetic demonstrations into {args.library}/",
          file=sys.stderr)
    ensure_library(args.library, ["pick_and_place", "avoid_conservative", "hold", "hold_distance"],
                   log=lambda m: print("    " + m, file=sys.stderr), force=True)
    print(f"2/3 roll-out: {DEMO_TASK} (an obstacle appears during the transport)", file=sys.stderr)
    code = _run(DEMO_TASK, args.library, args.out, seed=None, video=args.video, viewer=False,
                force_sensing=None, backend="pinocchio", solver="daqp", lock_torso=False, quiet=False)
    print(f"3/3 evaluation: metrics.json, plots and the run log are in {args.out}/; "
          f"to reteach a skill: qpdual reteach NAME DEMO --library {args.library}", file=sys.stderr)
    return code


def _cmd_reteach(args: argparse.Namespace) -> int:
    from qpdual.skills.bundled import learn_args
    from qpdual.skills.cli import learn
    from qpdual.skills.demonstrations import DemonstrationError
    from qpdual.skills.library import LibraryError, SkillLibrary

    try:
        library = SkillLibrary(args.library, create=False)
        if args.name not in library:
            raise LibraryError(f"{args.library}: no skill named {args.name!r} to reteach "
                               f"(skills: {', '.join(library.names()) or 'none'})")
        info = library.info(args.name)
        kind = info["kind"]
        extra = {}
        if kind == "obstacle_avoidance":
            if not args.reference:
                raise DemonstrationError("arguments", "--reference", "the obstacle-free demonstration "
                                         "for an obstacle_avoidance skill")
            extra["reference"] = args.reference
        if args.gain is not None:
            extra["gain"] = args.gain
        report = learn(learn_args(kind, args.demonstration, Path(args.library), args.name, role=info.get("role"),
                                  **extra))
    except (DemonstrationError, LibraryError) as exc:
        print(f"qpdual reteach: error: {exc}", file=sys.stderr)
        return 2
    params = ", ".join(f"{k} = {v:.6g}" for k, v in report["parameters"].items() if isinstance(v, float))
    print(f"retaught {kind} skill '{args.name}' from {args.demonstration}: {params}")
    print("the library's other skills are untouched")
    return 0


def _grid(text: str, name: str) -> list[float] | None:
    """``START:STOP:STEP`` (m) as a list, or ``None`` after saying what is wrong."""
    try:
        start, stop, step = (float(v) for v in text.split(":"))
    except ValueError:
        print(f"qpdual reachability: error: {name}: expected START:STOP:STEP in m, got {text!r}", file=sys.stderr)
        return None
    if not (step > 0 and stop >= start):
        print(f"qpdual reachability: error: {name}: expected STOP >= START and STEP > 0, got {text!r}", file=sys.stderr)
        return None
    import numpy as np

    return list(np.arange(start, stop + step / 2, step))


def _cmd_reachability(args: argparse.Namespace) -> int:
    from qpdual.dual_arm.reachability import plot_map, reachability_map

    if not args.width > 0:
        print(f"qpdual reachability: error: --width: expected a parcel width > 0 m, got {args.width}", file=sys.stderr)
        return 2
    ys, zs = _grid(args.y, "--y"), _grid(args.z, "--z")
    if ys is None or zs is None:
        return 2
    print(f"mapping {len(ys) * len(zs)} parcel positions ...", file=sys.stderr)
    m = reachability_map(args.width, args.x, ys, zs, lock_torso=args.lock_torso)
    path = plot_map(m, args.out)
    for i in range(len(zs) - 1, -1, -1):
        print(f"z = {zs[i]:+.3f}  " + " ".join("o" if r else "x" for r in m.reachable[i]))
    print("          " + " ".join("|" for _ in ys) + f"   y from {ys[0]:+.3f} to {ys[-1]:+.3f} m")
    print(f"{int(m.reachable.sum())} of {m.reachable.size} reachable; map: {path}")
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from qpdual.sim.campaign import CampaignError, run_campaign
    from qpdual.sim.tasks import TaskError
    from qpdual.skills.library import LibraryError

    out = args.out or Path("reports") / f"campaign_{Path(args.task).stem}_seed{args.seed}"
    seeds = args.scene_seed or None

    def progress(done: int, total: int, row: dict) -> None:
        if args.quiet:
            return
        verdict = ("CRASH " + row["error"]) if row.get("error") else (
            ("ok" if row["success"] else "FAIL") if row["feasible"] else
            ("infeasible, stopped" if row["handled"] else "infeasible, NOT stopped"))
        stop = f" safe stop: {row['safe_stop']}" if row.get("safe_stop") else ""
        print(f"  [{done:>4}/{total}] scene {row['seed']:>10}: {verdict}{stop}", file=sys.stderr, flush=True)

    try:
        result = run_campaign(args.task, scenes=args.scenes, seed=args.seed, library=args.library, out=out,
                              backend=args.backend, workers=args.workers,
                              infeasible_fraction=args.infeasible_fraction, scene_seeds_override=seeds,
                              progress=progress)
    except (CampaignError, TaskError, LibraryError) as exc:
        print(f"qpdual campaign: error: {exc}", file=sys.stderr)
        return 2
    print(result.text)
    print(f"per-scene table: {result.files['scenes']}; summary: {result.files['summary_json']}")
    summary = result.summary
    return 0 if summary["crashes"] == 0 and summary["nan_commands"] == 0 else 1


def _cmd_teach(args: argparse.Namespace) -> int:
    from qpdual.sim.scene import ParcelSpec, Scene
    from qpdual.sim.teaching import teach_in_viewer

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        print("qpdual teach: error: the MuJoCo viewer needs a display (DISPLAY is not set); "
              "headless teaching is the qpdual.sim.teaching.KinestheticTeaching API", file=sys.stderr)
        return 2
    scene = Scene(parcel=ParcelSpec() if args.frame in ("object", "parcel") else None, gravity_compensation=True)
    demo = teach_in_viewer(scene, args.out, frame=args.frame, rate=args.rate, duration=args.duration)
    print(f"recorded {len(demo.t)} samples ({demo.t[-1]:.1f} s) of the {args.frame} into {args.out}; "
          f"teach it with: qpdual learn dmp {args.out} --library {DEFAULT_LIBRARY} --name NAME")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="qpdual", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="learn, roll out and evaluate the paper's pick-and-place with an obstacle")
    demo.add_argument("--library", type=Path, default=DEFAULT_LIBRARY, help="skill library folder")
    demo.add_argument("--out", type=Path, default=Path("reports") / "demo", help="report folder")
    demo.add_argument("--video", action="store_true", help="also render a video (headless)")
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="run a task file (or a bundled task's name) in MuJoCo")
    run.add_argument("task", help="task file (YAML) or bundled task name, e.g. pick_and_raise")
    run.add_argument("--seed", type=int, help="override the task's seed")
    run.add_argument("--out", type=Path, help="report folder (default reports/<task>)")
    run.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                     help="skill library folder (missing bundled skills are learned)")
    run.add_argument("--video", action="store_true", help="render a video of the run (headless)")
    run.add_argument("--viewer", action="store_true", help="replay the run in the MuJoCo viewer (needs a display)")
    sensing = run.add_mutually_exclusive_group()
    sensing.add_argument("--force-sensing", dest="force_sensing", action="store_true", default=None,
                         help="force-based grasp maintenance (eq:grasp_m)")
    sensing.add_argument("--no-force-sensing", dest="force_sensing", action="store_false",
                         help="distance-based grasp maintenance (eq:grasp_m_d)")
    run.add_argument("--backend", choices=("pinocchio", "placo"), default="pinocchio")
    run.add_argument("--solver", default="daqp", help="QP solver of the pinocchio backend")
    run.add_argument("--lock-torso", action="store_true", help="arms only (14 DoF)")
    run.add_argument("--quiet", action="store_true", help="no progress output")
    run.set_defaults(func=_cmd_run)

    reteach = sub.add_parser("reteach", help="replace one skill of a library from a new demonstration")
    reteach.add_argument("name", help="the skill to replace (as the report names it)")
    reteach.add_argument("demonstration", help="new demonstration file (.csv or .npz)")
    reteach.add_argument("--library", type=Path, default=DEFAULT_LIBRARY, help="skill library folder")
    reteach.add_argument("--reference", help="obstacle_avoidance: the obstacle-free demonstration")
    reteach.add_argument("--gain", type=float, help="grasp skills: the gain K")
    reteach.set_defaults(func=_cmd_reteach)

    reach = sub.add_parser("reachability", help="map where the two-hand grasp of a parcel is reachable")
    reach.add_argument("--width", type=float, default=0.24, help="parcel width between the palms [m]")
    reach.add_argument("--x", type=float, default=-0.28, help="parcel centre depth in root_link [m] (forward < 0)")
    reach.add_argument("--y", default="-0.16:0.16:0.04", help="sideways grid START:STOP:STEP [m]")
    reach.add_argument("--z", default="-0.06:0.14:0.04", help="height grid START:STOP:STEP [m]")
    reach.add_argument("--lock-torso", action="store_true", help="arms only (14 DoF)")
    reach.add_argument("--out", type=Path, default=Path("reachability.png"), help="figure path (PNG)")
    reach.set_defaults(func=_cmd_reachability)

    campaign = sub.add_parser("campaign", help="run many randomized scenes of a task in parallel and summarize them")
    campaign.add_argument("task", help="pick_and_place task file (YAML) or bundled task name")
    campaign.add_argument("--scenes", type=int, default=200, help="number of scenes")
    campaign.add_argument("--seed", type=int, default=0, help="campaign seed (per-scene seeds via SeedSequence)")
    campaign.add_argument("--scene-seed", type=int, action="append",
                          help="rerun only this scene seed (from scenes.csv); repeatable")
    campaign.add_argument("--workers", type=int, default=2, help="parallel workers (processes)")
    campaign.add_argument("--backend", choices=("process", "serial", "ray"), default="process",
                          help="parallel back end (ray: optional extra)")
    campaign.add_argument("--infeasible-fraction", type=float, default=0.0,
                          help="fraction of scenes whose goal is moved out of reach on purpose")
    campaign.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                          help="skill library folder (missing bundled skills are learned)")
    campaign.add_argument("--out", type=Path, help="output folder (default reports/campaign_<task>_seed<S>)")
    campaign.add_argument("--quiet", action="store_true", help="no per-scene progress")
    campaign.set_defaults(func=_cmd_campaign)

    teach = sub.add_parser("teach", help="kinesthetic teaching: drag the hand in the MuJoCo viewer, record a demonstration")
    teach.add_argument("out", type=Path, help="demonstration file to write (.csv or .npz)")
    teach.add_argument("--frame", choices=("right_hand", "left_hand", "object", "parcel"), default="right_hand",
                       help="what to record (default: the right hand)")
    teach.add_argument("--rate", type=float, default=100.0, help="recording rate [Hz]")
    teach.add_argument("--duration", type=float, help="stop after this many seconds (default: when the viewer closes)")
    teach.set_defaults(func=_cmd_teach)

    __import__("qpdual.skills.cli", fromlist=["add_learn_parser"]).add_learn_parser(sub)
    __import__("qpdual.ros2.cli", fromlist=["add_parser"]).add_parser(sub)  # ROS 2 (optional extra)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Headless rendering for --video (MuJoCo reads this when it is first imported).
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
