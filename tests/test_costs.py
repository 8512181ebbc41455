"""Expected costs against Monte Carlo, gradcheck and bad inputs."""

from __future__ import annotations

import pytest
import torch

from torchpilco.costs import (
    AugmentedCost,
    ConstantCost,
    Cost,
    ExpectedCost,
    QuadraticCost,
    SaturatingCost,
    SumCost,
)
from torchpilco.distributions import Gaussian, Particles
from torchpilco.features import (
    AngleFeatures,
    ChainFeatures,
    LinearFeatures,
    TrigFeatures,
    augment_angles,
)
from torchpilco.testing import assert_cost_matches_samples, equicorrelated_covariance

N_MC = 1_000_000


def random_psd(k: int, seed: int = 1) -> torch.Tensor:
    A = torch.randn(k, k, generator=torch.Generator().manual_seed(seed))
    return A @ A.T / k + 0.1 * torch.eye(k)


@pytest.fixture
def x4() -> Gaussian:
    return Gaussian(
        torch.tensor([0.3, -0.6, 0.9, 0.2]), equicorrelated_covariance(4, 0.9, [0.4, 0.7, 0.5, 0.9])
    )


@pytest.fixture
def samples(x4) -> torch.Tensor:
    return x4.sample(N_MC)


# -- single costs -----------------------------------------------------------------------
@pytest.mark.parametrize("scale", [0.1, 1.0, 10.0])
def test_saturating_cost_mc(x4, samples, scale):
    cost = SaturatingCost(target=[0.5, -0.2, 1.0, 0.0], weight=scale * random_psd(4))
    assert_cost_matches_samples(cost.expected(x4), cost(samples), f"scale {scale}")


def test_saturating_cost_dims_mc(x4, samples):
    cost = SaturatingCost(target=[1.0, 0.0], weight=[2.0, 0.5], dims=[3, 1])
    assert_cost_matches_samples(cost.expected(x4), cost(samples))


def test_saturating_cost_singular_weight_mc(x4, samples):
    # rank-one W: a cost on one direction of the state
    v = torch.tensor([1.0, -1.0, 0.5, 0.0])
    cost = SaturatingCost(target=torch.zeros(4), weight=torch.outer(v, v))
    assert_cost_matches_samples(cost.expected(x4), cost(samples))


def test_quadratic_cost_mc(x4, samples):
    cost = QuadraticCost(target=[0.5, -0.2, 1.0], weight=random_psd(3), dims=[0, 1, 3])
    e = cost.expected(x4)
    assert_cost_matches_samples(e, cost(samples))
    S = x4.cov[[0, 1, 3]][:, [0, 1, 3]]
    W = cost.weight
    r = x4.mean[[0, 1, 3]] - cost.target
    torch.testing.assert_close(e.mean, torch.trace(W @ S) + r @ W @ r)
    torch.testing.assert_close(e.var, 2 * torch.trace(W @ S @ W @ S) + 4 * r @ W @ S @ W @ r)


def test_costs_with_angles(x4, samples):
    # the quadratic cost's mean only needs the exact first two moments: exact
    q = QuadraticCost(
        target=[0.0, 1.0, -1.0], weight=random_psd(3), dims=[1, 4, 7], angle_dims=[0, 2]
    )
    e = q.expected(x4)
    c = q(samples)
    torch.testing.assert_close(e.mean, c.mean(), atol=5 * c.std().item() / 1e3, rtol=0)
    # otherwise: exact under the Gaussian with the augmented vector's exact moments
    s = SaturatingCost(target=[0.0, 1.0], weight=[1.0, 3.0], dims=[1, 5], angle_dims=[0, 2])
    y = augment_angles(x4, [0, 2])
    plain = SaturatingCost(target=[0.0, 1.0], weight=[1.0, 3.0], dims=[1, 5])
    es, ep = s.expected(x4), plain.expected(y)
    torch.testing.assert_close(es.mean, ep.mean)
    torch.testing.assert_close(es.var, ep.var)
    assert_cost_matches_samples(es, plain(y.sample(N_MC)))


