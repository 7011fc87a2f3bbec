"""Shared small fixtures for the skills tests (all synthetic, seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.skills.demonstrator import minimum_jerk


@pytest.fixture(scope="session")
def reach_3d() -> tuple[np.ndarray, np.ndarray]:
    """A 0.3 m 3-D reach with a lift, 1000 samples over 2 s, at rest at both ends."""
    t = np.linspace(0.0, 2.0, 1000)
    mj = minimum_jerk(t / 2.0)
    start = np.array([0.30, -0.15, 0.05])
    goal = start + np.array([0.0, 0.30, 0.0])
    y = start + mj[:, None] * (goal - start) + (np.sin(np.pi * mj) ** 2)[:, None] * np.array([0.02, 0.0, 0.06])
    return t, y
