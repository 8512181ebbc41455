"""Learning experiments: plain dataclass configurations and ``run(config)`` functions.

This package is where the library meets the simulators: its modules may import
``gymnasium`` and ``walkers`` (inside functions, so that importing
:mod:`torchpilco.experiments` stays light). The ``torchpilco`` command line
(:mod:`torchpilco.cli`) runs them by name.

Every configuration has the fields ``seed``, ``iterations``, ``propagator``,
``out``, ``recording`` and ``resume`` (the command line's flags); the rest are
task settings.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from torchpilco._io import write_json

__all__ = [
    "PROPAGATORS",
    "ExperimentResult",
    "make_propagator",
    "optimizer_keep",
    "recording_path",
    "run_from_argv",
    "success_interval",
    "summarize",
    "write_json",
]

#: the propagators an experiment can name
PROPAGATORS = ("moment_matching", "particles", "linearization")


def make_propagator(
    name: str,
    num_particles: int = 200,
    seed: int = 0,
    gradient: str = "reparameterization",
    fresh_random_numbers: bool = False,
):
    """A propagator by name.

    Args:
        name: ``"moment_matching"``, ``"particles"`` or ``"linearization"``.
        num_particles: ``N`` for ``"particles"``.
        seed: seed of the particles' random numbers.
        gradient: the particles' gradient estimator (``ParticleSampling(gradient=...)``);
            any but the pathwise default draws fresh random numbers at every evaluation
            (it estimates the expected objective's gradient, for Adam).
        fresh_random_numbers: the particles draw fresh random numbers at every
            evaluation with the pathwise gradient too (a CMA-ES population: every
            generation is valued on new draws, so that it cannot fit one set).

    Returns:
        The :class:`~torchpilco.Propagator`.
    """
    from torchpilco.propagation import Linearization, MomentMatching, ParticleSampling

    if name == "moment_matching":
        return MomentMatching()
    if name == "particles":
        crn = gradient == "reparameterization" and not fresh_random_numbers
        return ParticleSampling(
            num_particles=num_particles, seed=seed, gradient=gradient, common_random_numbers=crn
        )
    if name == "linearization":
        return Linearization()
    raise ValueError(f"unknown propagator {name!r}; choose one of {', '.join(PROPAGATORS)}")


def optimizer_keep(propagator) -> str:
    """``PILCOConfig.keep`` for a propagator: ``"best"`` for a deterministic objective,
    ``"last"`` for particles with fresh random numbers at every evaluation."""
    return "best" if getattr(propagator, "common_random_numbers", True) else "last"


def success_interval(
    successes: int, trials: int, z: float = 1.959963984540054
) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95% for the default ``z``).

    A test of a few starts says little: 7 successes in 10 give ``(0.40, 0.89)``.

    Args:
        successes: ``k``, with ``0 <= k <= n``.
        trials: ``n > 0``.
        z: the standard normal quantile of the interval's level (97.5%: a 95% interval).

    Returns:
        ``(low, high)``, within ``[0, 1]``.
    """
    if trials <= 0:
        raise ValueError(f"trials must be positive, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, {trials}], got {successes}")
    p = successes / trials
    den = 1 + z**2 / trials
    mid = (p + z**2 / (2 * trials)) / den
    half = z * math.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / den
    # at k = 0 or k = n one end is exactly 0 or 1 (round-off would miss it)
    low = 0.0 if successes == 0 else max(0.0, mid - half)
    high = 1.0 if successes == trials else min(1.0, mid + half)
    return low, high


def recording_path(out: str, recording: str | None) -> str | None:
    """The ``.rrd`` path of a run: ``"auto"`` (or None) gives ``<out>/run.rrd``, ``"none"`` no file."""
    if recording is None or recording.strip().lower() == "auto":
        return os.path.join(out, "run.rrd")
    if recording.strip().lower() in ("", "none", "off"):
        return None
    return recording


@dataclass
class ExperimentResult:
    """What an experiment's ``run`` returns.

    Attributes:
        learner: the :class:`~torchpilco.PILCO` learner (data, model, policy, records).
        records: the learning curve (one dict per iteration).
        solved: whether the task's success criterion was met in some iteration.
        solved_at_seconds: total seconds of data, the successful trial included, at
            the first success (``nan`` if never).
        summary: JSON-able summary (also written to ``<out>/summary.json``).
    """

    learner: Any
    records: list[dict[str, Any]]
    solved: bool
    solved_at_seconds: float
    summary: dict[str, Any] = field(default_factory=dict)


def run_from_argv(config_cls: type, run: Any, argv: list[str] | None = None) -> int:
    """``python -m torchpilco.experiments.<name> [key=value ...]``: build, run, print.

    Args:
        config_cls: the experiment's dataclass configuration.
        run: its ``run(config)``, returning a result with a ``files`` dict.
        argv: the ``key=value`` overrides (default ``sys.argv[1:]``).

    Returns:
        The exit status (0); the result's files are printed as JSON.
    """
    import logging
    import sys

    import torch

    from torchpilco.cli import build_config

    args = sys.argv[1:] if argv is None else argv
    bad = [a for a in args if "=" not in a]
    if bad:
        raise SystemExit(
            f"arguments must be key=value overrides of {config_cls.__name__}, got {bad}"
        )
    overrides = dict(a.split("=", 1) for a in args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_default_dtype(torch.float64)
    result = run(build_config(config_cls, overrides))
    print(json.dumps(result.files, indent=1))
    return 0


def summarize(task: str, config, learner) -> ExperimentResult:
    """Summary of a finished run from its records (their ``solved`` flags), written to JSON."""
    records = learner.records
    solved = [r for r in records if r.get("solved")]
    solved_at = solved[0]["data_seconds_after"] if solved else math.nan
    times = [r["seconds"] for r in records]
    summary = {
        "task": task,
        "config": dict(vars(config)),
        "solved": bool(solved),
        "solved_at_seconds": solved_at,
        "iterations": learner.iteration,
        "data_seconds": learner.data_seconds,
        "seconds_per_iteration": float(np.mean(times)) if times else math.nan,
        "learning_curve": learner.learning_curve(),
        "solved_per_iteration": [bool(r.get("solved")) for r in records],
        "test_mean_returns": [r.get("test_mean_return") for r in records],
        "crashed": [r["crashed"] for r in records],
    }
    write_json(os.path.join(config.out, "summary.json"), summary)
    return ExperimentResult(learner, records, bool(solved), solved_at, summary)
