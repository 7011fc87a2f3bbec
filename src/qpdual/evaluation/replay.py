"""A finished run in 3-D in the browser (``qpdual replay RUN_DIR``), with viser.

Why viser (the ``replay`` extra) rather than meshcat: it is actively maintained (monthly
releases), ships its web client inside the wheel (no CDN, works offline), has GUI widgets
(the time slider) and, decisively, serializes a scene with its timeline into one
self-contained HTML file (:meth:`viser.infra.StateSerializer.as_html`) that plays from disk
with no server; that file is what report.html embeds. meshcat's static export has no
timeline slider and its Python package has seen few releases.

What is drawn, from the run folder: every geom of the MuJoCo scene (robot, table, parcel,
obstacles while present) from ``replay.npz`` (see :func:`qpdual.evaluation.video.geom_tracks`),
the hand and object frames and the palm force arrows (1 cm per N, along each palm's
normal) from the run log (``run.npz``/``run.json``). No MuJoCo import here.

The live server binds 127.0.0.1 only.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qpdual.evaluation.log import EvaluationError, RunLog
from qpdual.files import atomic_write_text

#: MuJoCo's mjtGeom codes used by the scene.
_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = 2, 3, 4, 5, 6
#: Force arrow length per newton [m/N].
FORCE_SCALE = 0.01
LOCALHOST = "127.0.0.1"


@dataclass(frozen=True)
class ReplayData:
    """What a replay shows, per frame: geoms (from ``replay.npz``) and the log's frames."""

    t: np.ndarray  # (F,) s
    name: np.ndarray
    type: np.ndarray
    size: np.ndarray
    rgba: np.ndarray
    position: np.ndarray  # (F, G, 3)
    quaternion: np.ndarray  # (F, G, 4) wxyz
    visible: np.ndarray  # (F, G)
    hand_position: np.ndarray | None  # (F, 2, 3)
    hand_quaternion: np.ndarray | None  # (F, 2, 4)
    parcel_position: np.ndarray | None  # (F, 3)
    parcel_quaternion: np.ndarray | None  # (F, 4)
    force: np.ndarray | None  # (F, 2) N, NaN when not sensed
    phase: np.ndarray | None = None  # (F,) index into qpdual.evaluation.log.PHASES
    task: str = ""

    def status(self, k: int) -> str:
        """Frame ``k`` in words: time, phase, palm forces."""
        from qpdual.evaluation.log import PHASES

        words = [f"t = {self.t[k]:.2f} s"]
        if self.phase is not None:
            words.append(PHASES[int(self.phase[k])])
        if self.force is not None and np.all(np.isfinite(self.force[k])):
            words.append(f"palm forces {self.force[k, 0]:.1f} N (left), {self.force[k, 1]:.1f} N (right)")
        return ", ".join(words)


def load_replay(folder: str | os.PathLike[str]) -> ReplayData:
    """Read ``replay.npz`` (and the run log, when there) of a run folder."""
    folder = Path(folder)
    path = folder / "replay.npz"
    if not path.is_file():
        raise EvaluationError(str(folder), "replay.npz", "a run folder written by 'qpdual run' (it writes replay.npz)",
                              "missing")
    with np.load(path, allow_pickle=False) as z:
        need = ("t", "name", "type", "size", "rgba", "position", "quaternion", "visible")
        missing = [k for k in need if k not in z.files]
        if missing:
            raise EvaluationError(str(path), ", ".join(missing), "every replay array", "missing")
        d = {k: z[k] for k in need}
    extra: dict[str, Any] = dict(hand_position=None, hand_quaternion=None, parcel_position=None,
                                 parcel_quaternion=None, force=None)
    if (folder / "run.json").is_file():
        log = RunLog.load(folder / "run")
        idx = np.clip(np.searchsorted(log.t, d["t"] - 1e-9), 0, log.size - 1)
        extra = dict(hand_position=log.hand_position[idx], hand_quaternion=log.hand_quaternion[idx],
                     parcel_position=log.parcel_position[idx], parcel_quaternion=log.parcel_quaternion[idx],
                     force=log.contact_force[idx], phase=log.phase[idx], task=log.metadata.task)
    return ReplayData(**d, **extra)


