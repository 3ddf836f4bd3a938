"""Sensor MTF presets, and which sensor a GeoTIFF says it comes from.

Presets are Nyquist gains of the MTF (``SPEC.md`` §1; the values of Vivone et al.'s toolbox):
one per MS band (by band count) and one for the pan. Every gain is read, as the toolboxes'
filters apply them (their ``MTF`` and ``MTF_PAN`` put the gain at ``fcut = 1/ratio`` of the pan's
band), **at the MS's Nyquist frequency**, ``1/(2r)`` cycles per pan pixel: ``pan_gain`` is the
gain there of the Gaussian that takes the pan to the MS scale (:attr:`kernels.MTF.pan_gain`).
Sensor sheets quote the pan's MTF at the pan's own Nyquist; the toolboxes use that number at the
MS's, and so does pansharp.
``generic`` is the toolboxes' fallback for an unknown sensor: 0.3 for every MS band, 0.15 for
the pan.

Recognition (:func:`recognise`) reads only metadata that names a platform, never pansharp's own
``PANSHARP_MTF`` record (a reduced-resolution tile records the blur it was degraded with, and
learning under that blur would be the inverse crime ``SPEC.md`` §1 warns of):

* the ``IMAGERY`` domain, which GDAL fills from a delivery's side-car files (Maxar/DigitalGlobe
  ``.IMD``/``.XML``, Airbus DIMAP, GeoEye, Landsat ``MTL``): ``SATELLITEID``;
* the default domain: ``SATELLITEID``, ``SATELLITE``, ``SPACECRAFT_ID``, ``PLATFORM``,
  ``MISSION``, ``SENSOR``;
* the ``IMD`` domain (a Maxar ``.IMD`` read by GDAL): ``IMAGE_1.SATID``.

Values are matched after upper-casing and removing every character but letters and digits
(``WV02``, ``WorldView-2`` and ``WORLDVIEW_2`` are one name).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class SensorPreset:
    """Nyquist MTF gains of a sensor: per MS band (by band count) and for the pan;
    ``any_bands`` is one gain for every band of any count (the generic preset)."""

    ms_gains: dict[int, tuple[float, ...]]
    pan_gain: float
    bands: dict[int, tuple[str, ...]]
    any_bands: float | None = None

    def gains_for(self, bands: int) -> tuple[float, ...] | None:
        """The MS gains of a ``bands``-band product, or None when the preset has none."""
        if bands in self.ms_gains:
            return tuple(self.ms_gains[bands])
        return (self.any_bands,) * bands if self.any_bands is not None else None


# Band order of the 4-band products is blue, green, red, NIR; of 8-band WorldView the sensor's
# own (coastal, blue, green, yellow, red, red edge, NIR1, NIR2). A 4-band WorldView product is
# bands blue, green, red, NIR1 of the 8.
_BGRN = ("blue", "green", "red", "nir")
_WV8 = ("coastal", "blue", "green", "yellow", "red", "rededge", "nir1", "nir2")
GENERIC = "generic"
SENSORS: dict[str, SensorPreset] = {
    "QB": SensorPreset({4: (0.34, 0.32, 0.30, 0.22)}, 0.15, {4: _BGRN}),
    "IKONOS": SensorPreset({4: (0.26, 0.28, 0.29, 0.28)}, 0.17, {4: _BGRN}),
    "GE1": SensorPreset({4: (0.23, 0.23, 0.23, 0.23)}, 0.16, {4: _BGRN}),
    "WV2": SensorPreset({8: (0.35,) * 7 + (0.27,), 4: (0.35,) * 4}, 0.11, {8: _WV8, 4: _BGRN}),
    "WV3": SensorPreset(
        {8: (0.325, 0.355, 0.360, 0.350, 0.365, 0.360, 0.335, 0.315),
         4: (0.355, 0.360, 0.365, 0.335)},
        0.14, {8: _WV8, 4: _BGRN}),
    "Pleiades": SensorPreset({4: (0.3, 0.3, 0.3, 0.3)}, 0.15, {4: _BGRN}),
    GENERIC: SensorPreset({}, 0.15, {}, any_bands=0.3),
}

# Platform names (normalised: upper case, letters and digits only) → preset.
ALIASES: dict[str, str] = {
    **dict.fromkeys(("QB02", "QB2", "QB", "QUICKBIRD", "QUICKBIRD2"), "QB"),
    **dict.fromkeys(("IK01", "IK02", "IK2", "IKONOS", "IKONOS2"), "IKONOS"),
    **dict.fromkeys(("GE01", "GE1", "GEOEYE", "GEOEYE1"), "GE1"),
    **dict.fromkeys(("WV02", "WV2", "WORLDVIEW2"), "WV2"),
    **dict.fromkeys(("WV03", "WV3", "WORLDVIEW3"), "WV3"),
    **dict.fromkeys(("PHR1A", "PHR1B", "PHR", "PLEIADES", "PLEIADES1A", "PLEIADES1B"), "Pleiades"),
}
DEFAULT_TAGS = ("SATELLITEID", "SATELLITE", "SPACECRAFT_ID", "PLATFORM", "MISSION", "SENSOR")
TAGS_READ = ("IMAGERY:SATELLITEID", *DEFAULT_TAGS, "IMD:IMAGE_1.SATID")


@dataclass(frozen=True)
class Recognised:
    """A platform named in a file's metadata; ``sensor`` is its preset key, None when no preset
    exists for it (e.g. Landsat)."""

    sensor: str | None
    value: str
    tag: str
    path: Path

    def describe(self) -> str:
        return f"{self.tag}={self.value!r} in {self.path.name}"


def normalise(value: str) -> str:
    """``'WorldView-2'`` → ``'WORLDVIEW2'``."""
    return re.sub(r"[^A-Z0-9]", "", value.upper())


def recognise_tags(domains: dict[str, dict[str, str]], path: Path) -> Recognised | None:
    """The first platform named by the tags of :data:`TAGS_READ`, in that order.

    ``domains`` maps a metadata domain (``""`` the default, ``"IMAGERY"``, ``"IMD"``) to its
    tags as rasterio returns them (keys compared case-insensitively)."""
    for name in TAGS_READ:
        domain, _, tag = name.rpartition(":")
        tags = {k.upper(): v for k, v in domains.get(domain, {}).items()}
        value = tags.get(tag.upper())
        if value and value.strip():
            return Recognised(ALIASES.get(normalise(value)), value.strip(), name, path)
    return None


def recognise(*paths: Path) -> Recognised | None:
    """The platform the first of ``paths`` (MS, then pan) names in its metadata, or None."""
    from ..io.rasters import open_raster  # opened as every read opens them (no warning for a file without CRS)

    for path in paths:
        with open_raster(Path(path)) as ds:
            domains = {"": ds.tags(), "IMAGERY": ds.tags(ns="IMAGERY"), "IMD": ds.tags(ns="IMD")}
        found = recognise_tags(domains, Path(path))
        if found is not None:
            return found
    return None
