"""Forward physics of pansharpening: blur, decimation, ``A_SR`` and their exact adjoints, Poisson noise
(the MTF model: :mod:`physics.kernels`; the SRF: :mod:`physics.spectral`).

Pure functions on ``torch`` tensors (``SPEC.md`` §1). Shapes: ``x`` is the HR multispectral
image ``(B, C, H, W)``, ``y_ms = A_SR x`` is ``(B, C, h, w)`` with ``h = ceil(H / r)``.

Convention: decimation keeps every r-th pixel **starting at index 0**, so LR pixel ``i`` is
centred on HR pixel ``r·i``: the ``center`` grid of :mod:`tiling.grid`, where the grid convention
lives (the interpolation partner is :func:`pansharp_cli.physics.resample.upsample`).
Blur is a correlation with a normalised, symmetric kernel over a padded image; ``padding`` is a
named choice: ``"reflect"`` (default, for real tiles; mirrors about the edge pixel, no repeat) or
``"circular"`` (the authors' code).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..choices import PADDINGS
from ..errors import PansharpError, check_shape
from ..tiling.grid import Grid, separable_at_centres


def _pad(x: torch.Tensor, p: int, padding: str) -> torch.Tensor:
    h, w = x.shape[-2:]
    if padding == "reflect" and p >= min(h, w):
        raise PansharpError(f"image {h}×{w} is too small for reflect padding of {p} pixels")
    if padding == "circular" and p > min(h, w):
        raise PansharpError(f"image {h}×{w} is too small for circular padding of {p} pixels")
    return F.pad(x, (p, p, p, p), mode=padding)


def _pad_adjoint_last(g: torch.Tensor, p: int, padding: str) -> torch.Tensor:
    """Adjoint of padding the last axis by ``p`` on both sides: ``(..., n+2p)`` → ``(..., n)``."""
    n = g.shape[-1] - 2 * p
    core = g[..., p: p + n].clone()
    if p == 0:
        return core
    left, right = g[..., :p], g[..., p + n:]
    if padding == "reflect":
        # padded[k] = x[p−k] (k < p); padded[p+n+k] = x[n−2−k].
        core[..., 1: p + 1] += left.flip(-1)
        core[..., n - 1 - p: n - 1] += right.flip(-1)
    elif padding == "circular":
        # padded[k] = x[n−p+k]; padded[p+n+k] = x[k].
        core[..., n - p:] += left
        core[..., :p] += right
    else:
        raise ValueError(padding)
    return core


def _pad_adjoint(g: torch.Tensor, p: int, padding: str) -> torch.Tensor:
    out = _pad_adjoint_last(g, p, padding)
    return _pad_adjoint_last(out.transpose(-1, -2), p, padding).transpose(-1, -2)


def _expand_kernel(kernel: torch.Tensor, channels: int, like: torch.Tensor) -> torch.Tensor:
    check_shape(kernel, ["K", "k", "k"], "kernel")
    if kernel.shape[0] not in (1, channels):
        raise PansharpError(f"kernel has {kernel.shape[0]} bands, image has {channels}")
    if kernel.shape[-1] % 2 != 1:
        raise PansharpError(f"kernel size must be odd, got {kernel.shape[-1]}")
    return kernel.expand(channels, -1, -1)[:, None].to(dtype=like.dtype, device=like.device)


def _separable(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``(C, 1, k, k)`` → column and row factors ``(C, 1, k, 1)``, ``(C, 1, 1, k)`` when every
    band's kernel is rank one (true of Gaussians), else None."""
    col = weight.sum(-1, keepdim=True)  # (C, 1, k, 1)
    row = weight.sum(-2, keepdim=True) / weight.sum((-1, -2), keepdim=True)  # (C, 1, 1, k)
    if torch.allclose(col * row, weight, rtol=1e-5, atol=1e-9):
        return col, row
    return None


def _shifted_sum(x: torch.Tensor, taps: torch.Tensor, dim: int) -> torch.Tensor:
    """Per-band 1-D correlation along ``dim`` (−1 or −2) of ``x (B, C, H, W)`` with ``taps
    (C, k)``, "valid" outputs only, as a sum of shifted copies."""
    k = taps.shape[-1]
    n = x.shape[dim] - k + 1

    def part(j: int) -> torch.Tensor:
        return x[..., j: j + n] if dim == -1 else x[..., j: j + n, :]

    out = part(0) * taps[:, 0].view(1, -1, 1, 1)
    for j in range(1, k):
        out.addcmul_(part(j), taps[:, j].view(1, -1, 1, 1))
    return out


