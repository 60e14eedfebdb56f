"""The MuJoCo side of the co-simulation: the scene, the physical ego car, the traffic pool.

Importing this package imports ``mujoco`` (this package owns it, with ``ego_sim.sensors``).
"""

from ego_sim.world.scene import CarParams
from ego_sim.world.world import World

__all__ = ["CarParams", "World"]
