"""Propagation by linearising the GP's posterior mean (math.md Sec. 6, paper Fig. 3).

``mu = m_f(m)``, ``Sigma = J S J^T + diag(var_f(m))``, ``cov[x~, Delta] = S J^T``,
with ``J`` the Jacobian of the posterior mean at the input mean. It ignores how
input uncertainty spreads through the function's curvature, so its predictive
variance is often far too small.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.models.events import EventGPDynamicsModel, insert_event
from torchpilco.propagation.base import Augmentation, PolicyLike, Propagator

if TYPE_CHECKING:
    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["Linearization", "posterior_mean_jacobian"]


def posterior_mean_jacobian(model: GPDynamicsModel, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Posterior mean, its Jacobian and the latent variance at one input, analytically.

    Args:
        model: a GP dynamics model with ``E`` targets and ``D~`` inputs.
        x: `D~` input.

    Returns:
        ``(mean, jacobian, var)``: `E`, `E x D~` (``d m_f / d x~``) and `E`.
        Differentiable with respect to ``x``.

    An :class:`~torchpilco.models.events.EventGPDynamicsModel` is linearised in the
    regime of ``x`` (its event decided there, a step function, so not differentiated).
    """
    if isinstance(model, EventGPDynamicsModel):
        k = model.event_dim
        e = model.events(x.detach().unsqueeze(0))
        mean, jac, var = _mean_jacobian(model, insert_event(x.unsqueeze(0), e, k)[0])
        return mean, torch.cat([jac[:, :k], jac[:, k + 1 :]], -1), var
    return _mean_jacobian(model, x)


def _mean_jacobian(model: GPDynamicsModel, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    c = model.cache
    nu = c.X - x  # n x D~
    iL = c.inv_lengthscale_sq
    # k_ai = alpha_a^2 exp(-1/2 nu_i^T Lambda_a^-1 nu_i)
    k = c.signal_var.unsqueeze(-1) * torch.exp(
        -0.5 * (nu.unsqueeze(0) ** 2 * iL.unsqueeze(1)).sum(-1)
    )
    bk = c.beta * k  # E x n
    mean = bk.sum(-1)
    # d k_ai / dx = k_ai Lambda_a^-1 nu_i
    jac = iL * (bk @ nu)
    var = c.signal_var - ((k.unsqueeze(-2) @ c.iK).squeeze(-2) * k).sum(-1)
    if c.weight is not None and c.bias is not None:  # the linear prior mean W x~ + b
        mean = mean + c.weight @ x + c.bias
        jac = jac + c.weight
    return mean, jac, var.clamp_min(0)


class Linearization(Propagator):
    """Linearised propagation of Gaussians through the GP (and the policy).

    Args:
        linearize_policy: in :meth:`step`, linearise the policy too (its Jacobian
            at the state mean, by automatic differentiation) instead of using its
            exact moments; this makes the whole chain the classical linearisation.
        observation_noise: see :class:`~torchpilco.propagation.base.Propagator`.
    """

    def __init__(self, linearize_policy: bool = True, observation_noise: bool = False) -> None:
        super().__init__(observation_noise)
        self.linearize_policy = linearize_policy

    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        self._check_input(model, x)
        if x.mean.dim() != 1:
            return _batched(self, model, x)
        mean, J, var = posterior_mean_jacobian(model, x.mean)
        SJ = x.cov @ J.mT  # D~ x E
        cov = J @ SJ + torch.diag_embed(var)
        return Prediction(mean, 0.5 * (cov + cov.mT), SJ)

    def step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> Gaussian:
        if not self.linearize_policy:
            return super().step(model, policy, x, augment, policy_dims)
        if x.mean.dim() > 1:  # a batch: one Jacobian per Gaussian
            flat = [
                self.step(model, policy, Gaussian(m, S, validate=False), augment, policy_dims)
                for m, S in zip(
                    x.mean.reshape(-1, x.dim), x.cov.reshape(-1, x.dim, x.dim), strict=True
                )
            ]
            return Gaussian(
                torch.stack([s.mean for s in flat]).reshape(x.mean.shape),
                torch.stack([s.cov for s in flat]).reshape(x.cov.shape),
                validate=False,
            )
        D = x.dim

        # the whole step x -> Delta(x) = m_f([z(x); pi(z_p(x))]), linearised at the mean
        def model_input(xv: Tensor) -> Tensor:
            z = augment.points(xv) if augment is not None else xv
            u = policy(z if policy_dims is None else z[..., list(policy_dims)])
            return torch.cat([z, u], -1)

        m = x.mean
        xu = model_input(m)
        Jin = torch.autograd.functional.jacobian(model_input, m, create_graph=True, vectorize=True)
        mean, Jf, var = posterior_mean_jacobian(model, xu)
        J = Jf @ Jin  # E x D, d Delta / d x
        SJ = x.cov @ J.mT
        delta = Prediction(mean, J @ SJ + torch.diag_embed(var), SJ)
        return self._next_state(model, x, delta, D)


def _batched(prop: Propagator, model: GPDynamicsModel, x: Gaussian) -> Prediction:
    """Apply ``prop.predict`` to each Gaussian of a batch."""
    flat_m = x.mean.reshape(-1, x.dim)
    flat_S = x.cov.reshape(-1, x.dim, x.dim)
    preds = [
        prop.predict(model, Gaussian(m, S, validate=False))
        for m, S in zip(flat_m, flat_S, strict=True)
    ]
    shape = x.batch_shape
    return Prediction(
        torch.stack([p.mean for p in preds]).reshape(*shape, -1),
        torch.stack([p.cov for p in preds]).reshape(*shape, model.output_dim, model.output_dim),
        torch.stack([p.cross_cov for p in preds]).reshape(*shape, x.dim, model.output_dim),
    )
