"""``qpdual learn``: every kind from the bundled files; errors leave the library untouched."""

from __future__ import annotations

import json

import pytest

from qpdual.cli import main
from qpdual.skills.make_bundled_demos import bundled_demonstration as demo


def test_learn_every_kind_into_a_library_and_print_json(tmp_path, capsys):
    lib = str(tmp_path / "lib")
    assert main(["learn", "dmp", str(demo("pick_and_place.csv")), "--library", lib, "--name", "place"]) == 0
    assert "tau" in capsys.readouterr().out
    assert main(["learn", "pose_dmp", str(demo("pick_and_raise.csv")), "--library", lib, "--name", "raise"]) == 0
    capsys.readouterr()
    assert main(["learn", "force_grasp", str(demo("grasp_hold.csv")), "--library", lib, "--name", "hold", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["kind"] == "force_grasp" and report["role"] == "relative"
    assert report["parameters"]["F_d"] == pytest.approx(8.0, rel=0.02)
    assert main(["learn", "distance_grasp", "--parcel-width", "0.2", "--grasp-points", "0,-0.1,0;0,0.1,0",
                 "--library", lib, "--name", "hold_d", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["parameters"]["D_d"] == pytest.approx(0.1)
    assert main(["learn", "obstacle_avoidance", str(demo("obstacle_conservative.npz")), "--reference-skill", "place",
                 "--library", lib, "--name", "avoid", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["parameters"]["gamma"] > 0 and report["diagnostics"]["samples"] > 10
    from qpdual.skills.library import SkillLibrary

    assert SkillLibrary(lib).names() == ["avoid", "hold", "hold_d", "place", "raise"]


def test_bad_demonstration_gives_a_clear_error_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n0,1,1\n")
    lib = tmp_path / "lib"
    assert main(["learn", "dmp", str(bad), "--library", str(lib), "--name", "x"]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "'t'" in err and "expected" in err
    assert not lib.exists()


def test_obstacle_demo_without_obstacle_influence_writes_nothing_to_an_existing_library(tmp_path, capsys):
    lib = tmp_path / "lib"
    assert main(["learn", "dmp", str(demo("pick_and_place.csv")), "--library", str(lib), "--name", "place"]) == 0
    before = {p.name: p.read_bytes() for p in lib.iterdir()}
    # The obstacle-free demonstration as its own "obstacle demonstration": no obstacles to learn from.
    assert main(["learn", "obstacle_avoidance", str(demo("pick_and_place.csv")), "--reference",
                 str(demo("pick_and_place.csv")), "--library", str(lib), "--name", "avoid"]) == 2
    assert "obstacles" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in lib.iterdir()} == before
