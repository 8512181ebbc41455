"""Uncertainty propagation through GP dynamics models, behind one interface."""

from torchpilco.propagation.base import Augmentation, PolicyLike, Propagator
from torchpilco.propagation.linearization import Linearization
from torchpilco.propagation.moment_matching import MomentMatching, se_moments
from torchpilco.propagation.particles import ParticleSampling

__all__ = [
    "Augmentation",
    "Linearization",
    "MomentMatching",
    "ParticleSampling",
    "PolicyLike",
    "Propagator",
    "se_moments",
]
