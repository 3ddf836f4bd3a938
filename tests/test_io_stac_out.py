"""io.stac_out and ``infer --stac``: the Item beside an output, validated offline, and STAC in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio
from typer.testing import CliRunner

from pansharp_cli.cli import app

from conftest import make_pair

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "stac" / "landsat8-reflectance.json"
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _href(item_path: Path, href: str) -> Path:
    return (item_path.parent / href).resolve()


@pytest.mark.realdata
def test_a_stac_item_of_a_real_pair_fuses_into_an_output_and_an_item_that_validates(tmp_path, shared_data, validate_stac):
    """The issue's round trip: the example Item of ../shared/data's Landsat-8 pair in, an Item out."""
    validate_stac(json.loads(EXAMPLE.read_text()))  # the input is itself a valid Item
    out = tmp_path / "l8.tif"
    r = run("infer", EXAMPLE, "-o", out, "--stac", "--preview", tmp_path / "l8.png", "--method", "hcs", "--json")
    assert r.exit_code == 0, r.stderr
    assert "the MS is its asset 'ms', the pan its asset 'pan'" in r.stderr
    item_path = tmp_path / "l8.json"
    assert json.loads(r.stdout)["item"] == str(item_path)
    item = json.loads(item_path.read_text())
    schemas = validate_stac(item)
    assert any("processing/v1.2.0" in s for s in schemas) and any("projection/v2.0.0" in s for s in schemas)
    p = item["properties"]
    assert "the classical method 'hcs' at ratio 2" in p["processing:lineage"] and "pan SRF average" in p["processing:lineage"]
    assert p["pansharp:settings"]["method"] == "hcs" and p["pansharp:settings"]["options"]["hcs_mode"] == "smart"
    assert p["processing:software"] == {"pansharp": p["pansharp:settings"]["version"]}
    assert (p["start_datetime"], p["platform"]) == ("2013-02-11T00:00:00Z", "landsat-8")  # carried from the input
    with rasterio.open(out) as ds:
        assert p["proj:code"] == "EPSG:32630" and p["proj:shape"] == [ds.height, ds.width]
        assert p["proj:transform"] == pytest.approx(list(ds.transform)[:6])
        assert p["gsd"] == pytest.approx(abs(ds.transform.a), abs=1e-4)
        nodata = ds.nodata
    w, s, e, n = item["bbox"]
    assert -1.72 < w < e < -1.56 and 42.77 < s < n < 42.86  # the pan's footprint (`pansharp info`)
    data = item["assets"]["data"]
    assert _href(item_path, data["href"]) == out.resolve() and data["roles"] == ["data"]
    assert [b["name"] for b in data["eo:bands"]] == ["band1", "band2", "band3", "band4"]
    assert {b["data_type"] for b in data["raster:bands"]} == {"float32"} and data["raster:bands"][0]["nodata"] == nodata
    assert _href(item_path, item["assets"]["thumbnail"]["href"]) == (tmp_path / "l8.png").resolve()
    (link,) = [x for x in item["links"] if x["rel"] == "derived_from"]
    assert _href(item_path, link["href"]) == EXAMPLE.resolve()
    # the Item is not overwritten without --overwrite, and refused before any fusing
    out.unlink()
    r = run("infer", EXAMPLE, "-o", out, "--stac", "--method", "hcs")
    assert r.exit_code == 1 and "l8.json: already exists (pass --overwrite" in r.stderr and not out.exists()


def test_an_adapted_output_records_its_adaptation_and_an_ungeoreferenced_one_a_null_geometry(tmp_path, validate_stac):
    ms, pan = make_pair(tmp_path / "s", georef=False)
    out = tmp_path / "a.tif"
    r = run("infer", ms, "--pan", pan, "-o", out, "--adapt", "--adapt-steps", "2", "--adapt-tile", "32", "--seed", "3",
            "--stac", "-q", "--device", "cpu")
    assert r.exit_code == 0, r.stderr
    item = json.loads((tmp_path / "a.json").read_text())
    validate_stac(item)
    assert item["geometry"] is None and "bbox" not in item and item["properties"]["proj:code"] is None
    s = item["properties"]["pansharp:settings"]
    assert s["method"] == "adapt" and s["adaptation"]["steps"] == 2 and s["adaptation"]["seed"] == 3
    assert "adapted 2 steps" in item["properties"]["processing:lineage"] and "seed 3" in item["properties"]["processing:lineage"]
    assert item["properties"]["datetime"]  # no acquisition time anywhere: the time of fusing, said in a note
    links = {Path(x["href"]).name for x in item["links"] if x["rel"] == "derived_from"}
    assert links == {"ms.tif", "pan.tif"}


def test_the_validator_used_here_can_fail(validate_stac):
    from pystac.errors import STACValidationError

    bad = json.loads(EXAMPLE.read_text())
    bad["properties"]["proj:code"] = 32630  # a number where the projection extension wants a string
    with pytest.raises(STACValidationError):
        validate_stac(bad)


def test_stac_refusals_and_a_batch_that_writes_an_item_missing_beside_a_finished_output(tmp_path, synthetic_root):
    ms, pan = make_pair(tmp_path / "s")
    item = tmp_path / "it.json"
    item.write_text(json.dumps({"type": "Feature", "stac_version": "1.1.0", "id": "x", "geometry": None,
                                "properties": {"datetime": "2024-01-01T00:00:00Z"}, "links": [],
                                "assets": {"pan": {"href": str(pan), "eo:bands": [{"common_name": "pan"}]},
                                           "ms": {"href": str(ms), "eo:bands": [{}, {}, {}, {}]}}}))
    r = run("infer", item, "-o", tmp_path / "it.tif", "--stac", "--method", "hcs")  # it.json would replace the input
    assert r.exit_code == 2 and "is the input" in r.stderr and not (tmp_path / "it.tif").exists()
    r = run("infer", ms, "--pan", pan, "-o", tmp_path / "o.tif", "--ms-asset", "ms")
    assert r.exit_code == 2 and "--ms-asset: only when SCENE is a STAC Item" in r.stderr
    out = tmp_path / "fused"
    assert run("infer", synthetic_root, "-o", out, "--method", "hcs", "--stac", "-q").exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == ["tileA.json", "tileA.tif", "tileB.json", "tileB.tif"]
    (out / "tileB.json").unlink()
    r = run("infer", synthetic_root, "-o", out, "--method", "hcs", "--stac", "--json", "-q")
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["status"] for x in lines] == ["skipped", "skipped"] and "its STAC Item written" in lines[1]["reason"]
    assert json.loads((out / "tileB.json").read_text())["assets"]["data"]["href"] == "tileB.tif"


def test_an_item_whose_assets_are_on_a_web_server_fuses_through_gdal(tmp_path, http_folder, validate_stac):
    www, url = http_folder
    make_pair(www)
    item = tmp_path / "remote.json"
    item.write_text(json.dumps({"type": "Feature", "stac_version": "1.1.0", "id": "r", "geometry": None,
                                "properties": {"datetime": "2024-01-01T00:00:00Z"}, "links": [],
                                "assets": {"pan": {"href": f"{url}/pan.tif", "type": "image/tiff; application=geotiff"},
                                           "ms": {"href": f"{url}/ms.tif", "type": "image/tiff; application=geotiff",
                                                  "eo:bands": [{"name": c} for c in ("blue", "green", "red", "nir")]}}}))
    out = tmp_path / "r.tif"
    r = run("infer", item, "-o", out, "--method", "hcs", "--stac", "--cog", "--preview", tmp_path / "r.png", "-q")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds, rasterio.open(www / "pan.tif") as p:
        tags = ds.tags()
        assert ds.shape == p.shape and np.isfinite(ds.read()).all()
    assert tags["PANSHARP_MS"].startswith("/vsicurl?url=http") and tags["PANSHARP_MS_FINGERPRINT"].startswith("gdal1:")
    it = json.loads((tmp_path / "r.json").read_text())
    validate_stac(it)
    assert [b.get("common_name") for b in it["assets"]["data"]["eo:bands"]] == ["blue", "green", "red", "nir"]
    assert it["assets"]["data"]["type"] == "image/tiff; application=geotiff; profile=cloud-optimized"
    assert it["properties"]["datetime"] == "2024-01-01T00:00:00Z"


def test_info_reads_a_stac_item_and_score_finds_the_remote_inputs_an_output_names(tmp_path, http_folder):
    www, url = http_folder
    make_pair(www)
    item = tmp_path / "remote.json"
    item.write_text(json.dumps({"type": "Feature", "stac_version": "1.1.0", "id": "r", "geometry": None,
                                "properties": {"datetime": "2024-01-01T00:00:00Z"}, "links": [],
                                "assets": {"pan": {"href": f"{url}/pan.tif"},
                                           "ms": {"href": f"{url}/ms.tif", "eo:bands": [{}, {}, {}, {}]}}}))
    r = run("info", item, "--json")
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["pairing"]["ratio"] == 4 and rep["ms"]["path"].startswith("/vsicurl?url=http")
    assert run("info", item, "--ms-asset", "nope").exit_code == 2
    out = tmp_path / "r.tif"
    assert run("infer", item, "-o", out, "--method", "gs", "-q").exit_code == 0
    r = run("score", out, "--format", "json")  # the inputs from the output's tags, read over HTTP again
    assert r.exit_code == 0, r.stderr
    rec = json.loads(r.stdout)  # one JSON record a line
    assert 0 < rec["qnr"] <= 1 and 0 < rec["hqnr"] <= 1


def test_a_list_of_stac_items_fuses_each_and_links_each_output_item_to_its_input_item(tmp_path, validate_stac):
    lines = []
    for k in (1, 2):
        ms, pan = make_pair(tmp_path / f"s{k}", seed=k)
        item = tmp_path / f"scene{k}.json"
        item.write_text(json.dumps({"type": "Feature", "stac_version": "1.1.0", "id": f"s{k}", "geometry": None,
                                    "properties": {"datetime": f"2024-01-0{k}T00:00:00Z"}, "links": [],
                                    "assets": {"pan": {"href": f"s{k}/pan.tif"},
                                               "ms": {"href": f"s{k}/ms.tif", "eo:bands": [{}, {}, {}, {}]}}}))
        lines.append(item.name)
    (tmp_path / "items.txt").write_text("\n".join(lines) + "\n")
    r = run("infer", tmp_path / "items.txt", "-o", tmp_path / "out", "--method", "hcs", "--stac", "--json", "-q")
    assert r.exit_code == 0, r.stderr
    assert [json.loads(x)["status"] for x in r.stdout.splitlines()] == ["ok", "ok"]
    for k in (1, 2):
        it = json.loads((tmp_path / "out" / f"scene{k}.json").read_text())
        validate_stac(it)
        (link,) = [x for x in it["links"] if x["rel"] == "derived_from"]
        assert _href(tmp_path / "out" / "x.json", link["href"]) == (tmp_path / f"scene{k}.json").resolve()
        assert it["properties"]["datetime"] == f"2024-01-0{k}T00:00:00Z"


def test_a_pan_given_beside_an_item_is_linked_beside_it(tmp_path, validate_stac):
    ms, pan = make_pair(tmp_path / "s")
    item = tmp_path / "ms-only.json"
    item.write_text(json.dumps({"type": "Feature", "stac_version": "1.1.0", "id": "m", "geometry": None,
                                "properties": {"datetime": "2024-01-01T00:00:00Z"}, "links": [],
                                "assets": {"ms": {"href": "s/ms.tif", "eo:bands": [{}, {}, {}, {}]}}}))
    r = run("infer", item, "--pan", pan, "-o", tmp_path / "o.tif", "--method", "hcs", "--stac", "-q")
    assert r.exit_code == 0, r.stderr
    it = json.loads((tmp_path / "o.json").read_text())
    validate_stac(it)
    links = {(x["title"], _href(tmp_path / "o.json", x["href"])) for x in it["links"] if x["rel"] == "derived_from"}
    assert links == {("input STAC Item", item.resolve()), ("input pan", pan.resolve())}


def test_the_item_is_made_from_the_staged_output_before_it_is_renamed(tmp_path):
    """stage_item reads a temporary of the output and writes the Item to a temporary beside its
    path, naming the output as it will be: fuse_files renames both only once both are made."""
    import shutil

    from pansharp_cli.io.stac_out import item_path_for, stage_item

    ms, pan = make_pair(tmp_path / "s", size=64)
    made = tmp_path / "made.tif"
    assert runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(made), "--method", "gs", "-q"]).exit_code == 0
    out = tmp_path / "out.tif"
    staged = tmp_path / ".out.tif~staged.tmp.tif"
    shutil.copy(made, staged)
    path, tmp, _ = stage_item(out, staged)
    assert path == item_path_for(out) and not path.exists() and tmp.is_file() and tmp.parent == path.parent
    item = json.loads(tmp.read_text())
    assert item["id"] == "out" and item["assets"]["data"]["href"] == "out.tif"
    with rasterio.open(made) as ds:
        assert item["properties"]["proj:shape"] == [ds.height, ds.width]
