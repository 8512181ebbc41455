"""The PILCO learning loop (paper Fig. 2), with checkpoints and learning curves.

One iteration ``k = 1, 2, ...``:

1. fit the GP dynamics model to all data so far (evidence maximisation);
2. optimise the policy parameters ``theta`` on the predicted long-term cost
   ``J(theta) / (T + 1) = 1/(T+1) sum_{t=0..T} E[c(x_t)]`` (Eq. 1, per time step), with
   analytic gradients through the propagator (L-BFGS with a strong-Wolfe line
   search by default, Adam as an option, random restarts as an option);
3. predict the trajectory under the optimised policy (this is the learning curve's
   "predicted" cost: it is computed before the trial);
4. apply the policy to the environment for ``T`` steps (a *trial*), add the
   transitions to the data and record the cost that was actually incurred;
5. write a checkpoint (and the iteration's pictures to the Rerun recording).

Before the first iteration, ``initial_rollouts`` episodes with random actions
(uniform in the action space) make the first data set.

The environment is any Gymnasium environment whose observation is the state
``x`` (`D`) and whose action space is a ``Box`` (`F`); the observations are used as
they come (measurement noise included). With an ``augment`` (e.g. angles by their
sines and cosines) the GP's inputs are ``[z; u]`` with ``z = [x; phi(x)]``
(`P + F`), ``features`` selects which of them each target's GP sees, and the
policy sees ``z[policy_dims]``. The GP's targets are ``x_{t+1} - x_t``, or
``x_{t+1}`` itself for the state entries listed in ``absolute_targets``.

Data and time. A transition is ``dt`` seconds of interaction (``dt`` from the
config, else ``env.unwrapped.dt``); the learning curve's x-axis is the seconds
of data the model of that iteration was trained on (the paper's Fig. 5).

Checkpoints hold everything needed to continue: the data, the model's
hyper-parameters, the policy, the optimiser's state, the loop's and the global
numpy/torch random-number states, and the learning curve. A run resumed from a
checkpoint (:meth:`PILCO.resume`, ``learn(..., resume=True)``) produces exactly
the iterations the uninterrupted run would have produced, and re-writes the Rerun
recording of the earlier iterations.

Failures. If an L-BFGS line search tries a point at which the objective breaks
down (a non-finite cost or gradient, a failed Cholesky factorisation, a moment
computation that overflows), that point is rejected: the line search sees a
cost above every good one and steps back (``max_rejected_in_a_row``; the record's
``rejected`` counts them). A failure at the start of a run, with Adam, too many
rejections in a row, or a step of the optimiser itself to non-finite parameters
(torch's line search between two points of zero slope, on a plateau) stop the
optimiser instead; a fresh one continues from the best point so far with half the
step (``crash_retries`` times, while evaluations are left).
The best policy evaluated is kept (the policy the optimisation started from if
no evaluation succeeded), a warning is logged (logger ``torchpilco.pilco``) and
the iteration's record says ``crashed = True``, with the reasons in ``message``.
Errors that are not numerical (a shape mismatch, say) are raised.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from torchpilco._io import write_json
from torchpilco.costs.base import Cost
from torchpilco.distributions import Gaussian, Particles, mixture_moments
from torchpilco.models.events import EventGPDynamicsModel
from torchpilco.models.gp_dynamics import (
    FitConfig,
    GPDynamicsModel,
    absolute_target_indices,
    check_mean,
)
from torchpilco.propagation.base import Augmentation, Propagator
from torchpilco.propagation.moment_matching import MomentMatching
from torchpilco.propagation.particles import ParticleSampling

__all__ = [
    "PILCO",
    "PILCOConfig",
    "Episode",
    "OptimizationCrash",
    "CHECKPOINT_FILE",
    "checkpoint_name",
    "trial_score",
]

logger = logging.getLogger(__name__)

#: the checkpoint's file name inside the checkpoint directory
CHECKPOINT_FILE = "checkpoint.pt"


def checkpoint_name(iteration: int) -> str:
    """The file name of iteration ``iteration``'s kept checkpoint (``keep_checkpoints``)."""
    return f"checkpoint_{int(iteration)}.pt"


_FORMAT_VERSION = 1


class OptimizationCrash(RuntimeError):
    """A policy optimisation met a non-finite objective or gradient."""


def check_start_states_from(value: str) -> None:
    """Raise a ``ValueError`` unless ``value`` is a ``start_states_from`` choice
    (``"best_trial"`` or ``"longest_trial"``; :class:`PILCOConfig`)."""
    if value not in ("best_trial", "longest_trial"):
        raise ValueError(
            f"start_states_from must be 'best_trial' or 'longest_trial', got {value!r}"
        )


def check_restart_from(value: str) -> None:
    """Raise a ``ValueError`` unless ``value`` is a ``restart_from`` choice
    (``"perturbed"`` or ``"random"``; :class:`PILCOConfig`)."""
    if value not in ("perturbed", "random"):
        raise ValueError(f"restart_from must be 'perturbed' or 'random', got {value!r}")