def test_pilco_cartpole_style_cost_small_covariance():
    # pole tip distance through [x, sin th, cos th]; close to MC when the state is certain
    x = Gaussian(torch.tensor([0.1, 0.3, 2.9, -0.2]), 1e-3 * equicorrelated_covariance(4, 0.8))
    ell = 0.6
    C = torch.tensor([[1.0, 0, 0, 0, -ell, 0], [0, 0, 0, 0, 0, ell]])  # [x - l sin, l cos]
    cost = SaturatingCost(torch.tensor([0.0, 0, 0, 0, 0, -1.0]), C.T @ C / 0.25**2, angle_dims=[2])
    e = cost.expected(x)
    c = cost(x.sample(N_MC))
    torch.testing.assert_close(e.mean, c.mean(), rtol=1e-2, atol=0)
    torch.testing.assert_close(e.var, c.var(), rtol=5e-2, atol=0)


# -- sums -------------------------------------------------------------------------------
def _sum_cases():
    a = SaturatingCost(target=[0.5, -0.2, 1.0], weight=random_psd(3, 2), dims=[0, 1, 2])
    b = SaturatingCost(target=[0.0, 0.3], weight=2 * random_psd(2, 3), dims=[1, 3])
    q = QuadraticCost(target=[0.2, 0.0, 0.5], weight=random_psd(3, 4), dims=[3, 0, 2])
    r = QuadraticCost(target=[0.0, 0.0, 0.0, 0.0], weight=0.3 * random_psd(4, 5))
    return {
        "sat+sat": a + b,
        "2 sat - 0.5 sat": 2.0 * a - 0.5 * b,
        "quad+quad": q + r,
        "sat+quad": a + 0.3 * q,
        "all": sum([a, b, 0.2 * q, 0.1 * r, a / 4]),
    }


@pytest.mark.parametrize("name", list(_sum_cases()))
def test_sum_cost_exact_cross_terms_mc(x4, samples, name):
    cost = _sum_cases()[name]
    assert isinstance(cost, SumCost) and cost.exact_variance
    assert_cost_matches_samples(cost.expected(x4), cost(samples), name)


def test_constant_cost_in_a_sum_mc(x4, samples):
    """A constant shifts the mean and leaves the (exact) variance alone."""
    sat = SaturatingCost(target=[0.5, -0.2], weight=[2.0, 1.0], dims=[0, 2])
    cost = ConstantCost(1.25) - sat
    assert isinstance(cost, SumCost) and cost.exact_variance
    ec, es = cost.expected(x4), sat.expected(x4)
    torch.testing.assert_close(ec.mean, 1.25 - es.mean)
    torch.testing.assert_close(ec.var, es.var)
    assert_cost_matches_samples(ec, cost(samples), "1.25 - saturating")
    # batches and particles
    batch = Gaussian(torch.zeros(3, 4), torch.eye(4).expand(3, 4, 4))
    assert ConstantCost(2.0).expected(batch).mean.shape == (3,)
    p = Particles(x4.sample(100))
    assert ConstantCost(2.0).expected(p).mean.item() == 2.0
    with pytest.raises(TypeError, match="finite real"):
        ConstantCost(float("nan"))


def test_sum_with_different_angles_mc(x4):
    # cross terms from one augmentation by the union of the angles [0, 2, 3]
    a = SaturatingCost(target=[0.0, 1.0], weight=[1.0, 3.0], dims=[1, 7], angle_dims=[0, 2])
    b = SaturatingCost(target=[0.5, 0.0], weight=[2.0, 1.0], dims=[4, 2], angle_dims=[3])
    q = QuadraticCost(target=[0.3], weight=[1.0], dims=[4], angle_dims=[2])
    cost = a + b + 0.5 * q
    # the same costs written on the union-augmented vector [x; sin x_023; cos x_023]
    y = augment_angles(x4, [0, 2, 3])
    a2 = SaturatingCost(target=[0.0, 1.0], weight=[1.0, 3.0], dims=[1, 8])
    b2 = SaturatingCost(target=[0.5, 0.0], weight=[2.0, 1.0], dims=[6, 2])
    q2 = QuadraticCost(target=[0.3], weight=[1.0], dims=[5])
    e, e2 = cost.expected(x4), (a2 + b2 + 0.5 * q2).expected(y)
    torch.testing.assert_close(e.mean, e2.mean)
    torch.testing.assert_close(e.var, e2.var)
    z = y.sample(N_MC)
    assert_cost_matches_samples(e, a2(z) + b2(z) + 0.5 * q2(z))


