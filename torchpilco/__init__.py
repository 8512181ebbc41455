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
