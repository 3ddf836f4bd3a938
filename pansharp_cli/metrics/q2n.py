"""Q2n, the hypercomplex quality index (Q4 for 4 bands, Q8 for 8): Garzelli & Nencini 2009,
after Alparone et al. 2004, in the convention of Vivone et al.'s toolbox (``SPEC.md`` §6b).

Each pixel's spectrum is a hypercomplex number ``z`` with ``2^k`` components (the bands,
zero-padded to the next power of two). On each block, with ``z`` the reference and ``z'`` the
fused image,

    ``Q2n = 4 |σ_zz'| |z̄| |z̄'| / ((σ_z² + σ_z'²)(|z̄|² + |z̄'|²))``,

``σ_zz' = E[z z'*] − z̄ z̄'*`` the hypercomplex covariance (Cayley–Dickson product, ``*`` the
conjugate), ``σ_z² = E|z|² − |z̄|²``; the index is the mean over blocks.

Convention (as the toolbox, ``onions_quality``): within each block, every band of both images
is first normalised by the **reference** band's block mean ``m`` and sample std ``s``:
``x → (x − m)/s + 1``; a zero-padded band becomes the constant 1 in both. When both
normalised blocks are constant the block's Q2n is its mean-bias term alone. The index is
therefore invariant to one positive gain and offset applied to a band of both images (so DN
or [0, 1] data give the same value; the toolbox's rounding to integer DN is not done here).
Blocks are ``S×S`` with shift ``S`` (non-overlapping) from the top-left corner; blocks that do
not fit whole are dropped (the toolbox mirrors the image to whole blocks instead); a block
holding an invalid pixel, or where a real reference band is constant (its std is 0; the
toolbox divides by ``eps``), is undefined (NaN) and skipped by the mean.

The magnitude ``|σ_zz'|`` does not depend on which sign convention of the Cayley–Dickson
product is used (they differ by sign flips of the output's components), so the toolbox's
``onion_mult`` and :func:`cd_mul` give the same index.
"""

from __future__ import annotations

import math

import torch

from ..errors import PansharpError, check_shape


def padded_bands(c: int) -> int:
    """The hypercomplex dimension for ``c`` bands: the next power of two (at least 2)."""
    return max(2, 1 << math.ceil(math.log2(max(c, 1))))


def cd_conj(x: torch.Tensor) -> torch.Tensor:
    """Hypercomplex conjugate along dim 0: ``(x0, −x1, …, −x_{n−1})``."""
    return torch.cat([x[:1], -x[1:]], 0)


def cd_mul(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Cayley–Dickson product of hypercomplex numbers stored along dim 0 (size a power of two).

    ``(a, b)(c, d) = (ac − d* b, d a + b c*)``; for 2 components this is complex multiplication,
    for 4 the Hamilton product (basis 1, i, j, k), for 8 the octonions.

    Args:
        x, y: ``(N, ...)``, same shape, ``N`` a power of two.

    Returns:
        ``(N, ...)``.
    """
    n = x.shape[0]
    if n == 1:
        return x * y
    h = n // 2
    a, b, c, d = x[:h], x[h:], y[:h], y[h:]
    return torch.cat([cd_mul(a, c) - cd_mul(cd_conj(d), b), cd_mul(d, a) + cd_mul(b, cd_conj(c))], 0)


def _blocks(t: torch.Tensor, block: int, nh: int, nw: int) -> torch.Tensor:
    """``(B, C, H, W)`` → ``(B, C, nh·nw, block²)``: the whole blocks, row-major."""
    b, c = t.shape[:2]
    t = t[..., : nh * block, : nw * block].reshape(b, c, nh, block, nw, block)
    return t.permute(0, 1, 2, 4, 3, 5).reshape(b, c, nh * nw, block * block)


def q2n_blocks(ref: torch.Tensor, fused: torch.Tensor, block: int,
               mask: torch.Tensor | None = None) -> torch.Tensor:
    """Q2n of each non-overlapping ``block``×``block`` block (module docstring).

    Args:
        ref: ``(B, C, H, W)`` the reference (the MS, for the full-resolution uses).
        fused: ``(B, C, H, W)``.
        block: block side in pixels (shift = block).
        mask: optional ``(B, H, W)`` bool, True where valid.

    Returns:
        ``(B, H//block · W//block)`` float64, NaN for undefined blocks.
    """
    check_shape(ref, ["B", "C", "H", "W"], "ref")
    check_shape(fused, list(ref.shape), "fused")
    bsz, c, h, w = ref.shape
    nh, nw = h // block, w // block
    if nh == 0 or nw == 0:
        raise PansharpError(f"image {h}×{w} is smaller than one {block}×{block} Q2n block")
    x, y = _blocks(ref.double(), block, nh, nw), _blocks(fused.double(), block, nh, nw)  # (B, C, K, N)
    npx = block * block
    m = x.mean(-1, keepdim=True)
    s = x.std(-1, keepdim=True, correction=1)
    ok = (s > 0).all(1)[..., 0]  # (B, K): no constant real reference band
    s = torch.where(s > 0, s, torch.ones_like(s))
    x, y = (x - m) / s + 1, (y - m) / s + 1
    n = padded_bands(c)
    if n > c:
        ones = torch.ones(bsz, n - c, *x.shape[2:], dtype=x.dtype)
        x, y = torch.cat([x, ones], 1), torch.cat([y, ones], 1)
    x, y = x.permute(1, 0, 2, 3), y.permute(1, 0, 2, 3)  # (N, B, K, npx)
    mx, my = x.mean(-1), y.mean(-1)  # (N, B, K)
    cov = cd_mul(x, cd_conj(y)).mean(-1) - cd_mul(mx, cd_conj(my))
    norm_mx2, norm_my2 = (mx * mx).sum(0), (my * my).sum(0)
    var_sum = (x * x).sum(0).mean(-1) + (y * y).sum(0).mean(-1) - norm_mx2 - norm_my2
    var_sum = var_sum * npx / (npx - 1)  # sample (co)variances, as the toolbox; the factors cancel
    cov_norm = cov.norm(dim=0) * npx / (npx - 1)
    mean_bias = 2 * torch.sqrt(norm_mx2 * norm_my2) / (norm_mx2 + norm_my2)
    q = torch.where(var_sum > 1e-12 * (norm_mx2 + norm_my2), mean_bias * 2 * cov_norm / var_sum.clamp_min(1e-300),
                    mean_bias)
    if mask is not None:
        ok &= _blocks(mask.double()[:, None], block, nh, nw)[:, 0].amin(-1) > 0
    return torch.where(ok, q, torch.full_like(q, math.nan))


def q2n(ref: torch.Tensor, fused: torch.Tensor, block: int = 32, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean Q2n over the defined blocks, ``(B,)``; NaN when no block is defined. Higher is
    better, 1 when equal. Shapes as :func:`q2n_blocks`."""
    return torch.nanmean(q2n_blocks(ref, fused, block, mask), dim=-1)