def _correlate(x: torch.Tensor, weight: torch.Tensor, c: int) -> torch.Tensor:
    sep = _separable(weight)
    if sep is None:
        return F.conv2d(x, weight, groups=c)
    col, row = sep
    if x.dtype == torch.float64 and not (x.requires_grad or weight.requires_grad):
        # CPU conv2d has no float64 fast path (10× slower than these shifted sums on the
        # metrics' 29-tap MTF kernels); the result agrees to rounding.
        return _shifted_sum(_shifted_sum(x, row[:, 0, 0, :], -1), col[:, 0, :, 0], -2)
    return F.conv2d(F.conv2d(x, row, groups=c), col, groups=c)


def _correlate_adjoint(y: torch.Tensor, weight: torch.Tensor, c: int) -> torch.Tensor:
    sep = _separable(weight)
    if sep is None:
        return F.conv_transpose2d(y, weight, groups=c)
    col, row = sep
    return F.conv_transpose2d(F.conv_transpose2d(y, col, groups=c), row, groups=c)


# A pixel of a blurred image counts as valid when the kernel's weight on invalid pixels in its
# footprint (the blurred invalid mask, 0 to 1) is below this: one part in a million, under a tenth
# of a DN of 12-bit data, and above the rounding of float32 convolutions, which can leave ~1e-8
# where the exact weight is 0. The one such threshold: inference, preparation, scoring, the SRF.
INVALID_WEIGHT_MAX = 1e-6


def valid_after_blur(blurred_invalid: torch.Tensor) -> torch.Tensor:
    """Where a blurred image is valid, from its blurred invalid mask (any shape, 0 to 1; the same
    kernel and decimation as the image): True where the weight on invalid pixels is below
    :data:`INVALID_WEIGHT_MAX`."""
    return blurred_invalid < INVALID_WEIGHT_MAX


def blur(x: torch.Tensor, kernel: torch.Tensor, padding: str = "reflect") -> torch.Tensor:
    """Per-band correlation of ``x`` with ``kernel`` (the MTF), same size out.

    Args:
        x: ``(B, C, H, W)``.
        kernel: ``(C, k, k)`` or ``(1, k, k)`` (shared), ``k`` odd.
        padding: ``"reflect"`` or ``"circular"``.

    Returns:
        ``(B, C, H, W)``. Rank-one kernels (Gaussians) run as two 1-D passes: same result,
        ``2k`` instead of ``k²`` multiplications per pixel.
    """
    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    weight = _expand_kernel(kernel, c, x)
    p = weight.shape[-1] // 2
    return _correlate(_pad(x, p, padding), weight, c)


