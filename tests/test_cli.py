"""The CLI through typer's CliRunner: exit codes, one-line messages, written files."""

import json

import numpy as np
import pytest
import rasterio
from typer.testing import CliRunner

from pansharp_cli import __version__
from pansharp_cli.cli import app

from conftest import make_pair, write_tif

runner = CliRunner()


def run(*args, input=None):
    return runner.invoke(app, [str(a) for a in args], input=input)


def _one_line_error(result, *needles):
    assert result.exit_code == 1, (result.exit_code, result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert errors, result.stderr
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    for n in needles:
        assert n in errors[-1], (n, errors[-1])


def test_version():
    r = run("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"pansharp {__version__}"


def test_infer_then_score_json(pair, tmp_path):
    ms, pan = pair
    out = tmp_path / "fused.tif"
    r = run("infer", ms, "--pan", pan, "--method", "gs", "-o", out, "--co", "COMPRESS=LZW", "-q")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds:
        assert ds.count == 4 and ds.shape == (64, 64) and ds.compression.name == "lzw"
    r = run("score", out, "--format", "json")
    assert r.exit_code == 0, r.stderr
    rec = json.loads(r.stdout.strip())
    assert rec["path"] == str(out) and 0 < rec["qnr"] <= 1 and "qnr_paper" in rec and "psnr" not in rec
    assert rec["inputs"]["found_by"] == "tags"


def test_infer_refuses_to_overwrite_without_flag(pair, tmp_path):
    out = tmp_path / "fused.tif"
    assert run("infer", pair[0], "-o", out, "-q", "--method", "hcs").exit_code == 0
    before = out.stat().st_mtime_ns
    _one_line_error(run("infer", pair[0], "-o", out, "--method", "hcs"), "fused.tif", "already exists", "--overwrite")
    assert out.stat().st_mtime_ns == before
    assert run("infer", pair[0], "-o", out, "--overwrite", "-q", "--method", "hcs").exit_code == 0


def test_score_many_files_one_bad_still_scores_the_rest(pair, tmp_path):
    a, b = tmp_path / "a.tif", tmp_path / "b.tif"
    for f, m in ((a, "interp"), (b, "hcs")):
        assert run("infer", pair[0], "-o", f, "--method", m, "-q").exit_code == 0
    r = run("score", a, tmp_path / "missing.tif", b, "--format", "csv")
    assert r.exit_code == 1 and "missing.tif" in r.stderr
    rows = r.stdout.strip().splitlines()
    assert rows[0].startswith("path,qnr,") and len(rows) == 3
    r = run("score", "-", "--format", "json", input=f"{a}\n{b}\n")
    assert r.exit_code == 0 and len(r.stdout.strip().splitlines()) == 2


def test_score_table_names_the_conventions(pair, tmp_path):
    out = tmp_path / "f.tif"
    run("infer", pair[0], "-o", out, "-q", "--method", "hcs")
    r = run("score", out)
    assert r.exit_code == 0 and "UIQI" in r.stdout and "SAM in degrees" in r.stdout


def test_prepare_then_score_tiles(synthetic_root, tmp_path):
    out = tmp_path / "prep"
    r = run("prepare", synthetic_root, out, "--size", 32, "--gain", 0.02)
    assert r.exit_code == 0, r.stderr
    assert "2 tiles and manifest.json written" in r.stderr
    fused = tmp_path / "tileA.tif"
    assert run("infer", out / "tileA", "-o", fused, "-q", "--method", "hcs").exit_code == 0
    r = run("score", fused, "--tiles", out, "--format", "json")
    rec = json.loads(r.stdout)
    assert r.exit_code == 0 and rec["ergas"] > 0 and rec["inputs"]["ref"].endswith("ref.tif")


# ---------------------------------------------------------------- bad input
# The matrix of bad inputs and faults (missing, truncated and non-raster files, CRS and ratio
# mismatches, nodata, unwritable folders, outputs that are inputs, signals...) is
# tests/test_bad_inputs.py.


def test_usage_errors_exit_2(pair, tmp_path):
    assert run("infer", pair[0], "--method", "hcs").exit_code == 2  # -o missing
    assert run("infer", pair[0], "-o", tmp_path / "o.tif", "--method", "magic").exit_code == 2
    assert run("infer", pair[0], "-o", tmp_path / "o.tif", "--bidx", "a,b", "--method", "hcs").exit_code == 2
    assert run("infer", pair[0], "-o", tmp_path / "o.tif", "--sigma", 2, "--sensor", "WV2", "--method", "hcs").exit_code == 2
    assert run("score", pair[0], "--format", "xml").exit_code == 2


def test_without_a_method_infer_learns_on_mtf_glp_hpm_on_a_real_pair_and_runs_the_model_on_simulated_tiles(
        pair, synthetic_root, tmp_path, monkeypatch):
    """The default (issue 33): on a real pair, a short adaptation that starts from MTF-GLP-HPM
    (``--adapt --adapt-base mtf-glp-hpm``, ``choices.QUICK_STEPS`` steps; 3 here), and ``--fast``
    that method alone; on ``prepare --mode simulate`` tiles, the shipped model; ``--method model``
    runs the shipped model anywhere it fits, and refuses where it does not."""
    import torch

    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.learn.weights import save_weights
    from pansharp_cli.pipelines.infer import request

    monkeypatch.setattr(request, "QUICK_STEPS", 3)
    r = run("infer", pair[0], "-o", tmp_path / "d.tif", "--device", "cpu", "--json")
    assert r.exit_code == 0, r.stderr
    assert "adapted on the scene: 3 steps" in r.stderr and "on the mtf-glp-hpm base" in json.loads(r.stdout)["adapted"]["init"]
    with rasterio.open(tmp_path / "d.tif") as ds:
        model = json.loads(ds.tags()["PANSHARP_MODEL"])
        assert ds.tags()["PANSHARP_METHOD"] == "model" and json.loads(ds.tags()["PANSHARP_BASE"])["base"] == "mtf-glp-hpm"
        assert model["adapt"]["options"]["steps"] == 3 and model["adapt"]["options"]["base"] == "mtf-glp-hpm"
    r = run("infer", pair[0], "-o", tmp_path / "d.tif", "--device", "cpu", "--adapt-steps", 2, "--overwrite", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["adapted"]["steps"] == 2  # the default's steps, without --adapt
    r = run("infer", pair[0], "-o", tmp_path / "f.tif", "--fast", "-q")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(tmp_path / "f.tif") as ds:
        assert ds.tags()["PANSHARP_METHOD"] == "mtf-glp-hpm"
    for other in (["--adapt"], ["--method", "gs"], ["--model", "scratch"], ["--adapt-steps", 5]):
        r = run("infer", pair[0], "-o", tmp_path / "x.tif", "--fast", *other)
        assert r.exit_code == 2 and other[0] in r.stderr and not (tmp_path / "x.tif").exists(), r.stderr
    monkeypatch.setenv("PANSHARP_DEFAULT_MODEL", str(tmp_path / "missing.safetensors"))
    _one_line_error(run("infer", pair[0], "-o", tmp_path / "o.tif", "--method", "model"), "default model is not installed",
                    "--method")
    torch.manual_seed(0)
    w = tmp_path / "default.safetensors"
    save_weights(w, PanNet(PanNetConfig(bands=4, highpass=5)), {"physics": {"mtf": {"sigma": None}}})
    monkeypatch.setenv("PANSHARP_DEFAULT_MODEL", str(w))
    out = tmp_path / "o.tif"
    r = run("infer", pair[0], "-o", out, "-q", "--device", "cpu", "--method", "model")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds:
        assert ds.tags()["PANSHARP_METHOD"] == "model"
        assert json.loads(ds.tags()["PANSHARP_MODEL"])["path"] == str(w.resolve())
    # simulated tiles: the shipped model without being named, with --fast too
    tiles = tmp_path / "sim"
    assert run("prepare", synthetic_root, tiles, "--size", 32, "--test-fraction", 0, "-q").exit_code == 0
    tile = next(p for p in tiles.iterdir() if p.is_dir())
    for extra in ([], ["--fast"]):
        r = run("infer", tile, "-o", tmp_path / "sim.tif", "-q", "--device", "cpu", "--overwrite", *extra)
        assert r.exit_code == 0, r.stderr
        with rasterio.open(tmp_path / "sim.tif") as ds:
            assert ds.tags()["PANSHARP_METHOD"] == "model" and "PANSHARP_BASE" not in ds.tags()
    # a scene the model does not fit is refused when it is named; the default fuses it
    ms5, pan5 = make_pair(tmp_path / "five", bands=5)
    _one_line_error(run("infer", ms5, "-o", tmp_path / "f5.tif", "--device", "cpu", "--method", "model"),
                    "expects 4 MS bands")
    assert run("infer", ms5, "-o", tmp_path / "f5.tif", "-q", "--device", "cpu").exit_code == 0


def test_many_scenes_skip_finished_and_survive_failures(tmp_path):
    for k in range(3):
        make_pair(tmp_path / "scenes" / f"s{k}", seed=k)
    (tmp_path / "scenes" / "s2" / "pan.tif").write_text("broken")
    outdir = tmp_path / "out"
    r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "gs", "--preview", tmp_path / "png")
    assert r.exit_code == 1 and "s2" in r.stderr and "2 fused, 0 skipped, 1 failed" in r.stderr
    assert sorted(p.name for p in outdir.iterdir()) == ["s0.tif", "s1.tif"]
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["s0.png", "s1.png"]
    before = (outdir / "s0.tif").stat().st_mtime_ns
    listing = tmp_path / "list.txt"
    listing.write_text("scenes/s0\nscenes/s1/ms.tif\n")
    r = run("infer", listing, "-o", outdir, "--method", "gs", "--json")
    assert r.exit_code == 0 and "0 fused, 2 skipped" in r.stderr
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["status"] for x in rows] == ["skipped"] * 2 and all(x["seconds"] >= 0 for x in rows)
    assert rows[0]["reason"] == "written with the same settings from the same inputs"
    assert (outdir / "s0.tif").stat().st_mtime_ns == before


def test_a_rerun_after_a_change_of_settings_redoes_what_they_made_and_keeps_the_rest(tmp_path):
    for k in range(3):
        make_pair(tmp_path / "scenes" / f"s{k}", seed=k)
    outdir = tmp_path / "out"
    assert run("infer", tmp_path / "scenes", "-o", outdir, "--method", "gs", "-q").exit_code == 0
    (tmp_path / "one.txt").write_text("scenes/s1\n")
    assert run("infer", tmp_path / "one.txt", "-o", outdir, "--method", "hcs", "-q").exit_code == 0  # s1: made by hcs
    kept = (outdir / "s1.tif").stat().st_mtime_ns
    r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "hcs", "--json")
    rows = {x["scene"]: x for x in map(json.loads, r.stdout.splitlines())}
    assert r.exit_code == 0 and "2 fused, 1 skipped, 0 failed" in r.stderr
    assert rows["s1"]["status"] == "skipped" and (outdir / "s1.tif").stat().st_mtime_ns == kept
    for k in ("s0", "s2"):  # made by gs: fused again, saying why
        assert rows[k]["status"] == "ok" and 'method "gs" → "hcs"' in rows[k]["reason"]
        with rasterio.open(outdir / f"{k}.tif") as ds:
            assert ds.tags()["PANSHARP_METHOD"] == "hcs"
    # an input that changed since: its output is fused again; a file infer did not write: refused
    with rasterio.open(tmp_path / "scenes" / "s0" / "ms.tif", "r+") as ds:
        ds.write(ds.read() // 2)
    (outdir / "s2.tif").unlink()
    write_tif(outdir / "s2.tif", np.zeros((1, 8, 8), np.uint8))
    r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "hcs", "--json")
    rows = {x["scene"]: x for x in map(json.loads, r.stdout.splitlines())}
    assert r.exit_code == 1 and rows["s0"]["reason"] == "fused again: its inputs changed since (their fingerprints differ)"
    assert rows["s1"]["status"] == "skipped" and rows["s2"]["status"] == "failed"
    assert "is not a pansharp output" in rows["s2"]["reason"]


