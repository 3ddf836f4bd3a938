"""The current assessment set beyond the classic QNR (``SPEC.md`` §6b), as pure functions.

Each metric comes in two forms: a ``*_sums`` function returning the partial sums of one part
of a scene (they add up over parts, which is how :mod:`metrics.tiled` scores a scene window by
window), and a whole-image function returning ``(B,)`` float64. Data are on [0, 1] in float64.
Shapes: ``fused``/``ref``: ``(B, C, H, W)``; ``pan``: ``(B, 1, H, W)``; ``mask``: ``(B, H, W)``
bool, True where valid.

* **SCC** (Zhou et al. 1998): per band, the correlation coefficient between the fused and the
  reference bands after the 3×3 Laplacian high-pass ``[[-1,-1,-1],[-1,8,-1],[-1,-1,-1]]``
  ("valid" positions only: the 3×3 support inside the image and valid); mean over bands.
  (Vivone's toolbox SCC uses a Sobel gradient magnitude and an uncentred correlation instead.)
* **D_S^R** (Alparone et al. 2018): ``1 − R²`` of the least-squares regression of the pan on
  the fused bands plus a constant, over all valid pixels.
* **D_ρ** (Scarpa & Ciotola 2022): ``mean_{b, windows} 1 − clip(ρ(x̂_b, P), −1, 1)``, ρ the
  correlation coefficient (population moments) on every ``r×r`` window (stride 1) inside the
  image whose pixels are all valid. A window where either image is constant has no ρ: it is
  skipped and counted (their toolbox adds ``1e-20`` to the denominator, counting it as ρ = 0).
* **D_ρ, Scarpa and Ciotola's code** (:func:`d_rho_sc`; their Python and MATLAB toolboxes'
  ``D_rho`` with ``half_width = ⌈r/2⌉``): ``w = ⌈r/2⌉``, windows of ``2w × 2w`` covering rows
  and columns ``[i − w + 1, i + w]`` of pixel ``i``, zero padding outside the image. Two steps:
  each pixel minus the mean of its own window, ``x_c = x − μ_x`` (zero outside the image); then
  ``ρ = Σ x_c y_c / (√(max(Σ x_c², ε) · max(Σ y_c², ε)) + ε)`` over the same windows, ε = 1e-20
  (so a constant window has ρ = 0). ``D_ρ = mean over all pixels and bands of 1 − clip(ρ, −1, 1)``.
  Both their codes clip at −1, not at 0.
* Local correlation for the reprojection phase (:func:`local_corr_sums`): the same ρ on
  ``w×w`` windows.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..errors import PansharpError, check_shape
from .indices import window_ok

LAPLACIAN = torch.tensor([[-1.0, -1.0, -1.0], [-1.0, 8.0, -1.0], [-1.0, -1.0, -1.0]], dtype=torch.float64)
VAR_FLOOR = 1e-12  # a window's variance at or below this (in [0, 1] units²) counts as constant


def _all_true(x: torch.Tensor) -> torch.Tensor:
    return torch.ones(x.shape[0], *x.shape[-2:], dtype=torch.bool)


# ---------------------------------------------------------------- local correlation


def local_corr_sums(a: torch.Tensor, b: torch.Tensor, window: int, mask: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Correlation coefficient of ``a`` and ``b`` on every ``window``×``window`` window (stride 1).

    Args:
        a: ``(B, C, H, W)``; b: ``(B, C|1, H, W)`` (a single band is shared by every band of a).
        window: side in pixels; mask: optional ``(B, H, W)``.

    Returns:
        ``(rho_sum, one_minus_rho_sum, count, constant)``, each ``(B, C)``: the sums of
        ``clip(ρ, −1, 1)`` and of ``1 − clip(ρ, −1, 1)`` over the windows whose pixels are all
        valid and where neither image is constant, their count, and the count of valid windows
        skipped as constant.
    """
    check_shape(a, ["B", "C", "H", "W"], "a")
    if min(a.shape[-2:]) < window:
        raise PansharpError(f"image {tuple(a.shape[-2:])} is smaller than the {window}×{window} window")
    x, y = a.double(), b.double().expand_as(a)

    def box(t: torch.Tensor) -> torch.Tensor:
        return F.avg_pool2d(t, window, stride=1)

    mx, my = box(x), box(y)
    vx, vy = box(x * x) - mx * mx, box(y * y) - my * my
    cov = box(x * y) - mx * my
    ok = window_ok(mask if mask is not None else _all_true(a), window)[:, None]  # (B, 1, h, w)
    defined = ok & (vx > VAR_FLOOR) & (vy > VAR_FLOOR)
    rho = (cov / torch.sqrt((vx * vy).clamp_min(1e-300))).clamp(-1, 1)
    zero = torch.zeros_like(rho)
    rho_sum = torch.where(defined, rho, zero).flatten(2).sum(-1)
    d_sum = torch.where(defined, 1 - rho, zero).flatten(2).sum(-1)
    count = defined.flatten(2).sum(-1).double()
    constant = (ok & ~defined).flatten(2).sum(-1).double()
    return rho_sum, d_sum, count, constant


