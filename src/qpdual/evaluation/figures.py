"""The paper's four figures, regenerated from the skill library (``qpdual figures``).

Pairet et al. 2018, each written as ``<label>.png``, ``<label>.svg`` and ``<label>.txt``
(the caption: what the figure shows, how it was made, and the numbers it rests on):

- ``fig_icub_oa_data``: the obstacle-avoidance skill learned from a reckless and a
  conservative demonstration. (a)-(b) the demonstrations around the obstacle (red
  sphere); (c)-(d) the raw proprioception (noisy, with outliers); (e)-(f) the
  preprocessed data projected onto its two principal components (red) and the learned
  behaviour (``eq:oa_main`` with the learned γ, β coupled into the obstacle-free DMP, blue).
- ``fig_dmp_generalisation``: one demonstration (red) generalised by the DMP
  (``eq:dmp_1_c``, ``eq:dmp_rbf``) to new goals (blue).
- ``fig_main_result``: the synthetic pick-and-place in the object frame: demonstration
  (red), new goal (blue), new goal with the obstacle (black), the parcel at a few instants,
  in 3-D and in top, front and side projections (task ``object_frame_only``).
- ``fig_icub_results``: the iCub pick-and-raise in the MuJoCo closed loop, (a) without and
  (b) with the obstacle that appears during the raise (blue cross): rendered frames and
  the parcel's path (red) to the goal (red star), against the demonstration.

Skills missing from the library are learned first from the bundled (synthetic)
demonstrations, with the same code path as ``qpdual learn``. All data are synthetic.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from qpdual.files import atomic_write_text

#: Figure label (as in the paper, with ``_`` for ``:``) -> the skills it needs.
FIGURES: dict[str, tuple[str, ...]] = {
    "fig_icub_oa_data": ("pick_and_place", "avoid_reckless", "avoid_conservative"),
    "fig_dmp_generalisation": ("pick_and_place",),
    "fig_main_result": ("pick_and_place", "avoid_conservative"),
    "fig_icub_results": ("pick_and_raise", "avoid_conservative", "hold", "hold_distance"),
}
Log = Callable[[str], None]


@dataclass(frozen=True)
class FigureFiles:
    """What one figure wrote: ``png``, ``svg``, ``caption`` (text) and its wall time [s]."""

    label: str
    png: Path
    svg: Path
    caption: Path
    seconds: float


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, folder: Path, label: str, caption: str) -> tuple[Path, Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    png, svg, txt = folder / f"{label}.png", folder / f"{label}.svg", folder / f"{label}.txt"
    fig.savefig(png, format="png")
    fig.savefig(svg, format="svg")
    atomic_write_text(txt, caption.strip() + "\n")
    return png, svg, txt


def _sphere(ax, centre, radius, colour, alpha=0.35) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 20j, 0 : np.pi : 10j]
    ax.plot_surface(centre[0] + radius * np.cos(u) * np.sin(v), centre[1] + radius * np.sin(u) * np.sin(v),
                    centre[2] + radius * np.cos(v), color=colour, alpha=alpha, linewidth=0)


def _equal_3d(ax, points: np.ndarray, margin: float = 1.15) -> None:
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.02) * margin
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


# --------------------------------------------------------------------------- fig:icub_oa_data
@dataclass(frozen=True)
class AvoidanceStyle:
    """One obstacle-avoidance demonstration: raw, preprocessed (in its PCA plane) and learned."""

    style: str
    raw_t: np.ndarray
    raw: np.ndarray  # (T, 3) m, as recorded
    filtered: np.ndarray  # (T, 3) m, outliers removed, low-passed
    plane_demo: np.ndarray  # (T, 2) m, filtered, projected on the two principal components
    plane_learned: np.ndarray  # (K, 2) m, the learned behaviour in the same plane
    plane_obstacle: np.ndarray  # (2,) m
    obstacle: np.ndarray  # (3,) m
    gamma: float
    beta: float
    rms_error: float  # m, learned vs preprocessed path (3-D)


def avoidance_styles(library: Any, styles: Sequence[str] = ("reckless", "conservative"),
                     cutoff_hz: float = 5.0) -> list[AvoidanceStyle]:
    """Each style's demonstration and the library's learned ``avoid_<style>`` rolled out.

    The learned behaviour is ``eq:dmp_1_c`` of the obstacle-free skill ``pick_and_place``
    with ``eq:oa_main`` (learned γ, β) coupled in, from the demonstration's start to its goal
    with its tempo, sampled at 1 kHz.
    """
    from qpdual.skills.make_bundled_demos import bundled_demonstration

    reference = library.load("pick_and_place")
    return [avoidance_style(style, bundled_demonstration(f"obstacle_{style}.npz"), reference,
                            library.load(f"avoid_{style}"), cutoff_hz) for style in styles]


def avoidance_style(style: str, demonstration: str | os.PathLike[str], reference: Any, skill: Any,
                    cutoff_hz: float | None = 5.0) -> AvoidanceStyle:
    """One demonstration file with obstacles, preprocessed, and ``skill`` (γ, β) coupled
    into the obstacle-free DMP ``reference``, rolled out from its start to its goal."""
    from qpdual.skills.demonstrations import load_demonstration
    from qpdual.skills.preprocessing import preprocess

    raw = load_demonstration(demonstration)
    filtered, _ = preprocess(raw, cutoff_hz=cutoff_hz)
    planar, plane = preprocess(raw, cutoff_hz=cutoff_hz, planar=True)
    assert plane is not None and raw.obstacles is not None  # (planar=True; an avoidance demonstration)
    t = raw.t - raw.t[0]
    tau = float(raw.metadata.get("tau_s", reference.demo_tau))
    if "goal" in raw.metadata:
        goal = np.asarray(raw.metadata["goal"], dtype=float)
    else:  # fitted as the learning fits it (a drift after tau moves the last sample)
        from qpdual.skills.obstacle_avoidance import estimate_goal

        goal, _ = estimate_goal(reference, t, filtered.position, raw.obstacles, tau)
    lt, ly, _, _ = reference.rollout(1e-3, float(t[-1]), y0=filtered.position[0], goal=goal, tau=tau,
                                     coupling=skill.coupling_for(raw.obstacles))
    at_demo = np.column_stack([np.interp(t, lt, ly[:, k]) for k in range(ly.shape[1])])
    rms = float(np.sqrt(np.mean(np.sum((at_demo - filtered.position) ** 2, axis=1))))
    return AvoidanceStyle(style, t, raw.position, filtered.position, planar.position, plane.project(ly),
                          plane.project(raw.obstacles[0]), np.asarray(raw.obstacles[0], float),
                          float(skill.gamma), float(skill.beta), rms)


def plot_avoidance_fit(demonstration: str | os.PathLike[str], reference: Any, skill: Any, path: str | os.PathLike[str],
                       *, name: str = "", cutoff_hz: float | None = 5.0) -> Path:
    """``qpdual learn obstacle_avoidance --plot``: the raw demonstration, and the preprocessed
    one (red) against the learned behaviour (blue) in its principal plane (PNG)."""
    s = avoidance_style(name or Path(demonstration).stem, demonstration, reference, skill, cutoff_hz)
    fig = _figure(11.0, 4.5)
    _draw_raw(fig.add_subplot(1, 2, 1), s, "raw demonstration")
    _draw_plane(fig.add_subplot(1, 2, 2), s, f"learned: γ = {s.gamma:.0f} 1/s, β = {s.beta:.2f} 1/rad, "
                f"RMS {s.rms_error * 1e3:.1f} mm")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def plot_learned_skill(args: Any, report: dict[str, Any]) -> Path:
    """``qpdual learn obstacle_avoidance ... --plot PNG`` (``args`` as parsed, ``report`` as
    :func:`qpdual.skills.learning.learn` returned it)."""
    from qpdual.skills.demonstrations import load_demonstration
    from qpdual.skills.dmp import DMP
    from qpdual.skills.library import SkillLibrary
    from qpdual.skills.preprocessing import preprocess

    library = SkillLibrary(args.library, create=False)
    cutoff = args.cutoff if args.cutoff and args.cutoff > 0 else None
    if args.reference:
        ref, _ = preprocess(load_demonstration(args.reference), outliers=not args.no_outliers, cutoff_hz=cutoff)
        reference = DMP(ref.dim, args.basis).fit(ref.t, ref.position, source=ref.source)
    else:
        reference = library.load(args.reference_skill)
    target = args.plot or Path(args.library) / f"{report['name']}_learned.png"
    demonstration = args.demonstration[0] if isinstance(args.demonstration, (list, tuple)) else args.demonstration
    return plot_avoidance_fit(demonstration, reference, library.load(report["name"]), target,
                              name=report["name"], cutoff_hz=cutoff)


_OBSTACLE_RADIUS = 0.008  # drawn size of the obstacle (the demonstrations give its centre only)


def _draw_raw(ax, s: AvoidanceStyle, title: str) -> None:
    for k, (name, colour) in enumerate(zip("xyz", ("tab:blue", "tab:green", "tab:orange"))):
        ax.plot(s.raw_t, (s.raw[:, k] - s.raw[0, k]) * 1e3, ".", ms=1.5, color=colour, label=f"{name} (raw)")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t [s]", fontsize=8)
    ax.set_ylabel("displacement from start [mm]", fontsize=8)
    ax.legend(fontsize=7, loc="best", markerscale=6)
    ax.tick_params(labelsize=7)


def _draw_plane(ax, s: AvoidanceStyle, title: str) -> None:
    from matplotlib.patches import Circle

    ax.plot(*(s.plane_demo * 1e3).T, color="tab:red", lw=2, label="preprocessed demonstration")
    ax.plot(*(s.plane_learned * 1e3).T, color="tab:blue", lw=1.5, label="learned behaviour")
    ax.add_patch(Circle(tuple(s.plane_obstacle * 1e3), _OBSTACLE_RADIUS * 1e3, color="red",
                        alpha=0.7, label="obstacle (centre, projected)"))
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("first principal component [mm]", fontsize=8)
    ax.set_ylabel("second principal component [mm]", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


def fig_icub_oa_data(library: Any, folder: Path) -> tuple[Path, Path, Path]:
    styles = avoidance_styles(library)
    fig = _figure(9.0, 11.0)
    grid = fig.add_gridspec(3, len(styles))
    letters = "abcdef"
    radius = _OBSTACLE_RADIUS
    for col, s in enumerate(styles):
        ax = fig.add_subplot(grid[0, col], projection="3d")
        ax.plot(*s.filtered.T, color="tab:red", lw=2, label=f"{s.style} demonstration")
        ax.scatter(*s.filtered[0], color="tab:red", s=15)
        _sphere(ax, s.obstacle, radius, "red", 0.6)
        _equal_3d(ax, np.vstack([s.filtered, s.obstacle[None]]))
        ax.view_init(elev=18, azim=-120)
        ax.set_title(f"({letters[col]}) {s.style}: demonstration around the obstacle (red)", fontsize=9)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("y [m]", fontsize=7)
        ax.set_zlabel("z [m]", fontsize=7)
        ax.tick_params(labelsize=6)
        _draw_raw(fig.add_subplot(grid[1, col]), s, f"({letters[col + 2]}) {s.style}: raw proprioception")
        _draw_plane(fig.add_subplot(grid[2, col]), s,
                    f"({letters[col + 4]}) {s.style}: γ = {s.gamma:.0f} 1/s, β = {s.beta:.2f} 1/rad")
    lines = [f"{s.style}: gamma = {s.gamma:.1f} 1/s, beta = {s.beta:.3f} 1/rad; learned path vs preprocessed "
             f"demonstration: RMS {s.rms_error * 1e3:.1f} mm; closest approach to the obstacle centre "
             f"{1e3 * np.min(np.linalg.norm(s.filtered - s.obstacle, axis=1)):.1f} mm (demonstrated)"
             for s in styles]
    caption = (
        "fig:icub_oa_data - learning the obstacle-avoidance skill with two behaviours, reckless (left column) "
        "and conservative (right column). (a)-(b) The demonstrations steering around an obstacle (red sphere). "
        "(c)-(d) The raw proprioception, noisy and with outliers. (e)-(f) The preprocessed data (outliers "
        "removed, low-passed at 5 Hz, projected onto its two principal components; red) and the learned "
        "obstacle-avoidance behaviour (eq:oa_main with the learned gamma and beta coupled into the obstacle-free "
        "pick_and_place DMP; blue).\n"
        "Data: the bundled synthetic demonstrations obstacle_reckless.npz and obstacle_conservative.npz "
        "(100 Hz, ~2 mm noise, 1 % outliers; no real robot data). Skills: avoid_reckless, avoid_conservative.\n"
        + "\n".join(lines))
    return _save(fig, folder, "fig_icub_oa_data", caption)


# --------------------------------------------------------------------------- fig:dmp_generalisation
#: New goals of fig:dmp_generalisation: offsets [m] from the demonstrated goal.
GOAL_OFFSETS = ((0.0, 0.04, 0.0), (0.0, -0.04, 0.0), (0.0, 0.0, 0.05), (0.0, 0.03, -0.03), (-0.04, 0.0, 0.03))


def fig_dmp_generalisation(library: Any, folder: Path) -> tuple[Path, Path, Path]:
    from qpdual.skills.demonstrations import load_demonstration
    from qpdual.skills.make_bundled_demos import bundled_demonstration
    from qpdual.skills.preprocessing import preprocess

    dmp = library.load("pick_and_place")
    demo, _ = preprocess(load_demonstration(bundled_demonstration("pick_and_place.csv")), cutoff_hz=5.0)
    y0, goal0 = demo.position[0], demo.position[-1]
    fig = _figure(11.0, 4.8)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    ax3.plot(*demo.position.T, color="tab:red", lw=2.5, label="demonstration")
    ax2.plot(demo.position[:, 1], demo.position[:, 2], color="tab:red", lw=2.5, label="demonstration")
    errors = []
    pts = [demo.position]
    for k, off in enumerate(GOAL_OFFSETS):
        goal = goal0 + np.asarray(off)
        _, y, _, _ = dmp.rollout(0.01, dmp.demo_tau * 1.6, y0=y0, goal=goal)
        errors.append(float(np.linalg.norm(y[-1] - goal)))
        pts.append(y)
        label = "generalisation to new goals" if k == 0 else None
        ax3.plot(*y.T, color="tab:blue", lw=1.3, label=label)
        ax3.scatter(*goal, color="tab:blue", marker="*", s=80)
        ax2.plot(y[:, 1], y[:, 2], color="tab:blue", lw=1.3, label=label)
        ax2.plot(goal[1], goal[2], "*", color="tab:blue", ms=10)
    ax3.scatter(*goal0, color="tab:red", marker="*", s=120)
    ax2.plot(goal0[1], goal0[2], "*", color="tab:red", ms=12)
    _equal_3d(ax3, np.vstack(pts))
    ax3.view_init(elev=20, azim=-140)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.legend(fontsize=8, loc="upper left")
    ax2.set_aspect("equal")
    ax2.set_xlabel("y (robot's right) [m]")
    ax2.set_ylabel("z (up) [m]")
    ax2.set_title("front view (as the robot sees it)", fontsize=10)
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="best")
    caption = (
        "fig:dmp_generalisation - DMP generalisation. Given one demonstration (red; the bundled synthetic "
        "pick_and_place.csv, preprocessed as learned), rolling out eq:dmp_1_c with the learned forcing term "
        "eq:dmp_rbf (skill pick_and_place, 50 basis functions) from the demonstrated start generalises to new "
        f"goals (blue, {len(GOAL_OFFSETS)} goals up to 5 cm from the demonstrated one; stars mark the goals). "
        f"Final error after 1.6 tau: at most {1e3 * max(errors):.2f} mm.")
    return _save(fig, folder, "fig_dmp_generalisation", caption)


# --------------------------------------------------------------------------- fig:main_result
#: When the obstacle of fig:main_result appears [s into the roll-out]: unexpected, as in
#: the paper ("generalise in real-time to the presence of unexpected obstacles").
MAIN_RESULT_APPEAR = 0.6


def _appearing(task: Any, t: float) -> Any:
    """``task`` with each obstacle's first ``appear`` event at ``t`` s instead of its own."""
    import dataclasses

    obstacles = []
    for ob in task.obstacles:
        events = list(ob.events)
        if events and events[0].action == "appear":
            events[0] = dataclasses.replace(events[0], t=max(events[0].t, t))
        obstacles.append(dataclasses.replace(ob, events=tuple(events)))
    return dataclasses.replace(task, obstacles=tuple(obstacles))


