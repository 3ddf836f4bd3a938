"""Forward physics of pansharpening: MTF kernels, ``A_SR`` and its adjoint, SRF, Poisson noise.

Pure functions on ``torch`` tensors (``SPEC.md`` §1). Shapes: ``x`` is the HR multispectral
image ``(B, C, H, W)``, ``y_ms = A_SR x`` is ``(B, C, h, w)`` with ``h = ceil(H / r)``.

Convention: decimation keeps every r-th pixel **starting at index 0**, so LR pixel ``i`` is
centred on HR pixel ``r·i`` (the interpolation partner is :func:`pansharp_cli.physics.resample.upsample`).
Blur is a correlation with a normalised, symmetric kernel over a padded image; ``padding`` is a
named choice: ``"reflect"`` (default, for real tiles; mirrors about the edge pixel, no repeat) or
``"circular"`` (the authors' code).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from ..choices import PADDINGS, SRF_MODES  # noqa: F401  (SRF_MODES: re-exported, classical reads it)
from ..errors import PansharpError, UsageError, check_shape
from .sensors import GENERIC, SENSORS, SensorPreset  # noqa: F401  (re-exported: the presets live in physics/sensors.py)


def sigma_from_gain(gain: float, ratio: int) -> float:
    """Std (HR pixels) of the Gaussian whose MTF equals ``gain`` at the LR Nyquist frequency.

    ``σ = r·sqrt(−2 ln G)/π``: a Gaussian's MTF is ``exp(−2π²σ²f²)``; setting it to ``G`` at
    ``f = 1/(2r)`` cycles per HR pixel gives the formula (``SPEC.md`` §1).
    """
    if not 0.0 < gain < 1.0:
        raise PansharpError(f"MTF gain must be in (0, 1), got {gain}")
    return ratio * math.sqrt(-2.0 * math.log(gain)) / math.pi


def gain_from_sigma(sigma: float, ratio: int) -> float:
    """The Nyquist gain of a Gaussian of std ``sigma`` (HR pixels) at ``ratio``:
    ``exp(−π²σ²/(2r²))``, the inverse of :func:`sigma_from_gain` (0.007 for σ = r)."""
    return math.exp(-(math.pi * sigma) ** 2 / (2 * ratio * ratio))


def kernel_radius(sigma: float) -> int:
    """Kernel radius used by the authors' code: ``int(σ/0.3 + 1)`` (14, i.e. 29×29, for σ = 4)."""
    return int(sigma / 0.3 + 1)


def gaussian_kernel(sigmas: tuple[float, ...], radius: int | None = None) -> torch.Tensor:
    """Isotropic Gaussian kernels, one per band, each normalised to sum 1.

    Args:
        sigmas: one std per band, in HR pixels.
        radius: half-width; default :func:`kernel_radius` of the largest sigma.

    Returns:
        ``(C, 2·radius + 1, 2·radius + 1)`` float32.
    """
    if any(s <= 0 for s in sigmas):
        raise PansharpError(f"MTF sigma must be positive, got {sigmas}")
    radius = kernel_radius(max(sigmas)) if radius is None else radius
    grid = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernels = []
    for s in sigmas:
        g = torch.exp(-(grid**2) / (2 * s * s))
        k2 = torch.outer(g, g)
        kernels.append(k2 / k2.sum())
    return torch.stack(kernels).to(torch.float32)


