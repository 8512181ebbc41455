"""The PILCO loop: it learns, checkpoints resume losslessly, crashes keep the last good policy."""

from __future__ import annotations

import copy
import json
import logging
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import torchpilco as tp
from torchpilco.costs import SaturatingCost
from torchpilco.features.augmentation import AngleAugmentation
from torchpilco.logging import rerun as tprr
from torchpilco.pilco import (
    CHECKPOINT_FILE,
    PILCO,
    Episode,
    OptimizationCrash,
    PILCOConfig,
    checkpoint_name,
    trial_score,
)
from torchpilco.policies import LinearPolicy
from torchpilco.testing import force_new_start


@pytest.fixture(autouse=True)
def _one_thread():
    """The loop is many small ops: one thread is faster on a shared 2-core machine."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


class Integrator(gym.Env):
    """``x_{t+1} = x_t + gain * dt * u`` with ``u`` in [-1, 1]; reset near 0; noisy observations."""

    metadata = {"render_modes": []}

    def __init__(self, dt: float = 0.1, gain: float = 3.0, noise: float = 0.01):
        self.dt, self.gain, self.noise = dt, gain, noise
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Box(-100.0, 100.0, shape=(1,), dtype=np.float64)
        self.state = np.zeros(1)

    def _obs(self):
        return self.state + self.noise * self.np_random.normal(size=1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0.05 * self.np_random.normal(size=1)
        return self._obs(), {"state": self.state.copy()}

    def step(self, action):
        u = float(np.clip(np.asarray(action).reshape(-1)[0], -1, 1))
        self.state = self.state + self.gain * self.dt * u
        return self._obs(), 0.0, False, False, {"state": self.state.copy()}


class Fence(Integrator):
    """The integrator, terminated once the state passes ``limit``."""

    def __init__(self, limit: float):
        super().__init__()
        self.limit = limit

    def step(self, action):
        obs, reward, _, truncated, info = super().step(action)
        return obs, reward, bool(self.state[0] > self.limit), truncated, info


def make_learner(propagator=None, seed=0, env=None, horizon=8, features=None, **cfg) -> PILCO:
    """A tiny task: drive the integrator from 0 to 1 within 8 steps."""
    env = env or Integrator()
    torch.manual_seed(seed)
    policy = LinearPolicy(1, 1, max_action=1.0)
    with torch.no_grad():
        policy.weight.mul_(0.1)
        policy.bias.zero_()
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1 / 0.3**2]))
    x0 = tp.Gaussian(torch.zeros(1), 0.05**2 * torch.eye(1))
    defaults = dict(seed=seed, policy_iterations=12, policy_max_evals=15, progress=False)
    defaults.update(cfg)
    config = PILCOConfig(**defaults)
    config.fit.max_iter = 20
    prop = propagator or tp.MomentMatching()
    return PILCO(env, policy, cost, prop, horizon, x0, config, features=features)


# -- learning --------------------------------------------------------------------------------
def test_loop_learns_cost_goes_down():
    learner = make_learner()
    records = learner.learn(2)
    random_cost = float(learner.episodes[0].costs.mean())
    assert len(records) == 2 and learner.iteration == 2
    for r in records:
        # the optimiser improved the predicted objective, and the trial was cheaper than random
        assert r["objective_after"] < r["objective_before"]
        assert not r["crashed"]
    assert records[-1]["incurred_cost"] < random_cost - 0.2
    assert records[-1]["predicted_cost"] < 0.6
    # the learning curve's axes: seconds of data before each trial
    curve = learner.learning_curve()
    assert curve["data_seconds"] == pytest.approx([0.8, 1.6])
    assert curve["data_seconds_after"] == pytest.approx([1.6, 2.4])
    assert learner.data_seconds == pytest.approx(2.4)
    # the record's trajectories have the horizon's length
    assert np.asarray(records[0]["pred_state_mean"]).shape == (9, 1)
    assert np.asarray(records[0]["actual_states"]).shape == (9, 1)
    assert np.asarray(records[0]["true_states"]).shape == (9, 1)


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs_restarts"])
def test_optimizer_options(optimizer):
    if optimizer == "adam":
        learner = make_learner(optimizer="adam", policy_iterations=10, adam_lr=0.1)
    else:
        learner = make_learner(restarts=1, policy_max_evals=8)
    learner.initial_data()
    learner.fit_model()
    summary = learner.optimize_policy()
    assert summary["objective_after"] <= summary["objective_before"]
    assert not summary["crashed"]
    # the kept policy is the best one evaluated
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)


def test_random_restarts_start_from_the_policys_own_initialisation():
    """restart_from="random": each restart begins at a fresh init_random draw (not near
    the optimised policy), and the best run of all is kept."""
    learner = make_learner(restarts=2, restart_from="random", policy_max_evals=8)
    starts = []
    init = learner.policy.init_random

    def spy(generator=None):
        init(generator)
        starts.append(torch.cat([p.detach().flatten() for p in learner.policy.parameters()]))

    learner.policy.init_random = spy
    learner.initial_data()
    learner.fit_model()
    summary = learner.optimize_policy()
    assert len(starts) == 2 and not torch.equal(starts[0], starts[1])
    assert max(float(s.abs().max()) for s in starts) > 0.3  # a standard-normal draw
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    # a policy without init_random cannot restart at random
    policy = torch.nn.Linear(1, 1)
    env, x0 = Integrator(), tp.Gaussian(torch.zeros(1), torch.eye(1))
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1.0]))
    with pytest.raises(
        ValueError,
        match="restart_from='random' and fresh_policy_after need a policy with init_random",
    ):
        PILCO(env, policy, cost, tp.MomentMatching(), 5, x0, PILCOConfig(restart_from="random"))
    with pytest.raises(ValueError, match="restart_from"):
        PILCOConfig(restart_from="anywhere").validate()


def test_stalled_policy_is_reinitialised(caplog):
    """A policy whose bases lie far from every state has no gradient (L-BFGS stops after one
    evaluation); the learner re-initialises it from p(x_0) and optimises again."""
    from torchpilco.policies import RBFPolicy

    learner = make_learner()
    policy = RBFPolicy(1, 1, 5, max_action=1.0, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        policy.centres.fill_(100.0)  # exp(-0.5 * 100^2) = 0 at every state near [0, 1]
        policy.log_lengthscales.fill_(0.0)
    learner.policy = policy
    learner.initial_data()
    learner.fit_model()
    with caplog.at_level("INFO", logger="torchpilco.pilco"):
        summary = learner.optimize_policy()
    assert 1 <= summary["stalled"] <= learner.config.stall_restarts
    assert "policy gradient vanished" in caplog.text
    assert summary["objective_after"] < summary["objective_before"] - 0.05
    assert policy.centres.abs().max() < 10  # re-initialised near the states
    # switched off, the stalled policy stays where it was
    learner2 = make_learner(stall_restarts=0)
    learner2.policy = RBFPolicy(1, 1, 5, max_action=1.0)
    with torch.no_grad():
        learner2.policy.centres.fill_(100.0)
    learner2.initial_data()
    learner2.fit_model()
    summary2 = learner2.optimize_policy()
    assert summary2["stalled"] == 0 and summary2["evaluations"] == 1


def test_particles_propagator_runs():
    learner = make_learner(tp.ParticleSampling(num_particles=50, seed=1))
    records = learner.learn(1)
    assert math.isfinite(records[0]["predicted_cost"])
    assert records[0]["objective_after"] <= records[0]["objective_before"]


def test_total_propagation_with_adam_learns_and_keeps_its_last_point(monkeypatch):
    """Particles with fresh random numbers and the total-propagation gradient, Adam, and
    ``keep="last"``: the loop still learns, and the policy kept is where Adam stopped."""
    prop = tp.ParticleSampling(
        50, seed=1, gradient="total_propagation", common_random_numbers=False
    )
    learner = make_learner(prop, optimizer="adam", policy_iterations=30, adam_lr=0.1, keep="last")
    learner.initial_data()
    learner.fit_model()
    calls = []
    step = torch.optim.Adam.step

    def spy(self, closure=None):  # the parameters after Adam's last step
        out = step(self, closure)
        calls.append([p.detach().clone() for p in self.param_groups[0]["params"]])
        return out

    monkeypatch.setattr(torch.optim.Adam, "step", spy)
    summary = learner.optimize_policy()
    assert len(calls) == 30
    for p, last in zip(learner.policy.parameters(), calls[-1], strict=True):
        torch.testing.assert_close(p.detach(), last, rtol=0, atol=0)
    # valued by its last evaluations, and better than the start on a fresh estimate
    assert summary["objective_after"] < summary["objective_before"] - 0.05
    with pytest.raises(ValueError, match="keep must be"):
        PILCOConfig(keep="luckiest").validate()


# -- checkpoints -----------------------------------------------------------------------------
_QUICK = dict(policy_iterations=5, policy_max_evals=6)
_SAME = ("data_seconds", "predicted_cost", "incurred_cost", "objective_after", "episode_seed")


def test_checkpoint_resume_loses_nothing(tmp_path):
    # 1. the uninterrupted run
    full = make_learner(**_QUICK)
    full.learn(2, checkpoint_dir=tmp_path / "full")
    # 2. one iteration, then a fresh learner resumes and does the second
    first = make_learner(**_QUICK)
    first.learn(1, checkpoint_dir=tmp_path / "split")
    assert (tmp_path / "split" / CHECKPOINT_FILE).exists()
    assert (tmp_path / "split" / "learning_curve.json").exists()
    resumed = make_learner(seed=0, **_QUICK)
    with torch.no_grad():  # scramble what the checkpoint must restore
        for p in resumed.policy.parameters():
            p.add_(1.0)
    np.random.seed(123)  # noqa: NPY002
    torch.manual_seed(123)
    resumed.learn(2, checkpoint_dir=tmp_path / "split", resume=True)
    # 3. identical data, policy, model and learning curve
    assert resumed.iteration == full.iteration == 2
    assert len(resumed.episodes) == len(full.episodes) == 3
    for a, b in zip(resumed.episodes, full.episodes, strict=True):
        assert torch.equal(a.states, b.states) and torch.equal(a.actions, b.actions)
    for (ka, va), (kb, vb) in zip(
        resumed.policy.state_dict().items(), full.policy.state_dict().items(), strict=True
    ):
        assert ka == kb and torch.equal(va, vb)
    for (ka, va), (kb, vb) in zip(
        resumed.model.state_dict().items(), full.model.state_dict().items(), strict=True
    ):
        assert ka == kb and torch.equal(va, vb)
    for ra, rb in zip(resumed.records, full.records, strict=True):
        for key in _SAME:
            assert ra[key] == rb[key], key
    assert resumed.rng.bit_generator.state == full.rng.bit_generator.state


def test_checkpoint_restores_global_random_states(tmp_path):
    learner = make_learner()
    learner.learn(0, checkpoint_dir=tmp_path)
    torch_state = torch.get_rng_state().clone()
    numpy_draw = np.random.get_state()[1].copy()  # noqa: NPY002
    torch.manual_seed(99)
    np.random.seed(99)  # noqa: NPY002
    make_learner().resume(tmp_path)
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], numpy_draw)  # noqa: NPY002


def test_resume_without_checkpoint_starts_afresh(tmp_path):
    learner = make_learner()
    learner.learn(0, checkpoint_dir=tmp_path, resume=True)
    assert len(learner.episodes) == 1 and learner.iteration == 0
    assert (tmp_path / CHECKPOINT_FILE).exists()  # written after the random rollouts
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        make_learner().resume(tmp_path / "missing")
    with pytest.raises(ValueError, match="checkpoint_dir"):
        make_learner().learn(1, resume=True)


def test_resume_rejects_another_task(tmp_path):
    make_learner().learn(0, checkpoint_dir=tmp_path)
    other = make_learner()
    other.max_horizon = 5
    with pytest.raises(ValueError, match="horizon"):
        other.resume(tmp_path)


class Wall(Integrator):
    """The integrator with a wall at 0.5 that throws the state back by 0.4 (an event,
    counted in ``info["hits"]``, the way a contact sensor would report it)."""

    def step(self, action):
        u = float(np.clip(np.asarray(action).reshape(-1)[0], -1, 1))
        new = self.state + self.gain * self.dt * u
        hit = bool(self.state[0] < 0.5 <= new[0])
        self.state = new - 0.4 if hit else new
        return self._obs(), 0.0, False, False, {"state": self.state.copy(), "hits": int(hit)}


def _wall_guard(x):
    return 0.5 - x[..., 0]


def test_event_input_is_recorded_learned_and_checkpointed(tmp_path):
    """``event_key``: the episodes keep the env's events, the GP sees ``[z; e; u]`` and is an
    EventGPDynamicsModel that decides the event in particle rollouts; resume restores it."""
    from torchpilco.models.events import EventGPDynamicsModel

    def learner(prop=None, **kw):
        env = Wall(noise=0.0)
        torch.manual_seed(0)
        policy = LinearPolicy(1, 1, max_action=1.0)
        cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1 / 0.3**2]))
        x0 = tp.Gaussian(torch.zeros(1), 0.05**2 * torch.eye(1))
        cfg = PILCOConfig(seed=0, policy_iterations=5, progress=False, event_key="hits",
                          initial_rollout_steps=60)  # fmt: skip
        cfg.fit.max_iter = 20
        args = dict(event_guard=_wall_guard, **kw)
        return PILCO(env, policy, cost, prop or tp.ParticleSampling(20), 8, x0, cfg, **args)

    lr = learner()
    assert lr.has_events and lr.gp_input_dim == 3
    lr.initial_data()
    ep = lr.episodes[0]
    replay = Wall(noise=0.0)
    replay.reset(seed=ep.seed)
    hits = [replay.step(a.numpy())[4]["hits"] for a in ep.actions]
    assert ep.events is not None and ep.events.sum() >= 1
    assert ep.events.tolist() == [float(h) for h in hits]
    X, Y = lr.dataset()
    assert X.shape == (60, 3)
    torch.testing.assert_close(X[:, 1], ep.events)
    torch.testing.assert_close(X[:, 2], ep.actions[:, 0])
    lr.learn(1, checkpoint_dir=str(tmp_path / "cp"))
    assert isinstance(lr.model, EventGPDynamicsModel) and lr.model.event_dim == 1
    again = learner().resume(tmp_path / "cp")
    assert isinstance(again.model, EventGPDynamicsModel)
    zu = torch.tensor([[0.45, 1.0], [0.1, 0.0]])
    torch.testing.assert_close(again.model.posterior(zu), lr.model.posterior(zu))
    # the errors name the problem
    with pytest.raises(ValueError, match="moment matching"):
        learner(tp.MomentMatching())
    with pytest.raises(ValueError, match="needs config.event_key"):
        PILCO(Wall(), LinearPolicy(1, 1), lr.cost, tp.ParticleSampling(20), 8,
              lr.initial_state, PILCOConfig(progress=False), event_guard=_wall_guard)  # fmt: skip
    no_key = PILCO(Integrator(), LinearPolicy(1, 1), lr.cost, tp.ParticleSampling(20), 8,
                   lr.initial_state, PILCOConfig(progress=False, event_key="hits"),
                   event_guard=_wall_guard)  # fmt: skip
    with pytest.raises(KeyError, match="hits"):
        no_key.rollout(3, random=True)
    # event_key alone records the events, the GP does not see them
    only = make_learner(propagator=tp.ParticleSampling(20), env=Wall(), event_key="hits")
    only.initial_data()
    assert only.episodes[0].events is not None and not only.has_events
    assert only.dataset()[0].shape[1] == 2
    # a run recorded without events cannot feed the event input
    plain = make_learner(propagator=tp.ParticleSampling(20), env=Wall())
    plain.initial_data()
    lr.episodes = plain.episodes
    with pytest.raises(ValueError, match="no events"):
        lr.dataset()


def test_branch_goes_on_from_a_kept_checkpoint_under_other_settings(tmp_path):
    """``keep_checkpoints`` keeps every iteration's checkpoint; a learner with other
    settings branches from one: data, policy, curve and count carry over, the horizon
    within its own limits, the GP only where it sees the same inputs, no optimiser state."""
    src = make_learner(keep_checkpoints=True, **_QUICK)
    src.learn(2, checkpoint_dir=tmp_path / "a")
    for k in (0, 1, 2):
        assert (tmp_path / "a" / checkpoint_name(k)).exists()
    kept = tmp_path / "a" / checkpoint_name(1)
    one = torch.load(kept, weights_only=True)
    assert one["iteration"] == 1 and len(one["episodes"]) == 2
    make_learner(**_QUICK).learn(0, checkpoint_dir=tmp_path / "plain")
    assert (tmp_path / "plain" / CHECKPOINT_FILE).exists()
    assert not (tmp_path / "plain" / checkpoint_name(0)).exists()  # off by default
    # 1. another propagator and a longer horizon limit: the GP is kept, the horizon longer
    b = make_learner(tp.ParticleSampling(20), horizon=12, **_QUICK)
    assert b.branch(kept) is b
    assert b.iteration == 1 and b.horizon == 12 and b.optimizer is None
    assert [e.seed for e in b.episodes] == [e["seed"] for e in one["episodes"]]
    for e, saved in zip(b.episodes, one["episodes"], strict=True):
        assert torch.equal(e.states, saved["states"]) and torch.equal(e.actions, saved["actions"])
    for key, value in b.policy.state_dict().items():
        assert torch.equal(value, one["policy"][key])
    assert b.model is not None and torch.equal(b.model.train_inputs, one["model"]["train_inputs"])
    assert [r["predicted_cost"] for r in b.records] == [src.records[0]["predicted_cost"]]
    b.learn(2, checkpoint_dir=tmp_path / "b")
    assert b.iteration == 2 and len(b.episodes) == 3 and b.records[1]["horizon"] == 12
    # 2. the horizon: at least the learner's starting one, at most its limit
    grows = make_learner(horizon=12, initial_horizon=4, horizon_increment=2, **_QUICK)
    assert grows.branch(kept).horizon == 8
    assert make_learner(horizon=6, **_QUICK).branch(kept).horizon == 6
    # 3. a GP that would see other inputs is dropped and fitted afresh; a folder's latest
    narrow = make_learner(features=[0], **_QUICK).branch(tmp_path / "a")
    assert narrow.iteration == 2 and narrow.model is None and narrow.past_models == []
    assert narrow.fit_model().feature_mask.tolist() == [[True, False]]
    # 4. what does not fit is refused, by name
    with pytest.raises(ValueError, match="state_dim"):
        _speed_learner().branch(kept)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        make_learner().branch(tmp_path / "missing.pt")
    torch.save({"iteration": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a checkpoint"):
        make_learner().branch(tmp_path / "other.pt")


# -- exploration --------------------------------------------------------------------------
def test_exploration_adds_b_times_the_cost_std_to_the_objective():
    learner = make_learner(exploration=-0.5, **_QUICK)
    learner.initial_data()
    learner.fit_model()
    with torch.no_grad():
        _, mean, var = learner.predict()
    assert float(var.max()) > 1e-6  # the bonus has something to act on
    J = learner.objective()
    assert J.item() == pytest.approx((mean - 0.5 * var.sqrt()).mean().item(), rel=1e-12)
    J.backward()
    assert all(torch.isfinite(p.grad).all() for p in learner.policy.parameters())
    plain = make_learner(**_QUICK)
    plain.episodes, plain.model = learner.episodes, learner.model
    with torch.no_grad():
        assert plain.objective().item() == pytest.approx(mean.mean().item(), rel=1e-12)
    # the loop runs with it, and the learning curve's prediction stays E[c]
    record = learner.step()
    assert record["predicted_cost"] == pytest.approx(
        float(np.mean(record["pred_cost_mean"])), rel=1e-12
    )


def test_exploration_needs_a_pathwise_gradient_and_a_finite_b():
    with pytest.raises(ValueError, match="exploration"):
        make_learner(tp.ParticleSampling(10, gradient="total_propagation"), exploration=-0.2)
    with pytest.raises(ValueError, match="exploration"):
        make_learner(exploration=float("nan"))
    make_learner(tp.ParticleSampling(10), exploration=-0.2)  # pathwise: fine


# -- a horizon that grows ----------------------------------------------------------------
def test_horizon_grows_after_every_trial_that_lasts_it_up_to_the_most(tmp_path):
    learner = make_learner(initial_horizon=3, horizon_increment=2, **_QUICK)
    assert learner.horizon == 3 and learner.max_horizon == 8
    learner.learn(2, checkpoint_dir=tmp_path)
    assert learner.episodes[0].num_steps == 3  # the random rollout: the first horizon
    assert [r["horizon"] for r in learner.records] == [3, 5]
    # predictions and trials have the horizon of their iteration
    for r, steps in zip(learner.records, (3, 5), strict=True):
        assert np.asarray(r["pred_state_mean"]).shape == (steps + 1, 1)
        assert np.asarray(r["actual_states"]).shape == (steps + 1, 1)
    assert learner.horizon == 7
    # a resumed run goes on with the grown horizon, and the growth stops at the most
    resumed = make_learner(initial_horizon=3, horizon_increment=2, **_QUICK)
    resumed.learn(4, checkpoint_dir=tmp_path, resume=True)
    assert [r["horizon"] for r in resumed.records] == [3, 5, 7, 8]
    assert resumed.horizon == 8


def test_horizon_does_not_grow_after_a_trial_that_ends_early():
    # the policy drives the state towards 1; the fence ends every trial at 0.3
    learner = make_learner(env=Fence(0.3), initial_horizon=4, horizon_increment=2, **_QUICK)
    learner.learn(2)
    steps = [len(r["actual_states"]) - 1 for r in learner.records]
    assert all(n < 4 for n in steps), steps  # every learned trial crossed the fence
    assert [r["horizon"] for r in learner.records] == [4, 4] and learner.horizon == 4


def test_fixed_horizon_by_default_and_bad_curricula_rejected():
    learner = make_learner(**_QUICK)
    learner.learn(1)
    assert learner.horizon == learner.max_horizon == 8 and learner.records[0]["horizon"] == 8
    with pytest.raises(ValueError, match="horizon_increment"):
        make_learner(horizon_increment=-1)
    with pytest.raises(ValueError, match="initial_horizon"):
        make_learner(initial_horizon=0)


def test_trials_run_extra_steps_beyond_the_horizon_which_the_prediction_covers(tmp_path):
    """``trial_extra_steps``: every trial runs that much past the horizon; the record's
    prediction and incurred cost cover the same steps, the objective the horizon alone;
    the horizon grows from trials that last it; a resumed run is the uninterrupted one."""
    extra = 2
    cfg = dict(initial_horizon=3, horizon_increment=2, trial_extra_steps=extra, **_QUICK)
    learner = make_learner(**cfg)
    learner.learn(2, checkpoint_dir=tmp_path / "full")
    assert learner.episodes[0].num_steps == 3  # the random rollout: the horizon alone
    assert [r["horizon"] for r in learner.records] == [3, 5] and learner.horizon == 7
    trials = [e for e in learner.episodes if not e.random]
    for r, ep in zip(learner.records, trials, strict=True):
        T = r["horizon"] + extra
        assert r["trial_steps"] == T and ep.num_steps == T
        assert np.asarray(r["actual_states"]).shape == (T + 1, 1)
        assert np.asarray(r["pred_state_mean"]).shape == (T + 1, 1)
        assert len(r["pred_cost_mean"]) == T + 1
        assert r["predicted_cost"] == pytest.approx(np.mean(r["pred_cost_mean"]), rel=1e-12)
        assert r["incurred_cost"] == pytest.approx(float(ep.costs.mean()), rel=1e-12)
        assert r["trial_score"] == trial_score(ep, T, None)
    # the objective stays over the horizon: (T+1) expected costs, T = 7
    with torch.no_grad():
        _, mean, _ = learner.predict()
        assert mean.shape == (8,)
        assert learner.objective().item() == pytest.approx(mean.mean().item(), rel=1e-12)
        assert learner.predict(steps=9)[1].shape == (10,)
    # resume after one iteration: the same trials and records
    split = make_learner(**cfg)
    split.learn(1, checkpoint_dir=tmp_path / "split")
    resumed = make_learner(**cfg)
    resumed.learn(2, checkpoint_dir=tmp_path / "split", resume=True)
    for a, b in zip(resumed.episodes, learner.episodes, strict=True):
        assert torch.equal(a.states, b.states)
    for ra, rb in zip(resumed.records, learner.records, strict=True):
        for key in (*_SAME, "trial_steps"):
            assert ra[key] == rb[key], key
    # off by default: a trial is the horizon
    plain = make_learner(**_QUICK)
    plain.learn(1)
    assert plain.records[0]["trial_steps"] == plain.horizon == plain.episodes[-1].num_steps
    with pytest.raises(ValueError, match="trial_extra_steps"):
        make_learner(trial_extra_steps=-1)


def test_trial_score_costs_an_early_end_as_staying_there():
    costs = torch.tensor([0.5, 0.2, 0.9])
    ep = Episode(torch.zeros(3, 1), torch.zeros(2, 1), costs, random=False, seed=0)
    assert trial_score(ep, 2) == pytest.approx(1.6 / 3)  # the whole horizon
    assert trial_score(ep, 5) == pytest.approx((1.6 + 3 * 0.9) / 6)  # fell after 2 of 5
    assert trial_score(ep, 5, termination_cost=1.0) == pytest.approx((1.6 + 3) / 6)
    with pytest.raises(ValueError, match="termination_cost"):
        make_learner(termination_cost=math.nan)


def _track_starts(learner):
    """Record the policy parameters each optimisation starts from and ends with."""
    starts, ends = [], []
    optimize = learner.optimize_policy

    def wrapped():
        starts.append([p.detach().clone() for p in learner.policy.parameters()])
        out = optimize()
        ends.append([p.detach().clone() for p in learner.policy.parameters()])
        return out

    learner.optimize_policy = wrapped
    return starts, ends


def test_warm_start_from_the_best_trial(tmp_path):
    learner = make_learner(warm_start="best_trial", **_QUICK)
    starts, ends = _track_starts(learner)
    learner.learn(2, checkpoint_dir=tmp_path)
    scores = [r["trial_score"] for r in learner.records]
    for r, ep in zip(learner.records, learner.episodes[1:], strict=True):
        assert r["trial_score"] == pytest.approx(trial_score(ep, 8))
    best = int(np.argmin(scores))
    assert learner.best_trial["iteration"] == best + 1
    assert learner.best_trial["score"] == pytest.approx(scores[best])
    for a, b in zip(learner.best_trial["params"], ends[best], strict=True):
        torch.testing.assert_close(a, b)
    assert [r["warm_start_iteration"] for r in learner.records][0] == 0
    # make iteration 1's policy the best: iteration 3 starts from it, not from the last
    learner.best_trial = {"iteration": 1, "score": -1.0, "params": ends[0]}
    learner.learn(3)
    assert learner.records[2]["warm_start_iteration"] == 1
    for a, b in zip(starts[2], ends[0], strict=True):
        torch.testing.assert_close(a, b)
    assert not all(torch.equal(a, b) for a, b in zip(starts[2], ends[1], strict=True))
    # the checkpoint keeps the best trial
    resumed = make_learner(warm_start="best_trial", **_QUICK).resume(tmp_path)
    assert resumed.best_trial["iteration"] == best + 1
    # and puts its policy back on demand
    assert resumed.load_best_trial_policy() == best + 1
    for a, b in zip(resumed.policy.parameters(), ends[best], strict=True):
        torch.testing.assert_close(a.detach(), b)
    with pytest.raises(RuntimeError, match="no trial yet"):
        make_learner(**_QUICK).load_best_trial_policy()


def test_warm_start_from_the_last_policy_by_default():
    learner = make_learner(**_QUICK)
    starts, ends = _track_starts(learner)
    learner.learn(2)
    assert [r["warm_start_iteration"] for r in learner.records] == [0, 1]
    for a, b in zip(starts[1], ends[0], strict=True):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="warm_start"):
        make_learner(warm_start="best")


def _expected_fresh(lasted: list[bool], K: int) -> list[bool]:
    """``fresh_policy_after = K`` by hand: a fresh draw before iteration ``k`` when the
    ``K`` trials before it all fell short and none of them but the first came from one."""
    fresh: list[bool] = []
    for k in range(len(lasted)):
        since = 0  # falls in a row, back to (and including) the last fresh draw's trial
        for j in range(k - 1, -1, -1):
            if lasted[j]:
                break
            since += 1
            if since >= K or fresh[j]:
                break
        fresh.append(since >= K)
    return fresh


def test_fresh_policy_after_trials_that_fall_short(tmp_path):
    """``fresh_policy_after=K``: after ``K`` trials in a row since the policy's last random
    draw that ended before the horizon, the next search starts from a new
    ``init_random`` draw (not from the last policy); a resumed run counts the same."""
    # trials end once the state passes 0.2, on the way to the target 1: they fall short
    kw = dict(fresh_policy_after=2, **_QUICK)
    learner = make_learner(env=Fence(0.2), **kw)
    draws = []
    init = learner.policy.init_random

    def spy(generator=None):
        init(generator)
        draws.append([p.detach().clone() for p in learner.policy.parameters()])

    learner.policy.init_random = spy
    starts, ends = _track_starts(learner)
    learner.learn(5, checkpoint_dir=tmp_path)
    lasted = [r["trial_lasted"] for r in learner.records]
    fresh = [r["fresh_policy"] for r in learner.records]
    for r, ep in zip(learner.records, learner.episodes[1:], strict=True):
        assert r["trial_lasted"] == (ep.num_steps >= r["horizon"])
    assert fresh == _expected_fresh(lasted, 2)
    assert any(fresh) and sum(fresh) == len(draws)
    for k in [k for k, f in enumerate(fresh) if f]:
        # the search of iteration k + 1 started from the draw, not from the last policy
        assert learner.records[k]["warm_start_iteration"] is None
        for a, b in zip(starts[k], draws[fresh[: k + 1].count(True) - 1], strict=True):
            torch.testing.assert_close(a, b)
        assert not all(torch.equal(a, b) for a, b in zip(starts[k], ends[k - 1], strict=True))
    # the rule by hand on a pattern with every case: a lasting trial resets the count, and
    # the trial of a fresh draw is the first of its count
    pattern = [False, False, False, True, False, False, False, False, False]
    assert _expected_fresh(pattern, 2) == [
        False,
        False,
        True,
        False,
        False,
        False,
        True,
        False,
        True,
    ]
    # resumed from the checkpoint: the same decision for the next iteration
    resumed = make_learner(env=Fence(0.2), **kw).resume(tmp_path)
    assert resumed._fresh_policy_due() == learner._fresh_policy_due()
    # off by default; negative counts and policies without init_random are refused
    assert make_learner(**_QUICK)._fresh_policy_due() is False
    with pytest.raises(ValueError, match="fresh_policy_after must be non-negative"):
        PILCOConfig(fresh_policy_after=-1).validate()
    env, x0 = Integrator(), tp.Gaussian(torch.zeros(1), torch.eye(1))
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1.0]))
    with pytest.raises(ValueError, match="fresh_policy_after need a policy with init_random"):
        PILCO(env, torch.nn.Linear(1, 1), cost, tp.MomentMatching(), 5, x0,
              PILCOConfig(fresh_policy_after=2))  # fmt: skip


def _draw_after_every_fall(data: str, iterations: int, tmp_path):
    """A learner with ``fresh_policy_after=1`` and ``fresh_policy_data=data`` run for
    ``iterations`` on the fence (checkpointed in ``tmp_path``): ``(learner, its config
    fields, the records' fresh flags, k)``, ``k`` the record index of the last draw (before
    iteration ``k + 1``)."""
    kw = dict(fresh_policy_after=1, fresh_policy_data=data, initial_horizon=4, **_QUICK)
    kw["horizon_increment"] = 2
    learner = make_learner(env=Fence(0.2), **kw)
    learner.learn(iterations, checkpoint_dir=tmp_path)
    fresh = [r["fresh_policy"] for r in learner.records]
    assert fresh == _expected_fresh([r["trial_lasted"] for r in learner.records], 1)
    assert any(fresh)
    return learner, kw, fresh, max(i for i, f in enumerate(fresh) if f)


def test_fresh_policy_with_new_data_is_a_new_start(tmp_path):
    """``fresh_policy_data="new"``: the fresh draw comes with new random rollouts, and the
    GP learns from them on; every episode still counts as data, and a resumed run keeps
    where the GP's data start."""
    learner, kw, fresh, k = _draw_after_every_fall("new", 3, tmp_path)  # k: the last new start
    start = learner.records[k]["data_start"]
    assert learner.data_start == start > 0 and learner.episodes[start].random
    R = learner.config.initial_rollouts
    assert sum(e.random for e in learner.episodes) == R * (1 + sum(fresh))
    # the GP's rows are the new start's transitions alone; data_seconds counts them all
    X, _ = learner.dataset()
    assert X.shape[0] == sum(e.num_steps for e in learner.episodes[start:])
    assert learner.records[k]["num_data"] == sum(
        e.num_steps for e in learner.episodes[start : start + R]
    )
    assert learner.data_seconds == pytest.approx(sum(e.num_steps for e in learner.episodes) * 0.1)
    assert learner.records[k]["horizon"] == 4  # back to the initial horizon
    assert learner.best_trial["iteration"] >= k + 1  # trials before the new start forgotten
    resumed = make_learner(env=Fence(0.2), **kw).resume(tmp_path)
    assert resumed.data_start == start
    torch.testing.assert_close(resumed.dataset()[0], X)
    with pytest.raises(ValueError, match="fresh_policy_data must be 'keep', 'new' or 'random'"):
        PILCOConfig(fresh_policy_data="drop").validate()


