"""Speed and memory of moment matching: the custom autograd layer against plain autograd.

For (n, D+F, E) in (200, 5, 4), (450, 9, 8), (450, 25, 23), measures side by side in
one run:

* forward time, and forward + backward time, of one ``predict``;
* the same for a 40-step chain of predictions fed back as inputs (a fixed control
  appended to the state), with the peak memory of the forward + backward pass;

for ``tp.MomentMatching`` (custom ``PairMoments`` Function, analytic backward,
nothing of size `n x n` kept between steps) and for a plain autograd implementation
of the same math written below (all target pairs at once, autograd keeps every
intermediate). Each measurement runs in a fresh subprocess so that its peak
resident memory is its own. Where the plain chain would not fit in memory it runs
fewer steps and the table says so (memory grows linearly in the steps).

With ``--objective`` (or by default after the table above) it also times the full
PILCO objective: the expected saturating cost summed over a 40-step moment-matching
rollout through the GP and a 50-basis RBF policy (F = 1), forward and forward +
gradient with respect to the policy parameters, for (D, n) = (4, 200) and (8, 450).
``--propagators moment_matching,mm_recompute,mm_keep_q`` sets the default layer (a
step's products of ``Q`` that the gradient needs kept for the backward pass when they
take at most 16 MiB) beside the one that always recomputes ``Q`` and them there and the
one that always keeps them;
``particles,particles_recompute,particles_keep`` does the same for 500 particles (a
rollout's GP intermediates kept when they take at most 1 GiB, always recomputed in
the backward pass, always kept), and ``particles_plain_var`` the default with the
GP's variance differentiated by plain autograd instead of ``QuadForm``.
``mm_compiled`` is the default layer with each rollout step (policy, GP layer, next
state) compiled by ``torch.compile`` (the table gives the compilation's seconds; its
memory column counts from after the compilation, whose own high-water mark can hide the
run's, so it is not comparable with the others).

Usage::

    python benchmarks/propagation.py            # the full table (about 10 minutes on 2 cores)
    python benchmarks/propagation.py --quick    # the smallest configuration only
    python benchmarks/propagation.py --recompute  # the layer recomputing Q (cache_bytes=0)
    python benchmarks/propagation.py --floor    # the GP layer's irreducible work, beside it
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings

import torch

CONFIGS = [(200, 5, 4), (450, 9, 8), (450, 25, 23)]
CHAIN = 40
# plain autograd keeps ~6 `E x E x n x n` float64 blocks per step; cap its chain at this
PLAIN_MEMORY_BUDGET = 6 * 2**30


# --------------------------------------------------------------------------------------
# plain autograd moment matching (the reference: same math, no custom Function)
# --------------------------------------------------------------------------------------
def plain_predict(m, S, X, beta, iL, alpha2, iK):
    """Exact GP moment matching written directly in autograd over all `E x E` pairs."""
    E, n = beta.shape
    D = m.shape[0]
    eye = torch.eye(D, dtype=m.dtype)
    nu = X - m
    # mean and cov[x, Delta]: (S + Lambda_a)^-1 = sl (sl S sl + I)^-1 sl
    sl = iL.sqrt()
    B = sl[:, :, None] * S * sl[:, None, :] + eye
    V = nu[None] * sl[:, None, :]
    Bi_V = torch.linalg.solve(B, V.mT)
    q = alpha2[:, None] * torch.exp(-0.5 * (V * Bi_V.mT).sum(-1)) / torch.det(B).sqrt()[:, None]
    mu = (beta * q).sum(-1)
    cross = S @ (sl * (Bi_V * (beta * q)[:, None, :]).sum(-1)).mT
    # all pairs at once: R_ab = S (L_a^-1 + L_b^-1) + I
    lam = iL[:, None, :] + iL[None, :, :]  # E x E x D
    s = lam.sqrt()
    C = s[..., :, None] * S * s[..., None, :] + eye
    T = S - (s[..., :, None] * S).mT @ torch.linalg.solve(C, s[..., :, None] * S)
    A = nu[None] * iL[:, None, :]  # E x n x D
    AT = A[:, None] @ T  # E x E x n x D
    BT = A[None] @ T
    ra = -0.5 * (nu[None] * A).sum(-1)[:, None, :] + 0.5 * (AT * A[:, None]).sum(-1)
    rb = -0.5 * (nu[None] * A).sum(-1)[None, :, :] + 0.5 * (BT * A[None]).sum(-1)
    logQ = (
        (alpha2[:, None].log() + alpha2[None, :].log() - 0.5 * torch.logdet(C))[..., None, None]
        + ra[..., :, None]
        + rb[..., None, :]
        + AT @ A[None].mT
    )
    Q = logQ.exp()  # E x E x n x n
    E2 = torch.einsum("an,abnm,bm->ab", beta, Q, beta)
    tr = (iK * Q.diagonal(dim1=0, dim2=1).permute(2, 0, 1)).sum((-2, -1))
    cov = E2 - mu[:, None] * mu[None, :] + torch.diag(alpha2 - tr)
    return mu, cov, cross


# --------------------------------------------------------------------------------------
# workers
# --------------------------------------------------------------------------------------
def _model(n, Din, E, seed=0):
    import torchpilco as tp

    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, Din, generator=g)
    W = torch.randn(Din, E, generator=g) / Din**0.5
    Y = 0.1 * torch.sin(X @ W) + 0.01 * torch.randn(n, E, generator=g)
    model = tp.GPDynamicsModel(X, Y)
    with torch.no_grad():  # fixed, sensible hyper-parameters: the benchmark is not about fitting
        model.gp.covar_module.base_kernel.lengthscale = torch.full((E, 1, Din), 1.5)
        model.gp.covar_module.outputscale = torch.full((E,), 0.01)
        model.gp.likelihood.noise = torch.full((E, 1), 1e-4)
    return model


def _step_fn(impl, model, Din, E):
    import torchpilco as tp

    c = model.cache
    F = Din - E
    u0 = torch.zeros(F)
    mm = tp.MomentMatching(cache_bytes=0) if impl == "custom_recompute" else tp.MomentMatching()

    def predict(m, S):
        if impl == "plain":
            return plain_predict(m, S, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK)
        p = mm.predict(model, tp.Gaussian(m, S, validate=False))
        return p.mean, p.cov, p.cross_cov

    def step(mx, Sx):
        # [x; u] with a deterministic control, then x_{t+1} (math.md Sec. 3)
        m = torch.cat([mx, u0])
        S = torch.block_diag(Sx, torch.zeros(F, F))
        mu, cov, cross = predict(m, S)
        C = cross[:E]
        return mx + mu, Sx + cov + C + C.mT

    return predict, step


# glibc's malloc raises its mmap threshold after large frees and then keeps freed
# blocks resident; a fixed threshold returns every large block to the system on free,
# so that resident memory before a pass is what the pass starts from. It also makes
# every large allocation a fresh mmap (slower), so the memory figure comes from a run
# of its own with that setting and the times from a run without it.
_MEMORY_ENV = {**os.environ, "MALLOC_MMAP_THRESHOLD_": str(128 * 1024)}


def _run_worker(cmd: list[str], memory: bool = True) -> dict:
    """Times from a plain run of the worker ``cmd``, peak memory from a second run
    (``--memory-only``: its first forward + backward pass, no timings) unless
    ``memory`` is False."""
    out = {}
    runs = (([], None), (["--memory-only"], _MEMORY_ENV))
    for args, env in runs if memory else runs[:1]:
        res = subprocess.run(cmd + args, capture_output=True, text=True, check=False, env=env)
        if res.returncode != 0:
            return {"error": (res.stderr.strip().splitlines() or ["killed"])[-1]}
        out.update(json.loads(res.stdout.strip().splitlines()[-1]))
    return out


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def worker(
    impl: str, n: int, Din: int, E: int, mode: str, steps: int, repeats: int, memory_only: bool
) -> dict:
    torch.set_default_dtype(torch.float64)
    model = _model(n, Din, E)
    predict, step = _step_fn(impl, model, Din, E)
    g = torch.Generator().manual_seed(1)
    A = 0.1 * torch.randn(E, E, generator=g)
    m0 = 0.1 * torch.randn(E, generator=g)
    S0 = A @ A.T + 1e-3 * torch.eye(E)

    def run(backward: bool):
        m = m0.clone().requires_grad_(backward)
        S = S0.clone().requires_grad_(backward)
        if mode == "single":
            F = Din - E
            mu, cov, cross = predict(
                torch.cat([m, torch.zeros(F)]), torch.block_diag(S, 1e-4 * torch.eye(F))
            )
            loss = mu.sum() + cov.sum() + cross.sum()
        else:
            mx, Sx = m, S
            for _ in range(steps):
                mx, Sx = step(mx, Sx)
            loss = mx.sum() + Sx.sum()
        if backward:
            loss.backward()
        return loss

    with torch.no_grad():
        run(False)  # warm up, and the model's cache
    base = _rss_bytes()
    run(True)  # the memory figure: this first forward + backward pass's peak over base
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if memory_only:
        return {"peak_bytes": max(0, peak - base)}
    out = {}
    for backward in (False, True):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            if backward:
                run(True)
            else:
                with torch.no_grad():
                    run(False)
            times.append(time.perf_counter() - t0)
        out["fwd_bwd" if backward else "fwd"] = sorted(times)[len(times) // 2]
    return out


OBJECTIVE_CONFIGS = [(4, 200), (8, 450)]
OBJECTIVE_TARGETS = [0.040, 0.7]  # seconds, forward + gradient (the targets)


def objective_worker(
    D: int, n: int, repeats: int, propagator: str = "moment_matching", memory_only: bool = False
) -> dict:
    """Time ``J(theta) = sum_t E[c(x_t)]`` over a 40-step rollout, and its gradient."""
    import torchpilco as tp

    torch.set_default_dtype(torch.float64)
    model = _model(n, D + 1, D)
    g = torch.Generator().manual_seed(2)
    policy = tp.RBFPolicy(D, 1, 50, max_action=20.0, generator=g)
    with torch.no_grad():  # a policy of moderate gains, so that the rollout stays in the data
        policy.centres.mul_(0.5)
        policy.weights.mul_(0.1)
        policy.log_lengthscales.fill_(0.0)
    cost = tp.SaturatingCost(torch.zeros(D), torch.eye(D))
    prop = {
        "moment_matching": tp.MomentMatching(),  # default: Q's products kept when <= 16 MiB
        "mm_recompute": tp.MomentMatching(cache_bytes=0),  # Q recomputed in backward
        "mm_keep_q": tp.MomentMatching(cache_bytes=2**40),  # Q's products always kept
        "particles": tp.ParticleSampling(500, seed=0),  # default: kept within 1 GiB
        "particles_recompute": tp.ParticleSampling(500, seed=0, cache_bytes=0),
        "particles_keep": tp.ParticleSampling(500, seed=0, cache_bytes=2**40),
        "particles_plain_var": tp.ParticleSampling(500, seed=0),
        "linearization": tp.Linearization(),
        "mm_compiled": tp.MomentMatching(),  # each step torch.compile'd, below
    }[propagator]
    x0 = tp.Gaussian(0.1 * torch.ones(D), 1e-2 * torch.eye(D))
    if propagator == "particles_plain_var":
        # the GP's variance by plain autograd (a second `n x n` product in the backward
        # pass) instead of the QuadForm Function, for the side-by-side ratio
        from torchpilco.models import gp_dynamics

        class _Plain:
            @staticmethod
            def apply(k, iK):
                return ((k @ iK) * k).sum(-1)

        gp_dynamics.QuadForm = _Plain  # type: ignore[misc,assignment]

    def J():
        states = prop.rollout(model, policy, x0, CHAIN)
        return sum(cost.expected(s).mean for s in states)

    if propagator == "mm_compiled":

        def step(m, S):
            return prop.step(model, policy, tp.Gaussian(m, S, validate=False))

        compiled = torch.compile(step, dynamic=False)
        _ = model.cache  # the GP's cached tensors exist before tracing

        def J():  # noqa: F811 - the same objective, one compiled graph a step
            x, total = x0, cost.expected(x0).mean
            for _ in range(CHAIN):
                x = compiled(x.mean, x.cov)
                total = total + cost.expected(x).mean
            return total

        t0 = time.perf_counter()
        with warnings.catch_warnings():  # the compiler's own deprecation warnings
            warnings.simplefilter("ignore")
            J().backward()
        compile_s = time.perf_counter() - t0

    # memory: the peak of the first forward + backward pass over the resident memory
    # before it (measured after a warm-up, the allocator's retained pages would hide it)
    base = _rss_bytes()
    J().backward()
    peak = max(0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - base)
    if memory_only:
        return {"peak_bytes": peak}
    with torch.no_grad():
        J()
    out = {}
    for backward in (False, True):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            if backward:
                policy.zero_grad()
                J().backward()
            else:
                with torch.no_grad():
                    J()
            times.append(time.perf_counter() - t0)
        out["fwd_bwd" if backward else "fwd"] = sorted(times)[len(times) // 2]
    out["num_policy_parameters"] = policy.num_parameters
    if propagator == "mm_compiled":
        out["compile_s"] = compile_s
    return out


def floor_worker(D: int, n: int, repeats: int) -> dict:
    """Time the GP layer's work that no exact float64 rollout can skip, over 40 steps.

    For each of the ``P = E(E+1)/2`` target pairs of the objective's GP (``E = D``
    targets, ``D~ = D + 1`` inputs) a step needs ``Q_ab`` (math.md Sec. 3): its
    `n x n` exponent (a rank-``D~`` product plus the row and column terms), its
    ``n^2`` exponentials, and the products with ``Q`` that the mean, the covariance
    and the gradient need (one `n x (D~ + 2)` product per pair). Nothing else of the
    objective is timed (no policy, cost, features or autograd), so the objective can
    at best approach this.
    """
    torch.set_default_dtype(torch.float64)
    E, Dt = D, D + 1
    P = E * (E + 1) // 2
    g = torch.Generator().manual_seed(0)
    # the exponent u_i^T V v_j + r_i + c_j as one product: [u, r, 1] @ [v; 1; c]
    U = 0.1 * torch.randn(P, n, Dt + 2, generator=g)
    V = 0.1 * torch.randn(P, Dt + 2, n, generator=g)
    U[:, :, -1], V[:, -2, :] = 1.0, 1.0
    B = torch.randn(P, n, Dt + 2, generator=g)
    Z, Q = torch.empty(P, n, n), torch.empty(P, n, n)

    def exponent():
        torch.bmm(U, V, out=Z)

    def exps():
        torch.exp(Z, out=Q)

    def products():
        torch.bmm(Q, B)

    exponent()  # Z (and Q) hold values before any part is timed alone
    exps()

    def chain(*parts):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(CHAIN):
                for part in parts:
                    part()
            times.append(time.perf_counter() - t0)
        return sorted(times)[len(times) // 2]

    chain(exponent, exps, products)  # warm-up
    return {
        "exponent": chain(exponent),
        "exp": chain(exps),
        "products": chain(products),
        "total": chain(exponent, exps, products),
        "exps_per_step": P * n * n,
    }


def print_floor_table(repeats: int) -> list[dict]:
    """The floor of :func:`floor_worker` beside the objective's forward + gradient."""
    print()
    print(f"The GP layer's irreducible work over {CHAIN} steps (Q's exponent, exponentials and")
    print("products, nothing else) beside the full objective, measured in the same run,")
    print(f"{torch.get_num_threads()} thread(s).")
    print()
    hdr = (
        f"{'(D, n)':>10} {'exps/step':>10} {'exponent':>12} {'exp':>12} {'products':>12} "
        f"{'floor':>12} {'objective':>12} {'target':>12} {'obj/floor':>9} {'target/floor':>12}"
    )
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for (D, n), target in zip(OBJECTIVE_CONFIGS, OBJECTIVE_TARGETS, strict=True):
        cmd = [sys.executable, __file__, "--floor-worker", str(D), str(n)]
        f = _run_worker(cmd + ["--repeats", str(repeats)], memory=False)
        o = _spawn_objective(D, n, repeats, "moment_matching")
        rows.append({"D": D, "n": n, "floor": f, "objective": o, "target": target})
        if "error" in f or "error" in o:
            print(f"{(D, n)!s:>10} failed: {f.get('error') or o.get('error')}")
            continue
        print(
            f"{(D, n)!s:>10} {f['exps_per_step']:>10} {_fmt_t(f['exponent'])} {_fmt_t(f['exp'])} "
            f"{_fmt_t(f['products'])} {_fmt_t(f['total'])} {_fmt_t(o['fwd_bwd'])} "
            f"{_fmt_t(target)} {o['fwd_bwd'] / f['total']:9.1f} {target / f['total']:12.2f}"
        )
    return rows


