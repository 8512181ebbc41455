"""Policies and the sine saturation against Monte Carlo, gradcheck and bad inputs."""

from __future__ import annotations

import shutil
import warnings

import pytest
import torch

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.features import AngleFeatures, LinearFeatures
from torchpilco.policies import (
    LinearPolicy,
    Policy,
    RBFPolicy,
    saturate,
    saturate_points,
    saturation_moments,
)
from torchpilco.policies.rbf import rbf_moments
from torchpilco.policies.saturation import _saturation_moments
from torchpilco.propagation.base import PolicyLike
from torchpilco.propagation.moment_matching import se_moments
from torchpilco.testing import (
    assert_prediction_matches_samples,
    assert_within_se,
    equicorrelated_covariance,
    sample_moments,
)

N_MC = 1_000_000


@pytest.fixture
def x4() -> Gaussian:
    return Gaussian(
        torch.tensor([0.3, -0.6, 0.9, 0.2]), equicorrelated_covariance(4, 0.9, [0.4, 0.7, 0.5, 0.9])
    )


# -- saturation -------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [0.05, 1.0, 6.0])
def test_saturation_mc(scale):
    m = torch.tensor([0.5, -1.0, 2.0])
    u = Gaussian(m, scale * equicorrelated_covariance(3, 0.9))
    u_max = torch.tensor([2.0, 20.0, 0.5])
    p = saturate(u, u_max)
    s = u.sample(N_MC)
    y = saturate_points(s, u_max)
    assert (y.abs() <= u_max * (1 + 1e-15)).all()
    assert_prediction_matches_samples(p, s, y)


def test_saturation_chains_through_a_prediction(x4):
    # a linear policy's u' is jointly Gaussian with x, so the chained cov[x, u] is exact
    pi = LinearPolicy(4, 2, max_action=[3.0, 1.0], generator=torch.Generator().manual_seed(3))
    p = pi.predict(x4)
    assert p.cross_cov.shape == (4, 2)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, pi(s))


def test_saturation_with_singular_input():
    # a rank-one cov (two copies of one action): no inverse needed
    S = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    p = saturate(Gaussian(torch.tensor([0.2, 0.2]), S), 1.0)
    assert torch.isfinite(p.cross_cov).all()
    torch.testing.assert_close(p.cross_cov[:, 0], p.cross_cov[:, 1])


def test_saturation_gradcheck():
    m = torch.tensor([0.3, -0.8], requires_grad=True)
    A = torch.tensor([[0.7, 0.0], [0.4, 0.5]], requires_grad=True)
    u_max = torch.tensor([2.0, 0.5], requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda m, A, u: saturation_moments(m, A @ A.mT, u), (m, A, u_max)
    )


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile needs a C++ compiler")
def test_saturation_gradient_under_torch_compile():
    # the covariance's gradient compiled as in eager mode, and as finite differences
    # (torch 2.13's compiler double-counted a block of the sums it was formed from)
    m = torch.tensor([0.0035], requires_grad=True)
    S = torch.tensor([[0.0032]], requires_grad=True)
    u_max = torch.tensor([20.0])

    def f(m, S):
        _, cov, _ = _saturation_moments(m, S, u_max)
        return cov.sum()

    eager = torch.autograd.grad(f(m, S), (m, S))
    torch._dynamo.reset()
    with warnings.catch_warnings():  # the compiler's own deprecations; not ours to fix
        warnings.simplefilter("ignore")
        try:
            compiled = torch.autograd.grad(torch.compile(f)(m, S), (m, S))
        except torch._dynamo.exc.BackendCompilerFailed as err:  # e.g. no Python headers
            pytest.skip(f"torch.compile cannot build here: {err}")
    for a, b in zip(compiled, eager, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=0)
    h = 1e-6
    fd = (f(m, S + h).detach() - f(m, S - h).detach()) / (2 * h)
    torch.testing.assert_close(eager[1].squeeze(), fd, rtol=1e-7, atol=0)


# -- linear policy ----------------------------------------------------------------------
def test_linear_policy_exact_mc(x4):
    pi = LinearPolicy(4, 3, generator=torch.Generator().manual_seed(0))
    p = pi.predict(x4)
    A, b = pi.weight.detach(), pi.bias.detach()
    torch.testing.assert_close(p.mean.detach(), A @ x4.mean + b)
    torch.testing.assert_close(p.cov.detach(), A @ x4.cov @ A.T)
    torch.testing.assert_close(p.cross_cov.detach(), x4.cov @ A.T)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, pi(s))


