"""The MTF model: Gaussian kernels from Nyquist gains, the sensor presets, and the MTF a
command line, a model or an output records (``SPEC.md`` §1).

Convention: ``σ`` in HR (pan) pixels; a Gaussian's Nyquist gain is ``exp(−π²σ²/(2r²))`` at the
LR Nyquist frequency ``1/(2r)`` cycles per HR pixel. Kernels are ``(C, k, k)`` float32, each
normalised to sum 1, ``k = 2·int(σ/0.3 + 1) + 1`` (the authors' radius).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..choices import PADDINGS
from ..errors import PansharpError, UsageError
from .sensors import SENSORS

if TYPE_CHECKING:  # torch is imported where a kernel is built: the MTF's model and the estimate need none
    import torch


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
    import torch

    grid = torch.arange(-radius, radius + 1, dtype=torch.float64)
    kernels = []
    for s in sigmas:
        g = torch.exp(-(grid**2) / (2 * s * s))
        k2 = torch.outer(g, g)
        kernels.append(k2 / k2.sum())
    return torch.stack(kernels).to(torch.float32)


def shifted_gaussian(sigmas: tuple[float, ...], offset: tuple[float, float], radius: int | None = None) -> torch.Tensor:
    """Gaussian kernels centred ``offset = (fy, fx)`` pan pixels past their central tap (each in
    [0, 1): the fractional part of a grid's phase, :meth:`tiling.grid.Grid.split`), each
    normalised to sum 1: ``(C, 2·radius + 1, 2·radius + 1)`` float32. Correlating an image with it
    gives the blurred image ``offset`` pixels further along each axis. ``radius`` defaults to
    :func:`kernel_radius` of the largest σ, one more with a shift. ``offset (0, 0)``:
    :func:`gaussian_kernel`."""
    if any(s <= 0 for s in sigmas):
        raise PansharpError(f"MTF sigma must be positive, got {sigmas}")
    if not any(offset) and radius is None:
        return gaussian_kernel(tuple(sigmas))
    radius = kernel_radius(max(sigmas)) + (1 if any(offset) else 0) if radius is None else radius
    import torch

    d = torch.arange(-radius, radius + 1, dtype=torch.float64)
    out = []
    for s in sigmas:
        gy = torch.exp(-((d - offset[0]) ** 2) / (2 * s * s))
        gx = torch.exp(-((d - offset[1]) ** 2) / (2 * s * s))
        out.append(torch.outer(gy / gy.sum(), gx / gx.sum()))
    return torch.stack(out).to(torch.float32)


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
    # pan_gain, the one meaning it has everywhere: the Nyquist gain, at the MS's Nyquist frequency
    # 1/(2r) cycles per pan pixel, of the Gaussian that takes the pan to the MS scale (the pan's
    # A_SR for D_s, the SRF regression and the band checks): a preset's value (physics.sensors), or
    # an estimate's, which degrades the pan like the MS (mtf_estimate: the same gain as the MS's)
    pan_gain: float | None = None
    origin: str | None = None  # where the kernels come from ("estimated from the pair ...", "recognised ...")
    # the MS sensor's own Nyquist gain when the kernels are not it (an estimate's: the relative blur
    # between the MS and the pan), what --sharpness nominal takes a product to (physics/sharpness.py)
    nominal_gain: float | None = None

    def __post_init__(self) -> None:
        if self.nominal_gain is not None and not 0 < self.nominal_gain < 1:
            raise PansharpError(f"nominal MTF gain {self.nominal_gain}: must be in (0, 1)")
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

    def widest_ms_sigma(self) -> float:
        """The largest MS σ these settings give any band count (a preset's widest band; HR
        pixels): what a window's halo must hold before the band count is known."""
        if self.gains is not None:
            return max(sigma_from_gain(g, self.ratio) for g in self.gains)
        if self.sensor is not None:
            return max(sigma_from_gain(g, self.ratio) for gains in SENSORS[self.sensor].ms_gains.values() for g in gains)
        return float(self.sigma if self.sigma is not None else self.ratio)

    def pan_sigma(self) -> float:
        """Gaussian std of the pan MTF (used to degrade the pan for ``D_s``), HR pixels."""
        if self.gains is not None:
            return sigma_from_gain(self.pan_gain, self.ratio)
        if self.sensor is None:
            return float(self.sigma if self.sigma is not None else self.ratio)
        return sigma_from_gain(SENSORS[self.sensor].pan_gain, self.ratio)

    def ms_kernel(self, bands: int, grid=None) -> torch.Tensor:
        """``(C, k, k)`` MS kernels; on an LR ``grid`` (:class:`tiling.grid.Grid`) off the center
        phase, shifted by the phase's fraction (:func:`shifted_gaussian`; what a decimation at the
        grid's whole-pixel centres then samples, :func:`operators.a_sr_on`)."""
        return shifted_gaussian(self.ms_sigmas(bands), (0.0, 0.0) if grid is None else grid.split()[1])

    def pan_kernel(self, grid=None) -> torch.Tensor:
        """``(1, k, k)`` pan kernel, shifted on a ``grid`` as :meth:`ms_kernel`."""
        return shifted_gaussian((self.pan_sigma(),), (0.0, 0.0) if grid is None else grid.split()[1])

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
        """The MTF of a :class:`pairing.ScenePair`: its ratio and its selected bands (an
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
