"""walkers: legged-locomotion simulators as Gymnasium environments.

- :class:`CompassGaitEnv`: the compass gait walker (Byl & Tedrake) on a slope.
- :class:`BipedEnv`: a MuJoCo spring-legged planar biped like the JenaWalker II,
  with :func:`generate_dataset` for its standing-to-running time series.
- :class:`CartPoleSwingUpEnv`: PILCO's classic cart-pole swing-up, for validation.

This package does not import torchpilco.
"""

from walkers.biped import BipedEnv, BipedParams, HipOscillator, generate_dataset
from walkers.cartpole import CartPoleSwingUpEnv
from walkers.compass_gait import CompassGaitEnv, CompassGaitParams

__all__ = [
    "BipedEnv",
    "BipedParams",
    "CartPoleSwingUpEnv",
    "CompassGaitEnv",
    "CompassGaitParams",
    "HipOscillator",
    "generate_dataset",
]
