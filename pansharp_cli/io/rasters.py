"""GeoTIFF reading and writing with the georeferencing kept, and MS/pan pairing.

Conventions:

* **Radiometry.** Files are mapped to float [0, 1] by dividing by a scale: ``--scale`` if given,
  else a ``PANSHARP_SCALE`` tag (our own outputs), else ``NBITS`` metadata (``2^n − 1``), else
  uint8 → 255, else from the values: a float file whose values lie in [0, 1] is taken as is;
  DN (any other integers, and floats holding values above 1) are read at the smallest
  ``2^n − 1`` (``n ≥ 11``) that holds the largest valid value: 2047 for 11-bit sensors, 4095
  for 12-bit ones (SPOT-6/7, Pléiades), 65535 for 16-bit Landsat DN. An MS/pan pair of DN
  without metadata shares one scale, decided on the largest value of both, whatever their
  dtypes (a float32 MS holding DN beside a uint16 pan); a pair of DN beside [0, 1] floats is
  refused. Outputs are written back in the MS dtype and scale (its units), clipped to
  [0, 1]·scale.
* **Grids.** The LR-MS grid is derived from the pan grid: LR pixel ``i`` is centred on pan
  pixel ``r·i`` (the decimation convention of :mod:`physics.operators`), so its geotransform is
  ``pan.transform · translate(−(r−1)/2) · scale(r)``. An MS on exactly that grid (or an integer
  LR-pixel offset from it) is read directly; any other MS is resampled onto it by its
  geotransform (GDAL cubic), provided the CRS is the same and the inferred ratio is within
  :data:`RATIO_TOLERANCE` of an integer.
* **Validity.** A pixel is invalid where any band equals the file's nodata, is NaN, or lies
  outside the MS coverage after alignment.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from rasterio.enums import Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioError, RasterioIOError
from rasterio.transform import Affine
from rasterio.vrt import WarpedVRT
from rasterio.windows import Window

from ..errors import PansharpError, UsageError
from .fsutil import atomic_file

RATIO_TOLERANCE = 0.02  # relative deviation of the inferred ratio from an integer
ALIGN_TOLERANCE = 1e-3  # in MS pixels, for "already on the LR grid"
DEFAULT_CREATION_OPTIONS = {"TILED": "YES", "BLOCKXSIZE": "256", "BLOCKYSIZE": "256",
                            "COMPRESS": "DEFLATE", "BIGTIFF": "IF_SAFER"}
TAG_PREFIX = "PANSHARP_"
GDAL_CACHE_MB = 128  # GDAL's block cache while fusing (its default, 5 % of RAM, grows with the scene)


def bounded_gdal_cache() -> rasterio.Env:
    """A rasterio environment whose GDAL block cache is at most ``GDAL_CACHE_MB`` megabytes.

    GDAL keeps read and written blocks in a cache of 5 % of the machine's memory by default, so
    a scene's memory would grow with its size up to that limit. A ``GDAL_CACHEMAX`` set by the
    user in the environment is respected.
    """
    return rasterio.Env() if "GDAL_CACHEMAX" in os.environ else rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB)


def open_raster(path: Path | str) -> rasterio.io.DatasetReader:
    """Open a raster for reading, turning every failure into a one-line :class:`PansharpError`."""
    path = Path(path)
    if not path.exists():
        raise PansharpError(f"{path}: no such file")
    if path.is_dir():
        raise PansharpError(f"{path}: is a folder, expected a raster file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            return rasterio.open(path)
    except RasterioIOError as e:
        raise PansharpError(f"{path}: not a readable raster ({_first_line(e)})") from None


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def read_window(ds, window: Window | None = None, path: Path | None = None,
                indexes: list[int] | None = None) -> np.ndarray:
    """``ds.read(indexes, window=...)`` with read failures (truncated files...) as :class:`PansharpError`."""
    try:
        return ds.read(indexes, window=window)
    except (RasterioError, RasterioIOError) as e:
        raise PansharpError(f"{path or ds.name}: read failed ({_first_line(e)})") from None


def is_georeferenced(ds) -> bool:
    """True when the dataset has a CRS or a non-identity geotransform."""
    return ds.crs is not None or ds.transform != Affine.identity()


# ---------------------------------------------------------------- radiometry


@dataclass(frozen=True)
class Radiometry:
    """How a file's values map to [0, 1]: ``value / scale``. ``rule`` says why."""

    scale: float
    dtype: str
    nodata: float | None
    rule: str

    def to_unit(self, a: np.ndarray) -> np.ndarray:
        return a.astype(np.float32) / np.float32(self.scale)

    def to_dn(self, x: np.ndarray, dtype: str | None = None) -> np.ndarray:
        """[0, 1] float → file values in ``dtype`` (default this file's), clipped and rounded."""
        dtype = dtype or self.dtype
        v = np.clip(np.nan_to_num(x, nan=0.0), 0.0, 1.0) * self.scale
        if np.issubdtype(np.dtype(dtype), np.integer):
            info = np.iinfo(dtype)
            return np.clip(np.rint(v), info.min, info.max).astype(dtype)
        return v.astype(dtype)


