"""The controller's obstacle rows from obstacles as a scene or a tracker reports them.

Scene-free (the MuJoCo closed loop and the ROS 2 controller node both use it): an obstacle
is anything with ``shape`` (``"sphere"`` or ``"box"``), ``position`` (3,) m and ``size``
(sphere: (radius,); box: 3 half extents), in the controller's root frame.
"""

from __future__ import annotations

import numpy as np

#: The eight octants of a box, each covered by one sphere (see obstacle_spheres).
_OCTANTS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])


def obstacle_spheres(obstacles, velocities=None) -> np.ndarray:
    r"""The controller's obstacle spheres ``[x, y, z, r]`` (root_link, m) for the scene's
    obstacles: a sphere as it is; a box (half extents ``h``) as the eight spheres that
    cover its octants, centred at :math:`\pm h/2` with radius :math:`\lVert h \rVert / 2`.
    One bounding sphere of radius :math:`\lVert h \rVert` bulges about 1.7 cm past the faces
    of a 6 cm box and kept the parcel from goals beside it; the octant spheres bulge about
    half as much and still cover the whole box. (Boxes are axis-aligned with root_link.)

    ``velocities`` (one (3,) m/s per obstacle, in the same order): rows
    ``[x, y, z, r, vx, vy, vz]``, each sphere moving with its obstacle."""
    rows = []
    moving = velocities is not None
    for k, ob in enumerate(obstacles):
        tail = list(velocities[k]) if moving else []
        if ob.shape == "sphere":
            rows.append([*ob.position, float(ob.size[0]), *tail])
        else:
            centres, radius = box_cells(np.asarray(ob.size, dtype=float))
            rows.extend([*(ob.position + c), radius, *tail] for c in centres)
    return np.array(rows)


#: Target half size (m) of the cells a box obstacle is cut into (obstacle_spheres): each
#: cell's covering sphere bulges (sqrt(3) - 1) x 7.5 mm = 5.5 mm past the box at most.
BOX_CELL = 0.0075
#: At most this many cells along one axis (a large box bulges more instead of using more rows).
BOX_MAX_CELLS = 4


def box_cells(half: np.ndarray) -> tuple[np.ndarray, float]:
    r"""Cover a box of half extents ``half`` (m, centred at 0) with equal spheres: cut it
    into :math:`n_i = \min(\lceil h_i / c \rceil, n_{max})` cells per axis (``c`` =
    :data:`BOX_CELL`), one sphere per cell through its corners (radius the cell's half
    diagonal). Returns the centres (k, 3) and the radius. The worst bulge past a face is the
    radius minus the cell's half size along that axis: 5.5 mm for cells of 7.5 mm (the
    eight octant spheres of a 3 x 6 x 6 cm box bulged 15 mm through its thin faces, and
    kept parcels from goals beside such boxes: 7 of 1000 campaign scenes)."""
    n = np.minimum(np.maximum(np.ceil(half / BOX_CELL - 1e-9), 1), BOX_MAX_CELLS).astype(int)
    cell = half / n
    axes = [(-half[i] + cell[i] * (2 * np.arange(n[i]) + 1)) for i in range(3)]
    centres = np.array([[x, y, z] for x in axes[0] for y in axes[1] for z in axes[2]])
    return centres, float(np.linalg.norm(cell))

