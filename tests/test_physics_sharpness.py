"""Tests of physics.sharpness: the product taken to the MS sensor's nominal MTF (``--sharpness``),
and a network fuser that applies it window by window (methods.fusers.ModelFuser)."""

import json
import math

import numpy as np
import pytest
import rasterio
import torch
from rasterio.windows import Window

from pansharp_cli.errors import PansharpError, UsageError
from pansharp_cli.experiments.synthetic import write_synthetic_scene
from pansharp_cli.io.pairing import SceneReader, pair_scene
from pansharp_cli.learn.nets import PanNet, PanNetConfig
from pansharp_cli.methods.fusers import ModelFuser, fuse_whole
from pansharp_cli.physics import sharpness
from pansharp_cli.physics.kernels import MTF, gain_from_sigma, sigma_from_gain
from pansharp_cli.pipelines.infer import fuse_scene
from pansharp_cli.pipelines.infer.request import InferRequest
from pansharp_cli.pipelines.prepare import PrepareOptions, prepare


def _continuous(sigma, f):
    return math.exp(-2 * (math.pi * sigma * f) ** 2)


@pytest.mark.parametrize("sigma", [0.12, 0.3, 0.5, 0.8, 1.5, 3.0])
def test_the_kernel_has_the_continuous_gaussians_response_over_the_whole_band(sigma):
    for f in np.linspace(0, 0.5, 51):
        assert sharpness.gain(sigma, f) == pytest.approx(_continuous(sigma, f), abs=0.025), f
    assert sharpness.gain(sigma, 0.0) == pytest.approx(1.0, abs=1e-12)  # the mean is kept
    # what a sampled Gaussian does not: at σ 0.3 its Nyquist gain is near 1
    if sigma == 0.3:
        n = np.arange(-3, 4)
        k = np.exp(-n ** 2 / (2 * sigma ** 2))
        assert (k / k.sum() * np.cos(math.pi * n)).sum() > 0.95 > 0.7 > sharpness.gain(sigma, 0.5)


def test_nominal_then_the_kernels_compose_to_the_measured_blur():
    # k_σn · k_σe = k_σm at every frequency: the product under the nominal MTF degrades as the
    # fusion did under the measured one.
    nominal, measured = 0.99, 1.3
    e = math.sqrt(measured ** 2 - nominal ** 2)
    for f in (0.05, 0.2, 0.35, 0.5):
        assert sharpness.gain(nominal, f) * sharpness.gain(e, f) == pytest.approx(sharpness.gain(measured, f), abs=0.03)


def _estimated(sigmas, ratio=2, nominal=0.3):
    return MTF(ratio=ratio, gains=tuple(gain_from_sigma(s, ratio) for s in sigmas),
               pan_gain=gain_from_sigma(sigmas[0], ratio), nominal_gain=nominal)


def test_excess_is_the_difference_of_variances_per_band_and_nothing_when_not_wider():
    n = sigma_from_gain(0.3, 2)
    got = sharpness.excess_sigmas(_estimated((1.2, n * 0.9, n + 0.001)), 3)
    assert got[0] == pytest.approx(math.sqrt(1.2 ** 2 - n ** 2), rel=1e-4)
    assert got[1] == 0.0  # narrower than nominal: the pan lacks that detail, nothing is made
    assert got[2] == 0.0  # wider by less than MIN_SIGMA: not worth a convolution
    assert sharpness.excess_sigmas(_estimated((n * 0.8,)), 4) is None
    # the sensor's own MTF (a preset, a sigma): nothing to take it to
    assert sharpness.excess_sigmas(MTF(ratio=4, sensor="WV2"), 4) is None
    assert sharpness.excess_sigmas(MTF(ratio=4), 4) is None
    with pytest.raises(PansharpError, match="nominal MTF gain"):
        MTF(ratio=4, gains=(0.2,), pan_gain=0.2, nominal_gain=1.5)


