"""Tests of the compass gait walker (math.md Sec. 8, paper Sec. III-A)."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from walkers.compass_gait import (
    ENV_ID,
    PAPER_INITIAL_MEAN,
    PASSIVE_FIXED_POINT,
    PASSIVE_GAMMA,
    CompassGaitEnv,
    CompassGaitParams,
    _make_rhs,
    angular_momentum,
    at_rest,
    collect_rollout,
    double_support_forces,
    find_passive_fixed_point,
    heel_strike_guard,
    hip_kinematics,
    impact_map,
    kinetic_energy,
    left_right_to_stance_swing,
    mass_matrix,
    mechanical_energy,
    point_mass_kinematics,
    simulate,
    stance_swing_to_left_right,
    swing_dynamics,
    swing_foot_clearance,
    swing_foot_lift_rate,
    swing_foot_position,
    toe_off_impact_map,
    walker_geometry,
)
from walkers.rendering import (
    _reconstruct_stance_foot,
    log_compass_gait_rollout,
    render_compass_gait,
    render_strip,
)

PASSIVE = CompassGaitParams(gamma=PASSIVE_GAMMA)


@pytest.fixture(scope="module")
def fixed_point():
    """The passive period-one gait on gamma = 0.0525, refined by Newton's method."""
    return find_passive_fixed_point(PASSIVE)


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.concatenate([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-2.0, 2.0, (n, 2))], axis=1)


# -- Gymnasium API --------------------------------------------------------------------------


# Gymnasium recommends a normalised action space; the paper's action is a torque in N m.
@pytest.mark.filterwarnings("ignore:.*For Box action spaces, we recommend using a symmetric")
def test_check_env_torque_actions():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array")
    check_env(env.unwrapped)
    env.close()


def test_check_env_normalized_actions_without_any_warning():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array", normalized_actions=True)
    check_env(env.unwrapped)
    env.close()


def test_check_env_stance_swing_coordinates():
    env = gymnasium.make(ENV_ID, coordinates="stance_swing", normalized_actions=True)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_with_double_support():
    params = CompassGaitParams(double_support=True)
    env = gymnasium.make(ENV_ID, params=params, normalized_actions=True)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_spaces_and_defaults():
    env = CompassGaitEnv()
    assert env.action_space.shape == (1,)
    assert env.action_space.high[0] == pytest.approx(20.0)
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float64
    assert env.dt == 0.05
    assert env.params.gamma == pytest.approx(-math.pi / 180)
    np.testing.assert_array_equal(env.initial_mean, PAPER_INITIAL_MEAN)
    np.testing.assert_array_equal(env.initial_cov, 1e-4 * np.eye(4))


def test_initial_distribution_matches_mean_and_covariance():
    # Monte Carlo: n samples of N(mu, 1e-4 I); standard errors 1e-2/sqrt(n) for the mean.
    env = CompassGaitEnv()
    n = 4000
    env.reset(seed=1)
    xs = np.array([env.reset()[0] for _ in range(n)])
    se_mean = 1e-2 / math.sqrt(n)
    np.testing.assert_allclose(xs.mean(0), PAPER_INITIAL_MEAN, atol=5 * se_mean)
    # the sample variance has standard error sigma^2 sqrt(2 / n)
    np.testing.assert_allclose(np.cov(xs.T), 1e-4 * np.eye(4), atol=5 * 1e-4 * math.sqrt(2 / n))
    _, info = env.reset(seed=3)
    assert info["stance"] == "left" and info["steps"] == 0 and info["time"] == 0.0


def test_reset_seed_is_deterministic():
    env = CompassGaitEnv()
    a, _ = env.reset(seed=7)
    b, _ = env.reset(seed=7)
    c, _ = env.reset(seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_reset_with_state_and_stance_places_the_walker_exactly():
    env = CompassGaitEnv()
    x = np.array([0.25, -0.31, 0.4, -0.2])
    obs, info = env.reset(seed=0, options={"state": x, "stance": "right"})
    np.testing.assert_array_equal(obs, x)
    assert info["stance"] == "right"
    # right leg in stance: th_st = q_r
    np.testing.assert_array_equal(info["state_stance_swing"], x[[1, 0, 3, 2]])
    np.testing.assert_allclose(info["hip_position"], [math.sin(-0.31), math.cos(-0.31)], atol=1e-15)
    obs, info = env.reset(options={"state": list(PAPER_INITIAL_MEAN)})
    np.testing.assert_array_equal(obs, PAPER_INITIAL_MEAN)
    assert info["stance"] == "left"


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"state": [0.0, 0.1, 0.2]}, "4 finite numbers"),
        ({"state": [0.0, np.nan, 0.0, 0.0]}, "4 finite numbers"),
        ({"stance": "middle"}, "stance must be"),
        ({"position": 1}, "unknown reset options"),
    ],
)
def test_reset_rejects_bad_options(options, match):
    with pytest.raises(ValueError, match=match):
        CompassGaitEnv().reset(options=options)


