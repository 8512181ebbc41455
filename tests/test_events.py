"""Tests of the event-input GP (torchpilco.models.events) on a toy hybrid system.

The system: ``x' = x - 0.1 + 0.01 u`` (a drift down and a weak action), except where the
guard ``g(x) = x`` crosses zero within the period (``0 < x <= 0.1 - 0.01 u``), where the
state jumps up to ``1 + x'``, the bounce of a ball that hits the floor.
"""

from __future__ import annotations

import pytest
import torch

import torchpilco as tp
from torchpilco.models.events import EventGPDynamicsModel, insert_event
from torchpilco.models.gp_dynamics import GPDynamicsModel


def _step(x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`n` states and actions to the `n` next states and events."""
    flow = x - 0.1 + 0.01 * u
    event = (x > 0) & (flow <= 0)
    return torch.where(event, 1.0 + flow, flow), event.to(x.dtype)


def _guard(x: torch.Tensor) -> torch.Tensor:
    return x[..., 0]


def _data(n: int = 120, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g) * 1.4 - 0.2
    # the narrow band that holds the events, sampled densely enough to learn it
    x[: n // 4] = torch.rand(n // 4, generator=g) * 0.1 + 0.001
    u = torch.rand(n, generator=g) * 2 - 1
    x1, e = _step(x, u)
    inputs = torch.stack([x, e, u], -1)
    return inputs, (x1 - x).unsqueeze(-1)


@pytest.fixture(scope="module")
def fitted():
    torch.set_default_dtype(torch.float64)
    X, Y = _data()
    model = EventGPDynamicsModel(X, Y, guard=_guard, event_dim=1)
    model.fit(max_iter=100)
    plain = GPDynamicsModel(X[:, [0, 2]], Y)
    plain.fit(max_iter=100)
    return model, plain


def _test_points(n: int = 400):
    g = torch.Generator().manual_seed(1)
    x = torch.rand(n, generator=g) * 1.2 - 0.1
    u = torch.rand(n, generator=g) * 2 - 1
    # keep away from the band's edges, where a period's event is a matter of 1e-3
    flow = x - 0.1 + 0.01 * u
    keep = ((x.abs() > 0.01) & (flow.abs() > 0.01)).nonzero().squeeze(-1)
    return x[keep], u[keep]


def test_events_follow_the_guard_at_the_no_event_prediction(fitted):
    """Steps 1-3: ``e = 1`` where ``g(x) > 0 >= g(x + Delta_0)``, as in the system."""
    model, _ = fitted
    x, u = _test_points()
    _, true_e = _step(x, u)
    e = model.events(torch.stack([x, u], -1))
    assert true_e.sum() > 20
    assert torch.equal(e, true_e)
    # step 1 takes the GPs' mean alone: the posterior's mean, to the bit
    zeu = insert_event(torch.stack([x, u], -1), torch.zeros_like(x), 1)
    assert torch.equal(model._gp_mean(zeu), model._gp_posterior(zeu)[0])


def test_posterior_with_the_event_decided_equals_the_posterior_given_it(fitted):
    model, _ = fitted
    x, u = _test_points()
    _, true_e = _step(x, u)
    zu = torch.stack([x, u], -1)
    m1, v1 = model.posterior(zu)
    m2, v2 = model.posterior(insert_event(zu, true_e, 1))
    torch.testing.assert_close(m1, m2, rtol=0, atol=0)
    torch.testing.assert_close(v1, v2, rtol=0, atol=0)


def test_the_event_input_resolves_the_jump(fitted):
    """With the event as an input the GP predicts the bounce; over ``[x; u]`` alone it
    smooths the jump into its neighbourhood."""
    model, plain = fitted
    x, u = _test_points()
    x1, _ = _step(x, u)
    target = (x1 - x).unsqueeze(-1)
    zu = torch.stack([x, u], -1)
    err_event = (model.posterior(zu)[0] - target).abs().max()
    err_plain = (plain.posterior(zu)[0] - target).abs().max()
    assert err_event < 0.05
    assert err_plain > 0.3


def test_particles_propagate_it_and_the_gradient_flows(fitted):
    """A particle rollout through the bounce: the means match the system's, from a start
    above the floor, and the policy's parameters get a finite, non-zero gradient."""
    model, _ = fitted
    policy = tp.LinearPolicy(1, 1)
    with torch.no_grad():
        policy.weight.fill_(0.5)
        policy.bias.fill_(0.2)
    x0 = tp.Gaussian(torch.tensor([0.35]), torch.tensor([[1e-6]]))
    prop = tp.ParticleSampling(num_particles=50, seed=0)
    states = prop.rollout(model, policy, x0, 8)
    x = x0.mean.clone()
    for s in states[1:]:
        u = (0.5 * x + 0.2).detach()
        x, _ = _step(x, u)
        assert s.mean.item() == pytest.approx(x.item(), abs=0.05)
    assert states[-1].mean.item() > 0.5  # it bounced
    loss = sum(s.mean.sum() for s in states[1:])
    (grad,) = torch.autograd.grad(loss, [policy.weight])
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_moment_matching_refuses_it_and_linearization_runs(fitted):
    model, _ = fitted
    zu = tp.Gaussian(torch.tensor([0.3, 0.0]), 1e-4 * torch.eye(2))
    with pytest.raises(TypeError, match="points only"):
        tp.MomentMatching().predict(model, zu)
    policy = tp.LinearPolicy(1, 1)
    x0 = tp.Gaussian(torch.tensor([0.35]), torch.tensor([[1e-6]]))
    states = tp.Linearization().rollout(model, policy, x0, 5)
    assert all(torch.isfinite(s.mean).all() for s in states)


def test_bad_inputs_are_named():
    X, Y = _data(20)
    with pytest.raises(ValueError, match="event_dim"):
        EventGPDynamicsModel(X, Y, guard=_guard, event_dim=2)  # the action's column
    with pytest.raises(ValueError, match="event_dim"):
        EventGPDynamicsModel(X, Y, guard=_guard, event_dim=0)  # the state's
    with pytest.raises(TypeError, match="guard"):
        EventGPDynamicsModel(X, Y, guard=None, event_dim=1)  # type: ignore[arg-type]
    bad = X.clone()
    bad[0, 1] = 0.5
    with pytest.raises(ValueError, match="0 or 1"):
        EventGPDynamicsModel(bad, Y, guard=_guard, event_dim=1)
    model = EventGPDynamicsModel(X, Y, guard=_guard, event_dim=1)
    assert (model.input_dim, model.gp_input_dim) == (2, 3)
    with pytest.raises(ValueError, match=r"`m x 2` \(\[z; u\]\) or `m x 3`"):
        model.posterior(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="0 or 1"):
        model.set_train_data(bad, Y)
    assert torch.equal(model.train_inputs, X)  # refused before the data changed
    with pytest.raises(ValueError, match="new data must be"):
        model.set_train_data(X[:, :2], Y)
