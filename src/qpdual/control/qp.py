"""The one function that composes the controller's QP, and the solver dispatch.

Decision variable: the controlled joint velocities :math:`\\dot q` (rad/s), n = 17
(torso + arms) or 14 (torso locked). The QP of one tick is

.. math::

    \\min_{\\dot q}\\; \\tfrac12 \\dot q^T H \\dot q + c^T \\dot q
    \\quad\\text{s.t.}\\quad
    \\underline{b} \\le \\dot q \\le \\overline{b},\\;
    \\underline{l} \\le C \\dot q \\le \\overline{u},\\;
    A_{eq} \\dot q = b_{eq}

with :math:`H = A^T A + \\mathrm{diag}(w_{posture} + \\lambda)`,
:math:`c = -A^T b + w_{posture} K (q - q_{rest})`, where the rows of :math:`A, b` are
the weighted task rows (two hand :class:`~qpdual.control.tasks.FrameTask`, optionally a
soft :class:`~qpdual.control.tasks.RelativeFrameTask` and the softened closed chain).
The box :math:`[\\underline b, \\overline b]` merges joint position limits (through the
integration) and velocity limits; :math:`C` holds the iCub's linear joint constraints;
:math:`A_{eq}` is the closed chain (:class:`~qpdual.control.constraints.ClosedChainConstraint`).

Buffers are laid out as DAQP wants them (simple bounds first, then the linear rows,
then the equality rows), so DAQP is called on views without copies. Two solvers run
on these buffers directly (``direct=True``): ``"goldfarb_idnani"``, the compiled kernels'
own dense solver (``DenseQP`` in ``_kernels.c``, the default when the kernels are
compiled, see :func:`_solve_goldfarb_idnani`), and DAQP. Every solver but
``"goldfarb_idnani"`` also goes through ``qpsolvers`` by name with the tolerances of
:data:`SOLVER_SETTINGS`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qpdual import kernels as kernel_modules
from qpdual.control.constraints import (
    ClosedChainConstraint,
    JointPositionLimits,
    LinearJointConstraints,
    StackedLimits,
    VelocityLimits,
)
from qpdual.control.tasks import Damping, FrameState, FrameTask, PostureTask, RelativeFrameTask

#: Solvers every backend-(a) controller accepts: ``"goldfarb_idnani"`` (the compiled
#: kernels' dense dual active-set solver, direct only: named after its method, as
#: "quadprog" below is the same method in another package), then DAQP (direct or through
#: qpsolvers) and the solvers of qpsolvers.
SOLVERS: tuple[str, ...] = ("goldfarb_idnani", "daqp", "osqp", "proxqp", "quadprog", "clarabel",
                            "piqp")

#: The solvers called on the preallocated buffers (``direct=True``); all but
#: ``"goldfarb_idnani"`` also run through qpsolvers (``direct=False``).
DIRECT_SOLVERS: tuple[str, ...] = ("goldfarb_idnani", "daqp")

#: Per-solver settings chosen so that all solvers return the same joint velocities to
#: 1e-6 rad/s on this problem (tests/control/test_solver_agreement.py). Defaults are not
#: enough: OSQP's 1e-3 tolerances give ~2 cm of hand error and ProxQP's default
#: infeasibility test misfires on a joint sitting at its limit. OSQP needs scaling off:
#: with its default Ruiz scaling it hits the iteration limit on ~1 problem in 500.
SOLVER_SETTINGS: dict[str, dict[str, Any]] = {
    # primal_tol: a constraint violated by more is added (rad/s on the bounds, the row's
    # unit on the rows); max_iter: steps (constraints added or dropped) per solve.
    "goldfarb_idnani": {"primal_tol": 1e-12, "max_iter": 1000},
    "daqp": {"primal_tol": 1e-10, "dual_tol": 1e-12},
    "osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True, "max_iter": 1000000, "scaling": 0,
             "eps_prim_inf": 1e-14, "eps_dual_inf": 1e-14, "verbose": False},
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "max_iter": 10000,
               "check_duality_gap": True, "eps_duality_gap_abs": 1e-10,
               "eps_duality_gap_rel": 0.0,
               # ProxQP's infeasibility test misfires on feasible problems with a joint at
               # its limit; solve the closest feasible problem instead and check the
               # equality residual afterwards (solve_qp does).
               "primal_infeasibility_solving": True},
    "quadprog": {},
    "clarabel": {"tol_gap_abs": 1e-14, "tol_gap_rel": 1e-14, "tol_feas": 1e-14,
                 "tol_ktratio": 1e-12, "verbose": False},
    "piqp": {"eps_abs": 1e-11, "eps_rel": 1e-11, "eps_duality_gap_abs": 1e-11,
             "eps_duality_gap_rel": 1e-11},
}

_DAQP_INF = 1e30


class QPError(RuntimeError):
    """Base of the controller's QP failures; carries the problem (``None`` from PlaCo, which
    builds none here) and the solver's output."""

    def __init__(self, message: str, *, problem: "QPProblem | None", solver: str,
                 result: Any = None):
        super().__init__(message)
        self.problem = problem
        self.solver = solver
        self.result = result


