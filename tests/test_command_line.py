"""The qpdual command line: demo, run, reteach, teach, as a newcomer types them."""

from __future__ import annotations

import json
from pathlib import Path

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
    capsys.readouterr()
    # --json: the skill learned, as `learn --json` prints it, and what the library now holds
    assert main(["reteach", "hold", hold, "--library", str(library), "--gain", "0.005", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["retaught"] == document["name"] == "hold" and document["kind"] == "force_grasp"
    assert document["parameters"]["K"] == pytest.approx(0.005, rel=0, abs=1e-15)
    from qpdual.skills.library import SkillLibrary

    assert SkillLibrary(library, create=False).info("hold")["kind"] == "force_grasp"
    assert set(document["parameters"]) >= {"K", "F_d"}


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
    assert f"{path}: field 'goal.position'" in err and "out of the reach of robot 'icub'" in err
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
                                           (["--video-fps", "12"], "only with --video"),
                                           (["--video", "--video-size", "640by480"], "--video-size"),
                                           (["--video", "--video-fps", "0"], "--video-fps")])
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


def test_demo_json_prints_the_runs_metrics_document_alone_on_stdout(tmp_path, capsys):
    code = main(["demo", "--json", "--library", str(tmp_path / "skills"), "--out", str(tmp_path / "report")])
    out = capsys.readouterr()
    document = json.loads(out.out)
    assert document == {**json.loads((tmp_path / "report" / "metrics.json").read_text()),
                        "exit_status": code, "report": str(tmp_path / "report"),
                        "safe_stop": document["safe_stop"]}
    assert document["task"] == "pick_and_place_obstacle" and document["success"] is True
    assert "qpdual run 'pick_and_place_obstacle' (seed 0)" in out.err and "3/3 evaluation" in out.err


