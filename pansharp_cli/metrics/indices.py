"""Quality metrics for pansharpening, with their conventions stated (``SPEC.md`` §6).

All metrics compute in float64 on [0, 1] data and return per-image values ``(B,)``. Shapes:
``fused``/``ref``: ``(B, C, H, W)``; ``ms``: ``(B, C, h, w)`` with ``H ≈ r·h``; ``pan``:
``(B, 1, H, W)``; ``pan_lr``: ``(B, 1, h, w)``, the pan degraded by its MTF and decimated.
Masks are bool, True where a pixel is valid, ``(B, 1, H, W)`` or ``(B, 1, h, w)``.

Two QNR families, which disagree and must not be mixed:

* **standard** (Alparone et al. 2008, the original-paper convention of Vivone's toolbox):
  ``Q_S`` = UIQI (Wang & Bovik 2002) averaged over non-overlapping S×S blocks, S = 32 at pan
  scale and S/r at MS scale; α = β = 1, p = q = 1. Blocks that do not fit whole are dropped;
  blocks holding an invalid pixel are skipped; a block where both images are constant has no
  defined Q and is skipped.
* **paper** (Wang & Davies 2024): Q = SSIM with an 11×11 Gaussian window, σ 1.5, data range 1,
  K1 = 0.01, K2 = 0.03 ("valid" windows only, as scikit-image after its border crop);
  α = 1, β = 1.5.

Reference metrics: PSNR (data range 1, over all bands and valid pixels), SSIM (the paper's
window, mean over bands), ERGAS ``100·(1/r)·sqrt(mean_c (RMSE_c/μ_c)²)`` with μ_c the
reference band mean, SAM (mean angle; degrees in ``sam``, radians in ``sam_rad``; pixels whose
spectrum has zero norm in either image are skipped), Q (UIQI on 32×32 blocks, mean over bands).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..errors import PansharpError, check_shape

QNR_BLOCK = 32
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1, SSIM_K2 = 0.01, 0.03


def _valid(mask: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    """``(B, 1, H, W)`` bool, all True when ``mask`` is None."""
    if mask is None:
        return torch.ones(like.shape[0], 1, *like.shape[-2:], dtype=torch.bool, device=like.device)
    return mask.bool()


# ---------------------------------------------------------------- UIQI on blocks


def uiqi_blocks(a: torch.Tensor, b: torch.Tensor, block: int,
                mask: torch.Tensor | None = None) -> torch.Tensor:
    """UIQI (Wang & Bovik 2002) of each non-overlapping ``block``×``block`` block.

    ``Q = 4 σ_ab μ_a μ_b / ((σ_a² + σ_b²)(μ_a² + μ_b²))`` (the N vs N−1 normalisation cancels).

    Args:
        a, b: ``(B, H, W)`` single-band images.
        block: block side in pixels.
        mask: optional ``(B, H, W)`` bool; a block with any invalid pixel is NaN.

    Returns:
        ``(B, H//block · W//block)`` float64; NaN for skipped blocks (both constant, invalid
        pixels, or zero mean energy). Pixels beyond the last whole block are ignored.
    """
    check_shape(a, ["B", "H", "W"], "a")
    check_shape(b, list(a.shape), "b")
    bsz, h, w = a.shape
    nh, nw = h // block, w // block
    if nh == 0 or nw == 0:
        raise PansharpError(f"image {h}×{w} is smaller than one {block}×{block} Q block")

    def blocks(t: torch.Tensor) -> torch.Tensor:
        t = t[:, : nh * block, : nw * block].reshape(bsz, nh, block, nw, block)
        return t.permute(0, 1, 3, 2, 4).reshape(bsz, nh * nw, block * block)

    xa, xb = blocks(a.double()), blocks(b.double())
    ma, mb = xa.mean(-1), xb.mean(-1)
    da, db = xa - ma[..., None], xb - mb[..., None]
    va, vb = (da * da).mean(-1), (db * db).mean(-1)
    cov = (da * db).mean(-1)
    num = 4 * cov * ma * mb
    den = (va + vb) * (ma * ma + mb * mb)
    q = torch.where(den > 0, num / den.clamp_min(1e-300), torch.full_like(num, math.nan))
    if mask is not None:
        ok = blocks(mask.double()).amin(-1) > 0
        q = torch.where(ok, q, torch.full_like(q, math.nan))
    return q


def q_blocks_mean(a: torch.Tensor, b: torch.Tensor, block: int,
                  mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean UIQI over the defined blocks, ``(B,)``; NaN when no block is defined."""
    return torch.nanmean(uiqi_blocks(a, b, block, mask), dim=-1)


