"""The compiled Goldfarb-Idnani solver (``DenseQP`` in ``_kernels.c``, solver
``"goldfarb_idnani"``) against DAQP: the same solutions, the same infeasibility verdicts,
the same controller commands; and its failure modes and defaults."""

import sys

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from qpdual import kernels
from qpdual.control.config import ControllerConfig, default_solver
from qpdual.control.controller import DualArmController, Grasp
from qpdual.control.qp import (
    DIRECT_SOLVERS,
    SOLVERS,
    InfeasibleQPError,
    QPProblem,
    SolverFailedError,
    UnknownSolverError,
    check_solver,
    primal_residual,
    solve_qp,
)
from qpdual.dual_arm.grasp import PALMS_FACING_ROTATION
from qpdual.dual_arm.skill_sources import MinimumJerkObjectTrajectory
from qpdual.robot import icub

from control_fixtures import PARCEL_CENTER

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason=kernels.UNAVAILABLE_REASON)

GI = "goldfarb_idnani"


def random_problem(rng, n, m_lin, m_eq, kind="random", condition=None):
    """A QP of the controller's shape: H = A^T A + diag(w + lambda), a box around 0 (some
    joints on a limit), two-sided, one-sided and unused (both infinite) linear rows and
    equality rows through a point ``x_feasible`` (feasible when it is in the box, which
    ``kind`` decides). Degenerate kinds: ``"pinned"`` (an equality row on a joint at its
    bound), ``"duplicates"`` (repeated linear and equality rows), ``"box"`` (the
    unconstrained minimum far outside: all n bounds active), ``"infeasible"`` (an equality
    pushes a joint 0.1 past its bound)."""
    problem = QPProblem(n=n, n_linear=m_lin, n_equality=m_eq, n_soft_rows=12)
    if condition is None:
        A = rng.normal(size=(12 + n // 2, n)) * rng.uniform(0.1, 3.0)
        problem.hessian[:] = A.T @ A + (1e-4 + 1e-3) * np.eye(n)
    else:  # eigenvalues spread log-uniformly over `condition`
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        problem.hessian[:] = (Q * np.logspace(0, -np.log10(condition), n)) @ Q.T
        problem.hessian[:] = 0.5 * (problem.hessian + problem.hessian.T)
    problem.gradient[:] = rng.normal(size=n) * rng.uniform(0.01, 3.0)
    if kind == "box":
        problem.gradient[:] = np.sign(rng.normal(size=n)) * 1e3
    lower, upper = -rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
    on_limit = rng.uniform(size=n) < 0.2  # a joint at its limit: 0 on one side
    lower[on_limit & (rng.uniform(size=n) < 0.5)] = 0.0
    upper[on_limit & (lower != 0.0)] = 0.0
    problem.bound_lower[:], problem.bound_upper[:] = lower, upper
    x_feasible = np.clip(rng.uniform(-0.5, 0.5, n), lower, upper)
    joint = int(rng.integers(n))
    if kind == "pinned":
        x_feasible[joint] = upper[joint]
    C = rng.normal(size=(m_lin, n))
    value = C @ x_feasible
    row_lower = value - rng.uniform(0.0, 0.5, m_lin) * (rng.uniform(size=m_lin) < 0.8)
    row_upper = value + rng.uniform(0.0, 0.5, m_lin) * (rng.uniform(size=m_lin) < 0.8)
    row_lower[rng.uniform(size=m_lin) < 0.3] = -np.inf
    row_upper[rng.uniform(size=m_lin) < 0.3] = np.inf
    if m_lin >= 3:
        row_lower[-1], row_upper[-1] = -np.inf, np.inf  # an unused row
    problem.linear_matrix[:] = C
    problem.linear_lower[:], problem.linear_upper[:] = row_lower, row_upper
    problem.equality_matrix[:] = rng.normal(size=(m_eq, n))
    problem.equality_active = m_eq > 0
    if kind == "pinned" and m_eq:
        problem.equality_matrix[0] = 0.0
        problem.equality_matrix[0, joint] = 1.0
    if kind == "duplicates" and m_lin >= 2:
        problem.linear_matrix[1] = problem.linear_matrix[0]
        problem.linear_lower[1], problem.linear_upper[1] = row_lower[0], row_upper[0]
        problem.linear_matrix[0] *= 2.0  # a multiple, with its bounds
        problem.linear_lower[0], problem.linear_upper[0] = 2.0 * row_lower[0], 2.0 * row_upper[0]
    if kind == "duplicates" and m_eq >= 2:
        problem.equality_matrix[1] = problem.equality_matrix[0]
    rhs = problem.equality_matrix @ x_feasible
    if kind == "infeasible" and m_eq:
        problem.equality_matrix[0] = 0.0
        problem.equality_matrix[0, joint] = 1.0
        rhs[0] = upper[joint] + 0.1
    problem.lower[n + m_lin:] = problem.upper[n + m_lin:] = rhs
    return problem


def solutions(problem):
    """{solver: velocity or None (infeasible)} for DAQP and goldfarb_idnani."""
    out = {}
    for solver in ("daqp", GI):
        try:
            out[solver] = solve_qp(problem, solver, exact_limits=False)
        except InfeasibleQPError as error:
            out[solver] = None
            out[solver + " culprits"] = error.constraints
    return out


KINDS = ("random", "random", "pinned", "duplicates", "box", "infeasible")


@pytest.mark.parametrize("n", [14, 17, 30])
def test_equals_daqp_on_random_qps_of_the_controller_shapes(n):
    """300 QPs per n: the same solution to 1e-9 (rad/s), infeasible exactly when DAQP says
    so, with the same conflicting constraints named."""
    rng = np.random.default_rng(100 + n)
    worst, infeasible, by_kind = 0.0, 0, dict.fromkeys(KINDS, 0)
    for trial in range(300):
        kind = KINDS[trial % len(KINDS)]
        m_lin = int(rng.integers(0, 2 * n))
        m_eq = int(rng.choice([0, 6])) if kind not in ("pinned", "infeasible") else 6
        problem = random_problem(rng, n, m_lin, m_eq, kind)
        result = solutions(problem)
        assert (result["daqp"] is None) == (result[GI] is None), (trial, kind)
        if result["daqp"] is None:
            infeasible += 1
            assert result[GI + " culprits"] == result["daqp culprits"]
            continue
        by_kind[kind] += 1
        assert primal_residual(problem, result[GI]) <= 1e-12, (trial, kind)
        worst = max(worst, float(np.abs(result[GI] - result["daqp"]).max()))
    assert worst <= 1e-9, worst
    assert infeasible >= 50  # every "infeasible" problem, and some random ones
    assert all(count >= 20 for kind, count in by_kind.items() if kind != "infeasible"), by_kind


def test_all_bounds_active_and_a_joint_pinned_by_an_equality_at_its_bound():
    """n active bounds (the unconstrained minimum far outside the box), then an equality row
    on a joint sitting at its bound (the bound and the equality are dependent)."""
    n = 17
    problem = QPProblem(n=n, n_linear=0, n_equality=6, n_soft_rows=12)
    problem.hessian[:] = np.eye(n) * 1.1e-3
    problem.gradient[:] = np.where(np.arange(n) % 2, 1.0, -1.0)
    problem.bound_lower[:], problem.bound_upper[:] = -0.5, 0.5
    problem.bound_lower[10] = problem.bound_upper[10] = 0.0  # a joint held: both sides 0
    problem.equality_active = False
    expected = np.where(np.arange(n) % 2, -0.5, 0.5)
    expected[10] = 0.0
    np.testing.assert_array_equal(solve_qp(problem, GI, exact_limits=False), expected)
    # the equality holds joint 3 at its bound, twice over (a duplicated row)
    problem.equality_matrix[:] = 0.0
    problem.equality_matrix[0:2, 3] = 1.0
    problem.equality_matrix[2:, 4:8] = np.eye(4)
    problem.lower[n:] = problem.upper[n:] = [-0.5, -0.5, 0.5, 0.0, 0.1, -0.2]
    problem.equality_active = True
    expected[3:8] = [-0.5, 0.5, 0.0, 0.1, -0.2]
    x = solve_qp(problem, GI, exact_limits=False)
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)  # from -g/H ~ 900 rad/s
    np.testing.assert_allclose(x, solve_qp(problem, "daqp", exact_limits=False), rtol=0, atol=1e-12)
    # an equality past the bound: infeasible, the box named as DAQP names it
    problem.lower[n] = problem.upper[n] = problem.lower[n + 1] = problem.upper[n + 1] = 0.7
    with pytest.raises(InfeasibleQPError) as error:
        solve_qp(problem, GI)
    assert error.value.constraints == ("closed_chain", "joint_position_limits/joint_velocity_limits")
    # duplicated but inconsistent equality rows: infeasible
    problem.lower[n] = problem.upper[n] = 0.2
    with pytest.raises(InfeasibleQPError):
        solve_qp(problem, GI)


def kkt_certificate(problem, x, active_tol=1e-9):
    """Optimality of ``x`` without another solver: multipliers of the constraints active
    at x, >= 0 on the inequalities (bounded least squares on H x + c = N u, the active set
    may be degenerate); returns the relative stationarity residual (0 at an optimum)."""
    n, m_lin = problem.n, problem.n_linear
    normals, inequality = [], []
    for i in range(n):
        for bound, sign in ((problem.bound_lower[i], 1.0), (problem.bound_upper[i], -1.0)):
            if np.isfinite(bound) and abs(x[i] - bound) <= active_tol:
                normals.append(sign * np.eye(n)[i])
                inequality.append(True)
    value = problem.linear_matrix @ x
    for k in range(m_lin):
        for bound, sign in ((problem.linear_lower[k], 1.0), (problem.linear_upper[k], -1.0)):
            if np.isfinite(bound) and abs(value[k] - bound) <= active_tol:
                normals.append(sign * problem.linear_matrix[k])
                inequality.append(True)
    if problem.equality_active:
        normals += list(problem.equality_matrix)
        inequality += [False] * problem.n_equality
    gradient = problem.hessian @ x + problem.gradient
    N = np.array(normals).T.reshape(n, -1)
    lower = np.where(inequality, 0.0, -np.inf)
    u = lsq_linear(N, gradient, bounds=(lower, np.inf), tol=1e-15, lsmr_tol=1e-15).x
    return np.linalg.norm(N @ u - gradient) / max(1.0, np.linalg.norm(gradient), np.linalg.norm(problem.gradient))


@pytest.mark.parametrize("condition", [1e3, 1e10])
def test_outside_the_tuned_range_64_joints_and_a_badly_conditioned_hessian(condition):
    """n = 64 (the kernels' MAX_N), 100 rows, 64 constraints active, H of condition 1e3
    and 1e10: feasible to 1e-13 and optimal by its own KKT certificate (multipliers >= 0,
    stationarity); the same solution as DAQP to 5e-9 at condition 1e3 (DAQP's own
    constraint residual reaches 2e-9 on the "box" kind, where the unconstrained minimum is
    ~3e3 rad/s out; at 1e10 it reaches 1e-5, or DAQP stops with exit flag -6)."""
    rng = np.random.default_rng(64)
    worst, solved = 0.0, 0
    for trial in range(20):
        kind = KINDS[trial % len(KINDS)]
        problem = random_problem(rng, 64, 100, 6, kind, condition=condition)
        try:
            x = solve_qp(problem, GI, exact_limits=False)
        except InfeasibleQPError:
            assert kind == "infeasible", trial
            continue
        solved += 1
        assert primal_residual(problem, x) <= 1e-13, trial
        assert kkt_certificate(problem, x) <= 1e-9, trial
        if condition < 1e6:
            reference = solve_qp(problem, "daqp", exact_limits=False)
            worst = max(worst, float(np.abs(x - reference).max()))
    assert solved >= 15
    assert worst <= 5e-9, worst


def test_failures_are_typed_and_never_nan():
    problem = random_problem(np.random.default_rng(3), 17, 20, 6, "box")
    with pytest.raises(SolverFailedError, match="iteration limit"):
        solve_qp(problem, GI, settings={"max_iter": 2, "primal_tol": 1e-12})
    problem.gradient[4] = np.nan
    with pytest.raises(SolverFailedError, match="numerical"):
        solve_qp(problem, GI)
    problem.gradient[4] = 0.0
    problem.hessian[2, 2] = -1.0  # not positive definite
    with pytest.raises(SolverFailedError, match="numerical"):
        solve_qp(problem, GI)
    with pytest.raises(ValueError, match="unknown goldfarb_idnani settings"):
        solve_qp(problem, GI, settings={"eps_abs": 1e-9})
    with pytest.raises(UnknownSolverError, match="direct=True"):
        solve_qp(problem, GI, direct=False)


def test_kernel_takes_keywords_checks_shapes_and_allocates_nothing_per_solve():
    problem = random_problem(np.random.default_rng(4), 17, 10, 6)
    arrays = dict(hessian=problem.hessian, gradient=problem.gradient,
                  matrix=problem.constraint_matrix, lower=problem.lower, upper=problem.upper,
                  out=np.zeros(17))
    options = dict(n=17, rows=16, equalities=6, max_iter=100, primal_tol=1e-12, **arrays)
    DenseQP = kernels.resolve("c").DenseQP
    with pytest.raises(TypeError, match="keyword arguments only"):
        DenseQP(17)
    with pytest.raises(ValueError, match="matrix: expected shape"):
        DenseQP(**{**options, "rows": 15})
    with pytest.raises(ValueError, match="out: expected a writable"):
        DenseQP(**{**options, "out": np.frombuffer(bytes(17 * 8))})  # read-only
    with pytest.raises(ValueError, match="equalities"):
        DenseQP(**{**options, "equalities": 17})
    with pytest.raises(ValueError, match="n: expected 1 to 64"):
        DenseQP(**{**options, "n": 65})
    solver = DenseQP(**options)
    assert solver.solve(True) == 1
    blocks = sys.getallocatedblocks()
    for _ in range(1000):
        solver.solve(True)
    assert sys.getallocatedblocks() - blocks < 10
    # another DenseQP (the problem's own), which starts without the first one's history
    np.testing.assert_allclose(arrays["out"], solve_qp(problem, GI, exact_limits=False),
                               rtol=0, atol=1e-14)


def test_default_solver_follows_the_kernels_and_direct(monkeypatch):
    monkeypatch.delenv(kernels.ENVIRONMENT_VARIABLE, raising=False)
    assert GI in SOLVERS and GI in DIRECT_SOLVERS
    assert ControllerConfig().solver == GI
    assert ControllerConfig(kernels="python").solver == "daqp"
    assert ControllerConfig(direct=False).solver == "daqp"
    assert ControllerConfig(solver="daqp").solver == "daqp"
    assert ControllerConfig(backend="placo").solver is None
    monkeypatch.setenv(kernels.ENVIRONMENT_VARIABLE, "python")
    assert default_solver() == "daqp" and ControllerConfig().solver == "daqp"
    with pytest.raises(UnknownSolverError, match="direct=True"):
        check_solver(GI, direct=False)


DT = 1e-3


def active_groups(problem, x, tol=1e-9):
    """The names of the constraint groups (the box, each group of linear rows) with a row
    on a bound at x."""
    names = set()
    if np.any(np.abs(x - problem.bound_lower) <= tol) or np.any(np.abs(x - problem.bound_upper) <= tol):
        names.add("bounds")
    value = problem.linear_matrix @ x
    for name, rows in problem.linear_groups:
        if (np.any(np.abs(value[rows] - problem.linear_lower[rows]) <= tol)
                or np.any(np.abs(value[rows] - problem.linear_upper[rows]) <= tol)):
            names.add(name)
    return names


def lockstep(grasp, q0, configs, ticks, obstacle=False, lock_torso=False, carry=True):
    """Controllers of ``configs`` fed the same measured state (the first one's commands),
    carrying the parcel 12 cm sideways and 4 cm up (else holding the grasp's hand targets;
    with an obstacle sphere 8 cm beside the
    right hand, on the parcel's path, when ``obstacle``); returns the largest difference
    of the commanded velocities and positions to the first one's over the ticks, and how
    many ticks each constraint group was active in the first one's QP."""
    skills = [(MinimumJerkObjectTrajectory(PARCEL_CENTER, PARCEL_CENTER + [0.0, 0.12, 0.04],
                                           ticks * DT), 1.0)] if carry else []
    controllers = [DualArmController(grasp=grasp, skills=skills,
                                     config=ControllerConfig(dt=DT, lock_torso=lock_torso, **c))
                   for c in configs]
    backend = controllers[0].backend
    assert backend.solver == GI and all(c.backend.solver == "daqp" for c in controllers[1:])
    sensors = {}
    if obstacle:
        _, TR = backend.hand_poses(q0)
        sensors = {"obstacles": np.array([np.r_[TR.translation + [0.0, 0.08, 0.04], 0.03]])}
    q, dq = q0.copy(), np.zeros(17)
    worst, active = 0.0, dict.fromkeys(["bounds"] + [g for g, _ in backend.problem.linear_groups], 0)
    for k in range(ticks):
        commands = [c.step(q, dq, sensors, k * DT)[0] for c in controllers]
        for name in active_groups(backend.problem, backend.problem.__dict__["_dense_qp"][2]):
            active[name] += 1
        for other in commands[1:]:
            worst = max(worst, float(np.abs(other.velocity - commands[0].velocity).max()),
                        float(np.abs(other.position - commands[0].position).max()))
        q, dq = commands[0].position, commands[0].velocity
    return worst, active


@pytest.mark.parametrize("closed_chain", ["hard", "soft"])
def test_controller_gives_the_daqp_commands_carrying_the_parcel_past_an_obstacle(
        grasp, grasp_configuration, closed_chain):
    """300 kinematic ticks (1 ms) past an obstacle: the default solver's commands equal
    DAQP's to 1e-9 (rad/s, rad), with the box, the iCub's rows and the obstacle rows
    active on many ticks."""
    worst, active = lockstep(grasp, grasp_configuration,
                             [dict(closed_chain=closed_chain),
                              dict(closed_chain=closed_chain, solver="daqp")], 300, obstacle=True)
    assert worst <= 1e-9, worst
    assert min(active["bounds"], active["linear_joint_constraints"],
               active["obstacle_clearance"]) >= 50, active


def test_controller_gives_the_daqp_commands_torso_locked_with_self_collision_rows(
        grasp, grasp_configuration_torso_locked):
    worst, active = lockstep(grasp, grasp_configuration_torso_locked,
                             [dict(self_collision=True), dict(self_collision=True, solver="daqp")],
                             200, lock_torso=True)
    assert worst <= 1e-9, worst
    assert active["linear_joint_constraints"] >= 50, active


def test_controller_gives_the_daqp_commands_when_the_forearms_cross():
    """The crossing motion (each hand's target on the other side of the body, closed chain
    off) from the nominal posture: the self-collision rows hold the forearms and palms at
    their safety distance, over 1500 ticks the commands equal DAQP's to 1e-9."""
    hands = []
    for y in (0.12, -0.12):
        T = np.eye(4)
        T[:3, :3] = PALMS_FACING_ROTATION
        T[:3, 3] = (0.0, y, 0.0)
        hands.append(T)
    crossing = Grasp(np.array([-0.25, 0.0, 0.08]), np.eye(3), hands[0], hands[1])
    options = dict(closed_chain="off", hand_gain=5.0, self_collision=True)
    worst, active = lockstep(crossing, icub.nominal_configuration(),
                             [options, dict(options, solver="daqp")], 1500, carry=False)
    assert worst <= 1e-9, worst
    assert active["self_collision"] >= 500, active


def test_kernels_off_runs_daqp(grasp, grasp_configuration, monkeypatch):
    monkeypatch.setenv(kernels.ENVIRONMENT_VARIABLE, "python")
    controller = DualArmController(grasp=grasp, config=ControllerConfig(dt=DT))
    assert controller.backend.solver == "daqp" and controller.backend.kernels is None
    command, _ = controller.step(grasp_configuration, np.zeros(17), {}, 0.0)
    assert np.all(np.isfinite(command.velocity))
