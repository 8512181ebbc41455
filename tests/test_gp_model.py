"""GP dynamics model: fitting, posterior, caches, and clear errors on bad input."""

from __future__ import annotations

import gpytorch
import pytest
import torch

import torchpilco as tp
from torchpilco.testing import make_toy_model


def _data(n=30, D=4, E=2, noise=0.05, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, D, generator=g)
    Y = torch.stack([torch.sin(X[:, 0]) * X[:, 1], torch.cos(X[:, 2]) + 0.3 * X[:, 3]], -1)[:, :E]
    return X, Y + noise * torch.randn(n, E, generator=g)


def test_fit_improves_evidence_and_recovers_noise():
    X, Y = _data(n=60, noise=0.1)
    model = tp.GPDynamicsModel(X, Y)
    history = model.fit()
    assert history[-1] < history[0]
    # the noise std is recovered to within a factor ~2
    assert ((model.noise_var.sqrt() / 0.1).log().abs() < 0.7).all()
    # length-scale of the irrelevant... all dims are relevant for target 0 except 2, 3
    assert model.lengthscale[0, 2] > model.lengthscale[0, 0]


def test_posterior_matches_gpytorch_prediction():
    X, Y = _data()
    model = tp.GPDynamicsModel(X, Y)
    model.fit(max_iter=40)
    Xs = torch.randn(7, 4)
    mean, var = model.posterior(Xs)
    model.gp.eval()
    with (
        torch.no_grad(),
        gpytorch.settings.fast_pred_var(False),
        gpytorch.settings.max_cholesky_size(10_000),
    ):
        out = model.gp(Xs.unsqueeze(0).expand(2, -1, -1))
    torch.testing.assert_close(mean, out.mean.mT, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(var, out.variance.mT, rtol=1e-5, atol=1e-8)
    assert mean.shape == (7, 2) and var.shape == (7, 2)


def test_cache_follows_hyperparameter_changes():
    X, Y = _data()
    model = tp.GPDynamicsModel(X, Y)
    before = model.cache.beta.clone()
    with torch.no_grad():
        model.gp.likelihood.noise = model.gp.likelihood.noise * 4
    after = model.cache.beta
    assert not torch.allclose(before, after)
    X2, Y2 = _data(n=35, seed=1)
    model.set_train_data(X2, Y2)
    assert model.cache.beta.shape == (2, 35)


def test_pilco_initialisation():
    X, Y = _data()
    model = tp.GPDynamicsModel(X, Y)
    torch.testing.assert_close(model.lengthscale, X.std(0).expand(2, -1))
    torch.testing.assert_close(model.signal_var, Y.std(0) ** 2)
    torch.testing.assert_close(model.noise_var, (Y.std(0) / 10) ** 2)


def test_model_prints_hyperparameters():
    model = make_toy_model(n=20, input_dim=3, output_dim=2, fit=False)
    text = str(model)
    assert "signal var" in text and "lengthscales" in text
    assert isinstance(model.gp, gpytorch.models.ExactGP)
    assert model.gp.covar_module.batch_shape == torch.Size([2])
    assert "linear mean" not in text
    linear = make_toy_model(n=20, input_dim=3, output_dim=2, fit=False, mean="linear")
    assert str(linear).count("linear mean: weights [") == 2


def test_nearly_noise_free_data_fit_without_cholesky_crash():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(80, 2, generator=g) * 4
    Y = torch.stack([torch.sin(X[:, 0]) + X[:, 1] ** 2], -1)  # no noise at all
    model = tp.GPDynamicsModel(X, Y)
    model.fit()
    mean, var = model.posterior(X[:5])
    torch.testing.assert_close(mean, Y[:5], atol=2e-2, rtol=0)  # targets span ~16
    assert (model.noise_var > 0).all()
    # signal-to-noise ratio held by the soft penalty
    snr = (model.signal_var / model.noise_var).sqrt()
    assert (snr < 5_000).all()


def test_fit_survives_a_numerical_failure(monkeypatch):
    X, Y = _data(n=60, noise=0.1)
    model = tp.GPDynamicsModel(X, Y)
    penalty = model._penalty
    calls = {"n": 0}

    def flaky(cfg):
        calls["n"] += 1
        if calls["n"] == 3:  # inside the first L-BFGS step's line search
            raise torch.linalg.LinAlgError("injected failure")
        return penalty(cfg)

    monkeypatch.setattr(model, "_penalty", flaky)
    history = model.fit(max_iter=100)
    assert history[0] != history[0]  # the failed step is recorded as NaN...
    good = [h for h in history if h == h]
    assert len(good) >= 2 and good[-1] < good[0]  # ...and the fit went on
    assert ((model.noise_var.sqrt() / 0.1).log().abs() < 0.7).all()


def test_fit_gives_up_after_repeated_failures(monkeypatch):
    X, Y = _data(n=30)
    model = tp.GPDynamicsModel(X, Y)
    before = model.lengthscale.detach().clone()

    def broken(cfg):
        raise ValueError("injected failure")

    monkeypatch.setattr(model, "_penalty", broken)
    with pytest.warns(RuntimeWarning, match="3 numerical failures"):
        history = model.fit(retries=2)
    assert len(history) == 3 and all(h != h for h in history)
    torch.testing.assert_close(model.lengthscale, before)  # the last good values


def test_duplicate_inputs_are_fine():
    X, Y = _data(n=20)
    X = torch.cat([X, X])
    Y = torch.cat([Y, Y])
    model = tp.GPDynamicsModel(X, Y)
    model.fit(max_iter=20)
    assert torch.isfinite(model.cache.beta).all()


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda X, Y: (X[:, :, None], Y), ValueError, "2-D"),
        (lambda X, Y: (X, Y[:-1]), ValueError, "rows"),
        (lambda X, Y: (X.float(), Y), TypeError, "dtype"),
        (lambda X, Y: (X.long(), Y), TypeError, "floating point"),
        (
            lambda X, Y: (
                X.index_put((torch.tensor([3]), torch.tensor([1])), torch.tensor(float("nan"))),
                Y,
            ),
            ValueError,
            "NaN",
        ),
        (
            lambda X, Y: (
                X,
                Y.index_put((torch.tensor([2]), torch.tensor([0])), torch.tensor(float("inf"))),
            ),
            ValueError,
            "NaN or inf",
        ),
        (lambda X, Y: (X[:1], Y[:1]), ValueError, "at least two"),
        (lambda X, Y: (X.numpy(), Y), TypeError, "torch.Tensor"),
    ],
    ids=[
        "shape",
        "rows",
        "dtype-mismatch",
        "integer",
        "nan-input",
        "inf-target",
        "one-point",
        "numpy",
    ],
)
def test_bad_training_data_errors(make, error, match):
    X, Y = _data()
    with pytest.raises(error, match=match):
        tp.GPDynamicsModel(*make(X, Y))