@dataclass
class PILCOConfig:
    """Settings of the learning loop.

    Attributes:
        seed: seed of the loop's random numbers (random actions, episode seeds, restarts).
        dt: seconds per environment step; ``None`` reads ``env.unwrapped.dt`` (1.0 if absent).
        initial_rollouts: number of random-action episodes before the first iteration.
        initial_rollout_steps: their length in steps (default: the horizon).
        random_action_scale: ``s`` in ``(0, 1]``: the random actions are uniform on the
            action space shrunk about its centre by ``s`` (1: the whole space).
        random_action_hold: each random action is held for this many steps
            (piecewise-constant random actions; 1: a new draw every step): a held
            action pushes harder than white noise of the same bound.
        optimizer: ``"lbfgs"`` (strong-Wolfe line search), ``"adam"``, or
            ``"cmaes"``: separable CMA-ES (the optional ``cma`` package), no
            gradients, on the particle objective (:meth:`PILCO.population_objective`;
            needs :class:`~torchpilco.ParticleSampling`). A policy search by sampling,
            as Black-DROPS (Chatzilygeroudis et al., 2017): where the objective is too
            chaotic for its gradient (a hybrid system's long rollouts), a population
            still ranks policies.
        policy_iterations: L-BFGS iterations or Adam steps per optimisation.
        policy_max_evals: most objective evaluations of one L-BFGS run (default
            ``1.25 * policy_iterations``, torch's default).
        lbfgs_lr: L-BFGS initial step length.
        lbfgs_history: L-BFGS memory.
        adam_lr: Adam's learning rate.
        cmaes_generations: CMA-ES generations of one optimisation run.
        cmaes_popsize: CMA-ES members per generation.
        cmaes_sigma: CMA-ES's initial step size, in the parameters' own units (a
            standard-normal initialisation: 1).
        keep: the parameters an optimisation run ends with: ``"best"``, those of the
            lowest objective evaluated (for a deterministic objective), or
            ``"last"``, where the optimiser stopped (for a noisy one, e.g. particles
            with fresh random numbers at every evaluation, where the lowest value
            seen is mostly luck). A run that crashed keeps the best in either case.
        exploration: ``b`` of the objective ``sum_t (E[c(x_t)] + b std[c(x_t)]) / (T+1)``
            (MATLAB PILCO's ``cost.expl``): 0, the expected cost alone; ``b < 0`` a bonus
            for uncertainty about the cost (exploration: a state the model knows little
            about is tried rather than avoided), ``b > 0`` a penalty (risk aversion).
            The learning curve's predicted cost stays ``E[c]``. Needs the pathwise
            gradient with particles (the score-function estimators are for the mean).
        initial_horizon: steps of the first iterations' horizon (predictions and
            trials), for a horizon that grows (default: the learner's ``horizon``
            from the start).
        horizon_increment: steps added to the horizon after every trial that lasts the
            whole current horizon (no fall, no other termination), up to the
            learner's ``horizon`` (0: a fixed horizon). A curriculum: a policy that
            already survives ``T`` steps is asked to go on for longer.
        trial_extra_steps: steps every trial runs beyond the horizon (0: a trial is
            the horizon, PILCO). The data then show the model what follows the
            horizon's end, where a policy optimised over ``T`` steps is free to fail
            (a gait that falls just after it), before a longer horizon asks the search
            about it. The record's prediction covers the trial (``T +
            trial_extra_steps`` steps), so predicted and incurred cost are over the same
            steps; the objective stays over ``T``. The horizon grows
            (``horizon_increment``) when every trial lasts at least ``T`` steps, and
            trials are scored (:func:`trial_score`) over their own length.
        warm_start: the policy each optimisation starts from. ``"last"``: the policy
            of the last trial (PILCO). ``"best_trial"``: the policy whose trial so far
            incurred the lowest cost per step (:func:`trial_score`: a trial that ended
            early, a fall, pays ``termination_cost`` for every step left of its
            horizon). A search that found a good policy and then lost it starts from
            it again, with the failed trials' data in the model. Trials of a horizon
            that grows are compared per step. The record's ``warm_start_iteration``
            names the iteration it started from (None: a fresh draw,
            ``fresh_policy_after``), ``trial_score`` the trial's score.
        termination_cost: the cost per step after a trial ended early, for ranking
            trials (``warm_start="best_trial"``); None: its final state's cost, as if
            that state were absorbing. A task whose termination is a failure sets the
            cost's maximum (1 for a saturating cost).
        start_states: states of the best trial so far (:func:`trial_score`; or the
            longest, ``start_states_from``) that join
            ``p(x_0)`` in the policy search's objective: the objective's start is the
            equal-weight mixture of ``p(x_0)`` and Gaussians at ``start_states`` states
            of that trial, evenly spaced in time, each with covariance
            ``start_state_var * I`` (0: ``p(x_0)`` alone, PILCO). A policy that must go
            on from the states of its best trial, not only from the start, is asked
            for what a periodic task (a gait) needs beyond the horizon. The predicted
            cost recorded before each trial stays that of ``p(x_0)``. Gaussian
            propagators propagate the mixture component by component; for
            :class:`~torchpilco.ParticleSampling` the start is the propagator's
            ``N`` particles drawn from it, particle ``i`` from component ``i mod
            (1 + start_states)`` (so an equal share each when ``1 + start_states``
            divides ``N``), the same draws for every evaluation of one search (seeded
            by the loop's seed and the iteration).
        start_state_var: see ``start_states``.
        start_states_from: the trial whose states ``start_states`` takes:
            ``"best_trial"`` (the lowest :func:`trial_score` so far) or
            ``"longest_trial"`` (the one that lasted the most steps, the latest of
            those). Per-step scores favour a short early trial over a longer one whose
            later, harder steps cost more (a gait that slows down), so with a horizon
            that grows the best trial's states stay early ones; the longest trial's
            are where the policy is failing now.
        objective_models: ``M``, the GPs the policy search's objective averages over:
            the one fitted to all data and the fits of the ``M - 1`` iterations before
            (each with its own data and hyper-parameters; 1: the current GP alone,
            PILCO). A policy change that only the newest fit rates well, an error of
            that fit where the last trial's data changed it, must also look good to
            the models before it (a small ensemble against model exploitation). Each
            evaluation costs ``M`` rollouts. The predicted cost recorded before each
            trial stays the current GP's.
        trials_per_iteration: how many times each iteration applies the learned
            policy, each trial from its own reset (the loop's seeds); every trial's data
            joins the model (1: PILCO). Where the start varies, the model then sees
            where the policy goes from several starts, not one. The record's
            ``incurred_cost`` and ``trial_score`` are the means over the iteration's
            trials (``incurred_costs_by_trial``, ``trial_scores``, ``episode_seeds``
            list them; ``actual_states`` and ``episode_seed`` are the first trial's), a
            ``best_trial`` is an iteration's policy ranked by that mean (its
            ``episode``, for ``start_states``, the iteration's lowest-scoring trial),
            and the horizon grows (``horizon_increment``) when every trial lasts it.
        restarts: extra optimisations per iteration (the best objective is kept), each
            from the starting point ``restart_from`` gives.
        restart_noise: standard deviation of the (absolute) Gaussian perturbation of
            every policy parameter for a ``"perturbed"`` restart.
        restart_from: ``"perturbed"`` (the optimised policy with every parameter
            perturbed by ``restart_noise``: a local search) or ``"random"`` (the
            policy's own random initialisation, ``policy.init_random(generator)``,
            the paper's standard normal for the RBF networks: a global search whose
            best run is kept by its objective). A ``restart_init`` given to
            :class:`PILCO` replaces either.
        fresh_policy_after: ``K``: before an iteration's search, draw the policy afresh
            from its own random initialisation (``restart_init`` if given, else
            ``policy.init_random(generator)``: the paper's standard normal for the RBF
            networks) when the last ``K`` trials since its last draw all ended before
            the horizon (falls, for a walker), and search from there; all data are
            kept. A search stuck at a failing policy, whose warm start keeps it there,
            gets a new start (0: never, PILCO). The record's ``fresh_policy`` says
            when, ``trial_lasted`` whether the iteration's trials lasted the horizon.
        fresh_policy_data: what the GP learns from after a fresh draw
            (``fresh_policy_after``). ``"keep"``: all data. ``"new"``: a new start of
            the whole learner: ``initial_rollouts`` new random-action rollouts, and the
            GP (hyper-parameters from scratch) sees only the episodes from them on; the
            horizon returns to ``initial_horizon`` and the best trial is forgotten.
            The earlier episodes stay in :attr:`PILCO.episodes` and in
            :attr:`PILCO.data_seconds`, which counts all interaction. ``"random"``: the
            GP (hyper-parameters from scratch) sees the random-action episodes so far
            and the trials from the draw on, not the trials of earlier draws; the
            horizon and best trial are reset as for ``"new"``, and no new random
            rollouts are made: each draw searches on the first iteration's model, at
            the cost of its own trials only.
        crash_retries: after a numerical failure of the optimisation, continue this
            many times from the best point so far with a fresh optimiser (half the
            step each time) while evaluations are left.
        stall_restarts: when the policy gradient vanishes at the start of an
            optimisation (L-BFGS stops after one evaluation: a policy whose bases lie
            far from every state it is applied in outputs ~0 there and has no
            gradient), re-initialise the policy up to this many times
            (``restart_init``; else centres drawn from ``p(x_0)`` for a policy with
            ``init_from_states``; else every parameter perturbed by ``restart_noise``)
            and optimise again; the record's ``stalled`` counts them.
        max_rejected_in_a_row: an L-BFGS trial point at which the objective breaks
            down numerically (a step to absurd parameters: NaN, a failed
            factorisation) is rejected, the line search sees a cost above every good
            one and steps back; after this many rejections in a row the run counts
            as crashed (see ``crash_retries``). The record's ``rejected`` counts them.
        fit: GP fitting settings (:class:`~torchpilco.models.FitConfig`).
        refit_from_scratch: re-initialise the GP hyper-parameters before each fit
            (PILCO's default is to start from the previous ones).
        gp_mean: the GP's prior mean, ``"zero"`` (PILCO's) or ``"linear"`` (see
            :class:`~torchpilco.GPDynamicsModel`'s ``mean``).
        progress: show tqdm progress bars for fitting and optimisation.
        keep_checkpoints: also keep every iteration's checkpoint, as
            ``checkpoint_<iteration>.pt`` beside ``checkpoint.pt`` (the latest), so
            that a later run can branch from any of them (:meth:`PILCO.branch`).
        info_state_key: if the env's ``info`` holds the true state under this key, it
            is stored with the episode (for evaluation; learning uses observations).
        event_key: the env's ``info`` key of a per-step event count (a contact sensor:
            the compass gait's ``"impacts"``, the heel strikes in the control period).
            Each episode then stores ``events`` (1 where the count is positive). With
            the learner's ``event_guard`` the GP is an
            :class:`~torchpilco.models.events.EventGPDynamicsModel` over ``[z; e; u]``,
            whose event the guard decides in the rollouts (particles or linearisation;
            not moment matching); without it the events are only recorded (so that a
            later run can :meth:`PILCO.branch` from this one with the event input).
    """

    seed: int = 0
    dt: float | None = None
    initial_rollouts: int = 1
    initial_rollout_steps: int | None = None
    random_action_scale: float = 1.0
    random_action_hold: int = 1
    optimizer: str = "lbfgs"
    policy_iterations: int = 100
    policy_max_evals: int | None = None
    lbfgs_lr: float = 1.0
    lbfgs_history: int = 100
    adam_lr: float = 0.01
    cmaes_generations: int = 100
    cmaes_popsize: int = 16
    cmaes_sigma: float = 0.3
    keep: str = "best"
    exploration: float = 0.0
    initial_horizon: int | None = None
    horizon_increment: int = 0
    trial_extra_steps: int = 0
    warm_start: str = "last"
    termination_cost: float | None = None
    start_states: int = 0
    start_state_var: float = 1e-3
    start_states_from: str = "best_trial"
    objective_models: int = 1
    trials_per_iteration: int = 1
    restarts: int = 0
    restart_noise: float = 0.1
    restart_from: str = "perturbed"
    fresh_policy_after: int = 0
    fresh_policy_data: str = "keep"
    crash_retries: int = 2
    stall_restarts: int = 3
    max_rejected_in_a_row: int = 10
    fit: FitConfig = field(default_factory=FitConfig)
    refit_from_scratch: bool = False
    gp_mean: str = "zero"
    progress: bool = True
    keep_checkpoints: bool = False
    info_state_key: str | None = "state"
    event_key: str | None = None

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first bad field."""
        if self.optimizer not in ("lbfgs", "adam", "cmaes"):
            raise ValueError(
                f"optimizer must be 'lbfgs', 'adam' or 'cmaes', got {self.optimizer!r}"
            )
        if self.cmaes_generations < 1:
            raise ValueError(f"cmaes_generations must be positive, got {self.cmaes_generations}")
        if self.cmaes_popsize < 2:
            raise ValueError(f"cmaes_popsize must be at least 2, got {self.cmaes_popsize}")
        if not (self.cmaes_sigma > 0 and math.isfinite(self.cmaes_sigma)):
            raise ValueError(f"cmaes_sigma must be positive, got {self.cmaes_sigma}")
        if self.keep not in ("best", "last"):
            raise ValueError(f"keep must be 'best' or 'last', got {self.keep!r}")
        if self.warm_start not in ("last", "best_trial"):
            raise ValueError(f"warm_start must be 'last' or 'best_trial', got {self.warm_start!r}")
        if self.dt is not None and not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.initial_rollouts < 1:
            raise ValueError(f"initial_rollouts must be at least 1, got {self.initial_rollouts}")
        if self.initial_rollout_steps is not None and self.initial_rollout_steps < 1:
            raise ValueError(
                f"initial_rollout_steps must be positive, got {self.initial_rollout_steps}"
            )
        if self.termination_cost is not None and not math.isfinite(self.termination_cost):
            raise ValueError(f"termination_cost must be finite, got {self.termination_cost}")
        if not math.isfinite(self.exploration):
            raise ValueError(f"exploration must be finite, got {self.exploration}")
        if self.initial_horizon is not None and self.initial_horizon < 1:
            raise ValueError(f"initial_horizon must be positive, got {self.initial_horizon}")
        if self.horizon_increment < 0:
            raise ValueError(
                f"horizon_increment must be non-negative, got {self.horizon_increment}"
            )
        if self.trial_extra_steps < 0:
            raise ValueError(
                f"trial_extra_steps must be non-negative, got {self.trial_extra_steps}"
            )
        if self.policy_iterations < 1:
            raise ValueError(f"policy_iterations must be positive, got {self.policy_iterations}")
        if self.policy_max_evals is not None and self.policy_max_evals < 1:
            raise ValueError(f"policy_max_evals must be positive, got {self.policy_max_evals}")
        if self.restarts < 0:
            raise ValueError(f"restarts must be non-negative, got {self.restarts}")
        if self.start_states < 0:
            raise ValueError(f"start_states must be non-negative, got {self.start_states}")
        check_start_states_from(self.start_states_from)
        if not (self.start_state_var > 0 and math.isfinite(self.start_state_var)):
            raise ValueError(f"start_state_var must be positive, got {self.start_state_var}")
        if self.objective_models < 1:
            raise ValueError(f"objective_models must be at least 1, got {self.objective_models}")
        if self.trials_per_iteration < 1:
            raise ValueError(
                f"trials_per_iteration must be at least 1, got {self.trials_per_iteration}"
            )
        if self.fresh_policy_after < 0:
            raise ValueError(
                f"fresh_policy_after must be non-negative, got {self.fresh_policy_after}"
            )
        s = self.random_action_scale
        if not (isinstance(s, (int, float)) and math.isfinite(s) and 0 < s <= 1):
            raise ValueError(f"random_action_scale must be in (0, 1], got {s!r}")
        h = self.random_action_hold
        if not (isinstance(h, int) and not isinstance(h, bool) and h >= 1):
            raise ValueError(f"random_action_hold must be an integer >= 1, got {h!r}")
        if self.fresh_policy_data not in ("keep", "new", "random"):
            raise ValueError(
                "fresh_policy_data must be 'keep', 'new' or 'random', got "
                f"{self.fresh_policy_data!r}"
            )
        check_mean(self.gp_mean, "gp_mean")
        if self.crash_retries < 0:
            raise ValueError(f"crash_retries must be non-negative, got {self.crash_retries}")
        if self.stall_restarts < 0:
            raise ValueError(f"stall_restarts must be non-negative, got {self.stall_restarts}")
        if self.max_rejected_in_a_row < 0:
            raise ValueError(
                f"max_rejected_in_a_row must be non-negative, got {self.max_rejected_in_a_row}"
            )
        for name in ("lbfgs_lr", "adam_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.restart_noise < 0:
            raise ValueError(f"restart_noise must be non-negative, got {self.restart_noise}")
        check_restart_from(self.restart_from)
        if not isinstance(self.fit, FitConfig):
            raise TypeError(f"fit must be a FitConfig, got {type(self.fit).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON-able data."""
        return dataclasses.asdict(self)