@dataclass(frozen=True)
class MTF:
    """The degradation settings shared by ``prepare``, the classical methods and the metrics.

    At most one of ``sigma`` (HR pixels, all bands; default ``ratio`` as in the paper),
    ``sensor`` (a key of :data:`SENSORS`) or ``gains`` (Nyquist gains: one for every MS band or
    one per band, with ``pan_gain`` for the pan; what :mod:`physics.mtf_estimate` measures on a pair,
    which ``origin`` then describes) determines the kernels.
    """

    ratio: int = 4
    sigma: float | None = None
    sensor: str | None = None
    padding: str = "reflect"
    selection: tuple[int, ...] | None = None  # 1-based bands picked (-b) from a product of source_bands
    source_bands: int | None = None
    gains: tuple[float, ...] | None = None  # MS Nyquist gains, one or one per band
    pan_gain: float | None = None  # the pan's, with gains
    origin: str | None = None  # where the kernels come from ("estimated from the pair ...", "recognised ...")

    def __post_init__(self) -> None:
        if self.ratio < 1 or int(self.ratio) != self.ratio:
            raise PansharpError(f"ratio must be a positive integer, got {self.ratio}")
        if sum(v is not None for v in (self.sigma, self.sensor, self.gains)) > 1:
            raise PansharpError("give one of an MTF sigma, a sensor preset or Nyquist gains, not both (nor all three)")
        if self.gains is not None and (not self.gains or self.pan_gain is None
                                       or not all(0 < g < 1 for g in (*self.gains, self.pan_gain))):
            raise PansharpError(f"MTF gains {self.gains} / pan gain {self.pan_gain}: each must be in (0, 1)")
        if self.sensor is not None and self.sensor not in SENSORS:
            raise PansharpError(f"unknown sensor {self.sensor!r}; choose from {', '.join(SENSORS)}")
        if self.sigma is not None and not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise UsageError(f"--sigma {self.sigma:g}: the MTF sigma must be a finite number above 0 (pan pixels)")
        if self.padding not in PADDINGS:
            raise PansharpError(f"unknown padding {self.padding!r}; choose from {PADDINGS}")

    def ms_gains(self, bands: int) -> tuple[float, ...]:
        """The sensor preset's Nyquist gain of each MS band. With a band ``selection`` of a
        ``source_bands`` product the preset has, each chosen band keeps its own gain (bands 2, 3,
        5, 7 of an 8-band WorldView-3 take the blue, green, red and NIR1 gains)."""
        if self.gains is not None:
            if len(self.gains) not in (1, bands):
                raise PansharpError(f"MTF gains {list(self.gains)} are for {len(self.gains)} bands, not {bands}")
            return tuple(self.gains) * (bands if len(self.gains) == 1 else 1)
        preset = SENSORS[self.sensor]
        if self.selection and self.source_bands in preset.ms_gains and len(self.selection) == bands:
            gains = preset.ms_gains[self.source_bands]
            return tuple(gains[b - 1] for b in self.selection)
        gains = preset.gains_for(bands)
        if gains is None:
            raise PansharpError(
                f"sensor {self.sensor} has presets for {sorted(preset.ms_gains)} bands, not for {bands} bands")
        return gains

    def ms_sigmas(self, bands: int) -> tuple[float, ...]:
        """Gaussian std per MS band, HR pixels (from :meth:`ms_gains` with a sensor preset)."""
        if self.sensor is None and self.gains is None:
            return (float(self.sigma if self.sigma is not None else self.ratio),) * bands
        return tuple(sigma_from_gain(g, self.ratio) for g in self.ms_gains(bands))

    def pan_sigma(self) -> float:
        """Gaussian std of the pan MTF (used to degrade the pan for ``D_s``), HR pixels."""
        if self.gains is not None:
            return sigma_from_gain(self.pan_gain, self.ratio)
        if self.sensor is None:
            return float(self.sigma if self.sigma is not None else self.ratio)
        return sigma_from_gain(SENSORS[self.sensor].pan_gain, self.ratio)

    def ms_kernel(self, bands: int) -> torch.Tensor:
        """``(C, k, k)`` MS kernels."""
        return gaussian_kernel(self.ms_sigmas(bands))

    def pan_kernel(self) -> torch.Tensor:
        """``(1, k, k)`` pan kernel."""
        return gaussian_kernel((self.pan_sigma(),))

    def check_fits(self, shape: tuple[int, int], bands: int | None, where: Path | str) -> None:
        """Refuse, before any kernel is built, an MTF whose kernel does not fit an image of
        ``shape = (H, W)`` (the image it blurs: pan-scale tiles or scenes).

        The blur pads by the kernel radius ``int(σ/0.3 + 1)``; reflect padding needs the radius
        below the shorter side, circular padding at most that side, so σ must stay below
        ``0.3 · side``. ``bands=None`` checks every band count of a sensor preset. Raises
        :class:`UsageError` naming ``where``, the option and the bound.
        """
        side = min(shape)
        room = side - 1 if self.padding == "reflect" else side
        counts = [bands] if bands is not None else (
            (list(SENSORS[self.sensor].ms_gains) or [1]) if self.sensor is not None else [1])
        sigma = max([self.pan_sigma()] + [s for b in counts for s in self.ms_sigmas(b)])
        radius = kernel_radius(sigma)
        if radius <= room:
            return
        option = f"the MTF of --sigma {self.sigma:g}" if self.sigma is not None else (
            f"the MTF of --sensor {self.sensor}" if self.sensor is not None
            else f"the MTF of gains {list(self.gains)}" if self.gains is not None
            else f"the default MTF (sigma = the ratio, {self.ratio})")
        bound = (f"pass --sigma below {0.3 * room:.3g}" if room >= 1 else "it is too small for any MTF")
        raise UsageError(f"{where}: image {shape[0]}×{shape[1]} is too small for {option}: sigma {sigma:.4g} px "
                         f"needs a {2 * radius + 1}×{2 * radius + 1} kernel ({self.padding} padding); {bound}")

    def describe(self, bands: int) -> dict:
        """Everything needed to rebuild the kernels, for output metadata."""
        d = asdict(self)
        d["ms_sigmas"] = [round(s, 6) for s in self.ms_sigmas(bands)]
        d["pan_sigma"] = round(self.pan_sigma(), 6)
        d["kernel_radius"] = kernel_radius(max(self.ms_sigmas(bands)))
        if self.sensor is not None or self.gains is not None:
            d["ms_gains"] = [round(g, 6) for g in self.ms_gains(bands)]
            d["pan_gain"] = round(self.pan_gain if self.gains is not None else SENSORS[self.sensor].pan_gain, 6)
        else:  # a sigma: its Nyquist gains, to compare with a sensor's
            d["ms_gains"] = [round(gain_from_sigma(s, self.ratio), 6) for s in self.ms_sigmas(bands)]
            d["pan_gain"] = round(gain_from_sigma(self.pan_sigma(), self.ratio), 6)
        if self.gains is not None:
            d["gains"] = [round(g, 6) for g in self.gains]
        return d


