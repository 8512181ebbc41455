"""Gaussian state distributions and the predictions that propagators return.

Shape conventions (see ``docs/shapes.md``): a :class:`Gaussian` over ``d``
dimensions has ``mean`` of shape `... x d` and ``cov`` of shape `... x d x d`,
where ``...`` is an arbitrary batch shape. A :class:`Prediction` of an ``E``-dim
output from a ``d``-dim Gaussian input carries the output moments and the
input-output covariance ``cross_cov = cov[input, output]`` of shape `... x d x E`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

__all__ = ["Gaussian", "Particles", "Prediction", "check_covariance", "mixture_moments"]


def check_covariance(cov: Tensor, name: str = "cov", tol: float | None = None) -> None:
    """Raise a ``ValueError`` unless ``cov`` is a finite symmetric PSD matrix (batch).

    Args:
        cov: `... x d x d` candidate covariance.
        name: the argument's name, used in the error message.
        tol: relative tolerance for symmetry and negative eigenvalues. Defaults to
            ``1e-8`` in float64 and ``1e-4`` in float32.
    """
    if cov.dim() < 2 or cov.shape[-1] != cov.shape[-2]:
        raise ValueError(f"{name} must be `... x d x d`, got shape {tuple(cov.shape)}")
    if not torch.isfinite(cov).all():
        raise ValueError(f"{name} contains NaN or inf")
    if tol is None:
        tol = 1e-8 if cov.dtype == torch.float64 else 1e-4
    c = cov.detach()
    scale = c.diagonal(dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1e-300)
    asym = (c - c.mT).abs().amax((-2, -1))
    if (asym > tol * scale + 1e-300).any():
        raise ValueError(f"{name} is not symmetric (max |S - S^T| = {asym.max().item():.3g})")
    if c.shape[-1] > 0:
        min_eig = torch.linalg.eigvalsh(0.5 * (c + c.mT)).amin(-1)
        if (min_eig < -tol * 10 * scale).any():
            raise ValueError(
                f"{name} is not positive semi-definite (smallest eigenvalue "
                f"{min_eig.min().item():.3g})"
            )


class Gaussian:
    """A (batch of) multivariate Gaussian ``N(mean, cov)``.

    Args:
        mean: `... x d` mean.
        cov: `... x d x d` covariance, symmetric positive semi-definite.
        validate: check shapes, dtypes and positive semi-definiteness. Checking
            costs an eigen-decomposition; propagators skip it on their own outputs.

    Example:
        >>> import torch, torchpilco as tp
        >>> x = tp.Gaussian(torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64))
        >>> x.dim, x.batch_shape
        (3, torch.Size([]))
    """

    def __init__(self, mean: Tensor, cov: Tensor, validate: bool = True) -> None:
        if validate:
            if not isinstance(mean, Tensor) or not isinstance(cov, Tensor):
                raise TypeError("mean and cov must be torch.Tensors")
            if mean.dim() < 1:
                raise ValueError(
                    f"mean must be `... x d`, got a scalar of shape {tuple(mean.shape)}"
                )
            d = mean.shape[-1]
            if cov.shape[-2:] != (d, d) or cov.shape[:-2] != mean.shape[:-1]:
                raise ValueError(
                    f"cov must be `... x {d} x {d}` matching mean `... x {d}`; got mean "
                    f"{tuple(mean.shape)} and cov {tuple(cov.shape)}"
                )
            if mean.dtype != cov.dtype:
                raise TypeError(f"mean and cov dtypes differ: {mean.dtype} vs {cov.dtype}")
            if not mean.dtype.is_floating_point:
                raise TypeError(f"mean must be floating point, got {mean.dtype}")
            if mean.device != cov.device:
                raise ValueError(
                    f"mean and cov are on different devices: {mean.device}, {cov.device}"
                )
            if not torch.isfinite(mean).all():
                raise ValueError("mean contains NaN or inf")
            check_covariance(cov, "cov")
        self.mean = mean
        self.cov = cov

    # -- properties ---------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of dimensions ``d``."""
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> torch.Size:
        return self.mean.shape[:-1]

    @property
    def dtype(self) -> torch.dtype:
        return self.mean.dtype

    @property
    def device(self) -> torch.device:
        return self.mean.device

    @property
    def var(self) -> Tensor:
        """`... x d` marginal variances."""
        return self.cov.diagonal(dim1=-2, dim2=-1)

    # -- helpers ------------------------------------------------------------------------
    def marginal(self, index: Sequence[int] | slice | Tensor) -> Gaussian:
        """The Gaussian of the dimensions ``index`` (a list, slice or index tensor)."""
        if isinstance(index, slice):
            return Gaussian(self.mean[..., index], self.cov[..., index, index], validate=False)
        idx = torch.as_tensor(index, dtype=torch.long, device=self.device)
        return Gaussian(
            self.mean[..., idx], self.cov[..., idx[:, None], idx[None, :]], validate=False
        )

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """Draw reparameterised samples, `num_samples x ... x d`."""
        eps = torch.randn(
            (num_samples, *self.mean.shape),
            dtype=self.dtype,
            device=self.device,
            generator=generator,
        )
        return self.mean + (eps.unsqueeze(-2) @ _psd_sqrt(self.cov).mT).squeeze(-2)

    def joint(self, pred: Prediction) -> Gaussian:
        """The joint Gaussian of ``[self; output]`` given a prediction from ``self``.

        Args:
            pred: a :class:`Prediction` whose ``cross_cov`` is `... x d x E`.

        Returns:
            A Gaussian over `d + E` dimensions.
        """
        top = torch.cat([self.cov, pred.cross_cov], dim=-1)
        bottom = torch.cat([pred.cross_cov.mT, pred.cov], dim=-1)
        return Gaussian(
            torch.cat([self.mean, pred.mean], dim=-1),
            torch.cat([top, bottom], dim=-2),
            validate=False,
        )

    def to(self, *args, **kwargs) -> Gaussian:
        return Gaussian(self.mean.to(*args, **kwargs), self.cov.to(*args, **kwargs), validate=False)

    def detach(self) -> Gaussian:
        return Gaussian(self.mean.detach(), self.cov.detach(), validate=False)

    def log_prob(self, x: Tensor) -> Tensor:
        """Log density of `... x d` points (broadcast against the batch)."""
        return torch.distributions.MultivariateNormal(self.mean, self.cov).log_prob(x)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dim={self.dim}, batch_shape={tuple(self.batch_shape)})"