def test_shard_auto_covers_a_folder_once_under_slurm_and_kubernetes_arrays(tmp_path):
    for k in range(6):
        make_pair(tmp_path / "scenes" / f"s{k}", size=32, seed=k)
    arrays = {"slurm": [{"SLURM_ARRAY_TASK_ID": str(i), "SLURM_ARRAY_TASK_MIN": "2", "SLURM_ARRAY_TASK_MAX": "8",
                         "SLURM_ARRAY_TASK_STEP": "3", "SLURM_ARRAY_TASK_COUNT": "3"} for i in (2, 5, 8)],
              "k8s": [{"JOB_COMPLETION_INDEX": str(i), "PANSHARP_SHARD_COUNT": "3"} for i in range(3)]}
    for name, tasks in arrays.items():
        outdir, seen = tmp_path / name, []
        for env in tasks:
            r = runner.invoke(app, ["infer", str(tmp_path / "scenes"), "-o", str(outdir), "--method", "interp",
                                    "--shard", "auto", "--json"], env=env)
            assert r.exit_code == 0, r.stderr
            assert "(--shard auto: from the job array's variables)" in r.stderr
            seen += [json.loads(x)["scene"] for x in r.stdout.splitlines()]
        assert sorted(seen) == [f"s{k}" for k in range(6)]  # every scene once
        assert sorted(p.stem for p in outdir.iterdir()) == sorted(seen)
    r = runner.invoke(app, ["infer", str(tmp_path / "scenes"), "-o", str(tmp_path / "x"), "--shard", "auto"],
                      env={"JOB_COMPLETION_INDEX": "0"})
    assert r.exit_code != 0 and "PANSHARP_SHARD_COUNT" in r.stderr