@dataclass
class Episode:
    """One interaction with the environment.

    Attributes:
        states: `(T+1) x D` observed states ``x_0 .. x_T``.
        actions: `T x F` applied (clipped) actions ``u_0 .. u_{T-1}``.
        costs: `T+1` costs ``c(x_t)`` of the observed states.
        random: whether the actions were random (an initial rollout).
        seed: the seed the environment was reset with.
        true_states: `(T+1) x D` true states if the env reports them, else None.
        events: `T` indicators of an event in each control period
            (``PILCOConfig.event_key``), else None.
    """

    states: Tensor
    actions: Tensor
    costs: Tensor
    random: bool
    seed: int
    true_states: Tensor | None = None
    events: Tensor | None = None

    @property
    def num_steps(self) -> int:
        return self.actions.shape[0]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def trial_score(episode: Episode, horizon: int, termination_cost: float | None = None) -> float:
    """A trial's cost per step over its horizon, an early end costed as staying there.

    ``(sum_t c(x_t) + (T - T_ep) c_end) / (T + 1)``: a trial that ended after
    ``T_ep < T`` steps (a fall, or another termination) pays ``c_end`` for every step
    left, by default its final state's cost ``c(x_T_ep)``, as if that state were
    absorbing. What ``warm_start="best_trial"`` ranks trials by.

    Args:
        episode: the trial (``costs`` `T_ep + 1`).
        horizon: ``T``, the steps it was run for.
        termination_cost: ``c_end``; None: the final state's cost.

    Returns:
        The score (lower is better).
    """
    c = episode.costs
    missing = max(0, horizon - episode.num_steps)
    end = float(c[-1]) if termination_cost is None else float(termination_cost)
    return float((c.sum() + missing * end) / (c.numel() + missing))


def _policy_params(policy: nn.Module) -> list[Tensor]:
    return [p for p in policy.parameters() if p.requires_grad]


def _snapshot(params: Sequence[Tensor]) -> list[Tensor]:
    return [p.detach().clone() for p in params]


def _restore(params: Sequence[Tensor], values: Sequence[Tensor]) -> None:
    with torch.no_grad():
        for p, v in zip(params, values, strict=True):
            p.copy_(v)


_FAILURE_WORDS = ("cholesky", "positive", "singular", "nan", "inf", "finite", "linalg", "converge")


def _is_numerical_failure(err: BaseException) -> bool:
    """Whether an exception is a numerical breakdown (kept policy) rather than a bug (raised)."""
    if isinstance(err, (OptimizationCrash, torch.linalg.LinAlgError, ValueError)):
        return True  # ValueErrors of the chain are checks of its numbers (NaN, PSD, ...)
    msg = str(err).lower()
    return any(w in msg for w in _FAILURE_WORDS)


def _as_dtype(x: Gaussian, dtype: torch.dtype) -> Gaussian:
    """``x`` in ``dtype``, still :class:`~torchpilco.Particles` if it was."""
    return Particles(x.samples.to(dtype)) if isinstance(x, Particles) else x.to(dtype)


def _to_list(x: Tensor | None) -> list | None:
    return None if x is None else x.detach().cpu().tolist()