def _nbits(ds) -> int | None:
    for tags in (ds.tags(1, ns="IMAGE_STRUCTURE"), ds.tags(ns="IMAGE_STRUCTURE")):
        if "NBITS" in tags:
            return int(tags["NBITS"])
    return None


def scan_max(ds, path: Path | None = None) -> float:
    """Largest valid value in the file (nodata and NaN excluded), read block by block."""
    best = -math.inf
    for _, win in ds.block_windows(1):
        a = read_window(ds, win, path).astype(np.float64)
        if ds.nodata is not None:
            a = a[a != ds.nodata]
        a = a[np.isfinite(a)]
        if a.size:
            best = max(best, float(a.max()))
    return best


DN_MIN_BITS = 11  # DN scales start at 11 bits (2047), the shallowest of the sensors served


def dn_scale(max_value: float) -> tuple[float, int]:
    """The smallest ``2^n − 1`` holding ``max_value``, with ``n ≥ DN_MIN_BITS``: ``(scale, n)``."""
    n = max(DN_MIN_BITS, math.ceil(math.log2(max(max_value, 1.0) + 1)))
    return float(2**n - 1), n


def _explicit(ds, path: Path) -> Radiometry | None:
    """The scale a file states (our tag, NBITS) or its type fixes (uint8); None when it must be
    inferred from the values."""
    dtype = ds.dtypes[0]
    tag = ds.tags().get(TAG_PREFIX + "SCALE")
    if tag is not None:
        return Radiometry(float(tag), dtype, ds.nodata, f"{TAG_PREFIX}SCALE tag = {tag}")
    kind = np.dtype(dtype)
    if not (np.issubdtype(kind, np.integer) or np.issubdtype(kind, np.floating)):
        raise PansharpError(f"{path}: unsupported data type {dtype}")
    nb = _nbits(ds)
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


def _rule_for(ds, path: Path, max_value: float | None) -> Radiometry:
    return _explicit(ds, path) or _by_value(ds, scan_max(ds, path) if max_value is None else max_value)


def radiometry(ds, path: Path, scale: float | None = None) -> Radiometry:
    """Radiometry of one file (see the module docstring)."""
    if scale is not None:
        if not (scale > 0 and math.isfinite(scale)):
            raise UsageError(f"--scale {scale:g}: must be a finite number above 0 (the value that maps to 1.0)")
        return Radiometry(float(scale), ds.dtypes[0], ds.nodata, f"--scale {scale:g}")
    return _rule_for(ds, path, None)


