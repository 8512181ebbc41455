"""Sure Independence Screening: correlations, selection, edge cases, and the GP it feeds."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from torchpilco.distributions import Gaussian
from torchpilco.features.sis import (
    SISResult,
    input_target_correlation,
    sis_features,
    sure_independence_screening,
)
from torchpilco.models.gp_dynamics import GPDynamicsModel
from torchpilco.propagation import MomentMatching
from torchpilco.testing import assert_moments_close, correlated_covariance, monte_carlo_moments


def _brute_force(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """`D~ x E` correlations from numpy's corrcoef, one pair at a time."""
    out = np.zeros((X.shape[1], Y.shape[1]))
    for j in range(X.shape[1]):
        for e in range(Y.shape[1]):
            out[j, e] = np.corrcoef(X[:, j], Y[:, e])[0, 1]
    return out


def _mixed_data(n=60, D=6, F=2, E=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, D + F, generator=g) * torch.linspace(0.1, 3.0, D + F)
    W = torch.randn(D + F, E, generator=g)
    Y = X @ W + 0.5 * torch.randn(n, E, generator=g)
    return X, Y


def test_correlation_matches_numpy_brute_force():
    X, Y = _mixed_data()
    rho, cx, cy = input_target_correlation(X, Y)
    want = _brute_force(X.numpy(), Y.numpy())
    assert rho.shape == (8, 4) and rho.dtype == torch.float64
    np.testing.assert_allclose(rho.numpy(), want, atol=1e-12)
    assert not cx.any() and not cy.any()


@pytest.mark.parametrize("d", [0, 1, 3, 6])
def test_selection_matches_brute_force(d):
    X, Y = _mixed_data()
    res = sure_independence_screening(X, Y, d, num_controls=2)
    rho = _brute_force(X.numpy(), Y.numpy())
    assert res.indices.shape == (4, d + 2)
    assert res.scores.shape == (4, d)
    assert res.correlation.shape == (8, 4)
    for e in range(4):
        want = np.argsort(-np.abs(rho[:6, e]), kind="stable")[:d]
        assert res.indices[e, :d].tolist() == want.tolist()
        assert res.indices[e, d:].tolist() == [6, 7]
        np.testing.assert_allclose(res.scores[e].numpy(), np.abs(rho[want, e]), atol=1e-12)
    # scores are non-increasing along each row
    assert (res.scores[:, :-1] >= res.scores[:, 1:]).all()
    assert res.ranking.shape == (4, 6)
    assert torch.equal(res.ranking[:, :d], res.indices[:, :d])


def test_controls_always_kept_even_when_uncorrelated():
    g = torch.Generator().manual_seed(1)
    n = 200
    X = torch.randn(n, 5, generator=g)
    Y = torch.stack([X[:, 1] + X[:, 3], X[:, 3] - 2 * X[:, 4]], -1)
    # control columns 0 and 2 are pure noise with respect to the targets
    res = sure_independence_screening(X, Y, 1, control_dims=[2, 0])
    assert res.control_dims.tolist() == [0, 2]
    assert res.state_dims.tolist() == [1, 3, 4]
    for row in res.indices.tolist():
        assert row[-2:] == [0, 2]
        assert not set(row[:1]) & {0, 2}
    assert res.indices[0, 0].item() in (1, 3)
    assert res.indices[1, 0].item() == 4
    # controls never enter the ranking, whatever their correlation
    res_all = sure_independence_screening(X, Y, 3, control_dims=torch.tensor([0, 2]))
    assert sorted(res_all.ranking[0].tolist()) == [1, 3, 4]


def test_picks_the_true_inputs_on_a_synthetic_problem():
    g = torch.Generator().manual_seed(2)
    n, D, F = 400, 30, 2
    X = torch.randn(n, D + F, generator=g)
    truth = [[3, 17], [5, 11], [29, 0]]
    Y = torch.stack([2.0 * X[:, a] - 1.5 * X[:, b] for a, b in truth], -1)
    Y = Y + 0.3 * X[:, D : D + 1] + 0.05 * torch.randn(n, 3, generator=g)
    res = sure_independence_screening(X, Y, 2, num_controls=F)
    for e, (a, b) in enumerate(truth):
        assert set(res.indices[e, :2].tolist()) == {a, b}
        assert res.indices[e, 2:].tolist() == [D, D + 1]
    # the helpers agree with each other and with the model's mask
    feats = sis_features(res)
    assert feats == res.features() and all(len(f) == 4 for f in feats)
    assert res.union() == sorted({3, 17, 5, 11, 29, 0, D, D + 1})
    assert res.selected_state_union() == sorted({3, 17, 5, 11, 29, 0})
    model = GPDynamicsModel(X[:50], Y[:50], features=feats)
    assert torch.equal(model.feature_mask, res.mask())


