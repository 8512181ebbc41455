"""The biped study of paper Sec. III-B: a 23-D GP locomotion model and SIS (Figs. 7, 8, 9).

Protocol (math.md Sec. 9; every choice is a field of :class:`BipedModelConfig`):

1. Data: the MuJoCo biped's 7.5 s standing-to-running series at 3240 Hz from
   ``walkers.biped.generate_dataset`` and its 60 Hz pairs ``(x_t, u_t) -> x_{t+1/60}``.
2. Training set: ``num_train = 450`` pairs drawn uniformly without replacement;
   inputs ``[x; u]`` (`450 x 25`), targets the differences ``Delta = x_{t+1} - x_t``
   (`450 x 23`), as PILCO models them (``x_{t+1} = x_t + Delta``).
3. Test set: ``num_test = 1000`` inputs equally spaced in time over the series (from
   0 s to the last input that has a target 1/60 s later, 7.5 s - 1/60 s).
4. The full GP (``GPDynamicsModel``, PILCO's initialisation, ``fit(max_iter=fit_max_iter)``)
   predicts all 23 dimensions. Numbers: the NLL per test point of the 23-D Gaussian
   with the per-target predictive variances including the noise (math.md Sec. 9),
   RMSE per dimension and the share of test targets inside the 95% band
   (``mean +- 1.96 sd``). Fig. 7: the speed against the truth; all 23 dimensions.
5. SIS (:func:`~torchpilco.features.sis.sure_independence_screening`) on the training
   inputs and targets. Fig. 8: the `25 x 23` correlation heat map.
6. For each ``d``: an SIS-reduced model (each target sees its ``d`` most correlated
   state inputs and both controls), fitted with the same protocol; its NLL relative to
   the full model, ``NLL_full - NLL_d`` (higher is better, 0 at ``d = 23``), and the
   time of one step of moment matching plus policy gradients (Fig. 9).

The time of a step depends only on the sizes of the computation. ``MomentMatching``
runs over all inputs of a model (an input no target sees has a zero inverse
length-scale, which costs as much as any other), so a reduced model is timed with its
inputs restricted to the union ``U`` of the state inputs any target uses (plus the
controls): the RBF policy acts on the 23-D state, the model sees ``[x_U; u]``, and
``cov[x, Delta]`` for the whole state follows by Gaussian chaining. The step is timed
once per distinct ``|U|`` (``timing_repeats`` times, the fastest kept).

Outputs in ``config.out``: ``fig7_speed.png``, ``fig7_all_dims.png``,
``fig8_correlation.png``, ``fig9_sis.png``, ``results.json``, ``results.md``, the
dataset ``biped_dataset.npz`` and the Rerun recording ``biped_model.rrd``.

Run it with ``torchpilco biped-model`` or ``python -m torchpilco.experiments.biped_model
[key=value ...]``; ``TORCHPILCO_SMOKE_TEST=1`` (or ``smoke=true``) shrinks it to well
under a minute.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchpilco.experiments import recording_path, write_json

__all__ = [
    "BipedModelConfig",
    "BipedModelResult",
    "evaluate_predictions",
    "flattening_point",
    "main",
    "run",
    "time_step",
    "timing_gaussian",
]

log = logging.getLogger(__name__)

_LN_2PI = math.log(2.0 * math.pi)
_Z95 = 1.959963984540054  # the 97.5% quantile of N(0, 1)


def _smoke_default() -> bool:
    return os.environ.get("TORCHPILCO_SMOKE_TEST") == "1"


@dataclass
class BipedModelConfig:
    """Settings of the biped model study (see the module docstring).

    Attributes:
        seed: seed of the torque noise of the series, the training draw and the policy.
        iterations: unused (the command line's flag; this study trains no policy).
        propagator: the propagator that is timed (``"moment_matching"``).
        out: output folder.
        recording: ``.rrd`` path (default ``<out>/biped_model.rrd``; ``"none"``: none).
        resume: reuse ``<out>/biped_dataset.npz`` and the finished ``d`` of an earlier
            run with the same settings (``<out>/partial.json``).
        progress: log each step of the study.
        smoke: the smoke test (fewer points, three ``d``); default from
            ``TORCHPILCO_SMOKE_TEST=1``.
        dataset: an ``.npz`` written by ``walkers.biped.generate_dataset`` to use
            instead of simulating.
        duration: seconds of the series (7.5).
        torque_noise: std (N m) of the torque noise of the series.
        num_train: training pairs ``n`` (450).
        num_test: test inputs equally spaced in time (1000).
        fit_max_iter: ``GPDynamicsModel.fit(max_iter=...)`` of every model (L-BFGS
            runs in steps of 20 iterations, so 20 is the smallest fit).
        d_values: the ``d`` of Fig. 9 (empty: ``1..23``).
        timing: measure the step time of Fig. 9.
        timing_repeats: repetitions of each timed step (the fastest is kept).
        num_basis: RBF bases of the timed policy.
        timing_state_std: std of the timed state Gaussian, relative to the training
            states' std per dimension.
        flat_tolerance: Fig. 9's curve counts as flat from the smallest ``d`` whose
            NLL gap to the full model (and every larger ``d``'s) is at most this
            fraction of the largest gap.
        write_figures: write the PNGs.
        retime: with ``resume``, measure the step times of the resumed ``d`` again
            (e.g. on a quieter machine).
        threads: torch's intra-op threads during the run (0: leave as is). One thread
            is much faster for the small matrices of the smoke test and on a machine
            whose cores are busy (no oversubscription); the setting is restored after.
    """

    seed: int = 0
    iterations: int = 0
    propagator: str = "moment_matching"
    out: str = "runs/biped_model"
    recording: str | None = None
    resume: bool = False
    progress: bool = True
    smoke: bool = field(default_factory=_smoke_default)
    dataset: str | None = None
    duration: float = 7.5
    torque_noise: float = 0.05
    num_train: int = 450
    num_test: int = 1000
    fit_max_iter: int = 20
    d_values: tuple[int, ...] = ()
    timing: bool = True
    timing_repeats: int = 2
    num_basis: int = 50
    timing_state_std: float = 0.1
    flat_tolerance: float = 0.1
    write_figures: bool = True
    retime: bool = False
    threads: int = 0

    def effective(self) -> BipedModelConfig:
        """The configuration that runs: the smoke test's sizes when ``smoke`` is set."""
        if not self.smoke:
            return self
        return dataclasses.replace(
            self,
            duration=min(self.duration, 3.0),
            num_train=min(self.num_train, 60),
            num_test=min(self.num_test, 120),
            d_values=self.d_values or (1, 3, 23),
            timing_repeats=1,
            num_basis=min(self.num_basis, 10),
            threads=self.threads or 1,
        )


@dataclass
class BipedModelResult:
    """What :func:`run` returns.

    Attributes:
        summary: the JSON-able numbers (also ``<out>/results.json``).
        files: the paths written (figures, tables, recording, dataset).
        model: the full GP model.
        sis: the :class:`~torchpilco.features.sis.SISResult` at the largest ``d``.
    """

    summary: dict[str, Any]
    files: dict[str, str]
    model: Any = None
    sis: Any = None


# --------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------
def _load_dataset(cfg: BipedModelConfig) -> tuple[dict[str, np.ndarray], str]:
    """The series and its pairs: from ``cfg.dataset``, a resumed run, or simulated."""
    if cfg.dataset is not None:
        with np.load(cfg.dataset) as f:
            return {k: f[k] for k in f.files}, cfg.dataset
    path = os.path.join(cfg.out, "biped_dataset.npz")
    if cfg.resume and os.path.exists(path):
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
        if (
            float(data["seed"]) == cfg.seed
            and abs(float(data["time"][-1]) - cfg.duration) < 1e-6
            and float(data["torque_noise"]) == cfg.torque_noise
        ):
            return data, path
    from walkers.biped import generate_dataset  # the simulator: imported only here

    os.makedirs(cfg.out, exist_ok=True)
    data = generate_dataset(
        seed=cfg.seed, duration=cfg.duration, path=path, torque_noise=cfg.torque_noise
    )
    return data, path


def _split(
    data: dict[str, np.ndarray], num_train: int, num_test: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Training rows (uniform without replacement) and test rows equally spaced in time."""
    t = data["input_time"]
    M = t.shape[0]
    if num_train > M:
        raise ValueError(f"num_train = {num_train} exceeds the {M} pairs of the series")
    if num_test < 2:
        raise ValueError(f"num_test must be at least 2, got {num_test}")
    rng = np.random.default_rng(seed)
    train = np.sort(rng.choice(M, size=num_train, replace=False))
    times = np.linspace(t[0], t[-1], num_test)
    test = np.clip(np.searchsorted(t, times), 0, M - 1)
    return train, test


# --------------------------------------------------------------------------------------
# evaluation
# --------------------------------------------------------------------------------------
def evaluate_predictions(mean: Tensor, var: Tensor, target: Tensor) -> dict[str, Any]:
    """NLL, RMSE and 95% coverage of independent Gaussian predictions.

    Args:
        mean: `m x E` predictive means.
        var: `m x E` predictive variances (latent plus noise).
        target: `m x E` observed targets.

    Returns:
        dict with ``nll`` (mean over points of the `E`-D Gaussian NLL, math.md Sec. 9,
        with the diagonal covariance ``diag(var)``), ``nll_per_dim`` (`E`), ``rmse``
        (`E`), ``coverage`` (share of all `m x E` targets in ``mean +- 1.96 sd``),
        ``coverage_per_dim`` (`E`) and ``nll_points`` (`m`).
    """
    if not (mean.shape == var.shape == target.shape) or mean.dim() != 2:
        raise ValueError(
            f"mean, var and target must all be `m x E`, got {tuple(mean.shape)}, "
            f"{tuple(var.shape)}, {tuple(target.shape)}"
        )
    if (var <= 0).any():
        raise ValueError("predictive variances must be positive (add the noise variance)")
    mean, var, target = mean.detach(), var.detach(), target.detach()
    err = target - mean
    # -ln N(y | m, diag(v)) = 1/2 (E ln 2 pi + sum ln v + sum err^2 / v), per dimension summed
    per = 0.5 * (_LN_2PI + var.log() + err**2 / var)  # m x E
    nll_points = per.sum(-1)
    inside = err.abs() <= _Z95 * var.sqrt()
    return {
        "nll": float(nll_points.mean()),
        "nll_per_dim": per.mean(0).tolist(),
        "rmse": err.pow(2).mean(0).sqrt().tolist(),
        "coverage": float(inside.double().mean()),
        "coverage_per_dim": inside.double().mean(0).tolist(),
        "nll_points": nll_points.tolist(),
    }


def flattening_point(
    d_values: list[int] | tuple[int, ...], relative_nll: list[float], tolerance: float = 0.1
) -> dict[str, Any]:
    """Where the relative NLL curve of Fig. 9 flattens.

    Args:
        d_values: the feature budgets ``d`` (ascending).
        relative_nll: ``NLL_full - NLL_d`` for each (higher is better).
        tolerance: see ``BipedModelConfig.flat_tolerance``.

    Returns:
        dict with ``d_flat`` (the smallest ``d`` whose gap ``max(0, NLL_d - NLL_full)``,
        and every larger ``d``'s, is at most ``tolerance`` times the largest gap),
        ``d_knee`` (the point farthest above the chord from the first to the last
        point of the curve, both axes normalised to [0, 1]) and the ``tolerance``.
    """
    ds = np.asarray(d_values, dtype=float)
    rel = np.asarray(relative_nll, dtype=float)
    if ds.shape != rel.shape or ds.size == 0:
        raise ValueError("d_values and relative_nll must be non-empty and of equal length")
    gap = np.maximum(-rel, 0.0)
    out: dict[str, Any] = {"tolerance": tolerance, "d_flat": None, "d_knee": None}
    big = gap.max()
    if big <= 0:
        out["d_flat"] = int(ds[0])
    else:
        ok = gap <= tolerance * big
        for i in range(ds.size):
            if ok[i:].all():
                out["d_flat"] = int(ds[i])
                break
    if ds.size >= 3 and np.ptp(rel) > 0:
        x = (ds - ds[0]) / (ds[-1] - ds[0])
        y = (rel - rel.min()) / np.ptp(rel)
        chord = y[0] + (y[-1] - y[0]) * x
        out["d_knee"] = int(ds[int(np.argmax(y - chord))])
    return out


# --------------------------------------------------------------------------------------
# timing of one step of moment matching plus policy gradients
# --------------------------------------------------------------------------------------
def _restricted_model(model, cols: list[int]):
    """The same GP with only the input columns ``cols`` (every target's features inside)."""
    from torchpilco.models.gp_dynamics import GPDynamicsModel

    idx = torch.as_tensor(cols, dtype=torch.long)
    mask = model.feature_mask[:, idx]
    if (mask.sum(-1) == 0).any():
        raise ValueError("cols must contain at least one feature of every target")
    sub = GPDynamicsModel(
        model.train_inputs[:, idx].contiguous(), model.train_targets, features=mask.clone()
    )
    with torch.no_grad():
        sub.gp.covar_module.base_kernel.lengthscale = model.lengthscale[:, idx].unsqueeze(-2)
        sub.gp.covar_module.outputscale = model.signal_var.detach().clone()
        sub.gp.likelihood.noise = model.noise_var.detach().clone().unsqueeze(-1)
    sub.gp.eval()
    return sub


def _restricted_step(model_u, state_cols: list[int], policy, prop, x):
    """``p(x_t) -> p(x_{t+1})`` with a GP that sees only ``[x_U; u]`` (math.md Sec. 3).

    Args:
        model_u: GP on inputs ``[x_U; u]`` (`|U| + F`) with `D` outputs.
        state_cols: ``U``, the state entries the model sees.
        policy: acts on the whole `D`-D state.
        prop: the propagator.
        x: state Gaussian (`D`).

    Returns:
        The next state's Gaussian (`D`).
    """
    from torchpilco.distributions import Gaussian

    D = x.dim
    # 1. the action and the joint Gaussian of [x; u]
    u = policy.predict(x)
    xu = x.joint(u)
    # 2. the model's input z = [x_U; u] and its prediction of Delta
    cols = list(state_cols) + list(range(D, xu.dim))
    z = xu.marginal(cols)
    delta = prop.predict(model_u, z)
    # 3. cov[x, Delta] = cov[x, z] cov[z]^-1 cov[z, Delta] (exact for a Gaussian [x; u])
    idx = torch.as_tensor(cols, dtype=torch.long)
    S_xz = xu.cov[:D][:, idx]
    jitter = 1e-10 * z.cov.diagonal().amax()
    eye = torch.eye(z.dim, dtype=z.dtype)
    C = S_xz @ torch.linalg.solve(z.cov + jitter * eye, delta.cross_cov)
    cov = x.cov + delta.cov + C + C.mT
    return Gaussian(x.mean + delta.mean, 0.5 * (cov + cov.mT), validate=False)


def timing_gaussian(mean: Tensor, state_std: Tensor, relative_std: float):
    """The state Gaussian a step is timed at: ``N(mean, diag((relative_std * state_std)^2))``.

    A step's time depends only on the sizes of the computation, not on these values.

    Args:
        mean: `D` state mean.
        state_std: `D` scale of each state dimension.
        relative_std: the state std as a fraction of ``state_std``.

    Returns:
        The :class:`~torchpilco.Gaussian` (`D`).
    """
    from torchpilco.distributions import Gaussian

    return Gaussian(mean, torch.diag((relative_std * state_std) ** 2))


def time_step(model, policy, prop, x, state_cols: list[int] | None = None, repeats: int = 1):
    """Seconds of one step of moment matching plus the policy gradient.

    The step maps ``p(x_t)`` to ``p(x_{t+1})`` (policy moment matching, GP moment
    matching); the gradient of ``sum(mean) + tr(cov)`` of ``p(x_{t+1})`` with respect
    to every policy parameter is then computed by backpropagation.

    Args:
        model: the GP (on ``[x; u]``, or on ``[x_U; u]`` with ``state_cols = U``).
        policy: the policy on the `D`-D state.
        prop: the propagator.
        x: state Gaussian (`D`).
        state_cols: ``U`` for a restricted model; None: the model sees all of ``x``.
        repeats: repetitions; the fastest is returned.

    Returns:
        ``(seconds, forward_seconds)`` of the fastest repetition.
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    _ = model.cache  # the GP's factorisation is not part of a step
    best = (math.inf, math.inf)
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        if state_cols is None:
            nxt = prop.step(model, policy, x)
        else:
            nxt = _restricted_step(model, state_cols, policy, prop, x)
        t1 = time.perf_counter()
        loss = nxt.mean.sum() + nxt.cov.diagonal().sum()
        grads = torch.autograd.grad(loss, params)
        t2 = time.perf_counter()
        if not all(torch.isfinite(g).all() for g in grads):
            raise FloatingPointError("non-finite policy gradient in the timed step")
        if t2 - t0 < best[0]:
            best = (t2 - t0, t1 - t0)
    return best


# --------------------------------------------------------------------------------------
# figures and the recording
# --------------------------------------------------------------------------------------
def _plot_fig7(out: str, times, x_now, mean, var, truth, names, metrics) -> tuple[str, str]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    sd = np.sqrt(var)
    # 1. the speed x_{t+1} = x_t + Delta: mean with the 95% band, and the truth
    fig, ax = plt.subplots(figsize=(8, 3.6))
    m_next = x_now[:, 0] + mean[:, 0]
    ax.fill_between(
        times,
        m_next - _Z95 * sd[:, 0],
        m_next + _Z95 * sd[:, 0],
        color="tab:blue",
        alpha=0.35,
        lw=0,
        label="95% confidence band",
    )
    ax.plot(times, m_next, color="tab:blue", lw=0.8, label="predicted mean")
    ax.plot(times, x_now[:, 0] + truth[:, 0], color="tab:red", lw=0.8, label="ground truth")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed 1/60 s later (m/s)")
    ax.set_title(
        f"One-step GP prediction of the speed: NLL {metrics['nll']:.1f} per 23-D test point, "
        f"speed RMSE {metrics['rmse'][0]:.3f} m/s",
        fontsize=9,
    )
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    p1 = os.path.join(out, "fig7_speed.png")
    fig.savefig(p1, dpi=130)
    plt.close(fig)
    # 2. all 23 dimensions: the predicted change Delta with its band, and the truth
    E = mean.shape[1]
    cols = 4
    rows = math.ceil(E / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(14, 2.0 * rows), sharex=True)
    for a, axa in enumerate(axes.flat):
        if a >= E:
            axa.axis("off")
            continue
        axa.fill_between(
            times,
            mean[:, a] - _Z95 * sd[:, a],
            mean[:, a] + _Z95 * sd[:, a],
            color="tab:blue",
            alpha=0.35,
            lw=0,
        )
        axa.plot(times, truth[:, a], color="tab:red", lw=0.5)
        axa.plot(times, mean[:, a], color="tab:blue", lw=0.5)
        axa.set_title(
            f"{names[a]}: RMSE {metrics['rmse'][a]:.2g}, in band "
            f"{100 * metrics['coverage_per_dim'][a]:.0f}%",
            fontsize=8,
        )
        axa.tick_params(labelsize=7)
    for axa in axes[-1]:
        axa.set_xlabel("time (s)", fontsize=8)
    fig.suptitle(
        "One-step change x_{t+1/60} - x_t of all 23 dimensions: 95% band (blue), truth (red)"
    )
    fig.tight_layout()
    p2 = os.path.join(out, "fig7_all_dims.png")
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return p1, p2


def _plot_fig8(out: str, corr_delta, corr_next, in_names, out_names) -> str:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(16, 7.5))
    for ax, corr, title in (
        (axes[0], corr_delta, "targets: differences x_{t+1} - x_t (what SIS and the GP use)"),
        (axes[1], corr_next, "targets: next states x_{t+1}"),
    ):
        im = ax.imshow(corr, cmap="gray", vmin=-1, vmax=1, aspect="auto")
        ax.set_xticks(range(len(out_names)))
        ax.set_xticklabels(out_names, rotation=90, fontsize=7)
        ax.set_yticks(range(len(in_names)))
        ax.set_yticklabels(in_names, fontsize=7)
        ax.set_xlabel("training target")
        ax.set_title(title, fontsize=9)
    axes[0].set_ylabel("training input")
    fig.colorbar(im, ax=axes, shrink=0.8, label="correlation")
    fig.suptitle("Correlation between GP training inputs and training targets (light +, dark -)")
    p = os.path.join(out, "fig8_correlation.png")
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return p


def _plot_fig9(out: str, ds, rel, times_s, union, flat) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    ax.plot(ds, rel, "o-", color="tab:blue", label="relative NLL (NLL_full - NLL_d)")
    ax.set_xlabel("feature space dimensionality d (state inputs per target)")
    ax.set_ylabel("relative NLL per test point (higher is better)", color="tab:blue")
    ax.tick_params(axis="y", colors="tab:blue")
    ax.axhline(0.0, color="tab:blue", lw=0.5, ls=":")
    if flat.get("d_flat") is not None:
        ax.axvline(
            flat["d_flat"], color="0.5", ls="--", lw=1, label=f"flat from d = {flat['d_flat']}"
        )
    if times_s is not None and any(t is not None for t in times_s):
        ax2 = ax.twinx()
        ds_t = [d for d, t in zip(ds, times_s, strict=True) if t is not None]
        ts = [t for t in times_s if t is not None]
        ax2.plot(ds_t, ts, "s-", color="tab:green", label="time per step (s)")
        ax2.set_ylabel("moment matching + policy gradient, one step (s)", color="tab:green")
        ax2.tick_params(axis="y", colors="tab:green")
        ax2.set_ylim(bottom=0)
        prev = None
        for d, t, u in zip(ds, times_s, union, strict=True):
            if t is not None and u != prev:  # label where |U| changes
                prev = u
                ax2.annotate(
                    f"{u}",
                    (d, t),
                    fontsize=6,
                    color="tab:green",
                    xytext=(2, 3),
                    textcoords="offset points",
                )
    handles = [h for a in fig.axes for h in a.get_legend_handles_labels()[0]]
    ax.legend(handles=handles, loc="lower right", fontsize=8)
    ax.set_title(
        "SIS-reduced models against the full model (green labels: |U|, the state inputs used)",
        fontsize=9,
    )
    fig.tight_layout()
    p = os.path.join(out, "fig9_sis.png")
    fig.savefig(p, dpi=130)
    plt.close(fig)
    return p


def _write_recording(path: str, data, times_next, mean_next, sd, truth_next, names) -> None:
    """The biped's stick figure and joints over time, and the model's predicted bands."""
    import rerun as rr

    from torchpilco.logging.rerun import log_prediction, open_recording
    from walkers.biped import log_to_rerun  # the drawing of the biped lives with the simulator

    rec = open_recording(path, app_id="torchpilco_biped_model")
    # 1. the observed trajectory at 60 Hz: stick figure (line strips) and joints (points)
    k = int(round(float(data["target_dt"]) / float(data["dt"])))
    log_to_rerun(data, rec, every=k)
    flip = np.array([1.0, -1.0])  # Rerun's 2-D views point y down
    for i in range(0, len(data["time"]), k):
        rec.set_time("time", duration=float(data["time"][i]))
        pts = data["states"][i, 1:].reshape(-1, 2) * flip
        rec.log("biped/joints", rr.Points2D(pts, radii=0.012, colors=[(20, 20, 20)]))
    rec.reset_time()
    # 2. the GP's one-step predictions (mean +- 2 sd) against the truth, all 23 dims
    log_prediction(rec, "model/next_state", times_next, mean_next, sd, truth_next, names)
    rec.flush()


# --------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------
def _fingerprint(cfg: BipedModelConfig) -> str:
    keys = (
        "seed",
        "duration",
        "torque_noise",
        "num_train",
        "num_test",
        "fit_max_iter",
        "dataset",
        "num_basis",
        "timing_state_std",
    )
    text = json.dumps({k: getattr(cfg, k) for k in keys}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _fit(model, max_iter: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    hist = model.fit(max_iter=max_iter)
    return time.perf_counter() - t0, len(hist)


def _table(summary: dict[str, Any]) -> str:
    """The numbers as markdown."""
    full = summary["full_model"]
    lines = [
        "# Biped GP model and SIS: measured numbers",
        "",
        f"- data: {summary['data']['pairs']} pairs of a {summary['data']['duration']:.2f} s series "
        f"(final speed {summary['data']['final_speed']:.2f} m/s); n = {summary['num_train']} "
        f"training pairs, {summary['num_test']} test inputs "
        f"({summary['test_in_train']} of them also drawn for training)",
        f"- full model: fit {full['fit_seconds']:.1f} s ({summary['fit_max_iter']} L-BFGS "
        f"iterations), NLL per test point {full['nll']:.3f}, 95% band coverage "
        f"{100 * full['coverage']:.1f}%",
        f"- Fig. 9 flattens at d = {summary['flattening']['d_flat']} (gap within "
        f"{100 * summary['flattening']['tolerance']:.0f}% of the largest); knee at d = "
        f"{summary['flattening']['d_knee']}; paper: d = 8",
        f"- machine: {summary['machine']['threads']} torch threads, load average "
        f"{summary['machine']['load_start']} at the start, {summary['machine']['load_end']} at "
        f"the end; total {summary['total_seconds']:.0f} s",
        "",
        "| dimension | RMSE | std of target | NLL | in 95% band |",
        "|---|---|---|---|---|",
    ]
    for a, nm in enumerate(summary["names"]):
        lines.append(
            f"| {nm} | {full['rmse'][a]:.4g} | {summary['target_std'][a]:.4g} | "
            f"{full['nll_per_dim'][a]:.3f} | {100 * full['coverage_per_dim'][a]:.1f}% |"
        )
    lines += [
        "",
        "| d | NLL | relative NLL | coverage | union of state inputs | step time (s) | "
        "forward (s) | fit (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["sis"]:
        st = "-" if r.get("step_seconds") is None else f"{r['step_seconds']:.3f}"
        fw = "-" if r.get("forward_seconds") is None else f"{r['forward_seconds']:.3f}"
        lines.append(
            f"| {r['d']} | {r['nll']:.3f} | {r['relative_nll']:.3f} | "
            f"{100 * r['coverage']:.1f}% | {r['union']} | {st} | {fw} | {r['fit_seconds']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def run(config: BipedModelConfig | None = None) -> BipedModelResult:
    """Run the biped model study and write its figures, tables and recording.

    Args:
        config: the settings (defaults: the paper's protocol).

    Returns:
        :class:`BipedModelResult` (``summary`` is also ``<out>/results.json``).
    """
    cfg = (config or BipedModelConfig()).effective()
    threads_before = torch.get_num_threads()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    try:
        return _run(cfg)
    finally:
        torch.set_num_threads(threads_before)


def _run(cfg: BipedModelConfig) -> BipedModelResult:
    """:func:`run` with the effective configuration."""
    from torchpilco.experiments import make_propagator
    from torchpilco.features.sis import input_target_correlation, sure_independence_screening
    from torchpilco.models.gp_dynamics import GPDynamicsModel
    from torchpilco.policies import RBFPolicy

    if cfg.num_train < 2:
        raise ValueError(f"num_train must be at least 2, got {cfg.num_train}")
    if cfg.fit_max_iter < 1:
        raise ValueError(f"fit_max_iter must be positive, got {cfg.fit_max_iter}")
    say = log.info if cfg.progress else log.debug
    t_start = time.perf_counter()
    load_start = [round(v, 2) for v in os.getloadavg()]
    os.makedirs(cfg.out, exist_ok=True)
    dtype = torch.float64
    files: dict[str, str] = {}

    # 1. the series and the 60 Hz pairs
    data, files["dataset"] = _load_dataset(cfg)
    names = [str(n) for n in data["state_names"]]
    in_names = [str(n) for n in data["input_names"]]
    D = len(names)
    F = len(in_names) - D
    X_all = torch.as_tensor(data["inputs"], dtype=dtype)
    dY_all = torch.as_tensor(data["target_differences"], dtype=dtype)
    say("biped series: %d pairs of %d -> %d", X_all.shape[0], X_all.shape[1], D)

    # 2. the training draw and the test inputs equally spaced in time
    train, test = _split(data, cfg.num_train, cfg.num_test, cfg.seed)
    X, dY = X_all[train], dY_all[train]
    Xs, dYs = X_all[test], dY_all[test]
    t_test = data["input_time"][test]
    d_values = tuple(cfg.d_values) or tuple(range(1, D + 1))
    if any(not 1 <= d <= D for d in d_values):
        raise ValueError(f"d_values must lie in [1, {D}], got {d_values}")
    d_values = tuple(sorted(set(d_values)))

    # resumable: finished d's of an earlier run with the same settings
    partial_path = os.path.join(cfg.out, "partial.json")
    fp = _fingerprint(cfg)
    done: dict[str, Any] = {}
    if cfg.resume and os.path.exists(partial_path):
        with open(partial_path) as f:
            prev = json.load(f)
        if prev.get("fingerprint") == fp:
            done = prev.get("results", {})

    def save_partial() -> None:
        write_json(partial_path, {"fingerprint": fp, "results": done})

    def fit_and_score(features) -> tuple[Any, dict[str, Any]]:
        model = GPDynamicsModel(X, dY, features=features)
        secs, steps = _fit(model, cfg.fit_max_iter)
        with torch.no_grad():
            mu, var = model.posterior(Xs)
            metrics = evaluate_predictions(mu, var + model.noise_var, dYs)
        metrics.update(fit_seconds=secs, fit_steps=steps)
        return model, metrics

    # 3. the full model (25 -> 23)
    full_model, full = fit_and_score(None)
    say(
        "full model: fit %.1f s, NLL %.3f, coverage %.3f",
        full["fit_seconds"],
        full["nll"],
        full["coverage"],
    )
    with torch.no_grad():
        mu_full, var_full = full_model.posterior(Xs)
        var_full = var_full + full_model.noise_var

    # 4. SIS correlations (Fig. 8) and the reduced models (Fig. 9)
    rho, _, _ = input_target_correlation(X, dY)
    rho_next, _, _ = input_target_correlation(X, X[:, :D] + dY)
    prop = make_propagator(cfg.propagator, seed=cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    policy = RBFPolicy(D, F, cfg.num_basis, max_action=_max_torque(data), generator=gen)
    policy = policy.to(dtype)
    state_std = X[:, :D].std(0).clamp_min(1e-6)
    policy.init_from_states(X[:, :D], generator=gen, lengthscales=state_std)
    x_mid = Xs[len(test) // 2, :D]
    timing_cache: dict[int, tuple[float, float]] = {}

    rows = []
    sis_last = None
    for d in d_values:
        res = sure_independence_screening(X, dY, d, num_controls=F)
        sis_last = res
        union = res.selected_state_union()
        key = str(d)
        retime = key in done and cfg.retime and cfg.timing
        if key in done and not retime:
            row = done[key]
            say("d = %d: resumed", d)
        else:
            if retime:
                # a step's time depends on the sizes only: time the resumed d with the
                # model at its initial hyper-parameters
                row = dict(done[key])
                model_d = GPDynamicsModel(X, dY, features=None if d == D else res.features())
                row["timing_model"] = "initial hyper-parameters (retime)"
            else:
                if d == D:
                    model_d, m = full_model, dict(full)
                else:
                    model_d, m = fit_and_score(res.features())
                row = {
                    "d": d,
                    "nll": m["nll"],
                    "relative_nll": full["nll"] - m["nll"],
                    "coverage": m["coverage"],
                    "rmse": m["rmse"],
                    "fit_seconds": m["fit_seconds"],
                    "union": len(union),
                    "union_names": [names[j] for j in union],
                    "features": [[in_names[j] for j in r] for r in res.indices.tolist()],
                    "step_seconds": None,
                    "forward_seconds": None,
                    "timing_model": "fitted",
                }
            if cfg.timing:
                size = len(union)
                if size not in timing_cache:
                    x_gauss = timing_gaussian(x_mid, state_std, cfg.timing_state_std)
                    if size == D:
                        timing_cache[size] = time_step(
                            model_d, policy, prop, x_gauss, None, cfg.timing_repeats
                        )
                    else:
                        sub = _restricted_model(model_d, union + list(range(D, D + F)))
                        timing_cache[size] = time_step(
                            sub, policy, prop, x_gauss, union, cfg.timing_repeats
                        )
                row["step_seconds"], row["forward_seconds"] = timing_cache[size]
            done[key] = row
            save_partial()
            say(
                "d = %d: NLL %.3f (relative %.3f), |U| = %d, step %s s",
                d,
                row["nll"],
                row["relative_nll"],
                row["union"],
                row["step_seconds"],
            )
        rows.append(row)
    flat = flattening_point(
        [r["d"] for r in rows], [r["relative_nll"] for r in rows], cfg.flat_tolerance
    )

    # 5. the numbers
    x_now = Xs[:, :D].numpy()
    full_out = {k: v for k, v in full.items() if k != "nll_points"}
    summary: dict[str, Any] = {
        "task": "biped-model",
        "smoke": cfg.smoke,
        "config": dataclasses.asdict(cfg),
        "names": names,
        "input_names": in_names,
        "num_train": cfg.num_train,
        "num_test": int(len(test)),
        "test_in_train": int(np.isin(test, train).sum()),
        "fit_max_iter": cfg.fit_max_iter,
        "data": {
            "pairs": int(X_all.shape[0]),
            "duration": float(data["time"][-1]),
            "final_speed": float(np.mean(data["states"][-int(1.0 / float(data["dt"])) :, 0])),
            "target_dt": float(data["target_dt"]),
        },
        "target_std": dY.std(0).tolist(),
        "full_model": full_out,
        "correlation": rho.tolist(),
        "sis": rows,
        "flattening": flat,
        "timing_note": (
            "one step p(x_t) -> p(x_t+1): RBF policy (moment matched) on the 23-D state, GP "
            "moment matching on [x_U; u] with U the union of the SIS-selected state inputs, "
            "then the gradient of sum(mean) + tr(cov) w.r.t. all policy parameters; fastest of "
            f"{cfg.timing_repeats}; timed once per distinct |U|"
        ),
        "machine": {
            "threads": torch.get_num_threads(),
            "cpus": os.cpu_count(),
            "load_start": load_start,
            "load_end": [round(v, 2) for v in os.getloadavg()],
        },
    }

    # 6. figures, tables and the recording
    if cfg.write_figures:
        files["fig7_speed"], files["fig7_all_dims"] = _plot_fig7(
            cfg.out, t_test, x_now, mu_full.numpy(), var_full.numpy(), dYs.numpy(), names, full
        )
        files["fig8"] = _plot_fig8(cfg.out, rho.numpy(), rho_next.numpy(), in_names, names)
        files["fig9"] = _plot_fig9(
            cfg.out,
            [r["d"] for r in rows],
            [r["relative_nll"] for r in rows],
            [r["step_seconds"] for r in rows],
            [r["union"] for r in rows],
            flat,
        )
    rec_path = recording_path(cfg.out, cfg.recording or os.path.join(cfg.out, "biped_model.rrd"))
    if rec_path is not None:
        dt_next = float(data["target_dt"])
        _write_recording(
            rec_path,
            data,
            t_test + dt_next,
            x_now + mu_full.numpy(),
            np.sqrt(var_full.numpy()),
            x_now + dYs.numpy(),
            names,
        )
        files["recording"] = rec_path
    summary["total_seconds"] = time.perf_counter() - t_start
    summary["files"] = files
    files["results_json"] = os.path.join(cfg.out, "results.json")
    files["results_md"] = os.path.join(cfg.out, "results.md")
    write_json(files["results_json"], summary)
    with open(files["results_md"], "w") as f:
        f.write(_table(summary))
    say("biped model study done in %.0f s: %s", summary["total_seconds"], cfg.out)
    return BipedModelResult(summary=summary, files=files, model=full_model, sis=sis_last)


def _max_torque(data: dict[str, np.ndarray]) -> float:
    """The biped's hip motor limit (N m), the policy's saturation bound."""
    from walkers.biped import BipedParams

    return float(max(BipedParams().max_hip_torque, np.abs(data["controls"]).max()))


def main(argv: list[str] | None = None) -> int:
    """``python -m torchpilco.experiments.biped_model [key=value ...]``."""
    from torchpilco.experiments import run_from_argv

    return run_from_argv(BipedModelConfig, run, argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
