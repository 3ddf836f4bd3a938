"""Finishing touches on fused outputs: Cloud-Optimized GeoTIFFs and quicklook PNGs.

* :func:`to_cog` rewrites a finished GeoTIFF as a COG (internal overviews, tiled), keeping its
  georeferencing, nodata, band descriptions and tags, atomically; a file with nodata gets an
  internal mask from it (0 where every band is nodata or NaN), for clients that read masks.
* :func:`write_preview` draws interpolated MS | fused | pan side by side at most ``max_size``
  pixels wide per panel. Natural colours from the bands named red/green/blue (else bands 3, 2, 1
  of a blue, green, red, NIR product); one 2–98 % stretch per band computed on the interpolated
  MS and applied to both MS panels; the pan has its own 2–98 % stretch; nodata is black.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from rasterio.enums import Resampling
from rasterio.errors import RasterioError
from rasterio.transform import array_bounds
from rasterio.windows import from_bounds

from ..errors import PansharpError, first_line
from .fsutil import atomic_file
from .ownership import mark_png, software
from .pairing import ScenePair, open_ms
from .rasters import open_raster, radiometry

COG_DEFAULTS = {"COMPRESS": "DEFLATE", "BLOCKSIZE": "512", "OVERVIEWS": "AUTO", "RESAMPLING": "AVERAGE"}


def mask_from_nodata(path: Path) -> bool:
    """Give ``path`` (a GeoTIFF this run owns, opened for update) an internal per-dataset mask:
    255 where any band holds a value, 0 where every band is its nodata (or NaN). Returns whether
    it had a nodata value to make one from. Reads the file once, block by block."""
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), rasterio.open(path, "r+") as ds:
        nodata = ds.nodata
        if nodata is None:
            return False
        for _, win in ds.block_windows(1):
            a = ds.read(window=win)
            empty = np.isnan(a) if np.isnan(nodata) else (a == nodata)
            if np.issubdtype(a.dtype, np.floating) and not np.isnan(nodata):
                empty |= np.isnan(a)
            ds.write_mask(np.where(empty.all(0), 0, 255).astype(np.uint8), window=win)
    return True


def to_cog(src: Path, dst: Path, overwrite: bool, creation_options: dict[str, str] | None = None,
           shown_as: Path | None = None) -> None:
    """Copy ``src`` (a finished GeoTIFF of this run, given a mask by :func:`mask_from_nodata`) to
    ``dst`` as a COG with overviews (``shown_as``: the name errors give ``dst``)."""
    co = dict(COG_DEFAULTS) | (creation_options or {})
    mask_from_nodata(Path(src))
    name = shown_as or dst
    with atomic_file(Path(dst), overwrite, shown_as=name) as tmp:
        try:
            rasterio.shutil.copy(str(src), str(tmp), driver="COG", **co)
        except RasterioError as e:
            if "No space left" in str(e):
                raise OSError(28, "No space left on device") from None  # reported by atomic_file
            raise PansharpError(f"{name}: cannot write a COG ({first_line(e)})") from None


def _rgb_bands(descriptions: tuple, count: int) -> list[int]:
    """0-based indices of red, green, blue."""
    names = [(d or "").lower() for d in descriptions]
    if all(c in names for c in ("red", "green", "blue")):
        return [names.index("red"), names.index("green"), names.index("blue")]
    return [2, 1, 0] if count >= 3 else [0] * 3


def _read_small(ds, shape: tuple[int, int], resampling: Resampling, indexes: list[int] | None = None) -> np.ndarray:
    idx = indexes or list(range(1, ds.count + 1))
    a = ds.read(idx, out_shape=(len(idx), *shape), resampling=resampling, masked=True)
    return a.astype(np.float64).filled(np.nan)


def _stretch(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    out = (a - lo[:, None, None]) / np.maximum(hi - lo, 1e-12)[:, None, None]
    return np.nan_to_num(np.clip(out, 0, 1), nan=0.0)


def write_preview(pair: ScenePair, fused: Path, png: Path, overwrite: bool, max_size: int = 1024) -> Path:
    """Write the quicklook of a fused scene (see the module docstring)."""
    from imageio.v3 import imwrite

    H, W = pair.pan_shape
    k = min(1.0, max_size / max(H, W))
    shape = (max(1, round(H * k)), max(1, round(W * k)))
    bands = list(pair.ms_bands) if pair.ms_bands else None
    with open_raster(fused) as f:
        rgb = _rgb_bands(pair.descriptions, f.count)
        fus = _read_small(f, shape, Resampling.average, [b + 1 for b in rgb]) / radiometry(f, fused).scale
    with open_ms(pair) as m:  # its bands as the pair reads them (a NIR band tagged alpha is no mask)
        src_idx = [bands[b] if bands else b + 1 for b in rgb]
        window = None
        if pair.georeferenced and pair.align == "geo":  # the MS window under the pan, read straight to preview size
            window = from_bounds(*array_bounds(H, W, pair.pan_transform), transform=m.transform)
        ms = m.read(src_idx, window=window, out_shape=(3, *shape), resampling=Resampling.bilinear,
                    boundless=window is not None, masked=True).astype(np.float64).filled(np.nan)
        ms = ms / pair.ms_radiometry.scale
    with open_raster(pair.pan_path) as p:
        pan = _read_small(p, shape, Resampling.average) / pair.pan_radiometry.scale
    lo, hi = np.nanpercentile(ms.reshape(3, -1), 2, axis=1), np.nanpercentile(ms.reshape(3, -1), 98, axis=1)
    plo, phi = np.nanpercentile(pan, 2, keepdims=True).ravel(), np.nanpercentile(pan, 98, keepdims=True).ravel()
    panels = [_stretch(ms, lo, hi), _stretch(fus, lo, hi), np.repeat(_stretch(pan, plo, phi), 3, 0)]
    gap = np.ones((3, shape[0], 4))
    img = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], 2).transpose(1, 2, 0)
    png = Path(png)
    data = mark_png(imwrite("<bytes>", (img * 255).round().astype(np.uint8), extension=".png"), software())
    with atomic_file(png, overwrite) as tmp:  # encoded in memory: a full disk fails in one plain write
        tmp.write_bytes(data)
    return png
