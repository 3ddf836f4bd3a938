"""Tests of pansharp_cli.pipelines.score: finding inputs and scoring real files."""

import math

import pytest

from pansharp_cli.methods.classical import ClassicalOptions
from pansharp_cli.errors import PansharpError
from pansharp_cli.pipelines.infer import fuse_scene
from pansharp_cli.io.layouts import resolve_scene
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.io.pairing import pair_scene
from pansharp_cli.physics.kernels import MTFSettings
from pansharp_cli.pipelines.score import resolve_job, score_job
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare


@pytest.fixture
def prepared(synthetic_root, tmp_path):
    out = tmp_path / "prep"
    prepare(synthetic_root, out, PrepareOptions(size=64))
    return out


def _fuse(prepared, tmp_path, key="tileA", method="gs", name=None):
    files = resolve_scene(prepared / key, None)
    out = tmp_path / (name or f"{key}_{method}.tif")
    fuse_scene(pair_scene(files.ms, files.pan), out, ClassicalOptions(method=method), MTF(ratio=4), ref=files.ref)
    return out


def test_inputs_found_from_tags_include_the_reference(prepared, tmp_path):
    fused = _fuse(prepared, tmp_path)
    job = resolve_job(fused)
    assert job.found_by == "tags" and job.ref.name == "ref.tif" and job.ms.name == "lrms.tif"
    rec = score_job(job)
    for k in ("qnr", "d_lambda", "d_s", "qnr_paper", "psnr", "ssim", "ergas", "sam", "sam_rad", "q"):
        assert isinstance(rec[k], float), k
    assert 0 <= rec["qnr"] <= 1 and rec["sam"] == pytest.approx(math.degrees(rec["sam_rad"]))
    assert "degrees" in rec["conventions"]["sam"]


def test_inputs_found_by_key_in_a_prepare_folder(prepared, tmp_path):
    import rasterio
    tagged = _fuse(prepared, tmp_path, name="tagged.tif", key="tileB")
    plain = tmp_path / "tileB_fused.tif"  # another tool's output: same grid, no PANSHARP tags
    with rasterio.open(tagged) as src:
        prof, data = src.profile, src.read()
    with rasterio.open(plain, "w", **prof) as dst:
        dst.write(data)
    job = resolve_job(plain, tiles=prepared)
    assert job.ms.parent.name == "tileB" and job.ref is not None and job.found_by.startswith("tiles")
    assert resolve_job(tagged, tiles=prepared).found_by == "tags"  # tags win over key matching


def test_reference_scored_against_itself_is_perfect(prepared):
    rec = score_job(resolve_job(prepared / "tileA" / "ref.tif", tiles=prepared))
    assert rec["psnr"] is None and rec["ergas"] == 0 and rec["sam"] < 1e-4
    assert any("psnr is null" in n for n in rec["notes"])


def test_fusion_beats_interpolation_on_the_reference_metrics(prepared, tmp_path):
    interp = score_job(resolve_job(_fuse(prepared, tmp_path, method="interp")))
    gs = score_job(resolve_job(_fuse(prepared, tmp_path, method="gs")))
    assert gs["ergas"] < interp["ergas"] and gs["psnr"] > interp["psnr"]


def test_mtf_override_changes_only_the_pan_degradation(prepared, tmp_path):
    fused = _fuse(prepared, tmp_path)
    a = score_job(resolve_job(fused))
    b = score_job(resolve_job(fused, mtf=MTFSettings(sensor="WV2")))
    assert a["d_lambda"] == b["d_lambda"] and a["d_s"] != b["d_s"] and a["psnr"] == b["psnr"]
    assert "sigma=4" in a["conventions"]["pan_lr"]


def test_a_file_without_inputs_or_on_another_grid_is_refused(prepared, tmp_path):
    with pytest.raises(PansharpError, match="cannot find its inputs"):
        resolve_job(prepared / "tileA" / "pan.tif")
    other = prepared / "tileB"
    with pytest.raises(PansharpError, match="does not match the pan grid"):
        score_job(resolve_job(prepared / "tileA" / "lrms.tif", ms=other / "lrms.tif", pan=other / "pan.tif"))


