"""Tests of pansharp_cli.physics.kernels."""

import math

import pytest
import torch

from pansharp_cli.physics import kernels
from pansharp_cli.errors import PansharpError
from pansharp_cli.physics.kernels import MTF


def test_kernel_matches_authors_size_and_sums_to_one():
    k = kernels.gaussian_kernel((4.0,))
    assert k.shape == (1, 29, 29)  # radius int(4/0.3 + 1) = 14
    assert torch.isclose(k.sum(), torch.tensor(1.0))
    assert torch.equal(k, k.flip(-1)) and torch.equal(k, k.flip(-2))


def test_sigma_from_gain_inverts_the_gaussian_mtf():
    # The MTF of a Gaussian of std σ at f = 1/(2r) is exp(-2π²σ²f²); it must return the gain.
    for gain in (0.11, 0.3, 0.35):
        s = kernels.sigma_from_gain(gain, 4)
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


def test_a_sensor_preset_follows_the_selected_bands():
    # Bands 1, 4, 6, 8 of an 8-band WorldView-3 (coastal, yellow, red edge, NIR2) keep their own
    # Nyquist gains; picking the 4-band preset by count gave blue, green, red and NIR1's. Three
    # bands (5, 3, 2: red, green, blue) had no preset at all.
    from pansharp_cli.physics.kernels import SENSORS, MTFSettings, sigma_from_gain

    wv3 = SENSORS["WV3"].ms_gains[8]
    m = MTFSettings(sensor="WV3").build(4, (1, 4, 6, 8), 8)
    assert m.ms_sigmas(4) == tuple(sigma_from_gain(wv3[b - 1], 4) for b in (1, 4, 6, 8))
    assert m.ms_sigmas(4) != MTF(ratio=4, sensor="WV3").ms_sigmas(4)
    rgb = MTFSettings(sensor="WV3").build(4, (5, 3, 2), 8)
    assert rgb.describe(3)["ms_gains"] == [wv3[4], wv3[2], wv3[1]]
    with pytest.raises(PansharpError, match="presets for"):
        MTF(ratio=4, sensor="WV3").ms_sigmas(3)
