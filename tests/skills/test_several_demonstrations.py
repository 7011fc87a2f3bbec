"""Several demonstrations per skill (issue 15, item 3): one DMP fitted to demonstrations of
different durations, speeds and sampling rates; their spread stored in the library (JSON + NPZ,
no pickle) and used by the evaluation's similarity."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from qpdual.cli import main
from qpdual.evaluation.similarity import Trajectory, kl_similarity
from qpdual.skills.demonstrations import Demonstration, save_demonstration
from qpdual.skills.demonstrator import reach_path
from qpdual.skills.dmp import learn_dmp
from qpdual.skills.library import SkillLibrary
from qpdual.skills.spread import DemonstrationSpread

START, GOAL = np.array([0.30, -0.15, 0.05]), np.array([0.30, 0.15, 0.05])


def variant(duration: float, lift: float, rate: float, seed: int, noise: float = 1e-3) -> Demonstration:
    t = np.arange(int(round(duration * rate)) + 1) / rate
    y = reach_path(t, START, GOAL, duration, np.array([0.0, 0.0, lift]))
    y = y + np.random.default_rng(seed).normal(0.0, noise, y.shape)
    return Demonstration(t=t, position=y, source=f"demo-{duration}s-{lift}m")


# Three teachers' takes: 1.6 s at 100 Hz, 2.4 s at 50 Hz, 3.2 s at 100 Hz, lifts of 5, 6 and 7 cm.
DEMOS = [variant(1.6, 0.05, 100.0, 1), variant(2.4, 0.06, 50.0, 2), variant(3.2, 0.07, 100.0, 3)]


def normalised(path_t: np.ndarray, path_y: np.ndarray, m: int = 101) -> np.ndarray:
    s = np.linspace(0, 1, m)
    sd = (path_t - path_t[0]) / (path_t[-1] - path_t[0])
    return np.column_stack([np.interp(s, sd, path_y[:, j]) for j in range(path_y.shape[1])])


def test_one_dmp_fitted_to_demonstrations_of_different_durations_follows_their_mean_path_and_tempo():
    dmp = learn_dmp(DEMOS)
    assert dmp.demo_tau == pytest.approx(np.mean([1.6, 2.4, 3.2]))
    t, y, _, _ = dmp.rollout(2e-3)
    mean = np.mean([normalised(d.t, reach_path(d.t, START, GOAL, d.duration, np.array([0, 0, lift])))
                    for d, lift in zip(DEMOS, (0.05, 0.06, 0.07))], axis=0)
    err = np.linalg.norm(normalised(t, y) - mean, axis=1)
    assert err.max() < 3e-3  # the lift of the mean path is 6 cm: its shape, not one take's
    assert abs(normalised(t, y)[50, 2] - mean[50, 2]) < 1.5e-3
    # and not any single take: the 5 cm and 7 cm lifts are 1 cm away at mid-motion
    assert np.abs(normalised(t, y)[50, 2] - (START[2] + 0.05)) > 8e-3


def test_each_demonstration_counts_equally_whatever_its_sampling_rate():
    fast = variant(2.0, 0.05, 500.0, 4, noise=0.0)
    slow = variant(2.0, 0.07, 60.0, 5, noise=0.0)
    _, y, _, _ = learn_dmp([fast, slow]).rollout(2e-3)
    mid = normalised(np.arange(y.shape[0]) * 2e-3, y)[50, 2] - START[2]
    assert mid == pytest.approx(0.06, abs=1e-3)


def test_spread_of_time_normalised_demonstrations_is_their_per_time_standard_deviation():
    spread = DemonstrationSpread.from_demonstrations(DEMOS)
    assert spread.position.shape == (3, 101, 3) and spread.duration == pytest.approx([1.6, 2.4, 3.2])
    # mid-motion the lifts are 5, 6, 7 cm: standard deviation 1 cm in z, about 0 in x
    assert spread.std()[50, 2] == pytest.approx(0.01, abs=1e-3)
    assert spread.std()[50, 0] < 1e-3
    paths = spread.trajectories()
    assert paths[2].t[-1] == pytest.approx(3.2) and paths[0].position.shape == (101, 3)


def test_learn_several_files_stores_the_spread_and_a_run_inside_it_is_similar(tmp_path, capsys):
    files = []
    for i, demo in enumerate(DEMOS):
        path = tmp_path / f"take{i}.{'csv' if i % 2 == 0 else 'npz'}"
        save_demonstration(path, demo)
        files.append(str(path))
    lib = tmp_path / "lib"
    assert main(["learn", "dmp", *files, "--library", str(lib), "--name", "place", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["diagnostics"]["demonstrations"] == 3
    assert report["diagnostics"]["durations_s"] == pytest.approx([1.6, 2.4, 3.2], abs=1e-6)
    library = SkillLibrary(lib)
    record = library.info("place")
    assert record["provenance"]["demonstrations"] == files and len(record["provenance"]["demonstrations_sha256"]) == 3
    with zipfile.ZipFile(lib / record["arrays"]) as z:  # plain .npy arrays, loadable without pickle
        assert {"spread_position.npy", "spread_duration.npy", "weights.npy"} <= set(z.namelist())
    with np.load(lib / record["arrays"], allow_pickle=False) as z:
        assert z["spread_position"].dtype == np.float64 and z["spread_position"].shape == (3, 101, 3)
    spread = library.spread("place")
    dmp = library.load("place")
    demonstrated = spread.trajectories()

    # A run inside the spread (the 5.5 cm lift, 2 s: between the takes in shape and in tempo) ...
    inside = variant(2.0, 0.055, 100.0, 9, noise=0.0)
    with_spread = kl_similarity(demonstrated, inside).symmetric
    against_one = kl_similarity(demonstrated[2], inside).symmetric  # the 7 cm take alone
    assert with_spread < 0.5 and against_one > 2 * with_spread
    # ... the skill's own roll-out too ...
    t, y, _, _ = dmp.rollout(2e-3)
    assert kl_similarity(demonstrated, Trajectory(t, y)).symmetric < 0.5
    # ... and one far outside it (a 15 cm lift) is not.
    outside = variant(2.0, 0.15, 100.0, 10, noise=0.0)
    assert kl_similarity(demonstrated, outside).symmetric > 5.0


def test_a_single_demonstration_also_stores_its_path_as_a_spread_of_one(tmp_path, capsys):
    path = tmp_path / "one.csv"
    save_demonstration(path, DEMOS[0])
    assert main(["learn", "dmp", str(path), "--library", str(tmp_path / "lib"), "--name", "one"]) == 0
    spread = SkillLibrary(tmp_path / "lib").spread("one")
    assert spread.n_demonstrations == 1 and np.all(spread.std() == 0)


def test_several_files_for_a_kind_that_takes_one_exit_2_and_write_nothing(tmp_path, capsys):
    files = []
    for i in range(2):
        save_demonstration(tmp_path / f"d{i}.csv", DEMOS[i])
        files.append(str(tmp_path / f"d{i}.csv"))
    lib = tmp_path / "lib"
    assert main(["learn", "force_grasp", *files, "--library", str(lib), "--name", "x"]) == 2
    err = capsys.readouterr().err
    assert "one demonstration file for force_grasp" in err and "2 files" in err
    assert not lib.exists()


def test_demonstrations_of_different_dimensions_are_refused_by_name():
    flat = Demonstration(t=DEMOS[0].t, position=DEMOS[0].position[:, :2], source="flat.csv")
    with pytest.raises(ValueError, match="flat.csv.*3-D"):
        learn_dmp([DEMOS[0], flat])


def test_a_pose_skill_from_several_takes_averages_their_orientations_and_stores_their_spread(tmp_path, capsys):
    from qpdual.skills.demonstrator import SyntheticDemonstrator
    from qpdual.skills.quaternion_dmp import quat_angle, rotvec_to_quat

    files, finals = [], []
    for i, (duration, tilt) in enumerate(((1.6, 8.0), (2.4, 12.0))):
        demo = SyntheticDemonstrator(i).pick_and_raise(duration=duration, noise_std=0.001)
        s = demo.t / demo.t[-1]
        mj = s**3 * (10 - 15 * s + 6 * s**2)
        demo.orientation = rotvec_to_quat((np.radians(tilt) * mj)[:, None] * np.array([0.0, 1.0, 0.0]))
        finals.append(np.radians(tilt))
        save_demonstration(tmp_path / f"raise{i}.npz", demo)
        files.append(str(tmp_path / f"raise{i}.npz"))
    lib = tmp_path / "lib"
    assert main(["learn", "pose_dmp", *files, "--library", str(lib), "--name", "raise", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["diagnostics"]["demonstrations"] == 2
    library = SkillLibrary(lib)
    pose = library.load("raise")
    assert pose.position.demo_tau == pytest.approx(2.0) and pose.orientation.demo_tau == pytest.approx(2.0)
    # the goal orientation is the mean tilt (10 degrees about y), not either take's
    assert quat_angle(pose.orientation.demo_goal, rotvec_to_quat(np.array([0.0, np.radians(10.0), 0.0]))) < np.radians(0.3)
    assert library.spread("raise").n_demonstrations == 2
