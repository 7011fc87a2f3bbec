"""Simulation (the only MuJoCo importer).

- :mod:`~qpdual.sim.scene`: the iCub, table, parcel and run-time obstacles; contact settings.
- :mod:`~qpdual.sim.sensing`: palm contact force, parcel slip, obstacle clearance, sensor faults.
- :mod:`~qpdual.sim.placement`: put the robot in a two-hand grasp (set-up IK).
- :mod:`~qpdual.sim.tasks`: task files (YAML schema, validation).
- :mod:`~qpdual.sim.teaching`: kinesthetic teaching in the viewer, recorded as demonstrations.
"""

import os as _os
import sys as _sys

# Offscreen rendering (videos) without a display: MuJoCo picks its OpenGL back end once,
# when it is first imported, from MUJOCO_GL (default GLFW, which needs a display). Choose
# EGL before that first import when there is no display and the caller chose nothing, so
# ``run_task(video=True)`` works from Python as it does from the CLI. A display, or a
# MUJOCO_GL set by the caller, is left alone.
if ("mujoco" not in _sys.modules and not _os.environ.get("MUJOCO_GL") and _sys.platform.startswith("linux")
        and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"))):
    _os.environ["MUJOCO_GL"] = "egl"
