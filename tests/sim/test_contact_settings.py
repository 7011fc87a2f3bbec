"""The scene's contact settings hold a parcel squeezed between two palms without creep.

Creep = the parcel's vertical speed (mm/s) averaged over 3 s, after 1 s of settling.
Measured with the defaults (PhysicsSpec, ContactSpec): 0.00035 mm/s on the pad rig,
below 0.0002 mm/s in the iCub scene; MuJoCo's previous settings (no noslip, default
solref/solimp) creep 0.30 mm/s on the rig. Thresholds leave a 5x margin.
"""

from __future__ import annotations

import mujoco
import pytest

from qpdual.sim.placement import place_in_grasp
from qpdual.sim.scene import ContactSpec, ParcelSpec, PhysicsSpec, Scene
from qpdual.sim.sensing import PalmContactForce, SlipMonitor
from sim_rigs import squeeze_rig


def _rig_creep_mm_per_s(**kwargs) -> float:
    model, data = squeeze_rig(**kwargs)
    dt = model.opt.timestep
    mujoco.mj_step(model, data, nstep=int(round(1.0 / dt)))
    z0 = data.qpos[4]
    mujoco.mj_step(model, data, nstep=int(round(3.0 / dt)))
    return (data.qpos[4] - z0) / 3.0 * 1e3


@pytest.mark.parametrize("timestep", [0.001, 0.002])
def test_default_settings_hold_a_squeezed_box_without_creep(timestep):
    creep = _rig_creep_mm_per_s(squeeze_force=5.0, mass=0.4, physics=PhysicsSpec(timestep=timestep))
    assert abs(creep) < 0.002


def test_soft_mujoco_defaults_creep_measurably_on_the_same_rig():
    # guards the test above: the rig does detect creep when the settings allow it
    soft = ContactSpec(solref=(0.02, 1.0), solimp=(0.9, 0.95, 0.001, 0.5, 2.0), torsional_friction=0.005)
    creep = _rig_creep_mm_per_s(physics=PhysicsSpec(noslip_iterations=0), contact=soft)
    assert creep == pytest.approx(-0.30, rel=0.1)


def test_icub_palms_hold_the_parcel_without_creep_or_slip():
    scene = Scene(parcel=ParcelSpec(mass=0.4, position=(-0.28, 0.0, 0.0)), table=None)
    place_in_grasp(scene, squeeze=0.00095)  # about 5.5 N with the servo stiffness
    force = PalmContactForce.from_scene(scene)
    slip = SlipMonitor.from_scene(scene)
    scene.step(1000)
    slip.capture()
    z0 = scene.parcel_pose()[2, 3]
    scene.step(3000)
    reading = slip.update()
    creep = (scene.parcel_pose()[2, 3] - z0) / 3.0 * 1e3
    assert force.read() == pytest.approx([5.5, 5.5], abs=0.5)  # a few N, as in a transport
    assert abs(creep) < 0.002
    assert reading.drift.max() < 1e-5  # m over 3 s
    assert reading.rotation.max() < 2e-4  # rad
