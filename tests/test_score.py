"""Tests of pansharp_cli.score: finding inputs and scoring real files."""

import math

import pytest

from pansharp_cli.classical import ClassicalOptions
from pansharp_cli.errors import PansharpError
from pansharp_cli.infer import fuse_scene
from pansharp_cli.layouts import resolve_scene
from pansharp_cli.physics import MTF
from pansharp_cli.rasters import pair_scene
from pansharp_cli.physics import MTFSettings
from pansharp_cli.score import resolve_job, score_job
from pansharp_cli.tiles import PrepareOptions, prepare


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
