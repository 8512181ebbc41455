"""The linear policy ``u' = A x + b``, optionally bounded by the sine saturation."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.policies.base import Policy
from torchpilco.policies.saturation import _saturate, _squash, as_max_action

__all__ = ["LinearPolicy"]


def _check_state(policy: Policy, x: object, ref: Tensor) -> Gaussian:
    """Raise unless ``x`` is a Gaussian over the policy's state with the parameters' dtype."""
    if not isinstance(x, Gaussian):
        raise TypeError(f"predict expects a torchpilco.Gaussian, got {type(x).__name__}")
    if x.dim != policy.state_dim:
        raise ValueError(
            f"{type(policy).__name__} has state_dim {policy.state_dim}, got a {x.dim}-dim Gaussian"
        )
    if x.dtype != ref.dtype:
        raise TypeError(
            f"Gaussian dtype {x.dtype} does not match the policy's {ref.dtype} "
            "(convert the policy with .to(dtype), e.g. policy.double())"
        )
    return x


def _check_points(policy: Policy, x: object, ref: Tensor) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"expected a `... x D` torch.Tensor of states, got {type(x).__name__}")
    if x.dim() < 1 or x.shape[-1] != policy.state_dim:
        raise ValueError(
            f"{type(policy).__name__} has state_dim {policy.state_dim}, got states of shape "
            f"{tuple(x.shape)}"
        )
    if x.dtype != ref.dtype:
        raise TypeError(
            f"state dtype {x.dtype} does not match the policy's {ref.dtype} "
            "(convert the policy with .to(dtype), e.g. policy.double())"
        )
    return x


def _check_dims(state_dim: int, action_dim: int) -> None:
    for name, v in (("state_dim", state_dim), ("action_dim", action_dim)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")


class LinearPolicy(Policy):
    """``u = A x + b`` (exact moments), optionally squashed to ``[-u_max, u_max]``.

    Without ``max_action`` the action is Gaussian for a Gaussian state and
    :meth:`predict` is exact: mean ``A m + b``, cov ``A S A^T``, cross_cov ``S A^T``.
    With ``max_action`` the pre-saturation ``u' = A x + b`` passes through
    :func:`~torchpilco.policies.saturation.saturate` (exact moments of the squashed
    Gaussian, and ``cov[x, u]`` exact since ``x`` and ``u'`` are jointly Gaussian).

    Parameters: ``weight`` `F x D` (``A``) and ``bias`` `F` (``b``), ``F (D + 1)`` in
    all, drawn from a standard normal at construction (:meth:`init_random`).

    Args:
        state_dim: ``D``.
        action_dim: ``F``.
        max_action: None (unbounded), a positive scalar or `F` bounds.
        generator: random-number generator of the initialisation.
    """

    max_action: Tensor | None

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        max_action: float | Sequence[float] | Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        _check_dims(state_dim, action_dim)
        super().__init__(state_dim, action_dim)
        self.weight = nn.Parameter(torch.empty(action_dim, state_dim))
        self.bias = nn.Parameter(torch.empty(action_dim))
        u_max = None if max_action is None else as_max_action(max_action, action_dim)
        self.register_buffer("max_action", u_max)
        self.init_random(generator)

    def init_random(self, generator: torch.Generator | None = None, std: float = 1.0) -> None:
        """Draw ``A`` and ``b`` from ``N(0, std^2)`` (the paper: a standard normal)."""
        with torch.no_grad():
            self.weight.normal_(0.0, std, generator=generator)
            self.bias.normal_(0.0, std, generator=generator)

    def forward(self, x: Tensor) -> Tensor:
        """Actions `... x F` for states `... x D`."""
        _check_points(self, x, self.weight)
        u = x @ self.weight.mT + self.bias
        return u if self.max_action is None else _squash(u, self.max_action)

    def predict(self, x: Gaussian) -> Prediction:
        """The action's moments for ``x ~ N(m, S)`` (mean `... x D`).

        Returns:
            Prediction with mean `... x F`, cov `... x F x F`, cross_cov ``cov[x, u]``
            `... x D x F`.
        """
        _check_state(self, x, self.weight)
        A = self.weight
        pre = Prediction(x.mean @ A.mT + self.bias, A @ x.cov @ A.mT, x.cov @ A.mT)
        return pre if self.max_action is None else _saturate(pre, self.max_action)

    def extra_repr(self) -> str:
        bound = None if self.max_action is None else self.max_action.tolist()
        return f"state_dim={self.state_dim}, action_dim={self.action_dim}, max_action={bound}"
