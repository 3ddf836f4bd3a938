"""Tests of pansharp_cli.metrics.q2n: the hypercomplex product, closed forms, an independent per-block
implementation in plain numpy, and sewar's Q2n (the toolbox convention) as an oracle."""

import itertools
import math

import numpy as np
import pytest
import torch

from pansharp_cli.metrics.indices import q_ref
from pansharp_cli.metrics.q2n import cd_conj, cd_mul, padded_bands, q2n, q2n_blocks


def _smooth(bands, size, seed, lo=0.1, hi=0.9):
    g = torch.Generator().manual_seed(seed)
    x = torch.nn.functional.avg_pool2d(torch.rand(1, bands, size + 6, size + 6, generator=g), 7, 1)
    x = (x - x.amin()) / (x.amax() - x.amin())
    return (lo + (hi - lo) * x).double()


def _noisy(x, seed, amount=0.05):
    g = torch.Generator().manual_seed(seed)
    return (x + amount * torch.rand(x.shape, generator=g, dtype=torch.float64)).clamp(0, 1)


# ---------------------------------------------------------------- an independent implementation


def _hamilton(p, q):
    """Quaternion product in the basis (1, i, j, k), written out by hand."""
    a1, b1, c1, d1 = p
    a2, b2, c2, d2 = q
    return np.array([a1 * a2 - b1 * b2 - c1 * c2 - d1 * d2,
                     a1 * b2 + b1 * a2 + c1 * d2 - d1 * c2,
                     a1 * c2 - b1 * d2 + c1 * a2 + d1 * b2,
                     a1 * d2 + b1 * c2 - c1 * b2 + d1 * a2])


def _conj(v):
    return np.concatenate([v[:1], -v[1:]])


def _toolbox_mult(x, y):
    """The Cayley–Dickson product in the sign convention of Vivone's toolbox (``onion_mult``):
    (a, b)(c, d) = (a c − d* b, a* d* + c b*). Another convention than the library's."""
    n = len(x)
    if n == 1:
        return x * y
    h = n // 2
    a, b, c, d = x[:h], x[h:], y[:h], y[h:]
    return np.concatenate([_toolbox_mult(a, c) - _toolbox_mult(_conj(d), b),
                           _toolbox_mult(_conj(a), _conj(d)) + _toolbox_mult(c, _conj(b))])


