"""Where each LR-MS pixel sits on the pan grid: the grid convention, in one place (issue 32).
The lowest layer, so that reading (``io``), the physics and the metrics all take it from here.

Convention: pan pixel centres lie at integer coordinates (row ``n``, column ``m``), pixel
``(0, 0)`` of the pan at ``(0, 0)``. LR pixel ``i`` of a grid of ratio ``r`` and **phase** ``p``
(per axis, in pan pixels) is centred on pan coordinate ``r·i + p``. An HR image of ``H`` rows
has ``ceil(H / r)`` LR rows whatever the phase (an image whose side is not a multiple of ``r``
keeps its partial last LR pixel, the rule of :mod:`io.pairing`). The named phases
(:data:`PHASE_NAMES`, ``SPEC.md`` §1, "Where the MS grid sits"):

* ``center``, ``p = 0``: LR pixel ``i`` centred on pan pixel ``r·i`` (decimation keeping index 0:
  the paper's simulation and pansharp's own tiles);
* ``corner``, ``p = (r−1)/2``: pixel-is-area, corner-aligned: MS pixel ``i`` covers pan pixels
  ``r·i … r·i+r−1`` (GeoTIFF's default raster space; what ``--align pixels`` says it assumes);
* ``toolbox``, ``p = ⌊r/2⌋``: the field's toolboxes' reduced-resolution datasets, which keep pixel
  ``⌊r/2⌋`` of each r×r block of the filtered image (MATLAB's ``(floor(r/2)+1):r:end``; Vivone et al.,
  "A critical comparison among pansharpening algorithms", IEEE TGRS 2015, and its toolbox).

A :class:`Grid` samples (:meth:`Grid.decimate`, :meth:`Grid.sample_centres`, :func:`sample_at`),
interpolates onto the pan grid (:meth:`Grid.upsample`), averages the pan over each LR pixel's
footprint (:meth:`Grid.box_means`) and gives the LR grid's geotransform (:meth:`Grid.lr_transform`).
A fractional phase is folded into the blur, a Gaussian centred on the fractional offset, so no
image is resampled: ``A_SR`` on any grid is :func:`physics.operators.a_sr_on`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import PansharpError, UsageError, check_shape

if TYPE_CHECKING:
    import torch

# torch is imported by the functions that need it: the phase's names, the LR grid's geotransform
# and its box means are read by io.pairing and `info`, which import no torch.

PHASE_NAMES = ("center", "corner", "toolbox")
_EPS = 1e-9  # pan pixels: a position this close to a pixel centre is on it (rounding, not geometry)


def named_phase(name: str, ratio: int) -> float:
    """The phase (pan pixels) of a named grid at ``ratio``: ``center`` 0, ``corner`` (r−1)/2,
    ``toolbox`` ⌊r/2⌋ (see the module docstring)."""
    if name == "center":
        return 0.0
    if name == "corner":
        return (ratio - 1) / 2
    if name == "toolbox":
        return float(ratio // 2)
    raise PansharpError(f"unknown grid phase {name!r}; choose from {', '.join(PHASE_NAMES)}")


def parse_phase(text: str, ratio: int, option: str = "--ms-phase") -> tuple[float, float] | None:
    """``--ms-phase``: ``auto`` (None: estimate it), a name of :data:`PHASE_NAMES` (both axes) or
    ``DY,DX`` in pan pixels (each in (−r, r)). Raises :class:`UsageError` naming ``option``."""
    text = text.strip().lower()
    if text == "auto":
        return None
    if text in PHASE_NAMES:
        p = named_phase(text, ratio)
        return p, p
    try:
        dy, dx = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option} {text}: give auto, {', '.join(PHASE_NAMES)} or DY,DX in pan pixels") from None
    if not all(math.isfinite(v) and -ratio < v < ratio for v in (dy, dx)):
        raise UsageError(f"{option} {text}: each offset must be a finite number of pan pixels in (−{ratio}, {ratio})")
    return dy, dx


def describe_phase(phase: tuple[float, float], ratio: int) -> str:
    """``(1.5, 1.5)`` → ``"(1.50, 1.50) pan px (corner)"``: the offset and its name where it has one."""
    names = [n for n in PHASE_NAMES if all(abs(p - named_phase(n, ratio)) < 0.05 for p in phase)]
    return f"({phase[0]:.2f}, {phase[1]:.2f}) pan px" + (f" ({names[0]})" if names else "")


def _cubic(s: np.ndarray, a: float = -0.5) -> np.ndarray:
    """Keys (1981) cubic convolution kernel at distances ``s``; a = −0.5 as in MATLAB, PIL, GDAL."""
    s = np.abs(s)
    near = (a + 2) * s**3 - (a + 3) * s**2 + 1
    far = a * s**3 - 5 * a * s**2 + 8 * a * s - 4 * a
    return np.where(s <= 1, near, np.where(s < 2, far, 0.0))


def _weights(ratio: int, phase: float, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Polyphase interpolation of one axis: for each HR residue ``q`` (HR pixel ``j = r·k + q``),
    the LR index of its first tap relative to ``k`` (``(r,)`` int) and the weights of its four
    taps (``(r, 4)``). HR pixel ``j`` sits at LR position ``u = (j − p)/r``; its taps are LR
    pixels ``⌊u⌋−1 … ⌊u⌋+2``."""
    q = np.arange(ratio)
    u = (q - phase) / ratio
    base = np.floor(u + _EPS)  # a position on an LR centre (to rounding) is that pixel's
    t = np.where(np.abs(u - base) < _EPS, 0.0, u - base)
    if mode == "bicubic":
        w = np.stack([_cubic(t + 1), _cubic(t), _cubic(1 - t), _cubic(2 - t)], -1)
    elif mode == "bilinear":
        w = np.stack([0 * t, 1 - t, t, 0 * t], -1)
    elif mode == "nearest":  # round half up: position i + t goes to i when t < 0.5
        w = np.stack([0 * t, (t < 0.5) * 1.0, (t >= 0.5) * 1.0, 0 * t], -1)
    elif mode == "reach":  # every tap (which LR pixels a pan pixel reads: Grid.upsampled_mask)
        w = np.ones((ratio, 4))
    elif mode == "cover":  # the LR pixel at or before the position (u in [i, i + 1) reads pixel i)
        w = np.stack([0 * t, 1 + 0 * t, 0 * t, 0 * t], -1)
    else:
        raise PansharpError(f"unknown upsampling mode {mode!r}; choose from {UPSAMPLE_MODES}")
    return base.astype(int) - 1, w