def test_a_file_without_tags_is_read_at_the_ms_scale_not_its_own_guess(tmp_path):
    # A Brovey output stripped of its tags, with one pixel at 2100: guessing from its values
    # would read it at 4095 (then 65535 before), halving every value and wrecking QNR.
    import rasterio

    from conftest import make_pair

    ms, pan = make_pair(tmp_path / "s")
    fused = tmp_path / "b.tif"
    from typer.testing import CliRunner

    from pansharp_cli.cli import app
    assert CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(fused), "--method", "brovey",
                                    "-q"]).exit_code == 0
    tagged = score_job(resolve_job(fused))
    bare = tmp_path / "bare.tif"
    with rasterio.open(fused) as ds:
        prof, a = ds.profile, ds.read()
    a[0, 0, 0] = 2100
    with rasterio.open(bare, "w", **prof) as ds:
        ds.write(a)
    rec = score_job(resolve_job(bare, ms=ms, pan=pan))
    assert abs(rec["qnr"] - tagged["qnr"]) < 0.01 and "the MS's scale" in rec["conventions"]["data"]
    assert score_job(resolve_job(bare, ms=ms, pan=pan, scale=2047))["qnr"] == rec["qnr"]


# ---------------------------------------------------------------- the current set, any tool's files

from typer.testing import CliRunner  # noqa: E402

from pansharp_cli.cli import app  # noqa: E402

NEW = ("hqnr", "d_lambda_k", "d_s_r", "rqnr", "r_q2n", "r_sam", "r_ergas", "d_rho")


def _cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _copy(src, dst, window=None, tags=True, **changes):
    """Rewrite a GeoTIFF (a window of it) as another tool would: no PANSHARP tags unless asked."""
    import rasterio
    with rasterio.open(src) as ds:
        prof = ds.profile
        data = ds.read(window=window)
        t = ds.window_transform(window) if window is not None else ds.transform
        kept = ds.tags() if tags else {}
    prof.update(width=data.shape[2], height=data.shape[1], transform=t)
    prof.update(changes)
    with rasterio.open(dst, "w", **prof) as out:
        out.write(data.astype(prof["dtype"]))
        out.update_tags(**kept)
    return dst


def test_every_record_carries_the_current_set_and_its_configuration(tmp_path):
    from conftest import make_pair
    ms, pan = make_pair(tmp_path / "s", size=256)
    fused = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", fused, "--method", "brovey", "-q").exit_code == 0
    rec = score_job(resolve_job(fused))
    for k in NEW:
        assert isinstance(rec[k], float), k
    assert rec["hqnr"] == pytest.approx((1 - rec["d_lambda_k"]) * (1 - rec["d_s"]))
    assert rec["rqnr"] == pytest.approx((1 - rec["d_lambda_k"]) * (1 - rec["d_s_r"]))
    cfg = rec["config"]
    assert cfg["q_block"] == 32 and cfg["khan"]["decimation_phase"] == [0, 0]
    # no sensor named and a random scene: the generic gains, whose sigma 1.98 has a 15-pixel kernel
    assert cfg["mtf"]["ms_gains"] == [0.3] * 4 and cfg["khan"]["kernel_size"] == 15
    assert len(cfg["reprojection"]["phases"]) == 4 and cfg["data"]["fused_scale"] == 2047
    assert cfg["nodata_fraction"] == 0 and cfg["q2n_name"] == "Q4" and cfg["mtf"]["pan_gain"] == 0.15
    for k in NEW:
        assert rec["conventions"][k], k


