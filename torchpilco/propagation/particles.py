"""Propagation by particles: samples through the GP (math.md Sec. 7), with a choice of
gradient estimators.

Three estimators of the rollout objective's gradient (Parmas et al., "PIPPS: Flexible
Model-Based Policy Search Robust to the Curse of Chaos", ICML 2018):

* ``"reparameterization"`` (RP, the default): the pathwise derivative through
  ``x_{t+1} = mu(x_t) + sigma(x_t) eps``. Exact for the sampled objective, but over
  long horizons of a chaotic system its variance explodes (the objective's gradient
  grows like the trajectory's sensitivity to its start).
* ``"likelihood_ratio"`` (LR): at every step, the score ``d log p(x_{t+1} | mu,
  sigma)`` times the particle's cost-to-go (less a leave-one-out baseline); it does
  not differentiate through the dynamics, so chaos does not reach it.
* ``"total_propagation"`` (TP): going back step by step, the RP and LR estimates of
  each step's ``d J / d (mu, sigma)`` are averaged with inverse-variance weights
  estimated over the particles (per coordinate), and the mix is propagated on.

LR and TP need each particle's cost-to-go: a rollout under them returns
:class:`~torchpilco.Particles` with a tape, and the costs' ``expected`` notes their
per-particle values on it (:meth:`~torchpilco.Particles.record`); the objective must
be built from those values (it is for every cost of :mod:`torchpilco.costs`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable
from torch.utils.checkpoint import checkpoint

from torchpilco.distributions import Gaussian, Particles, Prediction
from torchpilco.propagation.base import Augmentation, PolicyLike, Propagator

if TYPE_CHECKING:
    from torch import nn

    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["GRADIENT_ESTIMATORS", "ParticleSampling", "ReturnTape"]

GRADIENT_ESTIMATORS = ("reparameterization", "likelihood_ratio", "total_propagation")


class ReturnTape:
    """Each particle's share of a rollout's objective, by step, noted in the backward pass.

    A rollout under a likelihood-ratio or total-propagation gradient gives each of its
    :class:`~torchpilco.Particles` a view of one tape (:meth:`at`); a cost's
    per-particle values pass through :meth:`record`, whose backward notes
    ``dJ/dc_i * c_i`` (`N`). Autograd runs a step's sampling node only after every
    node that uses its particles, so by then the tape holds all the later steps'
    shares: the particles' costs-to-go (:meth:`to_go`).
    """

    def __init__(self) -> None:
        self.shares: dict[int, tuple[int, Tensor]] = {}
        self._keys = 0

    def at(self, step: int) -> _TapeStep:
        return _TapeStep(self, step)

    def record(self, values: Tensor, step: int) -> Tensor:
        self._keys += 1
        return _Record.apply(values, self, step, self._keys)

    def to_go(self, step: int) -> Tensor | None:
        """`N` ``sum_{s >= step}`` of the shares noted so far, or None if there are none."""
        parts = [v for s, v in self.shares.values() if s >= step]
        if not parts:
            return None
        return torch.stack(parts).sum(0)


class _TapeStep:
    """The view of a :class:`ReturnTape` that one step's Particles carry."""

    def __init__(self, tape: ReturnTape, step: int) -> None:
        self.tape, self.step = tape, step

    def record(self, values: Tensor) -> Tensor:
        return self.tape.record(values, self.step)


class _Record(torch.autograd.Function):
    """Identity on per-particle values `N x ...`; its backward notes ``g * values`` (`N`)."""

    @staticmethod
    def forward(ctx, values, tape, step, key):  # type: ignore[override]
        ctx.save_for_backward(values)
        ctx.tape, ctx.step, ctx.key = tape, step, key
        return values.view_as(values)

    @staticmethod
    @once_differentiable
    def backward(ctx, g):  # type: ignore[override]
        (values,) = ctx.saved_tensors
        share = (g * values).reshape(values.shape[0], -1).sum(-1)
        ctx.tape.shares[ctx.key] = (ctx.step, share)  # keyed: a second backward overwrites
        return g, None, None, None


def _mix(rp: Tensor, lr: Tensor) -> Tensor:
    """Per coordinate, ``(1 - k) rp + k lr`` with ``k = var[rp] / (var[rp] + var[lr])``
    over the particles (dimension 0): an inverse-variance weighted average."""
    inf = torch.full_like(rp[0], float("inf"))
    v_rp, v_lr = rp.var(0), lr.var(0)  # a non-finite particle: an infinite variance
    v_rp = torch.where(torch.isnan(v_rp), inf, v_rp)
    v_lr = torch.where(torch.isnan(v_lr), inf, v_lr)
    ratio = v_lr / v_rp  # inf when RP is exact (zero variance), 0 when it explodes
    k = 1.0 / (1.0 + ratio)
    k = torch.where(torch.isnan(k), torch.zeros_like(k), k)
    mixed = rp + k * (lr - rp)
    return torch.where(k == 0, rp, torch.where(k == 1, lr, mixed))