def test_cog_and_preview(pair, tmp_path):
    out, png = tmp_path / "cog.tif", tmp_path / "look.png"
    r = run("infer", pair[0], "-o", out, "--method", "hcs", "--cog", "--preview", png, "-q")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(out) as ds:
        assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"
        assert ds.tags()["PANSHARP_METHOD"] == "hcs" and ds.crs is not None
    from skimage.io import imread
    img = imread(png)
    assert img.shape == (64, 64 * 3 + 8, 3) and img.std() > 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


@pytest.mark.parametrize("co", [[], ["--co", "COMPRESS=ZSTD", "--co", "PREDICTOR=YES"],
                                ["--co", "COMPRESS=LERC_ZSTD", "--co", "MAX_Z_ERROR=0"]], ids=["deflate", "zstd", "lerc"])
def test_a_cog_passes_rio_cogeos_validation_with_overviews_under_one_block(tmp_path, co):
    from rio_cogeo.cogeo import cog_validate

    ms, pan = make_pair(tmp_path / "s", size=1200, seed=3)
    out = tmp_path / "cog.tif"
    r = run("infer", ms, "--pan", pan, "-o", out, "--method", "hcs", "--cog", *co, "-q")
    assert r.exit_code == 0, r.stderr
    valid, errors, _ = cog_validate(str(out))
    assert valid and not errors, errors
    with rasterio.open(out) as ds:
        assert ds.overviews(1) == [2, 4] and min(ds.height, ds.width) // 4 < 512  # down to under one 512-px block
        assert ds.profile["compress"] == (co[1].split("=")[1].lower() if co else "deflate")