UPSAMPLE_MODES = ("nearest", "bilinear", "bicubic")


def _upsample_axis(x: torch.Tensor, ratio: int, phase: float, mode: str, n_out: int,
                   pad_mode: str | None = None) -> torch.Tensor:
    """Interpolate the last axis: ``(..., n)`` → ``(..., n_out)``, ``n_out ≤ r·n`` (see :func:`_weights`);
    the LR axis extended by reflection (replication when too short), or zeros with ``pad_mode="constant"``."""
    import torch
    import torch.nn.functional as F

    n = x.shape[-1]
    first, w = _weights(ratio, phase, mode)
    lo, hi = max(0, -int(first.min())), max(0, int(first.max()) + 4 - 1)
    flat = x.reshape(-1, 1, n)
    if pad_mode is None:
        pad_mode = "reflect" if n > max(lo, hi) else "replicate"
    padded = F.pad(flat, (lo, hi), mode=pad_mode)  # LR index k sits at padded index k + lo
    k = math.ceil(n_out / ratio)
    wt = torch.as_tensor(w, dtype=x.dtype, device=x.device)
    if (first == first[0]).all():  # every residue's taps start at one LR pixel (the center phase): one product
        s = int(first[0]) + lo
        taps = padded[..., s: s + k + 3].unfold(-1, 4, 1)[..., :k, :]  # (N, 1, k, 4)
        out = torch.einsum("...k,pk->...p", taps, wt)  # (N, 1, k, ratio)
        return out.reshape(*x.shape[:-1], k * ratio)[..., :n_out]
    out = flat.new_empty(flat.shape[0], 1, k, ratio)
    for q in range(ratio):
        s = int(first[q]) + lo
        taps = padded[..., s: s + k + 3].unfold(-1, 4, 1)[..., :k, :]  # (N, 1, k, 4)
        out[..., q] = taps @ wt[q]
    return out.reshape(*x.shape[:-1], k * ratio)[..., :n_out]


