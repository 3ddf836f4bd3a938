"""Writing GeoTIFFs atomically with the georeferencing kept: creation options (checked against
GDAL before any work), nodata that fits the dtype, the output profile, a windowed writer.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import warnings
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from rasterio.errors import NotGeoreferencedWarning, RasterioError, RasterioIOError
from rasterio.transform import Affine
from rasterio.windows import Window

from ..errors import PansharpError, UsageError, first_line
from .fsutil import atomic_file


DEFAULT_CREATION_OPTIONS = {"TILED": "YES", "BLOCKXSIZE": "256", "BLOCKYSIZE": "256",
                            "COMPRESS": "DEFLATE", "BIGTIFF": "IF_SAFER"}
# DEFLATE's level when the user names none: GDAL's default is 6. On a fused 4096² × 4 uint16
# scene with the horizontal predictor, level 1 wrote 66.5 MB in 1.2 s and level 6 64.9 MB in 4.8 s
# (one thread, 2026-12-24 at 4d27401, AMD EPYC AVX2; 1.1 and 4.7 s on 2026-12-20; benchmarks/results/
# deflate_levels.md): four times faster for 2.4 % more bytes.
DEFLATE_LEVEL = "1"

# No NUM_THREADS by default: GDAL's threaded compression gained nothing on 2 cores already busy
# fusing (8192² interp 13.8 s with it, 13.9 s without) and grew the peak RSS with the scene
# (1.79 GB against 1.01 GB; 2026-12-24, AMD EPYC); `--co NUM_THREADS=N` still asks for it.


def parse_creation_options(items: list[str] | None) -> dict[str, str]:
    """``["COMPRESS=ZSTD", ...]`` → ``{"COMPRESS": "ZSTD"}``; raises on a malformed item."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0].strip():
            raise UsageError(f"--co {item}: a creation option is NAME=VALUE (e.g. --co COMPRESS=ZSTD)")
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
        raise UsageError(f"--co {opts}: GDAL's {driver} driver refuses it ({first_line(e)})") from None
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
    """A fresh GTiff profile (no input block sizes carried over) plus defaults and ``--co``;
    DEFLATE at level :data:`DEFLATE_LEVEL` unless ``--co ZLEVEL=…`` names one; several bands are
    ``PHOTOMETRIC=MINISBLACK`` (bands, not colours: GDAL would tag 4 Byte bands RGBA)."""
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
    if count > 1:  # bands, not colours: GDAL's default for 3 or 4 Byte bands is RGB(A), band 4 an alpha mask
        co["PHOTOMETRIC"] = "MINISBLACK"
    co.update(creation_options or {})
    if co.get("COMPRESS", "").upper() == "DEFLATE":
        co.setdefault("ZLEVEL", DEFLATE_LEVEL)
    prof.update({k.lower(): v for k, v in co.items()})
    return prof


class RasterWriter:
    """Write a GeoTIFF window by window into a temporary file; rename into place on success.

    ``with RasterWriter(path, profile, overwrite, tags, descriptions) as w: w.write(arr, window)``
    """

    def __init__(self, path: Path, profile: dict, overwrite: bool = False,
                 tags: dict[str, str] | None = None, descriptions: tuple[str | None, ...] | None = None,
                 shown_as: Path | None = None):
        self.path, self.profile, self.overwrite = Path(path), profile, overwrite
        self.shown_as = Path(shown_as) if shown_as is not None else self.path  # the name errors give
        self.tags, self.descriptions = tags or {}, descriptions
        self._ctx = None
        self._ds = None

    def __enter__(self) -> RasterWriter:
        self._ctx = atomic_file(self.path, self.overwrite, shown_as=self.shown_as)
        tmp = self._ctx.__enter__()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NotGeoreferencedWarning)
                self._ds = rasterio.open(tmp, "w", **self.profile)
        except (RasterioError, RasterioIOError) as e:
            self._ctx.__exit__(type(e), e, None)
            raise PansharpError(f"{self.shown_as}: cannot create ({first_line(e)})") from None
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