@dataclass(frozen=True)
class MTFSettings:
    """The MTF choices of a command line (``--sigma``, ``--sensor``, ``--padding``) before the
    ratio is known; :meth:`build` makes the :class:`MTF` of a pair."""

    sigma: float | None = None
    sensor: str | None = None
    padding: str = "reflect"
    estimate: bool = False  # --sigma auto: estimated from each pair (mtf_estimate)
    gains: tuple[float, ...] | None = None  # recorded Nyquist gains (an output's tags), with pan_gain
    pan_gain: float | None = None
    origin: str | None = None

    def __post_init__(self) -> None:
        if self.sigma is not None and not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise UsageError(f"--sigma {self.sigma:g}: the MTF sigma must be a finite number above 0 (pan pixels)")
        if sum(bool(v) for v in (self.sigma is not None, self.sensor is not None, self.estimate,
                                 self.gains is not None)) > 1:
            raise UsageError("give --sigma or --sensor, not both")
        if self.padding not in PADDINGS:
            raise UsageError(f"--padding {self.padding!r}: choose from {', '.join(PADDINGS)}")

    @property
    def given(self) -> bool:
        """True when an MTF was chosen (else a model's own MTF applies)."""
        return self.sigma is not None or self.sensor is not None or self.estimate or self.gains is not None

    def build(self, ratio: int, selection: tuple[int, ...] | None = None, source_bands: int | None = None) -> MTF:
        """The MTF at ``ratio``; ``selection`` (1-based) of a ``source_bands`` product makes a
        sensor preset follow the chosen bands. With nothing chosen, the paper's σ = ratio (the
        simulation's blur); a real pair's default, its sensor's MTF or an estimate, needs the
        pair: :func:`mtf_estimate.mtf_for_pair`."""
        if self.estimate:
            raise UsageError("--sigma auto estimates the MTF of each MS/pan pair; this command has no pair to "
                             "estimate it from: pass --sigma or --sensor")
        gains = tuple(self.gains) if self.gains is not None else None  # recorded for the bands as used
        return MTF(ratio=ratio, sigma=self.sigma, sensor=self.sensor, padding=self.padding,
                   selection=tuple(selection) if selection else None, source_bands=source_bands if selection else None,
                   gains=gains, pan_gain=self.pan_gain if gains is not None else None,
                   origin=self.origin)

    def for_pair(self, pair) -> MTF:
        """The MTF of a :class:`rasters.ScenePair`: its ratio and its selected bands (an
        estimate, ``estimate``, is made by :func:`mtf_estimate.mtf_for_pair`)."""
        return self.build(pair.ratio, pair.ms_bands, pair.source_bands)

    @staticmethod
    def from_record(d: dict) -> MTFSettings:
        """The settings an output's or a model's MTF record (:meth:`MTF.describe`) rebuilds."""
        if d.get("gains") is not None:
            return MTFSettings(padding=d.get("padding", "reflect"), gains=tuple(d["gains"]),
                               pan_gain=d.get("pan_gain"), origin=d.get("origin"))
        sigma, sensor = d.get("sigma"), d.get("sensor")
        if sigma is None and sensor is None:  # the paper's default it was made with: sigma = the ratio
            sigma = (d.get("ms_sigmas") or [None])[0] or d.get("ratio")
        return MTFSettings(sigma, sensor, d.get("padding", "reflect"), origin=d.get("origin") if sensor else None)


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
    """Keep every ``ratio``-th pixel starting at index 0: ``(B, C, H, W)`` → ``(B, C, ceil(H/r), ceil(W/r))``."""
    check_shape(x, ["B", "C", "H", "W"], "x")
    return x[..., ::ratio, ::ratio]


