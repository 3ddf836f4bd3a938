"""The bad-input and fault matrix (issue 7): every mistake a user can make gets a clean answer.

One parametrised table runs each case through the real CLI on tiny GeoTIFFs written here, and
asserts, for every case:

* the exit code (0 success, 1 data error, 2 usage error);
* one stderr line naming the file or the option (``says``), and no traceback;
* nothing left at or next to any output path: after a refused command, every file under the
  test's folder is byte-identical to before and no file appeared (no temporaries either);
* the inputs unchanged (the same sha256 before and after), also when the command succeeds.

Faults that need a real process (SIGTERM, SIGKILL, a closed stdout) follow the table and send
real signals to a real ``pansharp`` subprocess. Two cases of the list that opened the issue live
with their modules: the exact resume after SIGKILL (``test_train``) and the seamless windows
(``test_infer``, ``test_weights``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine
from typer.testing import CliRunner

from pansharp_cli.learn import runlog
from pansharp_cli.cli import app
from pansharp_cli.io.pairing import lr_grid_transform
from pansharp_cli.experiments.synthetic import write_synthetic_scene
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare
from pansharp_cli.pipelines.train import TrainConfig, train

from conftest import PAN_T, UTM, make_pair, write_tif

runner = CliRunner()
PANSHARP = [sys.executable, "-m", "pansharp_cli.cli"]


# ---------------------------------------------------------------- the world a case runs in


class World:
    """Inputs under ``root/in``, outputs under ``root/out``; the command runs in ``root/work``."""

    def __init__(self, root: Path):
        self.root = root
        self.inp, self.out, self.work = root / "in", root / "out", root / "work"
        for d in (self.inp, self.out, self.work):
            d.mkdir()
        self.ms, self.pan = make_pair(self.inp / "scene", size=64)
        self.tiny_ms, self.tiny_pan = make_pair(self.inp / "tiny", size=8)
        self.spacenet = self.inp / "spacenet"
        for k in range(3):
            write_synthetic_scene(self.spacenet, size=64, seed=k, key=f"t{k}")
        self.tiles = self.inp / "tiles"
        split = self.inp / "split.json"
        split.write_text(json.dumps({"train": ["t0", "t1"], "test": ["t2"]}))
        prepare(self.spacenet, self.tiles, PrepareOptions(size=32, split_file=split))
        self.run = None

    def finished_run(self, steps: int = 2) -> Path:
        """A run of ``steps`` steps that has completed (inputs of the resume cases)."""
        self.run = self.inp / "run"
        train(TrainConfig(tiles=str(self.tiles), steps=steps, eval_every=100), self.run)
        return self.run


def snapshot(root: Path) -> dict[str, str]:
    """Every file under ``root`` (hidden ones too) and its sha256; every folder as ``<dir>``."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(root))] = f"-> {os.readlink(p)}"
        elif p.is_file():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif p.is_dir():
            out[str(p.relative_to(root))] = "<dir>"
    return out


@dataclass
class Case:
    id: str
    argv: Callable[[World], list]
    code: int
    says: tuple[str, ...]  # substrings of one stderr line (the file or option named)
    setup: Callable[[World], None] | None = None
    outputs: Callable[[World], list[Path]] = field(default=lambda w: [])  # may appear (code 0)
    stdout: str | None = None  # a substring expected on stdout
    errors: int = 1  # error lines expected when the exit code is not 0 (one per failed scene)
    env: Callable[[World], dict] | None = None  # environment variables of the command


def _ms_copy_with(w: World, name: str, **kw) -> Path:
    """A copy of the scene's MS with some property changed (written with rasterio directly)."""
    with rasterio.open(w.ms) as ds:
        a, prof = ds.read(), ds.profile
    prof.update(kw)
    p = w.inp / "scene" / name
    with rasterio.open(p, "w", **prof) as ds:
        ds.write(a.astype(prof["dtype"]))
    return p


def _fused(w: World) -> None:
    """An infer output to score: out/f.tif."""
    runner.invoke(app, [str(a) for a in ("infer", w.ms, "--pan", w.pan, "-o", w.out / "f.tif", "--method", "hcs",
                                         "-q")])


def _symlink_to_ms(w: World) -> None:
    (w.out / "link.tif").symlink_to(w.ms)


def _hardlink_to_pan(w: World) -> None:
    os.link(w.pan, w.out / "hard.tif")


def _truncated(w: World) -> None:
    big_ms, big_pan = make_pair(w.inp / "big", size=256)
    big_pan.write_bytes(big_pan.read_bytes()[:2000])


def _junk(w: World) -> None:
    (w.inp / "junk.tif").write_text("not a raster")


def _crs(w: World) -> None:
    make_pair(w.inp / "crs", ms_crs=CRS.from_epsg(4326))


def _ratio(w: World) -> None:
    make_pair(w.inp / "ratio", ms_transform=Affine(1.25, 0, 500000.0, 0, -1.25, 4000000.0))


def _three_band_pan(w: World) -> None:
    write_tif(w.inp / "pan3.tif", np.ones((3, 64, 64), np.uint16), transform=PAN_T)


def _all_nodata(w: World) -> None:
    ms, _ = make_pair(w.inp / "empty", ms_nodata=0)
    with rasterio.open(ms, "r+") as ds:
        ds.write(np.zeros((4, 16, 16), np.uint16))


def _nan_ms(w: World) -> None:
    d = w.inp / "nan"
    d.mkdir()
    write_tif(d / "pan.tif", np.full((1, 64, 64), 0.5, np.float32), transform=PAN_T)
    write_tif(d / "ms.tif", np.full((4, 16, 16), np.nan, np.float32), transform=lr_grid_transform(PAN_T, 4))


def _unwritable_dir(w: World) -> Path:
    """A folder this process cannot write into (root may write anywhere but /sys)."""
    if os.geteuid() != 0:
        d = w.root / "ro"
        d.mkdir(exist_ok=True)
        d.chmod(0o555)
        return d
    if not Path("/sys").is_dir():
        pytest.skip("running as root without /sys: no folder is unwritable")
    return Path("/sys")


def _batch_without_a_pan(w: World) -> None:
    for k in "abc":
        write_synthetic_scene(w.inp / "batch", size=64, seed=ord(k), key=k)
    (w.inp / "batch" / "PAN" / "PAN_c.tif").unlink()


def _list_with_bad_entries(w: World) -> None:
    for k in range(2):
        make_pair(w.inp / "many" / f"s{k}", seed=k)
    (w.inp / "many" / "nopan").mkdir()
    shutil.copy(w.ms, w.inp / "many" / "nopan" / "ms.tif")
    (w.inp / "list.txt").write_text("many/s0\nmany/missing/ms.tif\nmany/nopan/ms.tif\nmany/s1/ms.tif\n")


def _list_of_two(w: World) -> None:
    for k in range(2):
        make_pair(w.inp / "many" / f"s{k}", seed=k)
    (w.inp / "two.txt").write_text("many/s0\nmany/s1/ms.tif\n")


def _list_naming_an_input_as_output(w: World) -> None:
    d = w.inp / "flat"
    d.mkdir()
    shutil.copy(w.ms, d / "x_ms.tif")
    shutil.copy(w.pan, d / "x_pan.tif")
    (w.inp / "flat.txt").write_text("flat/x_ms.tif\n")


def _run_without_checkpoint(w: World) -> None:
    w.finished_run()
    (w.run / "checkpoint.safetensors").unlink()
    (w.run / "model.safetensors").unlink()


def _folder_without_config(w: World) -> None:
    (w.inp / "notarun").mkdir()
    (w.inp / "notarun" / "notes.txt").write_text("hello")


MODELS = Path(__file__).parents[1] / "models"
DEFAULT = MODELS / "spacenet4-osman-sensor-gdd-pan-tilt.safetensors"
ADAPT = ["--adapt", "--adapt-steps", "1", "--device", "cpu"]


def _default_copy(w: World) -> dict:
    """``PANSHARP_DEFAULT_MODEL`` pointing at a copy of the shipped default model in the inputs."""
    return {"PANSHARP_DEFAULT_MODEL": str(w.inp / "default.safetensors")}


def _copy_default(w: World) -> None:
    shutil.copy(DEFAULT, w.inp / "default.safetensors")


