"""Speed of a CMA-ES generation: a population of policies valued at once, or one by one.

``PILCO(optimizer="cmaes")`` values every generation's ``S`` members with
``ParticleSampling.population_rollout`` (the ``S x N`` particles through the GP in one
call per step, the policy vmapped over the members). This script times that against
``S`` separate no-gradient ``rollout`` calls with the same particles and draws, for a
40-step rollout through a GP of ``n`` points and a 50-basis RBF policy, side by side
in one run (the two alternate, medians of ``--repeats``), and prints how far apart the
two give the particles after the first step (round-off: the GP at ``S N`` points or at
``N``) and after the last (that round-off, grown by the rollout, as any perturbation).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/population.py                 # (4, 200) and (8, 450)
    OMP_NUM_THREADS=1 python benchmarks/population.py --members 16 --particles 20 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.func import functional_call

STEPS = 40
CONFIGS = [(4, 200), (8, 450)]


def _setup(D: int, n: int, particles: int, members: int):
    import torchpilco as tp

    g = torch.Generator().manual_seed(0)
    X = torch.randn(n, D + 1, generator=g)
    Y = 0.1 * torch.sin(X[:, :D] + X[:, D:]) + 0.01 * torch.randn(n, D, generator=g)
    model = tp.GPDynamicsModel(X, Y)
    model.fit(max_iter=5)
    policy = tp.RBFPolicy(D, 1, 50, max_action=20.0, generator=g)
    params = {
        name: p.detach() + 0.1 * torch.randn(members, *p.shape, generator=g)
        for name, p in policy.named_parameters()
    }
    x0 = tp.Gaussian(0.1 * torch.ones(D), 1e-2 * torch.eye(D))
    return tp.ParticleSampling(particles, seed=0), model, policy, params, x0


def measure(D: int, n: int, particles: int, members: int, repeats: int) -> dict:
    prop, model, policy, params, x0 = _setup(D, n, particles, members)

    def together():
        return torch.stack(prop.population_rollout(model, policy, params, x0, STEPS))

    @torch.no_grad()
    def one_by_one():
        out = []
        for s in range(members):
            theta = {name: v[s] for name, v in params.items()}
            states = prop.rollout(
                model, lambda z, t=theta: functional_call(policy, t, (z,)), x0, STEPS
            )
            out.append(torch.stack([x.samples for x in states]))
        return torch.stack(out, 1)  # `T+1 x S x N x D`

    diff = (together() - one_by_one()).abs().flatten(1).amax(-1)
    times: dict[str, list[float]] = {"together": [], "one_by_one": []}
    for _ in range(repeats):
        for name, fn in (("together", together), ("one_by_one", one_by_one)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["one_by_one"] / med["together"]
    return {
        "D": D,
        "n": n,
        **med,
        "ratio": ratio,
        "diff_1": float(diff[1]),
        "diff_T": float(diff[-1]),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--members", type=int, default=16, help="S, CMA-ES's population")
    ap.add_argument("--particles", type=int, default=20, help="N per member")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    print(f"one generation: {args.members} members x {args.particles} particles, {STEPS} steps")
    hdr = f"{'(D, n)':>10} {'together':>10} {'one by one':>11} {'ratio':>6} {'diff, step 1':>13}"
    print(hdr + f" {'step ' + str(STEPS):>9}")
    for D, n in CONFIGS:
        r = measure(D, n, args.particles, args.members, args.repeats)
        print(
            f"{str((D, n)):>10} {r['together'] * 1e3:8.0f} ms {r['one_by_one'] * 1e3:8.0f} ms "
            f"{r['ratio']:6.1f} {r['diff_1']:13.1e} {r['diff_T']:9.1e}"
        )


if __name__ == "__main__":
    main()
