"""Tests of the compass gait experiment (paper Sec. III-A; torchpilco.experiments.compass_gait)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any

import numpy as np
import pytest
import torch

from torchpilco.distributions import Gaussian, Particles
from torchpilco.experiments import compass_gait as cg
from torchpilco.experiments import success_interval
from torchpilco.experiments.compass_gait import (
    CompassGaitConfig,
    evaluate_policy,
    make_cost,
    make_env,
    parse_seeds,
    run,
    run_study,
)
from torchpilco.pilco import checkpoint_name


def _tiny(tmp_path, **kw) -> CompassGaitConfig:
    return CompassGaitConfig(out=str(tmp_path / "run"), smoke=True, progress=False, **kw)


# -- the initial state and the reference walker ----------------------------------------------


def test_initial_state_allows_an_uphill_walk():
    """From starts drawn from p(x_0) a hand-made feedback law walks >= 10 steps, >= 3 m uphill.

    (The docs measure all 10 test starts: 9 succeed; here the first three, for speed.)
    """
    cfg = CompassGaitConfig(test_starts=3, success_min=3)
    res = evaluate_policy(None, cfg, swing_torque=cg.reference_controller)
    assert res["successes"] == 3, res
    assert min(res["steps"]) >= 10 and min(res["distance"]) >= 3.0 and not any(res["fell"])
    assert res["success_interval"] == list(success_interval(3, 3))  # 3 of 3: still >= 0.44
    assert res["success_interval"][0] == pytest.approx(0.4385, abs=1e-4)


def test_left_right_wrapper_has_the_stance_swing_physics():
    """Left/right observations with the torque following the swing leg: the same walk as the
    stance/swing env; the env's own left/right mode (torque on the same leg) differs."""
    walks = {}
    for coords, follow in (("left_right", True), ("stance_swing", True), ("left_right", False)):
        cfg = CompassGaitConfig(coordinates=coords, torque_follows_swing=follow)
        env = make_env(cfg)
        walks[coords, follow] = cg.walk(
            env, None, 2.0, seed=3, swing_torque=cg.reference_controller
        )
    a, b, c = walks["left_right", True], walks["stance_swing", True], walks["left_right", False]
    np.testing.assert_allclose(a["states_stance_swing"], b["states_stance_swing"], atol=1e-12)
    assert a["num_steps"] >= 2 and list(a["stance"]) == list(b["stance"])
    # the observations are the left/right relabelling of the stance/swing state
    from walkers.compass_gait import stance_swing_to_left_right

    for x, y, st in zip(a["states"], a["states_stance_swing"], a["stance"], strict=True):
        np.testing.assert_allclose(x, stance_swing_to_left_right(y, str(st)), atol=1e-12)
    n = min(len(a["states"]), len(c["states"]))
    assert np.abs(a["states"][:n] - c["states"][:n]).max() > 1e-3


def test_paper_mean_falls_backwards():
    """math.md's reading of the paper's mean: the walker falls backwards, whatever the torque."""
    from walkers.compass_gait import CompassGaitParams, swing_dynamics

    y = np.array(cg.PAPER_INITIAL_MEAN)
    acc = [swing_dynamics(y, u, CompassGaitParams())[2] for u in np.linspace(-20, 20, 41)]
    assert max(acc) < -4.0


# -- the cost -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("coordinates", "variant", "velocity_term"),
    [
        ("left_right", "height", "soft_or"),
        ("left_right", "height_velocity", "soft_or"),
        ("left_right", "height_velocity", "stance_weighted"),
        ("stance_swing", "height", "soft_or"),
        ("stance_swing", "height_velocity", "soft_or"),
    ],
)
def test_cost_expectation_is_exact(coordinates, variant, velocity_term):
    """E[c] and var[c] under a Gaussian state against Monte Carlo (5 standard errors)."""
    cfg = CompassGaitConfig(coordinates=coordinates, cost=variant, velocity_term=velocity_term)
    cost = make_cost(cfg)
    g = torch.Generator().manual_seed(1)
    mean = torch.tensor([-0.1, 0.2, 0.8, -1.0])
    A = torch.randn(4, 4, generator=g)
    cov = 0.05 * A @ A.mT + torch.diag(torch.tensor([0.02, 0.03, 0.3, 0.4]))
    x = Gaussian(mean, cov)
    ec = cost.expected(x)
    n = 400_000
    c = cost(x.sample(n, generator=g))
    se_mean = c.std() / math.sqrt(n)
    assert abs(ec.mean - c.mean()) < 5 * se_mean
    # var[c]: the standard error of the sample variance from the fourth central moment
    d = c - c.mean()
    se_var = ((d**4).mean() - c.var() ** 2).clamp_min(0).sqrt() / math.sqrt(n)
    assert abs(ec.var - c.var()) < 5 * se_var + 1e-12
    # particles: the sample mean and the unbiased sample variance
    p = Particles(x.sample(500, generator=g))
    ep = cost.expected(p)
    vals = cost(p.samples)
    assert torch.allclose(ep.mean, vals.mean()) and torch.allclose(ep.var, vals.var())


def test_stance_weighted_velocity_term():
    """The stance-weighted term is the product form it expands from, lies in [0, 1], and
    gives nothing to a swing leg that swings back past the vertical next to the stance leg."""
    cfg = CompassGaitConfig(velocity_term="stance_weighted", velocity_weight=1.0)
    cost = make_cost(cfg)
    x = torch.randn(2000, 4) * torch.tensor([0.5, 0.5, 2.0, 2.0])
    ql, qr, dl, dr = x.unbind(-1)

    def g(q, a):
        return torch.exp(-(q**2) / (2 * a**2))

    c_h = (1 - g(ql, cfg.height_width)) * (1 - g(qr, cfg.height_width))
    b = cfg.velocity_width
    r_l = g(ql, cfg.velocity_window) * torch.exp(-((dl - cfg.target_speed) ** 2) / (2 * b**2))
    r_r = g(qr, cfg.velocity_window) * torch.exp(-((dr - cfg.target_speed) ** 2) / (2 * b**2))
    s = cfg.stance_width
    c_v = 1 - r_l * (1 - g(qr, s)) - r_r * (1 - g(ql, s))
    torch.testing.assert_close(cost(x), 0.5 * (c_h + c_v))
    assert cost(x).min() >= 0 and cost(x).max() <= 1
    # both legs vertical, the "swing" one moving at v*: full velocity cost
    both = torch.tensor([0.0, 0.0, 0.0, cfg.target_speed])
    assert cost(both).item() == pytest.approx(0.5 * 1.0)
    soft_or = make_cost(CompassGaitConfig(velocity_weight=1.0))
    assert soft_or(both).item() == pytest.approx(0.0)
    with pytest.raises(ValueError, match="velocity_term"):
        CompassGaitConfig(velocity_term="magic").validate()


