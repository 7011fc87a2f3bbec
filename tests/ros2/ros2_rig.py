"""The node processes of the ROS 2 tests (a module of its own: test modules import it by a
name no other folder's conftest shares)."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

from qpdual.ros2.env import node_environment

HERE = Path(__file__).resolve().parent
_domains = itertools.count(1 + os.getpid() % 40)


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


