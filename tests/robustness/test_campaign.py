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
    CampaignConfig, CampaignError, SceneRanges, make_backend, parse_range_option, plan_ranges, run_campaign,
    run_scene, safe_stop_record, sample_scene, scene_seeds, wilson_interval,
)
from qpdual.sim.tasks import TaskError, load_task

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
    backend = RayBackend(1)
    ray_rows = run_campaign(TASK, scenes=1, seed=0, library=library.folder,
                            backend=backend, scene_seeds_override=seeds).rows
    assert backend.node_addresses == ["127.0.0.1"]  # the local Ray it started is loopback only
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
    # (pick_and_raise is sampled since issue 11; the object-frame task has no robot)
    code = main(["campaign", "object_frame_only", "--scenes", "1", "--library", str(tmp_path / "lib"),
                 "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 2
    assert "pick_and_place and pick_and_raise" in capsys.readouterr().err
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
    wider = SceneRanges(x=(-0.31, -0.28), y=(-0.10, 0.10), table_top=(-0.085, -0.07))  # the defaults then
    row = run_scene(CampaignConfig(task=TASK, library=str(library.folder), ranges=wider), 0, 1746201153)
    assert row["goal_y"] == pytest.approx(0.098, abs=1e-3)
    assert row["success"] and row["safe_stop"] == "" and not row["error"]


# ---------------------------------------------------------------------------- issue 11
def _task_text(name: str = TASK) -> str:
    return open(load_task(name).source, encoding="utf-8").read()


def test_the_task_files_campaign_ranges_are_drawn_and_every_other_quantity_keeps_the_tasks_value(tmp_path):
    """A 0.8 kg parcel task ranging only the mass: the mass is drawn in the file's range;
    size, friction, table, start, goal and the obstacle stay as written; the sources say so."""
    path = tmp_path / "heavy.yaml"
    path.write_text(_task_text().replace("mass: 0.3", "mass: 0.8")
                    + "campaign:\n  ranges: {parcel_mass: [0.7, 0.9]}\n")
    base = load_task(path)
    plan = plan_ranges(base)
    assert plan.sources["parcel_mass"] == "task file" and plan.sources["parcel_width"] == "task value (kept)"
    assert plan.sources["obstacle_delay"] == "task value (kept)" and plan.ranges.parcel_mass == (0.7, 0.9)
    masses = []
    for seed in scene_seeds(5, 20):
        task = sample_scene(base, seed).task
        masses.append(task.parcel.mass)
        assert task.parcel.size == base.parcel.size and task.parcel.friction == base.parcel.friction
        assert task.parcel.start == base.parcel.start and task.goal == base.goal
        assert task.table == base.table and task.obstacles == base.obstacles
    assert 0.7 <= min(masses) and max(masses) <= 0.9 and np.ptp(masses) > 0.1
    # the command line overrides the file; 'unranged: default' draws the rest from the defaults
    cli = plan_ranges(base, [parse_range_option("parcel_mass=0.2:0.25")])
    assert cli.sources["parcel_mass"] == "command line" and cli.ranges.parcel_mass == (0.2, 0.25)
    path.write_text(_task_text() + "campaign:\n  ranges: {parcel_mass: [0.7, 0.9]}\n  unranged: default\n")
    drawn = sample_scene(load_task(path), 123).task
    default = sample_scene(load_task(TASK), 123).task
    assert drawn.parcel.size == default.parcel.size and drawn.goal == default.goal  # same stream
    assert 0.7 <= drawn.parcel.mass <= 0.9
    # without a campaign: section: the default sampler, as before
    assert plan_ranges(load_task(TASK)).kept == frozenset()


@pytest.mark.parametrize("section, field, expected", [
    ("{ranges: {parcel_weight: [0.1, 0.2]}}", "campaign.ranges.parcel_weight", "known fields"),
    ("{ranges: {parcel_mass: [0.8, 0.05]}}", "campaign.ranges.parcel_mass", "lo <= hi in kg"),
    ("{ranges: {parcel_mass: [0.05, '0.8 kg']}}", "campaign.ranges.parcel_mass[1]", "number in kg"),
    ("{ranges: {parcel_width: 0.24}}", "campaign.ranges.parcel_width", "range [lo, hi]"),
    ("{ranges: {parcel_width: [0.2, 2000]}}", "campaign.ranges.parcel_width", "within [0.01, 1]"),
    ("{ranges: {moving_probability: 2}}", "campaign.ranges.moving_probability", "within [0, 1]"),
    ("{unranged: forget}", "campaign.unranged", "keep"),
    ("{sample: 3}", "campaign.sample", "known fields"),
])
def test_a_bad_campaign_section_is_refused_naming_the_file_and_the_field(tmp_path, section, field, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(_task_text() + f"campaign: {section}\n")
    with pytest.raises(TaskError) as info:
        load_task(path)
    assert info.value.source == str(path) and info.value.field == field
    assert expected in str(info.value)
    with pytest.raises(CampaignError, match="--range parcel_mass"):
        parse_range_option("parcel_mass=0.8:0.05")
    with pytest.raises(CampaignError, match="NAME one of"):
        parse_range_option("parcel_weight=0.1:0.2")


def test_pick_and_raise_scenes_raise_the_goal_above_the_start_inside_the_mapped_reach():
    """The raise sampler: start as for pick-and-place, goal 5-9 cm above it, 0-3 cm back,
    +/-2 cm sideways: inside the reach map (x in [-0.31, -0.25], |y| <= 0.12, z <= 0.08)."""
    r = SceneRanges()
    for name in ("pick_and_raise", "pick_and_raise_obstacle"):
        base = load_task(name)
        for seed in scene_seeds(9, 40):
            task = sample_scene(base, seed).task
            start, goal = np.array(task.parcel.start.position), np.array(task.goal.position)
            assert r.raise_height[0] <= goal[2] - start[2] <= r.raise_height[1]
            assert r.raise_back[0] <= goal[0] - start[0] <= r.raise_back[1]
            assert abs(goal[1] - start[1]) <= 0.02 + 1e-12
            assert -0.31 <= goal[0] <= -0.25 and abs(goal[1]) <= 0.12 and goal[2] <= 0.08
            if base.obstacles:  # in front of the parcel, between start and goal in height
                (ob,) = task.obstacles
                p = ob.events[0].position
                assert p[0] + ob.size[0] <= min(start[0], goal[0]) - task.parcel.size[0] / 2 - 0.01 + 1e-12
                assert start[2] - 0.02 - 1e-12 <= p[2] <= goal[2] + 0.02 + 1e-12


def test_a_pick_and_raise_campaign_with_obstacles_runs_and_raises_its_parcels(library):
    result = run_campaign("pick_and_raise_obstacle", scenes=2, seed=4, library=library.folder, backend="serial")
    s = result.summary
    assert s["crashes"] == 0 and s["nan_commands"] == 0 and s["drops"] == 0
    assert s["feasible"]["successes"] == 2, [(r["safe_stop"], r["goal_error_m"]) for r in result.rows]
    for row in result.rows:
        assert row["goal_z"] - row["start_z"] >= 0.05 and row["goal_error_m"] < 0.01


def test_a_start_out_of_reach_is_a_refusal_row_in_phase_setup_not_a_crash(library):
    result = run_campaign("pick_and_place", scenes=1, seed=0, library=library.folder, backend="serial",
                          cli_ranges=[parse_range_option("x=-0.62:-0.60")])
    (row,) = result.rows
    assert row["safe_stop"] == "unreachable_start" and row["safe_stop_phase"] == "setup"
    assert row["refused_field"] == "parcel.start" and not row["error"] and not row["success"]
    s = result.summary
    assert s["crashes"] == 0 and s["refusals"] == {"unreachable_start (parcel.start)": 1}
    assert s["safe_stops_by_reason"] == {"unreachable_start": {"setup": 1}}
    assert s["range_sources"]["x"] == "command line" and s["feasible"]["failed_seeds"] == [row["seed"]]


def test_an_obstacle_touching_the_parcel_counts_as_a_collision_and_never_as_a_success(library):
    """An obstacle ranged to appear 4-5 cm *inside* the parcel's front face: MuJoCo reports
    the contact; the scene is a collision and a failure whatever the metrics say."""
    result = run_campaign(TASK, scenes=1, seed=3, library=library.folder, backend="serial",
                          cli_ranges=[parse_range_option("obstacle_gap=-0.05:-0.04"),
                                      parse_range_option("obstacle_delay=0.2:0.3")])
    (row,) = result.rows
    assert row["collision"] and not row["success"], row
    assert result.summary["collisions"] == 1 and result.summary["feasible"]["successes"] == 0


def test_the_safe_stop_record_reads_the_outcome_record_and_the_older_dict():
    task = load_task(TASK)
    new = {"reason": "solver_failure", "t": 2.6, "phase": "transport", "detail": "qp", "culprits": ["solver"]}
    assert safe_stop_record(new, task) == new
    old = safe_stop_record({"t": 4.2, "reason": "slip"}, task)
    assert old == {"reason": "slip", "t": 4.2, "phase": "place", "detail": "", "culprits": []}
    assert safe_stop_record(None, task) is None


def test_faults_are_drawn_per_scene_listed_in_each_row_and_in_the_summary(library, tmp_path):
    from qpdual.sim.faults import parse_fault_option

    fault = parse_fault_option("force_loss: {start: [2.0, 2.5], duration: 0.3, palms: both}")
    result = run_campaign("pick_and_place", scenes=2, seed=1, library=library.folder, backend="serial",
                          faults=[fault], out=tmp_path / "c")
    starts = []
    for row in result.rows:
        (drawn,) = json.loads(row["faults"])
        starts.append(drawn["force_loss"]["start"])
        assert 2.0 <= starts[-1] <= 2.5 and row["fallback_ticks"] == 30
    assert starts[0] != starts[1]
    doc = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert doc["faults"] == [{"force_loss": {"start": [2.0, 2.5], "duration": 0.3, "palms": "both"}}]
    assert doc["interrupted"] is False and doc["range_sources"]["parcel_mass"] == "default"
    for key in ("scenes", "drops", "collisions", "nan_commands", "crashes", "ranges"):
        assert key in doc
    assert set(doc["feasible"]) >= {"successes", "scenes", "success_rate", "failed_seeds"}


def test_a_ranged_obstacle_hand_gap_makes_the_obstacle_appear_that_far_ahead_of_the_leading_hand(library):
    """issue 10's late obstacle: ``obstacle_hand_gap`` [5, 15] mm; the closed loop places
    it when it appears, the row reports the measured gap and where it appeared."""
    result = run_campaign(TASK, scenes=1, seed=8, library=library.folder, backend="serial",
                          cli_ranges=[parse_range_option("obstacle_hand_gap=0.005:0.015")])
    (row,) = result.rows
    assert not row["error"] and row["safe_stop_phase"] != "setup"
    assert 0.005 - 2e-4 <= row["obstacle_ahead_of_hand_m"] <= 0.015 + 2e-4
    assert math.isfinite(row["obstacle_x"]) and math.isfinite(row["obstacle_y"])
    assert result.summary["range_sources"]["obstacle_hand_gap"] == "command line"
    # the outcome is reported as it is: a contact is a collision and never a success
    assert not (row["collision"] and row["success"])
