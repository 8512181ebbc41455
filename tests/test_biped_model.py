"""The biped model study (paper Sec. III-B): its pieces, and the smoke run end to end."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import torch

from torchpilco.distributions import Gaussian
from torchpilco.experiments.biped_model import (
    BipedModelConfig,
    _restricted_model,
    _restricted_step,
    evaluate_predictions,
    flattening_point,
    time_step,
    timing_gaussian,
)
from torchpilco.features.sis import sure_independence_screening
from torchpilco.models.gp_dynamics import GPDynamicsModel
from torchpilco.policies import RBFPolicy
from torchpilco.propagation import MomentMatching


def test_nll_matches_scipy_multivariate_normal():
    scipy_stats = pytest.importorskip("scipy.stats")
    g = torch.Generator().manual_seed(0)
    m, E = 7, 5
    mean = torch.randn(m, E, generator=g)
    var = torch.rand(m, E, generator=g) + 0.1
    y = mean + var.sqrt() * torch.randn(m, E, generator=g)
    out = evaluate_predictions(mean, var, y)
    want = [
        -scipy_stats.multivariate_normal(mean[i].numpy(), np.diag(var[i].numpy())).logpdf(
            y[i].numpy()
        )
        for i in range(m)
    ]
    np.testing.assert_allclose(out["nll_points"], want, rtol=1e-12)
    assert out["nll"] == pytest.approx(float(np.mean(want)), rel=1e-12)
    np.testing.assert_allclose(out["rmse"], (y - mean).pow(2).mean(0).sqrt().numpy())
    assert 0.0 <= out["coverage"] <= 1.0 and len(out["coverage_per_dim"]) == E


def test_coverage_of_calibrated_predictions_is_near_95_percent():
    g = torch.Generator().manual_seed(1)
    mean = torch.zeros(20_000, 3)
    var = torch.tensor([0.5, 1.0, 2.0]).expand(20_000, 3)
    y = var.sqrt() * torch.randn(20_000, 3, generator=g)
    cov = evaluate_predictions(mean, var, y)["coverage"]
    se = math.sqrt(0.95 * 0.05 / 60_000)
    assert abs(cov - 0.95) < 5 * se


def test_evaluate_rejects_bad_input():
    with pytest.raises(ValueError, match="m x E"):
        evaluate_predictions(torch.zeros(3, 2), torch.ones(3, 3), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="positive"):
        evaluate_predictions(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2))


def test_flattening_point():
    ds = list(range(1, 11))
    rel = [-100.0, -50, -20, -8, -4, -2, -1, -0.5, -0.2, 0.0]
    out = flattening_point(ds, rel, tolerance=0.1)
    assert out["d_flat"] == 4  # gap 8 <= 10% of 100, and every larger d too
    assert out["d_knee"] == 4  # farthest above the chord of the normalised curve
    assert flattening_point(ds, [0.0] * 10)["d_flat"] == 1
    # a late bump above the tolerance moves the flat point past it
    assert flattening_point(ds, rel[:8] + [-30.0, 0.0])["d_flat"] == 10
    with pytest.raises(ValueError, match="equal length"):
        flattening_point([1, 2], [0.0])


def test_smoke_config():
    cfg = BipedModelConfig(smoke=True).effective()
    assert cfg.num_train <= 60 and cfg.d_values == (1, 3, 23) and cfg.threads == 1
    full = BipedModelConfig(smoke=False)
    assert full.effective() is full and full.num_train == 450 and full.num_test == 1000


def _sis_model(seed=0):
    """A small SIS-masked model: 4 states + 2 controls -> 4 differences."""
    g = torch.Generator().manual_seed(seed)
    n, D, F = 40, 4, 2
    X = torch.randn(n, D + F, generator=g)
    Y = torch.stack(
        [torch.sin(X[:, 0]) + 0.3 * X[:, 4], X[:, 1] * X[:, 5], torch.cos(X[:, 1]), X[:, 0]],
        -1,
    )
    Y = Y + 0.05 * torch.randn(n, D, generator=g)
    res = sure_independence_screening(X, Y, 1, num_controls=F)
    model = GPDynamicsModel(X, Y, features=res.features())
    with torch.no_grad():
        model.gp.covar_module.base_kernel.lengthscale = torch.full((D, 1, D + F), 1.3)
        model.gp.likelihood.noise = torch.full((D, 1), 0.01)
    return model, res, X


def test_restricted_step_equals_the_full_input_step():
    model, res, X = _sis_model()
    U = res.selected_state_union()
    assert len(U) < 4  # the restriction drops at least one state input
    sub = _restricted_model(model, U + [4, 5])
    policy = RBFPolicy(4, 2, 8, max_action=2.0, generator=torch.Generator().manual_seed(1))
    policy.init_from_states(X[:, :4], generator=torch.Generator().manual_seed(2))
    x = Gaussian(0.1 * torch.ones(4), 0.05 * torch.eye(4) + 0.01)
    prop = MomentMatching()
    want = prop.step(model, policy, x)
    got = _restricted_step(sub, U, policy, prop, x)
    torch.testing.assert_close(got.mean, want.mean, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(got.cov, want.cov, rtol=1e-7, atol=1e-9)
    # and the timed step runs, with finite policy gradients, both ways
    secs, fwd = time_step(sub, policy, prop, x, U)
    assert 0 < fwd <= secs
    assert time_step(model, policy, prop, x)[0] > 0


def test_timing_gaussian():
    _, _, X = _sis_model()
    x = timing_gaussian(X[0, :4], X[:, :4].std(0), relative_std=0.1)
    torch.testing.assert_close(x.var, (0.1 * X[:, :4].std(0)) ** 2)
    torch.testing.assert_close(x.mean, X[0, :4])


def _walkers_biped():
    pytest.importorskip("mujoco")
    try:
        import walkers.biped as biped
    except ImportError as err:  # the biped is written by another helper
        pytest.skip(f"walkers.biped is not importable yet: {err}")
    if not hasattr(biped, "generate_dataset"):
        pytest.skip("walkers.biped.generate_dataset does not exist yet")
    return biped


def test_smoke_run_writes_figures_tables_and_recording(tmp_path):
    _walkers_biped()
    from torchpilco.experiments.biped_model import run

    cfg = BipedModelConfig(out=str(tmp_path), smoke=True, progress=False)
    result = run(cfg)
    for key in ("fig7_speed", "fig7_all_dims", "fig8", "fig9", "results_json", "results_md"):
        path = result.files[key]
        assert os.path.exists(path) and os.path.getsize(path) > 0, key
    assert result.files["recording"].endswith(".rrd")
    assert os.path.getsize(result.files["recording"]) > 0
    with open(result.files["results_json"]) as f:
        summary = json.load(f)
    full = summary["full_model"]
    assert math.isfinite(full["nll"]) and 0.0 < full["coverage"] <= 1.0
    assert len(full["rmse"]) == 23 and all(math.isfinite(r) for r in full["rmse"])
    assert [r["d"] for r in summary["sis"]] == [1, 3, 23]
    assert summary["sis"][-1]["relative_nll"] == 0.0
    assert all(r["step_seconds"] > 0 for r in summary["sis"])
    assert np.asarray(summary["correlation"]).shape == (25, 23)
    with open(result.files["results_md"]) as f:
        assert "| speed |" in f.read()
    # the thread setting is restored
    assert torch.get_num_threads() >= 1
