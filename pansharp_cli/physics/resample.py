"""Resampling conventions, in one place.

Two operations, two conventions, both tested in ``tests/test_physics_resample.py``:

* :func:`upsample` brings an LR-MS image to the pan grid by an integer ratio ``r``. It is the
  inverse-geometry partner of decimation in :mod:`pansharp_cli.physics.operators`, which keeps every r-th
  pixel starting at index 0. **Convention:** LR pixel ``i`` is centred on HR pixel ``r·i``, so HR
  pixel ``j`` is interpolated at LR position ``j / r``. (``torch.nn.functional.interpolate`` with
  ``align_corners=False`` centres LR pixel ``i`` on HR position ``r·i + (r−1)/2`` instead, a
  1.5-pixel shift at r = 4 that would misregister every fused band against the pan.)
* :func:`resize` changes the size of a whole image by any factor (the paper's 900 → 1024 tile
  resize). **Convention:** pixel areas, ``align_corners=False``: the image's outer edges map onto
  each other; PIL-style bicubic (Keys a = −0.5) with antialiasing when shrinking.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..errors import PansharpError, check_shape
from ..tiling.grid import UPSAMPLE_MODES, Grid  # noqa: F401  (UPSAMPLE_MODES: its home moved to tiling.grid)

def upsample(ms: torch.Tensor, ratio: int, mode: str = "bicubic",
             size: tuple[int, int] | None = None) -> torch.Tensor:
    """Interpolate an LR image onto the HR grid, keeping intensities: :meth:`tiling.grid.Grid.upsample`
    at the ``center`` phase.

    Args:
        ms: ``(B, C, h, w)``.
        ratio: integer resolution ratio ``r``.
        mode: ``"bicubic"`` (Keys, a = −0.5), ``"bilinear"`` or ``"nearest"``.
        size: ``(H, W)`` with ``H <= r·h``, ``W <= r·w``; default ``(r·h, r·w)``. The HR grid
            is cropped at the bottom/right, never shifted.

    Returns:
        ``(B, C, H, W)``; ``out[..., r·i, r·j] == ms[..., i, j]`` exactly for every mode.

    Convention: LR pixel ``i`` is centred on HR pixel ``r·i`` (decimation keeps index 0);
    HR pixel ``j`` is interpolated at LR position ``j/r``. The LR image is extended by
    reflection about its edge pixels (replication when it is under 3 pixels wide).
    """
    if ratio < 1:
        raise PansharpError(f"resolution ratio must be a positive integer, got {ratio}")
    return Grid(ratio).upsample(ms, mode, size)


def resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Resize a whole image to ``size`` with antialiased bicubic interpolation.

    Args:
        x: ``(B, C, H, W)`` float.
        size: ``(H', W')``.

    Returns:
        ``(B, C, H', W')``, not clipped (bicubic can overshoot the input range).

    Convention: ``align_corners=False`` (pixel areas: the image edges coincide), PIL-style
    bicubic with antialiasing (PyTorch's ``antialias=True`` path, Keys a = −0.5).
    """
    check_shape(x, ["B", "C", "H", "W"], "x")
    if tuple(size) == tuple(x.shape[-2:]):
        return x.clone()
    return F.interpolate(x, size=tuple(size), mode="bicubic", align_corners=False, antialias=True)
