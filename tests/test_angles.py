"""Moment-matched sin/cos features and feature maps against Monte Carlo."""

from __future__ import annotations

import pytest
import torch

from torchpilco.distributions import Gaussian, Particles, Prediction
from torchpilco.features import (
    AngleFeatures,
    ChainFeatures,
    LinearFeatures,
    TrigFeatures,
    augment_angles,
    augment_angles_points,
    gaussian_sin,
    sin_cos_moments,
)
from torchpilco.features.augmentation import AngleAugmentation, FeatureAugmentation
from torchpilco.testing import (
    assert_prediction_matches_samples,
    assert_within_se,
    equicorrelated_covariance,
    sample_moments,
)

N_MC = 1_000_000


# -- tests ------------------------------------------------------------------------------
@pytest.fixture
def x4() -> Gaussian:
    return Gaussian(torch.tensor([0.3, -1.2, 2.0, 0.7]), equicorrelated_covariance(4, 0.9))


def test_sin_cos_moments_mc(x4):
    idx = [0, 2, 3]
    M, V, C = sin_cos_moments(x4.mean, x4.cov, idx)
    assert M.shape == (6,) and V.shape == (6, 6) and C.shape == (4, 6)
    s = x4.sample(N_MC)
    a = s[:, idx]
    feats = torch.cat([torch.sin(a), torch.cos(a)], -1)
    assert_prediction_matches_samples(Prediction(M, V, C), s, feats)


def test_gaussian_sin_mc():
    m = torch.tensor([0.4, -2.0, 1.1])
    S = equicorrelated_covariance(3, 0.95, scales=[0.8, 1.5, 0.6])
    M, V, C = gaussian_sin(m, S)
    s = Gaussian(m, S).sample(N_MC)
    assert_prediction_matches_samples(Prediction(M, V, C), s, torch.sin(s))


def test_augment_angles_joint_mc(x4):
    y = augment_angles(x4, [1, 3])
    assert y.dim == 8
    torch.testing.assert_close(y.mean[:4], x4.mean)
    torch.testing.assert_close(y.cov[:4, :4], x4.cov)
    s = x4.sample(N_MC)
    z = augment_angles_points(s, [1, 3])
    mc = sample_moments(s, z)
    assert_within_se(y.mean, mc["mean"], mc["se_mean"], "mean")
    assert_within_se(y.cov, mc["cov"], mc["se_cov"], "cov")
    torch.testing.assert_close(y.cov, y.cov.mT)
    assert torch.linalg.eigvalsh(y.cov).min() > -1e-12


def test_angle_features_replace_mc(x4):
    f = AngleFeatures([0, 2], replace=True)
    assert f.out_dim(4) == 6
    p = f.predict(x4)
    s = x4.sample(N_MC)
    z = f.points(s)
    torch.testing.assert_close(z[:, :2], s[:, [1, 3]])
    assert_prediction_matches_samples(p, s, z)


def test_chain_angle_then_linear_is_exact_mc(x4):
    # hip height l cos(th) and a mixture: affine after the angle features stays exact
    A = torch.tensor([[0.0, 0, 0, 0, 0, 0, 2.0, 0], [1.0, -0.5, 0, 0, 0.3, 0, 0, -0.7]])
    f = ChainFeatures(AngleFeatures([0, 3]), LinearFeatures(A, torch.tensor([0.1, -0.2])))
    assert f.out_dim(4) == 2
    p = f.predict(x4)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, f.points(s))
    # calling on a Gaussian gives the features' Gaussian
    g = f(x4)
    assert isinstance(g, Gaussian) and not isinstance(g, Particles)
    torch.testing.assert_close(g.mean, p.mean)


def test_feature_prediction_chains_cross_cov(x4):
    # a Prediction input (from some z) gives cov[z, f] = cov[z, x] J
    lin = LinearFeatures(torch.tensor([[1.0, 0.5, 0, 0], [0, 1.0, 0, -1.0], [0.2, 0, 1, 0]]))
    px = lin.predict(x4)  # exact: x' = A x with cov[x, x'] known
    f = AngleFeatures([0, 2])
    p = f.predict(px)
    assert p.cross_cov.shape == (4, 7)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, f.points(lin.points(s)))


def test_trig_features_mc(x4):
    # sines, cosines and state-times-trig products (x_3 sin x_3 included), jointly exact
    f = TrigFeatures([0, 2], products=[(2, 0), (1, 3), (3, 3)])
    assert f.out_dim(4) == 4 + 4 + 6
    p = f.predict(x4)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, f.points(s))
    # the sin/cos part agrees with AngleFeatures to round-off
    q = AngleFeatures([0, 2]).predict(x4)
    torch.testing.assert_close(p.mean[:8], q.mean)
    torch.testing.assert_close(p.cov[:8, :8], q.cov)
    torch.testing.assert_close(p.cross_cov[:, :8], q.cross_cov)