def test_sum_of_augmented_costs_with_shared_features_mc(x4, samples):
    f = LinearFeatures(torch.tensor([[1.0, 0.5, 0, 0], [0, 1, -1, 0.3]]), torch.tensor([0.1, 0]))
    a = AugmentedCost(SaturatingCost([0.0, 0.5], [1.0, 2.0]), f)
    b = AugmentedCost(QuadraticCost([0.2], [0.7], dims=[1]), f)
    cost = a + 3.0 * b
    assert cost.exact_variance
    assert_cost_matches_samples(cost.expected(x4), cost(samples))


def test_sum_with_unknown_cross_term_is_flagged(x4):
    class Custom(Cost):
        def forward(self, x):
            return x[..., 0]

        def expected(self, x):
            return ExpectedCost(x.mean[..., 0], x.cov[..., 0, 0])

    a = SaturatingCost(torch.zeros(4), 1.0)
    cost = a + Custom()
    assert not cost.exact_variance
    e = cost.expected(x4)
    # the cross term is left out: the variance is the sum of the parts
    torch.testing.assert_close(e.var, a.expected(x4).var + x4.cov[0, 0])
    assert (Custom() + a).coefficients == [1.0, 1.0]


def test_sum_with_itself():
    a = SaturatingCost(torch.zeros(2), 1.0)
    x = Gaussian(torch.tensor([0.2, 0.4]), 0.5 * torch.eye(2))
    e1, e2 = a.expected(x), (a + a).expected(x)
    torch.testing.assert_close(e2.mean, 2 * e1.mean)
    torch.testing.assert_close(e2.var, 4 * e1.var)


# -- feature maps -----------------------------------------------------------------------
def test_augmented_cost_hip_height(x4, samples):
    # compass gait: penalise hip height y_h = l cos(th_st) below l (th_st = state dim 0)
    ell = 1.0
    hip = ChainFeatures(AngleFeatures([0]), LinearFeatures(torch.tensor([[0, 0, 0, 0, 0, ell]])))
    cost = AugmentedCost(SaturatingCost(target=[ell], weight=[4.0]), hip)
    e = cost.expected(x4)
    torch.testing.assert_close(
        cost(samples), 1 - torch.exp(-2.0 * (ell * torch.cos(samples[:, 0]) - ell) ** 2)
    )
    # exact for the Gaussian with the exact moments of l cos(th)
    y = hip(x4)
    z = y.sample(N_MC)
    assert_cost_matches_samples(e, cost.base(z))


def test_compass_gait_style_cost_exact_sum(x4, samples):
    # upright hip (y_h = l cos th_st near l) and forward hip velocity dx_h = l cos th dth:
    # both costs share one feature map, so the sum's cross term is exact
    ell = 1.0
    trig = TrigFeatures([0], products=[(2, 0)], keep_state=False)
    hip = ChainFeatures(trig, LinearFeatures(torch.tensor([[0, ell, 0, 0], [0, 0, 0, ell]])))
    height = AugmentedCost(SaturatingCost([ell], [4.0], dims=[0]), hip)
    speed = AugmentedCost(SaturatingCost([1.0], [1.0], dims=[1]), hip)
    cost = height + 0.5 * speed
    assert cost.exact_variance
    e = cost.expected(x4)
    # exact under the Gaussian with the exact moments of [y_h, dx_h]
    z = hip(x4).sample(N_MC)
    assert_cost_matches_samples(e, height.base(z) + 0.5 * speed.base(z))


def test_augmented_cost_with_callable(x4, samples):
    A = torch.tensor([[1.0, 0, 1, 0], [0, 1, 0, -1]])

    def aug(x):
        return Gaussian(x.mean @ A.T, A @ x.cov @ A.T, validate=False)

    cost = AugmentedCost(QuadraticCost([0.0, 0.0], 1.0), aug, points=lambda x: x @ A.T)
    assert_cost_matches_samples(cost.expected(x4), cost(samples))
    with pytest.raises(TypeError, match="points="):
        AugmentedCost(QuadraticCost([0.0, 0.0], 1.0), aug)(samples)