def test_infer_with_a_model_checks_bands_and_usage(pair, tmp_path):
    import torch

    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.learn.weights import save_weights

    torch.manual_seed(0)
    w3 = tmp_path / "three_band.safetensors"
    save_weights(w3, PanNet(PanNetConfig(bands=3, highpass=5)), {"physics": {"mtf": {"sigma": None}}})
    _one_line_error(run("infer", pair[0], "-o", tmp_path / "o.tif", "--model", w3), "expects 3 MS bands", "-b/--bidx")
    r = run("infer", pair[0], "-o", tmp_path / "o.tif", "--model", w3, "-b", "1,2,3", "-q", "--device", "cpu")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(tmp_path / "o.tif") as ds:
        assert ds.count == 3 and ds.tags()["PANSHARP_METHOD"] == "model"

    assert run("infer", pair[0], "-o", tmp_path / "p.tif", "--model", w3, "--method", "gs").exit_code == 2
    _one_line_error(run("infer", pair[0], "-o", tmp_path / "p.tif", "--model", tmp_path / "nope"), "nope")


def test_ms_block_through_infer_and_score(tmp_path):
    import numpy as np
    from rasterio.transform import Affine

    from conftest import PAN_T, write_tif
    from pansharp_cli.io.pairing import lr_grid_transform

    rng = np.random.default_rng(0)
    blocky = np.kron(rng.uniform(100, 1500, (4, 16, 16)).astype(np.uint16), np.ones((1, 2, 2), np.uint16))
    ms = write_tif(tmp_path / "ms.tif", blocky, transform=lr_grid_transform(PAN_T, 4) @ Affine.scale(0.5))
    pan = write_tif(tmp_path / "pan.tif", rng.uniform(100, 1500, (1, 64, 64)).astype(np.uint16), transform=PAN_T)
    r = run("infer", ms, "--pan", pan, "-o", tmp_path / "f.tif", "--method", "gs")
    assert r.exit_code == 0 and "--ms-block 2" in r.stderr  # noted
    r = run("infer", ms, "--pan", pan, "-o", tmp_path / "g.tif", "--method", "gs", "--ms-block", "2", "-q")
    assert r.exit_code == 0, r.stderr
    with rasterio.open(tmp_path / "g.tif") as ds:
        assert ds.tags()["PANSHARP_MS_BLOCK"] == "2" and ds.tags()["PANSHARP_RATIO"] == "4"
    r = run("score", tmp_path / "g.tif", "--format", "json")
    assert r.exit_code == 0 and json.loads(r.stdout)["inputs"]["ratio"] == 4


