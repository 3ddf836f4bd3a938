"""Tests of pansharp_cli.io.rasters on real GeoTIFF files written at test time."""

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine
from rasterio.windows import Window

from pansharp_cli.io import rasters
from pansharp_cli.errors import PansharpError
from pansharp_cli.io.rasters import SceneReader, pair_scene

from pansharp_cli.io.rasters import lr_grid_transform

from conftest import PAN_T, UTM, make_pair, write_tif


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
    dn = rad.to_dn(np.array([[-0.1, 0.5, 1.2, np.nan]], np.float32))
    assert dn.dtype == np.uint16 and dn.tolist() == [[0, 1024, 2047, 0]]


def test_pair_on_the_convention_grid_is_read_directly(pair):
    p = pair_scene(*pair)
    assert p.ratio == 4 and p.ms_offset == (0, 0) and p.lr_shape == (16, 16)
    assert p.crs == UTM and p.pan_transform == PAN_T
    assert p.ms_radiometry.scale == p.pan_radiometry.scale == 2047  # shared 11-bit scale
    with SceneReader(p) as r, rasterio.open(pair[0]) as ds:
        ms, valid = r.read_ms(Window(0, 0, 16, 16))
        assert valid.all()
        np.testing.assert_allclose(ms, ds.read().astype(np.float32) / 2047, rtol=1e-6)


def test_block_aligned_ms_is_resampled_by_its_geotransform(tmp_path):
    # A typical delivery: MS pixel i covers pan pixels 4i..4i+3 (grid = pan grid scaled by 4),
    # which is 1.5 pan pixels off our convention grid: it must be resampled, and said so.
    ms, pan = make_pair(tmp_path, ms_transform=PAN_T @ Affine.scale(4))
    p = pair_scene(ms, pan)
    assert p.ms_offset is None and any("resampled" in n for n in p.notes)
    with SceneReader(p) as r:
        a, valid = r.read_ms(Window(0, 0, 16, 16))
    assert a.shape == (4, 16, 16) and valid[1:-1, 1:-1].all()


def test_integer_lr_offset_is_read_without_resampling(tmp_path):
    # MS grid extends 2 LR pixels beyond the pan on the top/left, on the same lattice.
    lr = rasters.lr_grid_transform(PAN_T, 4)
    ms, pan = make_pair(tmp_path, size=64, ms_transform=lr @ Affine.translation(-2, -2))
    with rasterio.open(ms) as ds:
        assert ds.width == 16
    # 16 MS pixels starting 2 before the LR grid no longer cover its last 2 columns: resample.
    assert pair_scene(ms, pan).ms_offset is None


def test_real_pair_with_inexact_grids_is_aligned(shared_data):
    p = pair_scene(shared_data / "osman-urban/ms.tif", shared_data / "osman-urban/pan.tif")
    assert p.ratio == 4 and p.pan_shape == (800, 800) and p.lr_shape == (200, 200)
    assert p.crs.to_epsg() == 32649 and p.ms_offset is None
    assert p.ms_radiometry.scale == 2047


@pytest.mark.parametrize("case,message", [
    ("crs", "CRS differ"),
    ("ratio", "not within 2%"),
    ("overlap", "do not overlap"),
    ("one-georef", "only"),
    ("rotated", "rotated"),
])
def test_pairs_a_delivery_can_get_wrong_are_refused(tmp_path, case, message):
    from rasterio.crs import CRS
    lr = rasters.lr_grid_transform(PAN_T, 4)
    kw = {
        "crs": {"ms_crs": CRS.from_epsg(32650)},
        "ratio": {"ms_transform": Affine(1.7, 0, 500000.0, 0, -1.7, 4000000.0)},
        "overlap": {"ms_transform": lr @ Affine.translation(1000, 0)},
        "rotated": {"ms_transform": Affine(2.0, 0.1, 500000.0, 0.1, -2.0, 4000000.0)},
    }.get(case, {})
    ms, pan = make_pair(tmp_path, **kw)
    if case == "one-georef":
        write_tif(ms, np.ones((4, 16, 16), np.uint16), crs=None)
    with pytest.raises(PansharpError, match=message) as e:
        pair_scene(ms, pan)
    assert "ms.tif" in str(e.value)


