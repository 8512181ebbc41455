"""Immediate costs with exact moments under a Gaussian state (math.md Sec. 5).

* :class:`SaturatingCost`: ``c = 1 - exp(-1/2 (y - z)^T W (y - z))``.
* :class:`QuadraticCost`: ``c = (y - z)^T W (y - z)``.
* :class:`SumCost`: ``sum_k a_k c_k``, built by ``cost_a + cost_b``, ``2.0 * cost``,
  ``cost_a - cost_b``, ``cost / 2`` or ``sum([...])``.
* :class:`AugmentedCost`: a cost of features ``f(x)`` (any
  :class:`~torchpilco.features.FeatureMap`, or a Gaussian-to-Gaussian callable).

``y`` is the state, optionally augmented by the sines and cosines of some angles
(``angle_dims``: ``y = [x; sin x_I; cos x_I]``, moment matched exactly by
:func:`~torchpilco.features.augment_angles`), and optionally restricted to some of
its dimensions (``dims``, indices into that ``y``).

Exactness. For ``x ~ N(m, S)`` and ``y`` Gaussian (no angles), every mean and
variance below is exact. With ``angle_dims`` the augmented vector has exact first
and second moments but is not Gaussian; the cost's moments are then those of the
Gaussian with those moments (PILCO's approximation; exact for the mean of a
quadratic cost). With ``W = L L^T`` and ``r = m - z``:

    E[exp(-1/2 (y - z)^T W (y - z))] = |I + L^T S L|^-1/2 exp(-1/2 r^T L (I + L^T S L)^-1 L^T r)

which is math.md's ``|I + S W|^-1/2 exp(-1/2 r^T W (I + S W)^-1 r)`` (Sylvester and
push-through identities) with a matrix ``I + L^T S L >= I`` that is always safe to
factorise. ``E[c^2]`` uses ``2W``. For a quadratic cost ``E[c] = tr(W S) + r^T W r``
and ``var[c] = 2 tr(W S W S) + 4 r^T W S W r``.

Sums. The mean of a sum is exact. Its variance ``sum_kl a_k a_l cov[c_k, c_l]``
includes the cross terms exactly for every pair of saturating and quadratic costs
(whatever their ``dims``, targets, weights and ``angle_dims``: the joint moments
come from one augmentation by the union of the angles), and for two
:class:`AugmentedCost` with the *same* feature-map object:

    cov[e_1, e_2] = E[e_1 e_2] - E[e_1] E[e_2],  e_1 e_2 = exp(-1/2 ||blockdiag(L_1, L_2)^T (w - [z_1; z_2])||^2)
    cov[q_1, q_2] = 2 tr(W_1 S_12 W_2 S_21) + 4 r_1^T W_1 S_12 W_2 r_2
    cov[q, e]     = E[e] (E'[q] - E[q])   (E' under N(m, S) tilted by e, again Gaussian)

For any other pair (a user-defined cost, or augmented costs with different
feature maps) the cross term is left out, i.e. those costs are treated as
uncorrelated; :attr:`SumCost.exact_variance` says whether that happened.

A :class:`~torchpilco.distributions.Particles` input gives, for every cost here, the
sample mean and the unbiased sample variance of ``c`` over the particles.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from numbers import Real
from typing import cast

import torch
from torch import Tensor, nn

from torchpilco.costs.base import Cost, ExpectedCost
from torchpilco.distributions import Gaussian, Particles
from torchpilco.features.angles import (
    FeatureMap,
    _check_gaussian,
    _check_index,
    augment_angles,
    augment_angles_points,
)

__all__ = ["SaturatingCost", "QuadraticCost", "SumCost", "AugmentedCost"]


# --------------------------------------------------------------------------------------
# Gaussian integrals
# --------------------------------------------------------------------------------------
def _exp_quad(r: Tensor, S: Tensor, L: Tensor) -> Tensor:
    """``E[exp(-1/2 ||L^T y||^2)]`` for ``y ~ N(r, S)``.

    Args:
        r: `... x K` mean, S: `... x K x K` covariance, L: `K x P` factor.

    Returns:
        `...`.
    """
    # B = I + L^T S L >= I, so its Cholesky factor always exists
    B = L.mT @ S @ L + torch.eye(L.shape[-1], dtype=r.dtype, device=r.device)
    LB = torch.linalg.cholesky(0.5 * (B + B.mT))
    v = torch.linalg.solve_triangular(LB, (r @ L).unsqueeze(-1), upper=False).squeeze(-1)
    logdet = 2 * LB.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    return torch.exp(-0.5 * logdet - 0.5 * (v * v).sum(-1))


def _tilted(r: Tensor, S: Tensor, G: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``N(r, S)`` tilted by ``exp(-1/2 ||G y||^2)``: its normaliser, mean and covariance.

    Args:
        r: `... x K`, S: `... x K x K`, G: `P x K`.

    Returns:
        ``(Z, mean, cov)``: ``Z = E[exp(-1/2 ||G y||^2)]`` `...`, and the moments
        `... x K`, `... x K x K` of the normalised tilted density (Woodbury form, so
        a singular ``S`` is fine).
    """
    SG = S @ G.mT  # ... x K x P
    B = G @ SG + torch.eye(G.shape[0], dtype=r.dtype, device=r.device)
    LB = torch.linalg.cholesky(0.5 * (B + B.mT))
    Gr = (r.unsqueeze(-2) @ G.mT).mT  # ... x P x 1
    w = torch.cholesky_solve(Gr, LB)
    logdet = 2 * LB.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    Z = torch.exp(-0.5 * logdet - 0.5 * (Gr * w).sum((-2, -1)))
    mean = r - (SG @ w).squeeze(-1)
    cov = S - SG @ torch.cholesky_solve(SG.mT, LB)
    return Z, mean, 0.5 * (cov + cov.mT)


