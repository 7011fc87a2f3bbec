"""Randomized campaigns: many sampled scenes of one task, run in parallel, summarized.

``qpdual campaign TASK.yaml --scenes N --seed S`` varies a task file's scene within
ranges (:class:`SceneRanges`), injects the task's and the command line's faults
(:mod:`qpdual.sim.faults`), runs every scene closed loop (:class:`ClosedLoop`, real
MuJoCo, real QP) on a swappable parallel back end (``process``, ``serial``, ``ray``), and
writes into the output folder

- ``scenes.jsonl``: one JSON line per *finished* scene, appended (one ``write`` on an
  ``O_APPEND`` file, then ``fsync``) the moment the scene ends: what was sampled, the
  drawn faults, the outcome and the tick times. It is the campaign's record;
- ``campaign.json``: what the campaign is (task file and its hash, seeds, ranges, faults,
  back end settings, the solver, ``self_collision``), written first; ``--resume`` checks it;
- ``scenes.csv``, ``summary.json``, ``summary.txt``: regenerated from ``scenes.jsonl`` at
  the end (also after an interrupt): success rate over the feasible scenes with a Wilson
  95 % interval, drops, collisions, the arms' contacts with each other and their closest
  approach to each other and to the torso in MuJoCo
  (:class:`~qpdual.sim.sensing.SelfDistanceMonitor`), safe stops by reason and phase,
  refusals, NaN commands, crashes, the ranges with their sources, the faults,
  ``interrupted``.

Interrupts and resume. SIGINT and SIGTERM stop the campaign within a few seconds: the
workers are terminated, the finished scenes stay in ``scenes.jsonl``, the summary is
written with ``interrupted: true``. ``--resume`` continues into the same folder, runs only
the scenes not yet in ``scenes.jsonl`` (a torn last line is dropped) and gives the same
summary as an uninterrupted run (the summary is always computed from the file, sorted by
scene index). Worker processes watch their parent: if it dies (SIGKILL) they exit within
a second, and with them the multiprocessing resource tracker.

Scenes from the task file. A ``campaign:`` section sets ranges by the names of
:class:`SceneRanges`::

    campaign:
      ranges: {parcel_mass: [0.05, 0.8], parcel_width: [0.18, 0.30], parcel_friction: [0.4, 1.2]}
      unranged: keep        # keep (default): what is not ranged keeps the task's value;
                            # default: it is drawn from the default range

Without a ``campaign:`` section every quantity is drawn from the default ranges (the
default sampler of the task's kind). ``--range NAME=LO:HI`` on the command line overrides
either. The summary's ``range_sources`` says, per name, ``task file``, ``command line``,
``default`` or ``task value (kept)``. The obstacle is one group: it is resampled when any
of its quantities is ranged (its other quantities then take the defaults), else the task's
obstacles are kept as written.

Reproducibility. The campaign seed ``S`` is expanded with :class:`numpy.random.SeedSequence`
into one 32-bit seed per scene (``SeedSequence(S).spawn(N)``). A scene is a pure function
of the base task, the ranges and *its own* seed (:func:`sample_scene`); its faults are
drawn from the same seed on a stream of their own (:func:`qpdual.sim.faults.draw_faults`).
``qpdual campaign TASK.yaml --scene-seed SEED --out DIR [--video]`` replays one scene with
the full report of ``qpdual run`` (:func:`replay_scene`).

Default ranges (root_link: x backward, y right, z up; SI units). The positions are inside
the two-hand reachable workspace that ``qpdual reachability`` maps, with a margin. What
binds is the approach: the open hands of the widest parcel (0.26 m + 2 x 0.03 m of
pre-grasp gap) at the lowest centre. ``qpdual reachability --width 0.32``: at
x = -0.31 / -0.30 / -0.29 m and z = -0.04 m every |y| <= 0.09 m is reachable, at
x = -0.28 m and z = -0.045 m only |y| <= 0.05 m (measured; the earlier defaults, x up to
-0.28 m, |y| up to 0.10 m and table tops down to -0.085 m, drew 2 of 200 starts out of
reach). For raised parcels, x in [-0.31, -0.25], |y| <= 0.12, z in [0.0, 0.08] are all
reachable for a 0.26 m parcel:

============================  =====================================================
parcel depth x / width y / h  [0.10, 0.14] / [0.22, 0.26] / [0.08, 0.11] m
parcel mass, friction         [0.15, 0.45] kg, [0.8, 1.2]
table top                     [-0.08, -0.07] m (start and goal rest on it)
start and goal centre         x in [-0.31, -0.29] m, y in [-0.085, 0.085] m, goal at
(pick_and_place)              least 0.04 m from the start
goal (pick_and_raise)         above the start: raise_height [0.05, 0.09] m up,
                              raise_back [0.0, 0.03] m toward the robot,
                              raise_sideways [-0.02, 0.02] m
obstacle (if the task has     sphere radius [0.02, 0.035] m or box half extents
one; shape 50/50)             [0.015, 0.03] m; appears [0.2, 1.2] s into the
                              transport, 0.01-0.04 m in front of the parcel's front
                              face, between start and goal (sideways and in height),
                              height +/- 0.02 m; 50 %: drifts at up to 0.03 m/s
                              (sideways/up, never into the parcel)
obstacle_hand_gap             not used by default; when ranged (e.g. [0.005, 0.015]
                              m) the obstacle instead appears that far ahead of the
                              leading hand along the transport, placed by the closed
                              loop when it appears (ObstacleEvent.ahead_of_hand)
============================  =====================================================

Outcome of a scene (the run's safety outcome, :mod:`qpdual.sim.outcome`). Success of a
feasible scene: the run's metrics succeed (parcel within 1 cm and 5 deg of the goal, never
dropped), no NaN command, no obstacle contact (``obstacle_contacts`` of the run, else
``min_clearance <= 0``), and no safe stop before the parcel was set down (a stop in the
release or retreat phase is reported under the safe stops, by phase). A run the closed loop
refuses before it starts (:class:`~qpdual.sim.outcome.RunRefused`) is a refusal row in
phase ``setup`` (its reason and task field), not a crash.

Infeasible scenes (``infeasible_fraction``): the goal is moved out of the reachable
workspace (|y| in [0.22, 0.30] m). Such a scene is *handled* when the closed loop stops
safely or refuses it, with no NaN command and nothing crashing; it is never counted in
the success rate.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

import numpy as np

from qpdual.control.config import default_solver
from qpdual.sim.faults import Fault, draw_faults, faults_json
from qpdual.sim.scene import ObstacleShape
from qpdual.sim.sensing import SELF_DISTANCE_MAX
from qpdual.sim.tasks import Obstacle, ObstacleEvent, Parcel, Pose, Task, load_task

BACKENDS = ("process", "serial", "ray")
#: Wilson interval z for 95 % (two-sided).
Z_95 = 1.959963984540054
#: A run fails the force band when fewer than this fraction of transport ticks is inside.
FORCE_BAND_FRACTION = 0.99
#: Files of a campaign folder.
RESULTS, HEADER = "scenes.jsonl", "campaign.json"
#: What a ``campaign.json`` written before a key existed meant by its absence (``--resume``).
HEADER_DEFAULTS: dict[str, Any] = {"self_collision": False}


class CampaignError(ValueError):
    """A campaign argument is unusable (names the argument and what was expected)."""


class CampaignInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during a campaign (a BaseException: never caught as a crash)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


# ---------------------------------------------------------------------------- sampling
@dataclass(frozen=True)
class SceneRanges:
    """The ranges scenes are drawn from (uniform), module doc for the table. SI units."""

    parcel_depth: tuple[float, float] = (0.10, 0.14)
    parcel_width: tuple[float, float] = (0.22, 0.26)
    parcel_height: tuple[float, float] = (0.08, 0.11)
    parcel_mass: tuple[float, float] = (0.15, 0.45)
    parcel_friction: tuple[float, float] = (0.8, 1.2)
    table_top: tuple[float, float] = (-0.08, -0.07)
    x: tuple[float, float] = (-0.31, -0.29)
    y: tuple[float, float] = (-0.085, 0.085)
    min_travel: float = 0.04
    raise_height: tuple[float, float] = (0.05, 0.09)
    raise_back: tuple[float, float] = (0.0, 0.03)
    raise_sideways: tuple[float, float] = (-0.02, 0.02)
    sphere_radius: tuple[float, float] = (0.02, 0.035)
    box_half_extent: tuple[float, float] = (0.015, 0.03)
    obstacle_delay: tuple[float, float] = (0.2, 1.2)
    obstacle_gap: tuple[float, float] = (0.01, 0.04)
    obstacle_dz: tuple[float, float] = (-0.02, 0.02)
    obstacle_speed: tuple[float, float] = (0.0, 0.03)
    moving_probability: float = 0.5
    obstacle_hand_gap: tuple[float, float] | None = None
    infeasible_y: tuple[float, float] = (0.22, 0.30)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and not (len(value) == 2 and value[0] <= value[1]):
                raise CampaignError(f"SceneRanges.{f.name}: expected (low, high) with low <= high, got {value}")


#: Per range name: unit, and the bounds a range must lie in (None: any number).
RANGE_UNITS: dict[str, tuple[str, float, float]] = {
    "parcel_depth": ("m", 0.01, 1.0), "parcel_width": ("m", 0.01, 1.0), "parcel_height": ("m", 0.01, 1.0),
    "parcel_mass": ("kg", 0.001, 100.0), "parcel_friction": ("", 0.01, 10.0),
    "table_top": ("m", -1.0, 1.0), "x": ("m", -1.0, 1.0), "y": ("m", -1.0, 1.0), "min_travel": ("m", 0.0, 1.0),
    "raise_height": ("m", 0.0, 1.0), "raise_back": ("m", -1.0, 1.0), "raise_sideways": ("m", -1.0, 1.0),
    "sphere_radius": ("m", 0.001, 0.5), "box_half_extent": ("m", 0.001, 0.5), "obstacle_delay": ("s", 0.0, 3600.0),
    "obstacle_gap": ("m", -0.5, 1.0), "obstacle_dz": ("m", -1.0, 1.0), "obstacle_speed": ("m/s", 0.0, 1.0),
    "moving_probability": ("", 0.0, 1.0), "obstacle_hand_gap": ("m", 0.0, 0.5), "infeasible_y": ("m", 0.0, 2.0),
}
#: Names that are one number, not a range.
SCALAR_SETTINGS = frozenset({"min_travel", "moving_probability"})
#: The obstacle's quantities: resampled as a group (module doc).
OBSTACLE_RANGES = frozenset({"sphere_radius", "box_half_extent", "obstacle_delay", "obstacle_gap", "obstacle_dz",
                             "obstacle_speed", "moving_probability", "obstacle_hand_gap"})
#: Names that a task's single value can keep (the others are settings of the sampler).
KEEPABLE = frozenset({"parcel_depth", "parcel_width", "parcel_height", "parcel_mass", "parcel_friction",
                      "table_top", "x", "y", "raise_height", "raise_back", "raise_sideways"}) | OBSTACLE_RANGES

SOURCE_TASK, SOURCE_CLI, SOURCE_DEFAULT, SOURCE_KEPT = "task file", "command line", "default", "task value (kept)"


@dataclass(frozen=True)
class RangePlan:
    """The ranges of a campaign and where each came from; ``kept``: the quantities that
    keep the task's single value."""

    ranges: SceneRanges
    sources: dict[str, str]
    kept: frozenset[str] = frozenset()

    def to_json(self) -> dict[str, Any]:
        return {"ranges": dataclasses.asdict(self.ranges), "sources": dict(self.sources), "kept": sorted(self.kept)}


