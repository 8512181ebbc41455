"""Model bias on the compass gait: is it the data, or the model and its predictions?

PILCO's loop can fail on the uphill compass gait for two different reasons: the trials
never collect the transitions a walk needs (exploration), or even with such data the
GP and the propagated state distribution are wrong where the policy goes, and the
optimiser exploits the error (model bias). This script separates the two:

1. collect ``--episodes`` trials of ``--horizon`` seconds with the hand-made
   :func:`~torchpilco.experiments.compass_gait.reference_controller` plus Gaussian torque
   noise (``--noise`` N m), which walks, so the data cover a walk and its neighbourhood;
2. fit the GP to them and optimise a freshly initialised policy under the chosen
   propagator;
3. print the predicted expected cost per time step against the cost measured on the
   true walker from the 10 test starts, and the test's steps and distances.

A predicted cost far below the measured one means model bias.

Usage::

    python benchmarks/compass_gait_model_bias.py --coordinates stance_swing --episodes 8
    python benchmarks/compass_gait_model_bias.py --propagator particles
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from torchpilco.experiments import compass_gait as cg


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--coordinates", default="stance_swing", choices=tuple(cg.STATE_NAMES))
    p.add_argument("--propagator", default="moment_matching")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--horizon", type=float, default=3.0, help="seconds per trial and prediction")
    p.add_argument("--noise", type=float, default=4.0, help="torque noise std (N m)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy-iterations", type=int, default=100)
    args = p.parse_args(argv)

    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    cfg = cg.CompassGaitConfig(
        coordinates=args.coordinates,
        propagator=args.propagator,
        horizon_seconds=args.horizon,
        seed=args.seed,
        progress=False,
        policy_iterations=args.policy_iterations,
        policy_max_evals=int(args.policy_iterations * 1.2),
    )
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

    # 2. model and a fresh policy
    t0 = time.perf_counter()
    learner.fit_model()
    opt = learner.optimize_policy()
    print(f"fit + optimisation: {time.perf_counter() - t0:.0f} s")

    # 3. predicted against measured
    test = cg.evaluate_policy(cg._policy_fn(learner), cfg)
    print(
        f"{args.propagator}, {args.coordinates}: predicted cost per step "
        f"{opt['objective_after']:.3f}, measured {test['trajectory_cost']:.3f}; "
        f"{test['successes']}/{len(test['success'])} successes, steps {test['steps']}, "
        f"distance {np.round(test['distance'], 2).tolist()} m"
    )


if __name__ == "__main__":
    main()