@pytest.mark.parametrize("parametrization", ["weights", "targets"])
def test_mirror_policy_is_symmetric_and_exact(parametrization):
    from torchpilco.distributions import Prediction
    from torchpilco.propagation.moment_matching import se_moments
    from torchpilco.testing import assert_prediction_matches_samples

    g = torch.Generator().manual_seed(3)
    pi = cg.MirrorRBFPolicy(8, 20.0, generator=g, parametrization=parametrization).double()
    with torch.no_grad():
        pi.centres.mul_(0.5)
        pi.log_lengthscales.fill_(0.0)
        (pi.weights if parametrization == "weights" else pi.targets).mul_(0.3)
    x = torch.randn(50, 4, dtype=torch.float64, generator=g)
    torch.testing.assert_close(pi(x[:, list(cg.MIRROR)]), -pi(x))
    assert pi.num_parameters == 8 * 4 + 8 + 2
    c, w, inv_l2 = pi._full()

    def network(y):  # u' before the saturation, `... x 1`
        return torch.exp(-0.5 * (((y.unsqueeze(-2) - c) ** 2) * inv_l2).sum(-1)) @ w

    if parametrization == "targets":  # the network interpolates its pseudo-targets
        assert (network(pi.centres) - pi.targets).abs().max() < 1e-2
    # the network's moments are exact (the saturation after it is PILCO's Gaussian
    # approximation, tested with the policies)
    s = Gaussian(
        torch.tensor([-0.3, 0.2, 1.0, -0.5], dtype=torch.float64),
        0.05 * torch.eye(4, dtype=torch.float64),
    )
    one = torch.ones(1, dtype=torch.float64)
    mean, cov, cross = se_moments(s.mean, s.cov, c, w.mT, inv_l2.unsqueeze(0), one, None)
    samples = s.sample(400_000, generator=g)
    with torch.no_grad():
        assert_prediction_matches_samples(Prediction(mean, cov, cross), samples, network(samples))
    p = pi.predict(s)
    (p.mean.sum() + p.cov.sum()).backward()
    assert all(torch.isfinite(q.grad).all() and q.grad.abs().max() > 0 for q in pi.parameters())
    # a batch of states (a mixture p(x_0)) in one call, as one at a time
    sb = Gaussian(torch.stack([s.mean, -s.mean]), torch.stack([s.cov, 2 * s.cov]))
    pb = pi.predict(sb)
    assert pb.mean.shape == (2, 1) and pb.cross_cov.shape == (2, 4, 1)
    p1 = pi.predict(Gaussian(sb.mean[1], sb.cov[1]))
    for a, b in zip((pb.mean, pb.cov, pb.cross_cov), (p1.mean, p1.cov, p1.cross_cov), strict=True):
        torch.testing.assert_close(a[1], b, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="parametrization"):
        cg.MirrorRBFPolicy(4, parametrization="alphas")


def test_mirror_policy_init_from_states():
    pi = cg.MirrorRBFPolicy(6, parametrization="targets").double()
    x0 = Gaussian(
        torch.tensor([-0.36, 0.23, 1.5, -0.8], dtype=torch.float64),
        1e-4 * torch.eye(4, dtype=torch.float64),
    )
    pi.init_from_states(x0, generator=torch.Generator().manual_seed(0), lengthscales=[0.5, 2.0])
    torch.testing.assert_close(pi.centres.mean(0), x0.mean, atol=0.02, rtol=0)
    torch.testing.assert_close(pi.log_lengthscales.exp(), torch.tensor([0.5, 2.0]).double())
    assert pi.targets.abs().max() < 0.5
    states = torch.randn(3, 4, dtype=torch.float64)
    pi.init_from_states(states, generator=torch.Generator().manual_seed(0))
    assert all((states - c).abs().sum(-1).min() < 1e-12 for c in pi.centres.detach())
    with pytest.raises(ValueError, match="states must be"):
        pi.init_from_states(torch.randn(3, 5))


def test_mirror_policy_init_random_is_its_construction_draw():
    """init_random redraws every parameter as the constructor does (restart_from="random")."""
    a = cg.MirrorRBFPolicy(6, generator=torch.Generator().manual_seed(4)).double()
    b = cg.MirrorRBFPolicy(6, generator=torch.Generator().manual_seed(5)).double()
    b.init_random(torch.Generator().manual_seed(4))
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q)
    learner = cg.make_learner(CompassGaitConfig(restart_from="random", restarts=1, progress=False))
    assert learner.config.restart_from == "random" and learner.config.restarts == 1


def test_cost_values_and_shape():
    """The cost lies in [0, 1]; it is 0 for an upright stance leg walking at v*."""
    for coordinates in ("left_right", "stance_swing"):
        cfg = CompassGaitConfig(coordinates=coordinates)
        cost = make_cost(cfg)
        x = torch.randn(1000, 4) * torch.tensor([0.5, 0.5, 2.0, 2.0])
        c = cost(x)
        assert c.shape == (1000,) and (c >= 0).all() and (c <= 1).all()
        upright = torch.tensor([[0.0, 0.3, cfg.target_speed, -2.0]])
        assert cost(upright).item() < 1e-12
    h = make_cost(CompassGaitConfig(cost="height"))
    # left/right "soft or": either leg vertical gives zero height cost
    assert h(torch.tensor([[0.0, 0.4, 0, 0], [0.4, 0.0, 0, 0]])).abs().max() < 1e-12


def test_step_costs_pay_one_per_missing_step_and_the_success_rule():
    """A walk that ended early pays 1 for every step left; the trajectory cost is their
    mean; a walk succeeds with no fall, enough steps and enough distance."""
    cfg = CompassGaitConfig()
    cost = make_cost(cfg)
    states = np.random.default_rng(0).normal(0, 0.3, size=(4, 4))
    c = cg.step_costs(cost, states, 6)
    assert c.shape == (7,) and np.all(c[4:] == 1.0)
    np.testing.assert_allclose(c[:4], cost(torch.as_tensor(states)).numpy(), rtol=1e-15)
    assert cg.trajectory_cost(cost, states, 6) == pytest.approx(c.mean(), rel=1e-14)
    assert cg.step_costs(cost, states, 2).shape == (3,)  # longer trajectories are cut
    ok = {"fell": False, "num_steps": cfg.success_steps, "distance": cfg.success_distance}
    assert cg.walk_succeeded(ok, cfg)
    for bad in ({"fell": True}, {"num_steps": cfg.success_steps - 1}, {"distance": 2.99}):
        assert not cg.walk_succeeded({**ok, **bad}, cfg)


# -- configuration --------------------------------------------------------------------------


def test_parse_seeds_and_bad_config():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("0-2,7,2") == [0, 1, 2, 7]
    assert parse_seeds([4, 1]) == [4, 1]
    for bad in ("", "3-1", "a", "1,-2"):
        with pytest.raises(ValueError):
            parse_seeds(bad)
    for field, value in (
        ("propagator", "exact"),
        ("coordinates", "polar"),
        ("cost", "speed"),
        ("dt", 0.0),
        ("initial_mean", (0.0, 1.0)),
        ("success_min", 11),
        ("backend", "slurm"),
        ("particle_gradient", "pathwise"),
        ("initial_horizon_seconds", -1.0),
        ("horizon_increment_seconds", 0.04),
        ("trial_extra_seconds", -1.0),
        ("start_states_from", "worst_trial"),
        ("search_initial_var", -1e-3),
        ("max_data_seconds", -1.0),
        ("restart_from", "elsewhere"),
        ("max_data_seconds", math.inf),
        ("initial_random_torque", 0.0),
        ("initial_random_torque", 25.0),
        ("initial_random_hold_seconds", -0.1),
        ("gp_mean", "constant"),
    ):
        with pytest.raises(ValueError, match=field):
            CompassGaitConfig(**{field: value}).validate()
    with pytest.raises(ValueError, match="needs propagator='particles'"):
        CompassGaitConfig(optimizer="cmaes").validate()
    prop = cg.make_learner(
        CompassGaitConfig(propagator="particles", fresh_random_numbers=True, progress=False)
    ).propagator
    assert not prop.common_random_numbers
    with pytest.raises(ValueError, match="backend"):
        run_study(CompassGaitConfig(), [0], backend="slurm")


