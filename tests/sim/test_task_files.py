"""Task files: every bundled task loads; malformed ones fail with errors naming file and field."""

from __future__ import annotations

import copy
import functools
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qpdual.sim.tasks import (
    PHASES,
    TaskError,
    bundled_tasks,
    load_task,
    loads_task,
    parse_task,
)

EXPECTED = {
    "pick_and_place", "pick_and_place_new_goal", "pick_and_place_obstacle",
    "pick_and_raise", "pick_and_raise_obstacle", "object_frame_only",
}


def test_every_bundled_task_loads_and_is_inside_the_conservative_workspace():
    paths = bundled_tasks()
    assert {p.stem for p in paths} == EXPECTED
    for p in paths:
        task = load_task(p)
        assert task.name == p.stem
        if task.kind == "object_frame_only":
            assert len(task.rollouts) == 3
            continue
        assert [ph.name for ph in task.phases] == sorted((ph.name for ph in task.phases), key=PHASES.index)
        start, goal = np.array(task.parcel.start.position), np.array(task.goal.position)
        assert -0.30 <= start[0] <= -0.26 and -0.30 <= goal[0] <= -0.26  # in front of the waist
        assert abs(goal[1] - start[1]) <= 0.16 and goal[2] - start[2] <= 0.08  # reachable
        assert task.physics_steps_per_tick == 5  # 100 Hz control over 2 ms physics steps


def test_bare_names_find_bundled_tasks_and_obstacles_replay_their_events():
    task = load_task("pick_and_place_obstacle")
    ball = task.obstacles[0]
    assert ball.state_at(2.0) == (False, None)
    present, position = ball.state_at(3.0)
    assert present and np.allclose(position, [-0.38, 0.0, -0.02])
    assert task.phase_at(2.1).name == "transport"


def test_move_with_velocity_and_vanish_are_replayed():
    raw = yaml.safe_load(Path(load_task("pick_and_place").source).read_text())
    raw["obstacles"] = [{
        "shape": "box", "size": [0.02, 0.02, 0.02],
        "events": [
            {"t": 1.0, "action": "appear", "position": [0.0, 0.0, 0.1]},
            {"t": 2.0, "action": "move", "velocity": [0.0, 0.1, 0.0]},
            {"t": 3.0, "action": "move", "position": [0.0, 0.0, 0.2]},
            {"t": 4.0, "action": "vanish"},
        ],
    }]
    ob = parse_task(raw, "x.yaml").obstacles[0]
    np.testing.assert_allclose(ob.state_at(2.5)[1], [0.0, 0.05, 0.1])
    np.testing.assert_allclose(ob.state_at(3.5)[1], [0.0, 0.0, 0.2])
    assert ob.state_at(4.0) == (False, None)


@functools.lru_cache(maxsize=1)
def _base_parsed() -> dict:
    return yaml.safe_load(Path(load_task("pick_and_place").source).read_text())


def _base() -> dict:
    return copy.deepcopy(_base_parsed())


def _broken(mutate) -> dict:
    raw = copy.deepcopy(_base())
    mutate(raw)
    return raw


def _set(path: list, value):
    def mutate(raw):
        obj = raw
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value
    return mutate


def _delete(path: list):
    def mutate(raw):
        obj = raw
        for key in path[:-1]:
            obj = obj[key]
        del obj[path[-1]]
    return mutate


def _add_obstacle(events):
    def mutate(raw):
        raw["obstacles"] = [{"shape": "sphere", "size": 0.03, "events": events}]
    return mutate