def test_constructor_validation():
    with pytest.raises(ValueError, match="coordinates"):
        CompassGaitEnv(coordinates="polar")
    with pytest.raises(ValueError, match="dt"):
        CompassGaitEnv(dt=0.0)
    with pytest.raises(ValueError, match="render_mode"):
        CompassGaitEnv(render_mode="human")
    with pytest.raises(TypeError, match="CompassGaitParams"):
        CompassGaitEnv(params={"gamma": 0.0})
    with pytest.raises(ValueError, match="a \\+ b == l"):
        CompassGaitParams(a=0.4)
    with pytest.raises(ValueError, match="m must be positive"):
        CompassGaitParams(m=-1.0)
    with pytest.raises(ValueError, match="initial_cov"):
        CompassGaitEnv(initial_cov=-np.eye(4))


@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (np.array([np.nan]), ValueError, "finite"),
        (np.array([np.inf]), ValueError, "finite"),
        (np.array([1.0, 2.0]), ValueError, "shape"),
        (np.zeros((1, 1)), ValueError, "shape"),
        (np.zeros(0), ValueError, "shape"),
        ("torque", TypeError, "numeric"),
        (None, TypeError, "numeric"),
        ([object()], TypeError, "numeric"),
    ],
)
def test_invalid_actions_raise_clear_errors(action, error, match):
    env = CompassGaitEnv()
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)


def test_out_of_range_torques_are_clipped():
    def final_obs(env, a):
        env.reset(options={"state": PAPER_INITIAL_MEAN})
        return env.step(np.array([a]))[0]

    env = CompassGaitEnv()
    np.testing.assert_array_equal(final_obs(env, 100.0), final_obs(env, 20.0))
    np.testing.assert_array_equal(final_obs(env, -1e6), final_obs(env, -20.0))
    assert not np.array_equal(final_obs(env, 20.0), final_obs(env, 10.0))
    # normalised actions: 1 means max_torque, 5 is clipped to 1; a scalar action is accepted
    env_n = CompassGaitEnv(normalized_actions=True)
    np.testing.assert_array_equal(final_obs(env_n, 5.0), final_obs(env, 20.0))
    np.testing.assert_array_equal(final_obs(env_n, 0.5), final_obs(env, 10.0))
    env.reset(options={"state": PAPER_INITIAL_MEAN})
    np.testing.assert_array_equal(env.step(10.0)[0], final_obs(env, 10.0))


@pytest.mark.parametrize("coordinates", ["left_right", "stance_swing"])
@pytest.mark.parametrize("stance", ["left", "right"])
def test_torque_is_b_u_in_observation_coordinates(coordinates, stance):
    """The torque enters as the generalised force B u = [-u, u] on the observed angles: in
    left/right coordinates +u on the right leg whatever the stance, in stance/swing coordinates
    +u on the swing leg. Checked from the velocity change of a very short period,
    M dv / dt ~ B u."""
    y0 = np.array([-0.2, 0.25, 0.0, 0.0])  # stance/swing
    x0 = stance_swing_to_left_right(y0, stance) if coordinates == "left_right" else y0
    dt, u = 1e-5, 5.0
    env = CompassGaitEnv(dt=dt, coordinates=coordinates, rtol=1e-12, atol=1e-14)
    env.reset(options={"state": x0, "stance": stance})
    free = env.step(np.zeros(1))[0]
    env.reset(options={"state": x0, "stance": stance})
    pushed = env.step(np.array([u]))[0]
    perm = [1, 0] if (coordinates == "left_right" and stance == "right") else [0, 1]
    m_obs = mass_matrix(y0, CompassGaitParams())[np.ix_(perm, perm)]
    force = m_obs @ (pushed[2:] - free[2:]) / dt
    np.testing.assert_allclose(force, [-u, u], rtol=1e-3)


