"""Roll-out control: merged skills (eq:merge) executed by one QP per tick.

Public API (see :mod:`qpdual.control.controller`):

- :class:`DualArmController` ``(grasp=..., skills=[(skill, weight), ...], config=...)``
  with ``step(q, dq, sensors, t) -> (Command, ControlStatus)``;
- :class:`Grasp` (``Grasp.palms_facing(center, width)``), :class:`ControllerConfig`;
- skill protocol and sources: :mod:`qpdual.dual_arm.skill_sources`.

The IK-step layer below the controller (one QP per call, for benchmarks or another
controller making its own :class:`HandReferences`): :class:`PinocchioQPBackend` and
:class:`PlacoBackend` (imported on first use: PlaCo is loaded only then),
``backend.solve(q, references) -> dq``.

Layout: ``tasks`` (FrameTask, RelativeFrameTask, PostureTask, Damping), ``constraints``
(limits through the integration, velocity limits, iCub linear rows, closed chain), ``qp``
(the one function composing the QP, solver dispatch), ``backends`` (Pinocchio + QP
solver; PlaCo). No simulator is imported here.
"""

from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
from qpdual.control.config import ControllerConfig, HandReferences
from qpdual.control.controller import (
    Command,
    ControlStatus,
    DualArmController,
    Grasp,
    StatusCode,
)
from qpdual.control.qp import (
    SOLVER_SETTINGS,
    SOLVERS,
    InfeasibleQPError,
    QPError,
    QPProblem,
    SolverFailedError,
    UnknownSolverError,
)
from qpdual.dual_arm.skill_sources import (
    AbsoluteSkill,
    GraspMaintenance,
    MinimumJerkObjectTrajectory,
    ObjectMotion,
    RelativeSkill,
)

__all__ = [
    "AbsoluteSkill",
    "Command",
    "ControlStatus",
    "ControllerConfig",
    "DualArmController",
    "Grasp",
    "GraspMaintenance",
    "HandReferences",
    "InfeasibleQPError",
    "MinimumJerkObjectTrajectory",
    "ObjectMotion",
    "PinocchioQPBackend",
    "PlacoBackend",
    "QPError",
    "QPProblem",
    "RelativeSkill",
    "SOLVERS",
    "SOLVER_SETTINGS",
    "SolverFailedError",
    "StatusCode",
    "UnknownSolverError",
]


def __getattr__(name: str):
    """:class:`PlacoBackend` on first use (importing it does not import PlaCo, but keeps
    ``import qpdual.control`` to the Pinocchio backend's modules)."""
    if name == "PlacoBackend":
        from qpdual.control.backends.placo_backend import PlacoBackend

        return PlacoBackend
    raise AttributeError(f"module 'qpdual.control' has no attribute {name!r}")
