"""Tests of pansharp_cli.pipelines.prepare: the prepare pipeline on real GeoTIFFs."""

import json

import numpy as np
import pytest
import rasterio
import torch

from pansharp_cli.physics import operators as physics, kernels
from pansharp_cli.errors import PansharpError
from pansharp_cli.io.fsutil import sha256
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.io.pairing import lr_grid_transform
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare

from conftest import make_pair


def test_simulation_writes_the_protocol(synthetic_root, tmp_path):
    out = tmp_path / "out"
    rep = prepare(synthetic_root, out, PrepareOptions(size=32, test_fraction=0.5, seed=3))
    assert not rep.errors and {r.key for r in rep.rows} == {"tileA", "tileB"}
    man = json.loads((out / "manifest.json").read_text())
    assert man["mode"] == "simulate" and man["parameters"]["size"] == 32 and man["parameters"]["ratio"] == 4
    assert sorted(man["split"]["test"] + man["split"]["train"]) == ["tileA", "tileB"]
    for key, entry in man["tiles"].items():
        for f in entry["files"].values():
            assert sha256(out / f["path"]) == f["sha256"]
        with rasterio.open(out / key / "ref.tif") as r, rasterio.open(out / key / "lrms.tif") as m, \
                rasterio.open(out / key / "pan.tif") as p:
            assert r.shape == p.shape == (32, 32) and m.shape == (8, 8) and m.dtypes[0] == "float32"
            # geotransforms scaled consistently: 64 -> 32 px doubles the pixel size
            assert r.transform.a == pytest.approx(1.0) and p.transform == r.transform
            assert m.transform.almost_equals(lr_grid_transform(r.transform, 4))
            assert r.crs.to_epsg() == 32616
            ref = torch.from_numpy(r.read())[None]
            # noiseless: the LR-MS is exactly A_SR of the reference (σ = ratio, reflect)
            expect = physics.a_sr(ref, MTF(ratio=4).ms_kernel(4), 4)[0].numpy()
            np.testing.assert_allclose(m.read(), expect, atol=1e-6)
            assert r.tags()["PANSHARP_SCALE"] == "1"


def test_noise_is_repeatable_by_seed(synthetic_root, tmp_path):
    opts = PrepareOptions(size=32, gain=0.02, seed=7)
    prepare(synthetic_root, tmp_path / "a", opts)
    prepare(synthetic_root, tmp_path / "b", opts)
    prepare(synthetic_root, tmp_path / "c", PrepareOptions(size=32, gain=0.02, seed=8))
    read = lambda d: rasterio.open(d / "tileA" / "lrms.tif").read()  # noqa: E731
    assert np.array_equal(read(tmp_path / "a"), read(tmp_path / "b"))
    assert not np.array_equal(read(tmp_path / "a"), read(tmp_path / "c"))
    noiseless = tmp_path / "n"
    prepare(synthetic_root, noiseless, PrepareOptions(size=32))
    clean = read(noiseless)
    diff = read(tmp_path / "a") - clean
    # γ·Poisson(y/γ) − y has mean 0 and variance γ·y: check over the 256 LR values (±30%).
    assert abs(diff.mean()) < 0.03
    assert 0.7 < diff.var() / (0.02 * clean.mean()) < 1.3


def test_a_key_without_pan_is_reported_and_the_rest_written(synthetic_root, tmp_path):
    (synthetic_root / "PAN" / "PAN_tileB.tif").unlink()
    rep = prepare(synthetic_root, tmp_path / "out", PrepareOptions(size=32))
    assert [r.key for r in rep.errors] == ["tileB"] and "no pan" in rep.errors[0].status
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert list(man["tiles"]) == ["tileA"] and "tileB" in man["errors"]


def test_existing_output_is_refused_and_overwrite_replaces(synthetic_root, tmp_path):
    out = tmp_path / "out"
    prepare(synthetic_root, out, PrepareOptions(size=32))
    with pytest.raises(PansharpError, match="not empty"):
        prepare(synthetic_root, out, PrepareOptions(size=32))
    prepare(synthetic_root, out, PrepareOptions(size=16), overwrite=True)
    assert json.loads((out / "manifest.json").read_text())["parameters"]["size"] == 16
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]  # no staging left