def test_particle_gradient_setting_reaches_the_learner():
    """``particle_gradient`` gives the learner that estimator, fresh random numbers and
    an optimiser that keeps its last point; the default keeps the pathwise gradient."""
    cfg = CompassGaitConfig(
        propagator="particles", particle_gradient="total_propagation", optimizer="adam"
    )
    learner = cg.make_learner(cfg)
    assert learner.propagator.gradient == "total_propagation"
    assert not learner.propagator.common_random_numbers
    assert learner.config.keep == "last" and learner.config.optimizer == "adam"
    default = cg.make_learner(CompassGaitConfig(propagator="particles"))
    assert default.propagator.gradient == "reparameterization"
    assert default.propagator.common_random_numbers and default.config.keep == "best"


def test_growing_horizon_and_exploration_settings_reach_the_learner():
    """``initial_horizon_seconds``, ``horizon_increment_seconds`` and
    ``trial_extra_seconds`` become the learner's first horizon, its step and the
    trials' extra steps in control periods; ``horizon_seconds`` stays the most;
    ``exploration`` is the objective's ``b``."""
    cfg = CompassGaitConfig(
        horizon_seconds=5.0, initial_horizon_seconds=2.0, horizon_increment_seconds=1.0
    )
    learner = cg.make_learner(cfg)
    assert (learner.horizon, learner.max_horizon) == (20, 50)
    assert learner.config.horizon_increment == 10
    fixed = cg.make_learner(CompassGaitConfig(horizon_seconds=5.0))
    assert fixed.horizon == fixed.max_horizon == 50 and fixed.config.horizon_increment == 0
    assert fixed.config.trial_extra_steps == 0
    longer = cg.make_learner(CompassGaitConfig(trial_extra_seconds=1.5))
    assert longer.config.trial_extra_steps == 15
    latest = CompassGaitConfig(
        propagator="particles", start_states=2, start_states_from="longest_trial"
    )
    assert cg.make_learner(latest).config.start_states_from == "longest_trial"
    assert fixed.config.exploration == 0.0
    assert cg.make_learner(CompassGaitConfig(exploration=-0.2)).config.exploration == -0.2
    # the random torques' bound, as the fraction of the actuator's 20 N m
    assert fixed.config.random_action_scale == 1.0
    weak = cg.make_learner(CompassGaitConfig(initial_random_torque=5.0, progress=False))
    assert weak.config.random_action_scale == 0.25
    weak.initial_data()
    assert 0 < max(e.actions.abs().max() for e in weak.episodes) <= 5.0
    # a torque held over control periods: 0 (the default) draws every period
    assert fixed.config.random_action_hold == 1
    held = cg.make_learner(CompassGaitConfig(initial_random_hold_seconds=0.3, progress=False))
    assert held.config.random_action_hold == 3
    # the GP's prior mean
    assert fixed.config.gp_mean == "zero"
    assert cg.make_learner(CompassGaitConfig(gp_mean="linear")).config.gp_mean == "linear"


def test_search_initial_var_widens_only_the_objectives_start():
    """``search_initial_var`` is ``p(x_0)``'s variance in the search's objective; the
    env's starts (random rollouts, trials, the success test) keep ``initial_var``."""
    for velocity_term in ("soft_or", "hip_speed"):
        base = CompassGaitConfig(velocity_term=velocity_term)
        wide = dataclasses.replace(base, search_initial_var=1e-3)
        a, b = cg.make_learner(base), cg.make_learner(wide)
        assert a.search_initial_state is a.initial_state
        torch.testing.assert_close(b.search_initial_state.mean, a.initial_state.mean)
        # every entry of the start scales with the variance, v_hip's included
        torch.testing.assert_close(b.search_initial_state.cov, 10.0 * a.initial_state.cov)
        # the trials' start (and the recorded predictions') stays the narrow one
        torch.testing.assert_close(b.initial_state.cov, a.initial_state.cov)
        np.testing.assert_array_equal(b.env.unwrapped.initial_cov, 1e-4 * np.eye(4))
    assert cg.make_learner(CompassGaitConfig(search_initial_var=0.0)).initial_state.cov[
        0, 0
    ].item() == pytest.approx(1e-4)
    # search_components: K narrow Gaussians at means drawn from the wide one
    cfg = CompassGaitConfig(velocity_term="hip_speed", search_initial_var=1e-3, search_components=3)
    learner = cg.make_learner(cfg)
    mix = learner.search_initial_state
    assert learner.initial_state.mean.shape == (5,)
    assert mix.mean.shape == (3, 5) and mix.cov.shape == (3, 5, 5)
    for k in range(3):
        at = dataclasses.replace(cfg, initial_mean=tuple(mix.mean[k, :4].tolist()))
        one = cg.initial_state(at)  # v_hip's moments at that component's mean
        torch.testing.assert_close(mix.mean[k], one.mean)
        torch.testing.assert_close(mix.cov[k], one.cov)
    torch.testing.assert_close(cg.search_state(cfg).mean, mix.mean)  # drawn once, seeded
    many = cg.search_state(dataclasses.replace(cfg, velocity_term="soft_or", search_components=400))
    spread = many.mean.var(0)
    assert ((spread / 1e-3 - 1).abs() < 0.25).all()  # 400 draws: about 7% standard error
    for bad in (dict(search_components=-1), dict(search_components=2)):
        with pytest.raises(ValueError, match="search_components"):
            CompassGaitConfig(**bad).validate()
    with pytest.raises(ValueError, match="search_components"):
        CompassGaitConfig(
            propagator="particles", search_initial_var=1e-3, search_components=2
        ).validate()


def test_toe_off_impulse_speeds_up_the_hand_made_walk():
    """``toe_off_impulse`` reaches the walker: with a 3 N s push-off at every heel strike
    the hand-made walker covers more ground in the 10 s test (3.21 against 4.61 m here)."""
    walked = {}
    for P in (0.0, 3.0):
        cfg = CompassGaitConfig(coordinates="stance_swing", toe_off_impulse=P)
        assert cg.make_env(cfg).unwrapped.params.toe_off_impulse == P
        test = cg.evaluate_policy(None, cfg, swing_torque=cg.reference_controller)
        walked[P] = float(np.mean(test["distance"]))
        assert test["successes"] >= 8
    assert walked[3.0] > walked[0.0] + 1.0