def test_thousands_of_dimensions_are_fast():
    g = torch.Generator().manual_seed(3)
    n, D, E = 120, 4000, 1500
    X = torch.randn(n, D + 2, generator=g)
    Y = torch.randn(n, E, generator=g)
    Y[:, 7] += 5 * X[:, 1234]
    t0 = time.perf_counter()
    res = sure_independence_screening(X, Y, 10, num_controls=2)
    elapsed = time.perf_counter() - t0
    assert res.indices.shape == (E, 12)
    assert res.correlation.shape == (D + 2, E)
    assert res.indices[7, 0].item() == 1234
    # spot-check a few columns against numpy
    for j, e in ((0, 0), (1234, 7), (D - 1, E - 1)):
        want = np.corrcoef(X[:, j].numpy(), Y[:, e].numpy())[0, 1]
        assert abs(res.correlation[j, e].item() - want) < 1e-12
    assert elapsed < 15.0, f"SIS on {D} x {E} took {elapsed:.1f} s"


def test_constant_columns_give_zero_correlation_and_a_note():
    X, Y = _mixed_data(E=3)
    X[:, 2] = 3.7  # a constant state input
    X[:, 4] = 0.0  # an all-zero state input
    Y[:, 1] = -1.25  # a constant target
    res = sure_independence_screening(X, Y, 6, num_controls=2)
    assert torch.isfinite(res.correlation).all()
    assert (res.correlation[2] == 0).all() and (res.correlation[4] == 0).all()
    assert (res.correlation[:, 1] == 0).all()
    assert res.constant_inputs == (2, 4)
    assert res.constant_targets == (1,)
    text = " ".join(res.notes)
    assert "inputs [2, 4] are constant" in text and "targets [1] are constant" in text
    # constant inputs are ranked last for the other targets
    for e in (0, 2):
        assert set(res.ranking[e, -2:].tolist()) == {2, 4}
    # a nearly constant column (rounding-level spread) counts as constant
    X[:, 3] = 1e6 + 1e-12 * torch.randn(X.shape[0])
    assert 3 in sure_independence_screening(X, Y, 1, num_controls=2).constant_inputs


def test_accepts_numpy_and_float32():
    X, Y = _mixed_data()
    res_np = sure_independence_screening(X.numpy(), Y.numpy(), 2, num_controls=2)
    res_32 = sure_independence_screening(X.float(), Y.float(), 2, num_controls=2)
    res = sure_independence_screening(X, Y, 2, num_controls=2)
    assert isinstance(res_np, SISResult)
    assert torch.equal(res_np.indices, res.indices)
    assert res_32.correlation.dtype == torch.float64
    assert torch.allclose(res_32.correlation, res.correlation, atol=1e-6)
    assert not res.notes


@pytest.mark.parametrize(
    ("args", "kwargs", "error", "match"),
    [
        ((torch.randn(10), torch.randn(10, 2), 1), {}, ValueError, "2-D"),
        ((torch.randn(10, 3), torch.randn(9, 2), 1), {}, ValueError, "rows"),
        ((torch.ones(10, 3, dtype=torch.long), torch.randn(10, 2), 1), {}, TypeError, "floating"),
        (([[1.0, 2.0]], torch.randn(1, 2), 1), {}, TypeError, "numpy"),
        ((torch.randn(1, 3), torch.randn(1, 2), 1), {}, ValueError, "two samples"),
        ((torch.randn(10, 3), torch.randn(10, 2), 4), {}, ValueError, "d must lie"),
        ((torch.randn(10, 3), torch.randn(10, 2), -1), {}, ValueError, "d must lie"),
        ((torch.randn(10, 3), torch.randn(10, 2), 2), {"num_controls": 2}, ValueError, "d must"),
        ((torch.randn(10, 3), torch.randn(10, 2), 0), {}, ValueError, "no input"),
        ((torch.randn(10, 3), torch.randn(10, 2), 1.5), {}, TypeError, "d must be an int"),
        ((torch.randn(10, 3), torch.randn(10, 2), True), {}, TypeError, "d must be an int"),
        (
            (torch.randn(10, 3), torch.randn(10, 2), 1),
            {"num_controls": 1, "control_dims": [2]},
            ValueError,
            "not both",
        ),
        ((torch.randn(10, 3), torch.randn(10, 2), 1), {"control_dims": [3]}, ValueError, "lie"),
        ((torch.randn(10, 3), torch.randn(10, 2), 1), {"control_dims": [1, 1]}, ValueError, "rep"),
        ((torch.randn(10, 3), torch.randn(10, 2), 1), {"control_dims": [0.5]}, TypeError, "int"),
        ((torch.randn(10, 3), torch.randn(10, 2), 1), {"num_controls": 4}, ValueError, "lie"),
    ],
)
def test_bad_input_raises(args, kwargs, error, match):
    with pytest.raises(error, match=match):
        sure_independence_screening(*args, **kwargs)


