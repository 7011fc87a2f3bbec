"""The committed URDF and MJCF are exactly what the generator writes from the DH table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from qpdual.resources import robots_dir

GENERATOR = Path(__file__).resolve().parents[2] / "robots" / "icub" / "generate.py"


def test_regenerating_reproduces_the_committed_files(tmp_path):
    subprocess.run([sys.executable, str(GENERATOR), "--out", str(tmp_path)], check=True,
                   capture_output=True)
    produced = sorted(p.name for p in tmp_path.iterdir())
    assert produced == ["icub_upper_body.urdf", "icub_upper_body.xml"]
    for name in produced:
        committed = (robots_dir() / "icub" / name).read_bytes()
        assert (tmp_path / name).read_bytes() == committed, f"{name} is stale: run make models"
