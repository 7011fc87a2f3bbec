"""``qpdual solvers``: the QPs of a real run, solved by every installed solver.

A task is rolled out in MuJoCo with backend "pinocchio" and DAQP (the reference); the
:class:`~qpdual.control.qp.QPProblem` of every control tick is recorded (a copy of its
buffers after composition). A sample of ``ticks`` of them, evenly spaced over the run,
is then solved again by:

- ``daqp-direct``: DAQP on the preallocated buffers (the controller's fast path);
- every solver of :data:`qpdual.control.qp.SOLVERS` that is installed
  (:func:`~qpdual.control.qp.check_solver` accepts it), through
  :func:`~qpdual.control.qp.solve_qp` with :data:`qpdual.control.qp.SOLVER_SETTINGS`;
- ``placo``: the PlaCo backend (:class:`~qpdual.control.backends.placo_backend.PlacoBackend`).
  PlaCo composes its own problem and takes no foreign QP, so each sampled tick is solved
  again from the inputs the Pinocchio backend had (``q``, the hand references, the
  closed-chain mode), with the run's :class:`~qpdual.control.config.ControllerConfig`
  (the options PlaCo cannot honour reset). Its time is its whole IK step (kinematics,
  targets and QP), not the solve alone. A tick PlaCo cannot represent is *skipped* and
  counted, never compared: obstacle rows (``sensors["obstacles"]``: PlaCo keeps no
  clearance), self-collision rows. ``tests/control/test_placo_backend.py`` bounds the gap
  between the two backends: 1e-5 rad/s without rotation error, 1e-3 rad/s at 3 degrees
  (PlaCo weighs the rotation residual in :math:`\\omega`).

Per solver: the agreement with the reference (max over the sample of
:math:`\\max_i |\\dot q_i - \\dot q_{ref,i}|`, rad/s), the median and p95 time per solve
(wall clock, one core shared with whatever else runs), the failures (typed errors:
infeasible or solver failed) and the largest limit violation (box, linear and equality
rows; :func:`~qpdual.control.qp.primal_residual`). The reference is the recorded run's
own DAQP solution of each tick, solved again here.
"""

from __future__ import annotations

import copy
import dataclasses
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.qp import (
    SOLVERS,
    QPError,
    QPProblem,
    UnknownSolverError,
    check_solver,
    primal_residual,
    solve_qp,
)
from qpdual.robot.description import RobotDescription

#: The row name of the PlaCo backend.
PLACO = "placo"


@dataclass(frozen=True)
class SolverRow:
    """One solver's results over the sampled QPs (units in the field names)."""

    solver: str
    #: Sampled QPs this solver was given (the skipped ones not counted).
    solves: int
    failures: int
    max_disagreement_rad_s: float | None
    median_time_us: float | None
    p95_time_us: float | None
    max_violation: float | None
    first_failure: str | None = None
    #: Sampled ticks this solver cannot represent (not solved, not compared).
    skipped: int = 0
    #: Why ticks were skipped, e.g. ``"n/a: obstacle rows in 4/4 ticks ..."``.
    note: str | None = None


@dataclass(frozen=True)
class RecordedTick:
    """One tick's composed QP and the inputs the backend solved it from."""

    problem: QPProblem
    #: Measured joints (n_model,) rad.
    q: np.ndarray
    #: :attr:`HandReferences.data` (54,) of the tick.
    references: np.ndarray
    closed_chain_mode: str | None
    #: ``sensors["obstacles"]`` rows as the backend got them, or ``None``.
    obstacles: np.ndarray | None

    def hand_references(self) -> HandReferences:
        """A fresh :class:`HandReferences` holding this tick's references."""
        references = HandReferences()
        references.data[:] = self.references
        return references


@dataclass
class RecordedRun:
    """Every tick of a run, and what built its backend (to build another one alike)."""

    ticks: list[RecordedTick] = field(default_factory=list)
    config: ControllerConfig = field(default_factory=ControllerConfig)
    grasp_axis: np.ndarray | None = None
    robot: RobotDescription | None = None
    urdf: str | None = None
    #: The controlled joints of the QP's variables (all but a locked torso).
    active: slice = field(default_factory=lambda: slice(None))

    @property
    def problems(self) -> list[QPProblem]:
        return [tick.problem for tick in self.ticks]


def record_qps(task: Any, library: str | Path, *, log: Callable[[str], None] | None = None) -> list[QPProblem]:
    """Roll ``task`` out (backend "pinocchio", DAQP) and return a copy of every tick's QP."""
    return record_run(task, library, log=log).problems


