"""The process environment ROS 2's PyPI wheels need, and a check that they are there.

The ``ros-*`` wheels put their shared libraries in ``<prefix>/lib`` and in
``site-packages/ros_*.libs``; the dynamic loader reads ``LD_LIBRARY_PATH`` only when a
process starts, so a process that will ``import rclpy`` must be started with those folders
on it (else ``librmw_fastrtps_cpp.so: cannot open shared object file``).
:func:`reexec_with_ros_libraries` re-executes the current command once with them set
(``qpdual ros2 ...`` calls it first); :func:`node_environment` is the environment for a
node started as a child process (the demo, the tests, the benchmark).

No ``rclpy`` import here: this module is what decides whether it can be imported.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

#: Set in the environment once the loader path has been prepared (stops a second re-exec).
GUARD = "QPDUAL_ROS2_LOADER_PATH"


def ros_library_dirs() -> list[str]:
    """The folders holding the ROS 2 wheels' shared libraries in this environment."""
    dirs = [Path(sys.prefix) / "lib"]
    site = Path(sysconfig.get_paths()["purelib"])
    dirs += sorted(p for p in site.glob("ros_*.libs") if p.is_dir())
    return [str(d.resolve()) for d in dirs if d.is_dir()]


def loader_path(environ: dict[str, str] | None = None) -> str:
    """``LD_LIBRARY_PATH`` with :func:`ros_library_dirs` first, the existing entries after."""
    env = os.environ if environ is None else environ
    old = [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    new = ros_library_dirs()
    return os.pathsep.join(new + [p for p in old if p not in new])


def has_loader_path(environ: dict[str, str] | None = None) -> bool:
    env = os.environ if environ is None else environ
    current = set(env.get("LD_LIBRARY_PATH", "").split(os.pathsep))
    return all(d in current for d in ros_library_dirs())


def node_environment(domain_id: int | None = None, *, localhost_only: bool = True,
                     base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process that runs a node: the loader path set, the ROS
    domain ``domain_id`` (0-101 on Linux), discovery restricted to this machine
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static peers) unless told otherwise."""
    env = dict(os.environ if base is None else base)
    env["LD_LIBRARY_PATH"] = loader_path(env)
    env[GUARD] = "1"
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # the ros-wheels-bootstrapper .pth: done
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("PYTHONUNBUFFERED", "1")
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 101:
            raise ValueError(f"domain_id: expected a ROS domain in [0, 101], got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_STATIC_PEERS"] = ""
    return env


def reexec_with_ros_libraries(argv: list[str] | None = None) -> None:
    """Re-execute this process once with the ROS 2 loader path set (no-op when it is)."""
    if os.environ.get(GUARD) == "1" and has_loader_path():
        return
    if has_loader_path():
        os.environ[GUARD] = "1"
        return
    env = node_environment(localhost_only=False)
    args = list(sys.orig_argv if argv is None else argv)
    os.execve(sys.executable, [sys.executable, *args[1:]], env)


def ros_import_error() -> str | None:
    """``None`` when ``rclpy`` and the message packages import in a child process set up
    by :func:`node_environment`; else the reason (for a test skip or a CLI error)."""
    code = ("import rclpy, sensor_msgs.msg, geometry_msgs.msg, std_msgs.msg, std_srvs.srv, "
            "visualization_msgs.msg, rosgraph_msgs.msg; rclpy.init(); rclpy.shutdown()")
    try:
        done = subprocess.run([sys.executable, "-c", code], env=node_environment(99), capture_output=True,
                              text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot start a ROS 2 check process: {exc}"
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        return f"ROS 2 (rclpy and its messages) is not usable here: {last}; install qpdual[ros2]"
    return None


def freeze_startup_heap() -> int:
    """Collect once, then move every object alive now to the garbage collector's permanent
    generation (``gc.freeze``); returns how many objects were frozen.

    A node calls it when it is built and about to spin: the loaded models, skills and ROS
    objects (about 50 000 here) are then never traversed again, whereas a full collection
    over them took 23 ms on this machine, more than two 100 Hz periods, at moments the
    collector picks (missed ticks). Collections afterwards only see what the ticks allocate.
    This is process state: it belongs in a program's entry point (the nodes' ``main``),
    not in a library call."""
    import gc

    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
