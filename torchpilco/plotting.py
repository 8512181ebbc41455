"""The paper's figures, as matplotlib PNGs.

:func:`uncertainty_propagation_demo` and :func:`plot_uncertainty_propagation`
reproduce Fig. 3: a 1-D GP trained on a few points of a nonlinear function, one
Gaussian input pushed through moment matching, linearisation and particles, each
drawn against the true predictive distribution (a large Monte Carlo sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian
from torchpilco.models.gp_dynamics import GPDynamicsModel
from torchpilco.propagation import Linearization, MomentMatching, ParticleSampling, Propagator

__all__ = [
    "UncertaintyPropagationResult",
    "plot_uncertainty_propagation",
    "uncertainty_propagation_demo",
]


def _default_function(x: Tensor) -> Tensor:
    return torch.sin(2.0 * x) + 0.4 * x**2 - 0.5


@dataclass
class UncertaintyPropagationResult:
    """What :func:`uncertainty_propagation_demo` computed.

    Attributes:
        model: the trained 1-D GP.
        input: the Gaussian input ``p(x)``.
        samples: `N` Monte Carlo samples of the true predictive distribution ``p(f(x))``.
        mc_mean, mc_var: their mean and variance.
        methods: per method name, ``{"mean", "var", "kl", "nll"}``: the predicted
            Gaussian, ``KL(N(mc) || N(method))`` and the average negative log
            likelihood of the Monte Carlo samples under the method's Gaussian.
        train_x, train_y: the training data, `n` each.
    """

    model: GPDynamicsModel
    input: Gaussian
    samples: Tensor
    mc_mean: float
    mc_var: float
    methods: dict[str, dict[str, float]] = field(default_factory=dict)
    train_x: Tensor | None = None
    train_y: Tensor | None = None

    def table(self) -> str:
        """The numbers as a plain-text table."""
        lines = [
            f"{'method':<16}{'mean':>10}{'variance':>12}{'KL(MC||q)':>12}{'NLL':>10}",
            f"{'Monte Carlo':<16}{self.mc_mean:>10.4f}{self.mc_var:>12.5f}{'0':>12}{'':>10}",
        ]
        for name, r in self.methods.items():
            lines.append(
                f"{name:<16}{r['mean']:>10.4f}{r['var']:>12.5f}{r['kl']:>12.4f}{r['nll']:>10.4f}"
            )
        return "\n".join(lines)


def uncertainty_propagation_demo(
    num_train: int = 8,
    input_mean: float = 1.0,
    input_std: float = 0.45,
    num_mc: int = 200_000,
    num_particles: int = 1_000,
    seed: int = 0,
    function=_default_function,
) -> UncertaintyPropagationResult:
    """Train a 1-D GP and push one Gaussian input through the three propagators.

    Args:
        num_train: training points of the nonlinear function (noise std 0.02).
        input_mean: mean of the Gaussian input ``p(x)``.
        input_std: standard deviation of the Gaussian input ``p(x)``.
        num_mc: Monte Carlo samples of the true predictive distribution.
        num_particles: particles of :class:`~torchpilco.ParticleSampling`.
        seed: random seed of data and samples.
        function: the true function, `n` -> `n`.

    Returns:
        An :class:`UncertaintyPropagationResult` with the numbers of each method.
    """
    dtype = torch.float64
    g = torch.Generator().manual_seed(seed)
    X = torch.linspace(-2.0, 2.0, num_train, dtype=dtype) + 0.1 * torch.randn(
        num_train, generator=g, dtype=dtype
    )
    Y = function(X) + 0.02 * torch.randn(num_train, generator=g, dtype=dtype)
    model = GPDynamicsModel(X[:, None], Y[:, None])
    model.fit()
    x = Gaussian(
        torch.tensor([input_mean], dtype=dtype), torch.tensor([[input_std**2]], dtype=dtype)
    )
    # 1. the true predictive distribution: x ~ p(x), then f(x) from the GP posterior
    with torch.no_grad():
        xs = x.sample(num_mc, generator=g)
        fm, fv = model.posterior(xs)
        ys = (fm + fv.sqrt() * torch.randn(fm.shape, generator=g, dtype=dtype)).squeeze(-1)
    mc_mean, mc_var = ys.mean().item(), ys.var().item()
    result = UncertaintyPropagationResult(model, x, ys, mc_mean, mc_var, train_x=X, train_y=Y)
    # 2. each method's Gaussian, its KL from the Monte Carlo moments and its NLL
    propagators: dict[str, Propagator] = {
        "moment matching": MomentMatching(),
        "linearization": Linearization(),
        "particles": ParticleSampling(num_particles, seed=seed),
    }
    for name, prop in propagators.items():
        with torch.no_grad():
            pred = prop.predict(model, x)
        m, v = pred.mean.item(), pred.cov.item()
        kl = 0.5 * (mc_var / v + (m - mc_mean) ** 2 / v - 1 + math.log(v / mc_var))
        nll = 0.5 * (math.log(2 * math.pi * v) + ((ys - m) ** 2).mean().item() / v)
        result.methods[name] = {"mean": m, "var": v, "kl": kl, "nll": nll}
    return result


def plot_uncertainty_propagation(result: UncertaintyPropagationResult, path=None):
    """Draw Fig. 3: input distribution, GP, and the predictive distributions.

    Args:
        result: from :func:`uncertainty_propagation_demo`.
        path: if given, save the figure there (PNG).

    Returns:
        The matplotlib ``Figure``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    model, x = result.model, result.input
    mu_x, sd_x = x.mean.item(), x.cov.sqrt().item()
    grid = torch.linspace(-2.5, 2.5, 400, dtype=torch.float64)
    with torch.no_grad():
        fm, fv = model.posterior(grid[:, None])
    fm, fs = fm.squeeze(-1), fv.sqrt().squeeze(-1)
    ys = result.samples
    lo = min(ys.quantile(0.001).item(), (fm - 2 * fs).min().item())
    hi = max(ys.quantile(0.999).item(), (fm + 2 * fs).max().item())
    ygrid = torch.linspace(lo, hi, 400, dtype=torch.float64)

    fig = plt.figure(figsize=(9, 7))
    gs = fig.add_gridspec(
        2, 2, width_ratios=[1, 2.2], height_ratios=[2.2, 1], wspace=0.05, hspace=0.05
    )
    ax_pred = fig.add_subplot(gs[0, 0])
    ax_gp = fig.add_subplot(gs[0, 1], sharey=ax_pred)
    ax_in = fig.add_subplot(gs[1, 1], sharex=ax_gp)
    # the GP and its training data
    ax_gp.fill_between(grid, fm - 2 * fs, fm + 2 * fs, color="0.85", label="GP 95% band")
    ax_gp.plot(grid, fm, color="k", lw=1.5, label="GP mean")
    if result.train_x is not None and result.train_y is not None:
        ax_gp.plot(
            result.train_x, result.train_y, "o", color="tab:blue", ms=5, label="training data"
        )
    with torch.enable_grad():
        from torchpilco.propagation.linearization import posterior_mean_jacobian

        m0, J, _ = posterior_mean_jacobian(model, x.mean)
    tangent = m0.item() + J.item() * (grid - mu_x)
    ax_gp.plot(grid, tangent, "--", color="tab:red", lw=1, label="linearisation at the mean")
    ax_gp.set_ylim(lo, hi)
    ax_gp.legend(loc="upper left", fontsize=8)
    ax_gp.tick_params(labelleft=False, labelbottom=False)
    ax_gp.set_title("GP model and its linearisation")
    # the input distribution
    px = torch.exp(-0.5 * ((grid - mu_x) / sd_x) ** 2) / (sd_x * math.sqrt(2 * math.pi))
    ax_in.fill_between(grid, 0, px, color="tab:blue", alpha=0.3)
    ax_in.plot(grid, px, color="tab:blue")
    ax_in.set_xlabel("x")
    ax_in.set_ylabel("p(x)")
    ax_in.invert_yaxis()
    # the predictive distributions, rotated
    ax_pred.hist(
        ys.numpy(),
        bins=120,
        density=True,
        orientation="horizontal",
        color="0.7",
        label="true (Monte Carlo)",
    )
    colours = {
        "moment matching": "tab:green",
        "linearization": "tab:red",
        "particles": "tab:purple",
    }
    for name, r in result.methods.items():
        dens = torch.exp(-0.5 * (ygrid - r["mean"]) ** 2 / r["var"]) / math.sqrt(
            2 * math.pi * r["var"]
        )
        ax_pred.plot(
            dens,
            ygrid,
            color=colours.get(name, "k"),
            lw=2 if name != "particles" else 1.2,
            ls="-" if name != "particles" else ":",
            label=f"{name} (KL {r['kl']:.3f})",
        )
    ax_pred.invert_xaxis()
    ax_pred.set_ylabel("f(x)")
    ax_pred.set_xlabel("p(f(x))")
    ax_pred.legend(loc="lower left", fontsize=7)
    ax_pred.set_title("predictive distributions")
    fig.text(0.06, 0.12, result.table(), family="monospace", fontsize=7, va="bottom")
    if path is not None:
        from pathlib import Path

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")
    return fig
