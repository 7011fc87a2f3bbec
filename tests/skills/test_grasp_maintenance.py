"""Grasp maintenance: eq:grasp_m and eq:grasp_m_d, and their learning."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.skills.demonstrations import DemonstrationError
from qpdual.skills.demonstrator import SyntheticDemonstrator
from qpdual.skills.grasp_maintenance import (
    DistanceGraspSkill,
    ForceGraspSkill,
    learn_distance_grasp,
    learn_force_grasp,
)


def test_force_skill_squeezes_when_the_force_is_too_low_and_releases_when_too_high():
    skill = ForceGraspSkill(K=0.002, F_d=8.0)
    assert skill.velocity(5.0) == pytest.approx(0.006)
    assert skill.velocity(10.0) == pytest.approx(-0.004)
    assert skill.velocity(8.0) == 0.0


def test_distance_skill_moves_inward_when_the_contact_is_too_far_out():
    skill = DistanceGraspSkill(K=5.0, D_d=0.1)
    assert skill.velocity(0.104) == pytest.approx(0.02)
    assert skill.velocity(0.098) == pytest.approx(-0.01)


@pytest.mark.parametrize("force", [4.0, 8.0, 15.0])
def test_desired_force_is_learned_from_a_force_demonstration_within_2_percent(force):
    demo = SyntheticDemonstrator(3).grasp_hold(holding_force=force)
    skill = learn_force_grasp(demo)
    assert skill.F_d == pytest.approx(force, rel=0.02)
    # above half the peak: the 3 s hold plus half of each 0.4 s ramp
    assert skill.diagnostics["hold_duration_s"] == pytest.approx(3.4, abs=0.05)


def test_force_learning_without_a_force_column_names_the_field():
    demo = SyntheticDemonstrator(3).reach()
    with pytest.raises(DemonstrationError) as info:
        learn_force_grasp(demo)
    assert info.value.field == "force"


def test_desired_distance_comes_from_the_parcel_width_and_grasp_points():
    skill = learn_distance_grasp(0.20, np.array([[0, -0.1, 0.02], [0, 0.1, 0.02]]), squeeze_depth=0.002)
    assert skill.D_d == pytest.approx(0.098)
    assert skill.diagnostics["grasp_axis"] == pytest.approx([0.0, 1.0, 0.0])


def test_grasp_points_not_on_the_parcel_faces_are_rejected():
    with pytest.raises(DemonstrationError, match="grasp_points"):
        learn_distance_grasp(0.20, np.array([[0, -0.1, 0], [0, 0.05, 0]]))
    with pytest.raises(DemonstrationError, match="parcel_width"):
        learn_distance_grasp(-1.0, np.zeros((2, 3)))
