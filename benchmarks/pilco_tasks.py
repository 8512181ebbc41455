"""Data efficiency of PILCO on the classic tasks: cart-pole swing-up and ``Pendulum-v1``.

Targets (issue "Policy search ... proven on swing-up tasks"):

* cart-pole: swung up and balanced after at most 20 s of interaction data (the
  4 s random rollout and the trials included) in at least 8 of 10 seeds;
* ``Pendulum-v1``: mean return above -200 over 10 standard test episodes after at
  most 10 s of interaction data;

each for moment matching and for particles. For ``Pendulum-v1`` moment matching
plans from a mixture of 8 Gaussians over the environment's uniform reset
distribution, particles from particles of that distribution (``x0 = "auto"``);
the trials start from Gymnasium's resets in both. Every run stops at its first success
or when the data budget is spent. Runs resume from their checkpoints, so an
interrupted benchmark continues where it stopped when started again with the same
arguments (finished runs are read back from their ``summary.json``).

Usage::

    python benchmarks/pilco_tasks.py                                 # everything, 10 seeds
    python benchmarks/pilco_tasks.py --tasks cartpole --propagators moment_matching --seeds 3
    python benchmarks/pilco_tasks.py --jobs 2 --out benchmarks/results/pilco_tasks
    python benchmarks/pilco_tasks.py --report-only                   # table of what is done

Prints a table (success rate, seconds of data at success, wall time per
iteration) and writes ``results.json`` and ``learning_curves.png`` (for
``Pendulum-v1`` also ``learning_curves_pendulum_returns.png``, the test returns) into
``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

#: data budget (s) and success threshold of each task
BUDGETS = {"cartpole": 20.0, "pendulum": 10.0}
REQUIRED = {"cartpole": 8, "pendulum": None}  # successes needed out of 10 (None: report)


def make_config(task: str, propagator: str, seed: int, out: str, overrides: dict[str, str]):
    """The experiment configuration of one run, with iterations to spend the data budget."""
    from torchpilco.cli import build_config

    if task == "cartpole":
        from torchpilco.experiments.cartpole import CartPoleConfig as cls
    elif task == "pendulum":
        from torchpilco.experiments.pendulum import PendulumConfig as cls
    else:
        raise ValueError(f"unknown task {task!r}")
    cfg = build_config(cls, overrides)
    cfg.seed, cfg.propagator, cfg.out = seed, propagator, out
    cfg.resume, cfg.progress, cfg.stop_when_solved = True, False, True
    if task == "cartpole":
        trial, first = cfg.horizon_seconds, cfg.initial_random_seconds
    else:
        trial, first = cfg.horizon * cfg.dt, cfg.initial_random_steps * cfg.dt
    cfg.iterations = max(0, int(math.floor((BUDGETS[task] - first) / trial + 1e-9)))
    return cfg


def run_one(
    task: str, propagator: str, seed: int, out: str, overrides: dict[str, str], threads: int
):
    """One learning run in this process; returns its summary (also in ``out/summary.json``)."""
    import torch

    torch.set_num_threads(threads)
    torch.set_default_dtype(torch.float64)
    cfg = make_config(task, propagator, seed, out, overrides)
    summary_path = os.path.join(out, "summary.json")
    if os.path.exists(summary_path):
        with open(summary_path) as f:
            done = json.load(f)
        if done.get("solved") or done.get("iterations", 0) >= cfg.iterations:
            return done
    if task == "cartpole":
        from torchpilco.experiments.cartpole import run
    else:
        from torchpilco.experiments.pendulum import run
    t0 = time.perf_counter()
    result = run(cfg)
    result.summary["wall_seconds"] = time.perf_counter() - t0
    from torchpilco.experiments import write_json

    write_json(summary_path, result.summary)
    return result.summary


def _summaries(args) -> dict[tuple[str, str], list[dict[str, Any]]]:
    found: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for task in args.tasks:
        for prop in args.propagators:
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                path = os.path.join(args.out, task, prop, f"seed{seed}", "summary.json")
                if os.path.exists(path):
                    with open(path) as f:
                        found.setdefault((task, prop), []).append(json.load(f))
    return found


def aggregate(runs: list[dict[str, Any]], task: str) -> dict[str, Any]:
    """Success count, seconds of data at success and wall time per iteration of some runs."""
    budget = BUDGETS[task]
    ok = [r for r in runs if r.get("solved") and (r.get("solved_at_seconds") or math.inf) <= budget]
    at = [r["solved_at_seconds"] for r in ok]
    per_iter = [r["seconds_per_iteration"] for r in runs if r.get("seconds_per_iteration")]
    return {
        "runs": len(runs),
        "successes": len(ok),
        "success_rate": len(ok) / len(runs) if runs else math.nan,
        "seeds_solved": [r["config"]["seed"] for r in ok],
        "data_seconds_at_success_mean": float(np.mean(at)) if at else math.nan,
        "data_seconds_at_success_max": float(np.max(at)) if at else math.nan,
        "seconds_per_iteration_mean": float(np.mean(per_iter)) if per_iter else math.nan,
        "crashed_iterations": int(sum(sum(r.get("crashed", [])) for r in runs)),
    }


def table(found, args) -> tuple[str, dict[str, Any]]:
    rows = [
        f"{'task':<10} {'propagator':<16} {'solved':>8} {'budget s':>9} {'data s at success':>18} "
        f"{'s / iteration':>14} {'crashes':>8}"
    ]
    results: dict[str, Any] = {}
    for task in args.tasks:
        for prop in args.propagators:
            runs = found.get((task, prop), [])
            agg = aggregate(runs, task)
            results[f"{task}/{prop}"] = {**agg, "per_seed": runs}
            at = (
                f"{agg['data_seconds_at_success_mean']:.1f} (max {agg['data_seconds_at_success_max']:.1f})"
                if agg["successes"]
                else "-"
            )
            rows.append(
                f"{task:<10} {prop:<16} {agg['successes']:>3}/{agg['runs']:<4} {BUDGETS[task]:>9.1f} "
                f"{at:>18} {agg['seconds_per_iteration_mean']:>14.1f} {agg['crashed_iterations']:>8}"
            )
    return "\n".join(rows), results


def plot(found, args, path: str) -> None:
    """Learning curves: cost per time step (incurred solid, predicted dashed) against data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.tasks), figsize=(6 * len(args.tasks), 4), squeeze=False)
    colors = {
        "moment_matching": "tab:blue",
        "particles": "tab:orange",
        "linearization": "tab:green",
    }
    for ax, task in zip(axes[0], args.tasks, strict=True):
        for prop in args.propagators:
            for i, r in enumerate(found.get((task, prop), [])):
                lc = r["learning_curve"]
                x = lc["data_seconds_after"]
                c = colors.get(prop, "k")
                ax.plot(
                    x,
                    lc["incurred"],
                    "-o",
                    color=c,
                    alpha=0.6,
                    ms=3,
                    label=prop if i == 0 else None,
                )
                ax.plot(x, lc["predicted"], "--", color=c, alpha=0.4)
        ax.axvline(BUDGETS[task], color="gray", lw=0.8)
        ax.set_title(f"{task}: incurred (solid) and predicted (dashed)")
        ax.set_xlabel("total seconds of data (trial included)")
        ax.set_ylabel("cost per time step")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    if "pendulum" in args.tasks:
        _plot_pendulum_returns(found, args, path.replace(".png", "_pendulum_returns.png"))


