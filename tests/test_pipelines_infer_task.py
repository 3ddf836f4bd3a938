"""Tests of pansharp_cli.pipelines.infer.task: the stactask Task, a payload of Items in and out."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import rasterio

pytest.importorskip("stactask", reason="stactask is the optional extra stac-task (installed by the test extra)")
from stactask.exceptions import FailedValidation  # noqa: E402

from pansharp_cli.pipelines.infer.task import PansharpTask  # noqa: E402

TIFF = "image/tiff; application=geotiff"
SCENES = ("osman-urban", "landsat89-dn", "landsat8-reflectance")


def _item(folder: Path, key: str) -> dict:
    """A hand-made Item over a shared pair: the MS with its bands, the pan named by common_name."""
    with rasterio.open(folder / "ms.tif") as ds:
        bands = ds.count
    return {"type": "Feature", "stac_version": "1.1.0", "id": key, "geometry": None,
            "properties": {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": {
                "ms": {"href": str(folder / "ms.tif"), "type": TIFF, "roles": ["data"],
                       "eo:bands": [{"name": f"b{i + 1}"} for i in range(bands)]},
                "pan": {"href": (folder / "pan.tif").as_uri(), "type": TIFF, "roles": ["data"],
                        "eo:bands": [{"name": "pan", "common_name": "pan"}]}}}


def _payload(items: list[dict], **params) -> dict:
    return {"type": "FeatureCollection", "id": "pansharp-test", "features": items,
            "process": [{"tasks": {"pansharp": params}}]}


def test_a_payload_of_three_shared_items_runs_end_to_end_from_the_command_line(shared_data, tmp_path,
                                                                               validate_stac):
    exe = shutil.which("pansharp-stac-task", path=str(Path(sys.executable).parent))
    assert exe, "the pansharp-stac-task console script (pyproject [project.scripts])"
    payload = _payload([_item(shared_data / k, k) for k in SCENES], method="mtf-glp-hpm", threads=1,
                       output_dir=str(tmp_path / "fused"))
    (tmp_path / "payload.json").write_text(json.dumps(payload))
    r = subprocess.run([exe, "run", str(tmp_path / "payload.json"), "--local", "--workdir", str(tmp_path / "work")],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads((tmp_path / "work" / "output-payload.json").read_text())
    assert [f["id"] for f in out["features"]] == list(SCENES)
    for f in out["features"]:
        validate_stac(f)
        data = Path(f["assets"]["data"]["href"])
        assert data == tmp_path / "fused" / f"{f['id']}.tif" and data.is_file()
        assert f["assets"]["data"]["type"].startswith("image/tiff; application=geotiff; profile=cloud-optimized")
        with rasterio.open(data) as ds:
            assert ds.tags()["PANSHARP_METHOD"] == "mtf-glp-hpm" and ds.tags()["PANSHARP_THREADS"] == "1 (--threads)"
        assert f["properties"]["pansharp:settings"]["method"] == "mtf-glp-hpm"


def test_validate_refuses_no_item_an_item_without_a_pan_and_an_unknown_parameter(tmp_path):
    from conftest import make_pair

    ms, pan = make_pair(tmp_path / "a")
    good = {"type": "Feature", "stac_version": "1.1.0", "id": "a", "geometry": None,
            "properties": {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": {
                "ms": {"href": str(ms), "type": TIFF, "roles": ["data"], "eo:bands": [{}, {}, {}, {}]},
                "pan": {"href": str(pan), "type": TIFF, "roles": ["data"], "eo:bands": [{"common_name": "pan"}]}}}
    assert PansharpTask(_payload([good], method="hcs"), workdir=tmp_path / "w").validate()
    no_pan = json.loads(json.dumps(good))
    del no_pan["assets"]["pan"]
    with pytest.raises(FailedValidation, match="Item 'a'.*pan"):
        PansharpTask(_payload([no_pan]), workdir=tmp_path / "w")
    with pytest.raises(FailedValidation, match="no Item"):
        PansharpTask(_payload([]), workdir=tmp_path / "w")
    with pytest.raises(FailedValidation, match="parameters methd: not options of pansharp infer"):
        PansharpTask(_payload([good], methd="hcs"), workdir=tmp_path / "w")


def test_the_handler_fuses_in_process_and_a_rerun_keeps_what_is_done(tmp_path):
    from conftest import make_pair

    items = []
    for k in ("s1", "s2"):
        ms, pan = make_pair(tmp_path / k, seed=len(items))
        items.append({"type": "Feature", "stac_version": "1.1.0", "id": k, "geometry": None,
                      "properties": {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": {
                          "ms": {"href": str(ms), "type": TIFF, "roles": ["data"], "eo:bands": [{}, {}, {}, {}]},
                          "pan": {"href": str(pan), "type": TIFF, "roles": ["data"],
                                  "eo:bands": [{"common_name": "pan"}]}}})
    payload = _payload(items, method="brovey", cog=False, output_dir=str(tmp_path / "out"))
    first = PansharpTask.handler(json.loads(json.dumps(payload)), upload=False)
    stamps = {k: (tmp_path / "out" / f"{k}.tif").stat().st_mtime_ns for k in ("s1", "s2")}
    again = PansharpTask.handler(json.loads(json.dumps(payload)), upload=False)
    assert [f["id"] for f in first["features"]] == ["s1", "s2"] and first["features"] == again["features"]
    assert {k: (tmp_path / "out" / f"{k}.tif").stat().st_mtime_ns for k in ("s1", "s2")} == stamps