def _capsule_mesh(radius: float, half_length: float, n: int = 16, rings: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of a capsule along z (MuJoCo's convention)."""
    rows = []
    for k in range(rings, -1, -1):  # bottom cap, from the pole up
        a = -math.pi / 2 * k / rings
        rows.append((radius * math.cos(a), -half_length + radius * math.sin(a)))
    for k in range(rings + 1):  # top cap
        a = math.pi / 2 * k / rings
        rows.append((radius * math.cos(a), half_length + radius * math.sin(a)))
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    verts = np.array([[r * math.cos(p), r * math.sin(p), z] for r, z in rows for p in phi])
    faces = []
    for i in range(len(rows) - 1):
        for j in range(n):
            a, b = i * n + j, i * n + (j + 1) % n
            c, d = a + n, b + n
            faces += [(a, b, d), (a, d, c)]
    return verts.astype(np.float32), np.array(faces, dtype=np.uint32)


def _box_mesh(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float32) * half
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4),
         (1, 5, 7), (1, 7, 3)]
    return v.astype(np.float32), np.array(f, dtype=np.uint32)


def geom_mesh(kind: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a MuJoCo primitive with MuJoCo's ``size`` convention, or None."""
    if kind == _BOX:
        return _box_mesh(np.asarray(size, dtype=np.float32))
    if kind == _SPHERE:
        return _capsule_mesh(float(size[0]), 0.0)
    if kind == _CAPSULE:
        return _capsule_mesh(float(size[0]), float(size[1]))
    if kind == _CYLINDER:
        return _capsule_mesh(float(size[0]), float(size[1]), rings=1)
    if kind == _ELLIPSOID:
        v, f = _capsule_mesh(1.0, 0.0)
        return (v * np.asarray(size, dtype=np.float32)).astype(np.float32), f
    return None


class ReplayScene:
    """The replay's scene on a :class:`viser.ViserServer`: :meth:`show` poses frame ``k``."""

    def __init__(self, server: Any, data: ReplayData) -> None:
        self.server = server
        self.data = data
        scene = server.scene
        scene.set_up_direction("+z")
        camera = getattr(server, "initial_camera", None)
        if camera is not None:  # in front of the robot, to its right, looking at the parcel
            camera.position = (-1.0, 0.45, 0.35)
            camera.look_at = (-0.27, 0.0, -0.02)
        self.geoms: list[Any] = []
        for g in range(len(data.name)):
            mesh = geom_mesh(int(data.type[g]), data.size[g])
            if mesh is None:
                self.geoms.append(None)
                continue
            rgba = data.rgba[g]
            self.geoms.append(scene.add_mesh_simple(
                f"/scene/{data.name[g] or f'geom_{g}'}", mesh[0], mesh[1],
                color=tuple(int(255 * c) for c in rgba[:3]), opacity=float(rgba[3]) if rgba[3] < 1 else None))
        self.frames = []
        if data.hand_position is not None:
            for side in ("left", "right"):
                self.frames.append(scene.add_frame(f"/frames/{side}_hand", axes_length=0.05, axes_radius=0.002))
            self.frames.append(scene.add_frame("/frames/object", axes_length=0.08, axes_radius=0.003))
        self.arrows = []
        if data.force is not None:
            for side, colour in (("left", (30, 90, 255)), ("right", (230, 40, 40))):
                self.arrows.append(scene.add_line_segments(f"/forces/{side}", np.zeros((1, 2, 3), np.float32),
                                                           colour, thickness=0.004))

    def show(self, k: int) -> None:
        d = self.data
        k = int(np.clip(k, 0, len(d.t) - 1))
        for g, handle in enumerate(self.geoms):
            if handle is None:
                continue
            handle.visible = bool(d.visible[k, g])
            if handle.visible:
                handle.position = tuple(float(v) for v in d.position[k, g])
                handle.wxyz = tuple(float(v) for v in d.quaternion[k, g])
        if self.frames:  # (built when the recording has the hands' and the parcel's poses)
            assert d.hand_position is not None and d.hand_quaternion is not None
            assert d.parcel_position is not None and d.parcel_quaternion is not None
            for i in range(2):
                self.frames[i].position = tuple(float(v) for v in d.hand_position[k, i])
                self.frames[i].wxyz = tuple(float(v) for v in d.hand_quaternion[k, i])
            self.frames[2].position = tuple(float(v) for v in d.parcel_position[k])
            self.frames[2].wxyz = tuple(float(v) for v in d.parcel_quaternion[k])
        if self.arrows:  # (built when the recording has the forces, with the hands' poses)
            assert d.force is not None and d.hand_position is not None and d.hand_quaternion is not None
            for i, sign in enumerate((-1.0, 1.0)):  # palm normal: -z (left), +z (right) of the hand frame
                f = float(d.force[k, i])
                w, x, y, z = d.hand_quaternion[k, i]
                normal = sign * np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
                p = d.hand_position[k, i]
                visible = math.isfinite(f) and f > 1e-3
                self.arrows[i].visible = visible
                if visible:
                    # the palm pushes the parcel along its outward normal
                    self.arrows[i].points = np.array([[p, p + normal * f * FORCE_SCALE]], dtype=np.float32)


def _server(port: int = 0):
    try:
        import viser
    except ImportError:
        raise EvaluationError("qpdual replay", "viser", "the 'replay' extra: pip install 'qpdual[replay]' (viser)",
                              "not installed") from None
    return viser.ViserServer(host=LOCALHOST, port=port or _free_port(), verbose=False)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def write_replay_html(folder: str | os.PathLike[str], *, fps: float | None = None) -> Path:
    """``replay.html``: the replay as one offline HTML file (viser's playback, with its own
    time bar), playable from disk; returns its path."""
    import contextlib
    import io

    folder = Path(folder)
    data = load_replay(folder)
    quiet = contextlib.redirect_stdout(io.StringIO())  # viser announces its (unused) URL
    with quiet:
        server = _server()
    try:
        scene = ReplayScene(server, data)
        scene.show(0)
        serializer = server.get_scene_serializer()
        for k in range(len(data.t)):
            scene.show(k)
            dt = (data.t[k + 1] - data.t[k]) if k + 1 < len(data.t) else 0.0
            serializer.insert_sleep(float(dt) if fps is None else 1.0 / fps)
        path = folder / "replay.html"
        atomic_write_text(path, serializer.as_html())
    finally:
        with quiet:
            server.stop()
    return path


def serve_replay(folder: str | os.PathLike[str], *, port: int = 8080, open_browser: bool = False,
                 duration: float | None = None) -> None:
    """Serve the replay live on http://127.0.0.1:``port`` with a time slider and a play
    button, until Ctrl-C (or ``duration`` s)."""
    data = load_replay(folder)
    server = _server(port)
    scene = ReplayScene(server, data)
    slider = server.gui.add_slider("t [s]", min=float(data.t[0]), max=float(data.t[-1]),
                                   step=float(np.min(np.diff(data.t))) if len(data.t) > 1 else 0.01,
                                   initial_value=float(data.t[0]))
    playing = server.gui.add_checkbox("play", initial_value=False)
    status = server.gui.add_markdown(data.status(0))
    server.gui.add_markdown(f"**{data.task or Path(folder).name}**: hands and object frames (RGB = xyz); "
                            f"force arrows {FORCE_SCALE * 100:.0f} cm per N (left blue, right red)")

    @slider.on_update
    def _(_event) -> None:
        k = int(np.searchsorted(data.t, slider.value - 1e-9))
        scene.show(k)
        status.content = data.status(min(k, len(data.t) - 1))

    scene.show(0)
    url = f"http://{LOCALHOST}:{server.get_port()}"
    print(f"replay of {folder}: {url} (Ctrl-C to stop)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    start = time.monotonic()
    try:
        while duration is None or time.monotonic() - start < duration:
            time.sleep(0.04)
            if playing.value:
                k = int(np.searchsorted(data.t, slider.value - 1e-9)) + 1
                slider.value = float(data.t[k % len(data.t)])
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