def _fifo(w: World) -> None:
    os.mkfifo(w.out / "fifo.tif")
    os.mkfifo(w.out / "fifo.png")
    os.mkfifo(w.out / "fifo.safetensors")


def _char_device(w: World) -> None:
    """A character device like /dev/null (1, 3), made in the test's folder (root only)."""
    if os.geteuid() != 0:
        pytest.skip("making a character device needs root")
    os.mknod(w.out / "null.tif", 0o666 | stat.S_IFCHR, os.makedev(1, 3))


def _mine(w: World) -> None:
    """A folder of the user's that no pansharp command wrote."""
    (w.out / "mine").mkdir()
    (w.out / "mine" / "thesis.txt").write_text("years of work")


def _foreign_batch_output(w: World) -> None:
    (w.out / "fused").mkdir()
    (w.out / "fused" / "t0.tif").write_text("not ours")


def _float_pair(w: World, where: str, inf_in: str, size: int = 64) -> None:
    """A float32 pair in [0, 1] with +inf and -inf pixels in the ``inf_in`` file."""
    d = w.inp / where
    d.mkdir()
    rng = np.random.default_rng(3)
    ms = rng.uniform(0.1, 0.9, (4, size // 4, size // 4)).astype(np.float32)
    pan = (np.kron(ms.mean(0), np.ones((4, 4))) + rng.normal(0, 0.01, (size, size))).astype(np.float32)[None]
    target = ms if inf_in == "ms" else pan
    target[..., 2, 3], target[..., 5, 9] = np.inf, -np.inf
    write_tif(d / "pan.tif", pan, transform=PAN_T)
    write_tif(d / "ms.tif", ms, transform=lr_grid_transform(PAN_T, 4))


def _replaced_ms(w: World) -> None:
    """out/f.tif fused from the scene; then the MS replaced by another image (same name)."""
    _fused(w)
    with rasterio.open(w.ms, "r+") as ds:
        a = ds.read()
        ds.write(a[::-1].copy())


S, P = "scene/ms.tif", "scene/pan.tif"
infer = ["infer"]
hcs = ["--method", "hcs"]


CASES = [
    # -- §1 data loss: an output is never an input, whatever --overwrite says
    Case("infer-o-is-the-ms", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.ms, *hcs, "--overwrite"],
         2, ("-o", "ms.tif", "is the input")),
    Case("infer-o-is-the-pan", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.pan, *hcs, "--overwrite"],
         2, ("-o", "pan.tif", "is the input")),
    Case("infer-o-spelled-with-dotdot", lambda w: [*infer, w.ms, "--pan", w.pan, "-o",
                                                   f"{w.inp}/scene/../scene/ms.tif", *hcs, "--overwrite"],
         2, ("is the input",)),
    Case("infer-o-is-a-symlink-to-the-ms", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "link.tif", *hcs,
                                                      "--overwrite"],
         2, ("link.tif", "is the input"), setup=_symlink_to_ms),
    Case("infer-o-is-a-hard-link-to-the-pan", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "hard.tif", *hcs,
                                                         "--overwrite"],
         2, ("hard.tif", "is the input"), setup=_hardlink_to_pan),
    Case("infer-preview-is-the-pan", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                                "--preview", w.pan, "--overwrite"],
         2, ("--preview", "pan.tif")),
    Case("infer-preview-is-the-output", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                                   "--preview", w.out / "f.tif"],
         2, ("--preview", "f.tif", "is the output")),
    Case("infer-o-is-the-model", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.inp / "m.safetensors",
                                            "--model", w.inp / "m.safetensors", "--overwrite"],
         2, ("m.safetensors", "is the input"),
         setup=lambda w: shutil.copy(Path(__file__).parents[1] / "models" / "spacenet4-gdd-pan-tilt.safetensors",
                                     w.inp / "m.safetensors")),
    Case("infer-many-o-inside-the-source", lambda w: [*infer, w.spacenet, "-o", w.spacenet / "fused", "--method",
                                                      "interp"],
         2, ("-o", "inside the input folder")),
    Case("infer-many-o-is-the-source", lambda w: [*infer, w.spacenet, "-o", w.spacenet, "--method", "interp",
                                                  "--overwrite"],
         2, ("-o", "is the input")),
    Case("infer-many-o-may-hold-the-list-and-scenes", lambda w: [*infer, w.inp / "two.txt", "-o", w.inp,
                                                                 "--method", "interp", "-q"],
         0, (), setup=_list_of_two, outputs=lambda w: [w.inp / "s0.tif", w.inp / "s1.tif"]),
    Case("infer-many-output-would-be-a-listed-ms", lambda w: [*infer, w.inp / "flat.txt", "-o", w.inp / "flat",
                                                              "--method", "interp", "--overwrite"],
         1, ("x_ms.tif", "is the input"), setup=_list_naming_an_input_as_output),
    Case("prepare-out-is-src", lambda w: ["prepare", w.spacenet, w.spacenet, "--size", 32, "--overwrite"],
         2, ("OUT", "spacenet", "is the input")),
    Case("prepare-out-contains-src", lambda w: ["prepare", w.spacenet, w.inp, "--size", 32, "--overwrite"],
         2, ("OUT", "contains the input")),
    Case("prepare-out-inside-src", lambda w: ["prepare", w.spacenet, w.spacenet / "PAN" / "tiles", "--size", 32],
         2, ("OUT", "inside the input folder")),
    Case("prepare-full-out-holds-the-ms", lambda w: ["prepare", w.ms, w.inp / "scene", "--mode", "full", "--pan",
                                                     w.pan, "--tile-size", 32, "--overwrite"],
         2, ("OUT", "contains the input", "ms.tif")),
    Case("train-out-is-the-tiles", lambda w: ["train", "--tiles", w.tiles, "--out", w.tiles, "--steps", 1,
                                              "--overwrite"],
         2, ("--out", "is the input")),
    Case("train-out-inside-the-tiles", lambda w: ["train", "--tiles", w.tiles, "--out", w.tiles / "run", "--steps", 1],
         2, ("--out", "inside the input folder")),
    Case("train-out-holds-the-init-weights", lambda w: ["train", "--tiles", w.tiles, "--out", w.run, "--steps", 1,
                                                        "--init", w.run / "model.safetensors", "--overwrite"],
         2, ("--out", "model.safetensors"), setup=lambda w: w.finished_run()),
    # -- §2 what used to end in a traceback
    Case("infer-sigma-1e6", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--sigma", "1e6"],
         2, ("pan.tif", "--sigma 1e+06", "below")),
    Case("infer-default-model-sigma-1e6", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", "--sigma",
                                                     "1e6"],
         2, ("pan.tif", "--sigma 1e+06")),
    Case("score-sigma-1e6", lambda w: ["score", w.out / "f.tif", "--sigma", "1e6"],
         2, ("pan.tif", "--sigma 1e+06"),
         setup=lambda w: runner.invoke(app, [str(a) for a in (*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                              *hcs, "-q")])),
    Case("score-bidx-out-of-range", lambda w: ["score", w.out / "f.tif", "-b", "9"], 1, ("ms.tif", "band 9"),
         setup=_fused),
    Case("score-bands-do-not-match", lambda w: ["score", w.out / "f.tif", "-b", "1,2,3"], 1, ("f.tif", "4 bands", "3"),
         setup=_fused),
    Case("score-jobs-0", lambda w: ["score", w.out / "f.tif", "-j", "0"], 2, ("-j",), setup=_fused),
    Case("score-plot-folder-missing", lambda w: ["score", w.out / "f.tif", "--plot", w.out / "nodir" / "p.png"],
         1, ("nodir", "does not exist"), setup=_fused),
    Case("score-plot-onto-an-input", lambda w: ["score", w.out / "f.tif", "--plot", w.ms], 2, ("--plot", "is the input"),
         setup=_fused),
    Case("score-plot-onto-an-input-overwrite", lambda w: ["score", w.out / "f.tif", "--plot", w.pan, "--overwrite"],
         2, ("--plot", "is the input", "pan.tif"), setup=_fused),
    Case("prepare-lr-phase-auto", lambda w: ["prepare", w.spacenet, w.out / "tiles", "--size", 32, "--lr-phase", "auto"],
         2, ("--lr-phase auto", "at a phase you state")),
    Case("prepare-full-lr-phase", lambda w: ["prepare", w.ms, w.out / "tiles", "--mode", "full", "--pan", w.pan,
                                             "--lr-phase", "corner"],
         2, ("--lr-phase corner", "full-resolution tiles are cut")),
    Case("prepare-sigma-1e6", lambda w: ["prepare", w.spacenet, w.out / "tiles", "--size", 32, "--sigma", "1e6"],
         2, ("--size 32", "--sigma 1e+06")),
    Case("prepare-native-size-sigma-1e6", lambda w: ["prepare", w.spacenet, w.out / "tiles", "--size", 0, "--sigma",
                                                     "1e6"],
         2, ("--sigma 1e+06",)),
    Case("infer-nodata-minus-1", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--nodata",
                                            "-1"],
         2, ("--nodata -1", "uint16")),
    Case("infer-nodata-70000", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--nodata",
                                          "70000"],
         2, ("--nodata 70000", "uint16")),
    Case("infer-nodata-nan", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--nodata", "nan"],
         2, ("--nodata nan", "uint16")),
    Case("train-resume-finished-run", lambda w: ["train", "--resume", "--out", w.run],
         0, ("run is complete", "--epochs N"), setup=lambda w: w.finished_run()),
    Case("train-resume-finished-run-same-epochs", lambda w: ["train", "--resume", "--out", w.run, "--steps", 2],
         0, ("run is complete",), setup=lambda w: w.finished_run()),
    Case("train-resume-finished-run-fewer-epochs", lambda w: ["train", "--resume", "--out", w.run, "--epochs", 1],
         2, ("--epochs 1", "already done 4", "--epochs N (N above 2)"), setup=lambda w: w.finished_run(steps=4)),
    # -- §3 faults (the signal cases are below the table)
    Case("train-resume-with-other-tiles", lambda w: ["train", "--resume", "--out", w.run, "--tiles", w.spacenet],
         2, ("--tiles", "keeps its tiles"), setup=lambda w: w.finished_run()),
    Case("train-resume-with-other-settings", lambda w: ["train", "--resume", "--out", w.run, "--lr", "0.1"],
         2, ("--lr",), setup=lambda w: w.finished_run()),
    Case("train-resume-before-the-first-checkpoint", lambda w: ["train", "--resume", "--out", w.run, "-q"],
         0, (), setup=_run_without_checkpoint, outputs=lambda w: [w.run / "checkpoint.safetensors",
                                                                 w.run / "model.safetensors",
                                                                 w.run / "metrics.jsonl", w.run / "curve.png"]),
    Case("train-resume-not-a-run", lambda w: ["train", "--resume", "--out", w.inp / "notarun"],
         1, ("notarun", "no config.json"), setup=_folder_without_config),
    Case("train-failing-early-leaves-no-runs-folder", lambda w: ["train", "--tiles", w.spacenet, "--steps", 1],
         1, ("spacenet", "pansharp prepare")),
    # -- §4 batch mode
    Case("infer-many-folder-scene-without-pan", lambda w: [*infer, w.inp / "batch", "-o", w.out / "fused",
                                                           "--method", "interp", "--json"],
         1, ("MS_c.tif", "no pan"), setup=_batch_without_a_pan,
         outputs=lambda w: [w.out / "fused" / "a.tif", w.out / "fused" / "b.tif"], stdout='"output": null'),
    Case("infer-many-list-with-missing-and-panless-entries",
         lambda w: [*infer, w.inp / "list.txt", "-o", w.out / "fused", "--method", "interp"],
         1, ("missing", "list.txt"), setup=_list_with_bad_entries, errors=2,
         outputs=lambda w: [w.out / "fused" / "s0.tif", w.out / "fused" / "s1.tif"]),
    Case("infer-many-unwritable-folder-said-once",
         lambda w: [*infer, w.inp / "list.txt", "-o", _unwritable_dir(w) / "fused", "--method", "interp"],
         1, ("fused",), setup=_list_with_bad_entries),
    # -- §5 validation at the edge
    Case("infer-co-unknown-value", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--co",
                                              "COMPRESS=NOPE"],
         2, ("--co COMPRESS=NOPE", "NOPE")),
    Case("infer-co-unknown-name", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--co",
                                             "FOO=bar"],
         2, ("--co FOO=bar",)),
    Case("infer-cog-co-for-gtiff-only", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--cog",
                                                   "--co", "TILED=YES"],
         2, ("--co TILED=YES", "COG")),
    Case("infer-srf-weights-negative", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", "--method",
                                                  "brovey", "--srf", "fixed", "--srf-weights", "-1,1,1,1"],
         2, ("--srf-weights", "negative")),
    Case("infer-srf-weights-all-zero", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", "--method",
                                                  "brovey", "--srf", "fixed", "--srf-weights", "0,0,0,0"],
         2, ("--srf-weights", "positive")),
    Case("train-srf-weights-negative", lambda w: ["train", "--tiles", w.tiles, "--steps", 1, "--srf", "fixed",
                                                  "--srf-weights", "1,-1,1,1"],
         2, ("--srf-weights", "negative")),
    Case("infer-srf-weights-without-fixed", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                       "--method", "brovey", "--srf-weights", "1,1,1,1"],
         2, ("--srf-weights", "--srf fixed")),
    Case("infer-window-below-the-halo-is-raised", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                             *hcs, "--window", 16],
         0, ("--window 16", "halo", "using --window"), outputs=lambda w: [w.out / "f.tif"]),
    Case("infer-sigma-0", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--sigma", 0],
         2, ("--sigma",)),
    Case("score-sigma-negative", lambda w: ["score", w.ms, "--ms", w.ms, "--pan", w.pan, "--sigma", -1],
         2, ("--sigma",)),
    Case("infer-image-too-small-names-the-file", lambda w: [*infer, w.tiny_ms, "--pan", w.tiny_pan, "-o",
                                                            w.out / "f.tif", *hcs],
         2, ("tiny/pan.tif", "too small")),
    Case("infer-flag-given-a-value", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                                "--overwrite", "true"],
         2, ("--overwrite is a flag",)),
    Case("train-tiles-is-a-raw-spacenet-folder", lambda w: ["train", "--tiles", w.spacenet, "--steps", 1, "--out",
                                                            w.out / "run"],
         1, ("spacenet", "not a prepare folder", "pansharp prepare")),
    Case("train-tiles-missing", lambda w: ["train", "--tiles", w.inp / "nope", "--steps", 1, "--out", w.out / "run"],
         1, ("nope", "does not exist")),
    Case("infer-without-pan-names-the-pan-it-chose", lambda w: [*infer, w.ms, "-o", w.out / "f.tif", *hcs],
         0, ("note:", "scene/pan.tif"), outputs=lambda w: [w.out / "f.tif"]),
    # -- the list that opened the issue (each held already; kept here so that it stays so)
    Case("missing-file", lambda w: [*infer, w.inp / "nope.tif", "-o", w.out / "f.tif", *hcs],
         1, ("nope.tif", "no such file")),
    Case("missing-file-score", lambda w: ["score", w.inp / "nope.tif"], 1, ("nope.tif", "no such file")),
    Case("truncated-file", lambda w: [*infer, w.inp / "big" / "ms.tif", "--pan", w.inp / "big" / "pan.tif", "-o",
                                      w.out / "f.tif", *hcs],
         1, ("big/pan.tif",), setup=_truncated),
    Case("not-a-raster", lambda w: [*infer, w.inp / "junk.tif", "--pan", w.pan, "-o", w.out / "f.tif", *hcs],
         1, ("junk.tif", "not a readable raster"), setup=_junk),
    Case("crs-mismatch", lambda w: [*infer, w.inp / "crs" / "ms.tif", "--pan", w.inp / "crs" / "pan.tif", "-o",
                                    w.out / "f.tif", *hcs],
         1, ("ms.tif", "pan.tif", "CRS differ"), setup=_crs),
    Case("non-integer-ratio", lambda w: [*infer, w.inp / "ratio" / "ms.tif", "--pan", w.inp / "ratio" / "pan.tif",
                                         "-o", w.out / "f.tif", *hcs],
         1, ("ms.tif", "ratio 2.5"), setup=_ratio),
    Case("pan-with-three-bands", lambda w: [*infer, w.ms, "--pan", w.inp / "pan3.tif", "-o", w.out / "f.tif", *hcs],
         1, ("pan3.tif", "3 bands"), setup=_three_band_pan),
    Case("model-expects-other-band-count", lambda w: [*infer, w.ms, "--pan", w.pan, "-b", "1,2,3", "--method", "model", "-o",
                                                      w.out / "f.tif"],
         1, ("expects 4 MS bands",)),
    Case("all-nodata", lambda w: [*infer, w.inp / "empty" / "ms.tif", "--pan", w.inp / "empty" / "pan.tif", "-o",
                                  w.out / "f.tif", *hcs],
         1, ("ms.tif", "no valid pixel"), setup=_all_nodata),
    Case("nan-data", lambda w: [*infer, w.inp / "nan" / "ms.tif", "--pan", w.inp / "nan" / "pan.tif", "-o",
                                w.out / "f.tif", *hcs],
         1, ("ms.tif", "NaN"), setup=_nan_ms),
    Case("unwritable-output-folder", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", _unwritable_dir(w) / "f.tif", *hcs],
         1, ("not writable",)),
    Case("unwritable-prepare-folder", lambda w: ["prepare", w.spacenet, _unwritable_dir(w) / "tiles", "--size", 32],
         1, ("not writable",)),
    Case("output-folder-missing", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "nodir" / "f.tif", *hcs],
         1, ("nodir", "does not exist")),
    Case("prepare-source-missing", lambda w: ["prepare", w.inp / "nope", w.out / "tiles"], 1, ("nope", "no such file")),
    Case("prepare-source-empty", lambda w: ["prepare", w.inp / "emptydir", w.out / "tiles"],
         1, ("emptydir", "no SpaceNet-style tiles"), setup=lambda w: (w.inp / "emptydir").mkdir()),
    Case("existing-output-without-overwrite", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "old.tif", *hcs],
         1, ("old.tif", "already exists", "--overwrite"), setup=lambda w: (w.out / "old.tif").write_text("mine")),
    # -- issue 17 §1: data loss
    Case("adapt-save-onto-the-default-model", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                                         "--adapt-save", w.inp / "default.safetensors", "--overwrite"],
         2, ("--adapt-save", "default.safetensors", "is the input"), setup=_copy_default, env=_default_copy),
    Case("adapt-save-onto-the-init-model", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                                      "--model", w.inp / "default.safetensors",
                                                      "--adapt-save", w.inp / "default.safetensors", "--overwrite"],
         2, ("--adapt-save", "is the input"), setup=_copy_default),
    Case("adapt-save-into-the-models-folder", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                                         "--adapt-save", MODELS / "new.safetensors"],
         2, ("new.safetensors", "models folder")),
    Case("infer-o-into-the-models-folder", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", MODELS / "f.tif", *hcs],
         2, ("f.tif", "models folder")),
    Case("infer-preview-onto-the-default-model-card", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                                 *hcs, "--preview", MODELS / "x.png", "--overwrite"],
         2, ("x.png", "models folder")),
    Case("prepare-overwrite-a-foreign-folder", lambda w: ["prepare", w.spacenet, w.out / "mine", "--size", 32,
                                                          "--overwrite"],
         2, ("OUT", "mine", "no manifest.json", "pansharp prepare"), setup=_mine),
    Case("prepare-overwrite-its-own-output", lambda w: ["prepare", w.spacenet, w.out / "again", "--size", 32,
                                                        "--overwrite", "-q"],
         0, (), setup=lambda w: prepare(w.spacenet, w.out / "again", PrepareOptions(size=32)),
         outputs=lambda w: [w.out / "again" / "manifest.json", *(w.out / "again" / f"t{k}" for k in range(3))]),
    Case("train-out-overwrite-a-foreign-folder", lambda w: ["train", "--tiles", w.tiles, "--out", w.out / "mine",
                                                            "--steps", 1, "--overwrite"],
         2, ("--out", "mine", "no config.json"), setup=_mine),
    Case("infer-many-overwrite-a-foreign-file", lambda w: [*infer, w.spacenet, "-o", w.out / "fused", "--method",
                                                           "interp", "--overwrite", "-q"],
         1, ("t0.tif", "not a pansharp output"), setup=_foreign_batch_output,
         outputs=lambda w: [w.out / "fused" / "t1.tif", w.out / "fused" / "t2.tif"]),
    Case("adapt-save-overwrite-a-foreign-file", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                                           "--adapt-save", w.out / "notes.safetensors", "--overwrite"],
         2, ("--adapt-save", "notes.safetensors", "not pansharp weights"),
         setup=lambda w: (w.out / "notes.safetensors").write_text("mine")),
    Case("infer-o-a-fifo", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "fifo.tif", *hcs, "--overwrite"],
         2, ("fifo.tif", "a FIFO", "regular files"), setup=_fifo),
    Case("infer-o-a-character-device", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "null.tif", *hcs,
                                                  "--overwrite"],
         2, ("null.tif", "a character device"), setup=_char_device),
    Case("infer-preview-a-fifo", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--preview",
                                            w.out / "fifo.png", "--overwrite"],
         2, ("fifo.png", "a FIFO"), setup=_fifo),
    Case("score-plot-a-fifo", lambda w: ["score", w.out / "f.tif", "--plot", w.out / "fifo.png", "--overwrite"],
         2, ("fifo.png", "a FIFO"), setup=lambda w: (_fused(w), _fifo(w))),
    Case("adapt-save-a-fifo", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT, "--adapt-save",
                                         w.out / "fifo.safetensors", "--overwrite"],
         2, ("fifo.safetensors", "a FIFO"), setup=_fifo),
    # -- issue 17 §2: silent wrong numbers
    Case("score-against-a-replaced-ms", lambda w: ["score", w.out / "f.tif"],
         1, ("scene/ms.tif", "not the file", "f.tif", "fingerprint"), setup=_replaced_ms),
    Case("infer-o-png", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "out.png", *hcs],
         2, ("-o", "out.png", "GeoTIFF", "*.tif")),
    Case("infer-o-without-extension", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "out", *hcs],
         2, ("-o", "no extension")),
    Case("infer-preview-not-png", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--preview",
                                             w.out / "p.jpg"],
         2, ("--preview", "p.jpg", "*.png")),
    Case("score-plot-not-png", lambda w: ["score", w.out / "f.tif", "--plot", w.out / "p.pdf"],
         2, ("--plot", "p.pdf", "*.png"), setup=_fused),
    # -- issue 17 §3: every number checked at the edge
    Case("infer-sigma-inf", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--sigma", "inf"],
         2, ("--sigma", "finite")),
    Case("infer-sigma-1e400", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--sigma",
                                         "1e400"],
         2, ("--sigma", "finite")),
    Case("score-sigma-inf", lambda w: ["score", w.out / "f.tif", "--sigma", "inf"], 2, ("--sigma", "finite"),
         setup=_fused),
    Case("prepare-sigma-inf", lambda w: ["prepare", w.spacenet, w.out / "tiles", "--size", 32, "--sigma", "inf"],
         2, ("--sigma", "finite")),
    Case("infer-hcs-smooth-100001", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                               "--hcs-smooth", "100001"],
         2, ("pan.tif", "--hcs-smooth 100001", "at most 127")),
    Case("infer-adapt-seed-above-2-63", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                                   "--seed", str(2**63)],
         2, ("--seed",)),
    Case("train-seed-above-2-63", lambda w: ["train", "--tiles", w.tiles, "--steps", 1, "--seed", str(2**64)],
         2, ("--seed",)),
    Case("infer-adapt-inf-pan-pixels-are-invalid", lambda w: [*infer, w.inp / "infpan" / "ms.tif", "--pan",
                                                              w.inp / "infpan" / "pan.tif", "-o", w.out / "f.tif",
                                                              *ADAPT, "--model", DEFAULT, "-q"],
         0, (), setup=lambda w: _float_pair(w, "infpan", "pan", size=256), outputs=lambda w: [w.out / "f.tif"]),
    Case("brovey-regress-inf-ms-pixels-are-invalid", lambda w: [*infer, w.inp / "infms" / "ms.tif", "--pan",
                                                                w.inp / "infms" / "pan.tif", "-o", w.out / "f.tif",
                                                                "--method", "brovey", "--srf", "regress", "-q"],
         0, (), setup=lambda w: _float_pair(w, "infms", "ms"), outputs=lambda w: [w.out / "f.tif"]),
    Case("brovey-regress-inf-pan-pixels-are-invalid", lambda w: [*infer, w.inp / "infpan" / "ms.tif", "--pan",
                                                                 w.inp / "infpan" / "pan.tif", "-o", w.out / "f.tif",
                                                                 "--method", "brovey", "--srf", "regress", "-q"],
         0, (), setup=lambda w: _float_pair(w, "infpan", "pan"), outputs=lambda w: [w.out / "f.tif"]),
    Case("infer-scale-inf", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--scale", "inf"],
         2, ("--scale", "finite")),
    Case("infer-adapt-balance-inf", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT,
                                               "--adapt-balance", "inf"],
         2, ("--adapt-balance", "finite")),
    Case("train-lr-inf", lambda w: ["train", "--tiles", w.tiles, "--steps", 1, "--lr", "inf"], 2, ("--lr", "finite")),
    Case("infer-shard-n-huge", lambda w: [*infer, w.spacenet, "-o", w.out / "fused", "--method", "interp", "--shard",
                                          f"2/{10**21}"],
         2, ("--shard", "N must be from 1 to")),
    Case("train-batch-size-above-the-tiles", lambda w: ["train", "--tiles", w.tiles, "--steps", 1, "--batch-size",
                                                        100000],
         2, ("--batch-size 100000", "2 tiles")),
    # -- issue 17 §4 and §5
    Case("train-resume-with-its-own-settings", lambda w: ["train", "--resume", "--out", w.run, "--tiles", w.tiles,
                                                          "--group", "pan-tilt", "--seed", 0, "--lr", "0.001"],
         0, ("run is complete",), setup=lambda w: w.finished_run()),
    Case("train-resume-names-the-recorded-value", lambda w: ["train", "--resume", "--out", w.run, "--group", "shift",
                                                             "--seed", 0],
         2, ("--group shift", "the run has --group pan-tilt"), setup=lambda w: w.finished_run()),
    Case("train-resume-with-overwrite", lambda w: ["train", "--resume", "--out", w.run, "--overwrite"],
         2, ("--overwrite", "--resume"), setup=lambda w: w.finished_run()),
    Case("usage-error-is-one-line", lambda w: [*infer, w.ms, "--pan", w.pan], 2, ("error:", "Missing option", "-o")),
    Case("usage-error-unknown-option-is-one-line", lambda w: [*infer, w.ms, "-o", w.out / "f.tif", "--nope"],
         2, ("error:", "No such option", "--nope")),
    Case("usage-error-printed-by-rank-0-only", lambda w: [*infer, w.ms, "--pan", w.pan], 2, (), errors=0,
         env=lambda w: {"RANK": "1"}),
    Case("adapt-all-nodata-ms-names-the-ms", lambda w: [*infer, w.inp / "empty" / "ms.tif", "--pan",
                                                        w.inp / "empty" / "pan.tif", "-o", w.out / "f.tif", *ADAPT],
         1, ("empty/ms.tif", "no valid pixel"), setup=_all_nodata),
]


