"""Tests of pansharp_cli.io.writing."""


import numpy as np
import pytest
import rasterio

from pansharp_cli.io import writing
from pansharp_cli.errors import PansharpError


from conftest import PAN_T, UTM


def test_writer_is_atomic_and_refuses_to_clobber(tmp_path):
    out = tmp_path / "o.tif"
    prof = writing.output_profile(8, 8, 1, "uint16", UTM, PAN_T, None, {"COMPRESS": "LZW"})
    with pytest.raises(RuntimeError):
        with writing.RasterWriter(out, prof) as w:
            w.write(np.ones((1, 8, 8), np.uint16))
            raise RuntimeError("killed half way")
    assert not out.exists() and not list(tmp_path.iterdir())  # no partial file, no temp left
    with writing.RasterWriter(out, prof, tags={"PANSHARP_X": "1"}, descriptions=("pan",)) as w:
        w.write(np.ones((1, 8, 8), np.uint16))
    with rasterio.open(out) as ds:
        assert ds.compression.name == "lzw" and ds.crs == UTM and ds.transform == PAN_T
        assert ds.tags()["PANSHARP_X"] == "1" and ds.descriptions == ("pan",)
    with pytest.raises(PansharpError, match="already exists"):
        writing.RasterWriter(out, prof).__enter__()


def test_creation_options_are_parsed_strictly():
    assert writing.parse_creation_options(["compress=zstd", "ZLEVEL=9"]) == {"COMPRESS": "zstd", "ZLEVEL": "9"}
    with pytest.raises(PansharpError, match=r"--co COMPRESS: a creation option is NAME=VALUE"):
        writing.parse_creation_options(["COMPRESS"])


def test_outputs_get_the_usual_permissions(tmp_path):
    import os
    out = tmp_path / "p.tif"
    writing.write_array(out, np.ones((1, 8, 8), np.uint8), UTM, PAN_T)
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask


def test_deflate_is_written_at_the_fast_level_unless_a_level_is_named(tmp_path):
    # Level 1 by default (GDAL's is 6): lossless either way, the same pixels back; a named
    # ZLEVEL wins, and another compression gets no DEFLATE level.
    rng = np.random.default_rng(0)
    arr = (rng.random((2, 512, 512)) * 300 + np.arange(512)[None, None, :] * 3).astype(np.uint16)
    sizes = {}
    for name, co in (("default", None), ("six", {"ZLEVEL": "6"})):
        prof = writing.output_profile(512, 512, 2, "uint16", UTM, PAN_T, None, co)
        assert prof["compress"] == "DEFLATE" and prof["zlevel"] == ("1" if co is None else "6")
        writing.write_array(tmp_path / f"{name}.tif", arr, UTM, PAN_T, creation_options=co)
        with rasterio.open(tmp_path / f"{name}.tif") as ds:
            np.testing.assert_array_equal(ds.read(), arr)
        sizes[name] = (tmp_path / f"{name}.tif").stat().st_size
    assert sizes["default"] != sizes["six"]  # the level reached GDAL
    assert "zlevel" not in writing.output_profile(512, 512, 1, "uint16", UTM, PAN_T, None, {"COMPRESS": "LZW"})


def test_threaded_compression_is_asked_for_only_and_the_bytes_do_not_depend_on_it(tmp_path):
    # No NUM_THREADS by default (it grew the peak RSS with the scene, io/writing.py); named, it
    # reaches GDAL and the file is the same.
    assert "num_threads" not in writing.output_profile(512, 512, 2, "uint16", UTM, PAN_T, None)
    assert writing.output_profile(512, 512, 2, "uint16", UTM, PAN_T, None, {"NUM_THREADS": "4"})["num_threads"] == "4"
    rng = np.random.default_rng(1)
    arr = (rng.random((2, 512, 512)) * 300 + np.arange(512)[None, None, :] * 3).astype(np.uint16)
    for n in ("1", "4"):
        writing.write_array(tmp_path / f"{n}.tif", arr, UTM, PAN_T, creation_options={"NUM_THREADS": n})
    with rasterio.open(tmp_path / "4.tif") as b:
        np.testing.assert_array_equal(b.read(), arr)
    assert (tmp_path / "1.tif").read_bytes() == (tmp_path / "4.tif").read_bytes()


def test_four_byte_bands_are_written_as_bands_not_rgba(tmp_path):
    """GDAL writes 3 or 4 Byte bands as RGB(A) by default, its 4th band an alpha mask that
    readers apply to the other three (NIR would hide the image): outputs are MINISBLACK."""
    out = tmp_path / "o.tif"
    writing.write_array(out, np.full((4, 8, 8), 7, np.uint8), UTM, PAN_T)
    with rasterio.open(out) as ds:
        assert "alpha" not in [c.name for c in ds.colorinterp] and ds.dataset_mask().all()
    writing.write_array(tmp_path / "rgb.tif", np.full((4, 8, 8), 7, np.uint8), UTM, PAN_T,
                        creation_options={"PHOTOMETRIC": "RGB", "ALPHA": "YES"})  # --co still chooses
    with rasterio.open(tmp_path / "rgb.tif") as ds:
        assert ds.colorinterp[3].name == "alpha"