def test_guard_feature_marks_the_heel_strikes():
    # z = [x; g] with g the guard one period ahead: its sign tells the transitions of the
    # reference walk that contain a heel strike from the rest, the guard now does not
    cfg = CompassGaitConfig(coordinates="stance_swing", guard_feature=True)
    env = make_env(cfg)
    aug = cg.guard_augmentation(env.params.gamma, cfg.dt)
    g, now, strike = [], [], []
    for seed in range(5):
        w = cg.walk(env, None, 5.0, seed=seed, swing_torque=cg.reference_controller)
        x = torch.as_tensor(w["states_stance_swing"])[:-1]
        z = aug(x)
        torch.testing.assert_close(z[:, :4], x)
        g.append(z[:, 4])
        now.append(2 * env.params.gamma - x[:, 0] - x[:, 1])
        strike.append(torch.as_tensor(np.diff(w["steps"]) > 0))
    g, now, strike = torch.cat(g), torch.cat(now), torch.cat(strike)
    assert int(strike.sum()) >= 30
    assert ((g < 0) == strike).double().mean() > 0.95
    best_now = max(((now < t) == strike).double().mean() for t in np.linspace(-0.5, 1.0, 151))
    assert best_now < 0.9
    # the learner's GP sees [x; g; u], the policy the state only
    learner = cg.make_learner(cfg)
    learner.initial_data()
    X, _ = learner.dataset()
    assert X.shape[1] == 6 and learner.policy_dims == [0, 1, 2, 3]
    torch.testing.assert_close(X[:, 4], aug.points(X[:, :4])[:, 4])
    # left/right states give the same guard (q_l + q_r = th_st + th_sw, whichever leg
    # stands); so do their mirror images, and entries after the four (v_hip) do not count
    lr = cg.walk(
        make_env(CompassGaitConfig()), None, 5.0, seed=0, swing_torque=cg.reference_controller
    )
    ss = torch.as_tensor(lr["states_stance_swing"])
    x_lr = torch.as_tensor(lr["states"])
    assert set(lr["stance"]) == {"left", "right"}
    torch.testing.assert_close(aug.points(x_lr)[:, 4], aug.points(ss)[:, 4])
    torch.testing.assert_close(aug.points(x_lr[:, list(cg.MIRROR)])[:, 4], aug.points(x_lr)[:, 4])
    aug5 = cg.guard_augmentation(env.params.gamma, cfg.dt, state_dim=5)
    x5 = torch.cat([x_lr, torch.randn(len(x_lr), 1)], -1)
    torch.testing.assert_close(aug5.points(x5), torch.cat([x5, aug.points(x_lr)[:, 4:]], -1))
    with pytest.raises(ValueError, match="state_dim"):
        cg.guard_augmentation(env.params.gamma, cfg.dt, state_dim=3)


def test_env_of_config():
    env = make_env(CompassGaitConfig(coordinates="stance_swing", dt=0.1))
    obs, info = env.reset(seed=0)
    assert env.dt == 0.1 and info["stance"] == "left"
    assert np.allclose(obs, cg.INITIAL_MEAN, atol=0.05)


def test_double_support_setting_reaches_the_walker_and_the_test():
    """``double_support=True`` gives the walker its rests; the success test counts the
    starts that end standing. A constant torque of -5 N m on the swing leg stops every
    start within 10 s with it, and makes every start fall without it."""
    cfg = CompassGaitConfig.from_preset("walk", test_starts=3, double_support=True)
    assert make_env(cfg).unwrapped.params.double_support
    assert not make_env(CompassGaitConfig.from_preset("walk")).unwrapped.params.double_support
    stopped = evaluate_policy(None, cfg, swing_torque=lambda y: -5.0)
    assert stopped["rests"] == 3 and stopped["at_rest"] == [True] * 3
    heights = np.array(stopped["final_hip_height"])
    assert stopped["stands"] == int(np.sum(heights >= cfg.stand_height))
    tall = evaluate_policy(
        None, dataclasses.replace(cfg, stand_height=0.5), swing_torque=lambda y: -5.0
    )
    assert tall["stands"] == 3 and np.all(heights < 1.0)
    assert not any(stopped["fell"]) and stopped["final_hip_velocity"] == [0.0] * 3
    plain = evaluate_policy(
        None, dataclasses.replace(cfg, double_support=False), swing_torque=lambda y: -5.0
    )
    assert plain["rests"] == 0 and all(plain["fell"])


def test_goal_stand_counts_the_upright_rests_as_successes():
    """``goal="stand"`` (Fig. 4's stop): a test start succeeds when it ends at rest with
    the hip at least ``stand_height`` high and has not fallen; ``"walk"`` keeps the
    10 steps and 3 m. The stand needs the walker that can rest."""
    cfg = CompassGaitConfig.from_preset("walk", test_starts=3, double_support=True)
    walks = evaluate_policy(None, cfg, swing_torque=lambda y: -5.0)
    heights = np.array(walks["final_hip_height"])
    assert walks["successes"] == 0 and walks["rests"] == 3  # rests, no walk
    for stand_height in (0.5, float(np.median(heights)), 1.01):
        stand = dataclasses.replace(cfg, goal="stand", stand_height=stand_height)
        res = evaluate_policy(None, stand, swing_torque=lambda y: -5.0)
        assert res["successes"] == res["stands"] == int(np.sum(heights >= stand_height))
        assert res["success"] == [bool(h >= stand_height) for h in heights]
        assert res["solved"] == (res["successes"] >= stand.effective().success_min)
    w = {"fell": False, "at_rest": True, "final_hip_height": 1.0, "num_steps": 0, "distance": 0}
    stand = dataclasses.replace(cfg, goal="stand")
    assert cg.walk_succeeded(w, stand) and not cg.walk_succeeded(w, cfg)
    assert not cg.walk_succeeded({**w, "fell": True}, stand)
    assert not cg.walk_succeeded({**w, "at_rest": False}, stand)
    assert not cg.walk_succeeded({**w, "final_hip_height": 0.9}, stand)
    walked = {**w, "at_rest": False, "num_steps": 10, "distance": 3.0}
    assert cg.walk_succeeded(walked, cfg) and not cg.walk_succeeded(walked, stand)
    with pytest.raises(ValueError, match="goal='stand' needs double_support"):
        dataclasses.replace(cfg, goal="stand", double_support=False).validate()
    with pytest.raises(ValueError, match="goal must be 'walk' or 'stand'"):
        dataclasses.replace(cfg, goal="sit").validate()


# -- runs -----------------------------------------------------------------------------------


@pytest.mark.parametrize("propagator", ["moment_matching", "linearization", "particles"])
def test_smoke_run_with_the_guard_feature(tmp_path, propagator):
    res = run(
        _tiny(
            tmp_path,
            coordinates="stance_swing",
            guard_feature=True,
            propagator=propagator,
            recording="none",
        )
    )
    assert res.records and np.isfinite(res.records[-1]["predicted_cost"])


def test_a_wall_time_limit_stops_the_run_before_an_iteration_it_cannot_finish(
    tmp_path, monkeypatch
):
    """``max_wall_seconds``: the run stops when an iteration as long as the last one would end
    past the limit, writes its outputs as after any run and says why; ``resume`` goes on."""
    import types

    ticks = iter(range(0, 10**6, 10))  # a clock that moves 10 s at every reading
    monkeypatch.setattr(cg, "time", types.SimpleNamespace(perf_counter=lambda: next(ticks)))
    with pytest.raises(ValueError, match="max_wall_seconds"):
        _tiny(tmp_path, max_wall_seconds=-1.0).validate()
    # readings: start 0, set-up done 10, check 20 (<= 50: go on); after iteration 1 it took
    # 20 s and 40 s have passed, and 40 + 20 > 50: stop before iteration 2
    res = run(_tiny(tmp_path, iterations=2, stop_when_solved=False, recording="none",
                    max_wall_seconds=50.0))  # fmt: skip
    out = tmp_path / "run"
    assert res.learner.iteration == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stopped_by_wall_time"] is True and summary["iterations"] == 1
    for name in ("learning_curve.png", "gait.png", "checkpoint.pt"):
        assert (out / name).stat().st_size > 0, name
    # resume: a limit of its own, so the second iteration runs
    res2 = run(_tiny(tmp_path, iterations=2, stop_when_solved=False, recording="none",
                     max_wall_seconds=50.0, resume=True))  # fmt: skip
    assert res2.learner.iteration == 2
    assert res2.summary["stopped_by_wall_time"] is False
    # a limit already spent at the start runs no iteration
    res3 = run(_tiny(tmp_path / "b", iterations=2, stop_when_solved=False, recording="none",
                     max_wall_seconds=5.0))  # fmt: skip
    assert res3.learner.iteration == 0 and res3.summary["stopped_by_wall_time"] is True
    # phases share the run's limit: 80 s leave the second phase 10 s, spent before it starts
    phases = "1:search_components=2 search_initial_var=1e-3; :search_components=0"
    res4 = run(_tiny(tmp_path / "c", iterations=2, stop_when_solved=False, recording="none",
                     phases=phases, max_wall_seconds=80.0))  # fmt: skip
    assert [r["iteration"] for r in res4.records] == [1]
    assert res4.summary["stopped_by_wall_time"] is True
    assert [p["phase"] for p in res4.summary["phases"]] == [1, 2]