def test_full_mode_cuts_aligned_tiles_without_reference(tmp_path):
    ms, pan = make_pair(tmp_path / "scene", size=128)
    rep = prepare(ms, tmp_path / "out", PrepareOptions(mode="full", tile_size=64), pan=pan)
    keys = sorted(r.key for r in rep.rows)
    assert len(keys) == 4 and keys[1] == "scene_r00000_c00064"
    with rasterio.open(tmp_path / "out" / keys[1] / "pan.tif") as p, \
            rasterio.open(tmp_path / "out" / keys[1] / "lrms.tif") as m, rasterio.open(pan) as src:
        assert p.transform.c == pytest.approx(src.transform.c + 64 * 0.5)
        assert m.shape == (16, 16) and m.transform.almost_equals(lr_grid_transform(p.transform, 4))
        np.testing.assert_allclose(p.read(1), src.read(1)[:64, 64:] / 2047, rtol=1e-6)
    assert not (tmp_path / "out" / keys[1] / "ref.tif").exists()


def test_options_are_validated():
    with pytest.raises(PansharpError, match="multiple of the ratio"):
        PrepareOptions(size=30)
    with pytest.raises(PansharpError, match="tile-size"):
        PrepareOptions(tile_size=10)


@pytest.mark.realdata
def test_spacenet_subset_done_when(shared_data, tmp_path):
    src = shared_data / "spacenet4-subset"
    rep = prepare(src, tmp_path / "out", PrepareOptions(size=256, split_file=src / "split.json"))
    man = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(man["tiles"]) == 15 and not rep.errors
    assert len(man["split"]["train"]) == 10 and len(man["split"]["test"]) == 5
    entry = man["tiles"]["Atlanta_nadir42_tile000"]
    assert entry["georeferenced"] is False and entry["radiometry"]["ref_scale"] == 255
    with rasterio.open(tmp_path / "out" / "Atlanta_nadir42_tile000" / "lrms.tif") as m:
        assert m.shape == (64, 64) and m.count == 4 and m.crs is None
        assert m.tags()["PANSHARP_GEOREFERENCED"] == "no"
        assert m.descriptions == ("blue", "green", "red", "nir")


def test_native_size_and_recorded_mtf(synthetic_root, tmp_path):
    prepare(synthetic_root, tmp_path / "out", PrepareOptions(size=0, mtf=MTF(ratio=4, sensor="WV2")))
    with rasterio.open(tmp_path / "out" / "tileA" / "ref.tif") as r, \
            rasterio.open(tmp_path / "out" / "tileA" / "lrms.tif") as m:
        assert r.shape == (64, 64) and m.shape == (16, 16)
        mtf = json.loads(m.tags()["PANSHARP_MTF"])
    assert mtf["sensor"] == "WV2" and mtf["ms_gains"] == [0.35] * 4
    assert mtf["ms_sigmas"][0] == pytest.approx(kernels.sigma_from_gain(0.35, 4), abs=1e-6)


def test_reduced_mode_keeps_the_ms_as_reference(tmp_path):
    ms, pan = make_pair(tmp_path / "scene", size=256)
    rep = prepare(ms, tmp_path / "red", PrepareOptions(mode="reduced", tile_size=32, test_fraction=0.25), pan=pan)
    keys = sorted(r.key for r in rep.rows)
    assert len(keys) == 4 and keys[0] == "scene_r00000_c00000"
    d = tmp_path / "red" / keys[1]  # MS pixels (0..32, 32..64)
    with rasterio.open(d / "ref.tif") as ref, rasterio.open(d / "pan.tif") as p, rasterio.open(d / "lrms.tif") as m, \
            rasterio.open(ms) as src_ms:
        assert ref.shape == p.shape == (32, 32) and m.shape == (8, 8)
        np.testing.assert_allclose(ref.read(), src_ms.read()[:, :32, 32:64] / 2047, rtol=1e-6)
        assert ref.transform == p.transform and ref.transform.a == pytest.approx(2.0)
        assert m.transform.almost_equals(lr_grid_transform(ref.transform, 4))
        expect = physics.a_sr(torch.from_numpy(ref.read())[None], MTF(ratio=4).ms_kernel(4), 4)[0].numpy()
        np.testing.assert_allclose(m.read(), expect, atol=1e-6)
    man = json.loads((tmp_path / "red" / "manifest.json").read_text())
    assert man["mode"] == "reduced" and man["parameters"]["tile_size_grid"].startswith("MS pixels")