def test_bands_chosen_by_infer_are_scored_from_its_tags_or_from_b(tmp_path):
    # An 8-band scene fused with -b 2,3,5,7: the 8-band reference of a prepare folder is cut
    # to the same bands (before, score said: reference shape (8, ...) differs from the fused (4, ...)).
    from conftest import make_pair
    ms, pan = make_pair(tmp_path / "s8", size=256, bands=8)
    tiles = tmp_path / "tiles"
    assert _cli("prepare", ms, tiles, "--mode", "reduced", "--pan", pan, "-q").exit_code == 0
    tile = next(p for p in tiles.iterdir() if p.is_dir())
    fused = tmp_path / f"{tile.name}.tif"
    r = _cli("infer", tile / "lrms.tif", "--pan", tile / "pan.tif", "-b", "2,3,5,7", "-o", fused, "--method", "gs",
             "-q")
    assert r.exit_code == 0, r.stderr
    rec = score_job(resolve_job(fused, tiles=tiles))
    assert rec["inputs"]["bands"] == [2, 3, 5, 7] and rec["config"]["q2n_name"] == "Q4"
    assert isinstance(rec["q2n"], float) and isinstance(rec["psnr"], float)
    bare = _copy(fused, tmp_path / "bare.tif", tags=False)
    with pytest.raises(PansharpError, match="pass -b"):
        score_job(resolve_job(bare, ms=tile / "lrms.tif", pan=tile / "pan.tif"))
    again = score_job(resolve_job(bare, ms=tile / "lrms.tif", pan=tile / "pan.tif", bidx=(2, 3, 5, 7)))
    assert again["hqnr"] == pytest.approx(rec["hqnr"], rel=1e-9)


def test_an_eight_band_reference_gives_q8(tmp_path):
    from conftest import make_pair
    ms, pan = make_pair(tmp_path / "s8", size=256, bands=8)
    tiles = tmp_path / "tiles"
    assert _cli("prepare", ms, tiles, "--mode", "reduced", "--pan", pan, "-q").exit_code == 0
    tile = next(p for p in tiles.iterdir() if p.is_dir())
    fused = tmp_path / "f.tif"
    assert _cli("infer", tile / "lrms.tif", "--pan", tile / "pan.tif", "-o", fused, "--method", "gs", "-q").exit_code == 0
    r = _cli("score", fused, "--format", "table")
    assert r.exit_code == 0 and "Q8" in r.stdout and "HQNR" in r.stdout
    rec = score_job(resolve_job(fused))
    assert rec["config"]["q2n_name"] == "Q8" and 0 < rec["q2n"] < 1


def test_padding_reflect_overrides_a_circular_tag(pair, tmp_path):
    ms, pan = pair
    fused = tmp_path / "c.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", fused, "--method", "gs", "--padding", "circular", "-q").exit_code == 0
    assert score_job(resolve_job(fused))["config"]["padding"] == "circular"
    rec = score_job(resolve_job(fused, padding="reflect"))
    assert rec["config"]["padding"] == "reflect" and "reflect padding" in rec["conventions"]["pan_lr"]
    sens = score_job(resolve_job(fused, mtf=MTFSettings(sensor="QB")))  # new kernels, the recorded border rule
    assert sens["config"]["padding"] == "circular" and sens["config"]["mtf"]["sensor"] == "QB"


def test_a_file_covering_part_of_the_pan_grid_is_scored_on_the_overlap(pair, tmp_path):
    from rasterio.windows import Window
    ms, pan = pair
    full = tmp_path / "full.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", full, "--method", "hcs", "-q").exit_code == 0
    part = _copy(full, tmp_path / "part.tif", window=Window(6, 14, 50, 50), tags=False)  # cols 6..56, rows 14..64
    rec = score_job(resolve_job(part, ms=ms, pan=pan))
    assert rec["config"]["scored_window"] == {"rows": [16, 64], "cols": [8, 56], "pan_shape": [64, 64]}
    assert any("covers part of the pan grid" in n for n in rec["notes"])
    assert isinstance(rec["d_s_r"], float) and isinstance(rec["d_rho"], float)
    assert rec["r_q2n"] is None and any("r_q2n is null (undefined: the image is smaller than one 32x32 MS" in n
                                        for n in rec["notes"])
    import rasterio
    with rasterio.open(full) as ds:
        shifted = ds.transform * rasterio.Affine.translation(0.5, 0)
    off = _copy(full, tmp_path / "off.tif", tags=False, transform=shifted)
    with pytest.raises(PansharpError, match="does not match the pan grid"):
        score_job(resolve_job(off, ms=ms, pan=pan))