def test_smoke_run_writes_outputs_and_resumes(tmp_path):
    """A tiny run writes both PNGs, the recording and the checkpoint; resume continues it."""
    cfg = _tiny(tmp_path, iterations=1, stop_when_solved=False)
    res = run(cfg)
    out = tmp_path / "run"
    assert res.summary["policy_parameters"] == res.learner.policy.num_parameters
    for name in (
        "config.json",
        "learning_curve.png",
        "gait.png",
        "run.rrd",
        "checkpoint.pt",
        "summary.json",
    ):
        assert (out / name).exists() and (out / name).stat().st_size > 0, name
    # the settings that ran, written at the start: the summary's too
    saved = json.loads((out / "config.json").read_text())
    assert saved == json.loads((out / "summary.json").read_text())["config"]
    assert res.learner.iteration == 1
    s1 = json.loads((out / "summary.json").read_text())
    assert len(s1["learning_curve"]["data_seconds"]) == 2  # 0 s (random policy) + 1 iteration
    assert "test" in res.records[0] and len(res.records[0]["test"]["success"]) == 2
    # resume: one more iteration on top of the checkpoint, the first one kept
    res2 = run(_tiny(tmp_path, iterations=2, stop_when_solved=False, resume=True))
    assert res2.learner.iteration == 2
    assert res2.records[0]["data_seconds"] == res.records[0]["data_seconds"]
    assert res2.records[0]["episode_seed"] == res.records[0]["episode_seed"]
    assert torch.equal(res2.learner.episodes[0].states, res.learner.episodes[0].states)
    s2 = json.loads((out / "summary.json").read_text())
    assert len(s2["learning_curve"]["data_seconds"]) == 3
    # the recording (rewritten on resume) holds, per iteration, the walker's geometry and the
    # predicted state distribution against the actual trajectory; its entity paths are
    # stored as plain strings in the .rrd file
    data = (out / "run.rrd").read_bytes()
    for k in (1, 2):
        for entity in ("walker/world/left_leg", "walker/world/right_leg", "state/q_l/mean",
                       "state/q_l/upper", "state/q_l/actual", "cost/predicted"):  # fmt: skip
            assert f"iterations/{k:03d}/{entity}".encode() in data, (k, entity)
    assert b"learning_curve/predicted" in data


def test_branch_goes_on_from_a_kept_checkpoint(tmp_path):
    """``keep_checkpoints`` then ``branch``: a run with other settings (particles, the guard
    input) goes on from the first run's first iteration, with its data and curve."""
    src = run(_tiny(tmp_path, iterations=2, stop_when_solved=False, recording="none",
                    keep_checkpoints=True))  # fmt: skip
    kept = tmp_path / "run" / checkpoint_name(1)
    assert kept.exists() and (tmp_path / "run" / checkpoint_name(2)).exists()
    cfg = CompassGaitConfig(
        out=str(tmp_path / "branch"), smoke=True, progress=False, iterations=2,
        stop_when_solved=False, recording="none", branch=str(kept),
        propagator="particles", guard_feature=True,
    )  # fmt: skip
    res = run(cfg)
    assert res.learner.iteration == 2 and len(res.records) == 2
    first, mine = src.records[0], res.records[0]
    assert mine["episode_seed"] == first["episode_seed"]
    assert mine["predicted_cost"] == first["predicted_cost"]
    assert torch.equal(res.learner.episodes[1].states, src.learner.episodes[1].states)
    assert res.records[1]["num_data"] > first["num_data"]
    assert res.learner.model.train_inputs.shape[1] == 6  # refitted with the guard: [x; g; u]
    out = tmp_path / "branch"
    assert json.loads((out / "initial_test.json").read_text()) == json.loads(
        (tmp_path / "run" / "initial_test.json").read_text()
    )
    assert json.loads((out / "config.json").read_text())["branch"] == str(kept)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        run(dataclasses.replace(cfg, out=str(tmp_path / "b2"), branch=str(tmp_path / "no.pt")))
    with pytest.raises(ValueError, match="branch"):
        dataclasses.replace(cfg, seeds="0-1").validate()


def test_local_study_two_seeds(tmp_path):
    """The local backend: two tiny seeds in two worker processes, apart, and the Fig. 5 curve."""
    cfg = _tiny(tmp_path, iterations=1, stop_when_solved=False, recording="none")
    res = run_study(cfg, "0-1", backend="local", workers=2)
    out = tmp_path / "run"
    assert (out / "study.json").exists() and (out / "learning_curve.png").exists()
    for s in (0, 1):
        assert (out / f"seed_{s}" / "checkpoint.pt").exists()
        assert (out / f"seed_{s}" / "gait.png").exists()
    assert [p["seed"] for p in res.summary["per_seed"]] == [0, 1]
    a, b = (sm["learning_curve"]["cost"] for sm in res.summaries)
    assert a != b  # different seeds, different runs
    # neither tiny seed succeeds: the median is then infinite (null in the JSON)
    assert res.summary["median_solved_model_seconds"] == math.inf
    study = json.loads((out / "study.json").read_text())
    assert study["median_solved_model_seconds"] is None
    assert all("solved_model_seconds" in p for p in study["per_seed"])
    assert [p["stopped_by_wall_time"] for p in study["per_seed"]] == [False, False]


_ORPHAN_PARENT = """
import multiprocessing as mp, os, time
from concurrent.futures import ProcessPoolExecutor
from torchpilco.experiments.compass_gait import _exit_with_parent


def pid_after(seconds):
    time.sleep(seconds)
    return os.getpid()


if __name__ == "__main__":
    ctx = mp.get_context("spawn")
    pool = ProcessPoolExecutor(
        2, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(), 0.2)
    )
    pids = {f.result() for f in [pool.submit(pid_after, 1.0) for _ in range(2)]}
    print(" ".join(str(p) for p in pids), flush=True)
    pool.submit(time.sleep, 120)
    time.sleep(120)
"""


