"""The qpdual command line: demo, run, reteach, teach, as a newcomer types them."""

from __future__ import annotations

import json

import pytest

from qpdual.cli import main
from qpdual.skills.make_bundled_demos import bundled_demonstration


def test_demo_learns_runs_and_reports_in_one_command(tmp_path, capsys):
    code = main(["demo", "--library", str(tmp_path / "skills"), "--out", str(tmp_path / "report")])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "qpdual run 'pick_and_place_obstacle' (seed 0): SUCCESS" in out.out
    assert "report:" in out.out and "x real time" in out.out
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics["success"] is True and metrics["metrics"]["dropped"]["value"] is False
    for png in ("paths_3d.png", "force.png", "clearance.png", "chain_error.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000
    assert "1/3 learning" in out.err and "2/3 roll-out" in out.err and "3/3 evaluation" in out.err


def test_run_a_bad_task_file_exits_2_naming_the_file_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nkind: pick_and_fly\n")
    assert main(["run", str(bad), "--library", str(tmp_path / "skills"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "kind" in err
    assert not (tmp_path / "skills").exists()  # nothing learned, nothing written


def test_reteach_replaces_that_skill_alone(tmp_path, capsys):
    library = tmp_path / "skills"
    hold = str(bundled_demonstration("grasp_hold.csv"))
    for name, kind, demo in (("pick_and_place", "dmp", "pick_and_place.csv"), ("hold", "force_grasp", "grasp_hold.csv")):
        assert main(["learn", kind, str(bundled_demonstration(demo)), "--library", str(library), "--name", name]) == 0
    before = {p.name: p.read_bytes() for p in library.iterdir()}
    assert main(["reteach", "hold", hold, "--library", str(library), "--gain", "0.004"]) == 0
    after = {p.name: p.read_bytes() for p in library.iterdir()}
    changed = {name for name in before if before[name] != after.get(name)}
    assert changed and all(name.startswith("hold.") for name in changed)
    assert "retaught force_grasp skill 'hold'" in capsys.readouterr().out
    # a skill that is not there: a clear error, nothing written
    assert main(["reteach", "nope", hold, "--library", str(library)]) == 2
    assert {p.name for p in library.iterdir()} == set(after)


def test_teach_without_a_display_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["teach", str(tmp_path / "demo.csv")]) == 2
    assert "display" in capsys.readouterr().err
    assert not (tmp_path / "demo.csv").exists()


@pytest.mark.parametrize("args, message", [(["--width", "-1"], "--width"), (["--y", "0:1"], "--y"),
                                           (["--z", "1:0:0.1"], "--z")])
def test_reachability_rejects_bad_arguments(args, message, capsys):
    assert main(["reachability", *args]) == 2
    assert message in capsys.readouterr().err


def test_version_is_printed_by_qpdual_and_by_python_dash_m(capsys):
    import subprocess
    import sys

    from qpdual import __version__

    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"qpdual {__version__}"
    out = subprocess.run([sys.executable, "-m", "qpdual", "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f"qpdual {__version__}"


def test_a_run_whose_goal_is_out_of_reach_is_refused_with_exit_2_naming_the_goal_field(tmp_path, capsys):
    import yaml

    from qpdual.resources import tasks_dir

    task = yaml.safe_load((tasks_dir() / "pick_and_place.yaml").read_text())
    task["goal"]["position"] = [-0.28, 5.0, -0.03]
    path = tmp_path / "far.yaml"
    path.write_text(yaml.safe_dump(task))
    assert main(["run", str(path), "--library", str(tmp_path / "skills"), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: field 'goal.position'" in err and "out of the iCub's reach" in err
    assert not (tmp_path / "r").exists()  # refused before the run: no half-written report


def test_output_piped_into_a_closed_reader_ends_without_a_traceback(tmp_path):
    import subprocess
    import sys

    # `true` exits at once: the pipe is closed before qpdual writes its map to stdout
    command = (f"{sys.executable} -m qpdual reachability --width 0.24 --y=-0.04:0.04:0.04 --z=0:0:0.04 "
               f"--out {tmp_path / 'r.png'} | true")
    pipe = subprocess.run(["bash", "-c", "set -o pipefail; " + command], capture_output=True, text=True, timeout=120)
    assert "mapping 3 parcel positions" in pipe.stderr  # it ran
    assert "Traceback" not in pipe.stderr and "BrokenPipeError" not in pipe.stderr, pipe.stderr
    assert pipe.returncode == 0


def test_video_is_refused_for_an_object_frame_run_before_anything_is_written(tmp_path, capsys):
    code = main(["run", "object_frame_only", "--video", "--library", str(tmp_path / "skills"),
                 "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 2
    assert "--video" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, message", [(["--video-size", "640x480"], "only with --video"),
                                           (["--video", "--video-size", "640by480"], "--video-size")])
def test_bad_video_options_exit_2_naming_the_option(args, message, tmp_path, capsys):
    assert main(["run", "pick_and_raise", "--library", str(tmp_path / "skills"), "--quiet", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "skills").exists()


def test_a_camera_the_model_lacks_is_refused_before_the_robot_moves(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "pick_and_raise", "--library", str(tmp_path / "skills"), "--quiet", "--out", str(out),
                 "--video", "--camera", "balcony"]) == 2
    err = capsys.readouterr().err
    assert "--camera" in err and "front" in err and "it has none" in err  # presets, and the model's cameras
    assert not out.exists()  # nothing ran, nothing written


def test_figures_regenerates_one_figure_as_png_svg_and_caption(tmp_path, capsys):
    code = main(["figures", "--only", "fig:dmp_generalisation", "--out", str(tmp_path / "figs"),
                 "--library", str(tmp_path / "skills")])
    out = capsys.readouterr()
    assert code == 0, out.err
    figs = tmp_path / "figs"
    assert (figs / "fig_dmp_generalisation.png").read_bytes()[:4] == b"\x89PNG"
    assert "<svg" in (figs / "fig_dmp_generalisation.svg").read_text()
    caption = (figs / "fig_dmp_generalisation.txt").read_text()
    assert caption.startswith("fig:dmp_generalisation") and "new goals" in caption
    assert "1 figures in" in out.out and "learned dmp 'pick_and_place'" in out.err
    assert main(["figures", "--only", "fig:nope", "--out", str(tmp_path / "figs")]) == 2


def test_learn_obstacle_avoidance_plot_draws_demonstration_and_learned_behaviour(tmp_path, capsys):
    code = main(["learn", "obstacle_avoidance", str(bundled_demonstration("obstacle_conservative.npz")),
                 "--reference", str(bundled_demonstration("pick_and_place.csv")), "--library", str(tmp_path),
                 "--name", "avoid", "--plot"])
    out = capsys.readouterr().out
    assert code == 0
    png = tmp_path / "avoid_learned.png"
    assert f"plot: {png}" in out and png.read_bytes()[:4] == b"\x89PNG"


def test_replay_of_a_folder_without_a_run_exits_2_naming_replay_npz(tmp_path, capsys):
    pytest.importorskip("viser")
    assert main(["replay", str(tmp_path), "--no-serve"]) == 2
    assert "replay.npz" in capsys.readouterr().err
