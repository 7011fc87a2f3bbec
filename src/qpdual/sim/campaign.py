"""Randomized campaigns: many sampled scenes of one task, run in parallel, summarized.

``qpdual campaign TASK.yaml --scenes N --seed S`` varies a task file's scene within the
ranges of :class:`SceneRanges`, runs every scene closed loop (:class:`ClosedLoop`, real
MuJoCo, real QP) on a swappable parallel back end, and writes

- ``scenes.csv``: one row per scene (its seed, what was sampled, the outcome);
- ``summary.json`` and ``summary.txt``: success rate over the feasible scenes with a
  Wilson 95 % interval, drops, collisions, force-band violations, joint-limit
  violations, safe stops by reason, NaN commands, crashes and the tick-time
  distribution over all ticks of all scenes.

Reproducibility. The campaign seed ``S`` is expanded with :class:`numpy.random.SeedSequence`
into one 32-bit seed per scene (``SeedSequence(S).spawn(N)``). A scene is a pure function
of the base task, the ranges and *its own* seed (:func:`sample_scene`): rerun one with
``qpdual campaign TASK.yaml --scene-seed SEED``, whatever the campaign it came from.

Sampled ranges (root_link: x backward, y right, z up; SI units). The positions are inside
the two-hand reachable workspace that ``qpdual reachability`` maps (for 0.22-0.26 m wide
parcels: centre x in [-0.31, -0.27], y in [-0.12, 0.12], z in [-0.04, 0.02] all reachable;
at x = -0.25 the low corners are not), with a margin:

============================  =====================================================
parcel depth x / width y / h  [0.10, 0.14] / [0.22, 0.26] / [0.08, 0.11] m
parcel mass, friction         [0.15, 0.45] kg, [0.8, 1.2]
table top                     [-0.085, -0.07] m (start and goal rest on it)
start and goal centre         x in [-0.31, -0.28] m, y in [-0.10, 0.10] m, goal at
                              least 0.04 m from the start
obstacle (if the task has     sphere radius [0.02, 0.035] m or box half extents
one; shape 50/50)             [0.015, 0.03] m; appears [0.2, 1.2] s into the
                              transport, 0.01-0.04 m in front of the parcel's front
                              face, sideways between start and goal, height of the
                              parcel centre +/- 0.02 m; 50 %: drifts at up to 0.03 m/s
                              (sideways/up, never into the parcel)
============================  =====================================================

Success of a feasible scene: the run's metrics succeed (parcel within 1 cm and 5 deg of the
goal, never dropped), no NaN command, and no safe stop before the parcel was set down (a
stop in the release or retreat phase is reported under the safe stops, by phase).

Infeasible scenes (``infeasible_fraction``): the goal is moved out of the reachable
workspace (|y| in [0.22, 0.30] m on the table). Such a scene is *handled* when the
closed loop stops safely (``safe_stop`` set: unreachable, slip or dropped caught) with
no NaN command and nothing crashing; it is never counted in the success rate.

The distance grasp skill of the library is learned for a 0.24 m parcel; with force
sensing on (the bundled tasks) it only bridges force dropouts, which campaigns do not
inject.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

import numpy as np

from qpdual.sim.tasks import Obstacle, ObstacleEvent, Parcel, Pose, Task, load_task

BACKENDS = ("process", "serial", "ray")
#: Wilson interval z for 95 % (two-sided).
Z_95 = 1.959963984540054
#: A run fails the force band when fewer than this fraction of transport ticks is inside.
FORCE_BAND_FRACTION = 0.99


class CampaignError(ValueError):
    """A campaign argument is unusable (names the argument and what was expected)."""


# ---------------------------------------------------------------------------- sampling
@dataclass(frozen=True)
class SceneRanges:
    """The ranges scenes are drawn from (uniform), module doc for the table. SI units."""

    parcel_depth: tuple[float, float] = (0.10, 0.14)
    parcel_width: tuple[float, float] = (0.22, 0.26)
    parcel_height: tuple[float, float] = (0.08, 0.11)
    parcel_mass: tuple[float, float] = (0.15, 0.45)
    parcel_friction: tuple[float, float] = (0.8, 1.2)
    table_top: tuple[float, float] = (-0.085, -0.07)
    x: tuple[float, float] = (-0.31, -0.28)
    y: tuple[float, float] = (-0.10, 0.10)
    min_travel: float = 0.04
    sphere_radius: tuple[float, float] = (0.02, 0.035)
    box_half_extent: tuple[float, float] = (0.015, 0.03)
    obstacle_delay: tuple[float, float] = (0.2, 1.2)
    obstacle_gap: tuple[float, float] = (0.01, 0.04)
    obstacle_dz: tuple[float, float] = (-0.02, 0.02)
    obstacle_speed: tuple[float, float] = (0.0, 0.03)
    moving_probability: float = 0.5
    infeasible_y: tuple[float, float] = (0.22, 0.30)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and not (len(value) == 2 and value[0] <= value[1]):
                raise CampaignError(f"SceneRanges.{f.name}: expected (low, high) with low <= high, got {value}")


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


def sample_scene(base: Task, seed: int, ranges: SceneRanges = SceneRanges(), *,
                 infeasible_fraction: float = 0.0) -> Scene:
    """The scene of ``seed``: ``base`` with its parcel, table, start, goal and obstacle
    drawn from ``ranges`` (a pure function of its arguments)."""
    if base.kind != "pick_and_place":
        raise CampaignError(f"{base.source}: campaigns sample pick_and_place tasks (start and goal on the "
                            f"table); got kind {base.kind!r}")
    if not 0.0 <= infeasible_fraction <= 1.0:
        raise CampaignError(f"infeasible_fraction: expected a fraction in [0, 1], got {infeasible_fraction}")
    rng = np.random.default_rng(seed)
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    r = ranges
    size = (u(r.parcel_depth), u(r.parcel_width), u(r.parcel_height))
    top = u(r.table_top)
    z = top + size[2] / 2
    x0, y0 = u(r.x), u(r.y)
    x1, y1 = u(r.x), u(r.y)
    for _ in range(100):  # a goal at least min_travel away (redraw, deterministic)
        if math.hypot(x1 - x0, y1 - y0) >= r.min_travel:
            break
        x1, y1 = u(r.x), u(r.y)
    feasible = not (rng.random() < infeasible_fraction)
    if not feasible:
        y1 = float(rng.choice([-1.0, 1.0])) * u(r.infeasible_y)
    parcel = Parcel(size=size, mass=u(r.parcel_mass), friction=u(r.parcel_friction),
                    start=Pose((x0, y0, z)))
    goal = Pose((x1, y1, z))
    obstacles: tuple[Obstacle, ...] = ()
    if base.obstacles:
        transport = base.phase("transport")
        appear = transport.start + u(r.obstacle_delay)
        box = rng.random() < 0.5
        if box:
            half = (u(r.box_half_extent), u(r.box_half_extent), u(r.box_half_extent))
            shape, ob_size, reach_x = "box", half, half[0]
        else:
            radius = u(r.sphere_radius)
            shape, ob_size, reach_x = "sphere", (radius,), radius
        # in front of the parcel (forward is -x) on its way to the goal: the parcel is
        # expected there around the appearance time
        fraction = (appear - transport.start) / transport.duration
        y_path = y0 + (y1 - y0) * float(np.clip(fraction + rng.uniform(0.0, 0.4), 0.0, 1.0))
        x_front = min(x0, x1) - size[0] / 2
        position = (x_front - u(r.obstacle_gap) - reach_x, y_path, z + u(r.obstacle_dz))
        events = [ObstacleEvent(t=appear, action="appear", position=position)]
        if rng.random() < r.moving_probability:
            speed = u(r.obstacle_speed)
            heading = rng.uniform(0.0, math.pi)  # in the y-z half plane above: never down into the table
            velocity = (-0.3 * speed, speed * math.cos(heading), speed * math.sin(heading))
            events.append(ObstacleEvent(t=appear + 0.05, action="move", velocity=velocity))
        obstacles = (Obstacle(name="obstacle", shape=shape, size=tuple(ob_size), events=tuple(events)),)
    table = dataclasses.replace(base.table, top=top) if base.table is not None else None
    task = dataclasses.replace(base, name=f"{base.name}#{seed}", seed=int(seed), parcel=parcel, goal=goal,
                               table=table, obstacles=obstacles)
    return Scene(seed=int(seed), task=task, feasible=feasible)


# ---------------------------------------------------------------------------- one scene
@dataclass(frozen=True)
class CampaignConfig:
    """Everything a worker needs to rebuild and run a scene (plain data)."""

    task: str
    library: str
    ranges: SceneRanges = SceneRanges()
    infeasible_fraction: float = 0.0
    backend: str = "pinocchio"
    solver: str = "daqp"


#: Per-process caches (a worker loads the base task and the skills once).
_CACHE: dict[tuple[str, str], Any] = {}


def _cached(kind: str, key: str, make: Callable[[], Any]) -> Any:
    if (kind, key) not in _CACHE:
        _CACHE[(kind, key)] = make()
    return _CACHE[(kind, key)]


#: Columns of ``scenes.csv`` in order.
COLUMNS = (
    "index", "seed", "feasible", "success", "handled", "safe_stop", "safe_stop_phase", "safe_stop_t", "error",
    "goal_error_m", "dropped", "min_clearance_m", "collision", "force_in_band_fraction",
    "chain_error_max_m", "joint_margin_min_rad", "nan_command", "fallback_ticks",
    "tick_median_s", "tick_p99_s", "tick_max_s", "wall_s",
    "parcel_size_x", "parcel_size_y", "parcel_size_z", "mass_kg", "friction",
    "start_x", "start_y", "start_z", "goal_x", "goal_y", "goal_z",
    "obstacle_shape", "obstacle_size", "obstacle_t", "obstacle_x", "obstacle_y", "obstacle_z", "obstacle_moving",
)


def run_scene(config: CampaignConfig, index: int, seed: int) -> dict[str, Any]:
    """Sample and run the scene of ``seed``; a row of ``scenes.csv`` plus ``tick_times``.

    An exception inside the closed loop is caught and reported in ``error`` (a crash),
    never raised: one bad scene does not end a campaign. A start the closed loop refuses
    before moving (``UnreachableStart``: no pre-grasp posture) is a safe stop
    ``unreachable_start`` in phase ``setup``, not a crash.
    """
    from qpdual.evaluation import compute_metrics
    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.outcome import RunRefused
    from qpdual.sim.runner import load_skills
    from qpdual.skills.library import SkillLibrary

    base = _cached("task", config.task, lambda: load_task(config.task))
    scene = sample_scene(base, seed, config.ranges, infeasible_fraction=config.infeasible_fraction)
    task = scene.task
    row: dict[str, Any] = {"index": index, "seed": seed, "feasible": scene.feasible, **_describe(task)}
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
                                                   on_tick=check_command))
        result = loop.run()
        log = result.log
        metrics = compute_metrics(log)
    except RunRefused as exc:  # the closed loop refused the scene before moving: reported, not a crash
        row.update(error="", success=False, handled=not scene.feasible, safe_stop=exc.reason,
                   safe_stop_phase="setup", safe_stop_t=0.0, refused=str(exc)[:300],
                   wall_s=time.perf_counter() - start, nan_command=False, tick_times=[])
        return row
    except Exception as exc:  # noqa: BLE001 - reported per scene as a crash
        row.update(error=f"{type(exc).__name__}: {exc}"[:300], success=False, handled=False,
                   wall_s=time.perf_counter() - start, nan_command=nan_ticks[0] > 0, tick_times=[])
        return row
    extra = log.metadata.extra
    stop = extra.get("safe_stop")
    value = lambda name: metrics[name].value  # noqa: E731
    nan_command = nan_ticks[0] > 0 or not np.all(np.isfinite(log.q))
    clearance = value("min_clearance")
    band = value("force_in_band_fraction")
    ticks = np.asarray(log.tick_time, dtype=float)
    stop_phase = (stop.get("phase") or task.phase_at(stop["t"]).name) if stop else ""
    # a stop after the parcel was set down (release/retreat) does not undo the placement;
    # it is still counted under the safe stops
    success = bool(metrics.success and not nan_command and (stop is None or stop_phase in ("release", "retreat")))
    row.update(
        success=success if scene.feasible else False,
        handled=(stop is not None and not nan_command) if not scene.feasible else success,
        safe_stop=stop["reason"] if stop else "", safe_stop_phase=stop_phase, safe_stop_t=stop["t"] if stop else math.nan, error="",
        goal_error_m=value("goal_position_error"), dropped=bool(value("dropped")),
        min_clearance_m=clearance, collision=bool(math.isfinite(clearance) and clearance <= 0.0),
        force_in_band_fraction=math.nan if band is None else band,
        chain_error_max_m=_or_nan(value("chain_position_error_max")),
        joint_margin_min_rad=value("joint_margin_min"), nan_command=nan_command,
        fallback_ticks=int(extra.get("force_fallback_ticks", 0)),
        tick_median_s=float(np.median(ticks)), tick_p99_s=float(np.percentile(ticks, 99)),
        tick_max_s=float(ticks.max()), wall_s=time.perf_counter() - start, tick_times=ticks.tolist(),
    )
    return row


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
    }
    if task.obstacles:
        ob = task.obstacles[0]
        first = ob.events[0]
        d.update(obstacle_shape=ob.shape, obstacle_size=" ".join(f"{s:.4f}" for s in ob.size),
                 obstacle_t=first.t, obstacle_x=first.position[0], obstacle_y=first.position[1],
                 obstacle_z=first.position[2], obstacle_moving=len(ob.events) > 1)
    return d


# ---------------------------------------------------------------------------- back ends
class ParallelBackend(Protocol):
    """Runs ``fn(*args)`` for each ``args`` and yields the results as they finish."""

    name: str

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]: ...


class SerialBackend:
    """In this process, one after the other (debugging, tests)."""

    name = "serial"

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        for args in calls:
            yield fn(*args)


class ProcessBackend:
    """A pool of ``workers`` processes (``spawn``: no forked MuJoCo/BLAS state), one BLAS
    thread each so that ``workers`` scenes use ``workers`` cores."""

    name = "process"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        saved = {k: os.environ.get(k) for k in _SINGLE_THREAD}
        os.environ.update(_SINGLE_THREAD)  # inherited by the spawned workers
        try:
            with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(fn, *args) for args in calls]
                for future in as_completed(futures):
                    yield future.result()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class RayBackend:
    """Ray tasks (``pip install qpdual[ray]``): on a cluster when ``address`` is given (or
    ``RAY_ADDRESS`` is set), else a fresh single-node Ray on this machine with ``workers``
    CPUs, shut down after the campaign (that is the local mode the tests use: Ray 2.x
    removed its in-process ``local_mode``)."""

    name = "ray"

    def __init__(self, workers: int, *, address: str | None = None) -> None:
        try:
            import ray  # noqa: F401  (optional extra, imported only when asked for)
        except ImportError:
            raise CampaignError("backend: 'ray' needs the optional package ray (pip install ray); "
                                "use --backend process") from None
        self.workers, self.address = workers, address

    def run(self, fn: Callable[..., Any], calls: Sequence[tuple]) -> Iterator[Any]:
        import ray

        started = not ray.is_initialized()
        if started:
            kwargs: dict[str, Any] = ({"address": self.address} if self.address else
                                      {"num_cpus": self.workers, "include_dashboard": False})
            ray.init(ignore_reinit_error=True, log_to_driver=False, **kwargs)
        try:
            remote = ray.remote(num_cpus=1)(fn)
            pending = [remote.remote(*args) for args in calls]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if started:
                ray.shutdown()


def make_backend(name: str, workers: int = 2) -> ParallelBackend:
    """``process`` (default), ``serial`` or ``ray``."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers: expected a positive integer, got {workers!r}")
    if name == "process":
        return ProcessBackend(workers) if workers > 1 else SerialBackend()
    if name == "serial":
        return SerialBackend()
    if name == "ray":
        return RayBackend(workers)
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