def test_to_nominal_blurs_each_band_by_its_own_sigma_and_keeps_a_constant():
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(1, 3, 40, 48, generator=gen, dtype=torch.float64)
    y = sharpness.to_nominal(x, (0.8, 0.0, 0.4))
    assert y.shape == x.shape and y.dtype == x.dtype
    assert torch.equal(y[:, 1], x[:, 1])  # σ 0: unchanged
    assert y[:, 0].std() < y[:, 2].std() < x[:, 2].std()  # the wider σ smooths more
    c = torch.full((1, 2, 20, 20), 0.37, dtype=torch.float64)
    assert torch.allclose(sharpness.to_nominal(c, (1.1, 0.5)), c, atol=1e-12)
    with pytest.raises(ValueError, match="too small"):
        sharpness.to_nominal(torch.rand(1, 1, 4, 40), (0.9,))


def test_describe_and_note_say_what_was_done():
    mtf = _estimated((1.142,) * 4)
    d = sharpness.describe(mtf, 4, "nominal")
    assert d["mode"] == "nominal" and d["excess_sigmas"][0] == pytest.approx(0.5728, abs=1e-3)
    assert "sharper than the MS sensor" in sharpness.note(mtf, 4, "nominal")
    assert sharpness.note(mtf, 4, "pan") is None and sharpness.describe(mtf, 4, "pan")["excess_sigmas"] is None


def _scene(tmp_path):
    """A synthetic pair whose MS is far blurrier than a nominal sensor (σ = ratio = 4)."""
    files = write_synthetic_scene(tmp_path / "sn", size=320, seed=3, key="s")
    return pair_scene(files["ms"], files["pan"])


def _net(seed=1):
    torch.manual_seed(seed)
    return PanNet(PanNetConfig(bands=4, highpass=9))


def test_a_network_at_nominal_sharpness_fused_windowed_equals_the_whole_image(tmp_path):
    pair = _scene(tmp_path)
    mtf = _estimated((2.9,) * 4, ratio=4)  # wider than the nominal σ 1.98: σ_e 2.12, a 9-tap reach
    fuser = ModelFuser(_net(), {"id": "random"}, mtf=mtf, sharpness="nominal")
    plain = ModelFuser(_net(), {"id": "random"}, mtf=mtf)
    assert fuser.halo(4) == plain.halo(4) + sharpness.radius(fuser.excess) > plain.halo(4)
    with SceneReader(pair) as r:
        ms, mv = r.read_ms(Window(0, 0, 80, 80))
        pan, pv = r.read_pan(Window(0, 0, 320, 320))
    whole, _ = fuse_whole(ms, mv, pan, pv, pair.grid, fuser, mtf)
    as_is, _ = fuse_whole(ms, mv, pan, pv, pair.grid, plain, mtf)
    expected = np.clip(whole[0].numpy(), 0, 1)
    assert torch.allclose(whole, sharpness.to_nominal(as_is, fuser.excess), atol=1e-6)  # the blur of the output
    assert np.abs(expected - np.clip(as_is[0].numpy(), 0, 1)).max() > 1e-2
    for window in (96, 160):
        out = tmp_path / f"w{window}.tif"
        rep = fuse_scene(pair, out, fuser, mtf, window=window)
        with rasterio.open(out) as ds:
            got = ds.read().astype(np.float64) / float(ds.tags()["PANSHARP_SCALE"])
            tag = json.loads(ds.tags()["PANSHARP_SHARPNESS"])
        assert rep.windows > 1
        assert np.abs(got - expected).max() <= 1.0 / float(2047) + 1e-6, window  # one DN of rounding
        assert tag["mode"] == "nominal" and tag["excess_sigmas"][0] == pytest.approx(fuser.excess[0], abs=1e-5)