def _factor(W: Tensor) -> Tensor:
    """A factor ``L`` (`K x K`) with ``L L^T = W`` for a symmetric PSD ``W``."""
    if torch.equal(W, torch.diag_embed(W.diagonal())):
        return torch.diag_embed(W.diagonal().clamp_min(0).sqrt())
    evals, evecs = torch.linalg.eigh(W)
    return evecs * evals.clamp_min(0).sqrt()


def _particle_moments(cost: Cost, x: Particles) -> ExpectedCost:
    c = x.record(cost(x.samples))  # N x ...
    return ExpectedCost(c.mean(0), c.var(0))


# --------------------------------------------------------------------------------------
# saturating and quadratic costs
# --------------------------------------------------------------------------------------
class _QuadraticFormCost(Cost):
    """Shared part of costs built on ``(y - z)^T W (y - z)`` of selected features ``y``."""

    target: Tensor
    weight: Tensor
    factor: Tensor

    def __init__(
        self,
        target: Tensor | Sequence[float],
        weight: Tensor | Sequence | float,
        dims: Sequence[int] | Tensor | None = None,
        angle_dims: Sequence[int] | Tensor | None = None,
    ) -> None:
        super().__init__()
        # 1. target z
        z = torch.as_tensor(target)
        if not z.dtype.is_floating_point:
            z = z.to(torch.get_default_dtype())
        if z.dim() != 1 or z.shape[0] == 0:
            raise ValueError(f"target must be a non-empty 1-D vector, got shape {tuple(z.shape)}")
        if not torch.isfinite(z).all():
            raise ValueError("target contains NaN or inf")
        K = z.shape[0]
        # 2. weight W: scalar, `K` diagonal or `K x K` symmetric PSD
        W = torch.as_tensor(weight, dtype=z.dtype)
        if W.dim() == 0:
            W = W * torch.eye(K, dtype=z.dtype)
        elif W.dim() == 1:
            W = torch.diag_embed(W)
        if W.shape != (K, K):
            raise ValueError(
                f"weight must be a scalar, a ({K},) vector or a ({K}, {K}) matrix for a "
                f"{K}-dim target, got shape {tuple(torch.as_tensor(weight).shape)}"
            )
        if not torch.isfinite(W).all():
            raise ValueError("weight contains NaN or inf")
        if not torch.allclose(W, W.mT, rtol=1e-10, atol=1e-12 * W.abs().max().item()):
            raise ValueError("weight must be symmetric")
        W = 0.5 * (W + W.mT)
        if torch.linalg.eigvalsh(W).min() < -1e-10 * W.abs().max().clamp_min(1e-300):
            raise ValueError("weight must be positive semi-definite")
        # 3. feature selection
        self.angle_dims = [] if angle_dims is None else _check_index(angle_dims, None, "angle_dims")
        self.dims = None if dims is None else _check_index(dims, None, "dims")
        if self.dims is not None and len(self.dims) != K:
            raise ValueError(f"dims selects {len(self.dims)} features but target has {K} entries")
        self.register_buffer("target", z)
        self.register_buffer("weight", W)
        self.register_buffer("factor", _factor(W))

    # -- features -----------------------------------------------------------------------
    def _feature_index(self, D: int, union: list[int]) -> list[int]:
        """The cost's features as indices into ``[x; sin x_U; cos x_U]`` (``U = union``)."""
        _check_index(self.angle_dims, D, "angle_dims")
        k = len(self.angle_dims)
        u = len(union)
        own = list(range(D + 2 * k)) if self.dims is None else self.dims
        out = []
        for j in own:
            if j >= D + 2 * k:
                raise ValueError(
                    f"dims {self.dims} out of range for a {D}-dim state with {k} angles "
                    f"({D + 2 * k} features)"
                )
            if j < D:
                out.append(j)
            elif j < D + k:
                out.append(D + union.index(self.angle_dims[j - D]))
            else:
                out.append(D + u + union.index(self.angle_dims[j - D - k]))
        if len(out) != self.target.shape[0]:
            raise ValueError(
                f"the cost has {len(out)} features of a {D}-dim state but its target has "
                f"{self.target.shape[0]} entries"
            )
        return out

    def _residual(self, x: Gaussian, union: list[int] | None = None) -> tuple[Tensor, Tensor]:
        """Mean `... x K` of ``y - z`` and covariance `... x K x K` of ``y``."""
        union = self.angle_dims if union is None else union
        y = augment_angles(x, union)
        index = self._feature_index(x.dim, union)
        if index == list(range(y.dim)):  # all features in order: no gather
            return y.mean - self.target.to(y.mean), y.cov
        idx = torch.tensor(index, dtype=torch.long, device=x.device)
        r = y.mean[..., idx] - self.target.to(y.mean)
        return r, y.cov[..., idx[:, None], idx[None, :]]

    def _points_residual(self, x: Tensor) -> Tensor:
        if not isinstance(x, Tensor) or x.dim() < 1:
            raise TypeError("expected a `... x D` torch.Tensor of states")
        y = augment_angles_points(x, self.angle_dims)
        idx = self._feature_index(x.shape[-1], self.angle_dims)
        return y[..., idx] - self.target.to(x)

    def _quad(self, r: Tensor) -> Tensor:
        return ((r @ self.weight.to(r)) * r).sum(-1)

    def extra_repr(self) -> str:
        return f"target={self.target.tolist()}, dims={self.dims}, angle_dims={self.angle_dims}"


