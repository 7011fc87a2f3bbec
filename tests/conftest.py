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
