"""Tests of pansharp_cli.metrics.fullres: closed forms, and each metric against a second
implementation written here in plain numpy loops from the papers' formulas."""

import math

import numpy as np
import pytest
import torch

from pansharp_cli.metrics import indices as metrics, fullres as metrics_fr
from pansharp_cli.physics.kernels import MTF
from pansharp_cli.physics.operators import a_sr

from test_metrics_q2n import _noisy, _q2n_loop, _smooth


def _np(t):
    return t[0].numpy()


def _corr(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).mean() / math.sqrt((a * a).mean() * (b * b).mean()))


def _blur_loop(x, kernel, padding):
    """Per-band 2-D correlation with the kernel, the image extended by np.pad."""
    c, h, w = x.shape
    p = kernel.shape[-1] // 2
    mode = {"reflect": "reflect", "circular": "wrap"}[padding]
    out = np.zeros_like(x)
    for b in range(c):
        xp = np.pad(x[b], p, mode=mode)
        k = kernel[b if kernel.shape[0] > 1 else 0]
        for i in range(h):
            for j in range(w):
                out[b, i, j] = (xp[i: i + 2 * p + 1, j: j + 2 * p + 1] * k).sum()
    return out


# ---------------------------------------------------------------- D_S^R


def test_d_s_r_is_zero_for_an_affine_pan_and_matches_numpy_least_squares():
    fused = _smooth(4, 48, 0)
    w = torch.tensor([0.1, 0.3, 0.4, 0.2], dtype=torch.float64).view(1, 4, 1, 1)
    pan = (fused * w).sum(1, keepdim=True) + 0.05
    assert float(metrics_fr.d_s_r(fused, pan)) == pytest.approx(0, abs=1e-10)
    noisy_pan = _noisy(pan, 1, 0.2)
    X = np.concatenate([_np(fused).reshape(4, -1).T, np.ones((48 * 48, 1))], 1)
    y = _np(noisy_pan).ravel()
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r2 = 1 - ((y - X @ beta) ** 2).sum() / ((y - y.mean()) ** 2).sum()
    assert float(metrics_fr.d_s_r(fused, noisy_pan)) == pytest.approx(1 - r2, abs=1e-10)


def test_d_s_r_uses_only_valid_pixels():
    fused = _smooth(3, 32, 2)
    pan = fused.mean(1, keepdim=True)
    spoiled = pan.clone()
    spoiled[..., :4, :] = 0.99
    mask = torch.ones(1, 32, 32, dtype=torch.bool)
    mask[:, :4, :] = False
    assert float(metrics_fr.d_s_r(fused, spoiled, mask)) == pytest.approx(0, abs=1e-10)
    assert float(metrics_fr.d_s_r(fused, spoiled)) > 0.01


# ---------------------------------------------------------------- D_rho


def _d_rho_loop(fused, pan, r):
    c, h, w = fused.shape
    vals = []
    for b in range(c):
        for i in range(h - r + 1):
            for j in range(w - r + 1):
                x, y = fused[b, i: i + r, j: j + r], pan[0, i: i + r, j: j + r]
                if x.var() <= 1e-12 or y.var() <= 1e-12:
                    continue
                vals.append(1 - np.clip(_corr(x, y), -1, 1))
    return float(np.mean(vals))


def test_d_rho_closed_forms_and_an_independent_loop():
    pan = _smooth(1, 32, 3)
    assert float(metrics_fr.d_rho(pan.expand(-1, 3, -1, -1), pan, 4)) == pytest.approx(0, abs=1e-9)
    assert float(metrics_fr.d_rho(1 - pan, pan, 4)) == pytest.approx(2, abs=1e-9)
    fused = _noisy(_smooth(3, 32, 4), 5, 0.3)
    assert float(metrics_fr.d_rho(fused, pan, 4)) == pytest.approx(_d_rho_loop(_np(fused), _np(pan), 4), abs=1e-10)