def decimate_adjoint(y: torch.Tensor, ratio: int, size: tuple[int, int]) -> torch.Tensor:
    """Adjoint of :func:`decimate`: zero-filled ``(B, C, H, W)`` with ``y`` at pixels ``(r·i, r·j)``.

    Not an upsampler (it divides mean intensity by ``r²``): use :func:`resample.upsample`.
    """
    c = check_shape(y, ["B", "C", "h", "w"], "y")["C"]
    h, w = size
    if (h + ratio - 1) // ratio != y.shape[-2] or (w + ratio - 1) // ratio != y.shape[-1]:
        raise PansharpError(f"HR size {size} does not decimate by {ratio} to {tuple(y.shape[-2:])}")
    out = y.new_zeros(y.shape[0], c, h, w)
    out[..., ::ratio, ::ratio] = y
    return out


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


def apply_srf(x: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Synthetic pan ``R_pan x = Σ_c w_c x_c``: ``(B, C, H, W)``, ``(C,)`` → ``(B, 1, H, W)``."""
    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    check_shape(weights, [c], "srf weights")
    return torch.einsum("bchw,c->bhw", x, weights.to(x.dtype)).unsqueeze(1)


def srf_average(bands: int) -> torch.Tensor:
    """Flat SRF ``w_c = 1/C`` (the paper's default), ``(C,)`` float64."""
    return torch.full((bands,), 1.0 / bands, dtype=torch.float64)


def check_srf_weights(weights: list[float] | tuple[float, ...]) -> None:
    """Refuse SRF weights that cannot describe a pan (:class:`UsageError` naming
    ``--srf-weights``): non-finite, negative, or all zero. They need not sum to 1."""
    text = ",".join(f"{w:g}" for w in weights)
    if not weights or not all(math.isfinite(w) for w in weights):
        raise UsageError(f"--srf-weights {text}: every weight must be a finite number")
    if any(w < 0 for w in weights):
        raise UsageError(f"--srf-weights {text}: weights must not be negative (a pan is a non-negative "
                         "combination of the bands)")
    if not any(w > 0 for w in weights):
        raise UsageError(f"--srf-weights {text}: at least one weight must be positive")


def srf_fixed(weights: list[float] | tuple[float, ...], bands: int) -> torch.Tensor:
    """User-given SRF weights (checked by :func:`check_srf_weights`), used as given (not
    renormalised), ``(C,)`` float64."""
    check_srf_weights(weights)
    if len(weights) != bands:
        raise PansharpError(f"{len(weights)} SRF weights given for {bands} bands")
    return torch.tensor(list(weights), dtype=torch.float64)


def solve_normal_equations(xtx: torch.Tensor, xty: torch.Tensor) -> torch.Tensor:
    """Least-squares coefficients from accumulated normal equations ``XᵀX β = Xᵀy``.

    Args:
        xtx: ``(P, P)``; xty: ``(P,)``; both float64 (accumulated over windows).

    Returns:
        ``(P,)`` float64. Uses ``lstsq`` so that collinear bands still give an answer.
    """
    check_shape(xtx, ["P", "P"], "XtX")
    return torch.linalg.lstsq(xtx, xty.unsqueeze(-1)).solution.squeeze(-1)


def solve_nonnegative(xtx: torch.Tensor, xty: torch.Tensor, tol: float = 1e-12) -> torch.Tensor:
    """Non-negative least squares from normal equations: ``argmin_{β ≥ 0} ‖Xβ − y‖²`` given
    ``XᵀX`` ``(P, P)`` and ``Xᵀy`` ``(P,)`` float64 (Lawson & Hanson 1974, active set).

    A spectral response is non-negative; unconstrained least squares on strongly correlated
    bands (8-band WorldView, Landsat) returns large weights of both signs, and a synthetic pan
    built from them matches the pan only by cancellation. Returns ``(P,)`` float64.
    """
    check_shape(xtx, ["P", "P"], "XtX")
    p = xty.shape[0]
    scale = float(torch.diagonal(xtx).max()) or 1.0
    w = torch.zeros(p, dtype=torch.float64)
    passive = torch.zeros(p, dtype=torch.bool)
    for _ in range(3 * p + 10):
        grad = xty - xtx @ w
        free = ~passive
        if not free.any() or float(grad[free].max()) <= tol * scale:
            break
        j = int(torch.where(free, grad, torch.tensor(-math.inf, dtype=torch.float64)).argmax())
        passive[j] = True
        while True:
            z = torch.zeros(p, dtype=torch.float64)
            idx = passive.nonzero().squeeze(-1)
            z[idx] = torch.linalg.lstsq(xtx[idx][:, idx], xty[idx].unsqueeze(-1)).solution.squeeze(-1)
            if bool((z[idx] > 0).all()):
                w = z
                break
            neg = idx[z[idx] <= 0]
            alpha = float(torch.min(w[neg] / (w[neg] - z[neg]).clamp_min(1e-300)))
            w = w + alpha * (z - w)
            passive &= w > tol
            w[~passive] = 0.0
    return w


def srf_sums(ms_lr: torch.Tensor, pan_lr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Normal-equation sums of the pan on the MS bands **and a constant** (last column):
    ``ms_lr (C, N)``, ``pan_lr (N,)`` → ``(XᵀX (C+1, C+1), Xᵀy (C+1,))`` float64, ``X = [ms, 1]``.
    Sums of several tiles add up; :func:`srf_from_sums` solves them."""
    x = torch.cat([ms_lr.double(), torch.ones(1, ms_lr.shape[-1], dtype=torch.float64)])
    return x @ x.T, x @ pan_lr.double()


def srf_from_sums(xtx: torch.Tensor, xty: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The SRF ``w ≥ 0`` and the intercept ``b`` (free in sign) minimising
    ``‖pan − Σ w_c ms_c − b‖²``, from :func:`srf_sums`: the constant is eliminated by centring
    (``b = μ_pan − w·μ_ms``), then non-negative least squares (:func:`solve_nonnegative`) on the
    centred sums. A dark-level offset then stays in ``b`` and out of the weights (pan =
    0.5·b1 + 0.5·b2 + 0.2 gives ``w = (0.5, 0.5)``, ``b = 0.2``). Returns ``((C,) float64, b)``."""
    c = xtx.shape[0] - 1
    n = float(xtx[c, c])
    if n <= c:
        raise PansharpError(f"too few valid pixels ({n:.0f}) to regress the pan on {c} MS bands")
    mu_x, mu_y = xtx[:c, c] / n, float(xty[c]) / n
    cxx = xtx[:c, :c] - n * torch.outer(mu_x, mu_x)
    cxy = xty[:c] - n * mu_x * mu_y
    w = solve_nonnegative(cxx, cxy)
    return w, mu_y - float(w @ mu_x)


def srf_from_samples(samples) -> torch.Tensor:
    """The SRF of :func:`srf_from_sums` fitted on every ``(ms_lr (C, N), pan_lr (N,))`` pair of
    ``samples`` together (tiles, windows): their sums added, then solved once. ``(C,)`` float64."""
    sums = [srf_sums(x, y) for x, y in samples]
    return srf_from_sums(sum(s[0] for s in sums), sum(s[1] for s in sums))[0]


def srf_regress(ms_lr: torch.Tensor, pan_lr: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """SRF by non-negative least squares of the pan on the MS at reduced resolution, with a
    free constant that is dropped from the SRF (:func:`srf_from_sums`).

    Args:
        ms_lr: ``(B, C, h, w)`` the LR-MS; pan_lr: ``(B, 1, h, w)`` the pan degraded by ``A_SR``.
        mask: optional ``(B, 1, h, w)`` bool, True where valid.

    Returns:
        ``(C,)`` float64 weights ``w ≥ 0`` minimising ``‖pan_lr − Σ w_c ms_c − b‖²``.
    """
    c = check_shape(ms_lr, ["B", "C", "h", "w"], "ms_lr")["C"]
    check_shape(pan_lr, [ms_lr.shape[0], 1, ms_lr.shape[2], ms_lr.shape[3]], "pan_lr")
    x = ms_lr.permute(1, 0, 2, 3).reshape(c, -1)
    y = pan_lr.reshape(-1)
    if mask is not None:
        keep = mask.reshape(-1)
        x, y = x[:, keep], y[keep]
    return srf_from_sums(*srf_sums(x, y))[0]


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
