"""Tests of pansharp_cli.methods.glp: MTF-GLP-HPM and MTF-GLP-FS, by properties that fail if
the low-pass, the gains or the injection are wrong."""

import numpy as np
import pytest
import torch

from pansharp_cli.experiments.synthetic import synthetic_hrms, turned
from pansharp_cli.methods import glp
from pansharp_cli.methods.classical import ClassicalOptions
from pansharp_cli.methods.fusers import fuse_whole
from pansharp_cli.metrics import indices as metrics
from pansharp_cli.physics import kernels
from pansharp_cli.physics.operators import a_sr_on
from pansharp_cli.tiling.grid import Grid

QB = (0.34, 0.32, 0.30, 0.22, 0.28, 0.36, 0.25, 0.31)
METHODS = ("mtf-glp-hpm", "mtf-glp-fs")


def _pair(bands: int, ratio: int, size: int = 192, seed: int = 3, phase=(0.0, 0.0)):
    """``(truth (1, C, H, W), ms (C, h, w), pan (1, H, W), mtf)``: a turned procedural scene,
    each band blurred by its QuickBird-like gain and sampled at ``phase``; the pan a mix of the
    bands."""
    big = size * 3 // 2
    x = synthetic_hrms(big, seed=seed, bands=4)
    if bands > 4:
        x = np.concatenate([x, 0.6 * x[::-1] + 0.2])[:bands]
    truth = turned(x, size).double()
    mtf = kernels.MTF(ratio=ratio, gains=QB[:bands], pan_gain=0.15)
    ms = a_sr_on(truth, mtf.ms_sigmas(bands), Grid(ratio, phase))[0]
    w = torch.linspace(1.0, 0.4, bands, dtype=torch.float64)
    pan = (truth[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)
    return truth, ms, pan, mtf


def _fuse(method, ms, pan, mtf, grid):
    ones = lambda a: np.ones(a.shape[1:], dtype=bool)  # noqa: E731
    out, _ = fuse_whole(ms.float().numpy(), ones(ms), pan.float().numpy(), ones(pan), grid,
                        ClassicalOptions(method=method), mtf)
    return out.double()


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("bands,ratio", [(4, 4), (8, 4), (4, 2), (8, 2)])
def test_each_beats_interpolation_on_a_simulated_scene(method, bands, ratio):
    """Wald's protocol on a synthetic scene with per-band blurs, the pair's MTF given: ERGAS at
    most 0.6 × bicubic interpolation's."""
    truth, ms, pan, mtf = _pair(bands, ratio)
    base = metrics.ergas(_fuse("interp", ms, pan, mtf, Grid(ratio)), truth, ratio).item()
    got = metrics.ergas(_fuse(method, ms, pan, mtf, Grid(ratio)), truth, ratio).item()
    assert got < 0.6 * base, (method, got, base)


@pytest.mark.parametrize("method", METHODS + ("awlp",))
def test_a_pan_without_detail_beyond_the_ms_gives_the_upsampled_ms(method):
    """A pan of long waves only (nothing above the MTF's cut-off, nor above AWLP's B-spline
    low-pass, methods/awlp.py): ``P − P_L ≈ 0`` (the blur still takes about 1 % of a 96-pixel
    wave), so the fused bands are the interpolated MS within 1 % of their range."""
    ratio, size = 4, 128
    yy, xx = torch.meshgrid(torch.arange(size, dtype=torch.float64), torch.arange(size, dtype=torch.float64),
                            indexing="ij")
    smooth = 0.5 + 0.2 * torch.sin(2 * torch.pi * xx / 96) * torch.cos(2 * torch.pi * yy / 128)
    truth = torch.stack([smooth * s + o for s, o in ((1.0, 0.0), (0.8, 0.1), (0.6, 0.2), (1.2, -0.1))])[None]
    mtf = kernels.MTF(ratio=ratio, gains=QB[:4], pan_gain=0.15)
    ms = a_sr_on(truth, mtf.ms_sigmas(4), Grid(ratio))[0]
    pan = truth[0].mean(0, keepdim=True)
    fused = _fuse(method, ms, pan, mtf, Grid(ratio))
    up = _fuse("interp", ms, pan, mtf, Grid(ratio))
    core = (..., slice(16, -16), slice(16, -16))  # away from the reflected edges
    assert (fused - up)[core].abs().max() < 1e-2 * float(truth.max() - truth.min())


@pytest.mark.parametrize("method", METHODS)
def test_the_injected_detail_lies_above_the_mtf_cut_off(method):
    """``F − M̃`` against the pan, frequency by frequency: below a quarter of the MS's Nyquist
    frequency (where the MTF passes nearly everything) it carries under 5 % of the share of the
    pan it carries above twice that Nyquist (where the MS has nothing)."""
    truth, ms, pan, mtf = _pair(4, 4, size=256)
    detail = _fuse(method, ms, pan, mtf, Grid(4)) - _fuse("interp", ms, pan, mtf, Grid(4))
    cut = (slice(32, -32), slice(32, -32))

    def power(a):
        a = a[..., cut[0], cut[1]]
        return torch.fft.fft2(a - a.mean((-2, -1), keepdim=True)).abs() ** 2

    share = power(detail[0]).mean(0) / power(pan).mean(0).clamp_min(1e-30)
    f = torch.fft.fftfreq(share.shape[-1], dtype=torch.float64)
    radius = torch.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    nyquist = 1 / (2 * 4)
    low, high = share[(radius > 0) & (radius < nyquist / 4)].mean(), share[radius > 2 * nyquist].mean()
    assert low < 0.05 * high, (float(low), float(high))


@pytest.mark.parametrize("method", METHODS)
def test_an_affine_change_of_the_pan_changes_nothing(method):
    """HPM matches the pan to each band, FS divides its gain by the pan's: ``a·P + b`` fuses as
    ``P`` (a gain and an offset of the pan's radiometry are not detail)."""
    truth, ms, pan, mtf = _pair(4, 4, size=128)
    a = _fuse(method, ms, pan, mtf, Grid(4))
    b = _fuse(method, ms, 1.7 * pan + 0.05, mtf, Grid(4))
    assert (a - b).abs().max() < 1e-4


@pytest.mark.parametrize("method", METHODS)
def test_on_its_own_grid_at_a_phase(method):
    """The MS sampled at the corner phase and fused on its own grid scores as well as the center
    grid's pair (within 5 % ERGAS); told the center phase instead, it is worse."""
    truth, ms, pan, mtf = _pair(4, 4, phase=(1.5, 1.5))
    right = metrics.ergas(_fuse(method, ms, pan, mtf, Grid(4, (1.5, 1.5))), truth, 4).item()
    wrong = metrics.ergas(_fuse(method, ms, pan, mtf, Grid(4)), truth, 4).item()
    _, ms0, pan0, _ = _pair(4, 4)
    center = metrics.ergas(_fuse(method, ms0, pan0, mtf, Grid(4)), truth, 4).item()
    assert right < 1.05 * center and wrong > 1.2 * right, (right, center, wrong)


def test_the_low_pass_pan_is_the_pan_through_each_bands_mtf_on_the_lr_grid():
    """``pan_lowpass`` of a constant is the constant; of a pan, sampled back onto the LR grid at
    its centres, it is ``A_SR,c P`` (bicubic interpolation keeps the samples)."""
    pan = torch.rand(1, 1, 64, 64, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    sig = (1.5, 2.5)
    for grid in (Grid(4), Grid(4, (2.0, 1.0))):  # integer phases: the interpolation keeps the samples there
        low = glp.pan_lowpass(pan, sig, grid, "bicubic")
        assert low.shape == (1, 2, 64, 64)
        assert torch.allclose(grid.sample_centres(low), a_sr_on(pan.expand(-1, 2, -1, -1), sig, grid), atol=1e-12)
    flat = glp.pan_lowpass(torch.full((1, 1, 32, 32), 0.4, dtype=torch.float64), sig, Grid(4), "bicubic")
    assert torch.allclose(flat, torch.full_like(flat, 0.4))
