"""Skill library: round trips of every kind, atomic reteaching, no pickle."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.skills.dmp import DMP
from qpdual.skills.grasp_maintenance import DistanceGraspSkill, ForceGraspSkill
from qpdual.skills.library import LibraryError, SkillLibrary
from qpdual.skills.obstacle_avoidance import ObstacleAvoidance
from qpdual.skills.quaternion_dmp import PoseDMP, QuaternionDMP, rotvec_to_quat


def _dmp(reach_3d, scale: float = 1.0) -> DMP:
    t, y = reach_3d
    return DMP(3, 30).fit(t, y[0] + scale * (y - y[0]))


def _qdmp() -> QuaternionDMP:
    t = np.linspace(0, 1, 200)
    return QuaternionDMP(20).fit(t, rotvec_to_quat(np.outer(t**2 * (3 - 2 * t), [0.0, 0.5, 0.2])))


def test_every_skill_kind_round_trips_with_identical_behaviour(tmp_path, reach_3d):
    lib = SkillLibrary(tmp_path / "lib")
    dmp, qdmp = _dmp(reach_3d), _qdmp()
    lib.save("reach", dmp)
    lib.save("turn", qdmp)
    lib.save("pose", PoseDMP(dmp, qdmp))
    lib.save("avoid", ObstacleAvoidance(3000.0, 9.5))
    lib.save("hold", ForceGraspSkill(0.002, 8.0))
    lib.save("hold_d", DistanceGraspSkill(5.0, 0.1))
    assert lib.names() == ["avoid", "hold", "hold_d", "pose", "reach", "turn"]
    again = SkillLibrary(tmp_path / "lib", create=False)
    _, y1, _, _ = dmp.rollout(0.002)
    _, y2, _, _ = again.load("reach").rollout(0.002)
    assert np.array_equal(y1, y2)
    _, q1, _ = qdmp.rollout(0.002)
    _, q2, _ = again.load("turn").rollout(0.002)
    assert np.array_equal(q1, q2)
    pose = again.load("pose")
    assert isinstance(pose, PoseDMP) and np.array_equal(pose.position.weights, dmp.weights)
    avoid = again.load("avoid")
    assert (avoid.gamma, avoid.beta) == (3000.0, 9.5)
    assert again.load("hold").velocity(6.0) == pytest.approx(0.004)
    assert again.load("hold_d").velocity(0.11) == pytest.approx(0.05)
    assert again.role("reach") == "absolute" and again.role("hold") == "relative"


def test_reteaching_one_skill_leaves_every_other_file_byte_identical(tmp_path, reach_3d):
    lib = SkillLibrary(tmp_path)
    lib.save("reach", _dmp(reach_3d))
    lib.save("other", _dmp(reach_3d, 0.5))
    lib.save("avoid", ObstacleAvoidance(600.0, 3.2))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    lib.save("reach", _dmp(reach_3d, 1.2))  # retaught from a new demonstration
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    changed = {n for n in before.keys() | after.keys() if before.get(n) != after.get(n)}
    assert changed and all(n.startswith("reach.") for n in changed)
    assert len([n for n in after if n.startswith("reach.") and n.endswith(".npz")]) == 1  # old arrays removed
    assert not any(n.endswith(".tmp") for n in after)
    assert lib.load("reach").weights == pytest.approx(_dmp(reach_3d, 1.2).weights)


def test_library_files_load_without_pickle(tmp_path, reach_3d):
    lib = SkillLibrary(tmp_path)
    lib.save("reach", _dmp(reach_3d))
    npz = next(tmp_path.glob("reach.*.npz"))
    with np.load(npz, allow_pickle=False) as z:
        assert all(z[k].dtype == np.float64 for k in z.files)


def test_corrupted_arrays_are_detected_by_checksum(tmp_path, reach_3d):
    lib = SkillLibrary(tmp_path)
    lib.save("reach", _dmp(reach_3d))
    npz = next(tmp_path.glob("reach.*.npz"))
    data = bytearray(npz.read_bytes())
    data[-10] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(LibraryError, match="arrays_sha256"):
        lib.load("reach")


@pytest.mark.parametrize("name", ["", "../escape", "a b", "x" * 65])
def test_bad_skill_names_are_rejected_before_writing(tmp_path, name):
    lib = SkillLibrary(tmp_path)
    with pytest.raises(LibraryError, match="name"):
        lib.save(name, ObstacleAvoidance(1.0, 1.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["library.json"]
