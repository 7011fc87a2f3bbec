"""Campaigns (qpdual.sim.campaign): seeded sampling inside the documented ranges, the
parallel back ends agree with a serial rerun, infeasible scenes are stopped and reported,
the files are written; Ray in local mode only when it is installed."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import math

import numpy as np
import pytest

from qpdual.cli import main
from qpdual.sim.campaign import (
    CampaignConfig, CampaignError, SceneRanges, make_backend, run_campaign, run_scene, sample_scene,
    scene_seeds, wilson_interval,
)
from qpdual.sim.tasks import load_task

TASK = "pick_and_place_obstacle"


def test_scene_seeds_come_from_seed_sequence_spawn_and_are_stable():
    seeds = scene_seeds(7, 6)
    expected = [int(c.generate_state(1, dtype=np.uint32)[0]) for c in np.random.SeedSequence(7).spawn(6)]
    assert seeds == expected and len(set(seeds)) == 6
    assert scene_seeds(7, 3) == seeds[:3]  # a longer campaign extends a shorter one
    with pytest.raises(CampaignError, match="seed"):
        scene_seeds(-1, 3)
    with pytest.raises(CampaignError, match="scenes"):
        scene_seeds(1, 0)


def test_a_scene_is_a_pure_function_of_its_seed_and_stays_in_the_documented_ranges():
    base = load_task(TASK)
    r = SceneRanges()
    for seed in scene_seeds(3, 60):
        a, b = sample_scene(base, seed), sample_scene(base, seed)
        assert a == b  # reproducible from the seed alone
        p = a.task.parcel
        for value, (lo, hi) in zip(p.size, (r.parcel_depth, r.parcel_width, r.parcel_height)):
            assert lo <= value <= hi
        assert r.parcel_mass[0] <= p.mass <= r.parcel_mass[1]
        for position in (p.start.position, a.task.goal.position):
            assert r.x[0] <= position[0] <= r.x[1] and r.y[0] <= position[1] <= r.y[1]
            # resting on the sampled table
            assert math.isclose(position[2], a.task.table.top + p.size[2] / 2, abs_tol=1e-12)
        assert np.hypot(*np.subtract(a.task.goal.position[:2], p.start.position[:2])) >= r.min_travel
        (ob,) = a.task.obstacles
        transport = base.phase("transport")
        appear = ob.events[0]
        assert transport.start + r.obstacle_delay[0] <= appear.t <= transport.start + r.obstacle_delay[1]
        # in front of the parcel (forward is -x), clear of it
        reach = ob.size[0]
        assert appear.position[0] + reach <= min(p.start.position[0], a.task.goal.position[0]) - p.size[0] / 2 - 0.01 + 1e-12


def test_infeasible_scenes_move_the_goal_out_of_the_reachable_band():
    base = load_task(TASK)
    scenes = [sample_scene(base, s, infeasible_fraction=0.5) for s in scene_seeds(11, 40)]
    infeasible = [s for s in scenes if not s.feasible]
    assert 10 <= len(infeasible) <= 30
    for s in infeasible:
        assert 0.22 <= abs(s.task.goal.position[1]) <= 0.30


def test_wilson_interval_matches_the_closed_form():
    # 194/200, z = 1.96, by hand: (0.979604 -/+ 0.025519) / 1.019208
    low, high = wilson_interval(194, 200)
    assert low == pytest.approx(0.93611, abs=2e-5) and high == pytest.approx(0.98618, abs=2e-5)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0, abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_process_campaign_stops_the_infeasible_scene_and_matches_a_serial_rerun(library, tmp_path):
    # seeds 1956387801 (feasible) and 1201125462 (goal out of reach) at infeasible_fraction 0.5
    seeds = [1956387801, 1201125462]
    result = run_campaign(TASK, scenes=2, seed=0, library=library.folder, out=tmp_path / "campaign",
                          backend="process", workers=2, infeasible_fraction=0.5, scene_seeds_override=seeds)
    feasible, infeasible = result.rows
    assert feasible["feasible"] and not infeasible["feasible"]
    assert feasible["success"] and not feasible["error"]
    # the infeasible scene is refused before the start (its goal is out of reach) and
    # reported, never a crash
    assert infeasible["safe_stop"] == "unreachable_goal" and infeasible["safe_stop_phase"] == "setup"
    assert infeasible["handled"] and not infeasible["error"]
    s = result.summary
    assert s["feasible"]["scenes"] == 1 and s["infeasible"]["stopped_safely"] == 1
    assert s["crashes"] == 0 and s["nan_commands"] == 0 and s["drops"] == 0
    assert s["tick_time"]["ticks"] == 601  # the refused scene never ticked
    # files
    rows = list(csv.DictReader((tmp_path / "campaign" / "scenes.csv").open()))
    assert [int(r["seed"]) for r in rows] == seeds
    doc = json.loads((tmp_path / "campaign" / "summary.json").read_text())
    assert doc["feasible"]["successes"] == 1 and doc["backend"] == "process"
    assert "Wilson 95 % CI" in (tmp_path / "campaign" / "summary.txt").read_text()
    # reproducible from its seed alone: the same scene rerun here, serially, gives the
    # same physics to the last digit
    config = CampaignConfig(task=TASK, library=str(library.folder), infeasible_fraction=0.5)
    again = run_scene(config, 0, seeds[0])
    for key in ("goal_error_m", "min_clearance_m", "chain_error_max_m", "force_in_band_fraction", "start_y", "goal_y"):
        assert again[key] == feasible[key], key


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (optional extra)")
def test_ray_backend_on_a_local_single_node_ray_gives_the_serial_rows(library):
    from qpdual.sim.campaign import RayBackend

    seeds = [1956387801]
    ray_rows = run_campaign(TASK, scenes=1, seed=0, library=library.folder,
                            backend=RayBackend(1), scene_seeds_override=seeds).rows
    serial_rows = run_campaign(TASK, scenes=1, seed=0, library=library.folder, backend="serial",
                               scene_seeds_override=seeds).rows
    assert ray_rows[0]["goal_error_m"] == serial_rows[0]["goal_error_m"]


def test_backend_names_and_worker_counts_are_checked():
    assert make_backend("serial").name == "serial"
    assert make_backend("process", 1).name == "serial"  # one worker: no pool
    with pytest.raises(CampaignError, match="backend"):
        make_backend("threads")
    with pytest.raises(CampaignError, match="workers"):
        make_backend("process", 0)
    if importlib.util.find_spec("ray") is None:
        with pytest.raises(CampaignError, match="pip install ray"):
            make_backend("ray")


def test_cli_refuses_a_task_kind_campaigns_cannot_sample(capsys, tmp_path):
    code = main(["campaign", "pick_and_raise", "--scenes", "1", "--library", str(tmp_path / "lib"),
                 "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 2
    assert "pick_and_place" in capsys.readouterr().err
    with pytest.raises(CampaignError, match="infeasible_fraction"):
        sample_scene(load_task(TASK), 1, infeasible_fraction=1.5)
    with pytest.raises(CampaignError, match="SceneRanges.x"):
        dataclasses.replace(SceneRanges(), x=(0.1, -0.1))


def test_a_heavy_parcel_leaves_the_table_without_force_chatter(library):
    """The worst lift-off of the 200-scene campaign of seed 1 with the earlier arc-shaped
    demonstration (0.43 kg, friction 1.16): the parcel was dragged along the table and the
    palm forces chattered (92 % of the transport in band). The demonstration now lifts
    before it carries: every transport tick in the force band."""
    config = CampaignConfig(task=TASK, library=str(library.folder))
    row = run_scene(config, 0, 529450917)
    assert row["success"] and not row["error"]
    assert row["mass_kg"] == pytest.approx(0.427, abs=1e-3)
    assert row["force_in_band_fraction"] >= 0.99


def test_the_retreat_after_placing_stays_within_reach_near_the_side_of_the_workspace(library):
    """A goal 9.8 cm to the right: with the earlier 4 cm backward retreat the outer hand
    left the arm's reach and the robot stopped there (13 of 200 campaign scenes); the
    retreat is now 2 cm back and 2 cm up."""
    from qpdual.sim import closed_loop

    assert closed_loop.RETREAT_DISPLACEMENT == (0.02, 0.0, 0.02)
    row = run_scene(CampaignConfig(task=TASK, library=str(library.folder)), 0, 1746201153)
    assert row["goal_y"] == pytest.approx(0.098, abs=1e-3)
    assert row["success"] and row["safe_stop"] == "" and not row["error"]