def pair_radiometry(ms, pan, ms_path: Path, pan_path: Path, scale: float | None) -> tuple[Radiometry, Radiometry]:
    """Radiometry of an MS/pan pair (see the module docstring): one shared scale for two files
    of DN (integers, or floats above 1) that state none; a pair of DN and [0, 1] values is
    refused, since no single scale reads both."""
    if scale is not None:
        return radiometry(ms, ms_path, scale), radiometry(pan, pan_path, scale)
    ex_ms, ex_pan = _explicit(ms, ms_path), _explicit(pan, pan_path)
    if ex_ms and ex_pan:
        return ex_ms, ex_pan
    mx_ms = None if ex_ms else scan_max(ms, ms_path)
    mx_pan = None if ex_pan else scan_max(pan, pan_path)
    if ex_ms or ex_pan:
        return ex_ms or _by_value(ms, mx_ms), ex_pan or _by_value(pan, mx_pan)
    unit_ms, unit_pan = _is_unit(ms, mx_ms), _is_unit(pan, mx_pan)
    if unit_ms and unit_pan:
        return _by_value(ms, mx_ms), _by_value(pan, mx_pan)
    if unit_ms != unit_pan:
        unit, dn, dn_max = (ms_path, pan_path, mx_pan) if unit_ms else (pan_path, ms_path, mx_ms)
        raise UsageError(f"{ms_path} vs {pan_path}: {unit} holds floats in [0, 1] but {dn} holds values up to "
                         f"{dn_max:g}; no one scale reads both (convert one file to the other's units; "
                         "--scale sets a single scale for both)")
    mx = max(mx_ms, mx_pan)
    return _by_value(ms, mx, shared=True), _by_value(pan, mx, shared=True)


# ---------------------------------------------------------------- pairing


@dataclass
class ScenePair:
    """An MS/pan pair checked and aligned onto the LR grid derived from the pan grid."""

    ms_path: Path
    pan_path: Path
    ratio: int
    pan_shape: tuple[int, int]
    lr_shape: tuple[int, int]
    bands: int
    crs: object
    pan_transform: Affine | None
    lr_transform: Affine | None
    georeferenced: bool
    ms_offset: tuple[int, int] | None  # (row, col) of the LR grid in the MS file; None: warp
    ms_radiometry: Radiometry
    pan_radiometry: Radiometry
    descriptions: tuple[str | None, ...]
    notes: list[str] = field(default_factory=list)
    ms_bands: tuple[int, ...] | None = None  # 1-based MS bands used; None: all
    source_bands: int | None = None  # band count of the MS file
    ms_block: int = 1  # > 1: the MS is read in blocks of ms_block² pixels (--ms-block)

    def describe(self) -> dict:
        """Plain-JSON summary for metadata and manifests."""
        return {"ms": str(self.ms_path), "pan": str(self.pan_path), "ratio": self.ratio,
                "pan_shape": list(self.pan_shape), "lr_shape": list(self.lr_shape),
                "bands": self.bands, "georeferenced": self.georeferenced,
                "crs": self.crs.to_string() if self.crs else None,
                "ms_bands": list(self.ms_bands) if self.ms_bands else None,
                "ms_resampled": self.ms_offset is None, "ms_block": self.ms_block,
                "ms_scale": self.ms_radiometry.scale, "pan_scale": self.pan_radiometry.scale,
                "notes": list(self.notes)}


def block_vrt(path: Path, block: int) -> str:
    """A GDAL VRT (XML text, which GDAL opens as a dataset) of ``path`` with every ``block`` ×
    ``block`` group of pixels averaged into one: the true grid of an MS that its provider
    nearest-upsampled (``--ms-block``). The geotransform is scaled accordingly; a partial last
    row or column of blocks is dropped."""
    from xml.sax.saxutils import escape as xml_escape

    with open_raster(path) as ds:
        w, h = ds.width // block, ds.height // block
        if w < 1 or h < 1:
            raise PansharpError(f"{path}: {ds.height}x{ds.width} pixels hold no {block}x{block} block (--ms-block)")
        t = ds.transform @ Affine.scale(block)
        types = {"uint8": "Byte", "uint16": "UInt16", "int16": "Int16", "uint32": "UInt32", "int32": "Int32",
                 "float32": "Float32", "float64": "Float64"}
        src = xml_escape(str(Path(path).resolve()))
        crs = f"<SRS>{xml_escape(ds.crs.to_wkt())}</SRS>" if ds.crs else ""
        bands = []
        for i in range(1, ds.count + 1):
            nd = f"<NoDataValue>{ds.nodata!r}</NoDataValue>" if ds.nodata is not None else ""
            desc = f' description="{xml_escape(ds.descriptions[i - 1])}"' if ds.descriptions[i - 1] else ""
            bands.append(f'<VRTRasterBand dataType="{types[ds.dtypes[i - 1]]}" band="{i}"{desc}>{nd}'
                         f'<ComplexSource resampling="average"><SourceFilename relativeToVRT="0">{src}</SourceFilename>'
                         f'<SourceBand>{i}</SourceBand><SrcRect xOff="0" yOff="0" xSize="{w * block}" ySize="{h * block}"/>'
                         f'<DstRect xOff="0" yOff="0" xSize="{w}" ySize="{h}"/>{nd and f"<NODATA>{ds.nodata!r}</NODATA>"}'
                         '</ComplexSource></VRTRasterBand>')
        gt = ", ".join(repr(v) for v in t.to_gdal())
        return (f'<VRTDataset rasterXSize="{w}" rasterYSize="{h}">{crs}<GeoTransform>{gt}</GeoTransform>'
                + "".join(bands) + "</VRTDataset>")