def test_bad_features_errors():
    X, Y = _data()
    with pytest.raises(ValueError, match="one index set per target"):
        tp.GPDynamicsModel(X, Y, features=[[0, 1]])
    with pytest.raises(ValueError, match="must lie in"):
        tp.GPDynamicsModel(X, Y, features=[[0, 7], [1]])


def test_posterior_bad_input_errors():
    model = make_toy_model(n=10, input_dim=3, output_dim=2, fit=False)
    with pytest.raises(ValueError, match="must be `m x 3`"):
        model.posterior(torch.zeros(4, 2))
    with pytest.raises(TypeError, match="dtype"):
        model.posterior(torch.zeros(4, 3, dtype=torch.float32))


@pytest.mark.parametrize(
    ("mean", "cov", "error", "match"),
    [
        (torch.zeros(3), torch.eye(2), ValueError, "cov must be"),
        (torch.zeros(2), torch.tensor([[1.0, 0.5], [0.0, 1.0]]), ValueError, "not symmetric"),
        (
            torch.zeros(2),
            torch.tensor([[1.0, 2.0], [2.0, 1.0]]),
            ValueError,
            "not positive semi-definite",
        ),
        (
            torch.zeros(2),
            torch.tensor([[1.0, float("nan")], [float("nan"), 1.0]]),
            ValueError,
            "NaN",
        ),
        (torch.tensor([0.0, float("nan")]), torch.eye(2), ValueError, "mean contains NaN"),
        (torch.zeros(2), torch.eye(2, dtype=torch.float32), TypeError, "dtypes differ"),
        (torch.tensor(0.0), torch.eye(1), ValueError, "scalar"),
    ],
    ids=["shape", "asymmetric", "indefinite", "nan-cov", "nan-mean", "dtype", "scalar"],
)
def test_gaussian_validation(mean, cov, error, match):
    with pytest.raises(error, match=match):
        tp.Gaussian(mean, cov)


