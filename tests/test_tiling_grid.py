"""tiling.grid: the LR grid's phase on the pan grid, its sampling and upsampling (A_SR on it: tests/test_physics_operators.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pansharp_cli.errors import PansharpError, UsageError
from pansharp_cli.physics import resample
from pansharp_cli.tiling.grid import Grid, describe_phase, named_phase, parse_phase


@pytest.mark.parametrize("ratio,corner,toolbox", [(2, 0.5, 1.0), (3, 1.0, 1.0), (4, 1.5, 2.0), (8, 3.5, 4.0)])
def test_named_phases(ratio, corner, toolbox):
    assert named_phase("center", ratio) == 0.0
    assert named_phase("corner", ratio) == corner
    assert named_phase("toolbox", ratio) == toolbox
    assert parse_phase("corner", ratio) == (corner, corner)
    assert parse_phase("auto", ratio) is None
    assert parse_phase("0.25,-1", ratio) == (0.25, -1.0)
    assert "corner" in describe_phase((corner, corner), ratio)


@pytest.mark.parametrize("text", ["1", "a,b", f"4,0", "nan,0"])
def test_parse_phase_refuses_naming_the_option(text):
    with pytest.raises(UsageError, match="--ms-phase"):
        parse_phase(text, 4)


def test_a_phase_outside_the_ratio_is_refused():
    with pytest.raises(PansharpError, match="phase"):
        Grid(4, (4.0, 0.0))


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("ratio", [2, 3, 4])
def test_center_phase_is_the_upsampler_of_before(mode, ratio):
    ms = torch.rand(2, 3, 7, 9, dtype=torch.float64)
    assert torch.allclose(Grid(ratio).upsample(ms, mode), resample.upsample(ms, ratio, mode), atol=1e-14)


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("ratio,phase", [(2, (1.0, 0.0)), (4, (2.0, 3.0)), (4, (-1.0, 1.0)), (3, (2.0, 2.0))])
def test_upsample_keeps_the_samples_at_their_centres(mode, ratio, phase):
    g = Grid(ratio, phase)
    ms = torch.rand(1, 2, 6, 5, dtype=torch.float64)
    up = g.upsample(ms, mode)
    for i in range(6):
        for j in range(5):
            y, x = ratio * i + int(phase[0]), ratio * j + int(phase[1])
            if 0 <= y < up.shape[-2] and 0 <= x < up.shape[-1]:
                assert torch.equal(up[0, :, y, x], ms[0, :, i, j])


@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
@pytest.mark.parametrize("ratio,phase", [(4, (1.5, 1.5)), (4, (2.0, 0.0)), (2, (0.5, 0.3)), (4, (-0.7, 2.4))])
def test_upsample_interpolates_a_ramp_exactly_at_any_phase(mode, ratio, phase):
    """A linear image sampled at the LR centres r·i + p comes back as the same linear image on the
    pan grid (both kernels reproduce linear functions), away from the extended edges."""
    g = Grid(ratio, phase)
    h, w = 10, 12
    cy, cx = g.centres(h, 0), g.centres(w, 1)
    ms = torch.from_numpy(0.3 * cy[:, None] - 0.2 * cx[None, :] + 1.0)[None, None]
    up = g.upsample(ms, mode)[0, 0].numpy()
    yy, xx = np.mgrid[0:ratio * h, 0:ratio * w]
    truth = 0.3 * yy - 0.2 * xx + 1.0
    m = 2 * ratio + 2
    assert np.abs(up - truth)[m:-m, m:-m].max() < 1e-12


def test_decimate_refuses_a_fractional_phase_and_samples_an_integer_one():
    x = torch.arange(2 * 1 * 9 * 9, dtype=torch.float32).reshape(2, 1, 9, 9)
    assert torch.equal(Grid(4).decimate(x), x[..., ::4, ::4])
    assert torch.equal(Grid(4, (1.0, 2.0)).decimate(x)[..., :2, :2], x[..., 1:9:4, 2:9:4][..., :2, :2])
    assert Grid(4, (1.0, 2.0)).decimate(x).shape[-2:] == (3, 3)  # ceil(9/4); the last centre reflected
    with pytest.raises(PansharpError, match="fractional"):
        Grid(4, (1.5, 1.5)).decimate(x)


def test_box_means_are_the_blocks_at_the_corner_phase():
    pan = np.arange(8 * 12, dtype=np.float64).reshape(8, 12)
    means, first = Grid.named("corner", 4).box_means(pan)
    assert first == (0, 0) and means.shape == (2, 3)
    assert means[1, 2] == pan[4:8, 8:12].mean()
    means, first = Grid(4).box_means(pan)  # centred on r·i: footprints r·i−1 … r·i+2, the first whole is i = 1
    assert first == (1, 1) and means[0, 0] == pan[3:7, 3:7].mean()


def test_upsampled_mask_marks_the_pan_pixels_whose_taps_read_a_marked_lr_pixel():
    rng = np.random.default_rng(0)
    bad = torch.from_numpy(rng.random((9, 7)) < 0.08)
    r, H, W = 4, 34, 27
    got = Grid(r).upsampled_mask(bad, (H, W)).numpy()
    b = bad.numpy()
    want = np.zeros((H, W), bool)
    for y in range(H):
        for x in range(W):
            ys = [k for k in range(y // r - 1, y // r + 3) if 0 <= k < 9]
            xs = [k for k in range(x // r - 1, x // r + 3) if 0 <= k < 7]
            want[y, x] = b[np.ix_(ys, xs)].any()
    assert np.array_equal(got, want)
    own = Grid(r).upsampled_mask(bad, (H, W), taps=False).numpy()
    assert np.array_equal(own, np.kron(b, np.ones((r, r), bool))[:H, :W])


def test_the_grid_convention_lives_in_tiling_grid_alone():
    """Issue 32: no other module decimates, builds an LR grid or averages r×r blocks on its own.

    What the scan looks for: a slice whose step is the ratio (``x[..., ::ratio]``), a convolution
    strided by it, a reshape into r×r blocks, an LR geotransform built from ``(r − 1)/2``. A module
    that needs one calls :mod:`tiling.grid` (``Grid``, ``sample_at``, ``gaussian_at_centres``)."""
    import re
    from pathlib import Path

    import pansharp_cli

    ratio = r"(?:ratio|r|self\.ratio|cfg\.ratio|ph\.ratio|pair\.ratio)"
    pattern = re.compile(
        rf"::\s*{ratio}\b"  # a slice stepping by the ratio
        rf"|stride=\(?\s*(?:1,\s*)?{ratio}\b"  # a strided convolution
        rf"|reshape\([^)]*\b{ratio}\b[^)]*\b{ratio}\b"  # r×r blocks
        rf"|\({ratio}\s*-\s*1\)\s*/\s*2"  # the corner phase or an LR geotransform's offset
        rf"|repeat_interleave\(\s*{ratio}\b")  # an LR pixel repeated over its pan pixels
    strings = re.compile(r'"[^"]*"|\'[^\']*\'')  # help texts and messages may name the convention
    root = Path(pansharp_cli.__file__).parent
    found = [f"{p.relative_to(root)}:{i}: {line.strip()}" for p in sorted(root.rglob("*.py"))
             if p.relative_to(root).as_posix() != "tiling/grid.py"
             for i, line in enumerate(p.read_text().splitlines(), 1)
             if pattern.search(strings.sub('""', line.split("#")[0]))
             and not line.strip().startswith(("\"", "'", "*", "``"))]
    assert found == [], "\n".join(found)


@pytest.mark.parametrize("ratio,phase", [(4, (0.0, 0.0)), (4, (1.5, 1.5)), (4, (0.7, -1.4)), (4, (2.0, 3.0)),
                                         (2, (0.5, -0.5)), (2, (1.0, 0.25))])
def test_the_upsampled_mask_is_where_the_interpolation_reads_an_invalid_pixel(ratio, phase):
    """At any phase: NaN put in the LR pixels of a mask spreads, through :meth:`Grid.upsample`, to
    exactly the pan pixels :meth:`Grid.upsampled_mask` marks (away from the edges, where the
    interpolation reflects and the mask counts nothing beyond); without taps, each pan pixel is
    marked from the LR pixel at or before its position, ``⌊(j − p)/r⌋``."""
    import torch

    g = Grid(ratio, phase)
    rng = np.random.default_rng(5)
    bad = torch.from_numpy(rng.random((14, 15)) < 0.08)
    bad[:3] = bad[-3:] = False
    bad[:, :3] = bad[:, -3:] = False
    ms = torch.where(bad, torch.tensor(float("nan")), torch.rand(14, 15, dtype=torch.float64))[None, None]
    size = (ratio * 14, ratio * 15)
    spread = torch.isnan(g.upsample(ms, "bicubic", size))[0, 0]
    assert torch.equal(spread, g.upsampled_mask(bad, size)) and bool(spread.any())
    cover = g.upsampled_mask(bad, size, taps=False)
    rows = np.floor((np.arange(size[0]) - phase[0]) / ratio + 1e-9).astype(int).clip(0, 13)
    cols = np.floor((np.arange(size[1]) - phase[1]) / ratio + 1e-9).astype(int).clip(0, 14)
    assert torch.equal(cover, bad[rows][:, cols])


@pytest.mark.parametrize("ratio", [2, 4])
def test_gaussians_at_centres_are_each_candidate_blurred_then_sampled(ratio):
    """The MTF search's batched degradation (issue 33): every candidate ``(σ, phase)`` of one
    batch, whatever the spread of their whole-pixel offsets, equals that candidate alone, and
    alone it is the pan blurred by the candidate's Gaussian (its taps shifted by the fractional
    phase) and sampled at ``r·i + ⌊p⌋``: what :func:`tiling.grid.gaussian_at_centres` promises."""
    import torch.nn.functional as F

    from pansharp_cli.tiling.grid import Grid, gaussian_at_centres, gaussians_at_centres

    torch.manual_seed(3)
    radius, e, n, m = 9, ratio + 1, 12, 10
    x = torch.rand(1, 1, ratio * n + 2 * (radius + e), ratio * m + 2 * (radius + e), dtype=torch.float64)
    sigmas = [0.6, 1.4, 2.2, 3.0]
    phases = [(0.0, 0.0), (-1.0, ratio - 0.75), (1.5, 0.25), (ratio - 0.1, -0.5)]
    batch = gaussians_at_centres(x, sigmas, phases, ratio, radius, n, m)
    assert batch.shape == (1, 4, n, m)
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    for k, (sigma, phase) in enumerate(zip(sigmas, phases)):
        alone = gaussian_at_centres(x, sigma, ratio, phase, radius, n, m)
        assert isinstance(alone, np.ndarray) and alone.dtype == np.float64
        assert np.allclose(batch[:, k:k + 1], alone, atol=1e-12)
        (my, mx), (fy, fx) = Grid(ratio, phase).split()
        ty, tx = (np.exp(-(d - f) ** 2 / (2 * sigma**2)) for f in (fy, fx))
        kern = torch.from_numpy(np.outer(ty / ty.sum(), tx / tx.sum()))[None, None]
        full = F.conv2d(x, kern)  # full[a, b] = the blur centred at x[a + radius, b + radius]
        ref = full[..., e + my::ratio, e + mx::ratio][..., :n, :m]
        assert np.allclose(alone, ref.numpy(), atol=1e-12)
