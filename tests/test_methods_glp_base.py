"""Tests of methods.glp.HPMBase, a network's base: its detail on MTF-GLP-HPM, fused windowed and
adapted on the scene from that method (learn.starts.on_base; `infer --adapt --adapt-base mtf-glp-hpm`)."""

import json

import numpy as np
import pytest
import rasterio
import torch
from rasterio.windows import Window
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.errors import PansharpError
from pansharp_cli.experiments.synthetic import write_synthetic_scene
from pansharp_cli.io.pairing import SceneReader, pair_scene
from pansharp_cli.learn.starts import zero_detail
from pansharp_cli.learn.nets import PanNet, PanNetConfig
from pansharp_cli.learn.weights import load_model
from pansharp_cli.methods import glp
from pansharp_cli.methods.glp import HPMBase
from pansharp_cli.methods.classical import ClassicalOptions
from pansharp_cli.methods.fusers import ModelFuser, fuse_whole
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.pipelines.infer import fuse_scene
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare
from pansharp_cli.tiling.grid import Grid

runner = CliRunner()


def _tiles(tmp_path, size=320):
    write_synthetic_scene(tmp_path / "sn", size=size, seed=5, key="m")
    prepare(tmp_path / "sn", tmp_path / "tiles", PrepareOptions(size=0, test_fraction=0))
    return tmp_path / "tiles" / "m"


def _read(path):
    with rasterio.open(path) as ds:
        return ds.read().astype(np.float64), ds.tags()


def _hpm_net(detail="add", zero=True, seed=0):
    torch.manual_seed(seed)
    net = PanNet(PanNetConfig(bands=4, highpass=9, detail=detail, base="mtf-glp-hpm"))
    if zero:
        zero_detail(net)
    return net


@pytest.mark.parametrize("phase", [None, "0.7,2.3"])
@pytest.mark.parametrize("detail", ["add", "mul"])
def test_a_zero_detail_on_the_hpm_base_is_mtf_glp_hpm_itself(tmp_path, phase, detail):
    # The network's output with its detail head zeroed is the base: the file `--method mtf-glp-hpm`
    # writes, window by window (its statistics pass, its fit, its halo), at the network's gain.
    t = _tiles(tmp_path)
    pair = pair_scene(t / "lrms.tif", t / "pan.tif", **({} if phase is None else {"align": "pixels", "ms_phase": phase}))
    mtf = MTF(ratio=4)
    fuse_scene(pair, tmp_path / "hpm.tif", ClassicalOptions("mtf-glp-hpm"), mtf, window=64)
    hpm, _ = _read(tmp_path / "hpm.tif")
    for gain in (1.0, 0.3):
        out = tmp_path / f"net{gain}.tif"
        rep = fuse_scene(pair, out, ModelFuser(_hpm_net(detail), {"id": "zero"}, gain=gain, mtf=mtf), mtf, window=64)
        got, tags = _read(out)
        assert rep.windows > 1 and np.abs(got - hpm).max() <= 1e-5 * max(1.0, hpm.max()), gain
        assert json.loads(tags["PANSHARP_BASE"])["base"] == "mtf-glp-hpm"


def test_a_network_on_the_base_fused_windowed_equals_the_whole_image(tmp_path):
    # A random detail on the base: the base's low-pass and the network's receptive field both
    # within the halo, so any window size gives the whole image's values.
    t = _tiles(tmp_path)
    pair = pair_scene(t / "lrms.tif", t / "pan.tif")
    mtf = MTF(ratio=4)
    fuser = ModelFuser(_hpm_net(zero=False, seed=1), {"id": "random"}, mtf=mtf)
    with SceneReader(pair) as r:
        ms, mv = r.read_ms(Window(0, 0, 80, 80))
        pan, pv = r.read_pan(Window(0, 0, 320, 320))
    whole, _ = fuse_whole(ms, mv, pan, pv, pair.grid, fuser, mtf)
    expected = np.clip(whole[0].numpy(), 0, 1)
    fuse_scene(pair, tmp_path / "hpm.tif", ClassicalOptions("mtf-glp-hpm"), mtf)
    assert np.abs(expected - _read(tmp_path / "hpm.tif")[0]).max() > 1e-3  # the detail is not zero
    for window in (64, 96):
        fuse_scene(pair, tmp_path / f"w{window}.tif", fuser, mtf, window=window)
        got, _ = _read(tmp_path / f"w{window}.tif")
        assert np.abs(got - expected).max() < 1e-5, window