# ---------------------------------------------------------------- issue 31: round three


def _prepared_with_my_notes(w: World) -> None:
    """A prepare folder into which the user put a note and an analysis of their own."""
    prepare(w.spacenet, w.out / "tiles", PrepareOptions(size=32))
    (w.out / "tiles" / "notes.txt").write_text("what I saw")
    (w.out / "tiles" / "my_analysis").mkdir()
    (w.out / "tiles" / "my_analysis" / "a.csv").write_text("tile,score\n")


def _precious(w: World, name: str) -> None:
    (w.out / name).write_text("precious\n")


def _users_png(w: World, name: str) -> None:
    """A PNG the user made (any PNG that pansharp did not write)."""
    from imageio.v3 import imwrite

    imwrite(w.out / name, np.zeros((4, 4, 3), np.uint8))


def _pair_of(w: World, name: str, ms: np.ndarray, pan: np.ndarray, ms_t=None, pan_nodata=None, crs=True,
             **ms_extra) -> None:
    d = w.inp / name
    d.mkdir()
    write_tif(d / "pan.tif", pan, crs=UTM if crs else None, transform=PAN_T if crs else None, nodata=pan_nodata)
    write_tif(d / "ms.tif", ms, crs=UTM if crs else None,
              transform=(ms_t or lr_grid_transform(PAN_T, 4)) if crs else None, **ms_extra)