class SaturatingCost(_QuadraticFormCost):
    """``c(x) = 1 - exp(-1/2 (y - z)^T W (y - z))`` with exact ``E[c]`` and ``var[c]``.

    Args:
        target: `K` target ``z`` of the features ``y``.
        weight: ``W``: a scalar (``w I``), `K` (diagonal) or `K x K` symmetric PSD.
            PILCO's width ``a`` corresponds to ``W = I / a^2``.
        dims: which features the cost sees (indices into ``[x; sin x_I; cos x_I]``);
            all of them if omitted.
        angle_dims: angles ``I`` to augment by their sine and cosine first.

    Example:
        >>> import torch, torchpilco as tp
        >>> from torchpilco.costs import SaturatingCost
        >>> cost = SaturatingCost(target=torch.zeros(2), weight=torch.ones(2), dims=[0, 2])
        >>> x = tp.Gaussian(torch.zeros(3), torch.eye(3))
        >>> round(cost.expected(x).mean.item(), 4)  # 1 - 1/2
        0.5
    """

    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of states `... x D`."""
        return 1.0 - torch.exp(-0.5 * self._quad(self._points_residual(x)))

    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c]`` and ``var[c]`` (`...` each) for a Gaussian (mean `... x D`)."""
        _check_gaussian(x)
        if isinstance(x, Particles):
            return _particle_moments(self, x)
        r, S = self._residual(x)
        L = self.factor.to(r)
        # E[e] and E[e^2] with e = exp(-1/2 r^T W r); var[c] = var[e]
        e1 = _exp_quad(r, S, L)
        e2 = _exp_quad(r, S, 2.0**0.5 * L)
        return ExpectedCost(1.0 - e1, (e2 - e1 * e1).clamp_min(0.0))


