"""Backends solving the same per-tick problem: (a) Pinocchio + QP solver, (b) PlaCo.

Both satisfy :class:`~qpdual.control.backends.base.Backend`, the protocol the controller
drives."""

from qpdual.control.backends.base import Backend

__all__ = ["Backend"]