def test_small_scene_becomes_one_whole_tile(tmp_path):
    ms, pan = make_pair(tmp_path / "scene", size=200)
    rep = prepare(ms, tmp_path / "red", PrepareOptions(mode="reduced", tile_size=256, test_fraction=0), pan=pan)
    assert [r.shape for r in rep.rows] == [(48, 48)] and any("kept whole" in w for w in rep.warnings)


def test_small_scene_with_nodata_is_kept_whole_in_reduced_mode(tmp_path):
    # A 68x68 MS with a nodata collar: "no complete 144x144 tile without nodata fits" before.
    ms, pan = make_pair(tmp_path / "scene", size=272, ms_nodata=0)
    with rasterio.open(ms, "r+") as ds:
        a = ds.read()
        a[:, :6, :] = 0
        ds.write(a)
    rep = prepare(ms, tmp_path / "red", PrepareOptions(mode="reduced", tile_size=144, test_fraction=0), pan=pan)
    assert [r.shape for r in rep.rows] == [(68, 68)] and any("kept whole" in w for w in rep.warnings)
    tile = tmp_path / "red" / rep.rows[0].key
    with rasterio.open(tile / "ref.tif") as ref, rasterio.open(tile / "lrms.tif") as lr:
        r, m = ref.read(), lr.read()
        assert np.isnan(ref.nodata) and np.isnan(lr.nodata)
    assert np.isnan(r[:, :6]).all() and np.isfinite(r[:, 6:]).all()  # nodata stays nodata
    assert np.isnan(m[:, 0]).all() and np.isfinite(m[:, -1]).all()  # LR pixels the collar reaches


@pytest.mark.realdata
def test_reduced_osman_pair_scores_reference_metrics(shared_data, tmp_path):
    from pansharp_cli.methods.classical import ClassicalOptions
    from pansharp_cli.pipelines.infer import fuse_scene
    from pansharp_cli.io.pairing import pair_scene
    from pansharp_cli.pipelines.score import resolve_job, score_job

    d = shared_data / "osman-urban"
    prepare(d / "ms.tif", tmp_path / "red", PrepareOptions(mode="reduced", test_fraction=0), pan=d / "pan.tif")
    t = tmp_path / "red" / "osman-urban_r00000_c00000"
    out = tmp_path / "gs.tif"
    fuse_scene(pair_scene(t / "lrms.tif", t / "pan.tif"), out, ClassicalOptions(method="gs"), MTF(ratio=4), ref=t / "ref.tif")
    rec = score_job(resolve_job(out))
    # regression guard: the values this version measured when the test was written
    assert rec["ergas"] == pytest.approx(4.75, abs=0.01) and rec["sam"] == pytest.approx(3.04, abs=0.01)


def test_manifest_shapes_are_height_and_width_in_every_mode(synthetic_root, tmp_path):
    from pansharp_cli.learn.data import TileSet
    prepare(synthetic_root, tmp_path / "sim", PrepareOptions(size=32, test_fraction=0))
    man = json.loads((tmp_path / "sim" / "manifest.json").read_text())
    assert man["tiles"]["tileA"]["files"]["lrms"]["shape"] == [8, 8]
    assert man["tiles"]["tileA"]["files"]["ref"]["shape"] == [32, 32]
    assert TileSet(tmp_path / "sim", "train").tile_shape == (32, 32)
    ms, pan = make_pair(tmp_path / "scene", size=128)
    prepare(ms, tmp_path / "full", PrepareOptions(mode="full", tile_size=64, test_fraction=0), pan=pan)
    assert TileSet(tmp_path / "full", "train").tile_shape == (64, 64)


def test_real_pairs_take_their_ratio_from_the_geotransforms(tmp_path):
    # A ratio-2 pair: prepare used to assume 4 and refuse it ("not within 2% of ... 4").
    ms, pan = make_pair(tmp_path / "src" / "r2", size=128, ratio=2)
    for mode in ("full", "reduced"):
        rep = prepare(ms, tmp_path / mode, PrepareOptions(mode=mode, tile_size=32, test_fraction=0, infer_ratio=True),
                      pan=pan)
        m = json.loads((tmp_path / mode / "manifest.json").read_text())
        assert not rep.errors and m["parameters"]["ratio"] == 2 and m["parameters"]["mtf"]["ms_sigmas"] == [2.0] * 4
    make_pair(tmp_path / "src" / "r4", size=128, ratio=4)  # a second pair at another ratio
    rep = prepare(tmp_path / "src", tmp_path / "mixed",
                  PrepareOptions(mode="full", tile_size=32, test_fraction=0, infer_ratio=True))
    assert [r.key for r in rep.errors] == ["r4"] and "one prepare folder holds one ratio" in rep.errors[0].status