def test_coordinates_agree_without_torque():
    x0 = np.array([-0.2188, 0.3238, 1.0929, 0.3762])
    lr = CompassGaitEnv(PASSIVE)
    ss = CompassGaitEnv(PASSIVE, coordinates="stance_swing")
    lr.reset(options={"state": x0})
    ss.reset(options={"state": x0})
    for _ in range(30):
        o1, *_, i1 = lr.step(np.zeros(1))
        o2, *_, i2 = ss.step(np.zeros(1))
        assert i1["stance"] == i2["stance"]
        np.testing.assert_allclose(o1, stance_swing_to_left_right(o2, i2["stance"]), atol=1e-12)
    assert i1["steps"] >= 2


def test_truncation_and_info():
    env = CompassGaitEnv(PASSIVE, max_episode_steps=5)
    _, info0 = env.reset(options={"state": PASSIVE_FIXED_POINT})
    total = 0.0
    for k in range(5):
        obs, r, term, trunc, info = env.step(np.zeros(1))
        total += r
        assert term is False and trunc is (k == 4)
    assert info["time"] == pytest.approx(0.25)
    assert info["distance"] == pytest.approx(total, abs=1e-12)
    assert info["distance"] > 0.1
    hip = hip_kinematics(info["state_stance_swing"], PASSIVE)
    np.testing.assert_allclose(info["hip_position"], info["stance_foot"] + hip["position"])
    np.testing.assert_allclose(info["hip_velocity"], hip["velocity"])
    assert info["hip_height"] == pytest.approx(math.cos(obs[0] - PASSIVE.gamma))
    assert set(info) >= {"stance", "time", "steps", "distance", "hip_velocity_slope", "fall"}


# -- falls ----------------------------------------------------------------------------------


def test_uphill_walker_without_torque_falls_backwards():
    """From the paper's initial mean on the 1 degree incline, u = 0: the hip starts at rest
    behind the stance foot, so the stance leg tips backwards and the walker falls before any
    heel strike (about 0.4 s)."""
    env = CompassGaitEnv()
    env.reset(options={"state": PAPER_INITIAL_MEAN})
    for _ in range(40):
        obs, _, term, trunc, info = env.step(np.zeros(1))
        if term:
            break
    assert term and not trunc
    assert info["fall"] == "hip_height"
    assert info["steps"] == 0
    assert 0.2 < info["time"] < 1.0
    assert info["distance"] < 0


def test_fall_conditions():
    p = CompassGaitParams()
    env = CompassGaitEnv(p, coordinates="stance_swing")
    env.reset(options={"state": [0.9, 1.1, 0.0, 0.0]})
    _, _, term, _, info = env.step(np.zeros(1))
    assert term and info["fall"] == "hip_height"
    env.reset(options={"state": [0.0, 1.6, 0.0, 3.0]})
    _, _, term, _, info = env.step(np.zeros(1))
    assert term and info["fall"] == "leg_angle"
    env.reset(options={"state": [0.0, 0.3, 0.0, 0.0]})
    _, _, term, _, info = env.step(np.zeros(1))
    assert not term and info["fall"] == ""


# -- dynamics -------------------------------------------------------------------------------


def test_vectorised_and_scalar_dynamics_agree():
    rng = np.random.default_rng(0)
    p = CompassGaitParams()
    ys = _random_states(rng, 20)
    us = rng.uniform(-20, 20, 20)
    rhs = _make_rhs(p)
    batch = swing_dynamics(ys, us, p)
    for y, u, d in zip(ys, us, batch, strict=True):
        np.testing.assert_allclose(rhs(0.0, y, u), d, rtol=1e-13, atol=1e-13)


def test_mass_matrix_from_kinetic_energy():
    """M(q) dq = d T / d dq: the dynamics' mass matrix is the Hessian of the kinetic energy."""
    rng = np.random.default_rng(1)
    p = CompassGaitParams()
    for y in _random_states(rng, 5):
        # With the rates zeroed, qdd = M^-1 (B u - G); compare M qdd from two torques.
        y0 = y.copy()
        y0[2:] = 0.0
        d_u = swing_dynamics(y0, 1.0, p)[2:] - swing_dynamics(y0, 0.0, p)[2:]  # M^-1 B
        h = 1e-6
        hess = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                e_i, e_j = np.zeros(4), np.zeros(4)
                e_i[2 + i], e_j[2 + j] = h, h
                hess[i, j] = (
                    kinetic_energy(y0 + e_i + e_j, p)
                    - kinetic_energy(y0 + e_i - e_j, p)
                    - kinetic_energy(y0 - e_i + e_j, p)
                    + kinetic_energy(y0 - e_i - e_j, p)
                ) / (4 * h * h)
        np.testing.assert_allclose(hess @ d_u, [-1.0, 1.0], rtol=1e-6)


