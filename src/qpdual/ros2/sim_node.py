"""``qpdual ros2 sim``: the MuJoCo iCub scene as a ROS 2 robot.

The in-process closed loop (:class:`qpdual.sim.closed_loop.ClosedLoop`, its physics, its
obstacle schedule, its monitors and its log) runs unchanged, with its controller replaced by
:class:`RemoteController`: each tick that object publishes what the robot measures and
waits for the controller's command over topics. So the physics, the measurements and the
report are exactly those of ``qpdual run``; only the controller is elsewhere.

Publishes: ``/clock`` (``rosgraph_msgs/Clock``, the simulated time; lockstep only),
``joint_states`` (``sensor_msgs/JointState``: measured positions and velocities, stamped
with the simulated time, or in ``realtime`` with the wall clock), ``left_palm/wrench`` and
``right_palm/wrench`` (``geometry_msgs/WrenchStamped``, frames ``l_hand``/``r_hand``: the
palm's normal contact force on ``force.z``, N), ``/qpdual/parcel_pose``
(``geometry_msgs/PoseStamped``, root_link), ``/qpdual/obstacles``
(``visualization_msgs/MarkerArray``: the obstacles present in the scene, as a perception
module would report them: on a change and every 50 ticks; transient local). Consumes
``/qpdual/joint_commands`` (and ``/qpdual/joint_velocity_commands``)
``std_msgs/Float64MultiArray`` in the robot description's ``joint_names`` order, checked
(length, finite) before they reach the servos; and, with ``inject_slots``,
``/qpdual/sim/inject_obstacles`` (``visualization_msgs/MarkerArray``, spheres and cubes in
root_link): obstacles put into the scene from outside, logged like the task's own.

Pacing: ``lockstep`` (the default) waits for the command of each tick before stepping the
physics (up to ``lockstep_timeout`` s of wall time, then the servos keep the last command
and the tick counts as missed); ``realtime`` steps at wall-clock rate with whatever command
arrived last. A tick without a fresh command holds the last position with zero velocity.
When the controller stops commanding for good the robot holds its last command to the end of
the task (a real servo would too).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from qpdual.control.controller import Command, ControlStatus, StatusCode
from qpdual.ros2.env import freeze_startup_heap
from qpdual.ros2.messages import (
    MARKER_CUBE,
    MARKER_DELETEALL,
    MARKER_SPHERE,
    MessageRejected,
    ObstacleTable,
    matrix_to_quaternion_xyzw,
    quaternion_xyzw_to_matrix,
)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class InjectedObstacle:
    """A scene obstacle slot driven from the ``/qpdual/sim/inject_obstacles`` topic.

    It stands in the task's obstacle list beside the scheduled ones, with the same
    ``shape``, ``size`` and ``state_at(t)`` (present, position), so the closed loop places,
    moves, removes and logs it exactly as a scheduled obstacle."""

    def __init__(self, index: int) -> None:
        self.name = f"injected_{index}"
        self.shape, self.size = "sphere", (0.05,)
        self.events: tuple = ()  # no schedule: the topic moves it
        self.present = False
        self.position = np.zeros(3)

    def state_at(self, t: float) -> tuple[bool, np.ndarray | None]:
        return (True, self.position.copy()) if self.present else (False, None)


class RemoteController:
    """What :meth:`ClosedLoop.run` calls as its controller: the robot's side of the topics.

    ``step`` publishes the measured state of the tick and returns the controller's command;
    ``object_reference`` and ``references`` are the controller's published frames (the loop
    logs the desired pose and measures the closed chain in them); ``set_weights`` is the
    controller's business and does nothing here.
    """

    def __init__(self, node: "SimNode", loop: Any, *, lockstep: bool, timeout: float) -> None:
        self.node, self.loop = node, loop
        self.lockstep, self.timeout = lockstep, timeout
        position, rotation = loop.controller.object_reference
        self._object = (position, rotation)
        self.references = loop.controller.references.copy()
        self.relative = [(None, 0.0)]
        n = loop.robot.n_joints
        self.q = np.empty(n)
        self.dq = np.empty(n)
        self.forces = np.zeros(2)
        self.command = Command(np.zeros(n), loop.q_start.copy())
        self.status = ControlStatus(StatusCode.OK, "no controller status yet", (), *([0.0] * 6))
        self._zero = np.zeros(n)
        self.compute: list[float] = []   # the controller's compute time reported for each tick
        self.round_trip: list[float] = []
        self.missed = 0
        self._stop_sent = False

    @property
    def object_reference(self) -> tuple[np.ndarray, np.ndarray]:
        return self._object[0].copy(), self._object[1].copy()

    def set_weights(self, absolute=None, relative=None) -> None:
        pass

    def set_parcel(self, size, parcel_in_left_hand=None) -> None:
        """The controller node declares the held parcel itself, from ``/qpdual/parcel_pose``."""

    def step(self, q, dq, sensors, t: float):
        node, loop = self.node, self.loop
        if loop.stopped is not None and not self._stop_sent:
            self._stop_sent = True
            node.request_stop(f"{loop.stopped.reason}: {loop.stopped.detail}")
        loop.scene.joint_positions(out=self.q)
        loop.scene.joint_velocities(out=self.dq)
        loop.force_sensor.read(out=self.forces)
        start = time.perf_counter()
        seen = node.commands_received
        seen_frames, seen_status = node.frames_received, node.statuses_received
        node.publish_tick(t, self.q, self.dq, self.forces)
        if self.lockstep:
            # the command, and the status and frames published with it (same tick)
            deadline = start + self.timeout
            while (node.commands_received == seen or node.frames_received == seen_frames
                   or node.statuses_received == seen_status) and time.perf_counter() < deadline and rclpy.ok():
                node.spinner.spin_once(timeout_sec=0.002)
            if node.commands_received == seen:
                self.missed += 1
        else:
            node.pace(t)
            if node.commands_received == seen:
                self.missed += 1
        self.round_trip.append(time.perf_counter() - start)
        self.compute.append(node.last_compute)
        if node.command is not None and node.commands_received != seen:
            # a fresh command, with the velocity feed-forward received with it
            self.command = Command(node.velocity.copy(), node.command)
        elif node.command is not None:
            # none this tick: the servos hold the last position at rest (a stale velocity
            # feed-forward would make the arms creep while the controller is away)
            self.command = Command(self._zero, node.command)
        if node.status is not None:
            self.status = node.status
        return self.command, self.status


class SimNode(Node):
    def __init__(self, loop: Any, *, realtime: bool = False, prefix: str = "/qpdual") -> None:
        super().__init__("qpdual_sim")
        self.loop = loop
        self.spinner = SingleThreadedExecutor()
        self.spinner.add_node(self)
        self.realtime = realtime
        self.commands_received = self.frames_received = self.statuses_received = 0
        self.rejected = 0
        self.command: np.ndarray | None = None
        self.status: ControlStatus | None = None
        self.last_compute = math.nan
        robot = loop.robot
        self.n = n = robot.n_joints
        self.velocity = np.zeros(n)
        self._wall0: float | None = None
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.js_pub = self.create_publisher(JointState, "/joint_states", 10)
        self.wrench_pubs = (self.create_publisher(WrenchStamped, "/left_palm/wrench", 10),
                            self.create_publisher(WrenchStamped, "/right_palm/wrench", 10))
        self.parcel_pub = self.create_publisher(PoseStamped, f"{prefix}/parcel_pose", 10)
        self.obstacle_pub = self.create_publisher(MarkerArray, f"{prefix}/obstacles", LATCHED)
        self.create_subscription(Float64MultiArray, f"{prefix}/joint_commands", self._on_command, 10)
        self.create_subscription(Float64MultiArray, f"{prefix}/joint_velocity_commands", self._on_velocity, 10)
        self.create_subscription(String, "/qpdual_controller/status", self._on_status, 10)
        self.create_subscription(PoseArray, "/qpdual_controller/frames", self._on_frames, 10)
        self.stop_client: Any = self.create_client(Trigger, "/qpdual_controller/stop")
        #: injected obstacles: the slots after the task's own, and the markers' table
        first = len(loop.task.obstacles) - sum(isinstance(o, InjectedObstacle) for o in loop.task.obstacles)
        self.injected = [o for o in loop.task.obstacles if isinstance(o, InjectedObstacle)]
        self._first_injected = first
        self.injections = ObstacleTable(robot.root_frame, len(self.injected), f"{prefix}/sim/inject_obstacles")
        self._injected_keys: dict[tuple[str, int], int] = {}
        self.create_subscription(MarkerArray, f"{prefix}/sim/inject_obstacles", self._on_inject, 10)
        self._js = JointState()
        self._js.name = list(robot.joint_names)
        self._wrenches = (WrenchStamped(), WrenchStamped())
        self._wrenches[0].header.frame_id = robot.hand_frame("left")
        self._wrenches[1].header.frame_id = robot.hand_frame("right")
        self._parcel = PoseStamped()
        self._parcel.header.frame_id = robot.root_frame
        self._clock_msg = Clock()
        self._obstacles_seen: tuple | None = None
        self._obstacle_ticks = 0

    # ------------------------------------------------------------------ inputs
    def _on_command(self, msg: Float64MultiArray) -> None:
        q = np.asarray(msg.data, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            self.rejected += 1
            self.get_logger().error(f"rejected a command on joint_commands: data: expected {self.n} finite "
                                    f"joint positions (rad, the robot's joint order), got {q.size} values"
                                    f"{'' if q.shape != (self.n,) else ' with NaN/inf'}")
            return
        self.command = q
        self.commands_received += 1

    def _on_inject(self, msg: MarkerArray) -> None:
        """Obstacles put into the scene from outside (checked as the controller checks its
        perception input; a bad array is rejected whole, with the field named)."""
        try:
            self.injections.apply(msg)
        except MessageRejected as error:
            self.get_logger().error(f"rejected an obstacle injection on {error}")
            return
        items = self.injections.items
        for key in [k for k in self._injected_keys if k not in items]:
            self.injected[self._injected_keys.pop(key)].present = False
        for key, ob in items.items():
            if key not in self._injected_keys:
                free = next(i for i in range(len(self.injected)) if i not in self._injected_keys.values())
                self._injected_keys[key] = free
            slot = self._injected_keys[key]
            target = self.injected[slot]
            if target.present and (target.shape != ob.shape or tuple(target.size) != tuple(ob.size)):
                self.loop.scene.remove_obstacle(self._first_injected + slot)  # re-appears reshaped
            target.shape, target.size = ob.shape, tuple(ob.size)  # type: ignore[assignment]  # (ob's size)
            target.position[:] = ob.position
            target.present = True

    def _on_velocity(self, msg: Float64MultiArray) -> None:
        dq = np.asarray(msg.data, dtype=float)
        if dq.shape == (self.n,) and np.all(np.isfinite(dq)):
            self.velocity[:] = dq

    def _on_status(self, msg: String) -> None:
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return
        self.statuses_received += 1
        self.last_compute = float(doc.get("compute_s", math.nan))
        if "code" in doc:
            errors = doc.get("errors", {})
            self.status = ControlStatus(StatusCode(int(doc["code"])), str(doc.get("message", "")),
                                        tuple(doc.get("culprits", ())),
                                        *(float(errors.get(k, 0.0)) for k in (
                                            "left_position", "left_orientation", "right_position",
                                            "right_orientation", "relative_position", "relative_orientation")))

    def _on_frames(self, msg: PoseArray) -> None:
        if len(msg.poses) != 3:
            return
        remote = self.loop.controller
        if not isinstance(remote, RemoteController):
            return
        self.frames_received += 1
        o, left, right = msg.poses
        R = quaternion_xyzw_to_matrix(o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)
        remote._object = (np.array([o.position.x, o.position.y, o.position.z]), R)
        remote.references.left_position = [left.position.x, left.position.y, left.position.z]
        remote.references.right_position = [right.position.x, right.position.y, right.position.z]

    def request_stop(self, why: str) -> None:
        self.get_logger().warning(f"safe stop in the sim's monitors ({why}): asking the controller to stop")
        if self.stop_client.service_is_ready():
            self.stop_client.call_async(Trigger.Request())

    # ------------------------------------------------------------------ outputs
    def _stamp(self, t: float):
        sec = int(math.floor(t))
        return sec, int(round((t - sec) * 1e9))

    def publish_tick(self, t: float, q: np.ndarray, dq: np.ndarray, forces: np.ndarray) -> None:
        if self.realtime:  # stamped with the wall clock (ROS time); no /clock
            now = self.get_clock().now().seconds_nanoseconds()
            sec, nsec = int(now[0]), int(now[1])
        else:
            sec, nsec = self._stamp(t)
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
            self.clock_pub.publish(self._clock_msg)
        self._publish_obstacles(sec, nsec)
        for msg, pub, f in zip(self._wrenches, self.wrench_pubs, forces):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
            msg.wrench.force.z = float(f)
            pub.publish(msg)
        T = self.loop.scene.parcel_pose()
        p = self._parcel.pose
        self._parcel.header.stamp.sec, self._parcel.header.stamp.nanosec = sec, nsec
        p.position.x, p.position.y, p.position.z = (float(v) for v in T[:3, 3])
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = matrix_to_quaternion_xyzw(T[:3, :3])
        self.parcel_pub.publish(self._parcel)
        js = self._js
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.position = q.tolist()
        js.velocity = dq.tolist()
        self.js_pub.publish(js)

    def _publish_obstacles(self, sec: int, nsec: int) -> None:
        obstacles = self.loop.scene.obstacles
        seen = tuple((k, ob.shape, tuple(np.round(ob.position, 4))) for k, ob in sorted(obstacles.items()))
        self._obstacle_ticks += 1
        if seen == self._obstacles_seen and self._obstacle_ticks < 50:
            return  # on a change, and every 50 ticks for a controller that joins late
        self._obstacles_seen, self._obstacle_ticks = seen, 0
        array = MarkerArray()
        clear = Marker()
        clear.action = MARKER_DELETEALL
        array.markers.append(clear)
        for slot, ob in sorted(obstacles.items()):
            m = Marker()
            m.header.frame_id = "root_link"
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.ns, m.id = "scene", int(slot)
            m.type = MARKER_SPHERE if ob.shape == "sphere" else MARKER_CUBE
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in ob.position)
            m.pose.orientation.w = 1.0
            extent = [2.0 * float(ob.size[0])] * 3 if ob.shape == "sphere" else [2.0 * float(s) for s in ob.size]
            m.scale.x, m.scale.y, m.scale.z = extent
            m.color.r, m.color.a = 1.0, 0.8
            array.markers.append(m)
        self.obstacle_pub.publish(array)

    def pace(self, t: float) -> None:
        """Realtime pacing: process callbacks until the wall clock reaches tick time ``t``."""
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t
        target = self._wall0 + t + self.loop.dt
        while rclpy.ok():
            left = target - time.perf_counter()
            if left <= 0:
                break
            self.spinner.spin_once(timeout_sec=min(left, 0.002))

    def wait_for_controller(self, timeout: float) -> bool:
        """Spin until a controller subscribes to the joint states and publishes commands."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and rclpy.ok():
            if self.js_pub.get_subscription_count() > 0 and self.count_publishers(
                    self.resolve_topic_name("/qpdual/joint_commands")) > 0:
                return True
            self.spinner.spin_once(timeout_sec=0.05)
        return False


