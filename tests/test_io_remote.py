"""io.remote: STAC hrefs as GDAL paths, and a real read over HTTP from a local server."""

from __future__ import annotations

from pathlib import Path

import pytest
import rasterio

from pansharp_cli.errors import PansharpError
from pansharp_cli.io.fsutil import fingerprint
from pansharp_cli.io.rasters import open_raster
from pansharp_cli.io.remote import gdal_path, is_remote

from conftest import make_pair


def test_hrefs_become_the_paths_gdal_opens():
    base = Path("/data/items")
    assert gdal_path("https://example.com/a b/ms.tif?x=1", base, "w") == \
        Path("/vsicurl?url=https%3A%2F%2Fexample.com%2Fa%20b%2Fms.tif%3Fx%3D1")
    assert gdal_path("s3://bucket/k/ms.tif", base, "w") == Path("/vsis3/bucket/k/ms.tif")
    assert gdal_path("gs://bucket/ms.tif", base, "w") == Path("/vsigs/bucket/ms.tif")
    assert gdal_path("az://container/ms.tif", base, "w") == Path("/vsiaz/container/ms.tif")
    assert gdal_path("/vsizip/a.zip/ms.tif", base, "w") == Path("/vsizip/a.zip/ms.tif")
    assert gdal_path("file:///tmp/my%20ms.tif", base, "w") == Path("/tmp/my ms.tif")
    assert gdal_path("../ms.tif", base, "w") == Path("/data/ms.tif")
    assert is_remote(gdal_path("s3://b/k", base, "w")) and not is_remote(gdal_path("ms.tif", base, "w"))
    with pytest.raises(PansharpError, match=r"item: 's3:///k' names no bucket"):
        gdal_path("s3:///k", base, "item")


def test_a_file_over_http_is_read_and_fingerprinted_through_gdal(http_folder):
    www, url = http_folder
    ms, pan = make_pair(www)
    make_pair(www / "other", seed=1)
    p = gdal_path(f"{url}/ms.tif", Path("."), "w")
    with rasterio.open(ms) as local, open_raster(p) as remote:  # GDAL's own reader of the URL
        assert (remote.read() == local.read()).all()
    first = fingerprint(p)
    assert first.startswith("gdal1:") and fingerprint(p) == first
    assert fingerprint(gdal_path(f"{url}/other/ms.tif", Path("."), "w")) != first  # other pixels, same profile
    assert fingerprint(gdal_path(f"{url}/pan.tif", Path("."), "w")) != first
    with pytest.raises(PansharpError, match=r"not a readable raster"):
        fingerprint(gdal_path(f"{url}/missing.tif", Path("."), "w"))