def fig_main_result(library: Any, folder: Path) -> tuple[Path, Path, Path]:
    from qpdual.dual_arm.object_frame import object_frame_rollouts, plot_rollouts
    from qpdual.sim.tasks import load_task

    task = _appearing(load_task("object_frame_only"), MAIN_RESULT_APPEAR)
    rollouts = object_frame_rollouts(task, library.load("pick_and_place"), library.load("avoid_conservative"))
    png = plot_rollouts(rollouts, folder / "fig_main_result.png", "Dual-arm pick-and-place in the object frame",
                        parcel_size=task.parcel.size, formats=("png", "svg"))
    lines = []
    for r in rollouts:
        err = np.linalg.norm(r.position[-1] - r.goal)
        moving = r.t <= r.duration
        near = "" if not len(r.obstacles) else (
            f", closest to the obstacle centre while moving "
            f"{1e3 * np.min(np.linalg.norm(r.position[moving] - r.obstacles[0], axis=1)):.1f} mm"
            f" (the goal is {1e3 * np.linalg.norm(r.goal - r.obstacles[0]):.1f} mm from it)")
        lines.append(f"{r.name}: final error {err * 1e3:.2f} mm after {r.t[-1]:.1f} s{near}")
    caption = (
        "fig:main_result - dual-arm pick-and-place of a parcel (brown outline, drawn at three instants of the "
        "roll-out with the obstacle) in the presence of an obstacle (grey prism), in the object frame (no robot). "
        "Demonstration (red), inference to a new start and goal (blue), inference with obstacle avoidance "
        "(black: the avoid_conservative skill coupled in, eq:oa_main, from the moment the obstacle appears, "
        f"{MAIN_RESULT_APPEAR:.1f} s into the roll-out). 3-D view and top, front and side "
        "projections in root_link (x backward, y to the robot's right, z up). Task object_frame_only; as in the "
        "closed loop, the obstacle-avoidance weight is 1 during the 2.5 s roll-out and 0 while the parcel "
        "settles on the goal.\n" + "\n".join(lines))
    return png, png.with_suffix(".svg"), _caption(folder, "fig_main_result", caption)


