"""Subnormal numbers in the GP's products: the posterior with and without the flush.

``GPDynamicsModel`` sets kernel values and entries of ``(K + sigma^2 I)^-1`` below
1e-150 to 0 (``torchpilco.models.gp_dynamics._FLUSH_VALUE``). Without that, data spread
far apart (a walker's states over many steps) give ``iK`` entries far below 1e-150, and
their products with small kernel values at test inputs far from most of the data fall
below 2.2e-308: subnormal numbers, which the CPU handles in microcode, many times slower.
This script fits nothing. It rebuilds a GP from ``benchmarks/data/subnormal_gp.pt``: the
inputs (`514 x 7`, mirrored), hyper-parameters and feature mask of the strike-input GP
refitted to the 25.7 s of data of run S0's iteration 7 (docs/compass_gait_history.md,
*A walk that runs down*), where the strike input's short length-scale splits the data
in two nearly independent blocks (3% of ``iK``'s entries are below 1e-150), and the
`320 x 7` inputs of one particle step (step 70 of a 16-member CMA-ES generation of 20
particles). It times ``k @ iK`` (the particle step's largest product) and the posterior
there, with the flush and without it (the constant set to 0, the cache recomputed), side by side in one run, and prints the largest difference.

Usage::

    python benchmarks/subnormal.py --repeats 7
"""

from __future__ import annotations

import argparse
import os
import time

import torch

import torchpilco as tp
from torchpilco.models import gp_dynamics

DATA = os.path.join(os.path.dirname(__file__), "data", "subnormal_gp.pt")


def measure(path: str = DATA, repeats: int = 5) -> dict:
    torch.set_default_dtype(torch.float64)
    d = torch.load(path, weights_only=True)
    X, Xs = d["X"], d["test_inputs"]
    E = d["lengthscale"].shape[0]
    # the targets do not enter iK or k
    model = tp.GPDynamicsModel(X, torch.zeros(X.shape[0], E), features=d["feature_mask"])
    with torch.no_grad():
        model.gp.covar_module.base_kernel.lengthscale = d["lengthscale"].unsqueeze(-2)
        model.gp.covar_module.outputscale = d["signal_var"]
        model.gp.likelihood.noise = d["noise_var"].unsqueeze(-1)
    out, saved = {}, gp_dynamics._FLUSH_VALUE

    def median(f):
        f()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return sorted(times)[repeats // 2]

    def sub(t):
        return float(((t != 0) & (t.abs() < torch.finfo(t.dtype).tiny)).double().mean())

    try:
        for name, value in (("flushed", saved), ("not flushed", 0.0)):
            gp_dynamics._FLUSH_VALUE = value
            model._cache = None  # iK again, under this value
            c = model.cache
            k = model._gp_kernel(Xs, c)
            out[name] = {
                "product": median(lambda: k @ c.iK),  # noqa: B023
                "posterior": median(lambda: model.posterior(Xs)),
                "posterior_values": model.posterior(Xs),
                "tiny_iK": float(((c.iK != 0) & (c.iK.abs() < saved)).double().mean()),
                "subnormal_kiK": sub(k @ c.iK),
            }
    finally:
        gp_dynamics._FLUSH_VALUE = saved
        model._cache = None
    a, b = out["flushed"], out["not flushed"]
    (ma, va), (mb, vb) = a["posterior_values"], b["posterior_values"]
    return {
        "n": X.shape[0], "m": Xs.shape[0], "E": E,
        "product": {"flushed": a["product"], "not_flushed": b["product"]},
        "posterior": {"flushed": a["posterior"], "not_flushed": b["posterior"]},
        "tiny_iK": b["tiny_iK"], "subnormal_kiK": b["subnormal_kiK"],
        "subnormal_kiK_flushed": a["subnormal_kiK"],
        "max_diff_mean": float((ma - mb).abs().max()),
        "max_diff_var": float((va - vb).abs().max()),
    }  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=DATA)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    r = measure(args.data, args.repeats)
    print(f"GP of {r['n']} data, {r['E']} targets, at {r['m']} particle inputs, "
          f"{torch.get_num_threads()} thread(s); medians of {args.repeats}")  # fmt: skip
    print(f"  iK entries below 1e-150: {100 * r['tiny_iK']:.1f}%; subnormal entries of k iK: "
          f"{100 * r['subnormal_kiK']:.2f}% (flushed: {100 * r['subnormal_kiK_flushed']:.2f}%)")  # fmt: skip
    for what in ("product", "posterior"):
        t = r[what]
        print(f"  {what:>9}: not flushed {t['not_flushed'] * 1e3:7.1f} ms, flushed "
              f"{t['flushed'] * 1e3:7.1f} ms, ratio {t['not_flushed'] / t['flushed']:.2f}")  # fmt: skip
    print(f"  largest difference: mean {r['max_diff_mean']:.1e}, variance {r['max_diff_var']:.1e}")
    return r


if __name__ == "__main__":
    main()