class _Sample(torch.autograd.Function):
    """``x = mu + sigma * eps`` (`N x E`) whose backward pass returns the LR or the
    total-propagation mix of RP and LR gradients with respect to ``mu`` and ``sigma``."""

    @staticmethod
    def forward(ctx, mu, sigma, eps, tape, step, estimator):  # type: ignore[override]
        ctx.save_for_backward(sigma, eps)
        ctx.tape, ctx.step, ctx.estimator = tape, step, estimator
        return mu + sigma * eps

    @staticmethod
    @once_differentiable
    def backward(ctx, gx):  # type: ignore[override]
        sigma, eps = ctx.saved_tensors
        # 1. the pathwise (RP) gradients, from what came back through the later steps
        rp_mu, rp_sigma = gx, gx * eps
        # 2. the LR gradients: (cost-to-go - leave-one-out baseline) times the score
        G = ctx.tape.to_go(ctx.step)
        if G is None:  # no cost depends on this step
            return rp_mu, rp_sigma, None, None, None, None
        N = G.shape[0]
        A = (G - (G.sum() - G) / (N - 1)).unsqueeze(-1)  # N x 1
        lr_mu = A * eps / sigma
        lr_sigma = A * (eps * eps - 1.0) / sigma
        if ctx.estimator == "likelihood_ratio":
            return lr_mu, lr_sigma, None, None, None, None
        # 3. total propagation: inverse-variance weights over the particles
        return _mix(rp_mu, lr_mu), _mix(rp_sigma, lr_sigma), None, None, None, None


