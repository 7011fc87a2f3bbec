"""A finished run replayed: replay.npz from the closed loop, viser's offline HTML and live
server (127.0.0.1 only), the video options, and stale outputs of a previous run."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from browser import console_errors, needs_chromium, non_blank_fraction, remote_urls, screenshot

from qpdual.sim.runner import VideoOptions, run_task

viser = pytest.importorskip("viser", reason="the 'replay' extra (viser) is not installed")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """pick_and_raise_obstacle (the obstacle appears at 2 s), with a small, sparse video."""
    root = tmp_path_factory.mktemp("replay")
    out = root / "run"
    outcome = run_task("pick_and_raise_obstacle", root / "skills", out=out, plots=False,
                       video=VideoOptions(size=(160, 120), camera="side", fps=5))
    return out, outcome


def test_replay_npz_tracks_the_parcel_and_shows_the_obstacle_only_once_it_appeared(run_dir):
    out, outcome = run_dir
    from qpdual.evaluation.replay import load_replay

    data = load_replay(out)
    names = list(data.name)
    parcel = names.index("parcel")
    log = outcome.result.log
    k = np.clip(np.searchsorted(log.t, data.t - 1e-9), 0, log.size - 1)
    # world = root_link here: the replay's parcel is the logged parcel, to float32 precision
    assert np.max(np.abs(data.position[:, parcel] - log.parcel_position[k])) < 1e-5
    sphere = names.index("obstacle_0_sphere")
    appear = log.metadata.obstacle_events[0].t
    assert not data.visible[data.t < appear - 1e-6, sphere].any()
    assert data.visible[data.t >= appear + 0.05, sphere].all()
    assert np.allclose(data.position[-1, sphere], log.metadata.obstacle_events[0].position, atol=1e-6)
    assert data.force is not None and np.nanmax(data.force) > 0.5  # the palms press the parcel


@needs_chromium
def test_offline_replay_html_renders_the_robot_in_headless_chromium(run_dir, tmp_path):
    out, _ = run_dir
    from qpdual.evaluation.html_report import write_html_report
    from qpdual.evaluation.replay import write_replay_html

    page = write_replay_html(out)
    assert remote_urls(page.read_text(encoding="utf-8")) == []
    console: list[str] = []
    image = screenshot(page, tmp_path, budget_ms=2000, console=console).astype(int)
    assert console_errors(console) == []
    assert any("Embedded data loaded" in m for m in console)  # viser read the embedded recording
    assert non_blank_fraction(image) > 0.05  # the robot, the table and the playback bar
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    assert ((r > g + 20) & (g > b + 20)).mean() > 0.01  # the brown parcel, shaded, is on screen
    text = write_html_report(out).read_text(encoding="utf-8")
    frame = text[text.index('<iframe id="replay"'):]
    assert "__VISER_EMBED_DATA__" in frame[:frame.index("></iframe>")]  # the same replay, inside the report


def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp, hex ip:port)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            ip, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":  # LISTEN
                found.append(ip)
    return found


def test_live_replay_server_listens_on_127_0_0_1_only(run_dir):
    out, _ = run_dir
    from qpdual.evaluation.replay import _free_port, serve_replay

    port = _free_port()
    thread = threading.Thread(target=serve_replay, args=(out,), kwargs=dict(port=port, duration=2.5), daemon=True)
    thread.start()
    deadline = time.monotonic() + 3.0
    while not _listening(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    addresses = _listening(port)
    thread.join(timeout=10)
    assert addresses == ["0100007F"]  # 127.0.0.1, little-endian hex; nothing on 0.0.0.0 or ::
    assert not thread.is_alive()


def test_the_video_is_mp4_at_the_requested_size(run_dir):
    out, outcome = run_dir
    from qpdual.evaluation.video import mp4_available

    if not mp4_available():
        assert outcome.video.suffix == ".gif"
        return
    import imageio.v3 as iio

    assert outcome.video == out / "run.mp4"
    frames = iio.imread(outcome.video)
    assert frames.shape[1:] == (120, 160, 3)
    assert frames.shape[0] == len(outcome.result.log.t[::20])  # 5 frames per simulated second at 100 Hz


def test_a_rerun_without_video_removes_the_previous_video(run_dir, tmp_path):
    out, _ = run_dir
    assert (out / "run.mp4").exists() or (out / "run.gif").exists()
    for stale in ("run.gif", "replay.html", "report.html"):
        (out / stale).write_text("from the previous run")
    before = np.load(out / "replay.npz")["t"].size
    outcome = run_task("pick_and_raise", out.parent / "skills", out=out, plots=False)
    assert outcome.video is None
    for stale in ("run.mp4", "run.gif", "replay.html", "report.html"):  # plots=False writes no report.html
        assert not (out / stale).exists(), stale
    assert np.load(out / "replay.npz")["t"].size == before  # replaced by this run's (same length, 4 s)
    assert outcome.result.log.metadata.task == "pick_and_raise"