def test_prepare_cli_infers_the_ratio_of_a_real_pair(tmp_path):
    from typer.testing import CliRunner

    from pansharp_cli.cli import app

    ms, pan = make_pair(tmp_path / "src", size=128, ratio=2)
    r = CliRunner().invoke(app, ["prepare", str(ms), str(tmp_path / "t"), "--mode", "full", "--pan", str(pan),
                                 "--tile-size", "32", "-q"])
    assert r.exit_code == 0, r.stderr
    assert json.loads((tmp_path / "t" / "manifest.json").read_text())["parameters"]["ratio"] == 2


def test_a_folder_of_pairs_with_different_sensor_mtfs_is_prepared_with_the_generic_gains(synthetic_root, tmp_path):
    """Full mode, no MTF chosen: tileA names QuickBird, tileB no sensor (its MTF an estimate);
    one folder trains with one MTF, so both get the generic gains, with a note naming each."""
    import json

    import rasterio

    with rasterio.open(synthetic_root / "MS" / "MS_tileA.tif", "r+") as ds:
        ds.update_tags(SATELLITEID="QB02")
    out = tmp_path / "full"
    rep = prepare(synthetic_root, out, PrepareOptions(mode="full", tile_size=32, test_fraction=0.5, infer_ratio=True,
                                                      sensor_mtf=True))
    mtf = json.loads((out / "manifest.json").read_text())["parameters"]["mtf"]
    assert mtf["sensor"] == "generic" and mtf["ms_gains"] == [0.3] * 4 and mtf["pan_gain"] == 0.15
    note = next(w for w in rep.warnings if "different MTFs" in w)
    assert "tileA: sensor preset QB, recognised from SATELLITEID='QB02'" in note and "tileB: no sensor named" in note
    with rasterio.open(synthetic_root / "MS" / "MS_tileB.tif", "r+") as ds:
        ds.update_tags(SATELLITEID="QuickBird")
    same = tmp_path / "same"
    prepare(synthetic_root, same, PrepareOptions(mode="full", tile_size=32, test_fraction=0.5, infer_ratio=True,
                                                 sensor_mtf=True))
    assert json.loads((same / "manifest.json").read_text())["parameters"]["mtf"]["sensor"] == "QB"


def test_an_unreadable_pair_does_not_leave_the_others_mtfs_unreconciled(synthetic_root, tmp_path):
    """tileA names QuickBird, tileB no sensor, tileC's pan is truncated: tileC fails on its own,
    and the two others still share the generic gains, so the manifest's MTF is each tile's
    (it recorded tileA's for tiles degraded with others when one pair was unreadable)."""
    import json

    import rasterio

    from pansharp_cli.experiments.synthetic import write_synthetic_scene

    write_synthetic_scene(synthetic_root, size=64, seed=3, key="tileC")
    pan_c = synthetic_root / "PAN" / "PAN_tileC.tif"
    pan_c.write_bytes(pan_c.read_bytes()[:300])
    with rasterio.open(synthetic_root / "MS" / "MS_tileA.tif", "r+") as ds:
        ds.update_tags(SATELLITEID="QB02")
    out = tmp_path / "full"
    rep = prepare(synthetic_root, out, PrepareOptions(mode="full", tile_size=32, test_fraction=0.5, infer_ratio=True,
                                                      sensor_mtf=True))
    manifest = json.loads((out / "manifest.json").read_text())
    assert "tileC" in manifest["errors"] and any("different MTFs" in w for w in rep.warnings)
    drop = lambda m: {k: v for k, v in m.items() if k != "origin"}  # noqa: E731
    assert manifest["parameters"]["mtf"]["sensor"] == "generic"
    assert all(drop(t["mtf"]) == drop(manifest["parameters"]["mtf"]) for t in manifest["tiles"].values())


