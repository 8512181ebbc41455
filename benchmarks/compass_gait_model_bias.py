"""Model bias on the compass gait: is it the data, or the model and its predictions?

PILCO's loop can fail on the uphill compass gait for two different reasons: the trials
never collect the transitions a walk needs (exploration), or even with such data the
GP and the propagated state distribution are wrong where the policy goes, and the
optimiser exploits the error (model bias). This script separates the two:

1. collect ``--episodes`` trials of ``--horizon`` seconds with the hand-made
   :func:`~torchpilco.experiments.compass_gait.reference_controller` plus Gaussian torque
   noise (``--noise`` N m), which walks, so the data cover a walk and its neighbourhood;
2. fit the GP to them and optimise a freshly initialised policy under the chosen
   propagator (or, with ``--search cmaes``, by CMA-ES on the GP's particles);
3. print the predicted expected cost per time step against the cost measured on the
   true walker from the 10 test starts, and the test's steps and distances (with
   ``--search cmaes`` also the found policy's objective on 500 fresh particles of the
   GP and, in stance/swing coordinates, on the true dynamics; with L-BFGS the objective
   before and after the search and its number of evaluations).

A predicted cost far below the measured one means model bias.

Usage::

    python benchmarks/compass_gait_model_bias.py --coordinates stance_swing --episodes 8
    python benchmarks/compass_gait_model_bias.py --propagator particles
    python benchmarks/compass_gait_model_bias.py --search cmaes --horizon 5 --episodes 6 \
        --particles 10 --generations 600     # CMA-ES on the GP's particles instead
    python benchmarks/compass_gait_model_bias.py --search cmaes --horizon 5 --episodes 6 \
        --set guard_feature=true             # the GP also sees the heel-strike guard
    python benchmarks/compass_gait_model_bias.py --horizon 5 --episodes 6 --init imitate
                                             # L-BFGS from a policy that already walks

``--init imitate`` starts the policy search from a least-squares fit of the policy to the
hand-made walker (which walks from most test starts) instead of a fresh standard-normal
draw, and prints its predicted and measured cost first: does the search on the model
keep a walk it is given?

``--probe-gradient`` replaces the search by a look at the objective itself, at the
policy's start: for each horizon of 1, 2, 3 and 5 s (up to ``--horizon``) and for
particles and moment matching, the change of the objective along its negative gradient
divided by the change its gradient predicts, for steps of 1e-8 to 1e-2 (1.0 while the
objective follows its gradient). With ``--init imitate --horizon 5 --episodes 24
--propagator particles`` it shows why L-BFGS can stall at a walk: the particle
objective's gradient grows with the horizon and stops predicting anything beyond a tiny
step (the "curse of chaos" of reparameterised gradients, Parmas et al., PIPPS, ICML
2018), while moment matching's stays smooth.

``--probe-estimators`` asks, at the same point, whether the particle gradient estimates
are signal or noise: per horizon, the pathwise (reparameterised) and the
total-propagation estimates (``ParticleSampling(gradient=...)``) from four seeds, the
mean cosine between them, and the change of an objective of ``--eval-particles`` other
particles along each estimate's negative direction.

``--search cmaes`` uses the CMA-ES search of ``compass_gait_oracle.py`` (the GP's particles
with common random numbers, fallen particles absorbed in a lying state of cost 1) and
needs the ``cma`` package (``pip install -e ".[benchmarks]"``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import torch

from torchpilco.cli import build_config, parse_sets
from torchpilco.experiments import compass_gait as cg


def main(argv=None):
    """Run the script; returns the learner (its data, model and optimised policy)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from compass_gait_oracle import (
        GPParticleStep,
        TrueCompassGait,
        add_cmaes_arguments,
        cmaes_search,
        imitate_reference,
        particle_objective,
        summarize_test,
    )

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--coordinates", default="stance_swing", choices=tuple(cg.STATE_NAMES))
    p.add_argument("--propagator", default="moment_matching")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--horizon", type=float, default=3.0, help="seconds per trial and prediction")
    p.add_argument("--noise", type=float, default=4.0, help="torque noise std (N m)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy-iterations", type=int, default=100)
    p.add_argument(
        "--search",
        default="lbfgs",
        choices=("lbfgs", "cmaes"),
        help="the loop's L-BFGS under --propagator, or CMA-ES on the GP's particles",
    )
    p.add_argument(
        "--init",
        default="random",
        choices=("random", "imitate"),
        help="the policy's start: the experiment's standard-normal draw, or a least-squares "
        "fit to the hand-made walker",
    )
    p.add_argument(
        "--particles",
        type=int,
        default=10,
        help="particles of --search cmaes, of --propagator particles and of --probe-gradient",
    )
    add_cmaes_arguments(p, generations=600, sigma=0.3)  # with --search cmaes
    p.add_argument(
        "--resample",
        action="store_true",
        help="with --search cmaes: new particle draws for every population (not one fixed set)",
    )
    p.add_argument(
        "--probe-gradient",
        action="store_true",
        help="instead of the search: how far the objective follows its gradient, per horizon "
        "and propagator, at the policy's start",
    )
    p.add_argument(
        "--probe-estimators",
        action="store_true",
        help="instead of the search: are the particle gradient estimators' (pathwise, total "
        "propagation) gradients signal or noise, per horizon, at the policy's start",
    )
    p.add_argument(
        "--eval-particles",
        type=int,
        default=1000,
        help="with --probe-estimators: particles of the objective the estimates are tried on",
    )
    p.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="other CompassGaitConfig fields"
    )
    args = p.parse_args(argv)
    if args.init == "imitate" and args.coordinates != "stance_swing":
        p.error(
            "--init imitate fits the policy on stance/swing states: use --coordinates stance_swing"
        )

    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    try:
        base = build_config(cg.CompassGaitConfig, parse_sets(args.set))
        cfg = dataclasses.replace(
            base,
            coordinates=args.coordinates,
            propagator="particles" if args.search == "cmaes" else args.propagator,
            num_particles=args.particles,
            horizon_seconds=args.horizon,
            seed=args.seed,
            progress=False,
            policy_iterations=args.policy_iterations,
            policy_max_evals=int(args.policy_iterations * 1.2),
        )
        cfg.validate()  # fields that do not fit together, before the reference walker runs
    except ValueError as err:
        p.error(str(err))
    learner = cg.make_learner(cfg)
    rng = np.random.default_rng(args.seed)
    env = learner.env

    # 1. data from the noisy reference walker (the env's own reset distribution)
    def reference_action(obs: np.ndarray) -> np.ndarray:
        if args.coordinates == "stance_swing":
            u = cg.reference_controller(obs)
        else:  # left/right observations: the wrapper knows the stance leg
            from walkers.compass_gait import left_right_to_stance_swing

            stance = env._stance
            u = cg.reference_controller(left_right_to_stance_swing(obs, stance))
            u = u if stance == "left" else -u
        return np.array([u + rng.normal(0.0, args.noise)])

    learner._policy_action = reference_action  # type: ignore[method-assign]
    for _ in range(args.episodes):
        learner.episodes.append(learner.rollout(cfg.horizon))
    del learner._policy_action
    print(f"data: {learner.data_seconds:.1f} s, {learner.num_transitions} transitions")

    # 2. model, and the policy: a fresh draw, or (--init imitate) the hand-made walker fitted
    t0 = time.perf_counter()
    learner.fit_model()
    if args.init == "imitate":
        rmse = imitate_reference(learner, cfg)
        with torch.no_grad():
            before = float(learner.objective())
        start = summarize_test(cg.evaluate_policy(cg._policy_fn(learner), cfg))
        print(
            f"start: the hand-made walker imitated (RMSE {rmse:.2f} N m): predicted cost per "
            f"step {before:.3f} ({args.propagator if args.search == 'lbfgs' else 'particles'}), "
            f"measured {start['test_cost']:.3f}; {start['successes']}/{cfg.test_starts} successes, "
            f"steps {start['steps']:.1f} (mean)"
        )
    seconds = [h for h in (1.0, 2.0, 3.0, 5.0) if h <= args.horizon + 1e-9]  # of the probes
    if args.probe_gradient:
        from gradient_probe import probe_gradient

        probe_gradient(learner, cfg.dt, seconds, cfg.num_particles, cfg.seed)
        return learner
    if args.probe_estimators:
        from gradient_probe import probe_estimators

        seeds = [cfg.seed + k for k in range(4)]
        probe_estimators(learner, cfg.dt, seconds, cfg.num_particles, seeds, args.eval_particles)
        return learner
    if args.search == "cmaes":
        true = TrueCompassGait(env.unwrapped.params, cfg.dt)
        falls = true.falls(args.coordinates)
        step = GPParticleStep(
            learner.model,
            learner.horizon,
            args.particles,
            args.seed,
            falls,
            learner.augment,
            args.resample,
        )
        t_search = time.perf_counter()

        def log(gen: int, best: float, median: float) -> None:  # progress, every 25 generations
            print(
                f"CMA-ES generation {gen + 1}/{args.generations}: best {best:.3f}, "
                f"median {median:.3f} ({time.perf_counter() - t_search:.0f} s)",
                flush=True,
            )

        res = cmaes_search(
            learner,
            args.generations,
            args.popsize,
            args.seed,
            args.sigma,
            log,
            model=step,
            keep="mean" if args.resample else "best",
        )
        opt = {"objective_after": res["best"]}
        label = f"CMA-ES on {args.particles} particles"
        fresh = GPParticleStep(
            learner.model, learner.horizon, 500, args.seed + 1, falls, learner.augment
        )
        line = (
            f"the same policy on the GP with 500 fresh particles: "
            f"{particle_objective(learner, fresh, 500, args.seed + 1):.3f} per step"
        )
        if args.coordinates == "stance_swing":  # the port's state
            line += (
                f"; on the true walker (500 particles): "
                f"{particle_objective(learner, true, 500, args.seed + 1):.3f}"
            )
        print(line)
    else:
        opt = learner.optimize_policy()
        label = args.propagator
        name = {"lbfgs": "L-BFGS", "adam": "Adam"}[cfg.optimizer]
        print(
            f"{name}: objective {opt['objective_before']:.3f} -> {opt['objective_after']:.3f} "
            f"in {opt['evaluations']} evaluations"
            + (f"; crashed ({opt['message']})" if opt["crashed"] else "")
            + (f"; {opt['rejected']} steps rejected" if opt["rejected"] else "")
        )
    print(f"fit + optimisation: {time.perf_counter() - t0:.0f} s")

    # 3. predicted against measured
    test = cg.evaluate_policy(cg._policy_fn(learner), cfg)
    print(
        f"{label}, {args.coordinates}: predicted cost per step "
        f"{opt['objective_after']:.3f}, measured {test['trajectory_cost']:.3f}; "
        f"{test['successes']}/{len(test['success'])} successes, steps {test['steps']}, "
        f"distance {np.round(test['distance'], 2).tolist()} m"
    )

    return learner


if __name__ == "__main__":
    main()