def record_run(task: Any, library: str | Path, *, log: Callable[[str], None] | None = None) -> RecordedRun:
    """Roll ``task`` out (backend "pinocchio", DAQP); every tick's QP (a copy) and inputs."""
    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.runner import load_skills, task_skill_names
    from qpdual.sim.tasks import Task, load_task
    from qpdual.skills.bundled import ensure_library

    if not isinstance(task, Task):
        task = load_task(task)
    lib = ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1], log=log)
    loop = ClosedLoop(task, load_skills(task, lib), RunOptions(backend="pinocchio", solver="daqp"))
    controller = loop.controller
    backend = controller.backend
    solve = backend.solve
    run = RecordedRun(config=controller.config, grasp_axis=controller.grasp.axis_in_left_hand(),
                      robot=backend.description, urdf=backend.urdf, active=backend.active)

    def recording_solve(q: np.ndarray, references: HandReferences, closed_chain_mode: str | None = None,
                        obstacles: np.ndarray | None = None) -> np.ndarray:
        try:
            return solve(q, references, closed_chain_mode, obstacles)
        finally:  # the composed problem, solved or not
            run.ticks.append(RecordedTick(
                copy.deepcopy(backend.problem), np.array(q, dtype=float), references.data.copy(),
                closed_chain_mode, None if obstacles is None else np.array(obstacles, dtype=float)))

    backend.solve = recording_solve  # this loop's backend only
    loop.run()
    return run


#: Solvers with no qpsolvers path: timed on the buffers, as the controller calls them.
ONLY_DIRECT: tuple[str, ...] = ("goldfarb_idnani",)


def installed_solvers() -> tuple[str, ...]:
    """The solvers of :data:`~qpdual.control.qp.SOLVERS` that are installed here."""
    names = []
    for name in SOLVERS:
        try:
            names.append(check_solver(name))
        except UnknownSolverError:
            continue
    return tuple(names)


def compare_solvers(recorded: list[QPProblem] | RecordedRun, ticks: int = 50, repeats: int = 3,
                    solvers: tuple[str, ...] | None = None) -> list[SolverRow]:
    """Solve ``ticks`` of the recorded QPs (evenly spaced) with every installed solver; the
    reference is DAQP on the buffers (``daqp-direct``). Each solve is timed ``repeats``
    times (the fastest counts: the least disturbed by the shared machine). Given a
    :class:`RecordedRun` (:func:`record_run`), the PlaCo backend's row too (``"placo"``
    in ``solvers`` selects it; see the module docstring)."""
    run: RecordedRun | None
    if isinstance(recorded, RecordedRun):
        run, problems = recorded, recorded.problems
    else:
        run, problems = None, list(recorded)
    if ticks < 1:
        raise ValueError(f"ticks: expected >= 1, got {ticks}")
    if not problems:
        raise ValueError("problems: the run recorded no QP")
    index = np.unique(np.linspace(0, len(problems) - 1, min(ticks, len(problems))).round().astype(int))
    sample = [problems[i] for i in index]
    references = [solve_qp(p, "daqp", direct=True, exact_limits=False) for p in sample]
    names = solvers or installed_solvers() + ((PLACO,) if run is not None and _placo_installed() else ())
    rows = [_run_solver("daqp-direct", sample, references, repeats)]
    rows += [_run_solver(name, sample, references, repeats) for name in names if name != PLACO]
    if PLACO in names:
        if run is None:
            raise ValueError("solvers: 'placo' needs the recorded inputs (a RecordedRun from record_run)")
        rows.append(_run_placo(run, [run.ticks[i] for i in index], references, repeats))
    return rows


def _placo_installed() -> bool:
    import importlib.util

    return importlib.util.find_spec("placo") is not None


def placo_config(config: ControllerConfig) -> ControllerConfig:
    """The run's config for backend "placo": what PlaCo cannot take (solver, solver
    settings, the QP path, obstacle rows) reset to its defaults, all else kept."""
    return dataclasses.replace(config, backend="placo", solver=None, solver_settings=None, direct=True,
                               obstacle_clearance=False, max_obstacle_rows=0)