def _upsample_rows(x: torch.Tensor, ratio: int, phase: float, mode: str, n_out: int) -> torch.Tensor:
    """:func:`_upsample_axis` along the second-last axis, ``(..., n, W)`` → ``(..., n_out, W)``,
    without transposing: each residue ``q`` of the output rows is the sum of its four taps' LR rows
    (whole rows, contiguous), written into rows ``q, q + r, …`` (3.5× faster on a 1080² window of
    4 bands than transposing for :func:`_upsample_axis`; equal to it but for float rounding)."""
    import torch
    import torch.nn.functional as F

    n = x.shape[-2]
    first, w = _weights(ratio, phase, mode)
    lo, hi = max(0, -int(first.min())), max(0, int(first.max()) + 4 - 1)
    flat = x.reshape(-1, 1, n, x.shape[-1])
    padded = F.pad(flat, (0, 0, lo, hi), mode="reflect" if n > max(lo, hi) else "replicate")
    k = math.ceil(n_out / ratio)
    out = flat.new_empty(flat.shape[0], 1, k, ratio, x.shape[-1])
    for q in range(ratio):
        s, acc = int(first[q]) + lo, out[..., q, :]
        torch.mul(padded[..., s: s + k, :], float(w[q, 0]), out=acc)
        for t in range(1, 4):
            acc.add_(padded[..., s + t: s + t + k, :], alpha=float(w[q, t]))
    return out.reshape(*x.shape[:-2], k * ratio, x.shape[-1])[..., :n_out, :]


def sample_at(x, ratio: int, start: tuple[int, int], n: int, m: int):
    """Pixels ``(start_y + r·i, start_x + r·j)``, ``i < n``, ``j < m``, of ``x (..., A, A')``
    (a view, no copy; each index must lie inside ``x``): the one decimation every module uses, on
    an image already padded or read with its halo so that the samples exist."""
    sy, sx = start
    if sy < 0 or sx < 0 or sy + ratio * (n - 1) >= x.shape[-2] or sx + ratio * (m - 1) >= x.shape[-1]:
        raise PansharpError(f"samples {n}×{m} every {ratio} from {start} do not lie in a {tuple(x.shape[-2:])} image")
    return x[..., sy: sy + ratio * (n - 1) + 1: ratio, sx: sx + ratio * (m - 1) + 1: ratio]


def gaussian_at_centres(x, sigma: float, ratio: int, phase: tuple[float, float], radius: int, n: int, m: int):
    """``A_SR`` for one Gaussian, computed at the LR centres only (two strided 1-D passes, ``r²``
    fewer products than blurring then sampling): ``x (1, 1, A, A')`` already extended so that
    pixel ``(radius + e, radius + e)`` is pan pixel ``(0, 0)``, ``e = r + 1`` (reflect); returns
    numpy ``(1, 1, n, m)``, LR pixel ``(i, j)`` the blurred value at pan ``(r·i + py, r·j + px)``."""
    return gaussians_at_centres(x, [sigma], [phase], ratio, radius, n, m)


