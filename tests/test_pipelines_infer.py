"""Tests of pansharp_cli.pipelines.infer: the windowed scene pipeline."""

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine
from rasterio.windows import Window

from pansharp_cli.methods.classical import ClassicalOptions
from pansharp_cli.errors import PansharpError
from pansharp_cli.pipelines.infer import fuse_scene
from pansharp_cli.methods.fusers import fuse_whole
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.io.pairing import SceneReader, pair_scene
from pansharp_cli.experiments.synthetic import write_synthetic_scene

from conftest import PAN_T, make_pair


@pytest.fixture(params=[None, "0.7,2.3", "corner"], ids=["center", "phase-0.7-2.3", "corner"])
def scene(tmp_path, request):
    """The synthetic pair, and the same files placed by their pixel grids at an arbitrary
    sub-pixel phase and at the corner phase (read on the MS's own grid: issue 32)."""
    files = write_synthetic_scene(tmp_path / "sn", size=96, seed=4, key="s")
    if request.param is None:
        return pair_scene(files["ms"], files["pan"])
    return pair_scene(files["ms"], files["pan"], align="pixels", ms_phase=request.param)


OPTIONS = [ClassicalOptions(method="interp"), ClassicalOptions(method="brovey", srf="regress"),
           ClassicalOptions(method="gs"), ClassicalOptions(method="hcs"),
           ClassicalOptions(method="hcs", hcs_mode="naive"), ClassicalOptions(method="mtf-glp-hpm"),
           ClassicalOptions(method="mtf-glp-fs"), ClassicalOptions(method="bdsd-pc"), ClassicalOptions(method="awlp")]


@pytest.mark.parametrize("opts", OPTIONS, ids=lambda o: f"{o.method}-{o.srf}-{o.hcs_mode}")
def test_windowed_equals_whole_image(scene, tmp_path, opts):
    mtf = MTF(ratio=4)
    with SceneReader(scene) as r:
        ms, mv = r.read_ms(Window(0, 0, 24, 24))
        pan, pv = r.read_pan(Window(0, 0, 96, 96))
    whole, _ = fuse_whole(ms, mv, pan, pv, scene.grid, opts, mtf)
    expected = scene.ms_radiometry.to_dn(whole[0].numpy())
    for window in (32, 48, 1024):
        out = tmp_path / f"w{window}.tif"
        rep = fuse_scene(scene, out, opts, mtf, window=window)
        with rasterio.open(out) as ds:
            got = ds.read()
        assert np.abs(got.astype(int) - expected.astype(int)).max() <= 1, window  # ≤ 1 DN rounding
        assert rep.windows == (9 if window == 32 else 4 if window == 48 else 1)


def test_output_takes_the_pan_grid_ms_bands_dtype_and_tags(scene, tmp_path):
    out = tmp_path / "o.tif"
    fuse_scene(scene, out, ClassicalOptions(method="gs"), MTF(ratio=4), creation_options={"COMPRESS": "LZW"})
    with rasterio.open(out) as ds, rasterio.open(scene.pan_path) as pan, rasterio.open(scene.ms_path) as ms:
        assert (ds.width, ds.height, ds.count) == (pan.width, pan.height, ms.count)
        assert ds.crs == pan.crs and ds.transform == pan.transform and ds.dtypes[0] == "uint16"
        assert ds.descriptions == ms.descriptions and ds.compression.name == "lzw"
        tags = ds.tags()
    assert tags["PANSHARP_METHOD"] == "gs" and tags["PANSHARP_SCALE"] == "2047"
    assert json.loads(tags["PANSHARP_MTF"])["pan_sigma"] == 4.0
    assert tags["PANSHARP_MS"] == str(scene.ms_path.resolve())
    assert "alpha" in json.loads(tags["PANSHARP_PARAMS"])


def test_nodata_is_carried_and_stays_nodata(tmp_path):
    ms_p, pan_p = make_pair(tmp_path, size=64, ms_nodata=0)
    with rasterio.open(ms_p, "r+") as ds:
        a = ds.read()
        a[:, :4, :] = 0  # top quarter of the MS is nodata
        ds.write(a)
    out = tmp_path / "o.tif"
    rep = fuse_scene(pair_scene(ms_p, pan_p), out, ClassicalOptions(method="hcs"), MTF(ratio=4))
    with rasterio.open(out) as ds:
        assert ds.nodata == 0
        f = ds.read()
    assert (f[:, :12, :] == 0).all()  # LR rows 0..3 -> pan rows 0..12 (interpolation support)
    assert (f[:, 20:, :] > 0).all()
    assert rep.invalid_pixels >= 12 * 64


