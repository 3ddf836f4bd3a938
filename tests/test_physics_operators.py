"""Tests of pansharp_cli.physics.operators."""

import math

import numpy as np
import pytest
import torch

from pansharp_cli.physics import operators as physics, kernels
from pansharp_cli.physics import operators
from pansharp_cli.tiling.grid import Grid
from pansharp_cli.errors import PansharpError, ShapeError
from pansharp_cli.physics.kernels import MTF


CONFIGS = [
    (padding, kernel, ratio, size)
    for padding in physics.PADDINGS
    for kernel in ("sigma4", "wv3-per-band", "tiny", "non-separable")
    for ratio in (1, 2, 4)
    for size in ((32, 32), (30, 34))
]


@pytest.mark.parametrize("padding,kernel,ratio,size", CONFIGS)
def test_a_sr_adjointness(padding, kernel, ratio, size):
    """<A x, y> = <x, Aᵀ y> in float64 for every padding, kernel, ratio and odd size."""
    g = torch.Generator().manual_seed(0)
    bands = 4
    k = {"sigma4": MTF(ratio=4).ms_kernel(bands),
         "wv3-per-band": MTF(ratio=4, sensor="WV3").ms_kernel(bands),
         "tiny": kernels.gaussian_kernel((0.7,), radius=1),
         "non-separable": torch.rand(4, 5, 5, generator=g)}[kernel].double()
    x = torch.rand(2, bands, *size, generator=g, dtype=torch.float64)
    ax = physics.a_sr(x, k, ratio, padding)
    y = torch.rand(ax.shape, generator=g, dtype=torch.float64)
    aty = physics.a_sr_adjoint(y, k, ratio, size, padding)
    assert aty.shape == x.shape
    lhs, rhs = (ax * y).sum(), (x * aty).sum()
    assert torch.isclose(lhs, rhs, rtol=1e-12, atol=0), (lhs.item(), rhs.item())


@pytest.mark.parametrize("padding", physics.PADDINGS)
def test_blur_adjoint_is_transpose_of_explicit_matrix(padding):
    # Build the operator's matrix column by column on a tiny image and compare with the adjoint.
    k = kernels.gaussian_kernel((1.0,), radius=2).double()
    n = 6
    cols = []
    for i in range(n * n):
        e = torch.zeros(1, 1, n, n, dtype=torch.float64)
        e.view(-1)[i] = 1
        cols.append(physics.blur(e, k, padding).reshape(-1))
    mat = torch.stack(cols, 1)
    rows = []
    for i in range(n * n):
        e = torch.zeros(1, 1, n, n, dtype=torch.float64)
        e.view(-1)[i] = 1
        rows.append(physics.blur_adjoint(e, k, padding).reshape(-1))
    assert torch.allclose(torch.stack(rows, 1), mat.T, atol=1e-15)


def test_decimation_keeps_index_zero():
    x = torch.arange(64.0).reshape(1, 1, 8, 8)
    y = physics.decimate(x, 4)
    assert y.shape == (1, 1, 2, 2)
    assert y.flatten().tolist() == [0.0, 4.0, 32.0, 36.0]


def test_blur_preserves_constants_for_both_paddings():
    x = torch.full((1, 3, 20, 20), 0.37)
    for padding in physics.PADDINGS:
        assert torch.allclose(physics.blur(x, MTF(ratio=2).ms_kernel(3), padding), x, atol=1e-6)


def test_blur_refuses_images_smaller_than_kernel():
    with pytest.raises(PansharpError, match="too small"):
        physics.blur(torch.zeros(1, 1, 10, 10), MTF(ratio=4).ms_kernel(1))


def test_shape_errors_carry_actual_and_expected():
    with pytest.raises(ShapeError) as err:
        physics.blur(torch.zeros(3, 10, 10), kernels.gaussian_kernel((1.0,)))
    assert err.value.actual == (3, 10, 10)


def test_poisson_noise_statistics_and_seeding():
    y = torch.full((200_000,), 0.5)
    gain = 0.02
    a = physics.poisson_noise(y, gain, torch.Generator().manual_seed(3))
    b = physics.poisson_noise(y, gain, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)  # a seeded generator repeats
    # γ·Poisson(y/γ) has mean y and variance γ·y = 0.01 (std 0.1); 4-sigma tolerances.
    assert abs(a.mean().item() - 0.5) < 4 * 0.1 / math.sqrt(a.numel())
    assert abs(a.var().item() - 0.01) < 4 * 0.01 * math.sqrt(2 / a.numel())
    assert torch.equal(physics.poisson_noise(y, 0.0), y)
    with pytest.raises(PansharpError):
        physics.poisson_noise(y, -1.0)


def test_separable_path_equals_the_full_2d_correlation():
    # Gaussian kernels run as two 1-D passes; a non-separable kernel takes the 2-D path.
    import torch.nn.functional as F
    g = torch.Generator().manual_seed(5)
    x = torch.rand(1, 2, 40, 40, generator=g, dtype=torch.float64)
    k = MTF(ratio=4, sensor="QB").ms_kernel(4)[:2].double()
    p = k.shape[-1] // 2
    full = F.conv2d(F.pad(x, (p, p, p, p), mode="reflect"), k[:, None], groups=2)
    assert torch.allclose(physics.blur(x, k), full, atol=1e-12)
    ring = torch.zeros(1, 3, 3, dtype=torch.float64)
    ring[0, 0, 1] = ring[0, 1, 0] = ring[0, 1, 2] = ring[0, 2, 1] = 0.25  # rank 2
    assert physics._separable(ring[:, None]) is None
    full = F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), ring.expand(2, 3, 3)[:, None], groups=2)
    assert torch.allclose(physics.blur(x, ring), full, atol=1e-12)