def test_fresh_policy_on_the_random_data_forgets_the_earlier_trials(tmp_path):
    """``fresh_policy_data="random"``: after a fresh draw the GP learns from the random
    rollouts and the trials from the draw on, with no new random rollouts; every episode
    still counts as data, and a resumed run keeps where the kept trials start."""
    learner, kw, _, k = _draw_after_every_fall("random", 4, tmp_path)  # k: the last draw
    start = learner.records[k]["trials_start"]
    R = learner.config.initial_rollouts
    assert learner.trials_start == start == R + k  # the random rollouts, then k trials
    assert sum(e.random for e in learner.episodes) == R  # no new random rollouts
    kept = learner.episodes[:R] + learner.episodes[start:]
    assert [id(e) for e in learner.gp_episodes()] == [id(e) for e in kept]
    X, _ = learner.dataset()
    assert X.shape[0] == sum(e.num_steps for e in kept)
    assert learner.records[k]["num_data"] == sum(e.num_steps for e in learner.episodes[:R])
    assert learner.data_seconds == pytest.approx(sum(e.num_steps for e in learner.episodes) * 0.1)
    assert learner.records[k]["horizon"] == 4  # back to the initial horizon
    # the draw's GP is the first iteration's: the same data and a fit from scratch
    assert learner.records[k]["num_data"] == learner.records[0]["num_data"]
    resumed = make_learner(env=Fence(0.2), **kw).resume(tmp_path)
    assert resumed.trials_start == start
    torch.testing.assert_close(resumed.dataset()[0], X)