class InfeasibleQPError(QPError):
    """The QP has no solution; ``constraints`` names the conflicting constraints."""

    def __init__(self, message: str, *, problem: "QPProblem", solver: str, result: Any = None,
                 constraints: tuple[str, ...] = ()):
        super().__init__(message, problem=problem, solver=solver, result=result)
        self.constraints = constraints


class SolverFailedError(QPError):
    """The solver stopped without a usable solution (iteration limit, numerical error)."""


class UnknownSolverError(ValueError):
    """``solver`` is not one of :data:`SOLVERS` (or is not installed)."""


def check_solver(solver: str, *, direct: bool = True) -> str:
    """``solver`` when it can run (``direct``: on the buffers, else through qpsolvers);
    raises :class:`UnknownSolverError` saying why not."""
    if solver not in SOLVERS:
        raise UnknownSolverError(f"solver: expected one of {SOLVERS}, got {solver!r}")
    if solver == "goldfarb_idnani":
        if not direct:
            raise UnknownSolverError("solver: 'goldfarb_idnani' runs on the buffers only "
                                     "(direct=True); qpsolvers has no such solver")
        if not kernel_modules.AVAILABLE:
            raise UnknownSolverError(f"solver: 'goldfarb_idnani' needs the compiled kernels: "
                                     f"{kernel_modules.UNAVAILABLE_REASON}")
        return solver
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise UnknownSolverError(
            f"solver: {solver!r} is not installed (qpsolvers has {qpsolvers.available_solvers})")
    return solver


@dataclass
class QPProblem:
    """Preallocated buffers of one tick's QP (DAQP layout, see module docstring).

    All rows of the tick live in one matrix ``rows`` (and their right-hand sides in
    ``rhs``), in this order, the layout :func:`build_qp` and the C ``Composer``
    (``_kernels.c``) both write:

    ========================  =============================================================
    ``n_linear``              linear rows :math:`C` (the robot's rows, obstacle and
                              self-collision rows)
    ``n_equality``            the closed chain: the equality rows when hard, task rows when
                              soft, kept current but unused when off
    ``n_soft_rows``           the weighted task rows (two hands, optionally the relative task)
    ``n``                     :math:`\\sqrt{w_{posture} + \\lambda}\\,I`: posture and damping
    ========================  =============================================================

    ``constraint_matrix`` is ``rows[:n_linear + n_equality]`` and ``task_rows`` is
    ``rows[n_linear:]`` (views). ``task_rhs`` holds :math:`-b` of the task rows
    :math:`A \\dot q \\approx b`, so that :math:`H = A^T A` and :math:`c = (-b)^T A` over
    the rows in use.
    """

    n: int
    n_linear: int
    n_equality: int
    n_soft_rows: int
    rows: np.ndarray = field(init=False)
    rhs: np.ndarray = field(init=False)
    task_rows: np.ndarray = field(init=False)
    task_rhs: np.ndarray = field(init=False)
    hessian: np.ndarray = field(init=False)
    gradient: np.ndarray = field(init=False)
    constraint_matrix: np.ndarray = field(init=False)
    bounds: np.ndarray = field(init=False)
    lower: np.ndarray = field(init=False)
    upper: np.ndarray = field(init=False)
    sense: np.ndarray = field(init=False)
    equality_active: bool = True
    row_names: list[str] = field(default_factory=list)
    #: Named groups of the linear rows, for the infeasibility diagnosis.
    linear_groups: list[tuple[str, slice]] = field(default_factory=list)
    #: Per group, a callable giving the label of each of its rows in use this tick (e.g.
    #: the self-collision pair), so that the diagnosis names the rows, not only the group.
    row_labels: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n, m_lin, m_eq = self.n, self.n_linear, self.n_equality
        total = m_lin + m_eq + self.n_soft_rows + n
        self.rows = np.zeros((total, n))
        self.rhs = np.zeros(total)
        self.task_rows = self.rows[m_lin:]
        self.task_rhs = self.rhs[m_lin:]
        self.hessian = np.zeros((n, n))
        self.gradient = np.zeros(n)
        self.constraint_matrix = self.rows[:m_lin + m_eq]
        self.bounds = np.zeros((2, n + m_lin + m_eq))
        self.lower = self.bounds[0]
        self.upper = self.bounds[1]
        self.sense = np.zeros(n + m_lin + m_eq, dtype=np.int32)
        self.sense[n + m_lin:] = 5  # DAQP: equality rows

    # Views (no copies) on the buffers.
    @property
    def bound_lower(self) -> np.ndarray:
        return self.lower[: self.n]

    @property
    def bound_upper(self) -> np.ndarray:
        return self.upper[: self.n]

    @property
    def linear_matrix(self) -> np.ndarray:
        return self.constraint_matrix[: self.n_linear]

    @property
    def linear_lower(self) -> np.ndarray:
        return self.lower[self.n: self.n + self.n_linear]

    @property
    def linear_upper(self) -> np.ndarray:
        return self.upper[self.n: self.n + self.n_linear]

    @property
    def equality_matrix(self) -> np.ndarray:
        return self.constraint_matrix[self.n_linear:]

    @property
    def equality_rhs(self) -> np.ndarray:
        return self.upper[self.n + self.n_linear:]

    def rows_in_use(self) -> int:
        """Number of constraint rows (linear + equality) of the current tick."""
        return self.n_linear + (self.n_equality if self.equality_active else 0)


