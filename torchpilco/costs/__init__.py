"""Immediate costs with exact moments under Gaussian states."""

from torchpilco.costs.base import Cost, ExpectedCost
from torchpilco.costs.saturating import (
    AugmentedCost,
    ConstantCost,
    QuadraticCost,
    SaturatingCost,
    SumCost,
)

__all__ = [
    "Cost",
    "ExpectedCost",
    "AugmentedCost",
    "ConstantCost",
    "QuadraticCost",
    "SaturatingCost",
    "SumCost",
]
