"""The committed URDF and MJCF are exactly what the generator writes from the DH table."""

from __future__ import annotations

import re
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
        assert same_up_to_rounding((tmp_path / name).read_text(), committed.decode()), \
            f"{name} is stale: run make models"


_NUMBER = re.compile(r"-?\d+\.?\d*(?:[eE][-+]?\d+)?")


def same_up_to_rounding(produced: str, committed: str, tol: float = 1e-12) -> bool:
    """The same text with every number equal to ``tol`` (relative, or absolute near 0): the
    last digit of a quaternion may differ between numpy/LAPACK builds (seen: a fresh
    install wrote 0.43045933457687946 for 0.4304593345768795)."""
    if _NUMBER.sub("#", produced) != _NUMBER.sub("#", committed):
        return False
    a = [float(x) for x in _NUMBER.findall(produced)]
    b = [float(x) for x in _NUMBER.findall(committed)]
    return len(a) == len(b) and all(abs(x - y) <= tol * max(1.0, abs(y)) for x, y in zip(a, b))


def test_rounding_comparison_still_sees_a_changed_number_or_word():
    text = '<body name="a" pos="0.1 0.2" quat="0.4304593345768795 1"/>'
    assert same_up_to_rounding(text.replace("0.4304593345768795", "0.43045933457687946"), text)
    assert not same_up_to_rounding(text.replace("0.2", "0.2001"), text)
    assert not same_up_to_rounding(text.replace('name="a"', 'name="b"'), text)
