"""The shipped models in models/ (loaded as safetensors + JSON) and the default-model path."""

import json

import numpy as np
import pytest
import rasterio
from rasterio.windows import Window
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.pipelines.infer import fuse_scene
from pansharp_cli.methods.fusers import ModelFuser, fuse_whole
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.io.pairing import SceneReader, pair_scene
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare
from pansharp_cli.learn.weights import DEFAULT_MODEL_NAME, MODELS_DIR, default_model, load_model

SHIPPED = sorted(MODELS_DIR.glob("*.safetensors"))


def test_models_are_shipped_with_a_card_each():
    assert SHIPPED and (MODELS_DIR / f"{DEFAULT_MODEL_NAME}.safetensors") in SHIPPED
    kinds = set()
    for w in SHIPPED:
        model, info = load_model(w)
        cfg = model.config
        assert info["kind"] == "weights" and (cfg.bands, cfg.ratio) in {(4, 4), (8, 4), (4, 2), (3, 2)}
        card = w.with_suffix(".md").read_text()
        assert w.name in card and "Bands, in this order:" in card and "## Reproduce" in card
        assert cfg.bands != 4 or cfg.ratio != 4 or "blue, green, red, NIR" in card
        assert f"\"highpass\": {cfg.highpass}" in card or f"'highpass': {cfg.highpass}" in card
        if w.stem.startswith("base-"):  # a base model of --adapt: one of its kind, and it says what it buys
            assert (cfg.bands, cfg.ratio) not in kinds and "## What it buys" in card and "## Limits" in card
            kinds.add((cfg.bands, cfg.ratio))


def test_default_model_resolves(monkeypatch):
    monkeypatch.delenv("PANSHARP_DEFAULT_MODEL", raising=False)
    assert default_model() == MODELS_DIR / f"{DEFAULT_MODEL_NAME}.safetensors"


def test_default_model_is_found_where_a_wheel_installs_it(monkeypatch, tmp_path):
    import shutil
    import sys

    from pansharp_cli import installed

    from pansharp_cli.learn import weights
    from pansharp_cli.errors import PansharpError

    monkeypatch.delenv("PANSHARP_DEFAULT_MODEL", raising=False)
    monkeypatch.setattr(installed, "MODELS_DIR", tmp_path / "no-checkout" / "models")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "env"))
    with pytest.raises(PansharpError, match="default model is not installed"):
        weights.default_model()
    share = tmp_path / "env" / "share" / "pansharp" / "models"
    share.mkdir(parents=True)
    shutil.copy(MODELS_DIR / f"{DEFAULT_MODEL_NAME}.safetensors", share)
    assert weights.default_model() == share / f"{DEFAULT_MODEL_NAME}.safetensors"
    assert load_model(weights.default_model())[0].config.bands == 4


@pytest.mark.realdata
def test_the_shipped_model_on_the_real_pair(shared_data, tmp_path):
    d = shared_data / "osman-urban"
    out = tmp_path / "out.tif"
    r = CliRunner().invoke(app, ["infer", str(d / "ms.tif"), "--pan", str(d / "pan.tif"), "-o", str(out), "-q",
                                 "--device", "cpu", "--method", "model"])
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds, rasterio.open(d / "pan.tif") as pan:
        assert (ds.count, ds.height, ds.width, ds.dtypes[0]) == (4, 800, 800, "uint16")
        assert ds.crs.to_epsg() == 32649 and ds.transform == pan.transform
        assert ds.tags()["PANSHARP_METHOD"] == "model"
        tag = json.loads(ds.tags()["PANSHARP_MODEL"])
        assert tag["id"] == DEFAULT_MODEL_NAME and tag["card"].endswith(f"{DEFAULT_MODEL_NAME}.md")


@pytest.mark.realdata
def test_shipped_model_windowed_equals_whole_on_the_real_scene(shared_data, tmp_path):
    # The real pair as one float32 tile (so nothing is rounded), fused whole and in 256-px windows.
    d = shared_data / "osman-urban"
    prepare(d / "ms.tif", tmp_path / "t", PrepareOptions(mode="full", tile_size=800, test_fraction=0), pan=d / "pan.tif")
    t = next(p for p in (tmp_path / "t").iterdir() if p.is_dir())
    pair = pair_scene(t / "lrms.tif", t / "pan.tif")
    net, info = load_model(default_model())
    fuser, mtf = ModelFuser(net, info), MTF(ratio=4)
    with SceneReader(pair) as r:
        ms, mv = r.read_ms(Window(0, 0, 200, 200))
        pan, pv = r.read_pan(Window(0, 0, 800, 800))
    whole = np.clip(fuse_whole(ms, mv, pan, pv, 4, fuser, mtf)[0][0].numpy(), 0, 1)
    out = tmp_path / "w.tif"
    rep = fuse_scene(pair, out, fuser, mtf, window=256)
    with rasterio.open(out) as ds:
        got = ds.read()
    assert rep.windows == 16 and np.abs(got - whole).max() < 1e-5


def test_a_moved_weights_file_is_described_by_where_it_is_not_where_it_was_saved(tmp_path):
    """--adapt-save records the path it wrote; a copy elsewhere (a model shipped in models/) is
    loaded under its own path and name."""
    import shutil

    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.learn.weights import save_weights
    from pansharp_cli.learn.weights import load_model

    a = tmp_path / "a" / "first.safetensors"
    a.parent.mkdir()
    save_weights(a, PanNet(PanNetConfig(bands=4)), {"path": str(a), "id": "first"})
    b = tmp_path / "second.safetensors"
    shutil.copyfile(a, b)
    _, info = load_model(b)
    assert info["path"] == str(b.resolve()) and info["id"] == "second"