def test_study_workers_end_when_the_study_is_killed(tmp_path):
    """A study's worker processes watch their parent: killed, the parent takes them along."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_PARENT)
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert workers and all(_alive(p) for p in workers)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 20
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers)
    finally:
        proc.kill()
        proc.wait(10)
        proc.stdout.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # an exited child of init is reaped at once; a zombie's state is Z
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_median_seconds_to_success_counts_a_failed_seed_as_infinite():
    def seeds(*values):
        return [{"solved": v is not None, "solved_model_seconds": v or math.nan} for v in values]

    assert cg.median_seconds_to_success(seeds(2.0, 7.0, None)) == 7.0
    assert cg.median_seconds_to_success(seeds(2.0, 6.0, 8.0, None)) == 7.0
    assert cg.median_seconds_to_success(seeds(2.0, 6.0, None, None)) == math.inf
    with pytest.raises(ValueError, match="at least one seed"):
        cg.median_seconds_to_success([])


def test_max_data_seconds_stops_the_loop_and_a_resume(tmp_path):
    """The data budget: the loop stops after the trial that reaches it; a resume past it
    learns nothing more."""
    cfg = _tiny(tmp_path, iterations=3, stop_when_solved=False, recording="none",
                max_data_seconds=0.5)  # fmt: skip
    res = run(cfg)
    assert len(res.records) == 1 and res.learner.data_seconds >= 0.5
    again = run(dataclasses.replace(cfg, resume=True))
    assert len(again.records) == 1


def test_ray_study(tmp_path):
    """The Ray backend on a local cluster started here (skipped without Ray)."""
    ray = pytest.importorskip("ray")
    cfg = _tiny(tmp_path, iterations=1, stop_when_solved=False, recording="none")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_study(cfg, [0, 1], backend="ray", workers=2)
    finally:
        ray.shutdown()
    assert res.summary["backend"] == "ray"
    for s in (0, 1):
        assert os.path.exists(tmp_path / "run" / f"seed_{s}" / "checkpoint.pt")


def test_ray_missing_message(monkeypatch, tmp_path):
    """Without Ray the backend says how to install it."""
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(ImportError, match=r"pip install torchpilco\[ray\]"):
        run_study(_tiny(tmp_path), [0], backend="ray", workers=1)


# -- the hip-speed state ----------------------------------------------------------------------


# check_env warns that it checks a wrapper (the wrapper is what the learner sees) and
# that the torque (N m, the paper's action) is not a normalised action space
@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version:UserWarning")
@pytest.mark.filterwarnings("ignore:.*For Box action spaces, we recommend using a symmetric")
@pytest.mark.parametrize("coordinates", ["left_right", "stance_swing"])
def test_hip_speed_state_is_the_mean_speed_of_the_last_period(coordinates):
    from gymnasium.utils.env_checker import check_env

    cfg = CompassGaitConfig(coordinates=coordinates, velocity_term="hip_speed")
    env = make_env(cfg)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (5,) and env.observation_space.shape == (5,)
    assert obs[4] == pytest.approx(info["hip_velocity_slope"][0], rel=1e-12)
    # p(x_0)'s fifth entry is the speed of the env's starts
    x0 = cg.initial_state(cfg)
    v0 = np.array([env.reset(seed=k)[0][4] for k in range(200)])
    assert abs(v0.mean() - x0.mean[4].item()) < 5 * v0.std() / math.sqrt(200)
    assert v0.std() == pytest.approx(x0.cov[4, 4].sqrt().item(), rel=0.2)
    walked = cg.walk(env, None, 0.6, seed=3)
    assert walked["states"].shape[1] == 5
    obs, info = env.reset(seed=3)
    s = info["distance"]
    for _ in range(4):
        obs, _, terminated, _, info = env.step(np.array([2.0]))
        assert obs[4] == pytest.approx((info["distance"] - s) / cfg.dt, rel=1e-12)
        s = info["distance"]
        if terminated:
            break
    # the first four entries are the walker's own observation
    plain = make_env(CompassGaitConfig(coordinates=coordinates))
    a, _ = plain.reset(seed=5)
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b[:4])


@pytest.mark.parametrize(
    "coordinates, velocity_term",
    [
        ("left_right", "hip_speed"),
        ("left_right", "hip_speed_upright"),
        ("stance_swing", "hip_speed_upright"),
    ],
)
def test_hip_speed_cost_is_exact(coordinates, velocity_term):
    cfg = CompassGaitConfig(
        coordinates=coordinates, velocity_term=velocity_term, target_speed=0.6, velocity_width=0.3
    )
    cost = make_cost(cfg)
    g = torch.Generator().manual_seed(2)
    A = torch.randn(5, 5, generator=g)
    x = Gaussian(torch.tensor([-0.1, 0.2, 0.8, -1.0, 0.4]), 0.05 * A @ A.mT + 0.02 * torch.eye(5))
    ec = cost.expected(x)
    n = 400_000
    c = cost(x.sample(n, generator=g))
    assert abs(ec.mean - c.mean()) < 5 * c.std() / math.sqrt(n)
    d = c - c.mean()
    se_var = ((d**4).mean() - c.var() ** 2).clamp_min(0).sqrt() / math.sqrt(n)
    assert abs(ec.var - c.var()) < 5 * se_var
    # a walker at v* with a leg upright pays only the height term; at rest it pays more,
    # and with "upright" a fast hip over splayed legs (a fall forward) pays nearly all of it
    val = cost(torch.tensor([[0.0, 0.3, 0.0, 0.0, 0.6], [0.0, 0.3, 0.0, 0.0, 0.0]]))
    assert val[0] == pytest.approx(0.0, abs=1e-12) and val[1] > 0.4
    fall = torch.tensor([[1.2, -1.2, 0.0, 0.0, 0.6]])
    plain = make_cost(dataclasses.replace(cfg, velocity_term="hip_speed"))
    assert plain(fall)[0] < 0.55  # the plain term: the speed of a fall earns its half
    if velocity_term == "hip_speed_upright":
        assert cost(fall)[0] > plain(fall)[0] + 0.3


def test_hip_speed_learner_sees_five_states():
    # the learner: 5 states, v_hip a value (absolute) target that no GP and not the policy sees
    tiny = CompassGaitConfig(velocity_term="hip_speed", smoke=True)
    learner = cg.make_learner(tiny)
    assert learner.state_dim == 5 and learner.initial_state.dim == 5
    assert learner.absolute_targets == (4,) and learner.policy_dims == [0, 1, 2, 3]
    learner.initial_data()
    X, Y = learner.dataset()
    n_real = sum(len(e.actions) for e in learner.episodes)
    assert X.shape == (2 * n_real, 6) and Y.shape == (2 * n_real, 5)
    states = torch.cat([e.states[1:] for e in learner.episodes])
    torch.testing.assert_close(Y[:n_real, 4], states[:, 4])  # the value, not its change
    torch.testing.assert_close(Y[n_real:, 4], states[:, 4])  # the same for the mirrored legs
    torch.testing.assert_close(X[n_real:, 5], -X[:n_real, 5])  # the torque flips
    model = learner.fit_model()
    assert not model.feature_mask[:, 4].any() and model.feature_mask[:, 5].all()
    assert tiny.state_names[-1] == cg.HIP_SPEED_NAME
    # with the guard: the GP sees [x_1..4; g; u], the guard of the mirrored legs is the same
    guarded = cg.make_learner(dataclasses.replace(tiny, guard_feature=True))
    guarded.episodes = list(learner.episodes)
    Xg, Yg = guarded.dataset()
    assert Xg.shape == (2 * n_real, 7) and guarded.policy_dims == [0, 1, 2, 3]
    torch.testing.assert_close(Xg[:, [0, 1, 2, 3, 4, 6]], X)
    torch.testing.assert_close(Yg, Y)
    aug = cg.guard_augmentation(guarded.env.params.gamma, tiny.dt)
    torch.testing.assert_close(Xg[:, 5], aug.points(X[:, :4])[:, 4])
    torch.testing.assert_close(Xg[n_real:, 5], Xg[:n_real, 5])
    model = guarded.fit_model()
    assert model.feature_mask[:, [0, 1, 2, 3, 5, 6]].all() and not model.feature_mask[:, 4].any()


def test_strike_input_records_the_heel_strikes_and_mirrors_them(tmp_path):
    """``strike_input``: every transition carries the env's heel strikes (``impacts``),
    the mirrored copy keeps them and flips the torque, and the GP over ``[x; e; u]`` is
    an EventGPDynamicsModel that decides the strike from :class:`StrikeGuard`."""
    from torchpilco.models.events import EventGPDynamicsModel

    # not smoke (a 0.3 s rollout): 1 s of random torques, with a strike, and a fast fit
    tiny = CompassGaitConfig(velocity_term="hip_speed", strike_input=True, fit_max_iter=5,
                             propagator="particles", progress=False)  # fmt: skip
    learner = cg.make_learner(tiny)
    assert learner.has_events and learner.config.event_key == "impacts"
    learner.initial_data()
    env = make_env(tiny.effective())
    for ep in learner.episodes:  # the events are the walker's strikes, period by period
        env.reset(seed=ep.seed)
        impacts = [env.step(a.numpy())[4]["impacts"] for a in ep.actions]
        assert ep.events.tolist() == [float(i > 0) for i in impacts]
    assert sum(float(ep.events.sum()) for ep in learner.episodes) >= 1
    X, Y = learner.dataset()
    n = sum(len(e.actions) for e in learner.episodes)
    assert X.shape == (2 * n, 7)  # [x (5); e; u]
    events = torch.cat([e.events for e in learner.episodes])
    torch.testing.assert_close(X[:n, 5], events)
    torch.testing.assert_close(X[n:, 5], events)  # a strike is a strike for either leg
    torch.testing.assert_close(X[n:, 6], -X[:n, 6])
    plain = cg.make_learner(dataclasses.replace(tiny, strike_input=False))
    plain.episodes = list(learner.episodes)
    torch.testing.assert_close(X[:, [0, 1, 2, 3, 4, 6]], plain.dataset()[0])
    model = learner.fit_model()
    assert isinstance(model, EventGPDynamicsModel) and model.event_dim == 5
    assert model.feature_mask[:, [0, 1, 2, 3, 5, 6]].all() and not model.feature_mask[:, 4].any()
    guard = model.guard
    assert isinstance(guard, cg.StrikeGuard) and guard.gamma == env.params.gamma
    q = torch.tensor([[0.2, -0.3, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(guard(q), torch.tensor([2 * env.params.gamma + 0.1]))
    with pytest.raises(ValueError, match="strike_input"):
        dataclasses.replace(tiny, propagator="moment_matching").validate()


@pytest.mark.parametrize("propagator", ["particles", "linearization"])
def test_smoke_run_with_the_strike_input(tmp_path, propagator):
    cfg = _tiny(tmp_path, strike_input=True, propagator=propagator, recording="none",
                iterations=1, stop_when_solved=False)  # fmt: skip
    res = run(cfg)
    assert res.records and np.isfinite(res.records[-1]["predicted_cost"])
    again = cg.make_learner(cfg).resume(tmp_path / "run")
    zu = res.learner.dataset()[0][:5]
    torch.testing.assert_close(again.model.posterior(zu), res.learner.model.posterior(zu))
    # the guard feature takes the same column: a branch refits, a resume is refused
    guarded = dataclasses.replace(cfg, strike_input=False, guard_feature=True)
    with pytest.raises(ValueError, match="has event input"):
        cg.make_learner(guarded).resume(tmp_path / "run")
    learner = cg.make_learner(guarded).branch(tmp_path / "run")
    assert learner.model is None and learner.iteration == 1


def test_phases_run_a_schedule_of_settings_in_one_run(tmp_path):
    """Each phase continues the last with its own settings; the run's outputs are the last's."""
    from torchpilco.models.events import EventGPDynamicsModel

    phases = (
        "1:search_components=2 search_initial_var=1e-3; :propagator=particles strike_input=true"
    )
    cfg = _tiny(tmp_path, recording="none", iterations=2, stop_when_solved=False, phases=phases)
    res = run(cfg)
    out = tmp_path / "run"
    assert [r["iteration"] for r in res.records] == [1, 2]
    with open(out / "phase_1" / "summary.json") as f:
        first = json.load(f)
    assert first["iterations"] == 1 and first["config"]["propagator"] == "moment_matching"
    assert first["config"]["search_components"] == 2 and not first["config"]["strike_input"]
    with open(out / "summary.json") as f:
        last = json.load(f)
    assert last["iterations"] == 2 and last["config"]["propagator"] == "particles"
    assert last["config"]["strike_input"] and last["config"]["search_components"] == 0
    assert [p["phase"] for p in last["phases"]] == [1, 2]
    assert (out / "gait.png").exists() and (out / "learning_curve.png").exists()
    # the second phase went on from the first's data and policy
    assert res.records[0]["predicted_cost"] == first["learning_curve"]["predicted"][0]
    assert isinstance(res.learner.model, EventGPDynamicsModel)
    # resumed when done: nothing runs again
    again = run(dataclasses.replace(cfg, resume=True))
    assert [r["predicted_cost"] for r in again.records] == [
        r["predicted_cost"] for r in res.records
    ]


def test_a_study_takes_phases(tmp_path):
    cfg = _tiny(tmp_path, recording="none", iterations=2, phases="1:horizon_seconds=0.2; :")
    study = run_study(cfg, [0, 1], backend="local", workers=1)
    for seed in (0, 1):
        assert (tmp_path / "run" / f"seed_{seed}" / "phase_2" / "summary.json").exists()
    assert [p["iterations"] for p in study.summary["per_seed"]] == [2, 2]


@pytest.mark.parametrize(
    ("phases", "match"),
    [
        ("3 propagator=particles", "must look like"),
        ("2:horizon_seconds=3; 1:horizon_seconds=4", "not after 2"),
        (":horizon_seconds=3; :horizon_seconds=4", "only the last"),
        ("x:horizon_seconds=3", "not an integer"),
        ("2:nonsense=1", "no field 'nonsense'"),
        ("2:out=elsewhere", "belongs to the whole run"),
        ("2:horizon_seconds", "expected KEY=VALUE"),
        ("2:horizon_seconds=abc", "horizon_seconds=abc"),
        ("2:horizon_seconds=3; :strike_input=true", "phase 2: strike_input needs"),
    ],
)
def test_phases_that_do_not_parse_are_named(phases, match):
    with pytest.raises(ValueError, match=match):
        CompassGaitConfig(phases=phases, iterations=6).validate()


def _shipped_walk(name: str, checkpoint: str, tmp_path) -> tuple[CompassGaitConfig, Any]:
    """The configuration of ``benchmarks/data/<name>`` (its ``config.json``, writing into
    ``tmp_path``) and a learner branched from its ``checkpoint``."""
    root = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "data", name)
    with open(os.path.join(root, "config.json")) as f:
        settings = json.load(f)
    settings["initial_mean"] = tuple(settings["initial_mean"])
    cfg = CompassGaitConfig(**{**settings, "out": str(tmp_path), "branch": "", "progress": False})
    return cfg, cg.make_learner(cfg).branch(os.path.join(root, checkpoint))


def test_the_shipped_walk_walks(tmp_path):
    """benchmarks/data/compass_gait_walk: the 8/10 walk the strike-input command starts from."""
    cfg, learner = _shipped_walk("compass_gait_walk", "checkpoint_5.pt", tmp_path)
    assert learner.iteration == 5 and math.isclose(learner.data_seconds, 21.9)
    assert all(ep.events is not None for ep in learner.episodes)  # branchable into strike_input
    with torch.no_grad():
        test = evaluate_policy(cg._policy_fn(learner), cfg, learner.cost)
    assert test["successes"] >= 7, test["successes"]  # 8 on the machine that made it


def test_smoke_run_with_the_hip_speed_state(tmp_path):
    res = run(_tiny(tmp_path, velocity_term="hip_speed", recording="auto"))
    assert res.records and np.isfinite(res.records[-1]["predicted_cost"])
    assert os.path.exists(tmp_path / "run" / "run.rrd")


# -- the walk preset ------------------------------------------------------------------------


def test_walk_preset_is_a_valid_configuration():
    cfg = CompassGaitConfig.from_preset("walk", seed=3, num_particles=30)
    cfg.validate()
    assert (cfg.seed, cfg.num_particles) == (3, 30)  # the fields given win over the preset
    assert cfg.toe_off_impulse == 5.0 and cfg.velocity_term == "hip_speed"
    assert (cfg.propagator, cfg.optimizer) == ("moment_matching", "lbfgs")  # the paper's
    assert (cfg.initial_horizon_seconds, cfg.horizon_seconds) == (2.0, 10.0)
    # every entry is a field, and nothing else changed from the defaults
    defaults = dataclasses.asdict(CompassGaitConfig())
    changed = {k for k, v in dataclasses.asdict(cfg).items() if v != defaults[k]}
    assert changed == set(cg.WALK_PRESET) | {"seed", "num_particles"}
    with pytest.raises(ValueError, match="unknown preset 'run'.*'walk'"):
        CompassGaitConfig.from_preset("run")


def test_strong_push_preset_is_the_walk_preset_with_a_stronger_push_off_and_bonus():
    walk = CompassGaitConfig.from_preset("walk")
    strong = CompassGaitConfig.from_preset("strong_push", seed=3)
    strong.validate()
    assert (strong.toe_off_impulse, strong.exploration, strong.seed) == (7.0, -0.75, 3)
    a, b = dataclasses.asdict(walk), dataclasses.asdict(strong)
    assert {k for k in a if a[k] != b[k]} == {"toe_off_impulse", "exploration", "seed"}


@pytest.mark.parametrize("particles", [False, True], ids=["moment_matching", "cmaes_particles"])
def test_smoke_run_of_the_walk_preset(tmp_path, particles):
    """The preset, and the preset with CMA-ES on the strike-input GP's particles (the
    docs' comparison)."""
    extra = {}
    if particles:
        extra = dict(propagator="particles", optimizer="cmaes", strike_input=True,
                     num_particles=20, fresh_random_numbers=True)  # fmt: skip
    cfg = CompassGaitConfig.from_preset(
        "walk", out=str(tmp_path / "run"), smoke=True, progress=False, recording="none", **extra
    )
    assert cfg.effective().cmaes_generations == 2  # smoke shrinks CMA-ES too
    res = run(cfg)
    assert res.records and np.isfinite(res.records[-1]["predicted_cost"])
    assert os.path.exists(tmp_path / "run" / "learning_curve.png")


