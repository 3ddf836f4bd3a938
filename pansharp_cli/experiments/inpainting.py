"""Inpainting as a second inverse problem for the same group and EI loss (the paper's Urban100
experiment, ``SPEC.md`` §8): ``y = M ⊙ x``, a fixed binary mask per image.

Shapes: images ``(B, C, H, W)`` in [0, 1]; masks ``(B, 1, H, W)`` of 0/1 (1 = observed), one
per image, shared by its channels. :class:`InpaintingPhysics` has the interface that
:class:`losses.EILoss` and :class:`losses.MCLoss` use (``A``, ``transformed_measurements``),
so training pairs the library's losses with :class:`nets.UNet`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import PansharpError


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
