"""Where fixed torques take the compass gait walker, with and without double support.

``CompassGaitParams(double_support=True)`` lets the walker stop on both feet (a heel
strike whose trailing foot cannot lift off, or a walker rolling back onto its rear foot;
docs/walkers/compass_gait.md, *Double support*), which Fig. 4's stop needs. This script
runs the experiment's walker (``CompassGaitConfig.from_preset("walk")``: its start
distribution, control period and push-off) under a few torque laws on the swing leg,
from ``--starts`` starts of that distribution for ``--seconds`` each, both ways, and
counts the starts that walk to the end, stop at rest and fall.

Usage::

    python benchmarks/compass_gait_rests.py
    python benchmarks/compass_gait_rests.py --starts 20 --seconds 10
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from torchpilco.experiments.compass_gait import (
    CompassGaitConfig,
    make_env,
    reference_controller,
    walk,
)

#: torque laws on the swing leg, stance/swing state -> N m
LAWS = {
    "hand-made walker": reference_controller,
    "zero torque": lambda y: 0.0,
    "-5 N m": lambda y: -5.0,
    "+5 N m": lambda y: 5.0,
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--starts", type=int, default=6)
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args(argv)
    base = CompassGaitConfig.from_preset("walk")
    print(
        "| torque on the swing leg | double support | walk to the end | at rest | fall "
        "| distance (mean) |"
    )
    print("|---|---|---|---|---|---|")
    for name, law in LAWS.items():
        for double in (False, True):
            env = make_env(dataclasses.replace(base, double_support=double))
            walks = [
                walk(env, None, args.seconds, seed=s, swing_torque=law) for s in range(args.starts)
            ]
            rest = sum(w["at_rest"] for w in walks)
            fell = sum(w["fell"] for w in walks)
            print(
                f"| {name} | {'yes' if double else 'no'} | {len(walks) - rest - fell} | {rest} "
                f"| {fell} | {np.mean([w['distance'] for w in walks]):.2f} m |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
