"""Simulation (the only MuJoCo importer).

- :mod:`~qpdual.sim.scene`: the iCub, table, parcel and run-time obstacles; contact settings.
- :mod:`~qpdual.sim.sensing`: palm contact force, parcel slip, obstacle clearance, sensor faults.
- :mod:`~qpdual.sim.placement`: put the robot in a two-hand grasp (set-up IK).
- :mod:`~qpdual.sim.tasks`: task files (YAML schema, validation).
- :mod:`~qpdual.sim.teaching`: kinesthetic teaching in the viewer, recorded as demonstrations.
"""
