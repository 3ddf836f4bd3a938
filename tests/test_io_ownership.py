"""Tests of pansharp_cli.io.ownership: what marks pansharp's outputs, so that --overwrite
replaces those and refuses a user's file."""

import json

import numpy as np
import pytest

from pansharp_cli.errors import UsageError
from pansharp_cli.io import ownership
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare
from pansharp_cli.experiments.synthetic import write_synthetic_scene

from conftest import write_tif


def test_a_marked_png_stays_a_valid_png_and_says_who_made_it(tmp_path):
    from imageio.v3 import imread, imwrite

    img = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    data = imwrite("<bytes>", img, extension=".png")
    marked = ownership.mark_png(data, ownership.software())
    (tmp_path / "m.png").write_bytes(marked)
    (tmp_path / "u.png").write_bytes(data)
    assert np.array_equal(imread(tmp_path / "m.png"), img)  # the chunk's CRC is right, or decoders refuse it
    assert ownership.png_software(tmp_path / "m.png") == ownership.software()
    assert ownership.is_pansharp_png(tmp_path / "m.png") and not ownership.is_pansharp_png(tmp_path / "u.png")
    (tmp_path / "t.png").write_text("not a png")
    assert ownership.png_software(tmp_path / "t.png") is None
    with pytest.raises(ValueError):
        ownership.mark_png(b"GIF89a", "x")


def test_check_replaceable_refuses_only_a_file_pansharp_did_not_write(tmp_path):
    users = write_tif(tmp_path / "u.tif", np.ones((1, 4, 4), np.uint16))
    ours = write_tif(tmp_path / "o.tif", np.ones((1, 4, 4), np.uint16))
    import rasterio

    with rasterio.open(ours, "r+") as ds:
        ds.update_tags(PANSHARP_METHOD="hcs")
    ownership.check_replaceable(ours, True, "geotiff", "-o")
    ownership.check_replaceable(users, False, "geotiff", "-o")  # without --overwrite: the caller's refusal
    ownership.check_replaceable(tmp_path / "missing.tif", True, "geotiff", "-o")
    with pytest.raises(UsageError, match=r"-o .*u.tif: exists and is not a file infer wrote"):
        ownership.check_replaceable(users, True, "geotiff", "-o")
    (tmp_path / "i.json").write_text(json.dumps({"type": "Feature", "properties": {"processing:software":
                                                                                    {"pansharp": "0.1.0"}}}))
    (tmp_path / "x.json").write_text(json.dumps({"type": "Feature", "properties": {}}))
    ownership.check_replaceable(tmp_path / "i.json", True, "item", "--stac")
    with pytest.raises(UsageError, match="--stac"):
        ownership.check_replaceable(tmp_path / "x.json", True, "item", "--stac")


def test_foreign_files_of_a_prepare_folder_are_what_its_manifest_does_not_list(tmp_path):
    for k in range(2):
        write_synthetic_scene(tmp_path / "src", size=64, seed=k, key=f"t{k}")
    out = tmp_path / "tiles"
    prepare(tmp_path / "src", out, PrepareOptions(size=32))
    assert ownership.foreign_files(out, "manifest.json") == []
    ownership.check_prepare_folder(out, "manifest.json")
    (out / "notes.txt").write_text("mine")
    (out / "t0" / "look.png").write_bytes(b"x")
    (out / "mine" / "deep").mkdir(parents=True)
    (out / "mine" / "deep" / "a.csv").write_text("1")
    assert ownership.foreign_files(out, "manifest.json") == ["mine", "notes.txt", "t0/look.png"]
    with pytest.raises(UsageError, match=r"OUT .*tiles: holds files pansharp prepare did not write \(mine, notes.txt, "
                                         r"t0/look.png\)"):
        ownership.check_prepare_folder(out, "manifest.json")