def build_qp(problem: QPProblem, *, q: np.ndarray, dt: float, left: FrameState,
             right: FrameState, hand_tasks: Sequence[FrameTask],
             posture: PostureTask, damping: Damping, position_limits: JointPositionLimits,
             velocity_limits: VelocityLimits, linear: LinearJointConstraints | None,
             closed_chain: ClosedChainConstraint | None,
             closed_chain_mode: str = "hard",
             closed_chain_weight: float | tuple[float, float] = 1e3,
             relative_task: RelativeFrameTask | None = None,
             stacked_limits: StackedLimits | None = None) -> QPProblem:
    """Compose the tick's QP into ``problem``'s buffers, task object by task object.

    This is the readable composition: the backend's path when the compiled kernels are
    off (or decline, near a rotation error of pi) and the specification of the C
    ``Composer``, which writes the same buffers (:class:`QPProblem`'s layout; tested equal).

    ``q`` is the configuration of the controlled joints, already projected into the
    position limits. ``closed_chain_mode``: ``"hard"`` (equality), ``"soft"`` (the 6
    closed-chain rows become a task of weight ``closed_chain_weight`` [cost]/[(m/s)^2],
    the graceful-degradation fallback; a pair ``(position, rotation)`` weighs the three
    relative-position rows and the three relative-rotation rows apart) or ``"off"``.
    ``relative_task`` adds a soft 6-D relative frame task (the task set pink/mink are
    compared on); ``problem.n_soft_rows`` must then be 18, else 12. The linear rows
    (``problem.linear_matrix``) are the caller's; their bounds are written here.
    """
    n, m_eq = problem.n, problem.n_equality
    soft = 12 + (6 if relative_task is not None else 0)
    if problem.n_soft_rows != soft:
        raise ValueError(f"problem.n_soft_rows: expected {soft} (hand tasks"
                         f"{' and relative task' if relative_task is not None else ''}), "
                         f"got {problem.n_soft_rows}")
    rows, rhs = problem.task_rows, problem.task_rhs  # b for now, -b below
    chain_rows, chain_rhs = rows[:m_eq], rhs[:m_eq]
    hand_tasks[0].fill(left, rows[m_eq:m_eq + 6], rhs[m_eq:m_eq + 6])
    hand_tasks[1].fill(right, rows[m_eq + 6:m_eq + 12], rhs[m_eq + 6:m_eq + 12])
    if relative_task is not None:
        relative_task.fill(left, right, rows[m_eq + 12:m_eq + 18], rhs[m_eq + 12:m_eq + 18])
    if closed_chain is not None:
        # Kept current in every mode: the relative errors are reported even when off.
        if closed_chain.relative_task is not relative_task:
            closed_chain.relative_task.update(left, right)
        closed_chain.fill(chain_rows, chain_rhs)
    first = m_eq  # the first task row of A
    problem.equality_active = False
    if closed_chain is not None and closed_chain_mode == "hard":
        equality = slice(n + problem.n_linear, n + problem.n_linear + m_eq)
        problem.lower[equality] = chain_rhs
        problem.upper[equality] = chain_rhs
        problem.equality_active = True
    elif closed_chain is not None and closed_chain_mode == "soft":
        position_weight, rotation_weight = (
            closed_chain_weight if isinstance(closed_chain_weight, tuple)
            else (closed_chain_weight, closed_chain_weight))
        for part, weight in ((slice(0, 3), position_weight), (slice(3, 6), rotation_weight)):
            scale = math.sqrt(weight)
            chain_rows[part] *= scale
            chain_rhs[part] *= scale
        first = 0
    # Posture and damping, w ||dq + K (q - q_rest)||^2 + lambda ||dq||^2, as the n rows
    # sqrt(w + lambda) dq ~ -w K (q - q_rest) / sqrt(w + lambda) (the same cost up to a
    # constant).
    diagonal = math.sqrt(posture.weight + damping.weight)
    posture_rows, posture_rhs = rows[-n:], rhs[-n:]
    np.fill_diagonal(posture_rows, diagonal)
    np.subtract(q, posture.rest, out=posture_rhs)
    posture_rhs *= -posture.weight * posture.gain / diagonal

    np.negative(rhs, out=rhs)
    A = rows[first:]
    np.dot(A.T, A, out=problem.hessian)
    np.dot(rhs[first:], A, out=problem.gradient)

    if stacked_limits is not None:
        stacked_limits.compute(q, problem.bounds[:, :stacked_limits.size])
        return problem
    position_limits.compute_bounds(q, dt, problem.bound_lower, problem.bound_upper)
    velocity_limits.intersect(problem.bound_lower, problem.bound_upper)
    if linear is not None:
        linear.compute_bounds(q, dt, problem.linear_lower, problem.linear_upper)
    return problem


