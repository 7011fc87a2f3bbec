"""Shared fixtures of the robustness tests: one skill library learned per session from the
bundled demonstrations (the same code path as ``qpdual learn``)."""

from __future__ import annotations

import pytest

from qpdual.skills.bundled import ensure_library

SKILLS = ["pick_and_place", "pick_and_raise", "avoid_conservative", "hold", "hold_distance"]


@pytest.fixture(scope="session")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("robustness_skills"), SKILLS)