# -- RBF policy -------------------------------------------------------------------------
def _rbf(D=4, F=2, M=10, max_action=None, features=None, seed=0) -> RBFPolicy:
    pi = RBFPolicy(D, F, M, max_action, features, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():  # centres near the state, widths ~ the state's spread
        pi.centres.mul_(0.6)
        pi.log_lengthscales.copy_(torch.linspace(-0.7, 0.0, pi.input_dim))
    return pi


def test_rbf_network_exact_mc(x4):
    pi = _rbf()
    p = pi.predict(x4)
    s = x4.sample(N_MC)
    assert_prediction_matches_samples(p, s, pi(s))


def test_rbf_moments_equal_se_moments(x4):
    # rbf_moments is se_moments for widths shared by all outputs (beta = w^T, alpha^2 = 1)
    pi = _rbf(F=3)
    p = pi.predict(x4)
    il2 = torch.exp(-2 * pi.log_lengthscales)
    m, C, X = se_moments(
        x4.mean, x4.cov, pi.centres, pi.weights.T, il2.expand(3, 4), torch.ones(3), None
    )
    mean, cov, T = rbf_moments(x4.mean, x4.cov, pi.centres, pi.weights, il2)
    torch.testing.assert_close(mean, m, rtol=0, atol=1e-12)
    torch.testing.assert_close(cov, C, rtol=0, atol=1e-12)
    torch.testing.assert_close(x4.cov @ T, X, rtol=0, atol=1e-12)
    torch.testing.assert_close(p.cross_cov, x4.cov @ T)
    # a batch of inputs, broadcast, one at a time
    mb = torch.stack([x4.mean, -x4.mean])
    Sb = torch.stack([x4.cov, 3 * x4.cov])
    batch = rbf_moments(mb, Sb, pi.centres, pi.weights, il2)
    for k in range(2):
        one = rbf_moments(mb[k], Sb[k], pi.centres, pi.weights, il2)
        for b_, o in zip(batch, one, strict=True):
            torch.testing.assert_close(b_[k], o)


def test_rbf_moments_gradcheck():
    g = torch.Generator().manual_seed(5)
    A = torch.randn(3, 3, dtype=torch.float64, generator=g)
    S = 0.2 * A @ A.T + 0.05 * torch.eye(3, dtype=torch.float64)
    args = [
        torch.randn(3, dtype=torch.float64, generator=g),  # m
        S,
        torch.randn(6, 3, dtype=torch.float64, generator=g),  # centres
        torch.randn(6, 2, dtype=torch.float64, generator=g),  # weights
        torch.exp(torch.randn(3, dtype=torch.float64, generator=g)),  # 1 / l^2
    ]
    args = [a.requires_grad_() for a in args]
    assert torch.autograd.gradcheck(rbf_moments, args)


def test_rbf_saturated_is_the_saturated_gaussian(x4):
    # predict = exact saturation of the moment-matched Gaussian N(u'), jointly with x
    pi = _rbf(max_action=torch.tensor([1.5, 0.7]))
    p = pi.predict(x4)
    u_max = pi.max_action
    pi.max_action = None
    pre = pi.predict(x4)
    joint = x4.joint(pre)
    z = joint.sample(N_MC)
    assert_prediction_matches_samples(p, z[:, :4], saturate_points(z[:, 4:], u_max))


def test_rbf_with_angle_features(x4):
    f = AngleFeatures([0, 2], replace=True)
    pi = _rbf(features=f)
    assert pi.input_dim == 6
    p = pi.predict(x4)
    # the network is exact for the features' moment-matched Gaussian, jointly with x:
    # sample the joint Gaussian of [x; f(x)], apply the network to the features part
    y = augment_angles_joint(x4, f)
    z = y.sample(N_MC)
    assert_prediction_matches_samples(p, z[:, :4], pi.network(z[:, 4:]))


def augment_angles_joint(x: Gaussian, f: AngleFeatures) -> Gaussian:
    """The Gaussian of ``[x; f(x)]`` with the exact joint moments."""
    pf = f.predict(x)
    return x.joint(pf)


def test_rbf_with_features_converges_to_mc_for_small_covariance():
    # moment matching of features then network is an approximation; it is close when
    # the state is nearly certain
    # (relative errors measured: 10-15 % at cov scale 0.1, 3-5 % at 0.01, 0.3 % at 0.001)
    x = Gaussian(torch.tensor([0.3, -0.6, 0.9]), 1e-3 * equicorrelated_covariance(3, 0.9))
    pi = _rbf(D=3, F=1, features=AngleFeatures([1], replace=True), max_action=2.0)
    with torch.no_grad():
        pi.weights.mul_(0.4)  # keep u' off the flat top of the saturation
    p = pi.predict(x)
    s = x.sample(N_MC)
    mc = sample_moments(s, pi(s))
    assert_within_se(p.mean, mc["mean"], mc["se_mean"], "mean")
    torch.testing.assert_close(p.cov.detach(), mc["cov"], atol=0, rtol=0.02)
    torch.testing.assert_close(p.cross_cov.detach(), mc["cross"], atol=0, rtol=0.02)


@pytest.mark.parametrize(
    "make",
    [
        lambda: LinearPolicy(4, 2, generator=torch.Generator().manual_seed(0)),
        lambda: LinearPolicy(4, 2, 3.0, generator=torch.Generator().manual_seed(0)),
        lambda: _rbf(),
        lambda: _rbf(max_action=[1.0, 2.0]),
        lambda: _rbf(features=AngleFeatures([1, 3], replace=True), max_action=1.0),
        lambda: _rbf(features=AngleFeatures([1])),
    ],
)
def test_zero_covariance_matches_forward(make, x4):
    pi = make()
    p = pi.predict(Gaussian(x4.mean, torch.zeros(4, 4)))
    torch.testing.assert_close(p.mean, pi(x4.mean), rtol=1e-12, atol=1e-12)
    assert p.cov.abs().max() < 1e-12 and p.cross_cov.abs().max() < 1e-12


@pytest.mark.parametrize("features", [None, AngleFeatures([0], replace=True)])
def test_rbf_batch_equals_loop(features):
    pi = _rbf(D=3, features=features, max_action=1.0)
    m = torch.randn(2, 2, 3)
    S = torch.stack([0.3 * equicorrelated_covariance(3, 0.8, seed=i) for i in range(4)]).reshape(
        2, 2, 3, 3
    )
    p = pi.predict(Gaussian(m, S))
    assert p.cross_cov.shape == (2, 2, 3, 2)
    q = pi.predict(Gaussian(m[1, 0], S[1, 0]))
    torch.testing.assert_close(p.cov[1, 0], q.cov)
    torch.testing.assert_close(p.cross_cov[1, 0], q.cross_cov)
    lin = LinearPolicy(3, 2, 1.0)
    torch.testing.assert_close(
        lin.predict(Gaussian(m, S)).cov[0, 1], lin.predict(Gaussian(m[0, 1], S[0, 1])).cov
    )


def test_rbf_gradcheck():
    D, F, M = 2, 2, 3
    g = torch.Generator().manual_seed(0)
    c = (0.5 * torch.randn(M, D, generator=g)).requires_grad_()
    ll = torch.tensor([-0.3, 0.1], requires_grad=True)
    w = torch.randn(M, F, generator=g).requires_grad_()
    m = torch.tensor([0.2, -0.1], requires_grad=True)
    A = torch.tensor([[0.5, 0.0], [0.3, 0.4]], requires_grad=True)

    def f(c, ll, w, m, A, features):
        pi = RBFPolicy(D, F, M, max_action=[1.0, 2.0], features=features)
        del pi.centres, pi.log_lengthscales, pi.weights
        pi.centres, pi.log_lengthscales, pi.weights = c, ll, w
        p = pi.predict(Gaussian(m, A @ A.mT, validate=False))
        return p.mean, p.cov, p.cross_cov

    assert torch.autograd.gradcheck(lambda *a: f(*a, None), (c, ll, w, m, A))
    feats = AngleFeatures([1], replace=False)
    c3 = (0.5 * torch.randn(M, 4, generator=g)).requires_grad_()
    ll3 = torch.tensor([-0.3, 0.1, 0.0, 0.2], requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: f(*a, feats), (c3, ll3, w, m, A))


def test_gradients_reach_all_parameters(x4):
    pi = _rbf(max_action=2.0, features=AngleFeatures([0], replace=True))
    p = pi.predict(x4)
    (p.mean.sum() + p.cov.sum() + p.cross_cov.sum()).backward()
    for name, prm in pi.named_parameters():
        assert prm.grad is not None and torch.isfinite(prm.grad).all(), name
        assert prm.grad.abs().max() > 0, name


# -- the pseudo-target parametrisation ---------------------------------------------------
def _targets_policy(features=None, D=4, M=6, seed=0):
    pi = RBFPolicy(
        D, 1, M, max_action=2.0, features=features, parametrization="targets", noise_ratio=1e-2
    )
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed)
        pi.centres.copy_(1.5 * torch.randn(M, pi.input_dim, generator=g))
        pi.log_lengthscales.fill_(0.0)
        pi.targets.copy_(0.5 * torch.randn(M, 1, generator=g))
    return pi