def test_a_new_start_given_a_first_starts_generator_and_policy_repeats_it():
    """A new start (``fresh_policy_data="new"``) from the generator state and policy a
    first start had repeats that first start's iterations to the last bit: nothing of
    the episodes, GPs, trials or horizon before it reaches the new start."""
    kw = dict(fresh_policy_data="new", initial_horizon=4, horizon_increment=2, **_QUICK)
    kw["warm_start"] = "best_trial"  # so a best trial kept from before would show
    first = make_learner(**kw)
    theta0 = [p.detach().clone() for p in first.policy.parameters()]
    rng0 = copy.deepcopy(first.rng)
    first.initial_data()
    a = [first.step() for _ in range(3)]
    # another seed's learner, two iterations in; then one new start with first's draws
    other = make_learner(seed=1, **kw)
    other.initial_data()
    before = [other.step() for _ in range(2)]
    force_new_start(other, rng0, theta0)
    b = [other.step() for _ in range(3)]
    assert [r["fresh_policy"] for r in b] == [True, False, False]  # one new start
    assert b[0]["fresh_policy"] and b[0]["data_start"] == 1 + len(before)
    assert other.data_seconds > first.data_seconds  # the old episodes still count
    same = ["horizon", "num_data", "objective_before", "objective_after", "evaluations"]
    same += ["incurred_cost", "trial_score", "episode_seed", "trial_lasted"]
    same += ["pred_state_mean", "pred_state_std", "actual_states"]
    for ra, rb in zip(a, b, strict=True):
        assert {k: rb[k] for k in same} == {k: ra[k] for k in same}
    for p, q in zip(first.policy.parameters(), other.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="fresh_policy_data='new'"):
        force_new_start(make_learner(**_QUICK), rng0, theta0)


