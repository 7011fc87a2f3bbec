"""qpdual: learned primitive skills for dual-arm manipulation, executed by a QP controller.

Stages (one subpackage each):

- :mod:`qpdual.skills`     learning: DMPs, obstacle avoidance, grasp maintenance, library
- :mod:`qpdual.dual_arm`   the grasp matrix and the merge of skills (``eq:merge``)
- :mod:`qpdual.control`    QP tasks, constraints, backends and the embeddable controller
- :mod:`qpdual.sim`        MuJoCo scene and closed loop (the only MuJoCo importer)
- :mod:`qpdual.evaluation` metrics, similarity to the demonstrations, reports

The embedding API, importable from here (``from qpdual import DualArmController, ...``;
each name is loaded on first use, so ``import qpdual`` stays cheap):

- the robot: :func:`load_robot` (a bundled name or a ``robot.yaml``) ->
  :class:`RobotDescription`;
- the skills: :func:`ensure_library` (learn the bundled skills missing from a folder) ->
  :class:`SkillLibrary`; :class:`DMPObjectSkill` (absolute: the object's motion),
  :class:`GraspMaintenance` with :func:`force_closing_speed` (relative: the squeeze);
- the controller: :class:`DualArmController` on a :class:`Grasp` (:func:`grasp_for`: the
  palms-facing grasp of a parcel) with a :class:`ControllerConfig`; ``step`` returns a
  :class:`Command` and a :class:`ControlStatus` (:class:`StatusCode`);
  :func:`converge_to` brings the hands to a grasp kinematically;
- the sensors mapping of ``step``: ``sensors[FORCE_KEY]`` (``"grasp_force"``) the mean palm
  normal force (N; absent or NaN when not sensed), ``sensors[OBSTACLES_KEY]``
  (``"obstacles"``) an (m, 4) array of spheres ``[x, y, z, radius]`` (m, root frame);
- the IK step alone (one QP per call, :class:`HandReferences` in):
  :class:`PinocchioQPBackend`, :class:`PlacoBackend`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> the module that defines it (imported on first use).
_EXPORTS: dict[str, str] = {
    "Command": "qpdual.control.controller",
    "ControlStatus": "qpdual.control.controller",
    "ControllerConfig": "qpdual.control.config",
    "DMPObjectSkill": "qpdual.dual_arm.rollout",
    "DualArmController": "qpdual.control.controller",
    "FORCE_KEY": "qpdual.dual_arm.rollout",
    "Grasp": "qpdual.dual_arm.grasp",
    "GraspMaintenance": "qpdual.dual_arm.skill_sources",
    "HandReferences": "qpdual.control.config",
    "OBSTACLES_KEY": "qpdual.control.controller",
    "PinocchioQPBackend": "qpdual.control.backends.pinocchio_qp",
    "PlacoBackend": "qpdual.control.backends.placo_backend",
    "RobotDescription": "qpdual.robot.description",
    "SkillLibrary": "qpdual.skills.library",
    "StatusCode": "qpdual.control.controller",
    "converge_to": "qpdual.control.reachability",
    "ensure_library": "qpdual.skills.bundled",
    "force_closing_speed": "qpdual.dual_arm.rollout",
    "grasp_for": "qpdual.control.reachability",
    "load_robot": "qpdual.robot.description",
}

__all__ = [
    "__version__",
    "Command",
    "ControlStatus",
    "ControllerConfig",
    "DMPObjectSkill",
    "DualArmController",
    "FORCE_KEY",
    "Grasp",
    "GraspMaintenance",
    "HandReferences",
    "OBSTACLES_KEY",
    "PinocchioQPBackend",
    "PlacoBackend",
    "RobotDescription",
    "SkillLibrary",
    "StatusCode",
    "converge_to",
    "ensure_library",
    "force_closing_speed",
    "grasp_for",
    "load_robot",
]  # the keys of _EXPORTS (tests/test_readme.py checks it)

if TYPE_CHECKING:
    from qpdual.control.backends.pinocchio_qp import PinocchioQPBackend
    from qpdual.control.backends.placo_backend import PlacoBackend
    from qpdual.control.config import ControllerConfig, HandReferences
    from qpdual.control.controller import (
        OBSTACLES_KEY,
        Command,
        ControlStatus,
        DualArmController,
        StatusCode,
    )
    from qpdual.control.reachability import converge_to, grasp_for
    from qpdual.dual_arm.grasp import Grasp
    from qpdual.dual_arm.rollout import FORCE_KEY, DMPObjectSkill, force_closing_speed
    from qpdual.dual_arm.skill_sources import GraspMaintenance
    from qpdual.robot.description import RobotDescription, load_robot
    from qpdual.skills.bundled import ensure_library
    from qpdual.skills.library import SkillLibrary


def __getattr__(name: str) -> Any:
    """The public names of :data:`__all__`, imported from their modules on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'qpdual' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