def _smooth(bands: int, h: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.1, 0.9, (bands, h, h))


def _rgba_off_grid(w: World) -> None:
    """A 4-band uint8 MS as GDAL writes it by default (band 4 tagged alpha), 0.3 LR pixels off
    the LR grid (so it is resampled), beside a uint8 pan."""
    ms = (_smooth(4, 16) * 255).astype(np.uint8)
    pan = (np.kron(ms[:3].mean(0), np.ones((4, 4)))).astype(np.uint8)[None]
    _pair_of(w, "rgba", ms, pan, ms_t=lr_grid_transform(PAN_T, 4) @ Affine.translation(0.3, 0.2))
    with rasterio.open(w.inp / "rgba" / "ms.tif") as ds:
        assert ds.colorinterp[3].name == "alpha"  # what makes the case: GDAL's default for 4 Byte bands


def _uint8_ms_uint16_pan_nodata(w: World) -> None:
    ms = (_smooth(4, 16) * 255).astype(np.uint8)
    pan = (np.kron(ms.mean(0), np.ones((4, 4))) * 8).astype(np.uint16)[None]
    pan[0, :4, :4] = 65535
    _pair_of(w, "mixed", ms, pan, pan_nodata=65535)


def _int8_mostly_negative(w: World) -> None:
    rng = np.random.default_rng(1)
    ms = rng.integers(-128, 10, (4, 16, 16)).astype(np.int8)
    pan = np.kron(ms.mean(0), np.ones((4, 4))).astype(np.int8)[None]
    _pair_of(w, "int8", ms, pan)


