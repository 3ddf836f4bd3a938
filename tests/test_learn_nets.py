"""Tests of pansharp_cli.learn.nets (PanNet)."""

import pytest
import torch

from pansharp_cli.learn import nets

from pansharp_cli.physics import resample
from pansharp_cli.errors import ShapeError
from pansharp_cli.learn.nets import PanNet, PanNetConfig


def test_parameter_count_is_about_77k_for_four_bands():
    n = nets.count_parameters(PanNet(PanNetConfig(bands=4)))
    assert n == 76_612  # conv 5→32, 4 × 2 convs 32→32, conv 32→4, with biases
    assert nets.count_parameters(PanNet(PanNetConfig(bands=4, batch_norm=True))) > n


@pytest.mark.parametrize("size", [(64, 64), (96, 128), (40, 36)])
def test_runs_on_any_tile_size_divisible_by_the_ratio(size):
    torch.manual_seed(0)
    net = PanNet(PanNetConfig(bands=3, highpass=nets.highpass_size(size[0])))
    ms = torch.rand(2, 3, size[0] // 4, size[1] // 4)
    out = net(ms, torch.rand(2, 1, *size))
    assert out.shape == (2, 3, *size) and torch.isfinite(out).all()


def test_skip_keeps_intensities():
    # With the last conv zeroed the network is exactly the intensity-preserving upsampler.
    net = PanNet(PanNetConfig(bands=4, highpass=13))
    torch.nn.init.zeros_(net.tail.weight)
    torch.nn.init.zeros_(net.tail.bias)
    ms = torch.full((1, 4, 16, 16), 0.4)
    out = net(ms, torch.rand(1, 1, 64, 64))
    assert torch.allclose(out, resample.upsample(ms, 4), atol=1e-6)
    assert torch.allclose(out.mean(), torch.tensor(0.4), atol=1e-6)


def test_highpass_size_scales_with_the_tile():
    assert nets.highpass_size(1024) == 51 and nets.highpass_size(256) == 13
    assert PanNetConfig(highpass=51).highpass_lr == 13
    with pytest.raises(Exception, match="odd"):
        PanNetConfig(highpass=12)


def test_wrong_band_count_is_a_shape_error():
    with pytest.raises(ShapeError):
        PanNet(PanNetConfig(bands=4, highpass=13))(torch.rand(1, 3, 16, 16), torch.rand(1, 1, 64, 64))


def test_multiplicative_detail_scales_each_band_and_stays_positive():
    # detail="mul": x̂ = up(ms)·exp(g): a band's detail is proportional to its own level, so a
    # dark band never crosses 0 (the additive PanNet clipped 13-20 % of an 8-band WorldView-2
    # scene's values to 0): the sign is that of the upsampled MS; at g = 0 it is that MS.
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.physics.resample import upsample

    torch.manual_seed(0)
    net = PanNet(PanNetConfig(bands=3, ratio=2, highpass=5, detail="mul"))
    ms, pan = torch.rand(1, 3, 16, 16) * 0.1, torch.rand(1, 1, 32, 32)
    with torch.no_grad():
        out, up = net(ms, pan), upsample(ms, 2, "bicubic", size=(32, 32))
        assert out.shape == (1, 3, 32, 32) and torch.equal(torch.sign(out), torch.sign(up))
        for p in net.tail.parameters():
            p.zero_()
        torch.testing.assert_close(net(ms, pan), up)
    with pytest.raises(Exception, match="detail mode"):
        PanNetConfig(detail="sub")


@pytest.mark.parametrize("detail", ["add", "mul"])
@pytest.mark.parametrize("core", [(slice(12, 52), slice(8, 40)),  # inside, with room for the convs
                                  (slice(0, 20), slice(44, 64)),  # at the input's own corner
                                  (slice(3, 61), slice(0, 64))])  # a halo narrower than the convs'
def test_core_equals_the_whole_output_cropped(detail, core):
    # forward(..., core) runs the convolutions on the core plus their receptive field only:
    # where that field leaves the input, zero padding is what the whole input had as well.
    torch.manual_seed(1)
    net = PanNet(PanNetConfig(bands=3, highpass=13, detail=detail)).eval()
    for p in net.parameters():  # weights large enough that a wrong halo shows
        p.data.normal_(0, 0.3)
    ms, pan = torch.rand(2, 3, 16, 16), torch.rand(2, 1, 64, 64)
    with torch.no_grad():
        whole, part = net(ms, pan), net(ms, pan, core)
    assert part.shape == (2, 3, core[0].stop - core[0].start, core[1].stop - core[1].start)
    torch.testing.assert_close(part, whole[..., core[0], core[1]], rtol=1e-5, atol=1e-5)


def test_a_core_without_the_convolutions_halo_would_differ():
    # The check above can fail: the same core with the trunk cut at the core itself differs.
    torch.manual_seed(1)
    net = PanNet(PanNetConfig(bands=3, highpass=13)).eval()
    for p in net.parameters():
        p.data.normal_(0, 0.3)
    ms, pan = torch.rand(1, 3, 16, 16), torch.rand(1, 1, 64, 64)
    net.conv_halo = lambda: 0
    with torch.no_grad():
        whole, part = net(ms, pan), net(ms, pan, (slice(12, 52), slice(8, 40)))
    assert (part - whole[..., 12:52, 8:40]).abs().max() > 1e-3
