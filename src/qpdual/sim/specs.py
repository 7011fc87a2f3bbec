"""The plain data of a scene (parcel, table, physics, contact settings): no MuJoCo import,
so that task files load, and a controller built from one runs, without the simulator
(:mod:`qpdual.sim.scene` builds the MuJoCo model from them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: The shapes of an obstacle.
ObstacleShape = Literal["box", "sphere"]


@dataclass(frozen=True)
class ParcelSpec:
    """The box the two palms hold. Sizes in m (full edge lengths), mass in kg."""

    size: tuple[float, float, float] = (0.12, 0.24, 0.12)
    mass: float = 0.3
    friction: float = 1.0
    position: tuple[float, float, float] = (-0.28, 0.0, -0.02)

    def __post_init__(self) -> None:
        if len(self.size) != 3 or min(self.size) <= 0:
            raise ValueError(f"parcel.size must be three positive lengths in m, got {self.size}")
        if not self.mass > 0:
            raise ValueError(f"parcel.mass must be > 0 kg, got {self.mass}")
        if not self.friction > 0:
            raise ValueError(f"parcel.friction must be > 0, got {self.friction}")
        if len(self.position) != 3:
            raise ValueError(f"parcel.position must be 3 coordinates, got {self.position}")


@dataclass(frozen=True)
class TableSpec:
    """A static table; ``top`` is the height of its top surface in root_link (m)."""

    top: float = -0.08
    centre_xy: tuple[float, float] = (-0.35, 0.0)
    half_extent_xy: tuple[float, float] = (0.2, 0.45)
    thickness: float = 0.04


@dataclass(frozen=True)
class PhysicsSpec:
    r"""Simulation settings: 1 ms step, elliptic cones, impratio 10 and the no-slip solver.

    Why these values: a parcel held only by two palms is a friction-limited load, and
    MuJoCo's friction is *soft*. Each friction row of the constraint solver has the
    regulariser :math:`R_f = R_n / \text{impratio}` with :math:`R_n = A_{ii}(1-d)/d`
    (``d`` from ``solimp``) and only a velocity reference :math:`a_{ref} = -b v` with
    :math:`b = 2/(d_{max}\,\tau)` (``tau`` = ``solref[0]``), so a constant tangential
    load :math:`f` settles at a steady slip velocity :math:`v \approx R_f f / b`: the
    parcel creeps. The no-slip post-solver (``noslip_iterations``) re-solves the friction
    rows without regularisation and removes that slip. Measured on two pads squeezing a
    box at 5 N (0.4 kg, mu = 1, ``tests/sim/test_contact_settings.py`` builds the rig),
    creep in mm/s after 1 s of settling:

    ==============================================  =========  ===================
    settings                                        creep      cost (wall/sim, rig)
    ==============================================  =========  ===================
    impratio 1                                      2.99       1.0x
    impratio 10 (the old default)                   0.30       1.0x
    impratio 100                                    0.030      1.0x
    impratio 10, pad/parcel :class:`ContactSpec`    0.042      1.0x
    impratio 10, noslip 5                           0.0025     1.45x
    impratio 10, noslip 5, :class:`ContactSpec`     0.00035    1.45x
    ==============================================  =========  ===================

    The last row is the default: 0.35 um/s, i.e. 1 um over a
    3 s transport, and the same at a 2 ms step (which halves the cost). In the full
    iCub scene noslip costs about 14 % more per step. Pyramidal cones creep 2.8x more
    than elliptic ones at the same impratio; condim 3/4/6 makes no difference to creep.
    """

    timestep: float = 0.001
    impratio: float = 10.0
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    noslip_iterations: int = 5
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)

    def __post_init__(self) -> None:
        if not 0.0 < self.timestep <= 0.01:
            raise ValueError(f"physics.timestep must be in (0, 0.01] s, got {self.timestep}")
        if not self.impratio >= 1.0:
            raise ValueError(f"physics.impratio must be >= 1, got {self.impratio}")
        if self.noslip_iterations < 0:
            raise ValueError(f"physics.noslip_iterations must be >= 0, got {self.noslip_iterations}")


@dataclass(frozen=True)
class ContactSpec:
    r"""Contact softness of the palm pads and the parcel (MuJoCo ``solref``/``solimp``).

    ``solref = (timeconst, dampratio)``: a stiffer normal and a larger velocity gain
    :math:`b = 2/(d_{max} \tau)` on the friction rows (see :class:`PhysicsSpec`); 5 ms
    keeps :math:`\tau \geq 2\,\Delta t` up to a 2 ms step (MuJoCo's stability rule).
    ``solimp = (d0, dwidth, width, midpoint, power)``: impedance 0.95 rising to 0.99
    within 1 mm of penetration, so the regulariser :math:`(1-d)/d` is 11x smaller than
    at MuJoCo's default 0.9. Together these cut creep 9x without noslip, and 7x on top
    of noslip. The parcel geom also gets ``priority = 1``: its friction, solref and
    solimp then decide every contact it has (pads, table, obstacles) instead of being
    mixed with the other geom's (MuJoCo takes the max friction otherwise, which would
    silently replace a low parcel friction by the pads' 1.0).

    ``torsional_friction`` (m, condim 4): friction moment per unit normal force about
    the contact normal. MuJoCo's box-box collision returns one or two points per palm
    when the faces are not exactly parallel, so the resistance to the parcel turning in
    the palms comes from this coefficient alone, standing for the contact patch (a
    uniform-pressure patch of radius :math:`a` gives :math:`\tfrac{2}{3}\mu a`; the
    iCub palm and fingers span about 10 cm). It matters because the hands hold the
    parcel 3 cm behind its centre (the icub description's ``grasp_offset_x``), so
    gravity turns it about the grasp axis with :math:`m g \cdot 0.03` N m. Measured in
    the iCub scene (0.4 kg, palms squeezing at 5.6 N): 0.005 m (MuJoCo's default) drops
    the parcel, 0.02 m lets it turn 1.7 mrad/s and sink 0.1 mm/s, 0.03 m holds it
    (below 0.001 mm/s).
    """

    solref: tuple[float, float] = (0.005, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    condim: int = 4
    torsional_friction: float = 0.03
    rolling_friction: float = 0.0001