def test_another_tools_float_output_with_nodata_is_read_at_the_ms_scale(pair, tmp_path):
    import rasterio
    ms, pan = pair
    fused = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", fused, "--method", "gs", "-q").exit_code == 0
    other = tmp_path / "gdal_like.tif"  # what gdal_pansharpen writes: float32 in DN, nodata, no tags
    with rasterio.open(fused) as ds:
        prof, a = ds.profile, ds.read().astype("float32")
    a[:, :8, :8] = -9999
    prof.update(dtype="float32", nodata=-9999)
    with rasterio.open(other, "w", **prof) as ds:
        ds.write(a)
    rec = score_job(resolve_job(other, ms=ms, pan=pan))
    assert rec["config"]["data"]["fused_scale"] == 2047 and "the MS's scale" in rec["config"]["data"]["fused_rule"]
    assert rec["config"]["nodata_fraction"] == pytest.approx(64 / 4096)
    assert rec["d_s_r"] is not None and rec["hqnr"] is not None


def test_osman_urban_brovey_regression(shared_data, tmp_path):
    # pansharp infer ../shared/data/osman-urban/ms.tif --pan ../shared/data/osman-urban/pan.tif --method brovey -o b.tif
    # pansharp score b.tif --format json      (2026-12-14, at the commit adding this test; the default
    # MTF was then sigma = the ratio, now named: --sigma 4, so that the numbers pin the formulas)
    d = shared_data / "osman-urban"
    fused = tmp_path / "b.tif"
    assert _cli("infer", d / "ms.tif", "--pan", d / "pan.tif", "--method", "brovey", "--sigma", 4, "-o", fused,
                "-q").exit_code == 0
    rec = score_job(resolve_job(fused))
    expected = REGRESSION_OSMAN_BROVEY
    for k, v in expected.items():
        assert rec[k] == pytest.approx(v, abs=1e-6), k


def test_grip_wv2_reduced_resolution_regression_prints_q8(shared_data, tmp_path):
    # pansharp prepare ../shared/data/grip-wv2-8band/ms.tif tiles --mode reduced --pan ../shared/data/grip-wv2-8band/pan.tif
    # pansharp infer tiles/<tile>/lrms.tif --pan tiles/<tile>/pan.tif --method gs -o gs.tif; pansharp score gs.tif --format json
    # (both with --sigma 4: the default of 2026-12-14; and --ms-phase center, the reading of the pair
    # then: since issue 32 the pair's MS is placed at the phase estimated from it, which changes the
    # reference this regression of the metrics' formulas was recorded on)
    d = shared_data / "grip-wv2-8band"
    tiles = tmp_path / "tiles"
    assert _cli("prepare", d / "ms.tif", tiles, "--mode", "reduced", "--pan", d / "pan.tif", "--sigma", 4,
                "--ms-phase", "center", "-q").exit_code == 0
    tile = next(p for p in tiles.iterdir() if p.is_dir())
    fused = tmp_path / "gs.tif"
    assert _cli("infer", tile / "lrms.tif", "--pan", tile / "pan.tif", "--method", "gs", "--sigma", 4, "-o", fused,
                "--ms-phase", "center", "-q").exit_code == 0
    rec = score_job(resolve_job(fused))
    assert rec["config"]["q2n_name"] == "Q8"
    for k, v in REGRESSION_GRIP_GS.items():
        assert rec[k] == pytest.approx(v, abs=1e-6), k


# Measured by the commands in the two tests above (2026-12-14); every metric of the record.
REGRESSION_OSMAN_BROVEY = {
    "hqnr": 0.77142291, "d_lambda_k": 0.13387757, "d_s": 0.10933734, "d_s_r": 3.873e-05, "rqnr": 0.86608889,
    "r_q2n": 0.92079654, "r_sam": 1.41803454, "r_ergas": 2.62002928, "d_rho": 0.05307515, "qnr": 0.85087126,
    "d_lambda": 0.04467618, "qnr_paper": 0.83861023, "d_lambda_paper": 0.04352141, "d_s_paper": 0.08394137}
