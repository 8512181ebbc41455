"""A compass-gait checkpoint's policy: how often it walks, and how well its models see it.

The issue's success test has 10 starts, so a policy that walks from 40% of the starts
can pass 7 of them by the draw. And the policy search ranks policies by the GP's
prediction, which can be far from what the walker does. For one checkpoint of a
``torchpilco compass-gait`` run (``--run DIR``; ``checkpoint.pt`` or ``--checkpoint``)
this script measures, for its policy (``--policy last``) or its best trial's
(``--policy best``):

1. the success test on ``--starts`` starts drawn from ``p(x_0)`` with seeds of their own
   (``--seed-base``), the success rate with its 95% Wilson interval, beside the run's own
   10-start test;
2. the expected cost per time step over ``--horizon`` seconds from ``p(x_0)`` (the
   narrow test start, not the search's wider one): measured on the true walker (the
   mean over the same starts, a fall pays 1 per missing step), and predicted under the
   checkpoint's GP by moment matching and by ``--particles`` particles; with ``--refit``
   also under the GP refitted to all the checkpoint's data, the model the next search
   would use (a checkpoint's GP is the one its last search used, fitted before that
   trial's data);
3. ``--start-predictions N``: for up to ``N`` of the starts in 1. that pass the test and
   ``N`` that fail it (most by a fall), the true cost per step over the horizon from
   that very start beside the models' prediction from it (a Gaussian at that state with
   variance 1e-8, so that the spread is the model's own): does the model tell the
   starts that fail from the others?
4. ``--mean-path``: from the first start of 1., the state every 0.5 s on the true
   walker beside the path of each GP's mean (``x_{t+1} = x_t + E[Delta]`` under the
   policy, without the spread particles add): does the model's mean walk where the
   walker walks, and where do they part?
5. ``--search``: before all of that, a policy search of the script's own on the GP
   refitted to all the checkpoint's data (the run's optimiser and settings, with
   ``--set``'s, e.g. ``cmaes_generations=600`` and ``--horizon``), from the checkpoint's
   policy, a fresh one (``--search-from random``) or one saved before (``--search-from
   PATH``, from ``--save-policy``); 1.-4. then measure the policy it found. With the
   model held fixed, does a longer search or a longer horizon find a policy that walks?
6. ``--png``: the per-step curves as a figure; ``--json``: all numbers.

Usage::

    torchpilco compass-gait --out runs/cg --iterations 3
    python benchmarks/compass_gait_checkpoint.py --run runs/cg --refit --png runs/cg/check.png

The run's settings come from ``DIR/config.json`` (written when a run starts; else a
finished run's ``summary.json``) and ``--set KEY=VALUE`` (e.g. a longer
``horizon_seconds``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
from typing import Any

import numpy as np
import torch

from torchpilco.cli import build_config, parse_fields, parse_sets
from torchpilco.distributions import Gaussian
from torchpilco.experiments import compass_gait as cg
from torchpilco.experiments import make_propagator, success_interval
from torchpilco.pilco import CHECKPOINT_FILE


def load_config(run: str, overrides: dict[str, str]) -> cg.CompassGaitConfig:
    """The run's :class:`CompassGaitConfig` (its ``config.json``, else the ``config`` of
    its ``summary.json``), then ``overrides``.

    Raises:
        FileNotFoundError: ``run`` holds neither (the settings would be guessed).
    """
    saved = None
    for name, key in (("config.json", None), ("summary.json", "config")):
        path = os.path.join(run, name)
        if os.path.exists(path):
            with open(path) as f:
                saved = json.load(f)
            saved = saved[key] if key else saved
            break
    if saved is None:
        raise FileNotFoundError(
            f"{run} holds no config.json or summary.json: the run's settings are unknown"
        )
    fields = {f.name for f in dataclasses.fields(cg.CompassGaitConfig)}
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
    base = cg.CompassGaitConfig(**{k: v for k, v in kwargs.items() if k in fields})
    if overrides:
        parsed = build_config(cg.CompassGaitConfig, overrides)  # checks names and values
        base = dataclasses.replace(base, **{k: getattr(parsed, k) for k in overrides})
    return base


def load_learner(config: cg.CompassGaitConfig, checkpoint: str, policy: str = "last"):
    """The learner of ``config`` with ``checkpoint`` loaded, its horizon ``config``'s.

    Args:
        config: the run's settings (``horizon_seconds`` may differ from the run's).
        checkpoint: a ``checkpoint.pt``.
        policy: ``"last"`` (the checkpoint's policy) or ``"best"`` (its best trial's).

    Where ``config``'s GP would see other inputs than the checkpoint's (another
    ``strike_input``, say), the checkpoint is branched (:meth:`~torchpilco.PILCO.branch`)
    and its "GP" is one fitted afresh to its data.
    """
    learner = cg.make_learner(config)
    state = torch.load(checkpoint, weights_only=True)
    # a diagnosis may look further than the run did
    state["max_horizon"] = learner.max_horizon
    if state.get("model") is not None and not learner._same_gp_inputs(state):
        # ``--set`` changed the GP's inputs (e.g. strike_input=true on a run without
        # it): the checkpoint's data and policy, a GP fitted to them afresh
        learner.branch(checkpoint)
        learner.fit_model()
    else:
        learner.load_state_dict(state)
    learner.horizon = learner.max_horizon
    if policy not in ("last", "best"):
        raise ValueError(f"policy must be 'last' or 'best', got {policy!r}")
    if policy == "best":
        if learner.best_trial is None:
            raise ValueError(f"{checkpoint} holds no trial yet")
        learner.load_best_trial_policy()
    return learner


def true_costs(
    learner, config: cg.CompassGaitConfig, starts: int, seed_base: int
) -> dict[str, Any]:
    """Walks of ``test_seconds`` from ``starts`` draws of ``p(x_0)``.

    Returns:
        ``cost``: the `(T+1)` mean cost per step over the learner's horizon ``T`` (a
        fallen walker pays 1 per missing step), and the per-start lists ``success``,
        ``steps``, ``distance``, ``fell``, ``time`` (s walked), ``start`` (the state at
        `t = 0`) and ``start_cost`` (that start's mean cost per step over ``T``).
    """
    cfg = config.effective()
    env = cg.make_env(cfg)
    T = learner.horizon
    C = np.empty((starts, T + 1))
    keys = ("success", "steps", "distance", "fell", "time", "start", "start_cost")
    out: dict[str, list[Any]] = {k: [] for k in keys}
    act = learner._policy_action
    for i in range(starts):
        w = cg.walk(env, act, cfg.test_seconds, seed=seed_base + i)
        C[i] = cg.step_costs(learner.cost, w["states"], T)
        out["success"].append(cg.walk_succeeded(w, cfg))
        out["steps"].append(int(w["num_steps"]))
        out["distance"].append(float(w["distance"]))
        out["fell"].append(bool(w["fell"]))
        out["time"].append(float(w["time"]))
        out["start"].append(np.asarray(w["states"][0], dtype=np.float64).tolist())
        out["start_cost"].append(float(C[i].mean()))
    env.close()
    return {"cost": C.mean(0), **out}


def predicted_costs(
    learner, model, particles: int, seed: int, start: Gaussian | None = None
) -> dict[str, np.ndarray]:
    """`(T+1)` expected costs per step under ``model`` from ``start`` (default: the
    trials' ``p(x_0)``, the learner's ``initial_state``, not the search's): moment
    matching (not for a GP with the strike input, which predicts at points only) and
    particles."""
    saved = learner.propagator
    out = {}
    props = [("particles", make_propagator("particles", particles, seed))]
    if not getattr(model, "points_only", False):
        props.insert(0, ("moment_matching", make_propagator("moment_matching")))
    try:
        with torch.no_grad():
            for name, prop in props:
                learner.propagator = prop
                out[name] = learner.predict(initial_state=start, model=model)[1].numpy()
    finally:
        learner.propagator = saved
    return out


def start_predictions(
    learner, model, true: dict[str, Any], per_group: int, particles: int, seed: int
) -> list[dict[str, Any]]:
    """The models' cost per step from single starts of :func:`true_costs`, beside the truth.

    Args:
        learner: the learner (its policy, cost, horizon).
        model: the GP to predict with.
        true: the output of :func:`true_costs`.
        per_group: how many of the starts that pass the success test, and of those
            that fail it (the first of each, in the order drawn).
        particles, seed: the particle propagator's size and seed.

    Returns:
        One row per start: ``index``, ``success``, ``time`` (s walked), ``true`` (its
        cost per step) and ``moment_matching`` (not for a points-only GP) / ``particles``,
        the predictions from ``N(x_0, 1e-8 I)``.
    """
    ok = np.asarray(true["success"], dtype=bool)
    chosen = [*np.flatnonzero(ok)[:per_group], *np.flatnonzero(~ok)[:per_group]]
    rows = []
    for i in chosen:
        x0 = torch.as_tensor(true["start"][i], dtype=torch.float64)
        start = Gaussian(x0, 1e-8 * torch.eye(x0.numel(), dtype=torch.float64))
        pred = predicted_costs(learner, model, particles, seed, start)
        rows.append(
            {
                "index": int(i),
                "success": bool(ok[i]),
                "time": float(true["time"][i]),
                "true": float(true["start_cost"][i]),
                **{k: float(np.mean(v)) for k, v in pred.items()},
            }
        )
    return rows


def mean_path(learner, model, x0: torch.Tensor) -> np.ndarray:
    """`(T+1) x D` path of ``model``'s mean from the point ``x0`` (`D`) under the
    learner's policy over its horizon ``T``: ``x_{t+1} = K x_t + E[Delta | z_t, u_t]``
    (``z_t`` the augmented state, ``u_t = pi(z_t)``), the model's expected step
    without its spread."""
    xs = x0.to(learner.dtype)[None]
    path = [xs[0]]
    dims = learner.policy_dims
    with torch.no_grad():
        for _ in range(learner.horizon):
            zs = learner.augment.points(xs) if learner.augment is not None else xs
            u = learner.policy(zs if dims is None else zs[..., list(dims)])
            mean, _ = model.posterior(torch.cat([zs, u], -1))
            k = model.carry()
            xs = (xs if k is None else k * xs) + mean
            path.append(xs[0])
    return torch.stack(path).numpy()


def plot(curves: dict[str, np.ndarray], dt: float, path: str, title: str) -> str:
    """The per-step cost curves against time (a PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, c in curves.items():
        style = "k-" if name == "true walker" else "--" if "refit" in name else "-"
        ax.plot(np.arange(len(c)) * dt, c, style, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("expected cost per step")
    ax.set_ylim(0, 1.05)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="a compass-gait run's output directory")
    ap.add_argument("--checkpoint", default="", help=f"default: RUN/{CHECKPOINT_FILE}")
    ap.add_argument("--policy", default="last", choices=("last", "best"))
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--starts", type=int, default=100, help="starts of the success test")
    ap.add_argument("--seed-base", type=int, default=50_000, help="their first seed")
    ap.add_argument("--horizon", type=float, default=0.0, help="seconds (default: the run's)")
    ap.add_argument("--particles", type=int, default=400)
    ap.add_argument("--refit", action="store_true", help="also the GP refitted to all data")
    ap.add_argument(
        "--start-predictions",
        type=int,
        default=0,
        metavar="N",
        help="the models' prediction from N starts that pass the test and N that fail it",
    )
    ap.add_argument(
        "--mean-path",
        action="store_true",
        help="the GPs' mean path from the first start beside the walker's, every 0.5 s",
    )
    ap.add_argument(
        "--search", action="store_true", help="search a policy on the refitted GP first"
    )
    ap.add_argument(
        "--search-from",
        default="checkpoint",
        help="'checkpoint', 'random' or a policy file written by --save-policy",
    )
    ap.add_argument("--save-policy", default="", help="write the measured policy here")
    ap.add_argument("--png", default="", help="write the cost curves here")
    ap.add_argument("--json", default="", help="write the numbers here")
    args = ap.parse_args(argv)
    if args.starts < 1:
        raise SystemExit(f"--starts must be positive, got {args.starts}")
    if args.start_predictions < 0:
        raise SystemExit(f"--start-predictions must be >= 0, got {args.start_predictions}")
    torch.set_default_dtype(torch.float64)
    try:
        over = parse_sets(args.set)
        if args.horizon > 0:
            over["horizon_seconds"] = str(args.horizon)
        parse_fields(cg.CompassGaitConfig, over)  # before the run's files are read
    except ValueError as err:
        ap.error(str(err))
    try:
        config = load_config(args.run, over)
    except (ValueError, FileNotFoundError) as err:
        ap.error(str(err))
    ck = args.checkpoint or os.path.join(args.run, CHECKPOINT_FILE)
    learner = load_learner(config, ck, args.policy)
    if learner.model is None:
        raise SystemExit(f"{ck} holds no model yet")
    cfg = config.effective()
    if learner.horizon * cfg.dt > cfg.test_seconds + 1e-9:
        raise SystemExit(
            f"the horizon ({learner.horizon * cfg.dt:g} s) is longer than the test's walks "
            f"(test_seconds = {cfg.test_seconds:g})"
        )
    searched: dict[str, Any] = {}
    if args.search:
        # 0. the script's own search, on the GP the next search of the run would use
        learner.fit_model()
        if args.search_from == "random":
            learner.policy.load_state_dict(cg.make_learner(config).policy.state_dict())
        elif args.search_from != "checkpoint":
            learner.policy.load_state_dict(torch.load(args.search_from, weights_only=True))
        opt = learner.optimize_policy()
        searched = {k: opt[k] for k in ("objective_before", "objective_after", "evaluations")}
        searched["from"] = args.search_from
    # 1. the success test, on many starts and on the run's own ten
    true = true_costs(learner, config, args.starts, args.seed_base)
    k, n = int(sum(true["success"])), args.starts
    lo, hi = success_interval(k, n)
    test = cg.evaluate_policy(learner._policy_action, config, learner.cost)
    # 2. the models' view of the same policy
    curves = {"true walker": true["cost"]}
    models = {"checkpoint's GP": learner.model}
    if args.search:
        models = {"refitted GP": learner.model}  # the search's own model
    elif args.refit:
        learner.model = copy.deepcopy(learner.model)
        models["refitted GP"] = learner.fit_model()
    for name, model in models.items():
        for prop, c in predicted_costs(learner, model, args.particles, cfg.seed).items():
            curves[f"{name}: {prop}"] = c
    by_start = {
        name: start_predictions(
            learner, model, true, args.start_predictions, args.particles, cfg.seed
        )
        for name, model in models.items()
        if args.start_predictions
    }
    paths: dict[str, list[list[float]]] = {}
    if args.mean_path:
        env = cg.make_env(cfg)
        walked = cg.walk(env, learner._policy_action, cfg.test_seconds, seed=args.seed_base)
        env.close()
        paths["true walker"] = np.asarray(walked["states"])[: learner.horizon + 1].tolist()
        x0 = torch.as_tensor(true["start"][0], dtype=torch.float64)
        for name, model in models.items():
            paths[f"{name}: mean"] = mean_path(learner, model, x0).tolist()
    T = learner.horizon
    row = {
        "checkpoint": ck,
        "iteration": learner.iteration,
        "policy": args.policy,
        "data_seconds": learner.data_seconds,
        "horizon_seconds": T * cfg.dt,
        "successes": k,
        "starts": n,
        "success_rate": k / n,
        "wilson_95": [lo, hi],
        "mean_steps": float(np.mean(true["steps"])),
        "mean_distance": float(np.mean(true["distance"])),
        "falls": int(sum(true["fell"])),
        "test_successes": int(test["successes"]),
        "cost_per_step": {name: float(np.mean(c)) for name, c in curves.items()},
        "curves": {name: c.tolist() for name, c in curves.items()},
        "starts_walked": [bool(v) for v in true["success"]],
        "starts_time": true["time"],
        "starts_x0": true["start"],
        "start_predictions": by_start,
        "mean_paths": paths,
        "search": searched,
    }
    print(
        f"{ck} (iteration {row['iteration']}, {args.policy} policy, "
        f"{row['data_seconds']:.1f} s of data)\n"
        f"  success: {k}/{n} starts ({k / n:.0%}, 95% interval {lo:.0%}-{hi:.0%}), "
        f"{row['falls']} falls, {row['mean_steps']:.1f} steps, {row['mean_distance']:.2f} m; "
        f"the run's 10-start test: {row['test_successes']}/10"
    )
    if searched:
        print(
            f"  the search on the refitted GP, from the {searched['from']} policy: objective "
            f"{searched['objective_before']:.4f} -> {searched['objective_after']:.4f} "
            f"({searched['evaluations']} evaluations)"
        )
    print(f"  expected cost per step over {T * cfg.dt:g} s from p(x_0):")
    for name, v in row["cost_per_step"].items():
        print(f"    {name:34s} {v:.3f}")
    for name, rows in by_start.items():
        print(f"  {name} from single starts (cost per step over {T * cfg.dt:g} s):")
        for label, walked in (("walk", True), ("fail", False)):
            group = [r for r in rows if r["success"] == walked]
            if not group:
                print(f"    starts that {label}: none among the {n}")
                continue
            keys = [k for k in ("true", "moment_matching", "particles") if k in group[0]]
            means = ", ".join(
                f"{k.replace('_', ' ')} {np.mean([r[k] for r in group]):.3f}" for k in keys
            )
            print(f"    {len(group):3d} starts that {label}: {means}")
    if paths:
        every = max(1, round(0.5 / cfg.dt))
        print(f"  the state from the first start, every {every * cfg.dt:g} s:")
        for name, path in paths.items():
            print(f"    {name}:")
            for t in range(0, len(path), every):
                cells = " ".join(f"{v:6.2f}" for v in path[t])
                print(f"      {t * cfg.dt:5.1f} s  {cells}")
    if args.save_policy:
        torch.save(learner.policy.state_dict(), args.save_policy)
    if args.png:
        plot(curves, cfg.dt, args.png, f"iteration {row['iteration']}: {k}/{n} starts walk")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(row, f, indent=1)
    return row


if __name__ == "__main__":
    main()