def _daqp_views(problem: QPProblem) -> tuple:
    """DAQP's (A, upper, lower, sense) views for this tick's rows, built once per
    (constraint matrix, equality on/off) and reused."""
    cache = problem.__dict__.setdefault("_daqp_cache", {})
    key = problem.equality_active
    entry = cache.get(key)
    if entry is None or entry[0] is not problem.constraint_matrix:
        m = problem.rows_in_use()
        k = problem.n + m
        entry = cache[key] = (problem.constraint_matrix, problem.constraint_matrix[:m],
                              problem.upper[:k], problem.lower[:k], problem.sense[:k])
    return entry[1:]


def _solve_daqp(problem: QPProblem, settings: dict[str, Any]):
    import daqp

    A, upper, lower, sense = _daqp_views(problem)
    x, _, exitflag, info = daqp.solve(problem.hessian, problem.gradient, A, upper, lower,
                                      sense, **settings)
    if exitflag == 1 or exitflag == 2:
        return np.asarray(x), info
    if exitflag == -1:
        raise InfeasibleQPError("daqp: primal infeasible", problem=problem, solver="daqp",
                                result=(exitflag, info),
                                constraints=diagnose_infeasibility(problem))
    raise SolverFailedError(f"daqp: exit flag {exitflag}", problem=problem, solver="daqp",
                            result=(exitflag, info))


#: ``DenseQP.solve``'s exit codes (``_kernels.c``) other than 1 (solved) and -1 (infeasible).
_DENSE_QP_FAILURES = {-2: "iteration limit",
                      -3: "numerical failure (H not positive definite, or NaN in the QP)"}


