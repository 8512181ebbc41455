"""The cart-pole swing-up environment: Gymnasium API, physics, noise, force bound."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from walkers.cartpole import ENV_ID, CartPoleSwingUpEnv, tip_distance


def test_check_env_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID).unwrapped)
        check_env(CartPoleSwingUpEnv(), skip_render_check=True)


def test_classic_pilco_settings():
    env = CartPoleSwingUpEnv()
    assert (env.cart_mass, env.pole_mass, env.pole_length) == (0.5, 0.5, 0.5)
    assert (env.friction, env.gravity, env.max_force, env.dt) == (0.1, 9.82, 10.0, 0.1)
    assert env.max_episode_steps == 40  # 4 s
    assert env.initial_state_std == 0.1 and env.observation_noise_std == 0.01
    assert np.array_equal(env.initial_state_mean, np.zeros(4))  # hanging down, at rest
    assert env.action_space.shape == (1,) and env.observation_space.shape == (4,)


def _mass_matrix_rhs(s, f, M=0.5, m=0.5, l=0.5, b=0.1, g=9.82):
    """The Lagrangian equations as ``A(q) qdd = r``, solved numerically (independent form)."""
    _, dx, dth, th = s
    A = np.array([[M + m, 0.5 * m * l * math.cos(th)], [0.5 * m * l * math.cos(th), m * l**2 / 3]])
    r = np.array(
        [f - b * dx + 0.5 * m * l * math.sin(th) * dth**2, -0.5 * m * g * l * math.sin(th)]
    )
    xdd, thdd = np.linalg.solve(A, r)
    return np.array([dx, xdd, thdd, dth])


def _rk4(s, f, dt, substeps=200, **kw):
    h = dt / substeps
    for _ in range(substeps):
        k1 = _mass_matrix_rhs(s, f, **kw)
        k2 = _mass_matrix_rhs(s + h / 2 * k1, f, **kw)
        k3 = _mass_matrix_rhs(s + h / 2 * k2, f, **kw)
        k4 = _mass_matrix_rhs(s + h * k3, f, **kw)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_dynamics_match_an_independent_integration():
    env = CartPoleSwingUpEnv(observation_noise_std=0.0)
    rng = np.random.default_rng(1)
    s0 = np.array([0.1, -0.3, 1.5, 2.0])
    env.reset(seed=0, options={"state": s0})
    s = s0.copy()
    for _ in range(15):
        a = rng.uniform(-1.2, 1.2)  # some beyond the bound: clipped
        obs, *_ = env.step(np.array([a]))
        s = _rk4(s, 10.0 * float(np.clip(a, -1, 1)), 0.1)
        np.testing.assert_allclose(obs, s, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(env.state, s, rtol=1e-6, atol=1e-6)


def test_energy_and_momentum_conserved_without_friction_and_force():
    env = CartPoleSwingUpEnv(friction=0.0, observation_noise_std=0.0, episode_seconds=None)
    env.reset(seed=0, options={"state": np.array([0.0, 0.4, 0.0, 2.5])})
    M, m, l = env.cart_mass, env.pole_mass, env.pole_length

    def momentum(s):  # horizontal momentum of cart and rod
        return (M + m) * s[1] + 0.5 * m * l * math.cos(s[3]) * s[2]

    e0, p0 = env.energy(env.state), momentum(env.state)
    for _ in range(30):
        env.step(np.zeros(1))
        assert env.energy(env.state) == pytest.approx(e0, abs=1e-6)
        assert momentum(env.state) == pytest.approx(p0, abs=1e-6)


def test_friction_dissipates_energy():
    env = CartPoleSwingUpEnv(observation_noise_std=0.0, episode_seconds=None)
    env.reset(seed=0, options={"state": np.array([0.0, 2.0, 3.0, 1.0])})
    energies = [env.energy(env.state)]
    for _ in range(20):
        env.step(np.zeros(1))
        energies.append(env.energy(env.state))
    assert np.all(np.diff(energies) < 0)


def test_force_is_bounded_to_10_newton():
    env = CartPoleSwingUpEnv(observation_noise_std=0.0)
    s0 = np.array([0.0, 0.0, 0.0, 0.3])
    outs = {}
    for a in (1.0, 5.0, -1.0, -7.0):
        env.reset(seed=0, options={"state": s0})
        obs, _, _, _, info = env.step(np.array([a]))
        outs[a] = obs
        assert abs(info["force"]) == 10.0
    np.testing.assert_array_equal(outs[1.0], outs[5.0])
    np.testing.assert_array_equal(outs[-1.0], outs[-7.0])
    assert not np.allclose(outs[1.0], outs[-1.0])


def test_measurement_noise_std():
    env = CartPoleSwingUpEnv(episode_seconds=None, observation_noise_std=0.01)
    env.reset(seed=3)
    errors = []
    for _ in range(400):
        obs, _, _, _, info = env.step(np.array([0.3 * math.sin(len(errors))]))
        errors.append(obs - info["state"])
    e = np.asarray(errors).ravel()  # 1600 noise draws
    n = e.size
    assert abs(e.mean()) < 5 * 0.01 / math.sqrt(n)
    # the sample std's standard error is about sigma / sqrt(2 n)
    assert abs(e.std() - 0.01) < 5 * 0.01 / math.sqrt(2 * n)


def test_initial_state_distribution():
    env = CartPoleSwingUpEnv(observation_noise_std=0.0)
    states = np.stack([env.reset(seed=i)[1]["state"] for i in range(500)])
    n = states.shape[0]
    assert np.all(np.abs(states.mean(0)) < 5 * 0.1 / math.sqrt(n))
    assert np.all(np.abs(states.std(0) - 0.1) < 5 * 0.1 / math.sqrt(2 * n))


def test_episode_length_reward_and_cost():
    env = CartPoleSwingUpEnv()
    env.reset(seed=0)
    for t in range(40):
        _, reward, terminated, truncated, info = env.step(np.array([0.0]))
        assert not terminated
        assert truncated == (t == 39)
        assert reward == pytest.approx(-float(env.cost(info["state"])))
    upright = np.array([0.0, 0.0, 0.0, math.pi])
    assert tip_distance(upright) == pytest.approx(0.0, abs=1e-12)
    assert tip_distance(np.zeros(4)) == pytest.approx(1.0)  # hanging: 2 l below the target
    assert env.cost(upright) == pytest.approx(0.0, abs=1e-12)


def test_bad_input_is_rejected():
    env = CartPoleSwingUpEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([math.nan]))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"state": [0.0, 1.0]})
    with pytest.raises(ValueError, match="pole_length"):
        CartPoleSwingUpEnv(pole_length=-1.0)
    with pytest.raises(ValueError, match="friction"):
        CartPoleSwingUpEnv(friction=-0.1)
    with pytest.raises(ValueError, match="render_mode"):
        CartPoleSwingUpEnv(render_mode="human")


# -- the experiment's pieces on this environment ----------------------------------------------
def test_experiment_cost_is_the_tip_distance_cost():
    from torchpilco.experiments.cartpole import CartPoleConfig, make_learner

    learner = make_learner(CartPoleConfig(progress=False, num_basis=50))
    env = learner.env
    states = np.random.default_rng(0).normal(size=(50, 4)) * np.array([1.0, 1.0, 2.0, 3.0])
    c = learner.cost(torch.as_tensor(states)).numpy()
    np.testing.assert_allclose(c, env.cost(states), rtol=1e-12, atol=1e-14)
    # 50 bases on [x, dx, dtheta, sin, cos]: 50 * 5 centres + 50 weights + 5 widths
    assert learner.policy.num_parameters == 305
    assert learner.horizon == 40 and learner.dt == 0.1


def test_trial_success_criterion():
    from torchpilco.experiments.cartpole import trial_success

    up = np.tile([0.0, 0.0, 0.0, math.pi], (41, 1))
    assert trial_success(up)
    swinging = up.copy()
    swinging[-3, 3] = math.pi - 0.8  # falls over near the end
    assert not trial_success(swinging)
    far = up.copy()
    far[:, 0] = 0.5  # balanced but the cart far from the origin
    assert not trial_success(far)
    assert not trial_success(up[:5])