class PILCO:
    """Model-based policy search (PILCO) on a Gymnasium environment.

    Args:
        env: a Gymnasium environment; observation `D` (the state), ``Box`` action `F`.
        policy: the policy (a :class:`~torchpilco.policies.Policy`), moved to float64;
            its input is ``z[policy_dims]``.
        cost: the immediate cost of a state `D` (:class:`~torchpilco.costs.Cost`).
        propagator: a :class:`~torchpilco.Propagator` (moment matching, particles,
            linearisation).
        horizon: ``T``, steps per trial and of the predictions (with
            ``config.initial_horizon``, the most it grows to; :attr:`horizon` is the
            current one).
        initial_state: ``p(x_0)``, a Gaussian over the state (mean `D`), or a batch of
            ``K`` Gaussians (mean `K x D`) standing for their equal-weight mixture:
            each component is propagated (vectorised, for the Gaussian propagators)
            and the expected costs are averaged, the exact expected cost of the
            mixture rollout. For the particle propagator it may be
            :class:`~torchpilco.Particles` (its samples start every rollout).
        config: a :class:`PILCOConfig`.
        augment: optional state augmentation ``z = [x; phi(x)]`` (protocol
            :class:`~torchpilco.propagation.Augmentation`).
        policy_dims: the entries of ``z`` the policy sees (default: all of ``z``).
        features: the GP inputs each target sees, indices into ``[z; u]``: one list for
            all targets, a list of ``D`` lists, or a `D x (P+F)` boolean mask (default: all).
        absolute_targets: state entries whose GP target is the next value
            ``x_{t+1,a}`` rather than the change (see
            :class:`~torchpilco.GPDynamicsModel`); with ``features`` that hide them
            from every GP, they are outputs of the last control period (e.g. an
            average speed) that the cost can read.
        restart_init: optional ``f(policy, generator)`` that re-initialises the policy
            for a restart (default: perturb every parameter, ``restart_noise``).
        search_initial_state: the start of the policy search's objective, when it
            differs from ``p(x_0)`` (same forms as ``initial_state``; default:
            ``initial_state``). A wider start asks the policy to work from states
            around those the trials start from. The prediction recorded before each
            trial (the learning curve's predicted cost, the recording's bands) stays
            that of ``initial_state``, the distribution the trial starts from.
        event_guard: the GP also sees the events of ``config.event_key`` (needed): the
            guard ``g`` of the :class:`~torchpilco.models.events.EventGPDynamicsModel`
            (states `m x D` to `m` values; an event where it goes from positive to
            non-positive). ``features`` then index ``[z; e; u]`` (`P + 1 + F` inputs).

    Example:
        >>> learner = PILCO(env, policy, cost, tp.MomentMatching(), horizon=40,
        ...                 initial_state=x0)  # doctest: +SKIP
        >>> learner.learn(iterations=5, checkpoint_dir="runs/cp", recording="runs/cp.rrd")  # doctest: +SKIP
    """

    def __init__(
        self,
        env: Any,
        policy: nn.Module,
        cost: Cost,
        propagator: Propagator,
        horizon: int,
        initial_state: Gaussian,
        config: PILCOConfig | None = None,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
        features: Sequence[int] | Sequence[Sequence[int]] | Tensor | None = None,
        restart_init: Callable[[nn.Module, torch.Generator], None] | None = None,
        absolute_targets: Sequence[int] = (),
        search_initial_state: Gaussian | None = None,
        event_guard: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        self.config = config or PILCOConfig()
        self.config.validate()
        if event_guard is not None and self.config.event_key is None:
            raise ValueError(
                "event_guard needs config.event_key: the event input is recorded from "
                "the env's info (and decided by the guard in the rollouts)"
            )
        if event_guard is not None and not callable(event_guard):
            raise TypeError("event_guard must be a callable on states `m x D`")
        self.event_guard = event_guard
        # 1. the environment's spaces
        from gymnasium import spaces

        if not isinstance(getattr(env, "action_space", None), spaces.Box):
            raise TypeError("the environment's action space must be a gymnasium.spaces.Box")
        obs_space = getattr(env, "observation_space", None)
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise TypeError("the environment's observation space must be a 1-D Box (the state)")
        if len(env.action_space.shape) != 1:
            raise TypeError("the environment's action space must be a 1-D Box")
        self.env = env
        self.state_dim = obs_space.shape[0]
        self.action_dim = env.action_space.shape[0]
        # 2. the parts of the learner
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not isinstance(propagator, Propagator):
            raise TypeError(f"propagator must be a Propagator, got {type(propagator).__name__}")
        if not isinstance(cost, Cost):
            raise TypeError(f"cost must be a torchpilco Cost, got {type(cost).__name__}")
        if not isinstance(policy, nn.Module) or not _policy_params(policy):
            raise TypeError("policy must be an nn.Module with trainable parameters")
        for name, start in (
            ("initial_state", initial_state),
            ("search_initial_state", search_initial_state),
        ):
            if start is None and name == "search_initial_state":
                continue
            if not isinstance(start, Gaussian) or start.mean.dim() not in (1, 2):
                raise TypeError(
                    f"{name} must be a torchpilco.Gaussian with mean `D`, or a mixture "
                    "of K Gaussians with mean `K x D`"
                )
            if start.mean.dim() == 2 and (
                isinstance(start, Particles) or isinstance(propagator, ParticleSampling)
            ):
                raise ValueError(
                    f"a mixture {name} (mean `K x D`) needs a Gaussian propagator; for "
                    "particles pass Particles drawn from the mixture instead"
                )
            if start.dim != self.state_dim:
                raise ValueError(
                    f"{name} is {start.dim}-dimensional but observations are "
                    f"{self.state_dim}-dimensional"
                )
        if event_guard is not None and isinstance(propagator, MomentMatching):
            raise ValueError(
                "an event input (event_guard) needs particles or the linearisation: "
                "the event is a step function of the state, which moment matching "
                "cannot propagate"
            )
        if self.config.optimizer == "cmaes" and not isinstance(propagator, ParticleSampling):
            raise ValueError(
                "optimizer='cmaes' needs ParticleSampling: it evaluates a population of "
                f"policies on particles; got {type(propagator).__name__}"
            )
        if augment is not None and not isinstance(augment, Augmentation):
            raise TypeError("augment must implement __call__(Gaussian) and points(Tensor)")
        if (
            self.config.exploration
            and self.config.optimizer != "cmaes"  # it takes no gradient
            and isinstance(propagator, ParticleSampling)
            and propagator.gradient != "reparameterization"
        ):
            raise ValueError(
                "exploration != 0 needs the pathwise (reparameterization) gradient with "
                f"particles; this propagator's is {propagator.gradient!r}"
            )
        self.dtype = torch.float64
        self.policy = policy.to(self.dtype)
        self.cost = cost.to(self.dtype)
        self.propagator = propagator
        self.max_horizon = horizon
        self.horizon = self._first_horizon()
        self.initial_state = _as_dtype(initial_state, self.dtype)
        # the objective's start (search_state); p(x_0) itself unless given
        self.search_initial_state = (
            self.initial_state
            if search_initial_state is None
            else _as_dtype(search_initial_state, self.dtype)
        )
        self.augment = augment
        self.aug_dim = self._aug_dim()
        self.policy_dims = None if policy_dims is None else [int(i) for i in policy_dims]
        if self.policy_dims is not None and any(
            i < 0 or i >= self.aug_dim for i in self.policy_dims
        ):
            raise ValueError(f"policy_dims {self.policy_dims} out of range [0, {self.aug_dim})")
        self.features = self._features(features)
        self.absolute_targets = absolute_target_indices(absolute_targets, self.state_dim)
        self.restart_init = restart_init
        if (
            (self.config.restart_from == "random" or self.config.fresh_policy_after)
            and restart_init is None
            and not callable(getattr(policy, "init_random", None))
        ):
            raise ValueError(
                "restart_from='random' and fresh_policy_after need a policy with "
                f"init_random(generator) or a restart_init; {type(policy).__name__} has neither"
            )
        self.dt = float(
            self.config.dt if self.config.dt is not None else getattr(env.unwrapped, "dt", 1.0)
        )
        # 3. the state of the loop
        self.rng = np.random.default_rng(self.config.seed)
        self.episodes: list[Episode] = []
        # the GP's data are episodes[data_start:] (a new start, fresh_policy_data="new"),
        # less the trials before trials_start (fresh_policy_data="random")
        self.data_start = 0
        self.trials_start = 0
        self.records: list[dict[str, Any]] = []
        self.model: GPDynamicsModel | None = None
        # the fits of earlier iterations, newest first (config.objective_models)
        self.past_models: list[GPDynamicsModel] = []
        self.optimizer: torch.optim.Optimizer | None = None
        self.iteration = 0
        # the policy of the lowest-scoring trial (warm_start="best_trial")
        self.best_trial: dict[str, Any] | None = None

    # -- construction helpers ----------------------------------------------------------
    @property
    def has_events(self) -> bool:
        """Whether the GP sees an event input (an ``event_guard`` was given)."""
        return self.event_guard is not None

    @property
    def gp_input_dim(self) -> int:
        """The GP's inputs: ``[z; u]`` (`P + F`), ``[z; e; u]`` (`P + 1 + F`) with events."""
        return self.aug_dim + int(self.has_events) + self.action_dim

    def _aug_dim(self) -> int:
        if self.augment is None:
            return self.state_dim
        probe = torch.zeros(1, self.state_dim, dtype=self.dtype)
        z = self.augment.points(probe)
        if z.shape[:-1] != (1,) or z.shape[-1] < self.state_dim:
            raise ValueError(f"augment.points maps `1 x {self.state_dim}` to {tuple(z.shape)}")
        return z.shape[-1]

    def _features(self, features):
        if features is None or isinstance(features, Tensor):
            return features
        features = list(features)
        if features and all(isinstance(i, (int, np.integer)) for i in features):
            features = [list(map(int, features))] * self.state_dim
        n_in = self.gp_input_dim
        for f in features:
            if any(int(i) < 0 or int(i) >= n_in for i in f):
                raise ValueError(f"features {list(f)} out of range for the GP's {n_in} inputs")
        return [list(map(int, f)) for f in features]

    # -- data ---------------------------------------------------------------------------
    @property
    def num_transitions(self) -> int:
        return sum(e.num_steps for e in self.episodes)

    @property
    def data_seconds(self) -> float:
        """Seconds of interaction so far (transitions times ``dt``)."""
        return self.num_transitions * self.dt

    def gp_episode_indices(self) -> list[int]:
        """The indices in :attr:`episodes` of those the GP learns from: from
        :attr:`data_start` on, less the policy trials before :attr:`trials_start`
        (``config.fresh_policy_data``)."""
        return [
            i
            for i, e in enumerate(self.episodes)
            if i >= self.data_start and (e.random or i >= self.trials_start)
        ]

    def gp_episodes(self) -> list[Episode]:
        """The episodes the GP learns from (:meth:`gp_episode_indices`)."""
        return [self.episodes[i] for i in self.gp_episode_indices()]

    def dataset(self) -> tuple[Tensor, Tensor]:
        """The GP's training data from :meth:`gp_episodes`.

        Returns:
            ``(inputs, targets)``: `n x (P+F)` rows ``[z(x_t); u_t]`` (`n x (P+1+F)`
            rows ``[z(x_t); e_t; u_t]`` with events) and `n x D`
            differences ``x_{t+1} - x_t`` (``x_{t+1}`` in the ``absolute_targets``).
        """
        episodes = self.gp_episodes()
        if not episodes:
            raise RuntimeError("no data yet: run the initial rollouts first")
        xs = torch.cat([e.states[:-1] for e in episodes])
        xn = torch.cat([e.states[1:] for e in episodes])
        us = torch.cat([e.actions for e in episodes])
        z = xs if self.augment is None else self.augment.points(xs)
        Y = xn - xs
        if self.absolute_targets:
            idx = list(self.absolute_targets)
            Y[:, idx] = xn[:, idx]
        if self.has_events:
            events = [e.events for e in episodes if e.events is not None]
            if len(events) != len(episodes):
                raise ValueError(
                    "an episode holds no events (recorded without config.event_key): the "
                    "event input cannot be built from it"
                )
            es = torch.cat(events).to(z.dtype).unsqueeze(-1)
            return torch.cat([z, es, us], -1), Y
        return torch.cat([z, us], -1), Y

    def _policy_action(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            xt = torch.as_tensor(x, dtype=self.dtype).unsqueeze(0)
            z = xt if self.augment is None else self.augment.points(xt)
            if self.policy_dims is not None:
                z = z[..., self.policy_dims]
            return self.policy(z).squeeze(0).cpu().numpy()

    def rollout(self, steps: int, random: bool = False, seed: int | None = None) -> Episode:
        """Run the policy (or random actions) on the environment for ``steps`` steps.

        Args:
            steps: the most steps (fewer if the episode terminates or is truncated).
            random: uniform random actions in the action space (shrunk about its centre
                by ``config.random_action_scale``, each held for
                ``config.random_action_hold`` steps) instead of the policy.
            seed: the reset seed (drawn from the loop's generator if omitted).

        Returns:
            The :class:`Episode` (not added to the data; :meth:`learn` does that).
        """
        space = self.env.action_space
        low = np.asarray(space.low, dtype=np.float64)
        high = np.asarray(space.high, dtype=np.float64)
        s = self.config.random_action_scale
        if s != 1:  # (s = 1 keeps the bounds to the last bit)
            mid, half = (low + high) / 2, (high - low) / 2 * s
            low, high = mid - half, mid + half
        if seed is None:
            seed = int(self.rng.integers(2**31 - 1))
        obs, info = self.env.reset(seed=seed)
        states, actions, true_states = [np.asarray(obs, np.float64)], [], []
        key = self.config.info_state_key
        has_true = key is not None and isinstance(info, dict) and key in info
        if has_true:
            true_states.append(np.asarray(info[key], np.float64))
        event_key, events = self.config.event_key, []
        hold = self.config.random_action_hold
        for k in range(steps):
            if not random:
                a = self._policy_action(states[-1])
            elif k % hold == 0:  # a new draw every `hold` steps, held in between
                a = self.rng.uniform(low, high)
            a = np.clip(np.asarray(a, np.float64).reshape(self.action_dim), low, high)
            obs, _, terminated, truncated, info = self.env.step(a.astype(space.dtype))
            actions.append(a)
            states.append(np.asarray(obs, np.float64))
            if has_true:
                true_states.append(np.asarray(info.get(key, np.full(self.state_dim, np.nan))))
            if event_key is not None:
                if not isinstance(info, dict) or event_key not in info:
                    raise KeyError(
                        f"config.event_key is {event_key!r} but the env's info has no such "
                        "entry (the per-step event count)"
                    )
                events.append(float(info[event_key] > 0))
            if terminated or truncated:
                break
        st = torch.as_tensor(np.stack(states), dtype=self.dtype)
        with torch.no_grad():
            costs = self.cost(st).to(self.dtype)
        return Episode(
            states=st,
            actions=torch.as_tensor(np.stack(actions), dtype=self.dtype).reshape(
                -1, self.action_dim
            ),
            costs=costs,
            random=random,
            seed=seed,
            true_states=torch.as_tensor(np.stack(true_states), dtype=self.dtype)
            if has_true
            else None,
            events=torch.as_tensor(events, dtype=self.dtype) if event_key is not None else None,
        )

    # -- model --------------------------------------------------------------------------
    def fit_model(self) -> GPDynamicsModel:
        """(Re)fit the GP to all data; hyper-parameters start from the last fit.

        With ``config.objective_models = M > 1`` the last fit (its data and
        hyper-parameters) first joins :attr:`past_models`, which keeps ``M - 1``.
        """
        X, Y = self.dataset()
        keep = self.config.objective_models - 1
        if self.model is not None and keep > 0:
            self.past_models = [copy.deepcopy(self.model), *self.past_models][:keep]
        if self.model is None:
            self.model = self._new_model(X, Y, self.features)
        else:
            self.model.set_train_data(X, Y)
            if self.config.refit_from_scratch:
                self.model.initialize_hyperparameters()
        fit_cfg = dataclasses.replace(self.config.fit, progress=self.config.progress)
        self.model.fit(fit_cfg)
        return self.model

    # -- the objective ------------------------------------------------------------------
    def predict(
        self,
        policy: nn.Module | None = None,
        initial_state: Gaussian | None = None,
        model: GPDynamicsModel | None = None,
        steps: int | None = None,
    ) -> tuple[list[Gaussian], Tensor, Tensor]:
        """Predicted states and expected costs under the model (differentiable).

        Args:
            policy: the policy (default: the learner's).
            initial_state: the start (default: ``p(x_0)``, :attr:`initial_state`).
            model: the dynamics model (default: the learner's current fit,
                :attr:`model`; e.g. one of :attr:`past_models`).
            steps: ``T``, the steps to predict (default: :attr:`horizon`).

        Returns:
            ``(states, cost_mean, cost_var)``: the ``T + 1`` state distributions and
            `T+1` tensors ``E[c(x_t)]`` and ``var[c(x_t)]``.
        """
        model = self.model if model is None else model
        if model is None:
            raise RuntimeError("fit the model first (fit_model)")
        policy = self.policy if policy is None else policy
        states = self.propagator.rollout(
            model,
            policy,  # type: ignore[arg-type]
            self.initial_state if initial_state is None else initial_state,
            self.horizon if steps is None else steps,
            self.augment,
            self.policy_dims,
        )
        if any(isinstance(s, Particles) for s in states):
            # sample moments of the cost over each step's own particles
            ec = [self.cost.expected(s) for s in states]
            return states, torch.stack([e.mean for e in ec]), torch.stack([e.var for e in ec])
        # one batched call over all T+1 Gaussians (costs take `... x D` batches)
        batch = Gaussian(
            torch.stack([s.mean for s in states]),
            torch.stack([s.cov for s in states]),
            validate=False,
        )
        expected = self.cost.expected(batch)
        mean, var = expected.mean, expected.var
        if mean.dim() == 2:  # `T+1 x K`: the equal-weight mixture's moments of c(x_t)
            mix = mean.mean(-1)
            var = (var + mean**2).mean(-1) - mix**2
            mean = mix
        return states, mean, var

    def load_best_trial_policy(self) -> int:
        """Set the policy's parameters to those of the best trial so far (:func:`trial_score`).

        Returns:
            That trial's iteration.

        Raises:
            RuntimeError: no trial yet.
        """
        if self.best_trial is None:
            raise RuntimeError("no trial yet: the policy has no best trial to go back to")
        _restore(_policy_params(self.policy), self.best_trial["params"])
        return int(self.best_trial["iteration"])

    def search_state(self) -> tuple[Gaussian, list[int]]:
        """The start of the policy search's objective (``config.start_states``).

        Its ``p(x_0)`` is :attr:`search_initial_state` (``initial_state`` unless the
        learner was given another).

        Returns:
            ``(p, steps)``: ``p(x_0)`` alone and ``[]`` (``start_states = 0``, or no
            trial yet); else the equal-weight mixture (mean `(1+K) x D`) of ``p(x_0)``
            and ``N(x_t, start_state_var I)`` at the best trial's steps ``t`` in
            ``steps`` (``K`` of them: ``round(k T_ep / (start_states + 1))``, ``k = 1 ..
            start_states``, without repeats or ``t = 0``). With
            :class:`~torchpilco.ParticleSampling`, :class:`~torchpilco.Particles`
            (`N x D`) drawn from that mixture, particle ``i`` from component ``i mod
            (1+K)``, from a generator seeded by ``config.seed`` and :attr:`iteration`.
        """
        K = self.config.start_states
        if not K or self.best_trial is None:
            return self.search_initial_state, []
        # 1. the best trial (checkpoints from before the option: the last trial), or
        # the longest
        ep = self.episodes[self._start_states_episode()]
        T_ep = ep.num_steps
        steps = sorted({round(k * T_ep / (K + 1)) for k in range(1, K + 1)} - {0})
        if not steps:
            return self.search_initial_state, []
        # 2. its states, each with the same isotropic spread, beside p(x_0)
        x0 = self.search_initial_state
        D = self.state_dim
        means = ep.states[steps].to(self.dtype)
        eye = torch.eye(D, dtype=self.dtype)
        covs = (self.config.start_state_var * eye).expand(len(steps), D, D)
        m0 = x0.mean if x0.mean.dim() == 2 else x0.mean[None]
        S0 = x0.cov if x0.cov.dim() == 3 else x0.cov[None]
        # built at every evaluation of the objective: its parts are valid already
        # (p(x_0) was checked, v > 0), so no factorisation to check them again
        mix = Gaussian(torch.cat([m0, means]), torch.cat([S0, covs]), validate=False)
        if isinstance(self.propagator, ParticleSampling):
            return self._mixture_particles(mix), steps
        return mix, steps

    def _start_states_episode(self) -> int:
        """The index in :attr:`episodes` of the trial ``start_states`` takes."""
        if self.config.start_states_from == "longest_trial":
            trials = [i for i in self.gp_episode_indices() if not self.episodes[i].random]
            return max(trials, key=lambda i: (self.episodes[i].num_steps, i))
        return int(self.best_trial.get("episode", -1))  # type: ignore[union-attr]

    def _mixture_particles(self, mix: Gaussian) -> Particles:
        """`N x D` particles of the equal-weight mixture ``mix`` (mean `C x D`): particle
        ``i`` from component ``i mod C``, the same for one iteration's search."""
        assert isinstance(self.propagator, ParticleSampling)
        N, C = self.propagator.num_particles, mix.mean.shape[0]
        g = torch.Generator().manual_seed(self.config.seed * 1_000_003 + self.iteration)
        draws = mix.sample(N, generator=g)  # `N x C x D` (a PSD square root: p(x_0) with
        # a derived entry, the compass gait's hip speed, is singular)
        return Particles(draws[torch.arange(N), torch.arange(N) % C])

    def objective(self) -> Tensor:
        """``J(theta) / (T+1)``: the predicted expected cost per time step (a scalar),
        with ``config.exploration`` times the cost's standard deviation added per step,
        from :meth:`search_state` (:attr:`search_initial_state`, with
        ``config.start_states`` the best trial's states beside it); with
        :attr:`past_models` (``config.objective_models``), the mean of that value under
        the current GP and each of them."""
        start = self.search_state()[0]
        values = []
        for model in [self.model, *self.past_models]:
            _, mean, var = self.predict(initial_state=start, model=model)
            values.append(self._with_exploration(mean, var).mean())
        return values[0] if len(values) == 1 else torch.stack(values).mean()

    def _with_exploration(self, mean: Tensor, var: Tensor) -> Tensor:
        """``E[c] + b std[c]`` per step (``b = config.exploration``), any shape."""
        b = self.config.exploration
        if not b:
            return mean
        # below 1e-16 (a near-certain cost, e.g. at x_0) the bonus is flat: sqrt's
        # slope at 0 would be infinite
        return mean + b * var.clamp_min(1e-16).sqrt()

    @torch.no_grad()
    def population_objective(self, theta: Tensor) -> Tensor:
        """:meth:`objective` for each of a population of policies (no gradient).

        Every member sees the same particles and draws
        (:meth:`~torchpilco.ParticleSampling.population_rollout`), those that
        :meth:`objective` would use now, so member ``s``'s value is
        :meth:`objective`'s with the policy's parameters set to ``theta[s]`` (to
        round-off).

        Args:
            theta: `S x K` parameter vectors: the policy's trainable parameters in the
                order of ``named_parameters()``, each flattened.

        Returns:
            `S` values ``J(theta_s) / (T+1)`` (with the exploration term and over the
            :attr:`past_models`, as :meth:`objective`).

        Raises:
            ValueError: the propagator is not :class:`~torchpilco.ParticleSampling`,
                or ``theta`` is not `S x K`.
            RuntimeError: no model yet.
        """
        if not isinstance(self.propagator, ParticleSampling):
            raise ValueError(
                f"population_objective needs ParticleSampling, got {type(self.propagator).__name__}"
            )
        if self.model is None:
            raise RuntimeError("fit the model first (fit_model)")
        # 1. the members' parameters, by name: `S x shape`
        named = [(n, p) for n, p in self.policy.named_parameters() if p.requires_grad]
        K = sum(p.numel() for _, p in named)
        theta = torch.as_tensor(theta, dtype=self.dtype)
        if theta.dim() != 2 or theta.shape[1] != K:
            raise ValueError(
                f"theta must be `S x {K}` (the policy's parameters), got {tuple(theta.shape)}"
            )
        chunks = theta.split([p.numel() for _, p in named], -1)
        params = {
            name: v.reshape(theta.shape[0], *p.shape)
            for (name, p), v in zip(named, chunks, strict=True)
        }
        # 2. each model's rollout of all members, and the cost per step over the particles
        start = self.search_state()[0]
        values = []
        for model in [self.model, *self.past_models]:
            states = self.propagator.population_rollout(
                model, self.policy, params, start, self.horizon, self.augment, self.policy_dims
            )
            c = torch.stack([self.cost(x) for x in states])  # `T+1 x S x N`
            values.append(self._with_exploration(c.mean(-1), c.var(-1)).mean(0))
        return values[0] if len(values) == 1 else torch.stack(values).mean(0)

    # -- optimisation -------------------------------------------------------------------
    def _make_optimizer(
        self, params: list[Tensor], scale: float = 1.0, max_evals: int | None = None
    ) -> torch.optim.Optimizer:
        """A fresh optimiser; ``scale`` shrinks its (initial) step after a crash."""
        cfg = self.config
        if cfg.optimizer == "adam":
            return torch.optim.Adam(params, lr=cfg.adam_lr * scale)
        return torch.optim.LBFGS(
            params,
            lr=cfg.lbfgs_lr * scale,
            max_iter=cfg.policy_iterations,
            max_eval=max_evals,
            history_size=cfg.lbfgs_history,
            tolerance_grad=1e-9,
            tolerance_change=1e-12,
            line_search_fn="strong_wolfe",
        )

    def _budget(self) -> int:
        """Objective evaluations (L-BFGS), steps (Adam) or generations (CMA-ES) of one
        optimisation run."""
        cfg = self.config
        if cfg.optimizer == "adam":
            return cfg.policy_iterations
        if cfg.optimizer == "cmaes":
            return cfg.cmaes_generations
        return cfg.policy_max_evals or int(cfg.policy_iterations * 1.25)

    def _reinitialize_policy(self, params: list[Tensor], fresh: bool = False) -> None:
        """A restart's starting point.

        ``restart_init(policy, generator)`` if given; else, for a configured restart
        with ``restart_from="random"``, ``policy.init_random(generator)``; else, for a
        ``fresh`` start of a policy with ``init_from_states`` (RBF networks), centres
        drawn from the policy's view of the search's ``p(x_0)``
        (:attr:`search_initial_state`); else every parameter perturbed by
        ``restart_noise``.
        """
        g = torch.Generator().manual_seed(int(self.rng.integers(2**63 - 1)))
        if self.restart_init is not None or (not fresh and self.config.restart_from == "random"):
            self._draw_random_policy(g)
            return
        init = getattr(self.policy, "init_from_states", None)
        if fresh and callable(init):
            x0 = self.search_initial_state
            z0 = x0 if self.augment is None else self.augment(x0)
            if self.policy_dims is not None:
                z0 = z0.marginal(self.policy_dims)
            with torch.no_grad():
                init(z0, generator=g)
            return
        with torch.no_grad():
            for p in params:
                p.add_(self.config.restart_noise * torch.randn(p.shape, generator=g, dtype=p.dtype))

    def _optimize_once(self, pbar) -> dict[str, Any]:
        """One optimisation run from the current parameters; keeps its best point.

        A numerical failure (non-finite objective or gradient, failed factorisation)
        ends the current optimiser; up to ``crash_retries`` times a fresh one continues
        from the best point so far with half the step, until the evaluation budget is
        spent. The best point evaluated is kept in any case.

        Returns:
            A dict with ``best`` (objective), ``start``, ``evals`` (good evaluations),
            ``calls`` (with the rejected ones), ``rejected``, ``crashes`` (their
            messages) and ``crashed``.
        """
        cfg = self.config
        if cfg.optimizer == "cmaes":
            return self._optimize_cmaes(pbar)
        names = [(n, p) for n, p in self.policy.named_parameters() if p.requires_grad]
        params: list[Tensor] = [p for _, p in names]  # _policy_params, with the names
        best: dict[str, Any] = {"value": math.inf, "params": _snapshot(params)}
        info: dict[str, Any] = {
            "evals": 0,
            "calls": 0,
            "rejected": 0,
            "crashes": [],
            "start": math.nan,
            "worst": -math.inf,
        }
        budget = self._budget()
        run = {"good": 0, "failed_in_a_row": 0}
        recent: collections.deque[float] = collections.deque(maxlen=10)

        def evaluate() -> Tensor:
            J = self.objective()
            if not torch.isfinite(J):
                raise OptimizationCrash(f"non-finite objective {J.item()}")
            J.backward()
            bad = [
                f"{name} ({int((~torch.isfinite(p.grad)).sum())} of {p.numel()})"
                for name, p in names
                if p.grad is not None and not torch.isfinite(p.grad).all()
            ]
            if bad:
                raise OptimizationCrash(
                    f"non-finite policy gradient in {', '.join(bad)} at J = {J.item():.6g}"
                )
            return J

        def closure() -> Tensor:
            opt.zero_grad()
            if not all(bool(torch.isfinite(p).all()) for p in params):
                # e.g. torch's strong-Wolfe cubic step between two points of zero slope
                # (a plateau of a saturated policy) is NaN; a fresh optimiser goes on
                # from the best point instead of spending evaluations on it (raised
                # outside the try below: never rejected as a trial point)
                raise OptimizationCrash("the optimiser proposed non-finite policy parameters")
            info["calls"] += 1
            try:
                J = evaluate()
            except (OptimizationCrash, RuntimeError, ValueError) as err:
                # a trial point of the line search (not the run's start) that breaks
                # down numerically is rejected: a cost above every good one with a
                # zero gradient makes the line search step back
                lbfgs = isinstance(opt, torch.optim.LBFGS)
                if not _is_numerical_failure(err) or run["good"] == 0 or not lbfgs:
                    raise
                if run["failed_in_a_row"] >= cfg.max_rejected_in_a_row:
                    raise
                run["failed_in_a_row"] += 1
                info["rejected"] += 1
                logger.debug("rejected a trial point (%s)", err)
                for p in params:
                    p.grad = torch.zeros_like(p)
                worst = info["worst"]
                return torch.tensor(worst + 1.0 + abs(worst), dtype=self.dtype)
            value = float(J.detach())
            recent.append(value)
            run["good"] += 1
            run["failed_in_a_row"] = 0
            info["evals"] += 1
            info["worst"] = max(info["worst"], value)
            if info["evals"] == 1:
                info["start"] = value
            if value < best["value"]:
                best["value"] = value
                best["params"] = _snapshot(params)
            if pbar is not None:
                pbar.update(1)
                pbar.set_postfix(J=f"{best['value']:.4f}")
            return J

        for attempt in range(cfg.crash_retries + 1):
            remaining = budget - info["calls"]
            if remaining <= 0:
                break
            opt = self._make_optimizer(params, 0.5**attempt, remaining)
            self.optimizer = opt
            run["good"], run["failed_in_a_row"] = 0, 0
            try:
                if isinstance(opt, torch.optim.LBFGS):
                    opt.step(closure)  # type: ignore[arg-type]
                else:
                    for _ in range(remaining):
                        opt.step(closure)  # type: ignore[arg-type]
                break  # finished normally
            except (OptimizationCrash, RuntimeError, ValueError) as err:
                if not _is_numerical_failure(err):
                    raise
                info["crashes"].append(f"{type(err).__name__}: {err}")
                logger.info("optimisation failed (%s); continuing from the best point", err)
                # go on from the best point seen (the start if nothing was evaluated)
                _restore(params, best["params"])
        if cfg.keep == "best" or info["crashes"] or not recent:
            _restore(params, best["params"])
            info["best"] = best["value"]
        else:  # where it stopped, valued by its last evaluations (not the luckiest one)
            info["best"] = sum(recent) / len(recent)
        info["crashed"] = bool(info["crashes"])
        return info

    def _optimize_cmaes(self, pbar) -> dict[str, Any]:
        """One CMA-ES run (separable, ``cma``) from the current parameters.

        1. The search distribution starts at the policy's parameters with step size
           ``cmaes_sigma``; its random numbers come from the loop's generator (so a
           resumed run repeats it), not numpy's global one.
        2. Each generation's members are valued at once by
           :meth:`population_objective`; a non-finite value ranks below every finite
           one (counted as rejected).
        3. ``keep="best"``: the best member evaluated; ``"last"``: the search
           distribution's final mean, valued again beside the start on the same draws,
           and kept only if it is no worse (a noisy search that drifted from a good
           start, on a model that now knows more, does not throw the start away).

        Returns:
            The dict of :meth:`_optimize_once` (``evals`` counts members).
        """
        try:
            import cma
        except ImportError as err:  # an optional dependency
            raise ImportError(
                "optimizer='cmaes' needs the cma package: pip install 'torchpilco[cmaes]'"
            ) from err
        cfg = self.config
        params = _policy_params(self.policy)
        theta0 = torch.nn.utils.parameters_to_vector(params).detach()
        rng = np.random.default_rng(int(self.rng.integers(2**63 - 1)))
        es = cma.CMAEvolutionStrategy(
            theta0.numpy(),
            cfg.cmaes_sigma,
            {
                "popsize": cfg.cmaes_popsize,
                "CMA_diagonal": True,
                "randn": lambda *shape: rng.standard_normal(shape),
                "seed": np.nan,  # leaves numpy's global generator alone
                "verbose": -9,
            },
        )
        start = float(self.population_objective(theta0[None])[0])
        finite = math.isfinite(start)
        best: dict[str, Any] = {"value": start if finite else math.inf, "theta": theta0}
        info: dict[str, Any] = {
            "evals": 1,
            "calls": 1,
            "rejected": int(not finite),
            "crashes": [],
            "start": start,
        }
        worst = start if finite else -math.inf
        for _ in range(cfg.cmaes_generations):
            X = es.ask()
            try:
                f = self.population_objective(torch.as_tensor(np.stack(X)))
            except (RuntimeError, ValueError) as err:
                if not _is_numerical_failure(err):
                    raise
                info["crashes"].append(f"{type(err).__name__}: {err}")
                logger.info("CMA-ES stopped (%s); keeping the best member so far", err)
                break
            ok = torch.isfinite(f)
            info["evals"] += len(X)
            info["calls"] += len(X)
            info["rejected"] += int((~ok).sum())
            if ok.any():
                worst = max(worst, float(f[ok].max()))
                i = int(torch.where(ok, f, math.inf).argmin())
                if float(f[i]) < best["value"]:
                    best = {"value": float(f[i]), "theta": torch.as_tensor(X[i])}
            f = torch.where(ok, f, worst + 1.0 + abs(worst) if math.isfinite(worst) else 1e300)
            es.tell(X, f.tolist())
            if pbar is not None:
                pbar.update(1)
                pbar.set_postfix(J=f"{best['value']:.4f}")
        theta = best["theta"]
        info["best"] = best["value"]
        if cfg.keep == "last" and not info["crashes"]:
            mean = torch.as_tensor(es.result.xfavorite)
            pair = self.population_objective(torch.stack([mean, theta0]))
            info["kept_start"] = not bool(pair[0] <= pair[1])
            theta = theta0 if info["kept_start"] else mean
            info["best"] = float(pair[1] if info["kept_start"] else pair[0])
        chunks = theta.to(theta0).split([p.numel() for p in params])
        _restore(params, [v.reshape(p.shape) for p, v in zip(params, chunks, strict=True)])
        info["crashed"] = bool(info["crashes"])
        return info

    def optimize_policy(self) -> dict[str, Any]:
        """Optimise the policy (with restarts); the best parameters are kept.

        Returns:
            A summary: ``objective_before``, ``objective_after``, ``evaluations``,
            ``crashed``, ``crashes``, ``rejected``, ``stalled``, ``message``, ``seconds``.
        """
        from tqdm import tqdm  # the text bar: tqdm.auto warns in notebooks without ipywidgets

        cfg = self.config
        t0 = time.perf_counter()
        pbar = tqdm(
            total=self._budget() * (cfg.restarts + 1),
            desc=f"policy (iteration {self.iteration + 1})",
            leave=False,
            disable=not cfg.progress,
        )
        params = _policy_params(self.policy)
        runs = [self._optimize_once(pbar)]
        best_value, best_params = runs[0]["best"], _snapshot(params)
        # 1. a stalled start (no gradient): re-initialise and optimise again
        stalled = 0
        while runs[-1]["evals"] <= 1 and not runs[-1]["crashed"] and stalled < cfg.stall_restarts:
            stalled += 1
            logger.info(
                "iteration %d: the policy gradient vanished at the start (J = %.5f); "
                "re-initialising the policy (%d of %d)",
                self.iteration + 1,
                runs[-1]["best"],
                stalled,
                cfg.stall_restarts,
            )
            self._reinitialize_policy(params, fresh=True)
            runs.append(self._optimize_once(pbar))
            if runs[-1]["best"] < best_value:
                best_value, best_params = runs[-1]["best"], _snapshot(params)
        # 2. the configured restarts
        for r in range(cfg.restarts):
            self._reinitialize_policy(params)
            info = self._optimize_once(pbar)
            runs.append(info)
            logger.info("restart %d: J = %.5f", r + 1, info["best"])
            if info["best"] < best_value:
                best_value, best_params = info["best"], _snapshot(params)
        _restore(params, best_params)
        pbar.close()
        crashed = [i for i, r in enumerate(runs) if r["crashed"]]
        message = "; ".join(f"run {i}: {' | '.join(runs[i]['crashes'])}" for i in crashed)
        if crashed:
            logger.warning(
                "iteration %d: policy optimisation crashed (%s); kept the last good policy "
                "(J = %.5f)",
                self.iteration + 1,
                message,
                best_value,
            )
        return {
            "stalled": stalled,
            "objective_before": runs[0]["start"],
            "objective_after": best_value,
            "evaluations": sum(r["evals"] for r in runs),
            "crashed": bool(crashed),
            "crashes": sum(len(r["crashes"]) for r in runs),
            "rejected": sum(r["rejected"] for r in runs),
            "message": message,
            "seconds": time.perf_counter() - t0,
        }

    # -- the loop -----------------------------------------------------------------------
    def initial_data(self) -> None:
        """The random-action episodes that start the data set."""
        steps = self.config.initial_rollout_steps or self.horizon
        for _ in range(self.config.initial_rollouts):
            ep = self.rollout(steps, random=True)
            self.episodes.append(ep)
        logger.info(
            "%d random rollout(s): %.2f s of data", self.config.initial_rollouts, self.data_seconds
        )

    def step(self) -> dict[str, Any]:
        """One iteration: fit, optimise, predict, apply, record. Returns its record."""
        t0 = time.perf_counter()
        k = self.iteration + 1
        # 0. a fresh policy (config.fresh_policy_after), with new data for "new"
        fresh = self._fresh_policy_due()
        if fresh and self.config.fresh_policy_data == "new":
            self._new_start()
        elif fresh and self.config.fresh_policy_data == "random":
            self._random_data_start()
        data_before = self.data_seconds
        n_data = sum(e.num_steps for e in self.gp_episodes())
        # 1. model
        t_fit = time.perf_counter()
        self.fit_model()
        fit_seconds = time.perf_counter() - t_fit
        # 2. policy, from the last one or from the best trial's
        params = _policy_params(self.policy)
        start: int | None = self.iteration
        if fresh:
            self._draw_fresh_policy()
            start = None
        elif self.config.warm_start == "best_trial" and self.best_trial is not None:
            start = self.load_best_trial_policy()
        search_steps = self.search_state()[1]
        search_episode = self._start_states_episode() if search_steps else None
        search_from = (
            self.best_trial["iteration"]  # type: ignore[index]
            if search_steps and self.config.start_states_from == "best_trial"
            else None
        )
        opt = self.optimize_policy()
        # 3. prediction under the policy that will be applied (before the trial)
        trial_steps = self.horizon + self.config.trial_extra_steps
        pred = self._prediction_arrays(trial_steps)
        # 4. the trial(s), each from its own reset
        trials = [self.rollout(trial_steps) for _ in range(self.config.trials_per_iteration)]
        first = len(self.episodes)
        self.episodes.extend(trials)
        ep, incurred = trials[0], trials[0].costs
        lasted = all(e.num_steps >= self.horizon for e in trials)
        per_trial = [float(e.costs.mean()) for e in trials]
        scores = [trial_score(e, trial_steps, self.config.termination_cost) for e in trials]
        score = float(np.mean(scores))
        if self.best_trial is None or score < self.best_trial["score"]:
            self.best_trial = {
                "iteration": k,
                "episode": first + int(np.argmin(scores)),
                "score": score,
                "params": _snapshot(params),
            }
        record = {
            "iteration": k,
            "horizon": self.horizon,
            "trial_steps": trial_steps,
            "data_seconds": data_before,
            "data_seconds_after": self.data_seconds,
            "num_data": n_data,
            "predicted_cost": float(np.mean(pred["cost_mean"])),
            "predicted_cost_std": float(np.sqrt(np.mean(pred["cost_var"]))),
            "incurred_cost": float(np.mean(per_trial)),
            "objective_before": opt["objective_before"],
            "objective_after": opt["objective_after"],
            "evaluations": opt["evaluations"],
            "crashed": opt["crashed"],
            "crashes": opt["crashes"],
            "rejected": opt["rejected"],
            "stalled": opt["stalled"],
            "warm_start_iteration": start,
            # a fresh random policy started this search (config.fresh_policy_after), and
            # the first episode the GP learnt from (config.fresh_policy_data)
            "fresh_policy": fresh,
            "data_start": self.data_start,
            "trials_start": self.trials_start,
            "trial_lasted": lasted,
            # the steps of the trial (start_states_from) whose states joined p(x_0) in
            # the objective, that trial's episode, and its iteration (best_trial)
            "search_start_steps": search_steps,
            "search_start_iteration": search_from,
            "search_start_episode": search_episode,
            # the GPs the search's objective averaged over (config.objective_models)
            "objective_models": 1 + len(self.past_models),
            "trial_score": score,
            "message": opt["message"] or pred["message"],
            "fit_seconds": fit_seconds,
            "optimize_seconds": opt["seconds"],
            "seconds": time.perf_counter() - t0,
            "episode_seed": ep.seed,
            "episode_seeds": [e.seed for e in trials],
            "trial_scores": scores,
            "incurred_costs_by_trial": per_trial,
            "pred_state_mean": pred["state_mean"],
            "pred_state_std": pred["state_std"],
            "pred_cost_mean": pred["cost_mean"],
            "pred_cost_std": np.sqrt(pred["cost_var"]).tolist(),
            "actual_states": _to_list(ep.states),
            "true_states": _to_list(ep.true_states),
            "incurred_costs": _to_list(incurred),
        }
        self.records.append(record)
        self.iteration = k
        # 5. a curriculum: trials that lasted the whole horizon earn a longer one
        if self.config.horizon_increment and lasted:
            self.horizon = min(self.horizon + self.config.horizon_increment, self.max_horizon)
        logger.info(
            "iteration %d: %.1f s of data, predicted cost %.4f, incurred %.4f%s (%.1f s)",
            k,
            data_before,
            record["predicted_cost"],
            record["incurred_cost"],
            " [optimisation crashed]" if record["crashed"] else "",
            record["seconds"],
        )
        return record

    def _fresh_policy_due(self) -> bool:
        """Whether the last ``fresh_policy_after`` trials since the policy's last
        random draw all ended before their horizon (:attr:`PILCOConfig.fresh_policy_after`).

        Counted from the records (a resumed or branched run counts as the original
        would): back from the last iteration, through the one whose search started
        from the last fresh draw (its trial is the new policy's first).
        """
        K = self.config.fresh_policy_after
        if not K:
            return False
        falls = 0
        for r in reversed(self.records):
            if r.get("trial_lasted", True):
                return False
            falls += 1
            if falls >= K:
                return True
            if r.get("fresh_policy", False):
                return False
        return False

    def _first_horizon(self) -> int:
        """The horizon of the first iterations: ``initial_horizon``, at most ``max_horizon``."""
        return min(self.config.initial_horizon or self.max_horizon, self.max_horizon)

    def _reset_search(self) -> None:
        """What a fresh draw with other data resets (``fresh_policy_data`` ``"new"`` or
        ``"random"``): the initial horizon, a GP fitted from scratch, no best trial."""
        self.horizon = self._first_horizon()
        self.model, self.past_models, self.best_trial = None, [], None

    def _new_start(self) -> None:
        """A new start of the learner (``fresh_policy_data="new"``): new random
        rollouts from the initial horizon, a GP of them alone, no best trial."""
        self._reset_search()
        self.data_start = len(self.episodes)
        self.initial_data()
        logger.info(
            "iteration %d: a new start: %d random rollout(s); the GP learns from episode %d on",
            self.iteration + 1,
            self.config.initial_rollouts,
            self.data_start,
        )

    def _random_data_start(self) -> None:
        """``fresh_policy_data="random"``: the GP forgets the trials so far and learns
        from the random-action episodes (hyper-parameters from scratch); the initial
        horizon, no best trial."""
        self._reset_search()
        self.trials_start = len(self.episodes)
        logger.info(
            "iteration %d: the GP learns from the random rollouts and the trials from "
            "episode %d on",
            self.iteration + 1,
            self.trials_start,
        )

    def _draw_random_policy(self, g: torch.Generator) -> None:
        """``restart_init(policy, g)`` if given, else ``policy.init_random(g)``."""
        if self.restart_init is not None:
            self.restart_init(self.policy, g)
        else:
            with torch.no_grad():
                self.policy.init_random(g)  # type: ignore[operator]

    def _draw_fresh_policy(self) -> None:
        """The policy from its random initialisation, with the loop's generator."""
        self._draw_random_policy(torch.Generator().manual_seed(int(self.rng.integers(2**63 - 1))))
        logger.info(
            "iteration %d: the last %d trials ended before the horizon; the search starts "
            "from a fresh random policy",
            self.iteration + 1,
            self.config.fresh_policy_after,
        )

    def _prediction_arrays(self, steps: int) -> dict[str, Any]:
        D, T = self.state_dim, steps
        try:
            with torch.no_grad():
                states, cm, cv = self.predict(steps=steps)
            states = [mixture_moments(s) for s in states]
            return {
                "state_mean": torch.stack([s.mean for s in states]).tolist(),
                "state_std": torch.stack([s.var.clamp_min(0).sqrt() for s in states]).tolist(),
                "cost_mean": cm.tolist(),
                "cost_var": cv.clamp_min(0).tolist(),
                "message": "",
            }
        except (RuntimeError, ValueError, torch.linalg.LinAlgError) as err:
            logger.warning("prediction failed: %s", err)
            nan = [[math.nan] * D for _ in range(T + 1)]
            return {
                "state_mean": nan,
                "state_std": nan,
                "cost_mean": [math.nan] * (T + 1),
                "cost_var": [math.nan] * (T + 1),
                "message": f"prediction failed: {err}",
            }

    def learn(
        self,
        iterations: int,
        checkpoint_dir: str | os.PathLike | None = None,
        recording: str | os.PathLike | Any | None = None,
        resume: bool = False,
        state_names: Sequence[str] | None = None,
        callback: Callable[[PILCO, dict[str, Any]], bool | None] | None = None,
    ) -> list[dict[str, Any]]:
        """Run the loop until ``iterations`` iterations are done in total.

        Args:
            iterations: the total number of learning iterations (trials after the
                random rollouts); with ``resume`` the ones already done count.
            checkpoint_dir: where to write a checkpoint after the random rollouts and
                after every iteration (None: no checkpoints).
            recording: a ``.rrd`` path (opened here and closed at the end) or an open
                ``rerun.RecordingStream`` (flushed, left open), or None.
            resume: continue from the checkpoint in ``checkpoint_dir`` if there is one.
            state_names: `D` names of the state dimensions for the recording.
            callback: called as ``callback(learner, record)`` after each iteration,
                before its checkpoint (it may add entries to ``record``); a true return
                value stops the loop.

        Returns:
            The learning curve: one record per iteration (see :meth:`step`).
        """
        if iterations < 0:
            raise ValueError(f"iterations must be non-negative, got {iterations}")
        if resume:
            if checkpoint_dir is None:
                raise ValueError("resume=True needs a checkpoint_dir")
            if os.path.exists(os.path.join(checkpoint_dir, CHECKPOINT_FILE)):
                self.resume(checkpoint_dir)
            else:
                logger.info("no checkpoint in %s: starting afresh", checkpoint_dir)
        rec = self._open_recording(recording)
        own_recording = rec is not None and rec is not recording
        if rec is not None:
            for r in self.records:  # earlier iterations of a resumed run
                self._log_record(rec, r, state_names)
        if not self.episodes:
            self.initial_data()
            if checkpoint_dir is not None:
                self.save(checkpoint_dir)
        while self.iteration < iterations:
            record = self.step()
            # the callback may add to the record (e.g. test results) before it is saved
            stop = bool(callback(self, record)) if callback is not None else False
            if checkpoint_dir is not None:
                self.save(checkpoint_dir)
            if rec is not None:
                self._log_record(rec, record, state_names)
            if stop:
                logger.info("stopped by the callback after iteration %d", self.iteration)
                break
        if own_recording:
            from torchpilco.logging.rerun import close_recording

            close_recording(rec)
        elif rec is not None:
            rec.flush()
        return self.records

    # -- learning curve -----------------------------------------------------------------
    def learning_curve(self) -> dict[str, list[float]]:
        """``data_seconds``, ``predicted`` and ``incurred`` cost per time step, per iteration."""
        return {
            "iteration": [r["iteration"] for r in self.records],
            "data_seconds": [r["data_seconds"] for r in self.records],
            "data_seconds_after": [r["data_seconds_after"] for r in self.records],
            "predicted": [r["predicted_cost"] for r in self.records],
            "incurred": [r["incurred_cost"] for r in self.records],
            "crashed": [r["crashed"] for r in self.records],
        }

    # -- recording ----------------------------------------------------------------------
    @staticmethod
    def _open_recording(recording):
        if recording is None:
            return None
        if isinstance(recording, (str, os.PathLike)):
            from torchpilco.logging.rerun import open_recording

            return open_recording(recording)
        return recording

    def _log_record(self, rec, record: dict[str, Any], state_names) -> None:
        from torchpilco.logging.rerun import log_iteration, log_learning_curve

        log_iteration(
            rec,
            record["iteration"],
            self.dt,
            np.asarray(record["pred_state_mean"]),
            np.asarray(record["pred_state_std"]),
            np.asarray(record["actual_states"]),
            np.asarray(record["pred_cost_mean"]),
            np.asarray(record["pred_cost_std"]),
            np.asarray(record["incurred_costs"]),
            names=state_names,
        )
        log_learning_curve(
            rec,
            record["iteration"],
            record["data_seconds"],
            record["predicted_cost"],
            record["incurred_cost"],
        )

    # -- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run (plain data and tensors)."""
        np_state = np.random.get_state(legacy=False)  # noqa: NPY002 (the global state)
        return {
            "format_version": _FORMAT_VERSION,
            "config": self.config.to_dict(),
            "iteration": self.iteration,
            "horizon": self.horizon,
            "max_horizon": self.max_horizon,
            "dt": self.dt,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "absolute_targets": list(self.absolute_targets),
            # whether the GP's input after z is an event (EventGPDynamicsModel)
            "event_input": self.has_events,
            "episodes": [e.to_dict() for e in self.episodes],
            "data_start": self.data_start,
            "trials_start": self.trials_start,
            "records": self.records,
            "policy": self.policy.state_dict(),
            "model": None if self.model is None else self.model.state_dict(),
            "past_models": [m.state_dict() for m in self.past_models],
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "best_trial": self.best_trial,
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": {
                "bit_generator": np_state["bit_generator"],
                "key": np_state["state"]["key"].tolist(),
                "pos": int(np_state["state"]["pos"]),
                "has_gauss": int(np_state["has_gauss"]),
                "gauss": float(np_state["gauss"]),
            },
        }

    def save(self, checkpoint_dir: str | os.PathLike) -> str:
        """Write the checkpoint (atomically) and a readable ``learning_curve.json``.

        Returns:
            The checkpoint file's path.
        """
        os.makedirs(checkpoint_dir, exist_ok=True)
        path = os.path.join(checkpoint_dir, CHECKPOINT_FILE)
        tmp = path + ".tmp"
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        if self.config.keep_checkpoints:
            kept = os.path.join(checkpoint_dir, checkpoint_name(self.iteration))
            shutil.copyfile(path, kept + ".tmp")
            os.replace(kept + ".tmp", kept)
        curve = {"config": self.config.to_dict(), "dt": self.dt, **self.learning_curve()}
        curve["records"] = [
            {k: v for k, v in r.items() if not isinstance(v, list)} for r in self.records
        ]
        write_json(os.path.join(checkpoint_dir, "learning_curve.json"), curve)
        return path

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` into this learner (same env, policy, cost, ...)."""
        if state.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"unknown checkpoint format {state.get('format_version')!r}")
        self._check_task(state)
        self.iteration = int(state["iteration"])
        self.horizon = int(state["horizon"])
        self.episodes = [Episode(**e) for e in state["episodes"]]
        self.data_start = int(state.get("data_start", 0))  # none before fresh_policy_data
        self.trials_start = int(state.get("trials_start", 0))  # none before "random"
        self.records = list(state["records"])
        self.policy.load_state_dict(state["policy"])
        self.best_trial = state.get("best_trial")  # none before warm_start existed
        saved_events = bool(state.get("event_input", False))  # none before events existed
        if state["model"] is not None and saved_events != self.has_events:
            raise ValueError(
                f"checkpoint's GP {'has' if saved_events else 'has no'} event input but this "
                f"learner's {'has' if self.has_events else 'has not'} (event_guard)"
            )
        self.model = None if state["model"] is None else self._model_from_state(state["model"])
        # none before objective_models existed
        self.past_models = [self._model_from_state(m) for m in state.get("past_models", [])]
        if state["optimizer"] is not None:
            params = _policy_params(self.policy)
            self.optimizer = self._make_optimizer(params, max_evals=self._budget())
            try:
                self.optimizer.load_state_dict(state["optimizer"])
            except (ValueError, KeyError) as err:  # another optimizer type
                logger.warning("optimizer state not restored: %s", err)
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        s = state["numpy_rng"]
        np.random.set_state(  # noqa: NPY002
            (
                s["bit_generator"],
                np.asarray(s["key"], dtype=np.uint32),
                s["pos"],
                s["has_gauss"],
                s["gauss"],
            )
        )

    def _check_task(self, state: dict[str, Any], horizon: bool = True) -> None:
        """Raise a ``ValueError`` if ``state`` is of another task (dimensions, value
        targets, and with ``horizon`` the horizon limit) than this learner's."""
        # a checkpoint from before the horizon could grow holds only ``horizon``
        keys = [("state_dim", self.state_dim), ("action_dim", self.action_dim)]
        if horizon:
            key = "max_horizon" if "max_horizon" in state else "horizon"
            keys.insert(0, (key, self.max_horizon))
        for key, mine in keys:
            if state[key] != mine:
                raise ValueError(f"checkpoint has {key} = {state[key]} but this learner has {mine}")
        saved = tuple(state.get("absolute_targets", ()))  # none before the option existed
        if saved != self.absolute_targets:
            raise ValueError(
                f"checkpoint has absolute_targets = {list(saved)} but this learner has "
                f"{list(self.absolute_targets)}"
            )

    def _new_model(self, X: Tensor, Y: Tensor, features) -> GPDynamicsModel:
        """The GP of this learner's kind (with an event input if ``has_events``)."""
        if self.has_events:
            assert self.event_guard is not None
            return EventGPDynamicsModel(
                X,
                Y,
                guard=self.event_guard,
                event_dim=self.aug_dim,
                features=features,
                absolute_targets=self.absolute_targets,
                mean=self.config.gp_mean,
            )
        return GPDynamicsModel(
            X,
            Y,
            features=features,
            absolute_targets=self.absolute_targets,
            mean=self.config.gp_mean,
        )

    def _model_from_state(self, m: dict[str, Any]) -> GPDynamicsModel:
        """A GP rebuilt from its ``state_dict`` (training data included), in eval mode."""
        width = m["train_inputs"].shape[1]
        saved_mean = GPDynamicsModel.saved_mean(m)
        if saved_mean != self.config.gp_mean:
            raise ValueError(
                f"checkpoint's GP has the {saved_mean} prior mean but this learner's has "
                f"gp_mean={self.config.gp_mean!r}"
            )
        if width != self.gp_input_dim:
            raise ValueError(
                f"checkpoint's GP has {width} inputs but this learner's has "
                f"{self.gp_input_dim} (with an event input, event_guard: one more)"
            )
        model = self._new_model(m["train_inputs"], m["train_targets"], m["feature_mask"])
        # the fit's noise floor is a GreaterThan constraint (a fresh model has a
        # plain Positive one, whose transform ignores a loaded lower bound)
        floor = m.get("gp.likelihood.noise_covar.raw_noise_constraint.lower_bound")
        if floor is not None and float(floor) > 0:
            import gpytorch

            model.gp.likelihood.noise_covar.register_constraint(
                "raw_noise", gpytorch.constraints.GreaterThan(float(floor))
            )
        model.load_state_dict(m)
        model.gp.eval()
        return model

    def branch(self, checkpoint: str | os.PathLike) -> PILCO:
        """Go on from another run's checkpoint under this learner's own settings.

        A resume (:meth:`resume`) needs the learner that wrote the checkpoint; a branch
        takes its data, policy, best trial, learning curve, iteration count and
        random-number states into a learner built with other settings (another
        propagator, objective, horizon limit, GP inputs, ...), for the iterations to
        come. The rules, where the two differ:

        1. The state and action dimensions and ``absolute_targets`` must be the same
           (the data would not fit).
        2. The horizon goes on from the checkpoint's, at least this learner's starting
           one (``config.initial_horizon``, else ``horizon``) and at most its
           ``max_horizon``.
        3. The GP (and ``past_models``) is kept if this learner's GP would see the same
           inputs (their number and each target's features); else it is dropped, and
           the next :meth:`fit_model` fits a fresh one to all the data.
        4. The policy optimiser's state is dropped (it belongs to the old objective).

        Args:
            checkpoint: a checkpoint file (``checkpoint.pt``, or one kept by
                ``keep_checkpoints``) or a run's folder (its ``checkpoint.pt``).

        Returns:
            This learner.

        Raises:
            FileNotFoundError: no checkpoint there.
            ValueError: rule 1 is broken, or the file is no checkpoint of this format.
        """
        path = os.fspath(checkpoint)
        if os.path.isdir(path):
            path = os.path.join(path, CHECKPOINT_FILE)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no checkpoint at {path}")
        state = torch.load(path, weights_only=True)
        if not isinstance(state, dict) or state.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"{path} is not a checkpoint of format {_FORMAT_VERSION}")
        self._check_task(state, horizon=False)  # 1.
        start = self.horizon
        state = dict(state)
        # 2. the horizon, within this learner's limits
        state["max_horizon"] = self.max_horizon
        state["horizon"] = min(self.max_horizon, max(int(state["horizon"]), start))
        # 4. no optimiser state; 3. the GP only if its inputs are this learner's
        state["optimizer"] = None
        model = state["model"]
        if model is not None and not self._same_gp_inputs(state):
            logger.info("branch: the GP's inputs differ from this learner's; fitting afresh")
            state["model"], state["past_models"] = None, []
        self.load_state_dict(state)
        logger.info("branched from %s at iteration %d", path, self.iteration)
        return self

    def _same_gp_inputs(self, state: dict[str, Any]) -> bool:
        """Whether the GP of ``state`` sees the inputs this learner's GP would see: the
        same `E x (P+F)` feature mask over ``[z; u]`` (`E x (P+1+F)` over ``[z; e; u]``),
        an event input in both or neither (a guard feature takes the same column), and
        the same prior mean (``gp_mean``)."""
        if bool(state.get("event_input", False)) != self.has_events:
            return False
        if GPDynamicsModel.saved_mean(state["model"]) != self.config.gp_mean:
            return False
        saved = state["model"]["feature_mask"]
        mine = GPDynamicsModel._feature_mask(
            self.features, self.state_dim, self.gp_input_dim, saved.device
        )
        return saved.shape == mine.shape and bool(torch.equal(saved.to(mine.dtype), mine))

    def resume(self, checkpoint_dir: str | os.PathLike) -> PILCO:
        """Load the checkpoint in ``checkpoint_dir`` into this learner and return it.

        The learner must be built like the one that wrote it (environment, policy
        architecture, cost, propagator, horizon); its data, model, policy, optimiser,
        random-number states and learning curve are replaced by the checkpoint's.
        """
        path = os.path.join(checkpoint_dir, CHECKPOINT_FILE)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no checkpoint at {path}")
        state = torch.load(path, weights_only=True)
        self.load_state_dict(state)
        logger.info("resumed from %s at iteration %d", path, self.iteration)
        return self
