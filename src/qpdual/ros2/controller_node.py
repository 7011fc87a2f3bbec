"""``qpdual ros2 controller``: the task's skills and the QP controller as a ROS 2 node.

Subscribes (names are parameters, defaults shown):

- ``joint_states`` ``sensor_msgs/JointState``: by joint name, any order, extra joints
  ignored (``reject_unknown_joints``: rejected instead);
- ``left_palm/wrench``, ``right_palm/wrench`` ``geometry_msgs/WrenchStamped``: the palms'
  contact forces (eq:grasp_m reads their mean magnitude);
- ``obstacles`` ``visualization_msgs/MarkerArray``: spheres and cubes in ``root_link``
  (add, modify, delete, delete all);
- ``/qpdual/parcel_pose`` ``geometry_msgs/PoseStamped`` (root_link): the held parcel's
  measured pose, for the QP's clearance of it where the closed loop declares it.

Publishes: ``joint_commands`` ``std_msgs/Float64MultiArray`` (joint positions in the order
of the ``joints`` parameter: the ros2_control forward-command-controller convention; and
``joint_velocity_commands`` when that topic name is not empty); ``~/status``
``std_msgs/String`` (JSON: state, code, message, culprits, tracking errors, phase, safe
stop, compute latency and joint-state age of the tick); ``~/frames``
``geometry_msgs/PoseArray`` (object reference, left and right hand references, root_link).

Services (``std_srvs/Trigger``): ``~/start`` (the task, from its start posture), ``~/stop``
(safe stop), ``~/home`` (minimum-jerk joint motion to the task's start posture).

Ticks: ``tick: timer`` on a timer at ``rate`` Hz on the node's clock (``/clock`` when
``use_sim_time``), or ``tick: joint_state`` on each accepted joint-state message (as a
ros2_control update loop). A watchdog on the steady clock stops commanding when the last
accepted joint state is older than ``watchdog_ticks - 1/2`` control periods: at most
``watchdog_ticks`` commands follow the last joint state.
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
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from qpdual.robot.description import load_robot
from qpdual.ros2.env import freeze_startup_heap
from qpdual.ros2.messages import (
    JointStateReader,
    MessageRejected,
    ObstacleTable,
    WrenchReader,
    matrix_to_quaternion_xyzw,
    quaternion_xyzw_to_matrix,
)
from qpdual.ros2.params import ControllerParams
from qpdual.ros2.sequencer import TaskSequencer

NODE_NAME = "qpdual_controller"
#: Keep only the newest sample: a controller wants the latest state, not a backlog.
#: ``tick: joint_state``: longest wait (s) for the palm forces sent with a joint state.
SYNC_TIMEOUT = 0.002
SENSOR_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class ControllerNode(Node):
    def __init__(self, params: ControllerParams, sequencer: TaskSequencer, *, record: bool = False) -> None:
        super().__init__(NODE_NAME, parameter_overrides=params.ros_parameters(),
                         automatically_declare_parameters_from_overrides=True)
        self.params = params
        self.seq = sequencer
        names = load_robot(params.robot).joint_names
        order = [names.index(j) for j in params.joints]  # params checked the names
        self._order = np.array(order, dtype=np.intp)
        self.reader = JointStateReader(names, params.joint_states,
                                       reject_unknown=params.reject_unknown_joints)
        self.wrenches = (WrenchReader(params.left_wrench), WrenchReader(params.right_wrench))
        self.obstacles = ObstacleTable("root_link", sequencer.capacity, params.obstacles)
        self.dt = sequencer.dt
        # stale past (n - 1/2) periods: the ticks that follow the last state are then at most
        # n (the one answering it included), whatever the timer's phase
        self.limit = (params.watchdog_ticks - 0.5) * self.dt
        self.last_receipt: float | None = None  # steady clock, s
        self.js_stamp = 0.0
        self._pending: tuple[float, float] | None = None  # (stamp, steady s) awaiting its forces
        self.unsynchronized = 0  # joint-state ticks that went ahead without their forces
        #: per commanded tick (steady clock s, compute s, joint-state age s) when recording
        self.stats: list[tuple[float, float, float]] | None = [] if record else None
        self._errors_logged: dict[str, int] = {}
        #: objects moved out of the collector's reach at start-up (``freeze_startup_heap``)
        self.frozen_objects = 0
        self.cmd_pub = self.create_publisher(Float64MultiArray, params.command, 10)
        self.vel_pub = self.create_publisher(Float64MultiArray, params.velocity_command, 10) \
            if params.velocity_command else None
        self.status_pub = self.create_publisher(String, "~/status", 10)
        self.frames_pub = self.create_publisher(PoseArray, "~/frames", 10)
        # The executor serves ready subscriptions in creation order: wrenches and obstacles
        # first, so that a tick on a joint state uses the forces and obstacles published
        # with it (the robot publishes the joint state last), as the in-process loop does.
        self.create_subscription(WrenchStamped, params.left_wrench, lambda m: self._on_wrench(0, m), SENSOR_QOS)
        self.create_subscription(WrenchStamped, params.right_wrench, lambda m: self._on_wrench(1, m), SENSOR_QOS)
        self.create_subscription(MarkerArray, params.obstacles, self._on_obstacles, 10)
        self.create_subscription(PoseStamped, params.parcel_pose, self._on_parcel, SENSOR_QOS)
        self.create_subscription(JointState, params.joint_states, self._on_joint_state, SENSOR_QOS)
        self.create_service(Trigger, "~/start", self._srv_start)
        self.create_service(Trigger, "~/stop", self._srv_stop)
        self.create_service(Trigger, "~/home", self._srv_home)
        self._cmd = Float64MultiArray()
        self._cmd.data = [0.0] * len(order)
        self._vel = Float64MultiArray()
        self._vel.data = [0.0] * len(order)
        self._frames = PoseArray()
        self._frames.header.frame_id = "root_link"
        self._frames.poses = [Pose(), Pose(), Pose()]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if params.tick == "timer":
            self.create_timer(self.dt, self._on_timer)
        self.create_timer(self.dt, self._on_watchdog, clock=steady)
        if params.tick == "joint_state":
            self.create_timer(SYNC_TIMEOUT, lambda: self._tick_when_synchronized(timeout=True), clock=steady)
        self.get_logger().info(f"{params.task}: {params.tick} ticks at {1 / self.dt:.0f} Hz, watchdog "
                               f"{1e3 * self.limit:.0f} ms, commands on {params.command}")

    # ------------------------------------------------------------------ inputs
    def _reject(self, error: MessageRejected) -> None:
        n = self._errors_logged.get(error.field, 0)
        self._errors_logged[error.field] = n + 1
        if n < 5 or n % 100 == 0:  # every rejection is counted; the log is not flooded
            self.get_logger().error(f"rejected a message on {error} (rejection {n + 1} of field "
                                    f"{error.field}); it did not reach the controller")

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            stamp = self.reader.read(msg)
        except MessageRejected as error:
            self._reject(error)
            return
        self.last_receipt = time.monotonic()
        self.js_stamp = stamp
        if self.seq.state in ("waiting", "stale"):
            was = self.seq.state
            self.seq.seed(self.reader.q)
            self.get_logger().info(f"joint states {'back' if was == 'stale' else 'received'}: holding the "
                                   f"measured posture (no jump)")
            if self.params.autostart and self.seq.t0 is None:
                ok, message = self.seq.start(stamp, self.reader.q)
                (self.get_logger().info if ok else self.get_logger().warning)(f"autostart: {message}")
        if self.params.tick == "joint_state":
            self._pending = (stamp, time.monotonic())
            self._tick_when_synchronized()

    def _on_wrench(self, side: int, msg: WrenchStamped) -> None:
        try:
            self.wrenches[side].read(msg)
        except MessageRejected as error:
            self._reject(error)
        self._tick_when_synchronized()

    def _tick_when_synchronized(self, timeout: bool = False) -> None:
        """``tick: joint_state``: tick on the pending joint state once the palm forces of
        the same stamp are in (topics that never delivered are not waited for), or after
        ``SYNC_TIMEOUT`` s (steady clock) with the latest; so a force that the robot sent
        with a state but that arrives after it is not a tick late."""
        if self._pending is None:
            return
        stamp, since = self._pending
        ready = all(w.stamp is None or w.stamp >= stamp for w in self.wrenches)
        if not ready and not (timeout and time.monotonic() - since >= SYNC_TIMEOUT):
            return
        if not ready:
            self.unsynchronized += 1
        self._pending = None
        self._tick(stamp, time.perf_counter())

    def _on_parcel(self, msg: PoseStamped) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        values = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        if msg.header.frame_id != "root_link" or not all(math.isfinite(v) for v in values) \
                or o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w < 0.5:
            field = "header.frame_id" if msg.header.frame_id != "root_link" else "pose"
            self._reject(MessageRejected(self.params.parcel_pose, field,
                                         "expected a finite pose with a unit quaternion in 'root_link'"))
            return
        T = np.eye(4)
        T[:3, :3] = quaternion_xyzw_to_matrix(o.x, o.y, o.z, o.w)
        T[:3, 3] = (p.x, p.y, p.z)
        self.seq.parcel_pose = T

    def _on_obstacles(self, msg: MarkerArray) -> None:
        try:
            self.obstacles.apply(msg)
        except MessageRejected as error:
            self._reject(error)

    # ------------------------------------------------------------------ ticks
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_timer(self) -> None:
        self._tick(self._now(), time.perf_counter())

    def _check_watchdog(self, t: float) -> None:
        """Stale joint states: older than ``watchdog_ticks - 1/2`` periods of the node's clock
        (stamp to now), or none received for that long on the steady clock; with
        ``use_sim_time`` the steady-clock limit is ``watchdog_wall_timeout`` instead (a
        simulator may run slower than real time; one that died stops /clock too)."""
        if self.last_receipt is None:
            return
        wall_age = time.monotonic() - self.last_receipt
        wall_limit = self.params.watchdog_wall_timeout if self.params.use_sim_time else self.limit
        stamp_age = t - self.js_stamp
        age, limit = (wall_age, wall_limit) if wall_age > wall_limit else (stamp_age, self.limit)
        if self.seq.watchdog(t, age, limit):
            self.get_logger().error(f"watchdog: {self.seq.reason}")
            self._publish_status(math.nan, age)

    def _on_watchdog(self) -> None:
        self._check_watchdog(self._now())

    def _tick(self, t: float, t_in: float) -> None:
        seq = self.seq
        self._check_watchdog(t)
        seq.set_obstacles(self.obstacles.items, self.obstacles.version)
        forces = [w.force for w in self.wrenches]
        force = None if any(f is None for f in forces) else 0.5 * (forces[0] + forces[1])  # type: ignore[operator]
        for i, f in enumerate(forces):
            seq.palm_forces[i] = math.nan if f is None else f
        commanding = seq.tick(t, force)
        if commanding:  # velocity first: a robot that waits for the position has both
            if self.vel_pub is not None:
                self._vel.data = seq.dq_ref[self._order].tolist()
                self.vel_pub.publish(self._vel)
            self._cmd.data = seq.q_ref[self._order].tolist()
            self.cmd_pub.publish(self._cmd)
        compute = time.perf_counter() - t_in
        age = self._now() - self.js_stamp  # the joint state's stamp to this tick (node clock)
        if commanding:
            if self.stats is not None:
                self.stats.append((time.monotonic(), compute, age))
            self._publish_frames()
        self._publish_status(compute, age)

    def _publish_frames(self) -> None:
        refs = self.seq.controller.references
        position, rotation = self.seq.controller.object_reference
        for pose, p, R in zip(self._frames.poses, (position, refs.left_position, refs.right_position),
                              (rotation, refs.left_rotation, refs.right_rotation)):
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
            (pose.orientation.x, pose.orientation.y, pose.orientation.z,
             pose.orientation.w) = matrix_to_quaternion_xyzw(R)
        self._frames.header.stamp = self.get_clock().now().to_msg()
        self.frames_pub.publish(self._frames)

    def _publish_status(self, compute: float, age: float) -> None:
        doc = self.seq.report()
        doc.update(compute_s=compute, joint_state_age_s=age, t=self._now(),
                   rejected=dict(self._errors_logged), unsynchronized_ticks=self.unsynchronized,
                   frozen_objects=self.frozen_objects)
        self.status_pub.publish(String(data=json.dumps(doc, allow_nan=True)))

    # ------------------------------------------------------------------ services
    def _srv_start(self, request: Any, response: Any) -> Any:
        if self.seq.state == "waiting":
            response.success, response.message = False, "no joint state received yet"
        else:
            response.success, response.message = self.seq.start(self._now(), self.reader.q)
        self.get_logger().info(f"start: {response.message}")
        return response

    def _srv_stop(self, request: Any, response: Any) -> Any:
        self.seq.stop(self._now(), "remote_stop", "stop service called")
        response.success, response.message = True, self.seq.reason
        self.get_logger().warning(f"stop: {response.message}")
        return response

    def _srv_home(self, request: Any, response: Any) -> Any:
        response.success, response.message = self.seq.home(self._now())
        self.get_logger().info(f"home: {response.message}")
        return response


def write_stats(path: Path, stats: list[tuple[float, float, float]]) -> None:
    """Per commanded tick (steady clock s, compute s, joint-state age s), for the benchmark."""
    np.savetxt(path, np.asarray(stats, dtype=float).reshape(-1, 3), delimiter=",",
               header="steady_s,compute_s,joint_state_age_s", comments="")


def main(params: ControllerParams, stats_out: Path | None = None, duration: float | None = None) -> int:
    from qpdual.ros2.params import build_sequencer

    sequencer = build_sequencer(params)
    rclpy.init(args=None)
    node = ControllerNode(params, sequencer, record=stats_out is not None)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    node.frozen_objects = freeze_startup_heap()  # no full collection over them mid-run
    end = None if duration is None else time.monotonic() + duration
    try:
        while rclpy.ok() and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node.stats is not None and stats_out is not None:  # (stats are recorded for stats_out)
            write_stats(stats_out, node.stats)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(ControllerParams()))