def _plot_pendulum_returns(found, args, path: str) -> None:
    """Pendulum-v1's success measure: the mean test return per seed against the data."""
    import matplotlib.pyplot as plt

    props = [p for p in args.propagators if found.get(("pendulum", p))]
    if not props:
        return
    fig, axes = plt.subplots(1, len(props), figsize=(5 * len(props), 3.6), squeeze=False)
    for ax, prop in zip(axes[0], props, strict=True):
        runs = found[("pendulum", prop)]
        solved = 0
        for r in runs:
            x = r["learning_curve"]["data_seconds_after"]
            y = r["test_mean_returns"]
            ok = bool(y) and y[-1] > -200.0
            solved += ok
            ax.plot(x, y, "-o", ms=3, color="tab:green" if ok else "tab:red", alpha=0.7)
        ax.axhline(-200.0, color="k", lw=0.8, ls="--")
        ax.axvline(BUDGETS["pendulum"], color="gray", lw=0.8)
        ax.set_title(f"{prop}: {solved}/{len(runs)} seeds above -200")
        ax.set_xlabel("total seconds of data (trial included)")
        ax.set_ylabel("mean test return (10 episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tasks", default="cartpole,pendulum")
    parser.add_argument("--propagators", default="moment_matching,particles")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--out", default=os.path.join("benchmarks", "results", "pilco_tasks"))
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel (processes)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a configuration field of every run",
    )
    parser.add_argument("--report-only", action="store_true", help="only tabulate finished runs")
    args = parser.parse_args(argv)
    args.tasks = [t for t in args.tasks.split(",") if t]
    args.propagators = [p for p in args.propagators.split(",") if p]
    from torchpilco.cli import parse_sets

    try:  # a bad --set or task fails here, not inside a worker after the others' runs
        overrides = parse_sets(args.overrides)
        for task in args.tasks:
            make_config(task, "moment_matching", 0, "", overrides)
    except ValueError as err:
        parser.error(str(err))
    jobs = [
        (task, prop, seed, os.path.join(args.out, task, prop, f"seed{seed}"))
        for task in args.tasks
        for prop in args.propagators
        for seed in range(args.first_seed, args.first_seed + args.seeds)
    ]
    if not args.report_only:
        if args.jobs > 1:
            with ProcessPoolExecutor(args.jobs) as pool:
                futures = {pool.submit(run_one, *j, overrides, args.threads): j for j in jobs}
                for fut in as_completed(futures):
                    s = fut.result()
                    print(
                        f"done {futures[fut][:3]}: solved={s['solved']} at {s['solved_at_seconds']}",
                        flush=True,
                    )
        else:
            for j in jobs:
                s = run_one(*j, overrides, args.threads)
                print(f"done {j[:3]}: solved={s['solved']} at {s['solved_at_seconds']}", flush=True)
    found = _summaries(args)
    text, results = table(found, args)
    print(text)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump({"budgets": BUDGETS, "results": results, "table": text}, f, indent=1, default=str)
    if found:
        plot(found, args, os.path.join(args.out, "learning_curves.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