def _dense_qp(problem: QPProblem, settings: dict[str, Any]) -> tuple:
    """The ``DenseQP`` kernel on ``problem``'s buffers and its output vector, built once per
    settings and kept on the problem."""
    entry = problem.__dict__.get("_dense_qp")
    if entry is not None and entry[0] == settings:
        return entry
    unknown = sorted(set(settings) - {"primal_tol", "max_iter"})
    if unknown:
        raise ValueError(f"solver_settings: unknown goldfarb_idnani settings {unknown} "
                         "(expected primal_tol, max_iter)")
    defaults = SOLVER_SETTINGS["goldfarb_idnani"]
    out = np.zeros(problem.n)
    solver = kernel_modules.resolve("c").DenseQP(
        n=problem.n, rows=problem.n_linear + problem.n_equality, equalities=problem.n_equality,
        hessian=problem.hessian, gradient=problem.gradient, matrix=problem.constraint_matrix,
        lower=problem.lower, upper=problem.upper, out=out,
        max_iter=int(settings.get("max_iter", defaults["max_iter"])),
        primal_tol=float(settings.get("primal_tol", defaults["primal_tol"])))
    entry = problem.__dict__["_dense_qp"] = (dict(settings), solver, out)
    return entry


def _solve_goldfarb_idnani(problem: QPProblem, settings: dict[str, Any]) -> np.ndarray:
    r"""The QP by the dual active-set method of Goldfarb and Idnani (1983), in C
    (``DenseQP`` in ``_kernels.c``) on the problem's buffers.

    From the unconstrained minimum :math:`\dot q = -H^{-1} c` it adds violated
    constraints (by more than ``primal_tol``) one at a time, those active at the previous
    solution first, then the largest violation per unit normal, keeping the multipliers of
    the active ones :math:`\ge 0` (dropping one that would turn negative), with one Cholesky
    factorisation :math:`H = L L^T` per solve and Givens updates of :math:`L^{-T} Q` and
    the active set's triangular factor. The closed-chain rows (when hard) are added first
    and stay active; a row with both sides infinite is skipped; a two-sided row is active
    on one side at a time. The result is the exact minimiser over its active set (to
    rounding), finite by construction.
    """
    _, solver, out = _dense_qp(problem, settings)
    status = solver.solve(problem.equality_active)
    if status == 1:
        return out.copy()
    if status == -1:
        raise InfeasibleQPError("goldfarb_idnani: primal infeasible", problem=problem,
                                solver="goldfarb_idnani", result=status,
                                constraints=diagnose_infeasibility(problem))
    raise SolverFailedError(f"goldfarb_idnani: {_DENSE_QP_FAILURES.get(status, status)} after "
                            f"{solver.iterations} steps", problem=problem,
                            solver="goldfarb_idnani", result=status)


def to_qpsolvers_problem(problem: QPProblem):
    """The same QP in qpsolvers' form (finite one-sided rows only)."""
    import qpsolvers

    C = problem.linear_matrix
    lower, upper = problem.linear_lower, problem.linear_upper
    finite_upper = np.isfinite(upper)
    finite_lower = np.isfinite(lower)
    G = np.vstack([C[finite_upper], -C[finite_lower]]) if problem.n_linear else None
    h = np.concatenate([upper[finite_upper], -lower[finite_lower]]) if problem.n_linear else None
    A_eq: np.ndarray | None
    b_eq: np.ndarray | None
    if problem.equality_active and problem.n_equality:
        A_eq = problem.equality_matrix.copy()
        b_eq = problem.equality_rhs.copy()
    else:
        A_eq = b_eq = None
    return qpsolvers.Problem(problem.hessian.copy(), problem.gradient.copy(), G, h, A_eq, b_eq,
                             problem.bound_lower.copy(), problem.bound_upper.copy())


