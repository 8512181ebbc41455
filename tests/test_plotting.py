"""Fig. 3: the three propagators against the true predictive distribution."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from torchpilco.plotting import plot_uncertainty_propagation, uncertainty_propagation_demo


def test_fig3_numbers_and_figure(tmp_path):
    result = uncertainty_propagation_demo(num_mc=100_000, num_particles=2_000)
    mm = result.methods["moment matching"]
    lin = result.methods["linearization"]
    pa = result.methods["particles"]
    # moment matching has the Monte Carlo moments (to MC error); particles are close
    assert abs(mm["mean"] - result.mc_mean) < 5 * (result.mc_var / 100_000) ** 0.5
    assert abs(mm["var"] / result.mc_var - 1) < 0.03
    assert mm["kl"] < 1e-3 and pa["kl"] < 0.02
    # linearisation's predictive variance is far too small, and it pays in NLL
    assert lin["var"] < 0.2 * result.mc_var
    assert lin["nll"] > mm["nll"] + 1.0
    fig = plot_uncertainty_propagation(result, tmp_path / "fig3.png")
    assert (tmp_path / "fig3.png").stat().st_size > 10_000
    assert len(fig.axes) == 3
    assert "linearization" in result.table()


def test_fig3_command_line(tmp_path, capsys):
    from torchpilco.cli import main

    assert main(["fig3", "--out", str(tmp_path), "--set", "smoke=true"]) == 0
    assert (tmp_path / "fig3_uncertainty_propagation.png").exists()
    assert (tmp_path / "fig3_numbers.json").exists()
    assert "moment matching" in capsys.readouterr().out
