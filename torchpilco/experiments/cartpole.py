"""PILCO's classic benchmark: the cart-pole swing-up (``walkers.cartpole``).

Setup (all in :class:`CartPoleConfig`), PILCO's settings throughout:

* the environment :class:`walkers.cartpole.CartPoleSwingUpEnv`: cart and pole
  0.5 kg, pole 0.5 m, friction 0.1 N s/m, g = 9.82, force bounded to 10 N (the
  action is the normalised force in ``[-1, 1]``), dt = 0.1 s, 4 s trials, initial
  state ``N(0, 0.1^2 I)`` hanging down, measurement noise std 0.01;
* state ``x = [x, dx, dtheta, theta]`` (``theta = 0`` hanging, ``pi`` upright),
  augmentation ``z = [x, dx, dtheta, theta, sin theta, cos theta]``; the GP sees
  ``[x, dx, dtheta, sin theta, cos theta, u]`` (not the raw angle), the policy
  ``[x, dx, dtheta, sin theta, cos theta]``;
* policy: an RBF network with 50 bases (305 parameters) and the sine saturation,
  parametrised by pseudo-targets as MATLAB PILCO's ``congp`` policy
  (``parametrization="targets"``: centres drawn from ``p(x_0)``, targets from
  ``N(0, 0.1^2)``, widths ``[1, 1, 1, 0.7, 0.7]``); learning the weights directly
  instead (``policy_parametrization="weights"``) optimises far worse here;
* cost: ``1 - exp(-d^2 / (2 a^2))``, ``a = 0.25``, with ``d`` the distance of the
  pole's tip ``(x + l sin theta, -l cos theta)`` from the upright position above
  the origin ``(0, l)``: a :class:`~torchpilco.costs.SaturatingCost` on
  ``[x, sin theta, cos theta]`` with target ``[0, 0, -1]`` and
  ``W = C^T C / a^2``, ``C = [[1, l, 0], [0, 0, l]]``;
* one random-action rollout of 4 s, then one 4 s trial per iteration;
* success of a trial: the tip within ``success_distance`` (0.2 m) of the target in
  every step of the trial's last ``success_seconds`` (1 s), measured on the true
  states (swung up, and balanced with the cart near the origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from torchpilco.experiments import (
    ExperimentResult,
    make_propagator,
    optimizer_keep,
    recording_path,
    summarize,
)

__all__ = [
    "CartPoleConfig",
    "make_env",
    "make_learner",
    "trial_success",
    "cartpole_drawing",
    "run",
    "STATE_NAMES",
]

STATE_NAMES = ("x", "dx", "dtheta", "theta")


@dataclass
class CartPoleConfig:
    """Settings of the cart-pole swing-up experiment (see the module docstring).

    Attributes:
        seed: seed of the run (policy initialisation, random actions, episodes).
        iterations: learning iterations (4 s trials after the random rollout).
        propagator: ``"moment_matching"``, ``"particles"`` or ``"linearization"``.
        num_particles: particles for ``"particles"``.
        particle_gradient: the particles' gradient estimator (see
            :class:`~torchpilco.experiments.compass_gait.CompassGaitConfig`).
        out: output folder (checkpoint, learning curve, summary).
        recording: ``.rrd`` path; ``"auto"``: ``<out>/run.rrd``; ``"none"``: no recording.
        resume: continue from the checkpoint in ``out``.
        progress: progress bars.
        horizon_seconds: trial and prediction length (s).
        initial_random_seconds: length of the random-action rollout (s).
        dt: control interval (s).
        initial_state_std: std of every coordinate of the initial state.
        observation_noise_std: measurement noise std.
        num_basis: RBF bases of the policy.
        policy_parametrization: ``"targets"`` (PILCO's pseudo-targets) or ``"weights"``
            (see :class:`~torchpilco.policies.RBFPolicy`).
        cost_width: ``a`` of the saturating cost.
        optimizer: ``"lbfgs"``, ``"adam"`` or ``"cmaes"`` (``PILCOConfig.optimizer``;
            CMA-ES needs ``propagator="particles"``).
        adam_lr: Adam's learning rate.
        cmaes_generations: CMA-ES generations per optimisation.
        cmaes_popsize: CMA-ES members per generation.
        cmaes_sigma: CMA-ES's initial step size.
        policy_iterations: L-BFGS iterations (Adam steps) per optimisation.
        policy_max_evals: objective evaluations per optimisation (L-BFGS).
        restarts: optimisation restarts.
        fit_max_iter: GP fitting iterations.
        success_distance: tip distance (m) of a balanced pole.
        success_seconds: final part of a trial in which it must stay balanced (s).
        stop_when_solved: stop at the first successful trial.
    """

    seed: int = 0
    iterations: int = 6
    propagator: str = "moment_matching"
    num_particles: int = 200
    particle_gradient: str = "reparameterization"
    out: str = "runs/cartpole"
    recording: str = "auto"
    resume: bool = False
    progress: bool = True
    horizon_seconds: float = 4.0
    initial_random_seconds: float = 4.0
    dt: float = 0.1
    initial_state_std: float = 0.1
    observation_noise_std: float = 0.01
    num_basis: int = 50
    policy_parametrization: str = "targets"
    cost_width: float = 0.25
    optimizer: str = "lbfgs"
    adam_lr: float = 0.01
    cmaes_generations: int = 100
    cmaes_popsize: int = 16
    cmaes_sigma: float = 0.3
    policy_iterations: int = 100
    policy_max_evals: int = 150
    restarts: int = 0
    fit_max_iter: int = 100
    success_distance: float = 0.2
    success_seconds: float = 1.0
    stop_when_solved: bool = False


def make_env(config: CartPoleConfig):
    """The cart-pole environment of a config."""
    from walkers.cartpole import CartPoleSwingUpEnv

    return CartPoleSwingUpEnv(
        dt=config.dt,
        episode_seconds=config.horizon_seconds,
        initial_state_std=config.initial_state_std,
        observation_noise_std=config.observation_noise_std,
        cost_width=config.cost_width,
    )


def make_learner(config: CartPoleConfig):
    """The env, policy, cost, propagator and :class:`~torchpilco.PILCO` learner of a config."""
    from torchpilco.costs import SaturatingCost
    from torchpilco.distributions import Gaussian
    from torchpilco.features.angles import AngleFeatures as PolicyAngles
    from torchpilco.features.augmentation import AngleAugmentation
    from torchpilco.models.gp_dynamics import FitConfig
    from torchpilco.pilco import PILCO, PILCOConfig
    from torchpilco.policies import RBFPolicy

    dtype = torch.float64
    env = make_env(config)
    l = env.pole_length
    horizon = int(round(config.horizon_seconds / config.dt))
    g = torch.Generator().manual_seed(config.seed)
    x0 = Gaussian(
        torch.as_tensor(env.initial_state_mean, dtype=dtype),
        config.initial_state_std**2 * torch.eye(4, dtype=dtype),
    )
    # policy on [x, dx, dtheta, sin theta, cos theta], centres drawn from p(x0); PILCO's
    # initial widths (log [1 1 1 0.7 0.7]) and targets 0.1 randn
    policy = RBFPolicy(
        4,
        1,
        config.num_basis,
        max_action=1.0,
        features=PolicyAngles([3], replace=True),
        parametrization=config.policy_parametrization,
    ).to(dtype)
    widths = torch.tensor([1.0, 1.0, 1.0, 0.7, 0.7], dtype=dtype)
    policy.init_from_states(x0, generator=g, weight_std=0.1, lengthscales=widths)
    # the tip's squared distance d^2 = |C ([x, sin, cos] - [0, 0, -1])|^2
    C = torch.tensor([[1.0, l, 0.0], [0.0, 0.0, l]], dtype=dtype)
    cost = SaturatingCost(
        target=torch.tensor([0.0, 0.0, -1.0], dtype=dtype),
        weight=C.mT @ C / config.cost_width**2,
        dims=[0, 4, 5],
        angle_dims=[3],
    )
    augment = AngleAugmentation(4, [3])  # z = [x, dx, dtheta, theta, sin, cos]
    prop = make_propagator(
        config.propagator, config.num_particles, config.seed, config.particle_gradient
    )
    pcfg = PILCOConfig(
        seed=config.seed,
        dt=config.dt,
        initial_rollouts=1,
        initial_rollout_steps=int(round(config.initial_random_seconds / config.dt)),
        optimizer=config.optimizer,
        adam_lr=config.adam_lr,
        cmaes_generations=config.cmaes_generations,
        cmaes_popsize=config.cmaes_popsize,
        cmaes_sigma=config.cmaes_sigma,
        keep=optimizer_keep(prop),
        policy_iterations=config.policy_iterations,
        policy_max_evals=config.policy_max_evals,
        restarts=config.restarts,
        fit=FitConfig(max_iter=config.fit_max_iter),
        progress=config.progress,
    )
    return PILCO(
        env,
        policy,
        cost,
        prop,
        horizon=horizon,
        initial_state=x0,
        config=pcfg,
        augment=augment,
        policy_dims=[0, 1, 2, 3],
        features=augment.without_angles() + [augment.dim],  # [x, dx, dth, sin, cos, u]
    )


def trial_success(
    states: np.ndarray,
    dt: float = 0.1,
    pole_length: float = 0.5,
    distance: float = 0.2,
    seconds: float = 1.0,
) -> bool:
    """Whether a trial swung the pole up and balanced it with the cart near the origin.

    Args:
        states: `(T+1) x 4` states of the trial (true states preferably).
        dt: seconds per step.
        pole_length: ``l``.
        distance: the tip must stay within this distance (m) of the upright target...
        seconds: ...over the trial's final ``seconds``.

    Returns:
        True if every one of those states has its tip within ``distance``.
    """
    from walkers.cartpole import tip_distance

    s = np.asarray(states, dtype=np.float64)
    n = max(1, int(round(seconds / dt)))
    if s.ndim != 2 or s.shape[1] != 4 or s.shape[0] < n:
        return False
    return bool((tip_distance(s[-n:], pole_length) < distance).all())


def cartpole_drawing(state: np.ndarray, pole_length: float = 0.5) -> list[np.ndarray]:
    """Polylines of the cart (a box) and the pole for one state, in metres (y up).

    Args:
        state: `4` state ``[x, dx, dtheta, theta]``.
        pole_length: ``l``.

    Returns:
        ``[cart `5 x 2`, pole `2 x 2`, rail `2 x 2`]``.
    """
    x, th = float(state[0]), float(state[3])
    w, h = 0.2, 0.1
    cart = np.array(
        [[x - w, -h / 2], [x + w, -h / 2], [x + w, h / 2], [x - w, h / 2], [x - w, -h / 2]]
    )
    pole = np.array([[x, 0.0], [x + pole_length * math.sin(th), -pole_length * math.cos(th)]])
    rail = np.array([[-3.0, -h / 2], [3.0, -h / 2]])
    return [cart, pole, rail]


def _log_drawings(rec, learner) -> None:
    """The trajectory of every trial as cart-pole drawings in the recording."""
    from torchpilco.logging.rerun import log_line_strips_2d

    for r in learner.records:
        states = np.asarray(r["true_states"] or r["actual_states"])
        times = learner.dt * np.arange(states.shape[0])
        drawings = [cartpole_drawing(s) for s in states]
        log_line_strips_2d(rec, f"iterations/{r['iteration']:03d}/cartpole", times, drawings)


def run(config: CartPoleConfig) -> ExperimentResult:
    """Learn the cart-pole swing-up with PILCO.

    Writes the checkpoint, ``learning_curve.json`` and ``summary.json`` into
    ``config.out`` and the Rerun recording (predictions, costs and drawings of
    every trial).

    Returns:
        The :class:`~torchpilco.experiments.ExperimentResult` (success per
        :func:`trial_success`).
    """
    from torchpilco.logging.rerun import close_recording, open_recording

    learner = make_learner(config)
    env = learner.env

    def after(lrn, record) -> bool:
        states = record["true_states"] or record["actual_states"]
        record["solved"] = trial_success(
            np.asarray(states),
            config.dt,
            env.pole_length,
            config.success_distance,
            config.success_seconds,
        )
        return config.stop_when_solved and record["solved"]

    path = recording_path(config.out, config.recording)
    rec = open_recording(path) if path is not None else None
    learner.learn(
        config.iterations,
        checkpoint_dir=config.out,
        recording=rec,
        resume=config.resume,
        state_names=STATE_NAMES,
        callback=after,
    )
    if rec is not None:
        _log_drawings(rec, learner)
        close_recording(rec)
    return summarize("cartpole", config, learner)