def test_uncovered_pixels_without_nodata_are_reported(tmp_path):
    # The MS covers only the left half of the pan.
    ms_p, pan_p = make_pair(tmp_path, size=64)
    lr = PAN_T @ Affine.translation(-1.5, -1.5) @ Affine.scale(4)
    with rasterio.open(ms_p) as ds:
        half = ds.read()[:, :, :8]
        prof = ds.profile | {"width": 8, "transform": lr}
    with rasterio.open(ms_p, "w", **prof) as ds:
        ds.write(half)
    pair = pair_scene(ms_p, pan_p)
    rep = fuse_scene(pair, tmp_path / "o.tif", ClassicalOptions(method="interp"), MTF(ratio=4))
    assert rep.invalid_pixels > 0 and any("--nodata" in n for n in rep.notes)
    rep = fuse_scene(pair, tmp_path / "o2.tif", ClassicalOptions(method="interp"), MTF(ratio=4), nodata=65535)
    with rasterio.open(tmp_path / "o2.tif") as ds:
        assert ds.nodata == 65535 and (ds.read()[:, :, -8:] == 65535).all()


def test_failure_half_way_leaves_nothing_at_the_output(tmp_path):
    ms_p, pan_p = make_pair(tmp_path, size=512)
    pair = pair_scene(ms_p, pan_p)
    data = pan_p.read_bytes()
    pan_p.write_bytes(data[: len(data) * 3 // 4])  # truncated after pairing: reads fail later
    out = tmp_path / "o.tif"
    with pytest.raises(PansharpError, match="pan.tif"):
        fuse_scene(pair, out, ClassicalOptions(method="interp"), MTF(ratio=4), window=128)
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".o.tif")]


def test_real_pair_fuses_onto_the_pan_grid(shared_data, tmp_path):
    d = shared_data / "osman-urban"
    out = tmp_path / "fused.tif"
    rep = fuse_scene(pair_scene(d / "ms.tif", d / "pan.tif"), out, ClassicalOptions(method="hcs"), MTF(ratio=4))
    with rasterio.open(out) as ds:
        assert (ds.count, ds.height, ds.width) == (4, 800, 800) and ds.dtypes[0] == "uint16"
        assert ds.crs.to_epsg() == 32649
        with rasterio.open(d / "pan.tif") as pan:
            assert ds.transform == pan.transform
        assert ds.read().max() <= 2047
    assert rep.invalid_pixels == 0


@pytest.mark.parametrize("phase", [None, "0.7,2.3"])
def test_model_windowed_equals_whole_image(tmp_path, phase):
    # A (randomly initialised) PanNet through the windowed path: same values as one whole pass,
    # to 1e-5 in [0, 1] units, everywhere including window borders.
    import torch

    from pansharp_cli.methods.fusers import ModelFuser
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.pipelines.prepare import PrepareOptions, prepare

    write_synthetic_scene(tmp_path / "sn", size=320, seed=5, key="m")  # 5 windows of 64 a row: batches of 3 form
    prepare(tmp_path / "sn", tmp_path / "tiles", PrepareOptions(size=0, test_fraction=0))
    t = tmp_path / "tiles" / "m"
    pair = pair_scene(t / "lrms.tif", t / "pan.tif", **({} if phase is None else {"align": "pixels", "ms_phase": phase}))
    torch.manual_seed(0)
    fuser = ModelFuser(PanNet(PanNetConfig(bands=4, highpass=9)), {"id": "random-init"})
    mtf = MTF(ratio=4)
    with SceneReader(pair) as r:
        ms, mv = r.read_ms(Window(0, 0, 80, 80))
        pan, pv = r.read_pan(Window(0, 0, 320, 320))
    whole, _ = fuse_whole(ms, mv, pan, pv, pair.grid, fuser, mtf)
    expected = np.clip(whole[0].numpy(), 0, 1)
    from pansharp_cli.pipelines.infer import scene as scene_mod
    from pansharp_cli.tiling.windows import iter_scene_windows

    wins = list(iter_scene_windows(pair.pan_shape, 4, 64, scene_mod.scene_halo(fuser, pair)))
    assert max(map(len, scene_mod._batches(wins, 3))) == 3  # a batch of windows is fused together (it lost the phase once)
    for window, batch in ((64, 1), (96, 1), (64, 3)):
        out = tmp_path / f"m{window}_{batch}.tif"
        rep = fuse_scene(pair, out, fuser, mtf, window=window, batch=batch)
        with rasterio.open(out) as ds:
            got = ds.read()
            assert json.loads(ds.tags()["PANSHARP_MODEL"])["id"] == "random-init"
        assert rep.windows > 1 and np.abs(got - expected).max() < 1e-5, (window, batch)


