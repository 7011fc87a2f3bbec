"""Dual-arm geometry: grasp matrices and the merge of primitive skills (eq:merge)."""

from qpdual.dual_arm.grasp_matrix import contact_velocity, dual_grasp_matrix, grasp_matrix, skew
from qpdual.dual_arm.merge import (
    GraspMerge,
    merge_hand_velocities,
    merge_object_velocities,
    merge_relative_velocities,
)

__all__ = [
    "GraspMerge",
    "contact_velocity",
    "dual_grasp_matrix",
    "grasp_matrix",
    "merge_hand_velocities",
    "merge_object_velocities",
    "merge_relative_velocities",
    "skew",
]
