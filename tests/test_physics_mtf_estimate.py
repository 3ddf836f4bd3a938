"""Tests of pansharp_cli.physics.mtf_estimate: the blur of a pair recovered from the pair alone."""

import math

import numpy as np
import pytest
import torch

from pansharp_cli.physics import kernels, mtf_estimate, operators as physics
from pansharp_cli.experiments.synthetic import synthetic_hrms, turned


def _simulated(bands: int, ratio: int, gain: float, size: int = 384, noise: float = 0.003, seed: int = 1):
    """``(ms, pan)`` tensors: an HR scene blurred with the Nyquist ``gain`` and decimated, and a pan
    that mixes its bands with uneven weights; Gaussian noise on both."""
    x = synthetic_hrms(size, seed=seed, bands=min(bands, 4))
    if bands > 4:
        x = np.concatenate([x, x[::-1] * 0.8 + 0.05])[:bands]
    xt = torch.from_numpy(np.ascontiguousarray(x)).double()[None]
    sigma = kernels.sigma_from_gain(gain, ratio)
    ms = physics.a_sr(xt, kernels.gaussian_kernel((sigma,) * bands).double(), ratio, "reflect")[0]
    w = torch.rand(bands, generator=torch.Generator().manual_seed(seed)).double() + 0.2
    pan = (xt[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)
    g = torch.Generator().manual_seed(seed + 1)
    ms = ms + noise * torch.randn(ms.shape, generator=g, dtype=torch.float64)
    pan = pan + noise * torch.randn(pan.shape, generator=g, dtype=torch.float64)
    return ms.float(), pan.float(), sigma


def _window(ms, pan):
    return ms, torch.ones(ms.shape[1:], dtype=torch.bool), pan, torch.ones(pan.shape[1:], dtype=torch.bool)


@pytest.mark.parametrize("bands", [4, 8])
@pytest.mark.parametrize("ratio", [2, 4])
@pytest.mark.parametrize("gain", [0.15, 0.3, 0.45, 0.007])
def test_a_known_blur_is_recovered_within_ten_percent(bands, ratio, gain):
    """Gains of real sensors (0.15–0.45) and the paper's simulation (σ = r, gain 0.007), with noise."""
    ms, pan, sigma = _simulated(bands, ratio, gain)
    est = mtf_estimate.estimate([_window(ms, pan)], ratio)
    assert est.fallback is None, est.fallback
    assert abs(est.sigma / sigma - 1) < 0.10, (est.sigma, sigma)
    assert est.ms_gain == est.pan_gain and abs(kernels.sigma_from_gain(est.ms_gain, ratio) / est.sigma - 1) < 1e-9


def test_invalid_pixels_and_several_windows_give_the_same_blur():
    ms, pan, sigma = _simulated(4, 4, 0.3, size=512)
    ms_valid = torch.ones(ms.shape[1:], dtype=torch.bool)
    ms_valid[40:60, 10:30] = False  # a hole of nodata
    ms[:, 40:60, 10:30] = 0
    pan_valid = torch.ones(pan.shape[1:], dtype=torch.bool)
    pan_valid[300:340, 300:400] = False
    pan[:, 300:340, 300:400] = 5.0
    halves = [(ms[:, :, :64], ms_valid[:, :64], pan[:, :, :256], pan_valid[:, :256]),
              (ms[:, :, 64:], ms_valid[:, 64:], pan[:, :, 256:], pan_valid[:, 256:])]
    est = mtf_estimate.estimate(halves, 4)
    assert est.windows == 2 and abs(est.sigma / sigma - 1) < 0.10, (est.sigma, sigma)


def test_a_flat_scene_with_rounding_left_in_its_blur_falls_back_every_time():
    # A constant's blur in float32 is not exactly constant (its rounding depends on the buffer's
    # alignment): the fit once took that noise for detail and failed ("All-NaN slice") about half
    # the time. A pan of 0.4 and the next float32 up, in a checkerboard: the same, on purpose.
    up = float(np.nextafter(np.float32(0.4), np.float32(1)))
    pan = torch.full((1, 128, 128), 0.4)
    pan[:, ::2, ::2] = up
    pan[:, 1::2, 1::2] = up
    for _ in range(5):
        est = mtf_estimate.estimate([_window(torch.full((4, 32, 32), 0.3), pan.clone())], 4)
        assert est.fallback is not None and "no spatial detail" in est.fallback, est


def test_a_scene_without_detail_or_too_small_falls_back_to_the_generic_gains():
    flat = mtf_estimate.estimate([_window(torch.full((4, 32, 32), 0.3), torch.full((1, 128, 128), 0.4))], 4)
    assert flat.fallback is not None and (flat.ms_gain, flat.pan_gain) == (0.3, 0.15)
    ms, pan, _ = _simulated(4, 4, 0.3, size=48)
    tiny = mtf_estimate.estimate([_window(ms, pan)], 4)
    assert tiny.fallback is not None and "valid LR pixels" in tiny.fallback
    assert "generic Nyquist gains 0.3 (MS) and 0.15 (pan)" in tiny.describe_line()


def test_a_pair_on_disk_is_sampled_in_windows_and_estimated_once(tmp_path):
    import rasterio  # noqa: F401  (the files are written with rasterio by write_tif)

    from pansharp_cli.io.pairing import lr_grid_transform, pair_scene

    from conftest import PAN_T, write_tif

    ms, pan, sigma = _simulated(4, 4, 0.25, size=512)
    scale = 2047
    write_tif(tmp_path / "ms.tif", np.clip(ms.numpy() * scale, 0, scale).astype(np.uint16),
              transform=lr_grid_transform(PAN_T, 4))
    write_tif(tmp_path / "pan.tif", np.clip(pan.numpy() * scale, 0, scale).astype(np.uint16), transform=PAN_T)
    pair = pair_scene(tmp_path / "ms.tif", tmp_path / "pan.tif")
    windows = mtf_estimate.sample_windows(pair, side=128, count=9)
    assert len(windows) == 9 and all(w[2].shape[-1] == 128 for w in windows)
    est = mtf_estimate.estimate(windows, 4)
    assert abs(est.sigma / sigma - 1) < 0.10, (est.sigma, sigma)
    whole = mtf_estimate.estimate_pair(pair)
    assert whole.windows == 1 and abs(whole.sigma / sigma - 1) < 0.10
    assert mtf_estimate.estimate_pair(pair) is whole  # cached
    assert math.isclose(whole.ms_gain, math.exp(-(math.pi * whole.sigma) ** 2 / 32))


# ---------------------------------------------------------------- --sigma auto through the commands


def _pair_on_disk(folder, gain=0.3, size=256):
    from pansharp_cli.io.pairing import lr_grid_transform

    from conftest import PAN_T, write_tif

    folder.mkdir(parents=True, exist_ok=True)
    ms, pan, sigma = _simulated(4, 4, gain, size=size)
    write_tif(folder / "ms.tif", np.clip(ms.numpy() * 2047, 0, 2047).astype(np.uint16),
              transform=lr_grid_transform(PAN_T, 4))
    write_tif(folder / "pan.tif", np.clip(pan.numpy() * 2047, 0, 2047).astype(np.uint16), transform=PAN_T)
    return folder / "ms.tif", folder / "pan.tif", sigma


def test_infer_sigma_auto_records_the_estimate_and_score_reuses_it(tmp_path):
    import json

    import rasterio
    from typer.testing import CliRunner

    from pansharp_cli.cli import app

    ms, pan, sigma = _pair_on_disk(tmp_path / "s")
    out = tmp_path / "f.tif"
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--method", "gs",
                                 "--sigma", "auto"])
    assert r.exit_code == 0, r.stderr
    assert "note: MTF estimated from the pair: relative Nyquist gain" in r.stderr
    with rasterio.open(out) as ds:
        rec = json.loads(ds.tags()["PANSHARP_MTF"])
    assert abs(rec["ms_sigmas"][0] / sigma - 1) < 0.10 and rec["gains"] == [rec["pan_gain"]]
    s = CliRunner().invoke(app, ["score", str(out), "--format", "json"])
    assert s.exit_code == 0, s.stderr
    assert json.loads(s.stdout)["config"]["mtf"]["gains"] == rec["gains"]  # read back, not estimated again
    bad = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(tmp_path / "g.tif"),
                                   "--method", "gs", "--sigma", "sharp"])
    assert bad.exit_code == 2 and "neither a number nor auto" in bad.stderr