def test_blurred_validity_has_one_threshold_and_it_does_not_depend_on_the_precision():
    """A pixel beside an invalid one is invalid, one outside the kernel's footprint valid, with
    the same mask in float32 and float64 (the threshold sits above float32 rounding)."""
    bad = torch.zeros(1, 1, 64, 64, dtype=torch.float64)
    bad[..., 20:30, 40:44] = 1.0
    mtf = kernels.MTF(ratio=4, sigma=4.0)
    k = mtf.pan_kernel()
    m64 = physics.valid_after_blur(physics.a_sr(bad, k.double(), 4))
    m32 = physics.valid_after_blur(physics.a_sr(bad.float(), k, 4))
    assert torch.equal(m64, m32)
    assert not m64[0, 0, 6, 10] and m64[0, 0, 0, 0] and m64[0, 0, 15, 0]
    assert physics.INVALID_WEIGHT_MAX == 1e-6


def test_no_module_thresholds_a_blurred_mask_on_its_own():
    """Issue 19: every 'blurred validity good enough' test goes through valid_after_blur."""
    import re
    from pathlib import Path

    import pansharp_cli

    pattern = re.compile(r"(bad|invalid|valid)\w*(\[[^]]*\])*(\.\w+\(\))? *[<>]=? *[0-9.]+e-|[<>]=? *1e-(6|9)\b")
    found = [f"{p.name}:{i}" for p in Path(pansharp_cli.__file__).parent.rglob("*.py")
             for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert found == []


# ---------------------------------------------------------------- A_SR on an LR grid of any phase (issue 32)


@pytest.mark.parametrize("ratio", [2, 4])
def test_a_sr_at_the_center_phase_is_the_operator_of_before(ratio):
    x = torch.rand(1, 4, 32, 32, dtype=torch.float32)
    sig = (1.1, 1.3, 0.9, 1.6)
    before = operators.a_sr(x, kernels.gaussian_kernel(sig), ratio)
    assert torch.allclose(operators.a_sr_on(x, sig, Grid(ratio)), before, atol=1e-6)


@pytest.mark.parametrize("ratio,phase", [(4, (2.0, 3.0)), (2, (1.0, 1.0))])
def test_a_sr_at_an_integer_phase_samples_the_blurred_image_there(ratio, phase):
    x = torch.rand(1, 2, 40, 40, dtype=torch.float32)
    blurred = operators.blur(x, kernels.gaussian_kernel((1.4,)))
    y = operators.a_sr_on(x, (1.4,), Grid(ratio, phase))
    assert y.shape[-2:] == (40 // ratio, 40 // ratio)
    py, px = map(int, phase)
    assert torch.allclose(y, blurred[..., py::ratio, px::ratio], atol=1e-6)


@pytest.mark.parametrize("ratio,phase", [(4, (1.5, 1.5)), (4, (2.25, 0.6)), (2, (0.5, 0.5))])
def test_a_sr_at_a_fractional_phase_samples_between_pixels(ratio, phase):
    """A Gaussian blur of a cosine is the cosine times exp(−σ²ω²/2): A_SR samples it at r·i + p."""
    sigma, wy, wx = 1.5, 0.31, 0.23
    H = W = 64
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    x = torch.from_numpy(np.cos(wy * yy) * np.cos(wx * xx))[None, None].float()
    g = Grid(ratio, phase)
    y = operators.a_sr_on(x, (sigma,), g)[0, 0].numpy()
    cy, cx = g.centres(y.shape[0], 0), g.centres(y.shape[1], 1)
    truth = (math.exp(-(sigma * wy) ** 2 / 2) * math.exp(-(sigma * wx) ** 2 / 2)
             * np.cos(wy * cy)[:, None] * np.cos(wx * cx)[None, :])
    m = 4  # away from the reflected edges
    assert np.abs(y - truth)[m:-m, m:-m].max() < 2e-3




@pytest.mark.parametrize("phase", [(0.0, 0.0), (1.5, 1.5), (0.75, -0.25), (-1.5, 2.0), (3.5, 3.5)])
@pytest.mark.parametrize("padding", ["reflect", "circular"])
def test_a_sr_on_at_the_centres_only_equals_blurring_then_sampling(phase, padding):
    # The strided path (issue 33's speed) against the definition, per-band sigmas, odd sizes;
    # phases with a centre outside the image take the definition itself (and must still agree).
    from pansharp_cli.physics.kernels import shifted_gaussian

    torch.manual_seed(1)
    x = torch.rand(2, 3, 63, 70, requires_grad=True)
    g = Grid(4, phase)
    sig = (1.2, 2.0, 2.7)
    kernel = shifted_gaussian(sig, g.split()[1], None)
    expected = g.sample_centres(physics.blur(x, kernel, padding))
    got = operators.a_sr_on(x, sig, g, padding)
    assert got.shape == expected.shape == (2, 3, *g.lr_shape((63, 70)))
    assert torch.allclose(got, expected, atol=1e-6, rtol=0)
    w = torch.rand_like(got)
    (ge,) = torch.autograd.grad((expected * w).sum(), x)
    (gg,) = torch.autograd.grad((got * w).sum(), x)
    assert torch.allclose(gg, ge, atol=1e-6, rtol=0)
    assert g.centres_inside((63, 70)) == (phase in [(0.0, 0.0), (1.5, 1.5)])  # both paths are tested