# -- particles, zero covariance, gradients ------------------------------------------------
def test_particles_give_sample_moments(samples):
    p = Particles(samples[:1000])
    for cost in (
        SaturatingCost(torch.zeros(4), 1.0),
        QuadraticCost([0.0], 1.0, dims=[5], angle_dims=[1]),
        SaturatingCost(torch.zeros(4), 1.0) + QuadraticCost([0.0], 1.0, dims=[2]),
        AugmentedCost(SaturatingCost([0.0], 1.0), LinearFeatures(torch.ones(1, 4))),
    ):
        e = cost.expected(p)
        c = cost(p.samples)
        torch.testing.assert_close(e.mean, c.mean())
        torch.testing.assert_close(e.var, c.var())


def test_batch_of_gaussians():
    m = torch.randn(3, 4)
    S = torch.stack([equicorrelated_covariance(4, 0.7, seed=i) for i in range(3)])
    cost = SaturatingCost(torch.zeros(2), [1.0, 2.0], dims=[0, 5], angle_dims=[1]) + QuadraticCost(
        torch.zeros(4), 0.1
    )
    e = cost.expected(Gaussian(m, S))
    assert e.mean.shape == (3,) and e.var.shape == (3,)
    e1 = cost.expected(Gaussian(m[1], S[1]))
    torch.testing.assert_close(e.mean[1], e1.mean)
    torch.testing.assert_close(e.var[1], e1.var)


def test_zero_covariance_matches_forward(x4):
    x0 = Gaussian(x4.mean, torch.zeros(4, 4))
    for cost in (
        SaturatingCost([0.1, 0.2], [1.0, 3.0], dims=[4, 1], angle_dims=[0, 3]),
        QuadraticCost(torch.ones(4), random_psd(4)),
        SaturatingCost(torch.zeros(4), 1.0) - 0.5 * QuadraticCost([0.0], 1.0, dims=[2]),
    ):
        e = cost.expected(x0)
        torch.testing.assert_close(e.mean, cost(x4.mean))
        assert e.var.abs() < 1e-14


def test_gradcheck():
    m = torch.tensor([0.3, -0.5, 0.8], requires_grad=True)
    A = torch.tensor([[0.5, 0, 0], [0.3, 0.4, 0], [-0.2, 0.1, 0.6]], requires_grad=True)
    a = SaturatingCost([0.0, 0.5], random_psd(2), dims=[0, 2])
    b = SaturatingCost([0.2, 0.1, 0.0], [1.0, 0.5, 2.0], angle_dims=[1], dims=[0, 3, 4])
    q = QuadraticCost([0.1, -0.1], random_psd(2, 3), dims=[1, 2])
    for cost in (a + b, a + 2 * q, q - b):  # every single cost and every cross term

        def f(m, A, cost=cost):
            e = cost.expected(Gaussian(m, A @ A.mT, validate=False))
            return e.mean, e.var

        assert torch.autograd.gradcheck(f, (m, A))


def test_bad_inputs(x4):
    with pytest.raises(ValueError, match="symmetric"):
        SaturatingCost(torch.zeros(2), torch.tensor([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="positive semi-definite"):
        SaturatingCost(torch.zeros(2), [1.0, -1.0])
    with pytest.raises(ValueError, match="weight must be"):
        SaturatingCost(torch.zeros(2), torch.ones(3))
    with pytest.raises(ValueError, match="target"):
        QuadraticCost(torch.zeros(2, 2), 1.0)
    with pytest.raises(ValueError, match="dims selects"):
        SaturatingCost(torch.zeros(2), 1.0, dims=[0, 1, 2])
    with pytest.raises(ValueError, match="out of range"):
        SaturatingCost(torch.zeros(2), 1.0, dims=[0, 7]).expected(x4)
    with pytest.raises(ValueError, match="target has"):
        SaturatingCost(torch.zeros(2), 1.0).expected(x4)
    with pytest.raises(TypeError, match="Gaussian"):
        SaturatingCost(torch.zeros(4), 1.0).expected(x4.mean)
    with pytest.raises(TypeError):
        SaturatingCost(torch.zeros(4), 1.0) + 1.0
    with pytest.raises(TypeError, match="Costs"):
        SumCost([SaturatingCost(torch.zeros(4), 1.0), "c"])
    with pytest.raises(TypeError, match="finite real"):
        SumCost([SaturatingCost(torch.zeros(4), 1.0)], [float("nan")])
    with pytest.raises(TypeError, match="base must be a Cost"):
        AugmentedCost(lambda x: x, AngleFeatures([0]))
