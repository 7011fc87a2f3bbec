"""Every solver of backend (a) returns the same joint velocities on random feasible QPs."""

import numpy as np
import pinocchio as pin
import pytest

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.qp import (
    ROW_TOLERANCE,
    SOLVERS,
    InfeasibleQPError,
    UnknownSolverError,
    build_qp,
    check_solver,
    solve_qp,
)
from qpdual.robot import icub

N_PROBLEMS = 500


def random_feasible_problems(backend, grasp_configuration, seed):
    """Random postures around the grasp (some on or 2e-7 rad past a joint limit), random
    hand references and twists; kept when the hard-closed-chain QP is feasible."""
    rng = np.random.default_rng(seed)
    lower, upper = icub.joint_limits()
    produced = 0
    while produced < N_PROBLEMS:
        q = grasp_configuration + rng.normal(scale=0.15, size=17)
        if rng.uniform() < 0.3:  # put some joints on, or slightly past, a limit
            joints = rng.choice(17, size=3, replace=False)
            past = rng.choice([0.0, 2e-7, -2e-7], size=3)
            at_upper = rng.uniform(size=3) < 0.5
            q[joints] = np.where(at_upper, upper[joints] + past, lower[joints] - past)
        q = np.clip(q, lower - 3e-7, upper + 3e-7)
        (pL, RL), (pR, RR) = [(T.translation, T.rotation) for T in backend.hand_poses(q)]
        refs = HandReferences(
            left_position=pL + rng.normal(scale=0.01, size=3),
            left_rotation=RL @ pin.exp3(rng.normal(scale=0.05, size=3)),
            left_velocity=rng.normal(scale=0.05, size=6),
            right_position=pR + rng.normal(scale=0.01, size=3),
            right_rotation=RR @ pin.exp3(rng.normal(scale=0.05, size=3)),
            right_velocity=rng.normal(scale=0.05, size=6))
        refs.update_relative()
        try:
            backend.solve(q, refs)
        except InfeasibleQPError:
            continue
        produced += 1
        yield q, refs


@pytest.mark.parametrize("lock_torso", [False, True], ids=["17dof", "14dof"])
def test_all_solvers_agree_to_1e6_on_500_random_feasible_problems(grasp_configuration, lock_torso):
    backend = PinocchioQPBackend(ControllerConfig(lock_torso=lock_torso),
                                 grasp_axis=np.array([0.0, 0.0, -1.0]))
    lower, upper = icub.joint_limits()
    worst = {solver: 0.0 for solver in SOLVERS}
    seed = 20 + int(lock_torso)
    for q, refs in random_feasible_problems(backend, grasp_configuration, seed):
        reference = solve_qp(backend.problem, "daqp", direct=True)
        for solver in SOLVERS:
            # goldfarb_idnani (the compiled kernels' solver) has no qpsolvers path
            dq = solve_qp(backend.problem, solver, direct=solver == "goldfarb_idnani")
            worst[solver] = max(worst[solver], float(np.abs(dq - reference).max()))
            # Limits hold exactly whatever the solver returned.
            q_next = np.clip(q, lower, upper)[backend.active] + backend.config.dt * dq
            assert np.all(q_next >= lower[backend.active] - 1e-15)
            assert np.all(q_next <= upper[backend.active] + 1e-15)
            assert np.all(np.abs(dq) <= icub.VELOCITY_LIMIT)
            rows = backend.problem.linear_matrix @ dq  # iCub rows, then obstacle rows
            assert np.all(rows >= backend.problem.linear_lower - ROW_TOLERANCE)
            assert np.all(rows <= backend.problem.linear_upper + ROW_TOLERANCE)
    assert max(worst.values()) <= 1e-6, worst


def test_unknown_solver_name_is_rejected_with_the_valid_names():
    with pytest.raises(UnknownSolverError, match="solver: expected one of"):
        check_solver("cvxopt-typo")
    with pytest.raises(UnknownSolverError, match="solver"):
        PinocchioQPBackend(ControllerConfig(solver="nope"), grasp_axis=np.array([0, 0, 1.0]))
