import numpy as np
import pytest

from qpdual.dual_arm import (
    contact_velocity,
    dual_grasp_matrix,
    grasp_matrix,
    merge_hand_velocities,
    merge_object_velocities,
    skew,
)


def test_skew_matrix_performs_the_cross_product():
    rng = np.random.default_rng(0)
    r, x = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(r) @ x, np.cross(r, x), atol=1e-15)


def test_grasp_matrix_has_the_paper_block_structure():
    r = np.array([0.1, -0.2, 0.3])
    G = grasp_matrix(r)
    np.testing.assert_array_equal(G[:3, :3], np.eye(3))
    np.testing.assert_array_equal(G[:3, 3:], np.zeros((3, 3)))
    np.testing.assert_array_equal(G[3:, :3], skew(r))
    np.testing.assert_array_equal(G[3:, 3:], np.eye(3))


def test_grasp_matrix_transpose_gives_the_rigid_body_velocity_of_the_contact_point():
    rng = np.random.default_rng(1)
    for _ in range(20):
        r, twist = rng.normal(size=3), rng.normal(size=6)
        expected = np.r_[twist[:3] + np.cross(twist[3:], r), twist[3:]]
        np.testing.assert_allclose(grasp_matrix(r).T @ twist, expected, atol=1e-14)
        np.testing.assert_allclose(contact_velocity(twist, r), expected, atol=1e-14)


def test_global_grasp_map_concatenates_left_and_right_grasp_matrices():
    rL, rR = np.array([0.0, -0.12, 0.0]), np.array([0.0, 0.12, 0.0])
    G = dual_grasp_matrix(rL, rR)
    assert G.shape == (6, 12)
    np.testing.assert_array_equal(G[:, :6], grasp_matrix(rL))
    np.testing.assert_array_equal(G[:, 6:], grasp_matrix(rR))


def test_merge_implements_eq_merge_with_weighted_absolute_and_relative_skills():
    rng = np.random.default_rng(2)
    rL, rR = rng.normal(size=3), rng.normal(size=3)
    absolute = [rng.normal(size=6) for _ in range(3)]
    w_abs = rng.uniform(0, 1, size=3)
    relative = [rng.normal(size=12) for _ in range(2)]
    w_rel = rng.uniform(0, 1, size=2)
    expected = dual_grasp_matrix(rL, rR).T @ sum(w * v for w, v in zip(w_abs, absolute))
    expected = expected + sum(w * v for w, v in zip(w_rel, relative))
    merged = merge_hand_velocities(absolute, w_abs, relative, w_rel, rL, rR)
    np.testing.assert_allclose(merged, expected, atol=1e-13)
    np.testing.assert_allclose(merge_object_velocities(absolute, w_abs),
                               sum(w * v for w, v in zip(w_abs, absolute)), atol=1e-14)


def test_merge_of_a_pure_object_rotation_keeps_the_hands_distance():
    rL, rR = np.array([0.0, -0.12, 0.0]), np.array([0.0, 0.12, 0.0])
    twist = np.array([0.0, 0.0, 0.0, 0.3, -0.2, 0.5])
    merged = merge_hand_velocities([twist], [1.0], [], [], rL, rR)
    # d/dt |p_R - p_L|^2 = 2 (p_R - p_L) . (v_R - v_L) = 0 for a rigid motion
    assert abs((rR - rL) @ (merged[6:9] - merged[0:3])) < 1e-15


def test_merge_rejects_a_weight_count_that_does_not_match_the_skills():
    with pytest.raises(ValueError, match="weights"):
        merge_object_velocities([np.zeros(6)], [1.0, 2.0])
    with pytest.raises(ValueError, match="relative_weights"):
        merge_hand_velocities([], [], [np.zeros(12)], [], np.zeros(3), np.zeros(3))


def test_grasp_matrix_rejects_malformed_offsets_naming_the_argument():
    with pytest.raises(ValueError, match="contact_offset"):
        grasp_matrix([0.0, 1.0])
    with pytest.raises(ValueError, match="left_offset"):
        dual_grasp_matrix([np.nan, 0, 0], [0, 0, 0])


def test_merge_into_a_preallocated_buffer_gives_the_same_hand_velocities():
    rng = np.random.default_rng(3)
    rL, rR = rng.normal(size=3), rng.normal(size=3)
    twist = rng.normal(size=6)
    out = np.full(12, np.nan)
    merged = merge_hand_velocities([twist], [1.0], [], [], rL, rR, out=out)
    assert merged is out
    np.testing.assert_allclose(out, dual_grasp_matrix(rL, rR).T @ twist, atol=1e-14)