def test_prepare_reduced_sigma_auto_degrades_with_the_estimate_and_train_uses_it(tmp_path):
    import json

    from typer.testing import CliRunner

    from pansharp_cli.cli import app

    ms, pan, sigma = _pair_on_disk(tmp_path / "s")
    tiles = tmp_path / "tiles"
    r = CliRunner().invoke(app, ["prepare", str(ms), str(tiles), "--mode", "reduced", "--pan", str(pan),
                                 "--sigma", "auto", "--tile-size", "32", "--test-fraction", "0", "-q"])
    assert r.exit_code == 0, r.stderr
    mtf = json.loads((tiles / "manifest.json").read_text())["parameters"]["mtf"]
    assert mtf["gains"] and abs(mtf["ms_sigmas"][0] / sigma - 1) < 0.10 and "estimated" in mtf["origin"]
    run = tmp_path / "run"
    t = CliRunner().invoke(app, ["train", "--tiles", str(tiles), "--steps", "1", "--out", str(run), "-q"])
    assert t.exit_code == 0, t.stderr
    assert json.loads((run / "config.json").read_text())["physics"]["mtf"]["gains"] == mtf["gains"]
    sim = CliRunner().invoke(app, ["prepare", str(tmp_path / "s"), str(tmp_path / "sim"), "--sigma", "auto"])
    assert sim.exit_code == 2 and "simulation chooses the blur" in sim.stderr


