"""Propagation by particles: reparameterised samples through the GP (math.md Sec. 7)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Particles, Prediction
from torchpilco.propagation.base import Augmentation, PolicyLike, Propagator

if TYPE_CHECKING:
    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["ParticleSampling"]


class ParticleSampling(Propagator):
    """Monte Carlo propagation with reparameterised, reproducible samples.

    Each particle ``x~_k`` gets a sample ``Delta_k = m_f(x~_k) + sqrt(var_f(x~_k)) eps_k``
    of the GP's latent predictive distribution (independently per particle). With
    the generator re-seeded at each :meth:`predict` and :meth:`rollout`, the same
    random numbers are used for every evaluation (common random numbers), so the
    estimate is a smooth, differentiable function of the policy parameters.

    Args:
        num_particles: ``N``.
        seed: seed of the random numbers.
        observation_noise: add ``sigma_a^2`` noise to each particle's step.
    """

    def __init__(self, num_particles: int = 500, seed: int = 0, observation_noise: bool = False):
        super().__init__(observation_noise)
        if num_particles < 2:
            raise ValueError(f"num_particles must be at least 2, got {num_particles}")
        self.num_particles = num_particles
        self.seed = seed

    def _generator(self, device: torch.device) -> torch.Generator:
        g = torch.Generator(device=device)
        g.manual_seed(self.seed)
        return g

    def _sample_delta(
        self, model: GPDynamicsModel, xs: Tensor, g: torch.Generator, noise: bool
    ) -> Tensor:
        """`N x E` samples of ``Delta`` at `N x D~` inputs."""
        mean, var = model.posterior(xs)
        if noise:
            var = var + model.noise_var
        eps = torch.randn(mean.shape, dtype=mean.dtype, device=mean.device, generator=g)
        return mean + var.clamp_min(1e-300).sqrt() * eps

    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        self._check_input(model, x)
        if x.mean.dim() != 1:
            raise ValueError(
                f"ParticleSampling.predict takes one Gaussian, got batch {tuple(x.batch_shape)}"
            )
        g = self._generator(x.device)
        xs = x.samples if isinstance(x, Particles) else x.sample(self.num_particles, generator=g)
        d = self._sample_delta(model, xs, g, noise=False)
        return _moments(xs, d)

    def step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> Particles:
        return self._step(model, policy, x, self._generator(x.device), augment, policy_dims)

    def _step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        g: torch.Generator,
        augment: Augmentation | None,
        policy_dims: Sequence[int] | None,
    ) -> Particles:
        # 1. particles of the state and of z = [x; phi(x)]
        xs = x.samples if isinstance(x, Particles) else x.sample(self.num_particles, generator=g)
        zs = augment.points(xs) if augment is not None else xs
        # 2. the policy on each particle
        u = policy(zs if policy_dims is None else zs[..., list(policy_dims)])
        # 3. a sample of the GP's predictive distribution for each
        d = self._sample_delta(model, torch.cat([zs, u], -1), g, noise=self.observation_noise)
        return Particles(xs + d)

    def rollout(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x0: Gaussian,
        horizon: int,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> list[Gaussian]:
        """Particle trajectories, returned as :class:`Particles` (samples and moments)."""
        if horizon < 0:
            raise ValueError(f"horizon must be non-negative, got {horizon}")
        g = self._generator(x0.device)
        start = (
            x0
            if isinstance(x0, Particles)
            else Particles(x0.sample(self.num_particles, generator=g))
        )
        states: list[Gaussian] = [start]
        for _ in range(horizon):
            states.append(self._step(model, policy, states[-1], g, augment, policy_dims))
        return states

    def __repr__(self) -> str:
        return f"ParticleSampling(num_particles={self.num_particles}, seed={self.seed})"


def _moments(xs: Tensor, ys: Tensor) -> Prediction:
    """Sample mean, covariance and cross-covariance of paired samples `N x d`, `N x E`."""
    N = xs.shape[0]
    xc = xs - xs.mean(0)
    ym = ys.mean(0)
    yc = ys - ym
    return Prediction(ym, yc.mT @ yc / (N - 1), xc.mT @ yc / (N - 1))
