"""Exact moment matching through a GP or RBF network with SE kernels (math.md Sec. 2).

Two implementations of the same math:

* :func:`se_moments` is plain autograd, differentiable with respect to every
  argument (the RBF policy uses it: its centres, widths and weights are trained).
* :class:`MomentMatching` uses :class:`PairMoments`, a custom
  ``torch.autograd.Function`` for the expensive part, ``beta_a^T Q_ab beta_b`` and
  ``tr(iK_a Q_aa)`` over all target pairs. It saves only ``m`` and ``S`` for the
  backward pass and recomputes ``Q`` chunk by chunk there, with hand-derived
  gradients, so that the `E x E x n x n` intermediates of a step never outlive it:
  the memory of a ``T``-step rollout grows like ``T x E x n x D~`` instead of
  ``T x E^2 x n^2``.

Inverse squared length-scales ``Lambda_a^-1`` may be zero: a target that does not
see an input (Sure Independence Screening) has a zero there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.propagation.base import Propagator

if TYPE_CHECKING:
    from torchpilco.models.gp_dynamics import GPDynamicsModel

__all__ = ["MomentMatching", "PairMoments", "se_moments", "mean_moments"]

# bytes of one chunk's `K x n x n` block in the pair computations
_CHUNK_BYTES = 32 * 2**20


def mean_moments(
    m: Tensor, S: Tensor, X: Tensor, beta: Tensor, iL: Tensor, alpha2: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Predictive mean and input-output covariance (math.md Sec. 2, first half).

    Args:
        m: `D` input mean.
        S: `D x D` input covariance.
        X: `n x D` training inputs (or RBF centres).
        beta: `E x n` weights.
        iL: `E x D` inverse squared length-scales (diagonal of ``Lambda_a^-1``).
        alpha2: `E` signal variances.

    Returns:
        ``(mu, cross_cov, q)``: mean `E`, ``cov[x, y]`` `D x E`, and ``q`` `E x n`.
    """
    D = m.shape[-1]
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    nu = X - m  # n x D
    sl = iL.sqrt()  # E x D
    # 1. B_a = sl S sl + I (symmetric PD): (S + Lambda)^-1 = sl B^-1 sl, |S Lambda^-1 + I| = |B|
    B = sl.unsqueeze(-1) * S * sl.unsqueeze(-2) + eye
    LB = torch.linalg.cholesky(B)
    Bi = torch.cholesky_inverse(LB)  # E x D x D: small, cheaper than solves against n columns
    V = nu.unsqueeze(0) * sl.unsqueeze(1)  # E x n x D
    W = Bi @ V.mT  # E x D x n, B^-1 v_i
    quad = (V * W.mT).sum(-1)  # E x n
    logdet = 2 * LB.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    # 2. q_ai and mu_a = beta_a^T q_a
    q = alpha2.unsqueeze(-1) * torch.exp(-0.5 * quad - 0.5 * logdet.unsqueeze(-1))
    bq = beta * q
    mu = bq.sum(-1)
    # 3. cov[x, y_a] = S (S + Lambda_a)^-1 sum_i beta_ai q_ai nu_i = S sl B^-1 sl nu^T bq
    t = (W * bq.unsqueeze(-2)).sum(-1)  # E x D, B^-1 sum_i bq_i v_i
    cross = S @ (sl * t).mT  # D x E
    return mu, cross, q


def _pairs(E: int, device) -> tuple[Tensor, Tensor]:
    a, b = torch.triu_indices(E, E, device=device)
    return a, b


