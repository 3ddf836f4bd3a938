"""Tests of pansharp_cli.metrics.indices: closed forms, fixed values, oracle libraries, masks."""

import math

import numpy as np
import pytest
import torch

from pansharp_cli.metrics import indices as M
from pansharp_cli.errors import PansharpError


def _rand(*shape, seed=0):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def _smooth(*shape, seed=0):
    """Random but spatially correlated images (more like real ones than white noise)."""
    x = _rand(*shape, seed=seed)
    k = torch.ones(1, 1, 5, 5, dtype=torch.float64) / 25
    b, c, h, w = x.shape
    y = torch.nn.functional.conv2d(torch.nn.functional.pad(x.reshape(b * c, 1, h, w), (2, 2, 2, 2), mode="reflect"), k)
    return y.reshape(b, c, h, w)


# ------------------------------------------------------------ closed forms

def test_closed_forms_on_identical_images():
    x = _smooth(2, 4, 64, 64)
    assert torch.all(M.ergas(x, x, 4) == 0)
    assert torch.all(M.sam(x, x) < 1e-6)
    assert torch.all(torch.isinf(M.psnr(x, x)))
    assert torch.allclose(M.ssim(x, x), torch.ones(2, dtype=torch.float64))
    assert torch.allclose(M.q_ref(x, x), torch.ones(2, dtype=torch.float64))


def test_sam_is_scale_invariant_and_known_angles():
    x = _rand(1, 4, 8, 8) + 0.1
    assert torch.all(M.sam(3.0 * x, x) < 1e-5)
    a = torch.tensor([1.0, 1.0], dtype=torch.float64).reshape(1, 2, 1, 1)
    b = torch.tensor([1.0, 0.0], dtype=torch.float64).reshape(1, 2, 1, 1)
    assert math.isclose(M.sam(a, b).item(), 45.0, rel_tol=1e-12)
    assert math.isclose(M.sam_rad(a, b).item(), math.pi / 4, rel_tol=1e-12)


def test_sam_skips_zero_spectra_instead_of_nan():
    x = _rand(1, 3, 8, 8) + 0.1
    y = x.clone()
    x[..., :4, :] = 0
    assert M.sam(x, y).item() < 1e-5
    assert math.isnan(M.sam(torch.zeros_like(x), y).item())


def test_ergas_known_value_for_a_ten_percent_gain_error():
    # ref constant per band: RMSE_c / mu_c = 0.1 for every band -> ERGAS = 100/4 * 0.1 = 2.5.
    ref = torch.tensor([0.2, 0.4, 0.6, 0.8], dtype=torch.float64).reshape(1, 4, 1, 1).expand(1, 4, 16, 16)
    assert math.isclose(M.ergas(1.1 * ref, ref, 4).item(), 2.5, rel_tol=1e-9)


def test_uiqi_hand_computed_block():
    # Wang & Bovik (2002) eq. 1 by hand: a = [1,2,3,4], b = [2,2,3,5]: mu 2.5, 3; var 1.25, 1.5;
    # cov 1.25 -> Q = 4*1.25*2.5*3 / ((1.25+1.5)*(2.5²+3²)) = 37.5 / 41.9375.
    a = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]], dtype=torch.float64)
    b = torch.tensor([[[2.0, 2.0], [3.0, 5.0]]], dtype=torch.float64)
    assert math.isclose(M.uiqi_blocks(a, b, 2).item(), 37.5 / 41.9375, rel_tol=1e-12)


def test_uiqi_skips_blocks_where_both_are_constant():
    a = torch.zeros(1, 4, 4, dtype=torch.float64) + 0.5
    b = a.clone()
    a[0, :2, :2] = torch.tensor([[0.1, 0.2], [0.3, 0.4]])
    q = M.uiqi_blocks(a, b, 2)
    assert torch.isnan(q[0, 1:]).all()  # both constant: undefined, skipped
    assert q[0, 0] == 0  # one constant, one not: Q = 0, defined
    assert M.q_blocks_mean(a, b, 2).item() == 0


