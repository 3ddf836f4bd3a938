"""Tests of pansharp_cli.pipelines.train and the `pansharp train` command on real GeoTIFF tiles."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rasterio
from safetensors.torch import save_file
from typer.testing import CliRunner

import torch

from pansharp_cli.learn import checkpoint, objectives, runlog

from pansharp_cli.transforms import groups
from pansharp_cli.cli import app
from pansharp_cli.errors import PansharpError
from pansharp_cli.experiments.synthetic import write_synthetic_scene
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare
from pansharp_cli.pipelines.train import TrainConfig, TrainingInterrupted, resume, train
from pansharp_cli.learn.weights import load_model

from conftest import make_pair

runner = CliRunner()


@pytest.fixture(scope="module")
def tiles(tmp_path_factory):
    """Four simulated 64-px tiles (3 train, 1 test) from synthetic scenes, 2 % Poisson noise off."""
    root = tmp_path_factory.mktemp("sn")
    for k in range(4):
        write_synthetic_scene(root / "src", size=128, seed=k, key=f"t{k}")
    split = root / "split.json"
    split.write_text(json.dumps({"train": ["t0", "t1", "t2"], "test": ["t3"]}))
    prepare(root / "src", root / "tiles", PrepareOptions(size=64, split_file=split))
    return root / "tiles"


def _losses(run):
    return [r["loss"] for r in runlog.read(run) if r["kind"] == "train"]


def test_short_pan_tilt_run_learns_and_writes_its_run_folder(tiles, tmp_path):
    run = tmp_path / "run"
    rep = train(TrainConfig(tiles=str(tiles), group="pan-tilt", epochs=8, checkpoint_every=5), run)
    assert rep.steps == 24
    ls = _losses(run)
    assert np.mean(ls[-3:]) < 0.7 * np.mean(ls[:3])  # same three tiles, first vs last epoch
    for name in ("config.json", "checkpoint.safetensors", "model.safetensors", "metrics.jsonl", "curve.png"):
        assert (run / name).is_file(), name
    evals = [r for r in runlog.read(run) if r["kind"] == "eval"]
    assert len(evals) == 8 and {"psnr", "ergas", "sam", "qnr", "qnr_paper"} <= set(evals[-1])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["group"] == "pan-tilt" and cfg["model"]["bands"] == 4 and cfg["git_commit"]
    assert cfg["tiles"]["manifest_sha256"] and cfg["physics"]["mtf"]["ms_sigmas"] == [4.0] * 4
    model, info = load_model(run)
    assert info["kind"] == "weights" and info["physics"]["ratio"] == 4
    assert model.config.highpass == 3 and cfg["tiles"]["tile_shape"] == [64, 64]  # 64 px / 20 -> 3


def test_same_seed_gives_the_same_loss_curve(tiles, tmp_path):
    cfg = TrainConfig(tiles=str(tiles), group="perspective", steps=6, noise="none")
    train(cfg, tmp_path / "a")
    train(cfg, tmp_path / "b")
    train(TrainConfig(tiles=str(tiles), group="perspective", steps=6, seed=1), tmp_path / "c")
    assert _losses(tmp_path / "a") == _losses(tmp_path / "b") != _losses(tmp_path / "c")


def test_resume_after_sigkill_continues_exactly(tiles, tmp_path):
    ref, run = tmp_path / "ref", tmp_path / "killed"
    train(TrainConfig(tiles=str(tiles), steps=18, checkpoint_every=4), ref)
    cmd = [sys.executable, "-m", "pansharp_cli.cli", "train", "--tiles", str(tiles), "--steps", "18",
           "--checkpoint-every", "4", "--out", str(run), "-q", "--device", "cpu"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if len(_losses(run)) >= 10 if (run / "metrics.jsonl").exists() else False:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(_losses(run))
    assert 10 <= done < 18
    r = runner.invoke(app, ["train", "--resume", "--out", str(run), "-q"])
    assert r.exit_code == 0, r.stderr
    assert _losses(run) == _losses(ref)  # steps after the last checkpoint were replayed identically


def test_ctrl_c_saves_a_checkpoint_and_resume_finishes(tiles, tmp_path):
    run = tmp_path / "run"

    def interrupt(step, total, rec):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted, match="resume with"):
        train(TrainConfig(tiles=str(tiles), steps=7, checkpoint_every=100), run, progress=interrupt)
    _, meta = checkpoint.load(run / "checkpoint.safetensors")
    assert meta["step"] == 3
    rep = resume(run)
    assert rep.resumed_from == 3 and rep.steps == 7 and len(_losses(run)) == 7
    rep = resume(run, steps=9)  # extend a finished run
    assert rep.steps == 9 and len(_losses(run)) == 9


@pytest.mark.parametrize("group", groups.GROUPS)
def test_every_group_trains_a_few_steps(tiles, tmp_path, group):
    rep = train(TrainConfig(tiles=str(tiles), group=group, steps=2, eval_every=100), tmp_path / "run")
    assert rep.steps == 2 and np.isfinite(_losses(tmp_path / "run")).all()


@pytest.mark.parametrize("loss", objectives.LOSSES)
def test_every_loss_trains_a_few_steps(tiles, tmp_path, loss):
    rep = train(TrainConfig(tiles=str(tiles), loss=loss, group="none", steps=2), tmp_path / "run")
    recs = runlog.read(tmp_path / "run")
    assert rep.steps == 2 and all(np.isfinite(r["loss"]) for r in recs if r["kind"] == "train")
    if loss == "pangan":
        assert "aux" in recs[0]  # the discriminators were trained too


def test_noisy_tiles_switch_to_sure(synthetic_root, tmp_path):
    prepare(synthetic_root, tmp_path / "noisy", PrepareOptions(size=64, gain=0.02, test_fraction=0.5))
    train(TrainConfig(tiles=str(tmp_path / "noisy"), steps=2), tmp_path / "run")
    rec = runlog.read(tmp_path / "run")[0]
    assert {"sure_ms", "sure_pan", "ei"} <= set(rec)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["physics"]["noisy"] is True


def test_full_mode_tiles_train_with_no_reference_metrics_only(tmp_path):
    ms, pan = make_pair(tmp_path / "scene", size=256)
    prepare(ms, tmp_path / "full", PrepareOptions(mode="full", tile_size=64, test_fraction=0.25), pan=pan)
    train(TrainConfig(tiles=str(tmp_path / "full"), steps=3), tmp_path / "run")
    ev = [r for r in runlog.read(tmp_path / "run") if r["kind"] == "eval"][-1]
    assert "qnr" in ev and "psnr" not in ev
    with pytest.raises(PansharpError, match="needs reference tiles"):
        train(TrainConfig(tiles=str(tmp_path / "full"), loss="supervised", steps=1), tmp_path / "sup")


def test_srf_options(tiles, tmp_path):
    for srf, extra in (("regress", {}), ("joint", {}), ("fixed", {"srf_weights": (0.1, 0.3, 0.3, 0.3)})):
        train(TrainConfig(tiles=str(tiles), srf=srf, steps=2, **extra), tmp_path / srf)
        info = json.loads((tmp_path / srf / "config.json").read_text())["physics"]
        assert info["srf_mode"] == srf and len(info["srf_initial"]) == 4


def test_bad_inputs_are_refused_clearly(tiles, tmp_path):
    (tmp_path / "empty").mkdir()
    r = runner.invoke(app, ["train", "--tiles", str(tmp_path / "empty"), "--steps", "1", "--out", str(tmp_path / "r")])
    assert r.exit_code == 1 and "not a prepare folder" in r.stderr
    # mixed band counts
    import shutil
    mixed = tmp_path / "mixed"
    shutil.copytree(tiles, mixed)
    lrms = mixed / "t1" / "lrms.tif"
    with rasterio.open(lrms) as ds:
        prof, a = ds.profile, ds.read()
    prof["count"] = 3
    with rasterio.open(lrms, "w", **prof) as ds:
        ds.write(a[:3])
    r = runner.invoke(app, ["train", "--tiles", str(mixed), "--steps", "1", "--out", str(tmp_path / "r2")])
    assert r.exit_code == 1 and "mixed band counts" in r.stderr
    # existing run folder without --resume / --overwrite
    train(TrainConfig(tiles=str(tiles), steps=1), tmp_path / "done")
    r = runner.invoke(app, ["train", "--tiles", str(tiles), "--steps", "1", "--out", str(tmp_path / "done")])
    assert r.exit_code == 1 and "not empty" in r.stderr
    # resume against tiles that changed since
    manifest = json.loads((tiles / "manifest.json").read_text())
    changed = tmp_path / "changed"
    shutil.copytree(tiles, changed)
    train(TrainConfig(tiles=str(changed), steps=1), tmp_path / "res")
    (changed / "manifest.json").write_text(json.dumps(manifest | {"warnings": ["edited"]}))
    r = runner.invoke(app, ["train", "--resume", "--out", str(tmp_path / "res")])
    assert r.exit_code == 1 and "changed since the run started" in r.stderr
    r = runner.invoke(app, ["train", "--steps", "1"])
    assert r.exit_code == 2  # --tiles missing


def test_weights_are_never_unpickled(tmp_path):
    pt = tmp_path / "model.pt"
    torch.save({"w": torch.zeros(1)}, pt)
    with pytest.raises(PansharpError, match="pickles are never loaded"):
        load_model(pt)
    bare = tmp_path / "bare.safetensors"
    save_file({"w": torch.zeros(1)}, str(bare))
    with pytest.raises(PansharpError, match="without pansharp metadata"):
        load_model(bare)


@pytest.mark.realdata
def test_spacenet_subset_pan_tilt_run_done_when(shared_data, tmp_path):
    """The issue's Done-when on the paper's own tiles (64-px crops for speed): a pan-tilt run
    lowers its loss, writes metrics, a curve and safetensors, and resumes after a SIGKILL."""
    src = shared_data / "spacenet4-subset"
    tiles = tmp_path / "tiles"
    prepare(src, tiles, PrepareOptions(size=64, split_file=src / "split.json"))
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "pansharp_cli.cli", "train", "--tiles", str(tiles), "--group", "pan-tilt",
           "--epochs", "3", "--checkpoint-every", "4", "--out", str(run), "-q", "--device", "cpu"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and not (
            (run / "metrics.jsonl").exists() and len(_losses(run)) >= 13):
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (run / "model.safetensors").exists()  # killed before the end
    r = runner.invoke(app, ["train", "--resume", "--out", str(run), "-q"])
    assert r.exit_code == 0, r.stderr
    ls = _losses(run)
    assert len(ls) == 30 and np.mean(ls[20:]) < np.mean(ls[:10])  # epoch 3 vs epoch 1, same tiles
    for name in ("checkpoint.safetensors", "model.safetensors", "curve.png", "config.json"):
        assert (run / name).is_file()
    assert [r["step"] for r in runlog.read(run) if r["kind"] == "eval"] == [10, 20, 30]


def test_fine_tuning_starts_from_the_given_weights(tiles, tmp_path, synthetic_root):
    base = tmp_path / "base"
    train(TrainConfig(tiles=str(tiles), steps=3, highpass=5), base)
    # other tiles (bigger), same bands: the model keeps the initial weights' configuration
    prepare(synthetic_root, tmp_path / "other", PrepareOptions(size=0, test_fraction=0.5))
    tuned = tmp_path / "tuned"
    train(TrainConfig(tiles=str(tmp_path / "other"), steps=2, init=str(base)), tuned)
    cfg = json.loads((tuned / "config.json").read_text())
    assert cfg["model"]["highpass"] == 5 and cfg["init"]["sha256"]
    m0, _ = load_model(base)
    m1, _ = load_model(tuned)
    assert not torch.equal(m0.tail.weight, m1.tail.weight)  # it trained on from there
    with pytest.raises(PansharpError, match="initial model has 3 bands"):
        from pansharp_cli.learn.nets import PanNet, PanNetConfig
        from pansharp_cli.learn.weights import save_weights
        save_weights(tmp_path / "w3.safetensors", PanNet(PanNetConfig(bands=3, highpass=5)), {})
        train(TrainConfig(tiles=str(tiles), steps=1, init=str(tmp_path / "w3.safetensors")), tmp_path / "bad")


@pytest.mark.parametrize("kw,message", [
    (dict(resume=True), "--resume needs --out RUN_FOLDER"),
    (dict(), "--tiles is required (a prepare folder)"),
    (dict(tiles="t", steps=2, epochs=1), "give --epochs or --steps, not both"),
    (dict(tiles="t", settings={"srf": "average", "srf_weights": (1.0, 2.0)}),
     "--srf-weights is used by --srf fixed only (got --srf average)"),
    (dict(tiles="t", settings={"srf": "fixed"}), "--srf fixed needs --srf-weights"),
    (dict(tiles="t", settings={"lr": -1.0}), "--lr -1: must be a finite number >= 0"),
    (dict(tiles="t", settings={"tile": 3}), "not settings of a run: tile"),
])
def test_the_train_request_refuses_what_the_command_line_refuses(kw, message):
    """Issue 19: the checks of `pansharp train` live in the library's request."""
    from pansharp_cli.errors import UsageError
    from pansharp_cli.pipelines.train import TrainRequest

    with pytest.raises(UsageError) as e:
        TrainRequest(**kw)
    assert message in str(e.value)


