"""The policy interface: a deterministic map and its moment-matched Gaussian version."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Prediction

__all__ = ["Policy"]


class Policy(nn.Module, ABC):
    """Base class of policies ``u = pi(x, theta)``.

    Args:
        state_dim: ``D``.
        action_dim: ``F``.
    """

    def __init__(self, state_dim: int, action_dim: int) -> None:
        super().__init__()
        self.state_dim = state_dim
        self.action_dim = action_dim

    @abstractmethod
    def forward(self, x: Tensor) -> Tensor:
        """Actions `... x F` for a batch of states `... x D`."""

    @abstractmethod
    def predict(self, x: Gaussian) -> Prediction:
        """The action's Gaussian for a Gaussian state.

        Args:
            x: state Gaussian, mean `D`, cov `D x D`.

        Returns:
            Prediction with mean `F`, cov `F x F` and cross_cov ``cov[x, u]`` `D x F`.
        """

    @property
    def num_parameters(self) -> int:
        """Number of free (trainable) scalars."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
