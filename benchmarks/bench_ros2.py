"""The controller over ROS 2: tick timing at 100 Hz and the stop when the robot dies.

    python benchmarks/bench_ros2.py [--seconds 60] [--kills 3]

Runs, each with the real nodes in their own processes (``qpdual ros2 controller`` and
``qpdual ros2 sim --realtime``: the MuJoCo iCub stepping at wall-clock rate, stamping its
joint states with the wall clock):

1. ``timer``: the controller ticks on its own 100 Hz timer for ``--seconds``;
2. ``joint_state``: it ticks on each joint-state message (a ros2_control update loop);
   either with ``+fifo``: both nodes at SCHED_FIFO priority 50, as a robot's control loop runs;
3. ``kill``: the sim is killed (SIGKILL) mid-run, ``--kills`` times: how many commands the
   controller still sent after the last joint state, and when it reported why.

Per mode: missed ticks (timer: steady-clock intervals between commanded ticks, each
interval of ``n`` periods counting ``n - 1``; both: the sim's ticks that got no fresh
command), the compute latency (from the callback that takes the latest joint state to the
published command) median / p99 / max, and the joint state's age at the tick (its stamp to
the tick, node clock) median / p99. As root, everything runs in a private network
namespace holding only loopback; otherwise discovery is restricted to localhost.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from qpdual.ros2.env import node_environment, reexec_with_ros_libraries  # noqa: E402

TASK = "pick_and_place_obstacle"
DT = 0.01
INNER = "QPDUAL_BENCH_ROS2_NETNS"


def enter_netns() -> str:
    """Re-run this script in a loopback-only network namespace (as root); says where it runs."""
    if os.environ.get(INNER):
        return "private network namespace (loopback only)"
    if os.geteuid() == 0 and shutil.which("unshare") and shutil.which("ip"):
        env = dict(os.environ, **{INNER: "1"})
        inner = " ".join([sys.executable, *map(_quote, sys.argv)])
        os.execvpe("unshare", ["unshare", "-n", "sh", "-c", f"ip link set lo up && exec {inner}"], env)
    return "this machine's network, ROS discovery restricted to localhost"


def _quote(s: str) -> str:
    return "'" + s.replace("'", "'\\''") + "'"


def qpdual(*args: str) -> list[str]:
    return [sys.executable, "-m", "qpdual.cli", "ros2", *args]


class Run:
    def __init__(self, folder: Path, domain: int, library: Path) -> None:
        self.folder, self.library = folder, library
        self.env = node_environment(domain)
        self.env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), self.env.get("PYTHONPATH", "")])
        self.env["MUJOCO_GL"] = "egl"
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(argv, env=self.env, stdout=open(self.folder / f"{name}.out", "w"),
                             stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def text(self, name: str) -> str:
        return (self.folder / f"{name}.out").read_text()

    def wait_text(self, name: str, text: str, timeout: float) -> None:
        end = time.monotonic() + timeout
        while text not in self.text(name):
            if time.monotonic() > end:
                raise RuntimeError(f"{name} did not print {text!r}:\n{self.text(name)[-2000:]}")
            time.sleep(0.05)

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def timing(mode: str, seconds: float, folder: Path, domain: int, library: Path) -> dict:
    run = Run(folder, domain, library)
    stats = folder / f"ticks_{mode}.csv"
    tick, _, fifo = mode.partition("+")
    rt = ["--rt-priority", "50"] if fifo else []  # "+fifo": both nodes at SCHED_FIFO 50
    try:
        run.start("controller", qpdual("controller", "--task", TASK, "--library", str(library), "--tick", tick,
                                       "--autostart", "--stats-out", str(stats), *rt))
        sim = run.start("sim", qpdual("sim", TASK, "--library", str(library), "--realtime",
                                      "--duration", str(seconds), *rt))
        sim.wait(timeout=seconds + 300)
    finally:
        run.stop()
    data = np.loadtxt(stats, delimiter=",", skiprows=1, ndmin=2)
    steady, compute, age = data[:, 0], data[:, 1], data[:, 2]
    intervals = np.diff(steady)
    periods = np.maximum(1, np.round(intervals / DT))
    match = re.search(r"over ROS 2: (\d+) ticks without a fresh command", run.text("sim"))
    return {
        "mode": mode, "ticks": len(steady), "span": float(steady[-1] - steady[0]),
        "missed": int(np.sum(periods - 1)) if tick == "timer" else None,
        "late": int(np.sum(intervals > 1.5 * DT)),
        "sim_missed": int(match.group(1)) if match else None,
        "compute": np.percentile(compute, [50, 99, 100]), "age": np.percentile(age, [50, 99]),
    }


def kill_once(folder: Path, domain: int, library: Path) -> dict:
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    os.environ["ROS_DOMAIN_ID"] = str(domain)
    run = Run(folder, domain, library)
    rclpy.init()
    node = rclpy.create_node("bench_listener")
    seen: dict[str, list] = {"js": [], "cmd": [], "stale": []}
    node.create_subscription(JointState, "/joint_states", lambda m: seen["js"].append(time.monotonic()), 100)
    node.create_subscription(Float64MultiArray, "/qpdual/joint_commands",
                             lambda m: seen["cmd"].append(time.monotonic()), 100)
    node.create_subscription(String, "/qpdual_controller/status",
                             lambda m: '"state": "stale"' in m.data and seen["stale"].append(
                                 (time.monotonic(), m.data)), 100)
    try:
        run.start("controller", qpdual("controller", "--task", TASK, "--library", str(library), "--autostart"))
        sim = run.start("sim", qpdual("sim", TASK, "--library", str(library), "--realtime", "--duration", "60"))
        run.wait_text("sim", "realtime for", 120)
        end = time.monotonic() + 3.0  # mid-transport
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        sim.kill()
        sim.wait()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
    finally:
        run.stop()
        node.destroy_node()
        rclpy.shutdown()
    last = max(seen["js"])
    after = sum(1 for t in seen["cmd"] if t > last)
    stale = [t for t, _ in seen["stale"] if t > last]
    return {"after": after, "report_ms": 1e3 * (stale[0] - last) if stale else None,
            "why": re.search(r'"reason": "([^"]*)"', seen["stale"][0][1]).group(1) if seen["stale"] else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each timing run (s)")
    parser.add_argument("--kills", type=int, default=3, help="kill-the-sim repetitions")
    parser.add_argument("--modes", default="timer,joint_state",
                        help="timing modes: timer, joint_state, and either with +fifo (both nodes at SCHED_FIFO; root)")
    args = parser.parse_args()
    where = enter_netns()
    reexec_with_ros_libraries()
    from qpdual.sim.runner import task_skill_names
    from qpdual.sim.tasks import load_task
    from qpdual.skills.bundled import ensure_library

    folder = Path(tempfile.mkdtemp(prefix="bench_ros2_"))
    task = load_task(TASK)
    library = folder / "skills"
    ensure_library(library, task_skill_names(task), parcel_width=task.parcel.size[1])
    domain = 50 + os.getpid() % 40
    print(f"ROS 2 transport, {TASK}, 100 Hz; nodes in {where}; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores (shared machine: medians are the figures to quote)")
    print(f"{'mode':<18}{'ticks':>7}{'missed':>8}{'late':>6}{'sim: no new cmd':>17}"
          f"{'compute med/p99/max ms':>25}{'js age med/p99 ms':>20}")
    for mode in [m for m in args.modes.split(",") if m]:
        (folder / mode).mkdir()
        r = timing(mode, args.seconds, folder / mode, domain, library)
        c, a = 1e3 * r["compute"], 1e3 * r["age"]
        missed = "-" if r["missed"] is None else str(r["missed"])
        print(f"{mode:<18}{r['ticks']:>7}{missed:>8}{r['late']:>6}{str(r['sim_missed']):>17}"
              f"{c[0]:>11.3f} / {c[1]:.3f} / {c[2]:.2f}{a[0]:>11.3f} / {a[1]:.3f}", flush=True)
        domain += 1
    for k in range(args.kills):
        (folder / f"kill{k}").mkdir()
        r = kill_once(folder / f"kill{k}", domain, library)
        domain += 1
        print(f"kill {k + 1}: {r['after']} commands after the last joint state; stale reported "
              f"{r['report_ms']:.0f} ms after it: {r['why']}" if r["report_ms"] is not None else
              f"kill {k + 1}: {r['after']} commands after the last joint state; NO stale report", flush=True)
    print(f"(files: {folder})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