def solve_qp(problem: QPProblem, solver: str = "daqp", *, direct: bool = True,
             settings: dict[str, Any] | None = None, exact_limits: bool = True) -> np.ndarray:
    """Solve the composed QP and return :math:`\\dot q` (projected, see :func:`project`).

    ``direct=True`` calls ``"goldfarb_idnani"`` (compiled kernels) or DAQP on the
    preallocated buffers (fast path); every other solver of :data:`SOLVERS`, and DAQP,
    runs through ``qpsolvers.solve_problem`` by name. Raises
    :class:`InfeasibleQPError` (with the conflicting constraints named) or
    :class:`SolverFailedError`; never returns NaN. ``exact_limits=False`` skips the
    projection (the controller projects once in its safety filter instead).
    """
    if solver not in SOLVERS:
        raise UnknownSolverError(f"solver: expected one of {SOLVERS}, got {solver!r}")
    options = SOLVER_SETTINGS[solver] if settings is None else settings
    if solver == "goldfarb_idnani":
        if not direct:
            check_solver(solver, direct=False)  # raises: no qpsolvers path
        velocity = _solve_goldfarb_idnani(problem, options)  # finite (checked in C)
        return project(problem, velocity) if exact_limits else velocity
    if direct and solver == "daqp":
        x, _ = _solve_daqp(problem, options)
    else:
        import qpsolvers

        try:
            solution = qpsolvers.solve_problem(to_qpsolvers_problem(problem), solver=solver,
                                               **options)
        except Exception as error:  # solver-side exceptions become typed errors
            raise SolverFailedError(f"{solver}: {error}", problem=problem, solver=solver,
                                    result=error) from error
        x = solution.x
        residual = primal_residual(problem, x) if x is not None else np.inf
        # ProxQP flags its closest-feasible solve of a feasible problem as "not found":
        # accept its point when it satisfies the constraints. Every point is checked.
        accepted = solution.found or solver == "proxqp"
        if not (accepted and residual <= 1e-7):
            culprits = diagnose_infeasibility(problem)
            if culprits:
                raise InfeasibleQPError(
                    f"{solver}: no solution (constraint residual {residual:.2e})",
                    problem=problem, solver=solver, result=solution, constraints=culprits)
            raise SolverFailedError(f"{solver}: no solution (constraint residual {residual:.2e})",
                                    problem=problem, solver=solver, result=solution)
    # a finite sum proves every entry finite; only otherwise look element-wise
    if not math.isfinite(float(x.sum())) and not np.all(np.isfinite(x)):
        raise SolverFailedError(f"{solver}: returned NaN/inf", problem=problem, solver=solver,
                                result=x)
    return project(problem, x) if exact_limits else x


def primal_residual(problem: QPProblem, velocity: np.ndarray) -> float:
    """Largest violation of the box, the linear rows and the equality rows at ``velocity``."""
    if not np.all(np.isfinite(velocity)):
        return np.inf
    worst = max(float(np.max(problem.bound_lower - velocity)),
                float(np.max(velocity - problem.bound_upper)), 0.0)
    if problem.n_linear:
        value = problem.linear_matrix @ velocity
        worst = max(worst, float(np.max(problem.linear_lower - value)),
                    float(np.max(value - problem.linear_upper)))
    if problem.equality_active and problem.n_equality:
        worst = max(worst, float(np.abs(problem.equality_matrix @ velocity
                                        - problem.equality_rhs).max()))
    return worst


def project(problem: QPProblem, velocity: np.ndarray) -> np.ndarray:
    """Make the limits hold exactly whatever the solver returned (see :func:`project_velocity`)."""
    if problem.n_linear:
        return project_velocity(velocity, problem.bound_lower, problem.bound_upper,
                                problem.linear_matrix, problem.linear_lower,
                                problem.linear_upper)
    return np.clip(velocity, problem.bound_lower, problem.bound_upper)


#: Linear rows are enforced to this tolerance (rad/s): the rounding of ``C @ dq`` itself.
ROW_TOLERANCE = 1e-12


def project_velocity(velocity: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     matrix: np.ndarray | None = None, row_lower: np.ndarray | None = None,
                     row_upper: np.ndarray | None = None) -> np.ndarray:
    r"""Return :math:`\dot q` inside the box ``[lower, upper]`` (exactly) and the rows
    ``row_lower <= matrix dq <= row_upper`` (to :data:`ROW_TOLERANCE`).

    Clips into the box; a row still violated (by the solver's tolerance) is corrected by
    the minimum-norm step onto the violated rows, aimed just inside them, then clipped
    again (up to three times); should anything remain violated, :math:`\dot q` is scaled
    toward 0, which satisfies every row by construction (the bounds of
    :mod:`qpdual.control.constraints` contain 0).
    """
    dq = np.minimum(np.maximum(velocity, lower), upper)
    if matrix is None:
        return dq
    if row_lower is None or row_upper is None:
        raise ValueError("project_velocity: matrix needs row_lower and row_upper")
    value = matrix @ dq
    if np.maximum(row_lower - value, value - row_upper).max() <= ROW_TOLERANCE:
        return dq  # the common case: one check
    for _ in range(3):
        value = matrix @ dq
        below = row_lower - value
        above = value - row_upper
        if max(below.max(), above.max()) <= ROW_TOLERANCE:
            return dq
        violated = (below > 0.0) | (above > 0.0)
        rows = matrix[violated]
        target = np.where(below[violated] > 0.0, row_lower[violated] + ROW_TOLERANCE,
                          row_upper[violated] - ROW_TOLERANCE)
        correction = rows.T @ np.linalg.lstsq(rows @ rows.T, target - value[violated],
                                              rcond=None)[0]
        np.clip(dq + correction, lower, upper, out=dq)
    value = matrix @ dq
    if max((row_lower - value).max(), (value - row_upper).max()) <= ROW_TOLERANCE:
        return dq
    scale = 1.0
    over = value > row_upper
    under = value < row_lower
    if over.any():
        scale = min(scale, float(np.min(row_upper[over] / value[over])))
    if under.any():
        scale = min(scale, float(np.min(row_lower[under] / value[under])))
    return dq * max(0.0, scale)