def test_the_python_api_fuses_with_a_model_as_infer_does(tmp_path):
    # infer's model wiring lives in the library: a weights file in, a fused GeoTIFF out.
    import torch

    from pansharp_cli.pipelines.infer import fuse_files

    from pansharp_cli.methods.fusers import classical_fuser, model_fuser
    from pansharp_cli.io.layouts import SceneFiles
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.physics.kernels import MTFSettings
    from pansharp_cli.learn.weights import save_weights

    ms, pan = make_pair(tmp_path / "s")
    torch.manual_seed(0)
    w = tmp_path / "m.safetensors"
    save_weights(w, PanNet(PanNetConfig(bands=4, highpass=5)), {"physics": {"mtf": {"sigma": 3.0}}})
    make, loaded = model_fuser(w, device="cpu")
    rep = fuse_files(SceneFiles("s", pan, ms), tmp_path / "m.tif", make)
    assert loaded == w.resolve() and rep.method == "model"
    with rasterio.open(tmp_path / "m.tif") as ds:
        rec = json.loads(ds.tags()["PANSHARP_MTF"])  # the pair's sensor MTF, not the model's training one
        assert rec["sigma"] is None and rec["gains"] and "no sensor named" in rec["origin"]
    rep = fuse_files(SceneFiles("s", pan, ms), tmp_path / "g.tif", classical_fuser(ClassicalOptions("gs"), MTFSettings(2.0)))
    with rasterio.open(tmp_path / "g.tif") as ds:
        assert ds.tags()["PANSHARP_METHOD"] == "gs" and json.loads(ds.tags()["PANSHARP_MTF"])["sigma"] == 2.0


def test_float_output_values_clipped_to_a_zero_nodata_stay_data(tmp_path):
    # Brovey on a float scene whose pan is 0 in one corner: the fused values there are 0 (valid),
    # and the output's nodata is 0; they must not become nodata.
    d = tmp_path / "f"
    d.mkdir()
    rng = np.random.default_rng(0)
    ms = rng.uniform(0.2, 0.8, (4, 16, 16)).astype(np.float32)
    pan = np.kron(ms.mean(0), np.ones((4, 4))).astype(np.float32)[None]
    pan[:, :8, :8] = 0.0
    from conftest import write_tif
    from pansharp_cli.io.pairing import lr_grid_transform

    msp = write_tif(d / "ms.tif", ms, transform=lr_grid_transform(PAN_T, 4), nodata=0.0)
    pp = write_tif(d / "pan.tif", pan, transform=PAN_T)
    out = tmp_path / "o.tif"
    fuse_scene(pair_scene(msp, pp), out, ClassicalOptions(method="brovey"), MTF(ratio=4))
    with rasterio.open(out) as ds:
        f = ds.read(masked=True)
        assert ds.nodata == 0 and not f.mask.any()  # every pixel is data
        assert 0 < float(np.asarray(f)[:, :8, :8].max()) < 1e-30  # moved just off 0