class ParticleSampling(Propagator):
    """Monte Carlo propagation with reproducible samples and a choice of gradients.

    Each particle ``x~_k`` gets a sample ``Delta_k = m_f(x~_k) + sqrt(var_f(x~_k)) eps_k``
    of the GP's latent predictive distribution (independently per particle). With
    the generator re-seeded at each :meth:`predict` and :meth:`rollout`, the same
    random numbers are used for every evaluation (common random numbers), so the
    estimate is a smooth, differentiable function of the policy parameters.

    A rollout's backward pass needs every step's GP intermediates (the `E x N x n`
    kernel values and their product with ``iK``, about ``3 E N n`` doubles per
    step): gigabytes for long horizons. A rollout whose intermediates would take
    more than ``cache_bytes`` keeps only each step's particles and recomputes the
    step in the backward pass instead (``torch.utils.checkpoint``): its memory then
    grows like ``T x N x D``, for one more forward pass; as the forward pass is most
    of a particle rollout's time, a gradient then takes about twice as long.
    Values and gradients are the same either way.

    The gradient is the pathwise (reparameterised) one by default; ``gradient=
    "likelihood_ratio"`` or ``"total_propagation"`` choose the estimators of the
    module's docstring, which stay useful over horizons where the pathwise gradient
    explodes. They estimate the gradient of the *expected* objective, not of the one
    sampled with these random numbers: use them with a stochastic optimiser (Adam)
    and, usually, ``common_random_numbers=False``.

    Args:
        num_particles: ``N``.
        seed: seed of the random numbers.
        observation_noise: add ``sigma_a^2`` noise to each particle's step.
        gradient: ``"reparameterization"``, ``"likelihood_ratio"`` or
            ``"total_propagation"``.
        common_random_numbers: re-seed the generator at every :meth:`predict`,
            :meth:`step` and :meth:`rollout` (the same random numbers for every
            evaluation, a deterministic objective); False draws fresh numbers each
            time from one generator seeded once.
        cache_bytes: the most memory a rollout's kept intermediates may take
            (estimated as ``8 x 3 E N n`` bytes per step); beyond it every step is
            recomputed. 0 always recomputes. The default, 1 GiB, keeps them for
            `N = 100` particles over 100 steps with up to 1000 data points
            (`E = 4`).
    """

    def __init__(
        self,
        num_particles: int = 500,
        seed: int = 0,
        observation_noise: bool = False,
        cache_bytes: int = 2**30,
        gradient: str = "reparameterization",
        common_random_numbers: bool = True,
    ):
        super().__init__(observation_noise)
        if num_particles < 2:
            raise ValueError(f"num_particles must be at least 2, got {num_particles}")
        if gradient not in GRADIENT_ESTIMATORS:
            raise ValueError(f"gradient must be one of {GRADIENT_ESTIMATORS}, got {gradient!r}")
        self.gradient = gradient
        self.common_random_numbers = bool(common_random_numbers)
        self._persistent: torch.Generator | None = None
        self.num_particles = num_particles
        self.seed = seed
        if cache_bytes < 0:
            raise ValueError(f"cache_bytes must be non-negative, got {cache_bytes}")
        self.cache_bytes = int(cache_bytes)

    def _recompute(self, model: GPDynamicsModel, steps: int) -> bool:
        """Whether a rollout of ``steps`` steps recomputes them in the backward pass."""
        if not torch.is_grad_enabled():
            return False
        per_step = 8 * 3 * model.output_dim * self.num_particles * model.num_data
        return steps * per_step > self.cache_bytes

    def _tracks_returns(self) -> bool:
        """Whether steps carry a :class:`ReturnTape` (LR or TP gradients, under autograd)."""
        return self.gradient != "reparameterization" and torch.is_grad_enabled()

    def _generator(self, device: torch.device) -> torch.Generator:
        if not self.common_random_numbers:
            if self._persistent is None or self._persistent.device != torch.device(device):
                self._persistent = torch.Generator(device=device)
                self._persistent.manual_seed(self.seed)
            return self._persistent
        g = torch.Generator(device=device)
        g.manual_seed(self.seed)
        return g

    @staticmethod
    def _eps(model: GPDynamicsModel, xs: Tensor, g: torch.Generator) -> Tensor:
        """`N x E` standard normal draws for one step (drawn before the step, so that a
        recomputed step sees the same numbers)."""
        shape = (xs.shape[0], model.output_dim)
        return torch.randn(shape, dtype=xs.dtype, device=xs.device, generator=g)

    @staticmethod
    def _delta_moments(model: GPDynamicsModel, xs: Tensor, noise: bool) -> tuple[Tensor, Tensor]:
        """`N x E` mean and standard deviation of ``Delta`` at `N x D~` inputs."""
        mean, var = model.posterior(xs)
        if noise:
            var = var + model.noise_var
        return mean, var.clamp_min(1e-300).sqrt()

    @staticmethod
    def _sample_delta(model: GPDynamicsModel, xs: Tensor, eps: Tensor, noise: bool) -> Tensor:
        """`N x E` samples of ``Delta`` at `N x D~` inputs, from `N x E` draws ``eps``."""
        mean, std = ParticleSampling._delta_moments(model, xs, noise)
        return mean + std * eps

    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        self._check_input(model, x)
        if x.mean.dim() != 1:
            raise ValueError(
                f"ParticleSampling.predict takes one Gaussian, got batch {tuple(x.batch_shape)}"
            )
        g = self._generator(x.device)
        xs = x.samples if isinstance(x, Particles) else x.sample(self.num_particles, generator=g)
        d = self._sample_delta(model, xs, self._eps(model, xs, g), noise=False)
        return _moments(xs, d)

    def step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> Particles:
        g = self._generator(x.device)
        return self._step(model, policy, x, g, augment, policy_dims, self._recompute(model, 1))

    def _step(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x: Gaussian,
        g: torch.Generator,
        augment: Augmentation | None,
        policy_dims: Sequence[int] | None,
        recompute: bool,
    ) -> Particles:
        # 1. particles of the state, and the step's random numbers
        xs = x.samples if isinstance(x, Particles) else x.sample(self.num_particles, generator=g)
        eps = self._eps(model, xs, g)
        # the tape that LR and TP gradients read the particles' costs-to-go from
        tape: _TapeStep | None = None
        if self._tracks_returns():
            if xs.dim() != 2:
                raise ValueError(
                    f"gradient={self.gradient!r} takes one state distribution (particles "
                    f"`N x D`), got particles of shape {tuple(xs.shape)}"
                )
            prev = x.tape if isinstance(x, Particles) else None
            tape = prev.tape.at(prev.step + 1) if prev is not None else ReturnTape().at(1)

        def advance(xs: Tensor, eps: Tensor) -> Tensor:
            # 2. z = [x; phi(x)] and the policy on each particle
            zs = augment.points(xs) if augment is not None else xs
            u = policy(zs if policy_dims is None else zs[..., list(policy_dims)])
            # 3. a sample of the GP's predictive distribution for each
            zu = torch.cat([zs, u], -1)
            k = model.carry()  # x' = K x + Delta (K = I without absolute targets)
            kx = xs if k is None else k * xs
            if tape is None:
                return kx + self._sample_delta(model, zu, eps, noise=self.observation_noise)
            mean, std = self._delta_moments(model, zu, noise=self.observation_noise)
            return _Sample.apply(kx + mean, std, eps, tape.tape, tape.step, self.gradient)

        if recompute:
            return Particles(checkpoint(advance, xs, eps, use_reentrant=False), tape)
        return Particles(advance(xs, eps), tape)

    def rollout(
        self,
        model: GPDynamicsModel,
        policy: PolicyLike,
        x0: Gaussian,
        horizon: int,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> list[Gaussian]:
        """Particle trajectories, returned as :class:`Particles` (samples and moments)."""
        if horizon < 0:
            raise ValueError(f"horizon must be non-negative, got {horizon}")
        g = self._generator(x0.device)
        start = (
            x0
            if isinstance(x0, Particles)
            else Particles(x0.sample(self.num_particles, generator=g))
        )
        if self._tracks_returns() and start.tape is None:
            start = Particles(start.samples, ReturnTape().at(0))
        states: list[Gaussian] = [start]
        recompute = self._recompute(model, horizon)
        for _ in range(horizon):
            states.append(self._step(model, policy, states[-1], g, augment, policy_dims, recompute))
        return states

    @torch.no_grad()
    def population_rollout(
        self,
        model: GPDynamicsModel,
        policy: nn.Module,
        params: dict[str, Tensor],
        x0: Gaussian,
        horizon: int,
        augment: Augmentation | None = None,
        policy_dims: Sequence[int] | None = None,
    ) -> list[Tensor]:
        """Particle trajectories of a population of policies, under common random numbers.

        For a gradient-free search (CMA-ES): member ``s`` is ``policy`` with the
        parameters ``params[name][s]`` (the others as they are), evaluated for all
        members at once (``torch.func.vmap``). Every member sees the same start
        particles and the same draws of the model's noise, those that :meth:`rollout`
        would draw now, so member ``s``'s trajectories are :meth:`rollout`'s for its
        parameters (to round-off) and the members differ by their parameters alone.

        Args:
            model: the dynamics model.
            policy: the policy module (its forward pass on states `... x D_pi`).
            params: `S x ...` values for some of ``policy``'s parameters, by name.
            x0: the start: :class:`Particles` (used as they are, `N x D`) or a
                Gaussian with mean `D` (``num_particles`` draws).
            horizon: ``T``.
            augment: as for :meth:`rollout`.
            policy_dims: as for :meth:`rollout`.

        Returns:
            ``T + 1`` tensors `S x N x D` (no gradient).

        Raises:
            ValueError: ``params`` is empty, names no parameter of ``policy``, or its
                leading sizes differ; ``x0`` is a mixture; ``horizon`` is negative.
        """
        from torch.func import functional_call, vmap

        if horizon < 0:
            raise ValueError(f"horizon must be non-negative, got {horizon}")
        if not params:
            raise ValueError("params is empty: give S values for at least one parameter")
        known = dict(policy.named_parameters())
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise ValueError(f"params names {unknown}, which are not parameters of the policy")
        sizes = {v.shape[0] for v in params.values()}
        if len(sizes) != 1:
            raise ValueError(f"params have different leading sizes (members) {sorted(sizes)}")
        for name, v in params.items():
            if tuple(v.shape[1:]) != tuple(known[name].shape):
                raise ValueError(
                    f"params[{name!r}] is {tuple(v.shape)}, not S x {tuple(known[name].shape)}"
                )
        (S,) = sizes
        if not isinstance(x0, Particles) and x0.mean.dim() != 1:
            raise ValueError(
                f"population_rollout takes one Gaussian or Particles, got batch "
                f"{tuple(x0.batch_shape)}"
            )
        g = self._generator(x0.device)
        # 1. the start particles and the members' actions (as rollout draws them)
        xs0 = (
            x0.samples if isinstance(x0, Particles) else x0.sample(self.num_particles, generator=g)
        )
        act = vmap(lambda theta, z: functional_call(policy, theta, (z,)))
        xs = xs0.expand(S, *xs0.shape)
        states = [xs]
        k = model.carry()
        for _ in range(horizon):
            # 2. the step's draws, shared by the members
            eps = self._eps(model, xs0, g)
            zs = augment.points(xs) if augment is not None else xs
            u = act(params, zs if policy_dims is None else zs[..., list(policy_dims)])
            zu = torch.cat([zs, u], -1)
            # 3. each member's particles through the model at once
            mean, std = self._delta_moments(
                model, zu.reshape(-1, zu.shape[-1]), noise=self.observation_noise
            )
            E = mean.shape[-1]
            delta = mean.reshape(S, -1, E) + std.reshape(S, -1, E) * eps
            xs = (xs if k is None else k * xs) + delta
            states.append(xs)
        return states

    def __repr__(self) -> str:
        extra = "" if self.gradient == "reparameterization" else f", gradient={self.gradient!r}"
        if not self.common_random_numbers:
            extra += ", common_random_numbers=False"
        return f"ParticleSampling(num_particles={self.num_particles}, seed={self.seed}{extra})"


def _moments(xs: Tensor, ys: Tensor) -> Prediction:
    """Sample mean, covariance and cross-covariance of paired samples `N x d`, `N x E`."""
    N = xs.shape[0]
    xc = xs - xs.mean(0)
    ym = ys.mean(0)
    yc = ys - ym
    return Prediction(ym, yc.mT @ yc / (N - 1), xc.mT @ yc / (N - 1))