def test_start_states_join_p_x0_in_the_objective_only(tmp_path):
    """``start_states``: the objective starts from p(x_0) and the best trial's states at
    evenly spaced steps (``N(x_t, start_state_var I)``); the recorded prediction, the
    trials and the restarts keep p(x_0)."""
    learner = make_learner(start_states=3, start_state_var=2e-3, **_QUICK)
    assert learner.search_state()[0] is learner.initial_state  # no trial yet
    learner.learn(2, checkpoint_dir=tmp_path)
    best = learner.best_trial
    ep = learner.episodes[best["episode"]]
    assert best["episode"] == best["iteration"]  # one random rollout before the trials
    start, steps = learner.search_state()
    assert steps == [2, 4, 6]  # round(k 8 / 4)
    assert start.mean.shape == (4, 1) and start.cov.shape == (4, 1, 1)
    torch.testing.assert_close(start.mean[0], learner.initial_state.mean)
    torch.testing.assert_close(start.mean[1:], ep.states[steps])
    torch.testing.assert_close(start.cov[1:], torch.full((3, 1, 1), 2e-3, dtype=torch.float64))
    # the objective is the mixture's; the prediction of p(x_0) alone is another number
    with torch.no_grad():
        _, mix_mean, _ = learner.predict(initial_state=start)
        _, alone, _ = learner.predict()
        assert learner.objective().item() == pytest.approx(mix_mean.mean().item(), rel=1e-12)
    assert abs(mix_mean.mean().item() - alone.mean().item()) > 1e-6
    rec = learner.records[1]
    assert rec["search_start_iteration"] == 1 and len(rec["search_start_steps"]) == 3
    assert learner.records[0]["search_start_steps"] == []
    # the checkpoint keeps which trial it was
    resumed = make_learner(start_states=3, start_state_var=2e-3, **_QUICK).resume(tmp_path)
    torch.testing.assert_close(resumed.search_state()[0].mean, start.mean)
    # a short best trial gives fewer, distinct steps
    learner.episodes[best["episode"]] = Episode(
        ep.states[:3], ep.actions[:2], ep.costs[:3], random=False, seed=0
    )
    assert learner.search_state()[1] == [1, 2]
    assert make_learner(**_QUICK).search_state()[1] == []  # off by default
    for bad in (dict(start_states=-1), dict(start_state_var=0.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            make_learner(**bad)


def test_start_states_with_particles_draw_the_start_from_the_mixture(tmp_path):
    """With particles, the objective's start is `N` particles of the mixture, particle
    ``i`` from component ``i mod (1+K)``, the same draws throughout one search (so the
    objective and population_objective agree), new ones at the next iteration."""
    N, K, v = 12, 2, 1e-6
    learner = make_learner(tp.ParticleSampling(N), start_states=K, start_state_var=v, **_QUICK)
    assert learner.search_state()[0] is learner.initial_state  # no trial yet
    learner.learn(1, checkpoint_dir=tmp_path)
    start, steps = learner.search_state()
    assert isinstance(start, tp.Particles) and start.samples.shape == (N, 1)
    ep = learner.episodes[learner.best_trial["episode"]]
    means = torch.cat([learner.initial_state.mean[None], ep.states[steps]])  # `(1+K) x 1`
    which = torch.arange(N) % (1 + K)
    # p(x_0)'s particles within its spread (sd 0.05), the trial's within sqrt(v)
    err = (start.samples - means[which]).abs()[:, 0]
    assert float(err[which == 0].max()) < 4 * 0.05
    assert float(err[which > 0].max()) < 5 * v**0.5
    # one search, one set of draws: the objective is deterministic and population agrees
    again = learner.search_state()[0]
    assert torch.equal(again.samples, start.samples)
    with torch.no_grad():
        J = learner.objective().item()
        theta = _flat(learner.policy)[None]
        assert learner.population_objective(theta).item() == pytest.approx(J, rel=1e-12)
    # the same start after a resume; new draws at the next iteration
    resumed = make_learner(tp.ParticleSampling(N), start_states=K, start_state_var=v, **_QUICK)
    resumed.resume(tmp_path)
    assert torch.equal(resumed.search_state()[0].samples, start.samples)
    learner.learn(2)
    assert not torch.equal(learner.search_state()[0].samples, start.samples)


def test_start_states_from_the_longest_trial():
    """``start_states_from="longest_trial"``: the states of the trial that lasted most
    (the latest of those), not the best-scoring one; the record names its episode."""
    learner = make_learner(start_states=2, start_states_from="longest_trial", **_QUICK)
    learner.learn(2)
    # the first trial made short and the best: the longest (and latest) is the second
    first = learner.episodes[1]
    learner.episodes[1] = Episode(
        first.states[:4], first.actions[:3], first.costs[:4], random=False, seed=0
    )
    learner.best_trial["episode"] = 1
    start, steps = learner.search_state()
    ep = learner.episodes[2]
    assert steps == [3, 5]  # round(k 8 / 3)
    torch.testing.assert_close(start.mean[1:], ep.states[steps])
    rec = learner.records[-1]
    assert rec["search_start_iteration"] is None and rec["search_start_episode"] == 1
    # the best trial's, by default
    best = make_learner(start_states=2, **_QUICK)
    best.learn(2)
    rec = best.records[-1]
    assert rec["search_start_iteration"] == 1 and rec["search_start_episode"] == 1
    with pytest.raises(ValueError, match="start_states_from"):
        make_learner(start_states_from="worst_trial")


def test_objective_models_average_the_objective_over_the_last_fits(tmp_path):
    """``objective_models = M``: the objective is the mean of the objective under the
    current GP and the ``M - 1`` fits before it, each with its own data; the recorded
    prediction is the current GP's; the past fits survive a checkpoint."""
    learner = make_learner(objective_models=3, **_QUICK)
    learner.learn(3, checkpoint_dir=tmp_path)
    assert [r["objective_models"] for r in learner.records] == [1, 2, 3]
    past = learner.past_models
    assert len(past) == 2
    # the fits of iterations 2 and 1: the data before each of the last two trials
    n = learner.num_transitions
    sizes = [m.train_inputs.shape[0] for m in (learner.model, *past)]
    steps = [e.num_steps for e in learner.episodes]
    assert sizes == [n - steps[-1], n - steps[-1] - steps[-2], n - sum(steps[-3:])]
    with torch.no_grad():
        values = []
        current = learner.model
        for m in (current, *past):
            learner.model = m
            values.append(learner.predict()[1].mean().item())
        learner.model = current
        # predict(model=...) is the same prediction under another fit
        for m, v in zip((current, *past), values, strict=True):
            assert learner.predict(model=m)[1].mean().item() == pytest.approx(v, rel=1e-12)
        assert learner.objective().item() == pytest.approx(np.mean(values), rel=1e-12)
        assert np.ptp(values) > 1e-8  # the fits differ
        rec = learner.predict()[1].mean().item()
    assert rec == pytest.approx(values[0], rel=1e-12)
    # resume: the same past fits, the same objective
    resumed = make_learner(objective_models=3, **_QUICK).resume(tmp_path)
    assert len(resumed.past_models) == 2
    with torch.no_grad():
        assert resumed.objective().item() == pytest.approx(learner.objective().item(), rel=1e-10)
    # off by default: nothing kept
    plain = make_learner(**_QUICK)
    plain.learn(2)
    assert plain.past_models == [] and plain.records[-1]["objective_models"] == 1
    with pytest.raises(ValueError, match="objective_models"):
        make_learner(objective_models=0)


def test_trials_per_iteration_apply_each_policy_from_several_starts(tmp_path):
    """``trials_per_iteration = K``: each iteration's policy runs K trials from their own
    resets; all their data joins the model; the record averages them; a resumed run is
    the uninterrupted one."""
    from torchpilco.pilco import trial_score

    K = 3
    learner = make_learner(trials_per_iteration=K, **_QUICK)
    learner.learn(2, checkpoint_dir=tmp_path / "full")
    trials = [e for e in learner.episodes if not e.random]
    assert len(learner.episodes) == 1 + 2 * K and len(trials) == 2 * K
    for i, r in enumerate(learner.records):
        mine = trials[i * K : (i + 1) * K]
        assert r["episode_seeds"] == [e.seed for e in mine] and len(set(r["episode_seeds"])) == K
        assert r["episode_seed"] == mine[0].seed
        assert not torch.equal(mine[0].states[0], mine[1].states[0])  # their own starts
        per_trial = [float(e.costs.mean()) for e in mine]
        assert r["incurred_costs_by_trial"] == per_trial
        assert r["incurred_cost"] == pytest.approx(np.mean(per_trial), rel=1e-12)
        scores = [trial_score(e, r["horizon"], None) for e in mine]
        assert r["trial_scores"] == scores
        assert r["trial_score"] == pytest.approx(np.mean(scores), rel=1e-12)
        steps = sum(e.num_steps for e in mine)
        assert r["data_seconds_after"] - r["data_seconds"] == pytest.approx(steps * learner.dt)
        torch.testing.assert_close(torch.tensor(r["actual_states"]), mine[0].states)
    # the second iteration's GP was fitted to every trial of the first
    assert learner.model.train_inputs.shape[0] == 8 + K * 8  # random rollout + 3 trials
    # the best trial: the iteration whose trials score lowest on average, its best trial
    best = learner.best_trial
    i = best["iteration"] - 1
    assert best["score"] == min(r["trial_score"] for r in learner.records)
    assert best["episode"] == 1 + i * K + int(np.argmin(learner.records[i]["trial_scores"]))
    # resume after one iteration: the same trials and records
    split = make_learner(trials_per_iteration=K, **_QUICK)
    split.learn(1, checkpoint_dir=tmp_path / "split")
    resumed = make_learner(trials_per_iteration=K, **_QUICK)
    resumed.learn(2, checkpoint_dir=tmp_path / "split", resume=True)
    for a, b in zip(resumed.episodes, learner.episodes, strict=True):
        assert torch.equal(a.states, b.states) and torch.equal(a.actions, b.actions)
    for ra, rb in zip(resumed.records, learner.records, strict=True):
        for key in (*_SAME, "episode_seeds", "trial_scores"):
            assert ra[key] == rb[key], key
    # one trial: the record's lists hold the one trial (PILCO)
    one = make_learner(**_QUICK)
    one.learn(1)
    r = one.records[0]
    assert r["episode_seeds"] == [r["episode_seed"]] and r["trial_scores"] == [r["trial_score"]]
    with pytest.raises(ValueError, match="trials_per_iteration"):
        make_learner(trials_per_iteration=0)


# -- crashes ---------------------------------------------------------------------------------
class Flaky(tp.MomentMatching):
    """Moment matching that breaks down from the ``fail_at``-th rollout on (``once``: only then)."""

    def __init__(self, fail_at: int, how: str = "nan", once: bool = False):
        super().__init__()
        self.fail_at, self.how, self.once, self.calls, self.armed = fail_at, how, once, 0, False

    def rollout(self, model, policy, x0, horizon, augment=None, policy_dims=None):
        states = super().rollout(model, policy, x0, horizon, augment, policy_dims)
        if not self.armed:
            return states
        self.calls += 1
        if self.calls == self.fail_at or (self.calls > self.fail_at and not self.once):
            if self.how == "cholesky":
                raise torch.linalg.LinAlgError(
                    "linalg.cholesky: The factorization could not be completed"
                )
            if self.how == "bug":
                raise RuntimeError("mat1 and mat2 shapes cannot be multiplied")
            last = states[-1]
            states[-1] = tp.Gaussian(last.mean * math.nan, last.cov, validate=False)
        return states


def _armed_learner(fail_at: int, how: str = "nan", once: bool = False, **cfg):
    prop = Flaky(fail_at, how, once)
    learner = make_learner(prop, **cfg)
    learner.initial_data()
    learner.fit_model()
    prop.armed = True
    return learner, prop


@pytest.mark.parametrize("how", ["nan", "cholesky"])
def test_crash_keeps_best_policy_so_far(how, caplog):
    learner, prop = _armed_learner(fail_at=6, how=how, max_rejected_in_a_row=0)
    with caplog.at_level(logging.WARNING, logger="torchpilco.pilco"):
        summary = learner.optimize_policy()
    assert summary["crashed"]
    assert (
        ("non-finite" in summary["message"]) if how == "nan" else ("cholesky" in summary["message"])
    )
    assert "kept the last good policy" in caplog.text
    assert summary["evaluations"] == 5  # the five good evaluations before the failure
    assert summary["crashes"] == 3  # the failure, then two retries that fail as well
    # the policy kept is the best evaluated one: its objective (with a sound propagator)
    prop.armed = False
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    assert summary["objective_after"] <= summary["objective_before"]
    assert all(torch.isfinite(p).all() for p in learner.policy.parameters())


@pytest.mark.parametrize("how", ["nan", "cholesky"])
def test_lasting_failure_is_rejected_and_best_policy_kept(how):
    # every point after the 5th fails: the line search steps back until L-BFGS stops
    learner, prop = _armed_learner(fail_at=6, how=how)
    summary = learner.optimize_policy()
    assert summary["evaluations"] == 5 and summary["rejected"] >= 1
    prop.armed = False
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    assert summary["objective_after"] <= summary["objective_before"]


def test_failed_trial_point_is_rejected_and_the_run_goes_on():
    # one failure at the 4th evaluation (a line-search trial point): rejected, and the
    # same L-BFGS run goes on from the good points
    learner, prop = _armed_learner(fail_at=4, once=True, policy_max_evals=12)
    summary = learner.optimize_policy()
    assert not summary["crashed"] and summary["rejected"] == 1
    assert summary["evaluations"] > 4  # it went on after the failure
    prop.armed = False
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    assert summary["objective_after"] < summary["objective_before"]
    with pytest.raises(ValueError, match="crash_retries"):
        PILCOConfig(crash_retries=-1).validate()
    with pytest.raises(ValueError, match="max_rejected_in_a_row"):
        PILCOConfig(max_rejected_in_a_row=-1).validate()


def test_transient_crash_without_rejection_is_survived():
    # with rejection off, one failure stops the run: a fresh optimiser goes on from the
    # best point with half the step
    learner, prop = _armed_learner(fail_at=4, once=True, policy_max_evals=12)
    learner.config.max_rejected_in_a_row = 0
    summary = learner.optimize_policy()
    assert summary["crashed"] and summary["crashes"] == 1 and summary["rejected"] == 0
    assert summary["evaluations"] > 4
    prop.armed = False
    with torch.no_grad():
        assert learner.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)


def test_a_non_finite_step_of_the_optimiser_ends_it_without_evaluations(monkeypatch):
    # torch's strong-Wolfe cubic step between two points of equal value and zero slope
    # (a plateau; torch 2.13's _cubic_interpolate) is NaN; the NaN parameters it leads
    # to are not evaluated and rejected one by one but end that optimiser, and a fresh
    # one goes on from the best point
    learner = make_learner(policy_max_evals=12)
    learner.initial_data()
    learner.fit_model()
    make = learner._make_optimizer
    poisoned = {"calls": 0}

    def make_poisoned(params, scale=1.0, max_evals=None):
        opt = make(params, scale, max_evals)
        step = opt.step

        def poisoned_step(closure):
            def poisoning_closure():
                poisoned["calls"] += 1
                if poisoned["calls"] == 4:  # a trial point of the first optimiser's line search
                    with torch.no_grad():
                        for p in params:
                            p.fill_(math.nan)
                return closure()

            return step(poisoning_closure)

        opt.step = poisoned_step  # type: ignore[method-assign]
        return opt

    monkeypatch.setattr(learner, "_make_optimizer", make_poisoned)
    evaluated_nan = []
    objective = learner.objective

    def watched_objective():
        evaluated_nan.append(not all(torch.isfinite(p).all() for p in learner.policy.parameters()))
        return objective()

    monkeypatch.setattr(learner, "objective", watched_objective)
    summary = learner.optimize_policy()
    assert not any(evaluated_nan)  # no evaluation at the NaN parameters
    assert summary["crashed"] and summary["crashes"] == 1 and summary["rejected"] == 0
    assert "non-finite policy parameters" in summary["message"]
    assert summary["evaluations"] > 3  # the fresh optimiser went on
    assert all(torch.isfinite(p).all() for p in learner.policy.parameters())
    with torch.no_grad():
        assert objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    assert summary["objective_after"] < summary["objective_before"]


def test_crash_at_first_evaluation_keeps_previous_policy_and_is_recorded():
    learner, prop = _armed_learner(fail_at=1)
    before = [p.detach().clone() for p in learner.policy.parameters()]
    record = learner.step()  # fit, optimise (crashes), predict, apply, record
    assert record["crashed"] and "non-finite" in record["message"]
    for p, q in zip(learner.policy.parameters(), before, strict=True):
        assert torch.equal(p, q)
    assert learner.iteration == 1 and len(learner.episodes) == 2  # the loop went on


def test_programming_errors_are_not_swallowed():
    learner, _ = _armed_learner(fail_at=1, how="bug")
    with pytest.raises(RuntimeError, match="shapes"):
        learner.optimize_policy()


def test_optimization_crash_is_runtime_error():
    assert issubclass(OptimizationCrash, RuntimeError)


# -- augmentation, feature selection and input checks ------------------------------------------
def test_angle_features_moments_match_monte_carlo():
    aug = AngleAugmentation(3, [2])
    assert aug.dim == 5 and aug.sin_dims == [3] and aug.cos_dims == [4]
    assert aug.without_angles() == [0, 1, 3, 4]
    m = torch.tensor([0.3, -0.2, 2.5])
    A = torch.tensor([[0.3, 0.0, 0.0], [0.1, 0.2, 0.0], [0.2, -0.1, 0.4]])
    x = tp.Gaussian(m, A @ A.mT)
    z = aug(x)
    assert isinstance(z, tp.Gaussian) and z.dim == 5
    N = 400_000
    s = aug.points(x.sample(N, generator=torch.Generator().manual_seed(0)))
    mc_mean, mc_cov = s.mean(0), torch.cov(s.mT)
    se = (s.var(0) / N).sqrt()
    assert ((z.mean - mc_mean).abs() < 5 * se).all()
    # the covariance entries' standard errors, from the fourth moments
    c = s - mc_mean
    se_cov = ((c.unsqueeze(-1) * c.unsqueeze(-2)).var(0) / N).sqrt()
    assert ((z.cov - mc_cov).abs() < 5 * se_cov + 1e-12).all()
    # particles stay particles
    p = aug(tp.Particles(x.sample(10)))
    assert isinstance(p, tp.Particles) and p.samples.shape == (10, 5)


def test_angle_features_reject_bad_input():
    with pytest.raises(ValueError, match="out of range"):
        AngleAugmentation(2, [2])
    with pytest.raises(ValueError, match="state_dim"):
        AngleAugmentation(0, [])
    aug = AngleAugmentation(2, [0])
    with pytest.raises(ValueError, match="2-dim states"):
        aug.points(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="2-dim states"):
        aug(tp.Gaussian(torch.zeros(3), torch.eye(3)))
    with pytest.raises(TypeError, match="Gaussian or a Tensor"):
        aug([0.0, 1.0])


def test_augmented_dataset_and_feature_selection():
    learner = make_learner()
    learner.augment = AngleAugmentation(1, [0])
    learner.aug_dim = learner._aug_dim()
    learner.features = learner._features([1, 2, 3])
    learner.policy_dims = [0]
    learner.initial_data()
    X, Y = learner.dataset()
    x = learner.episodes[0].states
    assert X.shape == (8, 4) and Y.shape == (8, 1)
    assert torch.allclose(X[:, 1], torch.sin(x[:-1, 0])) and torch.allclose(
        X[:, 2], torch.cos(x[:-1, 0])
    )
    assert torch.equal(Y, x[1:] - x[:-1])
    model = learner.fit_model()
    assert model.feature_mask.tolist() == [[False, True, True, True]]
    with torch.no_grad():
        assert math.isfinite(learner.objective().item())


class IntegratorWithSpeed(Integrator):
    """The integrator observed with its mean speed over the last period: ``[x; v]``."""

    def __init__(self):
        super().__init__(noise=0.0)
        self.observation_space = spaces.Box(-100.0, 100.0, shape=(2,), dtype=np.float64)
        self.speed = 0.0

    def _obs(self):
        return np.array([self.state[0], self.speed])

    def reset(self, *, seed=None, options=None):
        self.speed = 0.0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        before = self.state[0]
        _, reward, terminated, truncated, info = super().step(action)
        self.speed = (self.state[0] - before) / self.dt
        return self._obs(), reward, terminated, truncated, info


def _speed_learner(absolute=(1,)):
    torch.manual_seed(0)
    policy = LinearPolicy(1, 1, max_action=1.0)
    with torch.no_grad():
        policy.weight.mul_(0.1)
        policy.bias.zero_()
    # reward the speed: v* = 2 (the integrator's top speed is 3)
    cost = SaturatingCost(target=torch.tensor([2.0]), weight=torch.tensor([1 / 3**2]), dims=[1])
    x0 = tp.Gaussian(torch.zeros(2), 0.05**2 * torch.eye(2))
    config = PILCOConfig(seed=0, policy_iterations=12, policy_max_evals=15, progress=False)
    config.fit.max_iter = 20
    # no GP sees v (the dynamics do not depend on it); its GP predicts its next value
    return PILCO(
        IntegratorWithSpeed(), policy, cost, tp.MomentMatching(), 8, x0, config,
        policy_dims=[0], features=[0, 2], absolute_targets=absolute,
    )  # fmt: skip


def test_absolute_targets_dataset_model_and_checkpoint(tmp_path):
    learner = _speed_learner()
    learner.initial_data()
    X, Y = learner.dataset()
    x = learner.episodes[0].states
    torch.testing.assert_close(Y[:, 0], x[1:, 0] - x[:-1, 0])
    torch.testing.assert_close(Y[:, 1], x[1:, 1])  # the value, not the change
    records = learner.learn(1, checkpoint_dir=tmp_path)
    assert learner.model.absolute_targets == (1,)
    # one iteration learns the speed the cost asks for, and the model predicts its cost
    trial = learner.episodes[-1].states[1:, 1]
    assert (trial - 2.0).abs().max() < 0.1, trial
    assert records[-1]["incurred_cost"] < 0.2 * float(learner.episodes[0].costs.mean())
    assert abs(records[-1]["predicted_cost"] - records[-1]["incurred_cost"]) < 0.01
    resumed = _speed_learner()
    resumed.resume(tmp_path)
    assert resumed.model.absolute_targets == (1,)
    with pytest.raises(ValueError, match="absolute_targets"):
        _speed_learner(absolute=()).resume(tmp_path)
    with pytest.raises(ValueError, match="out of range"):
        _speed_learner(absolute=(2,))


def test_bad_arguments_are_rejected():
    env = Integrator()
    policy = LinearPolicy(1, 1, max_action=1.0)
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1.0]))
    x0 = tp.Gaussian(torch.zeros(1), torch.eye(1))
    mm = tp.MomentMatching()
    with pytest.raises(ValueError, match="horizon"):
        PILCO(env, policy, cost, mm, 0, x0)
    with pytest.raises(ValueError, match="initial_state"):
        PILCO(env, policy, cost, mm, 5, tp.Gaussian(torch.zeros(2), torch.eye(2)))
    with pytest.raises(TypeError, match="Propagator"):
        PILCO(env, policy, cost, "moment_matching", 5, x0)
    with pytest.raises(TypeError, match="Cost"):
        PILCO(env, policy, lambda x: x, mm, 5, x0)
    with pytest.raises(ValueError, match="policy_dims"):
        PILCO(env, policy, cost, mm, 5, x0, policy_dims=[3])
    with pytest.raises(ValueError, match="features"):
        PILCO(env, policy, cost, mm, 5, x0, features=[7])
    with pytest.raises(ValueError, match="optimizer"):
        PILCO(env, policy, cost, mm, 5, x0, PILCOConfig(optimizer="sgd"))
    with pytest.raises(ValueError, match="initial_rollouts"):
        PILCOConfig(initial_rollouts=0).validate()
    with pytest.raises(RuntimeError, match="no data"):
        PILCO(env, policy, cost, mm, 5, x0).dataset()