def test_energy_conserved_in_torque_free_swing():
    rng = np.random.default_rng(2)
    p = CompassGaitParams()
    worst = 0.0
    for y in _random_states(rng, 4):
        e0 = mechanical_energy(y, p)
        for _ in range(20):  # 2 s in 0.1 s pieces, no impacts
            y = simulate(y, 0.1, 0.0, p, detect_impacts=False, rtol=1e-11, atol=1e-12).state
            worst = max(worst, abs(mechanical_energy(y, p) - e0) / abs(e0))
    assert worst < 1e-9


def test_work_of_a_constant_hip_torque():
    """dE/dt = u (dth_sw - dth_st), so E(T) - E(0) = u [alpha(T) - alpha(0)] for constant u."""
    rng = np.random.default_rng(3)
    p = CompassGaitParams()
    for y0, u in zip(_random_states(rng, 4), (-15.0, -3.0, 7.0, 20.0), strict=True):
        y1 = simulate(y0, 0.5, u, p, detect_impacts=False, rtol=1e-11, atol=1e-12).state
        work = u * ((y1[1] - y1[0]) - (y0[1] - y0[0]))
        assert mechanical_energy(y1, p) - mechanical_energy(y0, p) == pytest.approx(work, abs=1e-8)


def test_guard_is_the_swing_foot_height():
    rng = np.random.default_rng(4)
    p = CompassGaitParams()
    ys = _random_states(rng, 50)
    foot = swing_foot_position(ys, p)
    normal = np.array([math.sin(p.gamma), math.cos(p.gamma)])
    np.testing.assert_allclose(swing_foot_clearance(ys, p), foot @ normal, atol=1e-14)
    g, alpha = heel_strike_guard(ys, p), ys[:, 1] - ys[:, 0]
    np.testing.assert_allclose(
        swing_foot_clearance(ys, p), 2 * p.l * np.sin(g / 2) * np.sin(-alpha / 2), atol=1e-14
    )


def _pre_impact_states(rng: np.random.Generator, p: CompassGaitParams, n: int) -> np.ndarray:
    th_st = rng.uniform(0.1, 0.5, n) + p.gamma
    th_sw = 2 * p.gamma - th_st  # both feet on the slope, swing foot ahead
    return np.stack([th_st, th_sw, rng.uniform(0.3, 2.0, n), rng.uniform(-1.0, 1.5, n)], axis=1)


@pytest.mark.parametrize("gamma", [-math.pi / 180, PASSIVE_GAMMA])
def test_impact_conserves_angular_momentum(gamma):
    """Angular momentum about the new contact point (whole walker) and about the hip (the
    trailing leg) is the same just before and just after the strike, computed from the point
    masses rather than from the Q matrices."""
    rng = np.random.default_rng(5)
    p = CompassGaitParams(gamma=gamma)
    pre = _pre_impact_states(rng, p, 25)
    post = impact_map(pre, p)
    contact = swing_foot_position(pre, p)  # new stance foot, relative to the old one
    # 1. Same geometry: post-impact masses (relative to the new foot) sit where they were.
    r_pre, v_pre = point_mass_kinematics(pre, p)
    r_post, v_post = point_mass_kinematics(post, p)
    np.testing.assert_allclose(r_post + contact[:, None, :], r_pre[:, [2, 1, 0]], atol=1e-14)
    # 2. Whole walker about the contact point.
    h_pre = angular_momentum(pre, p, point=contact)
    h_post = angular_momentum(post, p)
    np.testing.assert_allclose(h_post, h_pre, rtol=1e-12, atol=1e-12)

    # 3. Trailing leg (old stance, new swing) about the hip.
    def trailing(r, v, j):
        d = r[:, j] - r[:, 1]
        return p.m * (d[:, 0] * v[:, j, 1] - d[:, 1] * v[:, j, 0])

    np.testing.assert_allclose(trailing(r_post, v_post, 2), trailing(r_pre, v_pre, 0), atol=1e-12)
    # 4. The collision is inelastic: kinetic energy is lost, angles are swapped.
    assert np.all(kinetic_energy(post, p) < kinetic_energy(pre, p))
    np.testing.assert_array_equal(post[:, :2], pre[:, [1, 0]])


