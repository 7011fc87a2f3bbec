"""Roll-out control: merged skills (eq:merge) executed by one QP per tick.

Public API (see :mod:`qpdual.control.controller`):

- :class:`DualArmController` ``(grasp=..., skills=[(skill, weight), ...], config=...)``
  with ``step(q, dq, sensors, t) -> (Command, ControlStatus)``;
- :class:`Grasp` (``Grasp.palms_facing(center, width)``), :class:`ControllerConfig`;
- skill protocol and sources: :mod:`qpdual.control.skill_sources`.

Layout: ``tasks`` (FrameTask, RelativeFrameTask, PostureTask, Damping), ``constraints``
(limits through the integration, velocity limits, iCub linear rows, closed chain), ``qp``
(the one function composing the QP, solver dispatch), ``backends`` (Pinocchio + QP
solver; PlaCo). No simulator is imported here.
"""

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
    SolverFailedError,
    UnknownSolverError,
)
from qpdual.control.skill_sources import (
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
    "QPError",
    "RelativeSkill",
    "SOLVERS",
    "SOLVER_SETTINGS",
    "SolverFailedError",
    "StatusCode",
    "UnknownSolverError",
]