def test_trig_features_compass_gait_hip(x4):
    # hip height l cos(th_st) and hip velocity l cos(th_st) dth_st (th_st = 0, dth_st = 2)
    ell = 1.0
    trig = TrigFeatures([0], products=[(2, 0)], keep_state=False)  # [sin, cos, dth sin, dth cos]
    hip = ChainFeatures(trig, LinearFeatures(torch.tensor([[0, ell, 0, 0], [0, 0, 0, ell]])))
    p = hip.predict(x4)
    s = x4.sample(N_MC)
    z = hip.points(s)
    torch.testing.assert_close(z[:, 1], ell * torch.cos(s[:, 0]) * s[:, 2])
    assert_prediction_matches_samples(p, s, z)


def test_trig_features_batch_and_gradcheck():
    f = TrigFeatures([1], products=[(0, 1)])
    m = torch.randn(3, 2)
    S = torch.stack([0.5 * equicorrelated_covariance(2, 0.8, seed=i) for i in range(3)])
    M, V, J = f.moments(m, S)
    M1, V1, J1 = f.moments(m[2], S[2])
    torch.testing.assert_close(V[2], V1)
    torch.testing.assert_close(J[2], J1)
    mm = torch.tensor([0.3, -0.8], requires_grad=True)
    A = torch.tensor([[0.7, 0.0], [0.3, 0.5]], requires_grad=True)
    assert torch.autograd.gradcheck(lambda m, A: f.moments(m, A @ A.mT), (mm, A))
    with pytest.raises(ValueError, match="pairs"):
        TrigFeatures(products=[(0, 1, 2)])
    with pytest.raises(ValueError, match="out of range"):
        TrigFeatures(products=[(0, 5)]).out_dim(4)
    with pytest.raises(ValueError, match="no features"):
        TrigFeatures(keep_state=False)


def test_zero_covariance_matches_points(x4):
    x0 = Gaussian(x4.mean, torch.zeros(4, 4))
    y = augment_angles(x0, [0, 1, 2])
    torch.testing.assert_close(y.mean, augment_angles_points(x4.mean, [0, 1, 2]))
    assert y.cov.abs().max() == 0
    for f in (AngleFeatures([2], replace=True), TrigFeatures([1], products=[(3, 0)])):
        p = f.predict(x0)
        torch.testing.assert_close(p.mean, f.points(x4.mean))
        assert p.cov.abs().max() < 1e-15 and p.cross_cov.abs().max() < 1e-15


def test_small_variance_is_accurate():
    # expm1 keeps tiny variances exact: var[sin x] -> cos^2(mu) s to relative 1e-9
    s = 1e-12
    m = torch.tensor([0.7])
    _, V, _ = gaussian_sin(m, torch.tensor([[s]]))
    torch.testing.assert_close(V[0, 0], torch.cos(m[0]) ** 2 * s, rtol=1e-9, atol=0)


def test_large_variance_is_finite_and_exact():
    # regression: e^{-(s_a + s_b)/2} (e^{s_ab} - 1) was inf * 0 for variances of
    # hundreds (a broad action before the sine squashing, a tumbling pendulum)
    m = torch.tensor([10.5, 31.5, -2.0])
    S = equicorrelated_covariance(3, 0.9, scales=[8.9, 26.8, 1.5])
    S[0, 1] = S[1, 0] = 3.0 * 80.0 * 0.999  # [u', 3u']-like, nearly collinear
    S[1, 1] = 9.0 * 80.0
    S[0, 0] = 80.0
    S = 0.5 * (S + S.mT) + 1e-3 * torch.eye(3)
    M, V, C = gaussian_sin(m, S)
    assert torch.isfinite(V).all() and torch.isfinite(M).all()
    s = Gaussian(m, S).sample(N_MC)
    assert_prediction_matches_samples(Prediction(M, V, C), s, torch.sin(s))
    mean = m.clone().requires_grad_(True)
    (V.sum() + gaussian_sin(mean, S)[1].sum()).backward()
    assert torch.isfinite(mean.grad).all()


def test_batch_equals_loop():
    m = torch.randn(2, 3, 4)
    S = torch.stack([equicorrelated_covariance(4, 0.5, seed=i) for i in range(6)]).reshape(
        2, 3, 4, 4
    )
    y = augment_angles(Gaussian(m, S), [0, 3])
    f = AngleFeatures([1], replace=True)
    p = f.predict(Gaussian(m, S))
    for i in range(2):
        for j in range(3):
            yi = augment_angles(Gaussian(m[i, j], S[i, j]), [0, 3])
            torch.testing.assert_close(y.mean[i, j], yi.mean)
            torch.testing.assert_close(y.cov[i, j], yi.cov)
            pi = f.predict(Gaussian(m[i, j], S[i, j]))
            torch.testing.assert_close(p.cross_cov[i, j], pi.cross_cov)


def test_particles_are_mapped():
    samples = torch.randn(100, 3)
    y = augment_angles(Particles(samples), [2])
    assert isinstance(y, Particles)
    torch.testing.assert_close(y.samples, augment_angles_points(samples, [2]))
    z = AngleFeatures([0], replace=True)(Particles(samples))
    assert isinstance(z, Particles) and z.dim == 4


