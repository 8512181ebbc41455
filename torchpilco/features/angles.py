"""Moment-matched trigonometric features and Gaussian-to-Gaussian feature maps.

For ``x ~ N(mu, S)`` the sines and cosines of its elements have closed-form first
and second moments (math.md Sec. 4). With ``lq = -(s_ii + s_jj)/2``::

    E[sin x_i] = exp(-s_ii/2) sin mu_i,        E[cos x_i] = exp(-s_ii/2) cos mu_i
    cov[sin x_i, sin x_j] = 1/2 e^lq [(e^s_ij - 1) cos(mu_i - mu_j) - (e^-s_ij - 1) cos(mu_i + mu_j)]
    cov[x, sin x_i]       = S[:, i] exp(-s_ii/2) cos mu_i

All of them are instances of one formula for ``f_k = sin(x_{i_k} + phi_k)`` with a
phase ``phi_k`` (``phi = pi/2`` gives the cosine), which is what
:func:`_sinusoid_moments` implements. The joint Gaussian of ``[x; sin x_I; cos x_I]``
returned by :func:`augment_angles` has the exact mean and covariance of that
(non-Gaussian) vector, cross-covariances included.

Feature maps (:class:`FeatureMap`) package such a transformation as a
moment-matching layer: :meth:`FeatureMap.moments` returns the output's mean and
covariance and the *expected Jacobian* ``J = E[df/dx]^T`` (`d x K`). By Stein's
lemma ``cov[x, f(x)] = cov[x] J`` exactly for Gaussian ``x``, and if ``x`` itself
came from a Gaussian ``z`` with ``C = cov[z, x]``, then ``cov[z, f(x)] = C J`` (exact
when ``z`` and ``x`` are jointly Gaussian, PILCO's approximation otherwise). Chaining
by ``J`` never inverts a covariance, so it works when ``cov[x]`` is singular.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Particles, Prediction

__all__ = [
    "gaussian_sin",
    "sin_cos_moments",
    "augment_angles",
    "augment_angles_points",
    "FeatureMap",
    "AngleFeatures",
    "LinearFeatures",
    "ChainFeatures",
    "TrigFeatures",
]


# --------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------
def _check_mean_cov(mean: Tensor, cov: Tensor, name: str = "x") -> None:
    """Raise unless ``mean`` is `... x d` and ``cov`` `... x d x d` (same batch, dtype)."""
    if not isinstance(mean, Tensor) or not isinstance(cov, Tensor):
        raise TypeError(f"{name}: mean and cov must be torch.Tensors")
    if mean.dim() < 1:
        raise ValueError(f"{name}: mean must be `... x d`, got a scalar")
    d = mean.shape[-1]
    if cov.dim() < 2 or cov.shape[-2:] != (d, d) or cov.shape[:-2] != mean.shape[:-1]:
        raise ValueError(
            f"{name}: cov must be `... x {d} x {d}` matching mean `... x {d}`; got mean "
            f"{tuple(mean.shape)} and cov {tuple(cov.shape)}"
        )
    if not mean.dtype.is_floating_point or mean.dtype != cov.dtype:
        raise TypeError(
            f"{name}: mean and cov must share a floating dtype, got {mean.dtype}, {cov.dtype}"
        )


def _check_index(index: Sequence[int] | Tensor | int, d: int | None, name: str) -> list[int]:
    """Return ``index`` as a list of distinct non-negative ints (below ``d`` if given)."""
    if isinstance(index, Tensor):
        if index.dtype.is_floating_point or index.dim() > 1:
            raise TypeError(f"{name} must be integers (a list or a 1-D integer tensor)")
        index = index.tolist()
    if isinstance(index, int):
        index = [index]
    try:
        out = [int(i) for i in index]
    except TypeError as err:
        raise TypeError(f"{name} must be a sequence of ints, got {type(index).__name__}") from err
    if any(isinstance(i, bool) or i != j for i, j in zip(index, out, strict=True)):
        raise TypeError(f"{name} must be integers, got {list(index)}")
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has repeated entries: {out}")
    if any(i < 0 for i in out):
        raise ValueError(f"{name} must be non-negative, got {out}")
    if d is not None and any(i >= d for i in out):
        raise ValueError(f"{name} {out} out of range for a {d}-dimensional input")
    return out


def _check_gaussian(x: object, name: str = "x") -> Gaussian:
    if not isinstance(x, Gaussian):
        raise TypeError(f"{name} must be a torchpilco.Gaussian, got {type(x).__name__}")
    return x


# --------------------------------------------------------------------------------------
# moment formulas
# --------------------------------------------------------------------------------------
def _sinusoid_moments(
    mean: Tensor, cov: Tensor, index: Tensor | None = None, phase: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Moments of ``f_k = sin(x_{i_k} + phi_k)`` for ``x ~ N(mean, cov)``.

    Args:
        mean: `... x d`.
        cov: `... x d x d`.
        index: `K` long tensor of input dimensions ``i_k`` (repeats allowed); all
            ``d`` dimensions in order if None.
        phase: `K` phases ``phi_k`` (``0`` for sin, ``pi/2`` for cos); zeros if None.

    Returns:
        ``(M, V, g)``: mean `... x K`, covariance `... x K x K` and
        ``g_k = E[f_k'(x_{i_k})] = exp(-s_kk/2) cos(mu_k + phi_k)`` `... x K`, so that
        ``cov[x, f] = cov[:, index] * g`` (Stein's lemma).
    """
    # 1. moments of the selected inputs, shifted by the phases
    a = mean if index is None else mean[..., index]  # ... x K
    if phase is not None:
        a = a + phase
    s = cov if index is None else cov[..., index[:, None], index[None, :]]  # ... x K x K
    s_d = s.diagonal(dim1=-2, dim2=-1)
    e = torch.exp(-0.5 * s_d)
    # 2. E[f] and the expected derivative
    M = e * torch.sin(a)
    g = e * torch.cos(a)
    # 3. covariance from sin a sin b = (cos(a - b) - cos(a + b)) / 2:
    #    V = (e^{lq} (e^{s} - 1) cos(a - b) - e^{lq} (e^{-s} - 1) cos(a + b)) / 2,
    #    lq = -(s_aa + s_bb) / 2. expm1 keeps small variances accurate; for s >= 1 the
    #    first product is formed as e^{lq + s} - e^{lq} (lq + s = -var(a - b) / 2 <= 0),
    #    since e^{lq} underflows to 0 and e^{s} overflows for large variances
    lq = -0.5 * (s_d.unsqueeze(-1) + s_d.unsqueeze(-2))
    diff = a.unsqueeze(-1) - a.unsqueeze(-2)
    summ = a.unsqueeze(-1) + a.unsqueeze(-2)
    elq = torch.exp(lq)
    small = s < 1.0
    up = torch.where(
        small,
        elq * torch.expm1(s.clamp(max=1.0)),
        torch.exp((lq + s).clamp(max=50.0)) - elq,
    )
    down = elq * torch.expm1(-s)  # e^{-s} - 1 in [-1, inf): no overflow where s > 0
    V = 0.5 * (up * torch.cos(diff) - down * torch.cos(summ))
    return M, V, g


