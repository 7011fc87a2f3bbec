"""The controller and the MuJoCo sim as real ROS 2 nodes, each in its own process.

A test client (tests/ros2/client.py, also its own process) plays the robot or listens. All
processes run in a network namespace holding only loopback (conftest.py).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from qpdual.robot import icub

TASK = "pick_and_place_obstacle"
DT = 0.01


def wait(p: subprocess.Popen, timeout: float, procs, name: str) -> int:
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail(f"{name} did not finish in {timeout} s:\n{procs.output(name)[-3000:]}")


def wait_for_line(procs, name: str, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in procs.output(name):
            return
        if procs.running[name].poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f"{name} never printed {text!r}:\n{procs.output(name)[-3000:]}")


def test_node_processes_run_in_a_network_namespace_that_holds_only_loopback(netns, processes):
    if netns is None:  # not root: then discovery is all that keeps traffic on this machine
        assert processes.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        pytest.skip("cannot create a network namespace here (not root); discovery restricted to localhost")
    links = subprocess.run(processes.command(["ip", "-o", "link"]), capture_output=True, text=True, check=True)
    names = [line.split(":")[1].strip() for line in links.stdout.strip().splitlines()]
    assert names == ["lo"]
    assert "UP" in links.stdout.split("<")[1].split(">")[0].split(",")
    assert processes.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


@pytest.mark.parametrize("robot", ["icub", "icub-official"])
def test_pick_and_place_with_an_obstacle_over_topics_gives_the_in_process_metrics(processes, skill_library, tmp_path,
                                                                                 robot):
    """Both nodes on the robot description given (the official iCub model too)."""
    from qpdual.evaluation.metrics import read_metrics_json
    from qpdual.sim.closed_loop import RunOptions
    from qpdual.sim.runner import run_task

    out = tmp_path / "over_ros2"
    controller = processes.qpdual("controller", "controller", "--task", TASK, "--library", str(skill_library),
                                  "--tick", "joint_state", "--use-sim-time", "--autostart", "--robot", robot)
    sim = processes.qpdual("sim", "sim", TASK, "--library", str(skill_library), "--out", str(out), "--robot", robot)
    in_process = run_task(TASK, skill_library, out=None,  # meanwhile, the same task in process
                          options=RunOptions(robot=robot)).metrics
    code = wait(sim, 180, processes, "sim")
    printed = processes.output("sim")
    assert code == 0, printed[-3000:]
    assert "SUCCESS, all metrics passed" in printed
    assert "0 ticks without a fresh command" in printed
    over = read_metrics_json(out / "metrics.json")
    assert over.success and in_process.success
    # lockstep over topics: the same physics, the same controller inputs, the same run
    for name, tolerance in (("goal_position_error", 1e-6), ("goal_angle_error", 1e-6), ("min_clearance", 1e-6),
                            ("force_in_band_fraction", 1e-9), ("chain_position_error_max", 1e-6),
                            ("chain_angle_error_max", 1e-6), ("slip_max", 1e-6), ("joint_margin_min", 1e-6)):
        assert abs(over[name].value - in_process[name].value) <= tolerance, name
    # the controller node's own compute time per tick is what the report's tick time shows
    assert 0 < over["tick_time_median"].value < DT
    assert controller.poll() is None  # still up, holding, after the sim ended
    assert json.loads((out / "run.json").read_text())["metadata"]["extra"]["robot"] == robot


def test_controller_stops_commanding_within_three_ticks_of_the_sim_being_killed_and_says_why(processes,
                                                                                           skill_library):
    sim = processes.qpdual("sim", "sim", TASK, "--library", str(skill_library), "--realtime", "--duration", "60")
    processes.qpdual("controller", "controller", "--task", TASK, "--library", str(skill_library), "--autostart")
    result = Path(processes.folder / "listen.json")
    client = processes.client("listen", "listen", "120", str(result))
    wait_for_line(processes, "listen", "listening", 120)
    time.sleep(2.0)  # the pick-and-place is running, commanded
    sim.kill()
    sim.wait()
    wait(client, 60, processes, "listen")
    seen = json.loads(result.read_text())
    last_state = max(seen["joint_states"])
    before = [t for t in seen["commands"] if t <= last_state]
    after = [t for t in seen["commands"] if t > last_state]
    gaps = np.diff(seen["joint_states"])
    context = (f"{len(after)} commands after the last joint state at {last_state:.3f}: "
               f"{[round(t - last_state, 4) for t in after]}; joint-state gaps max {gaps.max():.3f} s")
    assert len(before) > 50, "the controller was commanding the running sim; " + context
    assert len(after) <= 3, context
    stale = [(t, reason) for t, state, reason in seen["statuses"] if state == "stale" and t > last_state]
    assert stale and stale[0][0] - last_state <= 6 * DT, "the stop is reported within a few ticks; " + context
    assert "stale_joint_states" in stale[0][1]
    assert "watchdog: stale_joint_states" in processes.output("controller")


def test_restarted_controller_resumes_from_the_measured_state_without_a_jump(processes, skill_library):
    """Kill the controller mid-transport (the servos hold its last command), start another:
    it commands the measured posture first, not the task's start or a stale reference."""
    params = processes.folder / "controller.yaml"  # a lenient watchdog: a late state must not abort the task here
    params.write_text(f"qpdual_controller:\n  ros__parameters:\n    task: {TASK}\n    library: {skill_library}\n"
                      f"    autostart: true\n    watchdog_ticks: 10\n")
    processes.qpdual("sim", "sim", TASK, "--library", str(skill_library), "--realtime", "--duration", "60")
    first = processes.qpdual("first", "controller", "--params", str(params))
    result = Path(processes.folder / "listen.json")
    client = processes.client("listen", "listen", "120", str(result))
    wait_for_line(processes, "listen", "listening", 120)
    # 2 s after the task started (not after the listener: on a loaded machine the first
    # node's start-up can outlast a fixed wait, and it was killed before the arms moved)
    wait_for_line(processes, "first", "autostart: running", 120)
    time.sleep(2.0)  # mid-transport
    first.kill()
    first.wait()
    killed = time.monotonic()
    processes.qpdual("second", "controller", "--params", str(params))
    wait_for_line(processes, "second", "joint states received", 120)
    time.sleep(3.0)
    processes.running["sim"].terminate()
    wait(client, 60, processes, "listen")
    seen = json.loads(result.read_text())
    times = np.array(seen["commands"])
    data = np.array(seen["command_data"])
    old, new = data[times <= killed], data[times > killed]
    assert len(old) > 50 and len(new) > 20
    states, positions = np.array(seen["joint_states"]), np.array(seen["positions"])
    measured = positions[np.searchsorted(states, times[times > killed][0]) - 1]  # the robot when it restarted
    assert np.max(np.abs(new[0] - measured)) <= 2e-3  # rad: the measured posture (it settles meanwhile)
    assert np.max(np.abs(new[0] - old[-1])) <= 0.02  # the servo error of the held command, no more
    assert np.max(np.abs(np.diff(new, axis=0))) <= 2e-3  # then holds (re-seeded only if the watchdog trips)
    assert np.max(np.abs(new[0] - old[0])) > 0.02  # (the arms had moved away from the task's start)
    assert "autostart: the robot is" in processes.output("second")