def diagnose_infeasibility(problem: QPProblem) -> tuple[str, ...]:
    """Name the constraints that conflict with the closed chain (called on failure only).

    The box and the linear rows always admit :math:`\\dot q = 0`, so an infeasible QP
    means the closed-chain equality cannot hold together with some of them; this tests
    the equality against each group in turn with DAQP.
    """
    import daqp

    if not (problem.equality_active and problem.n_equality):
        return ()
    n, m_lin = problem.n, problem.n_linear
    H = np.eye(n)
    f = np.zeros(n)
    eq = problem.equality_matrix
    rhs = problem.equality_rhs
    culprits = []
    k = n + problem.rows_in_use()
    _, _, flag, _ = daqp.solve(H, f, problem.constraint_matrix[:problem.rows_in_use()],
                               problem.upper[:k], problem.lower[:k], problem.sense[:k])
    if flag == 1:
        return ()  # feasible after all: the solver failed, no constraint is to blame
    # Equality alone (rank / reach).
    big = np.full(n, _DAQP_INF)
    _, _, flag, _ = daqp.solve(H, f, eq, np.r_[big, rhs], np.r_[-big, rhs],
                               np.r_[np.zeros(n, np.int32), np.full(len(rhs), 5, np.int32)])
    if flag != 1:
        return ("closed_chain",)
    _, _, flag, _ = daqp.solve(H, f, eq, np.r_[problem.bound_upper, rhs],
                               np.r_[problem.bound_lower, rhs],
                               np.r_[np.zeros(n, np.int32), np.full(len(rhs), 5, np.int32)])
    if flag != 1:
        culprits.append("joint_position_limits/joint_velocity_limits")
    groups = problem.linear_groups or [("linear_joint_constraints", slice(0, m_lin))]
    for name, rows in (groups if m_lin else []):
        C = problem.linear_matrix[rows]
        A = np.vstack([C, eq])
        k = C.shape[0]
        _, _, flag, _ = daqp.solve(
            H, f, A, np.r_[big, problem.linear_upper[rows], rhs],
            np.r_[-big, problem.linear_lower[rows], rhs],
            np.r_[np.zeros(n + k, np.int32), np.full(len(rhs), 5, np.int32)])
        if flag != 1:
            labels = problem.row_labels.get(name)
            culprits += _name_rows(problem, rows, labels(), eq, rhs) if labels else [name]
    return ("closed_chain",) + tuple(culprits or ["all limits together"])


def _name_rows(problem: QPProblem, rows: slice, labels, eq: np.ndarray, rhs: np.ndarray) -> list[str]:
    """The labels of the rows of a conflicting group that conflict with the closed chain
    alone (each tested with the equality), else all of its rows in use."""
    import daqp

    n = problem.n
    start = rows.start or 0
    H, f = np.eye(n), np.zeros(n)
    big = np.full(n, _DAQP_INF)
    sense = np.r_[np.zeros(n + 1, np.int32), np.full(len(rhs), 5, np.int32)]
    named = []
    for k, label in enumerate(labels):
        A = np.vstack([problem.linear_matrix[start + k], eq])
        _, _, flag, _ = daqp.solve(H, f, A, np.r_[big, problem.linear_upper[start + k], rhs],
                                   np.r_[-big, problem.linear_lower[start + k], rhs], sense)
        if flag != 1:
            named.append(label)
    return named or list(labels)