def gaussians_at_centres(x, sigmas, phases, ratio: int, radius: int, n: int, m: int) -> np.ndarray:
    """:func:`gaussian_at_centres` for ``K`` candidates ``(σ_k, phase_k)`` at once: ``x`` as
    there (numpy, or a CPU tensor), returns numpy ``(1, K, n, m)`` in ``x``'s dtype. Two products
    whatever ``K``, in numpy so that the MTF search needs no torch (issue 33): each candidate's taps
    sit at its whole-pixel offset inside one kernel as wide as the taps plus the spread of the
    offsets (zeros elsewhere); the rows of every candidate in one GEMM over the strided windows of
    the pan's rows, then the columns of each candidate as products with a banded matrix of its
    column taps, :data:`_BAND_ROWS` LR rows at a time (the band's nonzero span only)."""
    splits = [Grid(ratio, p).split() for p in phases]
    e, taps, k = ratio + 1, 2 * radius + 1, len(splits)
    oy, ox = min(s[0][0] for s in splits), min(s[0][1] for s in splits)
    wy = np.zeros((k, taps + max(s[0][0] for s in splits) - oy))
    wx = np.zeros((k, taps + max(s[0][1] for s in splits) - ox))
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    for c, (sigma, ((my, mx), (fy, fx))) in enumerate(zip(sigmas, splits)):
        for w, off, frac in ((wy, my - oy, fy), (wx, mx - ox, fx)):
            t = np.exp(-(d - frac) ** 2 / (2 * float(sigma) ** 2))
            w[c, off:off + taps] = t / t.sum()
    x = np.asarray(x)
    ty, tx = wy.shape[1], wx.shape[1]
    # the first tap of LR pixel (0, 0) of the leftmost / topmost candidate, to the last tap of the last
    p = x.reshape(x.shape[-2:])[e + oy: e + oy + ratio * (n - 1) + ty, e + ox: e + ox + ratio * (m - 1) + tx]
    if p.shape != (ratio * (n - 1) + ty, ratio * (m - 1) + tx):
        raise PansharpError(f"{n}×{m} LR centres with {taps} taps do not fit a {tuple(x.shape[-2:])} image")
    win = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(p, tx, axis=1)[:, ::ratio])  # (A, m, tx)
    rows = (wx.astype(x.dtype) @ win.reshape(-1, tx).T).reshape(k, -1, m)  # (K, A, m)
    nb = min(_BAND_ROWS, n)
    band = np.zeros((k, nb, ratio * (nb - 1) + ty), dtype=x.dtype)  # LR row i's taps at rows r·i …
    band[:, np.arange(nb)[:, None], ratio * np.arange(nb)[:, None] + np.arange(ty)] = wy.astype(x.dtype)[:, None, :]
    out = np.empty((1, k, n, m), dtype=x.dtype)
    for i in range(0, n, nb):
        b = min(nb, n - i)
        span = ratio * (b - 1) + ty
        np.matmul(band[:, :b, :span], rows[:, ratio * i: ratio * i + span], out=out[0, :, i:i + b])
    return out


_BAND_ROWS = 8  # LR rows per banded product in gaussians_at_centres (8: 3× faster than the whole band at once)


def separable_at_centres(xp, row, col, grid: Grid, size: tuple[int, int]):
    """A per-band separable correlation sampled at ``grid``'s centres, computed there only (two
    strided 1-D passes): ``xp (B, C, H + k − 1, W + k − 1)``, an ``(H, W)`` image padded by
    ``k // 2`` on every side; ``row (C, 1, 1, k)``, ``col (C, 1, k, 1)``. Returns ``(B, C, h, w)``,
    LR pixel ``(i, j)`` the correlation at pixel ``(r·i + ⌊py⌋, r·j + ⌊px⌋)``
    (:meth:`Grid.sample_centres` of it, for a grid whose centres lie inside the image:
    :meth:`Grid.centres_inside`)."""
    import torch.nn.functional as F

    (my, mx), _ = grid.split()
    (h, w), r, k, c = grid.lr_shape(size), grid.ratio, row.shape[-1], xp.shape[1]
    if not grid.centres_inside(size):
        raise PansharpError(f"{grid}: a centre lies outside a {tuple(size)} image")
    p = F.conv2d(xp[..., mx: mx + r * (w - 1) + k], row, groups=c, stride=(1, r))  # padded row y: pixel row y − k//2
    return F.conv2d(p[..., my: my + r * (h - 1) + k, :], col, groups=c, stride=(r, 1))