def test_obstacle_injected_on_the_sim_topic_enters_the_scene_and_reaches_the_controller(processes, skill_library,
                                                                                       tmp_path):
    out = tmp_path / "injected"
    result = Path(processes.folder / "inject.json")
    client = processes.client("inject", "inject", str(result))  # up first: it injects at t = 1 s
    wait_for_line(processes, "inject", "waiting for the simulated clock", 60)
    processes.qpdual("controller", "controller", "--task", TASK, "--library", str(skill_library), "--tick",
                     "joint_state", "--use-sim-time", "--autostart", "--max-obstacles", "2")
    sim = processes.qpdual("sim", "sim", TASK, "--library", str(skill_library), "--out", str(out),
                           "--inject-slots", "1")
    code = wait(sim, 180, processes, "sim")
    wait(client, 60, processes, "inject")
    seen = json.loads(result.read_text())
    printed = processes.output("sim")
    assert "obstacle events: 2" in printed  # the task's own, and the injected one
    assert "inject_obstacles: markers[0].header.frame_id: expected 'root_link', got 'world'" in printed
    assert seen["obstacles_seen"] == 2  # both perceived by the controller over its obstacle topic
    # injected during the run (6 s): the sim in lockstep outruns the client's /clock reading by
    # seconds on a busy machine (5.8 s seen in CI), so only the order is a property
    assert 1.0 <= seen["injected_at"] < 6.0
    # behind the motion and far from it, the injected sphere leaves the task a success
    assert code == 0 and "SUCCESS, all metrics passed" in printed


@pytest.fixture(scope="module")
def boundary(netns, skill_library, tmp_path_factory):
    """A controller whose robot is the test client: states away from the task's start,
    malformed messages in between, the start and home services called."""
    from ros2_rig import Processes

    procs = Processes(netns, tmp_path_factory.mktemp("boundary"))
    try:
        params = procs.folder / "controller.yaml"  # the parameter-file path, as a user would
        params.write_text(f"qpdual_controller:\n  ros__parameters:\n    task: {TASK}\n"
                          f"    library: {skill_library}\n    tick: joint_state\n    autostart: true\n"
                          f"    watchdog_ticks: 10\n")  # 100 ms: the client's own pauses on a loaded machine
        procs.qpdual("controller", "controller", "--params", str(params))
        result = procs.folder / "boundary.json"
        client = procs.client("boundary", "boundary", str(result))
        wait(client, 120, procs, "boundary")
        yield json.loads(result.read_text()), procs.output("controller")
    finally:
        procs.stop_all()