def _spawn_objective(D, n, repeats, propagator) -> dict:
    cmd = [sys.executable, __file__, "--objective-worker", str(D), str(n), propagator]
    cmd += ["--repeats", str(repeats)]
    return _run_worker(cmd)


def print_objective_table(repeats: int, propagators: list[str]) -> list[dict]:
    """The full-objective timings (issue targets: 40 ms at (4, 200), 0.7 s at (8, 450))."""
    print()
    print(f"Full objective: sum of E[saturating cost] over a {CHAIN}-step rollout, GP + RBF policy")
    print("(50 bases, F = 1), gradient w.r.t. the policy parameters.")
    print()
    hdr = f"{'(D, n)':>10} {'propagator':>16} {'fwd':>12} {'fwd+grad':>12} {'peak memory':>12}"
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for D, n in OBJECTIVE_CONFIGS:
        for prop in propagators:
            r = _spawn_objective(D, n, repeats, prop)
            rows.append({"D": D, "n": n, "propagator": prop, **r})
            if "error" in r:
                print(f"{(D, n)!s:>10} {prop:>16} failed: {r['error']}")
                continue
            note = f"  (compiled in {r['compile_s']:.0f} s)" if "compile_s" in r else ""
            print(
                f"{(D, n)!s:>10} {prop:>16} {_fmt_t(r['fwd'])} {_fmt_t(r['fwd_bwd'])} "
                f"{_fmt_m(r['peak_bytes']):>12}{note}"
            )
    return rows