def test_toe_off_impact_adds_the_push_offs_momentum():
    """The push-off ``P`` along the trailing leg, in the same instant as the collision:
    with ``P = 0`` the plain impact map; otherwise the whole walker's angular momentum
    about the new contact changes by the push's moment about it, the trailing leg's about
    the hip not at all (the push acts along that leg, through the hip)."""
    rng = np.random.default_rng(6)
    p = CompassGaitParams()
    pre = _pre_impact_states(rng, p, 25)
    np.testing.assert_allclose(toe_off_impact_map(pre, p, 0.0), impact_map(pre, p), atol=1e-13)
    P = 3.0
    pushed = CompassGaitParams(toe_off_impulse=P)
    post = impact_map(pre, pushed)  # the params' impulse, through the plain entry point
    np.testing.assert_array_equal(post, toe_off_impact_map(pre, p, P))
    contact = swing_foot_position(pre, p)
    e_t = np.stack([np.sin(pre[:, 0]), np.cos(pre[:, 0])], axis=1)  # trailing foot -> hip
    d = -contact  # the trailing foot relative to the contact point
    moment = P * (d[:, 0] * e_t[:, 1] - d[:, 1] * e_t[:, 0])
    h_pre = angular_momentum(pre, p, point=contact)
    np.testing.assert_allclose(angular_momentum(post, p), h_pre + moment, rtol=1e-12, atol=1e-12)
    r_pre, v_pre = point_mass_kinematics(pre, p)
    r_post, v_post = point_mass_kinematics(post, p)

    def trailing(r, v, j):
        d = r[:, j] - r[:, 1]
        return p.m * (d[:, 0] * v[:, j, 1] - d[:, 1] * v[:, j, 0])

    np.testing.assert_allclose(trailing(r_post, v_post, 2), trailing(r_pre, v_pre, 0), atol=1e-12)
    np.testing.assert_array_equal(post[:, :2], pre[:, [1, 0]])
    with pytest.raises(ValueError, match="toe_off_impulse"):
        CompassGaitParams(toe_off_impulse=-1.0)


def test_contact_near_mid_stance_is_ignored():
    """The guard crossing downwards with the swing foot only 0.01 rad ahead (< alpha_min) is
    not a strike; the foot is assumed to clear the ground and no strike follows until the
    guard is positive again. With alpha_min = 0 the same crossing is a (tiny) step."""
    p = CompassGaitParams()
    g = p.gamma
    y0 = np.array([g + 0.0049, g - 0.0051, 1.0, 0.0])  # guard +2e-4, decreasing at 1 rad/s
    res = simulate(y0, 0.05, 0.0, p)
    assert res.impacts == []
    assert res.state[1] - res.state[0] < -p.alpha_min  # the foot is ahead by now
    res0 = simulate(y0, 0.05, 0.0, CompassGaitParams(alpha_min=0.0))
    assert len(res0.impacts) == 1
    assert res0.impacts[0].t == pytest.approx(2e-4, rel=0.05)
    assert res0.impacts[0].step_length == pytest.approx(0.0102, rel=0.05)


def test_state_on_the_guard_strikes_immediately():
    rng = np.random.default_rng(7)
    p = CompassGaitParams()
    pre = _pre_impact_states(rng, p, 1)[0]
    pre[3] = -pre[2] + 0.5  # guard decreasing
    res = simulate(pre, 0.01, 0.0, p)
    assert res.impacts[0].t == 0.0
    np.testing.assert_array_equal(res.impacts[0].post, impact_map(pre, p))


# -- double support (Fig. 4's stop) ----------------------------------------------------------

DOUBLE = CompassGaitParams(double_support=True)


