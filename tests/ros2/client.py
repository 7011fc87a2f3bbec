"""A test client node, run as its own process: ``python client.py SCENARIO OUT.json``.

Scenarios:

- ``listen SECONDS``: until the joint states stop, record the joint states, commands and controller statuses seen (times
  of receipt on the steady clock), for the watchdog test (the test kills the sim meanwhile);
- ``boundary``: act as the robot toward a controller: publish joint states at a posture
  away from the task's start, with malformed messages in between, call the services, and
  record what the controller commands;
- ``inject``: put an obstacle into the sim's scene over its injection topic mid-run.
"""

from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from qpdual.robot import icub


class Client:
    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("qpdual_test_client")
        self.exec = SingleThreadedExecutor()
        self.exec.add_node(self.node)
        self.commands: list[tuple[float, list[float]]] = []
        self.joint_states: list[float] = []
        self.statuses: list[tuple[float, dict]] = []
        self.positions: list[list[float]] = []  # of each joint state (as sent: the sim's JOINT_NAMES order)
        self.node.create_subscription(Float64MultiArray, "/qpdual/joint_commands",
                                      lambda m: self.commands.append((time.monotonic(), list(m.data))), 100)
        self.node.create_subscription(JointState, "/joint_states", self._on_state, 100)
        self.node.create_subscription(String, "/qpdual_controller/status",
                                      lambda m: self.statuses.append((time.monotonic(), json.loads(m.data))), 100)

    def _on_state(self, msg: JointState) -> None:
        self.joint_states.append(time.monotonic())
        self.positions.append(list(msg.position))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exec.spin_once(timeout_sec=0.005)

    def call(self, name: str, timeout: float = 10.0, idle=None) -> dict:
        """Call a Trigger service; ``idle()`` runs every 10 ms meanwhile (keep the states coming)."""
        client = self.node.create_client(Trigger, name)
        end = time.monotonic() + timeout
        while not client.service_is_ready() and time.monotonic() < end:
            self.spin(0.01)
            idle and idle()
        future = client.call_async(Trigger.Request())
        while not future.done() and time.monotonic() < end:
            self.spin(0.01)
            idle and idle()
        if not future.done():
            return {"success": None, "message": "no answer"}
        return {"success": future.result().success, "message": future.result().message}


def listen(seconds: float) -> dict:
    """Listen until the joint states, once seen, stopped 2 s ago (or ``seconds`` passed)."""
    c = Client()
    end = time.monotonic() + seconds
    ready = False
    while time.monotonic() < end and not (c.joint_states and time.monotonic() - c.joint_states[-1] > 2.0):
        c.spin(0.1)
        if not ready and c.joint_states and c.commands:
            ready = True
            print("listening: joint states and commands seen", flush=True)
    return {"commands": [t for t, _ in c.commands], "joint_states": c.joint_states,
            "command_data": [d for _, d in c.commands], "positions": c.positions,
            "statuses": [(t, s.get("state"), s.get("reason")) for t, s in c.statuses]}


