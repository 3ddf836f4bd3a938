"""Tests of pansharp_cli.io.layouts: SpaceNet folder conventions."""

import json

import numpy as np
import pytest

from pansharp_cli.io import layouts
from pansharp_cli.errors import PansharpError

from conftest import write_tif


def _touch(path, bands=1):
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_tif(path, np.zeros((bands, 8, 8), np.uint8), crs=None)


def test_classic_layout_with_aliases(tmp_path):
    _touch(tmp_path / "PAN" / "PAN_k1.tif")
    _touch(tmp_path / "MUL" / "MUL_k1.tif", 4)
    _touch(tmp_path / "Pan-Sharpen" / "Pan-Sharpen_k1.tif", 4)
    _touch(tmp_path / "PAN" / "PAN_k2.tif")
    scenes = layouts.find_scenes(tmp_path)
    assert [s.key for s in scenes] == ["k1", "k2"]
    assert scenes[0].ms.name == "MUL_k1.tif" and scenes[0].ref.name == "Pan-Sharpen_k1.tif"
    assert scenes[1].ms is None and scenes[1].ref is None


def test_one_folder_per_tile_layout(tmp_path):
    for k in ("a", "b"):
        _touch(tmp_path / k / "PAN.tif")
        _touch(tmp_path / k / "MS.tif", 4)
        _touch(tmp_path / k / "PS-RGBNIR.tif", 4)
    scenes = layouts.find_scenes(tmp_path)
    assert [s.key for s in scenes] == ["a", "b"] and scenes[0].ref.name == "PS-RGBNIR.tif"
    assert layouts.find_scenes(tmp_path / "a")[0].key == "a"  # SRC may be the tile itself


def test_find_pan_for_each_convention(tmp_path):
    ms = _touch(tmp_path / "MS" / "MS_key7.tif", 4)
    pan = _touch(tmp_path / "PAN" / "PAN_key7.tif")
    assert layouts.find_pan_for(ms) == pan
    t_ms, t_pan = _touch(tmp_path / "t" / "MS.tif", 4), _touch(tmp_path / "t" / "PAN.tif")
    assert layouts.find_pan_for(t_ms) == t_pan
    n_ms, n_pan = _touch(tmp_path / "n" / "scene_ms.tif", 4), _touch(tmp_path / "n" / "scene_pan.tif")
    assert layouts.find_pan_for(n_ms) == n_pan
    lone = _touch(tmp_path / "lone" / "image.tif", 4)
    with pytest.raises(PansharpError, match="pass --pan"):
        layouts.find_pan_for(lone)


def test_resolve_scene_reports_reference_beside_prepare_tiles(tmp_path):
    _touch(tmp_path / "k" / "lrms.tif", 4)
    _touch(tmp_path / "k" / "pan.tif")
    _touch(tmp_path / "k" / "ref.tif", 4)
    s = layouts.resolve_scene(tmp_path / "k", None)
    assert s.ms.name == "lrms.tif" and s.pan.name == "pan.tif" and s.ref.name == "ref.tif"
    assert layouts.resolve_scene(tmp_path / "k" / "lrms.tif", None).ref.name == "ref.tif"


def test_unrecognised_folders_are_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(PansharpError, match="no SpaceNet-style tiles"):
        layouts.find_scenes(tmp_path / "empty")
    with pytest.raises(PansharpError, match="no such folder"):
        layouts.find_scenes(tmp_path / "nope")


def test_shared_spacenet_subset_layout(shared_data):
    scenes = layouts.find_scenes(shared_data / "spacenet4-subset")
    assert len(scenes) == 15
    assert all(s.pan is not None and s.ref is not None and s.ms is None for s in scenes)


def test_split_from_fraction_is_seeded_and_from_file_is_exact(tmp_path):
    keys = [f"k{i}" for i in range(20)]
    a, _ = layouts.make_split(keys, None, 0.1, seed=1)
    b, _ = layouts.make_split(list(reversed(keys)), None, 0.1, seed=1)
    assert a == b and sum(v == "test" for v in a.values()) == 2
    assert "test" in layouts.make_split(["x", "y"], None, 0.1, 0)[0].values()  # at least one test key
    f = tmp_path / "split.json"
    f.write_text(json.dumps({"train": ["k1"], "test": ["k2", "zz"]}))
    s, warnings = layouts.make_split(["k1", "k2", "k3"], f, 0.1, 0)
    assert s == {"k1": "train", "k2": "test", "k3": "unassigned"} and len(warnings) == 2
    f.write_text("{not json")
    with pytest.raises(PansharpError, match="not valid JSON"):
        layouts.make_split(keys, f, 0.1, 0)