SC_EPS = 1e-20  # Scarpa and Ciotola's floor and denominator offset (their code's ``ep``)


def sc_margins(ratio: int) -> tuple[int, int]:
    """``(before, after)``: the rows (and columns) :func:`sc_rho` needs before and after the
    pixels it scores, ``(2w − 2, 2w)`` with ``w = ⌈ratio/2⌉``."""
    w = math.ceil(ratio / 2)
    return 2 * w - 2, 2 * w


def sc_rho(a: torch.Tensor, b: torch.Tensor, ratio: int, inside: torch.Tensor) -> torch.Tensor:
    """Scarpa and Ciotola's local correlation (module docstring) of every band of ``a`` with ``b``.

    Args:
        a: ``(B, C, H, W)``; b: ``(B, 1, H, W)``; inside: ``(B, H, W)`` bool, the pixels that are
            data; the others count as zeros (their zero padding). ``H, W`` include the margins of
            :func:`sc_margins`.

    Returns:
        ``(B, C, H − 4w + 2, W − 4w + 2)`` float64: ρ of the pixels ``[2w − 2, H − 2w)`` (rows and
        columns), not clipped.
    """
    w = math.ceil(ratio / 2)
    side = 2 * w
    if min(a.shape[-2:]) < 2 * side - 1:
        raise PansharpError(f"image {tuple(a.shape[-2:])} is smaller than the margins of Scarpa and Ciotola's D_rho")
    m = inside[:, None].double()
    x, y = a.double() * m, b.double() * m

    def box(t: torch.Tensor) -> torch.Tensor:  # the sum over each window, index k: rows [k, k + side)
        return F.avg_pool2d(t, side, stride=1) * (side * side)

    def centred(t: torch.Tensor) -> torch.Tensor:  # pixels [w − 1, H − w): minus their window's mean
        return (t[..., w - 1: t.shape[-2] - w, w - 1: t.shape[-1] - w] - box(t) / (side * side)) * core
    core = m[..., w - 1: m.shape[-2] - w, w - 1: m.shape[-1] - w]
    xc, yc = centred(x), centred(y)
    sxx, syy = box(xc * xc).clamp_min(SC_EPS), box(yc * yc).clamp_min(SC_EPS)
    return box(xc * yc) / (torch.sqrt(sxx * syy) + SC_EPS)