def test_the_hpm_base_is_scale_covariant():
    # HPM(g·ms, g·pan) with the means scaled by g is g·HPM(ms, pan): the network sees the scene at
    # its level and the base follows.
    gen = torch.Generator().manual_seed(0)
    ms, pan = torch.rand(1, 3, 16, 16, generator=gen) + 0.1, torch.rand(1, 1, 64, 64, generator=gen) + 0.1
    prm = glp.HPMParams(torch.tensor([0.9, 1.1, 1.3]), 0.6, torch.tensor([0.55, 0.6, 0.65]))
    base = HPMBase(prm, (1.7, 1.7, 2.0))
    one = base(ms, pan, Grid(4))
    scaled = base.at_gain(0.25)(0.25 * ms, 0.25 * pan, Grid(4))
    assert torch.allclose(scaled, 0.25 * one, rtol=1e-5, atol=1e-7)
    assert not torch.allclose(base.at_gain(0.25)(ms, pan, Grid(4)), one)  # the gain is not ignored


def test_a_network_is_refused_a_base_it_was_not_built_for():
    ms, pan = torch.rand(1, 4, 8, 8), torch.rand(1, 1, 32, 32)
    with pytest.raises(PansharpError, match="needs that base's scene statistics"):
        _hpm_net()(ms, pan)
    with pytest.raises(PansharpError, match="adds its detail to the interpolated MS"):
        PanNet(PanNetConfig(bands=4, highpass=9))(ms, pan, base=lambda m, p, g: m)
    with pytest.raises(PansharpError, match="unknown base"):
        PanNetConfig(base="gs")
    with pytest.raises(PansharpError, match="needs the pair's MTF"):
        ModelFuser(_hpm_net(), {"id": "x"})


def test_adapting_on_the_hpm_base_starts_from_it_learns_and_reproduces_through_model(tmp_path):
    t = _tiles(tmp_path, size=256)
    args = ["--adapt", "--adapt-base", "mtf-glp-hpm", "--device", "cpu", "--adapt-tile", "64", "-q"]
    r = runner.invoke(app, ["infer", str(t), "-o", str(tmp_path / "hpm.tif"), "--method", "mtf-glp-hpm", "-q"])
    assert r.exit_code == 0, r.stderr
    hpm, _ = _read(tmp_path / "hpm.tif")
    r = runner.invoke(app, ["infer", str(t), "-o", str(tmp_path / "a.tif"), *args, "--adapt-steps", "30", "--json",
                            "--adapt-save", str(tmp_path / "a.safetensors")])
    assert r.exit_code == 0, r.stderr
    rep = json.loads(r.stdout)["adapted"]
    assert "on the mtf-glp-hpm base (its detail zeroed)" in rep["init"] and rep["last_loss"] < rep["first_loss"]
    got, tags = _read(tmp_path / "a.tif")
    model = json.loads(tags["PANSHARP_MODEL"])
    assert model["physics"]["base"]["base"] == "mtf-glp-hpm" and len(model["physics"]["base"]["params"]["gains"]) == 4
    assert load_model(tmp_path / "a.safetensors")[0].config.base == "mtf-glp-hpm"
    assert 0 < np.abs(got - hpm).max() and np.abs(got - hpm).mean() < 0.05 * hpm.mean()  # moved, near its start
    # the saved model fuses the scene as the adaptation did: its base refitted on the same statistics
    r = runner.invoke(app, ["infer", str(t), "-o", str(tmp_path / "m.tif"), "--model", str(tmp_path / "a.safetensors"),
                            "--device", "cpu", "-q"])
    assert r.exit_code == 0, r.stderr
    assert np.array_equal(_read(tmp_path / "m.tif")[0], got)


def test_adapt_base_needs_adapt_and_names_its_choices(tmp_path):
    t = _tiles(tmp_path, size=64)
    r = runner.invoke(app, ["infer", str(t), "-o", str(tmp_path / "x.tif"), "--adapt-base", "mtf-glp-hpm"])
    assert r.exit_code == 2 and "--adapt-base: only with --adapt" in r.stderr
    r = runner.invoke(app, ["infer", str(t), "-o", str(tmp_path / "x.tif"), "--adapt", "--adapt-base", "gs"])
    assert r.exit_code == 2 and "gs" in r.stderr