def evaluate(task: Any, result: Any, out: Path | None) -> tuple[Any, Any]:
    """The evaluation stage as ``qpdual run`` does it (:func:`qpdual.sim.runner.run_task`):
    the metrics, with the similarity to the task skill's demonstration as it was learned,
    and the report folder (the same summary, metrics.json, plots and run log)."""
    from qpdual.evaluation import compute_metrics, write_report
    from qpdual.sim.runner import SKILL_DEMONSTRATION
    from qpdual.skills.demonstrations import load_demonstration
    from qpdual.skills.make_bundled_demos import bundled_demonstration
    from qpdual.skills.preprocessing import preprocess

    demo = None
    name = SKILL_DEMONSTRATION.get(task.skills.task_dynamics)
    if name is not None:
        demo, _ = preprocess(load_demonstration(bundled_demonstration(name)), cutoff_hz=5.0)
    metrics = compute_metrics(result.log, demonstration=demo, similarity_goal=np.asarray(result.task.goal.position))
    return metrics, (write_report(out, result.log, metrics) if out is not None else None)


def run(task_name: str, library: str, out: Path | None, *, realtime: bool = False, lockstep_timeout: float = 1.0,
        startup_timeout: float = 120.0, duration: float | None = None, inject_slots: int = 0, log=print,
        robot: str | None = None) -> int:
    """Run the task's closed loop with the controller over ROS 2; write the report to ``out``."""
    import dataclasses

    from qpdual.sim.closed_loop import ClosedLoop, RunOptions
    from qpdual.sim.runner import load_skills, task_skill_names
    from qpdual.sim.tasks import load_task
    from qpdual.skills.bundled import ensure_library

    task = load_task(task_name)
    if inject_slots:  # slots for obstacles injected on the topic, after the task's own
        task = dataclasses.replace(task, obstacles=(*task.obstacles, *(InjectedObstacle(i)  # type: ignore[arg-type]
                                                                      for i in range(inject_slots))))
    lib = ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1])
    loop = ClosedLoop(task, load_skills(task, lib), RunOptions(robot=robot))
    if duration is not None:  # keep the last phase running (benchmarks)
        last = task.phases[-1]
        extra = max(0.0, duration - task.duration)
        loop.task = task = dataclasses.replace(task, phases=(*task.phases[:-1], dataclasses.replace(
            last, duration=last.duration + extra)))
    rclpy.init(args=None)
    node = SimNode(loop, realtime=realtime)
    remote = RemoteController(node, loop, lockstep=not realtime, timeout=lockstep_timeout)
    # it stands in for the controller (ClosedLoop.controller is the sequencer's, read-only)
    loop.sequencer.controller = remote  # type: ignore[assignment]
    code = 1
    try:
        if not node.wait_for_controller(startup_timeout):
            log(f"qpdual ros2 sim: error: no controller on /qpdual/joint_commands within {startup_timeout:.0f} s")
            return 2
        # let the controller's subscriptions match before the first state (else it is lost)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            node.spinner.spin_once(timeout_sec=0.05)
        log(f"qpdual ros2 sim: {task.name}: {'realtime' if realtime else 'lockstep'} for {task.duration:.1f} s")
        freeze_startup_heap()  # no full collection over the scene and models mid-run
        try:
            result = loop.run()
        except Exception:  # a signal shut the context down mid-tick: that is an interruption
            if rclpy.ok():
                raise
            log("qpdual ros2 sim: interrupted (shut down) before the end of the task; no report")
            return 130
        rt = np.asarray(remote.round_trip)
        compute = np.asarray(remote.compute, dtype=float)
        n = min(len(compute), result.log.size)
        result.log.tick_time[:n] = compute[:n]  # the controller node's own compute time per tick
        run_extra = result.log.metadata.extra
        run_extra["transport"] = "ros2"
        run_extra["ros2_round_trip_median_s"] = float(np.median(rt)) if rt.size else None
        run_extra["ros2_round_trip_p99_s"] = float(np.percentile(rt, 99)) if rt.size else None
        run_extra["ros2_missed_ticks"] = remote.missed
        run_extra["ros2_rejected_commands"] = node.rejected
        metrics, report = evaluate(task, result, out)
        if report is not None:
            log(report.summary)
        else:
            log(f"{'SUCCESS' if metrics.success else 'FAILED'}")
        log(f"over ROS 2: {remote.missed} ticks without a fresh command, round trip median "
            f"{1e3 * run_extra['ros2_round_trip_median_s']:.2f} ms, "
            f"p99 {1e3 * run_extra['ros2_round_trip_p99_s']:.2f} ms; "
            f"simulated {result.sim_time:.1f} s in {result.wall_time:.1f} s")
        code = 0 if metrics.success else 1
    except KeyboardInterrupt:
        code = 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


if __name__ == "__main__":
    sys.exit(run("pick_and_place_obstacle", "qpdual-skills", None))
