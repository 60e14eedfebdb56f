"""The ego car's sensors, rendered and ray-cast in the MuJoCo world: ``camera`` and ``lidar``.

Import the submodules (``ego_sim.sensors.camera``, ``ego_sim.sensors.lidar``); this package
imports nothing.
"""
