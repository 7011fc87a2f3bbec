"""``qpdual solvers``: the QPs of a real run, solved by every installed solver.

A task is rolled out in MuJoCo with backend "pinocchio" and DAQP (the reference); the
:class:`~qpdual.control.qp.QPProblem` of every control tick is recorded (a copy of its
buffers after composition). A sample of ``ticks`` of them, evenly spaced over the run,
is then solved again by:

- ``daqp-direct``: DAQP on the preallocated buffers (the controller's fast path);
- every solver of :data:`qpdual.control.qp.SOLVERS` that qpsolvers has installed, through
  ``qpsolvers.solve_problem`` with :data:`qpdual.control.qp.SOLVER_SETTINGS`.

Per solver: the agreement with the reference (max over the sample of
:math:`\\max_i |\\dot q_i - \\dot q_{ref,i}|`, rad/s), the median and p95 time per solve
(wall clock, one core shared with whatever else runs), the failures (typed errors:
infeasible or solver failed) and the largest limit violation (box, linear and equality
rows; :func:`~qpdual.control.qp.primal_residual`). The reference is the recorded run's
own DAQP solution of each tick, solved again here.
"""

from __future__ import annotations

import copy
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from qpdual.control.qp import SOLVERS, QPError, QPProblem, primal_residual, solve_qp


@dataclass(frozen=True)
class SolverRow:
    """One solver's results over the sampled QPs (units in the field names)."""

    solver: str
    solves: int
    failures: int
    max_disagreement_rad_s: float | None
    median_time_us: float | None
    p95_time_us: float | None
    max_violation: float | None
    first_failure: str | None = None


def record_qps(task: Any, library: str | Path, *, log: Callable[[str], None] | None = None) -> list[QPProblem]:
    """Roll ``task`` out (backend "pinocchio", DAQP) and return a copy of every tick's QP."""
    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.runner import load_skills, task_skill_names
    from qpdual.sim.tasks import Task, load_task
    from qpdual.skills.bundled import ensure_library

    if not isinstance(task, Task):
        task = load_task(task)
    lib = ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1], log=log)
    loop = ClosedLoop(task, load_skills(task, lib), RunOptions(backend="pinocchio", solver="daqp"))
    backend = loop.controller.backend
    solve = backend.solve
    recorded: list[QPProblem] = []

    def recording_solve(*args: Any, **kwargs: Any) -> np.ndarray:
        try:
            return solve(*args, **kwargs)
        finally:  # the composed problem, solved or not
            recorded.append(copy.deepcopy(backend.problem))

    backend.solve = recording_solve  # this loop's backend only
    loop.run()
    return recorded


def compare_solvers(problems: list[QPProblem], ticks: int = 50, repeats: int = 3,
                    solvers: tuple[str, ...] | None = None) -> list[SolverRow]:
    """Solve ``ticks`` of ``problems`` (evenly spaced) with every installed solver; the
    reference is DAQP on the buffers (``daqp-direct``). Each solve is timed ``repeats``
    times (the fastest counts: the least disturbed by the shared machine)."""
    import qpsolvers

    if ticks < 1:
        raise ValueError(f"ticks: expected >= 1, got {ticks}")
    if not problems:
        raise ValueError("problems: the run recorded no QP")
    index = np.unique(np.linspace(0, len(problems) - 1, min(ticks, len(problems))).round().astype(int))
    sample = [problems[i] for i in index]
    references = [solve_qp(p, "daqp", direct=True, exact_limits=False) for p in sample]
    names = solvers or tuple(s for s in SOLVERS if s in qpsolvers.available_solvers)
    rows = [_run_solver("daqp-direct", sample, references, repeats)]
    rows += [_run_solver(name, sample, references, repeats) for name in names]
    return rows


def _run_solver(name: str, sample: list[QPProblem], references: list[np.ndarray], repeats: int) -> SolverRow:
    solver, direct = ("daqp", True) if name == "daqp-direct" else (name, False)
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
             "DAQP on the buffers, the controller's own path)",
             f"{'solver':<12} {'failures':>8} {'max |dq - dq_ref| rad/s':>24} {'median us':>10} "
             f"{'p95 us':>9} {'max violation':>14}"]
    for r in rows:
        lines.append(f"{r.solver:<12} {r.failures:>4}/{r.solves:<3} {number(r.max_disagreement_rad_s, '.2e'):>24} "
                     f"{number(r.median_time_us, '.1f'):>10} {number(r.p95_time_us, '.1f'):>9} "
                     f"{number(r.max_violation, '.2e'):>14}")
        if r.first_failure:
            lines.append(f"{'':<12} first failure: {r.first_failure}")
    return "\n".join(lines)


def to_json(rows: list[SolverRow], task: str, recorded: int) -> dict[str, Any]:
    return {"task": task, "recorded_ticks": recorded, "reference": "daqp-direct",
            "solvers": [asdict(r) for r in rows]}
