"""The headline experiment: PILCO walks the compass gait walker up a 1 degree slope.

Paper Sec. III-A, Figs. 4 and 5; the walker is :class:`walkers.compass_gait.CompassGaitEnv`
(math.md Sec. 8: legs 1 m and 5 kg, hip 10 kg, hip torque in ``[-20, 20]`` N m,
slope 1 degree uphill).

Setup (all in :class:`CompassGaitConfig`):

* **state** ``x`` (`4`): the paper's left/right leg angles and rates
  ``[q_l, q_r, dq_l, dq_r]`` (``coordinates="left_right"``), or the stance/swing state
  ``[th_st, th_sw, dth_st, dth_sw]`` (``coordinates="stance_swing"``); angles from the
  true vertical, positive when the hip is ahead of that leg's foot;
* **dynamics model**: a GP from ``(x_t, u_t)`` in ``R^5`` to ``x_{t+1} - x_t`` in ``R^4``
  (one GP per target, ARD squared-exponential kernels); control period ``dt``;
* **initial data**: ``initial_random_rollouts`` episodes of uniformly random hip torques
  started from ``p(x_0)``;
* **policy**: an RBF network with 50 bases on the raw 4-D state, bounded to
  ``[-20, 20]`` N m by PILCO's sine saturation, every parameter drawn from a standard
  normal (the paper). Its parameter count is ``50 * 4 + 50 + 4 = 254``; the paper's 305
  is ``50 * 5 + 50 + 5``, a 5-D network input such as one angle replaced by its sine
  and cosine (``RBFPolicy(4, 1, 50, 20.0, features=AngleFeatures([0], replace=True))``
  has 305); the paper does not say which input it used;
* **initial state distribution** ``p(x_0) = N(mu_0, 1e-4 I)`` with the left leg in
  stance and ``mu_0 = [-0.36, 0.23, 1.5, -0.8]`` (see *The initial state* below);
* **cost** ``c(x) = (c_h(x) + w_v c_v(x)) / (1 + w_v)`` (``cost="height_velocity"``) or
  ``c = c_h`` (``cost="height"``), built from :class:`~torchpilco.costs.SaturatingCost`
  terms whose expectation under a Gaussian state is exact (see *The cost* below);
* **propagation**: moment matching (default), linearisation or particles.

The initial state
-----------------
math.md reads the paper's mean ``[-0.36, 0.23, 0, -0.8]`` as the stance foot 0.36 rad
ahead of the hip with the hip at rest. On the uphill slope the walker then falls
backwards whatever the hip torque (the stance leg's acceleration lies between -6.6 and
-4.5 rad/s^2 for every admissible torque; walkers' docs), so that reading cannot produce a
walk. We keep the paper's leg angles, its swing-leg rate and its covariance, and give the
stance leg the forward rate ``dq_l = 1.5`` rad/s that a walker has just after a heel
strike: the posture the paper describes ("the swing leg swinging forward toward the
incline") with the momentum that makes the uphill walk possible. The walker vaults over
its stance foot passively from 1.3 rad/s on; 1.5 rad/s leaves a margin over
``Sigma_0 = 1e-4 I``. A hand-made feedback law (:func:`reference_controller`: push the
swing leg forward early in the stance, then hold it 0.41 rad ahead) walks 17 steps and
3.1-3.5 m up the slope in 10 s from 9 of the 10 test starts at ``dt = 0.1`` s, so
success is possible.

The cost
--------
Both terms are sums of saturating costs ``1 - exp(-1/2 (x - z)^T W (x - z))`` of the
*raw* Gaussian state, so ``E[c]`` and ``var[c]`` are exact (math.md Sec. 5; particles:
the sample mean and variance). With ``e(q) = exp(-q^2 / (2 a_h^2))`` and
``r(q, dq) = exp(-q^2 / (2 a_v^2) - (l dq - v*)^2 / (2 b^2))``:

* stance/swing coordinates (the stance leg is known):
  ``c_h = 1 - e(th_st)`` and ``c_v = 1 - r(th_st, dth_st)``. The hip's height deficit is
  ``l (1 - cos th_st)``, a monotone function of ``|th_st|``, so ``c_h`` is a saturating
  function of the distance of the hip's height from fully upright; ``l dth_st`` is the
  hip's velocity along its arc about the stance foot (its horizontal part is
  ``l cos(th_st) dth_st``, within 7% of it for ``|th_st| < 0.36``), and ``c_v`` penalises
  it being far from the target speed ``v*`` (small or backwards hip velocities).
* left/right coordinates (the stance leg is not in the state): the stance leg is the
  more vertical one (its foot is the lower one, the swing foot being above the slope),
  and the cost asks that *some* leg be near vertical (resp. near vertical and moving
  forward at ``v*``) by the product ("soft or")
  ``c_h = (1 - e(q_l)) (1 - e(q_r)) = 1 - e(q_l) - e(q_r) + e(q_l) e(q_r)`` and
  ``c_v = (1 - r(q_l, dq_l)) (1 - r(q_r, dq_r))``. Each product expands into saturating
  costs (``e(q_l) e(q_r)`` is one Gaussian in ``(q_l, q_r)``), so the expectation is
  exact. ``c_h <= min_i (1 - e(q_i))`` with equality when one leg is vertical; while the
  swing leg is the more inclined one this is the height cost of the stance leg up to
  the other leg's factor.
* ``velocity_term="hip_speed"`` (either coordinates; outside the paper's R^5 -> R^4
  model): the state gains ``v_hip``, the hip's mean speed up the slope over the last
  control period, which the GP predicts as a value and no GP or policy sees, and
  ``c_v = 1 - exp(-(v_hip - v*)^2 / (2 b^2))``: it rewards distance walked.

Success (the issue's test): from ``test_starts`` (10) states drawn from ``p(x_0)``,
walk ``test_seconds`` (10 s) of simulated time; a start succeeds with no fall, at
least 10 heel strikes and at least 3 m walked up the slope; the controller succeeds with
at least ``success_min`` (9) successful starts.

Outputs in ``config.out``: the checkpoint and ``learning_curve.json`` (``--resume``
continues from them), ``summary.json``, ``learning_curve.png`` (Fig. 5), ``gait.png`` (a
strip of the final gait, left leg blue and right leg red as in Fig. 4) and the Rerun
recording ``run.rrd`` (for every iteration the walker's geometry over time, the predicted
state distribution against the actual trajectory, and the costs). :func:`run_study`
runs several seeds in parallel (local processes or Ray).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.experiments import (
    ExperimentResult,
    make_propagator,
    optimizer_keep,
    recording_path,
    success_interval,
    write_json,
)
from torchpilco.models.gp_dynamics import check_mean
from torchpilco.policies import Policy, saturate, saturate_points
from torchpilco.policies.rbf import draw_states, pseudo_target_weights, rbf_moments
from torchpilco.propagation.particles import GRADIENT_ESTIMATORS

__all__ = [
    "CompassGaitConfig",
    "INITIAL_MEAN",
    "STATE_NAMES",
    "HIP_SPEED_NAME",
    "MirrorRBFPolicy",
    "evaluate_policy",
    "initial_state",
    "search_state",
    "make_cost",
    "make_env",
    "make_learner",
    "parse_phases",
    "parse_seeds",
    "plot_learning_curve",
    "reference_controller",
    "run",
    "run_study",
    "main",
    "step_costs",
    "stood",
    "trajectory_cost",
    "walk_succeeded",
]

logger = logging.getLogger(__name__)

#: The initial state mean ``[q_l, q_r, dq_l, dq_r]`` (left leg in stance): the paper's
#: leg angles and swing rate with a forward stance-leg rate (see the module docstring).
INITIAL_MEAN = (-0.36, 0.23, 1.5, -0.8)
#: The paper's initial mean as math.md reads it (the walker falls backwards from it).
PAPER_INITIAL_MEAN = (-0.36, 0.23, 0.0, -0.8)

STATE_NAMES = {
    "left_right": ("q_l", "q_r", "dq_l", "dq_r"),
    "stance_swing": ("th_st", "th_sw", "dth_st", "dth_sw"),
}
#: the fifth state of ``velocity_term="hip_speed"``: the hip's mean speed up the slope
#: over the last control period (m/s)
HIP_SPEED_NAME = "v_hip"
_VELOCITY_TERMS = ("soft_or", "stance_weighted", "hip_speed", "hip_speed_upright")
_COSTS = ("height", "height_velocity")


#: ``--preset walk``: the settings that learn, from random torques, a walk passing the
#: success test in 6 of 10 seeds (docs/compass_gait_experiment.md, *The configuration
#: that walks*; the run stops there, and a longer loop loses the walk again). The paper's
#: moment matching and L-BFGS, with the push-off of the paper's reference walker at 5 N s,
#: the hip's speed as a fifth state with a cost on it, a horizon growing from 2 s to 10 s
#: by 1 s after every trial that lasts it, trials 2 s past it, a start ten times as wide
#: in the objective and an exploration bonus on the cost's spread. Field -> value text,
#: as ``--set`` takes them.
WALK_PRESET: dict[str, str] = {
    "toe_off_impulse": "5",
    "velocity_term": "hip_speed",
    "target_speed": "0.6",
    "velocity_width": "0.3",
    "exploration": "-0.5",
    "search_initial_var": "1e-3",
    "horizon_seconds": "10",
    "initial_horizon_seconds": "2",
    "horizon_increment_seconds": "1",
    "trial_extra_seconds": "2",
    "iterations": "10",
}

#: ``--preset strong_push``: :data:`WALK_PRESET` with a push-off of 7 N s and an
#: exploration bonus of 0.75 of the cost's spread. It learns the walk from less data, in
#: more seeds (docs/compass_gait_experiment.md, *A push-off of 7 N s*); with no hip
#: torque at all its walker falls after 2-9 steps.
STRONG_PUSH_PRESET: dict[str, str] = {
    **WALK_PRESET,
    "toe_off_impulse": "7",
    "exploration": "-0.75",
}


@dataclass
class CompassGaitConfig:
    """Settings of the compass gait experiment (see the module docstring).

    Named sets of settings (:attr:`PRESETS`, ``torchpilco compass-gait --preset NAME``,
    :meth:`from_preset`): ``"walk"``, :data:`WALK_PRESET`; ``"strong_push"``,
    :data:`STRONG_PUSH_PRESET`.

    Attributes:
        seed: seed of the run (policy initialisation, random torques, episodes).
        iterations: most learning iterations (trials after the random rollouts).
        propagator: ``"moment_matching"``, ``"linearization"`` or ``"particles"``.
        num_particles: particles for ``"particles"``.
        particle_gradient: the particles' gradient estimator, ``"reparameterization"``,
            ``"likelihood_ratio"`` or ``"total_propagation"`` (the latter two with fresh
            random numbers at every evaluation: use them with ``optimizer="adam"``; the
            optimisation then keeps its last point, not its luckiest).
        fresh_random_numbers: the particles draw new random numbers at every
            evaluation (with ``optimizer="cmaes"``: every generation; the search then
            keeps the search distribution's mean, not its luckiest member, where that
            mean is no worse than the start on the same draws).
        out: output folder (checkpoint, learning curve, figures, summary).
        recording: ``.rrd`` path; ``"auto"``: ``<out>/run.rrd``; ``"none"``: none.
        resume: continue from the checkpoint in ``out``.
        branch: a checkpoint (a file, e.g. one kept by ``keep_checkpoints``, or a run's
            folder) to go on from under these settings, when ``out`` holds no checkpoint
            to resume: its data, policy, learning curve and iteration count, with
            another propagator, objective, horizon limit or GP inputs
            (:meth:`~torchpilco.PILCO.branch`; the horizon goes on from the
            checkpoint's, at least ``initial_horizon_seconds``). ``iterations`` counts
            the source's iterations too; ``out`` gets the source's random-policy test.
        keep_checkpoints: keep every iteration's checkpoint in ``out``
            (``checkpoint_<iteration>.pt``), to branch from later.
        progress: progress bars.
        smoke: a tiny run (a couple of iterations, few optimiser steps) for tests.
        coordinates: ``"left_right"`` (the paper) or ``"stance_swing"``.
        cost: ``"height_velocity"`` (the paper's walking cost) or ``"height"`` (Fig. 4's
            ablation: the hip height alone).
        dt: control period (s).
        horizon_seconds: length of a trial and of the predictions (s); with
            ``horizon_increment_seconds``, the most the horizon grows to.
        initial_horizon_seconds: the first iterations' horizon (s) for a horizon that
            grows (0: ``horizon_seconds`` from the start).
        horizon_increment_seconds: added to the horizon after every trial that lasts
            the whole current horizon without a fall (s; 0: a fixed horizon). See
            ``PILCOConfig.horizon_increment``.
        trial_extra_seconds: how much longer than the horizon every trial runs, unless
            the walker falls first (s; 0: a trial is the horizon). The model then sees
            what follows the horizon, where a gait optimised over it may fall. See
            ``PILCOConfig.trial_extra_steps``.
        initial_random_rollouts: random-torque episodes before the first iteration.
        initial_random_seconds: their length (s; shorter if the walker falls).
        initial_random_torque: their torques are uniform on ``[-a, a]`` N m, ``a`` this
            value (at most the actuator's 20 N m; ``PILCOConfig.random_action_scale``).
        initial_random_hold_seconds: each random torque is held this long (s, rounded to
            control periods; 0: a new torque every period). ``PILCOConfig.random_action_hold``.
        initial_mean: ``mu_0`` in the env's coordinates (left leg in stance, where both
            coordinate systems agree).
        initial_var: ``Sigma_0 = initial_var * I``.
        search_initial_var: the variance of ``p(x_0)`` in the policy search's objective
            only (0: ``initial_var``); the env's starts, the random rollouts and the
            success test keep ``initial_var``. A wider start asks the search for a
            policy whose walk survives the spread, not only the one trial it has seen.
            It is the learner's ``search_initial_state``; the predictions recorded
            before each trial (the learning curve) keep ``initial_var``.
        search_components: with ``search_initial_var``: 0, the objective starts from the
            one Gaussian ``N(mu_0, search_initial_var I)``; ``K > 0``, from the
            equal-weight mixture of ``K`` narrow Gaussians ``N(m_k, initial_var I)``
            whose means ``m_k`` are drawn once (seeded by ``seed``) from that wide one:
            the same spread of starts, but each component's moment matching stays as
            sharp as the test start's (see :func:`search_state`).
        num_basis: RBF bases of the policy.
        policy: ``"rbf"`` (:class:`~torchpilco.policies.RBFPolicy`, the paper's network),
            ``"mirror_rbf"`` (:class:`MirrorRBFPolicy`, the same controller for either
            stance leg; left/right coordinates only) or ``"auto"``: ``"mirror_rbf"`` in
            left/right coordinates, ``"rbf"`` in stance/swing coordinates.
        policy_parametrization: ``"weights"`` (learn the basis weights) or
            ``"targets"`` (PILCO's pseudo-targets, ``w = (K + r I)^-1 t``; see
            :class:`~torchpilco.policies.RBFPolicy`); every learned value is drawn
            from a standard normal either way.
        mirror_data: in left/right coordinates, the GP also learns from every transition
            with the legs swapped (the walker's symmetry); ignored in stance/swing
            coordinates, whose state is already the same for either leg.
        height_width: ``a_h`` (rad) of the height term.
        velocity_window: ``a_v`` (rad), the leg-angle window of the velocity term.
        velocity_width: ``b`` (m/s) of the velocity term.
        target_speed: ``v*`` (m/s), the hip speed the velocity term asks for.
        velocity_weight: ``w_v``.
        velocity_term: in left/right coordinates, ``"soft_or"`` (either leg near vertical
            and moving forward at ``v*``) or ``"stance_weighted"`` (leg ``i``'s term
            counts only while the other leg is away from the vertical, by the factor
            ``1 - exp(-q_j^2 / (2 a_s^2))``: the swing leg swinging back past the vertical
            next to the stance leg earns nothing); these two are ignored in stance/swing
            coordinates. ``"hip_speed"``, in either coordinates: the state gains a fifth
            entry, ``v_hip``, the hip's mean speed up the slope over the last control
            period (its displacement over ``dt``; :func:`make_env`), which the GP
            predicts as a value (``absolute_targets``) from the state and torque and
            no GP or policy sees; the velocity term is ``1 - exp(-(v_hip - v*)^2 /
            (2 b^2))``. It rewards distance walked, which no per-state term of the
            leg angles and rates can tell apart from a fast-swinging leg.
            ``"hip_speed_upright"``: the same state, with the speed rewarded only while
            a leg is near the vertical (window ``a_v``), so that a fall forward, fast
            but with both legs far from the vertical, earns little:
            ``1 - r(v_hip) (s_l + s_r - s_l s_r)`` with ``s_i = exp(-q_i^2 / (2 a_v^2))``
            (stance/swing: ``1 - r(v_hip) s_st``).
        stance_width: ``a_s`` (rad) of ``"stance_weighted"``.
        optimizer: ``"lbfgs"``, ``"adam"`` or ``"cmaes"`` (``PILCOConfig.optimizer``:
            CMA-ES on the particle objective, with ``propagator="particles"``).
        adam_lr: Adam's learning rate.
        cmaes_generations: CMA-ES generations per optimisation.
        cmaes_popsize: CMA-ES members per generation.
        cmaes_sigma: CMA-ES's initial step size.
        policy_iterations: L-BFGS iterations (Adam steps) per optimisation.
        policy_max_evals: objective evaluations per optimisation.
        exploration: ``b`` of the objective ``E[c] + b std[c]`` per step
            (``PILCOConfig.exploration``; ``b < 0`` rewards uncertainty, 0 the paper's
            expected cost).
        warm_start: the policy each optimisation starts from: ``"last"`` or
            ``"best_trial"`` (the policy of the lowest-scoring trial so far, a fall
            costing 1 for every step left of the horizon, as in
            :func:`trajectory_cost`; :class:`~torchpilco.PILCOConfig`).
        start_states: states of the best trial so far (a fall costing 1 for every step
            left, as for ``warm_start``; or the longest, ``start_states_from``) that
            join ``p(x_0)`` in the search's objective, each as ``N(x_t,
            start_state_var I)`` (``PILCOConfig.start_states``; with
            particles, the particles are drawn from that mixture). A policy must then
            walk on from the states of its best walk, not only from the start.
        start_state_var: see ``start_states``.
        start_states_from: ``"best_trial"`` or ``"longest_trial"``, the trial whose
            states ``start_states`` takes (``PILCOConfig.start_states_from``).
        objective_models: the GPs the search's objective averages over, the current one
            and the fits of the iterations before it (``PILCOConfig.objective_models``;
            1: the current GP alone).
        trials_per_iteration: trials of each iteration's policy, each from its own
            start drawn from ``p(x_0)`` (``PILCOConfig.trials_per_iteration``; 1: PILCO).
            Every trial's seconds count as data.
        restarts: optimisation restarts per iteration (the best objective is kept), each
            from the point ``restart_from`` gives.
        restart_noise: see ``restart_from``.
        restart_from: ``"perturbed"``: the optimised policy with every parameter
            perturbed by ``N(0, restart_noise^2)``; ``"random"``: a new standard-normal
            draw of every parameter, as the first policy.
        fresh_policy_after: ``K``: a new standard-normal draw of the policy, as the
            first one, before the search after ``K`` trials in a row since its last draw
            that fell within the horizon (``PILCOConfig.fresh_policy_after``; 0: never).
        fresh_policy_data: ``"keep"`` (the GP keeps all data after a fresh draw),
            ``"new"`` (a new start: new random torques, and the GP learns from them on)
            or ``"random"`` (the GP learns from the random torques so far and the trials
            from the draw on; ``PILCOConfig.fresh_policy_data``). All interaction counts
            as data.
        fit_max_iter: GP fitting iterations.
        gp_mean: the GP's prior mean, ``"zero"`` (PILCO's) or ``"linear"``
            (``PILCOConfig.gp_mean``): far from the data the linear one goes on as the
            data's linear trend (``Delta q ~ dt dq``) instead of predicting no change.
        max_leg_angle: fall threshold of a leg's angle from the vertical (rad).
        toe_off_impulse: the trailing leg's push-off at every heel strike (N s, along the
            leg; ``walkers.compass_gait.CompassGaitParams.toe_off_impulse``): 0, the
            default, is the hip-actuated walker; Byl and Tedrake's walker, the paper's
            reference for the dynamics, also pushes off.
        double_support: the walker can come to rest on both feet
            (``walkers.compass_gait.CompassGaitParams.double_support``): a heel strike
            whose trailing foot does not lift off ends standing, and a walker rolling back
            lands on its rear foot instead of that foot passing through the slope. False, the
            default, is the paper's walker; Fig. 4's stop needs it
            (docs/compass_gait_experiment.md, *Fig. 4 on a walker that can stop*).
        guard_feature: the GP also sees the heel-strike guard at the end of the
            control period, ``g = 2 gamma - th_st - th_sw - dt (dth_st + dth_sw)``
            (in left/right coordinates the same with ``q_l, q_r``: the sum of the two
            legs' angles does not depend on which is in stance), a linear feature of
            the state (exact moments; the policy still sees the state). See
            :func:`guard_augmentation`.
        strike_input: the GP also sees whether the control period held a heel strike
            (the env's ``info["impacts"]``, a contact sensor), and the rollouts decide
            it from the guard ``2 gamma - q_1 - q_2`` at the state and at the GP's
            no-strike prediction (:class:`~torchpilco.models.events.EventGPDynamicsModel`,
            :class:`StrikeGuard`); needs ``propagator="particles"`` or
            ``"linearization"``.
        phases: a schedule of settings in one run: ``"END:KEY=VALUE KEY=VALUE; ...;
            :KEY=VALUE ..."``, phases separated by ``;``, each the last iteration it runs
            (empty for the last phase: to ``iterations``) and the fields it changes from
            this configuration. Each phase continues the last by ``branch`` (the GP is
            refitted when its inputs change) and writes into ``out/phase_K``; the run
            stops at a success when ``stop_when_solved``, and ``out`` gets the last
            phase's ``summary.json`` (with the phases added), ``learning_curve.png`` and
            ``gait.png``. See :func:`parse_phases`.
        torque_follows_swing: in left/right coordinates, keep the commanded torque on the
            swing leg through a heel strike inside a control period (as the env's
            stance/swing mode does); False: on the same physical leg (the env's left/right
            mode). See :func:`make_env`.
        test_starts: test starts for the success test (after every iteration).
        test_seconds: simulated time of a test walk (s).
        test_seed: seed of the first test start (``test_seed + i`` for the i-th).
        goal: what a successful test start does: ``"walk"`` (no fall, ``success_steps``
            heel strikes and ``success_distance`` m up the slope) or ``"stand"`` (Fig. 4's
            stop: no fall, at rest on both feet at the end with the hip at least
            ``stand_height`` high; needs ``double_support``, the walker that can rest).
            With the hip height alone as the cost (``cost="height"``), ``"stand"`` makes
            the loop's success (``solved``, ``stop_when_solved``, a study's median) the
            stop the paper reports.
        success_steps: heel strikes a successful walk needs.
        success_distance: distance up the slope a successful walk needs (m).
        stand_height: the hip height (m above the slope) a rest on both feet must keep to
            count as standing upright (Fig. 4's stop; 0.95 m: legs within about 0.3 rad of
            the vertical), so that a rest in a wide split does not.
        success_min: successful starts a successful controller needs.
        stop_when_solved: stop iterating at the first success.
        max_data_seconds: stop iterating once the data (random rollouts and trials)
            reaches this many seconds, the issue's budget of 30 s (0: no limit; a resumed
            run past it learns no further).
        max_wall_seconds: a limit on this run's wall time (s; 0: none; in a study, on
            each seed's). Before each iteration the run stops when an iteration as long as
            the last one would end past it; the outputs are then written as after any run
            (``summary.json``'s ``stopped_by_wall_time``), and ``resume`` goes on with a
            limit of its own. With ``phases``, the limit is the whole run's. What a run
            learns then depends on the machine's speed: leave it 0 for measurements.
        strip_frames: frames of the gait strip.
        torch_threads: torch intra-op threads (1 is fastest for these small problems,
            many times faster than the default on a loaded 2-core machine).
        seeds: a study instead of one run: seeds as ``"0-9"`` or ``"0,3,5"`` (empty: one
            run with ``seed``).
        backend: ``"local"`` (worker processes) or ``"ray"``, for a study.
        workers: parallel seeds of a study.
    """

    seed: int = 0
    iterations: int = 6
    propagator: str = "moment_matching"
    num_particles: int = 100
    particle_gradient: str = "reparameterization"
    fresh_random_numbers: bool = False
    out: str = "runs/compass_gait"
    recording: str = "auto"
    resume: bool = False
    branch: str = ""
    keep_checkpoints: bool = False
    progress: bool = True
    smoke: bool = False
    coordinates: str = "left_right"
    cost: str = "height_velocity"
    dt: float = 0.1
    horizon_seconds: float = 2.0
    initial_horizon_seconds: float = 0.0
    horizon_increment_seconds: float = 0.0
    trial_extra_seconds: float = 0.0
    initial_random_rollouts: int = 2
    initial_random_seconds: float = 1.0
    initial_random_torque: float = 20.0
    initial_random_hold_seconds: float = 0.0
    initial_mean: tuple[float, ...] = INITIAL_MEAN
    initial_var: float = 1e-4
    search_initial_var: float = 0.0
    search_components: int = 0
    num_basis: int = 50
    policy: str = "auto"
    policy_parametrization: str = "weights"
    mirror_data: bool = True
    height_width: float = 0.35
    velocity_window: float = 0.6
    velocity_width: float = 0.5
    target_speed: float = 1.0
    velocity_weight: float = 1.0
    velocity_term: str = "soft_or"
    stance_width: float = 0.3
    optimizer: str = "lbfgs"
    adam_lr: float = 0.01
    cmaes_generations: int = 100
    cmaes_popsize: int = 16
    cmaes_sigma: float = 0.3
    policy_iterations: int = 50
    policy_max_evals: int = 60
    exploration: float = 0.0
    warm_start: str = "last"
    start_states: int = 0
    start_state_var: float = 1e-3
    start_states_from: str = "best_trial"
    objective_models: int = 1
    trials_per_iteration: int = 1
    restarts: int = 0
    restart_noise: float = 0.3
    restart_from: str = "perturbed"
    fresh_policy_after: int = 0
    fresh_policy_data: str = "keep"
    fit_max_iter: int = 60
    gp_mean: str = "zero"
    max_leg_angle: float = math.pi / 2
    toe_off_impulse: float = 0.0
    double_support: bool = False
    guard_feature: bool = False
    strike_input: bool = False
    phases: str = ""
    torque_follows_swing: bool = True
    test_starts: int = 10
    test_seconds: float = 10.0
    test_seed: int = 10_000
    success_steps: int = 10
    success_distance: float = 3.0
    stand_height: float = 0.95
    goal: str = "walk"
    success_min: int = 9
    stop_when_solved: bool = True
    max_data_seconds: float = 0.0
    max_wall_seconds: float = 0.0
    strip_frames: int = 8
    torch_threads: int = 1
    seeds: str = ""
    backend: str = "local"
    workers: int = 2

    #: name -> settings (field -> value text, as ``--set`` takes them)
    PRESETS: ClassVar[dict[str, dict[str, str]]] = {
        "walk": WALK_PRESET,
        "strong_push": STRONG_PUSH_PRESET,
    }

    @classmethod
    def from_preset(cls, name: str, **fields: Any) -> CompassGaitConfig:
        """The configuration of preset ``name`` with ``fields`` changed.

        Args:
            name: a key of :attr:`PRESETS`, e.g. ``"walk"``.
            **fields: fields to set beyond the preset (values of the fields' types).

        Returns:
            The configuration.

        Raises:
            ValueError: an unknown preset or field.
        """
        from torchpilco.cli import parse_fields

        if name not in cls.PRESETS:
            raise ValueError(f"unknown preset {name!r}; the presets are {sorted(cls.PRESETS)}")
        return dataclasses.replace(cls(**parse_fields(cls, cls.PRESETS[name])), **fields)

    def validate(self) -> None:
        """Raise a ``ValueError`` naming the first bad field."""
        from torchpilco.experiments import PROPAGATORS

        if self.propagator not in PROPAGATORS:
            raise ValueError(f"propagator must be one of {PROPAGATORS}, got {self.propagator!r}")
        if self.particle_gradient not in GRADIENT_ESTIMATORS:
            raise ValueError(
                f"particle_gradient must be one of {GRADIENT_ESTIMATORS}, "
                f"got {self.particle_gradient!r}"
            )
        if self.coordinates not in STATE_NAMES:
            raise ValueError(
                f"coordinates must be one of {tuple(STATE_NAMES)}, got {self.coordinates!r}"
            )
        if self.optimizer == "cmaes" and self.propagator != "particles":
            raise ValueError(
                f"optimizer='cmaes' needs propagator='particles', got {self.propagator!r}"
            )
        if self.cost not in _COSTS:
            raise ValueError(f"cost must be one of {_COSTS}, got {self.cost!r}")
        if self.velocity_term not in _VELOCITY_TERMS:
            raise ValueError(
                f"velocity_term must be one of {_VELOCITY_TERMS}, got {self.velocity_term!r}"
            )
        if self.policy_parametrization not in ("weights", "targets"):
            raise ValueError(
                "policy_parametrization must be 'weights' or 'targets', got "
                f"{self.policy_parametrization!r}"
            )
        if self.policy not in ("auto", "rbf", "mirror_rbf"):
            raise ValueError(f"policy must be 'auto', 'rbf' or 'mirror_rbf', got {self.policy!r}")
        if self.coordinates != "left_right" and self.policy == "mirror_rbf":
            raise ValueError(
                "policy='mirror_rbf' needs coordinates='left_right' (the stance/swing state "
                "is already the same for either leg)"
            )
        if self.branch and self.seeds:
            raise ValueError("branch goes on from one run's checkpoint; it takes no seeds")
        if self.backend not in ("local", "ray"):
            raise ValueError(f"backend must be 'local' or 'ray', got {self.backend!r}")
        if len(self.initial_mean) != 4:
            raise ValueError(f"initial_mean must have 4 entries, got {self.initial_mean!r}")
        for name in (
            "dt",
            "horizon_seconds",
            "initial_random_seconds",
            "initial_var",
            "start_state_var",
            "height_width",
            "velocity_window",
            "velocity_width",
            "stance_width",
            "test_seconds",
            "max_leg_angle",
            "stand_height",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in (
            "iterations",
            "initial_random_rollouts",
            "num_basis",
            "test_starts",
            "objective_models",
            "trials_per_iteration",
        ):
            if not getattr(self, name) >= 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        for name in (
            "initial_horizon_seconds",
            "horizon_increment_seconds",
            "trial_extra_seconds",
            "initial_random_hold_seconds",
            "search_initial_var",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        if self.horizon_increment_seconds > 0 and self.steps(self.horizon_increment_seconds) < 1:
            raise ValueError(
                f"horizon_increment_seconds={self.horizon_increment_seconds} is less than "
                f"half a control period (dt={self.dt})"
            )
        check_mean(self.gp_mean, "gp_mean")
        a = self.initial_random_torque
        if not (isinstance(a, (int, float)) and math.isfinite(a) and 0 < a <= 20):
            raise ValueError(f"initial_random_torque must be in (0, 20] N m, got {a!r}")
        if self.velocity_weight < 0:
            raise ValueError(f"velocity_weight must be non-negative, got {self.velocity_weight}")
        for name in ("max_data_seconds", "max_wall_seconds"):
            limit = getattr(self, name)
            if not (math.isfinite(limit) and limit >= 0):
                raise ValueError(f"{name} must be finite and >= 0 (0: no limit), got {limit}")
        if self.goal not in ("walk", "stand"):
            raise ValueError(f"goal must be 'walk' or 'stand', got {self.goal!r}")
        if self.goal == "stand" and not self.double_support:
            raise ValueError(
                "goal='stand' needs double_support=true: without it the walker cannot rest"
            )
        if not 1 <= self.success_min <= self.test_starts:
            raise ValueError(
                f"success_min must be in [1, test_starts={self.test_starts}], "
                f"got {self.success_min}"
            )
        if self.search_components < 0:
            raise ValueError(
                f"search_components must be non-negative, got {self.search_components}"
            )
        if self.search_components and not self.search_initial_var:
            raise ValueError(
                "search_components needs search_initial_var > 0 (the spread of the means)"
            )
        if self.search_components and self.propagator == "particles":
            raise ValueError(
                "search_components > 0 needs propagator 'moment_matching' or 'linearization' "
                "(for particles, search_initial_var alone spreads the starts)"
            )
        if self.start_states < 0:
            raise ValueError(f"start_states must be non-negative, got {self.start_states}")
        from torchpilco.pilco import check_restart_from, check_start_states_from

        check_start_states_from(self.start_states_from)
        check_restart_from(self.restart_from)
        if self.strike_input and self.propagator == "moment_matching":
            raise ValueError(
                "strike_input needs propagator 'particles' or 'linearization' (the strike "
                "is a step function of the state, which moment matching cannot propagate)"
            )
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        if self.seeds:
            parse_seeds(self.seeds)
        if self.phases:
            parse_phases(self)

    def effective(self) -> CompassGaitConfig:
        """The configuration that actually runs: ``smoke`` shrinks every expensive part."""
        if not self.smoke:
            return self
        return dataclasses.replace(
            self,
            iterations=min(self.iterations, 2),
            horizon_seconds=min(self.horizon_seconds, 0.3),
            initial_horizon_seconds=min(self.initial_horizon_seconds, 0.2),
            initial_random_rollouts=1,
            initial_random_seconds=min(self.initial_random_seconds, 0.3),
            num_basis=min(self.num_basis, 10),
            num_particles=min(self.num_particles, 20),
            policy_iterations=2,
            policy_max_evals=3,
            cmaes_generations=min(self.cmaes_generations, 2),
            restarts=0,
            fit_max_iter=5,
            test_starts=min(self.test_starts, 2),
            test_seconds=min(self.test_seconds, 0.5),
            success_min=min(self.success_min, min(self.test_starts, 2)),
            strip_frames=min(self.strip_frames, 2),
        )

    def steps(self, seconds: float) -> int:
        """``seconds`` in control periods (rounded)."""
        return int(round(seconds / self.dt))

    @property
    def horizon(self) -> int:
        """``T``, steps per trial and prediction."""
        return max(1, self.steps(self.horizon_seconds))

    @property
    def hip_speed(self) -> bool:
        """Whether the state has the fifth entry ``v_hip`` (``velocity_term="hip_speed"``
        or ``"hip_speed_upright"``)."""
        return self.velocity_term in ("hip_speed", "hip_speed_upright")

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the learner's state entries."""
        names = STATE_NAMES[self.coordinates]
        return (*names, HIP_SPEED_NAME) if self.hip_speed else names


#: fields a phase of ``CompassGaitConfig.phases`` may not change (they name the run)
_RUN_FIELDS = ("out", "branch", "resume", "seeds", "backend", "workers", "phases", "iterations",
               "max_wall_seconds")  # fmt: skip


def parse_phases(config: CompassGaitConfig) -> list[tuple[int, CompassGaitConfig]]:
    """The phases of ``config.phases``: ``(last iteration, settings)`` per phase.

    ``"3:search_components=5 horizon_seconds=3; 5:warm_start=best_trial;
    :propagator=particles strike_input=true"`` is three phases: iterations 1-3 with the
    first settings, 4-5 with the second, then to ``config.iterations`` with the third,
    each phase's settings those of ``config`` with its own changes (values as for
    ``--set``).

    Returns:
        The phases in order, their configurations validated (with ``phases=""``).

    Raises:
        ValueError: a phase that does not parse, names an unknown field or one of
            :data:`_RUN_FIELDS`, an end that does not grow, an empty end before the
            last phase, or a phase whose settings do not validate (named by number).
    """
    from torchpilco.cli import parse_fields

    parts = [p.strip() for p in config.phases.split(";") if p.strip()]
    if not parts:
        raise ValueError(f"phases: no phase in {config.phases!r}")
    out: list[tuple[int, CompassGaitConfig]] = []
    last = 0
    for k, part in enumerate(parts, 1):
        end_text, sep, body = part.partition(":")
        if not sep:
            raise ValueError(f"phase {k} ({part!r}) must look like 'END:KEY=VALUE ...'")
        if end_text.strip():
            try:
                end = int(end_text)
            except ValueError:
                raise ValueError(f"phase {k}: end {end_text!r} is not an integer") from None
        elif k == len(parts):
            end = config.iterations
        else:
            raise ValueError(f"phase {k}: only the last phase may leave its end empty")
        if end <= last:
            raise ValueError(f"phase {k} ends at iteration {end}, not after {last}")
        texts: dict[str, str] = {}
        for item in body.split():
            key, eq, text = item.partition("=")
            if not eq:
                raise ValueError(f"phase {k}: expected KEY=VALUE, got {item!r}")
            if key in _RUN_FIELDS:
                raise ValueError(f"phase {k}: {key!r} belongs to the whole run, not a phase")
            texts[key] = text
        try:
            values = parse_fields(CompassGaitConfig, texts, flag="")
        except ValueError as err:
            raise ValueError(f"phase {k}: {err}") from None
        phase = dataclasses.replace(config, phases="", iterations=end, **values)
        try:
            phase.validate()
        except ValueError as err:
            raise ValueError(f"phase {k}: {err}") from None
        out.append((end, phase))
        last = end
    return out


def _run_phases(config: CompassGaitConfig) -> ExperimentResult:
    """:func:`run` for a configuration with ``phases``: each phase a branch of the last."""
    import shutil

    from torchpilco.pilco import CHECKPOINT_FILE

    phases = parse_phases(config)
    os.makedirs(config.out, exist_ok=True)
    write_json(os.path.join(config.out, "config.json"), dataclasses.asdict(config))
    source = config.branch
    result: ExperimentResult | None = None
    done: list[dict[str, Any]] = []
    out = config.out
    t_start = time.perf_counter()
    for k, (end, phase) in enumerate(phases, 1):
        out = os.path.join(config.out, f"phase_{k}")
        logger.info("phase %d of %d: to iteration %d, in %s", k, len(phases), end, out)
        wall = config.max_wall_seconds
        if wall > 0:  # the phases share the run's limit (at least 1 ms: 0 is no limit)
            wall = max(wall - (time.perf_counter() - t_start), 1e-3)
        cfg = dataclasses.replace(phase, out=out, branch=source, max_wall_seconds=wall)
        res = run(cfg)
        assert isinstance(res, ExperimentResult)
        result = res
        done.append({"phase": k, "end": end, "out": out, "solved": res.solved})
        if (
            (res.solved and config.stop_when_solved)
            or _over_budget(config, res.learner)
            or res.summary["stopped_by_wall_time"]
        ):
            break
        source = os.path.join(out, CHECKPOINT_FILE)
    assert result is not None
    # the last phase's outputs are the run's (its records hold every phase's iterations)
    for name in ("learning_curve.png", "gait.png"):
        path = os.path.join(out, name)
        if os.path.exists(path):
            shutil.copyfile(path, os.path.join(config.out, name))
    result.summary["phases"] = done
    write_json(os.path.join(config.out, "summary.json"), result.summary)
    return result


def parse_seeds(text: str | Sequence[int]) -> list[int]:
    """Seeds from ``"0-9"``, ``"0,3,5"``, ``"0-2,7"`` or a sequence of ints.

    Returns:
        The seeds in the given order, without repeats.
    """
    if not isinstance(text, str):
        seeds = [int(s) for s in text]
    else:
        seeds = []
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            lo, sep, hi = part.partition("-")
            try:
                if sep:
                    a, b = int(lo), int(hi)
                    if b < a:
                        raise ValueError
                    seeds += list(range(a, b + 1))
                else:
                    seeds.append(int(part))
            except ValueError:
                raise ValueError(f"seeds must look like '0-9' or '0,3,5', got {text!r}") from None
    out = list(dict.fromkeys(seeds))
    if not out:
        raise ValueError(f"no seeds in {text!r}")
    if any(s < 0 for s in out):
        raise ValueError(f"seeds must be non-negative, got {out}")
    return out


def _make_propagator(config: CompassGaitConfig):
    return make_propagator(
        config.propagator,
        config.num_particles,
        config.seed,
        config.particle_gradient,
        config.fresh_random_numbers,
    )


# ----------------------------------------------------------------------------------------
# environment, cost, policy, learner
# ----------------------------------------------------------------------------------------
#: the leg swap ``P`` of a left/right state ``[q_l, q_r, dq_l, dq_r]``
MIRROR = (1, 0, 3, 2)


class MirrorRBFPolicy(Policy):
    """An RBF policy that is the same controller for either stance leg.

    The walker is mirror symmetric: swapping the legs, ``x -> P x``, and the sign of
    the hip torque gives the same dynamics. This network has ``M`` learned bases
    ``(c_i, w_i)`` and their mirror images ``(P c_i, -w_i)``:

        u' = sum_i w_i [phi(x; c_i) - phi(x; P c_i)],   u = u_max (9 sin u' + sin 3u') / 8

    with shared axis-aligned widths tied across the legs (one for the two angles, one
    for the two rates), so ``pi(P x) = -pi(x)`` exactly: what it learns while one leg
    is in stance applies when the other one is. It is an RBF network of ``2 M`` bases
    with tied parameters, so its moments under a Gaussian state are the exact ones of
    :class:`~torchpilco.policies.RBFPolicy` (math.md Sec. 2). Parameters:
    ``M * 4 + M + 2`` (252 for ``M = 50``), drawn from a standard normal.

    With ``parametrization="targets"`` the learned values are pseudo-targets ``t_i``
    (the torque before saturation near ``c_i``, ``-t_i`` near ``P c_i``) and the ``2 M``
    weights are ``(K + r I)^-1 [t; -t]`` (PILCO's ``congp``; the mirror symmetry is
    kept, as ``K`` commutes with the swap of the two halves).

    Args:
        num_basis: ``M``.
        max_action: the torque bound (N m).
        generator: random-number generator of the initialisation.
        parametrization: ``"weights"`` or ``"targets"``.
        noise_ratio: ``r`` (``"targets"`` only).
    """

    def __init__(
        self,
        num_basis: int,
        max_action: float = 20.0,
        generator: torch.Generator | None = None,
        parametrization: str = "weights",
        noise_ratio: float = 1e-4,
    ) -> None:
        if isinstance(num_basis, bool) or not isinstance(num_basis, int) or num_basis < 1:
            raise ValueError(f"num_basis must be a positive int, got {num_basis!r}")
        if parametrization not in ("weights", "targets"):
            raise ValueError(
                f"parametrization must be 'weights' or 'targets', got {parametrization!r}"
            )
        super().__init__(4, 1)
        self.num_basis = num_basis
        self.max_action = float(max_action)
        self.parametrization = parametrization
        self.noise_ratio = float(noise_ratio)
        self.centres = nn.Parameter(torch.empty(num_basis, 4))
        self.log_lengthscales = nn.Parameter(torch.empty(2))
        values = nn.Parameter(torch.empty(num_basis, 1))
        if parametrization == "weights":
            self.weights = values
        else:
            self.targets = values
        self.init_random(generator)

    def init_random(self, generator: torch.Generator | None = None) -> None:
        """Every parameter from a standard normal (the paper's initialisation)."""
        with torch.no_grad():
            for p in (self.centres, self.log_lengthscales, self._values):
                p.normal_(generator=generator)

    def init_from_states(
        self,
        states: Gaussian | torch.Tensor,
        generator: torch.Generator | None = None,
        weight_std: float = 0.1,
        lengthscales: float | Sequence[float] = 1.0,
    ) -> None:
        """Place the ``M`` learned centres on states; small random weights (or targets).

        What :class:`PILCO` uses to re-initialise a policy whose gradient vanished.

        Args:
            states: a Gaussian over the state (mean `4`) to sample the centres from, or
                `n x 4` states to pick them from (:func:`~torchpilco.policies.rbf.draw_states`).
            generator: random-number generator.
            weight_std: the weights (targets) are drawn from ``N(0, weight_std^2)``.
            lengthscales: the widths (scalar, or ``[angles, rates]``).
        """
        ref = self.centres
        x = draw_states(states, self.num_basis, 4, generator).to(ref)
        ell = torch.as_tensor(lengthscales, dtype=ref.dtype).expand(2)
        if (ell <= 0).any() or not torch.isfinite(ell).all():
            raise ValueError(f"lengthscales must be positive, got {ell.tolist()}")
        with torch.no_grad():
            self.centres.copy_(x)
            self.log_lengthscales.copy_(ell.log())
            self._values.normal_(0.0, weight_std, generator=generator)

    @property
    def _values(self) -> torch.Tensor:
        """The learned `M x 1` values: ``weights`` or ``targets``."""
        return self.weights if self.parametrization == "weights" else self.targets

    def _full(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """All ``2 M`` centres `2M x 4`, weights `2M x 1` and inverse squared widths `4`."""
        c = torch.cat([self.centres, self.centres[:, list(MIRROR)]], 0)
        ll = self.log_lengthscales
        inv_l2 = torch.exp(-2.0 * torch.stack([ll[0], ll[0], ll[1], ll[1]]))
        if self.parametrization == "weights":
            w = torch.cat([self.weights, -self.weights], 0)
        else:
            t = torch.cat([self.targets, -self.targets], 0)
            w = pseudo_target_weights(c, inv_l2, t, self.noise_ratio)
        return c, w, inv_l2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Torques `... x 1` for states `... x 4`."""
        if not isinstance(x, torch.Tensor) or x.shape[-1] != 4:
            raise ValueError("MirrorRBFPolicy expects `... x 4` states")
        c, w, inv_l2 = self._full()
        d2 = (((x.unsqueeze(-2) - c) ** 2) * inv_l2).sum(-1)
        return saturate_points(torch.exp(-0.5 * d2) @ w, self.max_action)

    def predict(self, x):
        """Exact moments of the torque for a Gaussian state (mean `... x 4`, a batch vectorised)."""
        c, w, inv_l2 = self._full()
        mean, cov, T = rbf_moments(x.mean, x.cov, c, w, inv_l2)
        return saturate(Prediction(mean, cov, x.cov @ T), self.max_action)


def _swing_torque_wrapper_class():
    import gymnasium

    from walkers.compass_gait import left_right_to_stance_swing

    class LeftRightSwingTorque(gymnasium.Wrapper):
        """Left/right observations, with the commanded torque following the swing leg.

        Wraps a ``CompassGaitEnv(coordinates="stance_swing")``: observations are the
        paper's ``[q_l, q_r, dq_l, dq_r]`` (``info["state_left_right"]``) and the action
        is the left/right torque ``u`` (``+u`` on the right leg at the start of the
        period, as in the env's own left/right mode). The difference from that mode is at
        a heel strike inside a control period: the env's left/right mode keeps the torque
        on the same physical leg (a motor fixed between the legs), this wrapper keeps it
        on the swing leg (the new swing leg gets the torque the old one had), like the
        env's stance/swing mode. Both coordinate systems then have the same physics and
        differ only in the state the learner sees.

        Args:
            env: a stance/swing ``CompassGaitEnv``.
        """

        def __init__(self, env) -> None:
            super().__init__(env)
            if env.unwrapped.coordinates != "stance_swing":
                raise ValueError("LeftRightSwingTorque wraps a stance/swing CompassGaitEnv")
            self.dt = env.unwrapped.dt
            self.params = env.unwrapped.params
            self.coordinates = "left_right"
            self._stance = "left"

        def reset(self, *, seed=None, options=None):
            options = None if options is None else dict(options)
            if options is not None and options.get("state") is not None:
                stance = options.get("stance", "left")
                options["state"] = left_right_to_stance_swing(options["state"], stance)
            _, info = self.env.reset(seed=seed, options=options)
            self._stance = info["stance"]
            return np.asarray(info["state_left_right"], dtype=np.float64), info

        def step(self, action):
            a = np.asarray(action, dtype=np.float64).reshape(-1)
            u = a if self._stance == "left" else -a
            _, reward, terminated, truncated, info = self.env.step(u)
            self._stance = info["stance"]
            obs = np.asarray(info["state_left_right"], dtype=np.float64)
            return obs, reward, terminated, truncated, info

    return LeftRightSwingTorque


def _hip_speed_wrapper_class():
    import gymnasium

    class HipSpeedObservation(gymnasium.Wrapper):
        """Observations ``[x; v_hip]``: the state and the hip's mean speed up the slope
        over the last control period, ``(s_hip(t) - s_hip(t - dt)) / dt`` (m/s).

        At a reset ``v_hip`` is the hip's instantaneous speed up the slope (1.41 m/s at
        the experiment's initial mean; :func:`initial_state`). Actions pass through.

        Args:
            env: an environment of :func:`make_env` (a compass gait walker or its
                left/right wrapper).
        """

        def __init__(self, env) -> None:
            super().__init__(env)
            self.dt = float(env.dt)
            self.params = env.params
            self.coordinates = env.coordinates
            # the hip moves at most l times the leg rates' bound
            bound = float(env.params.l * env.observation_space.high[2])
            low = np.append(env.observation_space.low, -bound)
            high = np.append(env.observation_space.high, bound)
            self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float64)
            self._distance = 0.0

        def reset(self, *, seed=None, options=None):
            obs, info = self.env.reset(seed=seed, options=options)
            self._distance = float(info["distance"])
            return self._observe(obs, float(info["hip_velocity_slope"][0])), info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            speed = (float(info["distance"]) - self._distance) / self.dt
            self._distance = float(info["distance"])
            return self._observe(obs, speed), reward, terminated, truncated, info

        @staticmethod
        def _observe(obs, speed: float) -> np.ndarray:
            return np.append(np.asarray(obs, dtype=np.float64), speed)

    return HipSpeedObservation


def make_env(config: CompassGaitConfig, **kwargs: Any):
    """The walker of a config: 1 degree uphill, ``dt``, its coordinates and ``p(x_0)``.

    With ``coordinates="left_right"`` and ``torque_follows_swing`` (the default) the env
    is a stance/swing :class:`~walkers.compass_gait.CompassGaitEnv` seen through a
    wrapper with left/right observations and actions whose torque stays on the swing
    leg through a heel strike (``LeftRightSwingTorque``); without
    ``torque_follows_swing`` it is the env's own left/right mode (the torque stays on
    the same physical leg).

    Args:
        config: the configuration.
        **kwargs: more :class:`~walkers.compass_gait.CompassGaitEnv` arguments.

    With ``velocity_term="hip_speed"`` the observation gains ``v_hip``, the hip's mean
    speed up the slope over the last control period (``HipSpeedObservation``).

    Returns:
        The environment (observation `4` in ``config.coordinates``, `5` with ``v_hip``;
        action `1` in N m).
    """
    from walkers.compass_gait import CompassGaitEnv, CompassGaitParams

    params = CompassGaitParams(
        max_leg_angle=float(config.max_leg_angle),
        toe_off_impulse=float(config.toe_off_impulse),
        double_support=bool(config.double_support),
    )
    wrap = config.coordinates == "left_right" and config.torque_follows_swing
    env = CompassGaitEnv(
        params,
        dt=config.dt,
        coordinates="stance_swing" if wrap else config.coordinates,
        initial_mean=np.asarray(config.initial_mean, dtype=np.float64),
        initial_cov=config.initial_var * np.eye(4),
        **kwargs,
    )
    env = _swing_torque_wrapper_class()(env) if wrap else env
    return _hip_speed_wrapper_class()(env) if config.hip_speed else env


def make_cost(config: CompassGaitConfig, leg_length: float = 1.0):
    """The immediate cost of a config (module docstring, *The cost*).

    Args:
        config: the configuration (``coordinates``, ``cost`` and the widths).
        leg_length: ``l`` (m), converts leg rates to hip speeds.

    Returns:
        A :class:`~torchpilco.costs.Cost` of the `4`-dim state (`5` with ``v_hip``),
        values in ``[0, 1]``, with exact ``E[c]`` and ``var[c]`` under a Gaussian state.
    """
    from torchpilco.costs import ConstantCost, SaturatingCost

    dtype = torch.get_default_dtype()
    wh = 1.0 / config.height_width**2
    wq = 1.0 / config.velocity_window**2
    # (l dq - v*)^2 / b^2 = (dq - v*/l)^2 / (b/l)^2
    wv = (leg_length / config.velocity_width) ** 2
    w_target = config.target_speed / leg_length

    def sat(target, weight, dims):
        return SaturatingCost(
            torch.tensor(target, dtype=dtype), torch.tensor(weight, dtype=dtype), dims=dims
        )

    if config.coordinates == "stance_swing":
        c_h = sat([0.0], [wh], [0])
        c_v = sat([0.0, w_target], [wq, wv], [0, 2])
    else:
        # (1 - e_l)(1 - e_r) = (1 - e_l) + (1 - e_r) - (1 - e_l e_r)
        c_h = sat([0.0], [wh], [0]) + sat([0.0], [wh], [1]) - sat([0.0, 0.0], [wh, wh], [0, 1])
        if config.velocity_term == "soft_or":
            c_v = (
                sat([0.0, w_target], [wq, wv], [0, 2])
                + sat([0.0, w_target], [wq, wv], [1, 3])
                - sat([0.0, 0.0, w_target, w_target], [wq, wq, wv, wv], [0, 1, 2, 3])
            )
        elif config.velocity_term == "stance_weighted":
            # c_v = 1 - r_l (1 - s_r) - r_r (1 - s_l), s_j = exp(-q_j^2 / (2 a_s^2)); with
            # S = 1 - (a Gaussian): r_i = 1 - S_ri, r_i s_j = 1 - S_ri,sj, so
            # c_v = 1 + S_rl - S_rl,sr + S_rr - S_rr,sl (each S a saturating cost)
            ws = 1.0 / config.stance_width**2
            c_v = (
                ConstantCost(1.0)
                + sat([0.0, w_target], [wq, wv], [0, 2])
                - sat([0.0, 0.0, w_target], [wq, ws, wv], [0, 1, 2])
                + sat([0.0, w_target], [wq, wv], [1, 3])
                - sat([0.0, 0.0, w_target], [ws, wq, wv], [0, 1, 3])
            )
    if config.hip_speed:
        # v_hip is the hip's speed itself (m/s): b and v* apply to it directly
        v_star, wb = config.target_speed, 1.0 / config.velocity_width**2
        if config.velocity_term == "hip_speed":
            c_v = sat([v_star], [wb], [4])
        elif config.coordinates == "stance_swing":
            c_v = sat([0.0, v_star], [wq, wb], [0, 4])
        else:
            # 1 - r (s_l + s_r - s_l s_r) = S[r s_l] + S[r s_r] - S[r s_l s_r], S[g] = 1 - g
            c_v = (
                sat([0.0, v_star], [wq, wb], [0, 4])
                + sat([0.0, v_star], [wq, wb], [1, 4])
                - sat([0.0, 0.0, v_star], [wq, wq, wb], [0, 1, 4])
            )
    if config.cost == "height":
        return 1.0 * c_h
    w = float(config.velocity_weight)
    return (1.0 / (1.0 + w)) * c_h + (w / (1.0 + w)) * c_v


def make_policy(config: CompassGaitConfig):
    """The policy: ``num_basis`` RBF bases on the raw state, 20 N m, standard-normal init.

    ``policy="rbf"``: :class:`~torchpilco.policies.RBFPolicy` (the paper's network);
    ``policy="mirror_rbf"``: :class:`MirrorRBFPolicy` (left/right coordinates only).
    """
    from torchpilco.policies import RBFPolicy

    g = torch.Generator().manual_seed(int(config.seed))
    kind = config.policy
    if kind == "auto":
        kind = "mirror_rbf" if config.coordinates == "left_right" else "rbf"
    par = config.policy_parametrization
    if kind == "mirror_rbf":
        return MirrorRBFPolicy(config.num_basis, 20.0, generator=g, parametrization=par).to(
            torch.float64
        )
    return RBFPolicy(4, 1, config.num_basis, 20.0, generator=g, parametrization=par).to(
        torch.float64
    )


def _mirror_learner_class():
    from torchpilco.pilco import PILCO

    class MirrorDataPILCO(PILCO):
        """PILCO whose GP also sees every transition mirrored (legs swapped, torque negated).

        ``(x, u, Delta) -> (P x, -u, P Delta)`` is exact for the symmetric walker in
        left/right coordinates; it doubles the GP's training set, not the interaction
        time (``data_seconds`` counts the real transitions only).
        """

        def dataset(self):
            X, Y = super().dataset()
            # the legs swap; any further entries (v_hip, g, a strike) are the same for
            # either leg; the torque changes sign
            P = self.aug_dim
            F = self.gp_input_dim - self.action_dim
            idx = list(MIRROR) + list(range(4, P))
            Xm = torch.cat([X[:, idx], X[:, P:F], -X[:, F:]], -1)
            return torch.cat([X, Xm]), torch.cat([Y, Y[:, idx[: Y.shape[1]]]])

    return MirrorDataPILCO


def make_learner(config: CompassGaitConfig):
    """The :class:`~torchpilco.PILCO` learner of a config (env, policy, cost, propagator)."""
    from torchpilco.models.gp_dynamics import FitConfig
    from torchpilco.pilco import PILCO, PILCOConfig

    cfg = config.effective()
    cfg.validate()
    dtype = torch.float64
    env = make_env(cfg)
    x0 = initial_state(cfg, env.params)  # the trials' start, for the predictions
    search_x0 = search_state(cfg, env.params) if cfg.search_initial_var else None
    prop = _make_propagator(cfg)
    pcfg = PILCOConfig(
        seed=cfg.seed,
        dt=cfg.dt,
        initial_rollouts=cfg.initial_random_rollouts,
        initial_rollout_steps=max(1, cfg.steps(cfg.initial_random_seconds)),
        random_action_scale=cfg.initial_random_torque / env.params.max_torque,
        random_action_hold=max(1, cfg.steps(cfg.initial_random_hold_seconds)),
        optimizer=cfg.optimizer,
        adam_lr=cfg.adam_lr,
        cmaes_generations=cfg.cmaes_generations,
        cmaes_popsize=cfg.cmaes_popsize,
        cmaes_sigma=cfg.cmaes_sigma,
        keep=optimizer_keep(prop),
        exploration=cfg.exploration,
        initial_horizon=(
            max(1, cfg.steps(cfg.initial_horizon_seconds))
            if cfg.initial_horizon_seconds > 0
            else None
        ),
        horizon_increment=cfg.steps(cfg.horizon_increment_seconds),
        trial_extra_steps=cfg.steps(cfg.trial_extra_seconds),
        policy_iterations=cfg.policy_iterations,
        policy_max_evals=cfg.policy_max_evals,
        warm_start=cfg.warm_start,
        start_states=cfg.start_states,
        start_state_var=cfg.start_state_var,
        start_states_from=cfg.start_states_from,
        objective_models=cfg.objective_models,
        trials_per_iteration=cfg.trials_per_iteration,
        termination_cost=1.0,  # a fall: lying on the ground (trajectory_cost)
        restarts=cfg.restarts,
        restart_noise=cfg.restart_noise,
        restart_from=cfg.restart_from,
        fresh_policy_after=cfg.fresh_policy_after,
        fresh_policy_data=cfg.fresh_policy_data,
        fit=FitConfig(max_iter=cfg.fit_max_iter),
        gp_mean=cfg.gp_mean,
        progress=cfg.progress,
        keep_checkpoints=cfg.keep_checkpoints,
        info_state_key=None,
        # the strikes are recorded always (a run can be branched into strike_input)
        event_key="impacts",
    )
    mirror = cfg.mirror_data and cfg.coordinates == "left_right"
    cls = _mirror_learner_class() if mirror else PILCO
    hip = cfg.hip_speed
    D = 5 if hip else 4
    guard = guard_augmentation(env.params.gamma, cfg.dt, D) if cfg.guard_feature else None
    # with v_hip, no GP and not the policy sees it (the walker's dynamics do not depend
    # on it); its GP predicts its next value from [x_1..4; u], of z = [x; u] (with the
    # guard [x_1..4; g; u], of z = [x; g; u])
    # (with strike_input [z; e; u]: e at P, u at P + 1)
    gp_inputs = None
    if hip:
        P = D + int(guard is not None)
        gp_inputs = [0, 1, 2, 3, *range(5, P + 1 + int(cfg.strike_input))]
    return cls(
        env,
        make_policy(cfg),
        make_cost(cfg, env.params.l).to(dtype),
        prop,
        horizon=cfg.horizon,
        initial_state=x0,
        config=pcfg,
        augment=guard,
        policy_dims=[0, 1, 2, 3] if guard is not None or hip else None,
        features=gp_inputs,
        absolute_targets=[4] if hip else (),
        search_initial_state=search_x0,
        event_guard=StrikeGuard(env.params.gamma) if cfg.strike_input else None,
    )


def search_state(config: CompassGaitConfig, params=None):
    """``p(x_0)`` of the policy search's objective (``search_initial_var``).

    Args:
        config: the configuration.
        params: the walker's parameters (default: those of :func:`make_env`).

    Returns:
        :func:`initial_state` without ``search_initial_var``; with it and
        ``search_components = 0``, the same with ``initial_var = search_initial_var``;
        with ``K = search_components``, a mixture (mean `K x D`): component ``k`` is
        :func:`initial_state` at the mean ``m_k ~ N(mu_0, search_initial_var I)``
        (drawn with ``numpy.random.default_rng(seed)``) with ``initial_var``.
    """
    wide = config.search_initial_var
    if not wide:
        return initial_state(config, params)
    if not config.search_components:
        return initial_state(dataclasses.replace(config, initial_var=wide), params)
    if params is None and config.hip_speed:  # once, not once per component
        params = make_env(config).params
    rng = np.random.default_rng(config.seed)
    mu = np.asarray(config.initial_mean, dtype=np.float64)
    means = rng.multivariate_normal(mu, wide * np.eye(4), size=config.search_components)
    parts = [
        initial_state(dataclasses.replace(config, initial_mean=tuple(map(float, m))), params)
        for m in means
    ]
    return Gaussian(torch.stack([p.mean for p in parts]), torch.stack([p.cov for p in parts]))


def initial_state(config: CompassGaitConfig, params=None):
    """``p(x_0) = N(mu_0, initial_var I)`` in the learner's coordinates.

    With ``velocity_term="hip_speed"`` the fifth entry is the hip's speed up the slope
    at the start, ``v = l dq_l cos(q_l - gamma)`` (the left leg in stance), what the
    env's first observation reports; its moments are those of the linearisation at
    ``mu_0`` (the spread is 0.01 rad/s, over which ``v`` is linear to about 1e-4).

    Args:
        config: the configuration.
        params: the walker's :class:`~walkers.compass_gait.CompassGaitParams` (default:
            those of :func:`make_env`).

    Returns:
        A Gaussian with mean `4` (`5` with ``v_hip``).
    """
    from walkers.compass_gait import hip_kinematics

    dtype = torch.float64
    x0 = Gaussian(
        torch.tensor(config.initial_mean, dtype=dtype),
        config.initial_var * torch.eye(4, dtype=dtype),
    )
    if not config.hip_speed:
        return x0
    if params is None:
        params = make_env(config).params
    mu = np.asarray(config.initial_mean, dtype=np.float64)
    v = float(hip_kinematics(mu, params)["velocity_slope"][0])
    # dv/dx of v = l dq_l cos(q_l - gamma) at mu_0
    rel = mu[0] - params.gamma
    J = torch.tensor(
        [-params.l * mu[2] * math.sin(rel), 0.0, params.l * math.cos(rel), 0.0], dtype=dtype
    )
    SJ = x0.cov @ J
    v_pred = Prediction(torch.tensor([v], dtype=dtype), (J @ SJ).reshape(1, 1), SJ[:, None])
    return x0.joint(v_pred)


def guard_augmentation(gamma: float, dt: float, state_dim: int = 4):
    """``z = [x; g]``, with the heel-strike guard at the end of the control period.

    ``g = 2 gamma - th_st - th_sw - dt (dth_st + dth_sw)``: the first-order guess of
    ``2 gamma - th_st - th_sw`` (zero where the legs meet the slope together, a heel
    strike) one control period ahead, so a strike falls into the period about where
    ``g`` changes sign. With the raw state as its inputs an axis-aligned ARD kernel
    sees that boundary as a diagonal through all four dimensions and smooths the
    strike's jump (the swap of the legs) into its neighbourhood, predicting partial
    strikes that the walker cannot make; with ``g`` as a fifth input the GP's
    predictions away from its data are less exploitable (measured in
    docs/compass_gait_history.md, *Model bias under the strongest search*; the
    one-step error on the data is unchanged). The map is linear, so ``p(z)`` is exact
    for a Gaussian state. Left/right states ``[q_l, q_r, dq_l, dq_r]`` give the same
    ``g`` with ``q_l + q_r = th_st + th_sw`` (the labels swap, the sum does not), so it
    serves both coordinates and the mirrored data alike.

    Args:
        gamma: the slope angle of :mod:`walkers.compass_gait` (rad, positive downhill;
            the experiment's 1 degree uphill is ``-pi/180``).
        dt: the control period (s).
        state_dim: ``D``, the state's dimension: the four angles and rates first, then
            any entries ``g`` does not depend on (the hip's speed: 5).

    Returns:
        A :class:`~torchpilco.features.augmentation.FeatureAugmentation` (`D -> D + 1`).
    """
    from torchpilco.features import LinearFeatures
    from torchpilco.features.augmentation import FeatureAugmentation

    if state_dim < 4:
        raise ValueError(f"state_dim must be at least 4 (angles and rates), got {state_dim}")
    dtype = torch.float64
    A = torch.zeros(1, state_dim, dtype=dtype)
    A[0, :4] = torch.tensor([-1.0, -1.0, -dt, -dt], dtype=dtype)
    return FeatureAugmentation(
        state_dim, LinearFeatures(A, torch.tensor([2.0 * gamma], dtype=dtype))
    )


class StrikeGuard:
    """The heel-strike guard ``g(x) = 2 gamma - x_1 - x_2``: zero where both feet touch
    the slope.

    The guard of :class:`~torchpilco.models.events.EventGPDynamicsModel` with
    ``strike_input`` (a function object, which pickles for the study's worker processes
    where a closure would not): a strike ends a control period where ``g`` goes from
    positive to non-positive (the legs also pass ``g = 0`` at mid-swing, the other way,
    where the swing foot scuffs through the ground unmodelled). ``x_1 + x_2`` is
    ``th_st + th_sw`` in stance/swing coordinates and ``q_l + q_r`` in left/right ones.

    Args:
        gamma: the slope angle of :mod:`walkers.compass_gait` (rad, positive downhill).
    """

    def __init__(self, gamma: float) -> None:
        self.gamma = float(gamma)

    def __call__(self, x: Tensor) -> Tensor:
        """`... x D` states to `...` guard values."""
        return 2.0 * self.gamma - x[..., 0] - x[..., 1]

    def __repr__(self) -> str:
        return f"StrikeGuard(gamma={self.gamma!r})"


# ----------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------
def reference_controller(state_stance_swing: np.ndarray) -> float:
    """A hand-made uphill walker (found by a cross-entropy search over its 5 numbers).

    While the stance leg is more than 0.26 rad behind the vertical, push the swing leg
    forward with 12.5 N m; after that, a PD law holds the swing leg 0.41 rad ahead:
    ``u = clip(130.2 (-0.41 - th_sw) - 5.57 dth_sw, -20, 20)``. With the torque on the
    swing leg through heel strikes it walks 17 steps and 3.1-3.5 m up the slope in 10 s
    from 9 of the 10 test starts (seeds 10000-10009) drawn from ``p(x_0)``: the issue's
    success is possible from :data:`INITIAL_MEAN`.

    Args:
        state_stance_swing: `4` ``[th_st, th_sw, dth_st, dth_sw]``.

    Returns:
        The hip torque on the swing leg (N m).
    """
    th_st, th_sw, _, d_sw = (float(v) for v in state_stance_swing)
    if th_st < -0.2612:
        return -12.4644
    return float(np.clip(130.192 * (-0.4099 - th_sw) - 5.5706 * d_sw, -20.0, 20.0))


def _policy_fn(learner) -> Callable[[np.ndarray], np.ndarray]:
    return lambda obs: learner._policy_action(obs)


def walk(
    env,
    policy: Callable[[np.ndarray], Any] | None,
    seconds: float,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    swing_torque: Callable[[np.ndarray], float] | None = None,
) -> dict[str, Any]:
    """One walk of ``seconds`` simulated time (stops at a fall).

    Args:
        env: an environment of :func:`make_env`.
        policy: ``observation -> torque`` in the env's coordinates (None: zero torque).
        seconds: simulated time.
        seed: reset seed (the start is drawn from the env's initial distribution).
        options: reset options (e.g. an exact start).
        swing_torque: instead of ``policy``, a torque on the swing leg as a function of
            the stance/swing state (e.g. :func:`reference_controller`).

    Returns:
        The arrays of :func:`walkers.compass_gait.collect_rollout` (``times``, ``states``,
        ``states_stance_swing``, ``stance``, ``stance_foot``, ``stance_foot_s``, ``steps``,
        ``actions``, ``rewards``) plus ``distance`` (m up the slope), ``num_steps`` (heel
        strikes), ``fell``, ``fall`` (reason), ``final_hip_velocity`` (m/s along the
        slope), ``final_hip_height`` (m above the slope), ``time`` (s walked) and
        ``at_rest`` (at rest on both feet at the end, with ``double_support``).
    """
    from walkers.compass_gait import collect_rollout

    ro = collect_rollout(
        env,
        policy,
        max(1, int(round(seconds / env.dt))),
        seed=seed,
        options=options,
        swing_torque=swing_torque,
    )
    info = ro.pop("final_info")
    ro.pop("terminated")
    return {
        **ro,
        "distance": float(info["distance"]),
        "num_steps": int(info["steps"]),
        "fall": str(info["fall"]),
        "fell": bool(info["fall"]),
        "final_hip_velocity": float(info["hip_velocity_slope"][0]),
        "time": float(info["time"]),
        "at_rest": bool(info["at_rest"]),
        "final_hip_height": float(info["hip_height"]),
    }


def step_costs(cost, states: np.ndarray, horizon: int) -> np.ndarray:
    """The immediate costs of a trajectory's ``horizon + 1`` states.

    A walker that fell before the end pays the maximal cost 1 for every missing step
    (it lies on the ground).

    Args:
        cost: the immediate cost.
        states: `(T'+1) x 4` states (``T' <= horizon``; later ones are ignored).
        horizon: ``T``.

    Returns:
        `(T+1)` costs ``c(x_t)``, 1 after the end of a shorter trajectory.
    """
    x = torch.as_tensor(np.asarray(states[: horizon + 1]), dtype=torch.float64)
    with torch.no_grad():
        c = cost(x).detach().cpu().numpy()
    return np.concatenate([c, np.ones(horizon + 1 - len(c))])


def trajectory_cost(cost, states: np.ndarray, horizon: int) -> float:
    """Cost per time step of a trajectory over ``horizon + 1`` states.

    Args:
        cost: the immediate cost.
        states: `(T'+1) x 4` states (``T' <= horizon``).
        horizon: ``T``.

    Returns:
        ``1/(T+1) sum_t c(x_t)`` of :func:`step_costs` (a fall pays 1 per missing step).
    """
    n = min(len(states), horizon + 1)
    c = step_costs(cost, states, horizon)
    # the states' own costs summed, then the missing steps' (as before the split)
    return float((c[:n].sum() + (horizon + 1 - n)) / (horizon + 1))


def stood(w: dict[str, Any], config: CompassGaitConfig) -> bool:
    """Whether a walk of :func:`walk` ends standing upright: at rest on both feet with the
    hip at least ``stand_height`` high (the test's ``stands``)."""
    return w["at_rest"] and w["final_hip_height"] >= config.stand_height


def walk_succeeded(w: dict[str, Any], config: CompassGaitConfig) -> bool:
    """The success test of one walk of :func:`walk`, by ``config.goal``: ``"walk"``, no
    fall, at least ``success_steps`` heel strikes and ``success_distance`` m up the
    slope; ``"stand"``, no fall and at rest at the end with the hip at least
    ``stand_height`` high."""
    if config.goal == "stand":
        return not w["fell"] and stood(w, config)
    return (
        not w["fell"]
        and w["num_steps"] >= config.success_steps
        and w["distance"] >= config.success_distance
    )


def evaluate_policy(
    policy: Callable[[np.ndarray], Any] | None,
    config: CompassGaitConfig,
    cost=None,
    *,
    swing_torque: Callable[[np.ndarray], float] | None = None,
) -> dict[str, Any]:
    """The success test: ``test_starts`` walks of ``test_seconds`` from ``p(x_0)``.

    Args:
        policy: ``observation -> torque`` in the config's coordinates.
        config: the configuration (its ``effective()`` settings are used).
        cost: the immediate cost for the expected trajectory cost (default
            :func:`make_cost`).
        swing_torque: a stance/swing torque law instead of ``policy``.

    Returns:
        A dict with per-start lists ``distance``, ``steps``, ``fell``, ``fall``,
        ``final_hip_velocity``, ``final_hip_height``, ``at_rest``, ``success``, the
        counts ``successes``, ``rests`` (starts that end at rest on both feet),
        ``stands`` (those rests with the hip at least ``stand_height`` high: standing
        upright) and ``solved``,
        ``success_interval`` (the 95% Wilson interval of the success rate: ten starts
        say little, 7 of 10 gives 0.40-0.89), and ``trajectory_cost``: the mean over
        the starts of the cost per time step over the learning horizon (a Monte Carlo
        estimate of the expected trajectory cost, Fig. 5).
    """
    cfg = config.effective()
    env = make_env(cfg)
    cost = make_cost(cfg, env.params.l) if cost is None else cost
    out: dict[str, list[Any]] = {
        k: []
        for k in (
            "distance",
            "steps",
            "fell",
            "fall",
            "final_hip_velocity",
            "final_hip_height",
            "at_rest",
            "success",
            "cost",
        )
    }
    n_stands = 0
    for i in range(cfg.test_starts):
        w = walk(env, policy, cfg.test_seconds, seed=cfg.test_seed + i, swing_torque=swing_torque)
        ok = walk_succeeded(w, cfg)
        n_stands += stood(w, cfg)
        out["distance"].append(w["distance"])
        out["steps"].append(w["num_steps"])
        out["fell"].append(w["fell"])
        out["fall"].append(w["fall"])
        out["final_hip_velocity"].append(w["final_hip_velocity"])
        out["final_hip_height"].append(w["final_hip_height"])
        out["at_rest"].append(w["at_rest"])
        out["success"].append(bool(ok))
        out["cost"].append(trajectory_cost(cost, w["states"], cfg.horizon))
    env.close()
    n_ok = int(sum(out["success"]))
    return {
        **out,
        "successes": n_ok,
        "rests": int(sum(out["at_rest"])),
        "stands": n_stands,
        "solved": n_ok >= cfg.success_min,
        "success_interval": list(success_interval(n_ok, cfg.test_starts)),
        "trajectory_cost": float(np.mean(out["cost"])),
    }


# ----------------------------------------------------------------------------------------
# figures and recording
# ----------------------------------------------------------------------------------------
def _figure(width: float = 6.0, height: float = 4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _mean_curve(curves: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(grid, mean, se)`` of the seeds' costs on a common grid of the seconds of data
    (each seed's curve held constant after its last point); ``se`` is 0 for one seed."""
    grid = np.unique(np.concatenate([np.asarray(c["data_seconds"]) for c in curves]))
    vals = np.stack(
        [
            np.interp(grid, c["data_seconds"], c["cost"], right=c["cost"][-1])
            if len(c["cost"]) > 1
            else np.full(grid.shape, c["cost"][0])
            for c in curves
        ]
    )
    se = vals.std(0, ddof=1) / math.sqrt(len(curves)) if len(curves) > 1 else 0.0 * grid
    return grid, vals.mean(0), se


def _draw_mean(ax, curves: Sequence[dict[str, Any]], color: str, label: str, alpha: float) -> None:
    """The seeds' mean curve with a band of twice its standard error (:func:`_mean_curve`)."""
    grid, mean, se = _mean_curve(curves)
    ax.fill_between(grid, mean - 2 * se, mean + 2 * se, color=color, alpha=alpha, lw=0)
    ax.plot(grid, mean, "-", color=color, label=label)


def plot_learning_curve(
    curves: Sequence[dict[str, Any]] | Mapping[str, Sequence[dict[str, Any]]],
    path: str,
    title: str = "",
) -> str:
    """Fig. 5: expected trajectory cost per time step against seconds of data.

    Args:
        curves: one dict per seed with ``data_seconds`` (`K`) and ``cost`` (`K`), the
            expected trajectory cost per time step of the policy learned from that much
            data (the first point, 0 s, is the random initial policy), and optionally
            ``predicted`` (`K`); or several such groups by name (label -> seeds' dicts,
            e.g. one study per propagator), each drawn as its mean with its own colour.
        path: the PNG to write.
        title: the figure's title.

    Returns:
        ``path``. With several seeds the curve is the mean over seeds, with twice the
        standard error of the mean, on a common grid of the seconds of data (each
        seed's curve is held constant after its last point).
    """
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    legend_at = "upper right"
    if isinstance(curves, Mapping):
        legend_at = "lower left"  # the groups' curves start high, at the random policy
        for i, (label, group) in enumerate(curves.items()):
            group = [c for c in group if len(c.get("data_seconds", [])) > 0]
            if not group:
                raise ValueError(f"the group {label!r} holds no curve")
            n = len(group)
            _draw_mean(ax, group, f"C{i % 10}", f"{label} ({n} seed{'s' * (n > 1)}, +-2 SE)", 0.2)
    else:
        curves = [c for c in curves if len(c.get("data_seconds", [])) > 0]
        if len(curves) == 1:
            c = curves[0]
            ax.plot(c["data_seconds"], c["cost"], "o-", color="C0", label="true system (10 starts)")
            if c.get("predicted") is not None:
                ax.plot(
                    c["data_seconds"][1:]
                    if len(c["predicted"]) < len(c["cost"])
                    else c["data_seconds"],
                    c["predicted"],
                    "s--",
                    color="C1",
                    label="predicted by the model",
                )
        elif curves:
            _draw_mean(ax, curves, "C0", f"mean of {len(curves)} seeds, +-2 SE", 0.25)
    ax.set_xlabel("total experience (s of data)")
    ax.set_ylabel("expected trajectory cost per time step")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_at)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    return path


def gait_strip(
    policy: Callable[[np.ndarray], Any] | None,
    config: CompassGaitConfig,
    path: str | None = None,
    *,
    seconds: float | None = None,
    frames: int | None = None,
    swing_torque: Callable[[np.ndarray], float] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """A PNG strip of a walk from the initial mean (left leg blue, right leg red).

    Args:
        policy: ``observation -> torque``.
        config: the configuration.
        path: the PNG to write (None: do not write).
        seconds: length of the walk (default ``test_seconds``).
        frames: number of frames (default ``strip_frames``), equally spaced in time.
        swing_torque: a stance/swing torque law instead of ``policy``.

    Returns:
        ``(image, walk)``: the `H x W x 3` uint8 strip and the :func:`walk` dict.
    """
    from walkers.rendering import render_strip

    cfg = config.effective()
    env = make_env(cfg)
    w = walk(
        env,
        policy,
        cfg.test_seconds if seconds is None else seconds,
        options={"state": np.asarray(cfg.initial_mean, dtype=np.float64), "stance": "left"},
        swing_torque=swing_torque,
    )
    k = cfg.strip_frames if frames is None else frames
    idx = np.unique(np.linspace(0, len(w["times"]) - 1, max(1, k)).round().astype(int))
    img = render_strip(w, env.params, idx, width=240, height=200)
    env.close()
    if path is not None:
        import matplotlib.image as mpimg

        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        mpimg.imsave(path, img)
    return img, w


def _replay(learner, episode) -> dict[str, Any]:
    """Re-simulate an episode (same reset seed, same torques) for its geometry."""
    actions = episode.actions.detach().cpu().numpy()
    it = iter(actions)
    return walk(learner.env, lambda obs: next(it), len(actions) * learner.dt, seed=episode.seed)


def _log_walker(rec, learner, iteration: int, config: CompassGaitConfig) -> None:
    """The walker's geometry of one iteration's trial into the recording."""
    from walkers.rendering import log_compass_gait_rollout

    if iteration > len(learner.records):
        return
    # the iteration's first trial (trials_per_iteration may apply its policy more often)
    seed = learner.records[iteration - 1]["episode_seed"]
    trial = next((e for e in learner.episodes if not e.random and e.seed == seed), None)
    if trial is None:
        return
    ro = _replay(learner, trial)
    log_compass_gait_rollout(
        rec,
        ro["states"][:, :4],
        ro["stance"],
        ro["times"],
        params=learner.env.unwrapped.params,
        coordinates=config.coordinates,
        stance_foot_s=ro["stance_foot_s"],
        actions=ro["actions"],
        entity=f"iterations/{iteration:03d}/walker",
    )


# ----------------------------------------------------------------------------------------
# one run
# ----------------------------------------------------------------------------------------
def _curve_from_records(records: list[dict[str, Any]], initial: dict[str, Any]) -> dict[str, Any]:
    return {
        "data_seconds": [0.0] + [r["data_seconds"] for r in records],
        "cost": [initial["trajectory_cost"]] + [r["test"]["trajectory_cost"] for r in records],
        "predicted": [r["predicted_cost"] for r in records],
        "successes": [initial["successes"]] + [r["test"]["successes"] for r in records],
    }


def run(config: CompassGaitConfig) -> ExperimentResult | StudyResult:
    """Learn to walk up the slope with PILCO (or run a study if ``config.seeds`` is set).

    Writes into ``config.out``: ``config.json`` (the settings that run, at the start),
    the checkpoint and ``learning_curve.json`` (after every iteration), ``summary.json``,
    ``learning_curve.png``, ``gait.png`` and the Rerun recording (``recording``).

    Returns:
        The :class:`~torchpilco.experiments.ExperimentResult`; ``solved`` is the success
        test of the module docstring, ``solved_at_seconds`` the total seconds of data
        (the successful trial included) at the first success. With ``config.seeds`` the
        :class:`StudyResult` of :func:`run_study`.
    """
    if config.seeds:
        return run_study(config, parse_seeds(config.seeds), config.backend, config.workers)
    config.validate()
    if config.phases:
        return _run_phases(config)
    cfg = config.effective()
    torch.set_num_threads(max(1, int(cfg.torch_threads)))
    torch.set_default_dtype(torch.float64)
    t_start = time.perf_counter()
    from torchpilco.logging.rerun import open_recording
    from torchpilco.pilco import CHECKPOINT_FILE

    learner = make_learner(cfg)
    os.makedirs(cfg.out, exist_ok=True)
    # the settings, before anything runs: an unfinished run's folder says what it is
    write_json(os.path.join(cfg.out, "config.json"), dataclasses.asdict(cfg))
    # 1. resume, or branch: load the checkpoint before the recording is written
    initial_path = os.path.join(cfg.out, "initial_test.json")
    saved_initial = initial_path if cfg.resume else ""
    if cfg.resume and os.path.exists(os.path.join(cfg.out, CHECKPOINT_FILE)):
        learner.resume(cfg.out)
    elif cfg.branch:
        learner.branch(cfg.branch)
        source = cfg.branch if os.path.isdir(cfg.branch) else os.path.dirname(cfg.branch)
        saved_initial = os.path.join(source, "initial_test.json")
    # 2. the random initial policy's test result (Fig. 5's point at 0 s of data)
    loaded = bool(saved_initial) and os.path.exists(saved_initial)
    if loaded:
        import json

        with open(saved_initial) as f:
            initial = json.load(f)
    else:
        initial = evaluate_policy(_policy_fn(learner), cfg, learner.cost)
    if not loaded or saved_initial != initial_path:  # a branch copies its source's
        write_json(initial_path, initial)
    path = recording_path(cfg.out, cfg.recording)
    rec = open_recording(path, app_id="torchpilco_compass_gait") if path is not None else None
    if rec is not None:
        for r in learner.records:
            _log_walker(rec, learner, r["iteration"], cfg)

    last_end = time.perf_counter()  # when the last iteration (or the set-up) ended
    stopped_by_wall = False

    def out_of_time(lrn, ahead: float) -> bool:
        """True (and logged) when an iteration is left and ``ahead`` more seconds would end
        past ``max_wall_seconds``."""
        nonlocal stopped_by_wall
        if cfg.max_wall_seconds <= 0 or lrn.iteration >= cfg.iterations:
            return False
        elapsed = time.perf_counter() - t_start
        if elapsed + ahead <= cfg.max_wall_seconds:
            return False
        logger.info(
            "stopping after %.0f s of wall time: an iteration like the last (%.0f s) would "
            "end past max_wall_seconds=%g",
            elapsed,
            ahead,
            cfg.max_wall_seconds,
        )
        stopped_by_wall = True
        return True

    def after(lrn, record) -> bool:
        nonlocal last_end
        test = evaluate_policy(_policy_fn(lrn), cfg, lrn.cost)
        record["test"] = test
        record["solved"] = bool(test["solved"])
        record["test_mean_return"] = float(np.mean(test["distance"]))
        logger.info(
            "iteration %d: %.1f s of data; test: %d/%d successes, distance %.2f m (mean), "
            "%.1f steps (mean), cost %.3f%s",
            record["iteration"],
            record["data_seconds_after"],
            test["successes"],
            len(test["success"]),
            float(np.mean(test["distance"])),
            float(np.mean(test["steps"])),
            test["trajectory_cost"],
            f"; {test['rests']} at rest ({test['stands']} upright)" if cfg.double_support else "",
        )
        if rec is not None:
            _log_walker(rec, lrn, record["iteration"], cfg)
        now = time.perf_counter()
        took, last_end = now - last_end, now
        if (cfg.stop_when_solved and record["solved"]) or _over_budget(cfg, lrn):
            return True
        return out_of_time(lrn, took)

    already_solved = any(r.get("solved") for r in learner.records)
    if (
        not (cfg.stop_when_solved and already_solved)
        and not _over_budget(cfg, learner)
        and not out_of_time(learner, 0.0)
    ):
        learner.learn(
            cfg.iterations,
            checkpoint_dir=cfg.out,
            recording=rec,
            resume=False,
            state_names=cfg.state_names,
            callback=after,
        )
    if rec is not None:
        rec.flush()
    # 3. figures and summary
    curve = _curve_from_records(learner.records, initial)
    plot_learning_curve([curve], os.path.join(cfg.out, "learning_curve.png"), title=_title(cfg))
    _, final_walk = gait_strip(_policy_fn(learner), cfg, os.path.join(cfg.out, "gait.png"))
    seconds = time.perf_counter() - t_start
    return _summarize(cfg, learner, initial, curve, final_walk, seconds, stopped_by_wall)


def _over_budget(cfg: CompassGaitConfig, learner) -> bool:
    return cfg.max_data_seconds > 0 and learner.data_seconds >= cfg.max_data_seconds


def _title(cfg: CompassGaitConfig) -> str:
    return f"compass gait, {cfg.propagator}, {cfg.coordinates}, cost {cfg.cost}"


def _summarize(
    cfg, learner, initial, curve, final_walk, seconds, stopped_by_wall_time
) -> ExperimentResult:
    records = learner.records
    solved = [r for r in records if r.get("solved")]
    solved_at = solved[0]["data_seconds_after"] if solved else math.nan
    last_test = records[-1]["test"] if records else initial
    summary = {
        "task": "compass-gait",
        "config": dataclasses.asdict(cfg),
        "solved": bool(solved),
        "solved_at_seconds": solved_at,
        "solved_at_iteration": solved[0]["iteration"] if solved else None,
        "solved_model_seconds": solved[0]["data_seconds"] if solved else math.nan,
        "iterations": learner.iteration,
        "data_seconds": learner.data_seconds,
        "wall_seconds": seconds,
        "stopped_by_wall_time": bool(stopped_by_wall_time),
        "seconds_per_iteration": float(np.mean([r["seconds"] for r in records]))
        if records
        else math.nan,
        "learning_curve": curve,
        "final_test": {k: v for k, v in last_test.items()},
        "final_walk": {
            "distance": final_walk["distance"],
            "steps": final_walk["num_steps"],
            "fall": final_walk["fall"],
            "final_hip_velocity": final_walk["final_hip_velocity"],
            "time": final_walk["time"],
            "at_rest": final_walk["at_rest"],
        },
        "crashed": [bool(r["crashed"]) for r in records],
        "policy_parameters": int(learner.policy.num_parameters),
    }
    write_json(os.path.join(cfg.out, "summary.json"), summary)
    return ExperimentResult(learner, records, bool(solved), solved_at, summary)


# ----------------------------------------------------------------------------------------
# studies over seeds
# ----------------------------------------------------------------------------------------
def _exit_with_parent(parent: int, period: float = 2.0) -> None:
    """Pool initialiser: end this worker once the study's process ``parent`` is gone.

    A study killed by a signal to its own process (``kill PID``) would otherwise leave
    its workers running to the end of their seeds; each seed's checkpoint (written
    after every iteration) lets ``--resume`` go on from where they stopped.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, name="torchpilco-parent-watch", daemon=True).start()


def _run_seed(config_dict: dict[str, Any]) -> dict[str, Any]:
    """Worker: one seed's run from a plain-dict config; returns its summary."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    cfg = CompassGaitConfig(**{**config_dict, "initial_mean": tuple(config_dict["initial_mean"])})
    return run(cfg).summary


@dataclass
class StudyResult:
    """What :func:`run_study` returns.

    Attributes:
        summaries: one :func:`run` summary per seed (in the order of ``seeds``).
        summary: the study's summary (also in ``<out>/study.json``).
    """

    summaries: list[dict[str, Any]]
    summary: dict[str, Any]


def run_study(
    config: CompassGaitConfig,
    seeds: Sequence[int] | str,
    backend: str = "local",
    workers: int = 2,
) -> StudyResult:
    """Run the experiment for several seeds in parallel; draw Fig. 5 over all of them.

    Each seed runs :func:`run` with ``out = <config.out>/seed_<s>`` (its own checkpoint,
    recording, figures and summary); ``resume`` applies to every seed.

    Args:
        config: the configuration (its ``seed`` and ``seeds`` are ignored).
        seeds: the seeds (or a string such as ``"0-9"``).
        backend: ``"local"`` (a ``ProcessPoolExecutor`` of ``workers`` processes) or
            ``"ray"`` (one Ray task per seed; connects to a running cluster, or starts a
            local one with ``workers`` CPUs if Ray is not initialised).
        workers: parallel seeds.

    Returns:
        A :class:`StudyResult`; writes ``study.json`` and ``learning_curve.png`` (mean
        over the seeds with twice the standard error) into ``config.out``. The
        summary's ``median_solved_model_seconds`` is the issue's median: over all
        seeds, of the data the first passing policy was learned from, a seed without a
        success counting as infinite (``null`` in the JSON when half the seeds or more
        have none).
    """
    seeds = parse_seeds(seeds)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    base = dataclasses.replace(config, seeds="")
    base.validate()
    t0 = time.perf_counter()
    jobs = []
    for s in seeds:
        out = os.path.join(config.out, f"seed_{s}")
        rec = config.recording
        if rec not in (None, "", "auto") and rec.strip().lower() not in ("none", "off"):
            root, ext = os.path.splitext(rec)
            rec = f"{root}_seed_{s}{ext or '.rrd'}"
        jobs.append(dataclasses.asdict(dataclasses.replace(base, seed=s, out=out, recording=rec)))
    # 1. run the seeds
    if backend == "ray":
        summaries = _run_ray(jobs, workers)
    elif workers == 1 or len(jobs) == 1:
        summaries = [_run_seed(j) for j in jobs]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            max_workers=min(workers, len(jobs)),
            mp_context=ctx,
            initializer=_exit_with_parent,
            initargs=(os.getpid(),),
        ) as pool:
            summaries = list(pool.map(_run_seed, jobs))
    # 2. the study's figure and summary
    curves = [s["learning_curve"] for s in summaries]
    plot_learning_curve(
        curves,
        os.path.join(config.out, "learning_curve.png"),
        title=_title(base.effective()) + f", {len(seeds)} seed{'s' if len(seeds) > 1 else ''}",
    )
    per_seed = [
        {
            "seed": s,
            "solved": sm["solved"],
            "solved_at_seconds": sm["solved_at_seconds"],
            "solved_at_iteration": sm["solved_at_iteration"],
            "solved_model_seconds": sm["solved_model_seconds"],
            "iterations": sm["iterations"],
            "data_seconds": sm["data_seconds"],
            "wall_seconds": sm["wall_seconds"],
            # a seed cut short by max_wall_seconds counts as not solved in the median
            "stopped_by_wall_time": sm["stopped_by_wall_time"],
            "final_successes": sm["final_test"]["successes"],
            "final_mean_distance": float(np.mean(sm["final_test"]["distance"])),
            "final_mean_steps": float(np.mean(sm["final_test"]["steps"])),
        }
        for s, sm in zip(seeds, summaries, strict=True)
    ]
    at = [p["solved_at_seconds"] for p in per_seed if p["solved"]]
    summary = {
        "task": "compass-gait-study",
        "seeds": seeds,
        "backend": backend,
        "workers": workers,
        "solved": bool(at) and len(at) == len(seeds),
        "success_rate": len(at) / len(seeds),
        "median_seconds_at_success": float(np.median(at)) if at else math.nan,
        "max_seconds_at_success": float(np.max(at)) if at else math.nan,
        "median_solved_model_seconds": median_seconds_to_success(per_seed),
        "iterations": int(max(p["iterations"] for p in per_seed)),
        "data_seconds": float(np.median([p["data_seconds"] for p in per_seed])),
        "wall_seconds": time.perf_counter() - t0,
        "per_seed": per_seed,
        "learning_curves": curves,
        "config": dataclasses.asdict(base),
    }
    write_json(os.path.join(config.out, "study.json"), summary)
    return StudyResult(summaries, summary)


def median_seconds_to_success(per_seed: Sequence[dict[str, Any]]) -> float:
    """The median over seeds of the data the first passing policy was learned from.

    A seed without a success counts as infinite: the issue's median is over all seeds,
    not over those that succeeded.

    Args:
        per_seed: one dict per seed with ``solved`` and ``solved_model_seconds``.

    Returns:
        The median in seconds; ``inf`` when half the seeds or more have no success.
    """
    if not per_seed:
        raise ValueError("median_seconds_to_success needs at least one seed")
    values = [float(p["solved_model_seconds"]) if p["solved"] else math.inf for p in per_seed]
    return float(np.median(values))


def _run_ray(jobs: list[dict[str, Any]], workers: int) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            "the Ray backend needs Ray: pip install torchpilco[ray] (or pip install ray)"
        ) from err
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=workers, include_dashboard=False)
    task = ray.remote(num_cpus=1)(_run_seed)
    return ray.get([task.remote(j) for j in jobs])


# ----------------------------------------------------------------------------------------
# command-line glue
# ----------------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m torchpilco.experiments.compass_gait [flags]``: ``torchpilco compass-gait``.

    The same flags as the command line's (``--seed``, ``--seeds``, ``--preset``,
    ``--set key=value``, ...; :mod:`torchpilco.cli`), which parses them.

    Returns:
        The exit status.
    """
    from torchpilco.cli import main as cli_main

    args = sys.argv[1:] if argv is None else list(argv)
    return cli_main(["compass-gait", *args])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
