"""Exact moment matching through a GP or RBF network with SE kernels (math.md Sec. 2).

Two implementations of the same math:

* :func:`se_moments` is plain autograd, differentiable with respect to every
  argument (the RBF policy uses it: its centres, widths and weights are trained).
* :class:`MomentMatching` uses :class:`PairMoments`, a custom
  ``torch.autograd.Function`` for the expensive part, ``beta_a^T Q_ab beta_b`` and
  ``tr(iK_a Q_aa)`` over all target pairs, with hand-derived gradients. A step's
  `E(E+1)/2 x n x n` block ``Q`` never outlives its forward pass: the gradient
  needs only its products with `n`-vectors and `n x D~` matrices, formed there and
  kept (`E(E+1)/2 x n x (D~ + 2)` per step) when they fit in
  ``MomentMatching(cache_bytes=...)``, else recomputed chunk by chunk in the
  backward pass; so the backward pass makes no `n x n` pass when they are kept, and
  a ``T``-step rollout's memory grows like ``T x E^2 x n x D~``, not ``T x E^2 x n^2``.

Everything takes a `...` batch of input Gaussians (means `... x D~`), vectorised:
one call for many initial distributions (a mixture ``p(x_0)``, restarts).

Inverse squared length-scales ``Lambda_a^-1`` may be zero: a target that does not
see an input (Sure Independence Screening) has a zero there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchpilco.distributions import Gaussian, Prediction
from torchpilco.models.gp_dynamics import add_linear_mean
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
        m: `... x D` input mean.
        S: `... x D x D` input covariance.
        X: `n x D` training inputs (or RBF centres).
        beta: `E x n` weights.
        iL: `E x D` inverse squared length-scales (diagonal of ``Lambda_a^-1``).
        alpha2: `E` signal variances.

    Returns:
        ``(mu, cross_cov, q)``: mean `... x E`, ``cov[x, y]`` `... x D x E`, and ``q``
        `... x E x n`.
    """
    D = m.shape[-1]
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    nu = X - m.unsqueeze(-2)  # ... x n x D
    sl = iL.sqrt()  # E x D
    # 1. B_a = sl S sl + I (symmetric PD): (S + Lambda)^-1 = sl B^-1 sl, |S Lambda^-1 + I| = |B|
    B = sl.unsqueeze(-1) * S.unsqueeze(-3) * sl.unsqueeze(-2) + eye  # ... x E x D x D
    LB = torch.linalg.cholesky(B)
    Bi = torch.cholesky_inverse(LB)  # small, cheaper than solves against n columns
    V = nu.unsqueeze(-3) * sl.unsqueeze(-2)  # ... x E x n x D
    W = Bi @ V.mT  # ... x E x D x n, B^-1 v_i
    quad = (V * W.mT).sum(-1)  # ... x E x n
    logdet = 2 * LB.diagonal(dim1=-2, dim2=-1).log().sum(-1)  # ... x E
    # 2. q_ai and mu_a = beta_a^T q_a
    q = alpha2.unsqueeze(-1) * torch.exp(-0.5 * quad - 0.5 * logdet.unsqueeze(-1))
    bq = beta * q
    mu = bq.sum(-1)
    # 3. cov[x, y_a] = S (S + Lambda_a)^-1 sum_i beta_ai q_ai nu_i = S sl B^-1 sl nu^T bq
    t = (W * bq.unsqueeze(-2)).sum(-1)  # ... x E x D, B^-1 sum_i bq_i v_i
    cross = S @ (sl * t).mT  # ... x D x E
    return mu, cross, q


def _pairs(E: int, device) -> tuple[Tensor, Tensor]:
    """The ``E (E+1) / 2`` target pairs ``a <= b``, the ``E`` diagonal ones ``(a, a)`` first."""
    a, b = torch.triu_indices(E, E, 1, device=device)
    d = torch.arange(E, device=device)
    return torch.cat([d, a]), torch.cat([d, b])


