"""Video options: frame size, camera presets, colours that separate parcel, table and obstacle."""

from __future__ import annotations

import numpy as np
import pytest

from qpdual.errors import InputError
from qpdual.evaluation.video import (
    CAMERAS,
    PALETTE,
    camera_spec,
    parse_fps,
    parse_size,
    render_qpos_frames,
)
from qpdual.sim.runner import snapshot_stride
from qpdual.sim.scene import ParcelSpec, Scene


@pytest.mark.parametrize("text, size", [("640x480", (640, 480)), ("1280X720", (1280, 720))])
def test_a_video_size_parses_as_width_by_height(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["640", "640x481", "8x8", "4000x3000", "axb"])
def test_a_bad_video_size_is_refused_naming_the_option(text):
    with pytest.raises(InputError, match="--video-size"):
        parse_size(text)


@pytest.mark.parametrize("text, fps", [("25", 25), ("1", 1), (100, 100)])
def test_a_video_frame_rate_parses_as_frames_per_second(text, fps):
    assert parse_fps(text) == fps


@pytest.mark.parametrize("text", ["0", "101", "12.5", "fast"])
def test_a_bad_video_frame_rate_is_refused_naming_the_option(text):
    with pytest.raises(InputError, match="--video-fps"):
        parse_fps(text)


@pytest.mark.parametrize("fps, every, written", [(25, 4, 25.0), (12, 8, 12.5), (5, 20, 5.0), (100, 1, 100.0),
                                                 (1000, 1, 100.0)])
def test_frames_are_taken_every_whole_tick_and_written_at_the_rate_that_gives(fps, every, written):
    """At 100 Hz a frame every 4 ticks is 25 fps; 12 fps cannot be had, 12.5 fps is written
    (so the video plays in real time); more than the tick rate is one frame a tick."""
    assert snapshot_stride(0.01, fps) == (every, pytest.approx(written))


def test_an_unknown_camera_is_refused_listing_the_presets():
    with pytest.raises(InputError, match="front.*side.*top"):
        camera_spec("balcony")


def test_parcel_table_obstacle_and_palms_get_colours_far_apart():
    colours = np.array([PALETTE[k] for k in ("table", "parcel", "obstacle", "palm_pad")])
    gaps = [np.linalg.norm(colours[i] - colours[j]) for i in range(4) for j in range(i + 1, 4)]
    assert min(gaps) > 0.35


def test_every_preset_camera_shows_the_parcel_as_the_only_brown_thing():
    scene = Scene(parcel=ParcelSpec(position=(-0.28, 0.0, -0.03)), obstacle_slots=1)
    for name in CAMERAS:
        (frame,) = render_qpos_frames(scene.model, [scene.data.qpos.copy()], width=640, height=480, camera=name)
        assert frame.shape == (480, 640, 3)
        r, g, b = (frame[..., k].astype(int) for k in range(3))
        brown = (r > g + 20) & (g > b + 20)  # brown/orange at any brightness; table, robot, floor are grey
        assert brown.mean() > 0.01, name
    # without the palette the table is brown too: the parcel does not stand out
    scene = Scene(parcel=None, obstacle_slots=1)
    (frame,) = render_qpos_frames(scene.model, [scene.data.qpos.copy()], width=320, height=240, camera="front",
                                  palette=False)
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    assert ((r > g + 20) & (g > b + 20)).mean() > 0.05
