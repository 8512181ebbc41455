"""torchpilco: data-efficient model-based policy search (PILCO) in PyTorch and GPyTorch."""

from torchpilco.costs import (
    AugmentedCost,
    ConstantCost,
    Cost,
    ExpectedCost,
    QuadraticCost,
    SaturatingCost,
    SumCost,
)
from torchpilco.distributions import Gaussian, Particles, Prediction
from torchpilco.features import (
    AngleFeatures,
    ChainFeatures,
    FeatureMap,
    LinearFeatures,
    TrigFeatures,
    augment_angles,
)
from torchpilco.models import EventGPDynamicsModel, FitConfig, GPDynamicsModel
from torchpilco.policies import LinearPolicy, Policy, RBFPolicy, saturate
from torchpilco.propagation import (
    Linearization,
    MomentMatching,
    ParticleSampling,
    Propagator,
)

__version__ = "0.1.0"

#: the learning loop, imported on first use (it brings gymnasium and tqdm)
_LAZY = {"PILCO": "torchpilco.pilco", "PILCOConfig": "torchpilco.pilco"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'torchpilco' has no attribute {name!r}")


__all__ = [
    "AngleFeatures",
    "AugmentedCost",
    "ChainFeatures",
    "ConstantCost",
    "Cost",
    "EventGPDynamicsModel",
    "ExpectedCost",
    "FeatureMap",
    "FitConfig",
    "GPDynamicsModel",
    "Gaussian",
    "LinearFeatures",
    "LinearPolicy",
    "Linearization",
    "MomentMatching",
    "PILCO",
    "PILCOConfig",
    "ParticleSampling",
    "Particles",
    "Policy",
    "Prediction",
    "Propagator",
    "QuadraticCost",
    "RBFPolicy",
    "SaturatingCost",
    "SumCost",
    "TrigFeatures",
    "__version__",
    "augment_angles",
    "saturate",
]
