"""Tests of the resampling conventions in pansharp_cli.physics.resample."""

import pytest
import torch

from pansharp_cli.physics import operators as physics, resample


@pytest.mark.parametrize("mode", resample.UPSAMPLE_MODES)
@pytest.mark.parametrize("ratio", [2, 4])
def test_upsample_passes_through_lr_samples_at_index_zero_phase(mode, ratio):
    g = torch.Generator().manual_seed(0)
    ms = torch.rand(2, 3, 7, 5, generator=g, dtype=torch.float64)
    up = resample.upsample(ms, ratio, mode)
    assert up.shape == (2, 3, 7 * ratio, 5 * ratio)
    assert torch.allclose(up[..., ::ratio, ::ratio], ms, atol=1e-12)


def test_upsample_then_decimate_is_identity():
    ms = torch.rand(1, 4, 9, 9, dtype=torch.float64)
    assert torch.allclose(physics.decimate(resample.upsample(ms, 4), 4), ms, atol=1e-12)


@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
def test_upsample_reproduces_linear_ramps_in_the_interior(mode):
    # Both kernels are exact on linear functions: HR pixel j must get LR position j/r.
    lr = torch.arange(10, dtype=torch.float64).expand(1, 1, 10, 10).clone()
    up = resample.upsample(lr, 4, mode)
    j = torch.arange(40, dtype=torch.float64)
    assert torch.allclose(up[0, 0, 5, 4:32], j[4:32] / 4, atol=1e-12)


def test_upsample_preserves_mean_intensity():
    lr = torch.full((1, 2, 8, 8), 0.6)
    assert torch.allclose(resample.upsample(lr, 4), lr.new_full((1, 2, 32, 32), 0.6), atol=1e-6)


def test_upsample_crops_to_requested_size():
    up = resample.upsample(torch.rand(1, 1, 5, 5), 4, size=(18, 17))
    assert up.shape == (1, 1, 18, 17)


def test_nearest_rounds_half_up():
    lr = torch.tensor([[[[0.0, 1.0, 2.0]]]]).expand(1, 1, 3, 3)
    up = resample.upsample(lr, 4, "nearest")
    assert up[0, 0, 0, :8].tolist() == [0, 0, 1, 1, 1, 1, 2, 2]


def test_resize_keeps_constants_and_edges():
    x = torch.full((1, 4, 90, 90), 0.25)
    assert torch.allclose(resample.resize(x, (32, 32)), torch.full((1, 4, 32, 32), 0.25), atol=1e-6)
    assert resample.resize(x, (90, 90)) is not x
