"""Tests of pansharp_cli.physics.sensors: the presets, and the platform a file's metadata names."""

from pathlib import Path

import numpy as np
import pytest

from pansharp_cli.physics import sensors


def test_generic_preset_serves_any_band_count():
    g = sensors.SENSORS[sensors.GENERIC]
    assert g.gains_for(3) == (0.3,) * 3 and g.gains_for(8) == (0.3,) * 8 and g.pan_gain == 0.15
    assert sensors.SENSORS["QB"].gains_for(8) is None and sensors.SENSORS["QB"].gains_for(4)[3] == 0.22


@pytest.mark.parametrize("value, key", [("WV02", "WV2"), ("WorldView-2", "WV2"), ("worldview_3", "WV3"),
                                         ("QB02", "QB"), ("GE01", "GE1"), ("PHR1A", "Pleiades"),
                                         ("IKONOS-2", "IKONOS"), ("LANDSAT_8", None)])
def test_platform_names_are_normalised(value, key):
    found = sensors.recognise_tags({"": {"SATELLITEID": value}}, Path("ms.tif"))
    assert found is not None and found.sensor == key and found.value == value
    assert found.describe() == f"SATELLITEID={value!r} in ms.tif"


def test_the_imagery_domain_comes_first_and_other_tags_are_ignored():
    doms = {"": {"SENSOR": "QB02", "PANSHARP_MTF": '{"sensor": "WV3"}'}, "IMAGERY": {"SATELLITEID": "WV03"}}
    assert sensors.recognise_tags(doms, Path("x.tif")).sensor == "WV3"
    assert sensors.recognise_tags({"": {"PANSHARP_MTF": '{"sensor": "WV3"}', "NBITS": "11"}}, Path("x")) is None
    assert sensors.recognise_tags({"IMD": {"IMAGE_1.satId": "QB02"}}, Path("x")).tag == "IMD:IMAGE_1.SATID"


def test_a_geotiff_naming_its_satellite_is_recognised_by_its_tags(tmp_path):
    import rasterio

    from conftest import write_tif

    ms = write_tif(tmp_path / "ms.tif", np.ones((4, 8, 8), np.uint16))
    pan = write_tif(tmp_path / "pan.tif", np.ones((1, 32, 32), np.uint16))
    assert sensors.recognise(ms, pan) is None
    with rasterio.open(pan, "r+") as ds:
        ds.update_tags(SATELLITEID="GE01")
    found = sensors.recognise(ms, pan)
    assert (found.sensor, found.path, found.tag) == ("GE1", pan, "SATELLITEID")


def test_a_file_without_georeferencing_is_read_for_its_tags_without_a_python_warning(tmp_path):
    # The tool says "not georeferenced" in its own note; rasterio's NotGeoreferencedWarning
    # (two lines of Python on stderr) used to leak from here on every such pair.
    import warnings

    from conftest import write_tif

    ms = write_tif(tmp_path / "ms.tif", np.ones((4, 8, 8), np.uint16), crs=None)
    pan = write_tif(tmp_path / "pan.tif", np.ones((1, 32, 32), np.uint16), crs=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert sensors.recognise(ms, pan) is None