def test_random_action_scale_shrinks_the_random_actions_about_the_centre():
    """``random_action_scale = s``: random actions uniform on the middle ``s`` of the
    action space; ``s = 1`` draws the very numbers of the whole space."""
    full = make_learner(seed=3).rollout(400, random=True, seed=1).actions
    assert full.abs().max() > 0.95
    for s in (0.25, 0.5):
        a = make_learner(seed=3, random_action_scale=s).rollout(400, random=True, seed=1)
        # the same uniform draws, mapped onto [-s, s]: u = s * u_full
        torch.testing.assert_close(a.actions, s * full, rtol=0, atol=1e-12)
        assert a.actions.abs().max() <= s
    one = make_learner(seed=3, random_action_scale=1.0).rollout(400, random=True, seed=1)
    assert torch.equal(one.actions, full)
    for bad in (0, -0.5, 1.5, float("nan")):
        with pytest.raises(ValueError, match="random_action_scale must be in"):
            PILCOConfig(random_action_scale=bad).validate()


def test_random_action_hold_holds_each_draw_for_that_many_steps():
    """``random_action_hold = h``: a new uniform draw every ``h`` steps, the draws those
    of ``h = 1`` in order (one per block), and the policy's actions unaffected."""
    every = make_learner(seed=3).rollout(400, random=True, seed=1).actions
    for h in (2, 5):
        held = make_learner(seed=3, random_action_hold=h).rollout(400, random=True, seed=1)
        a = held.actions
        assert a.shape == every.shape
        blocks = a.reshape(-1, h, a.shape[-1])
        assert torch.equal(blocks, blocks[:, :1].expand_as(blocks))
        # the loop's generator draws once per block, so the blocks get the first draws
        torch.testing.assert_close(blocks[:, 0], every[: blocks.shape[0]], rtol=0, atol=0)
    pol = make_learner(seed=3).rollout(50, seed=1).actions
    torch.testing.assert_close(
        make_learner(seed=3, random_action_hold=4).rollout(50, seed=1).actions, pol
    )
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="random_action_hold must be an integer"):
            PILCOConfig(random_action_hold=bad).validate()