REGRESSION_GRIP_GS = {
    "hqnr": 0.8497603, "d_lambda_k": 0.07065643, "d_s": 0.08563385, "d_s_r": 0.0, "rqnr": 0.92934357,
    "r_q2n": 0.96307658, "r_sam": 2.07433575, "r_ergas": 2.14022351, "d_rho": 0.12493641, "qnr": 0.84566782,
    "d_lambda": 0.07513218, "qnr_paper": 0.73695639, "d_lambda_paper": 0.15903055, "d_s_paper": 0.08425537,
    "psnr": 23.82175721, "ssim": 0.60993896, "ergas": 7.6965294, "sam": 8.95078485, "q": 0.66613623,
    "q2n": 0.66936313, "scc": 0.48776603}


def test_the_scale_infer_read_its_inputs_at_is_the_scale_score_uses(pair, tmp_path):
    # Before, score read the fused file at its tag (4095) but the MS and pan at their own 2047:
    # every value half as bright, QNR about 0.5.
    ms, pan = pair
    fused = tmp_path / "s.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", fused, "--method", "interp", "--scale", "4095", "-q").exit_code == 0
    rec = score_job(resolve_job(fused))
    assert rec["config"]["data"]["ms_scale"] == rec["config"]["data"]["fused_scale"] == 4095
    explicit = score_job(resolve_job(fused, scale=4095))
    assert rec["qnr"] == explicit["qnr"] and rec["qnr"] > 0.8


def _gdal_pansharpen(ms, pan, out):
    """GDAL's own pansharpening (the VRTPansharpenedDataset behind gdal_pansharpen, weighted
    Brovey with equal weights), copied to a GeoTIFF: another tool's file, without our tags."""
    import rasterio
    from rasterio.shutil import copy as rio_copy
    with rasterio.open(ms) as ds:
        n = ds.count
    bands = "".join(f'<SpectralBand dstBand="{i + 1}"><SourceFilename relativeToVRT="0">{ms}</SourceFilename>'
                    f"<SourceBand>{i + 1}</SourceBand></SpectralBand>" for i in range(n))
    xml = (f'<VRTDataset subClass="VRTPansharpenedDataset"><PansharpeningOptions><Algorithm>WeightedBrovey'
           f'</Algorithm><PanchroBand><SourceFilename relativeToVRT="0">{pan}</SourceFilename><SourceBand>1'
           f"</SourceBand></PanchroBand>{bands}</PansharpeningOptions></VRTDataset>")
    with rasterio.open(xml) as src:
        rio_copy(src, out, driver="GTiff")
    return out


def test_gdal_pansharpen_output_is_scored_like_our_brovey(tmp_path):
    from conftest import make_pair
    ms, pan = make_pair(tmp_path / "s", size=256)
    theirs = _gdal_pansharpen(ms, pan, tmp_path / "gdal.tif")
    ours = tmp_path / "ours.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", ours, "--method", "brovey", "-q").exit_code == 0
    # both at the paper's blur: at a sharper one the two Brovey fusions differ more on this random
    # scene (GDAL's cubic upsampling is not ours); what is tested is reading the foreign file
    a = score_job(resolve_job(theirs, ms=ms, pan=pan, mtf=MTFSettings(4.0)))
    b = score_job(resolve_job(ours, mtf=MTFSettings(4.0)))
    assert "the MS's scale" in a["config"]["data"]["fused_rule"] and a["inputs"]["found_by"] == "options"
    for k in ("hqnr", "d_lambda_k", "d_s", "r_q2n", "qnr"):
        assert a[k] == pytest.approx(b[k], abs=0.02), k
    assert a["d_s_r"] < 1e-3  # a Brovey output's bands sum to the pan: R² = 1


