"""The biped's standing-to-running time series and the 60 Hz model-learning pairs.

``generate_dataset`` simulates the biped for 7.5 s at the physics rate (3240 Hz), driven by
the hip oscillator (plus optional seeded torque noise), and returns the time series and the
``(x_t, u_t) -> x_{t + 1/60 s}`` pairs of paper Sec. III-B / math.md Sec. 9.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from walkers.biped.controller import HipOscillator
from walkers.biped.env import OBSERVATION_NAMES, BipedEnv, BipedParams

__all__ = [
    "OBSERVATION_NAMES",
    "CONTROL_NAMES",
    "simulate",
    "gait_metrics",
    "generate_dataset",
    "draw_observation",
    "log_to_rerun",
]

#: Names of the two controls (hip torques, N m).
CONTROL_NAMES: tuple[str, ...] = ("left_hip_torque", "right_hip_torque")


def simulate(
    duration: float = 7.5,
    params: BipedParams | None = None,
    oscillator: HipOscillator | None = None,
    torque_noise: float = 0.0,
    noise_frequency: float = 60.0,
    seed: int = 0,
    stop_on_fall: bool = True,
) -> dict[str, np.ndarray]:
    """Run the oscillator on the biped at the physics rate, from the standing state.

    The torque at physics step ``i`` is ``oscillator(t_i, hip angle, hip velocity)`` plus a
    Gaussian noise (std ``torque_noise`` N m) that is redrawn every ``1 / noise_frequency``
    seconds from ``numpy.random.default_rng(seed)``, then clipped to the motor limit.

    Args:
        duration: simulated time (s).
        params: biped parameters (``BipedParams()`` when ``None``).
        oscillator: the hip controller (``HipOscillator()`` when ``None``).
        torque_noise: std of the torque noise (N m), >= 0.
        noise_frequency: rate (Hz) at which the noise is redrawn.
        seed: seed of the noise.
        stop_on_fall: stop at the first physics step where the biped has fallen.

    Returns:
        dict with ``time`` (`N+1`), ``states`` (`N+1 x 23`), ``controls`` (`N+1 x 2`, N m;
        ``controls[i]`` acts on ``[t_i, t_{i+1})``, the last row is the command at ``t_N``,
        not applied), ``contacts`` (`N+1 x 4` bool: left heel, left ball, right heel, right
        ball), ``flight`` (`N+1` bool), ``fell`` (scalar bool) and ``dt`` (physics step, s).
        ``N = round(duration / dt)``, fewer when the run stopped on a fall.
    """
    p = BipedParams() if params is None else params
    osc = HipOscillator(max_torque=p.max_hip_torque) if oscillator is None else oscillator
    if not isinstance(osc, HipOscillator):
        raise TypeError(f"oscillator must be a HipOscillator, got {type(osc).__name__}")
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    if not np.isfinite(torque_noise) or torque_noise < 0:
        raise ValueError(f"torque_noise must be >= 0, got {torque_noise}")
    if not np.isfinite(noise_frequency) or noise_frequency <= 0:
        raise ValueError(f"noise_frequency must be > 0, got {noise_frequency}")
    env = BipedEnv(p, control_frequency=p.sim_frequency)
    env.reset(seed=seed)
    dt = p.timestep
    n = int(round(duration / dt))
    rng = np.random.default_rng(seed)
    hold = max(1, int(round(1.0 / (noise_frequency * dt))))

    time = np.zeros(n + 1)
    states = np.zeros((n + 1, len(OBSERVATION_NAMES)))
    controls = np.zeros((n + 1, 2))
    contacts = np.zeros((n + 1, 4), dtype=bool)
    noise = np.zeros(2)
    fell = False
    last = n
    m, d = env.model, env.data
    hq = [int(m.joint(f"{s}_hip").qposadr[0]) for s in ("left", "right")]
    hv = [int(m.joint(f"{s}_hip").dofadr[0]) for s in ("left", "right")]
    lim = p.max_hip_torque
    # Choose control i from state i, then step: physics_step returns the sensors and
    # contacts of state i (MuJoCo evaluates them before integrating to state i + 1).
    for i in range(n + 1):
        t = i * dt
        time[i] = t
        if torque_noise > 0 and i % hold == 0:
            noise = rng.normal(0.0, torque_noise, size=2)
        tau_l, tau_r = osc.torques(t, d.qpos[hq[0]], d.qpos[hq[1]], d.qvel[hv[0]], d.qvel[hv[1]])
        u = (min(max(tau_l + noise[0], -lim), lim), min(max(tau_r + noise[1], -lim), lim))
        controls[i] = u
        if i == n:
            states[i] = env.observe()
            contacts[i] = env.contacts()
            fell = fell or env.fallen(states[i])
            break
        states[i], contacts[i] = env.physics_step(u)
        if env.fallen(states[i]):
            fell = True
            if stop_on_fall:
                last = i
                break
    sl = slice(0, last + 1)
    return {
        "time": time[sl],
        "states": states[sl],
        "controls": controls[sl],
        "contacts": contacts[sl],
        "flight": np.asarray(~contacts[sl].any(axis=1)),
        "fell": np.array(fell),
        "dt": np.array(dt),
    }


def gait_metrics(run: dict[str, np.ndarray], window: float = 2.0) -> dict[str, float]:
    """Running speed and flight share of a run over its last ``window`` seconds.

    Args:
        run: the output of ``simulate`` (or of ``generate_dataset``).
        window: length (s) of the final window the averages use.

    Returns:
        dict with ``speed`` (mean forward speed, m/s, from the distance the body travelled),
        ``flight_fraction`` (share of physics steps with both feet off the ground),
        ``first_flight`` (time of the first flight phase, s; ``nan`` if none),
        ``flight_phases`` (number of flight phases in the window), ``min_body_height`` (m,
        whole run) and ``fell`` (1.0 or 0.0).
    """
    t = run["time"]
    x = run["states"][:, 1]
    fl = run["flight"]
    w = t >= t[-1] - window
    tw = t[w]
    flw = fl[w].astype(int)
    starts = int(np.sum(np.diff(flw) == 1) + flw[0])
    return {
        "speed": float((x[w][-1] - x[w][0]) / max(tw[-1] - tw[0], 1e-12)),
        "flight_fraction": float(np.mean(fl[w])),
        "first_flight": float(t[np.argmax(fl)]) if fl.any() else float("nan"),
        "flight_phases": float(starts),
        "min_body_height": float(run["states"][:, 2].min()),
        "fell": float(bool(run["fell"])),
    }


def generate_dataset(
    seed: int = 0,
    duration: float = 7.5,
    path: str | os.PathLike[str] | None = None,
    params: BipedParams | None = None,
    oscillator: HipOscillator | None = None,
    torque_noise: float = 0.05,
    target_frequency: float = 60.0,
) -> dict[str, np.ndarray]:
    """The standing-to-running time series and its 60 Hz model-learning pairs.

    Steps: (1) ``simulate`` the oscillator (with seeded torque noise) for ``duration``
    seconds at the physics rate; (2) pair every physics step ``i`` with the step
    ``i + k``, ``k = sim rate / target_frequency`` (54 for 3240 Hz and 60 Hz):
    inputs ``X_i = [x_i, u_i]`` (`25`), targets ``Y_i = x_{i+k}`` and differences
    ``dY_i = x_{i+k} - x_i`` (`23`). A GP study draws its 450 random pairs from these.
    The result is deterministic given ``seed`` (and the other arguments).

    Args:
        seed: seed of the torque noise.
        duration: length of the time series (s), default 7.5.
        path: if given, the dict is also written there with ``numpy.savez_compressed``
            (``.npz``; read it with ``numpy.load(path)``).
        params: biped parameters (defaults when ``None``).
        oscillator: hip controller (``HipOscillator()`` when ``None``).
        torque_noise: std (N m) of the torque noise redrawn at 60 Hz; 0 for none.
        target_frequency: rate (Hz) of the targets; must divide the physics rate.

    Returns:
        dict of arrays: ``time`` (`N+1`), ``states`` (`N+1 x 23`), ``controls``
        (`N+1 x 2`, N m), ``contacts`` (`N+1 x 4`), ``flight`` (`N+1`), ``inputs``
        (`N+1-k x 25`), ``targets`` (`N+1-k x 23`), ``target_differences``
        (`N+1-k x 23`), ``input_time`` (`N+1-k`), ``state_names`` (`23`),
        ``input_names`` (`25`), ``dt``, ``target_dt``, ``seed``, ``torque_noise``, ``fell``.

    Raises:
        RuntimeError: if the biped fell (the tuned defaults do not).
    """
    p = BipedParams() if params is None else params
    if not np.isfinite(target_frequency) or target_frequency <= 0:
        raise ValueError(f"target_frequency must be > 0, got {target_frequency}")
    ratio = p.sim_frequency / target_frequency
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6 * ratio:
        raise ValueError(
            f"target_frequency {target_frequency} Hz must divide the physics rate "
            f"{p.sim_frequency:g} Hz"
        )
    run = simulate(duration, p, oscillator, torque_noise=torque_noise, seed=seed)
    if bool(run["fell"]):
        raise RuntimeError(
            f"the biped fell at t = {run['time'][-1]:.3f} s; no dataset (try less torque_noise)"
        )
    x, u = run["states"], run["controls"]
    m = x.shape[0] - k
    if m < 1:
        raise ValueError(f"duration {duration} s is shorter than one target step")
    data: dict[str, np.ndarray] = dict(run)
    data["inputs"] = np.concatenate([x[:m], u[:m]], axis=1)
    data["targets"] = x[k : k + m].copy()
    data["target_differences"] = x[k : k + m] - x[:m]
    data["input_time"] = run["time"][:m].copy()
    data["state_names"] = np.array(OBSERVATION_NAMES)
    data["input_names"] = np.array(OBSERVATION_NAMES + CONTROL_NAMES)
    data["target_dt"] = np.array(k * p.timestep)
    data["seed"] = np.array(seed)
    data["torque_noise"] = np.array(torque_noise)
    if path is not None:
        np.savez_compressed(path, **data)  # type: ignore[arg-type]  # (numpy stubs)
    return data


def _segments(obs: np.ndarray) -> list[np.ndarray]:
    """Polylines (each `n x 2`) of the trunk and the two legs from one observation."""
    o = np.asarray(obs, dtype=np.float64)
    body = o[1:3]
    lines = []
    for leg in range(2):
        pts = o[3 + 10 * leg : 13 + 10 * leg].reshape(5, 2)  # hip, knee, ankle, heel, ball
        hip, knee, ankle, heel, ball = pts
        lines.append(np.stack([hip, knee, ankle, heel, ball, ankle]))
    hip = o[3:5]
    lines.insert(0, np.stack([hip, body + (body - hip)]))  # trunk: hip to top
    return lines


def draw_observation(obs: np.ndarray, ax: Any = None, alpha: float = 1.0) -> Any:
    """Draw the biped of one 23-D observation as a stick figure (matplotlib).

    Args:
        obs: observation, size `23` (``OBSERVATION_NAMES`` order).
        ax: matplotlib axes (a new figure when ``None``).
        alpha: line opacity.

    Returns:
        The axes.
    """
    import matplotlib.pyplot as plt

    o = np.asarray(obs, dtype=np.float64)
    if o.shape != (len(OBSERVATION_NAMES),):
        raise ValueError(f"obs must have shape (23,), got {o.shape}")
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 4))
    trunk, left, right = _segments(o)
    ax.plot(trunk[:, 0], trunk[:, 1], color="0.4", lw=6, alpha=alpha, solid_capstyle="round")
    ax.plot(left[:, 0], left[:, 1], "-o", color="tab:blue", ms=3, lw=2, alpha=alpha)
    ax.plot(right[:, 0], right[:, 1], "-o", color="tab:red", ms=3, lw=2, alpha=alpha)
    ax.axhline(0.0, color="k", lw=1)
    ax.set_aspect("equal")
    return ax


def log_to_rerun(run: dict[str, np.ndarray], recording: Any, every: int = 54) -> None:
    """Log a run's geometry and speed to a Rerun recording.

    Args:
        run: output of ``simulate`` or ``generate_dataset``.
        recording: a ``rerun.RecordingStream``.
        every: log every ``every``-th physics step (54: 60 Hz at 3240 Hz).
    """
    import rerun as rr

    for i in range(0, len(run["time"]), every):
        recording.set_time("time", duration=float(run["time"][i]))
        obs = run["states"][i]
        trunk, left, right = _segments(obs)
        # Rerun's 2D views point y down: log the height as -y.
        flip = np.array([1.0, -1.0])
        recording.log("biped/trunk", rr.LineStrips2D([trunk * flip], colors=[(120, 120, 120)]))
        recording.log("biped/left", rr.LineStrips2D([left * flip], colors=[(40, 100, 230)]))
        recording.log("biped/right", rr.LineStrips2D([right * flip], colors=[(230, 60, 50)]))
        recording.log("speed", rr.Scalars([float(obs[0])]))
        recording.log("flight", rr.Scalars([float(run["flight"][i])]))
