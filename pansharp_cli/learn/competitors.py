"""Competitor losses of the paper's Table 3, on the same backbone and signature as
:mod:`learn.losses` (``forward(ctx) -> {name: scalar}``). Our implementations after the cited papers;
weights and window sizes not fixed by ``SPEC.md`` are our choices and are stated here.

* Z-PNN (Ciotola et al. 2022): L1 spectral MC ``mean|A x̂ − y_ms|`` + local-correlation
  structural loss ``mean(1 − min(ρ_w(x̂_c, P), ρ_max,c))``, ρ over ``r×r`` windows,
  ``ρ_max`` the correlation of the upsampled MS with the upsampled degraded pan (no gradient).
* SSQ (Luo et al. 2020): ``(MSE + 1 − SSIM)(k * x̂, up(y_ms)) + (MSE + 1 − SSIM)(R x̂, P)
  + 1 − QNR(x̂)``, with the paper's SSIM-based QNR (differentiable, computed in the data dtype).
* PanGan (Ma et al. 2020): MSE MC ``‖A x̂ − y_ms‖²`` + MSE of Laplacian responses
  ``‖∇²(R x̂) − ∇²P‖²`` + 0.01 × LSGAN generator terms against two patch discriminators: spectral
  (``x̂`` vs ``up(y_ms)``) and spatial (``R x̂`` vs ``P``). The discriminators are trained by
  :meth:`PanGanLoss.aux_loss` (``(D(real) − 1)² + D(fake)²``) with their own optimiser.
* Wald's protocol: inputs degraded once more by ``A`` (MS at r², pan by its MTF at r), target
  the observed MS: ``‖f(A y_ms, A_pan y_pan) − y_ms‖²``.
* Supervised (oracle): ``‖x̂ − x_ref‖²``, only where a reference exists.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..metrics import indices as metrics
from ..physics import operators as physics
from ..errors import PansharpError
from .losses import Loss, LossContext, mse
from ..physics.resample import upsample

PANGAN_ADV_WEIGHT = 0.01
LAPLACIAN = torch.tensor([[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]])


def local_correlation(a: torch.Tensor, b: torch.Tensor, window: int, eps: float = 1e-8) -> torch.Tensor:
    """Correlation coefficient over every ``window×window`` box ("valid" positions).

    ``a``: ``(B, C, H, W)``; ``b``: ``(B, 1 | C, H, W)`` → ``(B, C, H−w+1, W−w+1)``.
    """
    mean = lambda z: F.avg_pool2d(z, window, stride=1)  # noqa: E731
    ma, mb = mean(a), mean(b)
    cov = mean(a * b) - ma * mb
    va, vb = mean(a * a) - ma * ma, mean(b * b) - mb * mb
    return cov / torch.sqrt(va.clamp_min(0) * vb.clamp_min(0) + eps)


class ZPNNLoss(Loss):
    def __init__(self, structural_weight: float = 1.0):
        super().__init__()
        self.beta = structural_weight

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        ph, x, r = ctx.physics, ctx.x_hat, ctx.physics.ratio
        size = tuple(ctx.pan.shape[-2:])
        with torch.no_grad():
            rho_max = local_correlation(upsample(ctx.ms, r, size=size),
                                        upsample(ph.degrade_pan(ctx.pan), r, size=size), r)
        rho = local_correlation(x, ctx.pan, r)
        return {"zpnn_spectral": (ph.A(x) - ctx.ms).abs().mean(),
                "zpnn_structural": self.beta * (1 - torch.minimum(rho, rho_max)).mean()}


def _ssim_bands(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean SSIM over bands of two ``(B, C, H, W)`` images, in their dtype, differentiable."""
    c = a.shape[1]
    return metrics.ssim_pairs(torch.cat([a, b], 1), [(i, c + i) for i in range(c)], dtype=None).mean()


class SSQLoss(Loss):
    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        ph, x = ctx.physics, ctx.x_hat
        up = upsample(ctx.ms, ph.ratio, size=tuple(ctx.pan.shape[-2:]))
        blurred = physics.blur(x, ph.ms_kernel, ph.padding)
        synth = ph.R(x)
        d_l = metrics.d_lambda_paper(x, ctx.ms, dtype=None)
        d_s = metrics.d_s_paper(x, ctx.ms, ctx.pan, ph.degrade_pan(ctx.pan), dtype=None)
        return {"ssq_spectral": mse(blurred, up) + 1 - _ssim_bands(blurred, up),
                "ssq_structural": mse(synth, ctx.pan) + 1 - _ssim_bands(synth, ctx.pan),
                "ssq_qnr": 1 - metrics.qnr_paper(d_l, d_s).mean()}


def _discriminator(bands: int) -> nn.Module:
    """A small LSGAN patch discriminator (no sigmoid)."""
    return nn.Sequential(
        nn.Conv2d(bands, 16, 3, stride=2, padding=1), nn.LeakyReLU(0.2),
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.LeakyReLU(0.2),
        nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.LeakyReLU(0.2),
        nn.Conv2d(64, 1, 3, padding=1))


def laplacian(z: torch.Tensor) -> torch.Tensor:
    """4-neighbour Laplacian with reflect padding, ``(B, 1, H, W)``."""
    k = LAPLACIAN.to(z.dtype).to(z.device)[None, None]
    return F.conv2d(F.pad(z, (1, 1, 1, 1), mode="reflect"), k)


class PanGanLoss(Loss):
    def __init__(self, bands: int = 4, adversarial_weight: float = PANGAN_ADV_WEIGHT):
        super().__init__()
        self.d_spectral, self.d_spatial = _discriminator(bands), _discriminator(1)
        self.adv = adversarial_weight

    def _reals(self, ctx: LossContext) -> tuple[torch.Tensor, torch.Tensor]:
        return upsample(ctx.ms, ctx.physics.ratio, size=tuple(ctx.pan.shape[-2:])), ctx.pan

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        ph, x = ctx.physics, ctx.x_hat
        synth = ph.R(x)
        adv = ((self.d_spectral(x) - 1) ** 2).mean() + ((self.d_spatial(synth) - 1) ** 2).mean()
        return {"pangan_mc": mse(ph.A(x), ctx.ms),
                "pangan_laplacian": mse(laplacian(synth), laplacian(ctx.pan)),
                "pangan_adv": self.adv * adv}

    def aux_loss(self, ctx: LossContext) -> torch.Tensor:
        """LSGAN discriminator loss on the current step's (detached) output."""
        x = ctx.x_hat.detach()
        real_ms, real_pan = self._reals(ctx)
        d = lambda net, real, fake: ((net(real) - 1) ** 2).mean() + (net(fake) ** 2).mean()  # noqa: E731
        return d(self.d_spectral, real_ms, x) + d(self.d_spatial, real_pan, ctx.physics.R(x))


class WaldLoss(Loss):
    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        ph = ctx.physics
        out = ctx.net(ph.A(ctx.ms), ph.degrade_pan(ctx.pan))
        return {"wald": mse(out, ctx.ms)}


class SupervisedLoss(Loss):
    needs_reference = True

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        if ctx.ref is None:
            raise PansharpError("the supervised loss needs reference tiles (a prepare folder in simulate mode)")
        return {"supervised": mse(ctx.x_hat, ctx.ref)}
