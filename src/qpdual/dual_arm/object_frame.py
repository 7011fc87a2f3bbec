"""Object-frame-only roll-outs: the paper's synthetic pick-and-place figure, no robot.

"Synthetic Pick-and-Place Task" (Pairet et al. 2018): the demonstration (red), the DMP's
generalisation to a new start and goal (blue), and the same with the obstacle-avoidance
skill coupled in (``eq:dmp_1_c`` + ``eq:oa_main``), steering around an obstacle (black).
:func:`object_frame_rollouts` rolls the absolute skills out exactly as the controller's
:class:`qpdual.dual_arm.rollout.DMPObjectSkill` does, tick by tick; :func:`plot_rollouts`
draws them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.dual_arm.rollout import DMPObjectSkill
from qpdual.files import atomic_write_text

COLOURS = {"demonstration": "tab:red", "new_goal": "tab:blue", "new_goal_obstacle": "black"}


@dataclass
class ObjectRollout:
    name: str
    t: np.ndarray  # (T,) s
    position: np.ndarray  # (T, 3) m
    obstacles: np.ndarray  # (m, 3) m
    obstacle_sizes: list[tuple[str, tuple[float, ...]]]
    goal: np.ndarray
    #: (m,) s: when each obstacle appeared (0: there from the start)
    appear_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    start: np.ndarray | None = None
    duration: float = 0.0

    @property
    def min_clearance(self) -> float:
        """Closest approach (m) of the object frame to an obstacle's centre (inf: none)."""
        if len(self.obstacles) == 0:
            return float("inf")
        return float(np.min(np.linalg.norm(self.position[:, None, :] - self.obstacles[None], axis=2)))


def object_frame_rollouts(task: Any, dmp: Any, avoidance: Any | None, *, settle: float = 2.0) -> list[ObjectRollout]:
    """Roll out every ``task.rollouts`` entry at the task's control rate (plus ``settle`` s).

    As in the closed loop, the obstacles follow their events tick by tick (one may appear
    during the roll-out), and the obstacle-avoidance coupling is weighted
    :math:`w_{oa} = 1` for the roll-out's ``duration`` and :math:`w_{oa} = 0` while it
    settles on the goal (the closed loop's ``place`` phase). Keeping :math:`w_{oa} = 1`
    during the settle let an obstacle beside the goal steer the slow final approach into a
    hook that was still 8 mm off the goal 2 s later: ``eq:oa_main`` has no distance term,
    so an obstacle 7 cm away turns the velocity as much as one 1 cm away.
    """
    dt = task.control_period
    by_name = {ob.name: ob for ob in task.obstacles}
    out = []
    for spec in task.rollouts:
        named = [by_name[name] for name in spec.obstacles]
        skill = DMPObjectSkill(dmp, avoidance if named else None, max_obstacles=max(1, len(named)))
        skill.start(0.0, spec.start, spec.goal, spec.duration)
        n = int(round((spec.duration + settle) / dt)) + 1
        path = np.empty((n, 3))
        seen: dict[int, np.ndarray] = {}
        appear: dict[int, float] = {}
        for i in range(n):
            t = i * dt
            for k, ob in enumerate(named):
                present, position = ob.state_at(t)
                skill.set_obstacle(k, position if present else None)
                if present:
                    seen[k] = np.asarray(position, dtype=float)
                    appear.setdefault(k, t)
            skill.avoidance_weight = 1.0 if t <= spec.duration + 1e-9 else 0.0
            path[i] = skill.object_motion(t, {}).position
        keys = sorted(seen)
        out.append(ObjectRollout(spec.name, np.arange(n) * dt, path, np.array([seen[k] for k in keys]).reshape(-1, 3),
                                 [(named[k].shape, named[k].size) for k in keys], np.asarray(spec.goal, dtype=float),
                                 np.array([appear[k] for k in keys]), np.asarray(spec.start, dtype=float),
                                 float(spec.duration)))
    return out


