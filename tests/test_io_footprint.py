"""io.footprint: the outline of a raster's valid pixels, in its CRS and in WGS84."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine
from rasterio.warp import transform_bounds

from pansharp_cli.io.footprint import valid_footprint

from conftest import UTM, write_tif

T = Affine(2.0, 0, 500000.0, 0, -2.0, 4000000.0)


def test_a_fully_valid_raster_is_its_bounds_and_its_wgs84_bbox_is_gdals(tmp_path):
    p = write_tif(tmp_path / "a.tif", np.ones((1, 60, 80), np.uint16), UTM, T)
    with rasterio.open(p) as ds:
        fp = valid_footprint(ds)
        bounds = ds.bounds
    assert fp.native["type"] == "Polygon" and len(fp.native["coordinates"][0]) == 5
    assert fp.native_bbox == [bounds.left, bounds.bottom, bounds.right, bounds.top] and fp.valid_share == 1
    w, s, e, n = transform_bounds(UTM, "EPSG:4326", *bounds, densify_pts=21)
    assert fp.wgs84_bbox == pytest.approx([w, s, e, n], abs=2e-7)


def test_nodata_is_outside_the_outline_and_disjoint_regions_make_a_multipolygon(tmp_path):
    a = np.ones((1, 60, 80), np.uint16)
    a[:, :, :20] = 0  # the left quarter is nodata
    p = write_tif(tmp_path / "left.tif", a, UTM, T, nodata=0)
    with rasterio.open(p) as ds:
        fp = valid_footprint(ds)
    assert fp.native["type"] == "Polygon"
    assert fp.native_bbox[0] == pytest.approx(500000.0 + 20 * 2.0) and fp.valid_share == pytest.approx(0.75)
    a[:, :, 40:50] = 0  # a nodata column band splits the valid part in two
    p = write_tif(tmp_path / "two.tif", a, UTM, T, nodata=0)
    with rasterio.open(p) as ds:
        fp = valid_footprint(ds)
    assert fp.native["type"] == "MultiPolygon" and len(fp.native["coordinates"]) == 2
    assert fp.wgs84["type"] == "MultiPolygon"


def test_a_large_raster_is_traced_on_a_decimated_mask_and_a_raster_without_crs_has_no_wgs84(tmp_path):
    a = np.zeros((1, 2000, 1000), np.uint8)
    a[:, 500:1500, 250:750] = 1  # a valid square in the middle
    p = write_tif(tmp_path / "big.tif", a, UTM, T, nodata=0)
    with rasterio.open(p) as ds:
        fp = valid_footprint(ds)
    x0, y0 = T @ (250, 1500)
    x1, y1 = T @ (750, 500)
    assert fp.native_bbox == pytest.approx([x0, y0, x1, y1], abs=2 * 2.0 * 2000 / 512)  # one decimated pixel
    assert len(fp.native["coordinates"][0]) <= 6  # a rectangle after Douglas–Peucker
    p = write_tif(tmp_path / "raw.tif", np.ones((1, 8, 8), np.uint8), None, None)
    with rasterio.open(p) as ds:
        fp = valid_footprint(ds)
    assert fp.wgs84 is None and fp.wgs84_bbox is None and fp.native_bbox == [0.0, 0.0, 8.0, 8.0]  # pixel units