def _caption(folder: Path, label: str, caption: str) -> Path:
    path = folder / f"{label}.txt"
    atomic_write_text(path, caption.strip() + "\n")
    return path


# --------------------------------------------------------------------------- fig:icub_results
#: Camera of fig:icub_results: in front of the robot, on its left (azimuth 60 deg), above
#: the table: both palms on the parcel, the raise, the obstacle and the robot's body all in view
#: (from the side, 90 deg, the near arm hid the parcel and the official meshes' shells were
#: cut open by the near clipping plane).
ICUB_RESULTS_CAMERA: dict[str, Any] = dict(lookat=(-0.26, 0.0, 0.02), distance=0.8, azimuth=60.0, elevation=-20.0)


def _icub_run(task_name: str, library: Path, runs: Path, width: int, height: int, n_frames: int,
              robot: Any = None):
    from qpdual.evaluation.video import CameraSpec, render_qpos_frames
    from qpdual.sim.options import RunOptions
    from qpdual.sim.runner import run_task

    outcome = run_task(task_name, library, out=runs / task_name, plots=False,
                       options=RunOptions(robot=robot))
    r = outcome.result
    log = r.log
    transport = np.flatnonzero(log.phase == 2)
    first = int(transport[0]) if transport.size else 0
    # the raise begins, is under way (after the obstacle of (b) appeared at 2 s), ends
    ticks = sorted({int(i) for i in np.linspace(first, log.size - 1, n_frames)})
    snaps = [(r.qpos_trace[i], r.mocap_trace[i]) for i in ticks]
    frames = render_qpos_frames(outcome.model, snaps, width=width, height=height,
                                camera=CameraSpec(**ICUB_RESULTS_CAMERA))
    return outcome, ticks, frames