#: The three views of :func:`plot_rollouts`: (title, horizontal axis, vertical axis,
#: flip the vertical axis). root_link: x backward, y right, z up (forward is x < 0).
VIEWS = (("top view (forward is up)", 1, 0, True), ("front view (as the robot sees it)", 1, 2, False),
         ("side view (forward is left)", 0, 2, False))
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
PARCEL_COLOUR = "saddlebrown"
OBSTACLE_COLOUR = "0.45"


def _box_corners(centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    signs = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=float) * 2 - 1
    return centre + signs * half


def _draw_box_3d(ax, centre, half, colour, alpha, lw=1.0) -> None:
    c = _box_corners(np.asarray(centre, float), np.asarray(half, float))
    for a, b in _BOX_EDGES:
        ax.plot(*c[[a, b]].T, color=colour, lw=lw, alpha=alpha)


def _draw_obstacle(ax, centre, shape, size, view=None, alpha=0.9) -> None:
    from matplotlib.patches import Circle, Rectangle

    centre = np.asarray(centre, float)
    if view is None:
        if shape == "sphere":
            u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 8j]
            rad = size[0]
            ax.plot_wireframe(centre[0] + rad * np.cos(u) * np.sin(v), centre[1] + rad * np.sin(u) * np.sin(v),
                              centre[2] + rad * np.cos(v), color=OBSTACLE_COLOUR, lw=0.6, alpha=alpha)
        else:
            _draw_box_3d(ax, centre, size, OBSTACLE_COLOUR, alpha, lw=1.2)
        return
    h, v = view
    if shape == "sphere":
        ax.add_patch(Circle((centre[h], centre[v]), size[0], color=OBSTACLE_COLOUR, alpha=0.6 * alpha))
    else:
        half = np.asarray(size, float)
        ax.add_patch(Rectangle((centre[h] - half[h], centre[v] - half[v]), 2 * half[h], 2 * half[v],
                               color=OBSTACLE_COLOUR, alpha=0.6 * alpha))


def _parcel_instants(r: ObjectRollout, n: int) -> list[int]:
    """Tick indices at which to draw the parcel: evenly spread over the roll-out's duration."""
    end = int(np.searchsorted(r.t, r.duration)) if r.duration > 0 else len(r.t) - 1
    return [int(i) for i in np.linspace(0, min(end, len(r.t) - 1), n)]