@pytest.mark.parametrize("method", ["interp", "brovey", "gs", "hcs", "model"])
def test_pixels_marked_valid_do_not_depend_on_nodata_beside_them(tmp_path, method):
    # The valid mask covers each method's support (bicubic: 4 taps; a network: its receptive
    # field), so a pixel written as valid next to a nodata collar is exactly what it is when the
    # collar holds data. Before: interp wrote 1070 DN as valid beside nodata on a 1000-DN scene,
    # and the default model's first valid rows beside a collar differed by 52 DN on average.
    import torch

    from conftest import write_tif
    from pansharp_cli.methods.fusers import ModelFuser
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.io.pairing import lr_grid_transform

    rng = np.random.default_rng(1)
    ms = rng.uniform(0.2, 0.6, (4, 32, 32)).astype(np.float32)
    pan = (np.kron(ms.mean(0), np.ones((4, 4))) + rng.normal(0, 0.02, (128, 128))).astype(np.float32)[None]
    outs = {}
    for name, collar in (("full", False), ("collar", True)):
        d = tmp_path / name
        d.mkdir()
        m, p = ms.copy(), pan.copy()
        if collar:
            m[:, :5, :] = np.nan
            p[:, :20, :] = np.nan
        msp = write_tif(d / "ms.tif", m, transform=lr_grid_transform(PAN_T, 4))
        pp = write_tif(d / "pan.tif", p, transform=PAN_T)
        if method == "model":
            torch.manual_seed(0)
            fuser = ModelFuser(PanNet(PanNetConfig(bands=4, highpass=5)), {})
        else:
            fuser = ClassicalOptions(method=method)
        fuse_scene(pair_scene(msp, pp), d / "o.tif", fuser, MTF(ratio=4), nodata=-1.0)
        with rasterio.open(d / "o.tif") as ds:
            outs[name] = ds.read()
    valid = outs["collar"][0] != -1
    assert valid[:20].sum() == 0 and valid[60:].all()  # the collar, and the rows that read it, are nodata
    if method in ("interp", "model"):  # no scene statistics: exactly the same values
        np.testing.assert_allclose(outs["collar"][:, valid], outs["full"][:, valid], atol=1e-5)


def test_a_scenes_shard_depends_on_its_name_alone():
    from pansharp_cli.pipelines.infer import ListedScene, select_shard, shard_of
    keys = [f"tile{k:04d}" for k in range(200)]
    listed = [ListedScene(k, None, "x") for k in keys]
    for n in (1, 2, 5):
        parts = [select_shard(listed, k, n) for k in range(1, n + 1)]
        assert sorted(x.key for p in parts for x in p) == keys  # exact cover, no overlap
        assert all(len(p) > 200 / n / 2 for p in parts)  # roughly balanced
    fewer = [x for x in listed if x.key != "tile0007"]
    assert {x.key for x in select_shard(fewer, 2, 5)} == {x.key for x in select_shard(listed, 2, 5)} - {"tile0007"}
    assert shard_of("tile0001", 5) == shard_of("tile0001", 5) and 1 <= shard_of("", 3) <= 3


def test_bf16_precision_stays_close_to_fp32_and_is_recorded(tmp_path):
    import numpy as np
    import rasterio
    from typer.testing import CliRunner

    from conftest import make_pair
    from pansharp_cli.cli import app
    ms, pan = make_pair(tmp_path / "s", size=128)
    outs = {}
    for p in ("fp32", "bf16"):
        outs[p] = tmp_path / f"{p}.tif"
        r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(outs[p]), "--precision", p,
                                     "--device", "cpu", "-q", "--method", "model"])
        assert r.exit_code == 0, r.stderr
    with rasterio.open(outs["fp32"]) as a, rasterio.open(outs["bf16"]) as b:
        x, y = a.read().astype(float), b.read().astype(float)
        assert a.tags()["PANSHARP_PRECISION"] == "fp32" and b.tags()["PANSHARP_PRECISION"] == "bf16"
    diff = np.abs(x - y)
    assert 0 < diff.mean() < 3 and diff.max() < 40  # DN of an 11-bit scene (measured: ~1 DN mean on osman-urban)
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "c.tif"), "--method", "hcs",
                                 "--precision", "bf16"])
    assert r.exit_code == 2 and "--precision bf16 runs a trained network" in r.stderr


def test_a_float_output_marks_pixels_without_input_as_nan_nodata(tmp_path):
    """NaN pixels of a float32 MS, no --nodata: the output writes NaN there and tags NaN as its
    nodata (0.0 would be read as a dark pixel)."""
    from conftest import PAN_T, write_tif
    from pansharp_cli.pipelines.infer import fuse_files
    from pansharp_cli.methods.fusers import classical_fuser
    from pansharp_cli.io.layouts import SceneFiles
    from pansharp_cli.physics.kernels import MTFSettings
    from pansharp_cli.io.pairing import lr_grid_transform

    rng = np.random.default_rng(1)
    ms = rng.uniform(0.1, 0.9, (4, 16, 16)).astype(np.float32)
    ms[:, 4:6, 4:6] = np.nan
    pan = np.kron(ms[:, :, :].mean(0), np.ones((4, 4))).astype(np.float32)[None]
    pan[np.isnan(pan)] = 0.5
    write_tif(tmp_path / "ms.tif", ms, transform=lr_grid_transform(PAN_T, 4))
    write_tif(tmp_path / "pan.tif", pan, transform=PAN_T)
    out = tmp_path / "f.tif"
    fuse_files(SceneFiles("s", tmp_path / "pan.tif", tmp_path / "ms.tif"), out,
               classical_fuser(ClassicalOptions("gs"), MTFSettings(2.0)))
    with rasterio.open(out) as ds:
        a = ds.read()
        assert ds.nodata is not None and np.isnan(ds.nodata)
    assert np.isnan(a[:, 17:23, 17:23]).all()  # the pan pixels under the NaN MS pixels (taps included)
    assert np.isfinite(a[:, :8, :8]).all() and not (a[:, :8, :8] == 0).any()


