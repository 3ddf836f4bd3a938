"""Tests of pansharp_cli.pipelines.infer.items: one STAC Item in, its pansharpened Item out."""

from __future__ import annotations

import json
from pathlib import Path

import pystac
import pytest
import rasterio

from pansharp_cli.api import fuse_item, fuse_pair
from pansharp_cli.errors import PansharpError, UsageError
from pansharp_cli.pipelines.infer import Reporter

from conftest import make_pair

TIFF = "image/tiff; application=geotiff"


def _item(folder: Path, id: str = "scene-1", seed: int = 0) -> Path:
    make_pair(folder / id, seed=seed)
    item = {"type": "Feature", "stac_version": "1.1.0", "id": id, "geometry": None,
            "properties": {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": {
                "ms": {"href": f"{id}/ms.tif", "type": TIFF, "roles": ["data"],
                       "eo:bands": [{"name": f"b{i}"} for i in range(4)]},
                "pan": {"href": f"{id}/pan.tif", "type": TIFF, "roles": ["data"],
                        "eo:bands": [{"name": "pan", "common_name": "pan"}]}}}
    p = folder / f"{id}.json"  # named as the copy fuse_item reads: the two must not be confused
    p.write_text(json.dumps(item))
    return p


def test_an_item_file_gives_the_output_named_by_its_id_with_its_item_linking_the_input(tmp_path, validate_stac):
    src = _item(tmp_path / "in")
    out = fuse_item(src, tmp_path / "out", method="hcs")
    assert isinstance(out, pystac.Item) and out.id == "scene-1"
    data = Path(out.assets["data"].get_absolute_href())
    assert data == (tmp_path / "out" / "scene-1.tif").resolve() and data.is_file()
    assert (tmp_path / "out" / "scene-1.json").is_file()
    derived = [Path(ln.get_absolute_href()).resolve() for ln in out.links if ln.rel == "derived_from"]
    assert derived == [src.resolve()]  # the Item it came from, not the copy fuse_item read
    with rasterio.open(data) as ds:
        assert ds.count == 4 and ds.tags()["PANSHARP_METHOD"] == "hcs"
    validate_stac(out.to_dict())  # pystac, offline (conftest)


def test_a_second_call_keeps_the_finished_output_and_other_settings_redo_it(tmp_path):
    src = _item(tmp_path / "in")
    first = fuse_item(src, tmp_path / "out", method="brovey")
    tif, js = tmp_path / "out" / "scene-1.tif", tmp_path / "out" / "scene-1.json"
    stamp = (tif.stat().st_mtime_ns, js.stat().st_mtime_ns)
    again = fuse_item(src, tmp_path / "out", method="brovey")
    assert (tif.stat().st_mtime_ns, js.stat().st_mtime_ns) == stamp and again.to_dict() == first.to_dict()
    other = fuse_item(src, tmp_path / "out", method="hcs")
    assert tif.stat().st_mtime_ns != stamp and other.properties["pansharp:settings"]["method"] == "hcs"


def test_an_item_in_memory_with_absolute_hrefs_and_one_without_a_location(tmp_path):
    src = _item(tmp_path / "in")
    item = pystac.Item.from_file(str(src))
    item.make_asset_hrefs_absolute()
    d = item.to_dict(include_self_link=False)
    out = fuse_item(d, tmp_path / "out", method="interp")
    assert out.id == "scene-1" and not [ln for ln in out.links if ln.rel == "derived_from"]
    relative = json.loads(src.read_text())
    with pytest.raises(PansharpError, match="relative hrefs"):
        fuse_item(relative, tmp_path / "out2", method="interp")


def test_refusals_a_bad_id_options_it_sets_itself_a_missing_file_and_a_foreign_output(tmp_path):
    src = _item(tmp_path / "in")
    with pytest.raises(UsageError, match="output"):
        fuse_item(src, tmp_path / "out", output=tmp_path / "x.tif")
    bad = json.loads(src.read_text()) | {"id": "../escape"}
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(PansharpError, match="id '../escape'"):
        fuse_item(tmp_path / "bad.json", tmp_path / "out")
    with pytest.raises(PansharpError, match="no such file"):
        fuse_item(tmp_path / "missing.json", tmp_path / "out")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "scene-1.tif").write_bytes(b"a user's file")
    with pytest.raises(PansharpError, match="not a pansharp output"):
        fuse_item(src, tmp_path / "out", method="interp", overwrite=True)
    assert (tmp_path / "out" / "scene-1.tif").read_bytes() == b"a user's file"


def test_the_pair_twin_names_the_output_by_the_pair_links_both_files_and_keeps_a_finished_one(tmp_path,
                                                                                           validate_stac):
    ms, pan = make_pair(tmp_path / "delivery-7")
    out = fuse_pair(ms, pan, tmp_path / "out", method="hcs")
    assert out.id == "delivery-7"  # ms.tif: named by its folder, as infer's lists name it
    tif = tmp_path / "out" / "delivery-7.tif"
    assert Path(out.assets["data"].get_absolute_href()) == tif.resolve()
    derived = sorted((ln.title, Path(ln.get_absolute_href()).resolve()) for ln in out.links if ln.rel == "derived_from")
    assert derived == [("input MS", ms.resolve()), ("input pan", pan.resolve())]
    validate_stac(out.to_dict())
    stamp = tif.stat().st_mtime_ns
    said = []

    class Hear(Reporter):
        def info(self, line):
            said.append(line)

    again = fuse_pair(ms, pan, tmp_path / "out", reporter=Hear(), method="hcs")
    assert tif.stat().st_mtime_ns == stamp and again.to_dict() == out.to_dict() and said[0].startswith("delivery-7: kept")
    named = fuse_pair(ms, pan, tmp_path / "out", key="mine", method="hcs")
    assert named.id == "mine" and (tmp_path / "out" / "mine.tif").is_file()
    with pytest.raises(PansharpError, match="output name 'a b'"):
        fuse_pair(ms, pan, tmp_path / "out", key="a b")
