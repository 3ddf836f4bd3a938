"""Tests of pansharp_cli.learn.losses and pansharp_cli.learn.competitors."""

import pytest
import torch
import torch.nn as nn
from torch.func import functional_call

from pansharp_cli.learn import competitors, losses

from pansharp_cli.physics import operators as physics, kernels, spectral
from pansharp_cli.errors import PansharpError
from pansharp_cli.transforms.groups import Group
from pansharp_cli.learn.losses import LossContext, TrainPhysics
from pansharp_cli.learn.objectives import LOSSES, build_loss
from pansharp_cli.learn.nets import box_highpass
from pansharp_cli.physics.resample import upsample

C, R, H = 3, 4, 64


class Tiny(nn.Module):
    """x̂ = a·up(ms) + b·hp(pan) + c per band: smooth in its 3C parameters."""

    def __init__(self):
        super().__init__()
        self.a = nn.Parameter(torch.ones(C, dtype=torch.float64))
        self.b = nn.Parameter(torch.full((C,), 0.5, dtype=torch.float64))
        self.c = nn.Parameter(torch.zeros(C, dtype=torch.float64))

    def forward(self, ms, pan):
        up = upsample(ms, R, size=tuple(pan.shape[-2:]))
        v = lambda t: t.view(1, -1, 1, 1)  # noqa: E731
        return v(self.a) * up + v(self.b) * box_highpass(pan, 5) + v(self.c)


