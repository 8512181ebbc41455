"""The cost interface: ``c(x)`` on points and its exact moments under a Gaussian."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from numbers import Real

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


def _is_number(k: object) -> bool:
    return isinstance(k, Real) and not isinstance(k, bool)


def _sum(costs: list[Cost], coefficients: list[float] | None = None) -> Cost:
    from torchpilco.costs.saturating import SumCost  # the concrete sum lives with the costs

    return SumCost(costs, coefficients)


class Cost(nn.Module, ABC):
    """Base class of immediate costs.

    Costs combine by arithmetic: ``a + b``, ``a - b``, ``k * a``, ``a / k``, ``-a`` and
    ``sum([...])`` give a :class:`~torchpilco.costs.SumCost`.
    """

    def __add__(self, other):
        if _is_number(other) and other == 0:
            return self  # sum() starts from 0
        if isinstance(other, Cost):
            return _sum([self, other])
        return NotImplemented

    def __radd__(self, other):
        if _is_number(other) and other == 0:
            return self
        if isinstance(other, Cost):
            return _sum([other, self])
        return NotImplemented

    def __sub__(self, other):
        if isinstance(other, Cost):
            return _sum([self, other], [1.0, -1.0])
        return NotImplemented

    def __rsub__(self, other):
        if isinstance(other, Cost):
            return _sum([other, self], [1.0, -1.0])
        return NotImplemented

    def __mul__(self, k):
        if _is_number(k):
            return _sum([self], [float(k)])
        return NotImplemented

    __rmul__ = __mul__

    def __truediv__(self, k):
        if _is_number(k):
            return _sum([self], [1.0 / float(k)])
        return NotImplemented

    def __neg__(self):
        return _sum([self], [-1.0])

    @abstractmethod
    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of a batch of states `... x D`."""

    @abstractmethod
    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c(x)]`` and ``var[c(x)]`` for ``x ~ N(mean, cov)``.

        A :class:`~torchpilco.distributions.Particles` input gives the sample mean
        and variance of ``c`` over its particles (unbiased) instead.
        """
