"""AWLP, additive wavelet luminance proportional (``--method awlp``).

Otazu, González-Audícana, Fors & Núñez, "Introduction of sensor spectral response into image
fusion methods. Application to wavelet-based methods", IEEE TGRS 43(10), 2005; in the field's
benchmark as its toolboxes run it (Vivone et al., "A critical comparison among pansharpening
algorithms", IEEE TGRS 2015; "A new benchmark based on recent advances in multispectral
pansharpening", IEEE GRSM 2021):

``F_c = M̃_c + (M̃_c / ((1/C) Σ_k M̃_k)) · a_c (P − A_L P)``,

* ``M̃`` the MS interpolated onto the pan grid (``ClassicalOptions.upsample``), the ratio
  ``M̃_c / mean_k M̃_k`` the band's share of the local luminance (detail in proportion to it);
* ``a_c = σ(M̃_c) / σ(P)`` over the scene: the pan matched to band ``c`` in mean and deviation
  before its decomposition (the toolboxes' histogram matching; the low-pass keeps constants, so
  the matching's offset leaves the detail alone);
* ``P − A_L P`` the sum of the pan's first ``L = ⌈log₂ r⌉`` à trous wavelet planes:
  ``A_L`` the undecimated cascade of the cubic B-spline ``[1, 4, 6, 4, 1] / 16``, separable, its
  taps spaced ``2^l`` apart at level ``l`` (Starck & Murtagh's "à trous" algorithm), reflect
  padding at each level (a symmetric filter keeps a reflected image reflected, so the cascade
  equals one reflection of the window: windowed results equal the whole image's).

The method uses no MTF: the B-spline is its own fixed low-pass. Our one deviation is the guard of
the ratio: it is clamped to ``[0, C]``, the range it has wherever the interpolated bands are
non-negative (the toolbox divides by the mean plus machine epsilon; bicubic ringing below 0 near
a dark edge then gives ratios without bound). Shapes ``(B, C, H, W)`` and ``(B, 1, H, W)`` in
[0, 1] units; statistics over the scene's valid pixels (:class:`classical.Moments` "ms" and
"pan" groups), accumulated window by window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..errors import PansharpError

B3 = (1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16)  # the cubic B-spline's taps


def levels(ratio: int) -> int:
    """``⌈log₂ r⌉``: the wavelet planes whose scales the MS lacks (the toolboxes' count)."""
    return max(1, math.ceil(math.log2(ratio)))


def radius(ratio: int) -> int:
    """Pan pixels :func:`atrous_lowpass` reads on each side: ``Σ_l 2·2^l = 2(2^L − 1)``."""
    return 2 * (2 ** levels(ratio) - 1)


def atrous_lowpass(pan: torch.Tensor, ratio: int) -> torch.Tensor:
    """``A_L P``: ``pan (B, 1, H, W)`` through the B-spline cascade of :func:`levels` levels
    (module docstring), same shape. Each 1-D pass is five shifted slices summed with the taps
    (about 10× faster on CPU than a 1-channel dilated ``conv2d``, the same sums up to float32
    rounding: issue 33's speed)."""
    x = pan
    for level in range(levels(ratio)):
        d = 2 ** level
        if 2 * d >= min(x.shape[-2:]):
            raise PansharpError(f"AWLP: a {tuple(x.shape[-2:])} pan is too small for its level-{level + 1} "
                                f"wavelet ({4 * d + 1} taps)")
        for dim, pad in ((-1, (2 * d, 2 * d, 0, 0)), (-2, (0, 0, 2 * d, 2 * d))):
            n, xp = x.shape[dim], F.pad(x, pad, mode="reflect")
            out = xp.narrow(dim, 2 * d, n) * B3[2]
            for t in (0, 1, 3, 4):
                out.add_(xp.narrow(dim, t * d, n), alpha=B3[t])
            x = out
    return x


@dataclass(frozen=True)
class AWLPParams:
    """``a_c = σ(M̃_c) / σ(P)`` per band, and the ratio whose levels the detail spans."""

    gains: torch.Tensor  # (C,)
    ratio: int


def fit(m, ratio: int) -> AWLPParams:
    """The scene statistics of AWLP from :class:`classical.Moments` (groups "ms" and "pan")."""
    _, sd_pan = m.pan_mean_std()
    if not sd_pan > 0:
        raise PansharpError("AWLP: the pan is constant over the scene (it has no detail to inject)")
    sd_ms = torch.diagonal(m.ms_cov()).clamp_min(0).sqrt()
    return AWLPParams(sd_ms / sd_pan, int(ratio))


def awlp(ms_up: torch.Tensor, pan: torch.Tensor, prm: AWLPParams) -> torch.Tensor:
    """``F_c = M̃_c + clamp(M̃_c / mean_k M̃_k, 0, C) · a_c (P − A_L P)`` (module docstring)."""
    c = ms_up.shape[1]
    detail = pan - atrous_lowpass(pan, prm.ratio)  # (B, 1, H, W)
    share = (ms_up / ms_up.mean(1, keepdim=True)).nan_to_num_(0.0, 0.0, 0.0).clamp_(0, c)
    return ms_up + share * prm.gains.to(ms_up.dtype).view(1, -1, 1, 1) * detail


def describe(prm: AWLPParams) -> dict:
    return {"gains": [round(float(g), 8) for g in prm.gains], "levels": levels(prm.ratio)}