def _data(seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = torch.nn.functional.interpolate(torch.rand(1, C, H // 8, H // 8, generator=g, dtype=dtype), size=(H, H),
                                        mode="bicubic", align_corners=False).clamp(0.02, 1)
    kernel = kernels.gaussian_kernel((0.5,) * C).to(dtype)
    ms = physics.a_sr(x, kernel, R)
    pan = spectral.apply_srf(x, spectral.srf_average(C))
    return x, ms, pan, kernel


def _physics(kernel, gain=0.0, dtype=torch.float64):
    return TrainPhysics(R, kernel, kernel[:1], spectral.srf_average(C).to(dtype), "reflect", gain, gain > 0)


LOSS_CASES = [("gdd", 0.0), ("gdd", 0.02), ("mc", 0.0), ("spectral", 0.0), ("spectral", 0.02), ("zpnn", 0.0),
              ("ssq", 0.0), ("pangan", 0.0),
              ("wald", 0.0), ("supervised", 0.0)]


def _noisy(ms, pan, gain):
    if not gain:
        return ms, pan
    return (physics.poisson_noise(ms, gain, torch.Generator().manual_seed(1)),
            physics.poisson_noise(pan, gain, torch.Generator().manual_seed(2)))


@pytest.mark.parametrize("name,gain", LOSS_CASES)
def test_gradcheck_every_loss_in_float64(name, gain):
    x, ms, pan, kernel = _data()
    ms, pan = _noisy(ms, pan, gain)
    loss = build_loss(name, None, bands=C).double()
    tiny = Tiny()
    phys = _physics(kernel, gain)

    def objective(a, b, c):
        net = lambda m, p: functional_call(tiny, {"a": a, "b": b, "c": c}, (m, p))  # noqa: E731
        ctx = LossContext(net, ms, pan, phys, torch.Generator().manual_seed(7), ref=x)
        return sum(loss(ctx).values())

    params = tuple(p.detach().clone().requires_grad_(True) for p in (tiny.a, tiny.b, tiny.c))
    assert torch.autograd.gradcheck(objective, params, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


@pytest.mark.parametrize("group,gain", [("perspective", 0.0), ("pan-tilt", 0.02), ("homography", 0.0)])
def test_gradcheck_ei_with_its_target_held_fixed(group, gain):
    # The EI target T_g x̂ is computed without gradient, so the loss's gradient is the
    # semi-gradient: finite differences must hold the target at the base point, as here.
    x, ms, pan, kernel = _data()
    ms, pan = _noisy(ms, pan, gain)
    tiny, ei, phys = Tiny(), losses.EILoss(Group(group)), _physics(kernel, gain)
    with torch.no_grad():
        x0 = tiny(ms, pan)

    def objective(a, b, c):
        net = lambda m, p: functional_call(tiny, {"a": a, "b": b, "c": c}, (m, p))  # noqa: E731
        ctx = LossContext(net, ms, pan, phys, torch.Generator().manual_seed(7))
        ctx.x_hat = x0  # the detached target's base point
        return ei(ctx)["ei"]

    params = tuple(p.detach().clone().requires_grad_(True) for p in (tiny.a, tiny.b, tiny.c))
    assert torch.autograd.gradcheck(objective, params, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


class _Aux(nn.Module):
    def __init__(self, loss):
        super().__init__()
        self.loss = loss

    def forward(self, ctx):
        return self.loss.aux_loss(ctx)


def test_gradcheck_pangan_discriminator_objective():
    x, ms, pan, kernel = _data()
    aux = _Aux(competitors.PanGanLoss(bands=C).double())
    ctx = LossContext(Tiny(), ms, pan, _physics(kernel), torch.Generator().manual_seed(0))
    names = ("loss.d_spectral.6.bias", "loss.d_spatial.6.bias")
    params = tuple(dict(aux.named_parameters())[n].detach().clone().requires_grad_(True) for n in names)

    def objective(b1, b2):
        return functional_call(aux, dict(zip(names, (b1, b2), strict=True)), (ctx,))
    assert torch.autograd.gradcheck(objective, params, fast_mode=True)


def test_sure_poisson_is_unbiased():
    # Known clean measurements z, 400 Poisson draws y = γ·Poisson(z/γ) (γ = 0.02, the paper's):
    # the mean of SURE must match the mean of the true error mean((h(y) − z)²) within 4 standard
    # errors of their per-draw difference (plus 0.5 % for SURE's first-order approximation).
    # Measured when written: SURE 0.013848, true 0.013849, difference −1.2e-6, s.e. 3.3e-5.
    x, z_ms, z_pan, kernel = _data(seed=3)
    gain, draws = 0.02, 400
    tiny, phys = Tiny(), _physics(kernel, gain)
    g = torch.Generator().manual_seed(11)
    sure, true = [], []
    with torch.no_grad():
        for _ in range(draws):
            ms, pan = physics.poisson_noise(z_ms, gain, g), physics.poisson_noise(z_pan, gain, g)
            ctx = LossContext(tiny, ms, pan, phys, g)
            terms = losses.GDDLoss()(ctx)
            x_hat = tiny(ms, pan)
            sure.append(terms["sure_ms"] + terms["sure_pan"])
            true.append(((phys.A(x_hat) - z_ms) ** 2).mean() + ((phys.R(x_hat) - z_pan) ** 2).mean())
    sure, true = torch.stack(sure), torch.stack(true)
    diff = sure - true
    se = diff.std() / draws**0.5
    assert abs(diff.mean()) < 4 * se + 0.005 * true.mean(), (sure.mean(), true.mean(), se)
    # and the plain MSE to the noisy data is biased by about γ·mean(y): SURE removes that
    naive = true.mean() + gain * (z_ms.mean() + z_pan.mean())
    assert abs(sure.mean() - true.mean()) < 0.1 * abs(naive - true.mean())


def test_mc_terms_vanish_at_the_truth():
    x, ms, pan, kernel = _data()
    ctx = LossContext(lambda m, p: x, ms, pan, _physics(kernel), torch.Generator())
    terms = losses.GDDLoss()(ctx)
    assert terms["spectral"] < 1e-20 and terms["structural_tv"] < 1e-20


def test_ei_target_has_no_gradient_and_uses_the_measured_pan():
    x, ms, pan, kernel = _data()
    tiny = Tiny()
    ei = losses.EILoss(Group("shift"))
    ctx = LossContext(tiny, ms, pan, _physics(kernel), torch.Generator().manual_seed(0))
    x_hat = ctx.x_hat
    out = ei(ctx)["ei"]
    grads = torch.autograd.grad(out, [x_hat, tiny.a], allow_unused=True)
    assert grads[0] is None and grads[1] is not None  # target detached; flows into f(y') only


def test_registry_and_reference_requirement():
    assert set(LOSSES) == {"gdd", "zpnn", "ssq", "pangan", "wald", "supervised", "mc", "spectral"}
    assert build_loss("supervised", None).needs_reference and not build_loss("gdd", "pan-tilt").needs_reference
    with pytest.raises(PansharpError, match="unknown loss"):
        build_loss("l2", None)
    x, ms, pan, kernel = _data()
    ctx = LossContext(Tiny(), ms, pan, _physics(kernel), torch.Generator())
    with pytest.raises(PansharpError, match="needs reference"):
        build_loss("supervised", None).double()(ctx)


def test_band_balance_is_zero_for_one_shared_modulation_and_has_exact_gradients():
    # x̂ = up(ms)·m with one m for every band keeps each spectrum parallel to the MS: no penalty.
    from pansharp_cli.learn.losses import BandBalanceLoss
    from pansharp_cli.physics.resample import upsample

    class Shared(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, ms, pan):
            return upsample(ms, 2, "bicubic", size=tuple(pan.shape[-2:])) * self.m

    torch.manual_seed(0)
    ms = torch.rand(1, 3, 8, 8, dtype=torch.float64) + 0.5
    pan = torch.rand(1, 1, 16, 16, dtype=torch.float64)
    phys = TrainPhysics(2, torch.ones(3, 1, 1), torch.ones(1, 1, 1), torch.full((3,), 1 / 3))
    m = 1 + 0.2 * torch.rand(1, 1, 16, 16, dtype=torch.float64)
    term = BandBalanceLoss(0.5)(LossContext(Shared(m), ms, pan, phys, torch.Generator()))["balance"]
    assert float(term) < 1e-20
    m3 = (1 + 0.2 * torch.rand(1, 3, 16, 16, dtype=torch.float64)).requires_grad_()
    f = lambda m_: BandBalanceLoss(0.5)(LossContext(Shared(m_), ms, pan, phys, torch.Generator()))["balance"]  # noqa: E731
    assert float(f(m3)) > 0
    assert torch.autograd.gradcheck(f, (m3,))


def test_spectral_loss_has_no_structural_term():
    x, ms, pan, kernel = _data()
    for gain, names in ((0.0, {"spectral"}), (0.02, {"sure_ms"})):
        ctx = LossContext(Tiny(), ms, pan, _physics(kernel, gain), torch.Generator().manual_seed(0))
        terms = build_loss("spectral", None).double()(ctx)
        assert set(terms) == names
        full = build_loss("mc", None).double()(LossContext(Tiny(), ms, pan, _physics(kernel, gain),
                                                           torch.Generator().manual_seed(0)))
        first = "spectral" if gain == 0 else "sure_ms"
        assert torch.allclose(terms[first], full[first])  # the same spectral term as mc's


def test_masked_terms_ignore_the_fillers_at_invalid_pixels():
    from pansharp_cli.learn.losses import mse, tv

    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(1, 3, 8, 8, generator=g), torch.rand(1, 3, 8, 8, generator=g)
    w = torch.ones(1, 1, 8, 8)
    w[..., 2, 5] = 0
    assert torch.allclose(mse(a, b, torch.ones(1, 1, 8, 8)), mse(a, b))
    assert torch.allclose(tv(a - b, torch.ones(1, 1, 8, 8)), tv(a - b))
    a2 = a.clone()
    a2[..., 2, 5] += 100.0  # a filler's value changes nothing where it is masked
    assert torch.allclose(mse(a2, b, w), mse(a, b, w)) and torch.allclose(tv(a2 - b, w), tv(a - b, w))
    assert not torch.allclose(mse(a2, b), mse(a, b))


def test_the_physics_on_an_ms_grid_off_the_center_is_a_sr_on_and_the_network_is_told_its_phase():
    """issue 32: an MS read on its own grid trains (``--adapt``) with ``A`` and the pan's
    degradation at the grid's phase (shifted kernels: :func:`operators.a_sr_on`), and the network
    called with that phase (:func:`tiles.tiles_context`), whose upsampler then sits on the MS's
    pixels; at the center phase the physics is the plain one."""
    from pansharp_cli.learn.nets import PanNet, PanNetConfig
    from pansharp_cli.learn.tiles import tiles_context
    from pansharp_cli.tiling.grid import Grid

    mtf = kernels.MTF(ratio=4, sensor="QB")
    srf = torch.full((4,), 0.25)
    x, pan = torch.rand(2, 4, 64, 64), torch.rand(2, 1, 64, 64)
    g = Grid(4, (1.5, 0.7))
    ph = TrainPhysics.on_grid(mtf, 4, srf, g)
    assert ph.phase == (1.5, 0.7)
    assert torch.allclose(ph.A(x), physics.a_sr_on(x, mtf.ms_sigmas(4), g), atol=1e-6)
    assert torch.allclose(ph.degrade_pan(pan), physics.a_sr_on(pan, (mtf.pan_sigma(),), g), atol=1e-6)
    center = TrainPhysics.on_grid(mtf, 4, srf, Grid(4))
    assert center.grid is None and torch.equal(center.A(x), physics.a_sr(x, mtf.ms_kernel(4), 4))
    torch.manual_seed(0)
    net = PanNet(PanNetConfig(bands=4, highpass=9)).eval()
    tile = {"ms": torch.rand(4, 16, 16), "pan": torch.rand(1, 64, 64)}
    with torch.no_grad():
        ctx = tiles_context(net, [tile], ph, torch.Generator(), torch.Generator(), torch.device("cpu"))
        told = net(tile["ms"][None], tile["pan"][None], phase=(1.5, 0.7))
        assert torch.equal(ctx.x_hat, told)
        assert not torch.allclose(told, net(tile["ms"][None], tile["pan"][None]), atol=1e-4)
        plain = tiles_context(net, [tile], center, torch.Generator(), torch.Generator(), torch.device("cpu"))
        assert torch.equal(plain.x_hat, net(tile["ms"][None], tile["pan"][None]))