def parse_range_option(text: str) -> tuple[str, Any]:
    """``--range NAME=LO:HI`` (or ``NAME=VALUE`` for min_travel, moving_probability)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or name not in RANGE_UNITS:
        raise CampaignError(f"--range: expected NAME=LO:HI with NAME one of {sorted(RANGE_UNITS)}, got {text!r}")
    unit, low, high = RANGE_UNITS[name]
    where = f" in {unit}" if unit else ""
    try:
        parts = [float(v) for v in value.split(":")]
    except ValueError:
        raise CampaignError(f"--range {name}: expected LO:HI{where}, got {value!r}") from None
    if name in SCALAR_SETTINGS:
        if len(parts) != 1 or not low <= parts[0] <= high:
            raise CampaignError(f"--range {name}: expected one number{where} within [{low:g}, {high:g}], got {value!r}")
        return name, parts[0]
    if len(parts) != 2 or not parts[0] <= parts[1] or not all(math.isfinite(p) for p in parts) or (
            low is not None and not (low <= parts[0] and parts[1] <= high)):
        raise CampaignError(f"--range {name}: expected LO:HI with LO <= HI{where} within "
                            f"[{low:g}, {high:g}], got {value!r}")
    return name, (parts[0], parts[1])


def plan_ranges(base: Task, cli: Sequence[tuple[str, Any]] = ()) -> RangePlan:
    """The campaign's ranges: defaults, then the task's ``campaign:`` section, then the
    command line's ``--range`` (module doc). With a ``campaign:`` section and ``unranged:
    keep`` the quantities ranged nowhere keep the task's values."""
    values: dict[str, Any] = {}
    sources = {f.name: SOURCE_DEFAULT for f in dataclasses.fields(SceneRanges)}
    section = base.campaign
    for name, value in (section.ranges if section is not None else ()):
        values[name], sources[name] = value, SOURCE_TASK
    for name, value in cli:
        values[name], sources[name] = value, SOURCE_CLI
    kept: set[str] = set()
    if section is not None and section.unranged == "keep":
        kept = {n for n in KEEPABLE if sources[n] == SOURCE_DEFAULT}
        if not OBSTACLE_RANGES <= kept:  # the obstacle is resampled: its unranged quantities from defaults
            kept -= OBSTACLE_RANGES
        for n in kept:
            sources[n] = SOURCE_KEPT
    if "obstacle_hand_gap" not in values and "obstacle_hand_gap" not in kept:
        sources["obstacle_hand_gap"] = "not used"
    try:
        ranges = SceneRanges(**values)
    except CampaignError as exc:
        raise CampaignError(f"{base.source}: {exc}") from None
    return RangePlan(ranges, sources, frozenset(kept))


