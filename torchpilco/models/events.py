"""A GP dynamics model with a discrete event (a contact) as an input of its own.

A legged system's flow jumps at a contact: at the compass gait's heel strike the legs'
rates jump within the control period. Over ``[z; u]`` alone a smooth kernel cannot
place that jump (a control period holds a strike on one side of a hyper-surface through
all the state's dimensions and none on the other) and spends it as noise: on the compass
gait's data the GP's noise on the rates is 0.16 rad/s per period, and 0.005 with the
strike as an input (docs/compass_gait_history.md, *The heel strike as an input of its
own*). :class:`EventGPDynamicsModel` gives the GPs an indicator ``e`` of whether
the period held an event, from the environment's contact signal, so that they learn the
two regimes apart; to predict, it decides ``e`` from a guard function of the state, the
way a hybrid system's simulator does:

1. ``Delta_0 = E[Delta | z, e = 0, u]``, the GPs' mean without the event;
2. ``x_1 = K x + Delta_0`` (``x``: the first ``E`` entries of ``z``; ``K``: the carry of
   :class:`~torchpilco.GPDynamicsModel`), the state the period would reach without it;
3. ``e = 1`` if the guard goes from positive to non-positive, ``g(x) > 0 >= g(x_1)``;
4. ``Delta`` from the GPs at ``[z; e; u]``.

``e`` is a step function of the state, so the model predicts at points only: propagate
it with :class:`~torchpilco.ParticleSampling` (the particles' gradient flows through
step 4; step 3 is piecewise constant) or the linearisation (which linearises about the
mean's regime); :class:`~torchpilco.MomentMatching` refuses it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["EventGPDynamicsModel", "insert_event"]


def insert_event(inputs: Tensor, events: Tensor, event_dim: int) -> Tensor:
    """``[z; e; u]`` from ``[z; u]`` and ``e``.

    Args:
        inputs: `m x (P + F)` rows ``[z; u]``.
        events: `m` indicators ``e`` (0 or 1).
        event_dim: ``P``, where ``e`` goes.

    Returns:
        `m x (P + 1 + F)`.
    """
    e = events.to(inputs.dtype).reshape(-1, 1)
    return torch.cat([inputs[:, :event_dim], e, inputs[:, event_dim:]], -1)


class EventGPDynamicsModel(GPDynamicsModel):
    """GP dynamics ``Delta = f(z, e, u)`` with an event indicator ``e`` decided by a guard.

    The GPs are those of :class:`~torchpilco.GPDynamicsModel` over the `P + 1 + F`
    inputs ``[z; e; u]`` (:attr:`gp_input_dim`); :meth:`posterior` takes the `P + F`
    inputs ``[z; u]`` (:attr:`input_dim`, what the propagators pass) and decides ``e``
    (the module docstring's steps), or takes ``[z; e; u]`` with ``e`` given.

    Args:
        train_inputs: `n x (P + 1 + F)` rows ``[z; e; u]``, ``e`` 1 where the control
            period held an event (a contact), else 0.
        train_targets: `n x E` targets, as for :class:`~torchpilco.GPDynamicsModel`.
        guard: ``g``, states `m x E` to `m` guard values; an event happens where it goes
            from positive to non-positive (the compass gait: ``2 gamma - q_1 - q_2``,
            zero where both feet touch the slope).
        event_dim: ``P``, the position of ``e`` in the GP's inputs.
        features: per-target input subsets over the `P + 1 + F` inputs (as for
            :class:`~torchpilco.GPDynamicsModel`).
        absolute_targets: as for :class:`~torchpilco.GPDynamicsModel`.
        mean: as for :class:`~torchpilco.GPDynamicsModel` (a linear mean over
            ``[z; e; u]`` gives the event its own offset).

    Raises:
        ValueError: ``event_dim`` is not a column of ``[z; e; u]`` with ``z`` holding the
            state (``E <= P``), or the event column holds values other than 0 and 1.
    """

    points_only = True

    def __init__(
        self,
        train_inputs: Tensor,
        train_targets: Tensor,
        guard: Callable[[Tensor], Tensor],
        event_dim: int,
        features: Sequence[Sequence[int]] | Tensor | None = None,
        absolute_targets: Sequence[int] = (),
        mean: str = "zero",
    ) -> None:
        super().__init__(train_inputs, train_targets, features, absolute_targets, mean)
        E = self.output_dim
        if not isinstance(event_dim, int) or isinstance(event_dim, bool):
            raise TypeError(f"event_dim must be an int, got {type(event_dim).__name__}")
        if not E <= event_dim < self.gp_input_dim - 1:
            raise ValueError(
                f"event_dim must lie in [{E}, {self.gp_input_dim - 1}) (after the `{E}`-dim "
                f"state, before the actions), got {event_dim}"
            )
        if not callable(guard):
            raise TypeError("guard must be a callable on states `m x E`")
        self._check_events(train_inputs[:, event_dim])
        self.guard = guard
        self.event_dim = event_dim
        self.input_dim = self.gp_input_dim - 1

    @staticmethod
    def _check_events(e: Tensor) -> None:
        if not bool(((e == 0) | (e == 1)).all()):
            raise ValueError("the event column of the training inputs must hold 0 or 1 only")

    def set_train_data(self, train_inputs: Tensor, train_targets: Tensor) -> None:
        """Replace the training data ``[z; e; u]`` (hyper-parameters are kept)."""
        if train_inputs.dim() == 2 and train_inputs.shape[-1] == self.gp_input_dim:
            self._check_events(train_inputs[:, self.event_dim])  # before the data change
        super().set_train_data(train_inputs, train_targets)

    @torch.no_grad()
    def events(self, inputs: Tensor) -> Tensor:
        """The event indicators ``e`` at inputs ``[z; u]`` (steps 1-3).

        Args:
            inputs: `m x (P + F)`.

        Returns:
            `m` indicators (0. or 1., the inputs' dtype).
        """
        self._check_points(inputs, self.input_dim)
        zeros = inputs.new_zeros(inputs.shape[0])
        # 1. the mean without the event; 2. where it would take the state
        delta0 = self._gp_mean(insert_event(inputs, zeros, self.event_dim))
        x = inputs[:, : self.output_dim]
        k = self.carry()
        x1 = (x if k is None else k * x) + delta0
        # 3. the guard's sign change
        hit = (self.guard(x) > 0) & (self.guard(x1) <= 0)
        return hit.to(inputs.dtype)

    def posterior(self, inputs: Tensor) -> tuple[Tensor, Tensor]:
        """Latent predictive mean and variance at ``[z; u]`` (``e`` decided) or ``[z; e; u]``.

        Args:
            inputs: `m x (P + F)`, or `m x (P + 1 + F)` with the event given.

        Returns:
            ``(mean, var)``, each `m x E`.
        """
        if inputs.dim() == 2 and inputs.shape[-1] == self.gp_input_dim:
            self._check_points(inputs, self.gp_input_dim)
            return self._gp_posterior(inputs)
        self._check_points(inputs, self.input_dim)
        # 4. the GPs in the regime of step 3 (differentiable in [z; u])
        full = insert_event(inputs, self.events(inputs.detach()), self.event_dim)
        return self._gp_posterior(full)

    def _check_points(self, inputs: Tensor, width: int) -> None:
        if inputs.dim() != 2 or inputs.shape[-1] != width:
            raise ValueError(
                f"inputs must be `m x {self.input_dim}` ([z; u]) or `m x {self.gp_input_dim}` "
                f"([z; e; u]), got {tuple(inputs.shape)}"
            )
        if inputs.dtype != self.dtype:
            raise TypeError(f"inputs dtype {inputs.dtype} does not match the model's {self.dtype}")

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, event_dim={self.event_dim}"
