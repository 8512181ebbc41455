"""The RBF-network policy of the paper (Sec. III-A), moment matched exactly.

    u' = sum_i w_i exp(-1/2 (y - c_i)^T W^-1 (y - c_i)),   u = u_max (9 sin u' + sin 3u') / 8

with ``M`` centres ``c_i`` (`M x D_in`), shared axis-aligned widths
``W = diag(l_1^2, ..., l_D_in^2)`` (one set for all action dimensions) and weights
``w_i`` (`M x F`). ``y`` is the state ``x`` itself or, with a feature map, ``f(x)``
(e.g. angles replaced by their sin and cos).

For a Gaussian state the network output is the GP predictive mean's computation
with ``beta = w^T``, ``alpha^2 = 1`` and no ``alpha^2 - tr(iK Q)`` term (math.md
Sec. 2, last paragraph): exact mean, covariance and ``cov[y, u']``; the lead's
:func:`~torchpilco.propagation.moment_matching.se_moments` computes them. The
saturation is exact as well (:mod:`~torchpilco.policies.saturation`).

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

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.features.angles import FeatureMap
from torchpilco.policies.base import Policy
from torchpilco.policies.linear import _check_dims, _check_points, _check_state
from torchpilco.policies.saturation import _saturate, _squash, as_max_action
from torchpilco.propagation.moment_matching import se_moments

__all__ = ["RBFPolicy", "draw_states", "pseudo_target_weights"]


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


def _rbf_gain(m: Tensor, S: Tensor, centres: Tensor, weights: Tensor, inv_l2: Tensor) -> Tensor:
    """The expected Jacobian ``T = E[du'/dy]^T`` of the RBF network for ``y ~ N(m, S)``.

    ``cov[y, u'] = S T`` with ``T = (S + Lambda)^-1 sum_i nu_i q_i w_i^T``
    (math.md Sec. 2, ``nu_i = c_i - m``); a state ``x`` with ``C = cov[x, y]`` then has
    ``cov[x, u'] = C T`` without inverting ``S``.

    Args:
        m: `... x D_in`, S: `... x D_in x D_in`, centres: `M x D_in`, weights: `M x F`,
        inv_l2: `D_in` inverse squared widths.

    Returns:
        `... x D_in x F`.
    """
    D = m.shape[-1]
    sl = inv_l2.sqrt()
    # 1. B = sl S sl + I: (S + Lambda)^-1 = sl B^-1 sl and |S Lambda^-1 + I| = |B|
    B = sl.unsqueeze(-1) * S * sl.unsqueeze(-2) + torch.eye(D, dtype=m.dtype, device=m.device)
    LB = torch.linalg.cholesky(B)
    v = (centres - m.unsqueeze(-2)) * sl  # ... x M x D
    Bv = torch.cholesky_solve(v.mT, LB)  # ... x D x M
    # 2. q_i = |B|^-1/2 exp(-1/2 v_i^T B^-1 v_i)
    logdet = 2 * LB.diagonal(dim1=-2, dim2=-1).log().sum(-1, keepdim=True)
    q = torch.exp(-0.5 * (v.mT * Bv).sum(-2) - 0.5 * logdet)  # ... x M
    # 3. T = sl B^-1 sum_i v_i q_i w_i^T
    return sl.unsqueeze(-1) * (Bv @ (q.unsqueeze(-1) * weights))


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
        F = self.action_dim
        inv_l2 = torch.exp(-2.0 * self.log_lengthscales)
        # 1. the network's input: the state, or its moment-matched features
        if self.features is None:
            m, S = x.mean, x.cov
        else:
            y = self.features.predict(x)
            m, S = y.mean, y.cov
        # 2. exact moments of u' (se_moments: beta = w^T, alpha^2 = 1, no GP variance term)
        w = self.basis_weights()  # once: a solve with "targets"
        mean, cov, cross = se_moments(
            m,
            S,
            self.centres,
            w.mT,
            inv_l2.expand(F, self.input_dim),
            torch.ones(F, dtype=m.dtype, device=m.device),
            None,
        )
        # 3. cov[x, u'] through the features by the expected Jacobian
        if self.features is not None:
            cross = y.cross_cov @ _rbf_gain(m, S, self.centres, w, inv_l2)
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