def test_tiles_decimated_at_a_phase_train_with_the_physics_at_it(tmp_path):
    """``prepare --lr-phase toolbox`` tiles: training takes the phase from the manifest (the MTF
    shifted, the network's upsampler there), so its first loss, from the shipped model, is well
    below that of the same tiles whose manifest claims the center grid (the physics then off the
    data by 2 pan px; measured 0.00105 against 0.00196)."""
    from pansharp_cli.learn.weights import default_model
    from pansharp_cli.physics.kernels import MTF

    root = tmp_path / "sn"
    for k in range(2):
        write_synthetic_scene(root / "src", size=128, seed=k, key=f"t{k}")
    split = root / "split.json"
    split.write_text(json.dumps({"train": ["t0", "t1"], "test": []}))
    prepare(root / "src", root / "tiles", PrepareOptions(size=64, split_file=split, lr_phase="toolbox",
                                                         mtf=MTF(ratio=4, sensor="QB")))  # a sensor's blur, not σ = r
    man = json.loads((root / "tiles" / "manifest.json").read_text())
    assert man["parameters"]["lr_phase"] == [2.0, 2.0]
    first = {}
    for name, phase in (("stated", [2.0, 2.0]), ("ignored", [0.0, 0.0])):
        man["parameters"]["lr_phase"] = phase
        (root / "tiles" / "manifest.json").write_text(json.dumps(man))
        rep = train(TrainConfig(tiles=str(root / "tiles"), steps=1, seed=0, group="pan-tilt", init=str(default_model())),
                    tmp_path / name)
        first[name] = rep.first_loss
    assert first["stated"] < 0.8 * first["ignored"], first
