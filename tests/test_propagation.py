"""The three propagators against Monte Carlo, gradients, memory-light backward."""

from __future__ import annotations

import pytest
import torch

import torchpilco as tp
from torchpilco.propagation import moment_matching as mmod
from torchpilco.propagation.moment_matching import PairMoments, _pair_moments_plain, se_moments
from torchpilco.testing import (
    PropagatorTestCase,
    assert_moments_close,
    correlated_covariance,
    make_toy_model,
    monte_carlo_moments,
)


class TestMomentMatching(PropagatorTestCase):
    def create_propagator(self):
        return tp.MomentMatching()


class TestParticleSampling(PropagatorTestCase):
    num_mc = 200_000
    extra_se = 1.0  # as many particles as Monte Carlo samples
    supports_batch = False  # a batch of particle clouds is one Particles, not a batch

    def create_propagator(self):
        return tp.ParticleSampling(num_particles=200_000, seed=3)


class TestLinearization(PropagatorTestCase):
    num_mc = 100_000
    matches_moments = False  # an approximation: checked against the exact moments below

    def create_propagator(self):
        return tp.Linearization()


class TestMomentMatchingLinearMean(TestMomentMatching):
    gp_mean = "linear"


class TestParticleSamplingLinearMean(TestParticleSampling):
    gp_mean = "linear"


class TestLinearizationLinearMean(TestLinearization):
    gp_mean = "linear"


@pytest.fixture(scope="module")
def model():
    torch.set_default_dtype(torch.float64)
    return make_toy_model(n=40, input_dim=5, output_dim=3, seed=1)


def _input(D: int, rho: float = 0.9, scale: float = 0.4) -> tp.Gaussian:
    m = 0.2 * torch.arange(D, dtype=torch.float64) - 0.3
    return tp.Gaussian(m, correlated_covariance(D, rho, scale))


