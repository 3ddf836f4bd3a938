"""Tests of pansharp_cli.methods.awlp (AWLP, Otazu et al. 2005), by properties that fail if the
wavelet low-pass, the gains, the luminance share or the injection are wrong (a pan of long waves
only: tests/test_methods_glp.py, with the GLP methods)."""

import json

import numpy as np
import pytest
import rasterio
import torch
from typer.testing import CliRunner

from pansharp_cli.cli import app
from pansharp_cli.experiments.synthetic import synthetic_hrms, turned
from pansharp_cli.methods import awlp
from pansharp_cli.methods.classical import ClassicalOptions
from pansharp_cli.methods.fusers import fuse_whole
from pansharp_cli.metrics import indices as metrics
from pansharp_cli.physics import kernels
from pansharp_cli.physics.operators import a_sr_on
from pansharp_cli.tiling.grid import Grid

QB = (0.34, 0.32, 0.30, 0.22, 0.28, 0.36, 0.25, 0.31)
runner = CliRunner()


def _pair(bands: int, ratio: int, size: int = 192, seed: int = 3):
    """``(truth (1, C, H, W), ms (C, h, w), pan (1, H, W), mtf)``: a turned procedural scene,
    each band blurred by a QuickBird-like gain and decimated; the pan a mix of the bands."""
    x = synthetic_hrms(size * 3 // 2, seed=seed, bands=4)
    if bands > 4:
        x = np.concatenate([x, 0.6 * x[::-1] + 0.2])[:bands]
    truth = turned(x, size).double()
    mtf = kernels.MTF(ratio=ratio, gains=QB[:bands], pan_gain=0.15)
    ms = a_sr_on(truth, mtf.ms_sigmas(bands), Grid(ratio))[0]
    w = torch.linspace(1.0, 0.4, bands, dtype=torch.float64)
    return truth, ms, (truth[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True), mtf


def _fuse(method, ms, pan, mtf, ratio):
    ones = lambda a: np.ones(a.shape[1:], dtype=bool)  # noqa: E731
    out, _ = fuse_whole(ms.float().numpy(), ones(ms), pan.float().numpy(), ones(pan), Grid(ratio),
                        ClassicalOptions(method=method), mtf)
    return out.double()


def _atrous_numpy(pan: np.ndarray, ratio: int) -> np.ndarray:
    """The B-spline cascade written out: each level reflect-pads the image and sums its five
    taps spaced ``2^l`` apart, rows then columns."""
    taps = np.array([1, 4, 6, 4, 1]) / 16
    x = pan.astype(np.float64)
    for level in range(int(np.ceil(np.log2(ratio)))):
        d = 2 ** level
        for axis in (1, 0):
            p = np.pad(x, [(2 * d, 2 * d) if a == axis else (0, 0) for a in (0, 1)], mode="reflect")
            n = x.shape[axis]
            x = sum(t * np.take(p, np.arange(n) + k * d, axis=axis) for k, t in enumerate(taps))
    return x


@pytest.mark.parametrize("ratio", [2, 3, 4, 8])
def test_the_low_pass_is_the_b_spline_cascade_and_reaches_its_radius_only(ratio):
    gen = torch.Generator().manual_seed(ratio)
    pan = torch.rand(1, 1, 70, 90, generator=gen, dtype=torch.float64)
    got = awlp.atrous_lowpass(pan, ratio)[0, 0].numpy()
    assert np.abs(got - _atrous_numpy(pan[0, 0].numpy(), ratio)).max() < 1e-12
    assert awlp.levels(ratio) == {2: 1, 3: 2, 4: 2, 8: 3}[ratio]
    bumped = pan.clone()
    bumped[0, 0, 35, 45] += 1.0
    moved = (awlp.atrous_lowpass(bumped, ratio) - awlp.atrous_lowpass(pan, ratio))[0, 0].abs() > 0
    rows, cols = np.nonzero(moved.numpy())
    r = awlp.radius(ratio)
    assert rows.min() == 35 - r and rows.max() == 35 + r and cols.min() == 45 - r and cols.max() == 45 + r


@pytest.mark.parametrize("bands,ratio", [(4, 4), (8, 4), (4, 2), (8, 2)])
def test_it_beats_interpolation_on_a_simulated_scene(bands, ratio):
    """Wald's protocol on a synthetic scene with per-band blurs: ERGAS at most 0.7 × bicubic
    interpolation's (the B-spline is not matched to the MTF, unlike MTF-GLP's 0.6)."""
    truth, ms, pan, mtf = _pair(bands, ratio)
    base = metrics.ergas(_fuse("interp", ms, pan, mtf, ratio), truth, ratio).item()
    got = metrics.ergas(_fuse("awlp", ms, pan, mtf, ratio), truth, ratio).item()
    assert got < 0.7 * base, (got, base)


def test_the_detail_is_the_pans_fine_scales_in_proportion_to_each_bands_share():
    """A flat MS and a pan with a fine checkerboard: band ``c`` gets ``a_c · share_c`` times the
    pan's fine detail, ``share_c = M_c / mean_k M_k`` (its luminance share), ``a_c = σ(M̃_c)/σ(P)``
    (a flat band: σ 0, no detail) - and an affine change of the pan changes nothing."""
    ratio, size = 4, 64
    levels = torch.tensor([0.2, 0.4, 0.6, 0.8], dtype=torch.float64)
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    ramp = (xx / size).double()  # a band with deviation, the others flat
    ms_hr = levels.view(4, 1, 1).expand(4, size, size).clone()
    ms_hr[3] = 0.6 + 0.4 * ramp
    ms = ms_hr[:, ::ratio, ::ratio].contiguous()
    checker = (((yy + xx) % 2) * 2 - 1).double()
    pan = (0.5 + 0.05 * checker)[None]
    mtf = kernels.MTF(ratio=ratio)
    detail = _fuse("awlp", ms, pan, mtf, ratio) - _fuse("interp", ms, pan, mtf, ratio)
    core = (slice(16, -16), slice(16, -16))
    assert detail[0, :3][(slice(None), *core)].abs().max() < 1e-6  # flat bands: σ(M̃_c) = 0
    assert detail[0, 3][core].abs().max() > 1e-3  # the band with deviation gets the checkerboard
    up = _fuse("interp", ms, pan, mtf, ratio)[0]
    hf = (pan - awlp.atrous_lowpass(pan[None], ratio)[0])[0]
    a3 = float(up[3].std(unbiased=False) / pan.std(unbiased=False))
    want = a3 * (up[3] / up.mean(0)) * hf
    assert torch.allclose(detail[0, 3][core], want[core], atol=1e-5)
    shifted = _fuse("awlp", ms, 1.7 * pan + 0.05, mtf, ratio) - _fuse("interp", ms, pan, mtf, ratio)
    assert (shifted - detail).abs().max() < 1e-5


def test_a_share_is_bounded_where_ringing_takes_the_bands_below_zero():
    """The guard: ``M̃_c / mean_k M̃_k`` is clamped to ``[0, C]``, so bands whose mean is near 0
    (bicubic ringing below 0) get bounded detail, not the unbounded ratio."""
    ms_up = torch.tensor([1e-3, -1e-3 + 1e-9, 0.0, 0.0], dtype=torch.float64).view(1, 4, 1, 1).expand(1, 4, 9, 9)
    pan = torch.zeros(1, 1, 9, 9, dtype=torch.float64)
    pan[..., 4, 4] = 1.0
    out = awlp.awlp(ms_up.contiguous(), pan, awlp.AWLPParams(torch.ones(4, dtype=torch.float64), 2))
    assert torch.isfinite(out).all() and (out - ms_up).abs().max() <= 4 * 1.0


@pytest.mark.parametrize("scene", ["osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance"])
def test_infer_awlp_fuses_each_real_pair_windowed_and_records_its_parameters(tmp_path, shared_data, scene):
    src = shared_data / scene
    out = tmp_path / "a.tif"
    r = runner.invoke(app, ["infer", str(src / "ms.tif"), "--pan", str(src / "pan.tif"), "-o", str(out),
                            "--method", "awlp", "--window", "256", "--json", "-q"])
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["windows"] > 1
    with rasterio.open(out) as ds:
        tags, data = ds.tags(), ds.read(masked=True)
        with rasterio.open(src / "ms.tif") as ms:
            assert ds.count == ms.count and ds.dtypes[0] == ms.dtypes[0]
    params = json.loads(tags["PANSHARP_PARAMS"])
    assert tags["PANSHARP_METHOD"] == "awlp" and params["levels"] >= 1 and len(params["gains"]) == data.shape[0]
    assert np.isfinite(data.compressed().astype(np.float64)).all() and float(data.std()) > 0
