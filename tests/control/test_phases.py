"""The phase sequencer (qpdual.control.phases) without a simulator: a plain kinematic loop
(q <- q + dq dt) through pick_and_place's phases, with a scripted palm force."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from qpdual.skills.bundled import ensure_library

# The bundled pick_and_place task's phases, parcel and goal (tasks/pick_and_place.yaml) as
# plain data, and a kinematic loop that stops safely mid-transport on demand.
SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import pinocchio as pin
    from qpdual.control.config import ControllerConfig
    from qpdual.control.phases import PhaseSequencer, PhaseSpec, PhaseWeights, set_palm_forces
    from qpdual.dual_arm.grasp_regulation import GripModel
    from qpdual.skills.library import SkillLibrary

    library = SkillLibrary(sys.argv[1])
    skills = {"task_dynamics": library.load("pick_and_place"), "grasp_force": library.load("hold")}
    W = PhaseWeights
    phases = [PhaseSpec("approach", 1.0, W(0, 0, 0)), PhaseSpec("grasp", 0.5, W(0, 0, 1)),
              PhaseSpec("transport", 2.5, W(1, 1, 1)), PhaseSpec("place", 0.5, W(1, 0, 1)),
              PhaseSpec("release", 0.5, W(0, 0, 0)), PhaseSpec("retreat", 1.0, W(0, 0, 0))]
    size, start, goal = (0.12, 0.24, 0.10), (-0.28, -0.07, -0.03), (-0.28, 0.07, -0.03)
    grip = GripModel(friction=1.0, torsional_friction=0.03, lever=0.0, max_force=40.0, stiffness=6000.0,
                     declared_load=0.3 * (9.81 + 1.5), declared_half_width=0.12)

    def run(stop_at=None, extra=0.0):
        seq = PhaseSequencer(phases, skills, start_position=start, goal_position=goal, parcel_size=size,
                             grip=grip, force_sensing=True, config=ControllerConfig(dt=0.01))
        model = seq.robot.build_model(); data = model.createData()
        frames = [model.getFrameId(seq.robot.hand_frame(s)) for s in ("left", "right")]
        def hands(q):
            pin.framesForwardKinematics(model, data, q)
            return [data.oMf[f].homogeneous.copy() for f in frames]
        q, dq = seq.q_start.copy(), np.zeros_like(seq.q_start)
        sensors, forces = {}, np.zeros(2)
        order, weights, stopped_at, object_at_stop = [], {}, None, None
        n = int(round((stop_at + extra if stop_at is not None else seq.duration) / seq.dt)) + 1
        for tick in range(n):
            t = tick * seq.dt
            if stop_at is not None and stopped_at is None and t >= stop_at - 1e-9:
                seq.safe_stop(t, "remote_stop", "test")
                stopped_at = hands(q)
                object_at_stop = seq.controller.object_reference[0]
            entered = seq.advance(t)
            if entered is not None:
                order.append(entered)
                c = seq.controller
                weights[entered] = [[w for _, w in c.absolute], [w for _, w in c.relative],
                                    seq.transport.avoidance_weight]
            # scripted palms: no contact while open, the squeeze's set-point while holding
            forces[:] = seq.grasp_regulator.commanded_force if seq.holding else 0.0
            set_palm_forces(sensors, forces, True)
            command, status, phase = seq.step(t, q, dq, sensors)
            q, dq = command.position.copy(), command.velocity.copy()
            if tick == int(round(4.5 / seq.dt)) - 1:
                end_of_place = seq.controller.object_reference[0]
        out = {"order": order, "weights": weights, "phase": phase,
               "stopped": None if seq.stopped is None else seq.stopped.to_json()}
        if stop_at is not None:
            (L0, R0), (L1, R1) = stopped_at, hands(q)
            rel0, rel1 = np.linalg.solve(L0, R0), np.linalg.solve(L1, R1)
            out["chain_position"] = float(np.linalg.norm(rel1[:3, 3] - rel0[:3, 3]))
            out["chain_angle"] = float(np.linalg.norm(pin.log3(rel0[:3, :3].T @ rel1[:3, :3])))
            out["object_drift"] = float(np.linalg.norm(seq.controller.object_reference[0] - object_at_stop))
            out["hands_drift"] = float(max(np.linalg.norm(L1[:3, 3] - L0[:3, 3]), np.linalg.norm(R1[:3, 3] - R0[:3, 3])))
        else:
            out["place_error"] = float(np.linalg.norm(end_of_place - np.asarray(goal)))
        return out

    print(json.dumps({"full": run(), "stop": run(stop_at=2.5, extra=1.0), "mujoco": "mujoco" in sys.modules}))
""")


@pytest.fixture(scope="module")
def sequenced(tmp_path_factory):
    library = ensure_library(tmp_path_factory.mktemp("phase_skills"), ["pick_and_place", "hold"])
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(library.folder)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_sequencer_runs_without_mujoco(sequenced):
    assert sequenced["mujoco"] is False


def test_phases_come_in_order_with_their_merge_weights(sequenced):
    full = sequenced["full"]
    assert full["order"] == ["approach", "grasp", "transport", "place", "release", "retreat"]
    # [absolute (transport, retreat)], [relative (grasp, scripted opening)], avoidance weight
    assert full["weights"] == {
        "approach": [[0, 0], [0, 1], 0], "grasp": [[0, 0], [1, 0], 0], "transport": [[1, 0], [1, 0], 1],
        "place": [[1, 0], [1, 0], 0], "release": [[0, 0], [0, 1], 0], "retreat": [[0, 1], [0, 0], 0]}
    assert full["stopped"] is None and full["phase"] == "retreat"
    assert full["place_error"] < 5e-3  # the object reference reached the goal by the end of place


def test_a_safe_stop_on_demand_holds_the_closed_chain(sequenced):
    stop = sequenced["stop"]
    assert stop["order"] == ["approach", "grasp", "transport"]  # no phase after the stop
    assert stop["phase"] == "transport"
    assert stop["stopped"]["reason"] == "remote_stop" and stop["stopped"]["phase"] == "transport"
    assert stop["object_drift"] < 1e-9  # the absolute skills halted
    assert stop["chain_position"] < 1e-3 and stop["chain_angle"] < 0.2 * 3.141592653589793 / 180
