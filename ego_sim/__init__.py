"""ego-sim: explainable driving-behavior policies from probabilistic-logic MDPs,
tested in a SUMO (traffic) + MuJoCo (ego car) co-simulation.

Nothing happens at import time: simulators are imported where they are used.
"""

__version__ = "0.1.0"