def test_gradcheck():
    m = torch.tensor([0.3, -0.8, 1.4], requires_grad=True)
    A = torch.tensor([[0.7, 0.1, 0.0], [0.3, 0.5, 0.0], [-0.2, 0.4, 0.6]], requires_grad=True)

    def f(m, A):
        return sin_cos_moments(m, A @ A.mT, [0, 2])

    assert torch.autograd.gradcheck(f, (m, A))

    def g(m, A):
        return AngleFeatures([1], replace=True).moments(m, A @ A.mT)

    assert torch.autograd.gradcheck(g, (m, A))
    assert torch.autograd.gradcheck(lambda m, A: gaussian_sin(m, A @ A.mT), (m, A))


def test_bad_inputs(x4):
    with pytest.raises(ValueError, match="repeated"):
        augment_angles(x4, [1, 1])
    with pytest.raises(ValueError, match="out of range"):
        augment_angles(x4, [4])
    with pytest.raises(ValueError, match="non-negative"):
        augment_angles(x4, [-1])
    with pytest.raises(TypeError, match="integers"):
        augment_angles(x4, [0.5])
    with pytest.raises(TypeError, match="Gaussian"):
        augment_angles(x4.mean, [0])
    with pytest.raises(ValueError, match="cov must be"):
        sin_cos_moments(torch.zeros(3), torch.eye(2), [0])
    with pytest.raises(TypeError, match="dtype"):
        gaussian_sin(torch.zeros(2), torch.eye(2, dtype=torch.float32))
    with pytest.raises(ValueError, match="out of range"):
        AngleFeatures([5]).out_dim(4)
    with pytest.raises(ValueError, match="expects 3-dim"):
        LinearFeatures(torch.ones(2, 3)).points(torch.ones(4))
    with pytest.raises(TypeError, match="FeatureMap"):
        ChainFeatures(lambda x: x)
    with pytest.raises(TypeError, match="Tensor or a torchpilco.Gaussian"):
        AngleFeatures([0])("not a tensor")


# -- FeatureAugmentation: z = [x; f(x)] ----------------------------------------------------
def test_feature_augmentation_joint_mc(x4):
    # an affine feature and a chain through the angles: the joint of [x; f(x)] both ways
    lin = LinearFeatures(torch.tensor([[-1.0, -1.0, -0.1, -0.1]]), torch.tensor([0.035]))
    chain = ChainFeatures(AngleFeatures([0, 3]), LinearFeatures(torch.randn(2, 8)))
    s = x4.sample(N_MC)
    for f in (lin, chain):
        aug = FeatureAugmentation(4, f)
        y = aug(x4)
        assert isinstance(y, Gaussian) and y.dim == aug.dim == 4 + f.out_dim(4)
        assert aug.feature_dims == list(range(4, aug.dim))
        torch.testing.assert_close(y.mean[:4], x4.mean)
        torch.testing.assert_close(y.cov[:4, :4], x4.cov)
        mc = sample_moments(s, aug.points(s))
        assert_within_se(y.mean, mc["mean"], mc["se_mean"], "mean")
        assert_within_se(y.cov, mc["cov"], mc["se_cov"], "cov")
        torch.testing.assert_close(y.cov, y.cov.mT)


def test_feature_augmentation_matches_angle_augmentation_batch_and_particles(x4):
    m = torch.stack([x4.mean, x4.mean + 0.5])
    S = torch.stack([x4.cov, 2.0 * x4.cov])
    g = Gaussian(m, S)
    # [sin x_I; cos x_I]: the last four of AngleFeatures' [x; sin x_I; cos x_I]
    sin_cos = ChainFeatures(AngleFeatures([1, 2]), LinearFeatures(torch.eye(8)[4:]))
    y = FeatureAugmentation(4, sin_cos)(g)
    ref = AngleAugmentation(4, [1, 2])(g)
    torch.testing.assert_close(y.mean, ref.mean)
    torch.testing.assert_close(y.cov, ref.cov)
    samples = torch.randn(50, 4)
    p = FeatureAugmentation(4, sin_cos)(Particles(samples))
    assert isinstance(p, Particles) and p.dim == 8
    torch.testing.assert_close(p.samples, AngleAugmentation(4, [1, 2]).points(samples))


def test_feature_augmentation_bad_inputs(x4):
    lin = LinearFeatures(torch.ones(1, 4))
    with pytest.raises(ValueError, match="expects 4-dim"):
        FeatureAugmentation(3, lin)
    with pytest.raises(TypeError, match="FeatureMap"):
        FeatureAugmentation(4, lambda x: x)
    with pytest.raises(ValueError, match="positive int"):
        FeatureAugmentation(0, lin)
    aug = FeatureAugmentation(4, lin)
    with pytest.raises(ValueError, match="expects 4-dim states, got 3"):
        aug.points(torch.ones(2, 3))
    with pytest.raises(TypeError, match="Gaussian or a Tensor"):
        aug("x")