@pytest.mark.parametrize(
    "mutate, field, words",
    [
        (_delete(["parcel", "mass"]), "parcel.mass", "missing"),
        (_delete(["goal"]), "goal", "missing"),
        (_set(["parcel", "mass"], -1), "parcel.mass", "expected a positive number in kg, got -1"),
        (_set(["parcel", "mass"], "heavy"), "parcel.mass", "positive number"),
        (_set(["parcel", "size"], [0.1, 0.2]), "parcel.size", "3 positive numbers"),
        (_set(["parcel", "mass"], True), "parcel.mass", "positive number"),
        (_set(["control_rate"], float("nan")), "control_rate", "positive number"),
        (_set(["kind"], "juggle"), "kind", "one of ['pick_and_place'"),
        (_set(["phases", 1, "name"], "wiggle"), "phases[1].name", "one of ['approach'"),
        (_set(["phases", 1, "name"], "approach"), "phases[1].name", "in the order"),
        (_set(["phases", 2, "weights", "task_dynamics"], -0.5), "phases[2].weights.task_dynamics", "non-negative"),
        (_set(["phases", 2, "weights", "speed"], 1), "phases[2].weights.speed", "known fields"),
        (_set(["phases", 0, "duration"], 0), "phases[0].duration", "positive number in s"),
        (_set(["physics_step"], 0.003), "control_rate", "whole multiple"),
        (_set(["force_sensing"], "yes"), "force_sensing", "true or false"),
        (_set(["parcel", "start", "position"], [-0.28, -0.07, 0.2]), "parcel.start.position", "resting on the table"),
        (_set(["goal", "orientation"], [1, 1, 0, 0]), "goal.orientation", "unit quaternion"),
        (_set(["colour"], "red"), "colour", "known fields"),
        (_add_obstacle([{"t": 2.0, "action": "appear", "position": [0, 0, 0]},
                        {"t": 1.0, "action": "vanish"}]), "obstacles[0].events[1].t", "strictly increasing"),
        (_add_obstacle([{"t": 2.0, "action": "appear", "position": [0, 0, 0]},
                        {"t": 2.0, "action": "vanish"}]), "obstacles[0].events[1].t", "strictly increasing"),
        (_add_obstacle([{"t": 1.0, "action": "move", "position": [0, 0, 0]}]), "obstacles[0].events[0].action", "'appear' first"),
        (_add_obstacle([{"t": 1.0, "action": "appear"}]), "obstacles[0].events[0].position", "missing"),
        (_add_obstacle([{"t": 1.0, "action": "appear", "position": [0, 0, 0]},
                        {"t": 2.0, "action": "move"}]), "obstacles[0].events[1]", "exactly one of"),
    ],
)
def test_malformed_task_names_the_file_and_the_field(mutate, field, words):
    with pytest.raises(TaskError) as info:
        parse_task(_broken(mutate), "tasks/broken.yaml")
    message = str(info.value)
    assert message.startswith(f"tasks/broken.yaml: field '{field}': expected")
    assert words in message
    assert info.value.field == field and info.value.source == "tasks/broken.yaml"


def test_negative_mass_message_is_exactly_as_documented():
    with pytest.raises(TaskError) as info:
        parse_task(_broken(_set(["parcel", "mass"], -1)), "tasks/foo.yaml")
    assert str(info.value) == "tasks/foo.yaml: field 'parcel.mass': expected a positive number in kg, got -1"


@pytest.mark.parametrize(
    "text",
    [
        "!!python/object/apply:os.system ['echo owned']\n",
        "name: !!python/object:builtins.object {}\n",
        "name: !!python/name:os.system\n",
    ],
)
def test_unsafe_yaml_tags_are_refused_before_anything_is_built(tmp_path, text):
    path = tmp_path / "evil.yaml"
    path.write_text(text)
    with pytest.raises(TaskError) as info:
        load_task(path)
    assert str(info.value).startswith(f"{path}: field '(document)': expected plain YAML")


def test_missing_file_and_non_mapping_documents_are_task_errors(tmp_path):
    with pytest.raises(TaskError, match="existing task file"):
        load_task(tmp_path / "nope.yaml")
    with pytest.raises(TaskError, match="field '\\(document\\)': expected a mapping"):
        loads_task("- 1\n- 2\n", "list.yaml")


_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**30, 10**30), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.sampled_from(["pick_and_place", "sphere", "box", "appear", "move", "vanish", *PHASES]),
)
_values = st.recursive(
    _scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=4),
        st.dictionaries(st.sampled_from(["t", "action", "position", "name", "size", "shape", "events", "weights",
                                         "duration", "velocity", "start", "mass", "top"]), children, max_size=4),
    ),
    max_leaves=12,
)


@st.composite
def _mutated_tasks(draw):
    raw = _base()
    raw["obstacles"] = [{"shape": "sphere", "size": 0.03, "events": [{"t": 1.0, "action": "appear", "position": [0, 0, 0]}]}]
    for _ in range(draw(st.integers(1, 4))):
        # walk to a random container and replace or add one entry with random content
        obj = raw
        for _depth in range(draw(st.integers(0, 3))):
            keys = list(obj) if isinstance(obj, dict) else list(range(len(obj)))
            if not keys:
                break
            child = obj[draw(st.sampled_from(keys))]
            if not isinstance(child, (dict, list)) or not child:
                break
            obj = child
        keys = list(obj) if isinstance(obj, dict) else list(range(len(obj)))
        if keys:
            obj[draw(st.sampled_from(keys))] = draw(_values)
    return raw


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated_tasks())
def test_fuzzed_task_dicts_fail_only_with_task_error(raw):
    try:
        parse_task(raw, "fuzz.yaml")
    except TaskError as exc:
        assert str(exc).startswith("fuzz.yaml: field '")


@settings(max_examples=60, deadline=None)
@given(_values)
def test_arbitrary_documents_fail_only_with_task_error(raw):
    with pytest.raises(TaskError):
        parse_task(raw, "fuzz.yaml")
