"""Kinesthetic teaching in simulation: drag the iCub's hand in the MuJoCo viewer, record it.

On the iCub, kinesthetic teaching sets all joints in gravity compensation so the teacher
can move the arms by hand (Pairet et al. 2018, "Experimental Platform"). Here:

- the scene is compiled with ``gravity_compensation=True`` (``body_gravcomp = 1`` on every
  robot body: MuJoCo applies :math:`-m_b g` at each body's centre of mass, so the arm
  floats);
- the position servos are switched off by zeroing their gains (``kp`` in ``gainprm[0]``,
  ``-kp``/``-kv`` in ``biasprm[1:3]``): the actuator force is then exactly 0 and only the
  joints' viscous damping (0.5 N m s/rad) and armature resist the teacher, which is what
  makes the drag feel like a compliant robot and stops the arm once released. (The
  alternative, servos following the current position with a low stiffness, pulls the
  arm back toward wherever the last target was and so biases the demonstration.)
  :meth:`KinestheticTeaching.exit` restores the gains with the targets at the current
  configuration, so the robot holds where the teacher left it;
- a person drags the hand in ``mujoco.viewer.launch_passive`` (double-click a body,
  Ctrl + right-drag to pull it: a perturbation force in ``xfrc_applied``); headless,
  the same effect comes from writing ``data.xfrc_applied`` on the hand body;
- the chosen frame (a hand, the object frame between the hands, or the parcel) is
  sampled at a fixed rate and written as a demonstration file
  (:mod:`qpdual.skills.demonstrations`: ``t`` s, ``position`` m, ``orientation`` wxyz,
  optional ``force`` N, metadata ``source = "kinesthetic_sim"``).
"""

from __future__ import annotations

import os
import time as _time
from typing import Literal

import mujoco
import numpy as np

from qpdual.sim.scene import Scene
from qpdual.sim.sensing import PalmContactForce
from qpdual.skills.demonstrations import Demonstration, save_demonstration

TeachFrame = Literal["left_hand", "right_hand", "object", "parcel"]
FRAMES: tuple[str, ...] = ("left_hand", "right_hand", "object", "parcel")


