"""PILCO on the biped (biped_control): the residual environment, the evaluation, the smoke run."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import torch

from torchpilco.experiments.biped_control import (
    BipedControlConfig,
    ResidualBipedEnv,
    evaluate,
    run,
    state_names,
)


@pytest.fixture(scope="module")
def env() -> ResidualBipedEnv:
    """The default environment without reset noise (its run-up is simulated once)."""
    return ResidualBipedEnv(reset_noise=0.0, speed_noise=0.0)


def test_state_names_and_validation():
    names = state_names()
    assert len(names) == 24 and names[:3] == ("speed", "body_y", "left_hip_dx")
    assert names[-2:] == ("sin_phase", "cos_phase")
    assert state_names(hip_velocities=True)[-2:] == ("left_hip_dq", "right_hip_dq")
    BipedControlConfig().validate()
    with pytest.raises(ValueError, match="particles"):
        BipedControlConfig(propagator="moment_matching").validate()
    with pytest.raises(ValueError, match="policy_inputs"):
        BipedControlConfig(policy_inputs=("speed", "body_x")).validate()
    with pytest.raises(ValueError, match="sis_d"):
        BipedControlConfig(sis_d=25).validate()
    smoke = BipedControlConfig(smoke=True).effective()
    assert smoke.iterations == 1 and smoke.horizon_seconds <= 0.3 and smoke.threads == 1


def test_zero_correction_is_the_oscillator_run(env):
    """Without noise, a zero correction continues the oscillator's own run from standing."""
    from walkers.biped import simulate

    steps = 6  # 0.2 s at 30 Hz
    x, info = env.reset(seed=0)
    for _ in range(steps):
        x, _, terminated, _, info = env.step(np.zeros(2))
        assert not terminated
    ref = simulate(duration=env.start_time + steps * env.dt, torque_noise=0.0)
    obs = ref["states"][-1]
    assert not bool(ref["fell"])
    np.testing.assert_allclose(info["observation"], obs, atol=1e-6)
    # the state: the speed, the height, x relative to the body, the oscillator phase
    assert x[0] == pytest.approx(obs[0]) and x[1] == pytest.approx(obs[2])
    np.testing.assert_allclose(x[2:22:2], obs[3:23:2] - obs[1], atol=1e-12)
    np.testing.assert_allclose(x[3:22:2], obs[4:23:2], atol=1e-12)
    phi = env.oscillator.phase(env.start_time + steps * env.dt)
    np.testing.assert_allclose(x[22:24], [math.sin(phi), math.cos(phi)], atol=1e-9)
    i0 = int(round(env.start_time / float(ref["dt"])))  # the reset: the run at start_time
    assert info["distance"] == pytest.approx(obs[1] - ref["states"][i0][1], abs=1e-6)
    assert env.mean_speed == pytest.approx(info["distance"] / (steps * env.dt))


def test_correction_acts_and_is_bounded(env):
    outs = {}
    for a in (-1.0, 1.0, 10.0):
        env.reset(seed=0)
        x, *_ = env.step(np.full(2, a * env.max_correction))
        outs[a] = x
    # a correction changes the motion; beyond the bound it is clipped
    assert np.abs(outs[1.0] - outs[-1.0]).max() > 1e-3
    np.testing.assert_array_equal(outs[1.0], outs[10.0])
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def test_resets_are_seeded():
    noisy = ResidualBipedEnv(start_time=1.2, reset_noise=0.01, speed_noise=0.05)
    a, _ = noisy.reset(seed=3)
    b, _ = noisy.reset(seed=3)
    c, _ = noisy.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4


def test_a_fall_terminates_the_episode():
    # standing (before the oscillator starts), full reverse torque on both hips
    standing = ResidualBipedEnv(start_time=0.2, max_correction=10.0, reset_noise=0.0)
    standing.reset(seed=0)
    steps = 0
    terminated = False
    while not terminated and steps < 60:  # at most 2 s
        _, _, terminated, _, info = standing.step(np.array([-10.0, -10.0]))
        steps += 1
    assert terminated and info["fell"] and standing.fell
    assert math.isfinite(standing.mean_speed)


def test_evaluate_zero_policy_equals_the_oscillator(env):
    class Zero(torch.nn.Module):
        def forward(self, x):
            return torch.zeros(x.shape[0], 2, dtype=x.dtype)

    seeds = [5, 6]
    base = evaluate(env, None, [0], seeds, 0.2)
    same = evaluate(env, Zero(), [0], seeds, 0.2)
    assert base["speeds"] == same["speeds"] and base["falls"] == 0
    assert 1.0 < base["speed_mean"] < 2.5  # the oscillator's running speed
    assert len(base["speed_trace"][0]) == 7 and base["mean_abs_correction"] == 0.0


def test_smoke_run(tmp_path):
    cfg = BipedControlConfig(smoke=True, out=str(tmp_path / "bc"), recording="none")
    res = run(cfg)
    s = res.summary
    eff = cfg.effective()
    T = s["horizon_steps"]
    assert T == round(eff.horizon_seconds * eff.control_frequency)
    # data: one random rollout and one trial of T steps each (no falls under the oscillator)
    assert s["trial_falls"] == 0 and not s["initial_rollouts"][0]["fell"]
    assert s["data_seconds"] == pytest.approx(2 * T * s["dt"])
    (it,) = s["iterations"]
    assert it["num_data"] == T and it["evaluations"] >= 1 and not it["crashed"]
    for key in ("predicted_cost", "incurred_cost", "trial_speed", "oscillator_speed"):
        assert math.isfinite(it[key]), key
    assert 0.0 <= it["incurred_cost"] <= 1.0 and 1.0 < it["trial_speed"] < 2.5
    # SIS: every target sees sis_d state inputs and both controls
    feats = s["sis"][-1]["features"]
    assert set(feats) == set(s["state_names"])
    for f in feats.values():
        assert len(f) == eff.sis_d + 2 and f[-2:] == ["u_left", "u_right"]
    # the last model was fitted with the last screening (every screening is logged)
    assert len(s["sis"]) == eff.iterations
    names = list(s["state_names"]) + ["u_left", "u_right"]
    mask = res.learner.model.feature_mask
    for e, name in enumerate(s["state_names"]):
        assert [names[j] for j in mask[e].nonzero().flatten().tolist()] == feats[name]
    # the final evaluation: learned policy and oscillator alone from the same starts
    fin = s["final"]["horizon"]
    assert len(fin["learned"]["speeds"]) == len(fin["oscillator"]["speeds"]) == eff.eval_starts
    assert fin["learned"]["mean_abs_correction"] <= eff.max_correction
    assert "long" in s["final"]
    # the files
    assert os.path.getsize(res.files["learning_curve"]) > 10_000
    with open(res.files["summary"]) as f:
        assert json.load(f)["task"] == "biped-control"


def test_registered_on_the_command_line(capsys):
    from torchpilco.cli import EXPERIMENTS, main

    assert "biped-control" in EXPERIMENTS
    assert main(["biped-control", "--show-config", "--set", "target_speed=1.9"]) == 0
    assert "target_speed=1.9" in capsys.readouterr().out