def test_gaussian_helpers():
    cov = torch.tensor([[2.0, 0.5, 0.1], [0.5, 1.0, 0.2], [0.1, 0.2, 0.5]])
    x = tp.Gaussian(torch.tensor([1.0, 2.0, 3.0]), cov)
    sub = x.marginal([0, 2])
    torch.testing.assert_close(sub.cov, cov[[0, 2]][:, [0, 2]])
    s = x.sample(200_000, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(s.mean(0), x.mean, atol=0.02, rtol=0)
    torch.testing.assert_close(torch.cov(s.T), cov, atol=0.02, rtol=0)
    # singular covariance samples fine
    sing = tp.Gaussian(torch.zeros(2), torch.tensor([[1.0, 1.0], [1.0, 1.0]]))
    ss = sing.sample(10)
    torch.testing.assert_close(ss[:, 0], ss[:, 1])


def test_model_follows_device(device):
    X, Y = _data()
    model = tp.GPDynamicsModel(X.to(device), Y.to(device))
    model.fit(max_iter=20)
    x = tp.Gaussian(torch.zeros(4, device=device), 0.1 * torch.eye(4, device=device))
    for prop in (tp.MomentMatching(), tp.Linearization(), tp.ParticleSampling(100)):
        pred = prop.predict(model, x)
        assert pred.mean.device.type == torch.device(device).type


def test_quad_form_gradcheck_and_posterior_gradient():
    """The explained-variance Function against gradcheck, and posterior's variance
    gradient against plain autograd of the same formula."""
    from torchpilco.models.gp_dynamics import QuadForm

    g = torch.Generator().manual_seed(0)
    A = torch.randn(2, 6, 6, generator=g)
    iK = A @ A.mT + torch.eye(6)
    k = torch.randn(2, 4, 6, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda k: QuadForm.apply(k, iK), (k,))
    X, Y = _data()
    model = tp.GPDynamicsModel(X, Y)
    model.fit(max_iter=20)
    Xs = torch.randn(5, 4, generator=g, requires_grad=True)
    _, var = model.posterior(Xs)
    (gv,) = torch.autograd.grad(var.sum(), Xs)
    c = model.cache
    from torchpilco.models.gp_dynamics import _sq_dist

    kp = c.signal_var[:, None, None] * torch.exp(-0.5 * _sq_dist(Xs, c.X, c.inv_lengthscale_sq))
    plain = (c.signal_var[:, None] - ((kp @ c.iK) * kp).sum(-1)).clamp_min(0)
    (gp,) = torch.autograd.grad(plain.sum(), Xs)
    torch.testing.assert_close(gv, gp, rtol=1e-9, atol=1e-12)


def test_no_subnormal_numbers_in_the_kernel_or_the_inverse():
    """Values below 1e-150 of the test kernel and of ``(K + sigma^2 I)^-1`` are 0, not
    subnormal (they slow every product they enter); the posterior far from the data and
    near it is the unflushed one's."""
    X = torch.linspace(-60.0, 60.0, 81)[:, None]  # neighbours 1.5 apart, ends 120 apart
    Y = torch.sin(X)
    model = tp.GPDynamicsModel(X, Y)
    with torch.no_grad():
        model.gp.covar_module.base_kernel.lengthscale = torch.full((1, 1, 1), 0.5)
        model.gp.likelihood.noise = torch.full((1, 1), 1e-4)
    c = model.cache
    Xs = torch.linspace(-90.0, 90.0, 601)[:, None]
    k = model._gp_kernel(Xs, c)

    def tiny(t):
        return bool(((t != 0) & (t.abs() < 1e-150)).any())

    assert not tiny(c.iK) and not tiny(k / c.signal_var)
    assert (c.iK == 0).any() and (k == 0).any()  # there was something to flush
    # the plain formulas, without the flush
    d2 = (Xs - X.mT).square() / 0.5**2
    k_ref = c.signal_var * torch.exp(-0.5 * d2)
    Kn = c.signal_var * torch.exp(-0.5 * (X - X.mT).square() / 0.5**2) + 1e-4 * torch.eye(81)
    iK_ref = torch.linalg.inv(Kn)
    mean, var = model.posterior(Xs)
    torch.testing.assert_close(
        mean[:, 0], k_ref @ torch.linalg.solve(Kn, Y[:, 0]), rtol=1e-9, atol=1e-12
    )
    torch.testing.assert_close(
        var[:, 0], c.signal_var - ((k_ref @ iK_ref) * k_ref).sum(-1), rtol=1e-9, atol=1e-12
    )


def test_subnormal_benchmark_runs_and_agrees(benchmark_script):
    """benchmarks/subnormal.py on its stored GP: the flush leaves the posterior as it was
    and no subnormal number in ``k iK`` (the times are printed, not asserted)."""
    mod = benchmark_script("subnormal")
    r = mod.measure(repeats=1)
    assert r["tiny_iK"] > 0.01 and r["subnormal_kiK"] > 0  # the case it is about
    assert r["subnormal_kiK_flushed"] == 0
    assert r["max_diff_mean"] < 1e-14 and r["max_diff_var"] < 1e-14


# -- the linear prior mean ------------------------------------------------------------------
def _linear_data(n=40, seed=0):
    """Targets with a strong linear trend and a small nonlinear residual."""
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, 3, generator=g)
    Y = torch.stack(
        [2.0 * X[:, 0] - X[:, 1] + 0.5 + 0.2 * torch.sin(2 * X[:, 2]), 0.3 * X[:, 2] - 1.0], -1
    )
    return X, Y + 0.01 * torch.randn(n, 2, generator=g)


