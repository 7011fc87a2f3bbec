"""The ``qpdual`` command line: one subcommand per stage.

    qpdual learn KIND DEMO --library DIR --name NAME   teach one skill (learning)
    qpdual run TASK.yaml [--seed N] [--out DIR] [--video] [--viewer] [--self-collision]
                                                    roll a task out in MuJoCo (roll-out)
    qpdual demo                                     learn the bundled skills, run the
                                                    pick-and-place with an unexpected
                                                    obstacle, write the report (all three)
    qpdual reteach NAME DEMO --library DIR          replace one skill (evaluation)
    qpdual reachability --width 0.24                map where a parcel can be held
    qpdual teach DEMO.csv                           drag the hand in the viewer, record it
    qpdual campaign TASK.yaml --scenes N --seed S   randomized scenes in parallel, summarized
                                                    (--fault, --range, --resume, --min-success,
                                                    --self-collision,
                                                    --backend ray --address HOST:PORT;
                                                    --scene-seed S --out DIR: one scene's report)
    qpdual figures [--out DIR]                      the paper's four figures (PNG, SVG, caption)
    qpdual replay RUN_DIR                           a finished run in 3-D in the browser
    qpdual ros2 controller|sim|demo                 the controller as a ROS 2 node (qpdual[ros2])
    qpdual solvers [TASK] [--ticks N] [--json]      a run's QPs solved by every installed solver

Every subcommand takes ``-q/--quiet`` (warnings and errors only on stderr) and
``-v/--verbose`` (debug messages too); progress goes to stderr through ``logging`` (logger
``qpdual``), results to stdout. Every subcommand that prints results (``learn``, ``run``,
``demo``, ``reteach``, ``reachability``, ``campaign``, ``figures``, ``solvers``) takes
``--json``: one strict JSON document on stdout (NaN as ``null``), the human text, if any, on stderr
(the run's metrics.json content; the campaign's summary.json content with each failed
scene's reason and replay command; the skill learned; the map; the files written; the
solver table). ``teach``, ``replay`` and ``ros2`` are interactive or serve, and print no
result document.

Exit status:
  0  success: the task succeeded and every judged metric passed (campaign: no crash, no
     NaN command, success rate at least --min-success)
  1  the run completed but failed: a judged metric failed (even when the parcel was
     placed), a safe stop, or a run refused before the robot moved (campaign: a crash, a
     NaN command, or a success rate below --min-success)
  2  bad input: a file or an argument, named with the field and what was expected
  130 interrupted (campaign; --resume continues it)
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_LIBRARY = Path("qpdual-skills")
DEMO_TASK = "pick_and_place_obstacle"
#: The command line's progress and messages (stderr); -q: warnings only, -v: debug.
log = logging.getLogger("qpdual")


def _configure_logging(verbose: int, quiet: int) -> None:
    """One stderr handler on the ``qpdual`` logger at the level -v/-q ask (INFO by default)."""
    level = logging.DEBUG if verbose > 0 else logging.WARNING if quiet > 0 else logging.INFO
    for handler in list(log.handlers):
        if getattr(handler, "_qpdual_cli", False):
            log.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._qpdual_cli = True  # type: ignore[attr-defined]
    log.addHandler(handler)
    log.setLevel(level)
    log.propagate = False


def _say(message: str) -> None:
    log.info("%s", message)


def _fill(text: str) -> str:
    """A subcommand's description wrapped for --help (the formatter keeps it as written)."""
    import textwrap

    return textwrap.fill(text, 88)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _progress_printer(stream=sys.stderr):
    state = {"last": None}

    def progress(phase: str, t: float, duration: float) -> None:
        if not log.isEnabledFor(logging.INFO):
            return
        if not stream.isatty() and state["last"] == phase:
            return
        state["last"] = phase
        end = "\r" if stream.isatty() else "\n"
        print(f"  simulating: {phase:<9} t = {t:4.1f} / {duration:.1f} s", end=end, file=stream, flush=True)

    return progress


def _parse_faults(texts: Sequence[str] | None) -> tuple:
    """The ``--fault 'KIND: {...}'`` options (raises TaskError naming --fault and the field)."""
    from qpdual.sim.faults import parse_fault_option

    return tuple(parse_fault_option(t) for t in (texts or ()))


