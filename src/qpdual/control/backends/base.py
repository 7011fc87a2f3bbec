"""What :class:`~qpdual.control.controller.DualArmController` needs from a backend.

A backend solves the per-tick IK problem: given the measured joints and the hand
references of eq:merge, the joint velocities. Both bundled backends,
:class:`~qpdual.control.backends.pinocchio_qp.PinocchioQPBackend` (Pinocchio + a QP
solver) and :class:`~qpdual.control.backends.placo_backend.PlacoBackend` (PlaCo), declare
every member below; the controller reads them as plain attributes, never by probing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from qpdual.control.config import ControllerConfig, HandReferences
    from qpdual.control.constraints import ObstacleClearance, SelfCollisionAvoidance
    from qpdual.robot.description import RobotDescription


@runtime_checkable
class Backend(Protocol):
    """The IK step of one tick, as the controller drives it."""

    # Read-only members (properties here: a backend may declare a narrower type, e.g.
    # ``clearance = None`` or ``safety_rows: np.ndarray``).
    @property
    def name(self) -> str:
        """The ``config.backend`` value that selects this backend (``"pinocchio"``,
        ``"placo"``)."""
        ...

    @property
    def description(self) -> RobotDescription:
        """The robot description the backend was built from."""
        ...

    @property
    def config(self) -> ControllerConfig:
        ...

    @property
    def kernels(self) -> Any:
        """The compiled kernels (:mod:`qpdual.kernels`) this backend uses, or ``None``."""
        ...

    @property
    def full_bounds(self) -> np.ndarray | None:
        """This tick's bounds (2, n + m) over all n joints, then the :attr:`safety_rows`
        (the controller's safety filter reuses them), or ``None``: the controller computes
        its own."""
        ...

    @property
    def safety_rows(self) -> np.ndarray | None:
        """The linear rows (m, n) bounded by ``full_bounds[:, n:]`` (the robot's joint
        rows, then obstacle and self-collision rows), or ``None``."""
        ...

    @property
    def clearance(self) -> ObstacleClearance | None:
        """The obstacle clearance rows (``sensors["obstacles"]``), or ``None``: none kept."""
        ...

    @property
    def self_collision(self) -> SelfCollisionAvoidance | None:
        """The self-collision rows, or ``None``: none kept."""
        ...

    def solve(self, q: np.ndarray, references: HandReferences,
              closed_chain_mode: str | None = None,
              obstacles: np.ndarray | None = None) -> np.ndarray:
        """Joint velocities (n,) rad/s at ``q`` (n,) rad tracking ``references``;
        ``closed_chain_mode`` ``"hard"``/``"soft"``/``"off"`` (default: the config's),
        ``obstacles`` (m, 4) or (m, 7) sphere rows. Raises
        :class:`~qpdual.control.qp.QPError` (infeasible or solver failure)."""
        ...

    def tracking_errors(self) -> tuple[float, ...]:
        """Norms of the last :meth:`solve`'s errors at its input ``q``: left (m, rad),
        right (m, rad), relative (m, rad)."""
        ...
