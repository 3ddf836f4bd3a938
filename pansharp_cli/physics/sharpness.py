"""How sharp the product is: the MS sensor's nominal MTF, or all the pan's detail (``--sharpness``).

Wald's synthesis property (Wald, Ranchin & Mangolini, "Fusion of satellite images of different
spatial resolutions: assessing the quality of resulting images", PE&RS 63(6), 1997): the fused
image should be as close as possible to the image the MS sensor would observe at the pan's
resolution. That sensor's MTF is its nominal one: a Nyquist gain ``G`` at the LR grid's Nyquist
frequency, a preset's (:mod:`physics.sensors`) or, for a sensor not known, the toolboxes' generic
0.3 (:data:`physics.mtf_estimate.GENERIC_MS_GAIN`), which ``prepare --protocol toolbox`` degrades
with too.

The MTF :mod:`physics.mtf_estimate` measures on a pair, ``σ_m`` per band, is the MS's blur
*relative to the pan*. When it is wider than the nominal ``σ_n`` (the pan sharper than the MS
sensor would be at the pan's resolution: a sharp pan sensor, or a pan resized from a finer
one), a fusion that reproduces the pan's detail is sharper than that sensor's image by a
Gaussian of ``σ_e = sqrt(σ_m² − σ_n²)`` (Gaussians compose by adding variances), and
``nominal`` takes it there: ``(k_σn * (k_σe * x))↓r = (k_σm * x)↓r``, so the product is
consistent with the MS under the nominal MTF exactly as the fusion was under the measured
one. When ``σ_m ≤ σ_n`` nothing is done (detail the pan lacks cannot be made), nor when the
MTF is the sensor's own (a preset, ``--sigma``, ``--sensor``: ``MTF.nominal_gain`` None).

``σ_m`` is measured where the pair's content places the MS (:func:`content_scale`): a
georeferenced pair is fused where its georeferencing puts the MS, and when that is off the
content (``landsat8-reflectance`` of ``../shared/data``: (−0.82, +0.98) pan px) the fit there is
wider (σ 1.30 against 0.96 at the content's phase): that width is misregistration, which a blur
would only hide, not sharpness.

Conventions: σ in pan pixels; ``(B, C, H, W)`` tensors; reflect padding at the array's edges.
The kernel is the band-limited Gaussian ``k[n] = ∫_{−½}^{½} exp(−2π²σ²f²) cos(2πfn) df``
(``f`` in cycles per pan pixel): its frequency response is the continuous Gaussian's over the
whole band, which a sampled Gaussian's is not below σ ≈ 0.6 (at σ = 0.3 a sampled Gaussian's
Nyquist gain is 0.98, the continuous one's 0.64); truncated at :func:`radius` and normalised to a
sum of 1: its response is then within 0.025 of the continuous one over the band (the truncation's
ripple, largest near Nyquist).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import MTF, sigma_from_gain
from ..choices import SHARPNESS_MODES as MODES
# Below this σ_e the Gaussian's Nyquist gain is above 0.95: nothing worth a convolution.
MIN_SIGMA = math.sqrt(-2 * math.log(0.95)) / math.pi
_QUADRATURE = 4096  # midpoints over the band for the kernel's integral


def content_scale(pair, mode: str = "nominal") -> float:
    """What the measured MTF's σ is multiplied by to be the σ at the phase where ``pair``'s content
    places its MS: for a georeferenced pair read where its georeferencing puts the MS, the phase
    search's σ over the σ as read, on the same windows (:func:`mtf_estimate.estimate_phase` with
    :data:`registration.CHECK_WINDOWS`: the check :func:`registration.register` made, cached),
    at most 1; 1 for a pair placed by its content or by ``--ms-phase``, and where the search fell
    back; 1 where ``mode`` is not ``nominal`` (the measured MTF then goes unused)."""
    if mode != "nominal" or not (pair.ms_phase_known and pair.georeferenced and pair.align == "geo"):
        return 1.0
    from .mtf_estimate import estimate_phase
    from .registration import CHECK_WINDOWS

    est = estimate_phase(pair, CHECK_WINDOWS)
    if est.fallback is not None or est.sigma is None or not est.sigma_at_center:
        return 1.0
    return min(1.0, est.sigma / est.sigma_at_center)


def measured_sigmas(mtf: MTF, bands: int, scale: float = 1.0) -> tuple[float, ...]:
    """``σ_m`` of each band: ``mtf``'s, times ``scale`` (:func:`content_scale`)."""
    return tuple(s * scale for s in mtf.ms_sigmas(bands))


def excess_sigmas(mtf: MTF, bands: int, scale: float = 1.0) -> tuple[float, ...] | None:
    """``σ_e`` of each of ``bands`` MS bands (pan pixels; 0 where the measured MTF, its σ times
    ``scale``, is not wider than the nominal one by :data:`MIN_SIGMA`), or None when no band has
    any (or ``mtf`` is the sensor's own: no ``nominal_gain``)."""
    if mtf.nominal_gain is None:
        return None
    nominal = sigma_from_gain(mtf.nominal_gain, mtf.ratio)
    out = []
    for s in measured_sigmas(mtf, bands, scale):
        e = math.sqrt(max(0.0, s * s - nominal * nominal))
        out.append(e if e >= MIN_SIGMA else 0.0)
    return tuple(out) if any(out) else None


