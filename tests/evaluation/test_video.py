"""Headless video: MuJoCo frames of the scene, written as GIF (or MP4 when imageio is
there) or PNG frames; evaluation itself imports without MuJoCo."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

mujoco = pytest.importorskip("mujoco")

from qpdual.evaluation.log import EvaluationError  # noqa: E402
from qpdual.evaluation.video import render_callback_frames, render_qpos_frames, write_video  # noqa: E402
from qpdual.sim.scene import Scene  # noqa: E402

W, H = 96, 72


@pytest.fixture(scope="module")
def scene() -> Scene:
    s = Scene.from_defaults()
    s.set_obstacle(0, "sphere", 0.05, (-0.4, 0.0, 0.15))
    return s


def test_evaluation_imports_without_mujoco():
    code = "import sys, qpdual.evaluation, qpdual.evaluation.report; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_callback_frames_render_the_advancing_simulation_and_write_a_gif(scene, tmp_path):
    scene.set_parcel_pose([-0.28, 0.0, 0.15])  # falls onto the table between frames
    frames = render_callback_frames(scene.model, scene.data, lambda k: scene.step(60), 3, width=W, height=H)
    assert len(frames) == 3
    assert all(f.shape == (H, W, 3) and f.dtype == np.uint8 for f in frames)
    assert frames[0].std() > 5.0  # an image, not a blank buffer
    assert np.any(frames[0] != frames[2])  # the parcel moved
    path = write_video(frames, tmp_path / "run.mp4", fps=10, format="gif")
    assert path.suffix == ".gif"
    from PIL import Image

    with Image.open(path) as gif:
        assert gif.n_frames == 3 and gif.size == (W, H)


def test_qpos_snapshots_render_each_state_and_can_be_written_as_png_frames(scene, tmp_path):
    q0 = scene.data.qpos.copy()
    q1 = q0.copy()
    q1[scene.qpos_index[3]] -= 0.8  # l_shoulder_pitch: the left arm rises
    frames = render_qpos_frames(scene.model, [q0, (q1, scene.data.mocap_pos.copy())], width=W, height=H)
    assert np.any(frames[0] != frames[1])
    folder = write_video(frames, tmp_path / "frames", format="png")
    assert sorted(p.name for p in folder.iterdir()) == ["frame_00000.png", "frame_00001.png"]
    with pytest.raises(EvaluationError, match=r"field 'snapshots\[0\]': expected qpos of shape"):
        render_qpos_frames(scene.model, [q0[:-1]], width=W, height=H)


def test_write_video_rejects_frames_of_different_shapes(tmp_path):
    frames = [np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)]
    with pytest.raises(EvaluationError, match=r"field 'frames\[1\]': expected uint8 RGB of shape \(4, 4, 3\)"):
        write_video(frames, tmp_path / "v", format="gif")