def test_the_walk_of_the_preset_walks(tmp_path):
    """benchmarks/data/compass_gait_walk_seed3: ``--preset walk --seed 3``'s iteration 3."""
    cfg, learner = _shipped_walk("compass_gait_walk_seed3", "checkpoint_3.pt", tmp_path)
    assert cfg == CompassGaitConfig.from_preset(
        "walk", seed=3, out=str(tmp_path), progress=False, keep_checkpoints=True
    )  # the preset is what made it
    assert learner.iteration == 3 and math.isclose(learner.data_seconds, 12.0)
    with torch.no_grad():
        test = evaluate_policy(cg._policy_fn(learner), cfg, learner.cost)
    assert test["successes"] >= 9, test["successes"]  # 10 on the machine that made it


def test_learning_curve_of_several_groups(tmp_path):
    """Fig. 5 with one mean curve per group (e.g. per propagator): the mean and standard
    error over a group's seeds on the common grid, each seed held after its last point."""
    a = {"data_seconds": [0.0, 2.0, 4.0], "cost": [0.9, 0.5, 0.3]}
    b = {"data_seconds": [0.0, 3.0], "cost": [0.8, 0.6]}
    grid, mean, se = cg._mean_curve([a, b])
    assert grid.tolist() == [0.0, 2.0, 3.0, 4.0]
    # a at 3 s interpolates to 0.4; b holds 0.6 after its last point, and at 2 s reads 2/3 of the way
    b2 = 0.8 + (0.6 - 0.8) * 2 / 3
    np.testing.assert_allclose(mean, [0.85, (0.5 + b2) / 2, 0.5, 0.45])
    np.testing.assert_allclose(se, np.abs(np.array([0.1, 0.5 - b2, -0.2, -0.3])) / 2)
    _, _, se1 = cg._mean_curve([a])
    assert (se1 == 0).all()
    path = cg.plot_learning_curve(
        {"moment matching": [a, b], "linearisation": [b]}, str(tmp_path / "c.png")
    )
    assert os.path.getsize(path) > 0
    with pytest.raises(ValueError, match="'particles' holds no curve"):
        cg.plot_learning_curve({"particles": []}, str(tmp_path / "d.png"))