# The request behind `pansharp infer`: the Python API refuses what the command line refuses,
# with the same message (issue 19: no validation that the library lacks).
BAD_REQUESTS = [
    (dict(method="gs", model="m.safetensors"), [], "--model runs the network; it cannot be combined with --method gs"),
    (dict(method="brovey", adapt=True), [], "--adapt trains the network; it cannot be combined with --method brovey"),
    (dict(fast=True, adapt_steps=5, gain=0.1), [], "--adapt-steps, --gain: only with --adapt"),
    (dict(fast=True, adapt=True), [], "--fast chooses the default's method without learning; it cannot be combined "
                                      "with --adapt"),
    (dict(fast=True, method="gs"), [], "it cannot be combined with --method gs"),
    (dict(adapt=True, adapt_steps=5, adapt_minutes=1.0), [], "give --adapt-steps or --adapt-minutes, not both"),
    (dict(method="gs", precision="bf16"), [], "--precision bf16 runs a trained network"),
    (dict(adapt=True, precision="tf32"), [], "--precision tf32 is for fusing with a trained model"),
    (dict(method="brovey", srf_weights=(1.0, 1.0)), [], "--srf-weights is used by --srf fixed only (got --srf average)"),
    (dict(method="brovey", srf="fixed", srf_weights=(1.0, -1.0)), [], "weights must not be negative"),
    (dict(method="gs", sigma=2.0, sensor="WV2"), [], "give --sigma or --sensor, not both"),
    (dict(method="gs", bidx=(1, 1)), [], "--bidx '1,1' repeats a band"),
    (dict(method="gs", shard="2/1"), [], "--shard"),
    (dict(method="gs", shard="1/2"), [], "--shard splits many scenes (a folder or a list); this is one scene"),
    (dict(adapt=True, adapt_shared=True), [], "--adapt-shared is for many scenes"),
]


