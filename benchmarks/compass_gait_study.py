"""The compass gait measurements of the issue (paper Sec. III-A, Figs. 4 and 5).

Runs :func:`torchpilco.experiments.compass_gait.run_study` for several settings and
writes JSON and PNGs into ``--out``, then prints a table:

* ``main``: the default experiment (moment matching, left/right coordinates, height and
  velocity cost) over ``--seeds``: success per seed, seconds of data at success (the
  successful trial included), the Fig. 5 learning curve over the seeds;
* ``ablation``: Fig. 4 on the walker that can stop on both feet (``double_support``):
  the cost on the hip height alone, its test the stop (``goal="stand"``, setting
  ``height_only``), against height and velocity, its test the walk (setting
  ``height_velocity``); the first seed's final gaits as pictures
  (``ablation_height.png``, ``ablation_height_velocity.png``) and as numbers (distance
  walked, final hip velocity, steps, falls, rests and upright rests over the 10 test
  starts);
* ``propagators``: moment matching, linearisation and particles side by side (success
  rate, data needed, wall time);
* ``coordinates``: left/right against stance/swing coordinates (which learns faster);
  with ``plain_rbf`` also the paper's plain RBF policy in left/right coordinates, without
  the mirror-symmetric policy and mirrored data (what the symmetry buys).

Usage (from the repository root; several hours on 2 cores for 5 seeds)::

    nice -n 5 python benchmarks/compass_gait_study.py --out runs/cg_bench --seeds 0-4 \
        --other-seeds 0-1 --workers 2
    python benchmarks/compass_gait_study.py --out /tmp/cg_smoke --seeds 0-1 --smoke   # seconds

Each seed of each setting keeps its checkpoint in ``<out>/<setting>/seed_<s>``, and a
re-run with ``--resume`` continues unfinished seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np

from torchpilco.experiments.compass_gait import (
    CompassGaitConfig,
    gait_strip,
    parse_seeds,
    run_study,
)

PARTS = ("main", "ablation", "propagators", "coordinates")


def _settings(parts: list[str], base: CompassGaitConfig) -> dict[str, CompassGaitConfig]:
    """Setting name -> configuration of the parts asked for."""
    s: dict[str, CompassGaitConfig] = {}
    if any(p in parts for p in ("main", "ablation", "propagators", "coordinates")):
        s["moment_matching"] = base
    if "ablation" in parts:
        s["height_only"] = dataclasses.replace(
            base, cost="height", double_support=True, goal="stand"
        )
        s["height_velocity"] = dataclasses.replace(base, double_support=True)
    if "propagators" in parts:
        s["linearization"] = dataclasses.replace(base, propagator="linearization")
        s["particles"] = dataclasses.replace(base, propagator="particles")
    if "coordinates" in parts:
        s["stance_swing"] = dataclasses.replace(base, coordinates="stance_swing", policy="rbf")
        s["plain_rbf"] = dataclasses.replace(base, policy="rbf", mirror_data=False)
    return s


def _row(name: str, study: dict) -> dict:
    per = study["per_seed"]
    at = [p["solved_at_seconds"] for p in per if p["solved"]]
    return {
        "setting": name,
        "seeds": len(per),
        "success_rate": study["success_rate"],
        "median_s_at_success": float(np.median(at)) if at else math.nan,
        "max_s_at_success": float(np.max(at)) if at else math.nan,
        "final_successes_per_seed": [p["final_successes"] for p in per],
        "final_mean_distance": float(np.mean([p["final_mean_distance"] for p in per])),
        "final_mean_steps": float(np.mean([p["final_mean_steps"] for p in per])),
        "wall_s_per_seed": float(np.mean([p["wall_seconds"] for p in per])),
        "iterations_per_seed": [p["iterations"] for p in per],
        "data_s_per_seed": [p["data_seconds"] for p in per],
        "solved_at_s_per_seed": [p["solved_at_seconds"] for p in per],
    }


def _ablation(out: str, studies: dict[str, dict], cfgs: dict[str, CompassGaitConfig]) -> dict:
    """Fig. 4: pictures of the final gaits and their numbers (first seed's policy)."""
    import torch

    from torchpilco.experiments.compass_gait import evaluate_policy, make_learner

    result = {}
    for name, label in (("height_only", "height"), ("height_velocity", "height_velocity")):
        if name not in studies:
            continue
        seed = studies[name]["seeds"][0]
        cfg = dataclasses.replace(
            cfgs[name], seed=seed, out=os.path.join(out, name, f"seed_{seed}"), resume=True
        )
        learner = make_learner(cfg)
        learner.resume(cfg.out)

        def policy(obs, lrn=learner):
            return lrn._policy_action(obs)

        with torch.no_grad():
            test = evaluate_policy(policy, cfg, learner.cost)
            _, w = gait_strip(policy, cfg, os.path.join(out, f"ablation_{label}.png"), frames=8)
        result[label] = {
            "seed": seed,
            "distance_mean": float(np.mean(test["distance"])),
            "distance_per_start": test["distance"],
            "final_hip_velocity_mean": float(np.mean(test["final_hip_velocity"])),
            "final_hip_velocity_per_start": test["final_hip_velocity"],
            "steps_per_start": test["steps"],
            "starts": len(test["fell"]),
            "falls": int(sum(test["fell"])),
            "rests": test["rests"],
            "stands": test["stands"],
            "strip_walk": {
                "distance": w["distance"],
                "steps": w["num_steps"],
                "fall": w["fall"],
                "final_hip_velocity": w["final_hip_velocity"],
            },
        }
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="runs/compass_gait_study")
    p.add_argument("--seeds", default="0-4")
    p.add_argument(
        "--other-seeds",
        default=None,
        help="seeds of every setting but the main one (default: --seeds)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--parts", default=",".join(PARTS))
    p.add_argument("--smoke", action="store_true", help="tiny runs (seconds), for testing")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    from torchpilco.cli import build_config, parse_sets

    parts = [x.strip() for x in args.parts.split(",") if x.strip()]
    bad = [x for x in parts if x not in PARTS]
    if bad:
        p.error(f"unknown parts {bad}; choose from {PARTS}")
    seeds = parse_seeds(args.seeds)
    try:
        overrides = parse_sets(args.overrides)
        overrides.setdefault("progress", "false")
        base = build_config(CompassGaitConfig, overrides)
        base = dataclasses.replace(base, smoke=args.smoke or base.smoke, resume=args.resume)
        base.validate()  # a bad combination of fields, before any study starts
    except ValueError as err:
        p.error(str(err))
    os.makedirs(args.out, exist_ok=True)
    settings = _settings(parts, base)
    studies: dict[str, dict] = {}
    t0 = time.perf_counter()
    for name, cfg in settings.items():
        s = seeds
        if name != "moment_matching" and args.other_seeds:
            s = parse_seeds(args.other_seeds)
        cfg = dataclasses.replace(cfg, out=os.path.join(args.out, name))
        print(f"== {name}: seeds {s}", flush=True)
        studies[name] = run_study(cfg, s, backend=args.backend, workers=args.workers).summary
        settings[name] = cfg
    rows = [_row(n, st) for n, st in studies.items()]
    report = {
        "seeds": seeds,
        "parts": parts,
        "wall_seconds": time.perf_counter() - t0,
        "table": rows,
        "config": dataclasses.asdict(base),
    }
    if "ablation" in parts:
        report["ablation"] = _ablation(args.out, studies, settings)
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=1, default=lambda v: None)
    # the table
    head = (
        f"{'setting':16s} {'seeds':>5s} {'success':>8s} {'median s':>9s} {'max s':>7s} "
        f"{'dist m':>7s} {'steps':>6s} {'wall s':>7s}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['setting']:16s} {r['seeds']:5d} {r['success_rate']:8.2f} "
            f"{r['median_s_at_success']:9.1f} {r['max_s_at_success']:7.1f} "
            f"{r['final_mean_distance']:7.2f} {r['final_mean_steps']:6.1f} {r['wall_s_per_seed']:7.0f}"
        )
    for r in rows:
        print(f"  {r['setting']}: solved at (s, per seed) {r['solved_at_s_per_seed']}, "
              f"final successes per seed {r['final_successes_per_seed']}")  # fmt: skip
    if "ablation" in report:
        for k, v in report["ablation"].items():
            print(
                f"  ablation {k}: distance {v['distance_mean']:.2f} m, final hip velocity "
                f"{v['final_hip_velocity_mean']:.2f} m/s, falls {v['falls']}/{v['starts']}, "
                f"at rest {v['rests']}/{v['starts']} ({v['stands']} upright)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