# -- the recording -----------------------------------------------------------------------------
def _entities(path) -> set[str]:
    import rerun.chunk

    return {c.entity_path for c in rerun.chunk.RrdReader(str(path)).stream()}


def test_recording_has_predictions_actuals_and_costs(tmp_path):
    learner = make_learner()
    learner.learn(1, recording=tmp_path / "run.rrd", state_names=["pos"])
    ents = _entities(tmp_path / "run.rrd")
    for leaf in ("mean", "upper", "lower", "actual"):
        assert f"/iterations/001/state/pos/{leaf}" in ents
    for leaf in ("predicted", "upper", "lower", "incurred"):
        assert f"/iterations/001/cost/{leaf}" in ents
    assert {"/learning_curve/predicted", "/learning_curve/incurred"} <= ents


def test_rerun_helpers_check_shapes(tmp_path):
    rec = tprr.open_recording(tmp_path / "sub" / "x.rrd")
    t = np.arange(3) * 0.1
    with pytest.raises(ValueError, match="same length"):
        tprr.log_series(rec, "a", t, np.zeros(4))
    with pytest.raises(ValueError, match="do not match"):
        tprr.log_prediction(rec, "b", t, np.zeros((3, 2)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="names"):
        tprr.log_prediction(rec, "b", t, np.zeros((3, 2)), np.zeros((3, 2)), names=["a"])
    with pytest.raises(ValueError, match="drawings"):
        tprr.log_line_strips_2d(rec, "c", t, [[np.zeros((2, 2))]])
    tprr.log_line_strips_2d(rec, "c", t, [[np.zeros((2, 2))]] * 3)
    tprr.log_learning_curve(rec, 1, 2.0, 0.5, math.nan)
    tprr.close_recording(rec)
    assert {"/c", "/learning_curve/predicted"} <= _entities(tmp_path / "sub" / "x.rrd")


def test_predicted_costs_are_the_per_step_expected_costs():
    for prop in (tp.MomentMatching(), tp.ParticleSampling(num_particles=30, seed=0)):
        learner = make_learner(prop)
        learner.initial_data()
        learner.fit_model()
        with torch.no_grad():
            states, mean, var = learner.predict()
            assert len(states) == 9 and mean.shape == var.shape == (9,)
            for s, m, v in zip(states, mean, var, strict=True):
                e = learner.cost.expected(s)
                assert m.item() == pytest.approx(e.mean.item(), rel=1e-12, abs=1e-15)
                assert v.item() == pytest.approx(e.var.item(), rel=1e-12, abs=1e-15)
            assert learner.objective().item() == pytest.approx(mean.mean().item(), rel=1e-12)


def test_search_initial_state_is_the_objectives_start_only():
    """``search_initial_state``: the objective (and ``start_states``' mixture) starts from
    it; the prediction recorded before each trial keeps ``initial_state``, the trials'."""
    wide = tp.Gaussian(torch.tensor([0.2]), 0.3**2 * torch.eye(1))
    plain = make_learner(**_QUICK)
    assert plain.search_initial_state is plain.initial_state
    learner = make_learner(start_states=2, **_QUICK)
    learner.search_initial_state = wide.to(torch.float64)
    learner.learn(1)
    with torch.no_grad():
        _, narrow, _ = learner.predict()  # the record's policy and model
        _, spread, _ = learner.predict(initial_state=learner.search_initial_state)
    record = learner.records[0]
    assert record["predicted_cost"] == pytest.approx(narrow.mean().item(), rel=1e-12)
    assert abs(spread.mean().item() - narrow.mean().item()) > 1e-3
    start, steps = learner.search_state()
    assert len(steps) == 2
    torch.testing.assert_close(start.mean[0], wide.mean.double())
    torch.testing.assert_close(start.cov[0], wide.cov.double())
    # the constructor: the same checks as initial_state, named
    env, pol = Integrator(), LinearPolicy(1, 1, max_action=1.0)
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1.0]))
    x0 = tp.Gaussian(torch.zeros(1), torch.eye(1))
    two = tp.Gaussian(torch.zeros(2), torch.eye(2))
    with pytest.raises(ValueError, match="search_initial_state is 2-dimensional"):
        PILCO(env, pol, cost, tp.MomentMatching(), 8, x0, search_initial_state=two)
    with pytest.raises(TypeError, match="search_initial_state must be a torchpilco.Gaussian"):
        PILCO(env, pol, cost, tp.MomentMatching(), 8, x0, search_initial_state=torch.zeros(1))
    mix = tp.Gaussian(torch.zeros(3, 1), torch.eye(1).expand(3, 1, 1))
    with pytest.raises(ValueError, match="a mixture search_initial_state"):
        PILCO(env, pol, cost, tp.ParticleSampling(10), 8, x0, search_initial_state=mix)
    built = PILCO(env, pol, cost, tp.MomentMatching(), 8, x0, search_initial_state=mix)
    assert built.search_initial_state.mean.shape == (3, 1)
    assert built.search_initial_state.mean.dtype == torch.float64