# ---------------------------------------------------------------- issue 17: honest nulls, the right inputs


def test_a_product_of_undefined_factors_is_null_shown_na_with_a_note(tmp_path):
    """A fused image smaller than one Q block: D_λ, D_s and Khan's D_λ are undefined, so HQNR,
    QNR, RQNR and the paper's QNR are null (not 0), n/a in the table, and said on stderr."""
    import json

    from conftest import make_pair

    ms, pan = make_pair(tmp_path / "s", size=24)
    f = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", f, "--method", "hcs", "--sigma", 1, "-q").exit_code == 0
    r = _cli("score", f, "--format", "json")
    assert r.exit_code == 0, r.stderr
    rec = json.loads(r.stdout)
    for name in ("hqnr", "qnr", "rqnr", "qnr_paper"):
        assert rec[name] is None, (name, rec[name])
        assert f"note: {f}: {name} is null (a product of undefined factors" in r.stderr
    assert rec["d_s_r"] is not None  # the defined ones stay
    table = _cli("score", f)
    assert table.exit_code == 0 and "n/a" in table.stdout and "hqnr is null" in table.stderr


def test_a_moved_delivery_still_scores_from_the_relative_paths(pair, tmp_path):
    import json
    import shutil

    ms, pan = pair
    f = ms.parent / "fused.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", f, "--method", "gs", "-q").exit_code == 0
    before = json.loads(_cli("score", f, "--format", "json").stdout)
    moved = tmp_path / "moved"
    shutil.move(ms.parent, moved)
    r = _cli("score", moved / "fused.tif", "--format", "json")
    assert r.exit_code == 0, r.stderr
    after = json.loads(r.stdout)
    assert after["inputs"]["ms"] == str(moved / "ms.tif") and after["hqnr"] == before["hqnr"]


def test_an_input_that_changed_since_is_refused_and_can_be_named_anyway(pair, tmp_path):
    import rasterio

    ms, pan = pair
    f = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", f, "--method", "gs", "-q").exit_code == 0
    with rasterio.open(pan, "r+") as ds:  # the pan replaced, in place
        ds.write(ds.read()[:, ::-1, :].copy())
    r = _cli("score", f)
    assert r.exit_code == 1 and "pan.tif: not the file" in r.stderr and "--pan" in r.stderr
    assert _cli("score", f, "--pan", pan, "-q").exit_code == 0  # named explicitly: scored as asked


def test_a_file_without_fingerprints_is_scored_as_before(pair, tmp_path):
    """Outputs of earlier versions carry paths but no fingerprints: scored against those paths."""
    import rasterio

    ms, pan = pair
    f = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", f, "--method", "gs", "-q").exit_code == 0
    with rasterio.open(f) as ds:
        tags = ds.tags()
    old = {k: v for k, v in tags.items() if not k.endswith(("_FINGERPRINT", "_REL"))}
    _copy(f, tmp_path / "old.tif", tags=False)
    with rasterio.open(tmp_path / "old.tif", "r+") as ds:
        ds.update_tags(**old)
    assert _cli("score", tmp_path / "old.tif", "-q").exit_code == 0


def test_score_stdin_skips_comments_and_blank_lines(pair, tmp_path):
    ms, pan = pair
    f = tmp_path / "f.tif"
    assert _cli("infer", ms, "--pan", pan, "-o", f, "--method", "gs", "-q").exit_code == 0
    r = CliRunner().invoke(app, ["score", "-", "--format", "csv", "-q"],
                           input=f"# fused files of the run\n\n{f}\n  # done\n")
    assert r.exit_code == 0, r.stderr
    assert len(r.stdout.strip().splitlines()) == 2  # the header and one file


# ---------------------------------------------------------------- HQNR against an independent computation