def _run(task: str, library: Path, out: Path, *, seed: int | None, video: Any, viewer: bool,
         force_sensing: bool | None, backend: str, solver: str | None, lock_torso: bool, quiet: bool,
         faults: Sequence[str] | None = None, replay: bool = False, as_json: bool = False,
         robot: str | None = None, self_collision: bool = False) -> int:
    from qpdual.sim.closed_loop import RunOptions
    from qpdual.sim.runner import run_task
    from qpdual.sim.tasks import TaskError, load_task
    from qpdual.skills.demonstrations import DemonstrationError
    from qpdual.skills.library import LibraryError

    say = _say
    if seed is not None and seed < 0:
        print(f"qpdual: error: --seed: expected a non-negative integer (as a task file's seed), got {seed}",
              file=sys.stderr)
        return 2
    if self_collision and backend != "pinocchio":
        from qpdual.sim.options import NO_PLACO_SELF_COLLISION

        print(f"qpdual: error: --self-collision: --backend {backend} keeps no self-collision rows "
              f"{NO_PLACO_SELF_COLLISION}; use --backend pinocchio", file=sys.stderr)
        return 2
    if viewer and not _has_display():
        print("qpdual: error: --viewer: the MuJoCo viewer needs a display (DISPLAY is not set); "
              "record a video instead with --video", file=sys.stderr)
        return 2
    try:
        spec = load_task(task)
        extra_faults = _parse_faults(faults)
    except TaskError as exc:
        print(f"qpdual: error: {exc}", file=sys.stderr)
        return 2
    say(f"task {spec.name}: {spec.description or spec.kind} ({spec.duration:.1f} s)")
    if spec.kind == "object_frame_only":
        from qpdual.sim.runner import run_object_frame

        if video:
            print(f"qpdual: error: --video: task {spec.name!r} is object_frame_only (no robot, nothing to render); "
                  "its figure is object_frame.png", file=sys.stderr)
            return 2

        print(run_object_frame(spec, library, out, log=say))
        return 0
    options = RunOptions(seed=seed, force_sensing=force_sensing, backend=backend, solver=solver,
                         lock_torso=lock_torso, progress=_progress_printer(),
                         faults=extra_faults, robot=robot, self_collision=self_collision)
    start = time.perf_counter()
    try:
        outcome = run_task(spec, library, out=out, options=options, video=video, log=say, replay=replay)
    except (DemonstrationError, LibraryError, ValueError) as exc:
        print(f"\nqpdual: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - start
    r = outcome.result
    if log.isEnabledFor(logging.INFO) and sys.stderr.isatty():
        print(file=sys.stderr)  # end the progress line
    metrics = outcome.metrics
    code = _exit_status(metrics)
    # --json: the document alone on stdout, the human summary on stderr (not with -q)
    show = say if as_json else print
    assert outcome.report is not None  # out= is given, so run_task wrote the report
    show(outcome.report.summary)
    show(f"simulated {r.sim_time:.1f} s in {r.wall_time:.1f} s of closed loop "
         f"({r.real_time_factor:.1f}x real time); {wall:.1f} s in all")
    injected = r.log.metadata.extra.get("faults")
    if injected:
        show("faults: " + "; ".join(json.dumps(f, separators=(",", ":")) for f in injected))
    if outcome.video is not None:
        show(f"video: {outcome.video}")
    html = outcome.report.extra_files.get("html") if outcome.report else None
    if html is not None:
        show(f"html report: {html} (opens from disk; 3-D replay: qpdual replay {out})")
    if code:
        log.warning("exit status 1: %s", _failure_reason(metrics))
    if as_json:
        _print_json({**metrics.to_json(), "exit_status": code, "report": str(out),
                     "safe_stop": r.log.metadata.extra.get("safe_stop")})
    if viewer:
        from qpdual.sim.viewer import replay_in_viewer

        replay_in_viewer(outcome.result, outcome.model)
    return code


def _exit_status(metrics: Any) -> int:
    """0 when the task succeeded and every judged metric passed, else 1 (module doc)."""
    return 0 if metrics.all_passed else 1


def _failure_reason(metrics: Any) -> str:
    failed = [m.name for m in metrics.failed]
    if metrics.success:
        return f"the parcel was placed, but {len(failed)} judged metric(s) failed: {', '.join(failed)}"
    return "the task failed" + (f" ({', '.join(failed)})" if failed else "")


def _video_options(args: argparse.Namespace) -> Any:
    """``--video`` with ``--video-size``/``--camera``/``--video-fps``/``--video-format`` as
    VideoOptions, or False; ``None`` after an error message (bad size, rate or camera)."""
    size, camera = getattr(args, "video_size", None), getattr(args, "camera", None)
    fps = getattr(args, "video_fps", None)
    if not args.video:
        if size or camera or fps is not None:
            print("qpdual: error: --video-size/--camera/--video-fps: only with --video", file=sys.stderr)
            return None
        return False
    from qpdual.errors import InputError
    from qpdual.sim.runner import VideoOptions

    try:
        from qpdual.evaluation.video import parse_fps, parse_size

        # a camera name that is not a preset is checked against the model before the robot moves
        opts = VideoOptions(size=parse_size(size) if size else (640, 480), camera=camera or "front",
                            fps=parse_fps(fps) if fps is not None else VideoOptions().fps,
                            format=getattr(args, "video_format", None) or "auto")
    except InputError as exc:
        print(f"qpdual: error: {exc}", file=sys.stderr)
        return None
    return opts


def _add_video_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--video", action="store_true", help="render a video of the run (headless; MP4 when "
                   "imageio-ffmpeg is installed, else GIF)")
    p.add_argument("--video-size", help="video frame size WxH in pixels (default 640x480)")
    p.add_argument("--camera", help="video camera: front (default), side, top, or a camera of the model by name")
    p.add_argument("--video-fps", help="video frames per simulated second, 1 to 100 (default 25; the render "
                   "time is proportional to it)")
    p.add_argument("--video-format", choices=("auto", "mp4", "gif"), help="container (default auto: MP4 if possible)")


def _cmd_figures(args: argparse.Namespace) -> int:
    from qpdual.errors import InputError
    from qpdual.evaluation.figures import write_figures

    start = time.perf_counter()
    try:
        files = write_figures(args.out, args.library, only=args.only, log=lambda m: print(m, file=sys.stderr),
                              robot=args.robot)
    except InputError as exc:
        print(f"qpdual figures: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _print_json({"out": str(args.out), "seconds": time.perf_counter() - start,
                     "figures": [{"label": f.label, "png": str(f.png), "svg": str(f.svg), "caption": str(f.caption),
                                  "seconds": f.seconds} for f in files]})
        return 0
    for f in files:
        print(f"{f.label}: {f.png} {f.svg.name} {f.caption.name} ({f.seconds:.1f} s)")
    print(f"{len(files)} figures in {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from qpdual.errors import InputError

    try:
        from qpdual.evaluation.html_report import write_html_report
        from qpdual.evaluation.replay import serve_replay, write_replay_html

        path = write_replay_html(args.run_dir)
        print(f"offline replay: {path} (opens from disk)")
        if (Path(args.run_dir) / "metrics.json").is_file():
            print(f"report with the replay embedded: {write_html_report(args.run_dir)}")
        if not args.no_serve:
            serve_replay(args.run_dir, port=args.port, open_browser=args.open, duration=args.duration)
    except InputError as exc:
        print(f"qpdual replay: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    out = args.out or Path("reports") / Path(args.task).stem
    video = _video_options(args)
    if video is None:
        return 2
    return _run(args.task, args.library, out, seed=args.seed, video=video, viewer=args.viewer, replay=args.replay,
                force_sensing=args.force_sensing, backend=args.backend, solver=args.solver,
                lock_torso=args.lock_torso, quiet=bool(args.quiet), faults=args.fault, as_json=args.json,
                robot=args.robot, self_collision=args.self_collision)


def _cmd_demo(args: argparse.Namespace) -> int:
    from qpdual.skills.bundled import ensure_library

    _say("qpdual demo: the paper's three stages on the iCub in MuJoCo")
    _say(f"1/3 learning: the skills missing from {args.library}/ from the bundled synthetic demonstrations "
         "(skills already there, e.g. retaught ones, are kept)")
    ensure_library(args.library, ["pick_and_place", "avoid_conservative", "hold", "hold_distance"],
                   log=lambda m: _say("    " + m))
    _say(f"2/3 roll-out: {DEMO_TASK} (an obstacle appears during the transport)")
    video = _video_options(args)
    if video is None:
        return 2
    code = _run(DEMO_TASK, args.library, args.out, seed=None, video=video, viewer=False,
                force_sensing=None, backend="pinocchio", solver=None, lock_torso=False, quiet=False,
                robot=args.robot, as_json=args.json)
    _say(f"3/3 evaluation: report.html (open it from disk), metrics.json, plots and the run log are in "
         f"{args.out}/; to reteach a skill: qpdual reteach NAME DEMO --library {args.library} "
         "(qpdual demo keeps retaught skills)")
    return code


def _cmd_reteach(args: argparse.Namespace) -> int:
    from qpdual.skills.bundled import learn_args
    from qpdual.skills.demonstrations import DemonstrationError
    from qpdual.skills.learning import learn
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
    if args.json:
        _print_json({**report, "retaught": args.name})
        return 0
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
    from qpdual.control.reachability import plot_map, reachability_map

    if not args.width > 0:
        print(f"qpdual reachability: error: --width: expected a parcel width > 0 m, got {args.width}", file=sys.stderr)
        return 2
    ys, zs = _grid(args.y, "--y"), _grid(args.z, "--z")
    if ys is None or zs is None:
        return 2
    print(f"mapping {len(ys) * len(zs)} parcel positions ...", file=sys.stderr)
    m = reachability_map(args.width, args.x, ys, zs, lock_torso=args.lock_torso, robot=args.robot)
    path = plot_map(m, args.out)
    if args.json:
        _print_json({"width_m": m.width, "x_m": m.x, "y_m": m.ys.tolist(), "z_m": m.zs.tolist(),
                     "lock_torso": m.lock_torso, "robot": args.robot or "icub",
                     "reachable": m.reachable.tolist(),  # [i][j]: parcel centre (x, y[j], z[i])
                     "position_error_m": m.position_error.tolist(),
                     "orientation_error_rad": m.orientation_error.tolist(),
                     "reachable_count": int(m.reachable.sum()), "points": int(m.reachable.size),
                     "figure": str(path)})
        return 0
    for i in range(len(zs) - 1, -1, -1):
        print(f"z = {zs[i]:+.3f}  " + " ".join("o" if r else "x" for r in m.reachable[i]))
    print("          " + " ".join("|" for _ in ys) + f"   y from {ys[0]:+.3f} to {ys[-1]:+.3f} m")
    print(f"{int(m.reachable.sum())} of {m.reachable.size} reachable; map: {path}")
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from qpdual.sim.campaign import CampaignError, parse_range_option, run_campaign
    from qpdual.sim.tasks import TaskError
    from qpdual.skills.library import LibraryError

    out = args.out or Path("reports") / f"campaign_{Path(args.task).stem}_seed{args.seed}"
    seeds = args.scene_seed or None
    try:
        for option, values in (("--seed", [args.seed]), ("--scene-seed", seeds or [])):
            if any(v < 0 for v in values):
                raise CampaignError(f"{option}: expected a non-negative integer, got {min(values)}")
        faults = _parse_faults(args.fault)
        cli_ranges = [parse_range_option(t) for t in (args.range or ())]
        if args.min_success is not None and not 0.0 <= args.min_success <= 1.0:
            raise CampaignError(f"--min-success: expected a success rate in [0, 1], got {args.min_success}")
        if args.video and (seeds is None or len(seeds) != 1):
            raise CampaignError("--video: only when replaying one scene (--scene-seed S)")
        if seeds is not None and len(seeds) == 1:
            return _replay(args, seeds[0], out, faults, cli_ranges)
        progress, on_start, close = _campaign_progress(bool(args.quiet))
        try:
            result = run_campaign(args.task, scenes=args.scenes, seed=args.seed, library=args.library, out=out,
                                  backend=args.backend, workers=args.workers, address=args.address,
                                  infeasible_fraction=args.infeasible_fraction, scene_seeds_override=seeds,
                                  faults=faults, cli_ranges=cli_ranges, resume=args.resume,
                                  progress=progress, on_start=on_start, robot=args.robot,
                                  self_collision=args.self_collision)
        finally:
            close()
    except (CampaignError, TaskError, LibraryError) as exc:
        print(f"qpdual campaign: error: {exc}", file=sys.stderr)
        return 2
    show = _say if args.json else print
    show(result.text)
    show(f"per-scene table: {result.files['scenes']}; results: {result.files['results']}; "
         f"summary: {result.files['summary_json']}")
    summary = result.summary
    code = 0
    if result.interrupted:
        code = 130
    elif summary["crashes"] or summary["nan_commands"]:
        log.warning("exit status 1: %d crash(es), %d NaN command(s)", summary["crashes"], summary["nan_commands"])
        code = 1
    else:
        rate = summary["feasible"]["success_rate"]
        if args.min_success is not None and not (rate >= args.min_success):
            log.warning("qpdual campaign: success rate %.4f is below --min-success %s", rate, args.min_success)
            code = 1
    from qpdual.evaluation.html_report import campaign_failures, write_campaign_html

    options = _campaign_options(args)
    page = write_campaign_html(out, {**summary, "task": str(args.task)}, result.rows, options)
    show(f"html report: {page} (opens from disk)")
    if args.json:
        _print_json({**summary, "exit_status": code,
                     "failures": campaign_failures(result.rows, str(args.task), out, options),
                     "files": {**{k: str(v) for k, v in result.files.items()}, "campaign_html": str(page)}})
    return code


def _campaign_options(args: argparse.Namespace) -> list[str]:
    """This campaign's options that change what a scene seed samples or how it runs (for
    replay commands)."""
    options: list[str] = []
    if args.library != DEFAULT_LIBRARY:
        options += ["--library", str(args.library)]
    if args.robot:
        options += ["--robot", args.robot]
    for text in args.range or ():
        options += ["--range", text]
    for text in args.fault or ():
        options += ["--fault", text]
    if args.infeasible_fraction:
        options += ["--infeasible-fraction", repr(args.infeasible_fraction)]
    if args.self_collision:
        options += ["--self-collision"]
    return options


def _finite_json(value: Any) -> Any:
    """``value`` with NaN as ``null`` and infinities as ``"inf"``/``"-inf"`` (JSON has
    neither; the campaign's summary.json writes them so too)."""
    if isinstance(value, dict):
        return {str(k): _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _print_json(document: dict[str, Any]) -> None:
    """The ``--json`` document on stdout: strict JSON (no NaN/Infinity tokens)."""
    print(json.dumps(_finite_json(document), indent=1, default=str, allow_nan=False))


def _campaign_progress(quiet: bool):
    """tqdm bar on stderr (scenes done, successes, ETA); silent when stderr is not a
    terminal or with --quiet. Returns (progress, on_start, close)."""
    from tqdm import tqdm

    state: dict = {"bar": None, "ok": 0, "feasible": 0}
    enabled = not quiet and sys.stderr.isatty()

    def on_start(done: int, total: int) -> None:
        if enabled:
            state["bar"] = tqdm(total=total, initial=done, unit="scene", desc="campaign", file=sys.stderr,
                                dynamic_ncols=True, smoothing=0.1)

    def progress(done: int, total: int, row: dict) -> None:
        bar = state["bar"]
        if bar is None:
            return
        state["feasible"] += bool(row["feasible"])
        state["ok"] += bool(row["success"])
        if row.get("error") or (row["feasible"] and not row["success"]):
            why = ("CRASH " + row["error"]) if row.get("error") else (row.get("safe_stop") or "metrics")
            bar.write(f"  scene {row['seed']}: FAIL ({why})", file=sys.stderr)
        bar.set_postfix_str(f"successes {state['ok']}/{state['feasible']} (this run)")
        bar.update(1)

    def close() -> None:
        if state["bar"] is not None:
            state["bar"].close()

    return progress, on_start, close


def _replay(args: argparse.Namespace, seed: int, out: Path, faults: tuple, cli_ranges: list) -> int:
    """``--scene-seed S``: the scene's full report, as ``qpdual run`` writes it."""
    from qpdual.sim.campaign import plan_ranges, replay_scene
    from qpdual.sim.tasks import load_task

    base = load_task(args.task)
    say = _say
    say(f"replaying scene {seed} of {base.name} into {out}/")
    from qpdual.sim.outcome import RunRefused

    try:
        outcome = replay_scene(args.task, seed, library=args.library, out=out, video=args.video,
                               ranges=plan_ranges(base, cli_ranges), infeasible_fraction=args.infeasible_fraction,
                               faults=faults, log=say, robot=args.robot, self_collision=args.self_collision)
    except RunRefused as exc:
        (say if args.json else print)(f"scene {seed}: refused before the start ({exc.reason}): {exc}")
        if args.json:
            _print_json({"seed": seed, "success": False, "refused": exc.reason, "message": str(exc),
                         "exit_status": 1})
        return 1
    show = say if args.json else print
    assert outcome.report is not None  # out= is given, so run_task wrote the report
    show(outcome.report.summary)
    injected = outcome.result.log.metadata.extra.get("faults")
    if injected:
        show("faults: " + "; ".join(json.dumps(f, separators=(",", ":")) for f in injected))
    if outcome.video is not None:
        show(f"video: {outcome.video}")
    code = _exit_status(outcome.metrics)
    if code:
        log.warning("exit status 1: %s", _failure_reason(outcome.metrics))
    if args.json:
        _print_json({**outcome.metrics.to_json(), "exit_status": code, "report": str(out)})
    return code


def _cmd_solvers(args: argparse.Namespace) -> int:
    from qpdual.evaluation.solver_comparison import (
        compare_solvers,
        format_table,
        record_run,
        to_json,
    )
    from qpdual.sim.tasks import TaskError, load_task
    from qpdual.skills.library import LibraryError

    if args.ticks < 1 or args.repeats < 1:
        print(f"qpdual solvers: error: --ticks/--repeats: expected >= 1, got {args.ticks}/{args.repeats}",
              file=sys.stderr)
        return 2
    try:
        task = load_task(args.task)
        if task.kind == "object_frame_only":
            raise TaskError(str(args.task), "kind",
                            "a task with the robot (object_frame_only solves no QP)", task.kind)
        _say(f"recording the QPs of {task.name} ({task.duration:.1f} s) ...")
        run = record_run(task, args.library, log=_say)
    except (TaskError, LibraryError, ValueError) as exc:
        print(f"qpdual solvers: error: {exc}", file=sys.stderr)
        return 2
    rows = compare_solvers(run, ticks=args.ticks, repeats=args.repeats)
    if args.json:
        _print_json(to_json(rows, task.name, len(run.ticks)))
    else:
        print(format_table(rows, task.name, len(run.ticks)))
    return 1 if any(r.failures for r in rows) else 0


def _cmd_teach(args: argparse.Namespace) -> int:
    from qpdual.sim.scene import ParcelSpec, Scene
    from qpdual.sim.teaching import teach_in_viewer

    if not _has_display():
        print("qpdual teach: error: the MuJoCo viewer needs a display (DISPLAY is not set); "
              "headless teaching is the qpdual.sim.teaching.KinestheticTeaching API", file=sys.stderr)
        return 2
    scene = Scene(parcel=ParcelSpec() if args.frame in ("object", "parcel") else None, gravity_compensation=True,
                  robot=args.robot)
    demo = teach_in_viewer(scene, args.out, frame=args.frame, rate=args.rate, duration=args.duration)
    print(f"recorded {len(demo.t)} samples ({demo.t[-1]:.1f} s) of the {args.frame} into {args.out}; "
          f"teach it with: qpdual learn dmp {args.out} --library {DEFAULT_LIBRARY} --name NAME")
    return 0


def _robot_argument(text: str) -> str:
    """``--robot NAME|FILE.yaml``: checked (and loaded once) before the command runs."""
    from qpdual.robot.description import load_robot

    try:
        load_robot(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _add_robot_argument(p: argparse.ArgumentParser) -> None:
    from qpdual.robot.description import bundled_robots

    p.add_argument("--robot", type=_robot_argument, default=None, metavar="NAME|FILE.yaml",
                   help=f"robot description: {', '.join(bundled_robots())} (default icub), or a file")


def build_parser() -> argparse.ArgumentParser:
    from qpdual import __version__
    from qpdual.skills.cli import HelpFormatter

    parser = argparse.ArgumentParser(prog="qpdual", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"qpdual {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    # -v/-q on every subcommand (after its name: qpdual run -q TASK)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=0, help="debug messages too (stderr)")
    common.add_argument("-q", "--quiet", action="count", default=0,
                        help="only warnings and errors on stderr (no progress)")
    kw: dict[str, Any] = {"formatter_class": HelpFormatter, "parents": [common]}

    demo = sub.add_parser("demo", help="learn, roll out and evaluate the paper's pick-and-place with an obstacle",
        description=_fill("The paper's three stages in one command: learn the bundled skills "
                          "missing from --library (skills already there, e.g. retaught ones, are "
                          "kept and named), run the pick-and-place with an obstacle appearing "
                          "during the transport, and write the report (report.html, metrics.json, "
                          "plots) to --out."), **kw)
    _add_robot_argument(demo)
    demo.add_argument("--library", type=Path, default=DEFAULT_LIBRARY, help="skill library folder")
    demo.add_argument("--out", type=Path, default=Path("reports") / "demo", help="report folder")
    demo.add_argument("--json", action="store_true", help="print the run's metrics as one JSON document on "
                      "stdout, as qpdual run --json (the stages and the summary go to stderr)")
    _add_video_arguments(demo)
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="run a task file (or a bundled task's name) in MuJoCo",
        description=_fill("Roll a task out in MuJoCo with the skills of --library (missing bundled "
                          "skills are learned) and write its report to --out. Exit status 0 when "
                          "the task succeeded and every judged metric passed, 1 otherwise (a "
                          "failed metric, a safe stop), 2 on bad input. --json prints the metrics "
                          "as JSON."), **kw)
    _add_robot_argument(run)
    run.add_argument("task", help="task file (YAML) or bundled task name, e.g. pick_and_raise")
    run.add_argument("--seed", type=int, help="override the task's seed")
    run.add_argument("--out", type=Path, help="report folder (default reports/<task>)")
    run.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                     help="skill library folder (missing bundled skills are learned)")
    _add_video_arguments(run)
    run.add_argument("--replay", action="store_true", help="also write replay.html (3-D, offline; needs the "
                     "'replay' extra) and embed it in report.html")
    run.add_argument("--viewer", action="store_true", help="replay the run in the MuJoCo viewer (needs a display)")
    sensing = run.add_mutually_exclusive_group()
    sensing.add_argument("--force-sensing", dest="force_sensing", action="store_true", default=None,
                         help="force-based grasp maintenance (eq:grasp_m)")
    sensing.add_argument("--no-force-sensing", dest="force_sensing", action="store_false",
                         help="distance-based grasp maintenance (eq:grasp_m_d)")
    run.add_argument("--backend", choices=("pinocchio", "placo"), default="pinocchio", help="IK-step backend")
    run.add_argument("--solver", default=None, help="QP solver of the pinocchio backend (default: goldfarb_idnani, "
                     "the compiled solver, with the C kernels; daqp without them; `qpdual solvers` lists them)")
    run.add_argument("--lock-torso", action="store_true", help="arms only (14 DoF)")
    run.add_argument("--self-collision", action="store_true",
                     help="keep the robot clear of itself: self-collision rows in the QP between "
                          "the arms, the hands, the torso and the held parcel "
                          "(ControllerConfig.self_collision; backend pinocchio; recorded in "
                          "run.json/campaign.json)")
    run.add_argument("--json", action="store_true", help="print the metrics as one JSON document on stdout "
                     "(the summary goes to stderr)")
    run.add_argument("--fault", action="append", metavar="'KIND: {...}'",
                     help="inject a fault (repeatable), one YAML mapping, e.g. 'force_dropout: {probability: 0.3}'; "
                          "kinds: force_dropout, force_loss, force_noise, force_bias, push, solver_failure "
                          "(qpdual.sim.faults)")
    run.set_defaults(func=_cmd_run)

    reteach = sub.add_parser("reteach", help='replace one skill of a library from a new demonstration',
        description=_fill("Learn the skill NAME again, of the same kind and role, from a new "
                          "demonstration; the library's other skills are untouched. A bundled "
                          "demonstration to try: qpdual/data/demonstrations/ in the package."), **kw)
    reteach.add_argument("name", help="the skill to replace (as the report names it)")
    reteach.add_argument("demonstration", help="new demonstration file (.csv or .npz)")
    reteach.add_argument("--library", type=Path, default=DEFAULT_LIBRARY, help="skill library folder")
    reteach.add_argument("--reference", help="obstacle_avoidance: the obstacle-free demonstration")
    reteach.add_argument("--gain", type=float, help="grasp skills: the gain K")
    reteach.add_argument("--json", action="store_true", help="print the learned skill as JSON (as qpdual learn --json)")
    reteach.set_defaults(func=_cmd_reteach)

    reach = sub.add_parser("reachability", help='map where the two-hand grasp of a parcel is reachable',
        description=_fill("Run the controller kinematically toward the palms-facing grasp of a "
                          "parcel at every point of a y-z grid and draw where both hands converge "
                          "(o) or not (x)."), **kw)
    _add_robot_argument(reach)
    reach.add_argument("--width", type=float, default=0.24, help="parcel width between the palms [m]")
    reach.add_argument("--x", type=float, default=-0.28, help="parcel centre depth in root_link [m] (forward < 0)")
    reach.add_argument("--y", default="-0.16:0.16:0.04", help="sideways grid START:STOP:STEP [m]")
    reach.add_argument("--z", default="-0.06:0.14:0.04", help="height grid START:STOP:STEP [m]")
    reach.add_argument("--lock-torso", action="store_true", help="arms only (14 DoF)")
    reach.add_argument("--out", type=Path, default=Path("reachability.png"), help="figure path (PNG)")
    reach.add_argument("--json", action="store_true", help="print the map as one JSON document (reachable[i][j] "
                       "for the parcel at y[j], z[i]; worst-hand errors) instead of the o/x grid")
    reach.set_defaults(func=_cmd_reachability)

    campaign = sub.add_parser("campaign", help='run many randomized scenes of a task in parallel and summarize them',
        description=_fill("Randomized scenes of a task (parcel, goal, timing, faults) in parallel, "
                          "summarized in --out (scenes.csv, summary.json). Exit status 1 on a "
                          "crash, a NaN command or a success rate below --min-success. --json "
                          "prints the summary as JSON, with each failed scene's reason and the "
                          "command that replays it. One --scene-seed replays that scene with a "
                          "full report."), **kw)
    _add_robot_argument(campaign)
    campaign.add_argument("task", help="pick_and_place or pick_and_raise task file (YAML) or bundled task name")
    campaign.add_argument("--scenes", type=int, default=200, help="number of scenes")
    campaign.add_argument("--seed", type=int, default=0, help="campaign seed (per-scene seeds via SeedSequence)")
    campaign.add_argument("--scene-seed", type=int, action="append",
                          help="one: replay that scene (from scenes.csv) with the full report of 'qpdual run' in "
                               "--out; several: a campaign of exactly those scenes")
    campaign.add_argument("--workers", type=int, default=2, help="parallel workers (processes)")
    campaign.add_argument("--backend", choices=("process", "serial", "ray"), default="process",
                          help="parallel back end (ray: optional extra)")
    campaign.add_argument("--infeasible-fraction", type=float, default=0.0,
                          help="fraction of scenes whose goal is moved out of reach on purpose")
    campaign.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                          help="skill library folder (missing bundled skills are learned)")
    campaign.add_argument("--out", type=Path, help="output folder (default reports/campaign_<task>_seed<S>)")
    campaign.add_argument("--json", action="store_true", help="print the summary as one JSON document on stdout")
    campaign.add_argument("--fault", action="append", metavar="'KIND: {...}'",
                          help="add a fault to every scene (repeatable), one YAML mapping; a number may be a "
                               "range [lo, hi] drawn per scene, e.g. 'push: {body: parcel, force: [0, 0, [-40, -20]], "
                               "start: 2.5, duration: 0.2}'")
    campaign.add_argument("--range", action="append", metavar="NAME=LO:HI",
                          help="override one scene range (repeatable), names as in summary.json, "
                               "e.g. parcel_mass=0.05:0.8")
    campaign.add_argument("--resume", action="store_true",
                          help="continue the interrupted campaign in --out, skipping its finished scenes")
    campaign.add_argument("--min-success", type=float, metavar="R",
                          help="exit with status 1 when the feasible success rate is below R (0-1)")
    campaign.add_argument("--address", help="Ray cluster HOST:PORT (with --backend ray; RAY_ADDRESS works too)")
    campaign.add_argument("--video", action="store_true", help="with one --scene-seed: also render the video")
    campaign.add_argument("--self-collision", action="store_true",
                          help="keep the robot clear of itself: self-collision rows in the QP "
                               "between the arms, the hands, the torso and the held parcel "
                               "(ControllerConfig.self_collision; backend pinocchio; recorded in "
                               "run.json/campaign.json)")
    campaign.set_defaults(func=_cmd_campaign)

    teach = sub.add_parser("teach", help="kinesthetic teaching: drag the hand in the MuJoCo viewer, "
                           "record a demonstration",
        description=_fill("Open the MuJoCo viewer (needs a display), drag the hand or the parcel "
                          "with the mouse and record its path into a demonstration file for qpdual "
                          "learn."), **kw)
    _add_robot_argument(teach)
    teach.add_argument("out", type=Path, help="demonstration file to write (.csv or .npz)")
    teach.add_argument("--frame", choices=("right_hand", "left_hand", "object", "parcel"), default="right_hand",
                       help="what to record (default: the right hand)")
    teach.add_argument("--rate", type=float, default=100.0, help="recording rate [Hz]")
    teach.add_argument("--duration", type=float, help="stop after this many seconds (default: when the viewer closes)")
    teach.set_defaults(func=_cmd_teach)

    figures = sub.add_parser("figures", help="regenerate the paper's four figures (PNG + SVG + caption)",
        description=_fill("Regenerate the paper's four figures from runs of the bundled tasks, "
                          "each as PNG, SVG and a caption."), **kw)
    _add_robot_argument(figures)
    figures.add_argument("--out", type=Path, default=Path("figures"), help="output folder (default figures/)")
    figures.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                         help="skill library folder (missing bundled skills are learned)")
    figures.add_argument("--only", action="append", help="only this figure (e.g. fig:main_result); repeatable")
    figures.add_argument("--json", action="store_true", help="print the files written as one JSON document")
    figures.set_defaults(func=_cmd_figures)

    replay = sub.add_parser("replay", help='a finished run in 3-D in the browser (viser; http://127.0.0.1 only)',
        description=_fill("Write an offline 3-D replay (replay.html) of a finished run and serve "
                          "it on 127.0.0.1 with viser."), **kw)
    replay.add_argument("run_dir", type=Path, help="a run's report folder (from qpdual run)")
    replay.add_argument("--port", type=int, default=8080, help="port on 127.0.0.1 (default 8080)")
    replay.add_argument("--no-serve", action="store_true", help="only write replay.html (offline) and stop")
    replay.add_argument("--open", action="store_true", help="open the browser")
    replay.add_argument("--duration", type=float, help="stop serving after this many seconds")
    replay.set_defaults(func=_cmd_replay)

    solvers = sub.add_parser("solvers", help="solve the QPs of a run with every installed QP solver and compare",
        description=_fill("Roll TASK out (backend pinocchio, DAQP), record every tick's QP, and "
                          "solve an evenly spaced sample of them with DAQP on the buffers (the "
                          "reference) and every installed QP solver, and the PlaCo backend (row "
                          "placo) solving each of those ticks again from the same joints and "
                          "references: agreement with the reference (max |dq - dq_ref|, rad/s), "
                          "time per solve (median, p95), failures and the largest limit violation. "
                          "Ticks PlaCo cannot represent (obstacle rows) are counted as skipped, "
                          "not compared. Exit status 1 when a solver failed on a QP."), **kw)
    solvers.add_argument("task", nargs="?", default="pick_and_place",
                         help="task file (YAML) or bundled task name (default: pick_and_place)")
    solvers.add_argument("--ticks", type=int, default=50, help="QPs to compare, evenly spaced over the run")
    solvers.add_argument("--repeats", type=int, default=3, help="timed solves per QP (the fastest counts)")
    solvers.add_argument("--library", type=Path, default=DEFAULT_LIBRARY,
                         help="skill library folder (missing bundled skills are learned)")
    solvers.add_argument("--json", action="store_true", help="print the comparison as one JSON document")
    solvers.set_defaults(func=_cmd_solvers)

    __import__("qpdual.skills.cli", fromlist=["add_learn_parser"]).add_learn_parser(sub, parents=[common])
    __import__("qpdual.ros2.cli", fromlist=["add_parser"]).add_parser(sub, parents=[common])  # ROS 2 (optional extra)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Headless rendering for --video (MuJoCo reads this when it is first imported).
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(getattr(args, "verbose", 0), getattr(args, "quiet", False))  # ros2 has its own
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # inside the try: a closed pipe shows here, not at exit
        return code
    except BrokenPipeError:
        # the reader went away (``qpdual run ... | head``): not an error of ours; silence the
        # interpreter's own flush of the closed stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