def test_reachability_json_is_the_map_the_grid_shows(tmp_path, capsys):
    """A reachable parcel centre and one 40 cm higher, out of reach: the document's
    ``reachable[i][j]`` (z[i], y[j]) is the text grid's o/x, with the worst-hand errors."""
    args = ["reachability", "--width", "0.24", "--y=0:0:0.04", "--z=0:0.4:0.4", "--out", str(tmp_path / "r.png")]
    assert main(args) == 0
    grid = [line.split()[3:] for line in capsys.readouterr().out.splitlines() if line.startswith("z = ")]
    assert main([*args, "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["y_m"] == [0.0] and document["z_m"] == pytest.approx([0.0, 0.4])
    assert document["reachable"] == [[True], [False]]
    assert [["o" if r else "x" for r in row] for row in document["reachable"][::-1]] == grid  # top row first
    assert (document["reachable_count"], document["points"]) == (1, 2)
    assert document["position_error_m"][0][0] < 1e-3 < document["position_error_m"][1][0]
    assert document["figure"] == str(tmp_path / "r.png") and (tmp_path / "r.png").exists()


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
    capsys.readouterr()
    code = main(["figures", "--only", "fig:dmp_generalisation", "--out", str(tmp_path / "again"),
                 "--library", str(tmp_path / "skills"), "--json"])
    document = json.loads(capsys.readouterr().out)
    assert code == 0 and document["out"] == str(tmp_path / "again")
    (figure,) = document["figures"]
    assert figure["label"] == "fig_dmp_generalisation" and figure["seconds"] > 0
    for key in ("png", "svg", "caption"):
        assert Path(figure[key]).parent == tmp_path / "again" and Path(figure[key]).stat().st_size > 0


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


# --- a CLI that behaves like the tools people know (issue 16) ------------------------------

def test_every_subcommand_has_a_description_and_shows_its_defaults():
    from qpdual.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, command in sub.choices.items():
        text = command.format_help()
        assert command.description and len(command.description) > 40, name
        assert "-q, --quiet" in text and "-v, --verbose" in text, name
    assert "(default: qpdual-skills)" in sub.choices["run"].format_help()
    assert "(default: 200)" in sub.choices["campaign"].format_help()
    top = parser.format_help()
    assert "Exit status:" in top and "2  bad input" in top and "1  the run completed but failed" in top


def test_exit_status_is_1_when_a_judged_metric_failed_even_if_the_parcel_was_placed():
    from qpdual.cli import _exit_status, _failure_reason
    from qpdual.evaluation.metrics import Metrics, _metric

    metrics = Metrics("t", 0, {
        "goal_position_error": _metric("goal_position_error", 0.001, "m", "", 0.01),
        "goal_angle_error": _metric("goal_angle_error", 0.01, "rad", "", 0.1),
        "dropped": _metric("dropped", 0.0, "", "", 0.5),
        "max_chain_error": _metric("max_chain_error", 0.02, "m", "", 0.01)})
    assert metrics.success and _exit_status(metrics) == 1
    assert "1 judged metric(s) failed: max_chain_error" in _failure_reason(metrics)
    metrics.items.pop("max_chain_error")
    assert _exit_status(metrics) == 0


def test_run_json_prints_one_metrics_document_on_stdout(tmp_path, capsys):
    code = main(["run", "pick_and_place", "--json", "--library", str(tmp_path / "skills"),
                 "--out", str(tmp_path / "report")])
    out = capsys.readouterr()
    document = json.loads(out.out)  # stdout is the JSON document alone
    assert document["format"] == "qpdual-metrics" and document["exit_status"] == code == 0
    assert document["metrics"]["goal_position_error"]["passed"] is True
    assert "qpdual run 'pick_and_place'" in out.err  # the human summary went to stderr


def test_quiet_run_refusal_prints_only_the_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nkind: pick_and_fly\n")
    assert main(["run", "-q", str(bad), "--library", str(tmp_path / "skills")]) == 2
    assert capsys.readouterr().err.startswith("qpdual: error:")


def test_viewer_without_a_display_is_refused_before_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["run", "pick_and_place", "--viewer", "--library", str(tmp_path / "skills"),
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "--viewer" in err and "display" in err and "Traceback" not in err
    assert not (tmp_path / "skills").exists() and not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", [["run", "pick_and_place"], ["campaign", "pick_and_place", "--scenes", "1"]])
def test_a_negative_seed_is_refused_on_the_command_line_as_in_a_task_file(command, tmp_path, capsys):
    assert main([*command, "--seed", "-1", "--library", str(tmp_path / "skills"),
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "--seed: expected a non-negative integer" in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("options, message", [
    (["--basis", "0"], "field '--basis': expected an integer number of basis functions >= 2; found 0"),
    (["--cutoff", "1000"], "expected a sampling rate above twice the cutoff 1000 Hz (the low-pass cutoff, "
                           "--cutoff); found 100 Hz: the cutoff must be in (0, 50) Hz"),
    (["--cutoff", "-1"], "field '--cutoff': expected a cutoff >= 0 Hz"),
    (["--name", "bad name"], "name: expected letters, digits"),
])
def test_learn_misuse_exits_2_with_one_clear_message_and_leaves_nothing(options, message, tmp_path, capsys):
    library = tmp_path / "skills"
    args = ["learn", "dmp", str(bundled_demonstration("pick_and_place.csv")), "--library", str(library),
            "--name", "p", *options]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("error") == 1
    assert not library.exists()  # no folder holding only library.json


def test_a_failed_save_removes_the_library_it_created(tmp_path, capsys, monkeypatch):
    from qpdual.skills.library import LibraryError, SkillLibrary

    def refuse(self, *args, **kwargs):
        raise LibraryError("disk full (simulated)")

    monkeypatch.setattr(SkillLibrary, "save", refuse)
    library = tmp_path / "skills"
    assert main(["learn", "dmp", str(bundled_demonstration("pick_and_place.csv")), "--library", str(library),
                 "--name", "p"]) == 2
    assert not library.exists()
    existing = tmp_path / "mine"
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    assert main(["learn", "dmp", str(bundled_demonstration("pick_and_place.csv")), "--library", str(existing),
                 "--name", "p"]) == 2
    assert [p.name for p in existing.iterdir()] == ["notes.txt"]  # the user's folder stays, as it was


def test_mujoco_warnings_go_to_logging_not_to_a_log_file_in_the_current_folder(tmp_path, monkeypatch, caplog):
    import mujoco
    import numpy as np

    import qpdual.sim.scene  # noqa: F401 (installs the handler)

    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint/><geom size=".1"/></body>'
                                           '</worldbody></mujoco>')
    data = mujoco.MjData(model)
    data.qpos[0] = np.nan
    with caplog.at_level("WARNING", logger="qpdual.mujoco"):
        mujoco.mj_step(model, data)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert any("Nan, Inf or huge value" in r.getMessage() for r in caplog.records)


def test_video_from_python_without_mujoco_gl_renders_offscreen_or_says_why(tmp_path):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    # qpdual's simulation imported first: it chooses EGL before mujoco's import
    chosen = subprocess.run([sys.executable, "-c", "import qpdual.sim.runner, mujoco.gl_context as g; "
                             "print(g.GLContext.__module__)"], env=env, capture_output=True, text=True, timeout=120)
    assert chosen.stdout.strip() == "mujoco.egl", chosen.stderr
    # mujoco imported first, with GLFW and no display: a clear error before the run
    refused = subprocess.run([sys.executable, "-c", "import mujoco\nfrom qpdual.sim.runner import "
                              "check_offscreen_rendering\ncheck_offscreen_rendering()"],
                             env=env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 1 and "set MUJOCO_GL=egl" in refused.stderr


def test_demo_library_keeps_a_retaught_skill_and_says_it_was_reused(tmp_path):
    from qpdual.skills.bundled import ensure_library

    library = tmp_path / "skills"
    assert main(["learn", "force_grasp", str(bundled_demonstration("grasp_hold.csv")), "--library",
                 str(library), "--name", "hold", "--gain", "0.004"]) == 0
    retaught = (library / "hold.skill.json").read_bytes()
    messages = []
    ensure_library(library, ["pick_and_place", "hold"], log=messages.append)
    assert (library / "hold.skill.json").read_bytes() == retaught
    assert any(m.startswith("reused 'hold'") for m in messages)
    assert any(m.startswith("learned dmp 'pick_and_place'") for m in messages)


def test_solvers_compares_every_installed_solver_on_the_recorded_qps_of_a_run(tmp_path, capsys):
    import qpsolvers

    from qpdual.control.qp import SOLVERS

    code = main(["solvers", "pick_and_place", "--ticks", "4", "--repeats", "1", "--json",
                 "--library", str(tmp_path / "skills")])
    out = capsys.readouterr()
    document = json.loads(out.out)
    rows = {row["solver"]: row for row in document["solvers"]}
    installed = {s for s in SOLVERS if s in qpsolvers.available_solvers}
    # goldfarb_idnani: the compiled solver (no qpsolvers path), timed on the buffers
    assert set(rows) == installed | {"daqp-direct", "goldfarb_idnani", "placo"} and len(installed) >= 2
    assert rows["goldfarb_idnani"]["max_disagreement_rad_s"] < 1e-9  # an exact active-set solve
    assert document["recorded_ticks"] == 601 and code == 0  # 6 s at 100 Hz, plus the first tick
    assert rows["daqp-direct"]["max_disagreement_rad_s"] == 0.0  # the reference, solved again
    placo = rows.pop("placo")
    for row in rows.values():
        assert row["solves"] == 4 and row["failures"] == 0 and row["skipped"] == 0, row
        assert row["max_disagreement_rad_s"] < 1e-6 and row["max_violation"] < 1e-7, row
        assert row["median_time_us"] > 0
    # PlaCo: its own problem, solved again from each tick's q and references; the two
    # backends agree to 1e-5 rad/s (tests/control/test_placo_backend.py), not bit for bit.
    assert placo["solves"] == 4 and placo["failures"] == 0 and placo["skipped"] == 0, placo
    assert placo["note"] is None and placo["median_time_us"] > 0
    assert 0.0 < placo["max_disagreement_rad_s"] <= 1e-5, placo
    assert placo["max_violation"] < 1e-7, placo
    assert main(["solvers", "--ticks", "0"]) == 2
    assert "--ticks/--repeats: expected >= 1" in capsys.readouterr().err


def test_solvers_table_has_the_placo_row_and_counts_the_obstacle_ticks_it_cannot_represent(
        tmp_path, capsys):
    """The obstacle task: PlaCo keeps no obstacle clearance, so the ticks given obstacle rows
    are skipped and said so in the row, never compared; the others agree to 1e-5 rad/s."""
    import re

    code = main(["solvers", "pick_and_place_obstacle", "--ticks", "5", "--repeats", "1",
                 "--library", str(tmp_path / "skills")])
    lines = capsys.readouterr().out.splitlines()
    assert code == 0
    index = next(i for i, line in enumerate(lines) if line.startswith("placo "))
    failures, gap = re.match(r"placo +(\d+)/(\d+) +(\S+)", lines[index]).group(1, 3)
    note = re.search(r"n/a: obstacle rows in (\d+)/5 ticks .*skipped, not compared", lines[index + 1])
    assert note is not None, lines[index + 1]
    skipped = int(note.group(1))
    assert 1 <= skipped < 5  # the obstacle is there for part of the run only
    assert re.match(rf"placo +0/{5 - skipped} ", lines[index]) and failures == "0"
    assert 0.0 < float(gap) <= 1e-5, lines[index]
    daqp = next(line for line in lines if line.startswith("daqp-direct "))
    assert re.match(r"daqp-direct +0/5 +0\.00e\+00", daqp)  # the qpsolvers rows: all 5 ticks


def test_every_subcommand_that_prints_results_takes_json_and_the_others_are_named():
    """The ones without --json are interactive (teach), serve (replay) or run nodes (ros2);
    each --json is exercised by a test of this file, tests/skills/test_cli.py (learn) or
    tests/robustness/test_campaign_cli.py (campaign)."""
    import argparse

    from qpdual.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    has_json = {name: any("--json" in a.option_strings for a in p._actions) for name, p in sub.choices.items()}
    assert {name for name, yes in has_json.items() if not yes} == {"teach", "replay", "ros2"}
    assert {name for name, yes in has_json.items() if yes} == {
        "learn", "run", "demo", "reteach", "reachability", "campaign", "figures", "solvers"}
