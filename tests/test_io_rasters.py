"""Tests of pansharp_cli.io.rasters."""

from pathlib import Path

import numpy as np
import pytest
import rasterio

from pansharp_cli.io import rasters
from pansharp_cli.errors import PansharpError


from conftest import PAN_T, write_tif


def _rad(tmp_path, arr, **kw):
    p = write_tif(tmp_path / "r.tif", arr, **kw)
    with rasterio.open(p) as ds:
        return rasters.radiometry(ds, p)


def test_radiometry_rules_by_bit_depth(tmp_path):
    assert _rad(tmp_path, np.full((1, 4, 4), 200, np.uint8)).scale == 255
    assert _rad(tmp_path, np.full((1, 4, 4), 2047, np.uint16)).scale == 2047
    # DN: the smallest 2^n - 1 (n >= 11) holding the largest value (12-bit SPOT/Pleiades: 4095)
    for value, scale in ((2048, 4095), (4095, 4095), (4096, 8191), (50000, 65535)):
        assert _rad(tmp_path, np.full((1, 4, 4), value, np.uint16)).scale == scale, value
    assert _rad(tmp_path, np.full((1, 4, 4), 0.5, np.float32)).scale == 1.0
    assert _rad(tmp_path, np.full((1, 4, 4), 118.0, np.float32)).scale == 2047  # float holding DN
    assert _rad(tmp_path, np.full((1, 4, 4), 3000.0, np.float64)).scale == 4095
    with rasterio.open(write_tif(tmp_path / "n.tif", np.full((1, 4, 4), 9, np.uint16), nbits=12)) as ds:
        rad = rasters.radiometry(ds, Path("n.tif"))
        assert rad.scale == 4095 and "NBITS=12" in rad.rule
    with rasterio.open(tmp_path / "r.tif") as ds:
        assert rasters.radiometry(ds, Path("r.tif"), scale=10000).scale == 10000


def test_radiometry_honours_our_scale_tag(tmp_path):
    p = write_tif(tmp_path / "t.tif", np.full((1, 4, 4), 9, np.uint16))
    with rasterio.open(p, "r+") as ds:
        ds.update_tags(PANSHARP_SCALE="2047")
    with rasterio.open(p) as ds:
        assert rasters.radiometry(ds, p).scale == 2047


def test_to_dn_clips_rounds_and_keeps_dtype():
    rad = rasters.Radiometry(2047.0, "uint16", None, "test")
    x = np.array([[-0.1, 0.5, 1.2, np.nan]], np.float32)
    dn = rad.to_dn(x)
    assert dn.dtype == np.uint16 and dn.tolist() == [[0, 1024, 2047, 0]]
    assert np.array_equal(x, np.array([[-0.1, 0.5, 1.2, np.nan]], np.float32), equal_nan=True)  # left as it was
    assert rad.to_dn(x, "float32").tolist()[0][:3] == pytest.approx([0.0, 1023.5, 2047.0])
    # Infinities and negative zero; a scale that rounds past the type's range (clipped there) or not.
    y = np.array([np.inf, -np.inf, -0.0, 1.0, 0.999], np.float32)
    assert rad.to_dn(y).tolist() == [2047, 0, 0, 2047, 2045]
    assert not np.signbit(rad.to_dn(y, "float32")).any()  # a float output holds no -0
    assert rasters.Radiometry(255.6, "uint8", None, "test").to_dn(y).tolist() == [255, 0, 0, 255, 255]
    assert rasters.Radiometry(255.0, "uint8", None, "test").to_dn(y).tolist() == [255, 0, 0, 255, 255]
    assert rasters.Radiometry(100.0, "int8", None, "test").to_dn(y).tolist() == [100, 0, 0, 100, 100]


def test_open_raster_names_the_file_and_the_problem(tmp_path):
    with pytest.raises(PansharpError, match="no such file"):
        rasters.open_raster(tmp_path / "missing.tif")
    junk = tmp_path / "junk.tif"
    junk.write_text("not a tiff")
    with pytest.raises(PansharpError, match=r"junk.tif: not a readable raster"):
        rasters.open_raster(junk)


def test_truncated_tiff_fails_on_read_with_a_message(tmp_path):
    p = write_tif(tmp_path / "big.tif", np.random.default_rng(0).integers(0, 2000, (1, 256, 256), dtype=np.uint16),
                  transform=PAN_T)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(PansharpError, match="big.tif"):
        with rasters.open_raster(p) as ds:
            rasters.read_window(ds, None, p)


