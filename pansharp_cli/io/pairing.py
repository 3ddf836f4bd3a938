"""MS/pan pairing: the LR grid a pan implies, aligning an MS onto it, and the windowed reader of
a pair (what every job reads a scene through).

Conventions:

* **Grids.** The LR grid is derived from the pan grid (:mod:`tiling.grid`): on its ``center``
  phase LR pixel ``i`` is centred on pan pixel ``r·i``, so its geotransform is
  ``pan.transform · translate(−(r−1)/2) · scale(r)``. An MS at the pan's scale covering that
  grid is read on **its own grid**, not resampled: an integer offset into the file, the fraction
  left as the grid's phase ``lr_phase`` (pan px; +1.5 for a corner-aligned delivery at ratio 4),
  which the physics takes (:meth:`ScenePair.grid`); so is a pair placed by its pixel grids
  (:func:`place_at`). Any other MS is resampled onto the center grid by its geotransform (GDAL
  cubic), if the CRS is the same and the ratio within :data:`RATIO_TOLERANCE` of an integer.
* **Validity.** A pixel is invalid where any band equals the file's nodata, is NaN, or lies
  outside the MS coverage after alignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.errors import RasterioIOError
from rasterio.transform import Affine
from rasterio.vrt import WarpedVRT
from rasterio.windows import Window

from .blockcache import BlockCache
from .rasters import (DN_MIN_BITS, READ_CACHE_MB, Radiometry, check_dtype, is_georeferenced, open_raster,
                      pair_radiometry, read_window)
from ..choices import ALIGN_MODES
from ..errors import PansharpError, UsageError, first_line
from ..tiling.grid import Grid
from ..tiling.windows import iter_blocks


RATIO_TOLERANCE = 0.02  # relative deviation of the inferred ratio from an integer
SCAN_ROWS = 1024 + 2 * 64  # a reader's default scan: windows of 1,024 pan rows and a 64-row halo
ALIGN_TOLERANCE = 1e-3  # in MS pixels, for "already on the LR grid"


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
    align: str = "geo"  # "pixels": aligned by the pixel grids alone, the MS's georeferencing ignored (--align)
    ms_phase: tuple[float, float] = (0.0, 0.0)  # pan pixels: where the MS file's pixel (0, 0) is centred (tiling.grid)
    ms_transform: Affine | None = None  # the MS's own grid on the pan's when it is read on it (lr_phase ≠ 0)
    ms_phase_known: bool = True  # False: placed by the pixel grids, the phase still to estimate (physics.registration)
    lr_phase: tuple[float, float] = (0.0, 0.0)  # pan pixels: the phase of the LR grid SceneReader reads the MS on

    def on_center_grid(self) -> ScenePair:
        """This pair with its MS read resampled onto the pan's center grid (GDAL cubic), for
        what takes the center grid alone (``prepare``'s full-resolution tiles)."""
        from dataclasses import replace

        return self if not any(self.lr_phase) else replace(self, ms_offset=None, lr_phase=(0.0, 0.0))

    @property
    def grid(self):
        """The LR grid the MS is read on (:class:`tiling.grid.Grid`): the MS file's own grid,
        ``lr_phase`` off the center grid, or the center grid when it is resampled onto it."""
        return Grid(self.ratio, self.lr_phase)

    def describe(self) -> dict:
        """Plain-JSON summary for metadata and manifests."""
        return {"ms": str(self.ms_path), "pan": str(self.pan_path), "ratio": self.ratio,
                "pan_shape": list(self.pan_shape), "lr_shape": list(self.lr_shape),
                "bands": self.bands, "georeferenced": self.georeferenced,
                "crs": self.crs.to_string() if self.crs else None,
                "ms_bands": list(self.ms_bands) if self.ms_bands else None,
                "ms_resampled": self.ms_offset is None, "ms_block": self.ms_block, "align": self.align,
                "ms_scale": self.ms_radiometry.scale, "pan_scale": self.pan_radiometry.scale,
                "ms_phase": list(self.ms_phase) if self.ms_phase_known else None, "notes": list(self.notes)}


VRT_TYPES = {"uint8": "Byte", "int8": "Int8", "uint16": "UInt16", "int16": "Int16", "uint32": "UInt32",
             "int32": "Int32", "uint64": "UInt64", "int64": "Int64", "float32": "Float32", "float64": "Float64"}


def block_vrt(path: Path, block: int) -> str:
    """A GDAL VRT (XML text, which GDAL opens as a dataset) of ``path`` with every ``block`` ×
    ``block`` group of pixels averaged into one: the true grid of an MS that its provider
    nearest-upsampled (``--ms-block``). The geotransform is scaled accordingly; a partial last
    row or column of blocks is dropped. Every band is declared grey (``block`` 1: the file as it
    is, its bands' colour roles dropped), so that GDAL takes none as an alpha mask."""
    from xml.sax.saxutils import escape as xml_escape

    from .remote import is_remote

    with open_raster(path) as ds:
        w, h = ds.width // block, ds.height // block
        if w < 1 or h < 1:
            raise PansharpError(f"{path}: {ds.height}x{ds.width} pixels hold no {block}x{block} block (--ms-block)")
        t = ds.transform @ Affine.scale(block)
        types = VRT_TYPES
        if ds.dtypes[0] not in types:
            raise PansharpError(f"{path}: unsupported data type {ds.dtypes[0]}")
        src = xml_escape(str(path) if is_remote(path) else str(Path(path).resolve()))
        crs = f"<SRS>{xml_escape(ds.crs.to_wkt())}</SRS>" if ds.crs else ""
        bands = []
        for i in range(1, ds.count + 1):
            nd = f"<NoDataValue>{ds.nodata!r}</NoDataValue>" if ds.nodata is not None else ""
            desc = f' description="{xml_escape(ds.descriptions[i - 1])}"' if ds.descriptions[i - 1] else ""
            bands.append(f'<VRTRasterBand dataType="{types[ds.dtypes[i - 1]]}" band="{i}"{desc}>{nd}'
                         '<ColorInterp>Gray</ColorInterp>'
                         f'<ComplexSource resampling="average"><SourceFilename relativeToVRT="0">{src}</SourceFilename>'
                         f'<SourceBand>{i}</SourceBand><SrcRect xOff="0" yOff="0" xSize="{w * block}" ySize="{h * block}"/>'
                         f'<DstRect xOff="0" yOff="0" xSize="{w}" ySize="{h}"/>{nd and f"<NODATA>{ds.nodata!r}</NODATA>"}'
                         '</ComplexSource></VRTRasterBand>')
        gt = ", ".join(repr(v) for v in t.to_gdal())
        return (f'<VRTDataset rasterXSize="{w}" rasterYSize="{h}">{crs}<GeoTransform>{gt}</GeoTransform>'
                + "".join(bands) + "</VRTDataset>")


def has_alpha(ds) -> bool:
    """Whether GDAL takes a band of ``ds`` as an alpha mask: the colour role it gives the 4th
    band of every 4-band Byte GeoTIFF it writes by default (PHOTOMETRIC=RGB, ExtraSamples), or
    of a 2-band grey one; in an MS delivery that band is NIR, not a mask."""
    from rasterio.enums import ColorInterp

    return ColorInterp.alpha in ds.colorinterp


def open_ms(pair_or_path, block: int = 1):
    """Open an MS as the pair reads it: the file, or its :func:`block_vrt` when ``block`` > 1
    or when a band is tagged alpha (:func:`has_alpha`: read as a band, never as a mask)."""
    path = getattr(pair_or_path, "ms_path", pair_or_path)
    block = getattr(pair_or_path, "ms_block", block)
    if block == 1:
        ds = open_raster(path)
        if not has_alpha(ds):
            return ds
        ds.close()
    try:
        return rasterio.open(block_vrt(path, block))
    except RasterioIOError as e:
        how = f"in {block}x{block} blocks" if block > 1 else "with its alpha band read as a band"
        raise PansharpError(f"{path}: cannot read it {how} ({first_line(e)})") from None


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


def _ratio_by_shape(pan: tuple[int, int], ms: tuple[int, int]) -> int | None:
    """The integer ratio ``r`` whose LR grid of a ``pan``-sized image is ``ms`` pixels: ``ceil(H / r)
    × ceil(W / r)`` (an image whose side is not a multiple of ``r`` keeps its partial last LR
    pixel); None when no ``r`` gives that shape. Several ``r`` may: the one nearest the mean
    size ratio is taken."""
    (H, W), (h, w) = pan, ms
    if min(h, w) < 1:
        return None
    fits = [r for r in range(1, max(H, W) + 1) if math.ceil(H / r) == h and math.ceil(W / r) == w]
    if not fits:
        return None
    mean = (H / h + W / w) / 2
    return min(fits, key=lambda r: abs(r - mean))


def lr_grid_transform(pan_transform: Affine, ratio: int) -> Affine:
    """Geotransform of the LR grid whose pixel ``i`` is centred on pan pixel ``r·i`` (the grid
    every job reads the MS on: :meth:`tiling.grid.Grid.lr_transform` at the ``center`` phase)."""
    return Grid(ratio).lr_transform(pan_transform)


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
               ms_block: int = 1, align: str = "geo", ms_phase: str = "auto") -> ScenePair:
    """Check an MS/pan pair and work out how the MS maps onto the LR grid.

    Refuses (one-line :class:`PansharpError` naming both files) a pan with more than one band,
    different CRSs, a ratio further than ``tolerance`` from an
    integer (or from ``ratio`` when given), grids that do not overlap, and a pair where only one
    file is georeferenced. ``bidx`` selects MS bands (1-based). ``ms_block`` > 1 declares an MS
    nearest-upsampled by its provider (blocks of ``ms_block``² equal pixels): it is read through
    :func:`block_vrt`, so its true ratio is found; an MS that looks so without the option gets
    a note. ``align="pixels"`` (``--align pixels``, GDAL's ``-spat_adjust none``) ignores the
    geotransforms: MS pixel i covers pan pixels r·i … r·i+r−1 (the ratio from the sizes or
    ``ratio``), the pan's georeferencing is kept when it has one, and a note says so.

    Where the MS grid sits on the pan (its phase, :mod:`tiling.grid`): georeferencing says it
    (the MS is resampled onto the ``center`` grid when it is not on it). Without georeferencing
    or with ``--align pixels`` the pixel grids alone say nothing about it: ``ms_phase`` (the
    ``--ms-phase`` text) names it (:func:`place_at`), or ``auto`` (default) leaves the pair with
    ``ms_phase_known`` False, read on the file's grid, for :func:`physics.registration.register`
    to estimate from the pair (every pipeline pairs through :func:`physics.registration.pair_registered`).
    """
    ms_path, pan_path = Path(ms_path), Path(pan_path)
    both = f"{ms_path} vs {pan_path}"
    if ms_block < 1:
        raise UsageError(f"--ms-block {ms_block}: must be at least 1")
    if align not in ALIGN_MODES:
        raise UsageError(f"--align {align!r}: choose from {', '.join(ALIGN_MODES)}")
    open_raster(ms_path).close()  # a missing or unreadable file is named as such
    with open_ms(ms_path, ms_block) as ms, open_raster(pan_path) as pan:
        if pan.count != 1:
            raise PansharpError(f"{pan_path}: pan has {pan.count} bands, expected 1")
        check_dtype(ms, ms_path)
        check_dtype(pan, pan_path)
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
        ignored = None
        if align == "pixels":  # the pixel grids alone: the MS's georeferencing is not looked at
            ignored = (f"{ms.crs or 'no CRS'}, {ms.res[0]:g} × {ms.res[1]:g} pixels" if geo_ms else None)
            geo_ms = geo_pan
        if geo_ms != geo_pan:
            which = ms_path if geo_ms else pan_path
            raise PansharpError(f"{both}: only {which.name} is georeferenced; cannot align the pair "
                                "(--align pixels aligns by the pixel grids alone)")
        if align == "pixels":
            rx, ry = W / ms.width, H / ms.height
        elif geo_ms:
            if ms.crs != pan.crs:
                raise PansharpError(f"{both}: CRS differ ({ms.crs} vs {pan.crs}); --align pixels aligns by the "
                                    "pixel grids alone if the georeferencing is wrong")
            _check_axis_aligned(ms.transform, ms_path)
            _check_axis_aligned(pan.transform, pan_path)
            rx, ry = abs(ms.transform.a / pan.transform.a), abs(ms.transform.e / pan.transform.e)
        else:
            rx, ry = W / ms.width, H / ms.height
        r = ratio if ratio is not None else round((rx + ry) / 2)
        by_grid = align == "pixels" or not geo_ms
        if by_grid and ratio is None and (k := _ratio_by_shape((H, W), (ms.height, ms.width))):
            r, rx, ry = k, float(k), float(k)  # ceil(pan / r) MS pixels a side: the grids' own rule
        if (rx + ry) / 2 < 0.75:
            raise PansharpError(f"{both}: the pan's pixels are {1 / rx:.3g} x {1 / ry:.3g} times the MS's, coarser, "
                                "not finer: are the two files swapped? (SCENE is the MS, --pan the pan)")
        by_size = (W / ms.width + H / ms.height) / 2
        if align == "geo" and geo_ms and ratio is None and r == 1 and by_size >= 1.5:
            raise PansharpError(f"{both}: the geotransforms give pixels of one size (ratio 1) but the pan has "
                                f"{by_size:.2f}x the MS's pixels per side: the georeferencing contradicts the sizes "
                                "(the same transform on both?); --align pixels aligns by the pixel grids alone")
        if r < 1 or abs(rx - r) / r > tolerance or abs(ry - r) / r > tolerance:
            raise PansharpError(
                f"{both}: resolution ratio {rx:.4f} x {ry:.4f} is not within {tolerance:.0%} of "
                f"{'the integer ' + str(r) if ratio is None else 'the requested ratio ' + str(r)}")
        h, w = math.ceil(H / r), math.ceil(W / r)
        offset: tuple[int, int] | None
        lr_phase, own_t = (0.0, 0.0), None
        if align == "pixels":
            if (ms.height, ms.width) != (h, w):
                raise PansharpError(f"{both}: MS is {ms.height}x{ms.width}, expected {h}x{w} for a {H}x{W} pan at "
                                    f"ratio {r} (--align pixels needs grids that match exactly)")
            offset = (0, 0)
            crs, pan_t = (pan.crs, pan.transform) if geo_pan else (None, None)
            lr_t = lr_grid_transform(pan_t, r) if geo_pan else None
            notes.append(f"--align pixels: the MS placed by the pixel grids (ratio {r} "
                         f"from {'--ratio' if ratio is not None else 'the sizes'}; its phase below)"
                         + (f"; the MS's georeferencing ({ignored}) ignored" if ignored else "")
                         + ("; the output takes the pan's georeferencing" if geo_pan else
                            "; outputs are not georeferenced"))
        elif geo_ms:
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
            # the file's first row read: the nearest whole offset, else the other neighbour, if inside
            first = [next((k for k in ((round(v),) if on_grid else (round(v), math.floor(v), math.ceil(v)))
                           if 0 <= k and k + n <= size), None) for v, n, size in ((row, h, ms.height), (col, w, ms.width))]
            offset = (first[0], first[1]) if same_scale and None not in first else None
            if offset is not None and not on_grid:  # its own grid, off the pan's center grid: the phase in the physics
                lr_phase = (round(r * (offset[0] - row), 6), round(r * (offset[1] - col), 6))  # to float noise
                own_t = Grid(r, lr_phase).lr_transform(pan.transform)
                notes.append(f"MS read on its own grid, not resampled: its pixel centres lie ({lr_phase[0]:+.2f}, "
                             f"{lr_phase[1]:+.2f}) pan px from the pan's center grid (the phase the physics takes)")
            if offset is None:
                notes.append("MS resampled onto the LR grid derived from the pan (GDAL cubic): "
                             f"ratio {rx:.4f} x {ry:.4f}, offset ({row:+.3f}, {col:+.3f}) MS pixels")
            crs, pan_t = pan.crs, pan.transform
        else:
            if (ms.height, ms.width) != (h, w):
                raise PansharpError(f"{both}: MS is {ms.height}x{ms.width}, expected {h}x{w} for a "
                                    f"{H}x{W} pan at ratio {r} (files without georeferencing must match exactly)")
            lr_t, offset, crs, pan_t = None, (0, 0), None, None
            notes.append("not georeferenced: outputs are not georeferenced")
        from ..tiling.grid import parse_phase

        given_phase = parse_phase(ms_phase, r)
        if given_phase is not None and geo_ms and align == "geo":
            raise UsageError(f"--ms-phase {ms_phase}: {ms_path.name} is georeferenced, which says where its grid "
                             "sits; add --align pixels to place it by the pixel grids and this phase")
        if ms_block == 1 and (k := detect_block(ms, ms_path)):
            notes.append(f"the MS looks nearest-upsampled by its provider (blocks of {k}x{k} equal pixels); "
                         f"if so, its true ratio is {k} times {r}: declare it with --ms-block {k}")
        ms_rad, pan_rad = pair_radiometry(ms, pan, ms_path, pan_path, scale)
        inferred = "largest value" in ms_rad.rule
        if inferred and (ms_rad.scale != 2**DN_MIN_BITS - 1 or ms.dtypes[0] != pan.dtypes[0]
                         or np.issubdtype(np.dtype(ms.dtypes[0]), np.floating)):
            notes.append(f"MS ({ms.dtypes[0]}) and pan ({pan.dtypes[0]}) read as DN at one scale, {ms_rad.scale:g} "
                         f"({ms_rad.rule.split(': ', 1)[1]}); --scale chooses another")
        for path, rad in ((ms_path, ms_rad), (pan_path, pan_rad)):
            if rad.negative:
                notes.append(f"{path.name}: {rad.negative:.1%} of its valid values are negative (down to "
                             f"{rad.lowest:g}); they are read as 0")
        desc = tuple(ms.descriptions[b - 1] for b in bidx) if bidx else tuple(ms.descriptions)
        pair = ScenePair(ms_path, pan_path, r, (H, W), (h, w), n_bands, crs, pan_t, lr_t, geo_ms,
                         offset, ms_rad, pan_rad, desc, notes, tuple(bidx) if bidx else None, ms.count, ms_block,
                         align, ms_transform=own_t, lr_phase=lr_phase)
    if align == "pixels" or not geo_ms:  # the pixel grids say nothing of the phase: --ms-phase, or unknown
        if given_phase is not None:
            return place_at(pair, given_phase, "from --ms-phase")
        from dataclasses import replace

        return replace(pair, ms_phase_known=False)  # physics.registration.register estimates it
    return pair