def radius(sigmas: tuple[float, ...]) -> int:
    """Taps each side of the widest kernel: ``max(6, ⌈4σ⌉)`` (0 for no blur). Six at least: the
    band-limited kernel of a small σ has tails (its response at Nyquist is far from 0), and its
    truncation's ripple stays within 0.025 of the continuous response over the band from 6 taps
    (0.04 at 3, σ 0.5; measured by ``tests/test_physics_sharpness.py``)."""
    widest = max(sigmas, default=0.0)
    return 0 if widest <= 0 else max(6, math.ceil(4 * widest))


def kernel(sigma: float, taps: int) -> np.ndarray:
    """``(2·taps + 1,)`` float64: the band-limited Gaussian of ``sigma`` (module docstring);
    the unit impulse for ``sigma`` 0."""
    n = np.arange(-taps, taps + 1, dtype=np.float64)
    if sigma <= 0:
        return (n == 0).astype(np.float64)
    f = (np.arange(_QUADRATURE) + 0.5) / _QUADRATURE - 0.5
    k = (np.exp(-2 * (math.pi * sigma * f) ** 2)[None] * np.cos(2 * math.pi * f[None] * n[:, None])).mean(1)
    return k / k.sum()


def gain(sigma: float, frequency: float, taps: int | None = None) -> float:
    """The response of :func:`kernel` at ``frequency`` (cycles per pan pixel)."""
    t = radius((sigma,)) if taps is None else taps
    n = np.arange(-t, t + 1)
    return float((kernel(sigma, t) * np.cos(2 * math.pi * frequency * n)).sum())


def to_nominal(x, sigmas: tuple[float, ...]):
    """``x`` ``(B, C, H, W)`` torch with band ``c`` blurred by the kernel of ``sigmas[c]``
    (separable, reflect padding at ``x``'s edges, same shape and dtype). Raises ``ValueError``
    when ``x`` is too small for the padding (a side of at most :func:`radius` pixels)."""
    import torch
    import torch.nn.functional as F

    taps = radius(sigmas)
    if taps == 0:
        return x
    if min(x.shape[-2:]) <= taps:
        raise ValueError(f"an image of {x.shape[-2]}×{x.shape[-1]} pan pixels is too small for the "
                         f"{2 * taps + 1}-tap blur to the nominal MTF")
    c = x.shape[1]
    k = torch.from_numpy(np.stack([kernel(s, taps) for s in sigmas])).to(x.dtype)  # (C, 2t+1)
    y = F.pad(x, (taps, taps, taps, taps), mode="reflect")
    y = F.conv2d(y, k.view(c, 1, 1, -1), groups=c)
    return F.conv2d(y, k.view(c, 1, -1, 1), groups=c)


def describe(mtf: MTF, bands: int, mode: str, scale: float = 1.0) -> dict:
    """What ``mode`` did to a product under ``mtf`` (``scale``: :func:`content_scale`), for the
    output's tags."""
    e = excess_sigmas(mtf, bands, scale) if mode == "nominal" else None
    d: dict = {"mode": mode}
    if mtf.nominal_gain is not None:
        d["nominal_gain"] = mtf.nominal_gain
        d["nominal_sigma"] = round(sigma_from_gain(mtf.nominal_gain, mtf.ratio), 6)
        d["measured_sigmas"] = [round(s, 6) for s in measured_sigmas(mtf, bands, scale)]
        d["content_scale"] = round(scale, 6)
    d["excess_sigmas"] = None if e is None else [round(s, 6) for s in e]
    d["rule"] = ("each band blurred by the band-limited Gaussian of sigma_e = sqrt(measured^2 - nominal^2) pan px "
                 "where the MTF measured on the pair (at the phase its content gives: measured = the MTF's sigma x "
                 "content_scale) is wider than the sensor's nominal one (physics/sharpness.py)"
                 if mode == "nominal" else "the network's output as learnt: all the pan's detail")
    return d


def note(mtf: MTF, bands: int, mode: str, scale: float = 1.0) -> str | None:
    """One line for the run's notes when ``nominal`` changes the product, else None."""
    e = excess_sigmas(mtf, bands, scale) if mode == "nominal" else None
    if e is None:
        return None
    nominal = sigma_from_gain(mtf.nominal_gain, mtf.ratio)
    widest = max(measured_sigmas(mtf, bands, scale))
    each = (f"σ {e[0]:.2f} px" if len(set(e)) == 1 else "σ " + "/".join(f"{s:.2f}" for s in e) + " px")
    return (f"sharpness: the MTF measured on the pair (σ up to {widest:.3f} pan px"
            + (" where its content places the MS" if scale < 1 else "") + f") is wider than the sensor's "
            f"nominal one (gain {mtf.nominal_gain:g}, σ {nominal:.3f}): the pan is sharper than the MS sensor would "
            f"be at its resolution, so the product is taken to the nominal MTF (each band blurred by {each}); "
            f"--sharpness pan keeps all the pan's detail")
