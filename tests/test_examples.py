"""The embedding example drives the controller with MuJoCo made unimportable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from qpdual.robot.description import bundled_robots

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("robot", sorted(bundled_robots()))
def test_the_controller_runs_without_mujoco_on_every_bundled_robot(tmp_path, robot):
    prelude = (
        "import sys, runpy; sys.modules['mujoco'] = None; "  # any 'import mujoco' now fails
        f"sys.argv = ['embed_controller.py', '--robot', {robot!r}]; "
        f"runpy.run_path({str(EXAMPLES / 'embed_controller.py')!r}, run_name='__main__'); "
        "assert 'mujoco' not in [m for m, v in sys.modules.items() if v is not None]"
    )
    out = subprocess.run([sys.executable, "-c", prelude], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "status: ok" in out.stdout
    assert out.stdout.startswith(f"{robot} (")
    errors = [float(w) for w in out.stdout.split() if w.replace(".", "", 1).isdigit()]
    assert errors[-2:] and max(errors[-2:]) < 0.5  # both hands within 0.5 mm of their references


TASK_EXAMPLES = sorted(p.name for p in EXAMPLES.glob("*.py") if p.name != "embed_controller.py")


@pytest.fixture(scope="module")
def shared_folder(tmp_path_factory):
    """One working folder for all examples: the skill library is learned once."""
    return tmp_path_factory.mktemp("examples")


def test_every_example_script_is_run_by_a_test():
    assert set(TASK_EXAMPLES) | {"embed_controller.py"} == {p.name for p in EXAMPLES.glob("*.py")}
    assert len(TASK_EXAMPLES) >= 6


@pytest.mark.parametrize("name", TASK_EXAMPLES)
def test_example_script_runs_and_writes_what_it_says(name, shared_folder):
    out = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=shared_folder, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr and out.stdout.strip(), out.stderr
    if "out=" in (EXAMPLES / name).read_text():  # the scripts that write a report folder
        assert any((shared_folder / "reports").glob(Path(name).stem + "*")), name
