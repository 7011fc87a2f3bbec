"""The report's figures (PNG), drawn on matplotlib's Agg canvas.

Figures are built as :class:`matplotlib.figure.Figure` objects with an explicit
``FigureCanvasAgg``: no pyplot, so no global figure registry and no backend switch for the
caller. Lengths are drawn in mm on time plots, m in 3-D; angles in degrees.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from qpdual.evaluation.log import PHASES, SIDES, ObstacleEvent, RunLog

_SIDE_COLOUR = {"left": "tab:blue", "right": "tab:red"}
_DEMO_COLOUR = "tab:green"


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="tight")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def _shade_transport(ax, log: RunLog) -> None:
    """Shade the transport and mark every phase boundary (dotted line, phase name on top)."""
    mask = log.phase == PHASES.index("transport")
    if np.any(mask):
        t = log.t[mask]
        ax.axvspan(t[0], t[-1], color="0.9", zorder=0, label="transport")
    changes: np.ndarray | list[int] = np.concatenate([[0], np.flatnonzero(np.diff(log.phase)) + 1]) if log.size else []
    for i in changes:
        ax.axvline(log.t[i], color="0.5", linestyle=":", linewidth=0.8, zorder=0)
        ax.text(log.t[i], 1.0, " " + PHASES[int(log.phase[i])], transform=ax.get_xaxis_transform(), fontsize=6,
                color="0.35", va="top", ha="left")


def demonstration_path(log: RunLog, demonstration) -> np.ndarray | None:
    """The demonstrated positions (T, 3) moved to start where the transport started, or None."""
    if demonstration is None:
        return None
    demo = np.asarray(getattr(demonstration, "position", demonstration), dtype=float)
    if demo.ndim != 2 or demo.shape[1] != 3 or len(demo) == 0:
        return None
    transport = np.flatnonzero(log.phase == PHASES.index("transport"))
    start = log.parcel_position[transport[0] if transport.size else 0]
    return demo - demo[0] + start


def obstacle_snapshots(events: list[ObstacleEvent]) -> list[tuple[ObstacleEvent, bool]]:
    """Where to draw each obstacle: its appearance and its last position per lifetime.

    Returns ``(event, is_last)`` pairs; a slot that moves many times is drawn twice (where
    it appeared, faint, and where it was last) with its centre's track in between.
    """
    out: list[tuple[ObstacleEvent, bool]] = []
    last: dict[int, ObstacleEvent] = {}
    first: dict[int, ObstacleEvent] = {}
    for ev in events:
        if ev.kind == "appear":
            if ev.slot in first:
                out.append((first[ev.slot], False))
                if last[ev.slot] is not first[ev.slot]:
                    out.append((last[ev.slot], True))
            first[ev.slot] = last[ev.slot] = ev
        elif ev.slot in first:
            last[ev.slot] = ev
            if ev.kind == "vanish":
                out.append((first[ev.slot], last[ev.slot] is first[ev.slot]))
                if last[ev.slot] is not first[ev.slot]:
                    out.append((ev, True))
                del first[ev.slot], last[ev.slot]
    for slot in first:
        out.append((first[slot], last[slot] is first[slot]))
        if last[slot] is not first[slot]:
            out.append((last[slot], True))
    return out


def _draw_obstacle(ax, ev: ObstacleEvent, alpha: float) -> None:
    c = np.asarray(ev.position)
    if ev.shape == "sphere":
        r = ev.size[0]
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                          color="0.35", linewidth=0.6, alpha=alpha)
    else:
        h = np.asarray(ev.size)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
        for a in range(8):
            for b in range(a + 1, 8):
                if np.sum(np.abs(corners[a] - corners[b]) > 1e-12) == 1:
                    ax.plot(*corners[[a, b]].T, color="0.35", linewidth=0.8, alpha=alpha)


def plot_paths_3d(log: RunLog, path: str | os.PathLike[str], demonstration=None) -> Path:
    """Parcel and hand paths in root_link with the goal, the desired path, obstacles and the
    demonstration (moved to the transport's start) when given."""
    fig = _figure(7.0, 6.0)
    ax = fig.add_subplot(projection="3d")
    p = log.parcel_position
    ax.plot(*p.T, color="saddlebrown", linewidth=2.0, label="parcel")
    demo = demonstration_path(log, demonstration)
    if demo is not None:
        ax.plot(*demo.T, color=_DEMO_COLOUR, linestyle="-.", linewidth=1.4, label="demonstration")
    if np.any(np.isfinite(log.desired_position[:, 0])):
        d = log.desired_position
        ax.plot(*d.T, color="k", linestyle="--", linewidth=1.0, label="desired object")
    for k, side in enumerate(SIDES):
        ax.plot(*log.hand_position[:, k].T, color=_SIDE_COLOUR[side], linewidth=1.0, label=f"{side} hand")
    ax.scatter(*p[0], color="saddlebrown", marker="o", s=30, label="start")
    goal = np.asarray(log.metadata.goal_position)
    ax.scatter(*goal, color="gold", edgecolor="k", marker="*", s=180, label="goal")
    drops = np.flatnonzero(log.dropped)
    if drops.size:
        ax.scatter(*p[drops[0]], color="k", marker="x", s=60, label="dropped")
    events = log.metadata.obstacle_events
    for ev, is_last in obstacle_snapshots(events):
        _draw_obstacle(ax, ev, 0.9 if is_last else 0.3)
    for slot in sorted({ev.slot for ev in events}):
        track = np.array([ev.position for ev in events if ev.slot == slot and ev.kind != "vanish"])
        if len(track) > 1:
            ax.plot(*track.T, color="0.35", linestyle=":", linewidth=1.0)
    pts = np.vstack([p, log.hand_position.reshape(-1, 3), goal[None]]
                    + [np.asarray(ev.position)[None] for ev in events])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.05) * 1.1
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{log.metadata.task}: paths in root_link (x backward, forward is x < 0)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


