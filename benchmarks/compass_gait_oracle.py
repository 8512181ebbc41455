"""Policy search on the compass gait with the *true* dynamics as the model.

The compass gait loop fails to learn a walk (docs/compass_gait_history.md). This
script asks whether that is the learned model's fault: it replaces the GP by the
walker's own equations (a differentiable torch port of
:mod:`walkers.compass_gait`: RK4 substeps of the swing phase, the heel-strike guard
and impact map, an absorbing state of cost 1 after a fall) and optimises the experiment's policy
with the particle propagator and L-BFGS, exactly as an iteration of the loop does,
but with no model error at all. Stance/swing coordinates (the true dynamics need
the stance leg, which the left/right state leaves implicit).

If the policy found this way walks, the GP is what stands between the loop and a
walk; if it shuffles or falls, the cost, the horizon or the optimiser is. The search is
the loop's L-BFGS or CMA-ES (``--search cmaes``); ``--loop K`` runs the PILCO loop itself
(the GP as the model) with CMA-ES in place of L-BFGS.

Usage::

    python benchmarks/compass_gait_oracle.py --horizon 3 --seeds 0,1
    python benchmarks/compass_gait_oracle.py --horizon 5 --set velocity_weight=2
    python benchmarks/compass_gait_oracle.py --search cmaes --sigma 0.3 --generations 600 \
        --horizon 5 --particles 5 --seeds 1
    python benchmarks/compass_gait_oracle.py --loop 8 --generations 400 --sigma 0.3 \
        --horizon 5 --particles 5 --absorb-falls     # the GP loop with CMA-ES
    python benchmarks/compass_gait_oracle.py --loop 15 --generations 300 --sigma 0.3 \
        --horizon 2,3,5 --particles 10 --absorb-falls --set guard_feature=true
    python benchmarks/compass_gait_oracle.py --loop 8 ... --out runs/cmaes_loop      # checkpoints
    python benchmarks/compass_gait_oracle.py --loop 8 ... --out runs/cmaes_loop --resume

``--search cmaes`` and ``--loop`` need the ``cma`` package (``pip install -e ".[benchmarks]"``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

import numpy as np
import torch
from torch import Tensor

from torchpilco.cli import build_config, parse_sets
from torchpilco.experiments import compass_gait as cg
from torchpilco.experiments import write_json
from walkers.compass_gait import CompassGaitParams


class TrueCompassGait:
    """The walker's one-step map as a deterministic "model" for :class:`ParticleSampling`.

    ``posterior(xu)`` returns ``(x_{t+1} - x_t, 0)`` for `N x 5` rows ``[x; u]`` of the
    stance/swing state and the hip torque held over ``dt``.

    The heel strike is the env's: the plain collision, or with ``params.toe_off_impulse
    > 0`` the collision and the trailing leg's push-off in one floating-base impact
    (``walkers.compass_gait.toe_off_impact_map``), both differentiable.

    Args:
        params: the walker.
        dt: control period (s).
        substeps: RK4 steps per control period (the guard is checked after each).
    """

    input_dim = 5
    dtype = torch.float64

    def __init__(self, params: CompassGaitParams, dt: float, substeps: int = 10) -> None:
        self.p, self.dt, self.substeps = params, dt, substeps
        self.noise_var = torch.zeros(4, dtype=self.dtype)
        #: where a fallen walker goes: both legs flat, at rest, so that every cost of the
        #: experiment charges it 1 (to 1e-5), as the evaluation charges a fall for every
        #: missing step; a walker frozen where it fell could sit upright on its stance leg
        #: with the swing leg flung past the vertical and be rewarded for it
        self.lying = torch.tensor([math.pi, math.pi, 0.0, 0.0], dtype=self.dtype)

    def _rhs(self, y: Tensor, u: Tensor) -> Tensor:
        p = self.p
        th_st, th_sw, d_st, d_sw = y.unbind(-1)
        m11 = (p.m_h + p.m) * p.l**2 + p.m * p.a**2
        mlb = p.m * p.l * p.b
        m22 = p.m * p.b**2
        m12 = -mlb * torch.cos(th_sw - th_st)
        s = torch.sin(th_st - th_sw)
        r1 = -u + mlb * d_sw**2 * s + (p.m_h * p.l + p.m * (p.a + p.l)) * p.g * torch.sin(th_st)
        r2 = u - mlb * d_st**2 * s - p.m * p.b * p.g * torch.sin(th_sw)
        det = m11 * m22 - m12**2
        return torch.stack(
            [d_st, d_sw, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], -1
        )

    def _impact(self, y: Tensor) -> Tensor:
        p = self.p
        th_st, th_sw, d_st, d_sw = y.unbind(-1)
        c = torch.cos(th_sw - th_st)
        mab = p.m * p.a * p.b
        h1 = -mab * d_sw + (-mab + (p.m_h * p.l**2 + 2.0 * p.m * p.a * p.l) * c) * d_st
        h2 = -mab * d_st
        qp11 = p.m * p.b * (p.b - p.l * c)
        qp12 = p.m * p.l * (p.l - p.b * c) + p.m * p.a**2 + p.m_h * p.l**2
        qp21 = p.m * p.b**2
        qp22 = -p.m * p.b * p.l * c
        det = qp11 * qp22 - qp12 * qp21
        return torch.stack(
            [th_sw, th_st, (qp11 * h2 - qp21 * h1) / det, (qp22 * h1 - qp12 * h2) / det], -1
        )

    def _toe_off_impact(self, y: Tensor) -> Tensor:
        """``toe_off_impact_map`` in torch: ``[M, -J_l^T; J_l, 0] [dq+; Lambda] = [M dq- +
        J_t^T e_t P; 0]`` in floating-base coordinates ``[x_f, y_f, th_st, th_sw]``."""
        p = self.p
        th_st, th_sw, d_st, d_sw = y.unbind(-1)
        batch = y.shape[:-1]
        eye = torch.eye(2, dtype=y.dtype).expand(*batch, 2, 2)

        def jac(k_st: float, k_sw: float) -> Tensor:  # `... x 2 x 4`
            col_st = torch.stack([torch.cos(th_st), -torch.sin(th_st)], -1)
            col_sw = torch.stack([torch.cos(th_sw), -torch.sin(th_sw)], -1)
            return torch.cat([eye, (k_st * col_st)[..., None], (k_sw * col_sw)[..., None]], -1)

        J_lead = jac(p.l, -p.l)
        M = torch.zeros(*batch, 4, 4, dtype=y.dtype)
        for m, J in ((p.m, jac(p.a, 0.0)), (p.m_h, jac(p.l, 0.0)), (p.m, jac(p.l, -p.b))):
            M = M + m * J.transpose(-1, -2) @ J
        zero = torch.zeros_like(th_st)
        dq = torch.stack([zero, zero, d_st, d_sw], -1)
        push = p.toe_off_impulse * torch.stack([torch.sin(th_st), torch.cos(th_st), zero, zero], -1)
        top = torch.cat([M, -J_lead.transpose(-1, -2)], -1)
        bottom = torch.cat([J_lead, torch.zeros(*batch, 2, 2, dtype=y.dtype)], -1)
        rhs = torch.cat(
            [(M @ dq[..., None])[..., 0] + push, torch.zeros(*batch, 2, dtype=y.dtype)], -1
        )
        sol = torch.linalg.solve(torch.cat([top, bottom], -2), rhs)
        return torch.stack([th_sw, th_st, sol[..., 3], sol[..., 2]], -1)

    def _fallen(self, y: Tensor) -> Tensor:
        p = self.p
        return (p.l * torch.cos(y[..., 0] - p.gamma) < p.min_hip_height) | (
            y[..., :2].abs() > p.max_leg_angle
        ).any(-1)

    def fallen_left_right(self, y: Tensor) -> Tensor:
        """The env's termination rule on `... x 4` left/right states ``[q_l, q_r, ...]``.

        The stance leg is not in the state; the hip's height above the slope is read off
        the more vertical leg (the stance leg is the more vertical one while walking).
        """
        p = self.p
        hip = p.l * torch.cos(y[..., :2] - p.gamma).amax(-1)
        return (hip < p.min_hip_height) | (y[..., :2].abs() > p.max_leg_angle).any(-1)

    def falls(self, coordinates: str) -> tuple:
        """``(fallen, lying)`` for :class:`GPParticleStep`'s ``absorb``, in ``coordinates``."""
        rule = self._fallen if coordinates == "stance_swing" else self.fallen_left_right
        return rule, self.lying

    def _rk4(self, y: Tensor, u: Tensor, h: Tensor | float) -> Tensor:
        k1 = self._rhs(y, u)
        k2 = self._rhs(y + 0.5 * h * k1, u)
        k3 = self._rhs(y + 0.5 * h * k2, u)
        k4 = self._rhs(y + h * k3, u)
        return y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def step(self, y: Tensor, u: Tensor) -> Tensor:
        """`N x 4` states and `N` torques -> `N x 4` states one control period later.

        A state that has fallen (the env's test at the end of a period) goes to
        :attr:`lying` instead, and stays there.
        """
        impact = self._toe_off_impact if self.p.toe_off_impulse > 0 else self._impact
        h = self.dt / self.substeps
        u = u.clamp(-self.p.max_torque, self.p.max_torque)
        dead = self._fallen(y)
        for _ in range(self.substeps):
            yn = self._rk4(y, u, h)
            g0 = 2 * self.p.gamma - y[..., 0] - y[..., 1]
            g1 = 2 * self.p.gamma - yn[..., 0] - yn[..., 1]
            strike = (g0 > 0) & (g1 <= 0) & (yn[..., 1] - yn[..., 0] < -self.p.alpha_min)
            if bool(strike.any()):
                # the impact at the guard crossing (linear in the substep), then the rest
                tau = (g0 / (g0 - g1).where(strike, torch.ones_like(g0))).clamp(0, 1)
                tau = tau.unsqueeze(-1)
                ys = impact(self._rk4(y, u, h * tau))
                ys = self._rk4(ys, u, h * (1 - tau))
                yn = torch.where(strike.unsqueeze(-1), ys, yn)
            y = yn
        return torch.where(dead.unsqueeze(-1), self.lying.to(y), y)

    def posterior(self, xu: Tensor) -> tuple[Tensor, Tensor]:
        x, u = xu[..., :4], xu[..., 4]
        d = self.step(x, u) - x
        return d, torch.zeros_like(d)


