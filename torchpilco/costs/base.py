"""The cost interface: ``c(x)`` on points and its exact moments under a Gaussian."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from torch import Tensor, nn

from torchpilco.distributions import Gaussian

__all__ = ["Cost", "ExpectedCost"]


@dataclass
class ExpectedCost:
    """Mean and variance of ``c(x)`` for a random state ``x``.

    Attributes:
        mean: `...`, ``E[c(x)]``.
        var: `...`, ``var[c(x)]``.
    """

    mean: Tensor
    var: Tensor


class Cost(nn.Module, ABC):
    """Base class of immediate costs."""

    @abstractmethod
    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of a batch of states `... x D`."""

    @abstractmethod
    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c(x)]`` and ``var[c(x)]`` for ``x ~ N(mean, cov)``.

        A :class:`~torchpilco.distributions.Particles` input gives the sample mean
        and variance of ``c`` over its particles (unbiased) instead.
        """
