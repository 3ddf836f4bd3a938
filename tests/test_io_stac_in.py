"""io.stac_in: which assets of a STAC Item are the pan and the MS."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pansharp_cli.errors import PansharpError, UsageError
from pansharp_cli.io.stac_in import read_stac_scene

from conftest import make_pair

TIFF = "image/tiff; application=geotiff"


def _item(folder: Path, assets: dict, name: str = "item.json") -> Path:
    item = {"type": "Feature", "stac_version": "1.1.0", "id": "scene-1", "geometry": None, "properties":
            {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": assets}
    p = folder / name
    p.write_text(json.dumps(item))
    return p


def test_pan_and_ms_are_found_by_their_band_lists_and_relative_hrefs_by_the_items_folder(tmp_path):
    ms, pan = make_pair(tmp_path / "data")
    item = _item(tmp_path, {
        "thumb": {"href": "data/ms.tif", "type": TIFF, "roles": ["thumbnail"]},
        "visual": {"href": "data/ms.tif", "type": TIFF, "roles": ["visual"], "eo:bands": [{}, {}, {}]},
        "multi": {"href": "data/ms.tif", "type": TIFF, "roles": ["data"], "eo:bands": [{"name": f"b{i}"} for i in range(4)]},
        "p": {"href": "./data/pan.tif", "type": TIFF, "roles": ["data"], "eo:bands": [{"name": "p", "common_name": "pan"}]},
        "meta": {"href": "data/meta.xml", "type": "application/xml", "roles": ["metadata"]},
    })
    s = read_stac_scene(item)
    assert (s.ms_asset, s.pan_asset) == ("multi", "p")
    assert s.files.ms.resolve() == ms.resolve() and s.files.pan.resolve() == pan.resolve()
    assert [b["name"] for b in s.ms_bands] == ["b0", "b1", "b2", "b3"] and s.files.key == "scene-1"


def test_stac_1_1_bands_keys_and_file_urls_also_name_the_assets(tmp_path):
    ms, pan = make_pair(tmp_path / "d")
    s = read_stac_scene(_item(tmp_path, {"PAN": {"href": pan.resolve().as_uri()},
                                         "MS": {"href": str(ms.resolve()), "bands": [{"name": "a"}, {"name": "b"}]}}))
    assert (s.ms_asset, s.pan_asset) == ("MS", "PAN") and s.files.pan == pan.resolve()
    # no band lists at all: the keys say which (a pan-sharpened product is never the MS)
    s = read_stac_scene(_item(tmp_path, {"pan_analytic": {"href": str(pan)}, "ms_analytic": {"href": str(ms)},
                                         "pan-sharpened": {"href": str(ms)}}))
    assert (s.ms_asset, s.pan_asset) == ("ms_analytic", "pan_analytic")


def test_what_cannot_be_told_apart_is_refused_naming_the_assets_and_the_option(tmp_path):
    ms, pan = make_pair(tmp_path / "d")
    four = [{"name": str(i)} for i in range(4)]
    two_ms = _item(tmp_path, {"pan": {"href": str(pan)}, "a": {"href": str(ms), "eo:bands": four},
                              "b": {"href": str(ms), "eo:bands": four}})
    with pytest.raises(PansharpError, match=r"several assets could be the MS \(a, b\); name one with --ms-asset"):
        read_stac_scene(two_ms)
    assert read_stac_scene(two_ms, ms_asset="b").ms_asset == "b"
    with pytest.raises(UsageError, match=r"--ms-asset 'c': .* has no such asset \(it has pan, a, b\)"):
        read_stac_scene(two_ms, ms_asset="c")
    no_pan = _item(tmp_path, {"a": {"href": str(ms), "eo:bands": four}}, "nopan.json")
    with pytest.raises(PansharpError, match=r"no asset is the pan \(raster assets: a\); name it with --pan-asset"):
        read_stac_scene(no_pan)
    assert read_stac_scene(no_pan, pan=pan).files.pan == pan  # --pan supplies it
    split = _item(tmp_path, {"pan": {"href": str(pan), "eo:bands": [{"common_name": "pan"}]},
                             **{c: {"href": str(ms), "eo:bands": [{"common_name": c}]} for c in ("blue", "green", "red")}},
                  "split.json")
    with pytest.raises(PansharpError, match=r"split over single-band assets \(blue, green, red\).*gdalbuildvrt -separate"):
        read_stac_scene(split)


def test_bad_items_and_missing_files_are_one_line_refusals_naming_the_item(tmp_path):
    ms, pan = make_pair(tmp_path / "d")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(PansharpError, match=r"bad.json: not JSON"):
        read_stac_scene(tmp_path / "bad.json")
    (tmp_path / "fc.json").write_text(json.dumps({"type": "FeatureCollection", "features": []}))
    with pytest.raises(PansharpError, match=r"fc.json: not a STAC Item"):
        read_stac_scene(tmp_path / "fc.json")
    gone = _item(tmp_path, {"pan": {"href": "nowhere/pan.tif"}, "ms": {"href": str(ms), "eo:bands": [{}, {}]}}, "gone.json")
    with pytest.raises(PansharpError, match=r"gone.json: asset 'pan': .*nowhere/pan.tif: no such file"):
        read_stac_scene(gone)
    ftp = _item(tmp_path, {"pan": {"href": "ftp://host/pan.tif"}, "ms": {"href": str(ms), "eo:bands": [{}, {}]}}, "ftp.json")
    with pytest.raises(PansharpError, match=r"unsupported scheme 'ftp'"):
        read_stac_scene(ftp)
