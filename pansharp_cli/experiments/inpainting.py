"""Inpainting as a second inverse problem for the same group and EI loss (the paper's Urban100
experiment, ``SPEC.md`` §8): ``y = M ⊙ x``, a fixed binary mask per image.

Shapes: images ``(B, C, H, W)`` in [0, 1]; masks ``(B, 1, H, W)`` of 0/1 (1 = observed), one
per image, shared by its channels. :class:`InpaintingPhysics` has the interface that
:class:`losses.EILoss` and :class:`losses.MCLoss` use (``A``, ``transformed_measurements``),
so training pairs the library's losses with :class:`UNet` (here: it serves this experiment only).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import PansharpError, check_shape


def random_mask(height: int, width: int, masked: float, seed: int) -> torch.Tensor:
    """``(1, 1, H, W)`` float mask with ``round(masked·H·W)`` pixels set to 0 (hidden), chosen by
    a seeded permutation, so that a mask is the same on every machine for the same seed."""
    if not 0.0 <= masked < 1.0:
        raise PansharpError(f"the masked fraction must be in [0, 1) (got {masked})")
    n = height * width
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    m = torch.ones(n)
    m[order[: round(masked * n)]] = 0.0
    return m.reshape(1, 1, height, width)


@dataclass
class InpaintingPhysics:
    """``A x = M ⊙ x``; noiseless (``noisy`` False), so ``noise`` is the identity."""

    mask: torch.Tensor  # (B, 1, H, W)
    noisy: bool = False

    def A(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.mask

    def noise(self, y: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        return y

    def transformed_measurements(self, x2: torch.Tensor, y: tuple[torch.Tensor, ...], t: torch.Tensor,
                                 generator: torch.Generator) -> tuple[torch.Tensor]:
        """EI's measurement of ``x2 = T_g x̂``: the same mask, ``(M ⊙ x2,)``."""
        return (self.A(x2),)


def load_rgb(path: Path) -> torch.Tensor:
    """An 8-bit RGB image file as ``(3, H, W)`` float32 in [0, 1]; a one-line error otherwise."""
    from skimage.io import imread

    try:
        a = np.asarray(imread(str(path)))
    except (OSError, ValueError) as e:
        raise PansharpError(f"{path}: not a readable image ({e})") from None
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise PansharpError(f"{path}: expected an 8-bit RGB image, got shape {a.shape} of {a.dtype}")
    return torch.from_numpy(a[..., :3].astype(np.float32) / 255.0).permute(2, 0, 1).contiguous()


class UNet(nn.Module):
    """A small U-Net of ``levels`` levels (the paper's inpainting network, ``SPEC.md`` §4):
    ``x̂ = y + u(y)``, ``u`` = per level two conv3×3-ReLU, 2×2 average pooling down, bilinear ×2
    up with the skip concatenated, features ``base · 2^level``.

    Shapes: ``(B, C, H, W)`` → ``(B, C, H, W)``, ``H`` and ``W`` divisible by ``2^(levels−1)``.
    """

    def __init__(self, channels: int = 3, base: int = 16, levels: int = 4):
        super().__init__()
        if levels < 1:
            raise PansharpError(f"a U-Net needs at least one level (got {levels})")
        self.channels, self.base, self.levels = channels, base, levels
        width = [base * 2 ** i for i in range(levels)]

        def double(a: int, b: int) -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(a, b, 3, padding=1), nn.ReLU(inplace=True),
                                 nn.Conv2d(b, b, 3, padding=1), nn.ReLU(inplace=True))

        self.down = nn.ModuleList([double(channels if i == 0 else width[i - 1], width[i]) for i in range(levels)])
        self.up = nn.ModuleList([double(width[i + 1] + width[i], width[i]) for i in range(levels - 1)])
        self.out = nn.Conv2d(width[0], channels, 1)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        check_shape(y, ["B", self.channels, "H", "W"], "y")
        k = 2 ** (self.levels - 1)
        if y.shape[-2] % k or y.shape[-1] % k:
            raise PansharpError(f"a {self.levels}-level U-Net needs sides divisible by {k} (got {tuple(y.shape[-2:])})")
        skips, z = [], y
        for i, block in enumerate(self.down):
            z = block(z if i == 0 else F.avg_pool2d(z, 2))
            skips.append(z)
        for i in reversed(range(self.levels - 1)):
            z = F.interpolate(z, scale_factor=2, mode="bilinear", align_corners=False)
            z = self.up[i](torch.cat([z, skips[i]], 1))
        return y + self.out(z)
