"""The propagator interface: one way to push a Gaussian through a GP dynamics model.

Every propagator answers the same two questions:

1. ``predict(model, x)``: given a Gaussian over the model's inputs ``[x; u]``
   (`... x (D+F)`), the moments of the state difference ``Delta`` (`... x E`) and
   the covariance ``cov[[x; u], Delta]`` (`... x (D+F) x E`).
2. ``step(model, policy, x)`` and ``rollout(model, policy, x0, horizon)``: the
   state distribution one and ``horizon`` steps ahead under a policy (math.md Sec. 3).

Swapping ``MomentMatching()`` for ``Linearization()`` or ``ParticleSampling()`` is a
one-line change in user code.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction

if TYPE_CHECKING:
    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["Augmentation", "Propagator", "PolicyLike"]


@runtime_checkable
class PolicyLike(Protocol):
    """What a propagator needs of a policy.

    ``policy(x)`` maps a batch of states `... x D` to actions `... x F`;
    ``policy.predict(Gaussian)`` maps a state Gaussian to a :class:`Prediction` of
    the action (mean `F`, cov `F x F`, cross_cov `D x F`).
    """

    def __call__(self, x: Tensor) -> Tensor: ...

    def predict(self, x: Gaussian) -> Prediction: ...


@runtime_checkable
class Augmentation(Protocol):
    """A state feature map ``z = [x; phi(x)]``, exact for Gaussians and on points.

    ``augment(Gaussian over x)`` returns the joint Gaussian of ``[x; phi(x)]``;
    ``augment.points(x)`` maps `... x D` points to `... x P`.
    """

    def __call__(self, x: Gaussian) -> Gaussian: ...

    def points(self, x: Tensor) -> Tensor: ...


def _policy_prediction(
    policy: PolicyLike, z: Gaussian, policy_dims: Sequence[int] | None
) -> Prediction:
    """The action's Prediction with ``cross_cov = cov[z, u]`` over all of ``z``.

    When the policy sees only ``z_p = z[policy_dims]``, ``cov[z, u] = cov[z, z_p]
    cov[z_p]^-1 cov[z_p, u]``, exact for a Gaussian ``z`` (PILCO's chaining).
    """
    if policy_dims is None:
        return policy.predict(z)
    zp = z.marginal(policy_dims)
    u = policy.predict(zp)
    idx = torch.as_tensor(list(policy_dims), dtype=torch.long, device=z.device)
    S_zp = z.cov[..., :, idx]
    eye = torch.eye(zp.dim, dtype=z.dtype, device=z.device)
    jitter = 1e-12 * zp.cov.diagonal(dim1=-2, dim2=-1).amax(-1).clamp_min(1e-300)
    sol = torch.linalg.solve(zp.cov + jitter[..., None, None] * eye, u.cross_cov)
    return Prediction(u.mean, u.cov, S_zp @ sol)


class Propagator(ABC):
    """Base class of uncertainty propagators.

    Subclasses implement :meth:`predict`; :meth:`step` and :meth:`rollout` follow
    math.md Sec. 3 and may be overridden (particles keep their samples).

    Args:
        observation_noise: add the GP's noise variance ``sigma_a^2`` to the
            predicted ``cov[Delta]`` in :meth:`step` (the targets were noisy
            observations). ``predict`` always returns the latent moments.
    """

    def __init__(self, observation_noise: bool = False) -> None:
        self.observation_noise = observation_noise

    @abstractmethod
    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        """Moments of the latent state difference for a Gaussian model input.

        Args:
            model: a fitted :class:`~torchpilco.GPDynamicsModel` with ``E`` outputs.
            x: Gaussian over the model's inputs, mean `D~`, cov `D~ x D~`.

        Returns:
            Prediction with mean `E`, cov `E x E`, cross_cov `D~ x E`.
        """

    def _check_input(self, model: GPDynamicsModel, x: Gaussian) -> None:
        if not isinstance(x, Gaussian):
            raise TypeError(f"expected a torchpilco.Gaussian, got {type(x).__name__}")
        if x.dim != model.input_dim:
            raise ValueError(
                f"model inputs are {model.input_dim}-dimensional but the Gaussian is {x.dim}-dimensional"
            )
        if x.dtype != model.dtype:
            raise TypeError(f"Gaussian dtype {x.dtype} does not match the model's {model.dtype}")

    def step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> Gaussian:
        """One time step ``p(x_t) -> p(x_{t+1})`` under ``policy`` (math.md Sec. 3).

        Args:
            model: the dynamics model with inputs ``[z; u]`` (`P + F`) and outputs
                ``Delta`` (`D`), where ``z = [x; phi(x)]`` is the augmented state
                (``z = x``, ``P = D`` without ``augment``). The model's feature mask
                chooses which of ``z`` each target's GP sees.
            policy: maps a Gaussian over ``z[policy_dims]`` to the action's Prediction (`F`).
            x: state Gaussian, mean `D`, cov `D x D`.
            augment: optional map of the state Gaussian to the joint Gaussian of
                ``[x; phi(x)]`` (e.g. :class:`~torchpilco.features.AngleFeatures`).
            policy_dims: the entries of ``z`` the policy sees (default: all).

        Returns:
            The next state's Gaussian, mean `D`, cov `D x D`.
        """
        D = x.dim
        # 1. the augmented state z = [x; phi(x)]
        z = augment(x) if augment is not None else x
        # 2. the action's moments and cov[z, u]
        u = _policy_prediction(policy, z, policy_dims)
        # 3. the joint Gaussian of [z; u], the model's input
        zu = z.joint(u)
        # 4. moments of Delta and cov[[z; u], Delta]
        delta = self.predict(model, zu)
        return self._next_state(model, x, delta, D)

    def _next_state(
        self, model: GPDynamicsModel, x: Gaussian, delta: Prediction, D: int
    ) -> Gaussian:
        """``mu + mu_D``, ``S + S_D + C + C^T`` with ``C = cov[x, Delta]`` (the first `D` rows).

        With absolute targets (``model.carry()`` ``k``), ``x' = K x + Delta``:
        ``K mu + mu_D`` and ``K S K + S_D + K C + C^T K``.
        """
        C = delta.cross_cov[..., :D, :]
        S_delta = delta.cov
        if self.observation_noise:
            S_delta = S_delta + torch.diag_embed(model.noise_var)
        k = model.carry()
        if k is None:
            mean = x.mean + delta.mean
            cov = x.cov + S_delta + C + C.mT
        else:
            KC = k.unsqueeze(-1) * C
            mean = k * x.mean + delta.mean
            cov = k.unsqueeze(-1) * x.cov * k + S_delta + KC + KC.mT
        return Gaussian(mean, 0.5 * (cov + cov.mT), validate=False)

    def rollout(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x0: Gaussian,
        horizon: int,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> list[Gaussian]:
        """The state distributions ``[p(x_0), ..., p(x_T)]`` with ``T = horizon``.

        Differentiable with respect to the policy's parameters (and ``x0``). The
        arguments are those of :meth:`step`.
        """
        if horizon < 0:
            raise ValueError(f"horizon must be non-negative, got {horizon}")
        states = [x0]
        for _ in range(horizon):
            states.append(self.step(model, policy, states[-1], augment, policy_dims))
        return states

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