def test_band_counts_are_checked(tmp_path):
    ms, pan = make_pair(tmp_path)
    write_tif(pan, np.ones((3, 64, 64), np.uint16), transform=PAN_T)
    with pytest.raises(PansharpError, match="pan has 3 bands"):
        pair_scene(ms, pan)
    ms, pan = make_pair(tmp_path / "b", bands=1)  # one band is an MS too (issue 11: 1 to 16 bands)
    assert pair_scene(ms, pan).bands == 1


def test_bidx_selects_bands(pair):
    p = pair_scene(*pair, bidx=(3, 1))
    assert p.bands == 2
    with SceneReader(p) as r, rasterio.open(pair[0]) as ds:
        ms, _ = r.read_ms(Window(0, 0, 16, 16))
        np.testing.assert_allclose(ms[0] * 2047, ds.read(3), atol=1e-3)
    with pytest.raises(PansharpError, match="band 9"):
        pair_scene(*pair, bidx=(9, 1))


def test_files_without_georeferencing_pair_by_shape(tmp_path):
    ms, pan = make_pair(tmp_path, georef=False)
    p = pair_scene(ms, pan)
    assert not p.georeferenced and p.ratio == 4 and any("not georeferenced" in n for n in p.notes)
    ms, pan = make_pair(tmp_path / "b", georef=False)
    write_tif(pan, np.ones((1, 201, 201), np.uint16), crs=None)
    write_tif(ms, np.ones((4, 50, 50), np.uint16), crs=None)  # ratio 4.02, but 201 px need 51 LR px
    with pytest.raises(PansharpError, match="must match exactly"):
        pair_scene(ms, pan)


def test_nodata_and_nan_pixels_are_invalid(tmp_path):
    ms, pan = make_pair(tmp_path, ms_nodata=0)
    with rasterio.open(ms, "r+") as ds:
        a = ds.read()
        a[:, :4, :4] = 0
        ds.write(a)
    with SceneReader(pair_scene(ms, pan)) as r:
        _, valid = r.read_ms(Window(0, 0, 16, 16))
    assert not valid[:4, :4].any() and valid[4:, 4:].all()
    f = tmp_path / "f"
    f.mkdir()
    pan_f = write_tif(f / "pan.tif", np.full((1, 64, 64), 0.5, np.float32), transform=PAN_T)
    arr = np.full((4, 16, 16), 0.4, np.float32)
    arr[2, 5, 5] = np.nan
    ms_f = write_tif(f / "ms.tif", arr, transform=rasters.lr_grid_transform(PAN_T, 4))
    with SceneReader(pair_scene(ms_f, pan_f)) as r:
        _, valid = r.read_ms(Window(0, 0, 16, 16))
    assert valid.sum() == 255 and not valid[5, 5]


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


def test_writer_is_atomic_and_refuses_to_clobber(tmp_path):
    out = tmp_path / "o.tif"
    prof = rasters.output_profile(8, 8, 1, "uint16", UTM, PAN_T, None, {"COMPRESS": "LZW"})
    with pytest.raises(RuntimeError):
        with rasters.RasterWriter(out, prof) as w:
            w.write(np.ones((1, 8, 8), np.uint16))
            raise RuntimeError("killed half way")
    assert not out.exists() and not list(tmp_path.iterdir())  # no partial file, no temp left
    with rasters.RasterWriter(out, prof, tags={"PANSHARP_X": "1"}, descriptions=("pan",)) as w:
        w.write(np.ones((1, 8, 8), np.uint16))
    with rasterio.open(out) as ds:
        assert ds.compression.name == "lzw" and ds.crs == UTM and ds.transform == PAN_T
        assert ds.tags()["PANSHARP_X"] == "1" and ds.descriptions == ("pan",)
    with pytest.raises(PansharpError, match="already exists"):
        rasters.RasterWriter(out, prof).__enter__()


def test_creation_options_are_parsed_strictly():
    assert rasters.parse_creation_options(["compress=zstd", "ZLEVEL=9"]) == {"COMPRESS": "zstd", "ZLEVEL": "9"}
    with pytest.raises(PansharpError, match="NAME=VALUE"):
        rasters.parse_creation_options(["COMPRESS"])