def test_qnr_is_one_for_a_perfect_fuse_at_unit_ratio():
    ms = _smooth(1, 4, 64, 64)
    pan = ms.mean(1, keepdim=True)
    dl = M.d_lambda(ms, ms, 1)
    ds = M.d_s(ms, ms, pan, pan, 1)
    assert torch.all(dl == 0) and torch.all(ds == 0)
    assert torch.all(M.qnr(dl, ds) == 1)
    assert torch.all(M.qnr_paper(M.d_lambda_paper(ms, ms), M.d_s_paper(ms, ms, pan, pan)) == 1)


def test_qnr_combines_with_the_stated_exponents():
    dl, ds = torch.tensor([0.1], dtype=torch.float64), torch.tensor([0.2], dtype=torch.float64)
    assert math.isclose(M.qnr(dl, ds).item(), 0.9 * 0.8)
    assert math.isclose(M.qnr_paper(dl, ds).item(), 0.9 * 0.8**1.5)
    assert M.qnr(dl, torch.tensor([1.3], dtype=torch.float64)).item() == 0.0  # clamped, not NaN


# ------------------------------------------------------------ oracles

def test_ssim_matches_scikit_image():
    # Convention: skimage with gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
    # data_range=1 (Wang et al. 2004's setting) equals our 11x11 Gaussian "valid" SSIM.
    from skimage.metrics import structural_similarity

    a, b = _smooth(1, 1, 48, 40, seed=1)[0, 0], _smooth(1, 1, 48, 40, seed=2)[0, 0]
    ours = M.ssim_single(a[None], b[None]).item()
    ref = structural_similarity(a.numpy(), b.numpy(), data_range=1.0, gaussian_weights=True,
                                sigma=1.5, use_sample_covariance=False)
    assert math.isclose(ours, ref, rel_tol=1e-10, abs_tol=1e-12)


def _hwc(t):
    return t[0].permute(1, 2, 0).numpy()


def test_ergas_sam_psnr_match_sewar():
    # sewar conventions: ergas(GT, P, r=h/l) = 100 r sqrt(mean (RMSE/mean)^2); sam in radians
    # skipping zero-norm pixels; psnr with MAX = 1. These are ours exactly.
    import sewar

    ref = _smooth(1, 4, 32, 32, seed=3) + 0.05
    x = (ref + 0.05 * _rand(1, 4, 32, 32, seed=4)).clamp(0, 1)
    assert math.isclose(M.ergas(x, ref, 4).item(), sewar.ergas(_hwc(ref), _hwc(x), r=0.25), rel_tol=1e-10)
    assert math.isclose(M.sam_rad(x, ref).item(), sewar.sam(_hwc(ref), _hwc(x)), rel_tol=1e-10)
    assert math.isclose(M.psnr(x, ref).item(), sewar.psnr(_hwc(ref), _hwc(x), MAX=1.0), rel_tol=1e-10)


def _naive_block_q(a, b, s):
    """Loop-by-loop UIQI on non-overlapping blocks, written independently of the library."""
    vals = []
    for i in range(0, a.shape[0] - s + 1, s):
        for j in range(0, a.shape[1] - s + 1, s):
            x, y = a[i:i + s, j:j + s].ravel(), b[i:i + s, j:j + s].ravel()
            mx, my = x.mean(), y.mean()
            vx, vy = np.var(x, ddof=1), np.var(y, ddof=1)
            cxy = np.sum((x - mx) * (y - my)) / (x.size - 1)
            den = (vx + vy) * (mx**2 + my**2)
            if den > 0:
                vals.append(4 * cxy * mx * my / den)
    return float(np.mean(vals))