def open_ms(pair_or_path, block: int = 1):
    """Open an MS as the pair reads it: the file, or its :func:`block_vrt` when ``block`` > 1."""
    path = getattr(pair_or_path, "ms_path", pair_or_path)
    block = getattr(pair_or_path, "ms_block", block)
    if block == 1:
        return open_raster(path)
    try:
        return rasterio.open(block_vrt(path, block))
    except RasterioIOError as e:
        raise PansharpError(f"{path}: cannot read it in {block}x{block} blocks ({_first_line(e)})") from None


def detect_block(ds, path: Path) -> int | None:
    """The ``k`` (2 to 4) when an MS looks nearest-upsampled by its provider: in a central
    window, every ``k`` × ``k`` block holds one value and the image is not flat; else None."""
    h, w = min(ds.height, 96), min(ds.width, 96)
    if h < 8 or w < 8:
        return None
    win = Window((ds.width - w) // 2, (ds.height - h) // 2, w, h)
    a = read_window(ds, win, path, [1]).astype(np.float64)[0]
    if np.ptp(a) == 0:
        return None
    for k in (4, 3, 2):
        for dy in range(k):  # the window may start mid-block: try every phase
            for dx in range(k):
                c = a[dy:, dx:]
                hh, ww = (c.shape[0] // k) * k, (c.shape[1] // k) * k
                if hh < 2 * k or ww < 2 * k:
                    continue
                b = c[:hh, :ww].reshape(hh // k, k, ww // k, k)
                if np.all(b == b[:, :1, :, :1]):
                    return k
    return None


def lr_grid_transform(pan_transform: Affine, ratio: int) -> Affine:
    """Geotransform of the LR grid whose pixel ``i`` is centred on pan pixel ``r·i``."""
    return pan_transform @ Affine.translation(-(ratio - 1) / 2, -(ratio - 1) / 2) @ Affine.scale(ratio)


def _check_axis_aligned(t: Affine, path: Path) -> None:
    if abs(t.b) > 1e-12 or abs(t.d) > 1e-12:
        raise PansharpError(f"{path}: rotated or sheared geotransforms are not supported")


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Length of the intersection of two intervals given in either order (≤ 0: disjoint)."""
    return min(max(a), max(b)) - max(min(a), min(b))


def _centre_coverage(lr_t: Affine, h: int, w: int, bounds) -> float:
    """Fraction of the LR grid's pixel centres that fall inside ``bounds``."""
    xs = lr_t.c + (np.arange(w) + 0.5) * lr_t.a
    ys = lr_t.f + (np.arange(h) + 0.5) * lr_t.e
    fx = np.mean((xs >= min(bounds.left, bounds.right)) & (xs <= max(bounds.left, bounds.right)))
    fy = np.mean((ys >= min(bounds.top, bounds.bottom)) & (ys <= max(bounds.top, bounds.bottom)))
    return float(fx * fy)


def pair_scene(ms_path: Path, pan_path: Path, ratio: int | None = None, scale: float | None = None,
               tolerance: float = RATIO_TOLERANCE, bidx: tuple[int, ...] | None = None,
               ms_block: int = 1) -> ScenePair:
    """Check an MS/pan pair and work out how the MS maps onto the LR grid.

    Refuses (one-line :class:`PansharpError` naming both files) a pan with more than one band,
    different CRSs, a ratio further than ``tolerance`` from an
    integer (or from ``ratio`` when given), grids that do not overlap, and a pair where only one
    file is georeferenced. ``bidx`` selects MS bands (1-based). ``ms_block`` > 1 declares an MS
    nearest-upsampled by its provider (blocks of ``ms_block``² equal pixels): it is read through
    :func:`block_vrt`, so its true ratio is found; an MS that looks so without the option gets
    a note.
    """
    ms_path, pan_path = Path(ms_path), Path(pan_path)
    both = f"{ms_path} vs {pan_path}"
    if ms_block < 1:
        raise UsageError(f"--ms-block {ms_block}: must be at least 1")
    open_raster(ms_path).close()  # a missing or unreadable file is named as such
    with open_ms(ms_path, ms_block) as ms, open_raster(pan_path) as pan:
        if pan.count != 1:
            raise PansharpError(f"{pan_path}: pan has {pan.count} bands, expected 1")
        if bidx is not None:
            bad = [b for b in bidx if not 1 <= b <= ms.count]
            if bad:
                raise PansharpError(f"{ms_path}: band {bad[0]} requested, the MS has bands 1..{ms.count}")
        n_bands = len(bidx) if bidx is not None else ms.count
        if n_bands < 1:
            raise PansharpError(f"{ms_path}: MS has no band")
        notes: list[str] = []
        geo_ms, geo_pan = is_georeferenced(ms), is_georeferenced(pan)
        H, W = pan.height, pan.width
        if geo_ms != geo_pan:
            which = ms_path if geo_ms else pan_path
            raise PansharpError(f"{both}: only {which.name} is georeferenced; cannot align the pair")
        if geo_ms:
            if ms.crs != pan.crs:
                raise PansharpError(f"{both}: CRS differ ({ms.crs} vs {pan.crs})")
            _check_axis_aligned(ms.transform, ms_path)
            _check_axis_aligned(pan.transform, pan_path)
            rx, ry = abs(ms.transform.a / pan.transform.a), abs(ms.transform.e / pan.transform.e)
        else:
            rx, ry = W / ms.width, H / ms.height
        r = ratio if ratio is not None else round((rx + ry) / 2)
        if r < 1 or abs(rx - r) / r > tolerance or abs(ry - r) / r > tolerance:
            raise PansharpError(
                f"{both}: resolution ratio {rx:.4f} x {ry:.4f} is not within {tolerance:.0%} of "
                f"{'the integer ' + str(r) if ratio is None else 'the requested ratio ' + str(r)}")
        h, w = math.ceil(H / r), math.ceil(W / r)
        offset: tuple[int, int] | None
        if geo_ms:
            lr_t = lr_grid_transform(pan.transform, r)
            ms_b, pan_b = ms.bounds, pan.bounds
            ix = _overlap((ms_b.left, ms_b.right), (pan_b.left, pan_b.right))
            iy = _overlap((ms_b.top, ms_b.bottom), (pan_b.top, pan_b.bottom))
            if ix <= 0 or iy <= 0:
                raise PansharpError(f"{both}: the extents do not overlap")
            cover = _centre_coverage(lr_t, h, w, ms_b)
            if cover < 0.999:
                notes.append(f"the MS covers {cover:.0%} of the LR grid over the pan; the rest is nodata")
            col, row = ~ms.transform @ (lr_t.c, lr_t.f)
            same_scale = (math.isclose(ms.transform.a, lr_t.a, rel_tol=1e-6)
                          and math.isclose(ms.transform.e, lr_t.e, rel_tol=1e-6))
            on_grid = (abs(col - round(col)) < ALIGN_TOLERANCE and abs(row - round(row)) < ALIGN_TOLERANCE)
            inside = (round(row) >= 0 and round(col) >= 0 and round(row) + h <= ms.height
                      and round(col) + w <= ms.width)
            offset = (round(row), round(col)) if same_scale and on_grid and inside else None
            if offset is None:
                notes.append("MS resampled onto the LR grid derived from the pan (GDAL cubic): "
                             f"ratio {rx:.4f} x {ry:.4f}, offset ({row:+.3f}, {col:+.3f}) MS pixels")
            crs, pan_t = pan.crs, pan.transform
        else:
            if (ms.height, ms.width) != (h, w):
                raise PansharpError(f"{both}: MS is {ms.height}x{ms.width}, expected {h}x{w} for a "
                                    f"{H}x{W} pan at ratio {r} (files without georeferencing must match exactly)")
            lr_t, offset, crs, pan_t = None, (0, 0), None, None
            notes.append("not georeferenced: assuming LR pixel i is centred on pan pixel ratio*i; "
                         "outputs are not georeferenced")
        if ms_block == 1 and (k := detect_block(ms, ms_path)):
            notes.append(f"the MS looks nearest-upsampled by its provider (blocks of {k}x{k} equal pixels); "
                         f"if so, its true ratio is {k} times {r}: declare it with --ms-block {k}")
        ms_rad, pan_rad = pair_radiometry(ms, pan, ms_path, pan_path, scale)
        inferred = "largest value" in ms_rad.rule
        if inferred and (ms_rad.scale != 2**DN_MIN_BITS - 1 or ms.dtypes[0] != pan.dtypes[0]
                         or np.issubdtype(np.dtype(ms.dtypes[0]), np.floating)):
            notes.append(f"MS ({ms.dtypes[0]}) and pan ({pan.dtypes[0]}) read as DN at one scale, {ms_rad.scale:g} "
                         f"({ms_rad.rule.split(': ', 1)[1]}); --scale chooses another")
        desc = tuple(ms.descriptions[b - 1] for b in bidx) if bidx else tuple(ms.descriptions)
        return ScenePair(ms_path, pan_path, r, (H, W), (h, w), n_bands, crs, pan_t, lr_t, geo_ms,
                         offset, ms_rad, pan_rad, desc, notes, tuple(bidx) if bidx else None, ms.count, ms_block)


class SceneReader:
    """Windowed reads of an aligned pair, in [0, 1] units, with validity masks.

    Use as a context manager. ``read_pan(win)`` takes a pan-grid window, ``read_ms(win)`` an
    LR-grid window; both return ``(array (bands, h, w) float32, valid (h, w) bool)``.
    """

    def __init__(self, pair: ScenePair):
        self.pair = pair
        self._pan = open_raster(pair.pan_path)
        self._ms = open_ms(pair)
        self._vrt = None
        if pair.ms_offset is None:
            h, w = pair.lr_shape
            self._vrt = WarpedVRT(self._ms, crs=pair.crs, transform=pair.lr_transform, width=w, height=h,
                                  resampling=Resampling.cubic, dtype="float32",
                                  src_nodata=self._ms.nodata, nodata=np.nan)

    def __enter__(self) -> SceneReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for ds in (self._vrt, self._ms, self._pan):
            if ds is not None:
                ds.close()

    @staticmethod
    def _valid(a: np.ndarray, nodata: float | None) -> np.ndarray:
        bad = (~np.isfinite(a)).any(0) if np.issubdtype(a.dtype, np.floating) else np.zeros(a.shape[1:], bool)
        if nodata is not None and not (isinstance(nodata, float) and math.isnan(nodata)):
            bad |= (a == nodata).any(0)
        return ~bad

    def read_pan(self, win: Window) -> tuple[np.ndarray, np.ndarray]:
        a = read_window(self._pan, win, self.pair.pan_path)
        valid = self._valid(a, self._pan.nodata)
        return np.where(valid, self.pair.pan_radiometry.to_unit(a), 0).astype(np.float32), valid

    def read_ms(self, win: Window) -> tuple[np.ndarray, np.ndarray]:
        bands = list(self.pair.ms_bands) if self.pair.ms_bands else None
        if self._vrt is not None:
            a = read_window(self._vrt, win, self.pair.ms_path, bands)
            valid = self._valid(a, None)
        else:
            r0, c0 = self.pair.ms_offset
            a = read_window(self._ms, Window(win.col_off + c0, win.row_off + r0, win.width, win.height),
                            self.pair.ms_path, bands)
            valid = self._valid(a, self._ms.nodata)
        out = self.pair.ms_radiometry.to_unit(a)
        out[:, ~valid] = 0
        return out, valid


def check_ms_has_data(reader: SceneReader, pair: ScenePair) -> None:
    """Refuse an MS without a single valid pixel over the pan extent (reads the LR grid only)."""
    h, w = pair.lr_shape
    for win in iter_blocks(h, w, 1024):
        if reader.read_ms(win)[1].any():
            return
    raise PansharpError(f"{pair.ms_path}: no valid pixel over the pan extent (all nodata, NaN or infinite)")


# ---------------------------------------------------------------- writing


def parse_creation_options(items: list[str] | None) -> dict[str, str]:
    """``["COMPRESS=ZSTD", ...]`` → ``{"COMPRESS": "ZSTD"}``; raises on a malformed item."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise PansharpError(f"creation option {item!r} is not NAME=VALUE")
        k, v = item.split("=", 1)
        out[k.strip().upper()] = v.strip()
    return out


def check_nodata(value: float, dtype: str, where: Path | str) -> None:
    """Refuse a ``--nodata`` value that an output of ``dtype`` cannot hold (:class:`UsageError`):
    integer dtypes take whole numbers within their range (no NaN); float dtypes take any value."""
    kind = np.dtype(dtype)
    if not np.issubdtype(kind, np.integer):
        return
    info = np.iinfo(kind)
    if not math.isfinite(value) or value != int(value) or not info.min <= value <= info.max:
        raise UsageError(f"--nodata {value:g}: the output of {where} is {dtype}, which holds whole numbers "
                         f"from {info.min} to {info.max} only")


class _GdalWarnings(logging.Handler):
    """Collects the warnings GDAL sends through rasterio's logger while a check runs."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def check_creation_options(options: dict[str, str], driver: str = "GTiff", dtype: str = "uint16") -> None:
    """Refuse creation options that GDAL's driver does not declare, or values it does not accept.

    Asks GDAL itself: a 16×16 dataset is created in memory (``/vsimem``) with the options and
    ``GDAL_VALIDATE_CREATION_OPTIONS=YES``, which checks them against the driver's
    ``DMD_CREATIONOPTIONLIST`` metadata; any warning it emits (``'NOPE' is an unexpected value
    for COMPRESS``, ``driver GTiff does not support creation option FOO``) or a refusal to
    create becomes a :class:`UsageError` naming the option. ``driver="COG"`` checks a copy.
    """
    if not options:
        return
    logger = logging.getLogger("rasterio._env")
    catcher = _GdalWarnings()
    base = {"driver": "GTiff", "width": 16, "height": 16, "count": 1, "dtype": dtype}
    src, dst = "/vsimem/pansharp-co-check.tif", "/vsimem/pansharp-co-check-cog.tif"
    level = logger.level
    logger.addHandler(catcher)
    logger.setLevel(logging.WARNING if level == logging.NOTSET or level > logging.WARNING else level)
    opts = ", ".join(f"{k}={v}" for k, v in options.items())
    try:
        with rasterio.Env(GDAL_VALIDATE_CREATION_OPTIONS="YES"), warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            if driver == "COG":
                with rasterio.open(src, "w", **base) as ds:
                    ds.write(np.zeros((1, 16, 16), dtype))
                rasterio.shutil.copy(src, dst, driver="COG", **options)
            else:
                with rasterio.open(src, "w", **(base | {"driver": driver}), **{k.lower(): v for k, v in options.items()}) as ds:
                    ds.write(np.zeros((1, 16, 16), dtype))
    except (RasterioError, RasterioIOError, ValueError, TypeError) as e:
        raise UsageError(f"--co {opts}: GDAL's {driver} driver refuses it ({_first_line(e)})") from None
    finally:
        logger.removeHandler(catcher)
        logger.setLevel(level)
        for path in (src, dst):
            with contextlib.suppress(Exception):
                rasterio.shutil.delete(path)
    relevant = [m for m in catcher.messages if "option" in m.lower() or "not recognised" in m or "not supported" in m]
    if relevant:
        why = re.sub(r"^CPLE_\w+ in ", "", relevant[0]).rstrip(".")
        raise UsageError(f"--co {opts}: GDAL's {driver} driver does not accept it ({why})")


def output_profile(width: int, height: int, count: int, dtype: str, crs, transform: Affine | None,
                   nodata: float | None, creation_options: dict[str, str] | None = None) -> dict:
    """A fresh GTiff profile (no input block sizes carried over) plus defaults and ``--co``."""
    prof: dict = {"driver": "GTiff", "width": width, "height": height, "count": count, "dtype": dtype}
    if transform is not None:
        prof["transform"] = transform
    if crs is not None:
        prof["crs"] = crs
    if nodata is not None:
        prof["nodata"] = nodata
    co = dict(DEFAULT_CREATION_OPTIONS)
    co["PREDICTOR"] = "3" if np.issubdtype(np.dtype(dtype), np.floating) else "2"
    if max(width, height) < 256:
        co.pop("TILED"), co.pop("BLOCKXSIZE"), co.pop("BLOCKYSIZE")
    co.update(creation_options or {})
    prof.update({k.lower(): v for k, v in co.items()})
    return prof


class RasterWriter:
    """Write a GeoTIFF window by window into a temporary file; rename into place on success.

    ``with RasterWriter(path, profile, overwrite, tags, descriptions) as w: w.write(arr, window)``
    """

    def __init__(self, path: Path, profile: dict, overwrite: bool = False,
                 tags: dict[str, str] | None = None, descriptions: tuple[str | None, ...] | None = None):
        self.path, self.profile, self.overwrite = Path(path), profile, overwrite
        self.tags, self.descriptions = tags or {}, descriptions
        self._ctx = None
        self._ds = None

    def __enter__(self) -> RasterWriter:
        self._ctx = atomic_file(self.path, self.overwrite)
        tmp = self._ctx.__enter__()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NotGeoreferencedWarning)
                self._ds = rasterio.open(tmp, "w", **self.profile)
        except (RasterioError, RasterioIOError) as e:
            self._ctx.__exit__(type(e), e, None)
            raise PansharpError(f"{self.path}: cannot create ({_first_line(e)})") from None
        if self.tags:
            self._ds.update_tags(**{k: str(v) for k, v in self.tags.items()})
        for i, d in enumerate(self.descriptions or (), start=1):
            if d:
                self._ds.set_band_description(i, d)
        return self

    def write(self, arr: np.ndarray, window: Window | None = None) -> None:
        """Write ``(bands, h, w)`` values already in the output dtype."""
        self._ds.write(arr, window=window)

    def __exit__(self, et, ev, tb) -> bool:
        failure = ev
        try:
            self._ds.close()  # GDAL flushes its cached blocks here: a full disk may show only now
        except BaseException as e:
            failure = failure or e
        if failure is None:
            self._ctx.__exit__(None, None, None)
            return False
        # removes the temporary (and turns an I/O error into one line naming the output)
        self._ctx.__exit__(type(failure), failure, failure.__traceback__)
        if failure is not ev:
            raise failure
        return False


def write_array(path: Path, arr: np.ndarray, crs, transform: Affine | None, overwrite: bool = False,
                nodata: float | None = None, tags: dict | None = None,
                descriptions: tuple | None = None, creation_options: dict | None = None) -> None:
    """Write a whole ``(bands, h, w)`` array as a GeoTIFF, atomically."""
    prof = output_profile(arr.shape[2], arr.shape[1], arr.shape[0], arr.dtype.name, crs, transform,
                          nodata, creation_options)
    with RasterWriter(path, prof, overwrite, tags, descriptions) as w:
        w.write(arr)


def iter_blocks(height: int, width: int, size: int) -> Iterator[Window]:
    """Row-major windows of at most ``size``×``size`` covering a raster."""
    for r in range(0, height, size):
        for c in range(0, width, size):
            yield Window(c, r, min(size, width - c), min(size, height - r))


def scene_level(pair: ScenePair) -> float:
    """Mean of the valid pan pixels of a scene, in [0, 1] units, streamed block by block."""
    total, count = 0.0, 0
    H, W = pair.pan_shape
    with SceneReader(pair) as reader:
        for win in iter_blocks(H, W, 1024):
            pan, valid = reader.read_pan(win)
            total += float(pan[0][valid].astype("float64").sum())
            count += int(valid.sum())
    if count == 0 or total <= 0:
        raise PansharpError(f"{pair.pan_path}: no valid positive pan pixel to set the radiometric level")
    return total / count
