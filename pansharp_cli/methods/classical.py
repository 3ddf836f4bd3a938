"""Classical pansharpening baselines: interpolation, weighted Brovey, Gram-Schmidt adaptive, HCS,
the multiresolution MTF-GLP-HPM and MTF-GLP-FS (:mod:`methods.glp`) and AWLP (:mod:`methods.awlp`), and
BDSD-PC (:mod:`methods.bdsd`).

Each method is split into a global **fit** (statistics over the whole scene, accumulated window
by window in :class:`Moments`) and a local **apply** on one window, so that windowed results do
not depend on the window size. Shapes: ``ms_up`` ``(B, C, H, W)`` (the LR-MS interpolated onto
the pan grid by :func:`resample.upsample`), ``pan`` ``(B, 1, H, W)``; both in [0, 1] units.

References:
* Brovey, weighted as in GDAL's pansharpening: ``F_c = M_c · P / Σ_k w_k M_k``.
* GSA, Gram-Schmidt adaptive (Aiazzi, Baronti & Selva 2007; Vivone et al. 2015's toolbox):
  intensity ``I = Σ α_k M_k + α_0`` with α from least squares of the degraded pan on the LR-MS;
  pan matched to I in mean and std; ``F_c = M_c + g_c (P_eq − I)``, ``g_c = cov(M_c, I)/var(I)``.
* HCS, hyperspherical colour sharpening (Padwick et al. 2010, ASPRS): the intensity of the
  hyperspherical transform, ``I = sqrt(Σ M_c²)``, is replaced by the pan matched to it in the
  squared domain (mean and std of ``P²`` matched to those of ``I²``); the angles are kept.
  *Smart* mode modulates by the ratio of the pan to its smoothed version instead:
  ``I_adj = sqrt(I² · P²_adj / PS²_adj)`` with both mapped by the ``PS² → I²`` matching.
  Keeping every angle and changing the radius is a scaling of the spectrum vector,
  ``F = M · I_adj / I`` (tested against the explicit transform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from . import awlp, bdsd, glp
from ..physics import spectral
from ..choices import HCS_MODES, METHODS, SRF_MODES
from ..errors import PansharpError, UsageError, check_shape

EPS = 1e-6
GLP_METHODS = ("mtf-glp-hpm", "mtf-glp-fs")
# The groups of scene sums :class:`Moments` can hold, and those each method fits on: "ms" the mean
# and Gram of ``ms_up``, "pan" the pan's first two moments, "i2" those of ``I² = Σ ms_up²``, "p4"
# ``Σ P⁴``, "ps2" those of the smoothed pan's square, "low" the low-pass pan's first two moments,
# "fs" its and the MS's products with the pan, "lr" the LR normal equations, "bdsd" BDSD-PC's.
MOMENT_GROUPS = frozenset({"ms", "pan", "i2", "p4", "ps2", "low", "fs", "lr", "bdsd"})
METHOD_MOMENTS = {"brovey": frozenset({"lr"}), "gs": frozenset({"lr", "ms", "pan"}),
                  "mtf-glp-hpm": frozenset({"ms", "pan", "low"}), "mtf-glp-fs": frozenset({"ms", "pan", "low", "fs"}),
                  "bdsd-pc": frozenset({"bdsd"}), "awlp": frozenset({"ms", "pan"})}


def _float64(t: torch.Tensor) -> torch.Tensor:
    """A float64 copy of a CPU tensor, made by numpy: torch's own conversion took 17.8 ms a 4×1080²
    window against numpy's 5.0 (2026-12-25, the 2-core AMD EPYC; the same values, a conversion
    to float64 is exact), a quarter of the statistics pass of ``mtf-glp-hpm`` at 4096²."""
    if t.device.type != "cpu" or t.requires_grad:
        return t.double()
    return torch.from_numpy(t.numpy().astype(np.float64))


@dataclass(frozen=True)
class ClassicalOptions:
    """Settings of a classical method (recorded in the output's tags)."""

    method: str = "hcs"
    srf: str = "average"  # brovey weights: average | regress | fixed
    srf_weights: tuple[float, ...] | None = None
    hcs_mode: str = "smart"
    hcs_smooth: int = 7  # box side, pan pixels (our default; odd)
    upsample: str = "bicubic"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise PansharpError(f"unknown method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.srf not in SRF_MODES:
            raise PansharpError(f"unknown SRF mode {self.srf!r}; choose from {', '.join(SRF_MODES)}")
        if self.srf == "fixed" and not self.srf_weights:
            raise PansharpError("--srf fixed needs --srf-weights")
        if self.hcs_mode not in HCS_MODES:
            raise PansharpError(f"unknown HCS mode {self.hcs_mode!r}; choose from {', '.join(HCS_MODES)}")
        if self.hcs_smooth < 1 or self.hcs_smooth % 2 == 0:
            raise UsageError(f"--hcs-smooth {self.hcs_smooth}: the smoothing box is an odd number of pan pixels "
                             "(1, 3, 5, ...)")

    def check_fits(self, pan_shape: tuple[int, int], pan_path) -> None:
        """Refuse an HCS smoothing box the pan cannot hold (its reflect padding needs a half
        box below the pan's shorter side): :class:`UsageError` naming ``--hcs-smooth``."""
        if self.needs_smooth_pan and self.hcs_smooth // 2 >= min(pan_shape):
            most = 2 * min(pan_shape) - 1
            raise UsageError(f"{pan_path}: --hcs-smooth {self.hcs_smooth} is larger than the pan "
                             f"({pan_shape[0]}x{pan_shape[1]}); at most {most}")

    @property
    def needs_stats(self) -> bool:
        """Whether the method fits on scene statistics (a statistics pass before the fusing)."""
        return bool(self.moments)

    @property
    def moments(self) -> frozenset:
        """The :data:`MOMENT_GROUPS` this method fits on (empty for the local ones: interp, and
        Brovey with given weights)."""
        if self.method == "hcs":
            return frozenset({"i2", "ps2"} if self.hcs_mode == "smart" else {"i2", "pan", "p4"})
        if self.method == "brovey" and self.srf != "regress":
            return frozenset()
        return METHOD_MOMENTS.get(self.method, frozenset())

    @property
    def needs_pan_low(self) -> bool:
        """True for the GLP methods: each band's low-pass pan (:func:`glp.pan_lowpass`)."""
        return self.method in GLP_METHODS

    @property
    def needs_smooth_pan(self) -> bool:
        return self.method == "hcs" and self.hcs_mode == "smart"

    def halo(self, ratio: int, pan_kernel_radius: int) -> int:
        """Support of the window operations in pan pixels: bicubic taps + MTF kernel + box; the
        GLP methods' low-pass pan (``pan_kernel_radius`` then the widest MS kernel's) is read
        through the taps twice, after its decimation and in the MS's upsampling."""
        if self.needs_pan_low:
            return 4 * ratio + pan_kernel_radius
        if self.method == "awlp":  # its wavelet low-pass of the pan (methods/awlp.py)
            return 3 * ratio + pan_kernel_radius + awlp.radius(ratio)
        return 3 * ratio + pan_kernel_radius + self.hcs_smooth // 2


def box_smooth(x: torch.Tensor, size: int) -> torch.Tensor:
    """Mean over a ``size``×``size`` box, reflect padding, same size out. ``(B, 1, H, W)``.
    Summed as shifted whole rows, then shifted columns (``2·size`` additions a pixel; 6 ms on a
    1100² window against 35 for ``avg_pool2d``, equal but for float rounding)."""
    if size == 1:
        return x
    p, (H, W) = size // 2, x.shape[-2:]
    y = F.pad(x, (p, p, p, p), mode="reflect")
    rows = y[..., :H, :].clone()
    for t in range(1, size):
        rows += y[..., t:t + H, :]
    out = rows[..., :W].clone()
    for t in range(1, size):
        out += rows[..., t:t + W]
    return out.div_(size * size)


@dataclass
class Moments:
    """Float64 sums over valid pixels of one scene, accumulated window by window.

    HR (pan grid): moments of ``ms_up`` and ``pan``, of ``I² = Σ ms_up²`` (per pixel in the
    window's dtype) and of ``P²`` and ``PS²`` (HCS). LR: the normal equations of
    ``pan_lr ≈ [ms_lr, 1] · β``. Only the groups in ``needs`` (:data:`MOMENT_GROUPS`; a method's
    are :attr:`ClassicalOptions.moments`) are summed: a statistic of another group raises
    :class:`PansharpError` rather than read zeros. The count ``n`` of valid HR pixels is always kept.
    """

    bands: int
    needs: frozenset = MOMENT_GROUPS
    n: float = 0.0
    s_ms: torch.Tensor = field(default=None)
    s_msms: torch.Tensor = field(default=None)
    s_p: float = 0.0
    s_pp: float = 0.0
    s_i2: float = 0.0
    s_i4: float = 0.0
    s_p4: float = 0.0
    s_ps2: float = 0.0
    s_ps4: float = 0.0
    n_lr: float = 0.0
    xtx: torch.Tensor = field(default=None)
    xty: torch.Tensor = field(default=None)
    n_bdsd: float = 0.0  # BDSD-PC (methods.bdsd): normal equations of [P_L, M_L] γ_k ≈ M_k − M_L,k at the LR scale
    bdsd_gram: torch.Tensor = field(default=None)
    bdsd_rhs: torch.Tensor = field(default=None)
    n_low: float = 0.0  # the GLP low-pass pan P_L,c (methods.glp): its sums, and with M̃_c and P
    s_l: torch.Tensor = field(default=None)
    s_ll: torch.Tensor = field(default=None)
    s_lp: torch.Tensor = field(default=None)
    s_mp: torch.Tensor = field(default=None)

    def __post_init__(self) -> None:
        c = self.bands
        z = lambda *s: torch.zeros(*s, dtype=torch.float64)  # noqa: E731
        self.s_ms = z(c) if self.s_ms is None else self.s_ms
        self.s_msms = z(c, c) if self.s_msms is None else self.s_msms
        self.xtx = z(c + 1, c + 1) if self.xtx is None else self.xtx
        self.xty = z(c + 1) if self.xty is None else self.xty
        self.bdsd_gram = z(c + 1, c + 1) if self.bdsd_gram is None else self.bdsd_gram
        self.bdsd_rhs = z(c + 1, c) if self.bdsd_rhs is None else self.bdsd_rhs
        for name in ("s_l", "s_ll", "s_lp", "s_mp"):
            if getattr(self, name) is None:
                setattr(self, name, z(c))
        unknown = set(self.needs) - MOMENT_GROUPS
        if unknown:
            raise ValueError(f"unknown moment groups {sorted(unknown)}")

    @property
    def needs_ms_up(self) -> bool:
        """Whether :meth:`add` reads ``ms_up`` (a statistics pass may skip interpolating the MS otherwise)."""
        return bool(self.needs & {"ms", "i2", "fs"})

    @property
    def _needs_ms64(self) -> bool:  # the MS's float64 copy, for the groups that sum its bands
        return bool(self.needs & {"ms", "fs"})

    def add(self, ms_up: torch.Tensor | None, pan: torch.Tensor, valid: torch.Tensor,
            ms_lr: torch.Tensor | None = None, pan_lr: torch.Tensor | None = None,
            valid_lr: torch.Tensor | None = None, pan_smooth: torch.Tensor | None = None,
            pan_low: torch.Tensor | None = None) -> None:
        """Add one window's core pixels to the groups in ``needs``. HR tensors ``(C|1, H, W)``, LR
        ``(C|1, h, w)``, masks ``(H, W)``; ``ms_up`` may be None when :attr:`needs_ms_up` is False.
        A ``pan_low`` whose bands are one low-pass (an expanded view, stride 0) is summed once."""
        need = self.needs
        m = valid.reshape(-1)
        full = bool(m.all())
        count = float(m.numel()) if full else float(m.sum())

        def pick(t: torch.Tensor) -> torch.Tensor:  # (rows, N) float64 of the valid pixels, one copy when all are
            return _float64(t).reshape(t.shape[0], -1) if full else _float64(t.reshape(t.shape[0], -1)[:, m])

        self.n += count
        x = pick(ms_up) if self._needs_ms64 else None
        p = pick(pan)[0] if need & {"pan", "p4", "fs"} else None
        if "ms" in need:
            self.s_ms += x.sum(1)
            self.s_msms += x @ x.T
        if "pan" in need:
            self.s_p += float(p.sum())
            self.s_pp += float((p * p).sum())
        if "i2" in need:  # I² per pixel in the window's float32, its sums in float64
            i2 = pick((ms_up * ms_up).sum(0, keepdim=True))[0]
            self.s_i2 += float(i2.sum())
            self.s_i4 += float((i2 * i2).sum())
        if "p4" in need:
            self.s_p4 += float((p**4).sum())
        if "ps2" in need and pan_smooth is not None:
            ps2 = pick(pan_smooth)[0] ** 2
            self.s_ps2 += float(ps2.sum())
            self.s_ps4 += float((ps2 * ps2).sum())
        if need & {"low", "fs"} and pan_low is not None:
            shared = pan_low.shape[0] > 1 and pan_low.stride(0) == 0
            lo = pick(pan_low[:1] if shared else pan_low)
            self.n_low += count
            self.s_l += lo.sum(1)  # a shared low-pass's (1,) sums broadcast to every band
            self.s_ll += (lo * lo).sum(1)
            if "fs" in need:
                self.s_lp += lo @ p
                self.s_mp += x @ p
        if "lr" in need and ms_lr is not None:
            ml = valid_lr.reshape(-1)
            xtx, xty = spectral.srf_sums(ms_lr.reshape(self.bands, -1)[:, ml], pan_lr.reshape(-1)[ml])
            self.n_lr += float(ml.sum())
            self.xtx += xtx
            self.xty += xty

    # derived statistics ---------------------------------------------------------------
    def _need(self, *groups: str) -> None:
        missing = [g for g in groups if g not in self.needs]
        if missing:
            raise PansharpError(f"the scene moments were summed without {', '.join(missing)} "
                                f"(needs={sorted(self.needs)})")
        if self.n < 2:
            raise PansharpError("too few valid pixels to estimate the scene statistics")

    def ms_mean(self) -> torch.Tensor:
        self._need("ms")
        return self.s_ms / self.n

    def ms_cov(self) -> torch.Tensor:
        mu = self.ms_mean()
        return self.s_msms / self.n - torch.outer(mu, mu)

    def pan_mean_std(self) -> tuple[float, float]:
        self._need("pan")
        mu = self.s_p / self.n
        return mu, math.sqrt(max(self.s_pp / self.n - mu * mu, 0.0))

    @staticmethod
    def _mean_std(s1: float, s2: float, n: float) -> tuple[float, float]:
        mu = s1 / n
        return mu, math.sqrt(max(s2 / n - mu * mu, 0.0))

    def i2_mean_std(self) -> tuple[float, float]:
        self._need("i2")
        return self._mean_std(self.s_i2, self.s_i4, self.n)

    def p2_mean_std(self) -> tuple[float, float]:
        self._need("pan", "p4")
        return self._mean_std(self.s_pp, self.s_p4, self.n)

    def ps2_mean_std(self) -> tuple[float, float]:
        self._need("ps2")
        return self._mean_std(self.s_ps2, self.s_ps4, self.n)

    def add_bdsd(self, design: torch.Tensor, target: torch.Tensor) -> None:
        """BDSD-PC's sums over one window's valid core LR pixels: ``design (C+1, n)`` the rows
        ``[P_L, M_L,1 … M_L,C]``, ``target (C, n)`` the rows ``M_k − M_L,k``."""
        h = design.double()
        self.n_bdsd += float(h.shape[1])
        self.bdsd_gram += h @ h.T
        self.bdsd_rhs += h @ target.double().T

    def pan_low_mean_var(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of each band's low-pass pan ``P_L,c`` (``(C,)`` each)."""
        self._need("low")
        if self.n_low < 2:
            raise PansharpError("too few valid pixels to estimate the scene statistics")
        mu = self.s_l / self.n_low
        return mu, self.s_ll / self.n_low - mu * mu

    def pan_covariances(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cov(M̃_c, P), cov(P_L,c, P))`` per band, ``(C,)`` each."""
        self._need("fs", "pan")
        mu_l, _ = self.pan_low_mean_var()
        mu_p = self.s_p / self.n
        return self.s_mp / self.n - self.ms_mean() * mu_p, self.s_lp / self.n_low - mu_l * mu_p

    def regression(self, intercept: bool) -> torch.Tensor:
        """Least squares of ``pan_lr`` on the LR-MS and a constant: ``(C+1,)`` with the intercept
        last; without ``intercept``, the non-negative SRF ``(C,)`` of the same fit, its constant
        dropped (:func:`spectral.srf_from_sums`)."""
        self._need("lr")
        if self.n_lr < self.bands + 1:
            raise PansharpError("too few valid LR pixels to regress the pan on the MS")
        if intercept:
            return spectral.solve_normal_equations(self.xtx, self.xty)
        return spectral.srf_from_sums(self.xtx, self.xty)[0]  # an SRF: w >= 0, the constant dropped


# ---------------------------------------------------------------- the methods (apply)


def brovey(ms_up: torch.Tensor, pan: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted Brovey: ``F_c = M_c · P / Σ_k w_k M_k``; where the synthetic pan is ~0, ``F = M``."""
    check_shape(pan, [ms_up.shape[0], 1, ms_up.shape[2], ms_up.shape[3]], "pan")
    synth = spectral.apply_srf(ms_up, weights)
    ratio = torch.where(synth > EPS, pan / synth.clamp_min(EPS), torch.ones_like(synth))
    return ms_up * ratio


@dataclass(frozen=True)
class GSAParams:
    alpha: torch.Tensor  # (C+1,) intensity weights, intercept last
    gains: torch.Tensor  # (C,)
    pan_mean: float
    pan_std: float
    i_mean: float
    i_std: float


def fit_gsa(m: Moments) -> GSAParams:
    """GSA statistics from the scene moments (see the module docstring)."""
    alpha = m.regression(intercept=True)
    a = alpha[:-1]
    mu, cov = m.ms_mean(), m.ms_cov()
    i_mean = float(a @ mu + alpha[-1])
    i_var = float(a @ cov @ a)
    if i_var <= 0:
        raise PansharpError("GSA: the synthetic intensity is constant over the scene")
    p_mean, p_std = m.pan_mean_std()
    if p_std <= 0:
        raise PansharpError("GSA: the pan is constant over the scene")
    return GSAParams(alpha, (cov @ a) / i_var, p_mean, p_std, i_mean, math.sqrt(i_var))


def gsa(ms_up: torch.Tensor, pan: torch.Tensor, prm: GSAParams) -> torch.Tensor:
    """Gram-Schmidt adaptive: ``F_c = M_c + g_c (P_eq − I)``."""
    intensity = spectral.apply_srf(ms_up, prm.alpha[:-1]) + prm.alpha[-1]
    p_eq = (pan - prm.pan_mean) * (prm.i_std / prm.pan_std) + prm.i_mean
    return ms_up + prm.gains.to(ms_up.dtype).view(1, -1, 1, 1) * (p_eq - intensity)


@dataclass(frozen=True)
class HCSParams:
    mode: str
    smooth: int
    gain: float  # std(I²) / std(source²)
    src_mean: float  # mean of P² (naive) or PS² (smart)
    i2_mean: float


def fit_hcs(m: Moments, mode: str, smooth: int) -> HCSParams:
    """Squared-domain matching of the pan (naive) or the smoothed pan (smart) to ``I²``."""
    i2_mu, i2_sd = m.i2_mean_std()
    src_mu, src_sd = m.ps2_mean_std() if mode == "smart" else m.p2_mean_std()
    if src_sd <= 0:
        raise PansharpError("HCS: the pan is constant over the scene")
    return HCSParams(mode, smooth, i2_sd / src_sd, src_mu, i2_mu)


def hcs(ms_up: torch.Tensor, pan: torch.Tensor, prm: HCSParams,
        pan_smooth: torch.Tensor | None = None) -> torch.Tensor:
    """Hyperspherical colour sharpening; returns ``M · I_adj / I``."""
    match = lambda z: (z - prm.src_mean) * prm.gain + prm.i2_mean  # noqa: E731
    i2 = (ms_up * ms_up).sum(1, keepdim=True)
    p2_adj = match(pan * pan)
    if prm.mode == "smart":
        ps = box_smooth(pan, prm.smooth) if pan_smooth is None else pan_smooth
        ps2_adj = match(ps * ps)
        i2_adj = torch.where(ps2_adj > EPS, i2 * p2_adj / ps2_adj.clamp_min(EPS), i2)
    else:
        i2_adj = p2_adj
    i_adj = i2_adj.clamp_min(0).sqrt()
    i = i2.sqrt()
    return torch.where(i > EPS, ms_up * (i_adj / i.clamp_min(EPS)), ms_up)


def to_hyperspherical(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Hyperspherical transform (Padwick 2010): ``(B, C, H, W)`` → ``I (B,1,H,W)``, angles ``(B,C−1,H,W)``.

    ``φ_k = atan2(sqrt(Σ_{j>k} x_j²), x_k)`` for ``k < C−1`` and the last angle
    ``atan2(x_C, x_{C−1})``, all in [0, π/2] for non-negative data.
    """
    c = check_shape(x, ["B", "C", "H", "W"], "x")["C"]
    i = x.norm(dim=1, keepdim=True)
    tail = torch.flip(torch.cumsum(torch.flip(x * x, [1]), 1), [1]).sqrt()  # sqrt(Σ_{j>=k} x_j²)
    angles = [torch.atan2(tail[:, k + 1], x[:, k]) for k in range(c - 2)]
    angles.append(torch.atan2(x[:, c - 1], x[:, c - 2]))
    return i, torch.stack(angles, 1)


def from_hyperspherical(i: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`to_hyperspherical`."""
    c = angles.shape[1] + 1
    out, run = [], i[:, 0]
    for k in range(c - 1):
        out.append(run * torch.cos(angles[:, k]))
        run = run * torch.sin(angles[:, k])
    out.append(run)
    return torch.stack(out, 1)


def fit(opts: ClassicalOptions, m: Moments | None, bands: int, ratio: int | None = None):
    """The method's global parameters (None for the purely local ones); AWLP's need the pair's ``ratio``."""
    if opts.method == "brovey":
        if opts.srf == "average":
            return spectral.srf_average(bands)
        if opts.srf == "fixed":
            return spectral.srf_fixed(list(opts.srf_weights), bands)
        return m.regression(intercept=False)
    if opts.method == "gs":
        return fit_gsa(m)
    if opts.method == "hcs":
        return fit_hcs(m, opts.hcs_mode, opts.hcs_smooth)
    if opts.method == "mtf-glp-hpm":
        return glp.fit_hpm(m)
    if opts.method == "mtf-glp-fs":
        return glp.fit_fs(m)
    if opts.method == "bdsd-pc":
        return bdsd.fit(m)
    if opts.method == "awlp":
        if ratio is None:
            raise PansharpError("AWLP's fit needs the pair's ratio (its wavelet levels)")
        return awlp.fit(m, ratio)
    return None


def apply(opts: ClassicalOptions, params, ms_up: torch.Tensor, pan: torch.Tensor,
          pan_smooth: torch.Tensor | None = None, pan_low: torch.Tensor | None = None) -> torch.Tensor:
    """Run the method on one window: ``(B, C, H, W)``, ``(B, 1, H, W)`` → ``(B, C, H, W)``;
    ``pan_low (B, C, H, W)`` the GLP methods' low-pass pan."""
    if opts.method in GLP_METHODS:
        if pan_low is None:
            raise PansharpError(f"{opts.method} needs the low-pass pan of each band")
        return (glp.hpm if opts.method == "mtf-glp-hpm" else glp.fs)(ms_up, pan, pan_low, params)
    if opts.method == "interp":
        return ms_up
    if opts.method == "bdsd-pc":
        return bdsd.apply(ms_up, pan, params)
    if opts.method == "awlp":
        return awlp.awlp(ms_up, pan, params)
    if opts.method == "brovey":
        return brovey(ms_up, pan, params)
    if opts.method == "gs":
        return gsa(ms_up, pan, params)
    return hcs(ms_up, pan, params, pan_smooth)


def describe_params(params) -> dict | list | None:
    """Fitted parameters as plain JSON for the output tags."""
    if params is None:
        return None
    if isinstance(params, (glp.HPMParams, glp.FSParams)):
        return glp.describe(params)
    if isinstance(params, bdsd.BDSDParams):
        return bdsd.describe(params)
    if isinstance(params, awlp.AWLPParams):
        return awlp.describe(params)
    if isinstance(params, torch.Tensor):
        return [round(float(v), 8) for v in params]
    d = {}
    for k, v in params.__dict__.items():
        d[k] = [round(float(t), 8) for t in v] if isinstance(v, torch.Tensor) else v
    return d