def test_double_support_forces_hold_the_walker_still():
    """At rest on both feet the two ground forces carry the weight, make the swing phase's
    accelerations vanish (checked through a finite-difference Jacobian of the swing foot),
    and their normal parts are positive and do not depend on the hip torque."""
    p = DOUBLE
    rng = np.random.default_rng(11)
    th_st = -rng.uniform(0.05, 0.45, 8)
    y = np.stack([th_st, 2 * p.gamma - th_st, np.zeros(8), np.zeros(8)], axis=1)
    weight = (p.m_h + 2 * p.m) * p.g
    for u in (0.0, 20.0, -20.0):
        f_sw, f_st = double_support_forces(y, u, p)
        # 1. the weight, in the slope frame: along -W sin(gamma), normal W cos(gamma)
        np.testing.assert_allclose(
            f_sw + f_st, [[-weight * math.sin(p.gamma), weight * math.cos(p.gamma)]] * 8, atol=1e-10
        )
        assert np.all(f_sw[:, 1] > 0) and np.all(f_st[:, 1] > 0)
        np.testing.assert_allclose(
            f_sw[:, 1], double_support_forces(y, 0.0, p)[0][:, 1], rtol=1e-12
        )
        # 2. the swing foot's force, as generalised force J^T F, cancels the accelerations
        cg, sg = math.cos(p.gamma), math.sin(p.gamma)
        F = np.stack(
            [cg * f_sw[:, 0] + sg * f_sw[:, 1], -sg * f_sw[:, 0] + cg * f_sw[:, 1]], axis=1
        )
        h = 1e-6
        for k in range(len(y)):
            J = np.empty((2, 2))
            for j in range(2):
                e = np.zeros(4)
                e[j] = h
                J[:, j] = (swing_foot_position(y[k] + e, p) - swing_foot_position(y[k] - e, p)) / (
                    2 * h
                )
            qdd = swing_dynamics(y[k], u, p)[2:] + np.linalg.solve(mass_matrix(y[k], p), J.T @ F[k])
            np.testing.assert_allclose(qdd, 0.0, atol=1e-6)


def test_heel_strike_without_lift_off_comes_to_rest():
    """A heel strike with the hip moving back: the impact map would drive the trailing foot
    into the slope. With double support the walker stops on both feet and stays there
    whatever the torque; without it, it goes on."""
    g = DOUBLE.gamma
    pre = np.array([0.2 + g, g - 0.2, -0.4, 1.4])  # on the guard, swing foot 0.4 rad ahead
    assert swing_foot_lift_rate(impact_map(pre, DOUBLE), DOUBLE) < 0
    res = simulate(pre, 0.1, 0.0, DOUBLE)
    assert [i.kind for i in res.impacts] == ["heel"]
    np.testing.assert_array_equal(res.state, [g - 0.2, 0.2 + g, 0.0, 0.0])
    assert at_rest(res.state, DOUBLE) and not at_rest(res.state, CompassGaitParams())
    for u in (20.0, -20.0):
        np.testing.assert_array_equal(simulate(res.state, 1.0, u, DOUBLE).state, res.state)
    plain = simulate(pre, 0.1, 0.0, CompassGaitParams())
    assert len(plain.impacts) == 1 and np.all(plain.state[2:] != 0.0)
    # in the environment: it stands, no fall, no distance, ``at_rest`` in the info
    env = CompassGaitEnv(DOUBLE, coordinates="stance_swing")
    env.reset(options={"state": res.state})
    for u in (20.0, -20.0, 0.0):
        obs, reward, term, trunc, info = env.step(np.array([u]))
        np.testing.assert_array_equal(obs, res.state)
        assert not term and reward == 0.0 and info["at_rest"] and info["fall"] == ""


def test_a_walker_rolling_back_lands_on_its_rear_foot():
    """The swing foot behind and above the slope, coming down while the hip rolls back: with
    double support it strikes the slope (a plastic collision, no push-off, the legs swap
    roles, the new stance foot behind); without it, or with the hip moving forward (a
    scuff), it passes through."""
    y0 = np.array([-0.2, 0.25, -1.0, -2.0])  # guard -0.085 and rising: the foot comes down
    assert swing_foot_clearance(y0, DOUBLE) > 0
    pushed = CompassGaitParams(double_support=True, toe_off_impulse=5.0)
    for p in (DOUBLE, pushed):
        res = simulate(y0, 0.1, 0.0, p, max_impacts=1)
        imp = res.impacts[0]
        assert imp.kind == "rear" and imp.step_length < 0 and imp.pre[2] < 0
        assert abs(heel_strike_guard(imp.pre, p)) < 1e-9
        np.testing.assert_allclose(imp.post, impact_map(imp.pre, DOUBLE), atol=1e-12)
    assert simulate(y0, 0.1, 0.0, CompassGaitParams()).impacts == []
    scuff = np.array([-0.2, 0.25, 0.5, -2.0])
    assert simulate(scuff, 0.05, 0.0, DOUBLE).impacts == []


