"""Rasters that GDAL reads through its virtual file systems (``/vsicurl/``, ``/vsis3/``, ...):
turning a STAC asset's href into such a path, and a fingerprint for files that cannot be stat'ed.

Conventions:

* A *remote* path is any path that starts with ``/vsi`` (GDAL's virtual file systems, also
  ``/vsimem/``, which the tests use): it is opened by GDAL alone, never by Python's ``open``.
* ``http(s)://URL`` becomes ``/vsicurl?url=<URL percent-encoded>`` (GDAL's query form of
  ``/vsicurl/``: it survives :class:`pathlib.Path`, which folds the ``//`` of ``/vsicurl/https://``),
  ``s3://B/K`` → ``/vsis3/B/K``, ``gs://`` → ``/vsigs/``, ``az://`` → ``/vsiaz/``,
  ``file://`` and plain paths → local paths (relative ones against the item's folder).
  Credentials and endpoints come from GDAL's own configuration (``AWS_*``, ``GDAL_HTTP_*``...).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from urllib.parse import quote, unquote, urlparse

from ..errors import PansharpError, first_line

REMOTE_FINGERPRINT_VERSION = "gdal1"
_CLOUD = {"s3": "/vsis3/", "gs": "/vsigs/", "az": "/vsiaz/", "azure": "/vsiaz/"}


def is_remote(path: Path | str) -> bool:
    """True for a path GDAL opens through a virtual file system (``/vsi...``)."""
    return str(path).startswith("/vsi")


def gdal_path(href: str, base: Path, what: str) -> Path:
    """The path GDAL opens for ``href`` (see the module's conventions); ``base`` is the folder
    relative hrefs are taken from, ``what`` names the href in a refusal."""
    href = href.strip()
    if not href:
        raise PansharpError(f"{what}: empty href")
    if is_remote(href):
        return Path(href)
    url = urlparse(href)
    scheme = url.scheme.lower()
    if scheme in ("http", "https"):
        return Path("/vsicurl?url=" + quote(href, safe=""))
    if scheme in _CLOUD:
        if not url.netloc:
            raise PansharpError(f"{what}: {href!r} names no bucket")
        return Path(_CLOUD[scheme] + url.netloc + url.path)
    if scheme == "file":
        return Path(unquote(url.path))
    if len(scheme) > 1:  # a one-letter "scheme" is a Windows drive
        raise PansharpError(f"{what}: {href!r}: unsupported scheme {scheme!r} (local paths, file://, http(s)://, "
                            "s3://, gs://, az:// and GDAL's /vsi... paths are read)")
    p = Path(unquote(href))
    return p if p.is_absolute() else Path(os.path.normpath(Path(base) / p))


def open_remote(path: Path | str):
    """Open a remote raster with rasterio; a failure is one :class:`PansharpError`. Its folder is
    not listed for side files (GDAL's advice for cloud reads: a bucket's listing can cost more than
    the file) unless the user's environment sets ``GDAL_DISABLE_READDIR_ON_OPEN``."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    listing = {} if "GDAL_DISABLE_READDIR_ON_OPEN" in os.environ else {"GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR"}
    try:
        with warnings.catch_warnings(), rasterio.Env(**listing):
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            return rasterio.open(str(path))
    except RasterioIOError as e:
        raise PansharpError(f"{path}: not a readable raster ({first_line(e)})") from None


def remote_fingerprint(path: Path | str) -> str:
    """An identity of a remote raster's content read through GDAL: ``gdal1:<hex>``.

    Convention (``gdal1``): SHA-256 of the dataset's profile (driver, size, bands, dtype, CRS,
    transform, nodata, blocks), its default-domain tags and the pixels of band 1 in its first
    and last block. It cannot see a change elsewhere in the pixels (a local file's
    :func:`fsutil.fingerprint` samples 16 more places), but it reads two blocks, not the file.
    """
    from rasterio.errors import RasterioError, RasterioIOError
    from rasterio.windows import Window

    with open_remote(path) as ds:
        prof = {k: str(v) for k, v in sorted(ds.profile.items())}
        h = hashlib.sha256(json.dumps([prof, sorted(ds.tags().items())]).encode())
        bh, bw = ds.block_shapes[0]
        for r, c in ((0, 0), (max(0, ds.height - bh), max(0, ds.width - bw))):
            try:
                block = ds.read(1, window=Window(c, r, min(bw, ds.width), min(bh, ds.height)))
            except (RasterioError, RasterioIOError) as e:
                raise PansharpError(f"{path}: read failed ({first_line(e)})") from None
            h.update(block.tobytes())
    return f"{REMOTE_FINGERPRINT_VERSION}:{h.hexdigest()[:32]}"
