"""Policies: the interface, linear and RBF-network policies, and the sine saturation."""

from torchpilco.policies.base import Policy
from torchpilco.policies.linear import LinearPolicy
from torchpilco.policies.rbf import RBFPolicy
from torchpilco.policies.saturation import (
    saturate,
    saturate_points,
    saturation_moments,
)

__all__ = [
    "Policy",
    "LinearPolicy",
    "RBFPolicy",
    "saturate",
    "saturate_points",
    "saturation_moments",
]