def _uiqi_blocks(a, b, s):
    """Mean UIQI of two (H, W) arrays over non-overlapping s×s blocks (Wang & Bovik 2002), numpy."""
    import numpy as np

    vals = []
    for i in range(0, a.shape[0] - s + 1, s):
        for j in range(0, a.shape[1] - s + 1, s):
            x, y = a[i:i + s, j:j + s].ravel(), b[i:i + s, j:j + s].ravel()
            mx, my = x.mean(), y.mean()
            vx, vy, cxy = x.var(ddof=1), y.var(ddof=1), np.cov(x, y)[0, 1]
            if vx + vy == 0 or mx * mx + my * my == 0:
                continue
            vals.append(4 * cxy * mx * my / ((vx + vy) * (mx * mx + my * my)))
    return float(np.mean(vals))


def _hqnr_toolbox(ms, pan, fused, ratio, ms_gain, pan_gain, size=41):
    """HQNR at the toolbox's conventions (SPEC §6b), written apart from pansharp's metrics: a
    41×41 Gaussian of the Nyquist gain (scipy, mirror borders), decimation from pixel 0, Khan's
    D_λ with sewar's Q2n (the toolbox's) on 32/ratio blocks, D_s with UIQI blocks 32 / 32/ratio,
    q = 1. ms (C, h, w), pan (H, W), fused (C, H, W) numpy float64 on [0, 1]."""
    import numpy as np
    from scipy.ndimage import correlate
    from sewar.full_ref import q2n

    def blur(img, gain):
        sigma = ratio * math.sqrt(-2 * math.log(gain)) / math.pi
        t = np.arange(size) - size // 2
        g = np.exp(-t * t / (2 * sigma * sigma))
        k = np.outer(g, g) / np.outer(g, g).sum()
        return correlate(img, k, mode="mirror")

    s = 32
    fused_lr = np.stack([blur(b, ms_gain)[::ratio, ::ratio] for b in fused])
    d_lambda_k = 1 - q2n(ms.transpose(1, 2, 0), fused_lr.transpose(1, 2, 0), s // ratio, s // ratio)
    pan_lr = blur(pan, pan_gain)[::ratio, ::ratio]
    d_s = np.mean([abs(_uiqi_blocks(fused[c], pan, s) - _uiqi_blocks(ms[c], pan_lr, s // ratio))
                   for c in range(ms.shape[0])])
    return (1 - d_lambda_k) * (1 - d_s)


@pytest.mark.parametrize("method", ["gs", "default"])
def test_hqnr_on_osman_urban_matches_an_independent_toolbox_computation(shared_data, tmp_path, method):
    """GS and the default model on the real pair, scored at the generic gains 0.3 / 0.15
    (``score --sensor generic``): HQNR within 1e-3 of :func:`_hqnr_toolbox`."""
    import numpy as np
    import rasterio
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import SceneReader

    pytest.importorskip("sewar")
    d = shared_data / "osman-urban"
    fused = tmp_path / "f.tif"
    args = ["--method", "gs"] if method == "gs" else ["--device", "cpu"]
    assert _cli("infer", d / "ms.tif", "--pan", d / "pan.tif", *args, "-o", fused, "-q").exit_code == 0
    rec = score_job(resolve_job(fused, mtf=MTFSettings(sensor="generic")))
    assert rec["config"]["mtf"]["ms_gains"] == [0.3] * 4 and rec["config"]["mtf"]["pan_gain"] == 0.15
    pair = pair_scene(d / "ms.tif", d / "pan.tif")
    with SceneReader(pair) as reader:  # the MS on the pan-derived LR grid (pansharp's alignment)
        (h, w), (H, W) = pair.lr_shape, pair.pan_shape
        ms, mv = reader.read_ms(Window(0, 0, w, h))
        pan, pv = reader.read_pan(Window(0, 0, W, H))
    assert mv.all() and pv.all()
    with rasterio.open(fused) as ds:
        f = ds.read().astype(np.float64) / float(ds.tags()["PANSHARP_SCALE"])
    theirs = _hqnr_toolbox(ms.astype(np.float64), pan[0].astype(np.float64), f, pair.ratio, 0.3, 0.15)
    assert rec["hqnr"] == pytest.approx(theirs, abs=1e-3), (rec["hqnr"], theirs)
