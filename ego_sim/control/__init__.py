"""Control: the behavior FSM and keep-distance law (``behavior``), lane keeping by eq. 8 (``lateral``).

Control reads what perception reports (``ego_sim.types``) and never imports
perception's modules; both sides share the camera geometry.
"""