def _complex_ms(w: World) -> None:
    ms = (_smooth(4, 16) * 1000).astype(np.complex64)
    pan = np.kron(ms.real.mean(0), np.ones((4, 4))).astype(np.uint16)[None]
    _pair_of(w, "complex", ms, pan)


def _odd_sizes_without_georeferencing(w: World) -> None:
    """A 101×103 pan and a 26×26 MS: ceil(pan / 4) MS pixels a side, no georeferencing."""
    rng = np.random.default_rng(2)
    _pair_of(w, "odd", rng.uniform(200, 1800, (4, 26, 26)).astype(np.uint16),
             rng.uniform(200, 1800, (1, 101, 103)).astype(np.uint16), crs=False)


def _coarse_pan(w: World) -> None:
    d = w.inp / "coarse"
    d.mkdir()
    write_tif(d / "pan.tif", np.full((1, 16, 16), 500, np.uint16), transform=Affine(2, 0, 500000, 0, -2, 4000000))
    write_tif(d / "ms.tif", (_smooth(4, 64) * 1000).astype(np.uint16), transform=PAN_T)


def _loose_scene(w: World) -> None:
    shutil.copy(w.ms, w.spacenet / "loose.tif")


def _bad_photometric(w: World) -> None:
    """A 4-sample RGB TIFF without its ExtraSamples tag, which libtiff warns about on every open
    (written with tifffile, then the tag renamed to a private one)."""
    import struct

    tifffile = pytest.importorskip("tifffile")
    d = w.inp / "photometric"
    d.mkdir()
    ms = (_smooth(4, 16) * 255).astype(np.uint8)
    tifffile.imwrite(d / "ms.tif", np.moveaxis(ms, 0, -1), photometric="rgb")
    data = bytearray((d / "ms.tif").read_bytes())
    k = data.find(struct.pack("<HH", 338, 3))  # ExtraSamples, SHORT
    data[k:k + 2] = struct.pack("<H", 65000)
    (d / "ms.tif").write_bytes(bytes(data))
    write_tif(d / "pan.tif", np.kron(ms[:3].mean(0), np.ones((4, 4))).astype(np.uint8)[None], crs=None)