def test_d_rho_skips_constant_windows_and_counts_them():
    pan = _smooth(1, 16, 6)
    fused = _smooth(2, 16, 7)
    fused[:, 0, :8, :8] = 0.5
    _, _, count, constant = metrics_fr.local_corr_sums(fused, pan, 4)
    assert int(constant[0, 0]) == 25 and int(constant[0, 1]) == 0  # windows inside the flat 8×8 corner
    assert int(count[0, 0]) == 13 * 13 - 25


# ---------------------------------------------------------------- SCC


def _scc_loop(fused, ref):
    lap = np.array([[-1, -1, -1], [-1, 8, -1], [-1, -1, -1]], float)
    c, h, w = fused.shape
    out = []
    for b in range(c):
        fa = np.array([[(fused[b, i: i + 3, j: j + 3] * lap).sum() for j in range(w - 2)] for i in range(h - 2)])
        ra = np.array([[(ref[b, i: i + 3, j: j + 3] * lap).sum() for j in range(w - 2)] for i in range(h - 2)])
        out.append(_corr(fa, ra))
    return float(np.mean(out))


def test_scc_is_one_for_identical_or_offset_images_and_matches_a_loop():
    ref = _smooth(3, 24, 8)
    assert float(metrics_fr.scc(ref, ref)) == pytest.approx(1, abs=1e-12)
    assert float(metrics_fr.scc(ref + 0.1, ref)) == pytest.approx(1, abs=1e-12)  # the Laplacian removes offsets
    fused = _noisy(ref, 9, 0.1)
    assert float(metrics_fr.scc(fused, ref)) == pytest.approx(_scc_loop(_np(fused), _np(ref)), abs=1e-12)


# ---------------------------------------------------------------- Khan's D_lambda


@pytest.mark.parametrize("padding", ["reflect", "circular"])
def test_khan_d_lambda_matches_blur_decimate_q2n_written_out(padding):
    mtf = MTF(ratio=4, sensor="WV3", padding=padding)
    k = mtf.ms_kernel(4).double()
    x = _smooth(4, 64, 10)
    ms = a_sr(x, k, 4, padding)
    assert float(metrics_fr.khan_d_lambda(x, ms, k, 4, 8, padding)) == pytest.approx(0, abs=1e-12)
    fused = _noisy(x, 11, 0.2)
    deg = _blur_loop(_np(fused), k.numpy(), padding)[:, ::4, ::4]
    expected = 1 - _q2n_loop(_np(ms), deg, 8)
    assert float(metrics_fr.khan_d_lambda(fused, ms, k, 4, 8, padding)) == pytest.approx(expected, abs=1e-10)


# ---------------------------------------------------------------- reprojection


def test_the_reprojection_finds_the_phase_each_ms_band_was_sampled_at():
    mtf = MTF(ratio=4, sensor="QB")
    k = mtf.ms_kernel(4).double()
    x = _smooth(1, 128, 12).expand(-1, 4, -1, -1) * torch.tensor([1.0, 0.9, 0.8, 0.7], dtype=torch.float64).view(1, 4, 1, 1)
    truth = [(0, 0), (1, 2), (3, 3), (2, 0)]
    ms = metrics_fr.degrade_at(x, k, 4, truth)
    pan = x.mean(1, keepdim=True)
    phases = metrics_fr.reprojection_phases(ms, pan, k, 4)
    assert phases == truth
    rep = metrics_fr.degrade_at(x, k, 4, phases)
    assert torch.allclose(rep, ms) and float(metrics.sam(rep, ms)) < 1e-5


def test_degrade_at_phase_zero_is_the_forward_model():
    mtf = MTF(ratio=3)
    k = mtf.ms_kernel(2).double()
    x = _smooth(2, 61, 13)  # not a multiple of the ratio
    for padding in ("reflect", "circular"):
        assert torch.allclose(metrics_fr.degrade_at(x, k, 3, None, padding), a_sr(x, k, 3, padding), atol=1e-14)
    shifted = metrics_fr.degrade_at(x, k, 3, [(1, 2), (2, 1)])
    blurred = _blur_loop(_np(x), k.numpy(), "reflect")
    assert np.allclose(shifted[0, 0, :-1, :-1].numpy(), blurred[0, 1::3, 2::3][:20, :20])