def _run_placo(run: RecordedRun, ticks: list[RecordedTick], references: list[np.ndarray],
               repeats: int) -> SolverRow:
    """The PlaCo backend's row: each tick solved again from its recorded inputs."""
    from qpdual.control.backends.placo_backend import PlacoBackend

    def unavailable(reason: str) -> SolverRow:
        return SolverRow(solver=PLACO, solves=0, failures=0, max_disagreement_rad_s=None,
                         median_time_us=None, p95_time_us=None, max_violation=None,
                         skipped=len(ticks), note=f"n/a: {reason}")

    if run.config.self_collision:
        return unavailable(f"self-collision rows (PlaCo keeps none) in {len(ticks)}/{len(ticks)} ticks")
    try:
        backend = PlacoBackend(placo_config(run.config), run.grasp_axis, urdf=run.urdf, robot=run.robot)
    except ValueError as error:
        return unavailable(f"the run's config: {error}")
    times, gaps, violations, failures, first = [], [], [], 0, None
    obstacle_ticks = 0
    for tick, reference in zip(ticks, references):
        if tick.obstacles is not None and len(tick.obstacles):
            obstacle_ticks += 1
            continue
        hand_references = tick.hand_references()
        best = np.inf
        try:
            for _ in range(repeats):
                start = time.perf_counter()
                velocity = backend.solve(tick.q, hand_references, tick.closed_chain_mode)
                best = min(best, time.perf_counter() - start)
        except QPError as error:
            failures += 1
            first = first or f"{type(error).__name__}: {error}"
            continue
        solved = velocity[run.active]
        times.append(best)
        gaps.append(float(np.abs(solved - reference).max()))
        violations.append(primal_residual(tick.problem, solved))
    note = None
    if obstacle_ticks:
        note = (f"n/a: obstacle rows in {obstacle_ticks}/{len(ticks)} ticks (PlaCo keeps no "
                "obstacle clearance; skipped, not compared)")
    return SolverRow(
        solver=PLACO, solves=len(ticks) - obstacle_ticks, failures=failures,
        max_disagreement_rad_s=max(gaps) if times else None,
        median_time_us=float(np.median(times) * 1e6) if times else None,
        p95_time_us=float(np.percentile(times, 95) * 1e6) if times else None,
        max_violation=max(violations) if times else None, first_failure=first,
        skipped=obstacle_ticks, note=note)


def _run_solver(name: str, sample: list[QPProblem], references: list[np.ndarray], repeats: int) -> SolverRow:
    # daqp-direct: DAQP on the buffers; a solver qpsolvers lacks (the compiled
    # goldfarb_idnani) runs on the buffers too; every other one through qpsolvers
    solver, direct = ("daqp", True) if name == "daqp-direct" else (name, name in ONLY_DIRECT)
    times, gaps, violations, failures, first = [], [], [], 0, None
    with warnings.catch_warnings():  # qpsolvers' dense-to-sparse notes: the conversion is timed, as a user's would be
        warnings.filterwarnings("ignore", message=".*csc_matrix.*")
        for problem, reference in zip(sample, references):
            outcome = _solve_timed(problem, solver, direct, repeats)
            if isinstance(outcome, QPError):
                failures += 1
                first = first or f"{type(outcome).__name__}: {outcome}"
                continue
            velocity, best = outcome
            times.append(best)
            gaps.append(float(np.abs(velocity - reference).max()))
            violations.append(primal_residual(problem, velocity))
    solved = len(times)
    return SolverRow(
        solver=name, solves=len(sample), failures=failures,
        max_disagreement_rad_s=max(gaps) if solved else None,
        median_time_us=float(np.median(times) * 1e6) if solved else None,
        p95_time_us=float(np.percentile(times, 95) * 1e6) if solved else None,
        max_violation=max(violations) if solved else None, first_failure=first)


def _solve_timed(problem: QPProblem, solver: str, direct: bool, repeats: int) -> tuple[np.ndarray, float] | QPError:
    """The solution and the fastest of ``repeats`` solves (s), or the typed error."""
    best = np.inf
    try:
        for _ in range(repeats):
            start = time.perf_counter()
            velocity = solve_qp(problem, solver, direct=direct, exact_limits=False)
            best = min(best, time.perf_counter() - start)
    except QPError as error:
        return error
    return velocity, best


def format_table(rows: list[SolverRow], task: str, recorded: int) -> str:
    """The comparison as aligned text."""
    def number(value: float | None, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    lines = [f"solvers on {rows[0].solves} QPs of {task} (of {recorded} recorded ticks; reference: "
             "DAQP on the buffers; the controller's default is goldfarb_idnani with the C kernels)",
             f"{'solver':<16} {'failures':>8} {'max |dq - dq_ref| rad/s':>24} {'median us':>10} "
             f"{'p95 us':>9} {'max violation':>14}"]
    for r in rows:
        lines.append(f"{r.solver:<16} {r.failures:>4}/{r.solves:<3} {number(r.max_disagreement_rad_s, '.2e'):>24} "
                     f"{number(r.median_time_us, '.1f'):>10} {number(r.p95_time_us, '.1f'):>9} "
                     f"{number(r.max_violation, '.2e'):>14}")
        if r.first_failure:
            lines.append(f"{'':<12} first failure: {r.first_failure}")
        if r.note:
            lines.append(f"{'':<12} {r.note}")
    if any(r.solver == PLACO for r in rows):
        lines.append("placo: the PlaCo backend solving each tick again from the same q and references; "
                     "its time is its whole IK step (kinematics, targets, QP)")
    return "\n".join(lines)


def to_json(rows: list[SolverRow], task: str, recorded: int) -> dict[str, Any]:
    return {"task": task, "recorded_ticks": recorded, "reference": "daqp-direct",
            "solvers": [asdict(r) for r in rows]}