def test_targets_are_the_pseudo_data_gp_mean():
    pi = _targets_policy()
    c, t = pi.centres.detach(), pi.targets.detach()
    K = torch.exp(-0.5 * torch.cdist(c, c) ** 2)
    w = torch.linalg.solve(K + 1e-2 * torch.eye(6), t)
    torch.testing.assert_close(pi.basis_weights().detach(), w)
    # the network interpolates its pseudo-targets up to the noise ratio
    torch.testing.assert_close(pi.network(c).detach(), K @ w)
    assert (pi.network(c).detach() - t).abs().max() < 0.05
    assert {n for n, _ in pi.named_parameters()} == {"centres", "log_lengthscales", "targets"}
    assert pi.num_parameters == RBFPolicy(4, 1, 6).num_parameters
    assert "targets" in repr(pi)


@pytest.mark.parametrize("features", [None, AngleFeatures([1], replace=True)])
def test_targets_policy_exact_mc_and_gradients(features, x4):
    pi = _targets_policy(features)
    p = pi.predict(x4)
    s = x4.sample(N_MC if features is None else 10)
    if features is None:  # with features the network's input is moment matched (above)
        assert_prediction_matches_samples(p, s, pi(s))
    (p.mean.sum() + p.cov.sum() + p.cross_cov.sum()).backward()
    for name, prm in pi.named_parameters():
        assert prm.grad is not None and torch.isfinite(prm.grad).all(), name
        assert prm.grad.abs().max() > 0, name