def mixture_moments(x: Gaussian) -> Gaussian:
    """The Gaussian with the moments of the equal-weight mixture of a batch of Gaussians.

    Args:
        x: a Gaussian with mean `K x d` (``K`` components; a single Gaussian, mean
            `d`, or :class:`Particles`, is returned as it is).

    Returns:
        ``N(m, S)`` with ``m = mean_k m_k`` (`d`) and ``S = mean_k (S_k + m_k m_k^T) - m m^T``
        (`d x d`).
    """
    if isinstance(x, Particles) or x.mean.dim() == 1:
        return x
    if x.mean.dim() != 2:
        raise ValueError(f"expected a mixture with mean `K x d`, got shape {tuple(x.mean.shape)}")
    m = x.mean.mean(0)
    dev = x.mean - m
    S = x.cov.mean(0) + (dev.mT @ dev) / x.mean.shape[0]
    return Gaussian(m, 0.5 * (S + S.mT), validate=False)


class Particles(Gaussian):
    """A state distribution represented by samples, with their moments as a Gaussian.

    Propagators that sample (:class:`~torchpilco.ParticleSampling`) return this
    type, so that costs can average over the particles themselves (an unbiased
    estimate) instead of the Gaussian summary.

    Args:
        samples: `N x ... x d` particles (the first dimension indexes particles).
        tape: set by a propagator whose gradient estimator needs each particle's
            cost-to-go (``ParticleSampling(gradient="total_propagation")``): costs
            pass their per-particle values through :meth:`record`.
    """

    def __init__(self, samples: Tensor, tape: Any = None) -> None:
        if samples.dim() < 2:
            raise ValueError(f"samples must be `N x ... x d`, got shape {tuple(samples.shape)}")
        if samples.shape[0] < 2:
            raise ValueError("Particles needs at least two samples")
        mean = samples.mean(0)
        centred = samples - mean
        cov = torch.einsum("n...i,n...j->...ij", centred, centred) / (samples.shape[0] - 1)
        super().__init__(mean, cov, validate=False)
        self.samples = samples
        self.tape = tape

    @property
    def num_particles(self) -> int:
        return self.samples.shape[0]

    def record(self, values: Tensor) -> Tensor:
        """Per-particle values `N x ...` that an objective is built from, unchanged.

        Without a tape this is the identity. With one (a rollout under a
        likelihood-ratio or total-propagation gradient), the backward pass notes
        each particle's share of the objective, ``dJ/dc_i * c_i``, so that the
        rollout's earlier steps know each particle's cost-to-go.
        """
        if self.tape is None:
            return values
        return self.tape.record(values)

    def marginal(self, index: Sequence[int] | slice | Tensor) -> Particles:
        if isinstance(index, slice):
            return Particles(self.samples[..., index], self.tape)
        idx = torch.as_tensor(index, dtype=torch.long, device=self.device)
        return Particles(self.samples[..., idx], self.tape)

    def detach(self) -> Particles:
        return Particles(self.samples.detach())


@dataclass
class Prediction:
    """Moments of an output ``y`` given a Gaussian input ``x``.

    Attributes:
        mean: `... x E`, ``E[y]``.
        cov: `... x E x E`, ``cov[y]``.
        cross_cov: `... x d x E`, ``cov[x, y]`` (input rows, output columns).
    """

    mean: Tensor
    cov: Tensor
    cross_cov: Tensor

    def as_gaussian(self) -> Gaussian:
        """The output's Gaussian ``N(mean, cov)``."""
        return Gaussian(self.mean, self.cov, validate=False)


def _psd_sqrt(cov: Tensor) -> Tensor:
    """A matrix square root ``L`` with ``L L^T = cov`` that tolerates singular ``cov``.

    Cholesky where it succeeds; otherwise the symmetric eigen-decomposition with
    negative round-off eigenvalues clipped (exact for singular ``cov``).
    """
    L, info = torch.linalg.cholesky_ex(cov)
    if not (info > 0).any():
        return L
    evals, evecs = torch.linalg.eigh(0.5 * (cov + cov.mT))
    return evecs * evals.clamp_min(0).sqrt().unsqueeze(-2)