R3 = [
    # data lost
    Case("prepare-overwrite-refuses-a-folder-holding-the-users-files",
         lambda w: ["prepare", w.spacenet, w.out / "tiles", "--size", 32, "--overwrite"],
         2, ("OUT", "tiles", "did not write", "my_analysis", "notes.txt"), setup=_prepared_with_my_notes),
    Case("infer-overwrite-refuses-a-file-infer-did-not-write",
         lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "out.tif", *hcs, "--overwrite"],
         2, ("-o", "out.tif", "not a file infer wrote"), setup=lambda w: _precious(w, "out.tif")),
    Case("infer-overwrite-replaces-its-own-output",
         lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--overwrite", "-q"],
         0, (), setup=_fused, outputs=lambda w: [w.out / "f.tif"]),
    Case("infer-preview-overwrite-refuses-the-users-png",
         lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--preview", w.out / "mine.png",
                    "--overwrite"],
         2, ("--preview", "mine.png", "not a file pansharp wrote"), setup=lambda w: _users_png(w, "mine.png")),
    Case("infer-preview-overwrite-replaces-its-own-preview",
         lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "g.tif", *hcs, "--preview", w.out / "p.png",
                    "--overwrite", "-q"],
         0, (), setup=lambda w: runner.invoke(app, [str(a) for a in (*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                                     *hcs, "--preview", w.out / "p.png", "-q")]),
         outputs=lambda w: [w.out / "g.tif", w.out / "p.png"]),
    Case("score-plot-overwrite-refuses-the-users-png",
         lambda w: ["score", w.out / "f.tif", "--plot", w.out / "mine.png", "--overwrite"],
         2, ("--plot", "mine.png", "not a file pansharp wrote"), setup=lambda w: (_fused(w), _users_png(w, "mine.png"))),
    Case("infer-stac-overwrite-refuses-the-users-json",
         lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--stac", "--overwrite"],
         2, ("--stac", "f.json", "not a file infer --stac wrote"), setup=lambda w: _precious(w, "f.json")),
    # a false refusal of the commonest 8-bit delivery
    Case("infer-rgba-uint8-off-the-grid", lambda w: [*infer, w.inp / "rgba" / "ms.tif", "--pan",
                                                     w.inp / "rgba" / "pan.tif", "-o", w.out / "f.tif", *hcs, "-q"],
         0, (), setup=_rgba_off_grid, outputs=lambda w: [w.out / "f.tif"]),
    Case("prepare-full-rgba-uint8-off-the-grid",
         lambda w: ["prepare", w.inp / "rgba" / "ms.tif", w.out / "t", "--mode", "full", "--pan",
                    w.inp / "rgba" / "pan.tif", "--tile-size", 32, "-q"],
         0, (), setup=_rgba_off_grid, outputs=lambda w: [w.out / "t"]),
    Case("score-rgba-uint8-off-the-grid", lambda w: ["score", w.out / "f.tif", "--format", "json"],
         0, (), setup=lambda w: (_rgba_off_grid(w), runner.invoke(app, [str(a) for a in (
             *infer, w.inp / "rgba" / "ms.tif", "--pan", w.inp / "rgba" / "pan.tif", "-o", w.out / "f.tif", *hcs,
             "-q")])), stdout='"d_lambda_k": 0.'),
    # tracebacks
    Case("infer-o-name-of-300-characters", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / ("a" * 296 + ".tif"),
                                                      *hcs],
         2, ("file name is too long", "choose a shorter name")),
    Case("prepare-out-name-too-long-for-its-staging-folder",
         lambda w: ["prepare", w.spacenet, w.out / ("t" * 250), "--size", 32],
         2, ("file name is too long",)),
    Case("infer-scale-1e-300", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", "--scale", "1e-300"],
         2, ("--scale 1e-300", "float32")),
    Case("infer-scale-far-below-the-values", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                        "--method", "brovey", "--srf", "regress", "--scale", "1e-30"],
         2, ("--scale 1e-30", "maps the largest value")),
    Case("infer-uint8-ms-beside-a-uint16-pan-with-nodata-65535",
         lambda w: [*infer, w.inp / "mixed" / "ms.tif", "--pan", w.inp / "mixed" / "pan.tif", "-o", w.out / "f.tif",
                    *hcs],
         0, ("pan's nodata 65535", "does not fit the uint8 output", "--nodata"), setup=_uint8_ms_uint16_pan_nodata,
         outputs=lambda w: [w.out / "f.tif"]),
    # silently wrong
    Case("infer-int8-mostly-negative", lambda w: [*infer, w.inp / "int8" / "ms.tif", "--pan", w.inp / "int8" / "pan.tif",
                                                  "-o", w.out / "f.tif", *hcs],
         1, ("int8/ms.tif", "valid values are negative"), setup=_int8_mostly_negative),
    Case("infer-many-names-a-loose-scene", lambda w: [*infer, w.spacenet, "-o", w.out / "fused", "--method", "interp"],
         0, ("note:", "loose.tif", "left out"), setup=_loose_scene,
         outputs=lambda w: [w.out / "fused" / f"t{k}.tif" for k in range(3)]),
    Case("prepare-names-a-loose-scene", lambda w: ["prepare", w.spacenet, w.out / "t", "--size", 32],
         0, ("loose.tif", "left out"), setup=_loose_scene, outputs=lambda w: [w.out / "t"]),
    # refused wrongly
    Case("infer-101x103-pan-and-26x26-ms-without-georeferencing",
         lambda w: [*infer, w.inp / "odd" / "ms.tif", "--pan", w.inp / "odd" / "pan.tif", "-o", w.out / "f.tif", *hcs,
                    "-q"],
         0, (), setup=_odd_sizes_without_georeferencing, outputs=lambda w: [w.out / "f.tif"]),
    # not one line
    Case("infer-gdal-warning-is-one-note", lambda w: [*infer, w.inp / "photometric" / "ms.tif", "--pan",
                                                      w.inp / "photometric" / "pan.tif", "-o", w.out / "f.tif", *hcs],
         0, ("note: GDAL:", "TIFFReadDirectory"), setup=_bad_photometric, outputs=lambda w: [w.out / "f.tif"]),
    Case("infer-complex-ms-without-a-python-warning",
         lambda w: [*infer, w.inp / "complex" / "ms.tif", "--pan", w.inp / "complex" / "pan.tif", "-o",
                    w.out / "f.tif", *hcs],
         1, ("complex/ms.tif", "unsupported data type complex64"), setup=_complex_ms),
    Case("infer-hcs-smooth-even", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                             "--hcs-smooth", 4],
         2, ("--hcs-smooth 4", "odd")),
    Case("infer-co-without-a-value", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs, "--co",
                                                "COMPRESS"],
         2, ("--co COMPRESS", "NAME=VALUE")),
    Case("infer-gain-nan", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *ADAPT, "--gain", "nan"],
         2, ("--gain", "nan is not a finite number")),
    Case("prepare-test-fraction-nan", lambda w: ["prepare", w.spacenet, w.out / "t", "--test-fraction=nan"],
         2, ("--test-fraction", "nan is not a finite number")),
    Case("train-range-fraction-nan", lambda w: ["train", "--tiles", w.tiles, "--steps", 1, "--range-fraction", "nan"],
         2, ("--range-fraction", "nan is not a finite number")),
    Case("infer-pan-coarser-than-the-ms", lambda w: [*infer, w.inp / "coarse" / "ms.tif", "--pan",
                                                     w.inp / "coarse" / "pan.tif", "-o", w.out / "f.tif", *hcs],
         1, ("coarse/pan.tif", "coarser", "swapped"), setup=_coarse_pan),
    Case("no-command", lambda w: [], 2, ("no command given", "infer")),
]
CASES += R3