def _q2n_loop(ref, fused, block):
    """Q2n by the formula of Garzelli & Nencini 2009, block by block and pixel by pixel, with
    the toolbox's block normalisation; ref, fused: (C, H, W) numpy."""
    c, h, w = ref.shape
    n = 1
    while n < c:
        n *= 2
    n = max(n, 2)
    vals = []
    for bi in range(h // block):
        for bj in range(w // block):
            sl = (slice(None), slice(bi * block, (bi + 1) * block), slice(bj * block, (bj + 1) * block))
            x, y = ref[sl].reshape(c, -1).astype(float), fused[sl].reshape(c, -1).astype(float)
            m, s = x.mean(1, keepdims=True), x.std(1, ddof=1, keepdims=True)
            x, y = (x - m) / s + 1, (y - m) / s + 1
            x = np.concatenate([x, np.ones((n - c, x.shape[1]))])
            y = np.concatenate([y, np.ones((n - c, y.shape[1]))])
            npx = x.shape[1]
            mx, my = x.mean(1), y.mean(1)
            prod = np.mean([_toolbox_mult(x[:, k], _conj(y[:, k])) for k in range(npx)], 0)
            cov = prod - _toolbox_mult(mx, _conj(my))
            var_x = np.mean((x * x).sum(0)) - (mx * mx).sum()
            var_y = np.mean((y * y).sum(0)) - (my * my).sum()
            nx, ny = np.linalg.norm(mx), np.linalg.norm(my)
            vals.append(4 * np.linalg.norm(cov) * nx * ny / ((var_x + var_y) * (nx**2 + ny**2)))
    return float(np.mean(vals))


# ---------------------------------------------------------------- tests


def test_cd_mul_is_the_hamilton_product_for_quaternions_and_conjugation_gives_the_norm():
    rng = np.random.default_rng(0)
    for _ in range(5):
        p, q = rng.normal(size=4), rng.normal(size=4)
        got = cd_mul(torch.from_numpy(p), torch.from_numpy(q)).numpy()
        assert np.allclose(got, _hamilton(p, q))
    o = torch.from_numpy(rng.normal(size=8))
    sq = cd_mul(o, cd_conj(o))
    assert torch.allclose(sq[0], (o * o).sum()) and torch.allclose(sq[1:], torch.zeros(7, dtype=torch.float64))


def test_the_two_sign_conventions_of_the_octonion_product_differ_only_by_signs():
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, y = rng.normal(size=8), rng.normal(size=8)
        ours = cd_mul(torch.from_numpy(x), torch.from_numpy(y)).numpy()
        theirs = _toolbox_mult(x, y)
        assert np.allclose(np.abs(ours), np.abs(theirs))


def test_padded_bands():
    assert [padded_bands(c) for c in (1, 2, 3, 4, 5, 8, 9)] == [2, 2, 4, 4, 8, 8, 16]


def test_identical_images_score_one_and_a_noisy_image_less():
    ref = _smooth(4, 64, 0)
    assert torch.allclose(q2n(ref, ref), torch.ones(1, dtype=torch.float64))
    assert float(q2n(ref, _noisy(ref, 1))) < 0.999


def test_a_constant_offset_gives_the_mean_bias_term_alone():
    # y = x + c (per band): the normalised images differ by c_b/s_b, so the covariance equals
    # the variance and Q2n = mean over blocks of 2|m||m'|/(|m|²+|m'|²) of the normalised means.
    ref = _smooth(4, 32, 2)
    offset = torch.tensor([0.05, 0.0, -0.02, 0.1], dtype=torch.float64).view(1, 4, 1, 1)
    s = ref.flatten(2).std(-1, correction=1)[0]
    m1 = torch.ones(4, dtype=torch.float64)
    m2 = m1 + offset.flatten() / s
    expected = 2 * m1.norm() * m2.norm() / (m1.norm() ** 2 + m2.norm() ** 2)
    assert float(q2n(ref, ref + offset, 32)) == pytest.approx(float(expected), abs=1e-12)


def test_a_gain_and_offset_per_band_on_both_images_changes_nothing():
    ref, fused = _smooth(4, 64, 3), _noisy(_smooth(4, 64, 3), 4)
    gain = torch.tensor([2047.0, 1.0, 300.0, 5.0], dtype=torch.float64).view(1, 4, 1, 1)
    off = torch.tensor([0.0, 3.0, -1.0, 10.0], dtype=torch.float64).view(1, 4, 1, 1)
    assert float(q2n(ref * gain + off, fused * gain + off)) == pytest.approx(float(q2n(ref, fused)), abs=1e-12)


def test_a_permuted_band_order_changes_q2n_but_not_q():
    # Q is a mean over bands; Q2n's hypercomplex covariance is not symmetric in the components
    # (measured here: 0.72685 against 0.72589).
    ref = _smooth(4, 64, 5)
    fused = _noisy(ref, 6, 0.1)
    fused[:, 0] = ref[:, 3]  # a spectral distortion: band 1 holds band 4's content
    perm = [1, 0, 2, 3]
    assert float(q_ref(fused[:, perm], ref[:, perm])) == pytest.approx(float(q_ref(fused, ref)), abs=1e-12)
    assert abs(float(q2n(ref[:, perm], fused[:, perm])) - float(q2n(ref, fused))) > 5e-4


@pytest.mark.parametrize("bands", [3, 4, 8])
def test_matches_an_independent_per_block_implementation(bands):
    ref = _smooth(bands, 64, 7)
    fused = _noisy(ref, 8, 0.15)
    fused[:, 0] = fused[:, 0] * 0.8
    got = float(q2n(ref, fused, 32))
    assert got == pytest.approx(_q2n_loop(ref[0].numpy(), fused[0].numpy(), 32), abs=1e-12)


@pytest.mark.parametrize("bands", [4, 8])
def test_matches_sewar_on_whole_blocks(bands):
    full_ref = pytest.importorskip("sewar.full_ref")
    ref = _smooth(bands, 64, 9)
    fused = _noisy(ref, 10, 0.2)
    hwc = lambda t: t[0].permute(1, 2, 0).numpy()  # noqa: E731
    assert float(q2n(ref, fused, 32)) == pytest.approx(full_ref.q2n(hwc(ref), hwc(fused), 32), abs=1e-10)


def test_masked_blocks_and_blocks_with_a_constant_reference_band_are_skipped():
    ref = _smooth(4, 64, 11)
    fused = _noisy(ref, 12)
    blocks = q2n_blocks(ref, fused, 32)[0]
    mask = torch.ones(1, 64, 64, dtype=torch.bool)
    mask[0, 5, 40] = False  # block (0, 1)
    masked = q2n_blocks(ref, fused, 32, mask)[0]
    assert math.isnan(masked[1]) and torch.equal(masked[[0, 2, 3]], blocks[[0, 2, 3]])
    flat = ref.clone()
    flat[:, 1, 32:, :32] = 0.5  # band 2 constant in block (1, 0)
    got = q2n_blocks(flat, fused, 32)[0]
    assert math.isnan(got[2]) and not torch.isnan(got[[0, 1, 3]]).any()
    assert float(q2n(flat, fused, 32)) == pytest.approx(float(got[[0, 1, 3]].mean()))


def test_every_block_ordering_matches_the_image_layout():
    # blocks are row-major: block k covers rows 32·(k // nw), cols 32·(k % nw)
    ref = _smooth(4, 96, 13)
    fused = _noisy(ref, 14)
    blocks = q2n_blocks(ref, fused, 32)[0]
    for k, (bi, bj) in enumerate(itertools.product(range(3), range(3))):
        sl = (..., slice(32 * bi, 32 * bi + 32), slice(32 * bj, 32 * bj + 32))
        assert float(blocks[k]) == pytest.approx(float(q2n(ref[sl], fused[sl], 32)), abs=1e-14)
