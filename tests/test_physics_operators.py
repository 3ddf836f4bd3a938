"""Tests of pansharp_cli.physics.operators: the forward operator, its adjoint, SRF and noise."""

import math

import pytest
import numpy as np
import torch

from pansharp_cli.physics import operators as physics
from pansharp_cli.errors import PansharpError, ShapeError
from pansharp_cli.physics.operators import MTF


def test_kernel_matches_authors_size_and_sums_to_one():
    k = physics.gaussian_kernel((4.0,))
    assert k.shape == (1, 29, 29)  # radius int(4/0.3 + 1) = 14
    assert torch.isclose(k.sum(), torch.tensor(1.0))
    assert torch.equal(k, k.flip(-1)) and torch.equal(k, k.flip(-2))


def test_sigma_from_gain_inverts_the_gaussian_mtf():
    # The MTF of a Gaussian of std σ at f = 1/(2r) is exp(-2π²σ²f²); it must return the gain.
    for gain in (0.11, 0.3, 0.35):
        s = physics.sigma_from_gain(gain, 4)
        assert math.isclose(math.exp(-2 * math.pi**2 * s**2 / 64), gain, rel_tol=1e-12)


def test_sensor_presets_give_per_band_sigmas():
    mtf = MTF(ratio=4, sensor="QB")
    sig = mtf.ms_sigmas(4)
    assert len(sig) == 4 and sig[3] > sig[0]  # NIR gain 0.22 < blue 0.34: wider blur
    assert mtf.ms_kernel(4).shape[0] == 4
    with pytest.raises(PansharpError, match="8 bands"):
        MTF(sensor="QB").ms_sigmas(8)
    assert len(MTF(sensor="WV3").ms_sigmas(8)) == 8


def test_mtf_rejects_contradictions():
    with pytest.raises(PansharpError, match="not both"):
        MTF(sigma=2.0, sensor="WV2")
    with pytest.raises(PansharpError, match="unknown sensor"):
        MTF(sensor="SPOT9")
    with pytest.raises(PansharpError, match="padding"):
        MTF(padding="zeros")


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
         "tiny": physics.gaussian_kernel((0.7,), radius=1),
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
    k = physics.gaussian_kernel((1.0,), radius=2).double()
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
        physics.blur(torch.zeros(3, 10, 10), physics.gaussian_kernel((1.0,)))
    assert err.value.actual == (3, 10, 10)


def test_srf_regress_recovers_known_weights():
    g = torch.Generator().manual_seed(1)
    ms = torch.rand(1, 4, 16, 16, generator=g, dtype=torch.float64)
    w = torch.tensor([0.1, 0.4, 0.3, 0.2], dtype=torch.float64)
    pan = physics.apply_srf(ms, w)
    assert torch.allclose(physics.srf_regress(ms, pan), w, atol=1e-10)
    assert torch.allclose(physics.srf_average(4), torch.full((4,), 0.25, dtype=torch.float64))
    with pytest.raises(PansharpError, match="3 SRF weights"):
        physics.srf_fixed([1, 2, 3], 4)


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


def test_nonnegative_least_squares_matches_scipy():
    # An oracle written by others: scipy.optimize.nnls on the same problems.
    from scipy.optimize import nnls

    from pansharp_cli.physics.operators import solve_nonnegative

    rng = np.random.default_rng(0)
    for p, n in ((4, 50), (8, 200), (3, 10)):
        base = rng.uniform(0, 1, (n, 1))
        x = base + 0.05 * rng.normal(size=(n, p))  # correlated bands, like an 8-band MS
        y = x @ rng.normal(size=p) + 0.01 * rng.normal(size=n)
        want, _ = nnls(x, y)
        got = solve_nonnegative(torch.from_numpy(x.T @ x), torch.from_numpy(x.T @ y)).numpy()
        assert (got >= 0).all()
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_a_sensor_preset_follows_the_selected_bands():
    # Bands 1, 4, 6, 8 of an 8-band WorldView-3 (coastal, yellow, red edge, NIR2) keep their own
    # Nyquist gains; picking the 4-band preset by count gave blue, green, red and NIR1's. Three
    # bands (5, 3, 2: red, green, blue) had no preset at all.
    from pansharp_cli.physics.operators import SENSORS, MTFSettings, sigma_from_gain

    wv3 = SENSORS["WV3"].ms_gains[8]
    m = MTFSettings(sensor="WV3").build(4, (1, 4, 6, 8), 8)
    assert m.ms_sigmas(4) == tuple(sigma_from_gain(wv3[b - 1], 4) for b in (1, 4, 6, 8))
    assert m.ms_sigmas(4) != MTF(ratio=4, sensor="WV3").ms_sigmas(4)
    rgb = MTFSettings(sensor="WV3").build(4, (5, 3, 2), 8)
    assert rgb.describe(3)["ms_gains"] == [wv3[4], wv3[2], wv3[1]]
    with pytest.raises(PansharpError, match="presets for"):
        MTF(ratio=4, sensor="WV3").ms_sigmas(3)


def test_srf_regress_keeps_a_dark_offset_out_of_the_weights():
    """pan = 0.5·b1 + 0.5·b2 + 0.2: the weights are (0.5, 0.5) (without a constant they were
    (0.617, 0.617, 0.121) for a third band); the same fit from sums of two halves."""
    from pansharp_cli.physics.operators import srf_from_sums, srf_regress, srf_sums

    g = torch.Generator().manual_seed(0)
    ms = torch.rand(1, 3, 40, 40, generator=g)
    pan = 0.5 * ms[:, :1] + 0.5 * ms[:, 1:2] + 0.2
    w = srf_regress(ms, pan)
    assert torch.allclose(w, torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64), atol=1e-9)
    x, y = ms[0].reshape(3, -1), pan.reshape(-1)
    a, b = srf_sums(x[:, :800], y[:800]), srf_sums(x[:, 800:], y[800:])
    w2, b2 = srf_from_sums(a[0] + b[0], a[1] + b[1])
    assert torch.allclose(w2, w, atol=1e-9) and abs(b2 - 0.2) < 1e-7  # float32 data
    with pytest.raises(PansharpError, match="too few valid pixels"):
        srf_from_sums(*srf_sums(x[:, :3], y[:3]))