def _chunks(E: int, B: int, n: int) -> list[tuple[slice, slice, slice]]:
    """``(pairs, batch, diagonal)`` slices of the :func:`_pairs` of ``E`` targets and of
    ``B`` inputs whose `K x B' x n x n` blocks fit in ``_CHUNK_BYTES``.

    ``diagonal`` is the chunk's diagonal pairs ``(a, a)``, a prefix of its pairs (the
    diagonal pairs come first), as target indices; empty when it holds none.
    """
    num_pairs = E * (E + 1) // 2
    jobs = max(1, _CHUNK_BYTES // max(1, 8 * n * n))
    Bc = min(B, jobs)
    K = max(1, min(num_pairs, jobs // Bc))
    out = []
    for p in range(0, num_pairs, K):
        stop = min(p + K, num_pairs)
        diagonal = slice(p, max(p, min(stop, E)))
        out += [(slice(p, stop), slice(j, min(j + Bc, B)), diagonal) for j in range(0, B, Bc)]
    return out


def _pair_factors(
    m: Tensor, S: Tensor, X: Tensor, iL: Tensor, alpha2: Tensor, a: Tensor, b: Tensor
) -> dict[str, Tensor]:
    """``log Q_ab`` of a chunk of target pairs and inputs as one batched product (math.md Sec. 2).

    ``log Q_ab,ij = const + r_a,i + r_b,j + A_i T B_j^T`` with ``A = nu Lambda_a^-1``,
    ``B = nu Lambda_b^-1``, ``r_a,i = -1/2 nu_i^T Lambda_a^-1 nu_i + 1/2 A_i T A_i^T`` (and
    likewise ``r_b``), ``const = log alpha_a^2 alpha_b^2 - 1/2 log|R_ab|``. It is returned
    as ``Aaug Baug^T`` with ``Aaug = [A T, r_a + const, 1]`` and ``Baug = [B, 1, r_b]``,
    so that one product gives the whole exponent: no `n x n x D` tensor, no extra
    `n x n` passes. The exponent is at most ``const`` (``T <= (Lambda_a^-1 +
    Lambda_b^-1)^-1``), so ``exp`` never overflows, whatever the input's spread.

    Args:
        m: `B x D` input means, S: `B x D x D`, X: `n x D`, iL: `E x D`, alpha2: `E`.
        a, b: `K` target indices of the chunk's pairs.

    Returns:
        A dict with ``Aaug``, ``Baug`` (`K x B x n x (D+2)`) and the intermediates that
        the backward pass reuses (``nu`` `B x n x D`; ``lam``, ``s``, ``iLa``, ``iLb``
        `K x 1 x D`; ``Ci``, ``T`` `K x B x D x D`).
    """
    D = m.shape[-1]
    eye = torch.eye(D, dtype=m.dtype, device=m.device)
    nu = X - m.unsqueeze(-2)  # B x n x D
    iLa, iLb = iL[a].unsqueeze(-2), iL[b].unsqueeze(-2)  # K x 1 x D
    lam = iLa + iLb
    s = lam.sqrt()
    # 1. C = I + s S s, |R_ab| = |C|, T = R^-1 S = S - S s C^-1 s S (symmetric)
    C = s.unsqueeze(-1) * S * s.unsqueeze(-2) + eye  # K x B x D x D
    LC = torch.linalg.cholesky(C)
    Ci = torch.cholesky_inverse(LC)
    sS = s.unsqueeze(-1) * S  # s S
    T = S - sS.mT @ Ci @ sS
    logdet = 2 * LC.diagonal(dim1=-2, dim2=-1).log().sum(-1)  # K x B
    # 2. z_ij = A_i + B_j; 1/2 z^T T z = 1/2 A_i T A_i^T + 1/2 B_j T B_j^T + A_i T B_j^T
    A = nu * iLa.unsqueeze(-2)  # K x B x n x D
    Bm = nu * iLb.unsqueeze(-2)
    AT = A @ T
    const = (alpha2[a].log() + alpha2[b].log()).unsqueeze(-1) - 0.5 * logdet
    ra = const.unsqueeze(-1) - 0.5 * (nu * A).sum(-1) + 0.5 * (AT * A).sum(-1)
    rb = -0.5 * (nu * Bm).sum(-1) + 0.5 * ((Bm @ T) * Bm).sum(-1)
    ones = torch.ones_like(ra).unsqueeze(-1)
    Aaug = torch.cat([AT, ra.unsqueeze(-1), ones], -1)
    Baug = torch.cat([Bm, ones, rb.unsqueeze(-1)], -1)
    return {
        "Aaug": Aaug, "Baug": Baug,
        "nu": nu, "lam": lam, "s": s, "Ci": Ci, "T": T, "iLa": iLa, "iLb": iLb,
    }  # fmt: skip


def _q(f: dict[str, Tensor]) -> Tensor:
    """`K x B x n x n` ``Q_ab`` of a chunk of pairs and inputs.

    One 3-D ``bmm`` and an in-place ``exp``: a broadcasting 4-D ``@`` takes about
    twice as long for these thin factors.
    """
    Aaug, Baug = f["Aaug"], f["Baug"]
    K, B, n, d = Aaug.shape
    logQ = torch.bmm(Aaug.reshape(K * B, n, d), Baug.reshape(K * B, n, d).mT)
    return logQ.exp_().reshape(K, B, n, n)


def _mv(Q: Tensor, v: Tensor) -> Tensor:
    """``Q @ v`` for `... x n x n` ``Q`` and `... x n x k` ``v``, as one 3-D ``bmm``.

    (The row form ``(v^T Q^T)^T``, once faster here, is now up to 4.8 times slower:
    0.63 against 0.13 ms for `10 x 200 x 200` by `200 x 6`, torch 2.13's MKL, 1 thread.)
    """
    *batch, n, _ = Q.shape
    k = v.shape[-1]
    Qf = Q.reshape(-1, n, n)
    vf = v.expand(*batch, n, k).reshape(-1, n, k)
    return torch.bmm(Qf, vf).reshape(*batch, n, k)


def _frob(Q: Tensor, M: Tensor) -> Tensor:
    """`K x B` ``sum_ij Q_kbij M_kij`` for `K x B x n x n` ``Q`` and `K x n x n` ``M``, one pass."""
    K, B, n = Q.shape[0], Q.shape[1], Q.shape[-1]
    return (Q.reshape(K, B, n * n) @ M.reshape(K, n * n, 1)).squeeze(-1)


def _flatten(m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, torch.Size]:
    """`B x D` and symmetrised `B x D x D` views of a `...` batch of inputs (broadcast
    against each other), and the batch shape ``...``."""
    D = m.shape[-1]
    batch = torch.broadcast_shapes(m.shape[:-1], S.shape[:-2])
    S = 0.5 * (S + S.mT)
    return m.expand(*batch, D).reshape(-1, D), S.expand(*batch, D, D).reshape(-1, D, D), batch


def _pair_moments_plain(
    m: Tensor,
    S: Tensor,
    X: Tensor,
    beta: Tensor,
    iL: Tensor,
    alpha2: Tensor,
    iK: Tensor | None,
) -> tuple[Tensor, Tensor]:
    """``E2_ab = beta_a^T Q_ab beta_b`` (`... x E x E`) and ``tr(iK_a Q_aa)`` (`... x E`),
    plain autograd (no chunking: for small ``n``, e.g. a policy's centres)."""
    E = beta.shape[0]
    m2, S2, batch = _flatten(m, S)
    a, b = _pairs(E, m.device)
    Q = _q(_pair_factors(m2, S2, X, iL, alpha2, a, b))  # P x B x n x n
    v = _mv(Q, beta[b].unsqueeze(-2).unsqueeze(-1)).squeeze(-1)  # P x B x n
    e2 = (beta[a].unsqueeze(-2) * v).sum(-1)  # P x B
    E2 = e2.new_zeros(m2.shape[0], E * E).index_copy(1, a * E + b, e2.mT).reshape(-1, E, E)
    E2 = E2 + torch.triu(E2, 1).mT
    if iK is None:
        tr = torch.zeros(m2.shape[0], E, dtype=m.dtype, device=m.device)
    else:
        tr = _frob(Q[:E], iK).mT  # B x E (the diagonal pairs come first)
    return E2.reshape(*batch, E, E), tr.reshape(*batch, E)


def _pair_stats(
    m: Tensor,
    S: Tensor,
    X: Tensor,
    beta: Tensor,
    iL: Tensor,
    alpha2: Tensor,
    iKd: Tensor,
    a: Tensor,
    b: Tensor,
    for_grad: bool = True,
) -> dict[str, Tensor]:
    """``Q_ab`` of a chunk of pairs and inputs, reduced to what the moments and their
    gradient need (math.md Sec. 2).

    ``E2_ab`` and ``tr_a`` and their gradient with respect to ``m`` and ``S`` depend on
    ``Q`` only through its products with `n`-vectors and `n x D` matrices; these are
    all formed here, in one pass of ``Q`` per product, so that nothing of size `n x n`
    outlives the chunk and the backward pass makes no `n x n` pass of its own.

    Args:
        m: `B x D` input means, S: `B x D x D`, X: `n x D`, beta: `E x n`, iL: `E x D`,
            alpha2: `E`.
        iKd: `nd x n x n`, ``iK_a`` of the chunk's diagonal pairs.
        a, b: `K` target indices of the chunk's pairs, the first ``nd`` diagonal (``a = b``).
        for_grad: form the products the gradient needs; without, only ``u`` and ``h``
            (the moments' own, one pass of ``Q`` for each).

    Returns:
        The small intermediates of :func:`_pair_factors` and, `K x B`-batched,
        ``u = Q beta_b`` (`n`), ``U = Q (beta_b * nu)`` (`n x D`), ``w = Q^T beta_a``
        (`n`); for the diagonal pairs (`nd x B`) ``h = (Q * iK_a) 1`` (`n`) and
        ``H = (Q * iK_a) nu`` (`n x D`).
    """
    nd = iKd.shape[0]
    f = _pair_factors(m, S, X, iL, alpha2, a, b)
    Q = _q(f)  # K x B x n x n
    del f["Aaug"], f["Baug"]  # K x B x n x (D + 2): not needed past Q
    nu = f["nu"]  # B x n x D
    K, B, n = Q.shape[0], Q.shape[1], Q.shape[-1]
    D = nu.shape[-1]
    bb = beta[b][:, None, :, None]  # K x 1 x n x 1
    if not for_grad:
        f["u"] = _mv(Q, bb).squeeze(-1)
        if nd:
            f["h"] = (Q[:nd].mul_(iKd.unsqueeze(1))).sum(-1)
        return f
    # 1. [u, U] = Q [beta_b, beta_b * nu]: one product, 1 + D columns
    V = torch.cat([bb.expand(K, B, n, 1), bb * nu], -1)
    Y = _mv(Q, V)
    f["u"], f["U"] = Y[..., 0], Y[..., 1:]
    # 2. w = Q^T beta_a; Q_aa is symmetric and beta_a = beta_b there, so w = u
    w = Y[..., 0].clone()
    if nd < K:
        ba = beta[a[nd:]][:, None, None, :].expand(K - nd, B, 1, n)
        w[nd:] = torch.bmm(ba.reshape(-1, 1, n), Q[nd:].reshape(-1, n, n)).reshape(K - nd, B, n)
    f["w"] = w
    # 3. diagonal pairs: (Q_aa * iK_a) [1, nu], in place (Q is not needed after)
    if nd:
        QiK = Q[:nd].mul_(iKd.unsqueeze(1))
        ones = nu.new_ones(B, n, 1)
        Hy = _mv(QiK, torch.cat([ones, nu], -1).expand(nd, B, n, 1 + D))
        f["h"], f["H"] = Hy[..., 0], Hy[..., 1:]
    return f


def _stats_bytes(B: int, E: int, D: int, n: int, itemsize: int = 8) -> int:
    """Bytes of the products :func:`_pair_stats` keeps for `B` inputs, over all pairs."""
    P = E * (E + 1) // 2
    return B * (P * (D + 2) + E * (D + 1)) * n * itemsize


class PairMoments(torch.autograd.Function):
    """``(E2, tr) = f(m, S)`` for a fixed GP, with an analytic backward that needs no
    `n x n` pass of its own.

    ``E2_ab = beta_a^T Q_ab beta_b`` and ``tr_a = tr(iK_a Q_aa)`` (math.md Sec. 2),
    for a `...` batch of input Gaussians at once. The forward pass loops over chunks
    of target pairs ``a <= b`` (``Q_ba = Q_ab^T``) and inputs; from each chunk's ``Q``
    it keeps only its products with `n`-vectors and `n x D` matrices
    (:func:`_pair_stats`), from which the backward pass forms the gradient. They take
    `... x E(E+1)/2 x n x (D + 2)` doubles (and `... x E x n x (D + 1)`); they are kept
    when they fit in ``cache_bytes``, and otherwise recomputed chunk by chunk in the
    backward pass (then only ``m`` and ``S`` are saved).

    Inputs: ``m`` `... x D`, ``S`` `... x D x D` (symmetrised inside), the model
    tensors ``X`` `n x D`, ``beta`` `E x n`, ``iL`` `E x D`, ``alpha2`` `E`, ``iK``
    `E x n x n`, which get no gradient, ``cache_bytes`` (an int) and ``needs_grad``
    (False: no gradient will be asked for, e.g. under ``torch.no_grad()``; the forward
    pass then forms only the moments' own products, and a backward pass, if one comes
    after all, recomputes the rest).
    """

    @staticmethod
    def forward(ctx, m, S, X, beta, iL, alpha2, iK, cache_bytes=0, needs_grad=True):  # type: ignore[override]
        m2, S2, batch = _flatten(m, S)
        E, n = beta.shape
        B, D = m2.shape
        a_all, b_all = _pairs(E, m.device)
        keep = needs_grad and _stats_bytes(B, E, D, n, m.element_size()) <= cache_bytes
        E2 = torch.zeros(B, E * E, dtype=m.dtype, device=m.device)
        tr = torch.zeros(B, E, dtype=m.dtype, device=m.device)
        cache = []
        for ps, bs, dg in _chunks(E, B, n):
            a, b = a_all[ps], b_all[ps]
            f = _pair_stats(m2[bs], S2[bs], X, beta, iL, alpha2, iK[dg], a, b, keep)
            E2[bs, a * E + b] = (beta[a].unsqueeze(-2) * f["u"]).sum(-1).mT
            if dg.stop > dg.start:
                tr[bs, dg] = f["h"].sum(-1).mT
            if keep:
                cache.append(f)
        E2 = E2.reshape(B, E, E)
        E2 = E2 + torch.triu(E2, 1).mT
        ctx.save_for_backward(m2, S2, X, beta, iL, alpha2, iK)
        ctx.cache = cache if keep else None
        ctx.batch, ctx.m_shape, ctx.S_shape = batch, m.shape, S.shape
        return E2.reshape(*batch, E, E), tr.reshape(*batch, E)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gE2, gtr):  # type: ignore[override]
        m, S, X, beta, iL, alpha2, iK = ctx.saved_tensors
        E, n = beta.shape
        B, D = m.shape
        eye = torch.eye(D, dtype=m.dtype, device=m.device)
        if gE2 is None:
            gE2 = torch.zeros(B, E, E, dtype=m.dtype, device=m.device)
        if gtr is None:
            gtr = torch.zeros(B, E, dtype=m.dtype, device=m.device)
        gE2, gtr = gE2.reshape(B, E, E), gtr.reshape(B, E)
        # an off-diagonal pair (a, b) with a < b stands for both E2_ab and E2_ba
        G = gE2 + gE2.mT - torch.diag_embed(gE2.diagonal(dim1=-2, dim2=-1))
        a_all, b_all = _pairs(E, m.device)
        gm = torch.zeros(B, D, dtype=m.dtype, device=m.device)
        gS = torch.zeros(B, D, D, dtype=m.dtype, device=m.device)
        for k, (ps, bs, dg) in enumerate(_chunks(E, B, n)):
            a, b = a_all[ps], b_all[ps]
            nd = dg.stop - dg.start
            if ctx.cache is not None:
                f = ctx.cache[k]
            else:
                f = _pair_stats(m[bs], S[bs], X, beta, iL, alpha2, iK[dg], a, b)
            nu, lam, s, Ci, T = f["nu"], f["lam"], f["s"], f["Ci"], f["T"]
            iLa, iLb = f["iLa"], f["iLb"]
            # 1. P_ij = dL/dlog Q_ij = Q_ij (G_ab beta_ai beta_bj + delta_ab gtr_a iK_a,ij):
            #    its row sums r, column sums c and P nu, from the kept products of Q
            Gk = G[bs][:, a, b].mT.unsqueeze(-1)  # K x B' x 1
            ba = Gk * beta[a].unsqueeze(-2)  # K x B' x n
            r = ba * f["u"]
            Pnu = ba.unsqueeze(-1) * f["U"]
            c = Gk * beta[b].unsqueeze(-2) * f["w"]
            if nd:
                # Q_aa and iK_a are symmetric: the row sums are the column sums
                wt = gtr[bs, dg].mT.unsqueeze(-1)  # nd x B' x 1
                Hr = wt * f["h"]
                r[:nd] += Hr
                c[:nd] += Hr
                Pnu[:nd] += wt.unsqueeze(-1) * f["H"]
            psum = r.sum(-1)  # K x B'
            # 2. zsum = sum_ij P_ij z_ij;  d log Q_ij / dm = z_ij - Lambda_ab T z_ij
            rnu, cnu = (torch.stack([r, c], -2) @ nu).unbind(-2)  # r^T nu, c^T nu
            zsum = iLa * rnu + iLb * cnu
            gm[bs] += (zsum - lam * (zsum.unsqueeze(-2) @ T).squeeze(-2)).sum(0)
            # 3. Z = sum_ij P_ij z_ij z_ij^T, from n x D products only
            NPN = nu.mT @ Pnu  # K x B' x D x D, nu^T P nu
            Za = iLa.unsqueeze(-1) * ((nu.mT * r.unsqueeze(-2)) @ nu) * iLa.unsqueeze(-2)
            Zb = iLb.unsqueeze(-1) * ((nu.mT * c.unsqueeze(-2)) @ nu) * iLb.unsqueeze(-2)
            Zab = iLa.unsqueeze(-1) * NPN * iLb.unsqueeze(-2)
            Z = Za + Zb + Zab + Zab.mT
            # 4. dS: 1/2 R^-T Z R^-1 from the quadratic form, -1/2 s C^-1 s from -1/2 log|R|
            sCs = s.unsqueeze(-1) * Ci * s.unsqueeze(-2)
            Rt = eye - sCs @ S[bs]  # (I + Lambda S)^-1
            gS[bs] += (0.5 * Rt @ Z @ Rt.mT).sum(0) - 0.5 * (psum[..., None, None] * sCs).sum(0)
        gS = 0.5 * (gS + gS.mT)
        # back to the inputs' own shapes (summed over the dimensions they were broadcast in)
        gm = gm.reshape(*ctx.batch, D).sum_to_size(ctx.m_shape)
        gS = gS.reshape(*ctx.batch, D, D).sum_to_size(ctx.S_shape)
        return gm, gS, None, None, None, None, None, None, None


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
        m: `... x D` input mean.
        S: `... x D x D` input covariance.
        X: `n x D` training inputs or centres.
        beta: `E x n` weights.
        inv_lengthscale_sq: `E x D`, the diagonal of ``Lambda_a^-1``.
        signal_var: `E`, ``alpha_a^2``.
        iK: `E x n x n`, ``(K_a + sigma_a^2 I)^-1``, or None.

    Returns:
        ``(mean, cov, cross_cov)``: `... x E`, `... x E x E`, and ``cov[x, y]`` `... x D x E`.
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
    Gaussian input, or for each Gaussian of a batch in one vectorised pass, and the
    exact ``cov[x~, Delta]`` (math.md Sec. 2); the expensive pair terms run in
    :class:`PairMoments`.

    Args:
        observation_noise: see :class:`~torchpilco.propagation.base.Propagator`.
        cache_bytes: keep a step's products of ``Q`` that the gradient needs
            (`... x E(E+1)/2 x n x (D~ + 2)` doubles and `... x E x n x (D~ + 1)`)
            for the backward pass when they take at most this many bytes, instead of
            recomputing ``Q`` and them there: faster, at the price of that memory per
            step of a rollout until the backward pass. The default, 16 MiB, keeps
            them for the cart-pole (`E = 4`, `n = 200`, `D~ = 5`: 0.15 MB) and the
            issue's `(8, 450)` benchmark (1.7 MB); 0 always recomputes.
    """

    def __init__(self, observation_noise: bool = False, cache_bytes: int = 16 * 2**20) -> None:
        super().__init__(observation_noise)
        if cache_bytes < 0:
            raise ValueError(f"cache_bytes must be non-negative, got {cache_bytes}")
        self.cache_bytes = int(cache_bytes)

    def predict(self, model: GPDynamicsModel, x: Gaussian) -> Prediction:
        """Moments of ``Delta`` for a Gaussian (or a batch of Gaussians) over ``[x; u]``.

        Args:
            model: a fitted :class:`~torchpilco.GPDynamicsModel` with ``E`` outputs.
            x: Gaussian with mean `... x D~` and cov `... x D~ x D~`.

        Returns:
            Prediction with mean `... x E`, cov `... x E x E`, cross_cov `... x D~ x E`.
        """
        if getattr(model, "points_only", False):
            raise TypeError(
                f"{type(model).__name__} predicts at points only (its event input is a step "
                "function of the state): propagate it with ParticleSampling or Linearization"
            )
        self._check_input(model, x)
        c = model.cache
        S = 0.5 * (x.cov + x.cov.mT)
        # 1. mean and input-output covariance: `E x n x D~` work, plain autograd
        mu, cross, _ = mean_moments(x.mean, S, c.X, c.beta, c.inv_lengthscale_sq, c.signal_var)
        # 2. E2_ab = beta_a^T Q_ab beta_b and tr(iK_a Q_aa): the custom Function
        needs_grad = torch.is_grad_enabled() and (x.mean.requires_grad or S.requires_grad)
        E2, tr = PairMoments.apply(
            x.mean,
            S,
            c.X,
            c.beta,
            c.inv_lengthscale_sq,
            c.signal_var,
            c.iK,
            self.cache_bytes,
            needs_grad,
        )
        # 3. Sigma_ab = E2_ab - mu_a mu_b + delta_ab (alpha_a^2 - tr(iK_a Q_aa))
        cov = E2 - mu.unsqueeze(-1) * mu.unsqueeze(-2) + torch.diag_embed(c.signal_var - tr)
        # 4. a linear prior mean's exact terms (none for the zero mean)
        return add_linear_mean(Prediction(mu, 0.5 * (cov + cov.mT), cross), x.mean, S, c)
