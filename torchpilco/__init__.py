"""torchpilco: data-efficient model-based policy search (PILCO) in PyTorch and GPyTorch."""

from torchpilco.distributions import Gaussian, Particles, Prediction
from torchpilco.models import FitConfig, GPDynamicsModel
from torchpilco.propagation import (
    Linearization,
    MomentMatching,
    ParticleSampling,
    Propagator,
)

__version__ = "0.1.0"

__all__ = [
    "FitConfig",
    "GPDynamicsModel",
    "Gaussian",
    "Linearization",
    "MomentMatching",
    "ParticleSampling",
    "Particles",
    "Prediction",
    "Propagator",
    "__version__",
]
