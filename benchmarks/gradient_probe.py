"""How far does a PILCO objective follow its gradient? Particles against moment matching.

At the learner's current policy ``theta``, for each horizon ``H`` and each propagator
(particles with common random numbers, moment matching), with ``g`` the objective's
gradient at ``theta``:

    r(t) = (J(theta - t g / |g|) - J(theta)) / (-t |g|)     for t in 1e-8 .. 1e-2

``r`` is 1 while the objective follows its first-order model; where it is far from 1
already for tiny ``t``, a gradient search (L-BFGS's line search) cannot use the
gradient. Over long horizons of a chaotic system the reparameterised particle gradient
fails this way (the "curse of chaos", Parmas et al., PIPPS, ICML 2018), while moment
matching's objective, a deterministic function of Gaussians, stays smooth.

``probe_gradient`` works on any :class:`~torchpilco.PILCO` learner (the compass gait's
``compass_gait_model_bias.py --probe-gradient`` uses it). Run as a script, it probes the
cart-pole swing-up after a few iterations of its particle loop::

    python benchmarks/gradient_probe.py --iterations 3 --seed 0   # about 3 minutes
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator, Sequence

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

#: steps along the negative gradient, in the policy's parameter space
PROBE_STEPS = (1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)


@contextlib.contextmanager
def _probe_point(learner) -> Iterator[tuple[list[torch.Tensor], torch.Tensor, Callable]]:
    """``(params, theta, set_theta)`` at the learner's policy; afterwards its policy,
    propagator and horizon are as they were."""
    params = [p for p in learner.policy.parameters() if p.requires_grad]
    theta = parameters_to_vector(params).detach().clone()

    def set_theta(th: torch.Tensor) -> None:
        with torch.no_grad():
            vector_to_parameters(th, params)

    own_propagator, own_horizon = learner.propagator, learner.horizon
    try:
        yield params, theta, set_theta
    finally:
        set_theta(theta)
        learner.propagator, learner.horizon = own_propagator, own_horizon


def probe_gradient(
    learner, dt: float, seconds: Sequence[float], num_particles: int, seed: int
) -> list[dict]:
    """Print and return ``r(t)`` (module docstring) per propagator and horizon.

    Args:
        learner: a :class:`~torchpilco.PILCO` with data, a fitted model and a policy;
            its propagator and horizon are restored afterwards, its policy too.
        dt: the control period (s), to turn ``seconds`` into steps.
        seconds: the horizons (s).
        num_particles: particles of the particle propagator.
        seed: its seed.

    Returns:
        One dict per (propagator, horizon): ``propagator``, ``seconds``, ``objective``,
        ``gradient_norm`` and ``ratios`` (one per :data:`PROBE_STEPS`).
    """
    from torchpilco import MomentMatching, ParticleSampling

    propagators = {
        f"particles ({num_particles})": ParticleSampling(num_particles, seed=seed),
        "moment matching": MomentMatching(),
    }
    rows = []
    print(
        "objective change along -gradient / its first-order prediction, for steps "
        + ", ".join(f"{t:g}" for t in PROBE_STEPS)
    )
    with _probe_point(learner) as (params, theta, set_theta):
        for name, prop in propagators.items():
            learner.propagator = prop
            for H in seconds:
                # 1. J and its gradient at theta
                learner.horizon = int(round(H / dt))
                set_theta(theta)
                J = learner.objective()
                g = parameters_to_vector(torch.autograd.grad(J, params))
                J0, slope = float(J.detach()), float(g.norm())
                # 2. the change along -g / |g| against the first-order prediction
                ratios = []
                for t in PROBE_STEPS:
                    set_theta(theta - t * g / slope)
                    with torch.no_grad():
                        ratios.append((float(learner.objective()) - J0) / (-t * slope))
                rows.append(
                    {"propagator": name, "seconds": float(H), "objective": J0}
                    | {"gradient_norm": slope, "ratios": ratios}
                )
                print(
                    f"{name:>16} {H:g} s: objective {J0:.4f}, |gradient| {slope:.3g}; "
                    + " ".join(f"{r:+.2f}" for r in ratios),
                    flush=True,
                )
    return rows


#: steps along a gradient estimate's negative direction, for :func:`probe_estimators`
DESCENT_STEPS = (1e-3, 1e-2, 1e-1, 1.0)


def probe_estimators(
    learner,
    dt: float,
    seconds: Sequence[float],
    num_particles: int,
    seeds: Sequence[int],
    eval_particles: int,
    estimators: Sequence[str] = ("reparameterization", "total_propagation"),
) -> list[dict]:
    """Are a particle gradient estimator's gradients signal or noise? Print and return it.

    For each estimator and horizon, the gradient of the particle objective at the
    learner's policy with ``num_particles`` particles, once per seed of ``seeds``:

    * ``cosine``: the mean cosine between the estimates of different seeds (about 0
      when the estimates are noise, 1 when they agree);
    * ``descent``: for each of :data:`DESCENT_STEPS` ``t``, the change of the
      objective estimated with ``eval_particles`` other particles (seed 10**6) at
      ``theta - t g / |g|``, averaged over the seeds' ``g`` (negative: the estimates
      point downhill on the expected objective).

    Args:
        learner: a :class:`~torchpilco.PILCO` with data, a fitted model and a policy;
            its propagator, horizon and policy are restored afterwards.
        dt: the control period (s).
        seconds: the horizons (s).
        num_particles: particles per gradient estimate.
        seeds: seeds of the estimates (at least 2).
        eval_particles: particles of the evaluation objective.
        estimators: ``ParticleSampling(gradient=...)`` values.

    Returns:
        One dict per (estimator, horizon) with ``estimator``, ``seconds``,
        ``gradient_norm`` (mean over seeds), ``cosine`` and ``descent``.
    """
    from torchpilco import ParticleSampling

    if len(seeds) < 2:
        raise ValueError("probe_estimators needs at least two seeds")
    evaluator = ParticleSampling(eval_particles, seed=10**6)
    rows = []
    print(
        f"gradient estimates from {num_particles} particles, {len(seeds)} seeds: mean cosine "
        f"between seeds; change of the {eval_particles}-particle objective along -g/|g| for "
        "steps " + ", ".join(f"{t:g}" for t in DESCENT_STEPS)
    )
    with _probe_point(learner) as (params, theta, set_theta):
        for H in seconds:
            learner.horizon = int(round(H / dt))
            set_theta(theta)
            learner.propagator = evaluator
            with torch.no_grad():
                J0 = float(learner.objective())
            for est in estimators:
                # 1. one estimate per seed
                grads = []
                for s in seeds:
                    learner.propagator = ParticleSampling(num_particles, seed=s, gradient=est)
                    set_theta(theta)
                    J = learner.objective()
                    grads.append(parameters_to_vector(torch.autograd.grad(J, params)))
                G = torch.stack(grads)
                U = G / G.norm(dim=1, keepdim=True)
                C = U @ U.T
                k = len(seeds)
                cosine = float((C.sum() - C.diagonal().sum()) / (k * (k - 1)))
                # 2. the evaluation objective along each estimate's negative direction
                learner.propagator = evaluator
                descent = []
                for t in DESCENT_STEPS:
                    changes = []
                    for u in U:
                        set_theta(theta - t * u)
                        with torch.no_grad():
                            changes.append(float(learner.objective()) - J0)
                    descent.append(sum(changes) / len(changes))
                row = {"estimator": est, "seconds": float(H), "objective": J0}
                row |= {"gradient_norm": float(G.norm(dim=1).mean())}
                row |= {"cosine": cosine, "descent": descent}
                rows.append(row)
                print(
                    f"{est:>20} {H:g} s: objective {J0:.4f}, |g| {row['gradient_norm']:.3g}, "
                    f"cosine {cosine:+.2f}; " + " ".join(f"{d:+.4f}" for d in descent),
                    flush=True,
                )
    return rows


def main(argv=None) -> list[dict]:
    """The cart-pole probe: ``--iterations`` of the particle loop, then the probe."""
    from torchpilco.experiments import cartpole

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=3, help="particle-loop iterations first")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", default="1,2,3,4", help="horizons (s), comma-separated")
    args = p.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    cfg = cartpole.CartPoleConfig(seed=args.seed, propagator="particles", progress=False)
    learner = cartpole.make_learner(cfg)
    learner.learn(args.iterations)
    print(
        f"cart-pole, seed {args.seed}: {learner.data_seconds:.1f} s of data after "
        f"{args.iterations} iterations of the particle loop"
    )
    seconds = [float(s) for s in args.seconds.split(",")]
    return probe_gradient(learner, cfg.dt, seconds, cfg.num_particles, cfg.seed)


if __name__ == "__main__":
    main()
