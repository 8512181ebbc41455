"""PILCO on the biped (beyond the paper): hip-torque feedback for a target running speed.

Random hip torques make the biped fall within about a second (``docs/biped_model.md``),
so PILCO here learns a *residual*: the hip oscillator (``walkers.biped.HipOscillator``)
keeps producing its running gait and the learned policy adds a bounded correction to
both hip torques. Every choice is a field of :class:`BipedControlConfig`:

1. Environment (:class:`ResidualBipedEnv`): the MuJoCo biped, the oscillator at the
   physics rate (3240 Hz) and the correction ``u`` (N m, ``|u| <= max_correction``)
   held over each control step (``control_frequency``, 30 Hz by default). Episodes start
   at ``start_time`` seconds of the oscillator's standing-to-running run (after its 5 s
   ramp), with uniform noise on the leg joint angles and Gaussian noise on the forward
   velocity; they end on a fall.
2. State ``x`` (`D`, :func:`state_names`): the speed, the body height and the (x, y) of
   the ten leg points of the 23-D observation, with every x taken *relative to the body*
   (the absolute position grows without bound and does not change the dynamics), plus
   ``sin`` and ``cos`` of the oscillator phase (the oscillator's torque depends on it, so
   without it the state is not Markov) and optionally the two hip angular velocities
   (``hip_velocities``; the 23-D observation holds no joint velocity).
3. Model: :class:`~torchpilco.GPDynamicsModel` on ``[x; u] -> x_{t+1} - x_t``, each
   target's GP seeing the ``sis_d`` state inputs Sure Independence Screening
   (:func:`~torchpilco.features.sis.sure_independence_screening`) ranks highest plus
   both controls. The screening is redone on all data before every fit.
4. Cost: ``1 - exp(-(v - v*)^2 / (2 a^2))`` of the forward speed ``v`` (target
   ``target_speed``, width ``cost_width``); a fall, where the speed drops to zero, is
   penalised only through it.
5. Policy: an RBF network (:class:`~torchpilco.policies.RBFPolicy`) on the state entries
   ``policy_inputs``, saturated to ``max_correction``; its centres are placed on the
   states of the first data.
6. Propagation: particles (:class:`~torchpilco.ParticleSampling`) started from
   ``num_particles`` observed start states (real resets). Moment matching costs 1.3 to
   2.4 s per step for this model size (``docs/biped_model.md``, Fig. 9), some 100 times
   more.
7. Loop: ``initial_rollouts`` episodes of uniformly random corrections, then
   ``iterations`` PILCO iterations of one ``horizon_seconds`` trial each.
8. Evaluation: every trial is repeated with the oscillator alone from the same start
   (the same reset seed); at the end, the learned policy and the oscillator alone run
   from ``eval_starts`` fresh starts for ``horizon_seconds`` and for ``eval_seconds``.
   A trial's speed is the distance the body travelled divided by its duration.

Outputs in ``config.out``: ``learning_curve.png``, ``summary.json``, the PILCO
checkpoint and ``learning_curve.json``, and a Rerun recording (``recording``).

Run it with ``torchpilco biped-control`` or ``python -m
torchpilco.experiments.biped_control [key=value ...]``; ``TORCHPILCO_SMOKE_TEST=1`` (or
``smoke=true``) shrinks it to a few seconds.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor

from torchpilco.experiments import recording_path, write_json

__all__ = [
    "BipedControlConfig",
    "BipedControlResult",
    "ResidualBipedEnv",
    "evaluate",
    "main",
    "make_env",
    "make_learner",
    "run",
    "screen_features",
    "start_states",
    "state_names",
]

log = logging.getLogger(__name__)

_SIDES = ("left", "right")
_POINTS = ("hip", "knee", "ankle", "heel", "ball")


def _smoke_default() -> bool:
    return os.environ.get("TORCHPILCO_SMOKE_TEST") == "1"


def state_names(hip_velocities: bool = False) -> tuple[str, ...]:
    """Names of the state entries of :class:`ResidualBipedEnv`.

    Args:
        hip_velocities: whether the state ends with the two hip angular velocities.

    Returns:
        `D` names: ``speed``, ``body_y``, ``<side>_<point>_dx`` (x relative to the body)
        and ``<side>_<point>_y`` for the ten leg points, ``sin_phase``, ``cos_phase`` and
        optionally ``left_hip_dq``, ``right_hip_dq``.
    """
    names = ["speed", "body_y"]
    names += [f"{s}_{p}_{c}" for s in _SIDES for p in _POINTS for c in ("dx", "y")]
    names += ["sin_phase", "cos_phase"]
    if hip_velocities:
        names += ["left_hip_dq", "right_hip_dq"]
    return tuple(names)


class ResidualBipedEnv(gymnasium.Env):
    """The biped under the hip oscillator plus a learned torque correction.

    Each ``step`` holds the correction ``u`` (N m, `2`, clipped to ``max_correction``)
    for ``3240 / control_frequency`` physics steps; the hip torque at each physics step is
    the oscillator's torque (phase at ``start_time`` plus the time since reset) plus
    ``u``, clipped to the motor limit. See the module docstring for the state.

    ``info`` holds ``distance`` (m the body travelled since the reset), ``elapsed`` (s),
    ``fell``, ``phase`` (rad) and the 23-D observation ``observation``.

    Args:
        control_frequency: control rate (Hz); must divide 3240.
        start_time: the oscillator time (s) of the start state, simulated once from
            standing under the oscillator alone.
        max_correction: the bound of the correction (N m).
        reset_noise: half-width (rad) of the uniform noise on the six leg joint angles
            at reset.
        speed_noise: std (m/s) of the Gaussian noise on the forward velocity at reset.
        hip_velocities: append the hip angular velocities to the state.
        target_speed: the speed (m/s) of the reward ``-(v - target_speed)^2`` (not used
            by PILCO, which has its own cost).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        control_frequency: float = 30.0,
        start_time: float = 6.0,
        max_correction: float = 3.0,
        reset_noise: float = 0.01,
        speed_noise: float = 0.05,
        hip_velocities: bool = False,
        target_speed: float = 2.0,
    ) -> None:
        from walkers.biped import BipedEnv, HipOscillator

        super().__init__()
        if not max_correction > 0:
            raise ValueError(f"max_correction must be > 0, got {max_correction}")
        if not start_time >= 0:
            raise ValueError(f"start_time must be >= 0, got {start_time}")
        if not (speed_noise >= 0 and reset_noise >= 0):
            raise ValueError("reset_noise and speed_noise must be >= 0")
        self.biped = BipedEnv(control_frequency=control_frequency)
        p = self.biped.params
        self.oscillator = HipOscillator(max_torque=p.max_hip_torque)
        self.dt = self.biped.dt
        self.frame_skip = self.biped.frame_skip
        self.timestep = p.timestep
        self.start_time = float(start_time)
        self.max_correction = float(max_correction)
        self.reset_noise = float(reset_noise)
        self.speed_noise = float(speed_noise)
        self.hip_velocities = bool(hip_velocities)
        self.target_speed = float(target_speed)
        self.names = state_names(self.hip_velocities)
        m = self.biped.model
        self._hq = [int(m.joint(f"{s}_hip").qposadr[0]) for s in _SIDES]
        self._hv = [int(m.joint(f"{s}_hip").dofadr[0]) for s in _SIDES]
        self._vx = int(m.joint("root_x").dofadr[0])
        D = len(self.names)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(D,), dtype=np.float64)
        self.action_space = spaces.Box(
            -self.max_correction, self.max_correction, shape=(2,), dtype=np.float64
        )
        self._start_qpos, self._start_qvel = self._run_up()
        self.t = self.start_time
        self.x0 = 0.0
        self.distance = 0.0
        self.fell = False

    # -- the start state ------------------------------------------------------------------
    def _torques(self, t: float) -> tuple[float, float]:
        d = self.biped.data
        hq, hv = self._hq, self._hv
        return self.oscillator.torques(
            t, d.qpos[hq[0]], d.qpos[hq[1]], d.qvel[hv[0]], d.qvel[hv[1]]
        )

    def _run_up(self) -> tuple[np.ndarray, np.ndarray]:
        """``(qpos, qvel)`` after ``start_time`` s of the oscillator from standing."""
        b = self.biped
        b.reset(seed=0)
        for i in range(int(round(self.start_time / self.timestep))):
            obs, _ = b.physics_step(self._torques(i * self.timestep))
            if b.fallen(obs):
                raise RuntimeError(f"the oscillator alone fell at t = {i * self.timestep:.3f} s")
        return b.data.qpos.copy(), b.data.qvel.copy()

    # -- the state ------------------------------------------------------------------------
    def state(self, obs: np.ndarray) -> np.ndarray:
        """The state (`D`) of the 23-D observation ``obs`` at the current time."""
        x = np.empty(len(self.names))
        x[0] = obs[0]
        x[1] = obs[2]
        pts = obs[3:23].reshape(10, 2)
        x[2:22:2] = pts[:, 0] - obs[1]
        x[3:22:2] = pts[:, 1]
        phi = self.oscillator.phase(self.t)
        x[22], x[23] = math.sin(phi), math.cos(phi)
        if self.hip_velocities:
            x[24:26] = self.biped.data.qvel[self._hv]
        return x

    def _info(self, obs: np.ndarray) -> dict[str, Any]:
        return {
            "distance": self.distance,
            "elapsed": self.t - self.start_time,
            "fell": self.fell,
            "phase": self.oscillator.phase(self.t),
            "observation": obs.copy(),
        }

    # -- Gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start from the run-up state with noise (seeded by ``seed``).

        Args:
            seed: seeds ``self.np_random`` (the noise).
            options: unused.

        Returns:
            ``(state, info)``.
        """
        super().reset(seed=seed)
        qvel = self._start_qvel.copy()
        qvel[self._vx] += self.speed_noise * float(self.np_random.normal())
        inner = int(self.np_random.integers(2**31 - 1))
        obs, _ = self.biped.reset(
            seed=inner,
            options={"qpos": self._start_qpos, "qvel": qvel, "noise": self.reset_noise},
        )
        self.t = self.start_time
        self.x0 = float(obs[1])
        self.distance = 0.0
        self.fell = False
        return self.state(obs), self._info(obs)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the oscillator plus the correction ``action`` (N m, `2`) for one step.

        Returns:
            ``(state, reward, terminated, truncated, info)``; ``terminated`` on a fall.
        """
        u = np.asarray(action, dtype=np.float64)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        u = np.clip(u, -self.max_correction, self.max_correction)
        b = self.biped
        for _ in range(self.frame_skip):
            tl, tr = self._torques(self.t)
            obs, _ = b.physics_step((tl + u[0], tr + u[1]))
            self.t += self.timestep
            if b.fallen(obs):
                self.fell = True
                break
        obs = b.observe()
        self.fell = self.fell or b.fallen(obs)
        obs = np.nan_to_num(obs)
        self.distance = float(obs[1]) - self.x0
        reward = -((float(obs[0]) - self.target_speed) ** 2)
        return self.state(obs), reward, self.fell, False, self._info(obs)

    @property
    def mean_speed(self) -> float:
        """Distance over time since the reset (m/s); ``nan`` before the first step."""
        elapsed = self.t - self.start_time
        return self.distance / elapsed if elapsed > 0 else math.nan