@dataclass(frozen=True)
class Scene:
    """One sampled scene: its seed, the task it makes, and whether it was made infeasible."""

    seed: int
    task: Task
    feasible: bool


def scene_seeds(campaign_seed: int, n_scenes: int) -> list[int]:
    """One 32-bit seed per scene from the campaign seed (``SeedSequence(seed).spawn(n)``)."""
    if isinstance(campaign_seed, bool) or not isinstance(campaign_seed, (int, np.integer)) or campaign_seed < 0:
        raise CampaignError(f"seed: expected a non-negative integer, got {campaign_seed!r}")
    if isinstance(n_scenes, bool) or not isinstance(n_scenes, (int, np.integer)) or n_scenes < 1:
        raise CampaignError(f"scenes: expected a positive integer, got {n_scenes!r}")
    children = np.random.SeedSequence(int(campaign_seed)).spawn(int(n_scenes))
    return [int(c.generate_state(1, dtype=np.uint32)[0]) for c in children]


SAMPLED_KINDS = ("pick_and_place", "pick_and_raise")


def sample_scene(base: Task, seed: int, ranges: SceneRanges | RangePlan | None = None, *,
                 infeasible_fraction: float = 0.0, faults: Sequence[Fault] = ()) -> Scene:
    """The scene of ``seed``: ``base`` with its parcel, table, start, goal and obstacle
    drawn from ``ranges`` (a pure function of its arguments).

    ``ranges``: a :class:`RangePlan` (ranges and the kept quantities), bare
    :class:`SceneRanges` (everything drawn), or ``None``: :func:`plan_ranges` of ``base``.
    ``faults`` are added to the task's own; all are drawn from ``seed``
    (:func:`~qpdual.sim.faults.draw_faults`) into the scene's task.

    Every quantity is drawn in a fixed order whether it is kept or not, so the draws of
    the others do not depend on what is kept.
    """
    if base.kind not in SAMPLED_KINDS:
        raise CampaignError(f"{base.source}: campaigns sample {' and '.join(SAMPLED_KINDS)} tasks; "
                            f"got kind {base.kind!r}")
    if not 0.0 <= infeasible_fraction <= 1.0:
        raise CampaignError(f"infeasible_fraction: expected a fraction in [0, 1], got {infeasible_fraction}")
    plan = plan_ranges(base) if ranges is None else ranges if isinstance(ranges, RangePlan) else RangePlan(ranges, {})
    r, kept = plan.ranges, plan.kept
    rng = np.random.default_rng(seed)
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    bp = base.parcel

    def pick(name: str, kept_value: float, lo_hi: tuple[float, float] | None = None) -> float:
        drawn = u(getattr(r, name) if lo_hi is None else lo_hi)
        return kept_value if name in kept else drawn

    size = (pick("parcel_depth", bp.size[0]), pick("parcel_width", bp.size[1]), pick("parcel_height", bp.size[2]))
    base_top = base.table.top if base.table is not None else bp.start.position[2] - bp.size[2] / 2
    top = pick("table_top", base_top)
    z = top + size[2] / 2
    x0, y0 = pick("x", bp.start.position[0]), pick("y", bp.start.position[1])
    if base.kind == "pick_and_place":
        x1, y1 = pick("x", base.goal.position[0]), pick("y", base.goal.position[1])
        if not {"x", "y"} <= kept:
            for _ in range(100):  # a goal at least min_travel away (redraw, deterministic)
                if math.hypot(x1 - x0, y1 - y0) >= r.min_travel:
                    break
                x1, y1 = pick("x", base.goal.position[0]), pick("y", base.goal.position[1])
        z1 = z
    else:  # pick_and_raise: the goal above the start, by the task's offsets when kept
        offset = np.subtract(base.goal.position, bp.start.position)
        x1 = x0 + pick("raise_back", float(offset[0]))
        y1 = y0 + pick("raise_sideways", float(offset[1]))
        z1 = z + pick("raise_height", float(offset[2]))
    feasible = not (rng.random() < infeasible_fraction)
    if not feasible:
        y1 = float(rng.choice([-1.0, 1.0])) * u(r.infeasible_y)
    parcel = Parcel(size=size, mass=pick("parcel_mass", bp.mass), friction=pick("parcel_friction", bp.friction),
                    start=Pose((x0, y0, z), bp.start.orientation))
    goal = Pose((x1, y1, z1), base.goal.orientation)
    obstacles = base.obstacles
    if base.obstacles and not OBSTACLE_RANGES <= kept:
        obstacles = (_sample_obstacle(base, rng, r, size, (x0, y0, z), (x1, y1, z1)),)
    table = dataclasses.replace(base.table, top=top) if base.table is not None else None
    task = dataclasses.replace(base, name=f"{base.name}#{seed}", seed=int(seed), parcel=parcel, goal=goal,
                               table=table, obstacles=obstacles,
                               faults=draw_faults(tuple(base.faults) + tuple(faults), seed))
    return Scene(seed=int(seed), task=task, feasible=feasible)


def _sample_obstacle(base: Task, rng: np.random.Generator, r: SceneRanges, size: tuple[float, ...],
                     start: tuple[float, float, float], goal: tuple[float, float, float]) -> Obstacle:
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    transport = base.phase("transport")
    appear = transport.start + u(r.obstacle_delay)
    box = rng.random() < 0.5
    shape: ObstacleShape
    if box:
        half: tuple[float, ...] = (u(r.box_half_extent), u(r.box_half_extent), u(r.box_half_extent))
        shape, ob_size, reach_x = "box", half, half[0]
    else:
        radius = u(r.sphere_radius)
        shape, ob_size, reach_x = "sphere", (radius,), radius
    # in front of the parcel (forward is -x) on its way to the goal: the parcel is
    # expected there around the appearance time
    fraction = (appear - transport.start) / transport.duration
    along = float(np.clip(fraction + rng.uniform(0.0, 0.4), 0.0, 1.0))
    y_path = start[1] + (goal[1] - start[1]) * along
    z_path = start[2] + (goal[2] - start[2]) * along
    x_front = min(start[0], goal[0]) - size[0] / 2
    position = (x_front - u(r.obstacle_gap) - reach_x, y_path, z_path + u(r.obstacle_dz))
    moving = rng.random() < r.moving_probability
    velocity = None
    if moving:
        speed = u(r.obstacle_speed)
        heading = rng.uniform(0.0, math.pi)  # in the y-z half plane above: never down into the table
        velocity = (-0.3 * speed, speed * math.cos(heading), speed * math.sin(heading))
    if r.obstacle_hand_gap is not None:  # placed by the closed loop ahead of the leading hand
        events = [ObstacleEvent(t=appear, action="appear", ahead_of_hand=u(r.obstacle_hand_gap))]
    else:
        events = [ObstacleEvent(t=appear, action="appear", position=position)]
    if velocity is not None:
        events.append(ObstacleEvent(t=appear + 0.05, action="move", velocity=velocity))
    return Obstacle(name="obstacle", shape=shape, size=tuple(ob_size), events=tuple(events))


