"""Real ROS 2 nodes in separate processes, kept off the network.

Every node of these tests runs in a private network namespace that holds only loopback
(``ip netns``, as root), so no DDS packet can leave the machine; where that is not possible
(not root), discovery is restricted to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``). Each test has its own ``ROS_DOMAIN_ID``. Without a usable ROS 2 the tests
skip, saying why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from qpdual.ros2.env import ros_import_error
from ros2_rig import Processes  # noqa: F401  (the fixtures' node processes)



@pytest.fixture(scope="session")
def ros2_available() -> None:
    reason = ros_import_error()
    if reason is not None:
        pytest.skip(reason)


@pytest.fixture(scope="session")
def netns(ros2_available) -> str | None:
    """The name of a network namespace with only ``lo`` (up), or ``None`` when this user
    cannot make one (then only the localhost discovery range keeps traffic here)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        yield None
        return
    name = f"qpdual-ros2-test-{os.getpid()}"
    if subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode != 0:
        yield None
        return
    try:
        subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
        yield name
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


@pytest.fixture
def processes(netns, tmp_path):
    procs = Processes(netns, tmp_path)
    yield procs
    procs.stop_all()


@pytest.fixture(scope="session")
def skill_library(tmp_path_factory, ros2_available) -> Path:
    """The demo task's skills, learned once before any node starts (the nodes only read)."""
    from qpdual.sim.runner import task_skill_names
    from qpdual.sim.tasks import load_task
    from qpdual.skills.bundled import ensure_library

    folder = tmp_path_factory.mktemp("ros2-skills")
    task = load_task("pick_and_place_obstacle")
    ensure_library(folder, task_skill_names(task), parcel_width=task.parcel.size[1])
    return folder