def summarize_test(test: dict) -> dict:
    """The numbers of :func:`~torchpilco.experiments.compass_gait.evaluate_policy` printed here."""
    return {
        "test_cost": test["trajectory_cost"],
        "successes": test["successes"],
        "steps": float(np.mean(test["steps"])),
        "distance": float(np.mean(test["distance"])),
    }


def check_policy(learner, cfg, starts: int, seed_base: int = 50_000) -> dict:
    """The success test of the learner's policy on ``starts`` further starts of ``p(x_0)``.

    Returns:
        ``check_successes``, ``check_starts`` and ``check_interval`` (the success rate's
        95% Wilson interval).
    """
    check_cfg = dataclasses.replace(
        cfg, test_starts=starts, test_seed=seed_base, success_min=min(cfg.success_min, starts)
    )
    test = cg.evaluate_policy(cg._policy_fn(learner), check_cfg, learner.cost)
    return {
        "check_successes": test["successes"],
        "check_starts": starts,
        "check_interval": test["success_interval"],
    }


def imitate_reference(learner, cfg, walks: int = 10, iterations: int = 300) -> float:
    """Fit the policy to :func:`~torchpilco.experiments.compass_gait.reference_controller`.

    Least squares on the torques of ``walks`` reference walks (10 s, stance/swing states),
    by L-BFGS on every policy parameter. Returns the RMSE (N m).
    """
    env = learner.env
    xs = []
    for i in range(walks):
        w = cg.walk(env, None, 10.0, seed=20_000 + i, swing_torque=cg.reference_controller)
        xs.append(w["states_stance_swing"])
    x = torch.as_tensor(np.concatenate(xs))
    u = torch.tensor([cg.reference_controller(s) for s in x.numpy()]).unsqueeze(-1)
    params = [p for p in learner.policy.parameters() if p.requires_grad]
    opt = torch.optim.LBFGS(params, max_iter=iterations, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = ((learner.policy(x) - u) ** 2).mean()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return float(((learner.policy(x) - u) ** 2).mean().sqrt())


def cmaes_search(
    learner,
    generations: int,
    popsize: int,
    seed: int,
    sigma: float = 1.0,
    log=None,
    model=None,
    keep: str = "best",
) -> dict:
    """Minimise the particle objective over the policy's parameters by CMA-ES (no gradients).

    The objective is the loop's, ``1/(T+1) sum_t E[c(x_t)]`` over ``N`` particles of
    the learner's ``p(x_0)`` stepped through ``model``, for a whole population at once
    (the policy is evaluated for every member with ``torch.func.vmap``). Separable
    CMA-ES (the ``cma`` package, diagonal covariance) from the policy's current
    parameters with step size ``sigma`` (1: their standard-normal scale). The best
    member (``keep="best"``) or the search distribution's final mean (``keep="mean"``,
    for a noisy objective, where the best evaluation is a lucky one) is left in the
    policy.

    Args:
        learner: the learner (its policy, cost, horizon, ``p(x_0)`` and particle count).
        generations: CMA-ES generations.
        popsize: members per generation.
        seed: CMA-ES's seed (and the particles').
        sigma: the initial step size.
        log: optional ``f(generation, best, median)`` called every 25 generations.
        model: anything with ``step(x, u)`` for `P x N x 4` states and `P x N` torques
            (default: ``learner.model``, e.g. a :class:`TrueCompassGait`); its
            ``reset()``, if any, is called before every evaluation of a population.
        keep: ``"best"`` or ``"mean"``, see above.

    Returns:
        ``{"best": the kept parameters' objective, "evaluations": ...}``.
    """
    try:
        import cma
    except ImportError as err:  # an optional dependency
        raise SystemExit(
            "--search cmaes needs the cma package: pip install -e '.[benchmarks]'"
        ) from err
    from torch.func import functional_call, vmap

    policy, cost, T = learner.policy, learner.cost, learner.horizon
    model = learner.model if model is None else model
    named = [(n, p.shape, p.numel()) for n, p in policy.named_parameters()]
    theta0 = torch.cat([p.detach().reshape(-1) for p in policy.parameters()])
    g = torch.Generator().manual_seed(seed)
    N = learner.propagator.num_particles
    x0 = learner.search_initial_state.sample(N, generator=g)  # N x 4

    def unflatten(theta: Tensor) -> dict[str, Tensor]:  # P x K -> {name: P x shape}
        out, i = {}, 0
        for name, shape, k in named:
            out[name] = theta[:, i : i + k].reshape(theta.shape[0], *shape)
            i += k
        return out

    act = vmap(lambda params, x: functional_call(policy, params, (x,)))

    @torch.no_grad()
    def objective(theta: Tensor) -> Tensor:  # P x K -> P
        params = unflatten(theta)
        if hasattr(model, "reset"):
            model.reset()
        x = x0.expand(theta.shape[0], N, 4)
        total = cost(x)
        for _ in range(T):
            x = model.step(x, act(params, x)[..., 0])
            total = total + cost(x)
        return (total / (T + 1)).mean(-1)

    es = cma.CMAEvolutionStrategy(
        theta0.numpy(),
        sigma,
        {"popsize": popsize, "CMA_diagonal": True, "seed": seed + 1, "verbose": -9},
    )
    for gen in range(generations):
        X = es.ask()
        f = objective(torch.as_tensor(np.stack(X)))
        es.tell(X, f.tolist())
        if log is not None and (gen % 25 == 0 or gen == generations - 1):
            log(gen, float(es.result.fbest), float(f.median()))
    best = torch.as_tensor(es.result.xbest if keep == "best" else es.result.xfavorite)
    value = float(es.result.fbest) if keep == "best" else float(objective(best[None])[0])
    with torch.no_grad():
        for p, v in zip(policy.parameters(), unflatten(best[None]).values(), strict=True):
            p.copy_(v[0])
    return {"best": value, "evaluations": int(es.result.evaluations)}


@torch.no_grad()
def particle_objective(learner, model, num_particles: int, seed: int) -> float:
    """The particle objective of the learner's current policy, as :func:`cmaes_search` computes it.

    ``1/(T+1) sum_t mean_n c(x_t^n)`` for ``num_particles`` draws from ``p(x_0)``
    (seed ``seed``) stepped through ``model``. With a
    :class:`GPParticleStep` built on fresh random numbers and many particles it tells
    a search that fitted its own few particles' noise from one that fitted the model.
    """
    g = torch.Generator().manual_seed(seed)
    x = learner.search_initial_state.sample(num_particles, generator=g).unsqueeze(0)  # 1 x N x 4
    if hasattr(model, "reset"):
        model.reset()
    total = learner.cost(x)
    for _ in range(learner.horizon):
        x = model.step(x, learner.policy(x[0])[..., 0].unsqueeze(0))
        total = total + learner.cost(x)
    return float((total / (learner.horizon + 1)).mean())


class GPParticleStep:
    """The GP's particle step for :func:`cmaes_search`: ``x + m(x, u) + sqrt(v(x, u)) eps``.

    The same `T x N x 4` standard normals ``eps`` for every member and evaluation
    (common random numbers, as :class:`~torchpilco.ParticleSampling` re-seeds), or,
    with ``resample``, new ones for every population.
    With ``absorb = (fallen, lying)``, a particle that has fallen (``fallen``: the env's
    termination rule, a function of the state) goes to ``lying``
    (:attr:`TrueCompassGait.lying`).
    """

    def __init__(
        self,
        model,
        horizon: int,
        num_particles: int,
        seed: int,
        absorb=None,
        augment=None,
        resample: bool = False,
    ):
        self.g = g = torch.Generator().manual_seed(seed)
        self.model, self.t = model, 0
        #: draw new ``eps`` at every :meth:`reset` (every population of CMA-ES), so the
        #: search cannot fit one set of draws; its members still share them
        self.resample = resample
        #: the learner's augmentation ``z(x)`` (e.g. ``guard_feature=True``), the GP's inputs
        #: being ``[z; u]``
        self.augment = augment
        #: ``(fallen(x) -> bool mask, lying state)`` or None
        self.absorb = absorb
        self.eps = torch.randn(horizon, num_particles, 4, generator=g)

    def reset(self) -> None:
        self.t = 0
        if self.resample:
            self.eps = torch.randn(self.eps.shape, generator=self.g)

    def step(self, x: Tensor, u: Tensor) -> Tensor:
        P, N, _ = x.shape
        z = x if self.augment is None else self.augment.points(x)
        m, v = self.model.posterior(torch.cat([z, u.unsqueeze(-1)], -1).reshape(P * N, -1))
        d = m + v.clamp_min(1e-300).sqrt() * self.eps[self.t].expand(P, N, 4).reshape(P * N, 4)
        self.t += 1
        xn = x + d.reshape(P, N, 4)
        if self.absorb is not None:
            fallen, lying = self.absorb
            xn = torch.where(fallen(x).unsqueeze(-1), lying.to(x), xn)
        return xn


def cmaes_loop(
    cfg,
    iterations: int,
    generations: int,
    popsize: int,
    sigma: float,
    absorb: bool,
    horizons: list[float] | None = None,
    out: str | None = None,
    resume: bool = False,
):
    """The PILCO loop with CMA-ES on the GP's particle objective instead of L-BFGS.

    Random rollouts, then per iteration: fit the GP, :func:`cmaes_search` from the
    current policy on :class:`GPParticleStep`, one trial, the test. Yields one row per
    iteration.

    Args:
        horizons: seconds of the objective, in turn: the loop moves on to the next one
            after a trial that lasts the whole current one (default: the config's only).
        out: a folder for a checkpoint after every iteration (the learner's, see
            :meth:`~torchpilco.PILCO.save`, and ``loop.json`` with the iteration, the
            horizon stage and the rows so far), or None.
        resume: continue from the checkpoint in ``out``: its rows are yielded again
            (marked ``"resumed": True``), then the loop goes on from the next
            iteration, as the uninterrupted run would (every random number of an
            iteration derives from the seed and the iteration, or is in the checkpoint).
    """
    learner = cg.make_learner(cfg)
    # one config per horizon: its step count and the test's cost window
    seconds = list(horizons or [cfg.horizon_seconds])
    stages = [dataclasses.replace(cfg, horizon_seconds=h) for h in seconds]
    k, first, rows = 0, 1, []
    falls = None
    if absorb:
        falls = TrueCompassGait(learner.env.unwrapped.params, cfg.dt).falls(cfg.coordinates)
    if resume:
        if out is None:
            raise ValueError("resume needs the checkpoint folder (out)")
        path = os.path.join(out, LOOP_FILE)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no loop checkpoint at {path}")
        with open(path) as f:
            saved = json.load(f)
        if seconds != saved["horizons"]:
            raise ValueError(f"the checkpoint's horizons are {saved['horizons']}, not {seconds}")
        k, first, rows = saved["stage"], saved["iteration"] + 1, saved["rows"]
        learner.resume(out)  # restores the stage's horizon too
        if learner.iteration != saved["iteration"]:  # stopped between the two files
            raise ValueError(
                f"the learner's checkpoint in {out} is at iteration {learner.iteration} but "
                f"{LOOP_FILE} at {saved['iteration']}: start afresh (without resume)"
            )
        for row in rows:
            yield {**row, "resumed": True}
        if rows and rows[-1]["solved"]:
            return
    else:
        learner.initial_data()
    for it in range(first, iterations + 1):
        learner.fit_model()
        H = learner.horizon = stages[k].horizon
        step = GPParticleStep(
            learner.model, H, cfg.num_particles, cfg.seed + it, falls, learner.augment
        )
        res = cmaes_search(learner, generations, popsize, cfg.seed + it, sigma, model=step)
        ep = learner.rollout(H)
        learner.episodes.append(ep)
        test = cg.evaluate_policy(cg._policy_fn(learner), stages[k], learner.cost)
        row = {
            "seed": cfg.seed,
            "iteration": it,
            "horizon": stages[k].horizon_seconds,
            "predicted": res["best"],
            "incurred": float(ep.costs.mean()),
            "trial_seconds": ep.num_steps * cfg.dt,
            "data_seconds": learner.data_seconds,
            **summarize_test(test),
            "solved": bool(test["solved"]),
        }
        rows.append(row)
        if ep.num_steps >= H and k + 1 < len(stages) and not test["solved"]:
            k += 1
            learner.horizon = stages[k].horizon  # the checkpoint holds the next stage's
        learner.iteration = it  # saved with the learner: checks loop.json on resume
        if out is not None:
            _save_loop(learner, out, it, k, seconds, rows)
        yield row
        if test["solved"]:
            return


#: the loop's own part of a :func:`cmaes_loop` checkpoint (beside the learner's)
LOOP_FILE = "loop.json"


def _save_loop(learner, out: str, iteration: int, stage: int, horizons, rows) -> None:
    """The learner's checkpoint and ``loop.json`` (written atomically, after it)."""
    learner.save(out)
    loop = {"iteration": iteration, "stage": stage, "horizons": horizons, "rows": rows}
    write_json(os.path.join(out, LOOP_FILE), loop, allow_nan=True)  # a resume reads NaN back


def add_cmaes_arguments(parser: argparse.ArgumentParser, generations: int, sigma: float) -> None:
    """``--generations``, ``--popsize`` and ``--sigma`` of :func:`cmaes_search`."""
    parser.add_argument("--generations", type=int, default=generations, help="CMA-ES generations")
    parser.add_argument("--popsize", type=int, default=16, help="CMA-ES population")
    parser.add_argument("--sigma", type=float, default=sigma, help="CMA-ES initial step size")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--horizon",
        default="3",
        help="seconds of the objective; a list "
        "(e.g. 2,3,5,10) optimises at each in turn, from the last optimum",
    )
    ap.add_argument("--seeds", default="0", help="policy initialisations, e.g. 0-4")
    ap.add_argument("--particles", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=1, help="L-BFGS runs per horizon")
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="CompassGaitConfig fields (coordinates is stance_swing)",
    )
    ap.add_argument(
        "--objective-var",
        type=float,
        default=None,
        help="variance of p(x_0) in the objective only (default: initial_var; the same as "
        "--set search_initial_var=V, for the single search and the loop); the trials and "
        "the test keep initial_var",
    )
    ap.add_argument(
        "--init",
        default="random",
        choices=("random", "imitate"),
        help="the policy's start: the experiment's standard-normal draw, or a least-squares "
        "fit to the hand-made reference controller (a walk)",
    )
    ap.add_argument(
        "--search",
        default="lbfgs",
        choices=("lbfgs", "cmaes"),
        help="the loop's L-BFGS on the particle objective, or CMA-ES on it (no gradients)",
    )
    add_cmaes_arguments(ap, generations=300, sigma=1.0)
    ap.add_argument(
        "--loop",
        type=int,
        default=0,
        metavar="K",
        help="instead of the oracle: K iterations of the PILCO loop (the GP) with CMA-ES "
        "(--generations, --popsize, --sigma) on the GP's particles; a --horizon list grows "
        "the horizon to the next entry after every trial that lasts the whole current one",
    )
    ap.add_argument(
        "--absorb-falls",
        action="store_true",
        help="with --loop: fallen particles go to the lying state (the env's termination rule)",
    )
    ap.add_argument(
        "--coordinates",
        default="stance_swing",
        choices=("stance_swing", "left_right"),
        help="with --loop: the learner's state (the oracle needs stance_swing)",
    )
    ap.add_argument(
        "--out",
        default="",
        help="with --loop: checkpoint every iteration into OUT/seed_S (the learner and loop.json)",
    )
    ap.add_argument(
        "--resume", action="store_true", help="with --loop and --out: continue from the checkpoints"
    )
    ap.add_argument(
        "--check-starts",
        type=int,
        default=0,
        metavar="N",
        help="after each search (not --loop): the success test on N further starts (seeds from "
        "50000) too, with the success "
        "rate's 95%% interval: ten starts cannot tell a walk from 40%% of the starts from one "
        "from 90%%",
    )
    ap.add_argument("--json", default="", help="write the results here")
    args = ap.parse_args(argv)
    if args.check_starts < 0:
        raise SystemExit(f"--check-starts must be non-negative, got {args.check_starts}")
    if (args.out or args.resume) and not args.loop:
        raise SystemExit("--out and --resume are for --loop")
    if args.resume and not args.out:
        raise SystemExit("--resume needs --out (the checkpoints' folder)")

    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    try:
        horizons = [float(h) for h in args.horizon.split(",")]
        base = build_config(cg.CompassGaitConfig, parse_sets(args.set))
        if args.objective_var is not None:
            base = dataclasses.replace(base, search_initial_var=args.objective_var)
        base = dataclasses.replace(
            base,
            coordinates=args.coordinates if args.loop else "stance_swing",
            propagator="particles",
            num_particles=args.particles,
            horizon_seconds=horizons[0],
            progress=False,
        )
        base.validate()  # fields that do not fit together, before any seed runs
        seeds = cg.parse_seeds(args.seeds)
    except ValueError as err:
        ap.error(str(err))
    if base.guard_feature and not args.loop:
        raise SystemExit("guard_feature is an input of the GP: use it with --loop")
    rows: list[dict] = []

    def emit(row: dict) -> None:
        rows.append(row)
        print(json.dumps(row), flush=True)

    for seed in seeds:
        cfg = dataclasses.replace(base, seed=seed)
        if args.loop:
            out = os.path.join(args.out, f"seed_{seed}") if args.out else None
            loop = cmaes_loop(
                cfg,
                args.loop,
                args.generations,
                args.popsize,
                args.sigma,
                args.absorb_falls,
                horizons,
                out=out,
                # a seed of the study that had not started yet starts afresh
                resume=out is not None
                and args.resume
                and os.path.exists(os.path.join(out, LOOP_FILE)),
            )
            for row in loop:
                emit(row)
            continue
        learner = cg.make_learner(cfg)
        learner.model = TrueCompassGait(learner.env.unwrapped.params, cfg.dt)
        t0 = time.perf_counter()
        if args.init == "imitate":
            rmse = imitate_reference(learner, cfg)
            test = cg.evaluate_policy(cg._policy_fn(learner), cfg, learner.cost)
            emit({"seed": seed, "imitation_rmse": rmse, **summarize_test(test)})
        for H in horizons:
            test_cfg = dataclasses.replace(cfg, horizon_seconds=H)
            learner.horizon = test_cfg.horizon
            for r in range(args.rounds):
                if args.search == "cmaes":

                    def log(gen, best, median, H=H, seed=seed):
                        print(
                            json.dumps(
                                {
                                    "seed": seed,
                                    "horizon": H,
                                    "generation": gen,
                                    "best": best,
                                    "median": median,
                                }
                            ),
                            flush=True,
                        )

                    res = cmaes_search(
                        learner, args.generations, args.popsize, seed, args.sigma, log
                    )
                    opt = {"objective_after": res["best"]}
                else:
                    opt = learner.optimize_policy()
                test = cg.evaluate_policy(cg._policy_fn(learner), test_cfg, learner.cost)
                row = {
                    "seed": seed,
                    "horizon": H,
                    "round": r + 1,
                    "J": opt["objective_after"],
                    **summarize_test(test),
                    "seconds": time.perf_counter() - t0,
                }
                if args.check_starts:
                    row.update(check_policy(learner, test_cfg, args.check_starts))
                emit(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
