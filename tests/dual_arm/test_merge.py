"""eq:merge on one grasp (qpdual.dual_arm.merge.GraspMerge) against its definition: the
grasp matrix, the rigid grasp and the closed chain's projection."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from qpdual.dual_arm.grasp import Grasp
from qpdual.dual_arm.grasp_matrix import dual_grasp_matrix
from qpdual.dual_arm.merge import (
    GRASP_DATA_SIZE,
    GraspMerge,
    integrate_grasp_offsets,
    merge_relative_velocities,
    project_on_grasp_axis,
)


def hand_targets() -> SimpleNamespace:
    return SimpleNamespace(**{f"{side}_{name}": np.zeros(shape) for side in ("left", "right")
                              for name, shape in (("position", 3), ("rotation", (3, 3)),
                                                  ("velocity", 6))})


@pytest.fixture
def grasp() -> Grasp:
    return Grasp.palms_facing(np.array([-0.28, 0.0, 0.08]), width=0.24)


def grasp_merge(grasp: Grasp, closed_chain: bool) -> GraspMerge:
    axis = grasp.left_in_object[:3, :3] @ grasp.axis_in_left_hand()
    return GraspMerge(grasp.left_in_object, grasp.right_in_object, axis,
                      closed_chain=closed_chain)


def test_hand_references_are_the_grasp_matrix_transpose_and_the_rigid_grasp(grasp):
    """Open chain, first tick: x_dot = G^T x_dot_o + x_dot_C with G on R_o r_i, and the hand
    poses p_o + R_o r_i, R_o oR_i (the grasp carried by the object)."""
    rng = np.random.default_rng(3)
    merge = grasp_merge(grasp, closed_chain=False)
    position, rotation = rng.normal(0.0, 0.3, 3), pin.exp3(rng.normal(0.0, 1.0, 3))
    object_twist, relative_twist = rng.normal(0.0, 0.2, 6), rng.normal(0.0, 0.05, 12)
    out = hand_targets()
    merge.hand_references(position, rotation, object_twist, relative_twist, 0.0, out)
    offsets = [rotation @ grasp.left_in_object[:3, 3], rotation @ grasp.right_in_object[:3, 3]]
    expected = dual_grasp_matrix(*offsets).T @ object_twist + relative_twist
    np.testing.assert_allclose(np.concatenate([out.left_velocity, out.right_velocity]),
                               expected, rtol=0, atol=1e-15)
    for side, pose, offset in (("left", grasp.left_in_object, offsets[0]),
                               ("right", grasp.right_in_object, offsets[1])):
        np.testing.assert_allclose(getattr(out, f"{side}_position"), position + offset,
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(getattr(out, f"{side}_rotation"), rotation @ pose[:3, :3],
                                   rtol=0, atol=1e-15)
    assert merge.data.shape == (GRASP_DATA_SIZE,)
    np.testing.assert_array_equal(merge.offsets[0], grasp.left_in_object[:3, 3])  # first tick


def test_closed_chain_keeps_only_the_motion_along_the_grasp_axis(grasp):
    rng = np.random.default_rng(4)
    axis = pin.exp3(rng.normal(size=3)) @ np.array([0.0, 1.0, 0.0])
    relative = rng.normal(size=12)
    projected = project_on_grasp_axis(relative, axis)
    for hand in range(2):
        linear = relative[6 * hand:6 * hand + 3]
        np.testing.assert_allclose(projected[6 * hand:6 * hand + 3], axis * (axis @ linear),
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(projected[6 * hand + 3:6 * hand + 6], 0.0)
    np.testing.assert_allclose(project_on_grasp_axis(projected, axis), projected, atol=1e-15)


def test_relative_motion_moves_the_contacts_on_the_object_along_the_grasp_axis(grasp):
    """Over 500 ticks of a rotating object squeezed by two weighted relative skills: with the
    closed chain, each offset r_i moves only along the object-frame grasp axis a_o, and a
    hand moves by dt v_{C_i} (root axes) on a tick where the object stands still."""
    rng = np.random.default_rng(5)
    merge = grasp_merge(grasp, closed_chain=True)
    start = merge.offsets.copy()
    out = hand_targets()
    position, rotation = grasp.object_position.copy(), grasp.object_rotation.copy()
    dt = 1e-3
    for k in range(500):
        rotation = pin.exp3(np.array([0.0, 0.3, 1.0]) * dt) @ rotation
        skills = [rng.normal(0.0, 0.05, 12), rng.normal(0.0, 0.05, 12)]
        relative = merge_relative_velocities(skills, [0.7, 0.4])
        merge.hand_references(position, rotation, np.zeros(6), relative, 0.0 if k == 0 else dt,
                              out)
    moved = merge.offsets - start
    assert np.abs(moved).max() > 1e-4  # the relative skills did move the contacts
    for hand in range(2):
        np.testing.assert_allclose(np.cross(moved[hand], merge.axis), 0.0, atol=1e-15)
    # one more tick with the object still: the hands move by dt * (projected) v_C, root axes
    before = out.left_position.copy(), out.right_position.copy()
    relative = rng.normal(0.0, 0.05, 12)
    merge.hand_references(position, rotation, np.zeros(6), relative, dt, out)
    projected = project_on_grasp_axis(relative, merge.grasp_axis(rotation))
    np.testing.assert_allclose(out.left_position - before[0], dt * projected[:3], atol=1e-15)
    np.testing.assert_allclose(out.right_position - before[1], dt * projected[6:9], atol=1e-15)
    np.testing.assert_allclose(out.left_velocity, projected[:6], atol=1e-15)  # no object twist
    merge.reset()
    np.testing.assert_array_equal(merge.offsets, start)


def test_integrated_offsets_are_in_the_object_frame():
    """r_i += dt R_o^T v_{C_i}: a root-axes velocity along the object's x axis moves r along
    the object frame's x axis."""
    rotation = pin.exp3(np.array([0.0, 0.0, np.pi / 2]))  # object x axis = root y axis
    offsets = np.zeros((2, 3))
    relative = np.zeros(12)
    relative[1] = 1.0  # left hand moves along root y
    relative[6] = 1.0  # right hand along root x (object -y)
    integrate_grasp_offsets(offsets, relative, rotation, 0.5)
    np.testing.assert_allclose(offsets, [[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]], atol=1e-15)


def test_the_grasp_layout_is_the_one_the_c_kernel_exports():
    """GraspMerge's buffer is read and updated in place by the C kernel ``references``: the
    Python layout must be the one the C file exports (``_kernels.LAYOUTS["grasp"]``)."""
    import pytest

    from qpdual import kernels
    from qpdual.dual_arm.merge import GRASP_DATA_FIELDS, GRASP_DATA_SIZE

    if not kernels.AVAILABLE:
        pytest.skip(kernels.UNAVAILABLE_REASON)
    exported = kernels.resolve("c").LAYOUTS["grasp"]
    flat = {}
    for name, (start, shape) in GRASP_DATA_FIELDS.items():
        if name == "axis":
            flat["axis"] = (start, 3)
            continue
        per_hand = 1
        for size in shape[1:]:
            per_hand *= size
        singular = name[:-1]  # offsets -> offset, rotations -> rotation
        flat[f"left_{singular}"] = (start, per_hand)
        flat[f"right_{singular}"] = (start + per_hand, per_hand)
    assert {k: v for k, v in exported.items() if k != "unused"} == flat
    unused_start, unused_size = exported["unused"]
    assert unused_start + unused_size == GRASP_DATA_SIZE