# issue 32: where the MS grid sits, named by the user
CASES += [
    Case("infer-ms-phase-outside-the-ratio", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif", *hcs,
                                                       "--ms-phase", "4,0"],
         2, ("--ms-phase 4,0", "pan pixels in (−4, 4)")),
    Case("infer-ms-phase-on-georeferenced-files", lambda w: [*infer, w.ms, "--pan", w.pan, "-o", w.out / "f.tif",
                                                            *hcs, "--ms-phase", "corner"],
         2, ("--ms-phase corner", "is georeferenced", "--align pixels")),
]


# A line pansharp did not write: GDAL's ("Warning 1: ...", "ERROR 1: ...", "CPLE_..."), libtiff's
# ("_tiffWriteProc: ..."), Python's warnings ("...Warning: ..." and their source line) and
# destructors' ("Exception ignored in ..."). pansharp's lines start with error:, note:, wrote...
RAW_LINE = re.compile(r"^(Warning \d+:|ERROR \d+:|CPLE_|_?TIFF\w*:|Exception ignored|Traceback|\S+\.py:\d+: \w*Warning|"
                      r"\w*Warning: )")


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_bad_input_matrix(case, tmp_path, monkeypatch):
    w = World(tmp_path)
    if case.setup is not None:
        case.setup(w)
    monkeypatch.chdir(w.work)
    before, models_before = snapshot(tmp_path), snapshot(MODELS)
    env = {"COLUMNS": "400", **(case.env(w) if case.env else {})}
    with warnings.catch_warnings(record=True) as escaped:  # a Python warning is a note: line, never raw
        warnings.simplefilter("always")
        r = runner.invoke(app, [str(a) for a in case.argv(w)], env=env)
    leaked = [f"{x.category.__name__}: {x.message}" for x in escaped
              if not issubclass(x.category, (DeprecationWarning, PendingDeprecationWarning))]
    for extra in set(snapshot(MODELS)) - set(models_before):  # never leave a file in the checkout
        (MODELS / extra).unlink()
    assert snapshot(MODELS) == models_before, "the models folder changed"
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert not leaked, leaked
    assert r.exit_code == case.code, (r.exit_code, r.stdout[-2000:], r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    raw = [ln for ln in lines if RAW_LINE.search(ln)]  # GDAL's and Python's own lines, not pansharp's
    assert not raw, r.stderr
    if case.says:
        assert any(all(s in ln for s in case.says) for ln in lines), (case.says, r.stderr)
    if case.code != 0:  # one message, not one per window, tile or (working) scene
        assert len([ln for ln in lines if ln.startswith("error:")]) == case.errors, r.stderr
        assert not any(ch in r.stderr for ch in "╭╰"), r.stderr  # one line, not a box
    if case.stdout is not None:
        assert case.stdout in r.stdout, r.stdout
    after = snapshot(tmp_path)
    allowed = {str(q.relative_to(tmp_path)) for p in case.outputs(w) for q in (p, *p.parents)
               if q != tmp_path and tmp_path in q.parents}
    allowed |= {k for p in case.outputs(w) if p.is_dir() for k in after  # an output folder's whole content
                if k.startswith(str(p.relative_to(tmp_path)) + "/")}
    # a case's own outputs may be rewritten (--overwrite of an earlier identical run: a new "created" time)
    changed = sorted(k for k in before if after.get(k) != before[k] and k not in allowed)
    assert not changed, f"inputs or earlier files changed: {changed}"
    new = sorted(set(after) - set(before) - allowed)
    assert not new, f"left behind: {new}"
    for p in case.outputs(w):
        assert p.exists(), p


def test_the_matrix_covers_the_issue():
    """The reliability page states this count; keep them in step."""
    readme = (Path(__file__).parents[1] / "docs" / "reliability.md").read_text()
    assert f"{len(CASES)} bad-input and fault cases" in readme


# ---------------------------------------------------------------- details the table does not show


def test_batch_json_and_summary_report_every_scene(tmp_path, monkeypatch):
    w = World(tmp_path)
    _batch_without_a_pan(w)
    r = runner.invoke(app, ["infer", str(w.inp / "batch"), "-o", str(w.out / "fused"), "--method", "interp", "--json"])
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert [(x["scene"], x["status"] == "ok") for x in rows] == [("a", True), ("b", True), ("c", False)]
    assert rows[2]["output"] is None and all(Path(x["output"]).is_file() for x in rows[:2])
    assert "2 fused, 0 skipped, 1 failed" in r.stderr


def test_window_below_the_halo_is_raised_to_twice_the_halo(tmp_path):
    w = World(tmp_path)
    r = runner.invoke(app, ["infer", str(w.ms), "--pan", str(w.pan), "-o", str(w.out / "f.tif"), "--method", "hcs",
                            "--window", "16", "--json"])
    rep = json.loads(r.stdout)
    assert r.exit_code == 0 and rep["windows"] == 4  # 64 px in windows of 60, not 16 windows of 16


def test_help_shows_flags_as_flags():
    r = runner.invoke(app, ["infer", "--help"], env={"COLUMNS": "200"})
    line = next(ln for ln in r.stdout.splitlines() if "--overwrite" in ln)
    assert "<bool>" not in r.stdout and "<" not in line.split("--overwrite")[1].split("Replace")[0]


def test_resume_after_a_lost_first_checkpoint_starts_again_and_matches(tmp_path):
    w = World(tmp_path)
    ref = tmp_path / "ref"
    train(TrainConfig(tiles=str(w.tiles), steps=2, eval_every=100), ref)
    _run_without_checkpoint(w)
    assert runner.invoke(app, ["train", "--resume", "--out", str(w.run), "-q"]).exit_code == 0
    assert _losses(w.run) == _losses(ref)


# ---------------------------------------------------------------- real signals, real processes


def _losses(run: Path) -> list[float]:
    return [r["loss"] for r in runlog.read(run) if r["kind"] == "train"]


def _wait_for(predicate, proc, seconds=120.0):
    deadline = time.time() + seconds
    while time.time() < deadline and proc.poll() is None:
        if predicate():
            return
        time.sleep(0.05)
    out = proc.stderr.read().decode()[-2000:] if proc.stderr else ""
    raise AssertionError(f"the process ended or timed out first: {out}")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_checkpoints_training_at_a_step_boundary_and_resume_continues_exactly(tmp_path, signum):
    # The signal lands inside a step nearly always (steps take all the time); the step is
    # finished before the checkpoint, so the resumed run replays the uninterrupted losses.
    w = World(tmp_path)
    ref, run = tmp_path / "ref", tmp_path / "termed"
    train(TrainConfig(tiles=str(w.tiles), steps=100, checkpoint_every=1000, eval_every=100), ref)
    proc = subprocess.Popen([*PANSHARP, "train", "--tiles", str(w.tiles), "--steps", "100", "--checkpoint-every",
                             "1000", "--eval-every", "100", "--out", str(run), "-q", "--device", "cpu"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _wait_for(lambda: (run / "metrics.jsonl").is_file() and len(_losses(run)) >= 5, proc)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err.decode()
    assert "checkpoint saved" in err.decode() and "--resume" in err.decode() and "Traceback" not in err.decode()
    done = len(_losses(run))
    assert 5 <= done < 100 and (run / "checkpoint.safetensors").is_file()
    r = runner.invoke(app, ["train", "--resume", "--out", str(run), "-q"])
    assert r.exit_code == 0, r.stderr
    assert _losses(run) == _losses(ref)  # no step lost, none taken twice, the same numbers


def _slow_infer(w: World, out: Path) -> subprocess.Popen:
    """A fusion that takes a few seconds: the shipped model on a 768² scene in small windows."""
    ms, pan = make_pair(w.inp / "large", size=768)
    return subprocess.Popen([*PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(out), "--window", "128",
                             "--method", "model", "-q", "--device", "cpu"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)


def _temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(".")]


def test_sigterm_during_infer_removes_the_temporary(tmp_path):
    w = World(tmp_path)
    out = w.out / "fused.tif"
    proc = _slow_infer(w, out)
    _wait_for(lambda: bool(_temporaries(w.out)), proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err.decode()
    assert "Traceback" not in err.decode()
    assert not out.exists() and not _temporaries(w.out)


def test_sigkilled_infer_temporary_is_removed_by_the_next_run(tmp_path):
    w = World(tmp_path)
    out = w.out / "fused.tif"
    proc = _slow_infer(w, out)
    _wait_for(lambda: bool(_temporaries(w.out)), proc)
    proc.kill()
    proc.wait()
    assert _temporaries(w.out) and not out.exists()  # SIGKILL cannot be cleaned up after...
    r = runner.invoke(app, ["infer", str(w.ms), "--pan", str(w.pan), "-o", str(out), "--method", "hcs", "-q"])
    assert r.exit_code == 0, r.stderr
    assert out.is_file() and not _temporaries(w.out)  # ...so the next write to the target does


def test_a_live_writers_temporary_is_never_removed(tmp_path):
    from pansharp_cli.io.fsutil import remove_stale_temporaries, temp_path_for

    target = tmp_path / "f.tif"
    mine = temp_path_for(target)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        other = tmp_path / mine.name.replace(f"~{os.getpid()}~", f"~{sleeper.pid}~")
        other.write_text("another process is writing this")
        assert remove_stale_temporaries(target) == [] and mine.exists() and other.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert remove_stale_temporaries(target) == [other] and mine.exists()


def test_closed_stdout_exits_quietly(tmp_path):
    w = World(tmp_path)
    fused = [w.out / f"f{k}.tif" for k in range(2)]
    for f in fused:
        assert runner.invoke(app, ["infer", str(w.ms), "--pan", str(w.pan), "-o", str(f), "--method", "hcs",
                                   "-q"]).exit_code == 0
    read, write = os.pipe()
    proc = subprocess.Popen([*PANSHARP, "score", *map(str, fused), "--format", "json"], stdout=write,
                            stderr=subprocess.PIPE)
    os.close(write)
    os.close(read)  # like `| head -0`: the reader is gone before the first line
    _, err = proc.communicate(timeout=120)
    lines = [ln for ln in err.decode().splitlines() if not ln.startswith("note:")]  # notes on null metrics
    assert lines == [] and proc.returncode == 128 + signal.SIGPIPE, err.decode()


@pytest.fixture
def full_disk(tmp_path):
    """A 96 KiB tmpfs at ``tmp_path/full`` (root with mount rights only; skipped elsewhere)."""
    d = tmp_path / "full"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({r.stderr.strip() or r.returncode})")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)


def test_a_full_disk_is_named_once_and_leaves_nothing(tmp_path, full_disk):
    """infer onto a full disk: one line naming the output and the cause; no temporary left.
    A batch goes on to its summary and leaves no empty folder; score --plot says it in one line."""
    ms, pan = make_pair(tmp_path / "big", size=512)
    r = runner.invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(full_disk / "f.tif"), "--method", "interp",
                            "--co", "COMPRESS=NONE"])
    assert r.exit_code == 1 and "Traceback" not in r.stderr, r.stderr
    (line,) = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert line.startswith("error:") and "f.tif: writing failed: no space left on the device" in line, line
    assert list(full_disk.iterdir()) == []
    for k in range(2):
        write_synthetic_scene(tmp_path / "batch", size=256, seed=k, key=f"b{k}")
    r = runner.invoke(app, ["infer", str(tmp_path / "batch"), "-o", str(full_disk / "fused"), "--method", "interp",
                            "--co", "COMPRESS=NONE", "--json"])
    assert r.exit_code == 1 and "Traceback" not in r.stderr, r.stderr
    assert "0 fused, 0 skipped, 2 failed" in r.stderr and r.stderr.count("no space left on the device") >= 2
    assert len(r.stdout.strip().splitlines()) == 2  # the JSON summary of both scenes
    assert list(full_disk.iterdir()) == []  # no empty output folder
    small_ms, small_pan = make_pair(tmp_path / "small", size=64)
    fused = tmp_path / "f.tif"
    assert runner.invoke(app, ["infer", str(small_ms), "--pan", str(small_pan), "-o", str(fused), "--method", "hcs",
                               "-q"]).exit_code == 0
    (full_disk / "filler").write_bytes(b"\0" * (90 << 10))
    r = runner.invoke(app, ["score", str(fused), "--plot", str(full_disk / "p.png"), "-q"])
    assert r.exit_code == 1 and "Traceback" not in r.stderr, r.stderr
    assert "p.png: writing failed: no space left on the device" in r.stderr
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler"]


def test_a_full_disk_under_the_preview_leaves_no_output_and_one_line(tmp_path, full_disk):
    """The GeoTIFF fits, its PNG does not: one error line naming the PNG (no destructor's
    "Exception ignored" after it), nothing at -o (so the rerun is not told it "exists"), no
    temporary anywhere; once there is room the same command succeeds."""
    ms, pan = make_pair(tmp_path / "s", size=64, seed=4)
    out, png = tmp_path / "out.tif", full_disk / "p.png"
    (full_disk / "filler").write_bytes(b"\0" * (88 << 10))
    argv = ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--method", "hcs", "--preview", str(png)]
    proc = subprocess.run([*PANSHARP, *argv], capture_output=True, text=True, timeout=300)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("note:")]
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error:") and "p.png: writing failed: no space left on the device" in lines[0]
    assert not out.exists() and sorted(p.name for p in full_disk.iterdir()) == ["filler"]
    assert not _temporaries(tmp_path)
    (full_disk / "filler").unlink()
    r = runner.invoke(app, [*argv, "-q"])
    assert r.exit_code == 0 and out.is_file() and png.is_file(), r.stderr


def test_a_full_disk_under_a_cog_or_a_prepare_folder_is_one_line_naming_the_output(tmp_path, full_disk):
    """GDAL's and libtiff's own lines (`_tiffWriteProc: No space left on device.`) never reach
    the user; prepare names its OUT, not its hidden staging folder."""
    ms, pan = make_pair(tmp_path / "s", size=512, seed=5)
    proc = subprocess.run([*PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(full_disk / "c.tif"), "--method",
                           "interp", "--cog", "--co", "COMPRESS=NONE"], capture_output=True, text=True, timeout=300)
    # progress lines appear when a step runs long (a loaded machine): the user's, not GDAL's
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith(("note:", "progress:"))]
    assert proc.returncode == 1 and len(lines) == 1 and "c.tif: writing failed: no space left" in lines[0], proc.stderr
    assert list(full_disk.iterdir()) == []
    proc = subprocess.run([*PANSHARP, "prepare", str(ms), str(full_disk / "tiles"), "--mode", "full", "--pan", str(pan),
                           "--tile-size", "256"], capture_output=True, text=True, timeout=300)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith(("note:", "progress:"))]
    assert proc.returncode == 1 and len(lines) == 1 and "no space left" in lines[0], proc.stderr
    assert ".partial" not in proc.stderr and "~" not in lines[0] and str(full_disk / "tiles") in lines[0]
    assert list(full_disk.iterdir()) == []