def gaussian_sin(mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of ``sin x`` (element-wise) for ``x ~ N(mean, cov)``.

    Args:
        mean: `... x d`.
        cov: `... x d x d`.

    Returns:
        ``(E[sin x], cov[sin x], cov[x, sin x])`` with shapes `... x d`, `... x d x d`
        and `... x d x d` (rows index ``x``, columns ``sin x``).
    """
    _check_mean_cov(mean, cov)
    M, V, g = _sinusoid_moments(mean, cov)
    return M, V, cov * g.unsqueeze(-2)


def _sin_cos_parts(
    mean: Tensor, cov: Tensor, index: list[int]
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Moments of ``[sin x_I; cos x_I]`` and the cross-cov and expected derivatives."""
    k = len(index)
    idx = torch.tensor(index + index, dtype=torch.long, device=mean.device)
    phase = torch.cat(
        [
            torch.zeros(k, dtype=mean.dtype, device=mean.device),
            torch.full((k,), math.pi / 2, dtype=mean.dtype, device=mean.device),
        ]
    )
    M, V, g = _sinusoid_moments(mean, cov, idx, phase)
    C = cov[..., :, idx] * g.unsqueeze(-2)
    return M, V, C, g


def sin_cos_moments(
    mean: Tensor, cov: Tensor, index: Sequence[int] | Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of the features ``f = [sin x_I; cos x_I]`` for ``x ~ N(mean, cov)``.

    Args:
        mean: `... x d`.
        cov: `... x d x d`.
        index: the ``k`` distinct dimensions ``I`` (the angles).

    Returns:
        ``(E[f], cov[f], cov[x, f])`` with shapes `... x 2k`, `... x 2k x 2k` and
        `... x d x 2k`; the sines come first, then the cosines, both in the order of
        ``index``.
    """
    _check_mean_cov(mean, cov)
    index = _check_index(index, mean.shape[-1], "index")
    M, V, C, _ = _sin_cos_parts(mean, cov, index)
    return M, V, C


def augment_angles(x: Gaussian, angle_dims: Sequence[int] | Tensor) -> Gaussian:
    """The Gaussian of ``[x; sin x_I; cos x_I]`` with exact mean and covariance.

    Args:
        x: Gaussian with mean `... x D`, cov `... x D x D`. A
            :class:`~torchpilco.distributions.Particles` input returns Particles of
            the augmented samples.
        angle_dims: the ``k`` distinct angle dimensions ``I`` (may be empty).

    Returns:
        A Gaussian over `D + 2k` dimensions: ``x`` itself, then ``sin x_I``, then
        ``cos x_I``. Its covariance holds the exact ``cov[x, sin x_I]`` and
        ``cov[x, cos x_I]`` blocks.
    """
    _check_gaussian(x)
    index = _check_index(angle_dims, x.dim, "angle_dims")
    if isinstance(x, Particles):
        return Particles(augment_angles_points(x.samples, index), x.tape)
    if not index:
        return x
    M, V, C, _ = _sin_cos_parts(x.mean, x.cov, index)
    top = torch.cat([x.cov, C], dim=-1)
    bottom = torch.cat([C.mT, V], dim=-1)
    return Gaussian(
        torch.cat([x.mean, M], dim=-1), torch.cat([top, bottom], dim=-2), validate=False
    )


def augment_angles_points(x: Tensor, angle_dims: Sequence[int] | Tensor) -> Tensor:
    """Deterministic ``[x; sin x_I; cos x_I]`` for a batch of points.

    Args:
        x: `... x D` points.
        angle_dims: the ``k`` distinct angle dimensions ``I``.

    Returns:
        `... x (D + 2k)`.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"x must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 1:
        raise ValueError("x must be `... x D`, got a scalar")
    index = _check_index(angle_dims, x.shape[-1], "angle_dims")
    if not index:
        return x
    a = x[..., index]
    return torch.cat([x, torch.sin(a), torch.cos(a)], dim=-1)


# --------------------------------------------------------------------------------------
# feature maps
# --------------------------------------------------------------------------------------
class FeatureMap(nn.Module, ABC):
    """A map ``f: R^d -> R^K`` usable on points and, moment matched, on Gaussians.

    Calling a feature map on a tensor evaluates it on points, on
    :class:`~torchpilco.distributions.Particles` maps every particle, and on a
    :class:`~torchpilco.distributions.Gaussian` returns the Gaussian of ``f(x)``.
    :meth:`predict` also returns the input-output covariance, so a feature map is a
    moment-matching layer like a policy.
    """

    @abstractmethod
    def out_dim(self, in_dim: int) -> int:
        """``K`` for a ``d = in_dim`` dimensional input (raises if ``in_dim`` is invalid)."""

    @abstractmethod
    def points(self, x: Tensor) -> Tensor:
        """``f(x)`` for points `... x d`, returning `... x K`."""

    @abstractmethod
    def moments(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Moments of ``f(x)`` for ``x ~ N(mean, cov)``.

        Args:
            mean: `... x d`.
            cov: `... x d x d`.

        Returns:
            ``(E[f], cov[f], J)`` with shapes `... x K`, `... x K x K` and `... x d x K`,
            where ``J = E[df/dx]^T`` so that ``cov[x, f] = cov @ J``.
        """

    def predict(self, x: Gaussian | Prediction) -> Prediction:
        """Moment-matched ``f(x)`` with its input-output covariance.

        Args:
            x: a Gaussian (mean `d`) or a :class:`Prediction` of ``x`` from some earlier
                input ``z`` (``cross_cov = cov[z, x]`` `... x d_z x d`).

        Returns:
            Prediction with mean `K`, cov `K x K` and cross_cov ``cov[x, f]`` `d x K`
            for a Gaussian input, or ``cov[z, f]`` `d_z x K` for a Prediction input.
        """
        if isinstance(x, Prediction):
            _check_mean_cov(x.mean, x.cov)
            mean, cov, J = self.moments(x.mean, x.cov)
            return Prediction(mean, cov, x.cross_cov @ J)
        _check_gaussian(x)
        mean, cov, J = self.moments(x.mean, x.cov)
        return Prediction(mean, cov, x.cov @ J)

    def forward(self, x: Tensor | Gaussian) -> Tensor | Gaussian:
        if isinstance(x, Particles):
            return Particles(self.points(x.samples), x.tape)
        if isinstance(x, Gaussian):
            mean, cov, _ = self.moments(x.mean, x.cov)
            return Gaussian(mean, cov, validate=False)
        if isinstance(x, Tensor):
            return self.points(x)
        raise TypeError(f"expected a Tensor or a torchpilco.Gaussian, got {type(x).__name__}")


class AngleFeatures(FeatureMap):
    """``[x; sin x_I; cos x_I]``, or with ``replace=True`` the angles replaced by sin/cos.

    With ``replace=True`` the output is ``[x_rest; sin x_I; cos x_I]`` (the non-angle
    dimensions in their original order), PILCO's usual policy input for angles.

    Args:
        angle_dims: the ``k`` distinct angle dimensions ``I``.
        replace: drop the raw angles from the output.
    """

    def __init__(self, angle_dims: Sequence[int] | Tensor, replace: bool = False) -> None:
        super().__init__()
        self.angle_dims = _check_index(angle_dims, None, "angle_dims")
        self.replace = bool(replace)

    def _keep(self, d: int) -> list[int]:
        if self.replace:
            return [i for i in range(d) if i not in self.angle_dims]
        return list(range(d))

    def out_dim(self, in_dim: int) -> int:
        _check_index(self.angle_dims, in_dim, "angle_dims")
        return len(self._keep(in_dim)) + 2 * len(self.angle_dims)

    def points(self, x: Tensor) -> Tensor:
        y = augment_angles_points(x, self.angle_dims)
        if not self.replace:
            return y
        return y[..., self._select(x.shape[-1])]

    def _select(self, d: int) -> list[int]:
        """Indices of the output within ``[x; sin x_I; cos x_I]``."""
        return self._keep(d) + list(range(d, d + 2 * len(self.angle_dims)))

    def moments(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        _check_mean_cov(mean, cov)
        d = mean.shape[-1]
        index = _check_index(self.angle_dims, d, "angle_dims")
        # 1. joint moments of [x; sin x_I; cos x_I]
        M, V, C, g = _sin_cos_parts(mean, cov, index)
        mean_a = torch.cat([mean, M], dim=-1)
        cov_a = torch.cat([torch.cat([cov, C], -1), torch.cat([C.mT, V], -1)], -2)
        # 2. expected Jacobian: identity for x, g on the angle rows for sin/cos
        k = len(index)
        J_trig = torch.zeros(*g.shape[:-1], d, 2 * k, dtype=mean.dtype, device=mean.device)
        rows = torch.tensor(index + index, dtype=torch.long, device=mean.device)
        J_trig[..., rows, torch.arange(2 * k, device=mean.device)] = g
        eye = torch.eye(d, dtype=mean.dtype, device=mean.device).expand(*g.shape[:-1], d, d)
        J = torch.cat([eye, J_trig], dim=-1)
        # 3. keep the requested outputs
        sel = torch.tensor(self._select(d), dtype=torch.long, device=mean.device)
        return mean_a[..., sel], cov_a[..., sel[:, None], sel[None, :]], J[..., sel]

    def extra_repr(self) -> str:
        return f"angle_dims={self.angle_dims}, replace={self.replace}"


class LinearFeatures(FeatureMap):
    """The affine map ``f(x) = A x + b`` (exact moments).

    Args:
        A: `K x d` matrix.
        b: `K` offset (zeros if omitted).
    """

    A: Tensor
    b: Tensor

    def __init__(self, A: Tensor, b: Tensor | None = None) -> None:
        super().__init__()
        A = torch.as_tensor(A)
        if A.dim() != 2:
            raise ValueError(f"A must be a `K x d` matrix, got shape {tuple(A.shape)}")
        if not A.dtype.is_floating_point:
            A = A.to(torch.get_default_dtype())
        b = (
            torch.zeros(A.shape[0], dtype=A.dtype)
            if b is None
            else torch.as_tensor(b, dtype=A.dtype)
        )
        if b.shape != (A.shape[0],):
            raise ValueError(f"b must have shape ({A.shape[0]},), got {tuple(b.shape)}")
        self.register_buffer("A", A)
        self.register_buffer("b", b)

    def out_dim(self, in_dim: int) -> int:
        if in_dim != self.A.shape[1]:
            raise ValueError(f"LinearFeatures expects {self.A.shape[1]}-dim inputs, got {in_dim}")
        return self.A.shape[0]

    def points(self, x: Tensor) -> Tensor:
        self.out_dim(x.shape[-1])
        A, b = self.A.to(x), self.b.to(x)
        return x @ A.mT + b

    def moments(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        _check_mean_cov(mean, cov)
        self.out_dim(mean.shape[-1])
        A, b = self.A.to(mean), self.b.to(mean)
        return mean @ A.mT + b, A @ cov @ A.mT, A.mT.expand(*mean.shape[:-1], *A.mT.shape)


class ChainFeatures(FeatureMap):
    """The composition ``f_n(... f_2(f_1(x)))`` of feature maps.

    Each stage is moment matched on the Gaussian the previous one returns; the
    expected Jacobians multiply (``J = J_1 J_2 ... J_n``).

    Args:
        *maps: the feature maps, applied first to last.
    """

    def __init__(self, *maps: FeatureMap) -> None:
        super().__init__()
        if not maps:
            raise ValueError("ChainFeatures needs at least one feature map")
        for f in maps:
            if not isinstance(f, FeatureMap):
                raise TypeError(f"ChainFeatures takes FeatureMaps, got {type(f).__name__}")
        self.maps = nn.ModuleList(maps)

    @property
    def stages(self) -> list[FeatureMap]:
        """The feature maps, first to last."""
        return cast(list[FeatureMap], list(self.maps))

    def out_dim(self, in_dim: int) -> int:
        for f in self.stages:
            in_dim = f.out_dim(in_dim)
        return in_dim

    def points(self, x: Tensor) -> Tensor:
        for f in self.stages:
            x = f.points(x)
        return x

    def moments(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        first, *rest = self.stages
        mean, cov, J = first.moments(mean, cov)
        for f in rest:
            mean, cov, J_f = f.moments(mean, cov)
            J = J @ J_f
        return mean, cov, J


class TrigFeatures(FeatureMap):
    """``[x; sin x_I; cos x_I; x_j sin x_i; x_j cos x_i for (j, i) in products]``, exactly.

    Products of a state and the sine or cosine of an angle appear in velocities of
    points on a linkage, e.g. the compass gait's hip velocity
    ``dx_h = l cos(th_st) dth_st``. Every feature has the form
    ``f = Re[(a^T x + c) exp(i (t^T x - phi))]``, and for ``x ~ N(mu, S)``, with
    ``psi(s) = exp(i s^T mu - s^T S s / 2)``,

        E[(a^T x + c) e^{i s^T x}] = psi(s) (a^T mu + c + i a^T S s)
        E[(a^T x + c)(b^T x + d) e^{i s^T x}] = psi(s) [(a^T mu + c + i a^T S s)(b^T mu + d + i b^T S s) + a^T S b]

    give the exact mean and covariance (products of two features use
    ``Re z Re w = Re(z w + z conj(w)) / 2``), and ``J = E[df/dx]^T`` gives
    ``cov[x, f] = S J`` (Stein's lemma).

    Args:
        angle_dims: the angles ``I`` whose sine and cosine are features.
        products: pairs ``(j, i)``: the features ``x_j sin x_i`` and ``x_j cos x_i``.
        keep_state: start the output with ``x`` itself.

    Example (the compass gait: hip height ``l cos th`` and velocity ``l cos th dth``):
        >>> import torch
        >>> from torchpilco.features import ChainFeatures, LinearFeatures, TrigFeatures
        >>> trig = TrigFeatures([0], products=[(2, 0)])  # [x(4), sin, cos, dth sin, dth cos]
        >>> hip = ChainFeatures(trig, LinearFeatures(torch.tensor([[0, 0, 0, 0, 0, 1.0, 0, 0],
        ...                                                        [0, 0, 0, 0, 0, 0, 0, 1.0]])))
    """

    def __init__(
        self,
        angle_dims: Sequence[int] | Tensor = (),
        products: Sequence[tuple[int, int]] = (),
        keep_state: bool = True,
    ) -> None:
        super().__init__()
        self.angle_dims = _check_index(angle_dims, None, "angle_dims")
        pairs = []
        for given in products:
            pair = tuple(given)
            if len(pair) != 2:
                raise ValueError(f"products must be pairs (j, i), got {pair!r}")
            j, i = (_check_index([k], None, "products")[0] for k in pair)
            pairs.append((j, i))
        self.products = pairs
        self.keep_state = bool(keep_state)
        if not (self.keep_state or self.angle_dims or self.products):
            raise ValueError(
                "TrigFeatures has no features: give angle_dims, products or keep_state"
            )

    def extra_repr(self) -> str:
        return (
            f"angle_dims={self.angle_dims}, products={self.products}, keep_state={self.keep_state}"
        )

    def out_dim(self, in_dim: int) -> int:
        used = self.angle_dims + [k for p in self.products for k in p]
        _check_index(sorted(set(used)), in_dim, "angle_dims/products")
        return (
            (in_dim if self.keep_state else 0) + 2 * len(self.angle_dims) + 2 * len(self.products)
        )

    def points(self, x: Tensor) -> Tensor:
        self.out_dim(x.shape[-1])
        parts = [x] if self.keep_state else []
        a = x[..., self.angle_dims]
        parts += [torch.sin(a), torch.cos(a)]
        for j, i in self.products:
            parts += [x[..., j : j + 1] * torch.sin(x[..., i : i + 1])]
            parts += [x[..., j : j + 1] * torch.cos(x[..., i : i + 1])]
        return torch.cat(parts, dim=-1)

    def _terms(self, d: int, dtype, device) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(a, c, t, phi)`` of every feature: `K x d`, `K`, `K x d`, `K`."""
        eye = torch.eye(d, dtype=dtype, device=device)
        zero = torch.zeros(d, dtype=dtype, device=device)
        rows = []  # (a, c, t, phi)
        if self.keep_state:
            rows += [(eye[k], 0.0, zero, 0.0) for k in range(d)]
        rows += [(zero, 1.0, eye[i], math.pi / 2) for i in self.angle_dims]
        rows += [(zero, 1.0, eye[i], 0.0) for i in self.angle_dims]
        for j, i in self.products:
            rows += [(eye[j], 0.0, eye[i], math.pi / 2), (eye[j], 0.0, eye[i], 0.0)]
        a = torch.stack([r[0] for r in rows])
        t = torch.stack([r[2] for r in rows])
        c = torch.tensor([r[1] for r in rows], dtype=dtype, device=device)
        phi = torch.tensor([r[3] for r in rows], dtype=dtype, device=device)
        return a, c, t, phi

    def moments(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        _check_mean_cov(mean, cov)
        d = mean.shape[-1]
        self.out_dim(d)
        a, c, t, phi = self._terms(d, mean.dtype, mean.device)
        cdt = torch.complex128 if mean.dtype == torch.float64 else torch.complex64
        K = a.shape[0]
        batch = mean.shape[:-1]

        def psi(s: Tensor) -> Tensor:
            """``exp(i s^T mu - s^T S s / 2)`` for frequencies `... x P x d` -> `... x P`."""
            Ss = torch.einsum("...pd,...de->...pe", s, cov)
            return torch.polar(torch.exp(-0.5 * (Ss * s).sum(-1)), (s * mean.unsqueeze(-2)).sum(-1))

        # 1. means: Re[e^{-i phi} psi(t) (a^T mu + c + i a^T S t)]
        aS = torch.einsum("kd,...de->...ke", a, cov)  # ... x K x d
        am = mean @ a.mT + c  # ... x K
        aSt = aS @ t.mT  # ... x K x K, [k, l] = a_k^T S t_l
        t_b = t.expand(*batch, K, d)
        rot = torch.polar(torch.ones_like(phi), -phi)
        first = rot * psi(t_b) * torch.complex(am, aSt.diagonal(dim1=-2, dim2=-1))
        M = first.real
        # 2. second moments: Re z_k Re z_l = Re(z_k z_l + z_k conj(z_l)) / 2, i.e. the
        #    frequencies t_k + t_l and t_k - t_l with phases phi_k +- phi_l
        aSa = (aS @ a.mT).to(cdt)  # ... x K x K
        second = torch.zeros_like(aSa.real)
        for sign in (1.0, -1.0):
            s_kl = t.unsqueeze(-2) + sign * t.unsqueeze(-3)  # K x K x d, [k, l] = t_k +- t_l
            ps = psi(s_kl.reshape(K * K, d).expand(*batch, K * K, d)).reshape(*batch, K, K)
            # a_k^T S s_kl = (a_k^T S t_k') terms: [k, l] -> aSt[k, k] +- aSt[k, l]
            ak = aSt.diagonal(dim1=-2, dim2=-1).unsqueeze(-1) + sign * aSt  # a_k^T S s_kl
            al = aSt.mT + sign * aSt.diagonal(dim1=-2, dim2=-1).unsqueeze(-2)  # a_l^T S s_kl
            uk = torch.complex(am.unsqueeze(-1).expand_as(ak), ak)
            ul = torch.complex(am.unsqueeze(-2).expand_as(al), al)
            ph = phi.unsqueeze(-1) + sign * phi.unsqueeze(-2)
            G = ps * (uk * ul + aSa)
            second = second + 0.5 * (torch.polar(torch.ones_like(ph), -ph) * G).real
        V = second - M.unsqueeze(-1) * M.unsqueeze(-2)
        # 3. expected Jacobian: Re[e^{-i phi} psi(t) (a + i t (a^T mu + c + i a^T S t))]
        u_t = torch.complex(am, aSt.diagonal(dim1=-2, dim2=-1)).unsqueeze(-1)  # ... x K x 1
        J = (rot * psi(t_b)).unsqueeze(-1) * (a.to(cdt) + 1j * t.to(cdt) * u_t)  # ... x K x d
        return M, 0.5 * (V + V.mT), J.real.mT