# ---------------------------------------------------------------------------- one scene
@dataclass(frozen=True)
class CampaignConfig:
    """Everything a worker needs to rebuild and run a scene (plain data)."""

    task: str
    library: str
    ranges: SceneRanges | RangePlan | None = None
    infeasible_fraction: float = 0.0
    backend: str = "pinocchio"
    solver: str | None = None
    #: faults added to the task's own (``--fault``), drawn per scene
    faults: tuple[Fault, ...] = ()
    #: the robot (bundled name or description file; ``None``: icub)
    robot: str | None = None
    #: self-collision rows in the controller (``--self-collision``)
    self_collision: bool = False


#: Per-process caches (a worker loads the base task and the skills once).
_CACHE: dict[tuple[str, str], Any] = {}


def _cached(kind: str, key: str, make: Callable[[], Any]) -> Any:
    if (kind, key) not in _CACHE:
        _CACHE[(kind, key)] = make()
    return _CACHE[(kind, key)]


#: Columns of ``scenes.csv`` in order.
COLUMNS = (
    "index", "seed", "feasible", "success", "handled", "safe_stop", "safe_stop_phase", "safe_stop_t",
    "safe_stop_detail", "refused_field", "error",
    "goal_error_m", "dropped", "min_clearance_m", "collision", "obstacle_contacts", "force_in_band_fraction",
    "chain_error_max_m", "joint_margin_min_rad", "self_distance_arms_m", "self_distance_torso_m",
    "arm_contact", "nan_command", "fallback_ticks",
    "tick_median_s", "tick_p99_s", "tick_max_s", "wall_s",
    "parcel_size_x", "parcel_size_y", "parcel_size_z", "mass_kg", "friction",
    "start_x", "start_y", "start_z", "goal_x", "goal_y", "goal_z",
    "obstacle_shape", "obstacle_size", "obstacle_t", "obstacle_x", "obstacle_y", "obstacle_z", "obstacle_moving",
    "obstacle_ahead_of_hand_m", "faults",
)


def scene_of(config: CampaignConfig, seed: int) -> Scene:
    """The scene of ``seed`` in the campaign of ``config`` (task loaded once per process)."""
    base = _cached("task", config.task, lambda: load_task(config.task))
    return sample_scene(base, seed, config.ranges, infeasible_fraction=config.infeasible_fraction,
                        faults=config.faults)


def safe_stop_record(stop: Any, task: Task) -> dict[str, Any] | None:
    """The run's ``extra["safe_stop"]`` as ``{reason, t, phase, detail, culprits}``: the
    :class:`~qpdual.sim.outcome.SafeStop` record, or the older ``{t, reason}`` dict (the
    phase then from the task's timeline)."""
    if not stop:
        return None
    t = float(stop.get("t", math.nan))
    phase = stop.get("phase") or (task.phase_at(t).name if math.isfinite(t) else "")
    return {"reason": str(stop.get("reason", "")), "t": t, "phase": str(phase),
            "detail": str(stop.get("detail", "")), "culprits": list(stop.get("culprits", ()))}


def run_scene(config: CampaignConfig, index: int, seed: int) -> dict[str, Any]:
    """Sample and run the scene of ``seed``; a row of ``scenes.csv`` plus ``tick_times``.

    An exception inside the closed loop is caught and reported in ``error`` (a crash),
    never raised: one bad scene does not end a campaign. A run the closed loop refuses
    before moving (:class:`~qpdual.sim.outcome.RunRefused`, e.g. ``unreachable_start``) is
    a refusal with its reason in ``safe_stop``, phase ``setup``, not a crash.
    """
    from qpdual.evaluation import compute_metrics
    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.outcome import RunRefused
    from qpdual.sim.runner import load_skills
    from qpdual.skills.library import SkillLibrary

    scene = scene_of(config, seed)
    task = scene.task
    row: dict[str, Any] = {"index": index, "seed": seed, "feasible": scene.feasible, **_describe(task),
                           "safe_stop": "", "safe_stop_phase": "", "safe_stop_t": math.nan, "safe_stop_detail": "",
                           "refused_field": "", "error": ""}
    start = time.perf_counter()
    nan_ticks = [0]

    def check_command(loop: Any, t: float) -> None:
        # the command of this tick is in the servo references (position and velocity)
        if not np.all(np.isfinite(loop.scene.data.ctrl)):
            nan_ticks[0] += 1

    try:
        library = _cached("library", config.library, lambda: SkillLibrary(config.library, create=False))
        skills = load_skills(task, library)  # fresh skill objects per scene (they carry roll-out state)
        loop = ClosedLoop(task, skills, RunOptions(seed=seed, backend=config.backend, solver=config.solver,
                                                   on_tick=check_command, robot=config.robot,
                                                   self_collision=config.self_collision))
        result = loop.run()
        log = result.log
        metrics = compute_metrics(log)
    except RunRefused as exc:  # refused before moving: reported, not a crash
        row.update(success=False, handled=not scene.feasible, safe_stop=exc.reason, safe_stop_phase="setup",
                   safe_stop_t=0.0, safe_stop_detail=str(exc)[:300], refused_field=exc.field,
                   wall_s=time.perf_counter() - start, nan_command=False, tick_times=[])
        return row
    except Exception as exc:  # noqa: BLE001 - reported per scene as a crash
        row.update(error=f"{type(exc).__name__}: {exc}"[:300], success=False, handled=False,
                   wall_s=time.perf_counter() - start, nan_command=nan_ticks[0] > 0, tick_times=[])
        return row
    extra = log.metadata.extra
    stop = safe_stop_record(extra.get("safe_stop"), task)
    value = lambda name: metrics[name].value  # noqa: E731
    nan_command = nan_ticks[0] > 0 or not np.all(np.isfinite(log.q))
    clearance = float(value("min_clearance"))  # type: ignore[arg-type]  # (always a number: inf without obstacles)
    contacts = extra.get("obstacle_contacts")
    if "obstacle_contact" in metrics:
        touched = bool(metrics["obstacle_contact"].passed is False or (contacts or False))
    elif contacts is not None:
        touched = len(contacts) > 0
    else:
        touched = bool(math.isfinite(clearance) and clearance <= 0.0)
    band = value("force_in_band_fraction")
    ticks = np.asarray(log.tick_time, dtype=float)
    # a stop after the parcel was set down (release/retreat) does not undo the placement;
    # it is still counted under the safe stops
    success = bool(metrics.success and not nan_command and not touched
                   and (stop is None or stop["phase"] in ("release", "retreat")))
    placements = extra.get("obstacle_placements") or []
    self_distance = extra.get("self_distance_min_m") or {}  # MuJoCo, the robot against itself
    row.update(
        success=success if scene.feasible else False,
        handled=(stop is not None and not nan_command) if not scene.feasible else success,
        safe_stop=stop["reason"] if stop else "", safe_stop_phase=stop["phase"] if stop else "",
        safe_stop_t=stop["t"] if stop else math.nan, safe_stop_detail=(stop["detail"] if stop else "")[:300],
        goal_error_m=value("goal_position_error"), dropped=bool(value("dropped")),
        min_clearance_m=clearance, collision=touched, obstacle_contacts=len(contacts) if contacts else 0,
        force_in_band_fraction=math.nan if band is None else band,
        chain_error_max_m=_or_nan(value("chain_position_error_max")),
        joint_margin_min_rad=value("joint_margin_min"), nan_command=nan_command,
        self_distance_arms_m=float(self_distance.get("arms", math.nan)),
        self_distance_torso_m=float(self_distance.get("arm_torso", math.nan)),
        arm_contact=int(extra.get("arm_contact_ticks", 0)) > 0,
        fallback_ticks=int(extra.get("force_fallback_ticks", 0)),
        tick_median_s=float(np.median(ticks)), tick_p99_s=float(np.percentile(ticks, 99)),
        tick_max_s=float(ticks.max()), wall_s=time.perf_counter() - start, tick_times=ticks.tolist(),
    )
    if placements:  # where the hand-relative obstacle appeared
        p = placements[0]
        row.update(obstacle_x=p["position"][0], obstacle_y=p["position"][1], obstacle_z=p["position"][2],
                   obstacle_ahead_of_hand_m=p["gap_m"])
    return row


