"""Tests of pansharp_cli.learn.adapt and `infer --adapt`: learning on the scene, any bands and ratio."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rasterio
import torch
from typer.testing import CliRunner

from pansharp_cli.errors import UsageError
from pansharp_cli.learn import adapt, stopping, tiles
from pansharp_cli.cli import app
from pansharp_cli.physics.kernels import MTFSettings
from pansharp_cli.io.pairing import lr_grid_transform, pair_scene
from pansharp_cli.experiments.synthetic import synthetic_hrms

from conftest import PAN_T, write_tif

runner = CliRunner()
FAST = ["--adapt", "--adapt-steps", "6", "--device", "cpu"]


def _scene(folder, bands=8, ratio=2, size=96, dtype="uint16", scale=2047.0, seed=0):
    """A procedural scene of any band count and ratio: MS = A_SR(x), pan = a mix of the bands."""
    import torch

    from pansharp_cli.physics import operators as physics, kernels

    x = synthetic_hrms(size, seed, bands=4)
    x = np.concatenate([x, x[::-1]] * (bands // 8 + 1))[:bands] if bands > 4 else x[:bands]
    xt = torch.from_numpy(np.ascontiguousarray(x))[None]
    ms = physics.a_sr(xt, kernels.MTF(ratio=ratio).ms_kernel(bands), ratio)[0].numpy()
    pan = x.mean(0, keepdims=True)
    folder.mkdir(parents=True, exist_ok=True)
    conv = (lambda a: np.round(a * scale).astype(dtype)) if np.dtype(dtype).kind in "ui" else \
        (lambda a: (a * scale).astype(dtype))
    msp = write_tif(folder / "ms.tif", conv(ms), transform=lr_grid_transform(PAN_T, ratio))
    pp = write_tif(folder / "pan.tif", conv(pan), transform=PAN_T)
    return msp, pp


def _read(path):
    with rasterio.open(path) as ds:
        return ds.read(), ds.tags(), ds.count, ds.dtypes[0]


@pytest.mark.parametrize("bands,ratio,start", [(8, 2, "scratch"), (3, 2, "base-landsat89-3band-x2"), (1, 4, "scratch"),
                                               (16, 3, "scratch")])
def test_any_band_count_and_ratio_is_learnt_and_fused(tmp_path, bands, ratio, start):
    # From scratch, or from the shipped base model of the scene's band count and ratio.
    ms, pan = _scene(tmp_path / "s", bands=bands, ratio=ratio, size=24 * ratio)
    out = tmp_path / "f.tif"
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), *FAST, "--json"])
    assert r.exit_code == 0, r.stderr
    a, tags, count, dtype = _read(out)
    assert count == bands and dtype == "uint16" and a.shape[1:] == (24 * ratio, 24 * ratio)
    rep = json.loads(r.stdout)["adapted"]
    assert rep["steps"] == 6 and rep["init"].startswith(start) and rep["seed"] == 0
    assert len(rep["curve"]) == 6 and rep["curve_every"] == 1  # the loss curve, one point a step here
    model = json.loads(tags["PANSHARP_MODEL"])
    assert model["adapt"]["report"]["steps"] == 6 and model["physics"]["srf_mode"] == "regress"
    assert "adapted on the scene: 6 steps" in r.stderr


def test_each_kind_with_a_shipped_model_starts_from_it():
    # The base models of benchmarks/base_start.py (models/base-*.md), the default model for 4 x 4.
    expected = {(4, 4): "spacenet4-osman-sensor-gdd-pan-tilt", (8, 4): "base-wv2-8band-x4",
                (4, 2): "base-landsat8-4band-x2", (3, 2): "base-landsat89-3band-x2", (8, 2): None, (1, 4): None}
    for (bands, ratio), name in expected.items():
        found = adapt.shipped_init(bands, ratio)
        assert (found.stem if found else None) == name


def test_four_bands_at_ratio_four_start_from_the_shipped_model(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=4, ratio=4, size=96)
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), *FAST, "--json"])
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["adapted"]["init"].startswith("spacenet4-osman-sensor-gdd-pan-tilt")


def test_the_same_seed_gives_the_same_output_and_the_saved_model_reproduces_it(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=8, ratio=4, size=96)
    outs = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        extra = ["--adapt-save", str(tmp_path / "a.safetensors")] if name == "a" else []
        r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / f"{name}.tif"), *FAST,
                                "--seed", str(seed), "-q", *extra])
        assert r.exit_code == 0, r.stderr
        outs.append(_read(tmp_path / f"{name}.tif")[0])
    assert np.array_equal(outs[0], outs[1]) and not np.array_equal(outs[0], outs[2])
    # the saved weights fuse the scene exactly as the adaptation did, through --model
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "m.tif"), "--model",
                            str(tmp_path / "a.safetensors"), "-q", "--device", "cpu"])
    assert r.exit_code == 0, r.stderr
    assert np.array_equal(_read(tmp_path / "m.tif")[0], outs[0])


@pytest.mark.parametrize("dtype,a", [("float32", 1 / 32), ("float32", 0.3), ("uint16", 1 / 32), ("uint16", 1 / 4)])
def test_the_learned_path_is_invariant_to_the_radiometric_scale(tmp_path, dtype, a):
    # a·(MS, pan) must give a·fused. The network sees both scenes at the same level
    # (input_level / scene level). Measured: float32 exactly for powers of two and to 3e-7
    # relative otherwise; uint16 11-bit data scaled to 6 bits (a = 1/32) to 1.25 DN at most,
    # the rounding of the scaled inputs. Bounds: 1e-5 relative (float), 2 DN (uint16).
    # From scratch (the 4-band x2 base model's sharper detail amplifies the inputs' rounding on
    # integer data; its float path is checked in the test below).
    top = 1.0 if dtype == "float32" else 2047.0
    ms1, pan1 = _scene(tmp_path / "one", bands=4, ratio=2, size=64, dtype=dtype, scale=top)
    msa, pana = _scene(tmp_path / "a", bands=4, ratio=2, size=64, dtype=dtype, scale=top * a)
    for ms, pan, name in ((ms1, pan1, "f1"), (msa, pana, "fa")):
        r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / f"{name}.tif"), *FAST, "-q",
                                "--model", "scratch"])
        assert r.exit_code == 0, r.stderr
    f1, fa = (_read(tmp_path / f"{n}.tif")[0].astype(np.float64) for n in ("f1", "fa"))
    err = np.abs(fa - a * f1).max()
    assert err <= (1e-5 * np.abs(a * f1).max() if dtype == "float32" else 2.0), err


@pytest.mark.parametrize("a", [1 / 32, 0.3])
def test_a_base_model_start_is_invariant_to_the_radiometric_scale_too(tmp_path, a):
    # The same from the shipped 4-band x2 base model, on float scenes peaking at 0.5: fused values
    # above a float file's 1.0 are clipped (a few pixels overshoot from this start), which no
    # scale-free rule could undo, so the scene keeps headroom.
    ms1, pan1 = _scene(tmp_path / "one", bands=4, ratio=2, size=64, dtype="float32", scale=0.5)
    msa, pana = _scene(tmp_path / "a", bands=4, ratio=2, size=64, dtype="float32", scale=0.5 * a)
    for ms, pan, name in ((ms1, pan1, "f1"), (msa, pana, "fa")):
        r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / f"{name}.tif"), *FAST,
                                "--json"])
        assert r.exit_code == 0, r.stderr
        assert json.loads(r.stdout)["adapted"]["init"].startswith("base-landsat8-4band-x2")
    f1, fa = (_read(tmp_path / f"{n}.tif")[0].astype(np.float64) for n in ("f1", "fa"))
    # Bound 5e-4 relative: from this start the six Adam steps amplify float32 rounding (Adam's
    # first steps are ±lr wherever a gradient is nearly zero, whatever its size): measured 2.2e-6
    # with the MTF estimated as of 169c68b, 1.9e-4 with it batched (issue 33; the estimates agree
    # to 3e-8) and 1.9e-4 at both commits with --sigma 1.9997511 given. A scale not undone gives
    # errors of the order of the values themselves.
    assert np.abs(fa - a * f1).max() <= 5e-4 * np.abs(a * f1).max()


def test_a_scene_no_shipped_model_fits_is_refused_naming_both_ways_out(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=8, ratio=2, size=48)
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--method", "model"])
    assert r.exit_code == 1 and "--adapt" in r.stderr and "--method" in r.stderr
    assert not (tmp_path / "f.tif").exists()


def test_adapt_options_need_adapt_and_save_is_checked(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=3, ratio=2, size=48)
    # without --adapt, a real pair's default learns (its steps may be set); --fast does not
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--fast",
                            "--adapt-steps", "3"])
    assert r.exit_code == 2 and "only with --adapt" in r.stderr
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), *FAST,
                            "--adapt-save", str(ms)])
    assert r.exit_code == 2 and "is the input" in r.stderr
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), *FAST, "--method", "gs"])
    assert r.exit_code == 2


def test_many_scenes_adapt_each_or_once_for_all(tmp_path):
    for k in range(2):
        _scene(tmp_path / "scenes" / f"s{k}", bands=3, ratio=2, size=48, seed=k)
    r = runner.invoke(app, ["infer", str(tmp_path / "scenes"), "-o", str(tmp_path / "each"), *FAST, "--json"])
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["report"]["adapted"]["levels"].__len__() for x in rows] == [1, 1]
    r = runner.invoke(app, ["infer", str(tmp_path / "scenes"), "-o", str(tmp_path / "shared"), *FAST, "--json",
                            "--adapt-shared", "--adapt-save", str(tmp_path / "shared.safetensors")])
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert all(len(x["report"]["adapted"]["levels"]) == 2 for x in rows)
    assert (tmp_path / "shared.safetensors").is_file() and "adapted once on 2 scenes" in r.stderr
    hidden = [p for p in tmp_path.rglob(".*") if "adapt" in p.name]
    assert hidden == [], hidden  # every checkpoint goes once its outputs are written


def test_a_shared_adaptation_learns_each_scene_under_its_own_srf_and_mtf(tmp_path):
    """Two scenes whose pans see different bands (two sensors in one delivery): each keeps the
    SRF regressed on its own tiles, recorded per scene, instead of one compromise."""
    pairs = []
    for k, weights in enumerate(([0.8, 0.2, 0.0], [0.0, 0.2, 0.8])):
        ms, pan = _scene(tmp_path / f"s{k}", bands=3, ratio=2, size=96, seed=k)
        with rasterio.open(ms) as a:
            x = a.read().astype(np.float64)
        up = np.repeat(np.repeat(x, 2, 1), 2, 2)  # the pan: a band mix on the pan grid, sharp enough
        with rasterio.open(pan, "r+") as d:
            d.write(np.round(np.tensordot(np.array(weights), up, 1))[None].astype(d.dtypes[0]))
        pairs.append(pair_scene(ms, pan))
    net, info, rep = adapt.adapt(pairs, MTFSettings(), adapt.AdaptOptions(steps=1, tile=32, tiles=8), "cpu")
    per = info["physics"]["per_scene"]
    assert [x["scene"] for x in per] == [str(p.ms_path) for p in pairs]
    assert np.argmax(per[0]["srf"]) == 0 and np.argmax(per[1]["srf"]) == 2, per
    assert info["physics"]["srf"] == per[0]["srf"] and "ms_gains" in per[1]["mtf"]
    _, one, _ = adapt.adapt(pairs[:1], MTFSettings(), adapt.AdaptOptions(steps=1, tile=32, tiles=8), "cpu")
    assert "per_scene" not in one["physics"]


def test_the_band_balance_prior_is_off_by_default_and_adds_its_term_when_asked(tmp_path):
    from pansharp_cli.learn import losses

    pair = pair_scene(*_scene(tmp_path / "s", bands=3, ratio=2, size=64))
    _, off, rep_off = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=1, tile=32, tiles=2), "cpu")
    assert off["adapt"]["options"]["balance"] == losses.BALANCE_WEIGHT == 0
    opts = adapt.AdaptOptions(steps=1, tile=32, tiles=2, balance=0.5)
    _, on, rep_on = adapt.adapt([pair], MTFSettings(), opts, "cpu")
    assert on["adapt"]["options"]["balance"] == 0.5 and on["adapt"]["key"] != off["adapt"]["key"]
    assert rep_on.first_loss > rep_off.first_loss  # the same start and tile, plus the prior's term


def test_bf16_learning_is_an_option_of_its_own_that_learns_close_to_fp32(tmp_path):
    # The network alone in bfloat16 (learn.precision.learning_network): the same start, tile and
    # loss to bf16 rounding, a separate adaptation (its key), the weights kept in float32.
    pair = pair_scene(*_scene(tmp_path / "s", bands=3, ratio=2, size=64))
    runs = {p: adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, tiles=2, precision=p), "cpu")
            for p in ("fp32", "bf16")}
    (_, info32, rep32), (net16, info16, rep16) = runs["fp32"], runs["bf16"]
    assert info16["adapt"]["options"]["precision"] == "bf16" and info16["adapt"]["key"] != info32["adapt"]["key"]
    assert all(p.dtype == torch.float32 for p in net16.parameters())
    assert rep16.first_loss == pytest.approx(rep32.first_loss, rel=0.05) and rep16.first_loss != rep32.first_loss


def test_infer_adapt_learns_and_fuses_in_bf16_when_asked(tmp_path, monkeypatch):
    from pansharp_cli.learn import precision

    monkeypatch.setattr(precision, "cpu_bf16_fast", lambda *a: False)
    ms, pan = _scene(tmp_path / "s", bands=3, ratio=2, size=64)
    out = tmp_path / "f.tif"
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--adapt", "--adapt-steps", "1",
                            "--adapt-tile", "32", "--device", "cpu", "--precision", "bf16"])
    assert r.exit_code == 0, r.stderr
    assert "learning about 18x slower" in r.stderr  # said on a CPU without hardware bfloat16
    _, tags, _, _ = _read(out)
    assert tags["PANSHARP_PRECISION"] == "bf16"
    assert json.loads(tags["PANSHARP_MODEL"])["adapt"]["options"]["precision"] == "bf16"


def test_tiles_skip_nodata_and_memory_is_bounded_by_the_tile_count(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=4, ratio=2, size=128)
    with rasterio.open(pan, "r+") as ds:
        ds.nodata = 0
        a = ds.read()
        a[:, :64, :] = 0  # the top half of the pan is nodata
        ds.write(a)
    pair = pair_scene(ms, pan)
    drawn = tiles.sample_tiles(pair, 1.0, 32, 100, seed=0)
    assert drawn and len(drawn) <= 12  # only windows of the valid bottom half (and its offset grid)
    assert all(t["pan"].shape == (1, 32, 32) and t["ms"].shape == (4, 16, 16) and (t["pan"] > 0).all() for t in drawn)
    assert len(tiles.sample_tiles(pair, 1.0, 32, 3, seed=0)) == 3
    net, info, rep = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, tiles=4), "cpu")
    assert rep.tiles == 4 and info["input_level"] == adapt.DEFAULT_LEVEL


def test_scattered_nodata_is_masked_not_refused(tmp_path):
    """0.01 % of the pan's pixels nodata, one in every 128² window: the windows are kept with
    their holes filled and masked (before, "no 128×128 window without nodata")."""
    ms, pan = _scene(tmp_path / "s", bands=4, ratio=4, size=512)
    with rasterio.open(pan, "r+") as ds:
        ds.nodata = 0
        a = ds.read()
        a[0, 37::128, 91::128] = 0  # 16 of 262,144 pixels
        ds.write(a)
    drawn = tiles.sample_tiles(pair_scene(ms, pan), 1.0, 128, 8, seed=0)
    assert len(drawn) == 8 and all("pan_valid" in t for t in drawn)
    holes = [t for t in drawn if (t["pan_valid"] == 0).any()]
    assert holes and all((t["pan"][t["pan_valid"] == 0] > 0).all() for t in holes)  # filled
    net, info, rep = adapt.adapt([pair_scene(ms, pan)], MTFSettings(), adapt.AdaptOptions(steps=2), "cpu")
    assert rep.steps == 2


def test_a_small_scene_with_a_nodata_border_adapts_with_a_tile_option(tmp_path):
    """A 140×144 pan whose MS misses its last column (1 % of the MS): learnt from, masked."""
    ms, pan = _scene(tmp_path / "s", bands=4, ratio=4, size=144)
    with rasterio.open(pan) as ds:
        a, prof = ds.read()[:, :140], ds.profile | {"height": 140}
    with rasterio.open(pan, "w", **prof) as ds:
        ds.write(a)
    with rasterio.open(ms, "r+") as ds:
        ds.nodata = 0
        m = ds.read()
        m[:, :, -1:] = 0
        ds.write(m)
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--adapt",
                                 "--adapt-steps", "2", "--adapt-tile", "64", "--device", "cpu", "--json"])
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["adapted"]["tile"] == 64
    bad = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "g.tif"),
                                   "--adapt-tile", "64", "--fast"])
    assert bad.exit_code == 2 and "--adapt-tile: only with --adapt" in bad.stderr


def test_dark_bands_are_not_clipped_to_zero(tmp_path):
    # The cause of a learned model clipping a tenth of its output to 0 on other WorldView scenes:
    # additive detail (PanNet's up(ms) + g) adds pan-sized detail to bands far darker than the pan
    # (blue over vegetation). Models learnt from scratch scale the detail by each band's own level
    # (detail="mul"): here 0 % of the dark bands' values clip, against over 5 % with additive detail.
    import torch

    from pansharp_cli.physics import kernels, operators as physics
    from pansharp_cli.pipelines.infer import fuse_scene
    from pansharp_cli.methods.fusers import ModelFuser

    x = synthetic_hrms(128, 3, bands=4)
    x = np.concatenate([x, x[:2] * 0.08])  # six bands, two of them dark
    ms = physics.a_sr(torch.from_numpy(x)[None], kernels.MTF(ratio=4).ms_kernel(6), 4)[0].numpy()
    pan = np.clip(x[:4].mean(0, keepdims=True) * 1.3, 0, 1)
    msp = write_tif(tmp_path / "ms.tif", np.round(ms * 2047).astype("uint16"), transform=lr_grid_transform(PAN_T, 4))
    pp = write_tif(tmp_path / "pan.tif", np.round(pan * 2047).astype("uint16"), transform=PAN_T)
    pair = pair_scene(msp, pp)
    clipped = {}
    for detail in ("add", "mul"):
        opts = adapt.AdaptOptions(steps=60, tile=64, detail=detail, srf="average", balance=0.0)  # the detail alone
        net, info, rep = adapt.adapt([pair], MTFSettings(), opts, "cpu")
        out = tmp_path / f"{detail}.tif"
        fuse_scene(pair, out, ModelFuser(net, info, "cpu", rep.input_level / rep.levels[0]), MTFSettings().build(4))
        clipped[detail] = float((_read(out)[0][4:] == 0).mean())
    assert clipped["mul"] == 0.0 and clipped["add"] > 0.05, clipped


def test_the_loss_curve_has_at_most_a_hundred_block_means():
    curve, every = adapt.loss_curve([float(i) for i in range(1001)])  # 91 blocks of 11
    assert every == 11 and len(curve) == 91 and curve[0] == 5.0 and curve[-1] == 995.0
    assert adapt.loss_curve([2.0, 4.0]) == ([2.0, 4.0], 1) and adapt.loss_curve([]) == ([], 1)



# ---------------------------------------------------------------- preemption (issue 17 §4)

PANSHARP = [sys.executable, "-m", "pansharp_cli.cli"]
STEPS = 90  # a checkpoint at step 50, then 40 steps to stop in (about 0.06 s each here)


def _adapt_argv(ms, pan, out, save, seed=3):
    return [*PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(out), "--adapt", "--adapt-steps", str(STEPS),
            "--device", "cpu", "--seed", str(seed), "--adapt-save", str(save), "-q"]


def _pixels(path):
    with rasterio.open(path) as ds:
        return ds.read()


def _tensors(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A scene and the output and weights of its uninterrupted adaptation."""
    root = tmp_path_factory.mktemp("uninterrupted")
    ms, pan = _scene(root / "s", bands=3, ratio=2, size=48)
    out, save = root / "ref.tif", root / "ref.safetensors"
    r = subprocess.run(_adapt_argv(ms, pan, out, save), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return ms, pan, out, save


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_preempted_adaptation_resumes_to_the_uninterrupted_result(tmp_path, uninterrupted, signum):
    """SIGTERM (what Slurm and Kubernetes send) or SIGKILL mid-training; the identical command
    then continues from the checkpoint and gives the output and weights of an uninterrupted
    run of the same seed; nothing of the stopped run blocks it, and the checkpoint goes."""
    ms, pan, ref_out, ref_save = uninterrupted
    out, save = tmp_path / "out" / "f.tif", tmp_path / "out" / "m.safetensors"
    out.parent.mkdir()
    ckpt = adapt.checkpoint_path(out)
    proc = subprocess.Popen(_adapt_argv(ms, pan, out, save), stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ckpt.exists() and proc.poll() is None, "the run ended before its first checkpoint"
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == (128 + signum if signum == signal.SIGTERM else -signum), stderr
    if signum == signal.SIGTERM:
        assert "checkpoint saved at step" in stderr and "the same command continues" in stderr, stderr
    assert not out.exists() and not save.exists() and ckpt.exists()
    argv = _adapt_argv(ms, pan, out, save)
    r = subprocess.run([*argv[:-1], "--json"], capture_output=True, text=True, timeout=600)  # the same, not quiet
    assert r.returncode == 0, r.stderr
    assert np.array_equal(_pixels(out), _pixels(ref_out))
    reported = json.loads(r.stdout)["adapted"]["resumed_from"]  # the summary and --json say it resumed
    assert reported > 0 and f"resumed from step {reported} of a stopped run" in " ".join(r.stderr.split())
    a, b = _tensors(save), _tensors(ref_save)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    with rasterio.open(out) as ds:
        resumed = json.loads(ds.tags()["PANSHARP_MODEL"])["adapt"]["resumed_from"]
    assert resumed == reported and 0 < resumed < STEPS  # SIGTERM: the step the signal came in; SIGKILL: the last periodic checkpoint
    assert signum == signal.SIGTERM or resumed % adapt.CHECKPOINT_EVERY == 0
    assert not ckpt.exists()  # done: the output is written
    assert sorted(p.name for p in out.parent.iterdir()) == ["f.tif", "m.safetensors"]


def test_weights_left_by_an_identical_stopped_run_never_block_its_rerun(tmp_path):
    """A run stopped after saving its weights but before its output (the rerun of a preempted
    job): the identical command replaces them; another adaptation still needs --overwrite."""
    ms, pan = _scene(tmp_path / "s", bands=3, ratio=2, size=48)
    out, save = tmp_path / "f.tif", tmp_path / "m.safetensors"
    argv = ["infer", str(ms), "--pan", str(pan), "-o", str(out), *FAST, "--adapt-save", str(save), "-q"]
    assert runner.invoke(app, argv).exit_code == 0
    out.unlink()  # as if stopped while fusing
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.stderr
    out.unlink()
    r = runner.invoke(app, [*argv, "--seed", "5"])
    assert r.exit_code == 1 and "m.safetensors: already exists" in r.stderr, r.stderr
    assert not out.exists()


def test_an_adapted_model_loaded_with_model_does_not_claim_to_adapt(tmp_path):
    ms, pan = _scene(tmp_path / "s", bands=3, ratio=2, size=48)
    save = tmp_path / "m.safetensors"
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "a.tif"), *FAST,
                            "--adapt-save", str(save)])
    assert r.exit_code == 0 and "adapted on the scene" in r.stderr, r.stderr
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "b.tif"), "--model", str(save)])
    assert r.exit_code == 0 and "adapted on the scene" not in r.stderr, r.stderr