def test_double_support_keeps_the_walks(fixed_point):
    """A walk never rolls back: the passive gait is the same with and without double support."""
    p = CompassGaitParams(gamma=PASSIVE_GAMMA, double_support=True)
    a = simulate(fixed_point.state, 3.0, 0.0, PASSIVE)
    b = simulate(fixed_point.state, 3.0, 0.0, p)
    assert len(a.impacts) == len(b.impacts) >= 3
    assert all(i.kind == "heel" for i in b.impacts)
    np.testing.assert_array_equal(a.state, b.state)
    with pytest.raises(ValueError, match="rest_speed"):
        CompassGaitParams(rest_speed=-1.0)
    with pytest.raises(ValueError, match="double_support"):
        CompassGaitParams(double_support=1)  # type: ignore[arg-type]


# -- the passive gait -----------------------------------------------------------------------


def test_passive_fixed_point_newton(fixed_point):
    fp = fixed_point
    # Newton converges to a true fixed point of the step-to-step map.
    assert fp.residual < 1e-10
    assert abs(fp.state[0] + fp.state[1] - 2 * PASSIVE_GAMMA) < 1e-14
    # math.md quotes it to 4 decimals (rounding 5e-5); 1e-4 also allows for the reference's
    # own integration accuracy (our refined values: [-0.218775, 0.323775, 1.092867, 0.376135],
    # 0.734461 s, 0.535919 m).
    np.testing.assert_allclose(fp.state, PASSIVE_FIXED_POINT, atol=1e-4)
    assert fp.period == pytest.approx(0.7344, abs=1e-4)
    assert fp.step_length == pytest.approx(0.5359, abs=1e-4)
    # step length is the chord 2 l sin(alpha / 2) between the feet
    assert fp.step_length == pytest.approx(2 * math.sin((fp.state[1] - fp.state[0]) / 2), rel=1e-12)
    # the passive gait is stable
    assert np.all(np.abs(fp.eigenvalues) < 0.7)


def test_passive_walker_returns_to_the_fixed_point(fixed_point):
    """From the 4-digit fixed point the hybrid simulation keeps walking, with one strike per
    period, and converges to the refined fixed point (map eigenvalues |lambda| ~ 0.58, so a
    5e-5 start error shrinks below 1e-6 in 8 steps)."""
    res = simulate(PASSIVE_FIXED_POINT, 8.0, 0.0, PASSIVE, rtol=1e-11, atol=1e-12)
    assert res.completed and len(res.impacts) == 10
    times = np.array([imp.t for imp in res.impacts])
    np.testing.assert_allclose(np.diff(times), 0.7344, atol=2e-4)
    np.testing.assert_allclose(np.diff(times)[-3:], fixed_point.period, atol=1e-6)
    np.testing.assert_allclose(res.impacts[-1].post, fixed_point.state, atol=1e-6)
    np.testing.assert_allclose(res.impacts[-1].step_length, fixed_point.step_length, atol=1e-6)
    np.testing.assert_allclose(res.impacts[-1].pre[:2], fixed_point.state[[1, 0]], atol=1e-6)