def _min_of(values: Iterable[Any]) -> float:
    """The smallest finite number of ``values`` (NaN when none: rows of older campaigns)."""
    finite = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(float(v))]
    return min(finite) if finite else math.nan


def _or_nan(v: Any) -> float:
    return math.nan if v is None else float(v)


def _describe(task: Task) -> dict[str, Any]:
    p = task.parcel
    d: dict[str, Any] = {
        "parcel_size_x": p.size[0], "parcel_size_y": p.size[1], "parcel_size_z": p.size[2],
        "mass_kg": p.mass, "friction": p.friction,
        "start_x": p.start.position[0], "start_y": p.start.position[1], "start_z": p.start.position[2],
        "goal_x": task.goal.position[0], "goal_y": task.goal.position[1], "goal_z": task.goal.position[2],
        "obstacle_shape": "", "obstacle_size": "", "obstacle_t": math.nan, "obstacle_x": math.nan,
        "obstacle_y": math.nan, "obstacle_z": math.nan, "obstacle_moving": False,
        "obstacle_ahead_of_hand_m": math.nan,
        "faults": json.dumps(faults_json(task.faults), separators=(",", ":")) if task.faults else "",
    }
    if task.obstacles:
        ob = task.obstacles[0]
        first = ob.events[0]
        d.update(obstacle_shape=ob.shape, obstacle_size=" ".join(f"{s:.4f}" for s in ob.size),
                 obstacle_t=first.t, obstacle_moving=len(ob.events) > 1)
        if first.position is not None:
            d.update(obstacle_x=first.position[0], obstacle_y=first.position[1], obstacle_z=first.position[2])
        else:
            d.update(obstacle_ahead_of_hand_m=first.ahead_of_hand)
    return d


def replay_scene(task: str | os.PathLike[str], seed: int, *, library: str | os.PathLike[str],
                 out: str | os.PathLike[str], video: bool = False, ranges: RangePlan | SceneRanges | None = None,
                 infeasible_fraction: float = 0.0, faults: Sequence[Fault] = (), controller_backend: str = "pinocchio",
                 solver: str | None = None, log: Callable[[str], None] | None = None,
                 robot: str | None = None, self_collision: bool = False) -> Any:
    """Rerun the campaign scene of ``seed`` with the full report of ``qpdual run``
    (:func:`qpdual.sim.runner.run_task`) in ``out``; returns its ``TaskOutcome``."""
    from qpdual.sim.closed_loop import RunOptions
    from qpdual.sim.runner import run_task

    base = load_task(task)
    scene = sample_scene(base, seed, ranges, infeasible_fraction=infeasible_fraction, faults=faults)
    options = RunOptions(seed=seed, backend=controller_backend, solver=solver, robot=robot,
                         self_collision=self_collision)
    return run_task(scene.task, library, out=out, options=options, video=video, log=log)


# ---------------------------------------------------------------------------- back ends
class ParallelBackend(Protocol):
    """Runs ``fn(*args)`` for each ``args`` and yields the results as they finish.

    Closing the iterator early (an interrupt) stops every worker before it returns."""

    name: str

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]: ...


class SerialBackend:
    """In this process, one after the other (debugging, tests)."""

    name = "serial"

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        for args in calls:
            yield fn(*args)


#: A worker checks this often (s) whether its parent is still alive.
PARENT_POLL_S = 0.5


