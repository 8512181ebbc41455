"""State augmentation ``z = [x; phi(x)]`` for propagators and the loop.

A propagator's ``augment`` (protocol :class:`~torchpilco.propagation.Augmentation`)
maps the state Gaussian ``p(x)`` to the joint Gaussian of ``z = [x; phi(x)]`` and
maps points ``x`` to ``z``. :class:`AngleAugmentation` is that map for
``phi(x) = [sin x_I; cos x_I]`` with the exact mean and covariance of math.md
Sec. 4 (the formulas live in :mod:`torchpilco.features.angles`; this module only
packages them for a fixed state dimension and names the parts of ``z``).
:class:`FeatureAugmentation` appends any :class:`~torchpilco.features.FeatureMap`
(for example a :class:`~torchpilco.features.LinearFeatures` that gives the GP a
direction of the state as an input of its own).

For the cart-pole (state ``[x, dx, dtheta, theta]``, angle index 3)::

    z = [x, dx, dtheta, theta, sin theta, cos theta]        # P = 6

and PILCO's GP inputs ``[x, dx, dtheta, sin theta, cos theta, u]`` are
``aug.without_angles() + [P]`` (the raw angle, which grows without bound when
the pole turns over, is left out).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchpilco.distributions import Gaussian, Particles
from torchpilco.features import angles

__all__ = ["AngleAugmentation", "FeatureAugmentation"]


class AngleAugmentation(angles.AngleFeatures):
    """``z = [x; sin x_I; cos x_I]`` for a ``D``-dim state, on Gaussians and on points.

    Implements the :class:`~torchpilco.propagation.Augmentation` protocol:
    ``aug(Gaussian over x)`` is the exact joint Gaussian over ``z`` (`D + 2k`) and
    ``aug.points(x)`` maps `... x D` to `... x (D + 2k)`. A
    :class:`~torchpilco.distributions.Particles` input gives Particles of ``z``.
    It is a :class:`~torchpilco.features.AngleFeatures` with ``replace=False`` (so also
    a :class:`~torchpilco.features.FeatureMap`) that knows its state dimension and
    names the parts of ``z``.

    Args:
        state_dim: ``D``.
        angle_dims: the ``k`` distinct angle dimensions ``I`` (each in ``[0, D)``).

    Example:
        >>> import torch, torchpilco as tp
        >>> from torchpilco.features.augmentation import AngleAugmentation
        >>> aug = AngleAugmentation(4, [3])
        >>> aug.dim, aug.sin_dims, aug.cos_dims
        (6, [4], [5])
    """

    def __init__(self, state_dim: int, angle_dims: Sequence[int] | Tensor) -> None:
        if isinstance(state_dim, bool) or not isinstance(state_dim, int) or state_dim < 1:
            raise ValueError(f"state_dim must be a positive int, got {state_dim!r}")
        super().__init__(angle_dims, replace=False)
        # validates the indices against the state dimension (raises ValueError)
        angles._check_index(self.angle_dims, state_dim, "angle_dims")
        self.state_dim = state_dim

    # -- the parts of z ---------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """``P = D + 2k``, the dimension of ``z``."""
        return self.state_dim + 2 * len(self.angle_dims)

    @property
    def sin_dims(self) -> list[int]:
        """Positions of ``sin x_I`` in ``z`` (in the order of ``angle_dims``)."""
        k = len(self.angle_dims)
        return list(range(self.state_dim, self.state_dim + k))

    @property
    def cos_dims(self) -> list[int]:
        """Positions of ``cos x_I`` in ``z``."""
        k = len(self.angle_dims)
        return list(range(self.state_dim + k, self.state_dim + 2 * k))

    def without_angles(self) -> list[int]:
        """Positions in ``z`` of everything but the raw angles (PILCO's GP/policy inputs)."""
        return [i for i in range(self.dim) if i not in self.angle_dims]

    # -- the Augmentation protocol ----------------------------------------------------------
    def points(self, x: Tensor) -> Tensor:
        """``z`` for states `... x D`, returning `... x (D + 2k)`."""
        self._check_dim(x.shape[-1] if isinstance(x, Tensor) and x.dim() > 0 else None)
        return angles.augment_angles_points(x, self.angle_dims)

    def forward(self, x: Tensor | Gaussian) -> Tensor | Gaussian:
        """The joint Gaussian of ``[x; sin x_I; cos x_I]`` (or ``points`` for a Tensor).

        Args:
            x: state Gaussian (mean `... x D`, cov `... x D x D`), Particles, or points.

        Returns:
            Gaussian (Particles for Particles) over `D + 2k` dims, or `... x (D + 2k)` points.
        """
        if isinstance(x, Gaussian):
            self._check_dim(x.dim)
            return angles.augment_angles(x, self.angle_dims)
        if isinstance(x, Tensor):
            return self.points(x)
        raise TypeError(f"expected a torchpilco.Gaussian or a Tensor, got {type(x).__name__}")

    def _check_dim(self, d: int | None) -> None:
        if d != self.state_dim:
            raise ValueError(f"AngleAugmentation expects {self.state_dim}-dim states, got {d}")

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, angle_dims={self.angle_dims}"


class FeatureAugmentation(nn.Module):
    """``z = [x; f(x)]`` for a ``D``-dim state and any feature map ``f``.

    Implements the :class:`~torchpilco.propagation.Augmentation` protocol with the
    joint Gaussian of ``[x; f(x)]`` from the feature map's moments
    ``(E[f], cov[f], J)``: ``cov[x, f] = Sigma J`` (math.md Sec. 4), exact whenever
    ``f``'s moments are (an affine :class:`~torchpilco.features.LinearFeatures`, the
    angle features, chains of them).

    Args:
        state_dim: ``D``.
        feature_map: ``f: R^D -> R^K``.

    Example:
        >>> import torch
        >>> from torchpilco.features import LinearFeatures
        >>> from torchpilco.features.augmentation import FeatureAugmentation
        >>> aug = FeatureAugmentation(2, LinearFeatures(torch.tensor([[1.0, 1.0]])))
        >>> aug.points(torch.tensor([[0.5, 0.25]]))
        tensor([[0.5000, 0.2500, 0.7500]])
    """

    def __init__(self, state_dim: int, feature_map: angles.FeatureMap) -> None:
        super().__init__()
        if isinstance(state_dim, bool) or not isinstance(state_dim, int) or state_dim < 1:
            raise ValueError(f"state_dim must be a positive int, got {state_dim!r}")
        if not isinstance(feature_map, angles.FeatureMap):
            raise TypeError(
                f"feature_map must be a torchpilco FeatureMap, got {type(feature_map).__name__}"
            )
        self.state_dim = state_dim
        self.feature_map = feature_map
        self.num_features = feature_map.out_dim(state_dim)  # raises for a wrong D

    @property
    def dim(self) -> int:
        """``P = D + K``, the dimension of ``z``."""
        return self.state_dim + self.num_features

    @property
    def feature_dims(self) -> list[int]:
        """Positions of ``f(x)`` in ``z``."""
        return list(range(self.state_dim, self.dim))

    def points(self, x: Tensor) -> Tensor:
        """``z`` for states `... x D`, returning `... x (D + K)`."""
        self._check_dim(x.shape[-1] if isinstance(x, Tensor) and x.dim() > 0 else None)
        return torch.cat([x, self.feature_map.points(x)], -1)

    def forward(self, x: Tensor | Gaussian) -> Tensor | Gaussian:
        """The joint Gaussian of ``[x; f(x)]`` (Particles for Particles, points for a Tensor).

        Args:
            x: state Gaussian (mean `... x D`, cov `... x D x D`), Particles, or points.

        Returns:
            Gaussian over `D + K` dims, Particles of ``z``, or `... x (D + K)` points.
        """
        if isinstance(x, Particles):
            return Particles(self.points(x.samples), x.tape)
        if isinstance(x, Gaussian):
            self._check_dim(x.dim)
            mean_f, cov_f, J = self.feature_map.moments(x.mean, x.cov)
            S_xf = x.cov @ J  # ... x D x K
            cov = torch.cat([torch.cat([x.cov, S_xf], -1), torch.cat([S_xf.mT, cov_f], -1)], -2)
            return Gaussian(torch.cat([x.mean, mean_f], -1), 0.5 * (cov + cov.mT), validate=False)
        if isinstance(x, Tensor):
            return self.points(x)
        raise TypeError(f"expected a torchpilco.Gaussian or a Tensor, got {type(x).__name__}")

    def _check_dim(self, d: int | None) -> None:
        if d != self.state_dim:
            raise ValueError(f"FeatureAugmentation expects {self.state_dim}-dim states, got {d}")

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}"
