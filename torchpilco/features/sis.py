"""Sure Independence Screening (SIS) of GP inputs (paper Sec. III-B, math.md Sec. 9).

SIS ranks inputs by the absolute Pearson correlation between each input column
and each target column of the training data,

    rho_je = cov[x~_j, y_e] / (std[x~_j] std[y_e])       (`D~ x E`, one matrix product),

and keeps, for every target ``e``, the ``d`` state inputs with the largest
``|rho_je|``; the controls are always kept (the policy acts through them). The
result plugs into :class:`~torchpilco.GPDynamicsModel` as its ``features=``
argument: target ``e``'s GP then sees only its selected inputs, and the moment
matching still runs over the full input (zero inverse length-scales elsewhere).

Constant columns have no correlation: their ``rho`` is set to 0 (never NaN) and
the result's ``notes`` say which columns they were. Ties are broken towards the
lower input index (a stable sort), so the selection is deterministic.

Example:
    >>> import torch
    >>> from torchpilco.features.sis import sure_independence_screening
    >>> X = torch.randn(100, 6, dtype=torch.float64)     # 4 states + 2 controls
    >>> Y = X[:, :1] * 2.0 + 0.1 * torch.randn(100, 1, dtype=torch.float64)
    >>> res = sure_independence_screening(X, Y, d=1, num_controls=2)
    >>> res.indices.tolist()
    [[0, 4, 5]]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

__all__ = ["SISResult", "input_target_correlation", "sis_features", "sure_independence_screening"]


@dataclass(frozen=True)
class SISResult:
    """The selection of :func:`sure_independence_screening`.

    Attributes:
        indices: `E x (d + F)` long tensor: for each target ``e``, its ``d`` selected
            state inputs in order of decreasing ``|rho|``, then the ``F`` control
            inputs (ascending). Indices refer to the columns of the inputs.
        correlation: `D~ x E` Pearson correlation of every input column (controls
            included) with every target column; 0 where a column is constant.
        scores: `E x d` absolute correlations ``|rho|`` of the selected state inputs
            (the same order as ``indices[:, :d]``).
        ranking: `E x D` all state inputs of each target ordered by decreasing
            ``|rho|`` (``ranking[:, :d]`` equals ``indices[:, :d]``).
        state_dims: `D` the screened input columns.
        control_dims: `F` the always-kept input columns.
        d: the number of state inputs kept per target.
        constant_inputs: input columns that are constant (correlation 0).
        constant_targets: target columns that are constant (correlation 0).
        notes: human-readable remarks (constant columns, ties at the cut).
    """

    indices: Tensor
    correlation: Tensor
    scores: Tensor
    ranking: Tensor
    state_dims: Tensor
    control_dims: Tensor
    d: int
    constant_inputs: tuple[int, ...] = ()
    constant_targets: tuple[int, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def input_dim(self) -> int:
        """``D~``, the number of input columns."""
        return self.correlation.shape[0]

    @property
    def output_dim(self) -> int:
        """``E``, the number of targets."""
        return self.correlation.shape[1]

    def features(self) -> list[list[int]]:
        """The selection as ``GPDynamicsModel(..., features=...)`` takes it.

        Returns:
            ``E`` lists of input indices (ascending), each with ``d + F`` entries.
        """
        return [sorted(row) for row in self.indices.tolist()]

    def mask(self) -> Tensor:
        """`E x D~` boolean mask: ``mask[e, j]`` is True when target ``e`` sees input ``j``."""
        m = torch.zeros(self.output_dim, self.input_dim, dtype=torch.bool)
        if self.indices.numel():
            m.scatter_(1, self.indices.cpu(), True)
        return m

    def union(self) -> list[int]:
        """The input columns that at least one target sees (ascending)."""
        return sorted(set(self.indices.flatten().tolist()))

    def selected_state_union(self) -> list[int]:
        """The *state* input columns that at least one target sees (ascending)."""
        return sorted(set(self.indices[:, : self.d].flatten().tolist()))


def sis_features(result: SISResult) -> list[list[int]]:
    """The ``features=`` argument of :class:`~torchpilco.GPDynamicsModel` for an SIS result.

    Args:
        result: an :class:`SISResult`.

    Returns:
        ``E`` ascending lists of ``d + F`` input indices.
    """
    if not isinstance(result, SISResult):
        raise TypeError(f"expected an SISResult, got {type(result).__name__}")
    return result.features()


def _as_matrix(x: object, name: str) -> Tensor:
    """``x`` (tensor or array) as a floating 2-D tensor; clear errors otherwise."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")
    if x.dim() != 2:
        raise ValueError(f"{name} must be a 2-D `n x dims` matrix, got shape {tuple(x.shape)}")
    if not x.dtype.is_floating_point:
        raise TypeError(f"{name} must be floating point, got {x.dtype}")
    finite = torch.isfinite(x)
    if not finite.all():
        rows, cols = (~finite).nonzero(as_tuple=True)
        where = ", ".join(
            f"({r}, {c})" for r, c in zip(rows[:5].tolist(), cols[:5].tolist(), strict=True)
        )
        raise ValueError(f"{name} contains NaN or inf at (row, column) {where}")
    return x


