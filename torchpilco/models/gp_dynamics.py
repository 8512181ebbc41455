"""The GP dynamics model: a batch of ``E`` independent exact GPs (math.md Sec. 1).

Inputs are control-augmented states ``x~ = [x; u]`` (`n x D~`, ``D~ = D + F``);
targets are state differences ``Delta = x_{t+1} - x_t`` (`n x E`). Each target has
its own GP with zero mean (PILCO's), or with ``mean="linear"`` a linear prior mean
``m_a(x~) = w_a^T x~ + b_a`` fitted with the hyper-parameters, an ARD
squared-exponential kernel with signal variance ``alpha_a^2`` and a Gaussian
likelihood with noise ``sigma_a^2``: a GPyTorch ``ExactGP`` with ``batch_shape = E``.

The propagators need the trained GP in PILCO's notation: ``beta_a = Kn_a^-1 (y_a -
m_a(X))``, ``iK_a = Kn_a^-1``, ``Lambda_a^-1``, ``alpha_a^2`` and the mean's ``W``,
``b``. :class:`GPDynamicsModel` computes these with its own float64 Cholesky
factorisation and caches them until a hyper-parameter changes (GPyTorch's prediction
caches are never relied on).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import gpytorch
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchpilco.distributions import Prediction

__all__ = [
    "GPDynamicsModel",
    "BatchExactGP",
    "FitConfig",
    "ModelCache",
    "MEANS",
    "add_linear_mean",
    "check_mean",
]

#: the prior means a :class:`GPDynamicsModel` takes (``mean=``)
MEANS = ("zero", "linear")


def check_mean(mean: str, name: str = "mean") -> None:
    """Raise a ``ValueError`` naming ``name`` unless ``mean`` is one of :data:`MEANS`."""
    if mean not in MEANS:
        raise ValueError(f"{name} must be one of {MEANS}, got {mean!r}")


# Values below 1e-150 in the test kernel and in (K + sigma^2 I)^-1 are set to 0: they
# change no float64 result, and the subnormal numbers (< 2.2e-308) their products make
# slow every matrix product they enter several fold.
_FLUSH_VALUE = 1e-150


class BatchExactGP(gpytorch.models.ExactGP):
    """``E`` independent exact GPs sharing inputs, as one GPyTorch model.

    Args:
        train_x: `E x n x D~` training inputs (the same inputs, masked per target).
        train_y: `E x n` training targets.
        likelihood: a batch ``GaussianLikelihood`` with ``batch_shape = E``.
        mean: ``"zero"`` or ``"linear"`` (``gpytorch.means.LinearMean`` with a bias).
    """

    def __init__(
        self,
        train_x: Tensor,
        train_y: Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        mean: str = "zero",
    ) -> None:
        super().__init__(train_x, train_y, likelihood)
        E, _, D = train_x.shape
        batch = torch.Size([E])
        self.mean_module: gpytorch.means.Mean
        if mean == "linear":
            self.mean_module = gpytorch.means.LinearMean(D, batch_shape=batch, bias=True)
        else:
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=D, batch_shape=batch), batch_shape=batch
        )

    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@dataclass
class FitConfig:
    """Settings of evidence maximisation.

    Attributes:
        max_iter: L-BFGS iterations.
        lr: L-BFGS step size (a strong-Wolfe line search runs inside each step).
        noise_floor: lower bound of the noise *standard deviation* relative to
            ``std(y)``; keeps the Cholesky factorisation of ``K + sigma^2 I`` safe
            once data are nearly noise free.
        max_snr: soft upper bound of the signal-to-noise ratio ``alpha / sigma``.
        max_lengthscale_ratio: soft bound of ``l / std(X)`` (both ways).
        penalty_power: exponent of PILCO's soft penalty (large: flat inside the
            bounds, steep outside).
        retries: numerical failures (a line search stepping into a failed
            factorisation or NaN) survived: each restores the last good
            hyper-parameters and continues with a fresh L-BFGS at half the step.
        progress: show a progress bar.
    """

    max_iter: int = 100
    lr: float = 1.0
    noise_floor: float = 1e-4
    max_snr: float = 1000.0
    max_lengthscale_ratio: float = 100.0
    penalty_power: int = 30
    retries: int = 2
    progress: bool = False


@dataclass
class ModelCache:
    """The trained GP in PILCO's notation (no gradients flow through it).

    Attributes:
        X: `n x D~` training inputs.
        beta: `E x n`, ``Kn_a^-1 y_a``.
        iK: `E x n x n`, ``Kn_a^-1``.
        inv_lengthscale_sq: `E x D~`, the diagonal of ``Lambda_a^-1`` (zero for the
            inputs a target does not see).
        signal_var: `E`, ``alpha_a^2``.
        noise_var: `E`, ``sigma_a^2``.
        weight: `E x D~`, the linear mean's ``W`` (zero for the inputs a target does not
            see); None for the zero mean.
        bias: `E`, the linear mean's ``b``; None for the zero mean.
    """

    X: Tensor
    beta: Tensor
    iK: Tensor
    inv_lengthscale_sq: Tensor
    signal_var: Tensor
    noise_var: Tensor
    weight: Tensor | None = None
    bias: Tensor | None = None


def _check_data(train_inputs: Tensor, train_targets: Tensor) -> None:
    for name, t in (("train_inputs", train_inputs), ("train_targets", train_targets)):
        if not isinstance(t, Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.dim() != 2:
            raise ValueError(f"{name} must be a 2-D tensor, got shape {tuple(t.shape)}")
        if not t.dtype.is_floating_point:
            raise TypeError(f"{name} must be floating point, got {t.dtype}")
        if not torch.isfinite(t).all():
            bad = (~torch.isfinite(t)).any(-1).nonzero().flatten()[:5].tolist()
            raise ValueError(f"{name} contains NaN or inf (rows {bad}...)")
    if train_inputs.dtype != train_targets.dtype:
        raise TypeError(
            f"train_inputs ({train_inputs.dtype}) and train_targets ({train_targets.dtype}) "
            "must have the same dtype"
        )
    if train_inputs.shape[0] != train_targets.shape[0]:
        raise ValueError(
            f"train_inputs has {train_inputs.shape[0]} rows but train_targets has "
            f"{train_targets.shape[0]}"
        )
    if train_inputs.shape[0] < 2:
        raise ValueError(f"need at least two training points, got {train_inputs.shape[0]}")


class GPDynamicsModel(nn.Module):
    """A GP dynamics model ``Delta = f(x~)`` with ``E`` independent ARD-SE GPs.

    Args:
        train_inputs: `n x D~` control-augmented states ``[x; u]``.
        train_targets: `n x E` targets (state differences).
        features: optional per-target input subsets: a sequence of ``E`` index lists
            (or an `E x D~` boolean mask). Target ``a``'s GP then sees only its
            features; the moment matching still runs over the full input.
        absolute_targets: the targets that are the next state's value ``x_{t+1,a}``
            instead of its change (a quantity of the last control period, such as an
            average speed, that no GP sees as an input). The propagators then step
            ``x_{t+1} = K x_t + Delta`` with ``K = diag(carry())``; the GPs are the same.
        mean: the GPs' prior mean: ``"zero"`` (PILCO's) or ``"linear"``, ``m_a(x~) =
            w_a^T x~ + b_a`` over the target's features, fitted with the
            hyper-parameters (started from least squares). Far from the data a zero
            mean predicts no change; a linear one goes on as the data's linear trend
            (``Delta q ~ dt dq`` for a mechanical state). Every propagator adds its
            moments exactly (:func:`add_linear_mean`).

    Example:
        >>> model = tp.GPDynamicsModel(X, Y)  # doctest: +SKIP
        >>> model.fit()                        # doctest: +SKIP
        >>> mean, var = model.posterior(X[:5])  # doctest: +SKIP
    """

    feature_mask: Tensor
    train_inputs: Tensor
    train_targets: Tensor
    _carry: Tensor | None

    def __init__(
        self,
        train_inputs: Tensor,
        train_targets: Tensor,
        features: Sequence[Sequence[int]] | Tensor | None = None,
        absolute_targets: Sequence[int] = (),
        mean: str = "zero",
    ) -> None:
        super().__init__()
        _check_data(train_inputs, train_targets)
        check_mean(mean)
        self.mean = mean
        n, D = train_inputs.shape
        E = train_targets.shape[1]
        self.input_dim = D
        # the GPs' own input width (an EventGPDynamicsModel decides one of them itself)
        self.gp_input_dim = D
        self.output_dim = E
        self.absolute_targets = absolute_target_indices(absolute_targets, E)
        # K's diagonal, built once (read at every step of a rollout); not in state_dict
        carry = None
        if self.absolute_targets:
            carry = torch.ones(E, dtype=train_targets.dtype, device=train_targets.device)
            carry[list(self.absolute_targets)] = 0.0
        self.register_buffer("_carry", carry, persistent=False)
        mask = self._feature_mask(features, E, D, train_inputs.device)
        self.register_buffer("feature_mask", mask)
        self.register_buffer("train_inputs", train_inputs)
        self.register_buffer("train_targets", train_targets)
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([E]), noise_constraint=gpytorch.constraints.Positive()
        )
        self.gp = BatchExactGP(
            self._masked(train_inputs), train_targets.mT.contiguous(), likelihood, mean
        )
        self.gp.to(dtype=train_inputs.dtype, device=train_inputs.device)
        self._cache: ModelCache | None = None
        self._cache_key: Tensor | None = None
        self.initialize_hyperparameters()

    # -- construction helpers ----------------------------------------------------------
    @staticmethod
    def _feature_mask(features, E: int, D: int, device) -> Tensor:
        if features is None:
            return torch.ones(E, D, dtype=torch.bool, device=device)
        if isinstance(features, Tensor) and features.dtype == torch.bool:
            if features.shape != (E, D):
                raise ValueError(f"feature mask must be `{E} x {D}`, got {tuple(features.shape)}")
            return features.to(device)
        if len(features) != E:
            raise ValueError(
                f"features must list one index set per target ({E}), got {len(features)}"
            )
        mask = torch.zeros(E, D, dtype=torch.bool, device=device)
        for a, idx in enumerate(features):
            idx_t = torch.as_tensor(list(idx), dtype=torch.long)
            if idx_t.numel() == 0:
                raise ValueError(f"target {a} has no input features")
            if idx_t.min() < 0 or idx_t.max() >= D:
                raise ValueError(
                    f"feature indices of target {a} must lie in [0, {D}), got {idx_t.tolist()}"
                )
            mask[a, idx_t] = True
        return mask

    def _masked(self, x: Tensor) -> Tensor:
        """`E x m x D~`: inputs with the features a target does not see set to zero.

        The kernel is stationary, so a constant column has no effect on it.
        """
        return x.unsqueeze(0) * self.feature_mask.unsqueeze(1).to(x.dtype)

    def carry(self) -> Tensor | None:
        """`E` diagonal of ``K`` in ``x_{t+1} = K x_t + Delta``: 0 for an absolute target, 1
        for a difference; None when every target is a difference (``K = I``)."""
        return self._carry

    # -- hyper-parameters -----------------------------------------------------------------
    @property
    def lengthscale(self) -> Tensor:
        """`E x D~` ARD length-scales ``l_a``."""
        return self.gp.covar_module.base_kernel.lengthscale.squeeze(-2)

    @property
    def signal_var(self) -> Tensor:
        """`E` signal variances ``alpha_a^2``."""
        return self.gp.covar_module.outputscale

    @property
    def noise_var(self) -> Tensor:
        """`E` noise variances ``sigma_a^2``."""
        return self.gp.likelihood.noise.squeeze(-1)

    @property
    def dtype(self) -> torch.dtype:
        return self.train_inputs.dtype

    @property
    def device(self) -> torch.device:
        return self.train_inputs.device

    @property
    def num_data(self) -> int:
        return self.train_inputs.shape[0]

    @staticmethod
    def saved_mean(state: dict) -> str:
        """The prior mean (``"zero"`` or ``"linear"``) of a model's ``state_dict``."""
        return "linear" if "gp.mean_module.weights" in state else "zero"

    @property
    def linear_mean(self) -> tuple[Tensor, Tensor] | None:
        """``(W, b)``, `E x D~` and `E`, of the linear mean (``W`` zero on the inputs a
        target does not see); None for the zero mean."""
        if self.mean != "linear":
            return None
        mm = self.gp.mean_module
        W = mm.weights.squeeze(-1) * self.feature_mask.to(self.dtype)
        return W, mm.bias.squeeze(-1)

    def initialize_hyperparameters(self) -> None:
        """PILCO's initialisation: ``l = std(X)``, ``alpha = std(y)``, ``sigma = std(y) / 10``.

        With the linear mean, ``W`` and ``b`` start at each target's (slightly ridged)
        least-squares fit to its features, and ``alpha`` and ``sigma`` at the std of the
        residuals.
        """
        X, Y = self.train_inputs, self.train_targets
        std_x = X.std(0).clamp_min(1e-6).expand(self.output_dim, -1)
        if self.mean == "linear":
            Y = Y - self._init_linear_mean()
        std_y = Y.std(0).clamp_min(1e-6)
        with torch.no_grad():
            self.gp.covar_module.base_kernel.lengthscale = std_x.unsqueeze(-2)
            self.gp.covar_module.outputscale = std_y**2
            self.gp.likelihood.noise = ((std_y / 10) ** 2).unsqueeze(-1)
        self._cache = None

    @torch.no_grad()
    def _init_linear_mean(self) -> Tensor:
        """Set ``W``, ``b`` to least squares on the standardised features (ridge 1e-6);
        returns the fit's `n x E` values at the data."""
        X, Y = self.train_inputs, self.train_targets
        mu, sd = X.mean(0), X.std(0).clamp_min(1e-12)
        Z = self._masked((X - mu) / sd)  # E x n x D~, unseen features zero
        n, D = X.shape
        A = torch.cat([Z, torch.ones_like(Z[..., :1])], -1)  # E x n x (D~ + 1)
        ridge = 1e-6 * n * torch.eye(D + 1, dtype=X.dtype, device=X.device)
        ridge[-1, -1] = 0.0
        coef = torch.linalg.solve(A.mT @ A + ridge, A.mT @ Y.mT.unsqueeze(-1)).squeeze(-1)
        W = coef[:, :D] / sd * self.feature_mask.to(X.dtype)
        b = coef[:, D] - (W * mu).sum(-1)
        mm = self.gp.mean_module
        mm.weights.copy_(W.unsqueeze(-1))
        mm.bias.copy_(b.unsqueeze(-1))
        return X @ W.mT + b

    def set_train_data(self, train_inputs: Tensor, train_targets: Tensor) -> None:
        """Replace the training data (hyper-parameters are kept)."""
        _check_data(train_inputs, train_targets)
        if train_inputs.shape[1] != self.gp_input_dim or train_targets.shape[1] != self.output_dim:
            raise ValueError(
                f"new data must be `n x {self.gp_input_dim}` and `n x {self.output_dim}`, got "
                f"{tuple(train_inputs.shape)} and {tuple(train_targets.shape)}"
            )
        self.train_inputs = train_inputs
        self.train_targets = train_targets
        self.gp.set_train_data(
            self._masked(train_inputs), train_targets.mT.contiguous(), strict=False
        )
        self._cache = None

    # -- evidence maximisation -----------------------------------------------------------
    def _penalty(self, cfg: FitConfig) -> Tensor:
        """PILCO's soft penalty on length-scales and signal-to-noise ratio."""
        p = cfg.penalty_power
        std_x = self.train_inputs.std(0).clamp_min(1e-6)
        log_ratio = (self.lengthscale.log() - std_x.log()) * self.feature_mask
        pen = ((log_ratio / math.log(cfg.max_lengthscale_ratio)) ** p).sum()
        log_snr = 0.5 * (self.signal_var.log() - self.noise_var.log())
        pen = pen + ((log_snr / math.log(cfg.max_snr)) ** p).sum()
        return pen

    def fit(self, config: FitConfig | None = None, **kwargs) -> list[float]:
        """Maximise the log marginal likelihood (plus PILCO's soft penalty).

        Args:
            config: a :class:`FitConfig`; keyword arguments override its fields.

        Returns:
            The objective (negative penalised log evidence per data point and target)
            after each L-BFGS step (NaN for a step that failed numerically).
        """
        cfg = config or FitConfig()
        for k, v in kwargs.items():
            if not hasattr(cfg, k):
                raise TypeError(f"unknown fit option {k!r}")
            setattr(cfg, k, v)
        std_y = self.train_targets.std(0).clamp_min(1e-12)
        floor = (cfg.noise_floor * std_y) ** 2
        # the noise floor, per target, as a GPyTorch constraint (re-registered: the
        # constraint's bound is a buffer, so it follows device and dtype)
        lik = self.gp.likelihood
        noise_now = lik.noise.detach().clamp_min(floor.unsqueeze(-1) * 1.01)
        lik.noise_covar.register_constraint(
            "raw_noise", gpytorch.constraints.GreaterThan(floor.min().item())
        )
        lik.noise = noise_now
        self.gp.train()
        lik.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, self.gp)
        params = [p for p in self.gp.parameters() if p.requires_grad]
        history: list[float] = []
        X_masked = self._masked(self.train_inputs)
        Y = self.train_targets.mT

        def make_opt(lr: float) -> torch.optim.LBFGS:
            return torch.optim.LBFGS(params, lr=lr, max_iter=20, line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            opt.zero_grad()
            with _exact_settings():
                out = self.gp(X_masked)
                loss = -mll(out, Y).sum() / self.output_dim + self._penalty(cfg)
            if not torch.isfinite(loss):
                raise ValueError(f"non-finite evidence objective {loss.item()}")
            loss.backward()
            return loss

        steps = max(1, cfg.max_iter // 20)
        it = range(steps)
        if cfg.progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="GP fit", leave=False)
        opt, lr, failures = make_opt(cfg.lr), cfg.lr, 0
        last_good = {k: v.detach().clone() for k, v in self.gp.state_dict().items()}
        for _ in it:
            try:
                loss = opt.step(closure)
            except (RuntimeError, ValueError) as err:  # NotPSDError is a RuntimeError
                # a line search that stepped into a failed factorisation or a NaN:
                # back to the last good hyper-parameters, on with a fresh optimiser
                # and half the step; give up after `retries` such failures
                self.gp.load_state_dict(last_good)
                history.append(float("nan"))
                failures += 1
                if failures > cfg.retries:
                    _warn(f"GP fit stopped early after {failures} numerical failures: {err}")
                    break
                lr *= 0.5
                opt = make_opt(lr)
                continue
            last_good = {k: v.detach().clone() for k, v in self.gp.state_dict().items()}
            history.append(float(loss.detach()))
            good = [h for h in history if math.isfinite(h)]
            if len(good) > 1 and abs(good[-2] - good[-1]) < 1e-9 * max(1.0, abs(good[-1])):
                break
        self.gp.eval()
        lik.eval()
        self._cache = None
        return history

    # -- the trained GP in PILCO's notation -------------------------------------------------
    def _key(self) -> Tensor:
        """The hyper-parameters' current values (and the data's versions), to detect change.

        Values rather than version counters: assignments through ``.data`` or
        GPyTorch's ``initialize`` do not bump a parameter's version.
        """
        params = [p.detach().flatten() for p in self.gp.parameters()]
        versions = torch.tensor(
            [self.train_inputs._version, self.train_targets._version],
            dtype=self.dtype,
            device=self.device,
        )
        return torch.cat(params + [versions])

    @property
    def cache(self) -> ModelCache:
        """The trained GP's ``beta``, ``iK``, ``Lambda^-1``, ``alpha^2``, recomputed on change."""
        key = self._key()
        if self._cache is None or self._cache_key is None or not torch.equal(self._cache_key, key):
            self._cache = self._compute_cache()
            self._cache_key = key.clone()
        return self._cache

    @torch.no_grad()
    def _compute_cache(self) -> ModelCache:
        X, Y = self.train_inputs, self.train_targets
        iL = self.lengthscale.detach().pow(-2) * self.feature_mask.to(X.dtype)
        alpha2 = self.signal_var.detach()
        sigma2 = self.noise_var.detach()
        K = alpha2[:, None, None] * torch.exp(-0.5 * _sq_dist(X, X, iL))
        n = X.shape[0]
        Kn = K + sigma2[:, None, None] * torch.eye(n, dtype=X.dtype, device=X.device)
        L, info = torch.linalg.cholesky_ex(Kn)
        if (info > 0).any():
            bad = (info > 0).nonzero().flatten().tolist()
            raise ValueError(
                f"K + sigma^2 I is not positive definite for targets {bad}: raise the noise floor "
                "(FitConfig.noise_floor) or remove duplicate inputs"
            )
        # beta = Kn^-1 (y - m(X)): the GP models the residual of the prior mean
        W = b = None
        lin = self.linear_mean
        if lin is not None:
            W, b = (t.detach() for t in lin)
            Y = Y - X @ W.mT - b
        beta = torch.cholesky_solve(Y.mT.unsqueeze(-1), L).squeeze(-1)
        iK = torch.cholesky_inverse(L)
        iK = 0.5 * (iK + iK.mT)
        # entries below 1e-150 (pairs of far-apart data) made 0, as the test kernel's in
        # _gp_kernel: their products with small kernel values are subnormal numbers
        iK = iK.masked_fill(iK.abs() < _FLUSH_VALUE, 0.0)
        # contiguous: the pair terms read it as `E x n^2` rows
        return ModelCache(X, beta, iK.contiguous(), iL, alpha2, sigma2, W, b)

    def posterior(self, inputs: Tensor) -> tuple[Tensor, Tensor]:
        """Latent predictive mean and variance at deterministic inputs.

        Args:
            inputs: `m x D~` test inputs.

        Returns:
            ``(mean, var)``, each `m x E`, in the units of the targets. Add
            :attr:`noise_var` to ``var`` for the noisy observations' variance.
        """
        if inputs.dim() != 2 or inputs.shape[-1] != self.input_dim:
            raise ValueError(f"inputs must be `m x {self.input_dim}`, got {tuple(inputs.shape)}")
        if inputs.dtype != self.dtype:
            raise TypeError(f"inputs dtype {inputs.dtype} does not match the model's {self.dtype}")
        return self._gp_posterior(inputs)

    def _gp_posterior(self, inputs: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`posterior` at `m x gp_input_dim` inputs, unchecked."""
        c = self.cache
        k = self._gp_kernel(inputs, c)
        mean = (k * c.beta[:, None, :]).sum(-1).mT  # m x E
        var = c.signal_var[:, None] - QuadForm.apply(k, c.iK)
        return _plus_linear_mean(mean, inputs, c), var.mT.clamp_min(0)

    def _gp_mean(self, inputs: Tensor) -> Tensor:
        """The mean of :meth:`_gp_posterior` alone (the same value, without the variance's
        `E x m x n x n` product), `m x E`."""
        c = self.cache
        return _plus_linear_mean(
            (self._gp_kernel(inputs, c) * c.beta[:, None, :]).sum(-1).mT, inputs, c
        )

    @staticmethod
    def _gp_kernel(inputs: Tensor, c: ModelCache) -> Tensor:
        """``k_a(x_i, X)``, `E x m x n`, at `m x gp_input_dim` inputs, from the cache ``c``
        (taken once by the caller: :attr:`cache` compares the hyper-parameters each time)."""
        k = torch.exp(-0.5 * _sq_dist(inputs, c.X, c.inv_lengthscale_sq))
        # values below 1e-150 (inputs far from the data) made 0 (see _FLUSH_VALUE); one
        # fused pass, a third of the cost of a comparison and a masked_fill
        return c.signal_var[:, None, None] * F.threshold(k, _FLUSH_VALUE, 0.0)

    def extra_repr(self) -> str:
        mean = f", mean={self.mean!r}" if self.mean != "zero" else ""
        return (
            f"input_dim={self.input_dim}, output_dim={self.output_dim}, "
            f"num_data={self.num_data}{mean}"
        )

    def __str__(self) -> str:
        lines = [repr(self.gp), "hyper-parameters (per target):"]
        lin = self.linear_mean
        for a in range(self.output_dim):
            ls = ", ".join(f"{v:.3g}" for v in self.lengthscale[a].tolist())
            lines.append(
                f"  [{a}] signal var {self.signal_var[a].item():.4g}, noise var "
                f"{self.noise_var[a].item():.4g}, lengthscales [{ls}]"
            )
            if lin is not None:
                w = ", ".join(f"{v:.3g}" for v in lin[0][a].tolist())
                lines.append(f"      linear mean: weights [{w}], bias {lin[1][a].item():.4g}")
        return "\n".join(lines)


class QuadForm(torch.autograd.Function):
    """``q_ai = k_ai^T iK_a k_ai``, the GP's explained variance at each test input.

    Plain autograd differentiates ``(k @ iK) * k`` with a second `m x n x n`
    product in the backward pass; with ``iK`` symmetric the gradient is
    ``2 (k @ iK)``, which the forward pass has already computed. On the particle
    propagator's rollouts that product is most of the time (an `E x N x n x n`
    batched matrix product per step), so this halves it.

    Inputs: ``k`` `E x m x n`, ``iK`` `E x n x n` symmetric (no gradient).
    Output: ``q`` `E x m`. Once differentiable.
    """

    @staticmethod
    def forward(ctx, k: Tensor, iK: Tensor) -> Tensor:  # type: ignore[override]
        kiK = k @ iK
        ctx.save_for_backward(kiK)
        return (kiK * k).sum(-1)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        (kiK,) = ctx.saved_tensors
        return 2 * g.unsqueeze(-1) * kiK, None


def _plus_linear_mean(mean: Tensor, inputs: Tensor, c: ModelCache) -> Tensor:
    """`m x E` GP mean plus the linear mean ``W x~ + b`` at `m x D~` inputs (if any)."""
    if c.weight is None or c.bias is None:
        return mean
    return mean + inputs @ c.weight.mT + c.bias


def add_linear_mean(pred: Prediction, m: Tensor, S: Tensor, c: ModelCache) -> Prediction:
    """The moments of ``Delta = f(x~) + W x~ + b`` from those of ``f`` (exact).

    For ``x~ ~ N(m, S)`` and ``C = cov[x~, f]`` (``pred.cross_cov``):

    1. ``E[Delta] = E[f] + W m + b``;
    2. ``cov[x~, Delta] = C + S W^T``;
    3. ``cov[Delta] = cov[f] + W S W^T + W C + C^T W^T``.

    Args:
        pred: moments of ``f``: mean `... x E`, cov `... x E x E`, cross_cov `... x D~ x E`.
        m: `... x D~` input mean.
        S: `... x D~ x D~` input covariance.
        c: the model's cache (unchanged ``pred`` for the zero mean).

    Returns:
        The :class:`~torchpilco.distributions.Prediction` of ``Delta``.
    """
    if c.weight is None or c.bias is None:
        return pred
    W = c.weight
    SW = S @ W.mT  # ... x D~ x E
    WC = W @ pred.cross_cov  # ... x E x E
    cov = pred.cov + W @ SW + WC + WC.mT
    return Prediction(pred.mean + m @ W.mT + c.bias, 0.5 * (cov + cov.mT), pred.cross_cov + SW)


def absolute_target_indices(targets: Sequence[int], E: int) -> tuple[int, ...]:
    """``absolute_targets`` checked and normalised: sorted unique indices in ``[0, E)``.

    Shared by :class:`GPDynamicsModel` and :class:`~torchpilco.PILCO` (which checks them
    against the state before a model exists). Integers of any integral type are taken.
    """
    if isinstance(targets, (str, bytes)) or not all(
        isinstance(a, numbers.Integral) and not isinstance(a, bool) for a in targets
    ):
        raise TypeError(f"absolute_targets must be target indices (ints), got {targets!r}")
    idx = tuple(sorted({int(a) for a in targets}))
    if any(a < 0 or a >= E for a in idx):
        raise ValueError(f"absolute_targets must lie in [0, {E}), got {list(idx)}: out of range")
    return idx


def _sq_dist(x1: Tensor, x2: Tensor, iL: Tensor) -> Tensor:
    """`E x m x n` squared distances ``(x1_i - x2_j)^T diag(iL_a) (x1_i - x2_j)``.

    Args:
        x1: `m x D`.
        x2: `n x D`.
        iL: `E x D` inverse squared length-scales.
    """
    a = x1.unsqueeze(0) * iL.sqrt().unsqueeze(1)
    b = x2.unsqueeze(0) * iL.sqrt().unsqueeze(1)
    d = (a * a).sum(-1, keepdim=True) + (b * b).sum(-1).unsqueeze(-2) - 2 * a @ b.mT
    return d.clamp_min(0)


def _exact_settings():
    """GPyTorch settings for exact float64 Cholesky solves throughout."""
    from contextlib import ExitStack

    stack = ExitStack()
    stack.enter_context(gpytorch.settings.max_cholesky_size(1_000_000))
    stack.enter_context(gpytorch.settings.fast_computations(False, False, False))
    stack.enter_context(gpytorch.settings.cholesky_jitter(float_value=1e-6, double_value=1e-10))
    return stack


def _warn(msg: str) -> None:
    import warnings

    warnings.warn(msg, RuntimeWarning, stacklevel=3)