def _chunk_size(n: int, num_pairs: int) -> int:
    return max(1, min(num_pairs, _CHUNK_BYTES // max(1, 8 * n * n)))


def _pair_factors(
    m: Tensor, S: Tensor, X: Tensor, iL: Tensor, alpha2: Tensor, a: Tensor, b: Tensor
) -> dict[str, Tensor]:
    """``log Q_ab`` of a chunk of target pairs as one batched product (math.md Sec. 2).

    ``log Q_ab,ij = const + r_a,i + r_b,j + A_i T B_j^T`` with ``A = nu Lambda_a^-1``,
    ``B = nu Lambda_b^-1``, ``r_a,i = -1/2 nu_i^T Lambda_a^-1 nu_i + 1/2 A_i T A_i^T`` (and
    likewise ``r_b``), ``const = log alpha_a^2 alpha_b^2 - 1/2 log|R_ab|``. It is returned
    as ``Aaug Baug^T`` with ``Aaug = [A T, r_a + const, 1]`` and ``Baug = [B, 1, r_b]``,
    so that one product gives the whole exponent: no `n x n x D` tensor, no extra
    `n x n` passes. The exponent is at most ``const`` (``T <= (Lambda_a^-1 +
    Lambda_b^-1)^-1``), so ``exp`` never overflows, whatever the input's spread.

    Args:
        m: `D`, S: `D x D`, X: `n x D`, iL: `E x D`, alpha2: `E`.
        a, b: `K` target indices of the chunk's pairs.

    Returns:
        A dict with ``Aaug``, ``Baug`` (`K x n x (D+2)`) and the intermediates that the
        backward pass reuses.
    """
    D = m.shape[-1]
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    nu = X - m  # n x D
    iLa, iLb = iL[a], iL[b]  # K x D
    lam = iLa + iLb
    s = lam.sqrt()
    # 1. C = I + s S s, |R_ab| = |C|, T = R^-1 S = S - S s C^-1 s S (symmetric)
    C = s.unsqueeze(-1) * S * s.unsqueeze(-2) + eye
    LC = torch.linalg.cholesky(C)
    Ci = torch.cholesky_inverse(LC)
    sS = s.unsqueeze(-1) * S  # K x D x D, s S
    T = S - sS.mT @ Ci @ sS
    logdet = 2 * LC.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    # 2. z_ij = A_i + B_j; 1/2 z^T T z = 1/2 A_i T A_i^T + 1/2 B_j T B_j^T + A_i T B_j^T
    A = nu.unsqueeze(0) * iLa.unsqueeze(1)  # K x n x D
    Bm = nu.unsqueeze(0) * iLb.unsqueeze(1)
    AT = A @ T
    const = alpha2[a].log() + alpha2[b].log() - 0.5 * logdet
    ra = const.unsqueeze(-1) - 0.5 * (nu.unsqueeze(0) * A).sum(-1) + 0.5 * (AT * A).sum(-1)
    rb = -0.5 * (nu.unsqueeze(0) * Bm).sum(-1) + 0.5 * ((Bm @ T) * Bm).sum(-1)
    ones = torch.ones_like(ra).unsqueeze(-1)
    Aaug = torch.cat([AT, ra.unsqueeze(-1), ones], -1)
    Baug = torch.cat([Bm, ones, rb.unsqueeze(-1)], -1)
    return {
        "Aaug": Aaug, "Baug": Baug,
        "nu": nu, "lam": lam, "s": s, "Ci": Ci, "T": T, "iLa": iLa, "iLb": iLb,
    }  # fmt: skip


def _q(f: dict[str, Tensor]) -> Tensor:
    """`K x n x n` ``Q_ab`` of a chunk of pairs."""
    return torch.exp(f["Aaug"] @ f["Baug"].mT)


def _pair_moments_plain(
    m: Tensor,
    S: Tensor,
    X: Tensor,
    beta: Tensor,
    iL: Tensor,
    alpha2: Tensor,
    iK: Tensor | None,
) -> tuple[Tensor, Tensor]:
    """``E2_ab = beta_a^T Q_ab beta_b`` (`E x E`) and ``tr(iK_a Q_aa)`` (`E`), plain autograd."""
    E = beta.shape[0]
    a, b = _pairs(E, m.device)
    Q = _q(_pair_factors(m, S, X, iL, alpha2, a, b))
    e2 = (beta[a].unsqueeze(-2) @ Q @ beta[b].unsqueeze(-1)).squeeze((-2, -1))
    E2 = torch.zeros(E, E, dtype=m.dtype, device=m.device).index_put((a, b), e2)
    E2 = E2 + torch.triu(E2, 1).mT
    if iK is None:
        tr = torch.zeros(E, dtype=m.dtype, device=m.device)
    else:
        d = (a == b).nonzero().flatten()
        tr = (Q[d] * iK[a[d]]).sum((-2, -1))
    return E2, tr


class PairMoments(torch.autograd.Function):
    """``(E2, tr) = f(m, S)`` for a fixed GP, with a memory-light analytic backward.

    ``E2_ab = beta_a^T Q_ab beta_b`` and ``tr_a = tr(iK_a Q_aa)`` (math.md Sec. 2).
    Forward and backward both loop over chunks of target pairs ``a <= b``
    (``Q_ba = Q_ab^T``); nothing of size `n x n` is saved between them: the
    backward pass recomputes ``Q`` chunk by chunk.

    Inputs: ``m`` `D`, ``S`` `D x D` (symmetrised inside), and the model tensors
    ``X`` `n x D`, ``beta`` `E x n`, ``iL`` `E x D`, ``alpha2`` `E`, ``iK`` `E x n x n`,
    which get no gradient.
    """

    @staticmethod
    def forward(ctx, m, S, X, beta, iL, alpha2, iK):  # type: ignore[override]
        S = 0.5 * (S + S.mT)
        E, n = beta.shape
        a_all, b_all = _pairs(E, m.device)
        K = _chunk_size(n, a_all.numel())
        E2 = torch.zeros(E, E, dtype=m.dtype, device=m.device)
        tr = torch.zeros(E, dtype=m.dtype, device=m.device)
        for start in range(0, a_all.numel(), K):
            a, b = a_all[start : start + K], b_all[start : start + K]
            Q = _q(_pair_factors(m, S, X, iL, alpha2, a, b))
            v = (Q @ beta[b].unsqueeze(-1)).squeeze(-1)  # K x n
            E2[a, b] = (beta[a] * v).sum(-1)
            d = (a == b).nonzero().flatten()
            if d.numel():
                tr[a[d]] = (Q[d] * iK[a[d]]).sum((-2, -1))
        E2 = E2 + torch.triu(E2, 1).mT
        ctx.save_for_backward(m, S, X, beta, iL, alpha2, iK)
        return E2, tr

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gE2, gtr):  # type: ignore[override]
        m, S, X, beta, iL, alpha2, iK = ctx.saved_tensors
        E, n = beta.shape
        D = m.shape[-1]
        eye = torch.eye(D, dtype=m.dtype, device=m.device)
        if gE2 is None:
            gE2 = torch.zeros(E, E, dtype=m.dtype, device=m.device)
        if gtr is None:
            gtr = torch.zeros(E, dtype=m.dtype, device=m.device)
        # an off-diagonal pair (a, b) with a < b stands for both E2_ab and E2_ba
        G = gE2 + gE2.mT - torch.diag_embed(gE2.diagonal())
        a_all, b_all = _pairs(E, m.device)
        K = _chunk_size(n, a_all.numel())
        gm = torch.zeros(D, dtype=m.dtype, device=m.device)
        gS = torch.zeros(D, D, dtype=m.dtype, device=m.device)
        for start in range(0, a_all.numel(), K):
            a, b = a_all[start : start + K], b_all[start : start + K]
            f = _pair_factors(m, S, X, iL, alpha2, a, b)
            Q = _q(f)
            nu, lam, s, Ci, T = f["nu"], f["lam"], f["s"], f["Ci"], f["T"]
            iLa, iLb = f["iLa"], f["iLb"]
            # 1. P_ij = dL/dlog Q_ij = Q_ij (G_ab beta_ai beta_bj + delta_ab gtr_a iK_a,ij);
            #    its row and column sums r, c and P nu, from products of Q with vectors
            ba = G[a, b].unsqueeze(-1) * beta[a]  # K x n
            bb = beta[b]
            Y = Q @ torch.cat([bb.unsqueeze(-1), bb.unsqueeze(-1) * nu], -1)  # K x n x (1+D)
            r = ba * Y[..., 0]
            Pnu = ba.unsqueeze(-1) * Y[..., 1:]
            c = bb * (ba.unsqueeze(-2) @ Q).squeeze(-2)
            d = (a == b).nonzero().flatten()
            if d.numel():
                H = Q[d].mul_(iK[a[d]] * gtr[a[d]][:, None, None])
                Hr = H.sum(-1)
                r[d] += Hr
                Pnu[d] += H @ nu
                c[d] += H.sum(-2)
            psum = r.sum(-1)  # K
            # 2. zsum = sum_ij P_ij z_ij;  d log Q_ij / dm = z_ij - Lambda_ab T z_ij
            zsum = iLa * (r @ nu) + iLb * (c @ nu)  # K x D
            gm = gm + (zsum - lam * (zsum.unsqueeze(-2) @ T).squeeze(-2)).sum(0)
            # 3. Z = sum_ij P_ij z_ij z_ij^T, from n x D products only
            NPN = nu.mT @ Pnu  # K x D x D, nu^T P nu
            Za = iLa.unsqueeze(-1) * ((nu.mT * r.unsqueeze(-2)) @ nu) * iLa.unsqueeze(-2)
            Zb = iLb.unsqueeze(-1) * ((nu.mT * c.unsqueeze(-2)) @ nu) * iLb.unsqueeze(-2)
            Zab = iLa.unsqueeze(-1) * NPN * iLb.unsqueeze(-2)
            Z = Za + Zb + Zab + Zab.mT
            # 4. dS: 1/2 R^-T Z R^-1 from the quadratic form, -1/2 s C^-1 s from -1/2 log|R|
            sCs = s.unsqueeze(-1) * Ci * s.unsqueeze(-2)
            Rt = eye - sCs @ S  # (I + Lambda S)^-1
            gS = gS + (0.5 * Rt @ Z @ Rt.mT).sum(0)
            gS = gS - 0.5 * (psum[:, None, None] * sCs).sum(0)
        gS = 0.5 * (gS + gS.mT)
        return gm, gS, None, None, None, None, None


def se_moments(
    m: Tensor,
    S: Tensor,
    X: Tensor,
    beta: Tensor,
    inv_lengthscale_sq: Tensor,
    signal_var: Tensor,
    iK: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of ``y_a = sum_i beta_ai k_a(x_i, x)`` for ``x ~ N(m, S)``.

    With ``iK`` this is the GP's latent predictive distribution (math.md Sec. 2,
    including ``alpha_a^2 - tr(iK_a Q_aa)`` on the diagonal); without it, an RBF
    network's output (``alpha^2 = 1`` gives the policy of math.md Sec. 2). Plain
    autograd: differentiable with respect to every argument.

    Args:
        m: `D` input mean.
        S: `D x D` input covariance.
        X: `n x D` training inputs or centres.
        beta: `E x n` weights.
        inv_lengthscale_sq: `E x D`, the diagonal of ``Lambda_a^-1``.
        signal_var: `E`, ``alpha_a^2``.
        iK: `E x n x n`, ``(K_a + sigma_a^2 I)^-1``, or None.

    Returns:
        ``(mean, cov, cross_cov)``: `E`, `E x E`, and ``cov[x, y]`` `D x E`.
    """
    S = 0.5 * (S + S.mT)
    mu, cross, _ = mean_moments(m, S, X, beta, inv_lengthscale_sq, signal_var)
    E2, tr = _pair_moments_plain(m, S, X, beta, inv_lengthscale_sq, signal_var, iK)
    cov = E2 - mu.unsqueeze(-1) * mu.unsqueeze(-2)
    if iK is not None:
        cov = cov + torch.diag_embed(signal_var - tr)
    return mu, 0.5 * (cov + cov.mT), cross


class MomentMatching(Propagator):
    """Exact moment matching of the GP's predictive distribution (PILCO).

    ``predict`` returns the exact mean and covariance of the latent ``Delta`` for a
    Gaussian input and the exact ``cov[x~, Delta]`` (math.md Sec. 2); the expensive
    pair terms run in :class:`PairMoments`.

    Args:
        observation_noise: see :class:`~torchpilco.propagation.base.Propagator`.
    """

    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        self._check_input(model, x)
        if x.mean.dim() != 1:
            raise ValueError(
                f"MomentMatching takes one Gaussian (mean `D~`), got batch shape {tuple(x.batch_shape)}"
            )
        c = model.cache
        S = 0.5 * (x.cov + x.cov.mT)
        # 1. mean and input-output covariance: `E x n x D~` work, plain autograd
        mu, cross, _ = mean_moments(x.mean, S, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var)
        # 2. E2_ab = beta_a^T Q_ab beta_b and tr(iK_a Q_aa): the custom Function
        E2, tr = PairMoments.apply(x.mean, S, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var, c.iK)
        # 3. Sigma_ab = E2_ab - mu_a mu_b + delta_ab (alpha_a^2 - tr(iK_a Q_aa))
        cov = E2 - mu.unsqueeze(-1) * mu.unsqueeze(-2) + torch.diag_embed(c.signal_var - tr)
        return Prediction(mu, 0.5 * (cov + cov.mT), cross)