def fig_icub_results(library: Any, folder: Path, *, width: int = 320, height: int = 300,
                     n_frames: int = 3, robot: Any = None) -> tuple[Path, Path, Path]:
    from qpdual.skills.demonstrations import load_demonstration
    from qpdual.skills.make_bundled_demos import bundled_demonstration
    from qpdual.skills.preprocessing import preprocess

    runs = folder / "icub_runs"
    demo, _ = preprocess(load_demonstration(bundled_demonstration("pick_and_raise.csv")), cutoff_hz=5.0)
    fig = _figure(11.0, 8.0)
    grid = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.25))
    lines = []
    path_axes: list[Any] = []
    panels = (("pick_and_raise", "a", "following the learned task dynamics"),
              ("pick_and_raise_obstacle", "b", "avoiding the obstacle (blue cross)"))
    for col, (task_name, letter, what) in enumerate(panels):
        outcome, ticks, frames = _icub_run(task_name, library.folder, runs, width, height, n_frames,
                                           robot=robot)
        log = outcome.result.log
        ax = fig.add_subplot(grid[0, col])
        ax.imshow(np.hstack(frames))
        ax.set_xticks([(k + 0.5) * width for k in range(len(frames))],
                      [f"t = {log.t[i]:.1f} s" for i in ticks], fontsize=8)
        ax.set_yticks([])
        ax.set_title(f"({letter}) {task_name}: {what}", fontsize=10)
        ax = fig.add_subplot(grid[1, col], sharex=path_axes[0] if path_axes else None,
                             sharey=path_axes[0] if path_axes else None)
        path_axes.append(ax)
        held = log.phase >= 2
        p = log.parcel_position
        shift = p[np.argmax(held)] - demo.position[0]  # the demonstration from where the raise began
        ax.plot(demo.position[:, 0] + shift[0], demo.position[:, 2] + shift[2], color="tab:red", lw=1.2, ls="--",
                label="demonstration (from the raise's start)")
        ax.plot(p[:, 0], p[:, 2], color="tab:red", lw=2.2, label="parcel (executed)")
        goal = np.asarray(log.metadata.goal_position)
        ax.plot(goal[0], goal[2], "*", color="tab:red", ms=14, mec="k", mew=0.5, label="goal")
        for ev in log.metadata.obstacle_events:
            if ev.kind == "appear":
                ax.plot(ev.position[0], ev.position[2], "x", color="tab:blue", ms=14, mew=3,
                        label=f"obstacle (appears at {ev.t:.1f} s)")
        for i in ticks:
            ax.annotate(f"{log.t[i]:.1f} s", (p[i, 0], p[i, 2]), fontsize=7, xytext=(4, -10),
                        textcoords="offset points")
            ax.plot(p[i, 0], p[i, 2], "o", color="tab:red", ms=4)
        ax.set_aspect("equal", adjustable="box")
        # x increasing to the right: forward (x < 0) to the left, as in the frames above
        ax.set_xlabel("x (backward) [m]; forward is to the left")
        ax.set_ylabel("z (up) [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")  # the path is on the right, the obstacle top left
        lines.append(f"({letter}) " + _outcome_line(task_name, outcome.metrics))
    from qpdual.robot.description import load_robot

    name = load_robot(robot).name
    model = ("the official model's meshes" if name == "icub-official" else
             "capsules and boxes" if name == "icub" else f"robot description {name!r}")
    caption = (
        f"fig:icub_results - the iCub (MuJoCo model {name}: {model}) picking a parcel from the table and "
        "raising it with the learned dynamics (red trajectory) to a goal configuration (red star), "
        "in the closed loop (QP "
        "controller, force-based grasp maintenance eq:grasp_m). (a) Following the task dynamics learned from the "
        "(synthetic) demonstration. (b) Modifying them in real time to avoid an obstacle that appears during the "
        "raise (blue cross). Top: rendered frames (camera in front of the robot, on its left); bottom: side view "
        "(from the robot's left) of the parcel's path in root_link.\n" + "\n".join(lines))
    return _save(fig, folder, "fig_icub_results", caption)