def d_rho_sc(fused: torch.Tensor, pan: torch.Tensor, ratio: int, mask: torch.Tensor | None = None) -> torch.Tensor:
    """D_ρ as Scarpa and Ciotola's code computes it (module docstring), ``(B,)``: zero padding at
    the border; with ``mask``, invalid pixels count as zeros too and are not scored."""
    check_shape(pan, [fused.shape[0], 1, fused.shape[2], fused.shape[3]], "pan")
    before, after = sc_margins(ratio)
    valid = mask if mask is not None else _all_true(fused)

    def pad(t: torch.Tensor) -> torch.Tensor:
        return F.pad(t, (before, after, before, after))
    rho = sc_rho(pad(fused), pad(pan), ratio, pad(valid[:, None].double())[:, 0] > 0)
    d = torch.where(valid[:, None], 1 - rho.clamp(-1, 1), torch.zeros_like(rho)).flatten(1).sum(-1)
    n = valid.flatten(1).sum(-1).double() * fused.shape[1]
    return torch.where(n > 0, d / n.clamp_min(1), torch.full_like(n, math.nan))


def d_rho(fused: torch.Tensor, pan: torch.Tensor, ratio: int, mask: torch.Tensor | None = None) -> torch.Tensor:
    """D_ρ (module docstring) on ``ratio``×``ratio`` windows, ``(B,)``. Lower is better, 0 at best."""
    check_shape(pan, [fused.shape[0], 1, fused.shape[2], fused.shape[3]], "pan")
    _, d_sum, count, _ = local_corr_sums(fused, pan, ratio, mask)
    n = count.sum(-1)
    return torch.where(n > 0, d_sum.sum(-1) / n.clamp_min(1), torch.full_like(n, math.nan))


# ---------------------------------------------------------------- SCC