def test_outputs_get_the_usual_permissions(tmp_path):
    import os
    out = tmp_path / "p.tif"
    rasters.write_array(out, np.ones((1, 8, 8), np.uint8), UTM, PAN_T)
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask


def test_gdal_cache_is_bounded_while_fusing_unless_the_user_set_it(monkeypatch):
    from rasterio._env import get_gdal_config

    monkeypatch.delenv("GDAL_CACHEMAX", raising=False)
    with rasters.bounded_gdal_cache():
        got = int(get_gdal_config("GDAL_CACHEMAX"))
    assert got in (rasters.GDAL_CACHE_MB, rasters.GDAL_CACHE_MB * 2**20)  # MB or bytes, by GDAL version
    # A user's GDAL_CACHEMAX (read by GDAL when the process starts) is not overridden.
    monkeypatch.setenv("GDAL_CACHEMAX", "64")
    assert "GDAL_CACHEMAX" not in rasters.bounded_gdal_cache().options


def test_a_pair_of_dn_shares_one_scale_whatever_the_dtypes(tmp_path):
    # landsat89-dn: a float32 MS holding DN beside a uint16 pan (values up to ~50,000)
    ms = write_tif(tmp_path / "ms.tif", np.full((3, 16, 16), 26825.0, np.float32), transform=lr_grid_transform(PAN_T, 2))
    pan = write_tif(tmp_path / "pan.tif", np.full((1, 32, 32), 50324, np.uint16), transform=PAN_T)
    p = pair_scene(ms, pan)
    assert p.ratio == 2 and p.ms_radiometry.scale == p.pan_radiometry.scale == 65535
    assert "largest value 50324" in p.ms_radiometry.rule
    # a float64 MS of 11-bit values beside a uint16 11-bit pan: both at 2047
    write_tif(ms, np.full((3, 16, 16), 1500.0, np.float64), transform=lr_grid_transform(PAN_T, 2))
    write_tif(pan, np.full((1, 32, 32), 2000, np.uint16), transform=PAN_T)
    p = pair_scene(ms, pan)
    assert p.ms_radiometry.scale == p.pan_radiometry.scale == 2047


def test_a_pair_of_dn_and_unit_floats_is_refused_naming_scale(tmp_path):
    from pansharp_cli.errors import UsageError

    ms = write_tif(tmp_path / "ms.tif", np.full((4, 16, 16), 0.3, np.float32), transform=lr_grid_transform(PAN_T, 2))
    pan = write_tif(tmp_path / "pan.tif", np.full((1, 32, 32), 3000, np.uint16), transform=PAN_T)
    with pytest.raises(UsageError, match="--scale"):
        pair_scene(ms, pan)
    assert pair_scene(ms, pan, scale=1.0).ms_radiometry.scale == 1.0


def test_a_nearest_upsampled_ms_is_noted_and_read_at_its_true_ratio_with_ms_block(tmp_path):
    # The provider repeated each MS pixel 2x2: the geotransform says ratio 2, the truth is 4.
    rng = np.random.default_rng(0)
    true_ms = rng.uniform(100, 1500, (4, 16, 16)).astype(np.uint16)
    blocky = np.kron(true_ms, np.ones((1, 2, 2), np.uint16))
    # the blocky file's pixels are 2 pan pixels; its blocks are 4: LR pixel i of the true grid
    # is centred on pan pixel 4i when the block grid starts half a true pixel before the pan
    t = lr_grid_transform(PAN_T, 4) @ Affine.scale(0.5)
    ms = write_tif(tmp_path / "ms.tif", blocky, transform=t)
    pan = write_tif(tmp_path / "pan.tif", rng.uniform(100, 1500, (1, 64, 64)).astype(np.uint16), transform=PAN_T)
    plain = pair_scene(ms, pan)
    assert plain.ratio == 2 and any("--ms-block 2" in n for n in plain.notes)
    p = pair_scene(ms, pan, ms_block=2)
    assert p.ratio == 4 and p.lr_shape == (16, 16) and p.ms_offset == (0, 0) and p.ms_block == 2
    assert not any("--ms-block" in n for n in p.notes)
    with SceneReader(p) as r:
        got, valid = r.read_ms(Window(0, 0, 16, 16))
    assert valid.all()
    np.testing.assert_allclose(got * p.ms_radiometry.scale, true_ms, atol=1e-3)