def test_standard_distortions_match_a_naive_implementation():
    fused = _smooth(1, 4, 64, 64, seed=5)
    ms = _smooth(1, 4, 16, 16, seed=6)
    pan = _smooth(1, 1, 64, 64, seed=7)
    pan_lr = pan[..., ::4, ::4]
    f, m, p, pl = fused[0].numpy(), ms[0].numpy(), pan[0, 0].numpy(), pan_lr[0, 0].numpy()
    dl = np.mean([abs(_naive_block_q(f[i], f[j], 32) - _naive_block_q(m[i], m[j], 8))
                  for i in range(4) for j in range(4) if i != j])
    ds = np.mean([abs(_naive_block_q(f[i], p, 32) - _naive_block_q(m[i], pl, 8)) for i in range(4)])
    assert math.isclose(M.d_lambda(fused, ms, 4).item(), dl, rel_tol=1e-10)
    assert math.isclose(M.d_s(fused, ms, pan, pan_lr, 4).item(), ds, rel_tol=1e-10)


# ------------------------------------------------------------ masks and errors

def test_masked_pixels_do_not_count():
    ref = _smooth(1, 4, 64, 64, seed=8) + 0.1
    x = ref.clone()
    x[..., :32, :] = 0.9  # garbage in the masked half
    mask = torch.ones(1, 1, 64, 64, dtype=torch.bool)
    mask[..., :32, :] = False
    assert M.ergas(x, ref, 4, mask).item() < 1e-12
    assert M.sam(x, ref, mask).item() < 1e-5
    assert math.isclose(M.ssim(x, ref, mask).item(), 1.0, rel_tol=1e-9)
    assert math.isclose(M.q_ref(x, ref, mask).item(), 1.0, rel_tol=1e-9)
    assert M.psnr(x, ref, mask).item() == math.inf


def test_evaluate_gives_every_applicable_metric():
    fused = _smooth(2, 4, 64, 64, seed=9)
    ms = fused[..., ::4, ::4]
    pan = fused.mean(1, keepdim=True)
    d = M.MetricInputs(ms=ms, pan=pan, pan_lr=pan[..., ::4, ::4], ratio=4)
    out = M.evaluate(fused, d)
    assert set(out) == set(M.NO_REFERENCE_METRICS)
    assert all(v.shape == (2,) for v in out.values())
    assert torch.allclose(out["qnr"], M.qnr(out["d_lambda"], out["d_s"]))
    out = M.evaluate(fused, M.MetricInputs(ms=ms, pan=pan, pan_lr=pan[..., ::4, ::4], ratio=4, ref=fused))
    assert set(out) == set(M.METRICS)
    with pytest.raises(PansharpError, match="unknown metric"):
        M.evaluate(fused, d, ("bogus",))
    with pytest.raises(PansharpError, match="needs a reference"):
        M.evaluate(fused, d, ("psnr",))


def test_too_small_images_are_refused_clearly():
    with pytest.raises(PansharpError, match="smaller than one 32"):
        M.q_blocks_mean(_rand(1, 16, 16), _rand(1, 16, 16), 32)


def test_paper_distortions_match_pairwise_scikit_image_ssim():
    # The paper's D_lambda / D_s with Q = SSIM, recomputed pair by pair with scikit-image.
    from skimage.metrics import structural_similarity as sk

    def q(a, b):
        return sk(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)

    fused, ms = _smooth(1, 3, 48, 48, seed=10), _smooth(1, 3, 12, 12, seed=11)
    pan = _smooth(1, 1, 48, 48, seed=12)
    pan_lr = pan[..., ::4, ::4]
    f, m = fused[0].numpy(), ms[0].numpy()
    dl = np.mean([abs(q(f[i], f[j]) - q(m[i], m[j])) for i in range(3) for j in range(i + 1, 3)])
    ds = np.mean([abs(q(f[i], pan[0, 0].numpy()) - q(m[i], pan_lr[0, 0].numpy())) for i in range(3)])
    assert math.isclose(M.d_lambda_paper(fused, ms).item(), dl, rel_tol=1e-9)
    assert math.isclose(M.d_s_paper(fused, ms, pan, pan_lr).item(), ds, rel_tol=1e-9)