def run_campaign(task: str | os.PathLike[str], *, scenes: int, seed: int, library: str | os.PathLike[str],
                 out: str | os.PathLike[str] | None = None, backend: str | ParallelBackend = "process",
                 workers: int = 2, ranges: SceneRanges = SceneRanges(), infeasible_fraction: float = 0.0,
                 scene_seeds_override: Sequence[int] | None = None, controller_backend: str = "pinocchio",
                 solver: str = "daqp", progress: Callable[[int, int, dict[str, Any]], None] | None = None,
                 ) -> CampaignResult:
    """Run ``scenes`` sampled scenes of ``task`` and summarize them (module doc).

    ``library``: skill folder (missing bundled skills are learned first, here, once);
    ``scene_seeds_override``: run exactly these scene seeds (``--scene-seed``).
    """
    from qpdual.sim.runner import task_skill_names
    from qpdual.skills.bundled import ensure_library

    base = load_task(task)
    sample_scene(base, 0, ranges, infeasible_fraction=infeasible_fraction)  # fail early on a bad task
    seeds = list(scene_seeds_override) if scene_seeds_override is not None else scene_seeds(seed, scenes)
    ensure_library(library, task_skill_names(base))
    config = CampaignConfig(task=str(Path(task).resolve()) if Path(task).exists() else str(task),
                            library=str(Path(library).resolve()), ranges=ranges,
                            infeasible_fraction=infeasible_fraction, backend=controller_backend, solver=solver)
    runner = make_backend(backend, workers) if isinstance(backend, str) else backend
    start = time.perf_counter()
    rows = []
    for row in runner.run(run_scene, [(config, i, s) for i, s in enumerate(seeds)]):
        rows.append(row)
        if progress is not None:
            progress(len(rows), len(seeds), row)
    wall = time.perf_counter() - start
    rows.sort(key=lambda r: r["index"])
    summary = summarize(rows, base, control_dt=base.control_period)
    summary.update(task=base.name, campaign_seed=seed if scene_seeds_override is None else None,
                   backend=runner.name, workers=workers if runner.name != "serial" else 1,
                   wall_time_s=wall, infeasible_fraction=infeasible_fraction,
                   ranges=dataclasses.asdict(ranges))
    text = summary_text(summary)
    files: dict[str, Path] = {}
    if out is not None:
        files = write_campaign(out, rows, summary, text)
    return CampaignResult(rows, summary, text, files)