def _cli_args(kw: dict) -> list[str]:
    args = []
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        if v is True:
            args.append(flag)
        elif isinstance(v, tuple):
            args += ["-b" if k == "bidx" else flag, ",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)]
        else:
            args += [flag, str(v)]
    return args


@pytest.mark.parametrize("kw,_,message", BAD_REQUESTS, ids=lambda x: None)
def test_the_request_refuses_what_the_command_line_refuses_with_the_same_message(tmp_path, kw, _, message):
    from typer.testing import CliRunner

    from pansharp_cli.cli import app
    from pansharp_cli.errors import UsageError
    from pansharp_cli.pipelines.infer import InferRequest

    files = write_synthetic_scene(tmp_path / "sn", size=32, seed=1, key="s")
    with pytest.raises(UsageError) as e:
        InferRequest(scene=files["ms"], output=tmp_path / "o.tif", pan=files["pan"], **kw)
    assert message in str(e.value)
    r = CliRunner().invoke(app, ["infer", str(files["ms"]), "--pan", str(files["pan"]), "-o", str(tmp_path / "o.tif"),
                                 *_cli_args(kw)])
    assert r.exit_code == 2 and " ".join(message.split()) in " ".join(r.stderr.split()), r.stderr
    assert not (tmp_path / "o.tif").exists()


def test_run_infer_fuses_a_scene_and_says_what_it_did_through_its_reporter(tmp_path):
    from pansharp_cli.pipelines.infer import InferRequest, Reporter, run_infer

    files = write_synthetic_scene(tmp_path / "sn", size=64, seed=2, key="s")
    said = []

    class Collect(Reporter):
        def notes(self, notes):
            said.extend(notes)

    out = tmp_path / "gs.tif"
    result = run_infer(InferRequest(scene=files["ms"], output=out, pan=files["pan"], method="gs", window=32), Collect())
    assert result.ok and result.report.output == out and result.report.method == "gs"
    with rasterio.open(out) as ds:
        assert ds.count == result.report.shape[0] and ds.tags()["PANSHARP_METHOD"] == "gs"
    assert any("window" in n for n in said)  # 32 is narrower than twice GS's halo: widened, with a note
    with pytest.raises(PansharpError, match="exists"):  # no --overwrite: the output stays
        run_infer(InferRequest(scene=files["ms"], output=out, pan=files["pan"], method="gs"))


def test_shard_auto_reads_the_job_arrays_variables_and_refuses_what_it_cannot_number():
    from pansharp_cli.errors import UsageError
    from pansharp_cli.pipelines.infer import parse_shard, shard_from_env

    slurm = {"SLURM_ARRAY_TASK_MIN": "0", "SLURM_ARRAY_TASK_MAX": "9", "SLURM_ARRAY_TASK_COUNT": "10"}
    assert shard_from_env(slurm | {"SLURM_ARRAY_TASK_ID": "0"}) == (1, 10)
    assert shard_from_env(slurm | {"SLURM_ARRAY_TASK_ID": "9", "SLURM_ARRAY_TASK_STEP": "1"}) == (10, 10)
    assert shard_from_env({"SLURM_ARRAY_TASK_ID": "7", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_MAX": "7",
                           "SLURM_ARRAY_TASK_STEP": "2", "SLURM_ARRAY_TASK_COUNT": "4"}) == (4, 4)  # --array=1-7:2
    assert shard_from_env({"AWS_BATCH_JOB_ARRAY_INDEX": "4", "PANSHARP_SHARD_COUNT": "5"}) == (5, 5)
    assert parse_shard("auto", {"JOB_COMPLETION_INDEX": "0", "PANSHARP_SHARD_COUNT": "2"}) == (1, 2)
    bad = [({}, "no job array found"),
           ({"SLURM_ARRAY_TASK_ID": "4", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_MAX": "9",
             "SLURM_ARRAY_TASK_COUNT": "3"}, "give --shard K/N for an unevenly"),
           ({"SLURM_ARRAY_TASK_ID": "4"}, "SLURM_ARRAY_TASK_MIN"),
           ({"JOB_COMPLETION_INDEX": "3", "PANSHARP_SHARD_COUNT": "3"}, "K must be from 1 to N"),
           ({"JOB_COMPLETION_INDEX": "x", "PANSHARP_SHARD_COUNT": "3"}, "is not a whole number")]
    for env, needle in bad:
        with pytest.raises(UsageError, match=needle):
            shard_from_env(env)


def test_reads_and_writes_never_overlap(tmp_path, monkeypatch):
    # GDAL's block cache is shared by every dataset: a window read on one thread while another
    # thread wrote the output lost the last band of one window core about once in 40 fusions
    # (2026-12-24, two I/O threads). Every read of the inputs and every write of the output must
    # happen one at a time, whichever thread makes it.
    import threading
    import time

    from pansharp_cli.io.writing import RasterWriter

    calls, lock, active = [], threading.Lock(), []

    def timed(fn, kind):
        def wrapper(*a, **k):
            with lock:
                active.append(kind)
                calls.append(tuple(active))
            try:
                time.sleep(0.002)  # long enough for a call on another thread to start meanwhile
                return fn(*a, **k)
            finally:
                with lock:
                    active.remove(kind)
        return wrapper

    monkeypatch.setattr(SceneReader, "read_pan", timed(SceneReader.read_pan, "read"))
    monkeypatch.setattr(SceneReader, "read_ms", timed(SceneReader.read_ms, "read"))
    monkeypatch.setattr(RasterWriter, "write", timed(RasterWriter.write, "write"))
    files = write_synthetic_scene(tmp_path / "sn", size=192, seed=4, key="s")
    pair = pair_scene(files["ms"], files["pan"])
    for opts in (ClassicalOptions(method="brovey"), ClassicalOptions(method="mtf-glp-hpm")):
        calls.clear()
        rep = fuse_scene(pair, tmp_path / f"{opts.method}.tif", opts, MTF(ratio=4), window=32)
        assert rep.windows > 20 and "write" in {k for c in calls for k in c}
        assert max(map(len, calls)) == 1, [c for c in calls if len(c) > 1][:3]
