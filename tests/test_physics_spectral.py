"""Tests of pansharp_cli.physics.spectral."""

import pytest
import numpy as np
import torch

from pansharp_cli.physics import spectral
from pansharp_cli.errors import PansharpError


def test_srf_regress_recovers_known_weights():
    g = torch.Generator().manual_seed(1)
    ms = torch.rand(1, 4, 16, 16, generator=g, dtype=torch.float64)
    w = torch.tensor([0.1, 0.4, 0.3, 0.2], dtype=torch.float64)
    pan = spectral.apply_srf(ms, w)
    assert torch.allclose(spectral.srf_regress(ms, pan), w, atol=1e-10)
    assert torch.allclose(spectral.srf_average(4), torch.full((4,), 0.25, dtype=torch.float64))
    with pytest.raises(PansharpError, match="3 SRF weights"):
        spectral.srf_fixed([1, 2, 3], 4)


def test_nonnegative_least_squares_matches_scipy():
    # An oracle written by others: scipy.optimize.nnls on the same problems.
    from scipy.optimize import nnls

    from pansharp_cli.physics.spectral import solve_nonnegative

    rng = np.random.default_rng(0)
    for p, n in ((4, 50), (8, 200), (3, 10)):
        base = rng.uniform(0, 1, (n, 1))
        x = base + 0.05 * rng.normal(size=(n, p))  # correlated bands, like an 8-band MS
        y = x @ rng.normal(size=p) + 0.01 * rng.normal(size=n)
        want, _ = nnls(x, y)
        got = solve_nonnegative(torch.from_numpy(x.T @ x), torch.from_numpy(x.T @ y)).numpy()
        assert (got >= 0).all()
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_srf_regress_keeps_a_dark_offset_out_of_the_weights():
    """pan = 0.5·b1 + 0.5·b2 + 0.2: the weights are (0.5, 0.5) (without a constant they were
    (0.617, 0.617, 0.121) for a third band); the same fit from sums of two halves."""
    from pansharp_cli.physics.spectral import srf_from_sums, srf_regress, srf_sums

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


def test_srf_for_tiles_regresses_on_valid_pixels_only_and_dispatches_the_other_modes():
    """Training and --adapt share one SRF rule: a regression on A_SR(pan) against the LR-MS over
    the tiles together, where a tile's masks say the MS and the pan kernel's footprint are valid."""
    from pansharp_cli.physics.kernels import MTF
    from pansharp_cli.physics.operators import a_sr

    g = torch.Generator().manual_seed(3)
    mtf = MTF(ratio=2, sigma=1.0)
    w = torch.tensor([0.5, 0.2, 0.3], dtype=torch.float64)
    tiles = []
    for _ in range(2):
        x = torch.rand(1, 3, 32, 32, generator=g, dtype=torch.float64)
        pan = (x * w[None, :, None, None]).sum(1, keepdim=True)
        ms = a_sr(x, mtf.pan_kernel().double().expand(3, -1, -1), 2)[0]
        tiles.append({"ms": ms, "pan": pan[0]})
    assert torch.allclose(spectral.srf_for_tiles("regress", 3, tiles, mtf), w, atol=1e-6)
    # corrupt a block of the first tile's pan: masked out, it changes nothing
    bad = dict(tiles[0], pan=tiles[0]["pan"].clone())
    bad["pan"][:, :8, :8] = 5.0
    pv = torch.ones(1, 32, 32)
    pv[:, :8, :8] = 0
    bad |= {"pan_valid": pv, "ms_valid": torch.ones(1, 16, 16)}
    assert not torch.allclose(spectral.srf_for_tiles("regress", 3, [{"ms": bad["ms"], "pan": bad["pan"]}, tiles[1]], mtf),
                              w, atol=1e-3)
    assert torch.allclose(spectral.srf_for_tiles("regress", 3, [bad, tiles[1]], mtf), w, atol=1e-6)
    assert torch.equal(spectral.srf_for_tiles("average", 3, tiles, mtf), spectral.srf_average(3))
    assert torch.equal(spectral.srf_for_tiles("fixed", 3, tiles, mtf, (1.0, 0.0, 2.0)),
                       torch.tensor([1.0, 0.0, 2.0], dtype=torch.float64))
    with pytest.raises(PansharpError, match="unknown SRF mode"):
        spectral.srf_for_tiles("joint", 3, tiles, mtf)