def test_score_in_parallel_keeps_the_input_order_and_the_values(pair, tmp_path):
    files = []
    for m in ("interp", "brovey", "hcs"):
        f = tmp_path / f"{m}.tif"
        assert run("infer", pair[0], "-o", f, "--method", m, "-q").exit_code == 0
        files.append(f)
    args = [files[0], tmp_path / "missing.tif", files[1], files[2], "--format", "json"]
    serial, parallel = run("score", *args), run("score", *args, "-j", "2")
    assert serial.exit_code == parallel.exit_code == 1 and "missing.tif" in parallel.stderr
    a = [json.loads(line) for line in serial.stdout.splitlines()]
    b = [json.loads(line) for line in parallel.stdout.splitlines()]
    # how each ran differs (the threads, shared by the workers); what each measured does not
    assert all("shared by 2 processes" in r["config"].pop("threads") for r in b)
    assert all(r["config"].pop("threads") for r in a)
    assert [r["path"] for r in b] == [str(f) for f in files] and a == b


def test_score_table_has_one_row_per_file_and_plot_draws_every_metric(pair, tmp_path):
    files = []
    for m in ("interp", "gs"):
        f = tmp_path / f"{m}.tif"
        assert run("infer", pair[0], "-o", f, "--method", m, "-q").exit_code == 0
        files.append(f)
    png = tmp_path / "scores.png"
    r = run("score", *files, "--plot", png)
    assert r.exit_code == 0, r.stderr
    rows = [line for line in r.stdout.splitlines() if "interp.tif" in line or "gs.tif" in line]
    assert len(rows) == 2 and "HQNR" in r.stdout and "D_S^R" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = png.stat().st_mtime_ns
    _one_line_error(run("score", *files, "--plot", png), "scores.png", "already exists")
    assert png.stat().st_mtime_ns == before
    assert run("score", *files, "--plot", png, "--overwrite", "-q").exit_code == 0
    r = run("score", *files, "--plot", files[0])
    assert r.exit_code == 2 and "is the input" in r.stderr


def test_shards_split_a_folder_exactly_and_a_rerun_fills_only_what_is_missing(tmp_path):
    for k in range(7):
        make_pair(tmp_path / "scenes" / f"scene{k}", size=32, seed=k)
    outdir = tmp_path / "out"
    seen = []
    for k in (1, 2, 3):
        r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "interp", "--shard", f"{k}/3", "--json")
        assert r.exit_code == 0, r.stderr
        got = [json.loads(x)["scene"] for x in r.stdout.splitlines()]
        assert f"shard {k}/3: {len(got)} of 7 scenes" in r.stderr
        seen += got
    assert sorted(seen) == [f"scene{k}" for k in range(7)]  # the union is the folder, without overlap
    assert sorted(p.name for p in outdir.iterdir()) == [f"scene{k}.tif" for k in range(7)]
    (outdir / "scene3.tif").unlink()
    r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "interp", "--json")
    assert [json.loads(x)["status"] for x in r.stdout.splitlines()].count("ok") == 1
    for bad in ("0/3", "4/3", "1", "a/b", "1/0"):
        r = run("infer", tmp_path / "scenes", "-o", outdir, "--method", "interp", "--shard", bad)
        assert r.exit_code == 2 and "--shard" in r.stderr, (bad, r.stderr)
    r = run("infer", tmp_path / "scenes" / "scene0" / "ms.tif", "-o", tmp_path / "one.tif", "--shard", "1/2")
    assert r.exit_code == 2 and "--shard splits many scenes" in r.stderr


def test_version_and_help_do_not_import_torch():
    """``pansharp --version`` and every ``--help`` answer without torch (15-22 s on a loaded
    2-core machine otherwise): the CLI module imports only light modules at the top."""
    import subprocess
    import sys

    probe = ("import sys\nfrom pansharp_cli.cli import app\n"
             "try:\n    app(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
             "print('HEAVY', sorted(m for m in ('torch', 'rasterio', 'kornia') if m in sys.modules), file=sys.stderr)")
    for argv in (["--version"], ["--help"], ["infer", "--help"], ["train", "--help"], ["score", "--help"],
                 ["prepare", "--help"]):
        r = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True, timeout=120)
        assert "HEAVY []" in r.stderr, (argv, r.stderr[-500:])