def keys_cubic(s: np.ndarray, a: float = -0.5) -> np.ndarray:
    """Keys' cubic convolution kernel at ``s`` (in units of its own grid; ``a = −0.5``, the
    kernel of MATLAB's ``imresize`` and of :meth:`Grid.upsample`'s bicubic), 0 beyond ``|s| = 2``."""
    t = np.abs(s)
    return np.where(t <= 1, (a + 2) * t**3 - (a + 3) * t**2 + 1,
                    np.where(t < 2, a * t**3 - 5 * a * t**2 + 8 * a * t - 4 * a, 0.0))


def cubic_at_centres(x, ratio: int, phase: tuple[float, float], n: int, m: int):
    """A bicubic reduction with anti-aliasing (the cubic kernel stretched ``ratio`` times,
    ``w(d) ∝ keys_cubic(d / r)``, normalised; what MATLAB's ``imresize(P, 1/r)`` does, the
    toolboxes' pan degradation) at the LR centres ``r·i + p`` only: ``x (N, 1, A, A')`` extended
    so that pixel ``(2r + e, 2r + e)`` is pan pixel ``(0, 0)``, ``e = r + 1`` (reflect); returns
    ``(N, 1, n, m)``."""
    import torch
    import torch.nn.functional as F

    g = Grid(ratio, phase)
    (my, mx), (fy, fx) = g.split()
    e, radius = ratio + 1, 2 * ratio

    def taps(frac: float):
        t = keys_cubic((np.arange(-radius, radius + 1, dtype=np.float64) - frac) / ratio)
        return torch.from_numpy(t / t.sum()).to(x.dtype)

    p = x[..., e + my:, e + mx:]
    p = F.conv2d(p, taps(fx).view(1, 1, 1, -1), stride=(1, ratio))[..., :m]
    return F.conv2d(p, taps(fy).view(1, 1, -1, 1), stride=(ratio, 1))[..., :n, :]


