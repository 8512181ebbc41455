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
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction

if TYPE_CHECKING:
    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["Propagator", "PolicyLike"]


@runtime_checkable
class PolicyLike(Protocol):
    """What a propagator needs of a policy.

    ``policy(x)`` maps a batch of states `... x D` to actions `... x F`;
    ``policy.predict(Gaussian)`` maps a state Gaussian to a :class:`Prediction` of
    the action (mean `F`, cov `F x F`, cross_cov `D x F`).
    """

    def __call__(self, x: Tensor) -> Tensor: ...

    def predict(self, x: Gaussian) -> Prediction: ...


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

    def step(self, model: GPDynamicsModel, policy: PolicyLike, x: Gaussian) -> Gaussian:
        """One time step ``p(x_t) -> p(x_{t+1})`` under ``policy`` (math.md Sec. 3).

        Args:
            model: the dynamics model, inputs `D + F`, outputs `E = D`.
            policy: maps the state Gaussian (`D`) to the action's Prediction (`F`).
            x: state Gaussian, mean `D`, cov `D x D`.

        Returns:
            The next state's Gaussian, mean `D`, cov `D x D`.
        """
        D = x.dim
        # 1. the action's moments and cov[x, u]
        u = policy.predict(x)
        # 2. the joint Gaussian of [x; u]
        xu = x.joint(u)
        # 3. moments of Delta and cov[[x; u], Delta]
        delta = self.predict(model, xu)
        return self._next_state(model, x, delta, D)

    def _next_state(self, model: GPDynamicsModel, x: Gaussian, delta: Prediction, D: int) -> Gaussian:
        C = delta.cross_cov[..., :D, :]
        S_delta = delta.cov
        if self.observation_noise:
            S_delta = S_delta + torch.diag_embed(model.noise_var)
        mean = x.mean + delta.mean
        cov = x.cov + S_delta + C + C.mT
        return Gaussian(mean, 0.5 * (cov + cov.mT), validate=False)

    def rollout(
        self, model: GPDynamicsModel, policy: PolicyLike, x0: Gaussian, horizon: int
    ) -> list[Gaussian]:
        """The state distributions ``[p(x_0), ..., p(x_T)]`` with ``T = horizon``.

        Differentiable with respect to the policy's parameters (and ``x0``).
        """
        if horizon < 0:
            raise ValueError(f"horizon must be non-negative, got {horizon}")
        states = [x0]
        for _ in range(horizon):
            states.append(self.step(model, policy, states[-1]))
        return states

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