def scc_sums(fused: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Moments of the Laplacian-filtered bands at the "valid" positions.

    Args:
        fused, ref: ``(B, C, H, W)``; mask: optional ``(B, H, W)``.

    Returns:
        ``(B, C, 6)``: ``n, Σa, Σb, Σa², Σb², Σab`` with ``a``, ``b`` the filtered fused and
        reference bands at the centres of the 3×3 windows inside the image and valid.
        The outputs are ``(H−2)×(W−2)`` positions: the centre ``(i+1, j+1)`` of window ``(i, j)``.
    """
    check_shape(fused, ["B", "C", "H", "W"], "fused")
    check_shape(ref, list(fused.shape), "ref")
    c = fused.shape[1]
    k = LAPLACIAN.view(1, 1, 3, 3).expand(c, 1, 3, 3)
    a = F.conv2d(fused.double(), k, groups=c)
    b = F.conv2d(ref.double(), k, groups=c)
    ok = window_ok(mask if mask is not None else _all_true(fused), 3)[:, None].double()
    a, b = a * ok, b * ok
    n = ok.flatten(2).sum(-1).expand(-1, c)
    return torch.stack([n, a.flatten(2).sum(-1), b.flatten(2).sum(-1), (a * a).flatten(2).sum(-1),
                        (b * b).flatten(2).sum(-1), (a * b).flatten(2).sum(-1)], -1)


def scc_from_sums(s: torch.Tensor) -> torch.Tensor:
    """``(B, C, 6)`` sums of :func:`scc_sums` → SCC ``(B,)``: the mean over bands of the
    correlation coefficient; NaN where a filtered band is constant."""
    n, sa, sb, saa, sbb, sab = s.unbind(-1)
    n = n.clamp_min(1)
    cov = sab / n - sa * sb / (n * n)
    va, vb = saa / n - (sa / n) ** 2, sbb / n - (sb / n) ** 2
    rho = torch.where((va > 0) & (vb > 0), cov / torch.sqrt((va * vb).clamp_min(1e-300)),
                      torch.full_like(cov, math.nan))
    return rho.mean(-1)


def scc(fused: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SCC (module docstring), ``(B,)``. Higher is better, 1 at best."""
    return scc_from_sums(scc_sums(fused, ref, mask))


# ---------------------------------------------------------------- D_S^R


def regression_sums(fused: torch.Tensor, pan: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sums for the least-squares regression of the pan on the fused bands plus a constant.

    Returns ``(B, C+2, C+2)``: the Gram matrix of ``[x̂_1 … x̂_C, 1, P]`` over the valid pixels
    (its last row holds ``Xᵀ P`` and ``Σ P²``; entry ``[C, C]`` is the pixel count).
    """
    check_shape(fused, ["B", "C", "H", "W"], "fused")
    check_shape(pan, [fused.shape[0], 1, fused.shape[2], fused.shape[3]], "pan")
    m = (mask if mask is not None else _all_true(fused)).double()[:, None]
    z = torch.cat([fused.double(), torch.ones_like(pan, dtype=torch.float64), pan.double()], 1) * m
    z = z.flatten(2)  # (B, C+2, N)
    return z @ z.transpose(1, 2)


def d_s_r_from_sums(g: torch.Tensor, intercept: bool = True) -> torch.Tensor:
    """``(B, C+2, C+2)`` of :func:`regression_sums` → ``D_S^R = 1 − R²`` ``(B,)``; NaN when the pan
    is constant or no pixel is valid. ``intercept=False``: the fit without the constant, as in
    Scarpa and Ciotola's code (R² still against the pan's variance about its mean)."""
    out = []
    for gi in g:
        k = gi.shape[0] - 1
        xtx, xty, yty = gi[:k, :k], gi[:k, k], gi[k, k]
        n, sy = gi[k - 1, k - 1], gi[k - 1, k]
        sst = yty - sy * sy / n if n > 0 else torch.tensor(0.0, dtype=torch.float64)
        if n <= 0 or sst <= 0:
            out.append(torch.tensor(math.nan, dtype=torch.float64))
            continue
        if not intercept:  # drop the constant column: beta for the fused bands alone
            xtx, xty = xtx[: k - 1, : k - 1], xty[: k - 1]
        beta = torch.linalg.lstsq(xtx, xty[:, None], driver="gelsd").solution[:, 0]
        sse = (yty - 2 * beta @ xty + beta @ xtx @ beta).clamp_min(0)
        out.append((sse / sst).clamp(0, 1))
    return torch.stack(out)


def d_s_r(fused: torch.Tensor, pan: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """D_S^R (module docstring), ``(B,)``. Lower is better, 0 when the pan is an affine
    combination of the fused bands."""
    return d_s_r_from_sums(regression_sums(fused, pan, mask))


# ---------------------------------------------------------------- through the MTF: Khan and reprojection


def degrade_at(fused: torch.Tensor, kernel: torch.Tensor, ratio: int, phases: list[tuple[int, int]] | None = None,
               padding: str = "reflect") -> torch.Tensor:
    """The fused image through the MS MTF, decimated at a phase per band.

    Args:
        fused: ``(B, C, H, W)``; kernel: ``(C|1, k, k)``; phases: ``(row, col)`` in ``[0, r)²``
            per band (default ``(0, 0)``, the index-0 decimation of :func:`physics.a_sr`).

    Returns:
        ``(B, C, ceil(H/r), ceil(W/r))``: band ``b`` keeps pixels ``(r·i + row_b, r·j + col_b)``
        of the blurred image; a position past the last row or column takes the padding rule.
    """
    from ..physics.operators import blur_valid

    c = check_shape(fused, ["B", "C", "H", "W"], "fused")["C"]
    phases = phases or [(0, 0)] * c
    p = kernel.shape[-1] // 2
    h, w = fused.shape[-2:]
    hh, ww = -(-h // ratio), -(-w // ratio)
    rows = extend_index(torch.arange(-p, ratio * hh + ratio + p), h, padding)
    cols = extend_index(torch.arange(-p, ratio * ww + ratio + p), w, padding)
    blurred = blur_valid(fused.double()[..., rows, :][..., cols], kernel.double())
    return decimate_at(blurred, ratio, phases, hh, ww)


def decimate_at(blurred: torch.Tensor, ratio: int, phases: list[tuple[int, int]], n: int, m: int,
                start: int = 0) -> torch.Tensor:
    """Band ``b`` of ``blurred (B, C, A, A')`` at rows ``start + row_b + r·i`` (``i < n``) and
    columns ``start + col_b + r·j`` (``j < m``): ``(B, C, n, m)``. The decimation of
    :func:`degrade_at`, and of :mod:`metrics.tiled` on a tile read with its halo (at most the
    samples the image holds: :func:`tiling.grid.sample_at`)."""
    from ..tiling.grid import sample_at

    def held(want: int, size: int, first: int) -> int:  # samples first, first + r, ... below size
        return min(want, max(0, -(-(size - first) // ratio)))

    A, B = blurred.shape[-2:]
    out = []
    for b, (py, px) in enumerate(phases):
        y0, x0 = start + py, start + px
        out.append(sample_at(blurred[:, b], ratio, (y0, x0), held(n, A, y0), held(m, B, x0)))
    return torch.stack(out, 1)


def extend_index(idx: torch.Tensor, n: int, padding: str) -> torch.Tensor:
    """Source index of each (possibly outside) position under the padding rule: ``reflect``
    mirrors about the edge pixel (as ``torch.nn.functional.pad``), ``circular`` wraps;
    positions beyond one reflection are clamped (no in-image output of a kernel narrower than
    the image depends on them)."""
    if padding == "circular":
        return idx % n
    i = idx.abs()
    i = torch.where(i > n - 1, 2 * (n - 1) - i, i)
    return i.clamp(0, n - 1)


def khan_d_lambda(fused: torch.Tensor, ms: torch.Tensor, kernel: torch.Tensor, ratio: int, block: int,
                  padding: str = "reflect", mask_lr: torch.Tensor | None = None) -> torch.Tensor:
    """Khan's spectral distortion ``D_λ^(K) = 1 − Q2n(y_ms, (k * x̂)↓r)`` (Khan et al. 2009), ``(B,)``.

    Convention: the MS MTF ``kernel`` per band, decimation at phase (0, 0) (the tool's forward
    model), Q2n on ``block``×``block`` blocks at the MS scale with the MS as the reference.
    """
    from .q2n import q2n

    return 1 - q2n(ms, degrade_at(fused, kernel, ratio, None, padding), block, mask_lr)


def reprojection_phases(ms: torch.Tensor, pan: torch.Tensor, kernel: torch.Tensor, ratio: int, window: int = 4,
                        padding: str = "reflect", mask_lr: torch.Tensor | None = None) -> list[tuple[int, int]]:
    """Per band, the phase ``(row, col) ∈ [0, r)²`` where the pan, through band b's MTF and
    decimated there, has the highest mean local correlation (``window``×``window``) with MS
    band b (Scarpa & Ciotola 2022). Ties go to the first phase in row-major order.
    Args: ``ms (1, C, h, w)``, ``pan (1, 1, H, W)``, ``kernel (C, k, k)``."""
    c = ms.shape[1]
    rho = torch.zeros(c, ratio, ratio, dtype=torch.float64)
    cnt = torch.zeros(c, ratio, ratio, dtype=torch.float64)
    for py in range(ratio):
        for px in range(ratio):
            lr = degrade_at(pan.expand(-1, c, -1, -1), kernel, ratio, [(py, px)] * c, padding)
            rho_sum, _, count, _ = local_corr_sums(ms, lr[..., : ms.shape[2], : ms.shape[3]], window, mask_lr)
            rho[:, py, px], cnt[:, py, px] = rho_sum[0], count[0]
    return best_phases(rho.numpy(), cnt.numpy(), ratio)


def best_phases(rho_sum, count, ratio: int) -> list[tuple[int, int]]:
    """Per band, the phase of highest mean local correlation from ``rho_sum`` and ``count``
    ``(C, r, r)`` (numpy, sums over windows at each phase): row-major first on ties, ``(0, 0)``
    when no window was defined at any phase."""
    import numpy as np

    mean = np.where(count > 0, rho_sum / np.maximum(count, 1), -np.inf).reshape(rho_sum.shape[0], -1)
    best = [int(np.argmax(m)) if np.isfinite(m).any() else 0 for m in mean]
    return [(b // ratio, b % ratio) for b in best]