def test_targets_gradcheck():
    m = torch.tensor([0.2, -0.1], dtype=torch.float64)
    S = torch.tensor([[0.3, 0.1], [0.1, 0.2]], dtype=torch.float64)

    def f(c, ll, t):
        pi = RBFPolicy(2, 1, 3, max_action=1.5, parametrization="targets", noise_ratio=0.1)
        with torch.no_grad():
            pi.centres.copy_(c)
            pi.log_lengthscales.copy_(ll)
            pi.targets.copy_(t)
        del pi.centres, pi.log_lengthscales, pi.targets
        pi.centres, pi.log_lengthscales, pi.targets = c, ll, t
        p = pi.predict(Gaussian(m, S))
        return p.mean, p.cov, p.cross_cov

    g = torch.Generator().manual_seed(1)
    c = torch.randn(3, 2, generator=g, dtype=torch.float64).requires_grad_()
    ll = torch.tensor([-0.2, 0.3], dtype=torch.float64, requires_grad=True)
    t = torch.randn(3, 1, generator=g, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(f, (c, ll, t))


def test_bad_parametrization():
    with pytest.raises(ValueError, match="parametrization"):
        RBFPolicy(4, 1, 5, parametrization="alphas")
    with pytest.raises(ValueError, match="noise_ratio"):
        RBFPolicy(4, 1, 5, parametrization="targets", noise_ratio=0.0)


# -- parameters and initialisation -------------------------------------------------------
def test_parameter_counts():
    # the paper: 50 bases on the compass gait's 4-D state, 1 action: 305 parameters
    assert RBFPolicy(4, 1, 50, 20.0).num_parameters == 50 * 4 + 50 + 4 == 254
    paper = RBFPolicy(4, 1, 50, 20.0, features=AngleFeatures([0], replace=True))
    assert paper.input_dim == 5
    assert paper.num_parameters == 50 * 5 + 50 + 5 == 305
    assert LinearPolicy(4, 1, 20.0).num_parameters == 5
    # fixed features (buffers) are not parameters
    lin = LinearFeatures(torch.ones(2, 4))
    assert RBFPolicy(4, 1, 10, features=lin).num_parameters == 10 * 2 + 10 + 2


def test_init_random_is_standard_normal_and_seeded():
    a = RBFPolicy(4, 2, 500, 1.0, generator=torch.Generator().manual_seed(5))
    b = RBFPolicy(4, 2, 500, 1.0, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(a.centres, b.centres)
    theta = torch.cat([p.detach().flatten() for p in a.parameters()])
    assert abs(theta.mean().item()) < 0.1 and abs(theta.std().item() - 1) < 0.1


def test_init_from_states():
    pi = RBFPolicy(4, 1, 20, 20.0, features=AngleFeatures([0], replace=True))
    x0 = Gaussian(torch.tensor([-0.36, 0.23, 0.0, -0.8]), 1e-4 * torch.eye(4))
    pi.init_from_states(x0, generator=torch.Generator().manual_seed(0), lengthscales=0.5)
    c = pi.centres.detach()
    assert c.shape == (20, 5)
    # centres are features of states near the mean: [q_r, dq_l, dq_r, sin q_l, cos q_l]
    torch.testing.assert_close(c.mean(0), pi.features.points(x0.mean), atol=0.02, rtol=0)
    torch.testing.assert_close(pi.lengthscales, torch.full((5,), 0.5))
    assert pi.weights.detach().std() < 0.3
    states = torch.randn(7, 4)
    pi.init_from_states(states, generator=torch.Generator().manual_seed(0))
    rows = pi.features.points(states)
    assert all((rows - ci).abs().sum(-1).min() < 1e-12 for ci in pi.centres.detach())


def test_policy_interface():
    for pi in (LinearPolicy(3, 1), RBFPolicy(3, 1, 5, 1.0)):
        assert isinstance(pi, Policy) and isinstance(pi, PolicyLike)
        assert isinstance(pi.predict(Gaussian(torch.zeros(3), torch.eye(3))), Prediction)
        assert pi(torch.zeros(5, 3)).shape == (5, 1)


def test_bad_inputs(x4):
    pi = RBFPolicy(4, 1, 5, 1.0)
    with pytest.raises(ValueError, match="state_dim 4"):
        pi.predict(Gaussian(torch.zeros(3), torch.eye(3)))
    with pytest.raises(ValueError, match="state_dim 4"):
        pi(torch.zeros(2, 3))
    with pytest.raises(TypeError, match="Gaussian"):
        pi.predict(torch.zeros(4))
    with pytest.raises(TypeError, match="dtype"):
        pi.predict(Gaussian(torch.zeros(4, dtype=torch.float32), torch.eye(4, dtype=torch.float32)))
    with pytest.raises(ValueError, match="positive"):
        RBFPolicy(4, 1, 5, -1.0)
    with pytest.raises(ValueError, match="shape"):
        LinearPolicy(4, 2, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="num_basis"):
        RBFPolicy(4, 1, 0)
    with pytest.raises(ValueError, match="state_dim"):
        LinearPolicy(0, 1)
    with pytest.raises(TypeError, match="FeatureMap"):
        RBFPolicy(4, 1, 5, features=lambda x: x)
    with pytest.raises(ValueError, match="out of range"):
        RBFPolicy(4, 1, 5, features=AngleFeatures([4]))
    with pytest.raises(TypeError, match="Gaussian or a Prediction"):
        saturate(torch.zeros(2), 1.0)
    with pytest.raises(TypeError, match="max_action"):
        saturate_points(torch.zeros(2), None)
    with pytest.raises(ValueError, match="`n x 4`"):
        pi.init_from_states(torch.zeros(3, 2))


def test_draw_states_from_a_mixture_takes_turns():
    from torchpilco.policies.rbf import draw_states

    x = Gaussian(torch.tensor([[-5.0, 0.0], [5.0, 0.0]]), 1e-6 * torch.eye(2).expand(2, 2, 2))
    c = draw_states(x, 7, 2, generator=torch.Generator().manual_seed(0))
    assert c.shape == (7, 2)
    assert (c[:, 0] < 0).sum() == 4 and (c[:, 0] > 0).sum() == 3
    with pytest.raises(ValueError, match="Gaussian"):
        draw_states(Gaussian(torch.zeros(2, 2, 2), torch.eye(2).expand(2, 2, 2, 2)), 3, 2)