def test_nan_and_inf_are_named():
    X, Y = _mixed_data()
    X[3, 1] = float("nan")
    with pytest.raises(ValueError, match=r"inputs contains NaN or inf at \(row, column\) \(3, 1\)"):
        sure_independence_screening(X, Y, 1, num_controls=2)
    X, Y = _mixed_data()
    Y[0, 2] = float("inf")
    with pytest.raises(ValueError, match="targets contains NaN or inf"):
        sure_independence_screening(X, Y, 1, num_controls=2)
    with pytest.raises(TypeError, match="SISResult"):
        sis_features([[0, 1]])  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def sis_model():
    """A GP whose three targets each see 2 of 4 states plus the 2 controls.

    Hyper-parameters are set by hand (no fit: the test is about the plumbing, and a
    fit would only slow it down): unit length-scales, signal variance var(y).
    """
    g = torch.Generator().manual_seed(4)
    n, D, F = 60, 4, 2
    X = torch.randn(n, D + F, generator=g, dtype=torch.float64)
    Y = torch.stack(
        [
            torch.sin(1.5 * X[:, 0]) + 0.5 * X[:, 4],
            X[:, 1] * torch.cos(X[:, 2]) - 0.3 * X[:, 5],
            torch.sin(X[:, 3]) + 0.4 * X[:, 1],
        ],
        -1,
    )
    Y = Y + 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    res = sure_independence_screening(X, Y, 2, num_controls=F)
    model = GPDynamicsModel(X, Y, features=res.features())
    with torch.no_grad():
        model.gp.covar_module.base_kernel.lengthscale = torch.full((3, 1, D + F), 1.2)
        model.gp.covar_module.outputscale = Y.var(0)
        model.gp.likelihood.noise = torch.full((3, 1), 0.05**2)
    return model, res


def test_sis_model_plugs_into_moment_matching_and_matches_monte_carlo(sis_model):
    model, res = sis_model
    # the unseen inputs have zero inverse length-scales in the model's cache
    iL = model.cache.inv_lengthscale_sq
    assert torch.equal(iL > 0, res.mask())
    D = model.input_dim
    m = 0.2 * torch.linspace(-1, 1, D)
    x = Gaussian(m, correlated_covariance(D, 0.7, 0.4))
    pred = MomentMatching().predict(model, x)
    assert pred.mean.shape == (3,) and pred.cov.shape == (3, 3) and pred.cross_cov.shape == (D, 3)
    ref = monte_carlo_moments(model, x, num_samples=200_000, chunk=100_000)
    assert_moments_close(pred, ref)


def test_sis_model_gradients_through_moment_matching(sis_model):
    model, _ = sis_model
    D = model.input_dim
    m = torch.zeros(D, requires_grad=True)
    S = (0.1 * torch.eye(D)).requires_grad_(True)
    pred = MomentMatching().predict(model, Gaussian(m, S))
    (pred.mean.sum() + pred.cov.trace() + pred.cross_cov.sum()).backward()
    assert torch.isfinite(m.grad).all() and torch.isfinite(S.grad).all()
    assert m.grad.abs().sum() > 0


def test_sis_model_with_broad_input_matches_monte_carlo():
    """A broad input on a feature one target sees and the other does not (S / l^2 = 400).

    A regression test: pair terms factored as ``ea_i eb_j exp(M'_ij)`` overflowed here
    although ``Q_ij`` is bounded (fixed in the core by computing the whole exponent at once).
    """
    g = torch.Generator().manual_seed(5)
    n = 30
    X = torch.cat([6 * torch.rand(n, 1, generator=g) - 3, torch.randn(n, 1, generator=g)], -1)
    Y = torch.stack([torch.sin(3 * X[:, 0]), torch.cos(X[:, 1])], -1)
    model = GPDynamicsModel(X, Y, features=[[0], [1]])
    with torch.no_grad():
        model.gp.covar_module.base_kernel.lengthscale = torch.tensor([[[0.05, 1.0]], [[1.0, 1.0]]])
        model.gp.covar_module.outputscale = torch.tensor([1.0, 1.0])
        model.gp.likelihood.noise = torch.full((2, 1), 1e-2)
    x = Gaussian(torch.zeros(2), torch.eye(2))  # S / l^2 = 400 on input 0
    pred = MomentMatching().predict(model, x)
    ref = monte_carlo_moments(model, x, num_samples=200_000, chunk=100_000)
    assert_moments_close(pred, ref)
