"""Tests of pansharp_cli.methods.classical: identities of each method and the HCS transform."""

import torch

from pansharp_cli.methods import classical

from pansharp_cli.metrics import indices as metrics

from pansharp_cli.physics import operators as physics, kernels, spectral, resample
from pansharp_cli.methods.classical import ClassicalOptions, Moments
from pansharp_cli.experiments.synthetic import PAN_WEIGHTS, synthetic_hrms


def _scene(size=128, seed=0):
    x = torch.from_numpy(synthetic_hrms(size, seed))[None].double()
    pan = spectral.apply_srf(x, torch.tensor(PAN_WEIGHTS, dtype=torch.float64))
    mtf = kernels.MTF(ratio=4)
    ms = physics.a_sr(x, mtf.ms_kernel(4).double(), 4)
    return x, ms, pan, mtf


def _moments(ms, pan, mtf, smooth=None):
    up = resample.upsample(ms, 4)
    m = Moments(ms.shape[1])
    pan_lr = physics.a_sr(pan, mtf.pan_kernel().double(), 4)
    ok = torch.ones(pan.shape[-2:], dtype=torch.bool)
    m.add(up[0], pan[0], ok, ms[0], pan_lr[0], torch.ones(ms.shape[-2:], dtype=torch.bool),
          None if smooth is None else classical.box_smooth(pan, smooth)[0])
    return up, m


def test_hyperspherical_round_trip_and_hcs_is_radius_replacement():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 4, 8, 8, generator=g, dtype=torch.float64) + 0.05
    i, ang = classical.to_hyperspherical(x)
    assert torch.allclose(classical.from_hyperspherical(i, ang), x, atol=1e-12)
    # HCS keeps the angles and replaces the intensity: identical to scaling the vector.
    new_i = torch.rand(1, 1, 8, 8, generator=g, dtype=torch.float64) + 0.1
    explicit = classical.from_hyperspherical(new_i, ang)
    prm = classical.HCSParams("naive", 1, 1.0, 0.0, 0.0)  # P²_adj = P²: I_adj = pan
    assert torch.allclose(classical.hcs(x, new_i, prm), explicit, atol=1e-12)


def test_brovey_with_the_true_srf_pan_of_the_upsampled_ms_changes_nothing():
    _, ms, _, _ = _scene(64)
    up = resample.upsample(ms, 4)
    w = torch.tensor(PAN_WEIGHTS, dtype=torch.float64)
    assert torch.allclose(classical.brovey(up, spectral.apply_srf(up, w), w), up, atol=1e-12)


def test_regressed_srf_recovers_the_simulated_weights():
    _, ms, pan, mtf = _scene()
    _, m = _moments(ms, pan, mtf)
    w = m.regression(intercept=False)
    assert torch.allclose(w, torch.tensor(PAN_WEIGHTS, dtype=torch.float64), atol=0.02)


def test_gsa_equalised_pan_equal_to_intensity_returns_the_ms():
    _, ms, pan, mtf = _scene(64)
    up, m = _moments(ms, pan, mtf)
    prm = classical.fit_gsa(m)
    intensity = spectral.apply_srf(up, prm.alpha[:-1]) + prm.alpha[-1]
    fake_pan = (intensity - prm.i_mean) * (prm.pan_std / prm.i_std) + prm.pan_mean
    assert torch.allclose(classical.gsa(up, fake_pan, prm), up, atol=1e-10)


def test_detail_injecting_methods_beat_interpolation_on_a_simulated_scene():
    # With a pan that is exactly the SRF of the truth, GS, HCS and Brovey must improve ERGAS
    # and PSNR over plain bicubic interpolation (Wald's protocol on synthetic data). Measured
    # when written: ERGAS interp 9.25, brovey 5.17, gs 7.56, hcs 7.45 (seed 3).
    x, ms, pan, mtf = _scene(128, seed=3)
    base = base_psnr = None
    for method in ("interp", "brovey", "gs", "hcs"):
        opts = ClassicalOptions(method=method, srf="regress" if method == "brovey" else "average")
        up, m = _moments(ms, pan, mtf, opts.hcs_smooth if opts.needs_smooth_pan else None)
        params = classical.fit(opts, m, 4)
        fused = classical.apply(opts, params, up, pan)
        e, p = metrics.ergas(fused, x, 4).item(), metrics.psnr(fused, x).item()
        if method == "interp":
            base, base_psnr = e, p
        else:
            assert e < 0.9 * base and p > base_psnr + 1.0, (method, e, base, p, base_psnr)


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_close(u, v) for u, v in zip(a, b))
    if isinstance(a, float):
        return abs(a - b) <= 1e-9 * max(abs(a), abs(b), 1e-12)
    return a == b


def test_each_method_fits_the_same_on_only_its_own_moments_and_a_statistic_never_summed_raises():
    # A method's moment groups (ClassicalOptions.moments) must hold every statistic its fit reads:
    # fitted on those alone it gives what it gives on all of them; reading another group raises.
    import numpy as np
    import pytest

    from pansharp_cli.errors import PansharpError
    from pansharp_cli.methods import fusers

    x, ms, pan, mtf = _scene(96)
    ms_np, pan_np = ms[0].float().numpy(), pan[0].float().numpy()
    ok_lr, ok = np.ones(ms_np.shape[1:], bool), np.ones(pan_np.shape[1:], bool)
    every = [ClassicalOptions(method=m) for m in ("gs", "hcs", "mtf-glp-hpm", "mtf-glp-fs", "bdsd-pc", "awlp")]
    every += [ClassicalOptions(method="hcs", hcs_mode="naive"), ClassicalOptions(method="brovey", srf="regress")]
    whole = (slice(None), slice(None))
    for opts in every:
        t = fusers.prepare_tensors(ms_np, ok_lr, pan_np, ok, 4, opts, mtf=mtf)
        fits = []
        for needs in (classical.MOMENT_GROUPS, opts.moments):
            m = Moments(ms_np.shape[0], needs)
            fusers.accumulate(m, t, mtf, 4, whole, whole, opts)
            fits.append(classical.describe_params(classical.fit(opts, m, ms_np.shape[0], ratio=4)))
        assert _close(fits[0], fits[1]), (opts.method, fits)  # float64 sums: equal but for their last bits
        assert opts.moments < classical.MOMENT_GROUPS, opts.method  # each sums less than all
    m = Moments(4, frozenset({"lr"}))
    fusers.accumulate(m, fusers.prepare_tensors(ms_np, ok_lr, pan_np, ok, 4, every[0], mtf=mtf, upsample_ms=False),
                      mtf, 4, whole, whole, every[0])
    with pytest.raises(PansharpError, match="without ms"):
        m.ms_mean()
    assert m.n == pan_np.shape[1] * pan_np.shape[2]  # the valid count is kept in every case
    with pytest.raises(ValueError, match="unknown moment groups"):
        Moments(4, frozenset({"lr", "colour"}))