def boundary() -> dict:
    c = Client()
    pub = c.node.create_publisher(JointState, "/joint_states", 10)
    obstacles = c.node.create_publisher(MarkerArray, "/qpdual/obstacles", 10)
    q = [float(v) for v in icub.nominal_configuration()]
    q[4] += 0.1  # away from the task's pre-grasp posture
    names = list(icub.JOINT_NAMES)
    stamp = [1.0]
    out: dict = {"q": q}

    def send(name=None, position=None, velocity=None, dt: float = 0.01) -> None:
        msg = JointState()  # stamped with the wall clock (the controller compares it with its own)
        stamp[0] = stamp[0] + dt if dt < 0 else max(time.time(), stamp[0] + 1e-6)
        sec = int(math.floor(stamp[0]))
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, int(round((stamp[0] - sec) * 1e9))
        msg.name = names[::-1] + ["l_thumb_oppose"] if name is None else name  # any order, an extra joint
        msg.position = (q[::-1] + [0.3]) if position is None else position
        msg.velocity = [] if velocity is None else velocity
        pub.publish(msg)

    def feed(seconds: float) -> None:  # good states at 100 Hz
        for _ in range(int(round(seconds / 0.01))):
            send()
            c.spin(0.01)

    end = time.monotonic() + 60  # wait for the controller (commands published, states subscribed)
    while (c.node.count_publishers("/qpdual/joint_commands") == 0
           or pub.get_subscription_count() < 2) and time.monotonic() < end:
        c.spin(0.05)
    c.spin(0.3)
    feed(0.3)
    out["first_commands"] = [d for _, d in c.commands[:3]]
    out["start"] = c.call("/qpdual_controller/start", idle=send)
    c.spin(0.3)  # the commands of the good states all in (the watchdog trips meanwhile)
    n_before = len(c.commands)
    bad = [
        dict(name=names[1:], position=q[1:]),                     # a missing joint
        dict(name=names + names[:1], position=q + q[:1]),         # a repeated joint
        dict(name=names, position=q[:-1]),                        # wrong length
        dict(name=names, position=q[:3] + [math.nan] + q[4:]),    # NaN
        dict(name=names, position=q, velocity=[0.0] * 5),         # velocity of the wrong length
    ]
    for kwargs in bad:
        send(**kwargs)
        c.spin(0.02)
    c.spin(0.1)
    out["commands_during_bad"] = len(c.commands) - n_before
    out["status_after_bad"] = c.statuses[-1][1] if c.statuses else None
    send()  # a good state, then one stamped before it
    c.spin(0.05)
    n_before = len(c.commands)
    send(dt=-0.005)
    c.spin(0.05)
    out["commands_after_old_stamp"] = len(c.commands) - n_before
    marker = Marker()
    marker.header.frame_id = "world"
    marker.type, marker.action = Marker.SPHERE, Marker.ADD
    marker.scale.x = marker.scale.y = marker.scale.z = 0.1
    obstacles.publish(MarkerArray(markers=[marker]))
    n_before = len(c.commands)
    feed(0.3)
    out["commands_after_bad"] = [d for _, d in c.commands[n_before:]]
    out["last_status"] = c.statuses[-1][1] if c.statuses else None
    n_before = len(c.commands)
    out["home"] = c.call("/qpdual_controller/home", idle=send)
    feed(1.0)  # the controller homes while states keep coming
    out["homing_commands"] = [d for _, d in c.commands[n_before:]]
    return out


def inject() -> dict:
    """At simulated t = 1 s put a sphere into the sim's scene over its injection topic (and
    try one in the wrong frame); follow the controller's status until the sim stops."""
    from rosgraph_msgs.msg import Clock

    c = Client()
    clock: list[float] = []
    c.node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec + 1e-9 * m.clock.nanosec), 10)
    pub = c.node.create_publisher(MarkerArray, "/qpdual/sim/inject_obstacles", 10)

    def sphere(frame: str) -> MarkerArray:
        m = Marker()
        m.header.frame_id = frame
        m.ns, m.id, m.type, m.action = "test", 7, Marker.SPHERE, Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = -0.28, -0.45, 0.0  # behind the motion, far
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 0.06
        return MarkerArray(markers=[m])

    print("waiting for the simulated clock", flush=True)
    end = time.monotonic() + 120
    while not (clock and clock[-1] >= 1.0) and time.monotonic() < end:
        c.spin(0.01)
    pub.publish(sphere("world"))
    pub.publish(sphere("root_link"))
    injected_at = clock[-1] if clock else None
    while time.monotonic() < end and not (c.joint_states and time.monotonic() - c.joint_states[-1] > 2.0):
        c.spin(0.05)
    return {"injected_at": injected_at, "obstacles_seen": max((s.get("obstacles", 0) for _, s in c.statuses), default=0)}


if __name__ == "__main__":
    scenario, path = sys.argv[1], sys.argv[-1]
    result = {"listen": lambda: listen(float(sys.argv[2])), "boundary": boundary, "inject": inject}[scenario]()
    with open(path, "w") as f:
        json.dump(result, f)
