"""Is a new start of the compass gait learner a first start? (``fresh_policy_data="new"``)

A new start (``PILCOConfig(fresh_policy_after=K, fresh_policy_data="new")``) should
forget everything before it but the data count. This script runs a first start of
``--seed`` for ``--iterations`` iterations, and a learner of another seed that, after
``--before`` iterations, makes a new start with the first start's generator state and
initial policy; it prints the two runs' records side by side (they should agree to the
last bit). A short search (``--policy-evals``) keeps it to seconds.

Usage::

    python benchmarks/compass_gait_new_start.py
    python benchmarks/compass_gait_new_start.py --seed 0 --iterations 4
    python benchmarks/compass_gait_new_start.py --other-seed 100 --before 8 \
        --policy-evals 60 --iterations 2
"""

from __future__ import annotations

import argparse
import copy

import torch

from torchpilco.experiments.compass_gait import CompassGaitConfig, make_learner
from torchpilco.testing import force_new_start

KEYS = (
    "horizon",
    "num_data",
    "objective_before",
    "objective_after",
    "evaluations",
    "incurred_cost",
    "episode_seed",
    "trial_lasted",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--other-seed", type=int, default=105, help="the learner that restarts")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--before", type=int, default=1, help="its iterations before the new start")
    ap.add_argument("--policy-evals", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)  # as compass_gait.run does
    kw = dict(
        exploration=-0.75,
        policy_iterations=args.policy_evals,
        policy_max_evals=args.policy_evals,
        fit_max_iter=10,
        progress=False,
    )
    # 1. a first start: its generator and policy before its first random rollout
    first = make_learner(CompassGaitConfig.from_preset("walk", seed=args.seed, **kw))
    theta0 = [p.detach().clone() for p in first.policy.parameters()]
    rng0 = copy.deepcopy(first.rng)
    first.initial_data()
    a = [first.step() for _ in range(args.iterations)]
    # 2. another seed, --before iterations in, then a new start with the first's draws
    other = make_learner(
        CompassGaitConfig.from_preset("walk", seed=args.other_seed, fresh_policy_data="new", **kw)
    )
    other.initial_data()
    for _ in range(args.before):
        r = other.step()
        print(
            f"restarting learner, iteration {r['iteration']}: trial of {r['trial_steps']} "
            f"steps lasted {r['trial_lasted']}, {r['data_seconds_after']:.1f} s of data"
        )
    force_new_start(other, rng0, theta0)
    b = [other.step() for _ in range(args.iterations)]
    # 3. side by side
    same = True
    for ra, rb in zip(a, b, strict=True):
        print(f"first start's iteration {ra['iteration']}, new start's {rb['iteration']}")
        for k in KEYS:
            mark = "" if ra[k] == rb[k] else "   <- differs"
            same &= not mark
            print(f"  {k:18s} {ra[k]!r:>24}  {rb[k]!r:>24}{mark}")
    print("the new start repeats the first start exactly" if same else "they differ")


if __name__ == "__main__":
    main()