def test_gdal_cache_is_bounded_while_fusing_unless_the_user_set_it(monkeypatch):
    from rasterio._env import get_gdal_config

    monkeypatch.delenv("GDAL_CACHEMAX", raising=False)
    with rasters.bounded_gdal_cache():
        got = int(get_gdal_config("GDAL_CACHEMAX"))
    assert got in (rasters.GDAL_CACHE_MB, rasters.GDAL_CACHE_MB * 2**20)  # MB or bytes, by GDAL version
    # A user's GDAL_CACHEMAX (read by GDAL when the process starts) is not overridden.
    monkeypatch.setenv("GDAL_CACHEMAX", "64")
    assert "GDAL_CACHEMAX" not in rasters.bounded_gdal_cache().options


def test_nbits_in_the_default_domain_is_honoured_and_a_wrong_one_refused(tmp_path):
    """Converters put NBITS in the default metadata domain (grip-wv2-8band does); GDAL in
    IMAGE_STRUCTURE. Both state the bit depth; a depth the dtype cannot hold is refused, and a
    float file's NBITS (a storage precision) sets no scale."""
    p = write_tif(tmp_path / "d.tif", np.full((1, 4, 4), 9, np.uint16))
    with rasterio.open(p, "r+") as ds:
        ds.update_tags(NBITS="12")
    with rasterio.open(p) as ds:
        rad = rasters.radiometry(ds, p)
    assert rad.scale == 4095 and rad.rule == "NBITS=12"
    with rasterio.open(p, "r+") as ds:
        ds.update_tags(NBITS="17")
    with rasterio.open(p) as ds, pytest.raises(PansharpError, match=r"d.tif: NBITS='17' is not a bit depth"):
        rasters.radiometry(ds, p)
    f = write_tif(tmp_path / "f.tif", np.full((1, 4, 4), 0.5, np.float32))
    with rasterio.open(f, "r+") as ds:
        ds.update_tags(NBITS="16")
    with rasterio.open(f) as ds:
        assert rasters.radiometry(ds, f).scale == 1.0


def test_negative_values_are_noted_and_a_mostly_negative_file_refused(tmp_path):
    """value / scale reads negatives as 0: a few (noise in reflectance) are counted for a note, a
    file mostly below 0 (an offset encoding, an undeclared fill) is refused."""
    a = np.full((1, 10, 10), 0.4, np.float32)
    a[0, 0, :3] = -0.01
    p = write_tif(tmp_path / "few.tif", a)
    with rasterio.open(p) as ds:
        rad = rasters.radiometry(ds, p)
    assert rad.negative == pytest.approx(0.03) and rad.lowest == pytest.approx(-0.01)
    p = write_tif(tmp_path / "most.tif", np.full((1, 4, 4), -5, np.int8))
    with rasterio.open(p) as ds, pytest.raises(PansharpError, match="most.tif: 100% of its valid values are negative"):
        rasters.radiometry(ds, p)
    with rasterio.open(write_tif(tmp_path / "u.tif", np.full((1, 4, 4), 9, np.uint16))) as ds:
        assert rasters.radiometry(ds, Path("u.tif")).negative == 0


def test_a_scale_float32_cannot_hold_or_far_from_the_values_is_refused(tmp_path):
    from pansharp_cli.errors import UsageError

    p = write_tif(tmp_path / "s.tif", np.full((1, 4, 4), 1800, np.uint16))
    with rasterio.open(p) as ds:
        with pytest.raises(UsageError, match=r"--scale 1e-300: outside what float32 holds"):
            rasters.radiometry(ds, p, scale=1e-300)
        with pytest.raises(UsageError, match=r"--scale 0.01: maps the largest value .* \(1800\) to 1.8e\+05"):
            rasters.radiometry(ds, p, scale=0.01)
        with pytest.raises(UsageError, match=r"--scale 1e\+08"):
            rasters.radiometry(ds, p, scale=1e8)
        assert rasters.radiometry(ds, p, scale=4095).scale == 4095


def test_complex_rasters_are_refused_before_any_value_is_read(tmp_path):
    p = write_tif(tmp_path / "c.tif", np.ones((1, 4, 4), np.complex64))
    with rasterio.open(p) as ds, pytest.raises(PansharpError, match="c.tif: unsupported data type complex64"):
        rasters.check_dtype(ds, p)