def test_several_tiles_per_step_learn_together_and_one_tile_is_the_default(tmp_path):
    # batch > 1: each step's tiles go through the loss together; a separate adaptation (its key)
    # whose first loss is the mean over the step's tiles.
    pair = pair_scene(*_scene(tmp_path / "s", bands=3, ratio=2, size=64))
    _, one, rep1 = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, tiles=4), "cpu")
    _, four, rep4 = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, tiles=4, batch=4), "cpu")
    assert one["adapt"]["options"]["batch"] == 1 and four["adapt"]["options"]["batch"] == 4
    assert four["adapt"]["key"] != one["adapt"]["key"] and rep4.steps == 2 and rep4.first_loss != rep1.first_loss
    with pytest.raises(UsageError, match="tiles per step 0"):
        adapt.AdaptOptions(batch=0)


def test_held_out_tiles_stop_the_learning_on_a_plateau_and_resume_with_it(tmp_path, monkeypatch):
    from pansharp_cli.errors import PansharpError

    monkeypatch.setattr(adapt, "HOLDOUT_EVERY", 2)
    pair = pair_scene(*_scene(tmp_path / "s", bands=3, ratio=2, size=128))
    opts = adapt.AdaptOptions(steps=300, tile=32, tiles=4, holdout=2, patience=1, init="scratch")
    ck = tmp_path / "ck.safetensors"
    _, info, rep = adapt.adapt([pair], MTFSettings(), opts, "cpu", checkpoint=ck)
    assert rep.stopped_by == "holdout" and rep.steps < 300 and rep.steps % 2 == 0 and rep.held_tiles == 2
    assert len(rep.held) == rep.steps // 2 + 1 and rep.held[0] > min(rep.held)
    assert stopping.plateaued(rep.held, 1) and not stopping.plateaued(rep.held[:-1], 1)
    assert info["adapt"]["report"]["stopped_by"] == "holdout"
    _, _, again = adapt.adapt([pair], MTFSettings(), opts, "cpu", checkpoint=ck)  # the finished checkpoint
    assert (again.steps, again.held) == (rep.steps, rep.held)
    _, off, rep0 = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, tiles=4), "cpu")
    assert rep0.held == [] and rep0.held_tiles == 0 and rep0.stopped_by == "steps"
    small = pair_scene(*_scene(tmp_path / "t", bands=3, ratio=2, size=32))
    with pytest.raises(PansharpError, match="too small to hold 2 tiles"):
        adapt.adapt([small], MTFSettings(), adapt.AdaptOptions(steps=2, tile=32, holdout=2), "cpu")
    with pytest.raises(UsageError, match="not minutes"):
        adapt.AdaptOptions(holdout=2, minutes=1.0)


