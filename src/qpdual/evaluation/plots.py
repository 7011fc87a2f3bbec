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
    mask = log.phase == PHASES.index("transport")
    if np.any(mask):
        t = log.t[mask]
        ax.axvspan(t[0], t[-1], color="0.9", zorder=0, label="transport")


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


def plot_paths_3d(log: RunLog, path: str | os.PathLike[str]) -> Path:
    """Parcel and hand paths in root_link with the goal, the desired path and obstacles."""
    fig = _figure(7.0, 6.0)
    ax = fig.add_subplot(projection="3d")
    p = log.parcel_position
    ax.plot(*p.T, color="saddlebrown", linewidth=2.0, label="parcel")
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
    ax.set_title(f"{log.metadata.task}: paths in root_link")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_force(log: RunLog, path: str | os.PathLike[str]) -> Path:
    """Palm normal force per hand with the band [0.5, 2] F of the commanded squeeze F, over time."""
    fig = _figure(8.0, 5.0)
    axes = fig.subplots(2, 1, sharex=True)
    for k, (ax, side) in enumerate(zip(axes, SIDES)):
        _shade_transport(ax, log)
        band = log.force_band
        if np.any(np.isfinite(band)):
            ax.fill_between(log.t, band[:, 0], band[:, 1], color="tab:green", alpha=0.2, label="band [0.5, 2] F (commanded)")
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
            ax.axhline(threshold * 1e3, color="k", linestyle="--", linewidth=1.0, label="contact")
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no obstacle during the run", transform=ax.transAxes, ha="center", va="center")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("clearance [mm]")
    ax.set_title("obstacles to robot links and parcel")
    return _save(fig, path)


def plot_chain_error(log: RunLog, path: str | os.PathLike[str], *, threshold: float | None = 0.002) -> Path:
    """Closed-chain error (position mm, angle deg) and palm slip (mm) over time."""
    fig = _figure(8.0, 6.0)
    axes = fig.subplots(3, 1, sharex=True)
    series = [
        (log.chain_position_err * 1e3, "closed-chain position error [mm]", threshold),
        (np.degrees(log.chain_angle_err), "closed-chain angle error [deg]", None),
    ]
    for ax, (y, label, thr) in zip(axes[:2], series):
        _shade_transport(ax, log)
        if np.any(np.isfinite(y)):
            ax.plot(log.t, y, color="tab:orange")
            if thr is not None:
                ax.axhline(thr * 1e3, color="k", linestyle="--", linewidth=1.0)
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