def test_the_library_option_types_refuse_the_numbers_the_cli_refuses(tmp_path):
    """The checks live in the option types, so the Python API gets them too (issue 17 §3)."""
    from pansharp_cli.learn.adapt import AdaptOptions
    from pansharp_cli.errors import UsageError
    from pansharp_cli.pipelines.infer import parse_shard
    from pansharp_cli.physics.kernels import MTF, MTFSettings

    inf = float("inf")
    for make, match in ((lambda: MTFSettings(sigma=inf), "--sigma"), (lambda: MTFSettings(sigma=1e400), "--sigma"),
                        (lambda: MTF(ratio=4, sigma=inf), "--sigma"), (lambda: AdaptOptions(seed=2**63), "--seed"),
                        (lambda: AdaptOptions(balance=inf), "--adapt-balance"), (lambda: AdaptOptions(lr=inf), "learning"),
                        (lambda: AdaptOptions(gain=inf), "--gain"), (lambda: AdaptOptions(minutes=inf), "--adapt-minutes"),
                        (lambda: TrainConfig(tiles="t", lr=inf), "--lr"), (lambda: TrainConfig(tiles="t", seed=-1), "--seed"),
                        (lambda: TrainConfig(tiles="t", ei_weight=float("nan")), "--ei-weight"),
                        (lambda: PrepareOptions(gain=inf), "--gain"), (lambda: PrepareOptions(seed=2**64), "--seed"),
                        (lambda: parse_shard(f"2/{10**21}"), "--shard")):
        with pytest.raises(UsageError, match=match):
            make()
