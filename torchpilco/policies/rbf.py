"""The RBF-network policy of the paper (Sec. III-A), moment matched exactly.

    u' = sum_i w_i exp(-1/2 (y - c_i)^T W^-1 (y - c_i)),   u = u_max (9 sin u' + sin 3u') / 8

with ``M`` centres ``c_i`` (`M x D_in`), shared axis-aligned widths
``W = diag(l_1^2, ..., l_D_in^2)`` (one set for all action dimensions) and weights
``w_i`` (`M x F`). ``y`` is the state ``x`` itself or, with a feature map, ``f(x)``
(e.g. angles replaced by their sin and cos).

For a Gaussian state the network output is the GP predictive mean's computation
with ``beta = w^T``, ``alpha^2 = 1`` and no ``alpha^2 - tr(iK Q)`` term (math.md
Sec. 2, last paragraph): exact mean, covariance and ``cov[y, u']``.
:func:`rbf_moments` computes them; it is
:func:`~torchpilco.propagation.moment_matching.se_moments` for widths shared by all
outputs, with about half its tensor operations. The saturation is exact as well
(:mod:`~torchpilco.policies.saturation`).

Counting parameters (the paper: "the weights w_i, the locations mu_i of the basis
functions, and the diagonal elements of W, resulting in 305 parameters" for 50
bases on the compass gait): ``M D_in + M F + D_in``. On the raw 4-D state with one
action that is ``50*4 + 50 + 4 = 254``. The paper's 305 is exactly
``50*5 + 50 + 5``: a 5-dimensional network input, which is what replacing one of
the four state dimensions (an angle) by its sine and cosine gives, PILCO's usual
policy input for angles (its cart-pole policy sees ``[x, dx, dtheta, sin theta,
cos theta]``). ``RBFPolicy(4, 1, 50, 20.0, features=AngleFeatures([0], replace=True))``
has 305 parameters. The paper does not say which input it used; no other natural
count (signal or noise variances, a bias) gives 305.

Two parametrisations of the same function class. ``parametrization="weights"``
learns the ``w_i`` directly. ``parametrization="targets"`` learns pseudo-targets
``t_i`` instead and sets the weights to the mean of a GP through the pseudo-data
``(c_i, t_i)``: ``w = (K + r I)^-1 t`` with ``K_ij = exp(-1/2 (c_i - c_j)^T W^-1
(c_i - c_j))`` and a fixed noise-to-signal ratio ``r`` (MATLAB PILCO's ``congp``
policy). The network is the same, and so is the parameter count (``t`` replaces
``w``), but the optimisation sees a better conditioned problem: a target is the
network's value near its centre, whatever the other centres do. On the cart-pole
swing-up this decides whether L-BFGS gets anywhere (docs: policy search).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.features.angles import FeatureMap
from torchpilco.policies.base import Policy
from torchpilco.policies.linear import _check_dims, _check_points, _check_state
from torchpilco.policies.saturation import _saturate, _squash, as_max_action

__all__ = ["RBFPolicy", "draw_states", "pseudo_target_weights", "rbf_moments"]


def _sq_dist(a: Tensor, c: Tensor) -> Tensor:
    """`... x M` squared distances of scaled points `... x D` to `M x D` by the expansion
    ``|a|^2 + |c|^2 - 2 a.c`` (no `... x M x D` tensor), clamped at 0."""
    d2 = (a * a).sum(-1, keepdim=True) + (c * c).sum(-1) - 2.0 * a @ c.mT
    return d2.clamp_min(0.0)


def draw_states(
    states: Gaussian | Tensor, num: int, state_dim: int, generator: torch.Generator | None = None
) -> Tensor:
    """``num`` states to place RBF centres on.

    Args:
        states: a Gaussian over the state (mean `state_dim`) to sample from, an
            equal-weight mixture of ``K`` Gaussians (mean `K x state_dim`; the
            components take turns), or `n x state_dim` states to pick from (without
            replacement when ``n >= num``).
        num: how many.
        state_dim: ``D``.
        generator: random-number generator.

    Returns:
        `num x D` states.
    """
    if isinstance(states, Gaussian):
        if states.dim != state_dim or states.mean.dim() not in (1, 2):
            raise ValueError(
                f"states must be a {state_dim}-dim Gaussian (mean `{state_dim}` or `K x {state_dim}`)"
            )
        if states.mean.dim() == 1:
            return states.sample(num, generator=generator)
        K = states.mean.shape[0]
        return states.sample(-(-num // K), generator=generator).reshape(-1, state_dim)[:num]
    if isinstance(states, Tensor):
        if states.dim() != 2 or states.shape[-1] != state_dim or states.shape[0] < 1:
            raise ValueError(f"states must be `n x {state_dim}`, got shape {tuple(states.shape)}")
        n = states.shape[0]
        if n >= num:
            pick = torch.randperm(n, generator=generator)[:num]
        else:
            pick = torch.randint(n, (num,), generator=generator)
        return states[pick.to(states.device)]
    raise TypeError(f"states must be a Gaussian or a Tensor, got {type(states).__name__}")


def pseudo_target_weights(
    centres: Tensor, inv_l2: Tensor, targets: Tensor, noise_ratio: float
) -> Tensor:
    """Weights of the RBF network that is the GP mean through pseudo-data.

    ``w = (K + r I)^-1 t`` with ``K_ij = exp(-1/2 (c_i - c_j)^T diag(inv_l2) (c_i - c_j))``
    (MATLAB PILCO's ``congp`` policy; differentiable in every argument).

    Args:
        centres: `M x D_in` pseudo-inputs ``c_i``.
        inv_l2: `D_in` inverse squared widths.
        targets: `M x F` pseudo-targets ``t_i``.
        noise_ratio: ``r > 0``, the pseudo-data's noise-to-signal variance ratio.

    Returns:
        `M x F` weights.
    """
    a = centres * inv_l2.sqrt()
    d2 = _sq_dist(a, a)
    eye = torch.eye(centres.shape[0], dtype=centres.dtype, device=centres.device)
    K = torch.exp(-0.5 * d2) + noise_ratio * eye
    return torch.cholesky_solve(targets, torch.linalg.cholesky(K))


def rbf_moments(
    m: Tensor, S: Tensor, centres: Tensor, weights: Tensor, inv_l2: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of the RBF network ``u'(y)`` for ``y ~ N(m, S)`` (math.md Sec. 2).

    The GP predictive mean's moments with ``beta = w^T`` and ``alpha^2 = 1``, as
    :func:`~torchpilco.propagation.moment_matching.se_moments` computes them, in a form
    that uses what the network has and a GP's targets do not: one set of widths for
    all outputs. Then every action pair ``(a, b)`` shares one `M x M` matrix ``Q``, and
    in coordinates scaled by the widths (``Lambda = I``)

        q_i  = |B|^-1/2 exp(-1/2 nu_i^T B^-1 nu_i),                   B = S~ + I
        Q_ij = |2 C|^-1/2 exp(r_i + r_j + nu_i^T (I/2 - C^-1/4) nu_j),  C = S~ + I/2
        r_i  = -1/4 |nu_i|^2 - 1/8 nu_i^T C^-1 nu_i

    with ``nu_i = (c_i - m) / l`` and ``S~ = S / (l l^T)``, from one factorisation of the
    stacked `2 x D x D` pair ``[B, C]``. The same values as ``se_moments`` (to 1e-12,
    tested) with about half its tensor operations, which are what a policy's forward
    and backward pass cost at these sizes. Plain autograd: differentiable with respect
    to every argument.

    Args:
        m: `... x D_in` input mean.
        S: `... x D_in x D_in` input covariance (symmetrised inside).
        centres: `M x D_in` centres ``c_i``.
        weights: `M x F` weights ``w_i``.
        inv_l2: `D_in` inverse squared widths ``1 / l^2``.

    Returns:
        ``(mean, cov, T)``: `... x F`, `... x F x F`, and the expected Jacobian
        ``T = E[du'/dy]^T`` `... x D_in x F`, so that ``cov[y, u'] = S T`` and a state
        ``x`` with ``cov[x, y] = C_xy`` has ``cov[x, u'] = C_xy T``.
    """
    D = m.shape[-1]
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    sl = inv_l2.sqrt()
    # 1. scaled coordinates, in which the widths are I
    St = sl.unsqueeze(-1) * (0.5 * (S + S.mT)) * sl.unsqueeze(-2)
    nu = (centres - m.unsqueeze(-2)) * sl  # ... x M x D
    # 2. B = S~ + I and C = S~ + I/2: inverses and log-determinants from one Cholesky
    L = torch.linalg.cholesky(torch.stack([St + eye, St + 0.5 * eye], -3))  # ... x 2 x D x D
    logdet = 2 * L.diagonal(dim1=-2, dim2=-1).log().sum(-1)  # ... x 2
    X = nu.unsqueeze(-3) @ torch.cholesky_inverse(L)  # ... x 2 x M x D: nu B^-1, nu C^-1
    quad = (X * nu.unsqueeze(-3)).sum(-1)  # ... x 2 x M
    # 3. mean = w^T q; T = diag(sl) B^-1 sum_i nu_i q_i w_i^T
    q = torch.exp(-0.5 * quad[..., 0, :] - 0.5 * logdet[..., :1])  # ... x M
    mean = (q.unsqueeze(-2) @ weights).squeeze(-2)
    T = sl.unsqueeze(-1) * (X[..., 0, :, :].mT @ (q.unsqueeze(-1) * weights))
    # 4. Q (|2C| = 2^D |C|; half of the constant in each r_i) and E[u' u'^T] = w^T Q w
    const = -0.25 * (logdet[..., 1:] + D * math.log(2.0))
    r = const - 0.25 * (nu * nu).sum(-1) - 0.125 * quad[..., 1, :]  # ... x M
    Q = torch.exp(r.unsqueeze(-1) + r.unsqueeze(-2) + nu @ (0.5 * nu - 0.25 * X[..., 1, :, :]).mT)
    cov = weights.mT @ Q @ weights - mean.unsqueeze(-1) * mean.unsqueeze(-2)
    return mean, 0.5 * (cov + cov.mT), T


class RBFPolicy(Policy):
    """An RBF network with shared axis-aligned widths and a sine saturation.

    Parameters (all trainable; see the module docstring for the count):

    * ``centres`` `M x D_in`, the locations ``c_i``;
    * ``log_lengthscales`` `D_in`, ``log l_d`` of the shared widths ``W = diag(l^2)``;
    * ``weights`` `M x F`, the ``w_i`` (``parametrization="weights"``), or
      ``targets`` `M x F`, the pseudo-targets ``t_i`` (``parametrization="targets"``;
      :meth:`basis_weights` computes the weights from them).

    ``D_in = D`` without ``features``, else ``features.out_dim(D)``.

    Args:
        state_dim: ``D``.
        action_dim: ``F``.
        num_basis: ``M``.
        max_action: None (no saturation), a positive scalar or `F` bounds
            (the paper: 20 Nm).
        features: optional :class:`~torchpilco.features.FeatureMap` applied to the
            state first (moment matched for Gaussians), e.g.
            ``AngleFeatures(angle_dims, replace=True)``.
        generator: random-number generator of the initialisation.
        parametrization: ``"weights"`` (learn ``w``) or ``"targets"`` (learn the
            pseudo-targets ``t``, ``w = (K + r I)^-1 t``; see the module docstring).
        noise_ratio: ``r``, the pseudo-data's noise-to-signal variance ratio
            (``"targets"`` only; PILCO's ``0.01^2``).

    The constructor draws every parameter from a standard normal
    (:meth:`init_random`, the paper's initialisation; for the widths their
    logarithms are drawn, as widths must be positive). :meth:`init_from_states`
    places the centres on states instead.

    Example:
        >>> import torch, torchpilco as tp
        >>> from torchpilco.policies import RBFPolicy
        >>> pi = RBFPolicy(4, 1, 50, 20.0).double()
        >>> pi.num_parameters
        254
    """

    max_action: Tensor | None

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        num_basis: int,
        max_action: float | Sequence[float] | Tensor | None = None,
        features: FeatureMap | None = None,
        generator: torch.Generator | None = None,
        parametrization: str = "weights",
        noise_ratio: float = 1e-4,
    ) -> None:
        _check_dims(state_dim, action_dim)
        if parametrization not in ("weights", "targets"):
            raise ValueError(
                f"parametrization must be 'weights' or 'targets', got {parametrization!r}"
            )
        if not (isinstance(noise_ratio, (int, float)) and noise_ratio > 0):
            raise ValueError(f"noise_ratio must be a positive number, got {noise_ratio!r}")
        if isinstance(num_basis, bool) or not isinstance(num_basis, int) or num_basis < 1:
            raise ValueError(f"num_basis must be a positive int, got {num_basis!r}")
        if features is not None and not isinstance(features, FeatureMap):
            raise TypeError(f"features must be a FeatureMap, got {type(features).__name__}")
        super().__init__(state_dim, action_dim)
        self.num_basis = num_basis
        self.features = features
        self.input_dim = state_dim if features is None else features.out_dim(state_dim)
        self.centres = nn.Parameter(torch.empty(num_basis, self.input_dim))
        self.log_lengthscales = nn.Parameter(torch.empty(self.input_dim))
        self.parametrization = parametrization
        self.noise_ratio = float(noise_ratio)
        # the learned `M x F` values: the weights w, or the pseudo-targets t
        if parametrization == "weights":
            self.weights = nn.Parameter(torch.empty(num_basis, action_dim))
        else:
            self.targets = nn.Parameter(torch.empty(num_basis, action_dim))
        u_max = None if max_action is None else as_max_action(max_action, action_dim)
        self.register_buffer("max_action", u_max)
        self.init_random(generator)

    # -- initialisation -----------------------------------------------------------------
    def init_random(self, generator: torch.Generator | None = None) -> None:
        """Draw centres, weights (or targets) and log-widths from a standard normal (the paper)."""
        with torch.no_grad():
            self.centres.normal_(generator=generator)
            self._values.normal_(generator=generator)
            self.log_lengthscales.normal_(generator=generator)

    def init_from_states(
        self,
        states: Gaussian | Tensor,
        generator: torch.Generator | None = None,
        weight_std: float = 0.1,
        lengthscales: float | Tensor = 1.0,
    ) -> None:
        """Place the centres on states; small random weights; given widths.

        Args:
            states: a Gaussian over the state (mean `D`), e.g. ``p(x_0)``, to sample
                the ``M`` centres from, or `n x D` states to pick them from (without
                replacement when ``n >= M``).
            generator: random-number generator.
            weight_std: the weights (the pseudo-targets with
                ``parametrization="targets"``) are drawn from ``N(0, weight_std^2)``.
            lengthscales: the widths ``l`` (scalar or `D_in`), in feature space.
        """
        ref = self.centres
        # 1. M states
        x = draw_states(states, self.num_basis, self.state_dim, generator).to(ref)
        # 2. centres in feature space, widths, weights
        c = x if self.features is None else self.features.points(x)
        ell = torch.as_tensor(lengthscales, dtype=ref.dtype, device=ref.device)
        if ell.dim() == 0:
            ell = ell.expand(self.input_dim)
        if ell.shape != (self.input_dim,) or (ell <= 0).any() or not torch.isfinite(ell).all():
            raise ValueError(f"lengthscales must be positive, scalar or `{self.input_dim}`")
        with torch.no_grad():
            self.centres.copy_(c)
            self.log_lengthscales.copy_(ell.log())
            self._values.normal_(0.0, weight_std, generator=generator)

    # -- evaluation ---------------------------------------------------------------------
    @property
    def _values(self) -> Tensor:
        """The learned `M x F` values: ``weights`` or ``targets``."""
        return self.weights if self.parametrization == "weights" else self.targets

    def basis_weights(self) -> Tensor:
        """`M x F` weights ``w`` of the basis functions (computed from the targets with
        ``parametrization="targets"``, differentiably)."""
        if self.parametrization == "weights":
            return self.weights
        inv_l2 = torch.exp(-2.0 * self.log_lengthscales)
        return pseudo_target_weights(self.centres, inv_l2, self.targets, self.noise_ratio)

    @property
    def lengthscales(self) -> Tensor:
        """`D_in` widths ``l`` (``W = diag(l^2)``)."""
        return self.log_lengthscales.exp()

    def network(self, y: Tensor) -> Tensor:
        """The unsaturated network ``u'(y)`` on feature points `... x D_in` -> `... x F`."""
        iL = torch.exp(-self.log_lengthscales)
        d2 = _sq_dist(y * iL, self.centres * iL)
        return torch.exp(-0.5 * d2) @ self.basis_weights()

    def forward(self, x: Tensor) -> Tensor:
        """Actions `... x F` for states `... x D`."""
        _check_points(self, x, self.centres)
        y = x if self.features is None else self.features.points(x)
        u = self.network(y)
        return u if self.max_action is None else _squash(u, self.max_action)

    def predict(self, x: Gaussian) -> Prediction:
        """Exact moments of the action for a Gaussian state.

        Args:
            x: state Gaussian, mean `... x D`, cov `... x D x D` (a batch is
                vectorised).

        Returns:
            Prediction with mean `... x F`, cov `... x F x F` and cross_cov
            ``cov[x, u]`` `... x D x F`. With a feature map ``y = f(x)``,
            ``cov[x, u']`` is ``cov[x, y] T`` with the network's expected Jacobian
            ``T`` (exact when ``x`` and ``y`` are jointly Gaussian, PILCO's
            approximation otherwise).
        """
        _check_state(self, x, self.centres)
        inv_l2 = torch.exp(-2.0 * self.log_lengthscales)
        # 1. the network's input: the state, or its moment-matched features
        if self.features is None:
            m, S = x.mean, x.cov
        else:
            y = self.features.predict(x)
            m, S = y.mean, y.cov
        # 2. exact moments of u' and the expected Jacobian T
        mean, cov, T = rbf_moments(m, S, self.centres, self.basis_weights(), inv_l2)
        # 3. cov[x, u'] = S T, or cov[x, y] T through the features
        cross = S @ T if self.features is None else y.cross_cov @ T
        pre = Prediction(mean, cov, cross)
        # 4. the saturation
        return pre if self.max_action is None else _saturate(pre, self.max_action)

    def extra_repr(self) -> str:
        bound = None if self.max_action is None else self.max_action.tolist()
        return (
            f"state_dim={self.state_dim}, action_dim={self.action_dim}, "
            f"num_basis={self.num_basis}, input_dim={self.input_dim}, max_action={bound}, "
            f"parametrization={self.parametrization!r}"
        )