def _outcome_line(task_name: str, metrics: Any) -> str:
    """One run's verdict and the numbers behind it, for a caption."""
    value = lambda name: metrics[name].value if name in metrics else None  # noqa: E731
    parts = [f"{task_name}: {'SUCCESS' if metrics.success else 'FAILED'}"]
    goal_error = value("goal_position_error")
    if goal_error is not None:
        parts.append(f"goal error {1e3 * goal_error:.1f} mm")
    parts.append(f"dropped: {'yes' if value('dropped') else 'no'}")
    in_band = value("force_in_band_fraction")
    if in_band is not None:
        parts.append(f"palm force in band {100 * in_band:.0f} % of the hold")
    clearance = value("min_clearance")
    if clearance is not None and np.isfinite(clearance):
        parts.append(f"min clearance to the obstacle {1e3 * clearance:.1f} mm")
    return "; ".join(parts)


_BUILDERS = {"fig_icub_oa_data": fig_icub_oa_data, "fig_dmp_generalisation": fig_dmp_generalisation,
             "fig_main_result": fig_main_result, "fig_icub_results": fig_icub_results}


def write_figures(out: str | os.PathLike[str], library: str | os.PathLike[str], *,
                  only: Sequence[str] | None = None, log: Log | None = None,
                  robot: Any = None) -> list[FigureFiles]:
    """Regenerate the paper's figures (all, or ``only`` those labels) into ``out``;
    fig:icub_results runs on ``robot`` (a bundled name or description file; default
    ``icub``; ``icub-official`` draws the iCub's meshes)."""
    from qpdual.errors import InputError
    from qpdual.skills.bundled import ensure_library

    labels = list(FIGURES) if not only else [name.replace(":", "_") for name in only]
    unknown = [name for name in labels if name not in FIGURES]
    if unknown:
        raise InputError("figures", "--only", f"figure labels among {list(FIGURES)}", f"{unknown}")
    needed = sorted({skill for name in labels for skill in FIGURES[name]})
    lib = ensure_library(library, needed, log=log)
    folder = Path(out)
    written = []
    for label in labels:
        start = time.perf_counter()
        if label == "fig_icub_results":
            png, svg, caption = fig_icub_results(lib, folder, robot=robot)
        else:
            png, svg, caption = _BUILDERS[label](lib, folder)
        written.append(FigureFiles(label, png, svg, caption, time.perf_counter() - start))
        if log is not None:
            log(f"{label}: {png} ({written[-1].seconds:.1f} s)")
    return written