# ---------------------------------------------------------------- the default for real pairs


def test_real_pairs_default_to_the_sensor_mtf_named_in_metadata_else_an_estimate(tmp_path):
    """No --sigma: a pair whose metadata names no sensor gets the estimate, one that names
    QuickBird the QB preset (each said in a note and recorded); simulation keeps sigma = r."""
    import json

    import rasterio
    from typer.testing import CliRunner

    from pansharp_cli.cli import app

    ms, pan, sigma = _pair_on_disk(tmp_path / "s")
    out = tmp_path / "f.tif"
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out), "--method", "gs"])
    assert r.exit_code == 0, r.stderr
    assert "no sensor named in the files' metadata; estimated from the pair" in r.stderr
    with rasterio.open(out) as ds:
        rec = json.loads(ds.tags()["PANSHARP_MTF"])
    assert rec["gains"] and abs(rec["ms_sigmas"][0] / sigma - 1) < 0.10

    with rasterio.open(ms, "r+") as ds:
        ds.update_tags(SATELLITEID="QB02")
    out2 = tmp_path / "g.tif"
    r = CliRunner().invoke(app, ["infer", str(ms), "--pan", str(pan), "-o", str(out2), "--method", "gs"])
    assert r.exit_code == 0, r.stderr
    assert "sensor preset QB, recognised from SATELLITEID='QB02' in ms.tif" in " ".join(r.stderr.split())
    with rasterio.open(out2) as ds:
        rec = json.loads(ds.tags()["PANSHARP_MTF"])
    assert rec["sensor"] == "QB" and rec["ms_gains"] == [0.34, 0.32, 0.3, 0.22] and rec["pan_gain"] == 0.15
    s = CliRunner().invoke(app, ["score", str(out2), "--format", "json"])
    assert s.exit_code == 0 and json.loads(s.stdout)["config"]["mtf"]["sensor"] == "QB"

    tiles = tmp_path / "tiles"
    p = CliRunner().invoke(app, ["prepare", str(ms), str(tiles), "--mode", "reduced", "--pan", str(pan),
                                 "--tile-size", "32", "--test-fraction", "0", "-q"])
    assert p.exit_code == 0, p.stderr
    assert json.loads((tiles / "manifest.json").read_text())["parameters"]["mtf"]["sensor"] == "QB"