# ---------------------------------------------------------------- SSIM


def _gauss_1d(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    r = SSIM_WINDOW // 2
    g = torch.exp(-(torch.arange(-r, r + 1, dtype=torch.float64) ** 2) / (2 * SSIM_SIGMA**2))
    return (g / g.sum()).to(dtype=dtype, device=device)


def _gauss_filter_valid(t: torch.Tensor) -> torch.Tensor:
    """Separable 11×11 Gaussian, "valid" windows only: ``(N, 1, H, W)`` → ``(N, 1, H−10, W−10)``."""
    g = _gauss_1d(t.dtype, t.device)
    if t.dtype != torch.float64 or t.requires_grad:
        return F.conv2d(F.conv2d(t, g.view(1, 1, 1, -1)), g.view(1, 1, -1, 1))
    # float64 metrics: shifted sums, in place. CPU conv2d has no float64 fast path and unfolds
    # its input (11 copies: 0.5 GB on one 512² tile of a 4-band image).
    n = SSIM_WINDOW
    h, w = t.shape[-2:]
    rows = g[0] * t[..., : w - n + 1]
    for k in range(1, n):
        rows.add_(t[..., k: k + w - n + 1], alpha=float(g[k]))
    out = g[0] * rows[..., : h - n + 1, :]
    for k in range(1, n):
        out.add_(rows[..., k: k + h - n + 1, :], alpha=float(g[k]))
    return out


def _ssim_maps(images: torch.Tensor, pairs: list[tuple[int, int]], dtype: torch.dtype | None) -> list[torch.Tensor]:
    """The SSIM map of each pair over the "valid" windows: ``(B, H−10, W−10)`` each."""
    check_shape(images, ["B", "N", "H", "W"], "images")
    if min(images.shape[-2:]) < SSIM_WINDOW:
        raise PansharpError(f"image {tuple(images.shape[-2:])} is smaller than the {SSIM_WINDOW}×{SSIM_WINDOW} SSIM window")
    x = images if dtype is None else images.to(dtype)
    b, n, h, w = x.shape
    used = sorted({i for p in pairs for i in p})
    cross = torch.stack([x[:, i] * x[:, j] for i, j in pairs], 1)
    stack = torch.cat([x[:, used], x[:, used] ** 2, cross], 1)  # (B, 2U + P, H, W)
    f = _gauss_filter_valid(stack.reshape(-1, 1, h, w)).reshape(b, stack.shape[1], h - SSIM_WINDOW + 1, -1)
    u = len(used)
    pos = {i: k for k, i in enumerate(used)}
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    maps = []
    for k, (i, j) in enumerate(pairs):
        mx, my = f[:, pos[i]], f[:, pos[j]]
        sxx, syy = f[:, u + pos[i]] - mx * mx, f[:, u + pos[j]] - my * my
        sxy = f[:, 2 * u + k] - mx * my
        maps.append(((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2)))
    return maps


def window_ok(mask: torch.Tensor, window: int) -> torch.Tensor:
    """``(B, H, W)`` bool → ``(B, H−window+1, W−window+1)``: True where the ``window``×``window``
    window starting there holds only valid pixels."""
    return -F.max_pool2d(-mask.double()[:, None], window, stride=1)[:, 0] > 0.5


def ssim_sums(images: torch.Tensor, pairs: list[tuple[int, int]], mask: torch.Tensor,
              dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of each pair's SSIM map over the windows that hold only valid pixels, and their count.

    Args:
        images: ``(B, N, H, W)``, data range 1; pairs: index pairs; mask: ``(B, H, W)`` bool.

    Returns:
        ``(sums (B, len(pairs)), count (B,))``; ``sums / count`` is :func:`ssim_pairs`. Sums of
        windows from several parts of a scene add up to the whole scene's.
    """
    ok = window_ok(mask, SSIM_WINDOW)
    maps = _ssim_maps(images, pairs, dtype)
    sums = torch.stack([torch.where(ok, m, torch.zeros_like(m)).flatten(1).sum(-1) for m in maps], -1)
    return sums, ok.flatten(1).sum(-1)


def ssim_pairs(images: torch.Tensor, pairs: list[tuple[int, int]],
               mask: torch.Tensor | None = None, dtype: torch.dtype | None = torch.float64) -> torch.Tensor:
    """SSIM of several pairs of images that share a grid, filtering each image's moments once.

    Args:
        images: ``(B, N, H, W)``, data range 1.
        pairs: index pairs ``(i, j)`` into the N images.
        mask: optional ``(B, H, W)`` bool.
        dtype: compute dtype (float64 for metrics; ``None`` keeps the input's, for losses).

    Returns:
        ``(B, len(pairs))``. Each entry equals :func:`ssim_single` of that pair. Differentiable.
    """
    if mask is None:
        return torch.stack([m.flatten(1).mean(-1) for m in _ssim_maps(images, pairs, dtype)], -1)
    sums, count = ssim_sums(images, pairs, mask, images.dtype if dtype is None else dtype)
    return torch.where(count[:, None] > 0, sums / count.clamp_min(1)[:, None], torch.full_like(sums, math.nan))


def ssim_single(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SSIM (Wang et al. 2004) of single-band images, mean over valid windows.

    Args:
        a, b: ``(B, H, W)``, data range 1; mask: optional ``(B, H, W)`` bool.

    Returns:
        ``(B,)`` float64.

    Convention: 11×11 Gaussian window, σ = 1.5, K1 = 0.01, K2 = 0.03, Gaussian-weighted
    (population) moments, only windows that lie inside the image (and, with a mask, hold only
    valid pixels). Equals ``skimage.metrics.structural_similarity(a, b, data_range=1,
    gaussian_weights=True, sigma=1.5, use_sample_covariance=False)``.
    """
    check_shape(a, ["B", "H", "W"], "a")
    check_shape(b, list(a.shape), "b")
    return ssim_pairs(torch.stack([a, b], 1), [(0, 1)], mask)[:, 0]


# ---------------------------------------------------------------- reference metrics


def _check_pair(x: torch.Tensor, ref: torch.Tensor) -> None:
    check_shape(x, ["B", "C", "H", "W"], "fused")
    check_shape(ref, list(x.shape), "reference")


def error_sums(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The partial sums of PSNR and ERGAS over the valid pixels of one part of an image:
    ``(B, 2C + 1)`` float64 ``[SSE_1 … SSE_C, Σref_1 … Σref_C, n]``; they add up over parts."""
    _check_pair(x, ref)
    m = _valid(mask, x).double()
    sse = (((x.double() - ref.double()) ** 2) * m).flatten(2).sum(-1)
    return torch.cat([sse, (ref.double() * m).flatten(2).sum(-1), m.flatten(1).sum(-1, keepdim=True)], -1)


def psnr_from_sums(s: torch.Tensor) -> torch.Tensor:
    """PSNR in dB from :func:`error_sums` ``(B, 2C+1)``: data range 1, MSE over all bands and
    valid pixels; ``inf`` when equal, NaN with no valid pixel. ``(B,)``."""
    c = (s.shape[-1] - 1) // 2
    n = s[..., -1]
    mse = s[..., :c].sum(-1) / (n * c)
    return torch.where(n > 0, torch.where(mse == 0, torch.full_like(mse, math.inf), -10 * torch.log10(mse)),
                       torch.full_like(mse, math.nan))


def ergas_from_sums(s: torch.Tensor, ratio: int) -> torch.Tensor:
    """ERGAS from :func:`error_sums`: ``100·(1/r)·sqrt(mean_c (RMSE_c / μ_c)²)`` (h/l = 1/r;
    μ_c = the reference mean); 0 when equal, NaN with no valid pixel. ``(B,)``."""
    c = (s.shape[-1] - 1) // 2
    n = s[..., -1:]
    rmse, mu = torch.sqrt(s[..., :c] / n), s[..., c:2 * c] / n
    out = 100.0 / ratio * torch.sqrt(((rmse / mu) ** 2).mean(-1))
    return torch.where(n[..., 0] > 0, out, torch.full_like(out, math.nan))


def psnr(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """PSNR in dB (see :func:`psnr_from_sums`) of a whole image. ``(B,)``."""
    return psnr_from_sums(error_sums(x, ref, mask))


def ssim(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SSIM per band (see :func:`ssim_single`), mean over bands. ``(B,)``."""
    _check_pair(x, ref)
    m = None if mask is None else mask[:, 0]
    return torch.stack([ssim_single(x[:, c], ref[:, c], m) for c in range(x.shape[1])], -1).mean(-1)


def ergas(x: torch.Tensor, ref: torch.Tensor, ratio: int, mask: torch.Tensor | None = None) -> torch.Tensor:
    """ERGAS (see :func:`ergas_from_sums`) of a whole image; lower is better. ``(B,)``."""
    return ergas_from_sums(error_sums(x, ref, mask), ratio)


def angle_sums(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The partial sums of SAM over one part of an image: ``(B, 3)`` float64 ``[Σ angle
    (radians), pixels counted, valid pixels skipped for a zero spectrum]``; they add up over parts.

    Convention: angle ``arccos(<x, ref> / (|x| |ref|))`` per pixel, clipped to [0, π]; pixels
    where either spectrum has zero norm (or that are masked) are skipped.
    """
    _check_pair(x, ref)
    a, b = x.double(), ref.double()
    dot = (a * b).sum(1)
    norms = a.norm(dim=1) * b.norm(dim=1)
    valid = _valid(mask, x)[:, 0]
    ok = (norms > 0) & valid
    cos = torch.where(ok, dot / norms.clamp_min(1e-300), torch.ones_like(dot)).clamp(-1, 1)
    ang = torch.where(ok, torch.arccos(cos), torch.zeros_like(cos))
    return torch.stack([ang.flatten(1).sum(-1), ok.flatten(1).sum(-1).double(),
                        (valid & ~ok).flatten(1).sum(-1).double()], -1)


def sam_rad_from_sums(s: torch.Tensor) -> torch.Tensor:
    """Mean spectral angle in **radians** from :func:`angle_sums` ``(B, 3)``; NaN when no pixel
    was counted. ``(B,)``."""
    n = s[..., 1]
    return torch.where(n > 0, s[..., 0] / n.clamp_min(1), torch.full_like(n, math.nan))


def sam_rad(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean spectral angle in **radians** of a whole image (see :func:`angle_sums`). ``(B,)``."""
    return sam_rad_from_sums(angle_sums(x, ref, mask))


def sam(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean spectral angle in **degrees** (see :func:`sam_rad`). ``(B,)``."""
    return torch.rad2deg(sam_rad(x, ref, mask))


def q_ref(x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor | None = None,
          block: int = QNR_BLOCK) -> torch.Tensor:
    """UIQI of each band against the reference on ``block``-sized blocks, mean over bands. ``(B,)``."""
    _check_pair(x, ref)
    m = None if mask is None else mask[:, 0]
    return torch.stack([q_blocks_mean(x[:, c], ref[:, c], block, m) for c in range(x.shape[1])], -1).mean(-1)


# ---------------------------------------------------------------- no-reference metrics


QFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]


def _q_standard(scale: int) -> QFn:
    return lambda a, b, m: q_blocks_mean(a, b, scale, m)


def _mask2(mask: torch.Tensor | None) -> torch.Tensor | None:
    return None if mask is None else mask[:, 0]


def _d_lambda(fused: torch.Tensor, ms: torch.Tensor, q_hr: QFn, q_lr: QFn, p: float,
              mask_hr: torch.Tensor | None, mask_lr: torch.Tensor | None) -> torch.Tensor:
    c = check_shape(fused, ["B", "C", "H", "W"], "fused")["C"]
    check_shape(ms, [fused.shape[0], c, "h", "w"], "ms")
    if c < 2:
        raise PansharpError("D_lambda needs at least two bands")
    mh, ml = _mask2(mask_hr), _mask2(mask_lr)
    pairs = [(i, j) for i in range(c) for j in range(i + 1, c)]
    return distortion(torch.stack([q_hr(fused[:, i], fused[:, j], mh) for i, j in pairs], -1),
                      torch.stack([q_lr(ms[:, i], ms[:, j], ml) for i, j in pairs], -1), p)


def _d_s(fused: torch.Tensor, ms: torch.Tensor, pan: torch.Tensor, pan_lr: torch.Tensor,
         q_hr: QFn, q_lr: QFn, q_exp: float,
         mask_hr: torch.Tensor | None, mask_lr: torch.Tensor | None) -> torch.Tensor:
    c = check_shape(fused, ["B", "C", "H", "W"], "fused")["C"]
    check_shape(pan, [fused.shape[0], 1, fused.shape[2], fused.shape[3]], "pan")
    check_shape(ms, [fused.shape[0], c, "h", "w"], "ms")
    check_shape(pan_lr, [fused.shape[0], 1, ms.shape[2], ms.shape[3]], "pan_lr")
    mh, ml = _mask2(mask_hr), _mask2(mask_lr)
    return distortion(torch.stack([q_hr(fused[:, i], pan[:, 0], mh) for i in range(c)], -1),
                      torch.stack([q_lr(ms[:, i], pan_lr[:, 0], ml) for i in range(c)], -1), q_exp)


def distortion(q_hr: torch.Tensor, q_lr: torch.Tensor, p: float = 1.0) -> torch.Tensor:
    """A QNR-family distortion from the similarities of the band pairs (D_λ) or of each band
    with the pan (D_s) at both scales, ``(..., K)`` each: ``(mean_k |q_hr − q_lr|^p)^(1/p)``, ``(...)``."""
    return ((q_hr - q_lr).abs() ** p).mean(-1) ** (1.0 / p)


def _combine(d_l: torch.Tensor, d_s: torch.Tensor, alpha: float, beta: float) -> torch.Tensor:
    # A distortion above 1 (possible with SSIM, which reaches −1) would give a negative base:
    # clamp at 0 so that QNR stays in [0, 1].
    return (1 - d_l).clamp_min(0) ** alpha * (1 - d_s).clamp_min(0) ** beta


def d_lambda(fused: torch.Tensor, ms: torch.Tensor, ratio: int, mask_hr=None, mask_lr=None,
             block: int = QNR_BLOCK) -> torch.Tensor:
    """Standard spectral distortion ``mean_{c<c'} |Q_S(x̂_c, x̂_c') − Q_{S/r}(y_c, y_c')|`` (p = 1). ``(B,)``."""
    return _d_lambda(fused, ms, _q_standard(block), _q_standard(block // ratio), 1.0, mask_hr, mask_lr)


def d_s(fused: torch.Tensor, ms: torch.Tensor, pan: torch.Tensor, pan_lr: torch.Tensor, ratio: int,
        mask_hr=None, mask_lr=None, block: int = QNR_BLOCK) -> torch.Tensor:
    """Standard spatial distortion ``mean_c |Q_S(x̂_c, P) − Q_{S/r}(y_c, P_LR)|`` (q = 1). ``(B,)``."""
    return _d_s(fused, ms, pan, pan_lr, _q_standard(block), _q_standard(block // ratio), 1.0, mask_hr, mask_lr)


def qnr(d_l: torch.Tensor, d_sp: torch.Tensor, alpha: float = 1.0, beta: float = 1.0) -> torch.Tensor:
    """``QNR = (1 − D_λ)^α (1 − D_s)^β``; standard α = β = 1. Higher is better, 1 at best."""
    return _combine(d_l, d_sp, alpha, beta)


def d_lambda_paper(fused: torch.Tensor, ms: torch.Tensor, mask_hr=None, mask_lr=None,
                   dtype: torch.dtype | None = torch.float64) -> torch.Tensor:
    """The paper's spectral distortion with Q = SSIM (p = 1):
    ``mean_{c<c'} |SSIM(x̂_c, x̂_c') − SSIM(y_c, y_c')|``. ``(B,)``."""
    c = check_shape(fused, ["B", "C", "H", "W"], "fused")["C"]
    check_shape(ms, [fused.shape[0], c, "h", "w"], "ms")
    if c < 2:
        raise PansharpError("D_lambda needs at least two bands")
    pairs = [(i, j) for i in range(c) for j in range(i + 1, c)]
    hr = ssim_pairs(fused, pairs, _mask2(mask_hr), dtype)
    lr = ssim_pairs(ms, pairs, _mask2(mask_lr), dtype)
    return (hr - lr).abs().mean(-1)


def d_s_paper(fused: torch.Tensor, ms: torch.Tensor, pan: torch.Tensor, pan_lr: torch.Tensor,
              mask_hr=None, mask_lr=None, dtype: torch.dtype | None = torch.float64) -> torch.Tensor:
    """The paper's spatial distortion with Q = SSIM (q = 1):
    ``mean_c |SSIM(x̂_c, P) − SSIM(y_c, P_LR)|``. ``(B,)``."""
    c = check_shape(fused, ["B", "C", "H", "W"], "fused")["C"]
    check_shape(pan, [fused.shape[0], 1, fused.shape[2], fused.shape[3]], "pan")
    check_shape(ms, [fused.shape[0], c, "h", "w"], "ms")
    check_shape(pan_lr, [fused.shape[0], 1, ms.shape[2], ms.shape[3]], "pan_lr")
    pairs = [(i, c) for i in range(c)]
    hr = ssim_pairs(torch.cat([fused, pan], 1), pairs, _mask2(mask_hr), dtype)
    lr = ssim_pairs(torch.cat([ms, pan_lr], 1), pairs, _mask2(mask_lr), dtype)
    return (hr - lr).abs().mean(-1)


def qnr_paper(d_l: torch.Tensor, d_sp: torch.Tensor) -> torch.Tensor:
    """The paper's ``QNR = (1 − D_λ)(1 − D_s)^1.5`` on SSIM-based distortions."""
    return _combine(d_l, d_sp, 1.0, 1.5)


# ---------------------------------------------------------------- one signature for all


@dataclass(frozen=True)
class MetricInputs:
    """What a fused image is judged against. Shapes in the module docstring."""

    ms: torch.Tensor
    pan: torch.Tensor
    pan_lr: torch.Tensor
    ratio: int
    ref: torch.Tensor | None = None
    mask_hr: torch.Tensor | None = None
    mask_lr: torch.Tensor | None = None


@dataclass(frozen=True)
class Metric:
    """A named metric: ``fn(fused, inputs) -> (B,)``."""

    fn: Callable[[torch.Tensor, MetricInputs], torch.Tensor]
    higher_is_better: bool
    needs_reference: bool
    convention: str


def _ref(fn, with_ratio: bool = False):
    def run(x: torch.Tensor, d: MetricInputs) -> torch.Tensor:
        if d.ref is None:
            raise PansharpError("this metric needs a reference image")
        if with_ratio:
            return fn(x, d.ref, d.ratio, d.mask_hr)
        return fn(x, d.ref, d.mask_hr)
    return run


METRICS: dict[str, Metric] = {
    "psnr": Metric(_ref(psnr), True, True, "dB, data range 1, MSE over all bands"),
    "ssim": Metric(_ref(ssim), True, True, "Gaussian 11x11 window, sigma 1.5, mean over bands"),
    "ergas": Metric(_ref(ergas, with_ratio=True), False, True, "100*(1/ratio)*sqrt(mean_c (RMSE_c/mean_c)^2)"),
    "sam": Metric(_ref(sam), False, True, "degrees, zero-norm pixels skipped"),
    "sam_rad": Metric(_ref(sam_rad), False, True, "radians, zero-norm pixels skipped"),
    "q": Metric(_ref(q_ref), True, True, "UIQI on non-overlapping 32x32 blocks, mean over bands"),
    "d_lambda": Metric(lambda x, d: d_lambda(x, d.ms, d.ratio, d.mask_hr, d.mask_lr), False, False,
                       "standard: UIQI on 32x32 blocks (pan scale) / 32/ratio (MS scale), p=1"),
    "d_s": Metric(lambda x, d: d_s(x, d.ms, d.pan, d.pan_lr, d.ratio, d.mask_hr, d.mask_lr), False, False,
                  "standard: UIQI blocks, pan_LR = pan degraded by the pan MTF and decimated, q=1"),
    "qnr": Metric(lambda x, d: qnr(d_lambda(x, d.ms, d.ratio, d.mask_hr, d.mask_lr),
                                   d_s(x, d.ms, d.pan, d.pan_lr, d.ratio, d.mask_hr, d.mask_lr)),
                  True, False, "standard (Alparone 2008): alpha=beta=1 on UIQI-block distortions"),
    "d_lambda_paper": Metric(lambda x, d: d_lambda_paper(x, d.ms, d.mask_hr, d.mask_lr), False, False,
                             "paper: Q=SSIM (Gaussian 11, sigma 1.5), p=1"),
    "d_s_paper": Metric(lambda x, d: d_s_paper(x, d.ms, d.pan, d.pan_lr, d.mask_hr, d.mask_lr), False, False,
                        "paper: Q=SSIM against pan and pan_LR, q=1"),
    "qnr_paper": Metric(lambda x, d: qnr_paper(d_lambda_paper(x, d.ms, d.mask_hr, d.mask_lr),
                                               d_s_paper(x, d.ms, d.pan, d.pan_lr, d.mask_hr, d.mask_lr)),
                        True, False, "paper (Wang & Davies 2024): alpha=1, beta=1.5 on SSIM distortions"),
}

REFERENCE_METRICS = tuple(k for k, m in METRICS.items() if m.needs_reference)
NO_REFERENCE_METRICS = tuple(k for k, m in METRICS.items() if not m.needs_reference)


def evaluate(fused: torch.Tensor, inputs: MetricInputs, names: tuple[str, ...] | None = None) -> dict[str, torch.Tensor]:
    """Compute the named metrics (default: every one that applies), each ``(B,)`` float64.

    Reference metrics are computed only when ``inputs.ref`` is given. The QNR family reuses
    its distortions instead of computing them twice.
    """
    if names is None:
        names = NO_REFERENCE_METRICS + (REFERENCE_METRICS if inputs.ref is not None else ())
    out: dict[str, torch.Tensor] = {}
    d = inputs
    for name in names:
        if name not in METRICS:
            raise PansharpError(f"unknown metric {name!r}; choose from {', '.join(METRICS)}")
        if name == "qnr" and "d_lambda" in out and "d_s" in out:
            out[name] = qnr(out["d_lambda"], out["d_s"])
        elif name == "qnr_paper" and "d_lambda_paper" in out and "d_s_paper" in out:
            out[name] = qnr_paper(out["d_lambda_paper"], out["d_s_paper"])
        else:
            out[name] = METRICS[name].fn(fused, d)
    return out


# Metrics computed together: a QNR and its two distortions stand or fall as one.
QNR_GROUPS = (("d_lambda", "d_s", "qnr"), ("d_lambda_paper", "d_s_paper", "qnr_paper"))


def evaluate_what_fits(fused: torch.Tensor, inputs: MetricInputs) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Every applicable metric (:func:`evaluate`), group by group, leaving out those the image
    is too small for (a Q block, the SSIM window) instead of failing.

    Returns ``(values, notes)``: each value ``(B,)`` float64 (NaN where left out), and one note
    per group left out saying why.
    """
    groups = list(QNR_GROUPS) + ([(name,) for name in REFERENCE_METRICS] if inputs.ref is not None else [])
    values: dict[str, torch.Tensor] = {}
    notes = []
    for group in groups:
        try:
            values.update(evaluate(fused, inputs, group))
        except PansharpError as e:  # e.g. a tile smaller than a Q block or the SSIM window
            values.update({name: torch.full((fused.shape[0],), math.nan, dtype=torch.float64) for name in group})
            notes.append(f"{', '.join(group)} not computed: {e}")
    return values, notes
