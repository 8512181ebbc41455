"""walkers: legged-locomotion simulators as Gymnasium environments.

This package does not import torchpilco.
"""

from walkers.compass_gait import CompassGaitEnv, CompassGaitParams

__all__ = ["CompassGaitEnv", "CompassGaitParams"]
