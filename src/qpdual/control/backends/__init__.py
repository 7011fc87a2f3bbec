"""Backends solving the same per-tick problem: (a) Pinocchio + QP solver, (b) PlaCo."""