def test_mixture_initial_state_averages_the_component_objectives():
    """A `K x D` p(x_0) is an equal-weight mixture: J is the mean of the components' J."""
    learner = make_learner()
    learner.initial_data()
    learner.fit_model()
    means = torch.tensor([[-0.2], [0.0], [0.3]])
    covs = torch.tensor([0.01, 0.02, 0.005]).reshape(3, 1, 1)
    singles = []
    for k in range(3):
        learner.initial_state = tp.Gaussian(means[k], covs[k])
        with torch.no_grad():
            singles.append(learner.predict()[1:])
    learner.initial_state = tp.Gaussian(means, covs)
    with torch.no_grad():
        states, mean, var = learner.predict()
    assert states[-1].mean.shape == (3, 1) and mean.shape == var.shape == (9,)
    ms = torch.stack([m for m, _ in singles])  # K x T+1
    vs = torch.stack([v for _, v in singles])
    torch.testing.assert_close(mean, ms.mean(0), rtol=1e-12, atol=1e-14)
    # the mixture's variance: within-component plus between-component spread
    torch.testing.assert_close(var, vs.mean(0) + ms.var(0, unbiased=False), rtol=1e-10, atol=1e-14)
    # and it is differentiable: one backward through the vectorised rollout
    J = learner.objective()
    grads = torch.autograd.grad(J, list(learner.policy.parameters()))
    assert all(torch.isfinite(g).all() for g in grads)
    arrays = learner._prediction_arrays(learner.horizon)
    assert len(arrays["state_mean"]) == 9 and len(arrays["state_mean"][0]) == 1


