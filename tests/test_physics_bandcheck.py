"""Tests of pansharp_cli.physics.bandcheck: constant bands refused, bands against the pan noted."""

import numpy as np
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.io.pairing import lr_grid_transform

from conftest import PAN_T, make_pair, write_tif


def _pair_with(folder, extra):
    """A smooth 4-band pair plus a fifth MS band ``extra(ms)`` (uint16)."""
    import rasterio

    ms, pan = make_pair(folder, size=128)
    with rasterio.open(ms) as ds:
        a = ds.read()
    a = np.concatenate([a, extra(a)[None].astype(a.dtype)])
    write_tif(ms, a, transform=lr_grid_transform(PAN_T, 4))
    return ms, pan


def test_an_alpha_channel_is_refused_with_the_bands_that_select_the_rest(tmp_path):
    ms, pan = _pair_with(tmp_path / "s", lambda a: np.full(a.shape[1:], 255))
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--method", "gs"])
    assert r.exit_code == 1 and not (tmp_path / "f.tif").exists()
    line = " ".join(r.stderr.split())
    assert "band 5 is constant over the sampled scene" in line and "select the others with -b 1,2,3,4" in line
    ok = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"),
                                  "--method", "gs", "-b", "1,2,3,4"])
    assert ok.exit_code == 0, ok.stderr
    p = CliRunner().invoke(app, ["prepare", str(ms), str(tmp_path / "t"), "--mode", "full", "--pan", str(pan)])
    assert p.exit_code == 1 and "band 5 is constant" in " ".join(p.stderr.split())


def test_a_band_against_the_pan_is_fused_with_a_note(tmp_path):
    ms, pan = _pair_with(tmp_path / "s", lambda a: 2047 - a.mean(0))
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "f.tif"), "--method", "gs"])
    assert r.exit_code == 0, r.stderr
    line = " ".join(r.stderr.split())
    assert "band 5 correlates negatively with the pan (r = -" in line and "wrong sign" in line
    assert "band 4 correlates" not in line


def test_a_pan_side_that_is_not_a_multiple_of_the_ratio_is_checked():
    """A 9×7-pixel MS window over a 17×13 pan at ratio 2 (the last LR row and column only partly
    covered, as on landsat89-dn): those are left out, not a shape error."""
    import torch

    from pansharp_cli.physics.bandcheck import band_stats

    g = torch.Generator().manual_seed(0)
    pan = torch.rand(1, 17, 13, generator=g)
    ms = torch.nn.functional.avg_pool2d(pan[None], 2, ceil_mode=True)[0].repeat(3, 1, 1)
    ms[2] = 1 - ms[2]
    lo, hi, corr = band_stats([(ms, torch.ones(9, 7, dtype=torch.bool), pan, torch.ones(17, 13, dtype=torch.bool))], 2)
    assert corr[0] > 0.99 and corr[2] < -0.99