def summarize(rows: Sequence[dict[str, Any]], base: Task | None = None, *, control_dt: float = 0.01) -> dict[str, Any]:
    """The campaign's figures from its rows (JSON-able)."""
    feasible = [r for r in rows if r["feasible"]]
    infeasible = [r for r in rows if not r["feasible"]]
    crashed = [r for r in rows if r.get("error")]
    ran = [r for r in rows if not r.get("error") and "joint_margin_min_rad" in r]  # ran closed loop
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
        "drops": sum(bool(r.get("dropped")) for r in feasible),
        "collisions": sum(bool(r.get("collision")) for r in ran),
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
    lines = [
        f"campaign {s.get('task', '?')}: {s['scenes']} scenes (seed {s.get('campaign_seed')}, "
        f"{s.get('backend', '?')} x{s.get('workers', '?')}, {s.get('wall_time_s', math.nan):.0f} s wall)",
        f"  feasible scenes       {f['scenes']}",
        f"  success               {f['successes']}/{f['scenes']} = {100 * f['success_rate']:.1f} % "
        f"(Wilson 95 % CI {100 * f['wilson95'][0]:.1f}-{100 * f['wilson95'][1]:.1f} %)",
        f"  failed seeds          {' '.join(map(str, f['failed_seeds'][:10])) or '-'}"
        + (" ..." if len(f["failed_seeds"]) > 10 else ""),
        f"  safe stops (feasible) {_counts(f['safe_stops'])}",
        f"  drops                 {s['drops']}",
        f"  collisions            {s['collisions']} (obstacle touching robot or parcel)",
        f"  force-band violations {s['force_band_violations']} (< {100 * FORCE_BAND_FRACTION:.0f} % of transport ticks in band)",
        f"  joint-limit violations {s['joint_limit_violations']} (worst margin {math.degrees(s['joint_margin_min_rad']):+.2f} deg)",
        f"  NaN commands          {s['nan_commands']}",
        f"  crashes               {s['crashes']}",
        f"  infeasible scenes     {inf['scenes']}: stopped safely {inf['stopped_safely']}/{inf['scenes']} "
        f"({_counts(inf['safe_stops'])})",
    ]
    if tt.get("ticks"):
        lines.append(
            f"  tick time             median {1e3 * tt['median_s']:.2f} ms, p95 {1e3 * tt['p95_s']:.2f} ms, "
            f"p99 {1e3 * tt['p99_s']:.2f} ms, max {1e3 * tt['max_s']:.1f} ms; "
            f"{100 * tt['over_control_period_fraction']:.2f} % over the {1e3 * tt['control_period_s']:.0f} ms period "
            f"({tt['ticks']} ticks)")
    return "\n".join(lines)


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
    atomic_write_bytes(files["summary_json"], (json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n").encode())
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
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return v


def iter_rows_csv(path: str | os.PathLike[str]) -> Iterable[dict[str, str]]:
    """Rows of a ``scenes.csv`` (strings), for tools."""
    with open(path, newline="", encoding="utf-8") as f:
        yield from csv.DictReader(f)
