"""Tests of the MuJoCo spring-legged biped (walkers.biped)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from walkers.biped import (
    OBSERVATION_NAMES,
    BipedEnv,
    BipedParams,
    HipOscillator,
    draw_observation,
    gait_metrics,
    generate_dataset,
    load_model,
    log_to_rerun,
    simulate,
    standing_state,
)
from walkers.biped.env import POINT_NAMES, SIDES, TENDON_NAMES, _model_path

# What the tuned standing-to-running run must reach (measured values are in
# docs/walkers/biped.md; these thresholds leave a margin).
MIN_RUNNING_SPEED = 0.8  # m/s, mean over the last 2 s
MIN_FLIGHT_FRACTION = 0.1  # share of the last 2 s with both feet off the ground


@pytest.fixture(scope="module")
def dataset() -> dict[str, np.ndarray]:
    """The default 7.5 s standing-to-running dataset (seed 0, default torque noise)."""
    return generate_dataset(seed=0)


# ----------------------------------------------------------------------------------------
# model
# ----------------------------------------------------------------------------------------
def test_model_compiles_with_the_documented_structure():
    m = load_model()
    assert (m.nq, m.nv, m.nu) == (9, 9, 2)
    assert m.ntendon == 12
    assert m.opt.timestep == pytest.approx(1.0 / 3240.0)
    assert [m.actuator(i).name for i in range(m.nu)] == ["left_hip", "right_hip"]
    # 7 segments: trunk, and thigh, shank, foot per leg
    bodies = {m.body(i).name for i in range(1, m.nbody)}
    assert bodies == {"trunk"} | {f"{s}_{b}" for s in SIDES for b in ("thigh", "shank", "foot")}
    # knees and ankles are passive: no actuator acts on them
    assert set(m.actuator_trnid[:, 0]) == {m.joint("left_hip").id, m.joint("right_hip").id}
    # springs are tension-only: rest-length range [0, l0]
    assert np.all(m.tendon_lengthspring[:, 0] == 0.0)
    assert np.all(m.tendon_stiffness > 0)


def test_xml_values_equal_the_param_defaults():
    """The MJCF file alone is the tuned model: load_model(BipedParams()) changes nothing."""
    raw = mujoco.MjModel.from_xml_path(_model_path())
    m = load_model(BipedParams())
    for name in ("tendon_stiffness", "tendon_lengthspring", "dof_damping", "jnt_stiffness"):
        np.testing.assert_allclose(getattr(m, name), getattr(raw, name), err_msg=name)
    for name in ("jnt_range", "geom_friction", "actuator_ctrlrange"):
        np.testing.assert_allclose(getattr(m, name), getattr(raw, name), err_msg=name)
    assert m.opt.timestep == raw.opt.timestep
    # and the XML parses as plain XML (it is a hand-written file)
    assert ET.parse(_model_path()).getroot().tag == "mujoco"


def test_params_are_applied_and_validated():
    p = BipedParams(vas_k=1234.0, vas_l0=0.17, trunk_pitch_stiffness=55.0, max_hip_torque=7.0)
    m = load_model(p)
    i = m.tendon("right_vas").id
    assert m.tendon_stiffness[i] == 1234.0
    np.testing.assert_allclose(m.tendon_lengthspring[i], [0.0, 0.17])
    assert m.jnt_stiffness[m.joint("root_pitch").id] == 55.0
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-7.0, 7.0], [-7.0, 7.0]])
    with pytest.raises(ValueError, match="vas_k"):
        BipedParams(vas_k=-1.0)
    with pytest.raises(ValueError, match="timestep"):
        BipedParams(timestep=0.0)
    with pytest.raises(TypeError, match="friction"):
        BipedParams(friction=float("nan"))
    with pytest.raises(TypeError, match="BipedParams"):
        load_model("not params")  # type: ignore[arg-type]
    assert [f.name for f in dataclasses.fields(BipedParams) if f.name.endswith("_k")] == [
        f"{t}_k" for t in TENDON_NAMES
    ]


# ----------------------------------------------------------------------------------------
# observation
# ----------------------------------------------------------------------------------------
def test_observation_names_and_dimension():
    assert len(OBSERVATION_NAMES) == 23
    assert len(set(OBSERVATION_NAMES)) == 23
    assert OBSERVATION_NAMES[:5] == ("speed", "body_x", "body_y", "left_hip_x", "left_hip_y")
    assert OBSERVATION_NAMES[-2:] == ("right_ball_x", "right_ball_y")
    expected = [f"{s}_{p}_{c}" for s in SIDES for p in POINT_NAMES for c in "xy"]
    assert list(OBSERVATION_NAMES[3:]) == expected
    env = BipedEnv()
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (23,)
    assert obs.shape == (23,) and obs.dtype == np.float64
    assert env.observation_space.contains(obs)


def test_observation_matches_site_positions_and_speed_is_body_velocity():
    env = BipedEnv(control_frequency=3240)
    env.reset(seed=0)
    m, d = env.model, env.data
    osc = HipOscillator(t_start=0.0, t_ramp=0.5)
    xs, speeds = [], []
    for i in range(400):
        q, dq = env.hip_state()
        pre, _ = env.physics_step(osc(i * m.opt.timestep, q, dq))
        xs.append(pre[1])
        speeds.append(pre[0])
    obs = env.observe()
    # positions: the sites of the current state, height = z
    mujoco.mj_kinematics(m, d)
    for k, name in enumerate(OBSERVATION_NAMES[1:]):
        site, coord = name.rsplit("_", 1)
        site = "body" if site == "body" else site
        j = m.site(site).id
        assert obs[1 + k] == pytest.approx(d.site_xpos[j][0 if coord == "x" else 2], abs=1e-12)
    # speed is the time derivative of body_x (central differences, 3240 Hz)
    fd = (np.array(xs[2:]) - np.array(xs[:-2])) / (2 * m.opt.timestep)
    np.testing.assert_allclose(fd, np.array(speeds[1:-1]), atol=2e-3)
    # physics_step returns the pre-step state: the next observe() equals the recorded one
    pre_next, _ = env.physics_step(np.zeros(2))
    np.testing.assert_allclose(pre_next, obs, atol=1e-12)


# ----------------------------------------------------------------------------------------
# standing and running
# ----------------------------------------------------------------------------------------
def test_it_stands():
    """Held at the standing hip angle, the biped stays put on the balls of its feet."""
    p = BipedParams()
    osc = HipOscillator(t_start=10.0)
    # the oscillator's standing phase is the hold the standing state was settled with
    assert (osc.stand_offset, osc.kp, osc.kd) == (p.stand_hip, p.hold_kp, p.hold_kd)
    assert osc.max_torque == p.max_hip_torque
    run = simulate(2.0, oscillator=osc)
    assert not bool(run["fell"])
    s = run["states"]
    assert np.abs(s[:, 0]).max() < 0.01  # speed
    assert np.abs(s[:, 1] - s[0, 1]).max() < 0.002  # body x
    assert np.abs(s[:, 2] - s[0, 2]).max() < 0.002  # body height
    c = run["contacts"]
    assert c[:, [1, 3]].all()  # both balls stay down (the pre-stretched soleus lifts the heels)
    qpos, qvel = standing_state(p)
    assert np.abs(qvel).max() < 0.01


def test_standing_to_running(dataset):
    m = gait_metrics(dataset, window=2.0)
    t = dataset["time"]
    assert not bool(dataset["fell"])
    assert t[-1] == pytest.approx(7.5, abs=1e-9)
    assert m["speed"] > MIN_RUNNING_SPEED
    assert m["flight_fraction"] > MIN_FLIGHT_FRACTION
    assert m["flight_phases"] >= 6  # about two per stride
    # it starts from standing: no flight and no motion before the oscillator starts
    osc = HipOscillator()
    standing = t < osc.t_start
    assert not dataset["flight"][standing].any()
    assert np.abs(dataset["states"][standing, 0]).max() < 0.05
    assert m["first_flight"] > osc.t_start
    assert m["min_body_height"] > BipedParams().fall_height


# ----------------------------------------------------------------------------------------
# dataset
# ----------------------------------------------------------------------------------------
def test_dataset_layout(dataset):
    k = 54  # 3240 Hz / 60 Hz
    n = int(round(7.5 * 3240))
    assert dataset["states"].shape == (n + 1, 23)
    assert dataset["controls"].shape == (n + 1, 2)
    assert dataset["time"].shape == (n + 1,)
    assert dataset["inputs"].shape == (n + 1 - k, 25)
    assert dataset["targets"].shape == (n + 1 - k, 23)
    assert float(dataset["target_dt"]) == pytest.approx(1.0 / 60.0)
    np.testing.assert_array_equal(dataset["inputs"][:, :23], dataset["states"][:-k])
    np.testing.assert_array_equal(dataset["inputs"][:, 23:], dataset["controls"][:-k])
    np.testing.assert_array_equal(dataset["targets"], dataset["states"][k:])
    np.testing.assert_allclose(
        dataset["target_differences"], dataset["targets"] - dataset["inputs"][:, :23]
    )
    assert list(dataset["state_names"]) == list(OBSERVATION_NAMES)
    assert list(dataset["input_names"][23:]) == ["left_hip_torque", "right_hip_torque"]
    assert np.abs(dataset["controls"]).max() <= BipedParams().max_hip_torque


def test_dataset_is_deterministic_under_a_seed(dataset, tmp_path):
    path = tmp_path / "biped.npz"
    again = generate_dataset(seed=0, path=path)
    for key in ("states", "controls", "inputs", "targets", "flight"):
        np.testing.assert_array_equal(again[key], dataset[key])
    loaded = np.load(path)
    np.testing.assert_array_equal(loaded["inputs"], dataset["inputs"])
    assert list(loaded["state_names"]) == list(OBSERVATION_NAMES)
    other = generate_dataset(seed=1, duration=1.5)
    short = generate_dataset(seed=0, duration=1.5)
    np.testing.assert_array_equal(short["controls"], dataset["controls"][: len(short["controls"])])
    assert not np.array_equal(other["controls"], short["controls"])


def test_dataset_bad_arguments():
    with pytest.raises(ValueError, match="target_frequency"):
        generate_dataset(target_frequency=70.0, duration=0.1)
    with pytest.raises(ValueError, match="torque_noise"):
        generate_dataset(torque_noise=-1.0, duration=0.1)
    with pytest.raises(ValueError, match="duration"):
        simulate(duration=0.0)


# ----------------------------------------------------------------------------------------
# Gymnasium environment
# ----------------------------------------------------------------------------------------
def test_check_env_passes():
    check_env(BipedEnv(), skip_render_check=True)


def test_env_step_info_and_errors():
    env = BipedEnv(max_duration=0.1)
    assert env.frame_skip == 54
    assert env.dt == pytest.approx(1.0 / 60.0)
    obs, info = env.reset(seed=0)
    assert info["contacts"].shape == (4,) and info["contacts"][[1, 3]].all()  # balls down
    assert not info["flight"]
    done, steps = False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.array([0.2, -0.2]))
        done = terminated or truncated
        steps += 1
    assert steps == 6 and truncated and not terminated
    assert set(info) >= {"time", "contacts", "flight", "flight_fraction", "hip_angle", "torque"}
    np.testing.assert_allclose(info["torque"], [2.0, -2.0])
    env.step(np.array([5.0, -5.0]))  # clipped to the motor limit
    np.testing.assert_allclose(env.data.ctrl, [10.0, -10.0])
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="divide"):
        BipedEnv(control_frequency=70.0)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(ValueError, match="qpos"):
        env.reset(options={"qpos": np.zeros(3)})
    assert BipedEnv(control_frequency=120).frame_skip == 27


def test_env_terminates_on_a_fall():
    env = BipedEnv()
    env.reset(seed=0)
    terminated = False
    for _ in range(240):  # 4 s of full backward hip torque on both legs
        _, _, terminated, _, info = env.step(np.array([-1.0, -1.0]))
        if terminated:
            break
    assert terminated and info["fell"]


def test_reset_noise_is_seeded():
    env = BipedEnv(reset_noise=0.02)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# ----------------------------------------------------------------------------------------
# controller
# ----------------------------------------------------------------------------------------
def test_oscillator_targets_are_smooth_and_consistent():
    osc = HipOscillator(stand_offset=0.05)
    h = 1e-6
    for t in (0.5, 1.7, 3.2, 4.999, 6.0):
        th, dth = osc.target(t)
        fd = (osc.target(t + h)[0] - osc.target(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(dth, fd, rtol=1e-5, atol=1e-6)
        assert (osc.phase(t + h) - osc.phase(t - h)) / (2 * h) == pytest.approx(
            2 * np.pi * osc.frequency(t), rel=1e-6
        )
    np.testing.assert_allclose(osc.target(0.3)[0], [0.05, 0.05])  # standing
    tau = osc(3.0, np.zeros(2), np.zeros(2))
    assert tau.shape == (2,) and np.all(np.abs(tau) <= osc.max_torque)
    with pytest.raises(ValueError, match="shape"):
        osc(3.0, np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="t_ramp"):
        HipOscillator(t_ramp=0.0)


# ----------------------------------------------------------------------------------------
# pictures and recordings
# ----------------------------------------------------------------------------------------
def test_draw_observation_and_rerun_log(dataset, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import rerun as rr

    ax = draw_observation(dataset["states"][-1])
    assert len(ax.lines) >= 3
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="23"):
        draw_observation(np.zeros(5))
    rec = rr.RecordingStream("test_biped")
    rec.save(str(tmp_path / "biped.rrd"))
    short = {
        k: v[:200] for k, v in dataset.items() if np.ndim(v) and len(v) == len(dataset["time"])
    }
    log_to_rerun(short, rec)
    rec.flush()
    assert (tmp_path / "biped.rrd").stat().st_size > 0


def test_offscreen_render_in_a_subprocess():
    """MuJoCo offscreen rendering (needs EGL or OSMesa); skipped where no GL context opens."""
    code = (
        "import sys, mujoco, numpy as np\n"
        "from walkers.biped import BipedEnv, load_model\n"
        "try:\n"
        "    mujoco.Renderer(load_model(), 8, 8).close()\n"
        "except Exception as err:\n"
        "    print('NO_GL', type(err).__name__, err); sys.exit(0)\n"
        "e = BipedEnv(render_mode='rgb_array', width=64, height=48); e.reset(seed=0)\n"
        "f = e.render(); e.close(); e.close()\n"
        "assert f.shape == (48, 64, 3) and f.dtype == np.uint8 and f.std() > 0\n"
        "print('ok')\n"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    if out.stdout.startswith("NO_GL") or (out.returncode != 0 and "gl" in out.stderr.lower()):
        pytest.skip(f"no offscreen OpenGL context here: {(out.stdout + out.stderr).strip()[-200:]}")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
    assert BipedEnv().render() is None  # no render_mode