def test_train_help_says_when_tiles_are_required():
    r = CliRunner().invoke(app, ["train", "--help"], env={"COLUMNS": "300"})
    assert "required unless --resume" in r.stdout


def test_progress_lines_in_a_log_are_bounded_in_rate(monkeypatch):
    """Without a terminal: a line per new tenth (from 5 s on) or after 30 s of silence."""
    from pansharp_cli.cli import common as cli

    now = [0.0]
    printed = []
    monkeypatch.setattr(cli.err, "print", lambda text, **kw: printed.append(text))
    lines = cli._LogLines("infer", clock=lambda: now[0])
    for step in range(1, 101):  # 100 steps, 0.1 s each: done in 10 s
        now[0] = step / 10
        lines("fusing", step, 100)
    assert len(printed) == 6 and printed[0].startswith("progress: infer fusing 50/100 (50%)"), printed
    printed.clear()
    slow = cli._LogLines("train", clock=lambda: now[0])
    for step in range(1, 1001):  # 1000 steps of 1 s: a tenth every 100 s, a line every 30 s
        now[0] += 1.0
        slow("steps", step, 1000, "loss 0.1")
    assert 30 <= len(printed) <= 45 and "loss 0.1" in printed[0]


def test_align_pixels_fuses_prepares_and_scores_a_pair_whose_geotransforms_contradict(tmp_path):
    from rasterio.transform import Affine

    rng = np.random.default_rng(1)
    ms = rng.uniform(100, 900, (4, 16, 16)).astype("uint16")
    msp = write_tif(tmp_path / "ms.tif", ms, "EPSG:4326", Affine(2.4, 0, 10, 0, -2.4, 50))  # 2.4-"degree" pixels
    pan = write_tif(tmp_path / "pan.tif", np.kron(ms.mean(0), np.ones((4, 4)))[None].astype("uint16"), None)
    r = run("infer", msp, "--pan", pan, "-o", tmp_path / "no.tif", "--method", "gs")
    _one_line_error(r, "only ms.tif is georeferenced")
    r = run("infer", msp, "--pan", pan, "-o", tmp_path / "f.tif", "--method", "gs", "--align", "pixels")
    assert r.exit_code == 0 and "--align pixels: the MS placed by the pixel grids (ratio 4" in r.stderr
    assert "MS grid phase (1.50, 1.50) pan px (corner)" in r.stderr  # too small a pair to estimate it: corner
    with rasterio.open(tmp_path / "f.tif") as ds:
        assert ds.shape == (64, 64) and ds.crs is None and ds.tags()["PANSHARP_ALIGN"] == "pixels"
        assert ds.tags()["PANSHARP_MS_PHASE"] == "1.5000,1.5000"  # score reads the pair the same way
    r = run("score", tmp_path / "f.tif", "--format", "json")  # the tag says how the pair was aligned
    assert r.exit_code == 0 and "qnr" in json.loads(r.stdout.splitlines()[0]), r.stderr
    r = run("prepare", msp, tmp_path / "red", "--mode", "reduced", "--pan", pan, "--align", "pixels",
            "--test-fraction", "0", "-q")
    assert r.exit_code == 0, r.stderr
    assert json.loads((tmp_path / "red" / "manifest.json").read_text())["parameters"]["align"] == "pixels"


def test_a_cog_with_nodata_carries_an_internal_mask_that_agrees_with_it(tmp_path):
    from rio_cogeo.cogeo import cog_validate

    ms, pan = make_pair(tmp_path / "s", size=128, seed=4)
    with rasterio.open(pan, "r+") as ds:
        ds.nodata = 0
        a = ds.read()
        a[:, :, :40] = 0  # the pan's left third is nodata
        ds.write(a)
    out = tmp_path / "cog.tif"
    r = run("infer", ms, "--pan", pan, "-o", out, "--method", "hcs", "--cog", "-q")
    assert r.exit_code == 0, r.stderr
    assert cog_validate(str(out))[0]
    with rasterio.open(out) as ds:
        assert ds.nodata is not None and ds.mask_flag_enums[0] == [rasterio.enums.MaskFlags.per_dataset]
        empty = (ds.read() == ds.nodata).all(0)
        assert empty[:, :40].all() and not empty[:, 48:].any()
        assert ((ds.read_masks(1) == 0) == empty).all()
