"""The multiresolution baselines: MTF-matched generalized Laplacian pyramid (MTF-GLP) with
high-pass modulation (``mtf-glp-hpm``) or full-scale regression gains (``mtf-glp-fs``).

Both inject the pan's detail above each MS band's MTF cut-off, ``P − P_L,c``, where the low-pass
pan of band ``c`` is the pan through that band's MTF, decimated onto the MS's LR grid and
interpolated back as the MS is (:func:`pan_lowpass`): ``P_L,c = U(A_SR,c P)``. What survives in
``P − P_L,c`` is what the MS cannot hold (Aiazzi, Alparone, Baronti, Garzelli & Selva,
"MTF-tailored multiscale fusion of high-resolution MS and Pan imagery", PE&RS 72(5), 2006; the
GLP itself: Aiazzi et al., IEEE TGRS 40(10), 2002).

* **HPM** (high-pass modulation; Aiazzi et al., URBAN 2003; Vivone et al., "Contrast and
  error-based fusion schemes", IEEE GRSL 2014): ``F_c = M̃_c · P_c / P_L,c`` with the pan first
  matched to band ``c`` over the scene, ``P_c = (P − μ_P) · σ(M̃_c)/σ(P_L,c) + μ(M̃_c)``, and
  ``P_L,c`` the low-pass of that matched pan. The low-pass is linear and keeps constants, so
  ``P_L`` of the matched pan is ``(P_L,c − μ_P)·a_c + μ(M̃_c)``: one low-pass of the raw pan per
  band serves. The matching's σ is that of the GLP low-pass of the band (the toolbox takes a
  generic Gaussian low-pass of the pan for it). The division's guard is ours: the matched
  low-pass is floored at :data:`HPM_FLOOR` × the band's scene mean. Where a band's content does
  not follow the pan's, the matching takes the low-pass to 0 in dark places and the modulation
  grows without bound (the toolbox divides by ``P_L + eps``): on the 8-band ratio-2 scene of
  tests/test_methods_glp.py (2026-12-24), ERGAS 30,000 dividing by the low-pass clamped at
  1e-6, 27 keeping ``M̃_c`` where it is below 1e-6, 2.75 floored at 0.2 (bicubic interpolation
  4.8, MTF-GLP-FS 1.8).
* **FS** (Vivone, Restaino & Chanussot, "Full scale regression-based injection coefficients for
  panchromatic sharpening", IEEE TIP 27(7), 2018): ``F_c = M̃_c + g_c (P − P_L,c)``, with
  ``g_c = cov(M̃_c, P) / cov(P_L,c, P)`` over the scene at full scale.

Conventions: ``M̃`` the MS interpolated onto the pan grid (``ClassicalOptions.upsample``, the
same interpolation :func:`pan_lowpass` uses); every statistic over the scene's valid pixels,
accumulated window by window (:class:`classical.Moments`), so a windowed result equals the whole
image's; ``(B, C, H, W)`` tensors in [0, 1] units; the MTF is the pair's, per band (preset,
metadata or estimate: :mod:`physics.mtf_estimate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import PansharpError
from ..physics.operators import a_sr_on
from ..tiling.grid import Grid

HPM_FLOOR = 0.2  # of the band's scene mean: the least denominator of HPM's modulation


def pan_lowpass(pan: torch.Tensor, sigmas: tuple[float, ...], grid: Grid, upsample: str,
                padding: str = "reflect") -> torch.Tensor:
    """``P_L,c = U(A_SR,c P)``: ``pan (B, 1, H, W)`` blurred by each band's Gaussian MTF
    (``sigmas``, pan pixels, one per band), sampled on the MS's LR ``grid`` (its phase's fraction
    in the kernel, :func:`operators.a_sr_on`) and interpolated back onto the pan grid with
    ``upsample`` at that phase (:meth:`Grid.upsample`, as the MS is). Returns ``(B, C, H, W)``;
    bands of one σ share one low-pass (all bands: an expanded view of it, the usual case)."""
    h, w = pan.shape[-2:]
    distinct = sorted(set(float(s) for s in sigmas))
    lr = a_sr_on(pan.expand(-1, len(distinct), -1, -1), tuple(distinct), grid, padding)
    low = grid.upsample(lr, upsample, size=(h, w))
    if len(distinct) == 1:
        return low.expand(-1, len(sigmas), -1, -1)
    return low[:, [distinct.index(float(s)) for s in sigmas]]


@dataclass(frozen=True)
class HPMParams:
    """``a_c = σ(M̃_c)/σ(P_L,c)``, the pan's mean and each band's mean (module docstring)."""

    gains: torch.Tensor  # (C,)
    pan_mean: float
    ms_mean: torch.Tensor  # (C,)


@dataclass(frozen=True)
class FSParams:
    """``g_c = cov(M̃_c, P) / cov(P_L,c, P)``."""

    gains: torch.Tensor  # (C,)


def fit_hpm(m) -> HPMParams:
    """The scene statistics of HPM from :class:`classical.Moments` (with the low-pass sums)."""
    mu = m.ms_mean()
    if bool((mu <= 0).any()):
        raise PansharpError("MTF-GLP-HPM: a band's mean over the scene is not positive (its modulation has no scale)")
    sd_ms = torch.diagonal(m.ms_cov()).clamp_min(0).sqrt()
    mu_l, var_l = m.pan_low_mean_var()
    if bool((var_l <= 0).any()):
        raise PansharpError("MTF-GLP-HPM: the pan's low-pass is constant over the scene")
    pan_mean, _ = m.pan_mean_std()
    return HPMParams(sd_ms / var_l.sqrt(), pan_mean, mu)


def fit_fs(m) -> FSParams:
    """The full-scale injection gains of FS from :class:`classical.Moments`."""
    cov_mp, cov_lp = m.pan_covariances()
    if bool((cov_lp <= 0).any()):
        raise PansharpError("MTF-GLP-FS: the pan's low-pass does not co-vary with the pan (no spatial detail)")
    return FSParams(cov_mp / cov_lp)


def hpm(ms_up: torch.Tensor, pan: torch.Tensor, pan_low: torch.Tensor, prm: HPMParams) -> torch.Tensor:
    """``F_c = M̃_c · P_c / max(P_L,c, HPM_FLOOR·μ(M̃_c))`` with the pan matched to each band
    (module docstring)."""
    a = prm.gains.to(ms_up.dtype).view(1, -1, 1, 1)
    mu = prm.ms_mean.to(ms_up.dtype).view(1, -1, 1, 1)
    p_eq = (pan - prm.pan_mean) * a + mu
    low = (pan_low - prm.pan_mean) * a + mu
    return ms_up * p_eq / torch.maximum(low, HPM_FLOOR * mu)


def fs(ms_up: torch.Tensor, pan: torch.Tensor, pan_low: torch.Tensor, prm: FSParams) -> torch.Tensor:
    """``F_c = M̃_c + g_c (P − P_L,c)``."""
    return ms_up + prm.gains.to(ms_up.dtype).view(1, -1, 1, 1) * (pan - pan_low)


def describe(params) -> dict:
    """The fitted parameters as plain JSON."""
    return {k: ([round(float(t), 8) for t in v] if isinstance(v, torch.Tensor) else
                (round(v, 8) if isinstance(v, float) and math.isfinite(v) else v))
            for k, v in params.__dict__.items()}


@dataclass(frozen=True)
class HPMBase:
    """MTF-GLP-HPM of a scene as a network's base: ``(ms (B, C, h, w), pan (B, 1, H, W), grid)``
    → ``(B, C, H, W)``, the same values as ``--method mtf-glp-hpm`` at ``gain`` 1 (tested).

    A network on this base (``PanNetConfig.base``, :mod:`learn.nets`) predicts
    ``x̂ = HPM(y) ⊕ g(y)`` (``⊕``: ``+`` or ``· exp``) instead of ``up(y_ms) ⊕ g(y)``: it learns a
    correction of MTF-GLP-HPM, and a zero correction is that method exactly. An adaptation on
    it starts there (the detail head zeroed, :func:`learn.starts.on_base`). The base depends on
    the scene, not on the weights: the pan's matching to each band over the whole scene
    (:func:`fit_hpm`, from :func:`methods.fusers.hpm_base` or a fuser's statistics pass) and
    each band's MTF; it is recomputed on every input the network sees (the EI loss's transformed
    measurements too) with those statistics held fixed. Units: the network sees the scene at
    ``gain ×`` its [0, 1] units (:mod:`learn.adapt`'s level); HPM is scale-covariant
    (``HPM(g·ms, g·pan)`` with its means scaled by ``g`` is ``g·HPM(ms, pan)``), so the
    statistics stay in [0, 1] units and their means are scaled at the call."""

    params: HPMParams  # fitted on the scene, [0, 1] units
    sigmas: tuple[float, ...]  # each band's MTF, pan pixels
    upsample: str = "bicubic"
    padding: str = "reflect"
    gain: float = 1.0  # the network's inputs are gain × the scene's [0, 1] units

    def __call__(self, ms: torch.Tensor, pan: torch.Tensor, grid: Grid) -> torch.Tensor:
        p, g = self.params, self.gain
        scaled = HPMParams(p.gains.to(ms.device), p.pan_mean * g, p.ms_mean.to(ms.device) * g)
        ms_up = grid.upsample(ms, self.upsample, size=tuple(pan.shape[-2:]))
        low = pan_lowpass(pan, self.sigmas, grid, self.upsample, self.padding)
        return hpm(ms_up, pan, low, scaled)

    def at_gain(self, gain: float) -> HPMBase:
        return HPMBase(self.params, self.sigmas, self.upsample, self.padding, float(gain))

    def describe(self) -> dict:
        return {"base": "mtf-glp-hpm", "params": describe(self.params),
                "ms_sigmas": [round(float(s), 6) for s in self.sigmas], "upsample": self.upsample,
                "padding": self.padding}