def test_passive_walker_in_the_environment(fixed_point):
    """The env walks 10 s downhill without falling; strikes alternate the stance leg; the
    distance matches the step length; the obs is periodic over a stride (two steps)."""
    env = CompassGaitEnv(PASSIVE, coordinates="stance_swing")
    env.reset(options={"state": fixed_point.state})
    stances, steps = [], []
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.zeros(1))
        assert not term and not trunc
        stances.append(info["stance"])
        steps.append(info["steps"])
    n = info["steps"]
    assert n == int(10.0 // fixed_point.period)
    assert stances[-1] == ("left" if n % 2 == 0 else "right")
    assert info["stance_foot_s"] == pytest.approx(n * fixed_point.step_length, rel=1e-6)
    assert info["distance"] > 0.5 * n * fixed_point.step_length
    # downhill: the stance foot is lower than the start
    assert info["stance_foot"][1] == pytest.approx(-info["stance_foot_s"] * math.sin(PASSIVE.gamma))
    assert info["stance_foot"][1] < -0.3


def test_several_impacts_in_one_control_period():
    """A control period spanning three strikes gives the same state as many short periods."""
    x0 = np.asarray(PASSIVE_FIXED_POINT)
    long = CompassGaitEnv(PASSIVE, dt=2.4, coordinates="stance_swing", rtol=1e-11, atol=1e-12)
    short = CompassGaitEnv(PASSIVE, dt=0.05, coordinates="stance_swing", rtol=1e-11, atol=1e-12)
    long.reset(options={"state": x0})
    short.reset(options={"state": x0})
    obs_l, _, _, _, info_l = long.step(np.zeros(1))
    for _ in range(48):
        obs_s, _, _, _, info_s = short.step(np.zeros(1))
    assert info_l["impacts"] == 3 and info_s["steps"] == 3
    assert info_l["stance"] == info_s["stance"] == "right"
    np.testing.assert_allclose(obs_l, obs_s, atol=1e-8)
    assert info_l["stance_foot_s"] == pytest.approx(info_s["stance_foot_s"], abs=1e-9)


def test_fixed_torque_flips_sign_in_stance_swing_coordinates_at_a_strike():
    y0 = np.asarray(PASSIVE_FIXED_POINT)
    follows = simulate(y0, 1.0, 2.0, PASSIVE, torque_follows_swing=True)
    fixed = simulate(y0, 1.0, 2.0, PASSIVE, torque_follows_swing=False)
    assert len(follows.impacts) == len(fixed.impacts) == 1
    np.testing.assert_array_equal(follows.impacts[0].pre, fixed.impacts[0].pre)
    assert not np.allclose(follows.state, fixed.state)


def test_conversions_round_trip():
    rng = np.random.default_rng(6)
    x = _random_states(rng, 3)
    for stance in ("left", "right"):
        np.testing.assert_array_equal(
            stance_swing_to_left_right(left_right_to_stance_swing(x, stance), stance), x
        )
    with pytest.raises(ValueError, match="stance"):
        stance_swing_to_left_right(x, "both")
    with pytest.raises(ValueError, match="size 4"):
        swing_dynamics(np.zeros(3), 0.0, PASSIVE)


# -- rendering and logging ------------------------------------------------------------------


def test_render_rgb_array():
    env = CompassGaitEnv(render_mode="rgb_array", render_width=200, render_height=150)
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (150, 200, 3) and img.dtype == np.uint8
    # blue (left) and red (right) leg pixels are present
    r, g, b = (img[..., i].astype(int) for i in range(3))
    assert np.sum((b > 150) & (r < 100)) > 20
    assert np.sum((r > 150) & (b < 100)) > 20
    env.step(np.zeros(1))
    assert not np.array_equal(env.render(), img)
    env.close()
    env.close()
    assert CompassGaitEnv().render() is None
    frame = render_compass_gait(
        PAPER_INITIAL_MEAN, "left", coordinates="left_right", width=64, height=48
    )
    assert frame.shape == (48, 64, 3)


def test_rollout_strip_and_rerun_recording(tmp_path):
    import rerun as rr

    env = CompassGaitEnv(PASSIVE)
    ro = collect_rollout(env, steps=40, options={"state": PASSIVE_FIXED_POINT})
    assert ro["states"].shape == (41, 4) and ro["actions"].shape == (40, 1)
    strip = render_strip(ro, PASSIVE, [0, 20, 40], width=80, height=60)
    assert strip.shape == (60, 240, 3) and strip.dtype == np.uint8
    # geometry: the feet lie on the slope
    geo = walker_geometry(ro["states_stance_swing"], ro["stance"], ro["stance_foot_s"], PASSIVE)
    normal = np.array([math.sin(PASSIVE.gamma), math.cos(PASSIVE.gamma)])
    np.testing.assert_allclose(geo["stance_foot"] @ normal, 0.0, atol=1e-12)
    path = tmp_path / "compass_gait.rrd"
    log_compass_gait_rollout(
        path,
        ro["states"],
        ro["stance"],
        ro["times"],
        params=PASSIVE,
        stance_foot_s=ro["stance_foot_s"],
        actions=ro["actions"],
    )
    assert path.stat().st_size > 1000
    # logging into an existing stream, stance feet reconstructed from the switches
    path2 = tmp_path / "stream.rrd"
    rec = rr.RecordingStream("test_compass_gait")
    rec.save(path2)
    assert (
        log_compass_gait_rollout(rec, ro["states"], ro["stance"], ro["times"], params=PASSIVE)
        is rec
    )
    rec.flush()
    rec.disconnect()
    assert path2.stat().st_size > 1000
    s = _reconstruct_stance_foot(ro["states_stance_swing"], ro["stance"], ro["times"], PASSIVE)
    assert np.max(np.abs(s - ro["stance_foot_s"])) < 5e-3 * max(1, ro["steps"][-1])
    with pytest.raises(ValueError, match="T x 4"):
        log_compass_gait_rollout(tmp_path / "x.rrd", np.zeros((3, 2)), "left", np.zeros(3))