@dataclass
class BipedControlConfig:
    """Settings of the biped control experiment (see the module docstring).

    Attributes:
        seed: seed of the loop (random corrections, reset seeds, policy initialisation).
        iterations: PILCO iterations (one trial each) after the random rollouts.
        propagator: ``"particles"`` (the only one this experiment affords).
        out: output folder.
        recording: ``.rrd`` path; ``"auto"``: ``<out>/run.rrd``; ``"none"``: none.
        resume: continue from the checkpoint in ``out``.
        progress: progress bars.
        smoke: the smoke test's sizes; default from ``TORCHPILCO_SMOKE_TEST=1``.
        control_frequency: control rate (Hz; divides 3240).
        horizon_seconds: trial and prediction length (s).
        start_time: the oscillator time (s) of the start state.
        reset_noise: uniform noise (rad) on the leg joints at reset.
        speed_noise: Gaussian noise (m/s) on the forward velocity at reset.
        max_correction: bound (N m) of the learned torque correction.
        hip_velocities: add the hip angular velocities to the state.
        target_speed: the speed (m/s) the cost asks for.
        cost_width: ``a`` (m/s) of the saturating speed cost.
        sis_d: state inputs per target kept by SIS.
        num_particles: particles (observed start states) of the propagation.
        num_basis: RBF bases of the policy.
        policy_inputs: the state entries (names of :func:`state_names`) the policy sees.
        policy_weight_std: std of the initial RBF weights (before the saturation).
        initial_rollouts: random-correction episodes before the first iteration.
        initial_rollout_seconds: their length (s).
        policy_iterations: L-BFGS iterations per policy optimisation.
        policy_max_evals: objective evaluations per policy optimisation.
        fit_max_iter: GP fit iterations (L-BFGS in steps of 20).
        eval_starts: fresh starts of the final evaluation.
        eval_seconds: length (s) of the final evaluation's long runs (0: none).
        threads: torch intra-op threads during the run (0: leave as is).
    """

    seed: int = 0
    iterations: int = 5
    propagator: str = "particles"
    out: str = "runs/biped_control"
    recording: str = "auto"
    resume: bool = False
    progress: bool = False
    smoke: bool = field(default_factory=_smoke_default)
    control_frequency: float = 30.0
    horizon_seconds: float = 1.0
    start_time: float = 6.0
    reset_noise: float = 0.01
    speed_noise: float = 0.05
    max_correction: float = 3.0
    hip_velocities: bool = False
    target_speed: float = 2.0
    cost_width: float = 0.5
    sis_d: int = 8
    num_particles: int = 50
    num_basis: int = 20
    policy_inputs: tuple[str, ...] = (
        "speed",
        "body_y",
        "sin_phase",
        "cos_phase",
        "left_ankle_dx",
        "right_ankle_dx",
    )
    policy_weight_std: float = 0.1
    initial_rollouts: int = 2
    initial_rollout_seconds: float = 1.0
    policy_iterations: int = 60
    policy_max_evals: int = 80
    fit_max_iter: int = 100
    eval_starts: int = 10
    eval_seconds: float = 3.0
    threads: int = 1

    def effective(self) -> BipedControlConfig:
        """The configuration that runs: the smoke test's sizes when ``smoke`` is set."""
        if not self.smoke:
            return self
        return dataclasses.replace(
            self,
            iterations=min(self.iterations, 1),
            horizon_seconds=min(self.horizon_seconds, 0.3),
            initial_rollouts=1,
            initial_rollout_seconds=min(self.initial_rollout_seconds, 0.3),
            num_particles=min(self.num_particles, 8),
            num_basis=min(self.num_basis, 5),
            policy_iterations=min(self.policy_iterations, 4),
            policy_max_evals=min(self.policy_max_evals, 6),
            fit_max_iter=min(self.fit_max_iter, 20),
            eval_starts=min(self.eval_starts, 2),
            eval_seconds=min(self.eval_seconds, 0.5),
            threads=self.threads or 1,
        )

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first bad field."""
        if self.propagator != "particles":
            raise ValueError(
                f"propagator must be 'particles' here, got {self.propagator!r}: moment "
                "matching costs 1.3-2.4 s per step for this model (docs/biped_model.md)"
            )
        names = state_names(self.hip_velocities)
        bad = [n for n in self.policy_inputs if n not in names]
        if bad or not self.policy_inputs:
            raise ValueError(f"policy_inputs {bad or '()'} are not state entries {names}")
        if not 1 <= self.sis_d <= len(names):
            raise ValueError(f"sis_d must lie in [1, {len(names)}], got {self.sis_d}")
        for name in (
            "horizon_seconds",
            "initial_rollout_seconds",
            "cost_width",
            "max_correction",
            "control_frequency",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("num_particles", "num_basis", "initial_rollouts", "eval_starts"):
            if getattr(self, name) < (2 if name == "num_particles" else 1):
                raise ValueError(f"{name} is too small: {getattr(self, name)}")
        if self.iterations < 0 or self.eval_seconds < 0:
            raise ValueError("iterations and eval_seconds must be >= 0")


@dataclass
class BipedControlResult:
    """What :func:`run` returns.

    Attributes:
        summary: the JSON-able numbers (also ``<out>/summary.json``).
        files: the paths written.
        learner: the :class:`~torchpilco.PILCO` learner (data, model, policy, records).
    """

    summary: dict[str, Any]
    files: dict[str, str]
    learner: Any = None


# --------------------------------------------------------------------------------------
# the learner
# --------------------------------------------------------------------------------------
def make_env(config: BipedControlConfig) -> ResidualBipedEnv:
    """The environment of a config."""
    return ResidualBipedEnv(
        control_frequency=config.control_frequency,
        start_time=config.start_time,
        max_correction=config.max_correction,
        reset_noise=config.reset_noise,
        speed_noise=config.speed_noise,
        hip_velocities=config.hip_velocities,
        target_speed=config.target_speed,
    )


def start_states(env: ResidualBipedEnv, num: int, seed: int) -> Tensor:
    """`num x D` observed start states of ``num`` resets (seeds ``seed, seed + 1, ...``)."""
    rows = [env.reset(seed=seed + i)[0] for i in range(num)]
    return torch.as_tensor(np.stack(rows), dtype=torch.float64)


def make_learner(config: BipedControlConfig, env: ResidualBipedEnv | None = None):
    """The :class:`~torchpilco.PILCO` learner of a config (no data yet).

    The policy's centres are placed on the start states here; :func:`run` moves them
    onto the states of the first data.

    Returns:
        The learner; ``learner.env`` is the :class:`ResidualBipedEnv`.
    """
    from torchpilco.costs import SaturatingCost
    from torchpilco.distributions import Particles
    from torchpilco.models.gp_dynamics import FitConfig
    from torchpilco.pilco import PILCO, PILCOConfig
    from torchpilco.policies import RBFPolicy
    from torchpilco.propagation import ParticleSampling

    config.validate()
    dtype = torch.float64
    env = make_env(config) if env is None else env
    names = list(env.names)
    horizon = max(1, int(round(config.horizon_seconds / env.dt)))
    # p(x_0): observed start states of resets that no trial uses (seeds far above)
    x0 = Particles(start_states(env, config.num_particles, 10_000_000 + config.seed * 1000))
    dims = [names.index(n) for n in config.policy_inputs]
    g = torch.Generator().manual_seed(config.seed)
    policy = RBFPolicy(len(dims), 2, config.num_basis, max_action=config.max_correction)
    policy = policy.to(dtype)
    xs = x0.samples[:, dims]
    policy.init_from_states(
        xs,
        generator=g,
        weight_std=config.policy_weight_std,
        lengthscales=xs.std(0).clamp_min(1e-3),
    )
    cost = SaturatingCost(
        target=torch.tensor([config.target_speed], dtype=dtype),
        weight=torch.tensor([1.0 / config.cost_width**2], dtype=dtype),
        dims=[0],
    )
    pcfg = PILCOConfig(
        seed=config.seed,
        dt=env.dt,
        initial_rollouts=config.initial_rollouts,
        initial_rollout_steps=max(1, int(round(config.initial_rollout_seconds / env.dt))),
        policy_iterations=config.policy_iterations,
        policy_max_evals=config.policy_max_evals,
        fit=FitConfig(max_iter=config.fit_max_iter),
        progress=config.progress,
        info_state_key=None,
    )
    return PILCO(
        env,
        policy,
        cost,
        ParticleSampling(num_particles=config.num_particles, seed=config.seed),
        horizon=horizon,
        initial_state=x0,
        config=pcfg,
        policy_dims=dims,
    )


def screen_features(learner, d: int) -> tuple[list[list[int]], list[int]]:
    """SIS on the learner's data: every target's ``d`` state inputs plus both controls.

    Sets ``learner.features`` and drops the fitted model, so that the next fit builds
    a model with the new selection (from PILCO's initial hyper-parameters).

    Args:
        learner: a :class:`~torchpilco.PILCO` learner with data.
        d: state inputs per target.

    Returns:
        ``(features, union)``: `D` ascending index lists into ``[x; u]`` and the state
        inputs any target sees.
    """
    from torchpilco.features.sis import sure_independence_screening

    X, dY = learner.dataset()
    res = sure_independence_screening(X, dY, d, num_controls=learner.action_dim)
    learner.features = res.features()
    learner.model = None
    return res.features(), res.selected_state_union()


# --------------------------------------------------------------------------------------
# evaluation on the simulator
# --------------------------------------------------------------------------------------
def _act(policy, x: np.ndarray, dims: list[int]) -> np.ndarray:
    with torch.no_grad():
        z = torch.as_tensor(x[dims], dtype=torch.float64).unsqueeze(0)
        return policy(z).squeeze(0).numpy()


def evaluate(
    env: ResidualBipedEnv,
    policy,
    policy_dims: list[int],
    seeds: list[int],
    seconds: float,
) -> dict[str, Any]:
    """Run the policy (or, with ``policy=None``, the oscillator alone) from seeded starts.

    Args:
        env: the environment.
        policy: the correction policy on ``x[policy_dims]``, or None for zero correction.
        policy_dims: the state entries the policy sees.
        seeds: the reset seeds (one run each).
        seconds: the length of each run (s; shorter if it falls).

    Returns:
        dict with ``speeds`` (m/s per run: distance over duration), ``speed_mean``,
        ``speed_std``, ``falls`` (number of runs that fell), ``fall_times`` (s, ``nan``
        when it did not fall), ``speed_trace`` (the state's speed at every control step,
        per run) and ``mean_abs_correction`` (N m).
    """
    steps = max(1, int(round(seconds / env.dt)))
    speeds, falls, traces, corr = [], [], [], []
    for s in seeds:
        x, _ = env.reset(seed=int(s))
        trace = [float(x[0])]
        for _ in range(steps):
            u = np.zeros(2) if policy is None else _act(policy, x, policy_dims)
            corr.append(np.abs(u).mean())
            x, _, terminated, _, _ = env.step(u)
            trace.append(float(x[0]))
            if terminated:
                break
        speeds.append(env.mean_speed)
        falls.append(env.t - env.start_time if env.fell else math.nan)
        traces.append(trace)
    sp = np.asarray(speeds)
    return {
        "speeds": sp.tolist(),
        "speed_mean": float(sp.mean()),
        "speed_std": float(sp.std(ddof=1)) if sp.size > 1 else 0.0,
        "falls": int(np.isfinite(falls).sum()),
        "fall_times": falls,
        "speed_trace": traces,
        "mean_abs_correction": float(np.mean(corr)) if corr else 0.0,
    }


# --------------------------------------------------------------------------------------
# the figure
# --------------------------------------------------------------------------------------
def _plot(path: str, summary: dict[str, Any], learner) -> str:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    it = summary["iterations"]
    target = summary["config"]["target_speed"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    # 1. cost per step: predicted (before the trial) and incurred
    ax = axes[0]
    xs = [r["data_seconds"] for r in it]
    ax.plot(
        xs,
        [r["predicted_cost"] for r in it],
        "s--",
        color="C1",
        label="predicted by the model (before the trial)",
    )
    ax.plot(xs, [r["incurred_cost"] for r in it], "o-", color="C0", label="incurred")
    ax.plot(
        xs,
        [r["oscillator_cost"] for r in it],
        "x:",
        color="0.4",
        label="oscillator alone, same start",
    )
    ax.set_xlabel("seconds of data the model was trained on")
    ax.set_ylabel("cost per time step")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("learning curve", fontsize=10)
    # 2. trial speed against the target and the oscillator alone
    ax = axes[1]
    ax.plot(xs, [r["trial_speed"] for r in it], "o-", color="C0", label="PILCO trial")
    ax.plot(xs, [r["oscillator_speed"] for r in it], "x:", color="0.4", label="oscillator alone")
    ax.axhline(target, color="C3", ls="--", label=f"target {target:g} m/s")
    for r in it:
        if r["fell"]:
            ax.annotate("fell", (r["data_seconds"], r["trial_speed"]), color="C3", fontsize=8)
    ax.set_xlabel("seconds of data the model was trained on")
    ax.set_ylabel("mean speed of the trial (m/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("speed reached (distance / duration)", fontsize=10)
    # 3. the last trial's speed: predicted (particles) and observed
    ax = axes[2]
    if learner.records:
        r = learner.records[-1]
        mean = np.asarray(r["pred_state_mean"])[:, 0]
        sd = np.asarray(r["pred_state_std"])[:, 0]
        t = learner.dt * np.arange(mean.shape[0])
        ax.fill_between(t, mean - 2 * sd, mean + 2 * sd, color="C1", alpha=0.3, lw=0)
        ax.plot(t, mean, color="C1", label="predicted mean +- 2 sd")
        actual = np.asarray(r["actual_states"])[:, 0]
        ax.plot(learner.dt * np.arange(actual.shape[0]), actual, "o-", ms=3, label="observed")
        ax.axhline(target, color="C3", ls="--", lw=1)
        ax.set_title(f"speed in the last trial (iteration {r['iteration']})", fontsize=10)
    ax.set_xlabel("time in the trial (s)")
    ax.set_ylabel("speed (m/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------
# the experiment
# --------------------------------------------------------------------------------------
def run(config: BipedControlConfig | None = None) -> BipedControlResult:
    """Run PILCO on the biped and write the learning curve and the summary.

    Args:
        config: the settings (defaults: the measured run of ``docs/biped_control.md``).

    Returns:
        :class:`BipedControlResult` (``summary`` is also ``<out>/summary.json``).
    """
    cfg = (config or BipedControlConfig()).effective()
    cfg.validate()
    threads_before = torch.get_num_threads()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    try:
        return _run(cfg)
    finally:
        torch.set_num_threads(threads_before)


def _run(cfg: BipedControlConfig) -> BipedControlResult:
    """:func:`run` with the effective configuration."""
    from torchpilco.pilco import CHECKPOINT_FILE

    t_start = time.perf_counter()
    load_start = [round(v, 2) for v in os.getloadavg()]
    os.makedirs(cfg.out, exist_ok=True)
    files: dict[str, str] = {}
    learner = make_learner(cfg)
    env: ResidualBipedEnv = learner.env
    names = list(env.names)
    dims = learner.policy_dims or list(range(len(names)))
    # 1. the data of random corrections (or the checkpoint of an earlier run)
    if cfg.resume and os.path.exists(os.path.join(cfg.out, CHECKPOINT_FILE)):
        learner.resume(cfg.out)
    else:
        learner.initial_data()
        X, _ = learner.dataset()
        g = torch.Generator().manual_seed(cfg.seed + 1)
        states = X[:, dims]
        learner.policy.init_from_states(
            states,
            generator=g,
            weight_std=cfg.policy_weight_std,
            lengthscales=states.std(0).clamp_min(1e-3),
        )
    initial = [
        {
            "seconds": e.num_steps * learner.dt,
            "fell": e.num_steps < learner.config.initial_rollout_steps,
            "speed_samples_mean": float(e.states[:, 0].mean()),
        }
        for e in learner.episodes
        if e.random
    ]
    sis_log: list[dict[str, Any]] = []

    def rescreen() -> None:
        feats, union = screen_features(learner, cfg.sis_d)
        sis_log.append(
            {
                "after_seconds": learner.data_seconds,
                "union": [names[j] for j in union],
                "features": {
                    names[e]: [(names + ["u_left", "u_right"])[j] for j in f]
                    for e, f in enumerate(feats)
                },
            }
        )

    rescreen()

    # 2. the PILCO iterations; each trial is repeated with the oscillator alone
    def after(lrn, record) -> bool:
        record["trial_speed"] = env.mean_speed
        record["fell"] = bool(env.fell)
        record["trial_seconds"] = env.t - env.start_time
        base = evaluate(env, None, dims, [record["episode_seed"]], lrn.horizon * lrn.dt)
        record["oscillator_speed"] = base["speed_mean"]
        record["oscillator_fell"] = bool(base["falls"])
        with torch.no_grad():
            tr = torch.as_tensor(base["speed_trace"][0], dtype=torch.float64).unsqueeze(-1)
            record["oscillator_cost"] = float(lrn.cost(_pad_speed(tr, lrn.state_dim)).mean())
        record["sis_union"] = sis_log[-1]["union"]
        log.info(
            "iteration %d: trial speed %.3f m/s (oscillator alone %.3f, target %.2f)%s; "
            "%.1f s (fit %.1f, policy %.1f, %d evaluations)",
            record["iteration"],
            record["trial_speed"],
            record["oscillator_speed"],
            cfg.target_speed,
            " FELL" if record["fell"] else "",
            record["seconds"],
            record["fit_seconds"],
            record["optimize_seconds"],
            record["evaluations"],
        )
        if lrn.iteration < cfg.iterations:  # the last model is kept with its selection
            rescreen()
        return False

    rec_path = recording_path(cfg.out, cfg.recording)
    learner.learn(
        cfg.iterations,
        checkpoint_dir=cfg.out,
        recording=rec_path,
        state_names=names,
        callback=after,
    )
    if rec_path is not None:
        files["recording"] = rec_path

    # 3. the final evaluation from fresh starts
    seeds = [20_000_000 + cfg.seed * 1000 + i for i in range(cfg.eval_starts)]
    horizon_s = learner.horizon * learner.dt
    final: dict[str, Any] = {"seeds": seeds}
    lengths = [("horizon", horizon_s)]
    if cfg.eval_seconds > 0:
        lengths.append(("long", cfg.eval_seconds))
    for key, secs in lengths:
        final[key] = {
            "seconds": secs,
            "learned": evaluate(env, learner.policy, dims, seeds, secs),
            "oscillator": evaluate(env, None, dims, seeds, secs),
        }

    # 4. the numbers
    scalar_keys = (
        "iteration",
        "data_seconds",
        "data_seconds_after",
        "num_data",
        "predicted_cost",
        "predicted_cost_std",
        "incurred_cost",
        "objective_before",
        "objective_after",
        "evaluations",
        "crashed",
        "rejected",
        "stalled",
        "message",
        "fit_seconds",
        "optimize_seconds",
        "seconds",
        "episode_seed",
        "trial_speed",
        "fell",
        "trial_seconds",
        "oscillator_speed",
        "oscillator_fell",
        "oscillator_cost",
    )
    iters = [{k: r.get(k) for k in scalar_keys} for r in learner.records]
    secs = [r["seconds"] for r in learner.records]
    summary: dict[str, Any] = {
        "task": "biped-control",
        "smoke": cfg.smoke,
        "config": dataclasses.asdict(cfg),
        "state_names": names,
        "state_dim": len(names),
        "horizon_steps": learner.horizon,
        "dt": learner.dt,
        "propagator": repr(learner.propagator),
        "policy_parameters": int(learner.policy.num_parameters),
        "initial_rollouts": initial,
        "iterations": iters,
        "data_seconds": learner.data_seconds,
        "seconds_per_iteration": float(np.mean(secs)) if secs else math.nan,
        "trial_falls": int(sum(bool(r.get("fell")) for r in learner.records)),
        "sis": sis_log,
        "final": final,
        "machine": {
            "threads": torch.get_num_threads(),
            "cpus": os.cpu_count(),
            "load_start": load_start,
            "load_end": [round(v, 2) for v in os.getloadavg()],
        },
    }
    files["learning_curve"] = _plot(os.path.join(cfg.out, "learning_curve.png"), summary, learner)
    summary["total_seconds"] = time.perf_counter() - t_start
    summary["files"] = files
    files["summary"] = os.path.join(cfg.out, "summary.json")
    write_json(files["summary"], summary)
    log.info(
        "biped control: %d iterations, %.1f s of data, %.0f s; final speed %.3f m/s "
        "(oscillator alone %.3f, target %.2f)",
        len(iters),
        learner.data_seconds,
        summary["total_seconds"],
        final["horizon"]["learned"]["speed_mean"],
        final["horizon"]["oscillator"]["speed_mean"],
        cfg.target_speed,
    )
    return BipedControlResult(summary=summary, files=files, learner=learner)


def _pad_speed(speed: Tensor, D: int) -> Tensor:
    """States `T x D` whose first entry is ``speed`` (`T x 1`), zeros elsewhere (for the cost)."""
    return torch.cat([speed, speed.new_zeros(speed.shape[0], D - 1)], -1)


def main(argv: list[str] | None = None) -> int:
    """``python -m torchpilco.experiments.biped_control [key=value ...]``."""
    from torchpilco.experiments import run_from_argv

    return run_from_argv(BipedControlConfig, run, argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
