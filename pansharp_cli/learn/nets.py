"""PanNet (Yang et al. 2017), the common backbone of every loss in the paper (``SPEC.md`` §4).

``x̂ = up(y_ms) + g([hp(pan), up(hp(y_ms))])`` where ``g`` is conv3×3 → ReLU → residual blocks
(conv-ReLU-conv + skip) → conv3×3 to C bands, ``hp(z) = z − box_k(z)`` and ``up`` is
:meth:`tiling.grid.Grid.upsample` at the MS grid's phase (bicubic, intensities kept; not the adjoint of decimation).
With ``base = "mtf-glp-hpm"`` the detail is added to (or multiplies) the MTF-GLP-HPM fusion of the
same measurements instead of ``up(y_ms)``: a scene's :class:`methods.glp.HPMBase`, passed to the forward.

Shapes: ``ms`` ``(B, C, h, w)``, ``pan`` ``(B, 1, H, W)`` with ``H ≤ r·h``; output ``(B, C, H, W)``.
Fully convolutional: any tile size works. The high-pass box is ``k`` pan pixels (the paper's
51 at 1024 px; :func:`highpass_size` scales it with the tile) and ``odd(k / r)`` LR pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import PansharpError, check_shape
from ..tiling.grid import Grid
from ..tiling.windows import spans, with_halo
from ..choices import BASES
from .precision import memory_format


DETAIL_MODES = ("add", "mul")
TRUNK_TILE = 384  # pan pixels: the convolutions run on tiles of this side (see PanNet._trunk)
MAX_LOG_GAIN = 4.0  # "mul": a pixel's value is scaled by at most e^4 either way


def highpass_size(tile: int) -> int:
    """Odd box size ≈ tile / 20 (51 at 1024 px, 13 at 256 px), at least 3."""
    k = max(3, round(tile / 20))
    return k if k % 2 else k + 1


def _odd(n: float) -> int:
    k = max(1, round(n))
    return k if k % 2 else k + 1


@dataclass(frozen=True)
class PanNetConfig:
    """Everything needed to rebuild a PanNet (stored beside its weights)."""

    bands: int = 4
    ratio: int = 4
    features: int = 32
    blocks: int = 4
    batch_norm: bool = False
    highpass: int = 51  # box side at pan scale, odd
    upsample: str = "bicubic"
    detail: str = "add"  # "add": up(ms) + g(...) (PanNet); "mul": up(ms) · exp(g(...))
    base: str = "interp"  # what the detail is added to: up(ms) ("interp") or "mtf-glp-hpm" (methods/glp.py: HPMBase)

    def __post_init__(self) -> None:
        if self.highpass < 1 or self.highpass % 2 == 0:
            raise PansharpError(f"high-pass box size must be odd, got {self.highpass}")
        if self.detail not in DETAIL_MODES:
            raise PansharpError(f"unknown detail mode {self.detail!r}; choose from {', '.join(DETAIL_MODES)}")
        if self.base not in BASES:
            raise PansharpError(f"unknown base {self.base!r}; choose from {', '.join(BASES)}")

    @property
    def highpass_lr(self) -> int:
        return _odd(self.highpass / self.ratio)

    def to_dict(self) -> dict:
        return asdict(self)


def box_highpass(z: torch.Tensor, size: int) -> torch.Tensor:
    """``z − mean_{size×size}(z)`` with reflect padding (replicate when the image is too small);
    the mean is taken as a row mean of column means (the same up to float rounding)."""
    if size == 1:
        return torch.zeros_like(z)
    p = size // 2
    mode = "reflect" if min(z.shape[-2:]) > p else "replicate"
    padded = F.pad(z, (p, p, p, p), mode=mode)
    # The box is separable: two 1-D means cost 2k per pixel instead of k² (51×51 at 1024 px was
    # half the network's forward time).
    return z - F.avg_pool2d(F.avg_pool2d(padded, (1, size), stride=1), (size, 1), stride=1)


class _ResBlock(nn.Module):
    def __init__(self, n: int, batch_norm: bool):
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(n, n, 3, padding=1)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(n))
        layers.append(nn.ReLU(inplace=True))
        layers.append(nn.Conv2d(n, n, 3, padding=1))
        if batch_norm:
            layers.append(nn.BatchNorm2d(n))
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).add_(x)  # in place: the last conv's output is not needed for its backward


class PanNet(nn.Module):
    """PanNet; see the module docstring. About 77k parameters for 4 bands."""

    def __init__(self, config: PanNetConfig):
        super().__init__()
        self.config = config
        c, n = config.bands, config.features
        self.head = nn.Sequential(nn.Conv2d(c + 1, n, 3, padding=1), nn.ReLU(inplace=True))
        self.blocks = nn.Sequential(*[_ResBlock(n, config.batch_norm) for _ in range(config.blocks)])
        self.tail = nn.Conv2d(n, c, 3, padding=1)

    def forward(self, ms: torch.Tensor, pan: torch.Tensor,
                core: tuple[slice, slice] | None = None, phase: tuple[float, float] | None = None,
                base: Callable[[torch.Tensor, torch.Tensor, Grid], torch.Tensor] | None = None) -> torch.Tensor:
        """``base``: the scene's base ``(ms, pan, grid) → (B, C, H, W)`` for a network whose
        ``config.base`` is not ``interp`` (:class:`methods.glp.HPMBase`; required there, refused elsewhere);
        its support must lie within the caller's halo (:class:`methods.fusers.ModelFuser` sees
        to it). ``phase``: the phase of the LR grid ``ms`` is on (pan pixels, :mod:`tiling.grid`; None:
        the center grid), where the interpolation puts its pixels: a property of the data, not of
        the weights. ``core``: (row, col) slices of the pan grid whose output is wanted (e.g. a window's
        core inside its halo); the output is then ``(B, C, rows, cols)``. The high-pass boxes and
        the interpolation see the whole input; the convolutions run on the core plus their own
        receptive field only (``2 + 2·blocks`` pixels, clipped to the input, where zero padding
        is what the whole input had too), so the core's values are the whole input's up to
        float rounding."""
        cfg = self.config
        check_shape(ms, ["B", cfg.bands, "h", "w"], "ms")
        check_shape(pan, [ms.shape[0], 1, "H", "W"], "pan")
        size = tuple(pan.shape[-2:])
        grid = Grid(cfg.ratio, (0.0, 0.0) if phase is None else tuple(phase))
        if (base is None) != (cfg.base == "interp"):
            raise PansharpError(f"a network on the {cfg.base!r} base needs that base's scene statistics" if base is None
                                else "a base was given to a network that adds its detail to the interpolated MS")
        up = grid.upsample(ms, cfg.upsample, size=size) if base is None else base(ms, pan, grid)
        hp_ms = grid.upsample(box_highpass(ms, cfg.highpass_lr), cfg.upsample, size=size)
        z = torch.cat([box_highpass(pan, cfg.highpass), hp_ms], 1)
        if core is not None:
            (y0, y1, _), (x0, x1, _) = (sl.indices(n) for sl, n in zip(core, size))
            a, b = with_halo(y0, y1, self.conv_halo(), size[0])
            c, d = with_halo(x0, x1, self.conv_halo(), size[1])
            g = self._trunk(z[..., a:b, c:d])[..., y0 - a: y1 - a, x0 - c: x1 - c]
            up = up[..., y0:y1, x0:x1]
        else:
            g = self._trunk(z)
        if cfg.detail == "mul":
            return up * torch.exp(g.clamp(-MAX_LOG_GAIN, MAX_LOG_GAIN))
        return up + g

    def _trunk(self, z: torch.Tensor) -> torch.Tensor:
        """The convolutions ``g``: ``(B, C+1, H, W)`` → ``(B, C, H, W)``, run channels-last and,
        past ``TRUNK_TILE`` pixels, on ``TRUNK_TILE``² tiles each read with a halo of one pixel
        per convolution (the receptive field), so every output pixel sees exactly the inputs it
        sees on the whole image (zero padding only at the image's own border).

        Convention: the same values as one pass up to float rounding (≤ 1e-6 measured). Why:
        on the AMX machine of 2026-12-15 a 3×3 32→32 convolution runs ~300 GFLOP/s channels-last
        on tiles up to 384 px but ~105 GFLOP/s in NCHW at any size and ~190 channels-last at 512
        px and above (its activations leave the cache), so the cost per pixel would grow with the
        image.
        Batch norm in training mode normalises over what it is given: then one pass.
        With gradients on, on a CPU whose kernels stop at AVX2, the layout is NCHW instead
        (:func:`precision.training_layout`: there the backward is faster in NCHW).
        """
        z = z.contiguous(memory_format=memory_format(z.device))
        h, w = z.shape[-2:]
        if (h <= TRUNK_TILE and w <= TRUNK_TILE) or (self.config.batch_norm and self.training):
            return self._convs(z)
        halo = self.conv_halo()
        rows = []
        for y0, y1 in spans(h, TRUNK_TILE):
            a, b = with_halo(y0, y1, halo, h)
            cols = []
            for x0, x1 in spans(w, TRUNK_TILE):
                c, d = with_halo(x0, x1, halo, w)
                t = self._convs(z[..., a:b, c:d])
                cols.append(t[..., y0 - a: y1 - a, x0 - c: x1 - c])
            rows.append(torch.cat(cols, -1))
        return torch.cat(rows, -2)

    def _convs(self, z: torch.Tensor) -> torch.Tensor:
        return self.tail(self.blocks(self.head(z)))

    def conv_halo(self) -> int:
        """The receptive field of the convolutions alone: one pixel per 3×3 convolution."""
        return 2 + 2 * self.config.blocks

    def halo(self) -> int:
        """Pan pixels beyond which a pixel's output does not depend on the input (receptive
        field of the convolutions plus the high-pass boxes and the bicubic support)."""
        cfg = self.config
        convs = self.conv_halo()
        lr = (cfg.highpass_lr // 2 + 3) * cfg.ratio
        return convs + max(cfg.highpass // 2, lr) + cfg.ratio


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