#: Projections of :func:`plot_path_views`: (title, horizontal axis, vertical axis, flip vertical).
PATH_VIEWS = (("top view (robot at the bottom, facing up)", 1, 0, True),
              ("front view (as the robot sees it: its right on the right)", 1, 2, False),
              ("side view (robot on the right, facing left)", 0, 2, False))


def _draw_robot_marker(ax, h: int, v: int) -> None:
    """The robot's waist (root_link origin) and its facing (-x, forward) in one projection."""
    ax.plot(0.0, 0.0, marker="o", color="0.2", ms=9, zorder=5)
    if 0 in (h, v):
        d = (-0.06, 0.0) if h == 0 else (0.0, -0.06)
        ax.annotate("", xy=d, xytext=(0.0, 0.0), arrowprops=dict(arrowstyle="->", color="0.2", lw=1.5), zorder=5)
        ax.annotate("robot faces", d, fontsize=7, color="0.2", xytext=(3, 3), textcoords="offset points")
    else:
        ax.annotate("robot waist (facing into the page)", (0.0, 0.0), fontsize=7, color="0.2", xytext=(5, 5),
                    textcoords="offset points")


def plot_path_views(log: RunLog, path: str | os.PathLike[str], demonstration=None) -> Path:
    """Top, front and side projections of the parcel, hand and desired paths in root_link,
    with the robot's waist and facing, the goal, the obstacles and the demonstration."""
    from matplotlib.patches import Circle, Rectangle

    fig = _figure(13.0, 4.8)
    axes = fig.subplots(1, 3)
    p = log.parcel_position
    demo = demonstration_path(log, demonstration)
    goal = np.asarray(log.metadata.goal_position)
    snaps = obstacle_snapshots(log.metadata.obstacle_events)
    names = ("x (backward) [m]", "y (robot's right) [m]", "z (up) [m]")
    for ax, (title, h, v, flip) in zip(axes, PATH_VIEWS):
        _draw_robot_marker(ax, h, v)
        ax.plot(p[:, h], p[:, v], color="saddlebrown", lw=2.0, label="parcel")
        if np.any(np.isfinite(log.desired_position[:, 0])):
            ax.plot(log.desired_position[:, h], log.desired_position[:, v], "k--", lw=1.0, label="desired object")
        for k, side in enumerate(SIDES):
            ax.plot(log.hand_position[:, k, h], log.hand_position[:, k, v], color=_SIDE_COLOUR[side], lw=0.9,
                    label=f"{side} hand")
        if demo is not None:
            ax.plot(demo[:, h], demo[:, v], color=_DEMO_COLOUR, ls="-.", lw=1.4, label="demonstration")
        ax.plot(goal[h], goal[v], "*", color="gold", mec="k", ms=14, label="goal")
        for ev, is_last in snaps:
            c = np.asarray(ev.position)
            alpha = 0.7 if is_last else 0.3
            if ev.shape == "sphere":
                ax.add_patch(Circle((c[h], c[v]), ev.size[0], color="0.4", alpha=alpha))
            else:
                hx = np.asarray(ev.size)
                ax.add_patch(Rectangle((c[h] - hx[h], c[v] - hx[v]), 2 * hx[h], 2 * hx[v], color="0.4", alpha=alpha))
        if snaps:
            ax.plot([], [], "s", color="0.4", alpha=0.7, ms=8, label=f"obstacle (appears at {snaps[0][0].t:.1f} s)")
        ax.set_aspect("equal", adjustable="datalim")
        if flip:
            ax.invert_yaxis()
        ax.set_title(title, fontsize=9)
        ax.set_xlabel(names[h], fontsize=8)
        ax.set_ylabel(names[v], fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7)
    return _save(fig, path)