def test_mixture_initial_state_needs_a_gaussian_propagator():
    env = Integrator()
    policy = LinearPolicy(1, 1, max_action=1.0)
    cost = SaturatingCost(target=torch.tensor([1.0]), weight=torch.tensor([1.0]))
    x0 = tp.Gaussian(torch.zeros(3, 1), torch.eye(1).expand(3, 1, 1))
    with pytest.raises(ValueError, match="mixture initial_state"):
        PILCO(env, policy, cost, tp.ParticleSampling(20), 5, x0)
    with pytest.raises(TypeError, match="initial_state"):
        PILCO(
            env,
            policy,
            cost,
            tp.MomentMatching(),
            5,
            tp.Gaussian(torch.zeros(2, 2, 1), torch.eye(1).expand(2, 2, 1, 1)),
        )


def test_json_outputs_are_strict_and_replace_atomically(tmp_path, monkeypatch):
    from torchpilco._io import write_json

    path = tmp_path / "out" / "summary.json"
    write_json(path, {"a": math.nan, "b": [1.0, -math.inf], "c": {"d": 2}})
    assert json.loads(path.read_text()) == {"a": None, "b": [1.0, None], "c": {"d": 2}}
    assert not (tmp_path / "out" / "summary.json.tmp").exists()
    # allow_nan keeps what json.load reads back as NaN (a checkpoint's rows)
    write_json(tmp_path / "rows.json", {"a": math.nan}, allow_nan=True)
    assert math.isnan(json.loads((tmp_path / "rows.json").read_text())["a"])
    # a failure while writing leaves the previous file whole
    monkeypatch.setattr(json, "dump", lambda *a, **k: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        write_json(path, {"a": 1})
    assert json.loads(path.read_text())["c"] == {"d": 2}


# -- CMA-ES ----------------------------------------------------------------------------------
def _flat(policy) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in policy.parameters()])


def test_population_objective_is_the_objective_of_each_member():
    """With particles (common random numbers), exploration and two GP fits, as objective()."""
    learner = make_learner(tp.ParticleSampling(15), exploration=-0.5, objective_models=2, **_QUICK)
    learner.learn(1)
    learner.fit_model()  # the second fit: the objective averages over both
    assert len(learner.past_models) == 1
    g = torch.Generator().manual_seed(0)
    theta = _flat(learner.policy) + 0.5 * torch.randn(4, 2, generator=g)
    values = learner.population_objective(theta)
    assert values.shape == (4,) and not values.requires_grad
    for k in range(4):
        with torch.no_grad():
            learner.policy.weight.copy_(theta[k, :1].reshape(1, 1))
            learner.policy.bias.copy_(theta[k, 1:])
            assert values[k].item() == pytest.approx(learner.objective().item(), rel=1e-12)
    with pytest.raises(ValueError, match=r"`S x 2`"):
        learner.population_objective(theta[:, :1])
    mm = make_learner()
    mm.initial_data()
    mm.fit_model()
    with pytest.raises(ValueError, match="needs ParticleSampling"):
        mm.population_objective(theta)


def test_cmaes_optimizer_finds_a_better_policy_reproducibly():
    """optimizer='cmaes': lowers the particle objective, keeps the best member, draws its
    random numbers from the loop's generator (numpy's global one untouched)."""
    cfg = dict(optimizer="cmaes", cmaes_generations=8, cmaes_popsize=6, cmaes_sigma=0.5)
    results = []
    for _ in range(2):
        learner = make_learner(tp.ParticleSampling(10), **cfg)
        learner.initial_data()
        learner.fit_model()
        state = np.random.get_state()[1].copy()  # noqa: NPY002 (the global generator)
        summary = learner.optimize_policy()
        assert (np.random.get_state()[1] == state).all()  # noqa: NPY002
        assert summary["objective_after"] < summary["objective_before"]
        assert summary["evaluations"] == 1 + 8 * 6 and not summary["crashed"]
        with torch.no_grad():
            assert learner.objective().item() == pytest.approx(
                summary["objective_after"], rel=1e-10
            )
        results.append(_flat(learner.policy))
    torch.testing.assert_close(results[0], results[1], rtol=0, atol=0)
    # keep="last": the search distribution's mean, valued again
    last = make_learner(tp.ParticleSampling(10), keep="last", **cfg)
    last.initial_data()
    last.fit_model()
    summary = last.optimize_policy()
    with torch.no_grad():
        assert last.objective().item() == pytest.approx(summary["objective_after"], rel=1e-10)
    # ... unless the start is better: a search led astray (here by a fake objective in
    # the generations, least at weight 0 and bias -pi/2: u = -1, away from the target)
    # keeps where it started
    wild = make_learner(tp.ParticleSampling(10), keep="last", **cfg)
    wild.initial_data()
    wild.fit_model()
    start = _flat(wild.policy)
    with torch.no_grad():
        before = wild.objective().item()
    real = wild.population_objective
    astray = torch.tensor([0.0, -math.pi / 2])
    wild.population_objective = lambda th: (
        ((th - astray) ** 2).sum(-1) if th.shape[0] == 6 else real(th)
    )
    summary = wild.optimize_policy()
    assert summary["evaluations"] == 1 + 8 * 6  # it did search
    assert summary["objective_after"] == pytest.approx(before, rel=1e-10)
    torch.testing.assert_close(_flat(wild.policy), start, rtol=0, atol=0)
    # fresh draws every generation (members still share them): reproducible too, and
    # exploration is allowed whatever the particles' gradient estimator (none is used)
    fresh = []
    for _ in range(2):
        prop = tp.ParticleSampling(10, gradient="likelihood_ratio", common_random_numbers=False)
        lr = make_learner(prop, keep="last", exploration=-0.2, **cfg)
        lr.initial_data()
        lr.fit_model()
        assert math.isfinite(lr.optimize_policy()["objective_after"])
        fresh.append(_flat(lr.policy))
    torch.testing.assert_close(fresh[0], fresh[1], rtol=0, atol=0)
    # the loop runs with it
    records = make_learner(tp.ParticleSampling(10), **cfg).learn(2)
    assert records[-1]["incurred_cost"] < 0.6


def test_cmaes_settings_are_checked():
    with pytest.raises(ValueError, match="needs ParticleSampling"):
        make_learner(tp.MomentMatching(), optimizer="cmaes")
    for field, value in (("cmaes_generations", 0), ("cmaes_popsize", 1), ("cmaes_sigma", 0.0)):
        with pytest.raises(ValueError, match=field):
            PILCOConfig(optimizer="cmaes", **{field: value}).validate()
    with pytest.raises(ValueError, match="'lbfgs', 'adam' or 'cmaes'"):
        PILCOConfig(optimizer="bfgs").validate()


# -- the GP's prior mean ------------------------------------------------------------------
def test_linear_gp_mean_is_learned_checkpointed_and_checked(tmp_path):
    """``gp_mean="linear"``: the loop's GP has the linear mean, a resume restores it
    exactly, a learner with the other mean refuses the checkpoint by name, and a branch
    into the other mean fits a fresh GP."""
    full = make_learner(gp_mean="linear", **_QUICK)
    full.learn(2, checkpoint_dir=tmp_path / "full")
    assert full.model is not None and full.model.mean == "linear"
    W = full.model.linear_mean[0].detach()
    # the integrator's change is gain * dt * u: the mean's weight on u carries it
    assert W[0, 1] > 0.5 * abs(float(W[0, 0]))
    first = make_learner(gp_mean="linear", **_QUICK)
    first.learn(1, checkpoint_dir=tmp_path / "split")
    resumed = make_learner(gp_mean="linear", **_QUICK)
    resumed.learn(2, checkpoint_dir=tmp_path / "split", resume=True)
    for (ka, va), (kb, vb) in zip(
        resumed.model.state_dict().items(), full.model.state_dict().items(), strict=True
    ):
        assert ka == kb and torch.equal(va, vb)
    assert [r["predicted_cost"] for r in resumed.records] == [
        r["predicted_cost"] for r in full.records
    ]
    with pytest.raises(ValueError, match="linear prior mean but this learner"):
        make_learner(**_QUICK).resume(tmp_path / "full")
    zero = make_learner(**_QUICK).branch(tmp_path / "full")
    assert zero.model is None and zero.fit_model().mean == "zero"
    with pytest.raises(ValueError, match="gp_mean must be one of"):
        make_learner(gp_mean="quadratic")
