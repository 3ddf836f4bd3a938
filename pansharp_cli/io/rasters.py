"""Opening and reading GeoTIFFs with their georeferencing, and the radiometry rules that map
them to [0, 1] (MS/pan pairing: :mod:`io.pairing`; writing: :mod:`io.writing`).

Conventions:

* **Radiometry.** Files are mapped to float [0, 1] by dividing by a scale: ``--scale`` if given
  (a float32 number mapping the largest valid value into [1e-4, 1e4]), else a ``PANSHARP_SCALE``
  tag (our own outputs), else ``NBITS`` metadata (``2^n − 1``; either domain, integers only), else
  uint8 → 255, else from the values: a float file whose values lie in [0, 1] is taken as is;
  DN (any other integers, and floats holding values above 1) are read at the smallest
  ``2^n − 1`` (``n ≥ 11``) that holds the largest valid value: 2047 for 11-bit sensors, 4095
  for 12-bit ones (SPOT-6/7, Pléiades), 65535 for 16-bit Landsat DN. An MS/pan pair of DN
  without metadata shares one scale, decided on the largest value of both, whatever their
  dtypes (a float32 MS holding DN beside a uint16 pan); a pair of DN beside [0, 1] floats is
  refused. Outputs are written back in the MS dtype and scale (its units), clipped to
  [0, 1]·scale. Values below 0 read as 0; their share is kept (a note), and a file mostly
  below 0 is refused (:data:`MOSTLY_NEGATIVE`). Complex rasters are refused.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from rasterio.errors import NotGeoreferencedWarning, RasterioError, RasterioIOError
from rasterio.transform import Affine
from rasterio.windows import Window

from ..errors import PansharpError, UsageError, first_line


TAG_PREFIX = "PANSHARP_"
GDAL_CACHE_MB = 128  # GDAL's block cache while fusing (its default, 5 % of RAM, grows with the scene)
READ_CACHE_MB = 256  # at most, a scene reader's own cache of decoded blocks (io/blockcache.py), pan and MS


def bounded_gdal_cache() -> rasterio.Env:
    """A rasterio environment whose GDAL block cache is at most ``GDAL_CACHE_MB`` megabytes.

    GDAL keeps read and written blocks in a cache of 5 % of the machine's memory by default, so
    a scene's memory would grow with its size up to that limit. A ``GDAL_CACHEMAX`` set by the
    user in the environment is respected.
    """
    return rasterio.Env() if "GDAL_CACHEMAX" in os.environ else rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB)


def open_raster(path: Path | str) -> rasterio.io.DatasetReader:
    """Open a raster for reading, turning every failure into a one-line :class:`PansharpError`."""
    from .remote import is_remote, open_remote

    path = Path(path)
    if is_remote(path):  # GDAL's virtual file systems: only GDAL can tell whether it is there
        return open_remote(path)
    if not path.exists():
        raise PansharpError(f"{path}: no such file")
    if path.is_dir():
        raise PansharpError(f"{path}: is a folder, expected a raster file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            return rasterio.open(path)
    except RasterioIOError as e:
        raise PansharpError(f"{path}: not a readable raster ({first_line(e)})") from None


def read_window(ds, window: Window | None = None, path: Path | None = None,
                indexes: list[int] | None = None) -> np.ndarray:
    """``ds.read(indexes, window=...)`` with read failures (truncated files...) as :class:`PansharpError`."""
    try:
        return ds.read(indexes, window=window)
    except (RasterioError, RasterioIOError) as e:
        raise PansharpError(f"{path or ds.name}: read failed ({first_line(e)})") from None


def is_georeferenced(ds) -> bool:
    """True when the dataset has a CRS or a non-identity geotransform."""
    return ds.crs is not None or ds.transform != Affine.identity()


# ---------------------------------------------------------------- radiometry


@dataclass(frozen=True)
class Radiometry:
    """How a file's values map to [0, 1]: ``value / scale``. ``rule`` says why; ``negative``
    is the share of its valid values below 0 (read as 0), ``lowest`` the least of them."""

    scale: float
    dtype: str
    nodata: float | None
    rule: str
    negative: float = 0.0
    lowest: float | None = None

    def to_unit(self, a: np.ndarray) -> np.ndarray:
        """File values → float32 ``value / scale`` (a new array)."""
        out = a.astype(np.float32)  # always a copy, so dividing in place leaves ``a`` alone
        out /= np.float32(self.scale)
        return out

    def to_dn(self, x: np.ndarray, dtype: str | None = None) -> np.ndarray:
        """[0, 1] float → file values in ``dtype`` (default this file's), clipped and rounded
        (NaN → 0; ``x`` is left as it was)."""
        dtype = dtype or self.dtype
        v = np.fmax(x, x.dtype.type(0))  # a copy (every step after it in place); NaN → 0, as fmax drops a NaN
        np.fmin(v, v.dtype.type(1), out=v)
        scale = v.dtype.type(self.scale)
        v *= scale
        if np.issubdtype(np.dtype(dtype), np.integer):
            info = np.iinfo(dtype)
            np.rint(v, out=v)
            if np.rint(scale) > info.max:  # values lie in [0, scale]: clipped only when the type cannot hold it
                np.clip(v, info.min, info.max, out=v)
        return v.astype(dtype)


def check_dtype(ds, path: Path) -> None:
    """Refuse a raster whose values are neither integers nor real floats (complex, ...)."""
    kind = np.dtype(ds.dtypes[0])
    if not (np.issubdtype(kind, np.integer) or np.issubdtype(kind, np.floating)):
        raise PansharpError(f"{path}: unsupported data type {ds.dtypes[0]} (integers or real floats only)")


def _nbits(ds, path: Path | None = None) -> int | None:
    """The bit depth a file states: ``NBITS`` of band 1 or of the dataset, in GDAL's
    IMAGE_STRUCTURE domain (where GDAL writes it) or in the default one (where converters put
    it). Not for float files, where NBITS is a storage precision (16: half floats), not a range."""
    kind = np.dtype(ds.dtypes[0])
    if not np.issubdtype(kind, np.integer):
        return None
    for tags in (ds.tags(1, ns="IMAGE_STRUCTURE"), ds.tags(ns="IMAGE_STRUCTURE"), ds.tags(1), ds.tags()):
        if "NBITS" in tags:
            value = str(tags["NBITS"]).strip()
            bits = kind.itemsize * 8 - (1 if np.issubdtype(kind, np.signedinteger) else 0)
            if not value.isdigit() or not 1 <= int(value) <= bits:
                raise PansharpError(f"{path or ds.name}: NBITS={value!r} is not a bit depth its {ds.dtypes[0]} "
                                    f"values can have (1 to {bits}); --scale sets the value that maps to 1.0")
            return int(value)
    return None


@dataclass(frozen=True)
class ValueStats:
    """Valid values of a file (nodata, NaN and infinities excluded): the largest, the least,
    how many, and how many are below 0."""

    largest: float
    least: float
    count: int
    negative: int


def scan_stats(ds, path: Path | None = None) -> ValueStats:
    """:class:`ValueStats` of the file, read block by block."""
    best, least, count, negative = -math.inf, math.inf, 0, 0
    for _, win in ds.block_windows(1):
        a = read_window(ds, win, path).astype(np.float64)
        if ds.nodata is not None:
            a = a[a != ds.nodata]
        a = a[np.isfinite(a)]
        if a.size:
            best, least = max(best, float(a.max())), min(least, float(a.min()))
            count += a.size
            negative += int((a < 0).sum())
    return ValueStats(best, least, count, negative)


def scan_max(ds, path: Path | None = None) -> float:
    """Largest valid value in the file (nodata and NaN excluded), read block by block."""
    return scan_stats(ds, path).largest


def _signed(ds) -> bool:
    """Values below 0 are possible (signed integers, floats)."""
    return not np.issubdtype(np.dtype(ds.dtypes[0]), np.unsignedinteger)


DN_MIN_BITS = 11  # DN scales start at 11 bits (2047), the shallowest of the sensors served
MOSTLY_NEGATIVE = 0.5  # a file with more of its valid values below 0 is refused: value / scale cannot read it
SCALE_SPAN = 1e4  # --scale must map the largest value into [1/SCALE_SPAN, SCALE_SPAN]


def dn_scale(max_value: float) -> tuple[float, int]:
    """The smallest ``2^n − 1`` holding ``max_value``, with ``n ≥ DN_MIN_BITS``: ``(scale, n)``."""
    n = max(DN_MIN_BITS, math.ceil(math.log2(max(max_value, 1.0) + 1)))
    return float(2**n - 1), n


def _explicit(ds, path: Path) -> Radiometry | None:
    """The scale a file states (our tag, NBITS) or its type fixes (uint8); None when it must be
    inferred from the values."""
    check_dtype(ds, path)
    dtype = ds.dtypes[0]
    tag = ds.tags().get(TAG_PREFIX + "SCALE")
    if tag is not None:
        return Radiometry(float(tag), dtype, ds.nodata, f"{TAG_PREFIX}SCALE tag = {tag}")
    kind = np.dtype(dtype)
    nb = _nbits(ds, path)
    if nb is not None:
        return Radiometry(float(2**nb - 1), dtype, ds.nodata, f"NBITS={nb}")
    if kind == np.uint8:
        return Radiometry(255.0, dtype, ds.nodata, "uint8")
    return None


def _is_unit(ds, max_value: float) -> bool:
    """A float file whose values lie in [0, 1] (reflectance, or our own [0, 1] tiles)."""
    return np.issubdtype(np.dtype(ds.dtypes[0]), np.floating) and max_value <= 1.0


def _by_value(ds, max_value: float, shared: bool = False) -> Radiometry:
    dtype = ds.dtypes[0]
    if _is_unit(ds, max_value):
        return Radiometry(1.0, dtype, ds.nodata, "float in [0, 1]: taken as is")
    scale, n = dn_scale(max_value)
    whose = "the pair's" if shared else "the"
    return Radiometry(scale, dtype, ds.nodata,
                      f"{dtype} DN: the smallest 2^n-1 holding {whose} largest value {max_value:g} ({n}-bit)")


def _with_values(rad: Radiometry, stats: ValueStats | None, path: Path) -> Radiometry:
    """``rad`` with the share of negative values of ``stats``; refuses a file that is mostly
    below 0 (read as value / scale, all of that would be 0: an offset encoding, or a fill value
    that is not declared as nodata)."""
    if stats is None or not stats.negative:
        return rad
    share = stats.negative / stats.count
    if share > MOSTLY_NEGATIVE:
        raise PansharpError(f"{path}: {share:.0%} of its valid values are negative (down to {stats.least:g}, up to "
                            f"{stats.largest:g}); pansharp reads value / scale in [0, 1], so they would all be 0: "
                            "convert it to unsigned values first (gdal_translate -scale), or declare its fill value "
                            "as nodata (gdal_edit -a_nodata)")
    return replace(rad, negative=share, lowest=stats.least)


def _given_scale(ds, path: Path, scale: float, stats: ValueStats) -> Radiometry:
    """``--scale``: a number float32 holds, mapping the file's largest value near [0, 1]."""
    if not (scale > 0 and math.isfinite(scale)):
        raise UsageError(f"--scale {scale:g}: must be a finite number above 0 (the value that maps to 1.0)")
    tiny, huge = float(np.finfo(np.float32).tiny), float(np.finfo(np.float32).max)
    if not tiny <= scale <= huge:
        raise UsageError(f"--scale {scale:g}: outside what float32 holds ({tiny:.3g} to {huge:.3g}); it is the "
                         "value that maps to 1.0, near the data's largest value")
    if stats.count and stats.largest > 0 and not 1 / SCALE_SPAN <= stats.largest / scale <= SCALE_SPAN:
        raise UsageError(f"--scale {scale:g}: maps the largest value of {path} ({stats.largest:g}) to "
                         f"{stats.largest / scale:.3g}; the scale is the value that maps to 1.0, so it lies near "
                         f"the data's largest value (within a factor {SCALE_SPAN:g})")
    return Radiometry(float(scale), ds.dtypes[0], ds.nodata, f"--scale {scale:g}")


def radiometry(ds, path: Path, scale: float | None = None) -> Radiometry:
    """Radiometry of one file (see the module docstring)."""
    check_dtype(ds, path)
    if scale is not None:
        stats = scan_stats(ds, path)
        return _with_values(_given_scale(ds, path, scale, stats), stats, path)
    explicit = _explicit(ds, path)
    stats = scan_stats(ds, path) if explicit is None or _signed(ds) else None
    return _with_values(explicit or _by_value(ds, stats.largest), stats, path)


def pair_radiometry(ms, pan, ms_path: Path, pan_path: Path, scale: float | None) -> tuple[Radiometry, Radiometry]:
    """Radiometry of an MS/pan pair (see the module docstring): one shared scale for two files
    of DN (integers, or floats above 1) that state none; a pair of DN and [0, 1] values is
    refused, since no single scale reads both."""
    if scale is not None:
        return radiometry(ms, ms_path, scale), radiometry(pan, pan_path, scale)
    ex_ms, ex_pan = _explicit(ms, ms_path), _explicit(pan, pan_path)
    st_ms = scan_stats(ms, ms_path) if ex_ms is None or _signed(ms) else None
    st_pan = scan_stats(pan, pan_path) if ex_pan is None or _signed(pan) else None

    def done(r_ms: Radiometry, r_pan: Radiometry) -> tuple[Radiometry, Radiometry]:
        return _with_values(r_ms, st_ms, ms_path), _with_values(r_pan, st_pan, pan_path)

    if ex_ms and ex_pan:
        return done(ex_ms, ex_pan)
    mx_ms = None if ex_ms else st_ms.largest
    mx_pan = None if ex_pan else st_pan.largest
    if ex_ms or ex_pan:
        return done(ex_ms or _by_value(ms, mx_ms), ex_pan or _by_value(pan, mx_pan))
    unit_ms, unit_pan = _is_unit(ms, mx_ms), _is_unit(pan, mx_pan)
    if unit_ms and unit_pan:
        return done(_by_value(ms, mx_ms), _by_value(pan, mx_pan))
    if unit_ms != unit_pan:
        unit, dn, dn_max = (ms_path, pan_path, mx_pan) if unit_ms else (pan_path, ms_path, mx_ms)
        raise UsageError(f"{ms_path} vs {pan_path}: {unit} holds floats in [0, 1] but {dn} holds values up to "
                         f"{dn_max:g}; no one scale reads both (convert one file to the other's units; "
                         "--scale sets a single scale for both)")
    mx = max(mx_ms, mx_pan)
    return done(_by_value(ms, mx, shared=True), _by_value(pan, mx, shared=True))


# ---------------------------------------------------------------- pairing