def test_first_starts_benchmark_draws_the_arms_policies_and_counts(benchmark_script, capsys):
    """benchmarks/compass_gait_first_starts.py: arm A keeps the seed's draw, B and C draw
    other policies (the random torques the same), and the report counts the seeds."""
    mod = benchmark_script("compass_gait_first_starts")
    assert mod.policy_generator(3, "A") is None
    b, c = (torch.randn(5, generator=mod.policy_generator(3, a)) for a in "BC")
    assert not torch.equal(b, c)
    assert torch.equal(c, torch.randn(5, generator=mod.policy_generator(3, "C")))
    with pytest.raises(ValueError, match="unknown arm 'D'"):
        mod.policy_generator(3, "D")
    threads = torch.get_num_threads()
    short = ("policy_iterations=2", "policy_max_evals=2", "fit_max_iter=3")
    try:
        runs = {a: mod.first_start((3, a, 1, short)) for a in "AC"}
    finally:
        torch.set_num_threads(threads)
    assert runs["A"]["set"] == list(short) and runs["A"]["max_iterations"] == 1
    (a1,), (c1,) = runs["A"]["iterations"], runs["C"]["iterations"]
    assert a1[:2] == c1[:2] == [1, pytest.approx(a1[1])]  # the same random torques
    assert a1[3] != c1[3]  # another policy, another search
    rows = [
        {"seed": 1, "arm": "A", "iterations": [[1, 2.0, 9, 0.1]]},
        {"seed": 1, "arm": "C", "iterations": [[1, 2.0, 0, 0.2], [2, 3.0, 8, 0.2]]},
        {"seed": 2, "arm": "A", "iterations": [[1, 2.0, 3, 0.3]]},
    ]
    mod.report(rows, "AC", 9)
    out = capsys.readouterr().out
    assert "arm A: 1/2 seeds learn; first objective 0.200 (median)\n" in out
    assert "arm C: 0/1 seeds learn; first objective 0.200 (median), first trials 1.00 s" in out
    assert "1 | 9 (0.100) * | 0 (0.200) 8 (0.200)" in out
    assert "A against C: one-sided Fisher exact p = 0.667" in out  # 2/3: hypergeometric
