"""A MuJoCo planar spring-legged biped in the spirit of the JenaWalker II (paper Sec. III-B).

Public API: ``BipedEnv`` (Gymnasium env), ``BipedParams`` (physical parameters),
``HipOscillator`` (the standing-to-running hip controller), ``generate_dataset`` (the 7.5 s
time series and 60 Hz learning pairs), ``simulate``, ``gait_metrics`` and
``OBSERVATION_NAMES`` (the 23 state names of math.md Sec. 9).
"""

from walkers.biped.controller import HipOscillator
from walkers.biped.data import (
    CONTROL_NAMES,
    draw_observation,
    gait_metrics,
    generate_dataset,
    log_to_rerun,
    simulate,
)
from walkers.biped.env import (
    OBSERVATION_NAMES,
    BipedEnv,
    BipedParams,
    load_model,
    standing_state,
)

__all__ = [
    "BipedEnv",
    "BipedParams",
    "CONTROL_NAMES",
    "HipOscillator",
    "OBSERVATION_NAMES",
    "draw_observation",
    "gait_metrics",
    "generate_dataset",
    "load_model",
    "log_to_rerun",
    "simulate",
    "standing_state",
]