def test_an_unreadable_platform_or_a_preset_without_the_bands_falls_back_to_the_estimate(tmp_path):
    import rasterio

    from pansharp_cli.physics.kernels import MTFSettings
    from pansharp_cli.io.pairing import pair_scene

    ms, pan, sigma = _pair_on_disk(tmp_path / "s")
    with rasterio.open(pan, "r+") as ds:
        ds.update_tags(SPACECRAFT_ID="LANDSAT_8")
    m = mtf_estimate.mtf_for_pair(MTFSettings(), pair_scene(ms, pan))
    assert m.gains and "SPACECRAFT_ID='LANDSAT_8' in pan.tif names a platform without an MTF preset" in m.origin
    with rasterio.open(pan, "r+") as ds:
        ds.update_tags(SPACECRAFT_ID="QB02")
    three = pair_scene(ms, pan, bidx=(1, 2, 3))
    m = mtf_estimate.mtf_for_pair(MTFSettings(), three)  # QB has gains for its 4 bands: bands 1-3 of them
    assert m.sensor == "QB" and m.ms_gains(3) == (0.34, 0.32, 0.30)
    assert MTFSettings().build(4).ms_sigmas(4) == (4.0,) * 4  # no pair: the paper's sigma = r
    old = {"sigma": None, "sensor": None, "ratio": 4, "ms_sigmas": [4.0] * 4}  # a record of that default
    assert MTFSettings.from_record(old).sigma == 4.0


# ---------------------------------------------------------------- the grid's phase, estimated with the blur (issue 32)