class KinestheticTeaching:
    """Gravity-compensated, servo-free robot and a fixed-rate recorder of one frame.

    Parameters
    ----------
    scene:
        A scene built with ``gravity_compensation=True``.
    frame:
        What is recorded: ``left_hand``/``right_hand`` (the hand frame), ``object`` (the
        object frame {O} of the closed chain: midpoint of the two hands, orientation of
        the left hand), or ``parcel`` (the parcel body).
    rate:
        Sampling rate (Hz); samples are taken at :math:`t_0 + k/\\text{rate}`.
    record_force:
        Also record the mean palm-parcel normal force (N) of the two hands.
    """

    def __init__(
        self,
        scene: Scene,
        frame: TeachFrame = "right_hand",
        rate: float = 100.0,
        record_force: bool = False,
    ) -> None:
        if not scene.gravity_compensation:
            raise ValueError("kinesthetic teaching needs Scene(..., gravity_compensation=True): the arms must float")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        if frame == "parcel" and scene.parcel_body < 0:
            raise ValueError("frame 'parcel' needs a scene with a parcel")
        if not rate > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate}")
        self.scene = scene
        self.frame = frame
        self.rate = float(rate)
        self._force = PalmContactForce.from_scene(scene) if record_force else None
        m = scene.model
        self._act = np.concatenate([scene.actuator_index, scene.velocity_actuator_index])
        self._gains = (m.actuator_gainprm[self._act, 0].copy(), m.actuator_biasprm[self._act, 1:3].copy())
        self.active = False
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self._q: list[np.ndarray] = []
        self._f: list[float] = []
        self._next = 0.0
        self._quat = np.empty(4)

    # ------------------------------------------------------------------ mode
    def enter(self) -> None:
        """Servos off (gains zeroed), recording from now on."""
        m = self.scene.model
        m.actuator_gainprm[self._act, 0] = 0.0
        m.actuator_biasprm[self._act, 1:3] = 0.0
        self.active = True
        self._next = float(self.scene.data.time)
        self.sample()

    def exit(self) -> None:
        """Servos back on, holding the configuration the teacher left."""
        m = self.scene.model
        m.actuator_gainprm[self._act, 0] = self._gains[0]
        m.actuator_biasprm[self._act, 1:3] = self._gains[1]
        self.scene.set_position_targets(self.scene.joint_positions())
        self.scene.data.xfrc_applied[:] = 0.0
        self.active = False

    def hand_body(self, side: str) -> int:
        """The body carrying the hand's geoms (where a drag force is applied)."""
        return int(self.scene.model.geom_bodyid[self.scene.pad_geom[side]])

    # ------------------------------------------------------------------ recording
    def _pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.scene
        if self.frame == "parcel":
            T = s.parcel_pose()
        elif self.frame == "object":
            T = s.hand_pose("left")
            T[:3, 3] = 0.5 * (T[:3, 3] + s.hand_pose("right")[:3, 3])
        else:
            T = s.hand_pose("left" if self.frame == "left_hand" else "right")
        mujoco.mju_mat2Quat(self._quat, T[:3, :3].ravel())
        return T[:3, 3].copy(), self._quat.copy()

    def sample(self) -> None:
        """Record one sample now (normally called by :meth:`step` at the rate)."""
        p, q = self._pose()
        self._t.append(float(self.scene.data.time))
        self._p.append(p)
        self._q.append(q)
        if self._force is not None:
            self._f.append(float(np.mean(self._force.read())))
        self._next += 1.0 / self.rate

    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps, sampling whenever a sample time is reached."""
        d = self.scene.data
        eps = 1e-9
        for _ in range(int(n)):
            mujoco.mj_step(self.scene.model, d)
            if self.active and d.time >= self._next - eps:
                self.sample()

    @property
    def n_samples(self) -> int:
        return len(self._t)

    def demonstration(self, skill: str = "kinesthetic", **metadata: object) -> Demonstration:
        """The recording as a :class:`~qpdual.skills.demonstrations.Demonstration`."""
        if len(self._t) < 2:
            raise ValueError(f"need at least 2 samples to make a demonstration, have {len(self._t)}")
        t = np.asarray(self._t) - self._t[0]
        meta = {
            "source": "kinesthetic_sim",
            "frame": "root_link",  # every recorded pose is expressed in root_link
            "recorded_frame": self.frame,
            "rate_hz": self.rate,
            "skill": skill,
            "units": {"time": "s", "position": "m", "force": "N"},
        }
        meta.update(metadata)
        return Demonstration(
            t=t,
            position=np.asarray(self._p),
            orientation=np.asarray(self._q),
            force=None if self._force is None else np.asarray(self._f),
            metadata=meta,
            source="kinesthetic_sim",
        )

    def save(self, path: str | os.PathLike[str], skill: str = "kinesthetic", **metadata: object) -> Demonstration:
        """Write the recording (``.npz`` or ``.csv``) and return it."""
        demo = self.demonstration(skill, **metadata)
        save_demonstration(path, demo)
        return demo


def teach_in_viewer(
    scene: Scene,
    path: str | os.PathLike[str],
    frame: TeachFrame = "right_hand",
    rate: float = 100.0,
    duration: float | None = None,
    record_force: bool = False,
) -> Demonstration:
    """Open the MuJoCo viewer, let a person drag the robot, and save the recording.

    Double-click the hand, then Ctrl + right-drag to pull it. The simulation runs in real
    time; recording stops when the viewer is closed or after ``duration`` seconds.
    """
    import mujoco.viewer  # needs a display

    session = KinestheticTeaching(scene, frame=frame, rate=rate, record_force=record_force)
    session.enter()
    dt = scene.model.opt.timestep
    t_end = None if duration is None else scene.data.time + duration
    with mujoco.viewer.launch_passive(scene.model, scene.data) as viewer:
        wall0, sim0 = _time.perf_counter(), scene.data.time
        while viewer.is_running() and (t_end is None or scene.data.time < t_end):
            session.step(max(1, int(round(1.0 / 60.0 / dt))))
            viewer.sync()
            ahead = (scene.data.time - sim0) - (_time.perf_counter() - wall0)
            if ahead > 0:
                _time.sleep(ahead)
    session.exit()
    return session.save(path, skill="kinesthetic", recorded_frame=frame)
