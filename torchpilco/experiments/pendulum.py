"""PILCO on Gymnasium's own ``Pendulum-v1``.

``Pendulum-v1`` observes ``[cos theta, sin theta, thdot]``; PILCO needs the state, so
:class:`PendulumStateObservation` (a small ``ObservationWrapper``) exposes
``[theta, thdot]`` read from ``env.unwrapped.state`` (``theta = 0`` upright, not
wrapped; ``dt = 0.05`` s; torque bounded to 2).

Setup (all in :class:`PendulumConfig`):

* augmentation ``z = [theta, thdot, sin theta, cos theta]``; the GP sees
  ``[thdot, sin theta, cos theta, u]``, the policy ``[thdot, sin theta, cos theta]``;
* policy: an RBF network with ``num_basis`` bases and the sine saturation to 2,
  parametrised by pseudo-targets (MATLAB PILCO's ``congp``; initial widths
  ``[1, 0.7, 0.7]``, targets ``0.1 randn``);
* cost: the saturating cost of the tip's distance from the top,
  ``1 - exp(-d^2 / (2 a^2))`` with ``d^2 = sin^2 theta + (cos theta - 1)^2``;
* a 1 s random rollout, then 3 s trials (60 steps: from the bottom a swing-up
  with the torque bound of 2 takes about that long), so three trials spend the
  10 s budget;
* trials start where ``Pendulum-v1`` starts them (uniform angle, ``|thdot| <= 1``)
  unless ``start = "down"``; the planning distribution ``p(x_0)`` covers that reset
  distribution: for moment matching an equal-weight mixture of 8 Gaussians side by
  side over the angle, all propagated at once (``x0 = "mixture"``), for particles
  particles of the reset distribution itself (``x0 = "uniform"``); ``x0 = "down"`` plans
  from a narrow Gaussian at the bottom instead (the hardest start);
* success: the mean return of ``test_episodes`` standard ``Pendulum-v1`` episodes
  (200 steps, standard resets, not used as data) above ``solved_return``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from torchpilco.experiments import (
    ExperimentResult,
    make_propagator,
    recording_path,
    summarize,
)

__all__ = ["PendulumConfig", "make_env", "make_learner", "evaluate", "run", "STATE_NAMES"]

STATE_NAMES = ("theta", "thdot")


@dataclass
class PendulumConfig:
    """Settings of the ``Pendulum-v1`` experiment (see the module docstring).

    Attributes:
        seed: seed of the run (policy initialisation, random actions, episodes).
        iterations: learning iterations (trials after the random rollout).
        propagator: ``"moment_matching"``, ``"particles"`` or ``"linearization"``.
        num_particles: particles for ``"particles"``.
        out: output folder (checkpoint, learning curve, summary).
        recording: ``.rrd`` path; ``"auto"``: ``<out>/run.rrd``; ``"none"``: no recording.
        resume: continue from the checkpoint in ``out``.
        progress: progress bars.
        dt: seconds per step (``Pendulum-v1``'s 0.05).
        horizon: steps per trial and prediction.
        initial_random_steps: steps of the random-action rollout.
        start: ``"uniform"`` (Gymnasium's reset) or ``"down"`` (hanging, ``start_std``).
        start_std: standard deviation of both coordinates for ``start = "down"``.
        x0: the planning distribution ``p(x_0)``: ``"auto"`` is ``"uniform"`` for the
            particle propagator and ``"mixture"`` otherwise; ``"down"``, a Gaussian around the
            bottom ``[pi, 0]`` with the two stds below; ``"uniform"``, Gymnasium's own
            reset distribution (uniform angle, ``|thdot| <= 1``) as ``num_particles``
            fixed particles, for the particle propagator only; ``"matched"``, the
            Gaussian with that distribution's mean and covariance (``theta`` std
            ``pi / sqrt 3``, ``thdot`` std ``1 / sqrt 3``), for moment matching;
            ``"mixture"``, ``x0_components`` Gaussians side by side over the angle
            (the reset distribution's cells of width ``2 pi / K``, each with its
            cell's angle variance and the reset's ``thdot`` variance 1/3), an
            equal-weight mixture whose components are all propagated, for the
            Gaussian propagators.
        x0_std_theta: std of the angle in the ``"down"`` ``p(x_0)``.
        x0_std_thdot: std of the angular velocity in the ``"down"`` ``p(x_0)``.
        x0_components: components ``K`` of the ``"mixture"`` ``p(x_0)``.
        num_basis: RBF bases.
        policy_parametrization: ``"targets"`` (PILCO's pseudo-targets) or ``"weights"``
            (see :class:`~torchpilco.policies.RBFPolicy`).
        cost_width: ``a`` of the saturating cost.
        optimizer: ``"lbfgs"`` or ``"adam"``.
        policy_iterations: L-BFGS iterations (Adam steps).
        policy_max_evals: objective evaluations per optimisation (L-BFGS).
        restarts: optimisation restarts.
        fit_max_iter: GP fitting iterations.
        test_episodes: standard episodes for the success test (after every iteration).
        test_seed: seed of the first test episode (``test_seed + i`` for the i-th).
        solved_return: success threshold of the mean test return.
        stop_when_solved: stop iterating at the first success.
    """

    seed: int = 0
    iterations: int = 4
    propagator: str = "moment_matching"
    num_particles: int = 200
    out: str = "runs/pendulum"
    recording: str = "auto"
    resume: bool = False
    progress: bool = True
    dt: float = 0.05
    horizon: int = 60
    initial_random_steps: int = 20
    start: str = "uniform"
    start_std: float = 0.1
    x0: str = "auto"
    x0_std_theta: float = 0.1
    x0_std_thdot: float = 0.1
    x0_components: int = 8
    num_basis: int = 30
    policy_parametrization: str = "targets"
    cost_width: float = 0.5
    optimizer: str = "lbfgs"
    policy_iterations: int = 100
    policy_max_evals: int = 150
    restarts: int = 0
    fit_max_iter: int = 100
    test_episodes: int = 10
    test_seed: int = 10_000
    solved_return: float = -200.0
    stop_when_solved: bool = False


_WRAPPER: type | None = None


def _wrapper_class() -> type:
    """The ``ObservationWrapper`` class (built on first use: gymnasium is imported lazily)."""
    global _WRAPPER
    if _WRAPPER is not None:
        return _WRAPPER
    import gymnasium as gym
    from gymnasium import spaces

    class PendulumStateObservation(gym.ObservationWrapper):
        """Observe ``Pendulum-v1``'s state ``[theta, thdot]`` instead of ``[cos, sin, thdot]``.

        Args:
            env: a ``Pendulum-v1`` environment (possibly wrapped).
            start: ``"uniform"`` keeps Gymnasium's reset; ``"down"`` starts hanging,
                ``[pi, 0] + start_std * N(0, I)`` (drawn from the env's generator).
            start_std: see ``start``.
        """

        def __init__(self, env: gym.Env, start: str = "uniform", start_std: float = 0.1):
            super().__init__(env)
            if start not in ("uniform", "down"):
                raise ValueError(f"start must be 'uniform' or 'down', got {start!r}")
            if start_std < 0:
                raise ValueError(f"start_std must be non-negative, got {start_std}")
            self.start = start
            self.start_std = float(start_std)
            max_speed = float(getattr(env.unwrapped, "max_speed", 8.0))
            high = np.array([1e4, max_speed])
            self.observation_space = spaces.Box(-high, high, dtype=np.float64)
            self.dt = float(getattr(env.unwrapped, "dt", 0.05))

        def reset(self, *, seed=None, options=None):
            obs, info = self.env.reset(seed=seed, options=options)
            if self.start == "down":
                base = self.env.unwrapped
                base.state = np.array([math.pi, 0.0]) + self.start_std * base.np_random.normal(
                    size=2
                )
            return self.observation(obs), info

        def observation(self, observation):
            return np.asarray(self.env.unwrapped.state, dtype=np.float64).copy()

    _WRAPPER = PendulumStateObservation
    return _WRAPPER


def __getattr__(name: str):
    if name == "PendulumStateObservation":
        return _wrapper_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_env(start: str = "uniform", start_std: float = 0.1):
    """``Pendulum-v1`` observing its state ``[theta, thdot]``."""
    import gymnasium as gym

    return _wrapper_class()(gym.make("Pendulum-v1"), start=start, start_std=start_std)


def make_learner(config: PendulumConfig):
    """The env, policy, cost, propagator and :class:`~torchpilco.PILCO` learner of a config."""
    from torchpilco.costs import SaturatingCost
    from torchpilco.distributions import Gaussian, Particles
    from torchpilco.features.angles import AngleFeatures as PolicyAngles
    from torchpilco.features.augmentation import AngleAugmentation
    from torchpilco.models.gp_dynamics import FitConfig
    from torchpilco.pilco import PILCO, PILCOConfig
    from torchpilco.policies import RBFPolicy

    dtype = torch.float64
    env = make_env(config.start, config.start_std)
    g = torch.Generator().manual_seed(config.seed)
    down = Gaussian(
        torch.tensor([math.pi, 0.0], dtype=dtype),
        torch.diag(torch.tensor([config.x0_std_theta, config.x0_std_thdot], dtype=dtype) ** 2),
    )
    kind = config.x0
    if kind == "auto":
        kind = "uniform" if config.propagator == "particles" else "mixture"
    if kind == "down":
        x0 = down
    elif kind == "uniform":
        if config.propagator != "particles":
            raise ValueError(
                "x0='uniform' (particles of the reset distribution) needs propagator='particles'"
            )
        gx = torch.Generator().manual_seed(config.seed + 7919)
        u = torch.rand(config.num_particles, 2, generator=gx, dtype=dtype) * 2 - 1
        x0 = Particles(u * torch.tensor([math.pi, 1.0], dtype=dtype))
    elif kind == "mixture":
        if config.propagator == "particles":
            raise ValueError("x0='mixture' is for the Gaussian propagators; use x0='uniform'")
        K = config.x0_components
        if K < 1:
            raise ValueError(f"x0_components must be positive, got {K}")
        width = 2 * math.pi / K
        theta = -math.pi + width * (torch.arange(K, dtype=dtype) + 0.5)
        x0 = Gaussian(
            torch.stack([theta, torch.zeros(K, dtype=dtype)], -1),
            torch.diag(torch.tensor([width**2 / 12, 1.0 / 3], dtype=dtype)).expand(K, 2, 2),
        )
    elif kind == "matched":
        x0 = Gaussian(
            torch.zeros(2, dtype=dtype),
            torch.diag(torch.tensor([math.pi**2 / 3, 1.0 / 3], dtype=dtype)),
        )
    else:
        raise ValueError(
            f"x0 must be 'auto', 'down', 'uniform', 'mixture' or 'matched', got {config.x0!r}"
        )
    # policy on [thdot, sin theta, cos theta], centres drawn from p(x0)
    policy = RBFPolicy(
        2,
        1,
        config.num_basis,
        max_action=2.0,
        features=PolicyAngles([0], replace=True),
        parametrization=config.policy_parametrization,
    ).to(dtype)
    policy.init_from_states(
        x0.samples if isinstance(x0, Particles) else x0,
        generator=g,
        weight_std=0.1,
        lengthscales=torch.tensor([1.0, 0.7, 0.7], dtype=dtype),
    )
    cost = SaturatingCost(
        target=torch.tensor([0.0, 1.0], dtype=dtype),
        weight=torch.full((2,), 1.0 / config.cost_width**2, dtype=dtype),
        dims=[2, 3],
        angle_dims=[0],
    )
    augment = AngleAugmentation(2, [0])  # z = [theta, thdot, sin, cos]
    pcfg = PILCOConfig(
        seed=config.seed,
        dt=config.dt,
        initial_rollouts=1,
        initial_rollout_steps=config.initial_random_steps,
        optimizer=config.optimizer,
        policy_iterations=config.policy_iterations,
        policy_max_evals=config.policy_max_evals,
        restarts=config.restarts,
        fit=FitConfig(max_iter=config.fit_max_iter),
        progress=config.progress,
    )
    learner = PILCO(
        env,
        policy,
        cost,
        make_propagator(config.propagator, config.num_particles, config.seed),
        horizon=config.horizon,
        initial_state=x0,
        config=pcfg,
        augment=augment,
        policy_dims=[0, 1],
        features=[1, 2, 3, 4],  # [thdot, sin, cos, u]: not the raw angle
    )
    return learner


def evaluate(learner, episodes: int = 10, seed: int = 10_000, steps: int = 200) -> list[float]:
    """Returns of the learner's policy on standard ``Pendulum-v1`` episodes (not data).

    Args:
        learner: a :class:`~torchpilco.PILCO` learner on this task.
        episodes: number of episodes.
        seed: episode ``i`` is reset with ``seed + i``.
        steps: steps per episode (``Pendulum-v1``'s 200).

    Returns:
        `episodes` returns (sums of Gymnasium's rewards).
    """
    env = make_env("uniform")
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total = 0.0
        for _ in range(steps):
            obs, r, terminated, truncated, _ = env.step(learner._policy_action(obs))
            total += float(r)
            if terminated or truncated:
                break
        returns.append(total)
    env.close()
    return returns


def run(config: PendulumConfig) -> ExperimentResult:
    """Learn the swing-up of ``Pendulum-v1`` with PILCO.

    Writes the checkpoint and ``learning_curve.json`` into ``config.out``, the Rerun
    recording, and ``summary.json``.

    Returns:
        The :class:`~torchpilco.experiments.ExperimentResult`; the success test is the
        mean test return (after each iteration) above ``config.solved_return``.
    """
    learner = make_learner(config)

    def after(lrn, record) -> bool:
        returns = evaluate(lrn, config.test_episodes, config.test_seed)
        record["test_returns"] = returns
        record["test_mean_return"] = float(np.mean(returns))
        record["solved"] = record["test_mean_return"] > config.solved_return
        return config.stop_when_solved and record["solved"]

    learner.learn(
        config.iterations,
        checkpoint_dir=config.out,
        recording=recording_path(config.out, config.recording),
        resume=config.resume,
        state_names=STATE_NAMES,
        callback=after,
    )
    return summarize("pendulum", config, learner)