def blur_valid(x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """:func:`blur` without padding: only the outputs whose kernel support lies inside ``x``.

    Args:
        x: ``(B, C, H, W)``, already extended by the kernel radius ``p`` on every side (for
            example by the padding rule of the whole scene, read window by window).
        kernel: ``(C|1, k, k)``, ``k = 2p + 1``.

    Returns:
        ``(B, C, H − 2p, W − 2p)``; on a padded image it equals :func:`blur` of the unpadded one.
    """
    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    weight = _expand_kernel(kernel, c, x)
    if min(x.shape[-2:]) < weight.shape[-1]:
        raise PansharpError(f"image {tuple(x.shape[-2:])} is smaller than the {weight.shape[-1]}-pixel kernel")
    return _correlate(x, weight, c)


def blur_adjoint(y: torch.Tensor, kernel: torch.Tensor, padding: str = "reflect") -> torch.Tensor:
    """Exact adjoint of :func:`blur`: ``<blur(x), y> = <x, blur_adjoint(y)>``. Shapes as :func:`blur`."""
    c = check_shape(y, ["B", "C", "H", "W"], "y")["C"]
    weight = _expand_kernel(kernel, c, y)
    p = weight.shape[-1] // 2
    if padding not in PADDINGS:
        raise PansharpError(f"unknown padding {padding!r}")
    _pad(y, p, padding)  # same size checks as the forward operator
    return _pad_adjoint(_correlate_adjoint(y, weight, c), p, padding)


def decimate(x: torch.Tensor, ratio: int) -> torch.Tensor:
    """Keep every ``ratio``-th pixel starting at index 0: ``(B, C, H, W)`` → ``(B, C, ceil(H/r), ceil(W/r))``
    (:meth:`tiling.grid.Grid.decimate` at the ``center`` phase)."""
    return Grid(ratio).decimate(x)


def decimate_adjoint(y: torch.Tensor, ratio: int, size: tuple[int, int]) -> torch.Tensor:
    """Adjoint of :func:`decimate`: zero-filled ``(B, C, H, W)`` with ``y`` at pixels ``(r·i, r·j)``.

    Not an upsampler (it divides mean intensity by ``r²``): use :func:`resample.upsample`.
    """
    return Grid(ratio).decimate_adjoint(y, size)


def a_sr(x: torch.Tensor, kernel: torch.Tensor, ratio: int, padding: str = "reflect") -> torch.Tensor:
    """``A_SR x = (k * x)↓r``: blur by the MTF, then decimate (``SPEC.md`` §1).

    Args:
        x: ``(B, C, H, W)``; kernel: ``(C|1, k, k)``.

    Returns:
        ``(B, C, ceil(H/r), ceil(W/r))``.
    """
    return decimate(blur(x, kernel, padding), ratio)


def a_sr_adjoint(y: torch.Tensor, kernel: torch.Tensor, ratio: int, size: tuple[int, int],
                 padding: str = "reflect") -> torch.Tensor:
    """Exact adjoint of :func:`a_sr`; ``y``: ``(B, C, h, w)`` → ``(B, C, H, W)`` with ``(H, W) = size``."""
    return blur_adjoint(decimate_adjoint(y, ratio, size), kernel, padding)


def a_sr_on(x: torch.Tensor, sigmas: tuple[float, ...], grid: Grid, padding: str = "reflect",
            radius: int | None = None) -> torch.Tensor:
    """``A_SR x`` on an LR grid of any phase (:class:`tiling.grid.Grid`): each band blurred by its
    Gaussian MTF (``sigmas``: one for all bands or one per band, pan pixels) and sampled at the
    LR centres ``r·i + p``; the phase's fractional part shifts the Gaussian
    (:func:`kernels.shifted_gaussian`), its whole part the sampling, so nothing is resampled.

    Args:
        x: ``(B, C, H, W)``.
        radius: the kernels' half-width (default :func:`kernels.kernel_radius`, one more with a
            shift; 20 gives the toolboxes' 41 taps).

    Returns:
        ``(B, C, ceil(H/r), ceil(W/r))``; at the center phase it equals :func:`a_sr` with
        :func:`kernels.gaussian_kernel`.
    """
    from .kernels import shifted_gaussian

    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    if len(sigmas) not in (1, c):
        raise PansharpError(f"{len(sigmas)} MTF sigmas for {c} bands")
    _, frac = grid.split()
    kernel = shifted_gaussian(tuple(sigmas), frac, radius)
    fast = _blur_at_centres(x, kernel, grid, padding)
    return fast if fast is not None else grid.sample_centres(blur(x, kernel, padding))


def _blur_at_centres(x: torch.Tensor, kernel: torch.Tensor, grid: Grid, padding: str) -> torch.Tensor | None:
    """``grid.sample_centres(blur(x, kernel, padding))`` computed at the LR centres only: two
    strided 1-D passes, ``r²/2`` fewer products (a 1080² window at ratio 4: 115 ms → 3 ms, equal
    to the last bit on this machine, 2026-12-24). None where it does not apply (a kernel that is
    not rank one, float64 without gradients, which :func:`_correlate` sums otherwise, or a centre
    outside the image, which :meth:`Grid.sample_centres` reflects)."""
    c = x.shape[1]
    weight = _expand_kernel(kernel, c, x)
    sep = _separable(weight)
    if sep is None or (x.dtype == torch.float64 and not (x.requires_grad or weight.requires_grad)):
        return None
    if not grid.centres_inside(x.shape[-2:]):
        return None
    col, row = sep
    return separable_at_centres(_pad(x, weight.shape[-1] // 2, padding), row, col, grid, x.shape[-2:])


def poisson_noise(y: torch.Tensor, gain: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Photon-limited noise ``γ · Poisson(y / γ)``; ``γ = 0`` returns a copy of ``y`` (noiseless).

    Args:
        y: any shape, non-negative intensities in [0, 1] units (negatives are clamped to 0).
        gain: ``γ >= 0``; the paper's noisy experiments use 0.02.
        generator: seeded ``torch.Generator`` so a run can be repeated.
    """
    if gain < 0:
        raise PansharpError(f"noise gain must be >= 0, got {gain}")
    if gain == 0:
        return y.clone()
    rate = (y.clamp(min=0) / gain).double()
    return (torch.poisson(rate, generator=generator) * gain).to(y.dtype)
