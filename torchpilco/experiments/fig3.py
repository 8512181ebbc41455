"""Paper Fig. 3 from the command line: ``torchpilco fig3 --out outputs/fig3``."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["Fig3Config", "run"]


@dataclass
class Fig3Config:
    """Settings of the uncertainty-propagation figure.

    Attributes:
        out: output directory (PNG and JSON).
        seed: random seed of data and samples.
        num_train: training points of the 1-D GP.
        input_mean: mean of the Gaussian input.
        input_std: its standard deviation.
        num_mc: Monte Carlo samples of the true predictive distribution.
        num_particles: particles of the particle propagator.
        smoke: fewer samples (also set by ``TORCHPILCO_SMOKE_TEST=1``).
    """

    out: str = "outputs/fig3"
    seed: int = 0
    num_train: int = 8
    input_mean: float = 1.0
    input_std: float = 0.45
    num_mc: int = 500_000
    num_particles: int = 1_000
    smoke: bool = False


def run(config: Fig3Config) -> dict:
    """Train the GP, propagate one Gaussian three ways, write the figure and the numbers.

    Returns:
        The numbers per method (``mean``, ``var``, ``kl``, ``nll``) and the Monte Carlo moments.
    """
    import matplotlib

    matplotlib.use("Agg")
    from torchpilco.plotting import plot_uncertainty_propagation, uncertainty_propagation_demo

    smoke = config.smoke or os.environ.get("TORCHPILCO_SMOKE_TEST") == "1"
    result = uncertainty_propagation_demo(
        num_train=config.num_train,
        input_mean=config.input_mean,
        input_std=config.input_std,
        num_mc=20_000 if smoke else config.num_mc,
        num_particles=config.num_particles,
        seed=config.seed,
    )
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / "fig3_uncertainty_propagation.png"
    plot_uncertainty_propagation(result, png)
    numbers = {
        "config": asdict(config),
        "monte_carlo": {"mean": result.mc_mean, "var": result.mc_var},
        "methods": result.methods,
    }
    (out / "fig3_numbers.json").write_text(json.dumps(numbers, indent=2))
    print(result.table())
    print(f"wrote {png} and {out / 'fig3_numbers.json'}")
    return numbers
