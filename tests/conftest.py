"""Fixtures shared across the test folders."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def platform_wheel(tmp_path_factory) -> Path:
    """One wheel of this checkout, with its compiled kernels, built once per session (the
    packaging and README tests install it in fresh environments of their own)."""
    dist = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--quiet", "-w", str(dist), str(REPO)], capture_output=True, text=True)
    assert proc.returncode == 0, f"pip wheel failed:\n{proc.stdout}\n{proc.stderr}"
    wheels = list(dist.glob("qpdual-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


#: Test files that run alone (``make test``'s second, serial pass, ``-m serial``): they
#: start servers or node processes (ROS 2, Ray, the replay server), drive headless
#: Chromium, spawn the CLI and its workers and time them against wall-clock limits
#: (SIGTERM within 5 s, a broken file rejected within 2 s, 100 Hz nodes), or build the
#: wheel in the checkout. Everything else is computation on its own temporary files and
#: runs two at a time (``-n 2 -m "not serial"``).
SERIAL = (
    "tests/ros2/",
    "tests/robustness/test_campaign.py",
    "tests/robustness/test_campaign_cli.py",
    "tests/robustness/test_fuzz_inputs.py",
    "tests/robustness/test_long_run.py",
    "tests/evaluation/test_replay.py",
    "tests/evaluation/test_html_report.py",
    "tests/test_command_line.py",
    "tests/test_examples.py",
    "tests/test_packaging.py",
    "tests/test_readme.py",
)


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "serial: run in make test's serial pass (tests/conftest.py)")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        path = Path(str(item.fspath)).resolve().relative_to(REPO).as_posix()
        if path.startswith(SERIAL):
            item.add_marker(pytest.mark.serial)