def test_the_blur_keeps_nodata_out_of_the_valid_pixels(tmp_path):
    pair = _scene(tmp_path)
    mtf = _estimated((2.9,) * 4, ratio=4)
    with SceneReader(pair) as r:
        ms, mv = r.read_ms(Window(0, 0, 80, 80))
        pan, pv = r.read_pan(Window(0, 0, 320, 320))
    pv = pv.copy()
    pv[150:160, 150:160] = False
    _, valid = fuse_whole(ms, mv, pan, pv, pair.grid, ModelFuser(_net(), {"id": "r"}, mtf=mtf, sharpness="nominal"), mtf)
    _, valid_pan = fuse_whole(ms, mv, pan, pv, pair.grid, ModelFuser(_net(), {"id": "r"}, mtf=mtf), mtf)
    reach = sharpness.radius(sharpness.excess_sigmas(mtf, 4))
    assert int((~valid).sum()) > int((~valid_pan).sum())
    assert not bool(valid[150 - reach - 1:160 + reach + 1, 150].all())


def test_the_request_takes_nominal_for_a_network_learnt_on_a_real_pair_only(tmp_path):
    files = write_synthetic_scene(tmp_path / "sn", size=64, seed=0, key="r")
    real = InferRequest(scene=files["ms"], output=tmp_path / "o.tif", pan=files["pan"])
    assert real.adapt and real.sharpness_mode == "nominal"
    assert InferRequest(scene=files["ms"], output=tmp_path / "o.tif", adapt=True).sharpness_mode == "nominal"
    assert InferRequest(scene=files["ms"], output=tmp_path / "o.tif", method="model").sharpness_mode is None
    assert InferRequest(scene=files["ms"], output=tmp_path / "o.tif", sharpness="pan").sharpness_mode == "pan"
    prepare(tmp_path / "sn", tmp_path / "tiles", PrepareOptions(size=0, test_fraction=0))  # simulated tiles
    sim = InferRequest(scene=tmp_path / "tiles" / "r", output=tmp_path / "o.tif", adapt=True)
    assert sim.sharpness_mode == "pan"  # their reference is the undegraded image, not an MS sensor's
    for bad in ({"method": "mtf-glp-fs"}, {"fast": True}):
        with pytest.raises(UsageError, match="--sharpness"):
            InferRequest(scene=files["ms"], output=tmp_path / "o.tif", sharpness="nominal", **bad)
    with pytest.raises(UsageError, match="choose from nominal, pan"):
        InferRequest(scene=files["ms"], output=tmp_path / "o.tif", sharpness="sharp")


def test_the_measured_mtf_is_taken_where_the_content_places_the_ms(tmp_path):
    # A georeferenced pair fused where its georeferencing puts the MS: when that is off the content,
    # the fit there is wider by the misregistration, which the rule must not read as sharpness.
    import shutil

    from pansharp_cli.physics.registration import pair_registered

    files = write_synthetic_scene(tmp_path / "sn", size=256, seed=3, key="s")
    assert sharpness.content_scale(pair_registered(files["ms"], files["pan"])) == pytest.approx(1.0, abs=1e-3)
    shifted = tmp_path / "ms_shifted.tif"
    shutil.copy(files["ms"], shifted)
    with rasterio.open(shifted, "r+") as ds:  # the MS's georeferencing 1.5 and 1 pan px (0.5 m) off its content
        t = ds.transform
        ds.transform = rasterio.Affine(t.a, t.b, t.c + 0.75, t.d, t.e, t.f - 0.5)
    pair = pair_registered(shifted, files["pan"])
    assert any("content places the MS" in n for n in pair.notes)
    scale = sharpness.content_scale(pair)
    assert scale < 0.97
    mtf = _estimated((2.2,) * 4, ratio=4)
    assert sharpness.excess_sigmas(mtf, 4, scale)[0] < sharpness.excess_sigmas(mtf, 4)[0]
    assert sharpness.describe(mtf, 4, "nominal", scale)["content_scale"] == pytest.approx(scale, abs=1e-6)
    # placed by its content (no georeferencing used): nothing to correct
    assert sharpness.content_scale(pair_registered(shifted, files["pan"], align="pixels")) == 1.0
