"""Writes notebooks/01_uncertainty_propagation.ipynb (run once; outputs are not stored)."""

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# Uncertainty propagation through a GP: moment matching, linearisation, particles\n\n"
        "This tutorial reproduces Fig. 3 of *Toward Fast Policy Search for Learning Legged "
        "Locomotion*: a Gaussian input `p(x)` pushed through a GP model. The true predictive "
        "distribution `p(f(x))` is not Gaussian; PILCO approximates it by a Gaussian with the "
        "**exact** mean and variance (moment matching). Linearising the GP mean at the input "
        "mean is cheaper, but it ignores how input uncertainty spreads through the function's "
        "curvature, and its predictive variance can be far too small.\n\n"
        "Set `TORCHPILCO_SMOKE_TEST=1` to run it with fewer samples (the tests do)."
    ),
    nbf.v4.new_code_cell(
        "import os\n\n"
        "import torch\n\n"
        "import torchpilco as tp\n"
        "from torchpilco.plotting import plot_uncertainty_propagation, uncertainty_propagation_demo\n\n"
        "SMOKE_TEST = os.environ.get('TORCHPILCO_SMOKE_TEST') == '1'\n"
        "torch.set_default_dtype(torch.float64)"
    ),
    nbf.v4.new_markdown_cell(
        "## A GP on a few points of a nonlinear function\n\n"
        "`tp.GPDynamicsModel` is a batch of exact GPyTorch GPs (here one target, one input) "
        "with an ARD squared-exponential kernel; `fit()` maximises the evidence."
    ),
    nbf.v4.new_code_cell(
        "g = torch.Generator().manual_seed(0)\n"
        "X = torch.linspace(-2, 2, 8) + 0.1 * torch.randn(8, generator=g)\n"
        "Y = torch.sin(2 * X) + 0.4 * X**2 - 0.5 + 0.02 * torch.randn(8, generator=g)\n"
        "model = tp.GPDynamicsModel(X[:, None], Y[:, None])\n"
        "model.fit()\n"
        "print(model)"
    ),
    nbf.v4.new_markdown_cell(
        "## One input, three propagators\n\n"
        "All three take a `tp.Gaussian` and return a `tp.Prediction(mean, cov, cross_cov)`: "
        "swapping the method is a one-line change."
    ),
    nbf.v4.new_code_cell(
        "x = tp.Gaussian(torch.tensor([1.0]), torch.tensor([[0.45**2]]))\n"
        "for prop in (tp.MomentMatching(), tp.Linearization(), tp.ParticleSampling(1000, seed=0)):\n"
        "    pred = prop.predict(model, x)\n"
        "    print(f'{prop!r:45} mean {pred.mean.item():.4f}  var {pred.cov.item():.5f}')"
    ),
    nbf.v4.new_markdown_cell(
        "## Against the true predictive distribution (Fig. 3)\n\n"
        "`uncertainty_propagation_demo` repeats the steps above and also draws a large Monte "
        "Carlo sample of `f(x)`, `x ~ p(x)`, `f ~ GP`. The table gives each method's KL "
        "divergence from the Monte Carlo moments and the average negative log-likelihood of the "
        "true samples."
    ),
    nbf.v4.new_code_cell(
        "result = uncertainty_propagation_demo(num_mc=20_000 if SMOKE_TEST else 500_000)\n"
        "print(result.table())\n"
        "fig = plot_uncertainty_propagation(result, 'fig3_uncertainty_propagation.png')"
    ),
    nbf.v4.new_markdown_cell(
        "Moment matching reproduces the Monte Carlo mean and variance (KL near zero); the "
        "particles converge to the same numbers as their count grows. Linearisation, at an "
        "input centred where the function bends, predicts a far too narrow distribution at "
        "the wrong place: an overconfident model, which is why PILCO uses moment matching."
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/01_uncertainty_propagation.ipynb")
