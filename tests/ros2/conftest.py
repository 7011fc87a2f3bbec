"""Real ROS 2 nodes in separate processes, kept off the network.

Every node of these tests runs in a private network namespace that holds only loopback
(``ip netns``, as root), so no DDS packet can leave the machine; where that is not possible
(not root), discovery is restricted to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``). Each test has its own ``ROS_DOMAIN_ID``. Without a usable ROS 2 the tests
skip, saying why.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from qpdual.ros2.env import node_environment, ros_import_error

HERE = Path(__file__).resolve().parent
_domains = itertools.count(1 + os.getpid() % 40)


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


class Processes:
    """Node processes of one test, in the namespace, on the test's own domain."""

    def __init__(self, netns: str | None, folder: Path) -> None:
        self.netns = netns
        self.folder = folder
        self.domain = next(_domains)
        self.env = node_environment(self.domain)
        self.env["MUJOCO_GL"] = "egl"
        self.running: dict[str, subprocess.Popen] = {}

    def command(self, argv: list[str]) -> list[str]:
        return (["ip", "netns", "exec", self.netns] if self.netns else []) + argv

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        out = open(self.folder / f"{name}.out", "w")
        err = open(self.folder / f"{name}.err", "w")
        p = subprocess.Popen(self.command(argv), env=self.env, stdout=out, stderr=err)
        self.running[name] = p
        return p

    def qpdual(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, "-m", "qpdual.cli", "ros2", *args])

    def client(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, str(HERE / "client.py"), *args])

    def output(self, name: str) -> str:
        return (self.folder / f"{name}.out").read_text() + (self.folder / f"{name}.err").read_text()

    def stop_all(self) -> None:
        for p in self.running.values():
            if p.poll() is None:
                p.terminate()
        for p in self.running.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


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