class QuadraticCost(_QuadraticFormCost):
    """``c(x) = (y - z)^T W (y - z)`` with exact ``E[c]`` and ``var[c]``.

    ``E[c] = tr(W S) + r^T W r`` and ``var[c] = 2 tr(W S W S) + 4 r^T W S W r`` with
    ``r = m - z``. Arguments as for :class:`SaturatingCost`.
    """

    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of states `... x D`."""
        return self._quad(self._points_residual(x))

    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c]`` and ``var[c]`` (`...` each) for a Gaussian (mean `... x D`)."""
        _check_gaussian(x)
        if isinstance(x, Particles):
            return _particle_moments(self, x)
        r, S = self._residual(x)
        W = self.weight.to(r)
        WS = W @ S
        Wr = r @ W
        mean = WS.diagonal(dim1=-2, dim2=-1).sum(-1) + (Wr * r).sum(-1)
        var = 2 * (WS * WS.mT).sum((-2, -1)) + 4 * ((Wr.unsqueeze(-2) @ S).squeeze(-2) * Wr).sum(-1)
        return ExpectedCost(mean, var.clamp_min(0.0))


# --------------------------------------------------------------------------------------
# covariances between costs
# --------------------------------------------------------------------------------------
def _terms(c: Cost) -> list[tuple[float, Cost]]:
    if isinstance(c, SumCost):
        return list(zip(c.coefficients, c.terms, strict=True))
    return [(1.0, c)]


def _pair_exact(a: Cost, b: Cost) -> bool:
    """Whether :func:`_pair_cov` knows ``cov[a, b]`` exactly."""
    if isinstance(a, ConstantCost) or isinstance(b, ConstantCost):
        return True
    if isinstance(a, SumCost):
        return all(_pair_exact(c, b) for c in a.terms)
    if isinstance(b, SumCost):
        return all(_pair_exact(a, c) for c in b.terms)
    if isinstance(a, _QuadraticFormCost) and isinstance(b, _QuadraticFormCost):
        return True
    if isinstance(a, AugmentedCost) and isinstance(b, AugmentedCost) and a.augment is b.augment:
        return _pair_exact(a.base, b.base)
    return False


def _pair_cov(a: Cost, b: Cost, x: Gaussian) -> Tensor | None:
    """``cov[c_a(x), c_b(x)]`` (`...`) for Gaussian ``x``, or None if not known exactly."""
    # 0. a constant is uncorrelated with everything
    if isinstance(a, ConstantCost) or isinstance(b, ConstantCost):
        return torch.zeros(x.mean.shape[:-1], dtype=x.mean.dtype, device=x.mean.device)
    # 1. sums expand linearly
    if isinstance(a, SumCost) or isinstance(b, SumCost):
        covs = []
        for (ka, ca), (kb, cb) in itertools.product(_terms(a), _terms(b)):
            c = _pair_cov(ca, cb, x)
            if c is None:
                return None
            covs.append(ka * kb * c)
        return torch.stack(torch.broadcast_tensors(*covs)).sum(0)
    # 2. costs of the same features
    if isinstance(a, AugmentedCost) and isinstance(b, AugmentedCost) and a.augment is b.augment:
        return _pair_cov(a.base, b.base, a._features(x))
    if not (isinstance(a, _QuadraticFormCost) and isinstance(b, _QuadraticFormCost)):
        return None
    if a is b:
        return a.expected(x).var
    # 3. the joint Gaussian of both residuals from one augmentation by all angles
    union = sorted(set(a.angle_dims) | set(b.angle_dims))
    y = augment_angles(x, union)
    ia = torch.tensor(a._feature_index(x.dim, union), dtype=torch.long, device=x.device)
    ib = torch.tensor(b._feature_index(x.dim, union), dtype=torch.long, device=x.device)
    idx = torch.cat([ia, ib])
    Ka = ia.numel()
    z = torch.cat([a.target.to(y.mean), b.target.to(y.mean)])
    r = y.mean[..., idx] - z
    S = y.cov[..., idx[:, None], idx[None, :]]
    ra, rb = r[..., :Ka], r[..., Ka:]
    Saa, Sbb, Sab = S[..., :Ka, :Ka], S[..., Ka:, Ka:], S[..., :Ka, Ka:]
    La, Lb = a.factor.to(r), b.factor.to(r)
    sat_a, sat_b = isinstance(a, SaturatingCost), isinstance(b, SaturatingCost)
    if sat_a and sat_b:
        # cov[c_a, c_b] = cov[e_a, e_b] = E[e_a e_b] - E[e_a] E[e_b]
        e_ab = _exp_quad(r, S, torch.block_diag(La, Lb))
        return e_ab - _exp_quad(ra, Saa, La) * _exp_quad(rb, Sbb, Lb)
    if not sat_a and not sat_b:
        Wa, Wb = a.weight.to(r), b.weight.to(r)
        M = Wa @ Sab @ Wb
        tr = (M * Sab).sum((-2, -1))  # tr(Wa Sab Wb Sba)
        return 2 * tr + 4 * (ra.unsqueeze(-2) @ M @ rb.unsqueeze(-1)).squeeze((-2, -1))
    # 4. quadratic q against saturating c = 1 - e: cov[q, c] = -E[e] (E'[q] - E[q])
    if sat_a:
        return _pair_cov(b, a, x)
    Wa = a.weight.to(r)
    G = torch.cat([torch.zeros(Lb.shape[1], Ka, dtype=r.dtype, device=r.device), Lb.mT], dim=-1)
    Z, mt, St = _tilted(r, S, G)
    q_tilted = (Wa * St[..., :Ka, :Ka]).sum((-2, -1)) + ((mt[..., :Ka] @ Wa) * mt[..., :Ka]).sum(-1)
    q_mean = (Wa * Saa).sum((-2, -1)) + ((ra @ Wa) * ra).sum(-1)
    return -Z * (q_tilted - q_mean)