def test_smaller_tiles_early_are_an_adaptation_of_their_own(tmp_path):
    pair = pair_scene(*_scene(tmp_path / "s", bands=3, ratio=2, size=64))
    _, whole, rep = adapt.adapt([pair], MTFSettings(), adapt.AdaptOptions(steps=2, tile=64, tiles=2), "cpu")
    opts = adapt.AdaptOptions(steps=2, tile=64, tiles=2, early_tile=32, early_steps=1)
    _, early, rep_e = adapt.adapt([pair], MTFSettings(), opts, "cpu")
    assert early["adapt"]["key"] != whole["adapt"]["key"] and rep_e.steps == 2 and rep_e.first_loss != rep.first_loss
    with pytest.raises(UsageError, match="smaller tiles early"):
        adapt.AdaptOptions(early_tile=128, early_steps=10)


def test_adapting_on_an_ms_off_the_center_grid_learns_with_its_phase(tmp_path):
    """issue 32: a corner-aligned MS without georeferencing, learnt on its own grid. Told its phase
    (``--ms-phase corner``), the physics and the network sit on its pixels and the loss the
    adaptation starts from is well below the one of the same data told ``center`` (measured
    0.0011 against 0.0020 at step 1)."""
    import torch

    from pansharp_cli.physics import kernels
    from pansharp_cli.physics.operators import a_sr_on
    from pansharp_cli.tiling.grid import Grid

    x = torch.from_numpy(np.ascontiguousarray(synthetic_hrms(128, seed=2, bands=4))).float()[None]
    ms = a_sr_on(x, (kernels.sigma_from_gain(0.3, 4),), Grid(4, (1.5, 1.5)))[0].numpy()
    dn = lambda a: np.clip(np.round(a * 2047), 0, 2047).astype(np.uint16)  # noqa: E731
    msp = write_tif(tmp_path / "ms.tif", dn(ms), None, None)
    pp = write_tif(tmp_path / "pan.tif", dn(x[0].mean(0, keepdim=True).numpy()), None, None)
    first = {}
    for phase in ("corner", "center"):
        out = tmp_path / f"{phase}.tif"
        r = runner.invoke(app, ["infer", str(msp), "--pan", str(pp), "-o", str(out), "--adapt", "--adapt-steps", "1",
                                "--device", "cpu", "--ms-phase", phase, "--sensor", "generic", "--json"])
        assert r.exit_code == 0, r.stderr
        first[phase] = json.loads(r.stdout)["adapted"]["curve"][0]
        assert _read(out)[1]["PANSHARP_MS_PHASE"] == ("1.5000,1.5000" if phase == "corner" else "0.0000,0.0000")
    assert first["corner"] < 0.75 * first["center"], first
