"""Geometry shared by perception and control: the camera model (``camera``), image <-> road lines.

Pure functions of :class:`~ego_sim.types.CameraSpec`; perception (which finds the
lines) and control (which steers by them) both import this and never each other.
"""