def test_first_command_of_a_started_controller_is_the_measured_posture_so_a_restart_does_not_jump(boundary):
    seen, _ = boundary
    q = np.array(seen["q"])  # JOINT_NAMES order; the client sent it reversed, with an extra joint
    assert len(seen["first_commands"]) == 3
    for command in seen["first_commands"]:
        assert np.max(np.abs(np.array(command) - q)) <= 1e-12


def test_start_is_refused_away_from_the_task_start_posture(boundary):
    seen, log = boundary
    assert seen["start"]["success"] is False
    assert "from the task's start posture" in seen["start"]["message"] and "home first" in seen["start"]["message"]
    assert "autostart: the robot is" in log


def test_malformed_joint_states_are_rejected_naming_the_field_and_never_reach_the_controller(boundary):
    seen, log = boundary
    assert seen["commands_during_bad"] == 0
    for text in ("/joint_states: name: missing joints ['torso_pitch']", "/joint_states: name: joint 'torso_pitch' "
                 "appears twice", "/joint_states: position: expected 17 values (one per name), got 16",
                 f"/joint_states: position[{icub.JOINT_NAMES[3]}]: not finite",
                 "/joint_states: velocity: expected 0 or 17 values", "/joint_states: header.stamp: not later"):
        assert text in log, text
    assert seen["commands_after_old_stamp"] == 0
    # rejected messages are not fresh states: the watchdog stopped the commands meanwhile
    assert seen["status_after_bad"]["state"] == "stale"
    assert set(seen["last_status"]["rejected"]) >= {"name", "position", "velocity", "header.stamp",
                                                    f"position[{icub.JOINT_NAMES[3]}]"}


def test_the_controller_node_freezes_its_start_up_heap_before_ticking(boundary):
    """The models, skills and ROS objects loaded at start-up are out of the garbage
    collector's reach (a full collection over them took 23 ms here: two missed 100 Hz
    ticks); the status says how many."""
    seen, _ = boundary
    assert seen["last_status"]["frozen_objects"] > 20_000


def test_obstacle_marker_in_another_frame_is_rejected_naming_the_field(boundary):
    _, log = boundary
    assert "/qpdual/obstacles: markers[0].header.frame_id: expected 'root_link', got 'world'" in log


def test_commands_resume_at_the_measured_posture_when_good_states_return(boundary):
    seen, _ = boundary
    q = np.array(seen["q"])
    assert len(seen["commands_after_bad"]) >= 20
    assert all(np.max(np.abs(np.array(c) - q)) <= 1e-12 for c in seen["commands_after_bad"])
    assert all(math.isfinite(v) for c in seen["commands_after_bad"] for v in c)


def test_home_moves_to_the_task_start_posture_without_a_jump(boundary):
    from qpdual.ros2.sequencer import HOMING_SPEED

    seen, _ = boundary
    assert seen["home"]["success"] is True, seen["home"]
    commands = np.array([seen["commands_after_bad"][-1]] + seen["homing_commands"])
    assert len(commands) > 50
    steps = np.abs(np.diff(commands, axis=0))
    # the motion is timed on the joint states' stamps, which the client sends every 10 ms
    # or a little later on a loaded machine: at most the homing speed over two periods
    assert steps.max() <= HOMING_SPEED * 2 * DT  # rad per tick
    assert steps[0].max() <= 1e-4  # it starts at rest from the held posture
    assert steps.max() > 0.1 * HOMING_SPEED * DT  # and it does move


def test_process_started_without_the_loader_path_reexecutes_itself_once_and_runs_rclpy(ros2_available, tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "QPDUAL_ROS2_LOADER_PATH")}
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # the ros-wheels-bootstrapper's own re-exec: off
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env["ROS_DOMAIN_ID"] = "LOCALHOST", "101"
    code = ("import os, sys; print('start', flush=True); from qpdual.ros2.env import reexec_with_ros_libraries; "
            "reexec_with_ros_libraries(); import rclpy; rclpy.init(); n = rclpy.create_node('probe'); "
            "print('ok', os.environ['QPDUAL_ROS2_LOADER_PATH'], flush=True); rclpy.shutdown()")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["start", "start", "ok", "1"]  # one re-exec, then the node
