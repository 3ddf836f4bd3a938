"""Band-dependent spatial detail with physical constraints, ``bdsd-pc`` (Vivone, "Robust
band-dependent spatial-detail approaches for panchromatic sharpening", IEEE TGRS 57(9), 2019;
BDSD itself: Garzelli, Nencini & Capobianco, IEEE TGRS 46(1), 2008).

Model: ``F_k = M̃_k + g_k (P − Σ_i w_k,i M̃_i) = M̃_k + γ_k,0 P + Σ_i γ_k,i M̃_i``, one set of
coefficients per band over the scene, with the physical constraints ``g_k ≥ 0`` and
``w_k,i ≥ 0``, i.e. ``γ_k,0 ≥ 0`` and ``γ_k,i ≤ 0`` (no constant term). The coefficients are fitted
at the MS's scale (Wald's protocol applied to the pair itself): the MS ``M`` is the reference, the
MS blurred by its own MTF on its own grid ``M_L = k_c * M`` plays the upsampled MS, and the pan
degraded to the MS's grid ``P_L = A_SR P`` (the pan's MTF, sampled at the grid's centres) plays
the pan: ``min ‖M_k − M_L,k − [P_L, M_L] γ_k‖²`` subject to the constraints, solved exactly on
the normal equations (:func:`constrained_lsq`). The MS's MTF kernel is applied on the LR grid
with the same pixel σ as on the pan grid, as the toolbox does.

Shapes: ``ms_up (B, C, H, W)``, ``pan (B, 1, H, W)`` in [0, 1] units; the sums over the valid LR
pixels of the scene are accumulated window by window (:class:`classical.Moments`), so a windowed
result equals the whole image's.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch

from ..errors import PansharpError


def constrained_lsq(gram: torch.Tensor, rhs: torch.Tensor, signs: torch.Tensor) -> torch.Tensor:
    """``argmin_x ‖A x − b‖²`` subject to ``signs_j · x_j ≥ 0``, from the normal equations
    ``gram = AᵀA (n, n)`` and ``rhs = Aᵀb (n,)``: every active set is tried (``2ⁿ`` of them; ``n``
    is the band count plus one, at most 9 here), each solved on its free variables, and the
    feasible one with the smallest objective ``xᵀ gram x − 2 xᵀ rhs`` kept (exact, as the problem is
    convex). Returns ``(n,)`` float64."""
    n = gram.shape[0]
    g, b = gram.double(), rhs.double()
    best, best_val = torch.zeros(n, dtype=torch.float64), 0.0  # all variables at their bound: x = 0
    for k in range(1, n + 1):
        for free in itertools.combinations(range(n), k):
            idx = torch.tensor(free)
            sub = g[idx][:, idx]
            try:
                x_free = torch.linalg.solve(sub, b[idx])
            except RuntimeError:  # singular: a subset of dependent columns; its neighbours cover it
                continue
            if bool((signs.double()[idx] * x_free < -1e-12).any()):
                continue
            x = torch.zeros(n, dtype=torch.float64)
            x[idx] = x_free
            val = float(x @ g @ x - 2 * x @ b)
            if val < best_val:
                best, best_val = x, val
    return best


@dataclass(frozen=True)
class BDSDParams:
    """``gamma (C+1, C)``: column ``k`` is band ``k``'s ``[γ_0 (pan), γ_1 … γ_C (MS bands)]``."""

    gamma: torch.Tensor


def fit(m) -> BDSDParams:
    """The constrained coefficients of every band from :class:`classical.Moments`' BDSD sums."""
    if m.n_bdsd < m.bands + 1:
        raise PansharpError("BDSD-PC: too few valid LR pixels to fit the coefficients")
    signs = torch.ones(m.bands + 1, dtype=torch.float64)
    signs[1:] = -1  # γ_0 ≥ 0 (the pan's gain), γ_i ≤ 0 (minus gain × weight)
    if float(torch.linalg.matrix_rank(m.bdsd_gram)) < m.bands + 1:
        raise PansharpError("BDSD-PC: the degraded pan and MS bands are linearly dependent over the scene")
    gamma = torch.stack([constrained_lsq(m.bdsd_gram, m.bdsd_rhs[:, k], signs) for k in range(m.bands)], 1)
    return BDSDParams(gamma)


def apply(ms_up: torch.Tensor, pan: torch.Tensor, prm: BDSDParams) -> torch.Tensor:
    """``F_k = M̃_k + γ_k,0 P + Σ_i γ_k,i M̃_i``."""
    g = prm.gamma.to(ms_up.dtype)
    detail = pan * g[0].view(1, -1, 1, 1) + torch.einsum("bihw,ik->bkhw", ms_up, g[1:])
    return ms_up + detail


def describe(params: BDSDParams) -> dict:
    return {"gamma": [[round(float(v), 8) for v in row] for row in params.gamma]}