def _spawn(impl, n, Din, E, mode, steps, repeats) -> dict:
    cmd = [sys.executable, __file__, "--worker", impl, str(n), str(Din), str(E), mode, str(steps)]
    cmd += ["--repeats", str(repeats)]
    return _run_worker(cmd)


def _fmt_t(t):
    return f"{t * 1e3:9.1f} ms" if t < 10 else f"{t:9.2f} s "


def _fmt_m(b):
    return f"{b / 2**20:8.0f} MB"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--quick", action="store_true", help="the smallest configuration only")
    p.add_argument("--worker", nargs=6, metavar=("IMPL", "N", "DIN", "E", "MODE", "STEPS"))
    p.add_argument("--objective-worker", nargs=3, metavar=("D", "N", "PROPAGATOR"))
    p.add_argument("--objective", action="store_true", help="only the full-objective table")
    p.add_argument("--floor-worker", nargs=2, metavar=("D", "N"), help=argparse.SUPPRESS)
    p.add_argument(
        "--floor",
        action="store_true",
        help="only the GP layer's irreducible work beside the objective's forward + gradient",
    )
    p.add_argument(
        "--propagators", default="moment_matching", help="comma-separated, for the objective table"
    )
    p.add_argument(
        "--recompute",
        action="store_true",
        help="the layer with cache_bytes=0 (Q recomputed in the backward pass) in the table",
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--memory-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv)
    if args.worker:
        impl, n, Din, E, mode, steps = args.worker
        r = worker(impl, int(n), int(Din), int(E), mode, int(steps), args.repeats, args.memory_only)
        print(json.dumps(r))
        return
    if args.objective_worker:
        D, n, prop = args.objective_worker
        print(json.dumps(objective_worker(int(D), int(n), args.repeats, prop, args.memory_only)))
        return
    if args.floor_worker:
        D, n = args.floor_worker
        print(json.dumps(floor_worker(int(D), int(n), args.repeats)))
        return
    if args.floor:
        rows = print_floor_table(args.repeats)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"floor": rows}, f, indent=2)
        return
    if args.objective:
        print_objective_table(args.repeats, args.propagators.split(","))
        return

    configs = CONFIGS[:1] if args.quick else CONFIGS
    rows = []
    from tqdm.auto import tqdm

    todo = [(c, mode) for c in configs for mode in ("single", "chain")]
    for (n, Din, E), mode in tqdm(todo, desc="benchmark"):
        repeats = args.repeats if (mode == "single" or n * E < 5000) else 1
        impl = "custom_recompute" if args.recompute else "custom"
        custom = _spawn(impl, n, Din, E, mode, CHAIN, repeats)
        plain_steps = CHAIN
        if mode == "chain":
            per_step = 6 * E * E * n * n * 8
            plain_steps = max(1, min(CHAIN, PLAIN_MEMORY_BUDGET // per_step))
        plain = _spawn("plain", n, Din, E, mode, plain_steps, repeats)
        rows.append(((n, Din, E), mode, custom, plain, plain_steps))

    print()
    print("Moment matching: custom autograd layer (tp.MomentMatching) vs plain autograd, float64,")
    print(
        f"{torch.get_num_threads()} threads. Ratios are plain / custom (> 1: the layer is faster or smaller)."
    )
    print()
    hdr = f"{'(n, D+F, E)':>14} {'what':>10} {'':>6} {'custom':>12} {'plain':>12} {'ratio':>7}"
    print(hdr)
    print("-" * len(hdr))
    results = []
    for cfg, mode, c, pl, psteps in rows:
        what = "predict" if mode == "single" else f"{CHAIN}-step"
        if "error" in c:
            print(f"{cfg!s:>14} {what:>10} custom failed: {c['error']}")
            continue
        scale = CHAIN / psteps if mode == "chain" else 1.0
        note = "" if scale == 1 else f"  plain ran {psteps} step(s), x{scale:.0f} extrapolated"
        for key, label in (("fwd", "fwd"), ("fwd_bwd", "fwd+bwd")):
            pv = pl.get(key, float("nan")) * scale if "error" not in pl else float("nan")
            print(
                f"{cfg!s:>14} {what:>10} {label:>6} {_fmt_t(c[key])} {_fmt_t(pv) if pv == pv else 'failed':>12} "
                f"{pv / c[key]:7.2f}{note if key == 'fwd_bwd' else ''}"
            )
        if mode == "chain":
            pm = pl.get("peak_bytes", float("nan")) * scale if "error" not in pl else float("nan")
            print(
                f"{cfg!s:>14} {what:>10} {'memory':>6} {_fmt_m(c['peak_bytes'])} "
                f"{_fmt_m(pm) if pm == pm else 'failed':>12} {pm / max(c['peak_bytes'], 1):7.1f}"
            )
        results.append(
            {"config": cfg, "mode": mode, "custom": c, "plain": pl, "plain_steps": psteps}
        )
    objective = print_objective_table(args.repeats, args.propagators.split(","))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"propagation": results, "objective": objective}, f, indent=2)


if __name__ == "__main__":
    main()