def place_at(pair: ScenePair, phase: tuple[float, float], how: str) -> ScenePair:
    """``pair`` with its MS grid at ``phase`` (pan pixels, :mod:`tiling.grid`), for a pair placed
    by its pixel grids (no georeferencing, or ``--align pixels``); ``how`` says where the phase
    comes from, in the note. The MS is read on its own grid (``lr_phase = phase``), not
    resampled: the physics takes the phase."""
    from dataclasses import replace

    from ..tiling.grid import describe_phase

    r = pair.ratio
    phase = (float(phase[0]), float(phase[1]))
    notes = list(pair.notes)
    notes.append(f"MS grid phase {describe_phase(phase, r)}: MS pixel (0, 0) centred there on the pan, {how}"
                 + ("; the MS is read on its own grid, not resampled" if any(phase) else ""))
    base = pair.pan_transform if pair.pan_transform is not None else Affine.identity()
    return replace(pair, notes=notes, ms_phase=phase, ms_phase_known=True, lr_phase=phase,
                   ms_transform=Grid(r, phase).lr_transform(base) if any(phase) else None)


class SceneReader:
    """Windowed reads of an aligned pair, in [0, 1] units, with validity masks.

    Use as a context manager. ``read_pan(win)`` takes a pan-grid window, ``read_ms(win)`` an
    LR-grid window; both return ``(array (bands, h, w) float32, valid (h, w) bool)``. With
    ``spill`` (a scene read twice) the files' decoded blocks are kept on disk for the second
    reading (:meth:`io.blockcache.BlockCache.spill`).
    """

    def __init__(self, pair: ScenePair, scan_rows: int = SCAN_ROWS, spill: bool = False):
        self.pair = pair
        self._pan = open_raster(pair.pan_path)
        self._ms = open_ms(pair)
        self._vrt = None
        bands = list(pair.ms_bands) if pair.ms_bands else None
        self._pan_blocks = BlockCache(self._pan, pair.pan_path, None, 0)
        self._ms_blocks = BlockCache(self._ms, pair.ms_path, bands, 0)
        if pair.ms_offset is None:
            h, w = pair.lr_shape
            placed = {}  # an MS placed by its phase: its grid and the LR grid on the pan's (or on pixel units)
            if pair.ms_transform is not None and (pair.align == "pixels" or not pair.georeferenced):
                base = pair.pan_transform if pair.pan_transform is not None else Affine.identity()
                placed = dict(src_transform=pair.ms_transform, src_crs=pair.crs)
                lr_t = lr_grid_transform(base, pair.ratio)
            else:
                lr_t = pair.lr_transform
            self._vrt = WarpedVRT(self._ms, crs=pair.crs, transform=lr_t, width=w, height=h,
                                  resampling=Resampling.cubic, dtype="float32",
                                  src_nodata=self._ms.nodata, nodata=np.nan, **placed)
        self._size_caches(scan_rows)
        if spill:
            self._pan_blocks.spill(), self._ms_blocks.spill()

    def _size_caches(self, scan_rows: int) -> None:
        """The read caches' limits: what a row-by-row scan of windows of ``scan_rows`` pan rows
        (their halo included) reads again, the rows of one window and two chunks' more in each
        file (the next row's halos then find theirs), at most :data:`READ_CACHE_MB` together
        (split by the files' decoded sizes)."""
        sizes = [c.row_bytes * c.shape[0] for c in (self._pan_blocks, self._ms_blocks)]
        budget = READ_CACHE_MB * 2**20
        for cache, size, rows in zip((self._pan_blocks, self._ms_blocks), sizes,
                                     (scan_rows, -(-scan_rows // self.pair.ratio))):
            cache.limit = min(int(budget * size / max(1, sum(sizes))), cache.row_bytes * (rows + 2 * cache.chunk[0]))

    def __enter__(self) -> SceneReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._pan_blocks.close(), self._ms_blocks.close()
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
        a = self._pan_blocks.read(win)
        valid = self._valid(a, self._pan.nodata)
        out = self.pair.pan_radiometry.to_unit(a)
        if not valid.all():
            out[:, ~valid] = 0
        return out, valid

    def read_ms(self, win: Window) -> tuple[np.ndarray, np.ndarray]:
        bands = list(self.pair.ms_bands) if self.pair.ms_bands else None
        if self._vrt is not None:
            a = read_window(self._vrt, win, self.pair.ms_path, bands)
            valid = self._valid(a, None)
        else:
            r0, c0 = self.pair.ms_offset
            a = self._ms_blocks.read(Window(win.col_off + c0, win.row_off + r0, win.width, win.height))
            valid = self._valid(a, self._ms.nodata)
        out = self.pair.ms_radiometry.to_unit(a)
        if not valid.all():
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
