"""Reachability map of the two-hand grasp: where can the iCub hold a given parcel?

The iCub's reach is small (FACTS.md; issue 5: a 0.2 m sideways move plus a 0.10 m lift is
reachable with the torso free, not with 0.15 m, and not with the torso locked). For each
parcel-centre position on a grid, the controller itself (same QP, joint limits, velocity
limits, the iCub's extra joint constraints and the closed chain) is run kinematically from
a seed posture toward the palms-facing grasp of a parcel of the given width; the position
is *reachable* when both hands converge to their grasp poses within ``tolerance``.

    qpdual reachability --width 0.24 --x -0.28 --out reach.png

Neighbouring grid points warm-start from each other, so a map is a few seconds to a minute.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qpdual.control.config import ControllerConfig
from qpdual.control.controller import ControlStatus, DualArmController, Grasp
from qpdual.robot.description import RobotDescription, load_robot


def grasp_for(centre, width: float, offset_x: float | None = None, *,
              robot: RobotDescription | str | None = None) -> Grasp:
    """The palms-facing two-hand grasp of a parcel the simulation and the CLI use.

    ``centre`` (3,): the parcel centre in root_link (m); ``width`` (m): the parcel's
    extent along root y, i.e. the distance between the palms. The object frame is the
    parcel centre with root_link's axes (``Grasp.object_rotation`` = I); the left hand
    frame sits at ``[offset_x, s_L width/2, 0]`` in it, the right at ``[offset_x, s_R
    width/2, 0]`` (``s`` the hands' ``grasp_side``: -1, +1 on the iCub, whose root_link y
    points to its right), with the robot description's
    ``grasp_rotation`` (the iCub's: palms facing, thumbs up). ``offset_x`` (m, default
    the description's ``grasp_offset_x``): how far the hand frames sit toward the robot
    from the centre so the forearms clear the parcel's back face.

    Unlike :meth:`Grasp.palms_facing` (hand frames at the centre's x), this is the grasp
    of the bundled tasks; pass it to :class:`~qpdual.control.controller.DualArmController`.
    """
    description = load_robot(robot)
    if offset_x is None:
        offset_x = description.grasp_offset_x
    hands = []
    for side in ("left", "right"):
        sign = description.hands[side].grasp_side
        T = np.eye(4)
        T[:3, :3] = description.grasp_rotation[side]
        T[:3, 3] = [offset_x, sign * width / 2, 0.0]
        hands.append(T)
    return Grasp(np.asarray(centre, dtype=float), np.eye(3), hands[0], hands[1])


@dataclass
class ReachabilityMap:
    """``reachable[i, j]`` for parcel centre ``(x, ys[j], zs[i])`` (root_link, m);
    ``position_error`` / ``orientation_error`` the worst hand's residual (m, rad)."""

    x: float
    ys: np.ndarray
    zs: np.ndarray
    width: float
    lock_torso: bool
    reachable: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray


@dataclass(frozen=True)
class Convergence:
    """Where :func:`converge_to` ended: the posture ``q``, the worst hand's position (m) and
    angle (rad) error, and the worst controller status met on the way (a solver that
    failed is not an unreachable pose)."""

    q: np.ndarray
    position_error: float
    angle_error: float
    worst_status: ControlStatus


def converge_to(grasp: Grasp, q0: np.ndarray, *, lock_torso: bool, ticks: int, dt: float = 0.01,
                config: ControllerConfig | None = None,
                robot: RobotDescription | str | None = None) -> Convergence:
    """Run the controller kinematically toward ``grasp`` for ``ticks`` ticks.

    ``config`` (default: the defaults at ``dt``, ``lock_torso``) sets the limits, margins and
    gains, so the posture found respects exactly what the controller will enforce."""
    config = config or ControllerConfig(dt=dt, lock_torso=lock_torso)
    dt = config.dt
    controller = DualArmController(grasp=grasp, config=config, robot=robot)
    q, dq = q0.copy(), np.zeros_like(q0)
    worst = None
    for k in range(ticks):
        command, status = controller.step(q, dq, {}, k * dt)
        if worst is None or status.code > worst.code:
            worst = status
        q[:] = command.position
        dq[:] = command.velocity
    command, status = controller.step(q, np.zeros_like(q), {}, ticks * dt)
    if worst is None or status.code > worst.code:
        worst = status
    position = max(status.left_position_error, status.right_position_error)
    angle = max(status.left_orientation_error, status.right_orientation_error)
    return Convergence(q, position, angle, worst)


def converge(grasp: Grasp, q0: np.ndarray, *, lock_torso: bool, ticks: int, dt: float = 0.01,
             config: ControllerConfig | None = None,
             robot: RobotDescription | str | None = None) -> tuple[np.ndarray, float, float]:
    """:func:`converge_to` as ``(q, position error, angle error)``."""
    result = converge_to(grasp, q0, lock_torso=lock_torso, ticks=ticks, dt=dt, config=config,
                         robot=robot)
    return result.q, result.position_error, result.angle_error


def reachability_map(width: float, x: float, ys, zs, *, lock_torso: bool = False, ticks: int = 300,
                     tolerance: tuple[float, float] = (1e-3, math.radians(1.0)),
                     robot: RobotDescription | str | None = None) -> ReachabilityMap:
    """The map over the grid ``ys`` x ``zs`` at depth ``x`` for a parcel ``width`` m wide."""
    ys, zs = np.asarray(ys, dtype=float), np.asarray(zs, dtype=float)
    shape = (len(zs), len(ys))
    reachable = np.zeros(shape, dtype=bool)
    pos_err, ang_err = np.full(shape, np.nan), np.full(shape, np.nan)
    description = load_robot(robot)
    seed = description.nominal.copy()
    row_seed = seed
    for i, z in enumerate(zs):
        q_prev = row_seed
        for j, y in enumerate(ys):
            q, p, a = converge(grasp_for((x, y, z), width, robot=description), q_prev,
                               lock_torso=lock_torso, ticks=ticks, robot=description)
            ok = p <= tolerance[0] and a <= tolerance[1]
            if not ok and q_prev is not seed:  # a warm start can sit in a bad branch: retry
                q2, p2, a2 = converge(grasp_for((x, y, z), width, robot=description), seed,
                                      lock_torso=lock_torso, ticks=ticks, robot=description)
                if max(p2, 0) < p:
                    q, p, a = q2, p2, a2
                ok = p <= tolerance[0] and a <= tolerance[1]
            reachable[i, j], pos_err[i, j], ang_err[i, j] = ok, p, a
            q_prev = q if ok else seed
            if j == 0:
                row_seed = q if ok else seed
    return ReachabilityMap(float(x), ys, zs, float(width), lock_torso, reachable, pos_err, ang_err)


def plot_map(m: ReachabilityMap, path: str | os.PathLike[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    err = np.clip(m.position_error * 1e3, 1e-3, 100.0)
    dy = (m.ys[1] - m.ys[0]) / 2 if len(m.ys) > 1 else 0.01
    dz = (m.zs[1] - m.zs[0]) / 2 if len(m.zs) > 1 else 0.01
    image = ax.imshow(np.log10(err), origin="lower", cmap="RdYlGn_r", vmin=-1, vmax=2, aspect="auto",
                      extent=(m.ys[0] - dy, m.ys[-1] + dy, m.zs[0] - dz, m.zs[-1] + dz))
    for i, z in enumerate(m.zs):
        for j, y in enumerate(m.ys):
            ax.text(y, z, "o" if m.reachable[i, j] else "x", ha="center", va="center", fontsize=8)
    bar = fig.colorbar(image, ax=ax)
    bar.set_label("log10 worst hand position error [mm]")
    ax.set_xlabel("parcel centre y [m] (root_link, right +)")
    ax.set_ylabel("parcel centre z [m] (up +)")
    torso = "torso locked" if m.lock_torso else "torso free"
    ax.set_title(f"two-hand grasp reachability: parcel {m.width:.2f} m wide, x = {m.x:.2f} m, {torso}\n"
                 "o reachable (hands within 1 mm, 1 deg), x not", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
