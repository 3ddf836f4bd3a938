"""Tests of pansharp_cli.experiments.inpainting: the mask, the operator, and the library's EI and MC losses
through it (the group and EI code are not tied to pansharpening)."""
from pathlib import Path

import pytest
import torch

from pansharp_cli.errors import PansharpError
from pansharp_cli.transforms.groups import Group, warp
from pansharp_cli.experiments.inpainting import InpaintingPhysics, UNet, load_rgb, random_mask
from pansharp_cli.learn.losses import CompositeLoss, EILoss, LossContext, MCLoss

URBAN = Path(__file__).resolve().parents[2] / "shared" / "data" / "urban100-256"


def test_mask_hides_the_stated_fraction_and_is_seeded():
    m = random_mask(40, 50, 0.7, seed=3)
    assert m.shape == (1, 1, 40, 50) and set(m.unique().tolist()) == {0.0, 1.0}
    assert int((m == 0).sum()) == 1400
    assert torch.equal(m, random_mask(40, 50, 0.7, seed=3)) and not torch.equal(m, random_mask(40, 50, 0.7, seed=4))
    with pytest.raises(PansharpError, match="masked fraction"):
        random_mask(4, 4, 1.0, seed=0)


def test_operator_is_a_projection():
    x = torch.rand(2, 3, 16, 16)
    ph = InpaintingPhysics(random_mask(16, 16, 0.5, 0).expand(2, 1, 16, 16))
    assert torch.equal(ph.A(ph.A(x)), ph.A(x)) and float(ph.A(x)[ph.mask.expand_as(x) == 0].abs().max()) == 0


class Recorder(torch.nn.Module):
    """x̂ = a·y, recording every input it is given."""

    def __init__(self):
        super().__init__()
        self.a, self.seen = torch.nn.Parameter(torch.tensor(1.5)), []

    def forward(self, y):
        self.seen.append(y.detach().clone())
        return self.a * y


def test_ei_measures_the_transformed_image_through_the_same_mask():
    x = torch.rand(1, 3, 32, 32)
    ph = InpaintingPhysics(random_mask(32, 32, 0.7, 1))
    net = Recorder()
    ctx = LossContext(net, ph.A(x), None, ph, torch.Generator().manual_seed(5))
    terms = CompositeLoss([MCLoss(), EILoss(Group("pan-tilt"))])(ctx)
    t = Group("pan-tilt").sample(32, 32, torch.Generator().manual_seed(5))
    x2 = warp(1.5 * ph.A(x), t)
    assert len(net.seen) == 2 and torch.allclose(net.seen[1], ph.mask * x2, atol=1e-6)
    assert torch.allclose(terms["mc"], ((ph.mask * 1.5 * ph.A(x) - ph.A(x)) ** 2).mean())
    assert torch.allclose(terms["ei"], ((1.5 * ph.mask * x2 - x2) ** 2).mean(), atol=1e-6)
    sum(terms.values()).backward()
    assert net.a.grad is not None and float(net.a.grad.abs()) > 0


def test_mc_refuses_noisy_physics():
    ph = InpaintingPhysics(torch.ones(1, 1, 8, 8), noisy=True)
    with pytest.raises(ValueError, match="noiseless"):
        MCLoss()(LossContext(Recorder(), torch.rand(1, 3, 8, 8), None, ph, torch.Generator()))


def test_unet_shapes_and_sizes():
    net = UNet(channels=3, base=4, levels=4)
    y = torch.rand(2, 3, 24, 40)
    out = net(y)
    assert out.shape == y.shape
    out.mean().backward()
    assert all(p.grad is not None for p in net.parameters())
    with pytest.raises(PansharpError, match="divisible by 8"):
        net(torch.rand(1, 3, 20, 24))
    with pytest.raises(PansharpError, match="y"):
        net(torch.rand(1, 4, 24, 24))


def _hidden_error_after_training(group: str | None, steps: int = 60) -> tuple[float, float]:
    torch.manual_seed(0)
    x = torch.nn.functional.interpolate(torch.rand(1, 3, 4, 4), size=(32, 32), mode="bicubic",
                                        align_corners=False).clamp(0, 1)
    ph = InpaintingPhysics(random_mask(32, 32, 0.7, 0))
    net, gen = UNet(3, base=8, levels=3), torch.Generator().manual_seed(0)
    loss = CompositeLoss([MCLoss()] + ([EILoss(Group(group))] if group else []))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    hidden = ph.mask.expand_as(x) == 0

    def error() -> float:
        with torch.no_grad():
            return float(((net(ph.A(x)) - x)[hidden] ** 2).mean())

    before = error()
    for _ in range(steps):
        total = sum(loss(LossContext(net, ph.A(x), None, ph, gen)).values())
        opt.zero_grad()
        total.backward()
        opt.step()
    return before, error()


def test_ei_recovers_hidden_pixels_that_mc_alone_cannot():
    # MC sees only the observed pixels; EI's shifted copies move hidden pixels under the mask's
    # holes (measured: hidden-pixel MSE 0.314 -> 0.058 with shift EI, -> 0.269 with MC alone)
    before, ei = _hidden_error_after_training("shift")
    _, mc = _hidden_error_after_training(None)
    assert ei < 0.5 * mc and mc < before


@pytest.mark.skipif(not URBAN.is_dir(), reason="../shared/data/urban100-256 is not here")
def test_load_rgb_reads_urban100_and_names_a_bad_file(tmp_path):
    img = load_rgb(sorted(URBAN.glob("*.png"))[0])
    assert img.shape == (3, 256, 256) and img.dtype == torch.float32 and 0 <= float(img.min()) < float(img.max()) <= 1
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(PansharpError, match="bad.png: not a readable image"):
        load_rgb(bad)
