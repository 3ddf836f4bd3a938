"""Training losses of perspective-EI (``SPEC.md`` §3), one signature for all.

Every loss is an ``nn.Module`` whose ``forward(ctx)`` takes a :class:`LossContext` and returns
a dict of named scalar terms (already weighted); the training objective is their sum.
``ctx.x_hat = f_θ(y)`` is computed once, lazily, and shared by the terms.

Shapes: ``ms`` ``(B, C, h, w)`` (the measured LR-MS), ``pan`` ``(B, 1, H, W)``, ``x_hat``
``(B, C, H, W)``; [0, 1] units. All MSEs are means over elements.

* spectral MC: ``‖A_SR x̂ − y_ms‖²``;
* structural MC (GDD, Uezato 2020): ``tv(y_pan − R_pan x̂)``, tv = mean squared finite
  difference, horizontal plus vertical (the authors' tv);
* SURE for Poisson noise (Chen et al. 2022), per measurement ``y`` with operator ``h``:
  ``‖h(y) − y‖² − γ·mean(y) + (2/τ)·mean(b ⊙ γy ⊙ (h(y + τb) − h(y)))``, ±1 probe ``b``,
  τ = 0.01; one joint probe over (``y_ms``, ``y_pan``) serves both terms (cross terms vanish in
  expectation);
* EI: ``x' = T_g x̂`` and ``T_g y_pan`` without gradient; ``y' = (η(A_SR x'), T_g y_pan)`` (η
  only when the data are noisy); ``‖f_θ(y') − x'‖²``.

Competitor losses live in :mod:`learn.competitors` (which imports this module, never the reverse);
:func:`objectives.build_loss` assembles any of them with EI.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..physics import operators as physics, spectral
from ..tiling.grid import Grid
from ..transforms.groups import Group, warp

SURE_TAU = 0.01


@dataclass
class TrainPhysics:
    """The known forward model during training: MTF kernels, ratio, SRF and noise.

    ``srf`` is a ``(C,)`` tensor (``average``/``fixed``/``regress``) or an ``nn.Parameter``
    (``joint``, learned with the network). ``grid`` is the MS's LR grid (:mod:`tiling.grid`;
    None: the center grid); off it, the kernels are the Gaussians shifted by the phase's
    fraction (:meth:`on_grid` builds them) and ``A`` samples at the grid's whole-pixel centres.
    ``base``: the scene's base for a network on a classical base (:class:`methods.glp.HPMBase`; None: the
    interpolated MS, no argument), passed to the network at every call (:class:`LossContext`).
    """

    ratio: int
    ms_kernel: torch.Tensor  # (C, k, k)
    pan_kernel: torch.Tensor  # (1, k, k)
    srf: torch.Tensor
    padding: str = "reflect"
    gain: float = 0.0
    noisy: bool = False
    grid: Grid | None = None
    base: Callable[..., torch.Tensor] | None = None

    @staticmethod
    def on_grid(mtf, bands: int, srf: torch.Tensor, grid: Grid, gain: float = 0.0, noisy: bool = False) -> TrainPhysics:
        """The physics of an MTF (:class:`kernels.MTF`) on ``grid``: its Gaussians shifted by the
        phase's fraction (:meth:`kernels.MTF.ms_kernel`), so ``A`` is :func:`operators.a_sr_on`; on
        the center grid, the plain physics."""
        return TrainPhysics(grid.ratio, mtf.ms_kernel(bands, grid), mtf.pan_kernel(grid), srf, mtf.padding, gain, noisy,
                            grid if any(grid.phase) else None)

    def to(self, device: torch.device | str, dtype: torch.dtype = torch.float32) -> TrainPhysics:
        srf = self.srf if isinstance(self.srf, nn.Parameter) else self.srf.to(device, dtype)
        return TrainPhysics(self.ratio, self.ms_kernel.to(device, dtype), self.pan_kernel.to(device, dtype),
                            srf, self.padding, self.gain, self.noisy, self.grid, self.base)

    @property
    def phase(self) -> tuple[float, float]:
        """The MS grid's phase, pan pixels (``(0, 0)``: the center grid)."""
        return self.grid.phase if self.grid is not None else (0.0, 0.0)

    def degrade(self, x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
        """``x`` blurred by ``kernel`` (one of this physics' kernels, in any dtype) and sampled at the
        MS grid's centres: ``(B, C, H, W)`` → ``(B, C, h, w)``."""
        if self.grid is None:
            return physics.a_sr(x, kernel, self.ratio, self.padding)
        return self.grid.sample_centres(physics.blur(x, kernel, self.padding))

    def A(self, x: torch.Tensor) -> torch.Tensor:
        """``A_SR``: ``(B, C, H, W)`` → ``(B, C, h, w)``."""
        return self.degrade(x, self.ms_kernel)

    def R(self, x: torch.Tensor) -> torch.Tensor:
        """``R_pan``: ``(B, C, H, W)`` → ``(B, 1, H, W)``."""
        return spectral.apply_srf(x, self.srf)

    def degrade_pan(self, pan: torch.Tensor) -> torch.Tensor:
        """The pan through its own MTF and decimation: ``(B, 1, H, W)`` → ``(B, 1, h, w)``."""
        return self.degrade(pan, self.pan_kernel)

    def noise(self, y: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """η: Poisson noise of the data's gain when the data are noisy, else identity."""
        return physics.poisson_noise(y, self.gain, generator) if self.noisy and self.gain > 0 else y

    def transformed_measurements(self, x2: torch.Tensor, y: tuple[torch.Tensor, ...], t: torch.Tensor,
                                 generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """The measurements of ``x2 = T_g x̂`` for EI: ``(η(A_SR x2), T_g y_pan)``. The pan is
        warped, not simulated: its spectral response is not known."""
        return self.noise(self.A(x2), generator), warp(y[1], t)


class LossContext:
    """One training step's inputs: the network, the batch, the physics and the generators.

    The measurements are ``y = (ms, pan)`` for pansharpening, or ``(ms,)`` alone when ``pan``
    is None (an operator with one measurement, such as :class:`inpainting.InpaintingPhysics`,
    whose ``ms`` is the masked image); the network is called as ``net(*y)``. ``gen`` (CPU)
    draws transform parameters; ``dev_gen`` (on the data's device) draws noise and SURE
    probes. ``x_hat`` is computed on first use. Physics on a grid off the center phase
    (:attr:`TrainPhysics.grid`) has the network called with that phase, and physics with a ``base``
    with that base. ``ms_valid`` ``(B, 1, h, w)`` and ``pan_valid``
    ``(B, 1, H, W)`` (float, 1 valid / 0 not; None: all valid) mask the measurement-consistency
    terms where the inputs had nodata (their values there are fillers).
    """

    def __init__(self, net, ms: torch.Tensor, pan: torch.Tensor | None, phys,
                 gen: torch.Generator, dev_gen: torch.Generator | None = None, ref: torch.Tensor | None = None,
                 ms_valid: torch.Tensor | None = None, pan_valid: torch.Tensor | None = None):
        phase = getattr(phys, "phase", (0.0, 0.0))
        base = getattr(phys, "base", None)
        told = ({"phase": phase} if any(phase) else {}) | ({"base": base} if base is not None else {})
        if told:  # an MS grid off the center phase (the upsampler sits there) and/or the scene's base
            inner = net

            def net(*args, **kw):  # noqa: F811 (the same network, told the grid's phase and the base)
                return inner(*args, **told, **kw)
        self.net, self.ms, self.pan, self.physics, self.ref = net, ms, pan, phys, ref
        self.ms_valid, self.pan_valid = ms_valid, pan_valid
        self.y: tuple[torch.Tensor, ...] = (ms,) if pan is None else (ms, pan)
        self.gen = gen
        self.dev_gen = dev_gen if dev_gen is not None else gen

    @cached_property
    def x_hat(self) -> torch.Tensor:
        return self.net(*self.y)


def wmean(t: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of ``t (B, C, H, W)``; with weights ``w (B, 1, H, W)`` the weighted mean over
    pixels and channels (each channel of a pixel weighted by ``w``)."""
    if w is None:
        return t.mean()
    return (t * w).sum() / (w.sum() * t.shape[1]).clamp_min(1e-12)


def mse(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error; with ``w`` (:func:`wmean`) only where ``w`` > 0."""
    return F.mse_loss(a, b) if w is None else wmean((a - b) ** 2, w)


def tv(z: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared finite difference, horizontal plus vertical (the authors' tv); with ``w``,
    a difference counts only where both of its pixels are valid."""
    dx, dy = (z[..., :, 1:] - z[..., :, :-1]) ** 2, (z[..., 1:, :] - z[..., :-1, :]) ** 2
    if w is None:
        return dx.mean() + dy.mean()
    return wmean(dx, w[..., :, 1:] * w[..., :, :-1]) + wmean(dy, w[..., 1:, :] * w[..., :-1, :])


def sure_poisson(h_y: torch.Tensor, h_yb: torch.Tensor, y: torch.Tensor, b: torch.Tensor,
                 gain: float, tau: float = SURE_TAU, w: torch.Tensor | None = None) -> torch.Tensor:
    """SURE for ``y = γ·Poisson(z/γ)``: an unbiased estimate of ``mean((h(y) − z)²)`` (to first
    order in γ), from ``h_y = h(y)`` and ``h_yb = h(y + τb)``; ``w`` masks pixels (:func:`wmean`)."""
    return mse(h_y, y, w) - gain * wmean(y, w) + (2.0 / tau) * wmean(b * gain * y * (h_yb - h_y), w)


def rademacher(like: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    return torch.randint(0, 2, like.shape, generator=generator, device=like.device).to(like.dtype) * 2 - 1


class Loss(nn.Module):
    """Base class: ``forward(ctx) -> {name: scalar}``. ``needs_reference`` for oracle losses."""

    needs_reference = False

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def aux_loss(self, ctx: LossContext) -> torch.Tensor | None:
        """The objective of the loss's own networks (PanGan's discriminators), minimised by the
        trainer with a separate optimiser over ``self.parameters()``; None when there are none."""
        return None


class GDDLoss(Loss):
    """Spectral MSE + a structural term against the pan: TV (GDD), MSE, or none (the spectral
    term alone, the ablation's "none"); with noise they become SURE (none: the MS term alone)."""

    def __init__(self, structural: str = "tv", tau: float = SURE_TAU):
        super().__init__()
        if structural not in ("tv", "mse", "none"):
            raise ValueError(structural)
        self.structural, self.tau = structural, tau

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        ph, x = ctx.physics, ctx.x_hat
        if ph.noisy and ph.gain > 0:
            b_ms, b_pan = rademacher(ctx.ms, ctx.dev_gen), rademacher(ctx.pan, ctx.dev_gen)
            x_b = ctx.net(ctx.ms + self.tau * b_ms, ctx.pan + self.tau * b_pan)
            terms = {"sure_ms": sure_poisson(ph.A(x), ph.A(x_b), ctx.ms, b_ms, ph.gain, self.tau, ctx.ms_valid)}
            if self.structural != "none":
                terms["sure_pan"] = sure_poisson(ph.R(x), ph.R(x_b), ctx.pan, b_pan, ph.gain, self.tau,
                                                 ctx.pan_valid)
            return terms
        spectral = mse(ph.A(x), ctx.ms, ctx.ms_valid)
        if self.structural == "none":
            return {"spectral": spectral}
        if self.structural == "tv":
            return {"spectral": spectral, "structural_tv": tv(ctx.pan - ph.R(x), ctx.pan_valid)}
        return {"spectral": spectral, "structural_mse": mse(ph.R(x), ctx.pan, ctx.pan_valid)}


class EILoss(Loss):
    """Equivariance under one camera homography per step, for any physics that says how to
    measure a transformed image (``physics.transformed_measurements(x2, y, t, generator)``)."""

    def __init__(self, group: Group, weight: float = 1.0):
        super().__init__()
        self.group, self.weight = group, weight

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        x_hat = ctx.x_hat
        h, w = x_hat.shape[-2:]
        t = self.group.sample(h, w, ctx.gen).to(x_hat.device)
        with torch.no_grad():
            x2 = warp(x_hat.detach(), t)
            y2 = ctx.physics.transformed_measurements(x2, ctx.y, t, ctx.dev_gen)
        return {"ei": self.weight * mse(ctx.net(*y2), x2)}


class MCLoss(Loss):
    """Plain measurement consistency ``‖A x̂ − y‖²`` of a one-measurement operator (inpainting:
    ``A`` is the mask), noiseless data only (for noisy pansharpening, :class:`GDDLoss` has SURE)."""

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        if getattr(ctx.physics, "noisy", False):
            raise ValueError("MCLoss is for noiseless data")
        return {"mc": mse(ctx.physics.A(ctx.x_hat), ctx.ms, ctx.ms_valid)}


BALANCE_WEIGHT = 0.0  # --adapt-balance's default: off. The sweep 0 / 0.005 / 0.02 / 0.1 under the sensor's
# physics (benchmarks/results/physics_eval.md) found 0 best or tied on ERGAS on every real scene and best on SAM on 3 of 4;
# the prior was added (at 0.02) against halos when the learning blur was sigma = r (CHANGELOG.md, 2026-12-14).


class BandBalanceLoss(Loss):
    """``λ · mean_px var_c(log x̂_c − log up(y_ms)_c)``: every band's detail as one relative
    modulation of its upsampled MS.

    GDD constrains the detail only through the synthetic pan ``R x̂``: a band with a small SRF
    weight (NIR beside a pan that barely sees it) gets detail that no term fixes, and drifts
    (colour halos at full resolution). Equal log-gains keep each pixel's spectrum parallel to
    the upsampled MS (no spectral angle added); λ lets the data pull bands apart where the
    measurements ask for it. Values are floored at ``floor`` before the logs.
    """

    def __init__(self, weight: float, floor: float = 1e-3):
        super().__init__()
        self.weight, self.floor = weight, floor

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        x = ctx.x_hat
        up = Grid(ctx.physics.ratio, ctx.physics.phase).upsample(ctx.ms, "bicubic", size=tuple(x.shape[-2:]))
        g = torch.log(x.clamp_min(self.floor)) - torch.log(up.clamp_min(self.floor))
        return {"balance": self.weight * g.var(dim=1, unbiased=False).mean()}


class CompositeLoss(Loss):
    """The sum of several losses' terms and of their auxiliary objectives."""

    def __init__(self, parts: list[Loss]):
        super().__init__()
        self.parts = nn.ModuleList(parts)

    @property
    def needs_reference(self) -> bool:  # type: ignore[override]
        return any(p.needs_reference for p in self.parts)

    def forward(self, ctx: LossContext) -> dict[str, torch.Tensor]:
        terms: dict[str, torch.Tensor] = {}
        for p in self.parts:
            terms.update(p(ctx))
        return terms

    def aux_loss(self, ctx: LossContext) -> torch.Tensor | None:
        parts = [a for p in self.parts if (a := p.aux_loss(ctx)) is not None]
        return sum(parts) if parts else None