def input_target_correlation(inputs: Tensor, targets: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Pearson correlation of every input column with every target column.

    Args:
        inputs: `n x D~`.
        targets: `n x E` (same ``n``).

    Returns:
        ``(rho, constant_in, constant_out)``: ``rho`` `D~ x E` (float64 at least; 0
        for constant columns), and boolean masks `D~` and `E` of the constant columns.
    """
    X = _as_matrix(inputs, "inputs")
    Y = _as_matrix(targets, "targets")
    if X.shape[0] != Y.shape[0]:
        raise ValueError(f"inputs has {X.shape[0]} rows but targets has {Y.shape[0]}")
    if X.shape[0] < 2:
        raise ValueError(f"need at least two samples for a correlation, got {X.shape[0]}")
    dtype = torch.promote_types(torch.promote_types(X.dtype, Y.dtype), torch.float64)
    if Y.device != X.device:
        raise ValueError(f"inputs ({X.device}) and targets ({Y.device}) are on different devices")
    X, Y = X.to(dtype), Y.to(dtype)
    # 1. centre and scale each column; a column is constant if its spread is at the
    #    level of rounding error of its magnitude
    eps = torch.finfo(dtype).eps

    def standardise(A: Tensor) -> tuple[Tensor, Tensor]:
        Ac = A - A.mean(0)
        norm = Ac.norm(dim=0)
        scale = A.abs().amax(0) * A.shape[0] ** 0.5
        const = norm <= 64 * eps * scale
        safe = torch.where(const, torch.ones_like(norm), norm)
        return Ac / safe * (~const), const

    Xs, cx = standardise(X)
    Ys, cy = standardise(Y)
    # 2. rho = Xs^T Ys: one `D~ x n` by `n x E` product, clamped against rounding
    rho = (Xs.mT @ Ys).clamp_(-1.0, 1.0)
    return rho, cx, cy


def sure_independence_screening(
    inputs: Tensor,
    targets: Tensor,
    d: int,
    control_dims: Sequence[int] | Tensor | None = None,
    num_controls: int | None = None,
) -> SISResult:
    """For every target, the ``d`` state inputs most correlated with it, controls kept.

    Args:
        inputs: `n x D~` GP training inputs (tensor or numpy array), e.g. ``[x; u]``.
        targets: `n x E` GP training targets (e.g. state differences).
        d: state inputs kept per target, ``0 <= d <= D`` (``D`` screened columns;
            ``d = 0`` keeps the controls only and needs at least one control).
        control_dims: input columns that are controls, always kept and never
            screened. Give this or ``num_controls``, not both.
        num_controls: the last ``num_controls`` input columns are the controls
            (PILCO's ``[x; u]`` layout).

    Returns:
        :class:`SISResult` with ``indices`` `E x (d + F)`, ``correlation`` `D~ x E`,
        ``scores`` `E x d` and the full ``ranking`` `E x D`.

    Raises:
        TypeError: non-tensor or non-floating inputs, or a non-integer ``d``.
        ValueError: wrong shapes, NaN/inf, different row counts, fewer than two
            rows, bad control indices, or ``d`` out of range.
    """
    # 1. the data and their correlation (all checks happen here)
    rho, const_in, const_out = input_target_correlation(inputs, targets)
    D_in, E = rho.shape
    if E == 0 or D_in == 0:
        raise ValueError(f"need at least one input and one target column, got {D_in} and {E}")
    # 2. which columns are controls
    if control_dims is not None and num_controls is not None:
        raise ValueError("give control_dims or num_controls, not both")
    if num_controls is not None:
        if isinstance(num_controls, bool) or not isinstance(num_controls, (int, np.integer)):
            raise TypeError(f"num_controls must be an int, got {type(num_controls).__name__}")
        if not 0 <= num_controls <= D_in:
            raise ValueError(f"num_controls must lie in [0, {D_in}], got {num_controls}")
        controls = list(range(D_in - int(num_controls), D_in))
    elif control_dims is not None:
        raw = torch.as_tensor(control_dims).flatten()
        if raw.numel() and (raw.dtype.is_floating_point or raw.dtype == torch.bool):
            raise TypeError(f"control_dims must be integer indices, got dtype {raw.dtype}")
        controls = sorted(raw.tolist())
        if len(set(controls)) != len(controls):
            raise ValueError(f"control_dims has repeated indices: {controls}")
        if controls and (controls[0] < 0 or controls[-1] >= D_in):
            raise ValueError(f"control_dims must lie in [0, {D_in}), got {controls}")
    else:
        controls = []
    control_set = set(controls)
    states = [j for j in range(D_in) if j not in control_set]
    D = len(states)
    # 3. the budget d
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)):
        raise TypeError(f"d must be an int, got {type(d).__name__}")
    d = int(d)
    if not 0 <= d <= D:
        raise ValueError(f"d must lie in [0, {D}] (the number of screened state inputs), got {d}")
    if d == 0 and not controls:
        raise ValueError("d = 0 keeps no input at all: give controls or d >= 1")
    # 4. per target, state inputs by decreasing |rho| (stable: ties go to the lower index)
    device = rho.device
    state_idx = torch.as_tensor(states, dtype=torch.long, device=device)
    ctrl_idx = torch.as_tensor(controls, dtype=torch.long, device=device)
    abs_rho = rho[state_idx].abs().mT.contiguous()  # E x D (contiguous: sorting rows is 5x faster)
    order = torch.sort(abs_rho, dim=-1, descending=True, stable=True).indices
    ranking = state_idx[order]  # E x D, input column indices
    scores = abs_rho.gather(-1, order[:, :d])
    indices = torch.cat([ranking[:, :d], ctrl_idx.expand(E, -1)], dim=-1)
    # 5. notes on what the correlation could not see
    notes = []
    ci = tuple(const_in.nonzero().flatten().tolist())
    co = tuple(const_out.nonzero().flatten().tolist())
    if ci:
        notes.append(
            f"inputs {list(ci)} are constant in the data: correlation set to 0 (they carry "
            "no information and are ranked last)"
        )
    if co:
        notes.append(
            f"targets {list(co)} are constant in the data: correlation set to 0, so their "
            "selection is by index order only"
        )
    if 0 < d < D:
        tie = abs_rho.gather(-1, order[:, d - 1 : d]) == abs_rho.gather(-1, order[:, d : d + 1])
        tie &= ~const_out.unsqueeze(-1)
        if tie.any():
            notes.append(
                f"targets {tie.flatten().nonzero().flatten().tolist()} have tied |correlation| "
                f"at the cut d = {d}: the lower input index was kept"
            )
    return SISResult(
        indices=indices,
        correlation=rho,
        scores=scores,
        ranking=ranking,
        state_dims=state_idx,
        control_dims=ctrl_idx,
        d=d,
        constant_inputs=ci,
        constant_targets=co,
        notes=tuple(notes),
    )
