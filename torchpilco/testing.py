"""Reusable checks for propagators, policies and costs (as ``gpytorch.test`` ships).

A user's own propagator is checked the same way as the built-in ones::

    from torchpilco.testing import PropagatorTestCase

    class TestMyPropagator(PropagatorTestCase):
        def create_propagator(self):
            return MyPropagator()

pytest collects the subclass and runs every ``test_*`` method of the base class:
shapes and types, agreement with a Monte Carlo reference within a tolerance set
by the Monte Carlo standard error, differentiability, and clear errors on bad input.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from torchpilco.costs.base import ExpectedCost
from torchpilco.distributions import Gaussian, Prediction
from torchpilco.models.gp_dynamics import GPDynamicsModel
from torchpilco.propagation.base import Propagator

if TYPE_CHECKING:
    from torchpilco.pilco import PILCO

__all__ = [
    "MonteCarloMoments",
    "PropagatorTestCase",
    "assert_cost_matches_samples",
    "assert_moments_close",
    "assert_prediction_matches_samples",
    "assert_within_se",
    "correlated_covariance",
    "equicorrelated_covariance",
    "force_new_start",
    "make_toy_model",
    "monte_carlo_moments",
    "sample_moments",
]


def _toy_functions(X: Tensor, E: int) -> Tensor:
    """`n x E` smooth nonlinear targets of `n x D~` inputs (D~ >= 2)."""
    cols = []
    D = X.shape[-1]
    for a in range(E):
        i, j = a % D, (a + 1) % D
        cols.append(torch.sin(1.5 * X[:, i]) + 0.5 * X[:, j] * torch.cos(X[:, (a + 2) % D]))
    return torch.stack(cols, -1)


def make_toy_model(
    n: int = 40,
    input_dim: int = 5,
    output_dim: int = 3,
    noise_std: float = 0.1,
    seed: int = 0,
    fit: bool = True,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    mean: str = "zero",
) -> GPDynamicsModel:
    """A small fitted GP dynamics model of known smooth functions, for tests.

    Args:
        n: number of training points.
        input_dim: ``D~``.
        output_dim: ``E``.
        noise_std: observation noise added to the targets.
        seed: random seed of the data.
        fit: run evidence maximisation.
        mean: the GPs' prior mean (``GPDynamicsModel``'s ``mean``).

    Returns:
        A :class:`~torchpilco.GPDynamicsModel` on `n x D~` inputs and `n x E` targets.
    """
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, input_dim, generator=g, dtype=dtype)
    Y = _toy_functions(X, output_dim) + noise_std * torch.randn(
        n, output_dim, generator=g, dtype=dtype
    )
    model = GPDynamicsModel(X.to(device), Y.to(device), mean=mean)
    if fit:
        model.fit(max_iter=60)
    return model


def correlated_covariance(
    dim: int,
    correlation: float = 0.8,
    scale: float = 0.3,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> Tensor:
    """`dim x dim` covariance with strong correlations ``correlation^|i - j|`` and varied scales."""
    idx = torch.arange(dim, dtype=dtype, device=device)
    corr = correlation ** (idx[:, None] - idx[None, :]).abs()
    std = scale * (1.0 + 0.5 * torch.cos(idx))
    return std[:, None] * corr * std[None, :]


def equicorrelated_covariance(d: int, rho: float = 0.9, scales=None, seed: int = 0) -> Tensor:
    """A `d x d` covariance whose correlations all have magnitude ``rho`` (random signs).

    Args:
        d: dimension.
        rho: correlation magnitude in ``[0, 1)``.
        scales: `d` standard deviations (default ``linspace(0.5, 1.2, d)``).
        seed: seed of the signs.
    """
    g = torch.Generator().manual_seed(seed)
    sign = torch.where(torch.rand(d, generator=g) < 0.5, -1.0, 1.0)
    R = (1 - rho) * torch.eye(d) + rho * torch.outer(sign, sign)
    s = torch.linspace(0.5, 1.2, d) if scales is None else torch.as_tensor(scales)
    return s[:, None] * R * s[None, :]


def sample_moments(x: Tensor, y: Tensor) -> dict[str, Tensor]:
    """Sample mean, covariance and cross-covariance of paired samples, with standard errors.

    Args:
        x: `N x q` input samples.
        y: `N x p` output samples.

    Returns:
        ``mean`` `p`, ``cov`` `p x p`, ``cross`` `q x p` (``cov[x, y]``) and their standard
        errors ``se_mean``, ``se_cov``, ``se_cross``.
    """
    n = y.shape[0]
    yc = y - y.mean(0)
    xc = x - x.mean(0)
    cov = yc.T @ yc / (n - 1)
    cross = xc.T @ yc / (n - 1)
    y2, x2 = yc * yc, xc * xc
    return {
        "mean": y.mean(0),
        "se_mean": yc.std(0) / math.sqrt(n),
        "cov": cov,
        "se_cov": ((y2.T @ y2 / n - cov**2).clamp_min(0) / n).sqrt(),
        "cross": cross,
        "se_cross": ((x2.T @ y2 / n - cross**2).clamp_min(0) / n).sqrt(),
    }


def assert_within_se(value: Tensor, mc: Tensor, se: Tensor, name: str, k: float = 5.0) -> None:
    """Assert ``|value - mc| <= k se`` element-wise (plus a round-off floor)."""
    value = value.detach()
    err = (value - mc).abs()
    tol = k * se + 1e-9 * (1 + mc.abs())
    ratio = (err / tol).max().item()
    assert ratio <= 1.0, f"{name}: max |err| / tol = {ratio:.3g}, max err {err.max().item():.3g}"


def assert_prediction_matches_samples(
    pred: Prediction, x_samples: Tensor, y_samples: Tensor, k: float = 5.0
) -> None:
    """Assert a :class:`Prediction` within ``k`` standard errors of paired samples (`N x q`, `N x p`)."""
    mc = sample_moments(x_samples, y_samples)
    assert_within_se(pred.mean, mc["mean"], mc["se_mean"], "mean", k)
    assert_within_se(pred.cov, mc["cov"], mc["se_cov"], "cov", k)
    assert_within_se(pred.cross_cov, mc["cross"], mc["se_cross"], "cross_cov", k)


def assert_cost_matches_samples(
    expected: ExpectedCost, c: Tensor, name: str = "", k: float = 5.0
) -> None:
    """Assert ``expected.mean`` and ``.var`` within ``k`` standard errors of `N` cost samples ``c``."""
    n = c.shape[0]
    mu = c.mean()
    cc = c - mu
    var = cc.pow(2).sum() / (n - 1)
    se_mean = var.sqrt() / math.sqrt(n)
    se_var = ((cc.pow(4).mean() - var**2).clamp_min(0) / n).sqrt()
    for what, a, b, se in (
        ("mean", expected.mean, mu, se_mean),
        ("var", expected.var, var, se_var),
    ):
        err = (a.detach() - b).abs().item()
        tol = k * se.item() + 1e-10
        assert err <= tol, (
            f"{name} {what}: {a.item():.6g} vs MC {b.item():.6g} (err/tol {err / tol:.3g})"
        )


@dataclass
class MonteCarloMoments:
    """Monte Carlo estimates of a prediction's moments and their standard errors.

    Attributes:
        mean, cov, cross_cov: the estimates (`E`, `E x E`, `D~ x E`).
        mean_se, cov_se, cross_cov_se: their standard errors (same shapes).
    """

    mean: Tensor
    cov: Tensor
    cross_cov: Tensor
    mean_se: Tensor
    cov_se: Tensor
    cross_cov_se: Tensor


@torch.no_grad()
def monte_carlo_moments(
    model: GPDynamicsModel,
    x: Gaussian,
    num_samples: int = 1_000_000,
    seed: int = 0,
    chunk: int = 50_000,
) -> MonteCarloMoments:
    """The latent ``Delta``'s moments for ``x~ ~ N(m, S)`` by sampling the input.

    Each input sample ``x~_k`` contributes the GP posterior mean ``m_f(x~_k)`` and
    variance ``v_f(x~_k)`` (Rao-Blackwellised over the GP's randomness):
    ``E[Delta] = E[m_f]``, ``cov[Delta] = cov[m_f] + diag(E[v_f])``,
    ``cov[x~, Delta] = cov[x~, m_f]``. Standard errors come from the per-sample terms.

    Args:
        model: GP dynamics model (`D~` inputs, `E` outputs).
        x: Gaussian input, mean `D~`.
        num_samples: number of input samples.
        seed: random seed.
        chunk: samples per posterior evaluation (memory).

    Returns:
        :class:`MonteCarloMoments`.
    """
    g = torch.Generator(device=x.device).manual_seed(seed)
    xs = x.sample(num_samples, generator=g)
    ms, vs = [], []
    for k in range(0, num_samples, chunk):
        mk, vk = model.posterior(xs[k : k + chunk])
        ms.append(mk)
        vs.append(vk)
    fm = torch.cat(ms)
    fv = torch.cat(vs)
    N = num_samples
    mean = fm.mean(0)
    fc = fm - mean
    xc = xs - xs.mean(0)
    # per-sample terms whose averages are the estimates
    cov_terms = fc.unsqueeze(-1) * fc.unsqueeze(-2) + torch.diag_embed(fv)
    cross_terms = xc.unsqueeze(-1) * fc.unsqueeze(-2)
    return MonteCarloMoments(
        mean=mean,
        cov=cov_terms.mean(0),
        cross_cov=cross_terms.mean(0),
        mean_se=fm.std(0) / N**0.5,
        cov_se=cov_terms.std(0) / N**0.5,
        cross_cov_se=cross_terms.std(0) / N**0.5,
    )


def assert_moments_close(
    pred: Prediction, ref: MonteCarloMoments, sigmas: float = 5.0, extra_se: float = 0.0
) -> None:
    """Assert each moment within ``sigmas`` standard errors of the Monte Carlo reference.

    Args:
        pred: the prediction under test.
        ref: Monte Carlo moments.
        sigmas: allowed deviation in standard errors.
        extra_se: relative extra error to allow for a stochastic ``pred`` (e.g. a
            particle method with as many samples as the reference: use ``1.0``).
    """
    factor = sigmas * (1.0 + extra_se) ** 0.5
    for name, got, want, se in (
        ("mean", pred.mean, ref.mean, ref.mean_se),
        ("cov", pred.cov, ref.cov, ref.cov_se),
        ("cross_cov", pred.cross_cov, ref.cross_cov, ref.cross_cov_se),
    ):
        err = (got.detach() - want).abs()
        tol = factor * se + 1e-10
        if not (err <= tol).all():
            worst = (err / tol).argmax()
            raise AssertionError(
                f"{name} differs from Monte Carlo by {err.flatten()[worst].item():.3g} "
                f"(> {tol.flatten()[worst].item():.3g} = {factor:.1f} standard errors)\n"
                f"got:\n{got.detach()}\nMonte Carlo:\n{want}"
            )


class PropagatorTestCase:
    """Base class of propagator tests; subclass it and implement :meth:`create_propagator`.

    Class attributes:
        input_dim, output_dim, num_data: the toy model's size.
        num_mc: Monte Carlo input samples of the reference.
        extra_se: relative Monte Carlo error of the propagator itself (0 for exact
            methods; about ``num_mc / num_particles`` for particles).
        matches_moments: whether ``predict`` should reproduce the exact moments
            (False for approximations such as linearisation).
        supports_batch: whether ``predict`` takes a batch of Gaussians (mean
            `... x D~`) and must give, for each, what it gives for that one alone.
        gp_mean: the toy model's prior mean, ``"zero"`` or ``"linear"`` (every test
            again with the linear mean's terms).
    """

    input_dim: int = 5
    output_dim: int = 3
    num_data: int = 40
    num_mc: int = 1_000_000
    extra_se: float = 0.0
    matches_moments: bool = True
    supports_batch: bool = True
    gp_mean: str = "zero"

    def create_propagator(self) -> Propagator:
        raise NotImplementedError

    def _model(self, device="cpu") -> GPDynamicsModel:
        cache = self.__class__.__dict__.get("_model_cache")
        if cache is None or str(cache.device) != str(torch.device(device)):
            cache = make_toy_model(
                self.num_data,
                self.input_dim,
                self.output_dim,
                device=device,
                seed=1,
                mean=self.gp_mean,
            )
            type(self)._model_cache = cache  # type: ignore[attr-defined]
        return cache

    def _input(self, device="cpu") -> Gaussian:
        D = self.input_dim
        m = 0.3 * torch.linspace(-1, 1, D, dtype=torch.float64, device=device)
        return Gaussian(m, correlated_covariance(D, 0.85, 0.4, device=device))

    def test_prediction_shapes_and_types(self) -> None:
        model, x = self._model(), self._input()
        pred = self.create_propagator().predict(model, x)
        E, D = self.output_dim, self.input_dim
        assert isinstance(pred, Prediction)
        assert pred.mean.shape == (E,)
        assert pred.cov.shape == (E, E)
        assert pred.cross_cov.shape == (D, E)
        for t in (pred.mean, pred.cov, pred.cross_cov):
            assert t.dtype == x.dtype and t.device == x.device
        assert torch.allclose(pred.cov, pred.cov.mT)
        assert torch.linalg.eigvalsh(pred.cov).min() > -1e-9

    def test_matches_monte_carlo(self) -> None:
        model, x = self._model(), self._input()
        pred = self.create_propagator().predict(model, x)
        ref = monte_carlo_moments(model, x, self.num_mc)
        if self.matches_moments:
            assert_moments_close(pred, ref, extra_se=self.extra_se)

    def test_differentiable(self) -> None:
        model, x = self._model(), self._input()
        m = x.mean.clone().requires_grad_(True)
        S = x.cov.clone().requires_grad_(True)
        pred = self.create_propagator().predict(model, Gaussian(m, S))
        loss = pred.mean.sum() + pred.cov.sum() + pred.cross_cov.sum()
        gm, gS = torch.autograd.grad(loss, (m, S))
        assert torch.isfinite(gm).all() and torch.isfinite(gS).all()

    def test_rejects_wrong_dimension(self) -> None:
        import pytest

        model = self._model()
        D = self.input_dim + 1
        bad = Gaussian(torch.zeros(D, dtype=torch.float64), torch.eye(D, dtype=torch.float64))
        with pytest.raises(ValueError, match="dimensional"):
            self.create_propagator().predict(model, bad)

    def test_rejects_wrong_dtype(self) -> None:
        import pytest

        model = self._model()
        D = self.input_dim
        bad = Gaussian(torch.zeros(D, dtype=torch.float32), torch.eye(D, dtype=torch.float32))
        with pytest.raises(TypeError, match="dtype"):
            self.create_propagator().predict(model, bad)

    def test_batch_equals_one_at_a_time(self) -> None:
        if not self.supports_batch:
            return
        model, x = self._model(), self._input()
        D = self.input_dim
        shift = 0.2 * torch.linspace(-1, 1, 6, dtype=x.dtype).reshape(2, 3, 1)
        scale = torch.linspace(0.5, 1.5, 6, dtype=x.dtype).reshape(2, 3, 1, 1)
        batch = Gaussian(x.mean + shift, scale * x.cov.expand(2, 3, D, D))
        prop = self.create_propagator()
        pred = prop.predict(model, batch)
        E = self.output_dim
        assert pred.mean.shape == (2, 3, E) and pred.cov.shape == (2, 3, E, E)
        assert pred.cross_cov.shape == (2, 3, D, E)
        for i in range(2):
            for j in range(3):
                one = prop.predict(model, Gaussian(batch.mean[i, j], batch.cov[i, j]))
                for a, b in zip(
                    (pred.mean, pred.cov, pred.cross_cov),
                    (one.mean, one.cov, one.cross_cov),
                    strict=True,
                ):
                    torch.testing.assert_close(a[i, j], b, rtol=1e-10, atol=1e-12)


def force_new_start(
    learner: PILCO, rng: np.random.Generator, policy_params: Sequence[Tensor]
) -> None:
    """Make ``learner``'s next :meth:`~torchpilco.PILCO.step` a new start with given draws.

    The new start (``fresh_policy_data="new"``) is made whatever the trials so far;
    its loop generator is a copy of ``rng`` from just before its random rollouts,
    and its fresh policy is ``policy_params`` (in ``policy.parameters()`` order)
    instead of a random draw. Each of the three overrides acts once. Given a first
    start's generator (before its random rollouts) and initial policy, the new start
    must repeat that first start to the last bit: nothing from before it may reach it.

    Args:
        learner: a :class:`~torchpilco.PILCO` with ``config.fresh_policy_data="new"``.
        rng: the generator state to start from (copied; left as it is).
        policy_params: the policy's parameters, in ``policy.parameters()`` order.

    Raises:
        ValueError: ``fresh_policy_data`` is not ``"new"``.
    """
    if learner.config.fresh_policy_data != "new":
        raise ValueError(
            "force_new_start needs config.fresh_policy_data='new', got "
            f"{learner.config.fresh_policy_data!r}"
        )
    values = [v.detach().clone() for v in policy_params]
    new_start = learner._new_start

    # instance attributes over the class's methods, each deleted at its one use
    def due() -> bool:
        del learner._fresh_policy_due
        return True

    def with_rng() -> None:
        del learner._new_start
        learner.rng = copy.deepcopy(rng)
        new_start()

    def with_policy() -> None:
        del learner._draw_fresh_policy
        with torch.no_grad():
            for p, v in zip(learner.policy.parameters(), values, strict=True):
                p.copy_(v)

    learner._fresh_policy_due = due  # type: ignore[method-assign]
    learner._new_start = with_rng  # type: ignore[method-assign]
    learner._draw_fresh_policy = with_policy  # type: ignore[method-assign]