def test_a_pure_spectral_rotation_gives_its_angle_as_sam():
    theta = 0.2
    base = _smooth(1, 16, 14)
    ref = torch.cat([base, 0.5 * base, torch.zeros_like(base)], 1)  # spectra in the plane of bands 1-2
    rot = torch.tensor([[math.cos(theta), -math.sin(theta), 0], [math.sin(theta), math.cos(theta), 0], [0, 0, 1]],
                       dtype=torch.float64)
    fused = torch.einsum("ij,bjhw->bihw", rot, ref)
    assert float(metrics.sam_rad(fused, ref)) == pytest.approx(theta, abs=1e-12)


# ---------------------------------------------------------------- Scarpa and Ciotola's conventions


def test_the_scarpa_ciotola_d_s_r_drops_the_constant():
    fused = _smooth(4, 40, 5)
    pan = _noisy((fused * torch.tensor([0.1, 0.3, 0.4, 0.2], dtype=torch.float64).view(1, 4, 1, 1)).sum(1, True)
                 + 0.2, 6, 0.2)
    X = _np(fused).reshape(4, -1).T
    y = _np(pan).ravel()
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)  # no constant
    r2 = 1 - ((y - X @ beta) ** 2).sum() / ((y - y.mean()) ** 2).sum()
    got = metrics_fr.d_s_r_from_sums(metrics_fr.regression_sums(fused, pan), intercept=False)
    assert float(got) == pytest.approx(1 - r2, abs=1e-10)
    assert float(got) > float(metrics_fr.d_s_r(fused, pan))  # the offset 0.2 costs the fit without a constant


def _d_rho_sc_loop(f: np.ndarray, p: np.ndarray, ratio: int, valid: np.ndarray) -> float:
    """Scarpa and Ciotola's D_rho written out pixel by pixel: f (C, H, W), p (H, W), valid (H, W)."""
    w = math.ceil(ratio / 2)
    c, h, wd = f.shape

    def at(img, i, j):  # zero padding outside the image and on invalid pixels
        return img[i, j] if 0 <= i < h and 0 <= j < wd and valid[i, j] else 0.0

    def window(i, j):
        return [(a, b) for a in range(i - w + 1, i + w + 1) for b in range(j - w + 1, j + w + 1)]

    def centred(img):
        out = np.zeros((h, wd))
        for i in range(h):
            for j in range(wd):
                if valid[i, j]:
                    out[i, j] = img[i, j] - np.mean([at(img, a, b) for a, b in window(i, j)])
        return out
    pc, total, n = centred(p), 0.0, 0
    for k in range(c):
        fc = centred(f[k])
        for i in range(h):
            for j in range(wd):
                if not valid[i, j]:
                    continue
                sxy = sum(at(fc, a, b) * at(pc, a, b) for a, b in window(i, j))
                sxx = max(sum(at(fc, a, b) ** 2 for a, b in window(i, j)), 1e-20)
                syy = max(sum(at(pc, a, b) ** 2 for a, b in window(i, j)), 1e-20)
                total += 1 - min(max(sxy / (math.sqrt(sxx * syy) + 1e-20), -1), 1)
                n += 1
    return total / n


@pytest.mark.parametrize("ratio", [4, 3, 2])
def test_the_scarpa_ciotola_d_rho_matches_a_pixel_by_pixel_loop(ratio):
    fused = _smooth(2, 14, ratio)[..., :13, :11]
    pan = _noisy(fused.mean(1, keepdim=True), ratio, 0.05)
    valid = np.ones((13, 11), bool)
    valid[4:6, 7:9] = False  # nodata inside counts as zeros, like the padding, and is not scored
    want = _d_rho_sc_loop(_np(fused).reshape(2, 13, 11), _np(pan).reshape(13, 11), ratio, valid)
    got = metrics_fr.d_rho_sc(fused, pan, ratio, torch.from_numpy(valid)[None])
    assert float(got) == pytest.approx(want, abs=1e-12)
    anti = 1 - fused  # negatively correlated inside; the zero padding makes an edge that both share
    assert float(metrics_fr.d_rho_sc(anti, pan, ratio)) > float(metrics_fr.d_rho_sc(fused, pan, ratio)) + 0.3