def test_moment_matching_custom_function_equals_plain_autograd(model):
    x = _input(5)
    c = model.cache
    pred = tp.MomentMatching().predict(model, x)
    mu, cov, cross = se_moments(
        x.mean, x.cov, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK
    )
    torch.testing.assert_close(pred.mean, mu, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(pred.cov, cov, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(pred.cross_cov, cross, rtol=1e-12, atol=1e-12)
    # no gradient asked for above (a forward pass of the moments' own products only);
    # the forward pass that prepares the gradient's products gives the same moments
    xg = tp.Gaussian(x.mean.clone().requires_grad_(True), x.cov)
    predg = tp.MomentMatching().predict(model, xg)
    assert predg.cov.grad_fn is not None
    torch.testing.assert_close(predg.cov, pred.cov, rtol=1e-11, atol=1e-12)


def test_pair_moments_gradcheck(model):
    x = _input(5)
    c = model.cache
    m = x.mean.clone().requires_grad_(True)
    S = x.cov.clone().requires_grad_(True)

    def f(m_, S_):
        return PairMoments.apply(m_, S_, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK)

    assert torch.autograd.gradcheck(f, (m, S))


def test_moment_matching_gradcheck_all_outputs(model):
    x = _input(5)
    m = x.mean.clone().requires_grad_(True)
    S = x.cov.clone().requires_grad_(True)

    def f(m_, S_):
        p = tp.MomentMatching().predict(model, tp.Gaussian(m_, S_, validate=False))
        return p.mean, p.cov, p.cross_cov

    assert torch.autograd.gradcheck(f, (m, S))


def test_analytic_backward_equals_autograd_of_plain(model):
    x = _input(5)
    c = model.cache
    m = x.mean.clone().requires_grad_(True)
    S = x.cov.clone().requires_grad_(True)
    g = torch.Generator().manual_seed(0)
    W = torch.randn(3, 3, generator=g)
    w = torch.randn(3, generator=g)
    args = (c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK)
    E2a, tra = PairMoments.apply(m, S, *args)
    E2b, trb = _pair_moments_plain(m, 0.5 * (S + S.mT), *args)
    ga = torch.autograd.grad((E2a * W).sum() + (tra * w).sum(), (m, S))
    gb = torch.autograd.grad((E2b * W).sum() + (trb * w).sum(), (m, S))
    for a, b in zip(ga, gb, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11)


def test_moment_matching_many_outputs_strong_correlation():
    """A larger case: D~ = 6, E = 5, correlation 0.95, 10^6 Monte Carlo samples."""
    model = make_toy_model(n=50, input_dim=6, output_dim=5, seed=4)
    x = _input(6, rho=0.95, scale=0.5)
    pred = tp.MomentMatching().predict(model, x)
    ref = monte_carlo_moments(model, x, 1_000_000, seed=5)
    assert_moments_close(pred, ref)


def test_particles_converge_to_moment_matching(model):
    x = _input(5)
    exact = tp.MomentMatching().predict(model, x)
    errors = []
    for n in (1_000, 10_000, 100_000):
        errs = []
        for seed in range(3):
            p = tp.ParticleSampling(num_particles=n, seed=seed).predict(model, x)
            errs.append((p.cov - exact.cov).norm() + (p.mean - exact.mean).norm())
        errors.append(torch.stack(errs).mean())
    # the error shrinks roughly like 1 / sqrt(N): 10x more particles, ~3x smaller
    assert errors[1] < 0.6 * errors[0]
    assert errors[2] < 0.6 * errors[1]


def test_particles_reproducible_and_differentiable(model):
    x = _input(5)
    m = x.mean.clone().requires_grad_(True)
    prop = tp.ParticleSampling(num_particles=500, seed=7)
    a = prop.predict(model, tp.Gaussian(m, x.cov))
    b = prop.predict(model, tp.Gaussian(m, x.cov))
    torch.testing.assert_close(a.cov, b.cov, rtol=0, atol=0)
    (g,) = torch.autograd.grad(a.mean.sum(), m)
    assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_linearization_variance_too_small_for_curved_function(model):
    """Linearisation misses the curvature's contribution (paper Fig. 3)."""
    x = _input(5, scale=0.6)
    exact = tp.MomentMatching().predict(model, x)
    lin = tp.Linearization().predict(model, x)
    # the same order of magnitude, but not the same numbers
    assert not torch.allclose(lin.cov, exact.cov, rtol=0.05)
    # at a near-deterministic input all three agree
    x0 = tp.Gaussian(x.mean, 1e-8 * torch.eye(5))
    e0 = tp.MomentMatching().predict(model, x0)
    l0 = tp.Linearization().predict(model, x0)
    torch.testing.assert_close(e0.mean, l0.mean, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(e0.cov, l0.cov, rtol=1e-4, atol=1e-7)


def test_deterministic_input_gives_gp_posterior(model):
    pts = torch.tensor([[0.1, -0.2, 0.3, 0.0, 0.5]])
    mean, var = model.posterior(pts)
    x = tp.Gaussian(pts[0], torch.zeros(5, 5))
    pred = tp.MomentMatching().predict(model, x)
    torch.testing.assert_close(pred.mean, mean[0], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(pred.cov.diagonal(), var[0], rtol=1e-8, atol=1e-12)
    assert pred.cross_cov.abs().max() < 1e-12


def test_feature_subsets_match_monte_carlo():
    """Per-target input subsets (SIS): moment matching over the full input still exact."""
    g = torch.Generator().manual_seed(3)
    X = torch.randn(40, 5, generator=g)
    Y = torch.stack([torch.sin(X[:, 0]) + X[:, 1], torch.cos(X[:, 2] * X[:, 3])], -1)
    Y = Y + 0.1 * torch.randn(40, 2, generator=g)
    model = tp.GPDynamicsModel(X, Y, features=[[0, 1, 4], [2, 3]])
    model.fit(max_iter=60)
    c = model.cache
    assert (c.inv_lengthscale_sq[0, [2, 3]] == 0).all()
    assert (c.inv_lengthscale_sq[1, [0, 1, 4]] == 0).all()
    x = _input(5)
    pred = tp.MomentMatching().predict(model, x)
    assert_moments_close(pred, monte_carlo_moments(model, x, 1_000_000))


def test_feature_subsets_gradcheck():
    """Zero inverse length-scales keep the analytic gradient exact.

    A noisier, smaller model than above keeps ``beta`` small, so that finite
    differences of ``beta^T Q beta`` are not swamped by rounding.
    """
    g = torch.Generator().manual_seed(3)
    X = torch.randn(20, 5, generator=g)
    Y = torch.stack([torch.sin(X[:, 0]) + X[:, 1], torch.cos(X[:, 2] * X[:, 3])], -1)
    Y = Y + 0.3 * torch.randn(20, 2, generator=g)
    model = tp.GPDynamicsModel(X, Y, features=[[0, 1, 4], [2, 3]])
    model.fit(max_iter=60)
    x = _input(5)
    m = x.mean.clone().requires_grad_(True)
    S = x.cov.clone().requires_grad_(True)

    def f(m_, S_):
        p = tp.MomentMatching().predict(model, tp.Gaussian(m_, S_, validate=False))
        return p.mean, p.cov, p.cross_cov

    assert torch.autograd.gradcheck(f, (m, S))


def test_backward_keeps_no_pair_intermediates(model):
    """Without the cache only m, S and the model's tensors are saved: no `E x E x n x n` block."""
    x = _input(5)
    m = x.mean.clone().requires_grad_(True)
    c = model.cache
    out = PairMoments.apply(m, x.cov, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK, 0)
    saved = out[0].grad_fn.saved_tensors
    n = c.X.shape[0]
    largest = max(t.numel() for t in saved)
    assert largest <= c.iK.numel()  # the model's own iK, E x n x n; nothing per pair
    assert all(t.numel() < 3 * 3 * n * n for t in saved)
    assert out[0].grad_fn.cache is None


def test_kept_pair_products_give_the_same_gradients(model):
    """Keeping the pair products for the backward pass (cache_bytes) changes nothing but the speed."""
    x = _input(5)
    c = model.cache
    args = (c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK)
    g = torch.Generator().manual_seed(3)
    W, w = torch.randn(3, 3, generator=g), torch.randn(3, generator=g)
    grads, values = [], []
    # kept, recomputed, and recomputed after a forward pass told that no gradient would come
    for cache_bytes, needs_grad in ((0, True), (2**30, True), (2**30, False)):
        m = x.mean.clone().requires_grad_(True)
        S = x.cov.clone().requires_grad_(True)
        E2, tr = PairMoments.apply(m, S, *args, cache_bytes, needs_grad)
        assert (E2.grad_fn.cache is None) == (cache_bytes == 0 or not needs_grad)
        values.append((E2, tr))
        grads.append(torch.autograd.grad((E2 * W).sum() + (tr * w).sum(), (m, S)))
    for other in (1, 2):
        for a, b in zip(grads[0], grads[other], strict=True):
            torch.testing.assert_close(a, b, rtol=1e-13, atol=1e-15)
        for a, b in zip(values[0], values[other], strict=True):  # other sums' round-off
            torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-12)
    # too big for the budget: recomputed
    n = c.X.shape[0]
    budget = mmod._stats_bytes(1, 3, 5, n)
    E2, _ = PairMoments.apply(x.mean.requires_grad_(True), x.cov, *args, budget - 1)
    assert E2.grad_fn.cache is None
    E2, _ = PairMoments.apply(x.mean.requires_grad_(True), x.cov, *args, budget)
    assert E2.grad_fn.cache is not None


@pytest.mark.parametrize("cache_bytes", [0, 2**30], ids=["recompute", "cached"])
def test_pair_moments_batched_and_chunked_gradcheck(model, cache_bytes, monkeypatch):
    """A `2 x 2` batch in chunks of two `n x n` blocks (pairs and batch both split)."""
    from torchpilco.propagation import moment_matching as mmod

    n = model.cache.X.shape[0]
    monkeypatch.setattr(mmod, "_CHUNK_BYTES", 2 * 8 * n * n)
    c = model.cache
    x = _input(5, scale=0.3)
    shift = 0.3 * torch.tensor([[-1.0, 0.0], [0.5, 1.0]]).unsqueeze(-1)
    m = (x.mean + shift).requires_grad_(True)
    S = (torch.tensor([[1.0, 0.5], [2.0, 1.5]])[..., None, None] * x.cov).requires_grad_(True)

    def f(m_, S_):
        return PairMoments.apply(
            m_, S_, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK, cache_bytes
        )

    E2, tr = f(m, S)
    for i in range(2):
        for j in range(2):
            e, t = _pair_moments_plain(
                m[i, j], S[i, j], c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK
            )
            torch.testing.assert_close(E2[i, j], e, rtol=1e-12, atol=1e-13)
            torch.testing.assert_close(tr[i, j], t, rtol=1e-12, atol=1e-13)
    assert torch.autograd.gradcheck(f, (m, S))
    # one covariance for a batch of means (broadcast): gradients summed back to its shape
    S1 = x.cov.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (m, S1))


def test_batched_rollout_with_rbf_policy_equals_one_at_a_time():
    """A mixture p(x_0) through GP, angle features and an RBF policy, vectorised."""
    from torchpilco.features.augmentation import AngleAugmentation

    g = torch.Generator().manual_seed(0)
    X = torch.randn(40, 6, generator=g)
    Y = 0.1 * torch.stack([torch.sin(X[:, 0] + X[:, 3]), X[:, 1] * X[:, 2], torch.cos(X[:, 5])], -1)
    dyn = tp.GPDynamicsModel(X, Y)
    dyn.fit(max_iter=30)
    aug = AngleAugmentation(3, [1])  # z = [x0, theta, x2, sin, cos]
    policy = tp.RBFPolicy(
        3, 1, 10, max_action=2.0, generator=g, features=tp.features.AngleFeatures([1], replace=True)
    )
    m0 = torch.tensor([[0.0, 3.0, 0.1], [0.2, -1.0, 0.0], [0.1, 0.5, -0.3]])
    S0 = torch.stack([correlated_covariance(3, 0.3, 0.2 + 0.1 * k) for k in range(3)])
    for prop in (tp.MomentMatching(), tp.MomentMatching(cache_bytes=0), tp.Linearization()):
        states = prop.rollout(dyn, policy, tp.Gaussian(m0, S0), 5, aug, [0, 1, 2])
        J = sum(s.mean.sum() + s.var.sum() for s in states)
        grads = torch.autograd.grad(J, list(policy.parameters()))
        total = [torch.zeros_like(p) for p in policy.parameters()]
        for k in range(3):
            one = prop.rollout(dyn, policy, tp.Gaussian(m0[k], S0[k]), 5, aug, [0, 1, 2])
            # batched and single products round differently (1e-16 in the policy's
            # moments); this rollout amplifies that to about 1e-10 (measured)
            for a, b in zip(states, one, strict=True):
                torch.testing.assert_close(a.mean[k], b.mean, rtol=1e-8, atol=1e-10)
                torch.testing.assert_close(a.cov[k], b.cov, rtol=1e-8, atol=1e-10)
            Jk = sum(s.mean.sum() + s.var.sum() for s in one)
            for t, gk in zip(
                total, torch.autograd.grad(Jk, list(policy.parameters())), strict=True
            ):
                t += gk
        for a, b in zip(grads, total, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)


class _ConstantPolicy(torch.nn.Module):
    """u = a constant (learnable): enough to exercise step/rollout here."""

    def __init__(self, value: float):
        super().__init__()
        self.u = torch.nn.Parameter(torch.tensor([value]))

    def forward(self, x):
        return self.u.expand(*x.shape[:-1], 1)

    def predict(self, x):
        return tp.Prediction(
            self.u, torch.zeros(1, 1, dtype=x.dtype), torch.zeros(x.dim, 1, dtype=x.dtype)
        )


@pytest.mark.parametrize(
    "prop",
    [tp.MomentMatching(), tp.Linearization(), tp.ParticleSampling(num_particles=20_000, seed=0)],
    ids=["mm", "lin", "particles"],
)
def test_rollout_shapes_and_gradients(model, prop):
    # model inputs: 4 states + 1 control; targets: only 3 outputs here, so use D = 3 + 2 dims?
    g = torch.Generator().manual_seed(2)
    X = torch.randn(30, 4, generator=g)
    Y = 0.1 * torch.stack([torch.sin(X[:, 0] + X[:, 3]), X[:, 1] * X[:, 2], torch.cos(X[:, 2])], -1)
    dyn = tp.GPDynamicsModel(X, Y)
    dyn.fit(max_iter=40)
    policy = _ConstantPolicy(0.3)
    x0 = tp.Gaussian(torch.zeros(3), 0.01 * torch.eye(3))
    states = prop.rollout(dyn, policy, x0, horizon=5)
    assert len(states) == 6
    for s in states:
        assert s.mean.shape == (3,) and s.cov.shape == (3, 3)
        assert torch.linalg.eigvalsh(s.cov).min() > -1e-10
    (grad,) = torch.autograd.grad(states[-1].mean.sum() + states[-1].cov.trace(), policy.u)
    assert torch.isfinite(grad).all() and grad.abs() > 0


def test_rollout_moment_matching_agrees_with_particles_over_steps():
    g = torch.Generator().manual_seed(2)
    X = torch.randn(40, 3, generator=g)
    Y = 0.2 * torch.stack([torch.sin(2 * X[:, 0]) + X[:, 2], torch.cos(X[:, 1] + X[:, 0])], -1)
    dyn = tp.GPDynamicsModel(X, Y)
    dyn.fit(max_iter=40)
    policy = _ConstantPolicy(0.2)
    x0 = tp.Gaussian(torch.tensor([0.1, -0.1]), 0.02 * torch.eye(2))
    mm = tp.MomentMatching().rollout(dyn, policy, x0, 4)
    pa = tp.ParticleSampling(num_particles=200_000, seed=1).rollout(dyn, policy, x0, 4)
    # one step is exact; later steps differ only by the Gaussian approximation
    torch.testing.assert_close(mm[1].mean, pa[1].mean, atol=5e-3, rtol=0)
    torch.testing.assert_close(mm[1].cov, pa[1].cov, atol=2e-3, rtol=0)
    torch.testing.assert_close(mm[4].mean, pa[4].mean, atol=5e-2, rtol=0)


def test_mixture_moments_match_monte_carlo():
    means = torch.tensor([[-1.0, 0.5], [0.5, 0.0], [2.0, -1.0]])
    covs = torch.stack([correlated_covariance(2, r, 0.3) for r in (0.5, -0.2, 0.8)])
    mix = tp.distributions.mixture_moments(tp.Gaussian(means, covs))
    g = torch.Generator().manual_seed(0)
    N = 1_000_000
    comp = tp.Gaussian(means, covs).sample(N // 3, generator=g).reshape(-1, 2)  # equal weights
    torch.testing.assert_close(mix.mean, comp.mean(0), rtol=0, atol=5e-3)
    torch.testing.assert_close(mix.cov, torch.cov(comp.T), rtol=0, atol=1e-2)
    one = tp.Gaussian(means[0], covs[0])
    assert tp.distributions.mixture_moments(one) is one


def test_cache_bytes_must_be_non_negative():
    with pytest.raises(ValueError, match="cache_bytes"):
        tp.MomentMatching(cache_bytes=-1)


def _saved_bytes(fn):
    """Bytes of the distinct storages autograd saves for the backward pass of ``fn()``."""
    seen: dict[int, int] = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = fn()
    return out, sum(seen.values())


def test_particle_rollout_recomputes_within_its_memory_budget():
    """Recomputed steps (cache_bytes=0) give the same values and gradients as kept
    ones, and autograd keeps far less for them."""
    g = torch.Generator().manual_seed(4)
    X = torch.randn(300, 4, generator=g)
    Y = 0.1 * torch.stack([torch.sin(X[:, 0] + X[:, 3]), X[:, 1] * X[:, 2], torch.cos(X[:, 2])], -1)
    dyn = tp.GPDynamicsModel(X, Y)
    dyn.fit(max_iter=20)
    policy = tp.RBFPolicy(3, 1, 10, max_action=1.0, generator=g)
    x0 = tp.Gaussian(torch.zeros(3), 0.01 * torch.eye(3))
    cost = tp.SaturatingCost(torch.zeros(3), torch.eye(3))
    results = {}
    for name, prop in [
        ("keep", tp.ParticleSampling(50, seed=2)),
        ("recompute", tp.ParticleSampling(50, seed=2, cache_bytes=0)),
    ]:
        assert prop._recompute(dyn, 20) == (name == "recompute")

        def J(prop=prop):
            return sum(cost.expected(s).mean for s in prop.rollout(dyn, policy, x0, 20))

        policy.zero_grad()
        value, saved = _saved_bytes(J)
        value.backward()
        grads = [p.grad.clone() for p in policy.parameters()]
        results[name] = (value.detach(), grads, saved)
    (v0, g0, s0), (v1, g1, s1) = results["keep"], results["recompute"]
    torch.testing.assert_close(v0, v1, rtol=1e-12, atol=0)
    for a, b in zip(g0, g1, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    # kept: at least the `E x N x n` kernel values of every step; recomputed: particles only
    assert s0 > 20 * 8 * 3 * 50 * 300
    assert s1 < s0 / 20
    # no graph, nothing to recompute
    with torch.no_grad():
        assert not tp.ParticleSampling(50, cache_bytes=0)._recompute(dyn, 20)
    with pytest.raises(ValueError, match="cache_bytes"):
        tp.ParticleSampling(50, cache_bytes=-1)


# --------------------------------------------------------------------------------------
# likelihood-ratio and total-propagation gradients of the particle objective
# --------------------------------------------------------------------------------------
def _noisy_loop(T: int = 3):
    """A GP of noisy toy dynamics (x in R^2, u in R), an RBF policy and a cost: the
    particles' steps have a spread of about 0.3, so that LR gradients are usable."""
    g = torch.Generator().manual_seed(5)
    X = torch.randn(60, 3, generator=g)
    Y = 0.5 * torch.stack([torch.sin(X[:, 0] + X[:, 2]), torch.cos(X[:, 1]) * X[:, 2]], -1)
    dyn = tp.GPDynamicsModel(X, Y + 0.3 * torch.randn(Y.shape, generator=g))
    dyn.fit(max_iter=30)
    policy = tp.RBFPolicy(2, 1, 5, max_action=1.0, generator=g)
    x0 = tp.Gaussian(torch.tensor([0.2, -0.1]), 0.05 * torch.eye(2))
    cost = tp.SaturatingCost(torch.tensor([1.0, 0.0]), torch.eye(2))

    def gradient(prop):
        policy.zero_grad()
        states = prop.rollout(dyn, policy, x0, T)
        J = torch.stack([cost.expected(s).mean for s in states]).mean()
        J.backward()
        return J.detach(), torch.cat([p.grad.reshape(-1) for p in policy.parameters()])

    return dyn, policy, x0, cost, gradient


def test_likelihood_ratio_and_total_propagation_gradients_are_unbiased():
    """Over many seeds, the LR and TP estimates average to the pathwise (RP) one: all
    three estimate the gradient of the expected objective."""
    *_, gradient = _noisy_loop()
    est = {}
    for name in ("reparameterization", "likelihood_ratio", "total_propagation"):
        G = torch.stack(
            [
                gradient(tp.ParticleSampling(100, seed=s, gradient=name, observation_noise=True))[1]
                for s in range(150)
            ]
        )
        est[name] = (G.mean(0), G.std(0) / G.shape[0] ** 0.5)
    m0, se0 = est["reparameterization"]
    assert (m0.abs() > 5 * se0).sum() >= 5  # a test with power: a gradient to agree with
    for name in ("likelihood_ratio", "total_propagation"):
        m, se = est[name]
        z = (m - m0) / torch.sqrt(se**2 + se0**2)
        assert z.abs().max() < 4.5, (name, z)
    # TP leans on the lower-variance estimator: no noisier than RP here
    assert est["total_propagation"][1].square().sum() <= 1.5 * se0.square().sum()


def test_total_propagation_reads_each_particles_cost_to_go():
    """The tape holds dJ/dc_i c_i per step (here c_i / (N (T+1))); the sampling
    nodes see the sums over later steps."""
    dyn, policy, x0, cost, _ = _noisy_loop()
    N, T = 20, 3
    prop = tp.ParticleSampling(N, seed=1, gradient="total_propagation")
    states = prop.rollout(dyn, policy, x0, T)
    assert [s.tape.step for s in states] == list(range(T + 1))
    assert len({id(s.tape.tape) for s in states}) == 1
    J = torch.stack([cost.expected(s).mean for s in states]).mean()
    tape = states[0].tape.tape
    c = torch.stack([cost(s.samples.detach()) for s in states])  # (T+1) x N
    for _ in range(2):  # a second backward pass over the same graph overwrites, not adds
        J.backward(retain_graph=True)
        for t in range(1, T + 1):  # (x_0 does not depend on the policy: nothing noted)
            torch.testing.assert_close(tape.to_go(t), c[t:].sum(0) / (N * (T + 1)))
    assert tape.to_go(T + 1) is None
    # features of the particles keep the tape, so that costs on them are noted too
    from torchpilco.features.augmentation import AngleAugmentation

    assert AngleAugmentation(2, [1])(states[2]).tape is states[2].tape
    assert states[2].marginal([0]).tape is states[2].tape


def test_mix_is_an_inverse_variance_average():
    from torchpilco.propagation.particles import _mix

    g = torch.Generator().manual_seed(0)
    rp = torch.randn(1000, 3, generator=g)
    lr = 3.0 * torch.randn(1000, 3, generator=g) + 1.0
    k = rp.var(0) / (rp.var(0) + lr.var(0))
    torch.testing.assert_close(_mix(rp, lr), rp + k * (lr - rp))
    const = torch.ones(1000, 3)  # a zero-variance RP estimate is kept as it is
    torch.testing.assert_close(_mix(const, lr), const)
    huge = rp.clone()
    huge[0] = float("inf")  # an exploded RP estimate gives way to LR
    torch.testing.assert_close(_mix(huge, lr), lr)
    bad = lr.clone()
    bad[0] = float("inf")
    torch.testing.assert_close(_mix(rp, bad), rp)


def test_total_propagation_recomputed_steps_equal_kept_ones():
    *_, gradient = _noisy_loop(T=4)
    J0, g0 = gradient(tp.ParticleSampling(30, seed=3, gradient="total_propagation"))
    J1, g1 = gradient(tp.ParticleSampling(30, seed=3, gradient="total_propagation", cache_bytes=0))
    torch.testing.assert_close(J0, J1, rtol=1e-12, atol=0)
    torch.testing.assert_close(g0, g1, rtol=1e-9, atol=1e-12)


def test_fresh_random_numbers_and_bad_options():
    dyn, policy, x0, cost, gradient = _noisy_loop()
    crn = tp.ParticleSampling(30, seed=3)
    fresh = tp.ParticleSampling(30, seed=3, common_random_numbers=False)
    with torch.no_grad():
        a, b = crn.rollout(dyn, policy, x0, 2), crn.rollout(dyn, policy, x0, 2)
        c, d = fresh.rollout(dyn, policy, x0, 2), fresh.rollout(dyn, policy, x0, 2)
    torch.testing.assert_close(a[-1].samples, b[-1].samples, rtol=0, atol=0)
    torch.testing.assert_close(c[-1].samples, a[-1].samples, rtol=0, atol=0)  # same seed first
    assert not torch.equal(c[-1].samples, d[-1].samples)
    assert "total_propagation" in repr(tp.ParticleSampling(5, gradient="total_propagation"))
    with pytest.raises(ValueError, match="gradient must be one of"):
        tp.ParticleSampling(5, gradient="pathwise")
    batch = tp.Gaussian(torch.zeros(2, 2), 0.05 * torch.eye(2).expand(2, 2, 2))
    with pytest.raises(ValueError, match="one state distribution"):
        tp.ParticleSampling(5, gradient="likelihood_ratio").rollout(dyn, policy, batch, 1)


def _absolute_target_model():
    """States `3` with a control `1`; target 2 is the next value itself (no GP sees x_2)."""
    g = torch.Generator().manual_seed(5)
    X = torch.randn(40, 4, generator=g)
    Y = torch.stack(
        [0.2 * torch.sin(X[:, 0] + X[:, 3]), 0.1 * X[:, 1] * X[:, 0], torch.cos(X[:, 0] - X[:, 1])],
        -1,
    )
    features = [[0, 1, 3]] * 3  # x_2 is an output of the last step, not an input
    dyn = tp.GPDynamicsModel(X, Y, features=features, absolute_targets=[2])
    dyn.fit(max_iter=40)
    return dyn


def test_absolute_targets_step_matches_monte_carlo():
    # x' = K x + Delta, K = diag(1, 1, 0): the step's moments are exact for a Gaussian x
    dyn = _absolute_target_model()
    assert dyn.absolute_targets == (2,)
    torch.testing.assert_close(dyn.carry(), torch.tensor([1.0, 1.0, 0.0]))
    policy = _ConstantPolicy(0.3)
    x = tp.Gaussian(torch.tensor([0.1, -0.2, 5.0]), correlated_covariance(3, 0.5, 0.3))
    nxt = tp.MomentMatching().step(dyn, policy, x)
    # Monte Carlo of the same step: x, the GP's predictive sample at [x; u], K x + Delta
    g = torch.Generator().manual_seed(0)
    N = 400_000
    with torch.no_grad():
        xs = x.sample(N, generator=g)
        fm, fv = dyn.posterior(torch.cat([xs, torch.full((N, 1), 0.3)], -1))
        d = fm + fv.sqrt() * torch.randn(N, 3, generator=g)
        ys = torch.cat([xs[:, :2], torch.zeros(N, 1)], -1) + d
    mc = ys.mean(0)
    se = ys.std(0) / N**0.5
    assert ((nxt.mean - mc).abs() <= 5 * se).all(), (nxt.mean, mc)
    yc = ys - mc
    terms = yc.unsqueeze(-1) * yc.unsqueeze(-2)
    cov, cov_se = terms.mean(0), terms.std(0) / N**0.5
    assert ((nxt.cov - cov).abs() <= 5 * cov_se + 1e-9).all(), (nxt.cov, cov)
    # x_2's old value (5.0) does not leak into the next state
    assert abs(nxt.mean[2].item() - 5.0) > 1.0
    # the particles take the same step, and linearisation keeps K x (its mean is the GP's at m)
    pa = tp.ParticleSampling(num_particles=200_000, seed=1).step(dyn, policy, x)
    torch.testing.assert_close(pa.mean, nxt.mean, atol=5e-3, rtol=0)
    torch.testing.assert_close(pa.cov, nxt.cov, atol=5e-3, rtol=0)
    lin = tp.Linearization().step(dyn, policy, x)
    fm0, _ = dyn.posterior(torch.cat([x.mean, torch.tensor([0.3])])[None])
    torch.testing.assert_close(lin.mean, dyn.carry() * x.mean + fm0[0])


def test_absolute_targets_rollout_gradcheck():
    dyn = _absolute_target_model()
    x0 = tp.Gaussian(torch.tensor([0.1, -0.2, 0.0]), 0.01 * torch.eye(3))

    def objective(u):
        class P(torch.nn.Module):
            def forward(self, x):
                return u.expand(*x.shape[:-1], 1)

            def predict(self, x):
                return tp.Prediction(u, torch.zeros(1, 1), torch.zeros(x.dim, 1))

        states = tp.MomentMatching().rollout(dyn, P(), x0, 3)
        return states[-1].mean.sum() + states[-1].cov.sum()

    assert torch.autograd.gradcheck(objective, (torch.tensor([0.2], requires_grad=True),))


def test_absolute_targets_are_checked():
    X, Y = torch.randn(10, 3), torch.randn(10, 2)
    with pytest.raises(ValueError, match="absolute_targets must lie in"):
        tp.GPDynamicsModel(X, Y, absolute_targets=[2])
    with pytest.raises(TypeError, match="absolute_targets must be target indices"):
        tp.GPDynamicsModel(X, Y, absolute_targets=[0.5])  # type: ignore[list-item]
    assert tp.GPDynamicsModel(X, Y).carry() is None


# -- a population of policies (CMA-ES) -------------------------------------------------------
def test_population_rollout_is_each_members_rollout():
    """Member p's particles are ``rollout``'s with its parameters: same start, same draws."""
    from torch.func import functional_call

    from torchpilco.features.augmentation import AngleAugmentation

    g = torch.Generator().manual_seed(1)
    aug = AngleAugmentation(3, [1])  # z = [x0, theta, x2, sin, cos]
    X = torch.randn(40, 6, generator=g)  # [z; u]
    Y = torch.stack([0.2 * torch.sin(X[:, 0] + X[:, 5]), 0.1 * X[:, 3], torch.cos(X[:, 4])], -1)
    # observation noise keeps the GP well conditioned (round-off stays near 1e-15)
    Y = Y + 0.01 * torch.randn(Y.shape, generator=g)
    # x' = K x + Delta with K = diag(1, 1, 0): the carry too
    dyn = tp.GPDynamicsModel(X, Y, features=[[0, 1, 3, 4, 5]] * 3, absolute_targets=[2])
    dyn.fit(max_iter=20)
    policy = tp.RBFPolicy(3, 1, 6, max_action=2.0, generator=g)
    names = [n for n, _ in policy.named_parameters()]
    P = 3
    params = {
        n: p.detach() + 0.3 * torch.randn(P, *p.shape, generator=g)
        for n, p in policy.named_parameters()
        if n != "log_lengthscales"  # a parameter left out keeps its value in every member
    }
    x0 = tp.Gaussian(torch.tensor([0.1, 0.5, -0.2]), 0.01 * torch.eye(3))
    for prop in (tp.ParticleSampling(7, seed=3), tp.ParticleSampling(7, observation_noise=True)):
        states = prop.population_rollout(dyn, policy, params, x0, 4, aug, [0, 1, 2])
        assert len(states) == 5 and states[-1].shape == (P, 7, 3)
        assert not states[-1].requires_grad
        for k in range(P):
            member = {n: params[n][k] for n in names if n in params}
            one = prop.rollout(
                dyn, lambda z, m=member: functional_call(policy, m, (z,)), x0, 4, aug, [0, 1, 2]
            )
            # the GP's variance at a batch of 21 and of 7 points rounds apart by about
            # 5e-13; its square root, the draws' scale, turns that into 1e-10 (measured)
            for a, b in zip(states, one, strict=True):
                torch.testing.assert_close(a[k], b.samples.detach(), rtol=1e-8, atol=1e-9)
    # Particles as the start are used as they are
    start = tp.Particles(x0.sample(5, generator=g))
    states = tp.ParticleSampling(5).population_rollout(
        dyn, policy, params, start, 2, aug, [0, 1, 2]
    )
    torch.testing.assert_close(states[0][1], start.samples)


def test_population_rollout_rejects_bad_members():
    dyn = _absolute_target_model()
    policy = tp.RBFPolicy(3, 1, 4, max_action=2.0)
    x0 = tp.Gaussian(torch.zeros(3), 0.01 * torch.eye(3))
    prop = tp.ParticleSampling(5)
    c = policy.centres.detach()
    with pytest.raises(ValueError, match="empty"):
        prop.population_rollout(dyn, policy, {}, x0, 2)
    with pytest.raises(ValueError, match="not parameters of the policy"):
        prop.population_rollout(dyn, policy, {"centers": c[None]}, x0, 2)
    with pytest.raises(ValueError, match="different leading sizes"):
        w = policy.weights.detach()
        prop.population_rollout(
            dyn, policy, {"centres": c[None], "weights": w.expand(2, -1, -1)}, x0, 2
        )
    with pytest.raises(ValueError, match=r"not S x \(4, 3\)"):
        prop.population_rollout(dyn, policy, {"centres": c[None, :2]}, x0, 2)
    with pytest.raises(ValueError, match="one Gaussian"):
        mix = tp.Gaussian(torch.zeros(2, 3), 0.01 * torch.eye(3).expand(2, 3, 3))
        prop.population_rollout(dyn, policy, {"centres": c[None]}, mix, 2)
    with pytest.raises(ValueError, match="non-negative"):
        prop.population_rollout(dyn, policy, {"centres": c[None]}, x0, -1)


def test_population_benchmark_runs_and_agrees(benchmark_script):
    """benchmarks/population.py: the population and one-by-one rollouts agree at round-off."""
    mod = benchmark_script("population")
    r = mod.measure(2, 30, particles=4, members=3, repeats=1)
    assert r["diff_1"] < 1e-10 and r["together"] > 0 and r["one_by_one"] > 0


def test_propagation_floor_benchmark_times_every_part(benchmark_script):
    """benchmarks/propagation.py's floor: Q's exponent, exponentials and products, timed."""
    mod = benchmark_script("propagation")
    r = mod.floor_worker(2, 30, repeats=1)
    assert r["exps_per_step"] == 3 * 30 * 30  # E(E+1)/2 pairs of n x n
    assert all(r[k] > 0 for k in ("exponent", "exp", "products", "total"))


# -- the linear prior mean ------------------------------------------------------------------
def test_linear_mean_moment_matching_gradcheck():
    model = make_toy_model(n=15, input_dim=3, output_dim=2, seed=4, mean="linear")
    x = _input(3, rho=0.6, scale=0.3)
    assert model.linear_mean is not None

    def f(m, S):
        p = tp.MomentMatching().predict(model, tp.Gaussian(m, 0.5 * (S + S.mT), validate=False))
        return p.mean, p.cov, p.cross_cov

    m = x.mean.clone().requires_grad_(True)
    S = x.cov.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (m, S))


def test_linear_mean_feature_subsets_match_monte_carlo():
    g = torch.Generator().manual_seed(2)
    X = torch.randn(30, 4, generator=g, dtype=torch.float64)
    Y = torch.stack([X[:, 0] - 0.5 * X[:, 3] + torch.sin(X[:, 1]), 0.8 * X[:, 2]], -1)
    model = tp.GPDynamicsModel(X, Y, features=[[0, 1, 3], [2]], mean="linear")
    model.fit(max_iter=40)
    x = _input(4, rho=0.7, scale=0.5)
    pred = tp.MomentMatching().predict(model, x)
    assert_moments_close(pred, monte_carlo_moments(model, x, 1_000_000))


def test_linear_mean_linearization_jacobian_is_autograds():
    from torchpilco.propagation.linearization import posterior_mean_jacobian

    model = make_toy_model(n=20, input_dim=4, output_dim=3, seed=5, mean="linear")
    x = torch.tensor([0.2, -0.1, 0.4, 0.0], dtype=torch.float64)
    mean, jac, var = posterior_mean_jacobian(model, x)
    want = torch.autograd.functional.jacobian(lambda v: model.posterior(v[None])[0][0], x)
    torch.testing.assert_close(jac, want)
    m_ref, v_ref = model.posterior(x[None])
    torch.testing.assert_close(mean, m_ref[0])
    torch.testing.assert_close(var, v_ref[0])