def _simulated_at(bands: int, ratio: int, gain: float, phase, size: int = 256, seed: int = 1):
    """As :func:`_simulated`, the MS sampled on the LR grid of ``phase`` (``tiling.grid``)."""
    from pansharp_cli.physics.operators import a_sr_on
    from pansharp_cli.tiling.grid import Grid

    x = synthetic_hrms(size, seed=seed, bands=min(bands, 4))
    if bands > 4:
        x = np.concatenate([x, x[::-1] * 0.8 + 0.05])[:bands]
    xt = torch.from_numpy(np.ascontiguousarray(x)).float()[None]
    sigma = kernels.sigma_from_gain(gain, ratio)
    ms = a_sr_on(xt, (sigma,), Grid(ratio, phase))[0]
    w = torch.rand(bands, generator=torch.Generator().manual_seed(seed)) + 0.2
    pan = (xt[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)
    g = torch.Generator().manual_seed(seed + 1)
    return ms + 0.003 * torch.randn(ms.shape, generator=g), pan + 0.003 * torch.randn(pan.shape, generator=g), sigma


@pytest.mark.parametrize("bands", [4, 8])
@pytest.mark.parametrize("ratio,phase", [(4, (0.0, 0.0)), (4, (1.5, 1.5)), (4, (2.0, 2.0)), (4, (0.7, 2.6)),
                                         (2, (0.0, 0.0)), (2, (0.5, 0.5)), (2, (1.0, 1.0)), (2, (0.7, -0.4))])
def test_a_known_phase_and_blur_come_back_together(bands, ratio, phase):
    """The center, corner ((r−1)/2), toolbox (r/2) and an arbitrary sub-pixel phase: within 0.05 pan
    pixels, and the blur within 5 % (it is not read as blur)."""
    ms, pan, sigma = _simulated_at(bands, ratio, 0.3, phase)
    est = mtf_estimate.estimate([_window(ms, pan)], ratio, None)
    assert est.fallback is None and est.phase_estimated, est.fallback
    assert np.abs(np.subtract(est.phase, phase)).max() < 0.05, (est.phase, phase)
    assert abs(est.sigma / sigma - 1) < 0.05, (est.sigma, sigma)
    assert "MS grid phase" in est.describe_line()


def test_misregistration_read_as_blur_when_the_phase_is_assumed():
    """At the corner phase but assumed at the center, the blur comes out too large and the fit
    worse; searched, both come back."""
    ms, pan, sigma = _simulated_at(4, 4, 0.3, (1.5, 1.5))
    assumed = mtf_estimate.estimate([_window(ms, pan)], 4)
    found = mtf_estimate.estimate([_window(ms, pan)], 4, None)
    assert assumed.sigma > 1.15 * sigma and assumed.residual > 5 * found.residual
    assert abs(found.sigma / sigma - 1) < 0.05


def test_a_pan_its_bands_do_not_make_is_not_given_a_blur():
    """A residual above RESIDUAL_MAX: the generic gains, and the reason says the pair looks
    misregistered or mismatched (a pan of another scene here)."""
    ms, _, _ = _simulated_at(4, 4, 0.3, (0.0, 0.0), seed=1)
    _, other, _ = _simulated_at(4, 4, 0.3, (0.0, 0.0), seed=7)
    est = mtf_estimate.estimate([_window(ms, other)], 4, None)
    assert est.fallback is not None and "misregistered" in est.fallback, est
    assert (est.ms_gain, est.pan_gain) == (0.3, 0.15)


# ---------------------------------------------------------------- each band's own blur (issue 32, item 3)

QB_LIKE = (0.34, 0.32, 0.30, 0.22, 0.28, 0.36, 0.25, 0.31)  # QuickBird's presets, NIR blurrier; bands 5-8 made up


def _simulated_bands(bands: int, ratio: int, gains, phase, size: int = 384, seed: int = 1, foreign: int | None = None):
    """As :func:`_simulated_at` with one Nyquist gain per band, the scene turned
    (:func:`experiments.synthetic.turned`: drawn along the pixel grid, the procedural scene puts
    every edge on an LR sample at some phases, and a band's own fit then reads up to 30 % off;
    SpaceNet-4's real textures give the same per-band σ at every phase,
    ``benchmarks/mtf_per_band.py``); ``foreign``: that MS band taken from another scene (detail the pan does
    not have), and left out of the pan."""
    from pansharp_cli.physics.operators import a_sr_on
    from pansharp_cli.tiling.grid import Grid

    big = size * 3 // 2
    x = synthetic_hrms(big, seed=seed, bands=4)
    if bands > 4:
        x2 = synthetic_hrms(big, seed=seed + 50, bands=4)
        x = np.concatenate([0.7 * x + 0.3 * x2, 0.5 * x[::-1] + 0.5 * x2])[:bands]
    if foreign is not None:
        x = x.copy()
        x[foreign] = synthetic_hrms(big, seed=seed + 99, bands=4)[1]
    xt = turned(x[:bands], size)
    sig = tuple(kernels.sigma_from_gain(g, ratio) for g in gains[:bands])
    w = torch.rand(bands, generator=torch.Generator().manual_seed(seed)) + 0.2
    if foreign is not None:
        w[foreign] = 0
    ms = a_sr_on(xt, sig, Grid(ratio, phase))[0]
    pan = (xt[0] * (w / w.sum())[:, None, None]).sum(0, keepdim=True)
    g = torch.Generator().manual_seed(seed + 1)
    return ms + 0.003 * torch.randn(ms.shape, generator=g), pan + 0.003 * torch.randn(pan.shape, generator=g), sig


@pytest.mark.parametrize("bands", [4, 8])
@pytest.mark.parametrize("ratio,phase", [(4, (0.0, 0.0)), (4, (1.5, 1.5)), (4, (2.0, 2.0)), (4, (0.7, 2.6)),
                                         (2, (0.0, 0.0)), (2, (0.5, 0.5)), (2, (1.0, 1.0)), (2, (0.7, -0.4))])
def test_per_band_blurs_and_the_phase_come_back_together(bands, ratio, phase):
    """QuickBird-like gains (NIR 0.22 against 0.30-0.34), the phase searched: every band's σ
    within 8 %, the NIR given its own and blurrier than the rest, the phase within 0.1 pan px
    (0.05 with equal blurs: the common fit the phase is found with is a compromise here)."""
    ms, pan, sig = _simulated_bands(bands, ratio, QB_LIKE, phase)
    est = mtf_estimate.estimate([_window(ms, pan)], ratio, None)
    assert est.fallback is None, est.fallback
    assert np.abs(np.subtract(est.phase, phase)).max() < 0.1, (est.phase, phase)
    errors = [b.sigma / s - 1 for b, s in zip(est.bands, sig)]
    assert max(map(abs, errors)) < 0.08, [round(e, 3) for e in errors]
    nir = est.bands[3]
    assert nir.resolved and nir.why == "its own", nir
    assert kernels.gain_from_sigma(nir.sigma, ratio) == pytest.approx(est.gains[3]) and len(est.gains) == bands
    assert est.gains[3] < min(g for i, g in enumerate(est.gains[:4]) if i != 3)
    assert "per MS band" in est.describe_line() and est.pan_gain == est.ms_gain  # the pan takes the common blur


@pytest.mark.parametrize("ratio", [2, 4])
def test_equal_blurs_give_one_gain_and_a_foreign_band_the_common_one(ratio):
    ms, pan, sig = _simulated_bands(4, ratio, (0.3,) * 4, (0.0, 0.0))
    est = mtf_estimate.estimate([_window(ms, pan)], ratio)
    assert est.gains == (est.ms_gain,) and not any(b.resolved for b in est.bands)
    assert all("within 4 %" in b.why for b in est.bands) and "for every MS band" in est.describe_line()
    ms, pan, sig = _simulated_bands(4, ratio, QB_LIKE, (0.0, 0.0), foreign=1)
    est = mtf_estimate.estimate([_window(ms, pan)], ratio)
    assert not est.bands[1].resolved and "not the pan's" in est.bands[1].why, est.bands[1]
    assert est.bands[1].sigma == est.sigma and est.bands[3].resolved


def test_per_band_gains_reach_the_kernels_of_a_command(tmp_path):
    """``infer --sigma auto`` on a pair whose NIR is blurrier records one gain per band."""
    import json

    import rasterio
    from typer.testing import CliRunner

    from pansharp_cli.cli import app
    from pansharp_cli.io.pairing import lr_grid_transform

    from conftest import PAN_T, write_tif

    ms, pan, sig = _simulated_bands(4, 4, QB_LIKE, (0.0, 0.0), size=384)
    write_tif(tmp_path / "ms.tif", np.clip(ms.numpy() * 2047, 0, 2047).astype(np.uint16),
              transform=lr_grid_transform(PAN_T, 4))
    write_tif(tmp_path / "pan.tif", np.clip(pan.numpy() * 2047, 0, 2047).astype(np.uint16), transform=PAN_T)
    out = tmp_path / "f.tif"
    r = CliRunner().invoke(app, ["infer", str(tmp_path / "ms.tif"), "--pan", str(tmp_path / "pan.tif"), "-o", str(out),
                                 "--method", "gs", "--sigma", "auto"])
    assert r.exit_code == 0, r.stderr
    assert "per MS band" in " ".join(r.stderr.split())
    with rasterio.open(out) as ds:
        rec = json.loads(ds.tags()["PANSHARP_MTF"])
    assert len(rec["gains"]) == 4 and rec["ms_sigmas"][3] > max(rec["ms_sigmas"][:3])
    assert all(abs(s / t - 1) < 0.08 for s, t in zip(rec["ms_sigmas"], sig))


def test_a_small_pair_gives_every_band_the_common_blur():
    ms, pan, _ = _simulated_bands(4, 4, QB_LIKE, (0.0, 0.0), size=256)
    est = mtf_estimate.estimate([_window(ms, pan)], 4)
    assert est.fallback is None and est.gains == (est.ms_gain,)
    assert all("5000 needed" in b.why for b in est.bands)
