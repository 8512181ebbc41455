"""How often does a compass gait learner's first start learn, and does the policy's draw matter?

A *first start* is a learner's first iterations from its own random torques. This script
runs the first ``--iterations`` iterations of many seeds (the ``walk`` preset with
``exploration=-0.75``; ``--set`` changes more) with the initial policy drawn three ways,
the random torques the same in all three (they come from the loop's generator, which the
policy's draw leaves alone):

* ``A``: the seed's own draw, ``torch.Generator().manual_seed(seed)``: the CLI's run;
* ``B``: another small seed, ``manual_seed(seed + 1000)``;
* ``C``: a 63-bit seed, as a new start of the learner draws it
  (``fresh_policy_data="new"`` seeds its generator with ``rng.integers(2**63 - 1)``).

It prints, per seed and arm, the test successes of each iteration (the objective after
the search in brackets; ``*`` marks a success, 9 of 10 test starts), and per arm how many
seeds learn, with a one-sided Fisher exact test of ``A`` against each other arm. Results
go, one JSON line per run, to ``--out``; a re-run with the same ``--set`` and
``--iterations`` skips the runs already there (and reports only runs of those settings).

Usage (about 10 s per run and worker on 2 cores)::

    python benchmarks/compass_gait_first_starts.py --seeds 40-79 --out runs/first_starts.jsonl
    python benchmarks/compass_gait_first_starts.py --seeds 0-3 --arms A --iterations 1 \
        --out /tmp/fs.jsonl
"""

from __future__ import annotations

import argparse
import collections
import json
import os
from collections.abc import Sequence
from multiprocessing import Pool

import numpy as np
import torch
from scipy.stats import fisher_exact
from tqdm import tqdm

from torchpilco.cli import parse_fields, parse_sets
from torchpilco.experiments import compass_gait as cg

ARMS = ("A", "B", "C")


def policy_generator(seed: int, arm: str) -> torch.Generator | None:
    """The generator of arm ``arm``'s initial policy (``None``: the seed's own draw)."""
    if arm == "A":
        return None
    if arm == "B":
        return torch.Generator().manual_seed(seed + 1000)
    if arm == "C":
        return torch.Generator().manual_seed(
            int(np.random.default_rng(seed + 10**6).integers(2**63 - 1))
        )
    raise ValueError(f"unknown arm {arm!r}; the arms are {ARMS}")


def settings(sets: Sequence[str]) -> dict:
    """The config fields of ``--set FIELD=VALUE`` texts (a clear error for a bad one)."""
    return parse_fields(cg.CompassGaitConfig, parse_sets(sets))


def job_config(seed: int, iterations: int, sets: Sequence[str]) -> cg.CompassGaitConfig:
    """The configuration of one seed's run: the walk preset with ``exploration=-0.75``,
    these settings on top (``--set exploration=...`` included)."""
    fields = {"exploration": -0.75, **settings(sets)}
    return cg.CompassGaitConfig.from_preset(
        "walk", seed=seed, iterations=iterations, progress=False, **fields
    ).effective()


def first_start(job: tuple[int, str, int, tuple[str, ...]]) -> dict:
    """One seed's first iterations under one arm: `[iteration, data (s), successes, objective]`."""
    seed, arm, iterations, sets = job
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)  # as compass_gait.run does (the draw depends on it)
    cfg = job_config(seed, iterations, sets)
    learner = cg.make_learner(cfg)
    g = policy_generator(seed, arm)
    if g is not None:
        with torch.no_grad():
            learner.policy.init_random(g)
    out: list[list[float]] = []

    def after(lrn, rec) -> bool:
        test = cg.evaluate_policy(lrn._policy_action, cfg, lrn.cost)
        out.append(
            [rec["iteration"], rec["data_seconds"], test["successes"], rec["objective_after"]]
        )
        return bool(test["solved"])

    learner.learn(iterations, callback=after)
    return {
        "seed": seed,
        "arm": arm,
        "set": list(sets),
        "max_iterations": iterations,
        "iterations": out,
    }


def _arm_moments(by: dict[int, dict[str, list]], arm: str) -> str:
    """The arm's median objective after the first search, and the mean length of its
    first trials (data before iteration 2 less data before iteration 1) over the seeds
    that went on to a second iteration: how optimistic the first model is."""
    runs = [its[arm] for its in by.values() if arm in its]
    first = [its[0][3] for its in runs]
    trials = [its[1][1] - its[0][1] for its in runs if len(its) > 1]
    text = f"; first objective {np.median(first):.3f} (median)" if first else ""
    if trials:
        text += f", first trials {np.mean(trials):.2f} s (mean of {len(trials)})"
    return text


def report(rows: list[dict], arms: str, success_min: int) -> None:
    """The per-seed table and the per-arm counts."""
    by: dict[int, dict[str, list]] = collections.defaultdict(dict)
    for r in rows:
        by[r["seed"]][r["arm"]] = r["iterations"]
    learned, runs = collections.Counter(), collections.Counter()
    print("seed | " + " | ".join(arms))
    for s in sorted(by):
        cells = []
        for a in arms:
            its = by[s].get(a)
            if its is None:
                cells.append("-")
                continue
            ok = any(it[2] >= success_min for it in its)
            runs[a] += 1
            learned[a] += ok
            cells.append(" ".join(f"{it[2]:g} ({it[3]:.3f})" for it in its) + (" *" if ok else ""))
        print(f"{s} | " + " | ".join(cells))
    for a in arms:
        print(f"arm {a}: {learned[a]}/{runs[a]} seeds learn" + _arm_moments(by, a))
    for a in arms:
        if a == "A" or "A" not in arms or not runs[a] or not runs["A"]:
            continue
        table = [[learned["A"], runs["A"] - learned["A"]], [learned[a], runs[a] - learned[a]]]
        p = fisher_exact(table, alternative="greater").pvalue
        print(f"A against {a}: one-sided Fisher exact p = {p:.3f}")


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="40-79")
    ap.add_argument("--arms", default="ABC")
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", default="runs/compass_gait_first_starts.jsonl")
    args = ap.parse_args(argv)
    try:  # an unknown arm or a bad setting fails here, not in a worker
        for a in args.arms:
            policy_generator(0, a)
        seeds = cg.parse_seeds(args.seeds)
        cfg = job_config(seeds[0], args.iterations, args.set)
        cfg.validate()  # fields that do not fit together
        success_min = cfg.success_min
    except ValueError as err:
        ap.error(str(err))
    rows = []
    if os.path.exists(args.out):  # the runs of these settings already there
        with open(args.out) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        rows = [r for r in rows if r["set"] == args.set and r["max_iterations"] == args.iterations]
    done = {(r["seed"], r["arm"]) for r in rows}
    jobs = [
        (s, a, args.iterations, tuple(args.set))
        for s in seeds
        for a in args.arms
        if (s, a) not in done
    ]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with Pool(args.workers, maxtasksperchild=1) as pool, open(args.out, "a") as f:
        for r in tqdm(pool.imap_unordered(first_start, jobs), total=len(jobs), desc="runs"):
            rows.append(r)
            f.write(json.dumps(r) + "\n")
            f.flush()
    wanted = set(seeds)
    report([r for r in rows if r["seed"] in wanted], args.arms, success_min)


if __name__ == "__main__":
    main()