@dataclass(frozen=True)
class Grid:
    """An LR grid on the pan grid: ``ratio`` and ``phase = (py, px)`` in pan pixels (module
    docstring). The one home of the grid convention."""

    ratio: int
    phase: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.ratio < 1 or int(self.ratio) != self.ratio:
            raise PansharpError(f"ratio must be a positive integer, got {self.ratio}")
        if not all(math.isfinite(p) and -self.ratio < p < self.ratio for p in self.phase):
            raise PansharpError(f"grid phase {self.phase} must lie in (−{self.ratio}, {self.ratio}) pan pixels")

    @staticmethod
    def named(name: str, ratio: int) -> Grid:
        p = named_phase(name, ratio)
        return Grid(ratio, (p, p))

    def lr_transform(self, pan_transform):
        """Geotransform of this LR grid from the pan's (an ``affine.Affine``): LR pixel ``(0, 0)``
        centred on pan coordinate ``(py, px)``, pixels ``r`` pan pixels wide:
        ``pan · translate(p − (r−1)/2) · scale(r)`` (``center``: ``translate(−(r−1)/2)``)."""
        from affine import Affine

        r = self.ratio
        py, px = self.phase
        return pan_transform @ Affine.translation(px - (r - 1) / 2, py - (r - 1) / 2) @ Affine.scale(r)

    def lr_shape(self, hr_shape: tuple[int, int]) -> tuple[int, int]:
        """``(ceil(H/r), ceil(W/r))``."""
        return -(-hr_shape[0] // self.ratio), -(-hr_shape[1] // self.ratio)

    def centres(self, n: int, axis: int) -> np.ndarray:
        """Pan coordinates of the centres of the first ``n`` LR pixels along ``axis`` (0 rows, 1 columns)."""
        return self.ratio * np.arange(n) + self.phase[axis]

    @property
    def integer(self) -> bool:
        """True when the phase is a whole number of pan pixels on both axes (decimation is a slice)."""
        return all(abs(p - round(p)) < _EPS for p in self.phase)

    def split(self) -> tuple[tuple[int, int], tuple[float, float]]:
        """The phase as a whole pan-pixel start and a fractional rest in [0, 1) per axis."""
        whole = tuple(math.floor(p + _EPS) for p in self.phase)
        return whole, tuple(max(0.0, p - m) for p, m in zip(self.phase, whole))

    def decimate(self, x: torch.Tensor) -> torch.Tensor:
        """The samples at the LR centres of an integer-phase grid: ``(B, C, H, W)`` →
        ``(B, C, ceil(H/r), ceil(W/r))``; a centre past the image's last row or column takes the
        edge's reflection. A fractional phase has no samples: degrade with
        :func:`physics.operators.a_sr_on`, whose shifted blur takes the fraction."""
        check_shape(x, ["B", "C", "H", "W"], "x")
        if not self.integer:
            raise PansharpError(f"grid phase {self.phase} is fractional: sample it through a_sr_on's shifted kernel")
        return self.sample_centres(x)

    def centres_inside(self, size: tuple[int, int]) -> bool:
        """Whether the whole part ``r·i + ⌊p⌋`` of every LR centre of an ``(H, W)`` image lies in it."""
        (my, mx), _ = self.split()
        (h, w), (H, W) = self.lr_shape(size), size
        return my >= 0 and mx >= 0 and my + self.ratio * (h - 1) < H and mx + self.ratio * (w - 1) < W

    def sample_centres(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` → ``(B, C, ceil(H/r), ceil(W/r))``: the pixels at the whole part of
        each LR centre, ``r·i + ⌊p⌋`` (the fractional part is the blur's to take:
        :func:`physics.operators.a_sr_on`); a centre outside the image takes its reflection."""
        import torch.nn.functional as F

        (my, mx), _ = self.split()
        h, w = self.lr_shape(x.shape[-2:])
        H, W = x.shape[-2:]
        r = self.ratio
        need_y, need_x = my + r * (h - 1) + 1, mx + r * (w - 1) + 1
        top, left = max(0, -my), max(0, -mx)
        bottom, right = max(0, need_y - H), max(0, need_x - W)
        if top or left or bottom or right:
            mode = "reflect" if max(top, bottom) < H and max(left, right) < W else "replicate"
            x = F.pad(x, (left, right, top, bottom), mode=mode)
        return sample_at(x, r, (my + top, mx + left), h, w)

    def decimate_adjoint(self, y, size: tuple[int, int]):
        """Adjoint of :meth:`decimate` at the ``center`` phase: ``y (B, C, h, w)`` → zero-filled
        ``(B, C, H, W)`` with ``y`` at pixels ``(r·i, r·j)``, ``(H, W) = size``."""
        check_shape(y, ["B", "C", "h", "w"], "y")
        if any(self.phase):
            raise PansharpError("the adjoint of decimation is written for the center phase only")
        h, w = size
        r = self.ratio
        if self.lr_shape(size) != tuple(y.shape[-2:]):
            raise PansharpError(f"HR size {size} does not decimate by {r} to {tuple(y.shape[-2:])}")
        out = y.new_zeros(*y.shape[:2], h, w)
        sample_at(out, r, (0, 0), *y.shape[-2:])[...] = y
        return out

    def upsample(self, ms: torch.Tensor, mode: str = "bicubic", size: tuple[int, int] | None = None) -> torch.Tensor:
        """Interpolate an LR image onto the pan grid: HR pixel ``j`` at LR position ``(j − p)/r``.

        Args:
            ms: ``(B, C, h, w)``.
            mode: ``bicubic`` (Keys, a = −0.5), ``bilinear`` or ``nearest``.
            size: ``(H, W)``, at most ``(r·h, r·w)`` (default): the HR grid is cropped at the
                bottom/right, never shifted.

        Returns:
            ``(B, C, H, W)``; at an integer phase ``out[..., r·i + p] == ms[..., i]`` exactly. The
            LR image is extended by reflection about its edge pixels (replication when too small).
        """
        check_shape(ms, ["B", "C", "h", "w"], "ms")
        h, w = ms.shape[-2:]
        size = (self.ratio * h, self.ratio * w) if size is None else tuple(size)
        if size[0] > self.ratio * h or size[1] > self.ratio * w:
            raise PansharpError(f"upsample size {size} exceeds ratio × LR size {(self.ratio * h, self.ratio * w)}")
        out = _upsample_axis(ms, self.ratio, self.phase[1], mode, size[1])
        return _upsample_rows(out, self.ratio, self.phase[0], mode, size[0]).contiguous()

    def reduce_cubic(self, x):
        """``(B, C, H, W)`` → ``(B, C, ⌈H/r⌉, ⌈W/r⌉)``: :func:`cubic_at_centres` at this grid's
        centres, reflect padding (the toolboxes' pan degradation, ``prepare --protocol toolbox``)."""
        import torch.nn.functional as F

        b, c, H, W = x.shape
        h, w = self.lr_shape((H, W))
        pad = 2 * self.ratio + self.ratio + 1
        p = F.pad(x.reshape(b * c, 1, H, W), (pad,) * 4, mode="reflect")
        return cubic_at_centres(p, self.ratio, self.phase, h, w).reshape(b, c, h, w)

    def upsampled_mask(self, bad_lr, size: tuple[int, int], taps: bool = True):
        """Which pan pixels an LR mask reaches, ``bad_lr (h, w)`` bool → ``(H, W)`` bool (torch):
        with ``taps``, each pan pixel whose bicubic taps (:meth:`upsample`: pan pixel ``j`` at LR
        position ``u = (j − p)/r`` reads LR pixels ``⌊u⌋ − 1 … ⌊u⌋ + 2``) hold a True pixel; without,
        each pan pixel ``j`` of LR pixel ``⌊u⌋`` (at the center phase its r pan pixels ``r·i … r·i + r − 1``,
        for a dilation to widen). Taps beyond the LR edge count as False (valid)."""
        x = bad_lr[None, None].float()
        mode = "reach" if taps else "cover"
        out = _upsample_axis(x, self.ratio, self.phase[1], mode, size[1], "constant")
        out = _upsample_axis(out.transpose(-1, -2), self.ratio, self.phase[0], mode, size[0], "constant")
        return out.transpose(-1, -2)[0, 0] > 0

    def box_means(self, pan: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """Means of the pan over each LR pixel's footprint, the r×r pan pixels nearest its centre
        (rows ``⌊r·i + p − (r−1)/2 + ½⌋`` … ``+ r−1``), for the LR pixels whose footprint lies
        inside the pan: ``(..., H, W)`` → ``((..., h', w'), (i0, j0))``, ``(i0, j0)`` the LR index
        of the first mean. At the ``corner`` phase these are the blocks ``r·i … r·i+r−1``."""
        r = self.ratio
        H, W = pan.shape[-2:]
        first, cut = [], []
        for p, n in zip(self.phase, (H, W)):
            s = math.floor(p - (r - 1) / 2 + 0.5)  # the footprint of LR pixel i starts at pan row r·i + s
            i0 = -(-max(0, -s) // r) if s < 0 else 0
            start = r * i0 + s
            first.append(i0)
            cut.append((start, max(0, (n - start) // r)))
        (sy, ny), (sx, nx) = cut
        a = pan[..., sy: sy + ny * r, sx: sx + nx * r]
        return a.reshape(*a.shape[:-2], ny, r, nx, r).mean(axis=(-3, -1)), (first[0], first[1])
