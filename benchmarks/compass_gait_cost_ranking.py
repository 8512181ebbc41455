"""Does the compass gait's cost rank a walk above what PILCO learns instead?

PILCO minimises the expected cost over its horizon, so it can only learn to walk if a walk
costs less over that horizon than the alternatives it finds. This script measures, on
the true walker from 5 test starts, the cost per time step over horizons of 2, 3 and 5 s
(``--horizons``) of three behaviours:

* ``reference``: the hand-made :func:`~torchpilco.experiments.compass_gait.reference_controller`
  (17 steps, 3.1-3.5 m in 10 s; ``dt = 0.1`` s) on the run's walker (with its
  ``toe_off_impulse`` and ``max_leg_angle``);
* ``learned``: the final policy of a finished run (``--run DIR``, e.g. a shuffle of short
  steps that falls after about 4 s), with that run's settings (``--run-set KEY=VALUE``);
* ``zero``: zero torque on the same walker (one vault over the stance foot, then a fall);

for the cost variants of :func:`~torchpilco.experiments.compass_gait.make_cost`
(``velocity_term`` soft_or, stance_weighted, hip_speed or hip_speed_upright in left/right
coordinates, and the stance/swing cost on the stance/swing states of the same walks; the
hip-speed variants read ``v_hip``, the hip's mean speed over each control period, computed
from every walk's hip positions) over a grid of
``velocity_weight``, ``target_speed`` and ``velocity_width`` (and ``velocity_window``,
``--windows``). A fallen walker pays 1 per
missing step, as in the learning curve.

Usage::

    torchpilco compass-gait --out runs/cg_dt005 --set dt=0.05 --iterations 10
    python benchmarks/compass_gait_cost_ranking.py --run runs/cg_dt005 --run-set dt=0.05
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from typing import Any

import numpy as np
import torch

from torchpilco.cli import build_config
from torchpilco.experiments import compass_gait as cg
from walkers.compass_gait import hip_kinematics


def hip_speeds(walk: dict[str, Any], params, dt: float) -> np.ndarray:
    """`T` ``v_hip`` of a walk: its hip's mean speed up the slope over each control period.

    The first entry is the start's instantaneous speed, as the hip-speed env reports it.
    """
    hip = hip_kinematics(np.asarray(walk["states_stance_swing"]), params)
    s_hip = np.asarray(walk["stance_foot_s"]) + hip["position_slope"][:, 0]
    v = np.empty(len(s_hip))
    v[0] = hip["velocity_slope"][0, 0]
    v[1:] = np.diff(s_hip) / dt
    return v


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="output directory of a finished run")
    p.add_argument("--run-set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--starts", type=int, default=5)
    p.add_argument("--horizons", default="2,3,5", help="seconds, comma-separated (at most 10)")
    p.add_argument(
        "--windows", default="0.6", help="velocity_window a_v values (rad), comma-separated"
    )
    args = p.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)

    overrides = dict(kv.partition("=")[::2] for kv in args.run_set)
    run_cfg = dataclasses.replace(
        build_config(cg.CompassGaitConfig, overrides),
        out=args.run,
        progress=False,
        recording="none",
    ).effective()
    # the reference and zero torque walk the run's walker (its push-off and fall
    # threshold) at the reference controller's own control period
    ref_cfg = cg.CompassGaitConfig(
        progress=False,
        toe_off_impulse=run_cfg.toe_off_impulse,
        max_leg_angle=run_cfg.max_leg_angle,
    )
    env = cg.make_env(ref_cfg)
    learner = cg.make_learner(run_cfg)
    learner.resume(args.run)
    seeds = [ref_cfg.test_seed + i for i in range(args.starts)]
    walks = {
        "reference": ([cg.walk(env, None, 10.0, seed=s, swing_torque=cg.reference_controller) for s in seeds], ref_cfg.dt),
        "learned": ([cg.walk(learner.env, cg._policy_fn(learner), 10.0, seed=s) for s in seeds], run_cfg.dt),
        "zero": ([cg.walk(env, None, 10.0, seed=s) for s in seeds], ref_cfg.dt),
    }  # fmt: skip
    params = env.unwrapped.params
    for ws, dt in walks.values():
        for one in ws:
            one["states_hip_speed"] = np.column_stack(
                [np.asarray(one["states"])[:, :4], hip_speeds(one, params, dt)]
            )
    for name, (ws, _) in walks.items():
        print(
            f"{name:>9}: steps {[w['num_steps'] for w in ws]}, distance "
            f"{[round(w['distance'], 2) for w in ws]} m, walked {[round(w['time'], 1) for w in ws]} s"
        )
    print()
    horizons = tuple(float(h) for h in args.horizons.split(","))
    if not all(0 < h <= 10.0 for h in horizons):
        raise SystemExit(f"--horizons must lie in (0, 10] s (the walks are 10 s), got {horizons}")
    windows = tuple(float(a) for a in args.windows.split(","))
    print(
        f"{'cost':>15} {'a_v':>4} {'w_v':>4} {'v*':>4} {'b':>4} | "
        + " | ".join(f"H={h:g} s: ref / learned / zero" for h in horizons)
    )
    variants = [
        ("left_right", "soft_or"),
        ("left_right", "stance_weighted"),
        ("stance_swing", ""),
        ("left_right", "hip_speed"),
        ("left_right", "hip_speed_upright"),
    ]
    for (coords, term), a, w, v, b in itertools.product(
        variants, windows, (1.0, 3.0), (0.3, 0.6, 1.0), (0.3, 0.6)
    ):
        kw: dict[str, Any] = dict(
            coordinates=coords,
            velocity_window=a,
            velocity_weight=w,
            target_speed=v,
            velocity_width=b,
        )
        if term:
            kw["velocity_term"] = term
        cost = cg.make_cost(cg.CompassGaitConfig(**kw))
        key = "states" if coords == "left_right" else "states_stance_swing"
        if term.startswith("hip_speed"):
            key = "states_hip_speed"
        cells = []
        for h in horizons:
            vals = []
            for name in ("reference", "learned", "zero"):
                ws, dt = walks[name]
                T = int(round(h / dt))
                vals.append(np.mean([cg.trajectory_cost(cost, np.asarray(x[key]), T) for x in ws]))
            cells.append(" / ".join(f"{x:.3f}" for x in vals))
        print(
            f"{term or coords:>15} {a:>4g} {w:>4g} {v:>4g} {b:>4g} | "
            + " | ".join(f"{c:>27}" for c in cells)
        )


if __name__ == "__main__":
    main()
