"""Moment-matched sine squashing of actions (math.md Sec. 4).

PILCO bounds a pre-saturation action ``u'`` by

    u = u_max (9 sin u' + sin 3u') / 8,

which lies in ``[-u_max, u_max]`` and is flat at the bounds. For Gaussian ``u'`` the
sines of the augmented vector ``v = [u'; 3u'] = P u'`` (``P = [I; 3I]``, covariance
``P S P^T``) have exact moments, so the mean and covariance of ``u`` are exact. The
input-output covariance follows from Stein's lemma,

    cov[u', u] = S diag(g),   g = E[du/du'] = u_max (9 e^{-s/2} cos mu + 3 e^{-9s/2} cos 3mu) / 8,

which is the exact formula ``cov[v, sin v] = cov[v] diag(e^{-s_v/2} cos mu_v)`` pulled
back through ``P``. If ``u'`` was itself predicted from a state ``x`` with
``C = cov[x, u']``, then ``cov[x, u] = C diag(g)`` (exact when ``x`` and ``u'`` are
jointly Gaussian; no inverse of ``S`` is needed, so a singular ``S`` is fine).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.features.angles import _check_mean_cov, _sinusoid_moments

__all__ = ["saturate", "saturate_points", "saturation_moments", "as_max_action"]


def as_max_action(
    max_action: float | Sequence[float] | Tensor, action_dim: int, dtype=None, device=None
) -> Tensor:
    """Validate a bound and return it as an `F` tensor.

    Args:
        max_action: a positive scalar (the same bound for every action) or `F` bounds.
        action_dim: ``F``.
        dtype: dtype of the result (the default dtype if omitted and not a tensor).
        device: device of the result.

    Returns:
        `F` tensor of positive finite bounds ``u_max``.
    """
    if isinstance(max_action, bool) or max_action is None:
        raise TypeError(f"max_action must be a positive number or `F` numbers, got {max_action!r}")
    if not isinstance(max_action, Tensor):
        try:
            max_action = torch.as_tensor(max_action, dtype=dtype or torch.get_default_dtype())
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(f"max_action must be numeric, got {max_action!r}") from err
    if not max_action.dtype.is_floating_point:
        max_action = max_action.to(dtype or torch.get_default_dtype())
    max_action = max_action.to(dtype=dtype or max_action.dtype, device=device)
    if max_action.dim() == 0:
        max_action = max_action.expand(action_dim).clone()
    if max_action.shape != (action_dim,):
        raise ValueError(
            f"max_action must be a scalar or have shape ({action_dim},), got {tuple(max_action.shape)}"
        )
    if not torch.isfinite(max_action).all() or (max_action <= 0).any():
        raise ValueError(f"max_action must be positive and finite, got {max_action.tolist()}")
    return max_action


def saturate_points(u: Tensor, max_action: float | Sequence[float] | Tensor) -> Tensor:
    """Deterministic squashing ``u_max (9 sin u' + sin 3u') / 8``.

    Args:
        u: `... x F` pre-saturation actions ``u'``.
        max_action: scalar or `F` bounds.

    Returns:
        `... x F` actions in ``[-u_max, u_max]``.
    """
    if not isinstance(u, Tensor) or u.dim() < 1:
        raise TypeError("u must be a `... x F` torch.Tensor")
    return _squash(u, as_max_action(max_action, u.shape[-1], u.dtype, u.device))


def _squash(u: Tensor, u_max: Tensor) -> Tensor:
    """:func:`saturate_points` for a validated `F` tensor ``u_max``."""
    return u_max * (9.0 * torch.sin(u) + torch.sin(3.0 * u)) / 8.0


def saturation_moments(
    mean: Tensor, cov: Tensor, max_action: float | Sequence[float] | Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of the squashed action for ``u' ~ N(mean, cov)``.

    Args:
        mean: `... x F` mean of ``u'``.
        cov: `... x F x F` covariance ``S`` of ``u'``.
        max_action: scalar or `F` bounds.

    Returns:
        ``(E[u], cov[u], g)`` with shapes `... x F`, `... x F x F` and `... x F`, where
        ``g = E[du/du']`` so that ``cov[u', u] = S diag(g)``.
    """
    _check_mean_cov(mean, cov, "u'")
    u_max = as_max_action(max_action, mean.shape[-1], mean.dtype, mean.device)
    return _saturation_moments(mean, cov, u_max)


def _saturation_moments(mean: Tensor, cov: Tensor, u_max: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`saturation_moments` for a validated `F` tensor ``u_max``."""
    F = mean.shape[-1]
    # 1. the augmented vector v = [u'; 3u'] with covariance P S P^T
    mean_v = torch.cat([mean, 3.0 * mean], dim=-1)
    cov_v = torch.cat([torch.cat([cov, 3.0 * cov], -1), torch.cat([3.0 * cov, 9.0 * cov], -1)], -2)
    # 2. exact moments of sin v
    M_v, V_v, g_v = _sinusoid_moments(mean_v, cov_v)
    # 3. u = b W^T sin v with b = u_max / 8 and W = [9 I; I] (2F x F); products with W
    #    rather than sums of V_v's blocks (the same numbers, and torch.compile's
    #    gradient of the block sums double-counted a block: torch 2.13, CPU)
    b = u_max / 8.0
    eye = torch.eye(F, dtype=mean.dtype, device=mean.device)
    W = torch.cat([9.0 * eye, eye], 0)
    mean_u = b * (M_v @ W)
    cov_u = (b.unsqueeze(-1) * b) * (W.mT @ V_v @ W)
    # 4. expected derivative: d sin(3u')/du' = 3 cos(3u')
    g = b * (g_v @ torch.cat([9.0 * eye, 3.0 * eye], 0))
    return mean_u, 0.5 * (cov_u + cov_u.mT), g


def saturate(x: Gaussian | Prediction, max_action: float | Sequence[float] | Tensor) -> Prediction:
    """Moment-matched squashing of a Gaussian pre-saturation action.

    Args:
        x: the distribution of ``u'``: a Gaussian (mean `F`, cov `F x F`), or a
            :class:`Prediction` of ``u'`` from a state ``x`` (cross_cov
            ``cov[x, u']`` `D x F`), as a policy's network returns it.
        max_action: scalar or `F` bounds.

    Returns:
        Prediction of ``u`` with mean `F` and cov `F x F`; its cross_cov is
        ``cov[u', u]`` (`F x F`) for a Gaussian input and ``cov[x, u]`` (`D x F`)
        for a Prediction input.
    """
    if not isinstance(x, (Gaussian, Prediction)):
        raise TypeError(f"saturate expects a Gaussian or a Prediction, got {type(x).__name__}")
    _check_mean_cov(x.mean, x.cov, "u'")
    return _saturate(x, as_max_action(max_action, x.mean.shape[-1], x.mean.dtype, x.mean.device))


def _saturate(x: Gaussian | Prediction, u_max: Tensor) -> Prediction:
    """:func:`saturate` for a validated `F` tensor ``u_max``."""
    mean_u, cov_u, g = _saturation_moments(x.mean, x.cov, u_max)
    C = x.cross_cov if isinstance(x, Prediction) else x.cov
    return Prediction(mean_u, cov_u, C * g.unsqueeze(-2))
