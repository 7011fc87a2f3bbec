"""Demonstration files: format, loader, validation errors, preprocessing and the bundled files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpdual.skills import make_bundled_demos as bundled
from qpdual.skills.demonstrations import DemonstrationError, load_demonstration, save_demonstration
from qpdual.skills.demonstrator import (
    ICUB_DURATION,
    ICUB_LIFT,
    ICUB_LIFT_RISE,
    ICUB_PICK_GOAL,
    ICUB_PICK_START,
    LIFT,
    PICK_GOAL,
    PICK_START,
    SyntheticDemonstrator,
    reach_path,
)
from qpdual.skills.dmp import learn_dmp
from qpdual.skills.preprocessing import derivatives, lowpass, preprocess, project_to_principal_plane, remove_outliers

HEADER = '# format: "qpdual-demonstration"\n# version: 1\n'


def _write(tmp_path, text, name="demo.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_csv_and_npz_round_trip_with_units_and_metadata(tmp_path):
    demo = SyntheticDemonstrator(1).pick_and_raise()
    demo.obstacles = np.array([[0.3, 0.0, 0.1]])
    for name in ("d.csv", "d.npz"):
        save_demonstration(tmp_path / name, demo)
        back = load_demonstration(tmp_path / name)
        assert np.allclose(back.position, demo.position, atol=1e-6)
        assert np.allclose(back.orientation, demo.orientation, atol=1e-5)
        assert np.allclose(back.obstacles, demo.obstacles)
        assert back.metadata["synthetic"] is True


def test_millimetre_and_millisecond_units_are_converted_to_si(tmp_path):
    rows = "\n".join(f"{i * 10},{i},{2 * i}" for i in range(5))
    p = _write(tmp_path, HEADER + '# units: {"time": "ms", "position": "mm"}\n# obstacles: [[1, 2]]\nt,x,y\n' + rows)
    demo = load_demonstration(p)
    assert demo.t[-1] == pytest.approx(0.04) and demo.position[-1] == pytest.approx([0.004, 0.008])
    assert demo.obstacles == pytest.approx(np.array([[0.001, 0.002]]))


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ("t,x,y\n", "t"),  # empty
        ("t,x,y\n0,0,0\n1,nan,0\n2,0,0\n", "position"),
        ("t,x,y\n0,0,0\n1,inf,0\n2,0,0\n", "position"),
        ("t,x,y\n0,0,0\n1,1,0\n1,2,0\n", "t"),  # non-increasing time
        ("t,x,y\n0,0,0\n1,1\n", "row 2"),  # mismatched columns
        ("x,y\n0,0\n1,1\n", "t"),  # missing time
        ("t,a,b\n0,0,0\n1,1,1\n", "position"),  # missing position
        ("t,x,y,qw,qx\n0,0,0,1,0\n1,1,1,1,0\n", "orientation"),  # partial quaternion
        ("t,x,y\n0,0,zero\n1,1,1\n", "y"),
    ],
)
def test_bad_csv_files_raise_errors_naming_file_field_and_expectation(tmp_path, body, field):
    p = _write(tmp_path, HEADER + body)
    with pytest.raises(DemonstrationError) as info:
        load_demonstration(p)
    assert info.value.field == field
    assert str(p) in str(info.value) and "expected" in str(info.value)


def test_npz_with_pickled_objects_is_refused(tmp_path):
    p = tmp_path / "evil.npz"
    np.savez(p, t=np.arange(3.0), position=np.array([{"a": 1}] * 3, dtype=object))
    with pytest.raises(DemonstrationError, match="pickle"):
        load_demonstration(p)


def test_bad_units_are_named(tmp_path):
    p = _write(tmp_path, HEADER + '# units: {"position": "furlong"}\nt,x,y\n0,0,0\n1,1,1\n')
    with pytest.raises(DemonstrationError) as info:
        load_demonstration(p)
    assert info.value.field == "units.position"


def test_outliers_and_noise_are_removed_close_to_the_true_path():
    demo = SyntheticDemonstrator(4).reach(noise_std=0.002, outlier_rate=0.02)
    clean = reach_path(demo.t, PICK_START, PICK_GOAL, 2.0, LIFT)
    raw_err = np.max(np.linalg.norm(demo.position - clean, axis=1))
    cleaned, mask = remove_outliers(demo.position)
    assert raw_err > 0.02 and mask.sum() >= 3
    smooth = lowpass(demo.t, cleaned, 5.0)
    rms = np.sqrt(np.mean(np.sum((smooth - clean) ** 2, axis=1)))
    assert rms < 1.5e-3  # 2 mm per axis (3.5 mm norm) of raw noise


def test_derivatives_cope_with_uneven_sampling():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.005, 0.015, 300))
    y = np.sin(2 * t)[:, None]
    yd, ydd = derivatives(t, y, half_window=4)
    assert np.max(np.abs(yd[5:-5, 0] - 2 * np.cos(2 * t[5:-5]))) < 1e-4
    assert np.max(np.abs(ydd[5:-5, 0] + 4 * np.sin(2 * t[5:-5]))) < 1e-2


def test_planar_projection_recovers_the_plane_of_a_planar_motion():
    demo = SyntheticDemonstrator(4).reach(noise_std=0.0005)
    coords, proj = project_to_principal_plane(demo.position)
    assert coords.shape[1] == 2 and proj.explained.sum() > 0.999
    assert np.max(np.abs(proj.lift(coords) - demo.position)) < 3e-3
    assert abs(proj.basis[0] @ [1.0, 0.0, 0.0]) < 0.05 and abs(proj.basis[1] @ [1.0, 0.0, 0.0]) < 0.05  # x is normal


def test_bundled_demonstrations_are_reproducible_from_their_seed(tmp_path):
    bundled.make_bundled_demos(tmp_path)
    for name in bundled.FILES:
        shipped, fresh = load_demonstration(bundled.bundled_demonstration(name)), load_demonstration(tmp_path / name)
        # to the last bit of a double: another numpy/LAPACK build differs by ~1e-16 (seen
        # on the .npz files, which keep full precision; the CSVs round and stay byte-exact)
        assert np.array_equal(shipped.t, fresh.t)
        np.testing.assert_allclose(fresh.position, shipped.position, rtol=0, atol=1e-12)
        if name.endswith(".csv"):
            assert (tmp_path / name).read_bytes() == bundled.bundled_demonstration(name).read_bytes()
    total = sum(bundled.bundled_demonstration(n).stat().st_size for n in bundled.FILES)
    assert total < 300_000


def test_bundled_pick_and_place_learns_a_dmp_close_to_the_true_path():
    demo = load_demonstration(bundled.bundled_demonstration("pick_and_place.csv"))
    assert demo.metadata["synthetic"] is True
    smooth, _ = preprocess(demo, cutoff_hz=3.0)
    dmp = learn_dmp(smooth, 50)
    _, y, _, _ = dmp.rollout(0.01)
    clean = reach_path(demo.t, ICUB_PICK_START, ICUB_PICK_GOAL, ICUB_DURATION, ICUB_LIFT, ICUB_LIFT_RISE)
    assert np.sqrt(np.mean(np.sum((y[: demo.t.size] - clean) ** 2, axis=1))) < 2e-3


def test_a_lift_first_reach_leaves_the_table_before_it_travels():
    """``lift_rise``: the lift rises over the first fraction and comes down over the last;
    the arc profile rises as s^6 while the travel grows as s^3 (it slides first)."""
    t = np.linspace(0.0, ICUB_DURATION, 251)
    start, goal = ICUB_PICK_START, ICUB_PICK_GOAL
    first = reach_path(t, start, goal, ICUB_DURATION, ICUB_LIFT, ICUB_LIFT_RISE)
    arc = reach_path(t, start, goal, ICUB_DURATION, ICUB_LIFT)
    k = 25  # 10 % of the motion
    travel = abs(first[k, 1] - start[1]) / abs(goal[1] - start[1])
    assert travel < 0.01
    assert (first[k, 2] - start[2]) / ICUB_LIFT[2] > 0.14  # already 7 mm up
    assert (arc[k, 2] - start[2]) / ICUB_LIFT[2] < 0.001
    np.testing.assert_allclose(first[[0, -1]], [start, goal], atol=1e-15)  # rest at both ends
    middle = slice(int(0.3 * 250), int(0.7 * 250) + 1)
    np.testing.assert_allclose(first[middle, 2], start[2] + ICUB_LIFT[2], atol=1e-12)  # held up
    with pytest.raises(ValueError, match="lift_rise"):
        reach_path(t, start, goal, ICUB_DURATION, ICUB_LIFT, 0.7)