def plot_force(log: RunLog, path: str | os.PathLike[str]) -> Path:
    """Palm normal force per hand with the band [0.5, 2] F of the commanded squeeze F, over time."""
    fig = _figure(8.0, 5.0)
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, side) in enumerate(zip(axes, SIDES)):
        _shade_transport(ax, log)
        band = log.force_band
        if np.any(np.isfinite(band)):
            ax.fill_between(log.t, band[:, 0], band[:, 1], color="tab:green", alpha=0.2,
                            label="band [0.5, 2] F (commanded)")
        f = log.contact_force[:, k]
        if np.any(np.isfinite(f)):
            ax.plot(log.t, f, color=_SIDE_COLOUR[side], linewidth=1.0, label=f"{side} palm")
        else:
            ax.text(0.5, 0.5, "force not sensed", transform=ax.transAxes, ha="center", va="center")
        ax.set_ylabel("normal force [N]")
        ax.set_title(f"{side} palm")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    return _save(fig, path)


def plot_clearance(log: RunLog, path: str | os.PathLike[str], *, threshold: float | None = 0.0) -> Path:
    """Minimum obstacle clearance over time (mm); gaps where no obstacle is present."""
    fig = _figure(8.0, 3.5)
    ax = fig.add_subplot()
    _shade_transport(ax, log)
    c = log.clearance
    if np.any(np.isfinite(c)):
        ax.plot(log.t, np.where(np.isfinite(c), c * 1e3, np.nan), color="tab:purple", label="clearance")
        if threshold is not None:
            ax.axhline(threshold * 1e3, color="k", linestyle="--", linewidth=1.0,
                       label=f"threshold {threshold * 1e3:.1f} mm (<= 0: contact)")
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no obstacle during the run", transform=ax.transAxes, ha="center", va="center")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("clearance [mm]")
    ax.set_title("obstacles to robot links and parcel")
    return _save(fig, path)


def plot_chain_error(log: RunLog, path: str | os.PathLike[str], *, threshold: float | None = 0.002,
                     angle_threshold: float | None = None) -> Path:
    """Closed-chain error (position mm, angle deg) and palm slip (mm) over time, with the
    thresholds (``threshold`` [m], ``angle_threshold`` [rad]) when given."""
    fig = _figure(8.0, 6.0)
    axes = fig.subplots(3, 1, sharex=True)
    series = [
        (log.chain_position_err * 1e3, "closed-chain position error [mm]",
         None if threshold is None else (threshold * 1e3, f"threshold {threshold * 1e3:.1f} mm")),
        (np.degrees(log.chain_angle_err), "closed-chain angle error [deg]",
         None if angle_threshold is None else (np.degrees(angle_threshold),
                                               f"threshold {np.degrees(angle_threshold):.1f} deg")),
    ]
    for ax, (y, label, thr) in zip(axes[:2], series):
        _shade_transport(ax, log)
        if np.any(np.isfinite(y)):
            ax.plot(log.t, y, color="tab:orange")
            if thr is not None:
                ax.axhline(thr[0], color="k", linestyle="--", linewidth=1.0, label=thr[1])
                ax.legend(loc="upper right", fontsize=8)
        else:
            ax.text(0.5, 0.5, "not recorded", transform=ax.transAxes, ha="center", va="center")
        ax.set_ylabel(label, fontsize=8)
    ax = axes[2]
    _shade_transport(ax, log)
    if np.any(np.isfinite(log.slip)):
        for k, side in enumerate(SIDES):
            ax.plot(log.t, log.slip[:, k] * 1e3, color=_SIDE_COLOUR[side], label=f"{side} palm")
        ax.legend(loc="upper left", fontsize=8)
    else:
        ax.text(0.5, 0.5, "not recorded", transform=ax.transAxes, ha="center", va="center")
    ax.set_ylabel("slip [mm]", fontsize=8)
    ax.set_xlabel("t [s]")
    return _save(fig, path)
