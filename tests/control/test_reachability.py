"""The reachability map tells a reachable grasp from one out of the iCub's reach."""

from __future__ import annotations

from qpdual.control.reachability import plot_map, reachability_map


def test_a_parcel_in_front_of_the_waist_is_reachable_and_one_far_to_the_side_is_not(tmp_path):
    m = reachability_map(0.24, -0.28, [0.0, 0.45], [0.0], ticks=250)
    assert m.reachable.tolist() == [[True, False]]
    assert m.position_error[0, 0] < 1e-3
    assert m.position_error[0, 1] > 0.05  # the right hand cannot get there at all
    assert plot_map(m, tmp_path / "map.png").stat().st_size > 10_000


def test_a_lift_reachable_with_the_torso_free_is_not_with_it_locked():
    free = reachability_map(0.24, -0.28, [0.0], [0.14], ticks=250)
    locked = reachability_map(0.24, -0.28, [0.0], [0.14], ticks=250, lock_torso=True)
    assert free.reachable[0, 0] and not locked.reachable[0, 0]
    assert locked.position_error[0, 0] > 0.01  # 2 cm short, measured