def test_linear_mean_posterior_matches_gpytorch_prediction():
    X, Y = _linear_data()
    # target 1 sees only input 2: its weights on 0 and 1 stay zero
    model = tp.GPDynamicsModel(X, Y, mean="linear", features=[[0, 1, 2], [2]])
    model.fit(max_iter=40)
    W, b = model.linear_mean
    assert W[1, :2].abs().max() == 0 and W.shape == (2, 3) and b.shape == (2,)
    Xs = torch.randn(7, 3, dtype=torch.float64)
    mean, var = model.posterior(Xs)
    with (
        torch.no_grad(),
        gpytorch.settings.fast_computations(False, False, False),
        gpytorch.settings.max_cholesky_size(10_000),
    ):
        out = model.gp(model._masked(Xs))
    torch.testing.assert_close(mean, out.mean.mT, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(var, out.variance.mT, rtol=1e-5, atol=1e-8)
    assert "mean='linear'" in repr(model)


def test_linear_mean_starts_at_least_squares_and_extrapolates_the_trend():
    X, Y = _linear_data()
    model = tp.GPDynamicsModel(X, Y, mean="linear")
    # 1. before the fit: W, b are each target's least-squares line
    A = torch.cat([X, torch.ones(len(X), 1)], -1)
    coef = torch.linalg.lstsq(A, Y).solution  # (D + 1) x E
    W, b = model.linear_mean
    torch.testing.assert_close(W, coef[:3].mT, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(b, coef[3], rtol=1e-4, atol=1e-5)
    # ... and the kernel's scales start at the residual's spread, not the targets'
    assert (model.signal_var < Y.var(0) / 10).all()
    # 2. far from the data the zero mean predicts no change, the linear one the trend
    model.fit(max_iter=40)
    zero = tp.GPDynamicsModel(X, Y)
    zero.fit(max_iter=40)
    far = torch.tensor([[30.0, -30.0, 0.0]], dtype=torch.float64)
    trend = torch.tensor([[2 * 30.0 + 30.0 + 0.5, -1.0]], dtype=torch.float64)
    lin_mean, _ = model.posterior(far)
    zero_mean, _ = zero.posterior(far)
    assert (lin_mean - trend).abs().max() < 1.0
    assert (zero_mean - trend).abs()[0, 0] > 45
    # 3. re-initialising (refit_from_scratch) starts from least squares again
    model.initialize_hyperparameters()
    torch.testing.assert_close(model.linear_mean[0], coef[:3].mT, rtol=1e-4, atol=1e-5)


def test_unknown_mean_is_refused():
    X, Y = _linear_data()
    with pytest.raises(ValueError, match="mean must be one of"):
        tp.GPDynamicsModel(X, Y, mean="constant")