def _worker_init(parent: int) -> None:
    """In each worker: ignore SIGINT (the parent stops the workers; a Ctrl-C reaches the
    whole process group) and exit when the parent is gone (SIGKILL of the campaign)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class ProcessBackend:
    """A pool of ``workers`` processes (``spawn``: no forked MuJoCo/BLAS state), one BLAS
    thread each so that ``workers`` scenes use ``workers`` cores. Workers exit when the
    parent dies; an early close terminates them."""

    name = "process"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        saved = {k: os.environ.get(k) for k in _SINGLE_THREAD}
        os.environ.update(_SINGLE_THREAD)  # inherited by the spawned workers
        pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
        finished = False
        try:
            pending = {pool.submit(fn, *args) for args in calls}
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:
                _terminate_pool(pool)
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def _terminate_pool(pool: Any, timeout: float = 3.0) -> None:
    """Stop a ProcessPoolExecutor now: cancel the queue, SIGTERM then SIGKILL its workers."""
    processes = list(getattr(pool, "_processes", {}).values())  # the executor keeps them here
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + timeout
    for p in processes:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(1.0)


_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
LOOPBACK = "127.0.0.1"


class RayBackend:
    """Ray tasks (``pip install qpdual[ray]``).

    With ``address`` (``--address HOST:PORT``) or ``RAY_ADDRESS`` set: connects to that
    existing cluster (its resources as they are; no ``num_cpus``). Otherwise starts a
    single-node Ray on this machine with ``workers`` CPUs, bound to 127.0.0.1 only
    (checked: every node's address must be loopback), and shuts it down after the
    campaign. An early close cancels the pending tasks. On a cluster, the task file and
    the skill library are read by the workers under the same absolute paths (a shared
    file system), and ``qpdual`` must be importable there."""

    name = "ray"

    def __init__(self, workers: int, *, address: str | None = None) -> None:
        self.workers = workers
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        if self.address is None or self.address.rsplit(":", 1)[0] in ("127.0.0.1", "localhost"):
            # Ray rewrites a loopback address (and its own node address) to the machine's
            # external one unless this is off; read when ray is first imported
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        try:
            import ray  # noqa: F401  (optional extra, imported only when asked for)
        except ImportError:
            raise CampaignError("backend: 'ray' needs the optional package ray (pip install ray); "
                                "use --backend process") from None
        #: the node addresses of the Ray the last run used
        self.node_addresses: list[str] = []

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        import ray

        started = not ray.is_initialized()
        if started:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                saved = os.environ.pop("RAY_ADDRESS", None)
                try:
                    # "local": a new Ray, never one found in /tmp/ray (a stale or foreign cluster)
                    ray.init(address="local", num_cpus=self.workers, include_dashboard=False,
                             log_to_driver=False, _node_ip_address=LOOPBACK)
                finally:
                    if saved is not None:
                        os.environ["RAY_ADDRESS"] = saved
        pending: list[Any] = []
        try:
            self.node_addresses = sorted({n["NodeManagerAddress"] for n in ray.nodes() if n.get("Alive")})
            if started and not self.address and self.node_addresses != [LOOPBACK]:
                raise CampaignError(f"backend ray: the local Ray bound {self.node_addresses}, not only {LOOPBACK}")
            remote = ray.remote(num_cpus=1, max_retries=0)(fn)
            pending = [remote.remote(*args) for args in calls]
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                for ref in done:
                    yield ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def make_backend(name: str, workers: int = 2, *, address: str | None = None) -> ParallelBackend:
    """``process`` (default), ``serial`` or ``ray`` (``address``: an existing cluster)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers: expected a positive integer, got {workers!r}")
    if address is not None and name != "ray":
        raise CampaignError(f"--address: only with --backend ray (got --backend {name})")
    if name == "process":
        return ProcessBackend(workers) if workers > 1 else SerialBackend()
    if name == "serial":
        return SerialBackend()
    if name == "ray":
        return RayBackend(workers, address=address)
    raise CampaignError(f"backend: expected one of {list(BACKENDS)}, got {name!r}")


# ---------------------------------------------------------------------------- campaign
def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    r"""Wilson score interval of a binomial proportion:

    .. math:: \frac{\hat p + \frac{z^2}{2n} \pm z\sqrt{\frac{\hat p(1-\hat p)}{n} + \frac{z^2}{4n^2}}}{1 + z^2/n}

    ``(nan, nan)`` for ``n = 0``."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    denominator = 1 + z * z / n
    return max(0.0, (centre - half) / denominator), min(1.0, (centre + half) / denominator)


@dataclass
class CampaignResult:
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    text: str
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def interrupted(self) -> bool:
        return bool(self.summary.get("interrupted"))


class ResultsFile:
    """``scenes.jsonl``: one JSON line per finished scene, each appended with a single
    ``write`` on an ``O_APPEND`` descriptor and ``fsync``-ed, so an interrupt at any time
    leaves whole lines (at most a torn last one, which :meth:`read` drops)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def read(self) -> list[dict[str, Any]]:
        """The complete rows; truncates a torn last line so appends continue cleanly."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(end)
        rows = []
        for line in data[:end].splitlines():
            try:
                rows.append(_row_from_json(json.loads(line)))
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue
        return rows

    def append(self, row: dict[str, Any]) -> dict[str, Any]:
        """Write ``row``; returns it as read back (NaN/inf through JSON, as after a resume)."""
        text = json.dumps(_jsonable(row), separators=(",", ":"), allow_nan=False)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, (text + "\n").encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)
        return _row_from_json(json.loads(text))


def _row_from_json(doc: dict[str, Any]) -> dict[str, Any]:
    """Undo :func:`_jsonable` on a row's scalars (null -> NaN, "inf" -> inf)."""
    out = {}
    for k, v in doc.items():
        if v is None:
            v = math.nan
        elif v in ("inf", "-inf") and k not in ("safe_stop", "error", "safe_stop_detail"):
            v = float(v)
        out[k] = v
    return out


def _file_hash(path: str) -> str:
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""


class _Signals:
    """SIGINT/SIGTERM -> :class:`CampaignInterrupted` in the main thread, for the
    duration of a ``with`` block (previous handlers restored after). Inside
    :meth:`critical` (appending a row) the signal is held and raised at its end, so a
    scene is never half recorded."""

    def __enter__(self) -> "_Signals":
        self.saved: dict[int, Any] = {}
        self._depth = 0
        self._held: int | None = None
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self.saved[s] = signal.signal(s, self._raise)
        return self

    def _raise(self, signum: int, frame: Any) -> None:
        if self._depth:
            self._held = signum
            return
        raise CampaignInterrupted(signum)

    def critical(self) -> "_Critical":
        return _Critical(self)

    def __exit__(self, *exc: Any) -> None:
        for s, h in self.saved.items():
            signal.signal(s, h)


class _Critical:
    def __init__(self, signals: _Signals) -> None:
        self.signals = signals

    def __enter__(self) -> None:
        self.signals._depth += 1

    def __exit__(self, *exc: Any) -> None:
        s = self.signals
        s._depth -= 1
        if not s._depth and s._held is not None:
            signum, s._held = s._held, None
            raise CampaignInterrupted(signum)


def run_campaign(task: str | os.PathLike[str], *, scenes: int, seed: int, library: str | os.PathLike[str],
                 out: str | os.PathLike[str] | None = None, backend: str | ParallelBackend = "process",
                 workers: int = 2, ranges: SceneRanges | RangePlan | None = None, infeasible_fraction: float = 0.0,
                 scene_seeds_override: Sequence[int] | None = None, controller_backend: str = "pinocchio",
                 solver: str | None = None, progress: Callable[[int, int, dict[str, Any]], None] | None = None,
                 faults: Sequence[Fault] = (), cli_ranges: Sequence[tuple[str, Any]] = (), resume: bool = False,
                 address: str | None = None, on_start: Callable[[int, int], None] | None = None,
                 robot: str | None = None, self_collision: bool = False) -> CampaignResult:
    """Run ``scenes`` sampled scenes of ``task`` and summarize them (module doc).

    ``library``: skill folder (missing bundled skills are learned first, here, once);
    ``scene_seeds_override``: run exactly these scene seeds; ``ranges``: ``None`` for
    :func:`plan_ranges` of the task with ``cli_ranges``; ``faults``: added to the task's;
    ``out``: the campaign folder, streamed into (``resume``: continue it). ``progress`` is
    called as ``progress(done, total, row)`` per finished scene, ``on_start(done, total)``
    once before the first. An interrupt (SIGINT/SIGTERM) ends the campaign early with
    ``summary["interrupted"]`` true (the finished scenes are kept). ``self_collision``:
    every scene's controller keeps self-collision rows (recorded in ``campaign.json`` and
    the summary; a ``controller_backend`` other than ``pinocchio`` refuses it).
    """
    from qpdual.sim.runner import task_skill_names
    from qpdual.skills.bundled import ensure_library

    if self_collision and controller_backend != "pinocchio":
        raise CampaignError(f"self_collision: controller backend {controller_backend!r} keeps no self-collision "
                            "rows; use controller backend 'pinocchio'")
    base = load_task(task)
    if ranges is None:
        plan = plan_ranges(base, cli_ranges)
    elif isinstance(ranges, RangePlan):
        plan = ranges
    else:
        plan = RangePlan(ranges, {f.name: "argument" for f in dataclasses.fields(SceneRanges)})
    sample_scene(base, 0, plan, infeasible_fraction=infeasible_fraction, faults=faults)  # fail early on a bad task
    seeds = list(scene_seeds_override) if scene_seeds_override is not None else scene_seeds(seed, scenes)
    task_path = str(Path(task).resolve()) if Path(task).exists() else str(task)
    config = CampaignConfig(task=task_path, library=str(Path(library).resolve()), ranges=plan,
                            infeasible_fraction=infeasible_fraction, backend=controller_backend, solver=solver,
                            faults=tuple(faults), robot=None if robot is None else str(robot),
                            self_collision=bool(self_collision))
    runner = make_backend(backend, workers, address=address) if isinstance(backend, str) else backend
    header = {
        "task": base.name, "task_file": base.source, "task_sha256": _file_hash(base.source),
        "campaign_seed": seed if scene_seeds_override is None else None, "scene_seeds": seeds,
        "infeasible_fraction": infeasible_fraction, "range_plan": plan.to_json(),
        "faults": faults_json(tuple(base.faults) + tuple(faults)),
        "controller_backend": controller_backend, "robot": robot or "icub",
        # the solver that runs (None: the controller's default in this environment)
        "solver": solver if solver is not None or controller_backend != "pinocchio" else default_solver(),
        "self_collision": bool(self_collision),
    }
    header = _jsonable(header)
    folder = Path(out) if out is not None else None
    results: ResultsFile | None = None
    rows: list[dict[str, Any]] = []
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        results = ResultsFile(folder / RESULTS)
        rows = _open_campaign(folder, header, results, resume)
    done_indices = {int(r["index"]) for r in rows}
    todo = [(config, i, s) for i, s in enumerate(seeds) if i not in done_indices]
    ensure_library(library, task_skill_names(base))
    start = time.perf_counter()
    interrupted: str | None = None
    if on_start is not None:
        on_start(len(rows), len(seeds))
    with _Signals() as signals:
        stream = runner.run(run_scene, todo) if todo else iter(())
        try:
            for row in stream:
                with signals.critical():  # recorded in the file and in memory, or not at all
                    rows.append(results.append(row) if results is not None else _row_from_json(
                        json.loads(json.dumps(_jsonable(row), allow_nan=False))))
                if progress is not None:
                    progress(len(rows), len(seeds), rows[-1])
        except CampaignInterrupted as exc:
            interrupted = str(exc)
        finally:
            close = getattr(stream, "close", None)
            if close is not None:
                try:
                    close()  # stops the workers now when interrupted
                except CampaignInterrupted as exc:  # a second signal while stopping
                    interrupted = interrupted or str(exc)
                    close()
    wall = time.perf_counter() - start
    rows.sort(key=lambda r: r["index"])
    summary = summarize(rows, base, control_dt=base.control_period)
    summary.update(task=base.name, campaign_seed=header["campaign_seed"], scenes_planned=len(seeds),
                   backend=runner.name, workers=workers if runner.name != "serial" else 1,
                   wall_time_s=wall, infeasible_fraction=infeasible_fraction,
                   ranges=_jsonable(dataclasses.asdict(plan.ranges)), range_sources=dict(plan.sources),
                   kept_from_task=sorted(plan.kept), faults=header["faults"],
                   self_collision=header["self_collision"],
                   interrupted=interrupted is not None, interrupt_signal=interrupted)
    if getattr(runner, "address", None):
        summary["ray_address"] = runner.address  # type: ignore[attr-defined]
    text = summary_text(summary)
    files: dict[str, Path] = {}
    if folder is not None:
        files = write_campaign(folder, rows, summary, text)
        files["results"] = folder / RESULTS
    return CampaignResult(rows, summary, text, files)


def _open_campaign(folder: Path, header: dict[str, Any], results: ResultsFile, resume: bool) -> list[dict[str, Any]]:
    """Start (or with ``resume`` continue) the campaign in ``folder``; the rows already done."""
    from qpdual.skills.library import atomic_write_bytes

    path = folder / HEADER
    if resume and path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CampaignError(f"--resume: {path} is unreadable ({type(exc).__name__})") from None
        different = [k for k in header if old.get(k, HEADER_DEFAULTS.get(k)) != header[k]]
        if different:
            raise CampaignError(f"--resume: the campaign in {folder} differs from this one in {different}; "
                                f"rerun without --resume (starts it anew) or with another --out")
        rows = results.read()
        seeds = header["scene_seeds"]
        return [r for r in rows if 0 <= int(r["index"]) < len(seeds) and int(r["seed"]) == seeds[int(r["index"])]]
    for name in (RESULTS, "scenes.csv", "summary.json", "summary.txt"):
        (folder / name).unlink(missing_ok=True)
    atomic_write_bytes(path, (json.dumps(header, indent=2, allow_nan=False) + "\n").encode("utf-8"))
    return []


def summarize(rows: Sequence[dict[str, Any]], base: Task | None = None, *, control_dt: float = 0.01) -> dict[str, Any]:
    """The campaign's figures from its rows (JSON-able)."""
    feasible = [r for r in rows if r["feasible"]]
    infeasible = [r for r in rows if not r["feasible"]]
    crashed = [r for r in rows if r.get("error")]
    ran = [r for r in rows if not r.get("error") and "joint_margin_min_rad" in r]  # ran closed loop
    refused = [r for r in rows if r.get("safe_stop_phase") == "setup"]
    ok = sum(bool(r["success"]) for r in feasible)
    low, high = wilson_interval(ok, len(feasible))
    ticks = np.concatenate([np.asarray(r["tick_times"], dtype=float) for r in rows if r.get("tick_times")]
                           or [np.empty(0)])
    margins = [r["joint_margin_min_rad"] for r in ran]
    tick_stats: dict[str, Any] = {"ticks": int(ticks.size)}
    if ticks.size:
        tick_stats.update(
            median_s=float(np.median(ticks)), p95_s=float(np.percentile(ticks, 95)),
            p99_s=float(np.percentile(ticks, 99)), max_s=float(ticks.max()),
            over_control_period_fraction=float(np.mean(ticks > control_dt)), control_period_s=control_dt,
        )
    by_reason: dict[str, dict[str, int]] = {}
    for r in rows:
        if r.get("safe_stop"):
            phases = by_reason.setdefault(r["safe_stop"], {})
            phases[r["safe_stop_phase"]] = phases.get(r["safe_stop_phase"], 0) + 1
    return {
        "scenes": len(rows),
        "feasible": {
            "scenes": len(feasible), "successes": ok,
            "success_rate": ok / len(feasible) if feasible else math.nan,
            "wilson95": [low, high],
            "failed_seeds": [r["seed"] for r in feasible if not r["success"]],
            "safe_stops": dict(Counter(f"{r['safe_stop']} ({r['safe_stop_phase']})"
                                       for r in feasible if r.get("safe_stop"))),
        },
        "infeasible": {
            "scenes": len(infeasible), "stopped_safely": sum(bool(r["handled"]) for r in infeasible),
            "safe_stops": dict(Counter(r["safe_stop"] for r in infeasible if r.get("safe_stop"))),
            "not_stopped_seeds": [r["seed"] for r in infeasible if not r["handled"]],
        },
        "safe_stops_by_reason": {k: dict(sorted(v.items())) for k, v in sorted(by_reason.items())},
        "refusals": dict(Counter(f"{r['safe_stop']} ({r.get('refused_field', '')})" for r in refused)),
        "drops": sum(bool(r.get("dropped")) for r in feasible),
        "collisions": sum(bool(r.get("collision")) for r in ran),
        # the arms overlapping each other in MuJoCo (geoms, not the QP's cover), scenes
        "arm_contacts": sum(bool(r.get("arm_contact")) for r in ran),
        "self_distance_arms_min_m": _min_of(r.get("self_distance_arms_m") for r in ran),
        "self_distance_torso_min_m": _min_of(r.get("self_distance_torso_m") for r in ran),
        "force_band_violations": sum(1 for r in ran if r["feasible"] and r.get("force_in_band_fraction") is not None
                                     and not (r["force_in_band_fraction"] >= FORCE_BAND_FRACTION)),
        "joint_limit_violations": sum(1 for m in margins if m < 0.0),
        "joint_margin_min_rad": float(min(margins)) if margins else math.nan,
        "nan_commands": sum(bool(r.get("nan_command")) for r in rows),
        "crashes": len(crashed),
        "crash_messages": sorted({r["error"] for r in crashed})[:5],
        "tick_time": tick_stats,
    }


def summary_text(s: dict[str, Any]) -> str:
    f, inf, tt = s["feasible"], s["infeasible"], s["tick_time"]
    by_reason = s.get("safe_stops_by_reason", {})
    stops = ", ".join(f"{k} {sum(v.values())} ({', '.join(f'{p} {n}' for p, n in v.items())})"
                      for k, v in by_reason.items()) or "none"
    lines = [
        f"campaign {s.get('task', '?')}: {s['scenes']} scenes (seed {s.get('campaign_seed')}, "
        f"{s.get('backend', '?')} x{s.get('workers', '?')}, {s.get('wall_time_s', math.nan):.0f} s wall)"
        + (f"  INTERRUPTED ({s.get('interrupt_signal')}) after {s['scenes']} of {s.get('scenes_planned')} scenes;"
           " continue with --resume" if s.get("interrupted") else ""),
        f"  feasible scenes       {f['scenes']}",
        f"  success               {f['successes']}/{f['scenes']} = {100 * f['success_rate']:.1f} % "
        f"(Wilson 95 % CI {100 * f['wilson95'][0]:.1f}-{100 * f['wilson95'][1]:.1f} %)",
        f"  failed seeds          {' '.join(map(str, f['failed_seeds'][:10])) or '-'}"
        + (" ..." if len(f["failed_seeds"]) > 10 else ""),
        f"  safe stops (feasible) {_counts(f['safe_stops'])}",
        f"  safe stops by reason  {stops}",
        f"  drops                 {s['drops']}",
        f"  collisions            {s['collisions']} (obstacle touching robot or parcel)",
        f"  arm-arm contacts      {s.get('arm_contacts', 0)} (closest arm-arm "
        f"{_fmt_mm(s.get('self_distance_arms_min_m'))}, arm-torso {_fmt_mm(s.get('self_distance_torso_min_m'))}; "
        f"self-collision rows {'on' if s.get('self_collision') else 'off'})",
        f"  force-band violations {s['force_band_violations']} "
        f"(< {100 * FORCE_BAND_FRACTION:.0f} % of transport ticks in band)",
        f"  joint-limit violations {s['joint_limit_violations']} "
        f"(worst margin {math.degrees(s['joint_margin_min_rad']):+.2f} deg)",
        f"  NaN commands          {s['nan_commands']}",
        f"  crashes               {s['crashes']}",
        f"  infeasible scenes     {inf['scenes']}: stopped safely {inf['stopped_safely']}/{inf['scenes']} "
        f"({_counts(inf['safe_stops'])})",
    ]
    if s.get("faults"):
        lines.append("  faults                " + "; ".join(json.dumps(x, separators=(",", ":")) for x in s["faults"]))
    sources = s.get("range_sources") or {}
    if any(v not in (SOURCE_DEFAULT, "not used") for v in sources.values()):
        lines.append("  ranges not default    " + ", ".join(f"{k}: {v}" for k, v in sources.items()
                                                          if v not in (SOURCE_DEFAULT, "not used")))
    if tt.get("ticks"):
        lines.append(
            f"  tick time             median {1e3 * tt['median_s']:.2f} ms, p95 {1e3 * tt['p95_s']:.2f} ms, "
            f"p99 {1e3 * tt['p99_s']:.2f} ms, max {1e3 * tt['max_s']:.1f} ms; "
            f"{100 * tt['over_control_period_fraction']:.2f} % over the {1e3 * tt['control_period_s']:.0f} ms period "
            f"({tt['ticks']} ticks)")
    return "\n".join(lines)


def _fmt_mm(v: Any) -> str:
    """A self distance (m) in mm; at the monitor's cap: ``>= 30 mm``."""
    if not (isinstance(v, (int, float)) and math.isfinite(v)):
        return "-"
    return f">= {1e3 * SELF_DISTANCE_MAX:.0f} mm" if v >= SELF_DISTANCE_MAX else f"{1e3 * v:.1f} mm"


def _counts(counter: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counter.items())) or "none"


def write_campaign(out: str | os.PathLike[str], rows: Sequence[dict[str, Any]], summary: dict[str, Any],
                   text: str) -> dict[str, Path]:
    """``scenes.csv``, ``summary.json``, ``summary.txt`` in ``out``, each written atomically."""
    from qpdual.skills.library import atomic_write_bytes

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: _cell(r.get(k, "")) for k in COLUMNS})
    files = {"scenes": folder / "scenes.csv", "summary_json": folder / "summary.json",
             "summary_text": folder / "summary.txt"}
    atomic_write_bytes(files["scenes"], buf.getvalue().encode("utf-8"))
    atomic_write_bytes(files["summary_json"],
                       (json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n").encode())
    atomic_write_bytes(files["summary_text"], (text + "\n").encode("utf-8"))
    return files


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def _jsonable(v: Any) -> Any:
    """JSON has no inf/NaN: ``null`` for NaN, strings for infinities."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def iter_rows_csv(path: str | os.PathLike[str]) -> Iterable[dict[str, str]]:
    """Rows of a ``scenes.csv`` (strings), for tools."""
    with open(path, newline="", encoding="utf-8") as f:
        yield from csv.DictReader(f)
