"""The embedding example drives the controller with MuJoCo made unimportable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_the_controller_runs_without_mujoco(tmp_path):
    prelude = (
        "import sys, runpy; sys.modules['mujoco'] = None; "  # any 'import mujoco' now fails
        f"runpy.run_path({str(EXAMPLES / 'embed_controller.py')!r}, run_name='__main__'); "
        "assert 'mujoco' not in [m for m, v in sys.modules.items() if v is not None]"
    )
    out = subprocess.run([sys.executable, "-c", prelude], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "status: ok" in out.stdout
    errors = [float(w) for w in out.stdout.split() if w.replace(".", "", 1).isdigit()]
    assert errors[-2:] and max(errors[-2:]) < 0.5  # both hands within 0.5 mm of their references