@pytest.mark.parametrize("phase,expect", [("toolbox", (2.0, 2.0)), ("corner", (1.5, 1.5)), ("0.7,-1.3", (0.7, -1.3))])
def test_reduced_tiles_are_decimated_at_a_stated_phase_and_read_back_at_it(tmp_path, phase, expect):
    """issue 32: ``prepare --mode reduced --lr-phase`` decimates the reference at the phase (the
    toolboxes' Wald protocol keeps pixel r/2 of each block), records it in the manifest and in the
    LR tiles' geotransforms, so that reading a tile pair back places the LR MS at that phase on
    its own grid; training on such a folder learns with the physics at that phase."""
    from typer.testing import CliRunner

    from pansharp_cli.cli import app
    from pansharp_cli.io.pairing import pair_scene
    from pansharp_cli.tiling.grid import Grid

    ms, pan = make_pair(tmp_path / "scene", size=256)
    out = tmp_path / "red"
    prepare(ms, out, PrepareOptions(mode="reduced", tile_size=32, test_fraction=0.25, lr_phase=phase), pan=pan)
    man = json.loads((out / "manifest.json").read_text())
    assert man["parameters"]["lr_phase"] == list(expect)
    d = out / "scene_r00000_c00032"
    with rasterio.open(d / "ref.tif") as ref, rasterio.open(d / "lrms.tif") as m:
        assert m.transform.almost_equals(Grid(4, expect).lr_transform(ref.transform))
        sigmas = MTF(ratio=4).ms_sigmas(4)
        want = physics.a_sr_on(torch.from_numpy(ref.read())[None], sigmas, Grid(4, expect))[0].numpy()
        np.testing.assert_allclose(m.read(), want, atol=1e-6)
        assert not np.allclose(m.read(), physics.a_sr(torch.from_numpy(ref.read())[None], MTF(ratio=4).ms_kernel(4), 4)[0].numpy(), atol=1e-3)
    back = pair_scene(d / "lrms.tif", d / "pan.tif")
    assert back.ms_offset is not None and np.allclose(back.lr_phase, expect, atol=1e-6)
    r = CliRunner().invoke(app, ["train", "--tiles", str(out), "--steps", "2", "--out", str(tmp_path / "run"),
                                 "-q"])
    assert r.exit_code == 0, r.stderr


def test_a_stated_phase_is_refused_where_it_means_nothing(tmp_path):
    from pansharp_cli.errors import UsageError

    with pytest.raises(UsageError, match="--lr-phase corner: full-resolution tiles are cut"):
        PrepareOptions(mode="full", lr_phase="corner")
    with pytest.raises(UsageError, match="--lr-phase auto: the tiles are decimated here"):
        PrepareOptions(mode="reduced", lr_phase="auto")
    with pytest.raises(UsageError, match=r"--lr-phase 9,9: each offset must be"):
        PrepareOptions(mode="simulate", lr_phase="9,9")


def test_simulated_tiles_are_decimated_at_a_stated_phase(tmp_path):
    from pansharp_cli.experiments.synthetic import write_synthetic_scene
    from pansharp_cli.tiling.grid import Grid

    write_synthetic_scene(tmp_path / "sn", size=96, seed=4, key="s")
    prepare(tmp_path / "sn", tmp_path / "sim", PrepareOptions(size=0, test_fraction=0, lr_phase="toolbox"))
    t = tmp_path / "sim" / "s"
    assert json.loads((tmp_path / "sim" / "manifest.json").read_text())["parameters"]["lr_phase"] == [2.0, 2.0]
    with rasterio.open(t / "ref.tif") as ref, rasterio.open(t / "lrms.tif") as m:
        assert m.transform.almost_equals(Grid(4, (2.0, 2.0)).lr_transform(ref.transform))
        want = physics.a_sr_on(torch.from_numpy(ref.read())[None], MTF(ratio=4).ms_sigmas(4), Grid(4, (2.0, 2.0)))
        np.testing.assert_allclose(m.read(), want[0].numpy(), atol=1e-6)


