"""Small MuJoCo rigs for the sensing and contact tests, built with the scene's settings.

The squeeze rig: two palm pads (the iCub pad's size, 70 x 60 x 8 mm) on slide joints
along y, each pushed toward a free box by a motor of known force, the box held against
gravity by friction alone. In equilibrium each pad's contact normal force equals its
motor force exactly (the slide joints carry nothing else), which makes it a reference
for the force reading and the rig on which creep is measured.
"""

from __future__ import annotations

import mujoco

from qpdual.sim.scene import ContactSpec, PhysicsSpec


def squeeze_rig(
    squeeze_force: float = 5.0,
    mass: float = 0.4,
    friction: float = 1.0,
    half_width: float = 0.12,
    physics: PhysicsSpec | None = None,
    contact: ContactSpec | None = None,
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    ph = physics or PhysicsSpec()
    c = contact or ContactSpec()
    cone = "elliptic" if ph.cone == "elliptic" else "pyramidal"
    solref = " ".join(map(str, c.solref))
    solimp = " ".join(map(str, c.solimp))
    fr = f"{friction} {c.torsional_friction} {c.rolling_friction}"
    xml = f"""
<mujoco>
  <option timestep="{ph.timestep}" impratio="{ph.impratio}" noslip_iterations="{ph.noslip_iterations}"
          cone="{cone}" integrator="implicitfast" gravity="{' '.join(map(str, ph.gravity))}"/>
  <default><geom condim="{c.condim}" solref="{solref}" solimp="{solimp}" friction="{fr}"/></default>
  <worldbody>
    <body name="left_pad" pos="0 {-half_width - 0.004} 0">
      <joint name="left" type="slide" axis="0 1 0" damping="2"/>
      <geom name="left_pad" type="box" size="0.035 0.004 0.03" mass="0.25"/>
    </body>
    <body name="right_pad" pos="0 {half_width + 0.004} 0">
      <joint name="right" type="slide" axis="0 1 0" damping="2"/>
      <geom name="right_pad" type="box" size="0.035 0.004 0.03" mass="0.25"/>
    </body>
    <body name="parcel">
      <freejoint/>
      <geom name="parcel" type="box" size="0.06 {half_width} 0.06" mass="{mass}" priority="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="left" gear="1"/>
    <motor joint="right" gear="-1"/>
  </actuator>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.ctrl[:] = squeeze_force
    return model, data


def geom_id(model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