def plot_rollouts(rollouts: list[ObjectRollout], path: str | os.PathLike[str], title: str = "", *,
                  parcel_size: tuple[float, float, float] | None = None, parcel_rollout: str = "new_goal_obstacle",
                  parcel_instants: int = 3, formats: tuple[str, ...] = ("png",)) -> Path:
    """The roll-outs in 3-D and in top, front and side projections (root_link, m).

    The obstacles (grey; an obstacle that appears during the roll-out is marked with its
    time), the goals (stars), and the parcel (``parcel_size``: full edges [m]) outlined in
    brown at ``parcel_instants`` instants of the ``parcel_rollout`` roll-out. Writes
    ``path`` with each suffix of ``formats`` (``png``, ``svg``); returns the first.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(12, 8.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 3, height_ratios=(1.35, 1.0))
    ax3 = fig.add_subplot(grid[0, :], projection="3d")
    views = [fig.add_subplot(grid[1, k]) for k in range(3)]
    by_name = {r.name: r for r in rollouts}
    carried = by_name.get(parcel_rollout)
    half = None if parcel_size is None else np.asarray(parcel_size, float) / 2
    obstacles_drawn: dict[tuple, tuple[str, tuple, float]] = {}
    for r in rollouts:
        for centre, (shape, size), t0 in zip(r.obstacles, r.obstacle_sizes, r.appear_times if len(r.appear_times) else
                                             np.zeros(len(r.obstacles))):
            obstacles_drawn.setdefault(tuple(np.round(centre, 6)), (shape, tuple(np.atleast_1d(size)), float(t0)))
    for r in rollouts:
        colour = COLOURS.get(r.name, None)
        label = r.name.replace("_", " ")
        ax3.plot(*r.position.T, color=colour, lw=2, label=label)
        ax3.scatter(*r.position[0], color=colour, s=20)
        ax3.scatter(*r.goal, color=colour, marker="*", s=140, edgecolor="k", lw=0.5)
        for ax, (_, h, v, _) in zip(views, VIEWS):
            ax.plot(r.position[:, h], r.position[:, v], color=colour, lw=1.8)
            ax.plot(r.position[0, h], r.position[0, v], "o", color=colour, ms=4)
            ax.plot(r.goal[h], r.goal[v], "*", color=colour, ms=12, mec="k", mew=0.5)
    for centre, (shape, size, t0) in obstacles_drawn.items():
        _draw_obstacle(ax3, centre, shape, size)
        for ax, (_, h, v, _) in zip(views, VIEWS):
            _draw_obstacle(ax, centre, shape, size, (h, v))
            if t0 > 0:
                ax.annotate(f"appears at {t0:.1f} s", (centre[h], centre[v]), fontsize=7, xytext=(4, 4),
                            textcoords="offset points")
    instants = [] if carried is None or half is None else _parcel_instants(carried, parcel_instants)
    for i in instants:
        from matplotlib.patches import Rectangle

        assert carried is not None and half is not None  # instants is empty otherwise
        c = carried.position[i]
        _draw_box_3d(ax3, c, half, PARCEL_COLOUR, 0.55)
        for ax, (_, h, v, _) in zip(views, VIEWS):
            ax.add_patch(Rectangle((c[h] - half[h], c[v] - half[v]), 2 * half[h], 2 * half[v], fill=False,
                                   ec=PARCEL_COLOUR, lw=1.0, alpha=0.7))
            ax.annotate(f"{carried.t[i]:.1f} s", (c[h], c[v]), fontsize=7, color=PARCEL_COLOUR,
                        xytext=(3, -9), textcoords="offset points")
    allp = np.concatenate([r.position for r in rollouts] + [np.array(list(obstacles_drawn)).reshape(-1, 3)])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre, span = (lo + hi) / 2, max(float(np.max(hi - lo)), 0.05) / 2 * 1.25
    for k, setter in enumerate((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim)):
        setter(centre[k] - span, centre[k] + span)
    ax3.set_box_aspect((1, 1, 1))
    ax3.view_init(elev=22, azim=-150)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    axis_name = ("x (backward) [m]", "y (robot's right) [m]", "z (up) [m]")
    for ax, (name, h, v, flip) in zip(views, VIEWS):
        ax.set_xlim(centre[h] - span, centre[h] + span)
        ax.set_ylim(centre[v] - span, centre[v] + span)
        if flip:
            ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(axis_name[h], fontsize=8)
        ax.set_ylabel(axis_name[v], fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles, _ = ax3.get_legend_handles_labels()
    handles += [Line2D([], [], color=OBSTACLE_COLOUR, lw=6, alpha=0.6, label="obstacle"),
                Line2D([], [], ls="none", marker="*", color="0.3", ms=10, label="goal")]
    if instants:
        handles.append(Line2D([], [], color=PARCEL_COLOUR, lw=1.2,
                              label=f"parcel ({parcel_rollout.replace('_', ' ')})"))
    ax3.legend(handles=handles, loc="upper left", fontsize=8)
    ax3.set_title(title or "object-frame roll-outs")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for fmt in formats:
        fig.savefig(path.with_suffix("." + fmt), format=fmt)
    return path.with_suffix("." + formats[0])


def write_rollouts(rollouts: list[ObjectRollout], folder: str | os.PathLike[str], title: str = "", *,
                   parcel_size: tuple[float, float, float] | None = None) -> dict[str, Path]:
    """``object_frame.png`` and ``rollouts.json`` (paths, clearances) in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    figure = plot_rollouts(rollouts, folder / "object_frame.png", title, parcel_size=parcel_size)
    doc = {r.name: {"t": r.t.tolist(), "position": r.position.round(6).tolist(),
                    "goal": r.goal.tolist(), "final_error_m": float(np.linalg.norm(r.position[-1] - r.goal)),
                    "min_clearance_to_obstacle_centre_m": r.min_clearance} for r in rollouts}
    target = folder / "rollouts.json"
    atomic_write_text(target, json.dumps(doc))
    return {"figure": figure, "data": target}