def test_full_tiles_keep_an_ms_on_its_own_grid_and_a_mixed_folder_resamples(tmp_path):
    """issue 32: a corner-aligned delivery cut into full-resolution tiles keeps its MS pixels as
    delivered (the manifest's lr_phase and the LR tiles' geotransforms say where); a folder of
    pairs at different phases (one folder, one grid) resamples every MS onto the center grid and
    says so."""
    from rasterio.transform import Affine

    from conftest import PAN_T
    from pansharp_cli.tiling.grid import Grid

    ms, pan = make_pair(tmp_path / "src" / "a", size=128, ms_transform=PAN_T @ Affine.scale(4))
    prepare(ms, tmp_path / "full", PrepareOptions(mode="full", tile_size=64, test_fraction=0), pan=pan)
    man = json.loads((tmp_path / "full" / "manifest.json").read_text())
    assert man["parameters"]["lr_phase"] == [1.5, 1.5]
    d = tmp_path / "full" / "a_r00064_c00000"
    with rasterio.open(d / "lrms.tif") as m, rasterio.open(d / "pan.tif") as p, rasterio.open(ms) as src:
        np.testing.assert_allclose(m.read(), src.read()[:, 16:32, 0:16] / 2047, rtol=1e-6)  # not resampled
        assert m.transform.almost_equals(Grid(4, (1.5, 1.5)).lr_transform(p.transform))
    make_pair(tmp_path / "src" / "b", size=128, seed=1)  # on the center grid
    rep = prepare(tmp_path / "src", tmp_path / "mixed", PrepareOptions(mode="full", tile_size=64, test_fraction=0))
    assert json.loads((tmp_path / "mixed" / "manifest.json").read_text())["parameters"]["lr_phase"] == [0.0, 0.0]
    assert any("sit at different phases" in w and "resampled onto the center grid" in w for w in rep.warnings)


# ---------------------------------------------------------------- the toolboxes' Wald protocol (issue 33)


def test_reduced_with_the_toolbox_protocol_degrades_as_the_toolboxes_do(tmp_path):
    """``--protocol toolbox``: the MS through 41-tap Gaussians sampled at pixel r/2 of each block
    (the phase recorded, (2, 2) at ratio 4), the pan reduced by the anti-aliased bicubic at the MS
    pixels' centres (a ramp comes back as its value there), no pan MTF; recorded in the manifest."""
    import json

    import rasterio
    import torch
    from typer.testing import CliRunner

    from pansharp_cli.cli import app
    from pansharp_cli.tiling.grid import Grid

    ms, pan = make_pair(tmp_path, size=128)
    with rasterio.open(pan, "r+") as ds:  # the pan a ramp along x: its reduction is the ramp at each centre
        ramp = np.tile(np.arange(128, dtype=np.uint16) * 10 + 100, (128, 1))[None]
        ds.write(ramp)
    out = tmp_path / "tb"
    r = CliRunner().invoke(app, ["prepare", str(ms), str(out), "--mode", "reduced", "--pan", str(pan), "--protocol",
                                 "toolbox", "--sensor", "generic", "--tile-size", "32", "--test-fraction", "0", "-q"])
    assert r.exit_code == 0, r.stderr
    man = json.loads((out / "manifest.json").read_text())["parameters"]
    assert man["protocol"] == "toolbox" and man["lr_phase"] == [2.0, 2.0] and "41 taps" in man["degradation"]
    tile = out / next(iter(json.loads((out / "manifest.json").read_text())["tiles"]))
    with rasterio.open(tile / "pan.tif") as ds:
        low = ds.read(1).astype(np.float64)
    centres = 4 * np.arange(low.shape[1], dtype=np.float64)  # make_pair's MS: centred on pan pixel 4j
    inner = slice(3, -3)  # the reflected ends of a ramp are not a ramp
    slope, icpt = np.polyfit(centres[inner], low[5, inner], 1)
    assert np.abs(low[5, inner] - (slope * centres[inner] + icpt)).max() < 1e-5
    assert abs(icpt / slope - 10.0) < 1e-3  # value ∝ 10·x + 100 at x = the MS pixels' centres
    with rasterio.open(tile / "ref.tif") as ds:
        ref = torch.from_numpy(ds.read())[None]
    with rasterio.open(tile / "lrms.tif") as ds:
        lrms = ds.read()
    from pansharp_cli.physics import operators
    from pansharp_cli.physics.kernels import MTF

    sig = MTF(ratio=4, sensor="generic").ms_sigmas(ref.shape[1])
    want = operators.a_sr_on(ref, sig, Grid(4, (2.0, 2.0)), "reflect", 20)[0].numpy()
    assert np.allclose(lrms, want, atol=1e-6)
    base = ["prepare", str(ms), "--pan", str(pan), "--protocol", "toolbox", "--sensor", "generic"]
    for k, (extra, why) in enumerate(((["--mode", "full"], "needs --mode reduced"),
                                      (["--mode", "reduced", "--lr-phase", "corner"], "pixel r/2"))):
        res = CliRunner().invoke(app, [*base[:2], str(tmp_path / f"bad{k}"), *base[2:], *extra])
        assert res.exit_code == 2 and why in " ".join(res.stderr.split()), res.stderr
