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
from dataclasses import dataclass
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

    @property
    def min_clearance(self) -> float:
        """Closest approach (m) of the object frame to an obstacle's centre (inf: none)."""
        if len(self.obstacles) == 0:
            return float("inf")
        return float(np.min(np.linalg.norm(self.position[:, None, :] - self.obstacles[None], axis=2)))


def object_frame_rollouts(task: Any, dmp: Any, avoidance: Any | None, *, settle: float = 2.0) -> list[ObjectRollout]:
    """Roll out every ``task.rollouts`` entry at the task's control rate (plus ``settle`` s)."""
    dt = task.control_period
    by_name = {ob.name: ob for ob in task.obstacles}
    out = []
    for spec in task.rollouts:
        obstacles = []
        sizes = []
        for name in spec.obstacles:
            present, position = by_name[name].state_at(0.0)
            if present:
                obstacles.append(position)
                sizes.append((by_name[name].shape, by_name[name].size))
        skill = DMPObjectSkill(dmp, avoidance if obstacles else None, max_obstacles=max(1, len(obstacles)))
        for k, p in enumerate(obstacles):
            skill.set_obstacle(k, p)
        skill.start(0.0, spec.start, spec.goal, spec.duration)
        n = int(round((spec.duration + settle) / dt)) + 1
        path = np.empty((n, 3))
        for i in range(n):
            motion = skill.object_motion(i * dt, {})
            path[i] = motion.position
        out.append(ObjectRollout(spec.name, np.arange(n) * dt, path, np.array(obstacles).reshape(-1, 3), sizes,
                                 np.asarray(spec.goal, dtype=float)))
    return out


def plot_rollouts(rollouts: list[ObjectRollout], path: str | os.PathLike[str], title: str = "") -> Path:
    """3-D figure of the roll-outs, obstacles (boxes or spheres) and goals (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    drawn = set()
    for r in rollouts:
        colour = COLOURS.get(r.name, None)
        ax.plot(*r.position.T, color=colour, lw=2, label=r.name.replace("_", " "))
        ax.scatter(*r.position[0], color=colour, s=20)
        ax.scatter(*r.goal, color=colour, marker="*", s=120)
        for centre, (shape, size) in zip(r.obstacles, r.obstacle_sizes):
            key = tuple(np.round(centre, 6))
            if key in drawn:
                continue
            drawn.add(key)
            if shape == "sphere":
                u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 8j]
                rad = size[0]
                ax.plot_wireframe(centre[0] + rad * np.cos(u) * np.sin(v), centre[1] + rad * np.sin(u) * np.sin(v),
                                  centre[2] + rad * np.cos(v), color="grey", lw=0.5)
            else:
                h = np.asarray(size)
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + centre
                for a in range(8):
                    for b in range(a + 1, 8):
                        if np.sum(np.abs(corners[a] - corners[b]) > 1e-12) == 1:
                            ax.plot(*np.stack([corners[a], corners[b]]).T, color="grey", lw=1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    allp = np.concatenate([r.position for r in rollouts])
    centre, span = allp.mean(axis=0), max(np.ptp(allp, axis=0).max(), 0.05) / 2 * 1.2
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_zlim(centre[2] - span, centre[2] + span)
    ax.set_title(title or "object-frame roll-outs")
    ax.legend(loc="upper left", fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_rollouts(rollouts: list[ObjectRollout], folder: str | os.PathLike[str], title: str = "") -> dict[str, Path]:
    """``object_frame.png`` and ``rollouts.json`` (paths, clearances) in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    figure = plot_rollouts(rollouts, folder / "object_frame.png", title)
    doc = {r.name: {"t": r.t.tolist(), "position": r.position.round(6).tolist(),
                    "goal": r.goal.tolist(), "final_error_m": float(np.linalg.norm(r.position[-1] - r.goal)),
                    "min_clearance_to_obstacle_centre_m": r.min_clearance} for r in rollouts}
    target = folder / "rollouts.json"
    atomic_write_text(target, json.dumps(doc))
    return {"figure": figure, "data": target}
