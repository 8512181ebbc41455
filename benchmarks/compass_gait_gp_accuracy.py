"""One-step accuracy of the compass gait's dynamics GP, by control period and coordinates.

The GP of the experiment learns ``(x_t, u_t) -> x_{t+1} - x_t``. Transitions that contain
a heel strike are discontinuous in the state (a velocity jump; in stance/swing coordinates
also the swap of the legs), the others are smooth. This script measures how well the GP
predicts each kind, for several control periods ``dt``:

1. collect ``--train-seconds`` of trials (3 s each) with the hand-made
   :func:`~torchpilco.experiments.compass_gait.reference_controller` plus N(0, 4^2) N m
   torque noise, and 30 s more (other seeds) as held-out data;
2. fit the experiment's GP (left/right: with the mirrored transitions, as in the
   experiment);
3. print the held-out RMSE of every output divided by the output's standard deviation,
   over all transitions, those with a heel strike and the smooth ones, and the smooth
   transitions' median absolute error (the RMSE of smooth transitions is dominated by the
   few states of falls that the training data never reached).

Usage::

    python benchmarks/compass_gait_gp_accuracy.py --dt 0.1,0.05
    python benchmarks/compass_gait_gp_accuracy.py --dt 0.1,0.05 --coordinates stance_swing
    python benchmarks/compass_gait_gp_accuracy.py --dt 0.1 --coordinates stance_swing --guard-feature
    python benchmarks/compass_gait_gp_accuracy.py --dt 0.1 --mean zero,linear --train-seconds 3
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from torchpilco.experiments import compass_gait as cg
from torchpilco.models.gp_dynamics import FitConfig, GPDynamicsModel, check_mean


def transitions(env, seconds: float, first_seed: int, dt: float, rng: np.random.Generator):
    """`n x 5` inputs, `n x 4` targets and `n` heel-strike flags of noisy reference walks."""
    X, Y, strike = [], [], []
    got, k = 0.0, 0

    def torque(s: np.ndarray) -> float:
        return float(np.clip(cg.reference_controller(s) + rng.normal(0.0, 4.0), -20.0, 20.0))

    while got < seconds:
        w = cg.walk(env, None, 3.0, seed=first_seed + k, swing_torque=torque)
        k += 1
        states, actions = np.asarray(w["states"]), np.asarray(w["actions"]).reshape(-1, 1)
        steps, T = np.asarray(w["steps"]), len(actions)
        X.append(np.hstack([states[:T], actions]))
        Y.append(states[1 : T + 1] - states[:T])
        strike.append(steps[1 : T + 1] != steps[:T])
        got += T * dt
    return np.vstack(X), np.vstack(Y), np.concatenate(strike)


def measure(
    dt: float, coordinates: str, train_seconds: float, seed: int, guard=False, mean="zero"
) -> dict:
    cfg = cg.CompassGaitConfig(dt=dt, coordinates=coordinates, progress=False)
    env = cg.make_env(cfg)
    # separate noise streams: the held-out set does not depend on the amount of training data
    Xtr, Ytr, s_tr = transitions(env, train_seconds, 0, dt, np.random.default_rng(seed))
    Xte, Yte, s_te = transitions(env, 30.0, 1000, dt, np.random.default_rng(seed + 1))
    if coordinates == "left_right":  # the experiment's mirrored data (legs swapped, -u)
        idx = list(cg.MIRROR)
        Xm = np.hstack([Xtr[:, idx], -Xtr[:, 4:]])
        Xtr, Ytr = np.vstack([Xtr, Xm]), np.vstack([Ytr, Ytr[:, idx]])
    if guard:  # the experiment's guard_feature: the GP sees [x; g; u]
        aug = cg.guard_augmentation(env.params.gamma, dt)
        Xtr, Xte = (
            np.hstack([aug.points(torch.as_tensor(X[:, :4])).numpy(), X[:, 4:]]) for X in (Xtr, Xte)
        )
    t0 = time.perf_counter()
    model = GPDynamicsModel(torch.as_tensor(Xtr), torch.as_tensor(Ytr), mean=mean)
    model.fit(FitConfig(max_iter=cfg.fit_max_iter))  # the experiment's fit
    fit_s = time.perf_counter() - t0
    with torch.no_grad():
        mean_t, _ = model.posterior(torch.as_tensor(Xte))
    err = (mean_t.numpy() - Yte) / Yte.std(0)  # posterior: `n x 4`
    rmse = {
        name: np.sqrt((err[mask] ** 2).mean(0))
        for name, mask in (("all", np.ones(len(s_te), bool)), ("strike", s_te), ("smooth", ~s_te))
    }
    return {
        "n": len(Xtr),
        "fit_s": fit_s,
        "strike_fraction": float(s_te.mean()),
        "rmse": rmse,
        "median_smooth": np.median(np.abs(err[~s_te]), 0),
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dt", default="0.1,0.05", help="comma-separated control periods (s)")
    p.add_argument("--coordinates", default="left_right", choices=tuple(cg.STATE_NAMES))
    p.add_argument("--train-seconds", type=float, default=15.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--guard-feature",
        action="store_true",
        help="stance/swing: the GP also sees the heel-strike guard (the experiment's guard_feature)",
    )
    p.add_argument("--mean", default="zero", help="comma-separated GP prior means (zero, linear)")
    args = p.parse_args(argv)
    try:  # the model's own check of the name, as a usage error
        for mean in args.mean.split(","):
            check_mean(mean, "--mean")
    except ValueError as err:
        p.error(str(err))
    if args.guard_feature and args.coordinates != "stance_swing":
        raise SystemExit("--guard-feature needs --coordinates stance_swing")
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    names = cg.STATE_NAMES[args.coordinates]
    print(
        f"GP one-step error / target std, {args.coordinates}, {args.train_seconds:g} s of noisy "
        "reference walks; held out: 30 s"
    )
    print(
        f"{'mean':>6} {'dt':>5} {'n':>5} {'strikes':>8} {'kind':>7}  "
        + " ".join(f"{'d(' + x + ')':>9}" for x in names)
    )
    for dt in (float(v) for v in args.dt.split(",")):
        for mean in args.mean.split(","):
            r = measure(
                dt, args.coordinates, args.train_seconds, args.seed, args.guard_feature, mean
            )
            for kind, v in r["rmse"].items():
                print(
                    f"{mean:>6} {dt:>5g} {r['n']:>5d} {r['strike_fraction']:>8.3f} {kind:>7}  "
                    + " ".join(f"{x:>9.3f}" for x in v)
                )
            print(
                f"{'':>6} {'':>5} {'':>5} {'':>8} {'median':>7}  "
                + " ".join(f"{x:>9.3f}" for x in r["median_smooth"])
            )


if __name__ == "__main__":
    main()
