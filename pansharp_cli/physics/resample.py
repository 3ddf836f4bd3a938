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

UPSAMPLE_MODES = ("nearest", "bilinear", "bicubic")


def _cubic(s: float, a: float = -0.5) -> float:
    """Keys (1981) cubic convolution kernel at distance ``s``; a = −0.5 as in MATLAB and PIL."""
    s = abs(s)
    if s <= 1:
        return (a + 2) * s**3 - (a + 3) * s**2 + 1
    if s < 2:
        return a * s**3 - 5 * a * s**2 + 8 * a * s - 4 * a
    return 0.0


def _phase_weights(ratio: int, mode: str) -> torch.Tensor:
    """Interpolation weights, ``(ratio, 4)``: row ``p`` gives the weights of LR offsets −1, 0, 1, 2
    for the HR pixel at fractional LR position ``i + p/ratio``."""
    rows = []
    for p in range(ratio):
        t = p / ratio
        if mode == "bicubic":
            rows.append([_cubic(t + 1), _cubic(t), _cubic(1 - t), _cubic(2 - t)])
        elif mode == "bilinear":
            rows.append([0.0, 1 - t, t, 0.0])
        elif mode == "nearest":
            # Round half up: position i + t goes to i when t < 0.5, to i + 1 otherwise.
            rows.append([0.0, 1.0, 0.0, 0.0] if t < 0.5 else [0.0, 0.0, 1.0, 0.0])
        else:
            raise ValueError(f"unknown upsampling mode {mode!r}; choose from {UPSAMPLE_MODES}")
    return torch.tensor(rows, dtype=torch.float64)


def _upsample_last_axis(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Polyphase interpolation along the last axis: ``(..., n)`` → ``(..., n·ratio)``."""
    n = x.shape[-1]
    pad_mode = "reflect" if n >= 3 else "replicate"
    flat = x.reshape(-1, 1, n)
    padded = F.pad(flat, (1, 2), mode=pad_mode)  # offsets −1 .. n+1 available
    taps = padded.unfold(-1, 4, 1)  # (N, 1, n, 4): LR samples i−1, i, i+1, i+2
    out = torch.einsum("...k,pk->...p", taps, weights.to(x.dtype))  # (N, 1, n, ratio)
    return out.reshape(*x.shape[:-1], n * weights.shape[0])


def upsample(ms: torch.Tensor, ratio: int, mode: str = "bicubic",
             size: tuple[int, int] | None = None) -> torch.Tensor:
    """Interpolate an LR image onto the HR grid, keeping intensities.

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
    check_shape(ms, ["B", "C", "h", "w"], "ms")
    if ratio < 1:
        raise PansharpError(f"resolution ratio must be a positive integer, got {ratio}")
    weights = _phase_weights(ratio, mode)
    h, w = ms.shape[-2:]
    out = _upsample_last_axis(ms, weights)
    out = _upsample_last_axis(out.transpose(-1, -2), weights).transpose(-1, -2)
    if size is not None:
        if size[0] > ratio * h or size[1] > ratio * w:
            raise PansharpError(f"upsample size {size} exceeds ratio × LR size {(ratio * h, ratio * w)}")
        out = out[..., : size[0], : size[1]]
    return out.contiguous()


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