# --------------------------------------------------------------------------------------
# sums and feature maps
# --------------------------------------------------------------------------------------
class ConstantCost(Cost):
    """The constant cost ``c(x) = value`` (``E[c] = value``, ``var[c] = 0``).

    Lets sums of saturating costs carry the constant of an expanded product such as
    ``1 - r_1 (1 - e_2)``, so that their values keep their meaning.

    Args:
        value: the constant.
    """

    value: float

    def __init__(self, value: float) -> None:
        super().__init__()
        if (
            isinstance(value, bool)
            or not isinstance(value, Real)
            or not torch.isfinite(torch.tensor(float(value)))
        ):
            raise TypeError(f"value must be a finite real number, got {value!r}")
        self.value = float(value)

    def forward(self, x: Tensor) -> Tensor:
        """``value`` with shape `...` for states `... x D`."""
        return torch.full(x.shape[:-1], self.value, dtype=x.dtype, device=x.device)

    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c] = value`` and ``var[c] = 0`` (`...` each)."""
        _check_gaussian(x)
        shape, like = x.mean.shape[:-1], x.mean
        return ExpectedCost(
            torch.full(shape, self.value, dtype=like.dtype, device=like.device),
            torch.zeros(shape, dtype=like.dtype, device=like.device),
        )

    def extra_repr(self) -> str:
        return f"value={self.value}"


class SumCost(Cost):
    """A weighted sum ``c = sum_k a_k c_k`` of costs.

    Nested sums are flattened. The mean is exact; the variance includes the exact
    cross terms ``2 a_k a_l cov[c_k, c_l]`` for every pair the module docstring
    lists, and leaves out (treats as uncorrelated) any other pair
    (:attr:`exact_variance` is False then).

    Args:
        costs: the costs ``c_k``.
        coefficients: the ``a_k`` (ones if omitted).
    """

    def __init__(self, costs: Sequence[Cost], coefficients: Sequence[float] | None = None) -> None:
        super().__init__()
        costs = list(costs)
        if not costs:
            raise ValueError("SumCost needs at least one cost")
        coefficients = [1.0] * len(costs) if coefficients is None else list(coefficients)
        if len(coefficients) != len(costs):
            raise ValueError(f"{len(costs)} costs but {len(coefficients)} coefficients")
        flat_costs: list[Cost] = []
        flat_coeffs: list[float] = []
        for c, k in zip(costs, coefficients, strict=True):
            if not isinstance(c, Cost):
                raise TypeError(f"SumCost takes Costs, got {type(c).__name__}")
            if (
                isinstance(k, bool)
                or not isinstance(k, Real)
                or not torch.isfinite(torch.tensor(k))
            ):
                raise TypeError(f"coefficients must be finite real numbers, got {k!r}")
            if isinstance(c, SumCost):
                flat_costs += c.terms
                flat_coeffs += [float(k) * kk for kk in c.coefficients]
            else:
                flat_costs.append(c)
                flat_coeffs.append(float(k))
        self.costs = nn.ModuleList(flat_costs)
        self.coefficients = flat_coeffs

    @property
    def terms(self) -> list[Cost]:
        """The costs ``c_k`` (as a list; ``costs`` is the ModuleList holding them)."""
        return cast(list[Cost], list(self.costs))

    @property
    def exact_variance(self) -> bool:
        """True if every cross term of the variance is computed exactly."""
        return all(_pair_exact(a, b) for a, b in itertools.combinations(self.terms, 2))

    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of states `... x D`."""
        ks, costs = self.coefficients, self.terms
        c = ks[0] * costs[0](x)
        for k, ck in zip(ks[1:], costs[1:], strict=True):
            c = c + k * ck(x)
        return c

    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c]`` and ``var[c]`` (`...` each) for a Gaussian (mean `... x D`)."""
        _check_gaussian(x)
        if isinstance(x, Particles):
            return _particle_moments(self, x)
        # 1. the terms' own moments
        costs = self.terms
        parts = [c.expected(x) for c in costs]
        ks = self.coefficients
        mean, var = ks[0] * parts[0].mean, ks[0] ** 2 * parts[0].var
        for k, p in zip(ks[1:], parts[1:], strict=True):
            mean = mean + k * p.mean
            var = var + k * k * p.var
        # 2. cross terms where known exactly
        for i, j in itertools.combinations(range(len(costs)), 2):
            c = _pair_cov(costs[i], costs[j], x)
            if c is not None:
                var = var + 2 * ks[i] * ks[j] * c
        return ExpectedCost(mean, var.clamp_min(0.0))

    def extra_repr(self) -> str:
        return f"coefficients={self.coefficients}"


class AugmentedCost(Cost):
    """A cost of features: ``c(x) = base(f(x))``.

    For a Gaussian state, ``f(x)`` is moment matched to a Gaussian first and the base
    cost's exact moments are taken under it (exact when ``f`` is affine).

    Args:
        base: the cost of the features.
        augment: a :class:`~torchpilco.features.FeatureMap`, or any callable mapping
            a Gaussian to the features' Gaussian.
        points: the deterministic map on `... x D` points, needed by ``forward`` and
            Particles when ``augment`` is a plain callable.

    Example (the compass gait: hip height ``l cos th_st`` near ``l`` and hip velocity
    ``l cos th_st dth_st`` near 1 m/s, state ``[th_st, th_sw, dth_st, dth_sw]``; the
    two costs share one feature map, so their sum's variance is exact):
        >>> import torch
        >>> from torchpilco.features import ChainFeatures, LinearFeatures, TrigFeatures
        >>> from torchpilco.costs import AugmentedCost, SaturatingCost
        >>> trig = TrigFeatures([0], products=[(2, 0)], keep_state=False)
        >>> # trig = [sin th, cos th, dth sin th, dth cos th]; hip = [y_h, dx_h]
        >>> hip = ChainFeatures(trig, LinearFeatures(torch.tensor([[0, 1.0, 0, 0], [0, 0, 0, 1.0]])))
        >>> height = AugmentedCost(SaturatingCost([1.0], [4.0], dims=[0]), hip)
        >>> speed = AugmentedCost(SaturatingCost([1.0], [1.0], dims=[1]), hip)
        >>> cost = height + 0.5 * speed
        >>> cost.exact_variance
        True
    """

    def __init__(
        self,
        base: Cost,
        augment: FeatureMap | Callable[[Gaussian], Gaussian],
        points: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(base, Cost):
            raise TypeError(f"base must be a Cost, got {type(base).__name__}")
        if not callable(augment):
            raise TypeError(
                f"augment must be a FeatureMap or a callable, got {type(augment).__name__}"
            )
        if points is not None and not callable(points):
            raise TypeError("points must be callable")
        self.base = base
        self.augment = augment
        self._points = points

    def _features(self, x: Gaussian) -> Gaussian:
        y = self.augment(x)
        if not isinstance(y, Gaussian):
            raise TypeError(f"augment must return a Gaussian, got {type(y).__name__}")
        return y

    def features_points(self, x: Tensor) -> Tensor:
        """``f(x)`` for points `... x D`."""
        if self._points is not None:
            return self._points(x)
        if isinstance(self.augment, FeatureMap):
            return self.augment.points(x)
        raise TypeError("AugmentedCost needs points= (the map on points) for a plain callable")

    def forward(self, x: Tensor) -> Tensor:
        """Cost `...` of states `... x D`."""
        return self.base(self.features_points(x))

    def expected(self, x: Gaussian) -> ExpectedCost:
        """``E[c]`` and ``var[c]`` (`...` each) for a Gaussian (mean `... x D`)."""
        _check_gaussian(x)
        if isinstance(x, Particles):
            return _particle_moments(self, x)
        return self.base.expected(self._features(x))
