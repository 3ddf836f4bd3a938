"""Every metric of ``score``, accumulated tile by tile over a scene in bounded memory.

A scene is cut into square tiles on the pan grid whose side is a multiple of every block grid
(UIQI and Q2n blocks at both scales), so each block falls in exactly one tile. Each tile is
read with a halo wide enough for every operator (the MTF blurs, the 11×11 SSIM windows, the
correlation windows); positions outside the scene take the scene's padding rule (reflect or
circular, by index, as the whole-image blur pads), and an ``inside`` mask keeps windowed
metrics to windows inside the scene. Each tile contributes partial sums; a window, block or
pixel is counted by the tile holding its top-left pixel. So the result equals the whole-scene
computation (:mod:`metrics.indices`, :mod:`metrics.fullres`, :mod:`metrics.q2n`) up to the order of summation, for
any tile size; memory depends on the tile, not the scene.

Two passes: the first chooses each band's reprojection phase from the MS and the pan alone;
the second computes everything else. Sources (:mod:`metrics.sources`) give ``(C, h, w)``
float64 on [0, 1] and a validity mask for any window inside them; invalid pixels hold 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import torch

from . import indices as metrics, fullres as metrics_fr
from ..errors import PansharpError
from ..physics.operators import blur_valid, valid_after_blur
from .q2n import padded_bands, q2n_blocks
from .sources import Source, array_source, read_clipped, read_extended  # noqa: F401 (array_source: the API)
from ..tiling.grid import Grid
from ..tiling.windows import cells

# The CSV's column order: the columns of earlier versions first (shell pipelines that cut by
# position keep working), the current set after them.
METRIC_ORDER = ("qnr", "d_lambda", "d_s", "qnr_paper", "d_lambda_paper", "d_s_paper",
                "psnr", "ssim", "ergas", "sam", "sam_rad", "q",
                "hqnr", "d_lambda_k", "d_s_r", "rqnr", "r_q2n", "r_sam", "r_ergas", "d_rho", "q2n", "scc",
                "d_s_r_sc", "d_rho_sc")

CONVENTIONS = {
    "hqnr": "HQNR = (1 - d_lambda_k)(1 - d_s) (Aiazzi et al. 2014); comparable with a paper's only at the same MTF "
            "gains (config.mtf.ms_gains / pan_gain)",
    "d_lambda_k": "Khan 2009: 1 - Q2n(MS, fused through the MS MTF, decimated at phase (0, 0)); Q2n blocks "
                  "32/ratio at the MS scale (the area of the toolbox's 32-pixel pan-scale blocks)",
    "d_s": "standard: UIQI blocks (32 at pan scale, 32/ratio at MS scale), pan_LR = pan degraded by the pan MTF "
           "and decimated, q=1 (also HQNR's D_s)",
    "rqnr": "RQNR = (1 - d_lambda_k)(1 - d_s_r)",
    "d_s_r": "Alparone 2018: 1 - R^2 of the least-squares regression of the pan on the fused bands plus a "
             "constant, over all valid pixels",
    "r_q2n": "reprojection (Scarpa & Ciotola 2022): Q2n of the MS against the fused image through the MS MTF, "
             "decimated per band at the phase best correlated with the MTF-filtered pan; 32x32 MS blocks",
    "r_sam": "reprojection: SAM in degrees, as r_q2n",
    "r_ergas": "reprojection: ERGAS 100*(1/ratio)*sqrt(mean_c (RMSE_c/mean_c)^2), as r_q2n",
    "d_rho": "Scarpa & Ciotola 2022: mean over bands and ratio x ratio windows (stride 1) of 1 - clip(rho(fused_b, "
             "pan), -1, 1); constant windows skipped",
    "d_s_r_sc": "Scarpa & Ciotola's code: D_S^R with the regression of the pan on the fused bands without a "
                "constant (R^2 against the pan's variance about its mean); ours (d_s_r) fits a constant too",
    "d_rho_sc": "Scarpa & Ciotola's code (their D_rho, half_width ceil(ratio/2)): 2w x 2w windows, zero padding "
                "at the border, each pixel minus its window's mean, then the correlation of those over the same "
                "windows (constant windows: rho 0); mean over every pixel of 1 - clip(rho, -1, 1); ours (d_rho): "
                "ratio x ratio windows inside the image, the windows' own correlation, constant windows skipped",
    "qnr": "standard (Alparone 2008): alpha=beta=1 on UIQI-block distortions",
    "d_lambda": "standard: UIQI on 32x32 blocks (pan scale) / 32/ratio (MS scale), p=1",
    "qnr_paper": "paper (Wang & Davies 2024): alpha=1, beta=1.5 on SSIM distortions",
    "d_lambda_paper": "paper: Q=SSIM (Gaussian 11, sigma 1.5), p=1",
    "d_s_paper": "paper: Q=SSIM against pan and pan_LR, q=1",
    "psnr": "dB, data range 1, MSE over all bands",
    "ssim": "Gaussian 11x11 window, sigma 1.5, mean over bands",
    "ergas": "100*(1/ratio)*sqrt(mean_c (RMSE_c/mean_c)^2)",
    "sam": "degrees, zero-norm pixels skipped",
    "sam_rad": "radians, zero-norm pixels skipped",
    "q": "UIQI on non-overlapping 32x32 blocks, mean over bands",
    "q2n": "Q2n (Q4/Q8: hypercomplex UIQI, toolbox block normalisation), 32x32 blocks, shift 32, bands "
           "zero-padded to 2^k, on [0, 1] floats (the toolbox rounds to DN)",
    "scc": "correlation coefficient of the 3x3 Laplacian-filtered fused and reference bands, mean over bands",
}

@dataclass(frozen=True)
class AssessConfig:
    """What the metrics depend on besides the images.

    ``ms_kernel (C, k, k)``: the MS MTF (Khan's D_λ, the reprojection); ``pan_kernel (1, k, k)``:
    the pan MTF (``P_LR`` for D_s). Blocks: ``q_block`` at the pan scale (UIQI, Q2n against a
    reference) and ``q_block // ratio`` at the MS scale (the standard QNR's MS blocks and
    Khan's Q2n, the area of the toolbox's 32-pixel blocks on its upsampled MS); R-Q2n on
    ``q2n_block`` blocks of the MS (Scarpa & Ciotola's 32). ``phase``: the MS grid's (:mod:`tiling.grid`), whose
    fraction the kernels carry (:func:`kernels.shifted_gaussian`); decimation starts at its whole part."""

    ratio: int
    ms_kernel: torch.Tensor
    pan_kernel: torch.Tensor
    padding: str = "reflect"
    q_block: int = metrics.QNR_BLOCK
    q2n_block: int = 32
    phase_window: int = 4
    tile: int | None = None  # pan pixels; default from the band count
    phase: tuple[float, float] = (0.0, 0.0)  # the MS grid's, pan pixels (the kernels carry its fraction)

    @property
    def whole(self) -> tuple[int, int]:  # the whole pan pixels of the phase: where decimation starts
        return Grid(self.ratio, self.phase).split()[0]

    @property
    def lr_block(self) -> int:
        return self.q_block // self.ratio

    def describe(self, bands: int) -> dict:
        r = self.ratio
        return {
            "ratio": r, "padding": self.padding, "ms_grid_phase": [round(float(v), 4) for v in self.phase],
            "q_block": self.q_block, "q_block_ms": self.lr_block, "q2n_block_reduced": self.q_block,
            "q2n_shift": "= block (non-overlapping)", "q2n_bands_padded_to": padded_bands(bands),
            "khan": {"q2n_block_ms": self.lr_block, "kernel_size": int(self.ms_kernel.shape[-1]),
                     "decimation_phase": [0, 0]},
            "reprojection": {"q2n_block_ms": self.q2n_block, "kernel_size": int(self.ms_kernel.shape[-1]),
                             "phase_window_ms": self.phase_window},
            "d_rho_window": r, "qnr_exponents": {"alpha": 1, "beta": 1, "p": 1, "q": 1},
            "qnr_paper_exponents": {"alpha": 1, "beta": 1.5, "p": 1, "q": 1},
            "ssim": {"window": metrics.SSIM_WINDOW, "sigma": metrics.SSIM_SIGMA, "data_range": 1},
        }


def _grid(cfg: AssessConfig) -> int:
    r = cfg.ratio
    if cfg.lr_block < 1:
        raise PansharpError(f"ratio {r} is larger than the {cfg.q_block}-pixel Q block")
    return math.lcm(cfg.q_block, r * cfg.lr_block, r * cfg.q2n_block)


def tile_side(cfg: AssessConfig, bands: int) -> int:
    """Tile side in pan pixels: a multiple of every block grid, about 512 for ≤ 4 bands and 256
    above (the SSIM of every band pair is the largest intermediate)."""
    g = _grid(cfg)
    want = cfg.tile or (512 if bands <= 4 else 256)
    return g * max(1, round(want / g))


def _halos(cfg: AssessConfig) -> tuple[int, int]:
    """(pan-scale halo, MS-scale halo)."""
    k = max(cfg.ms_kernel.shape[-1], cfg.pan_kernel.shape[-1]) // 2
    m = max(metrics.SSIM_WINDOW, cfg.phase_window)
    return cfg.ratio * m + k + cfg.ratio, m


@dataclass
class Sums:
    """Named partial sums (float64 arrays) that add up over tiles."""

    values: dict[str, np.ndarray] = field(default_factory=dict)

    def add(self, name: str, v: torch.Tensor | np.ndarray | float) -> None:
        a = np.asarray(v.detach().numpy() if isinstance(v, torch.Tensor) else v, dtype=np.float64)
        self.values[name] = self.values[name] + a if name in self.values else a.copy()

    def add_blocks(self, name: str, q: torch.Tensor) -> None:
        """``q (K,)`` per-block values, NaN where undefined: their sum, count and skipped count."""
        ok = ~torch.isnan(q)
        self.add(name + ".sum", torch.where(ok, q, torch.zeros_like(q)).sum())
        self.add(name + ".n", ok.sum().double())
        self.add(name + ".skipped", (~ok).sum().double())

    def mean(self, name: str) -> float:
        n = float(self.values.get(name + ".n", 0))
        return float(self.values[name + ".sum"]) / n if n > 0 else math.nan

    def get(self, name: str) -> np.ndarray:
        return self.values[name]


@dataclass(frozen=True)
class _Tile:
    y0: int
    y1: int
    x0: int
    x1: int
    u0: int
    u1: int
    v0: int
    v1: int


def tiles(height: int, width: int, lr_shape: tuple[int, int], side: int, ratio: int) -> Iterator[_Tile]:
    """The tiles of a pan grid, row-major; the MS range of each is ``[y0/r, y1/r)`` (the last
    one runs to the MS's last row or column)."""
    h, w = lr_shape
    for (y0, y1), (x0, x1) in cells(height, width, side):
        yield _Tile(y0, y1, x0, x1, y0 // ratio, h if y1 == height else min(y1 // ratio, h),
                    x0 // ratio, w if x1 == width else min(x1 // ratio, w))


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))[None]


class _TileData:
    """One tile's arrays, read once and shared by every metric."""

    def __init__(self, t: _Tile, cfg: AssessConfig, pan: Source, ms: Source, fused: Source | None,
                 ref: Source | None):
        self.P, self.M = _halos(cfg)
        P, M = self.P, self.M
        self.t = t
        pe, pv, inside = read_extended(pan, t.y0 - P, t.y1 + P, t.x0 - P, t.x1 + P, cfg.padding)
        self.pan, self.pan_valid, self.inside = _t(pe), pv, inside
        ms_a, ms_v = read_clipped(ms, t.u0 - M, t.u1 + M, t.v0 - M, t.v1 + M)
        self.ms, self.ms_valid = _t(ms_a), _t(ms_v)
        hr_valid = inside & pv
        if fused is not None:
            fe, fv, _ = read_extended(fused, t.y0 - P, t.y1 + P, t.x0 - P, t.x1 + P, cfg.padding)
            self.fused, self.fused_valid = _t(fe), fv
            hr_valid &= fv
        if ref is not None:
            re_, rv = read_clipped(ref, t.y0 - P, t.y1 + P, t.x0 - P, t.x1 + P)
            self.ref = _t(re_)
            hr_valid &= rv
        self.hr_valid = _t(hr_valid)
        self.cfg = cfg

    @cached_property
    def _lr(self) -> tuple[torch.Tensor, torch.Tensor]:
        """P_LR over the MS rows [u0 − M, u1 + M) (pan row r·i), and where the MS and P_LR's
        support are valid; computed when a metric first asks (pass 2 only)."""
        cfg, t, P, M, r = self.cfg, self.t, self.P, self.M, self.cfg.ratio
        kp = cfg.pan_kernel.shape[-1] // 2
        blurred = blur_valid(torch.cat([self.pan, _t((~self.pan_valid).astype(np.float64))[:, None]], 1),
                             cfg.pan_kernel.double())
        nh, nw = t.u1 - t.u0 + 2 * M, t.v1 - t.v0 + 2 * M
        lr = metrics_fr.decimate_at(blurred, r, [cfg.whole] * 2, nh, nw, P - r * M - kp)
        return lr[:, :1], self.ms_valid & valid_after_blur(lr[:, 1])

    @property
    def pan_lr(self) -> torch.Tensor:
        return self._lr[0]

    @property
    def lr_valid(self) -> torch.Tensor:
        return self._lr[1]

    @cached_property
    def _fused_blurred(self) -> torch.Tensor:
        """The fused image and its invalid mask through the MS MTF (Khan's D_λ and the reprojection)."""
        c = self.fused.shape[1]
        bad = _t((~self.fused_valid).astype(np.float64))[:, None].expand(-1, c, -1, -1)
        k = self.cfg.ms_kernel
        return blur_valid(torch.cat([self.fused, bad], 1), torch.cat([k, k]).double())

    def core(self, t: torch.Tensor, extra: int = 0) -> torch.Tensor:
        """The pan-scale core (plus ``extra`` rows and columns past it) of an extended array."""
        return self.around(t, 0, extra)

    def around(self, t: torch.Tensor, before: int, after: int) -> torch.Tensor:
        """The pan-scale core of an extended array with ``before`` rows and columns before it and
        ``after`` after it."""
        P, tt = self.P, self.t
        return t[..., P - before: P + tt.y1 - tt.y0 + after, P - before: P + tt.x1 - tt.x0 + after]

    def core_lr(self, t: torch.Tensor, extra: int = 0) -> torch.Tensor:
        M, tt = self.M, self.t
        return t[..., M: M + tt.u1 - tt.u0 + extra, M: M + tt.v1 - tt.v0 + extra]

    def degraded(self, cfg: AssessConfig, phases: list[tuple[int, int]], extra: int = 0
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """The fused image through the MS MTF at ``phases`` (relative to the MS grid's start,
        :attr:`AssessConfig.whole`) over the MS core (+ ``extra``), and
        where that is valid (every band's support valid, inside the MS, MS valid)."""
        k = cfg.ms_kernel.shape[-1] // 2
        c = self.fused.shape[1]
        blurred = self._fused_blurred
        n, m = self.t.u1 - self.t.u0 + extra, self.t.v1 - self.t.v0 + extra
        wy, wx = cfg.whole
        at = [(py + wy, px + wx) for py, px in phases]  # relative to the MS grid's whole-pixel start
        out = metrics_fr.decimate_at(blurred, cfg.ratio, at + at, n, m, self.P - k)
        valid = valid_after_blur(out[:, c:]).all(1) & self.core_lr(self.ms_valid, extra)
        return out[:, :c], valid


def _phase_sums(d: _TileData, cfg: AssessConfig, sums: Sums) -> None:
    """Pass 1: mean local correlation of each MS band with the pan through that band's MTF,
    at each of the r² phases."""
    r, w = cfg.ratio, cfg.phase_window
    c = d.ms.shape[1]
    k = cfg.ms_kernel.shape[-1] // 2
    bad = _t((~d.pan_valid).astype(np.float64))[:, None]
    stack = torch.cat([d.pan.expand(-1, c, -1, -1), bad.expand(-1, c, -1, -1)], 1)
    blurred = blur_valid(stack, torch.cat([cfg.ms_kernel, cfg.ms_kernel]).double())
    n, m = d.t.u1 - d.t.u0 + w - 1, d.t.v1 - d.t.v0 + w - 1
    ms = d.core_lr(d.ms, w - 1)
    rho = np.zeros((c, r, r))
    cnt = np.zeros((c, r, r))
    for py in range(r):
        for px in range(r):
            lr = metrics_fr.decimate_at(blurred, r, [(py + cfg.whole[0], px + cfg.whole[1])] * (2 * c), n, m, d.P - k)
            mask = d.core_lr(d.ms_valid, w - 1) & valid_after_blur(lr[:, c:]).all(1)
            if min(ms.shape[-2:]) < w:
                continue
            rs, _, count, _ = metrics_fr.local_corr_sums(ms, lr[:, :c], w, mask)
            rho[:, py, px], cnt[:, py, px] = rs[0].numpy(), count[0].numpy()
    sums.add("phase.sum", rho)
    sums.add("phase.n", cnt)


def choose_phases(sums: Sums, ratio: int) -> list[tuple[int, int]]:
    """Per band, the phase of highest mean local correlation (row-major first on ties; (0, 0)
    when no window was defined)."""
    return metrics_fr.best_phases(sums.get("phase.sum"), sums.get("phase.n"), ratio)


def _blocks_fit(t: torch.Tensor, block: int) -> bool:
    return min(t.shape[-2:]) >= block


def _add_angles(sums: Sums, name: str, x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor) -> None:
    """SAM's partial sums (:func:`indices.angle_sums`) as ``name.sum``, ``.n`` and ``.zero``."""
    s = metrics.angle_sums(x, ref, mask[:, None])[0]
    for part, v in zip(("sum", "n", "zero"), s):
        sums.add(f"{name}.{part}", v)


def _add_errors(sums: Sums, name: str, x: torch.Tensor, ref: torch.Tensor, mask: torch.Tensor) -> None:
    """PSNR's and ERGAS's partial sums (:func:`indices.error_sums`) as ``name.sse``, ``.ref``, ``.n``."""
    s, c = metrics.error_sums(x, ref, mask[:, None])[0], x.shape[1]
    sums.add(f"{name}.sse", s[:c])
    sums.add(f"{name}.ref", s[c:2 * c])
    sums.add(f"{name}.n", s[-1])


def _errors(sums: Sums, name: str) -> torch.Tensor:
    """The ``(1, 2C+1)`` error sums ``name`` holds, for :func:`indices.psnr_from_sums` and ERGAS."""
    return torch.from_numpy(np.concatenate([sums.get(f"{name}.sse"), sums.get(f"{name}.ref"),
                                            np.atleast_1d(sums.get(f"{name}.n"))]))[None]


def _angles(sums: Sums, name: str) -> torch.Tensor:
    return torch.from_numpy(np.array([float(sums.get(f"{name}.{p}")) for p in ("sum", "n", "zero")]))[None]


def _main_sums(d: _TileData, cfg: AssessConfig, phases: list[tuple[int, int]], sums: Sums) -> None:
    """Pass 2: every metric's partial sums for one tile."""
    r, qb, lb = cfg.ratio, cfg.q_block, cfg.lr_block
    f, p, m = d.core(d.fused), d.core(d.pan), d.core(d.hr_valid)
    ms, plr, lm = d.core_lr(d.ms), d.core_lr(d.pan_lr), d.core_lr(d.lr_valid)
    c = f.shape[1]
    pairs = [(i, j) for i in range(c) for j in range(i + 1, c)]
    sums.add("hr.valid", m.sum().double())
    sums.add("hr.total", float(m.numel()))
    # standard QNR: UIQI blocks at both scales
    if _blocks_fit(f, qb):
        for i, j in pairs:
            sums.add_blocks(f"q_hr.{i}.{j}", metrics.uiqi_blocks(f[:, i], f[:, j], qb, m)[0])
        for i in range(c):
            sums.add_blocks(f"q_hr_pan.{i}", metrics.uiqi_blocks(f[:, i], p[:, 0], qb, m)[0])
    if _blocks_fit(ms, lb):
        for i, j in pairs:
            sums.add_blocks(f"q_lr.{i}.{j}", metrics.uiqi_blocks(ms[:, i], ms[:, j], lb, lm)[0])
        for i in range(c):
            sums.add_blocks(f"q_lr_pan.{i}", metrics.uiqi_blocks(ms[:, i], plr[:, 0], lb, lm)[0])
    # the paper's QNR: SSIM at both scales
    w = metrics.SSIM_WINDOW - 1
    hr_pairs = pairs + [(i, c) for i in range(c)]
    s, n = metrics.ssim_sums(d.core(torch.cat([d.fused, d.pan], 1), w), hr_pairs, d.core(d.hr_valid, w))
    sums.add("ssim_hr.sum", s[0])
    sums.add("ssim_hr.n", n[0].double())
    s, n = metrics.ssim_sums(d.core_lr(torch.cat([d.ms, d.pan_lr], 1), w), hr_pairs, d.core_lr(d.lr_valid, w))
    sums.add("ssim_lr.sum", s[0])
    sums.add("ssim_lr.n", n[0].double())
    # Khan's D_lambda and the reprojection metrics: the fused image through the MS MTF
    deg, val = d.degraded(cfg, [(0, 0)] * c)
    if _blocks_fit(ms, lb):
        sums.add_blocks("khan", q2n_blocks(ms, deg, lb, val)[0])
    rep, rval = d.degraded(cfg, phases)
    if _blocks_fit(ms, cfg.q2n_block):
        sums.add_blocks("r_q2n", q2n_blocks(ms, rep, cfg.q2n_block, rval)[0])
    _add_angles(sums, "r_sam", rep, ms, rval)
    _add_errors(sums, "r_err", rep, ms, rval)
    # D_S^R and D_rho
    sums.add("regression", metrics_fr.regression_sums(f, p, m)[0])
    _, dsum, count, const = metrics_fr.local_corr_sums(d.core(d.fused, r - 1), d.core(d.pan, r - 1), r,
                                                       d.core(d.hr_valid, r - 1))
    sums.add("d_rho.sum", dsum[0].sum())
    sums.add("d_rho.n", count[0].sum())
    sums.add("d_rho.constant", const[0].sum())
    margins = metrics_fr.sc_margins(r)  # their zero padding: outside the image hr_valid is False
    rho = metrics_fr.sc_rho(d.around(d.fused, *margins), d.around(d.pan, *margins), r, d.around(d.hr_valid, *margins))
    scored = d.core(d.hr_valid)[:, None].expand_as(rho)
    sums.add("d_rho_sc.sum", torch.where(scored, 1 - rho.clamp(-1, 1), torch.zeros_like(rho)).sum())
    sums.add("d_rho_sc.n", scored.sum().double())
    if not hasattr(d, "ref"):
        return
    # reference metrics
    g = d.core(d.ref)
    _add_errors(sums, "err", f, g, m)
    _add_angles(sums, "sam", f, g, m)
    s, n = metrics.ssim_sums(d.core(torch.cat([d.fused, d.ref], 1), w), [(i, c + i) for i in range(c)],
                             d.core(d.hr_valid, w))
    sums.add("ssim_ref.sum", s[0])
    sums.add("ssim_ref.n", n[0].double())
    if _blocks_fit(f, qb):
        for i in range(c):
            sums.add_blocks(f"q_ref.{i}", metrics.uiqi_blocks(f[:, i], g[:, i], qb, m)[0])
        sums.add_blocks("q2n", q2n_blocks(g, f, qb, m)[0])
    P, t = d.P, d.t
    grow = (..., slice(P - 1, P + t.y1 - t.y0 + 1), slice(P - 1, P + t.x1 - t.x0 + 1))
    sums.add("scc", metrics_fr.scc_sums(d.fused[grow], d.ref[grow], d.hr_valid[grow])[0])


def accumulate(pan: Source, ms: Source, fused: Source, ref: Source | None, cfg: AssessConfig,
               progress: Callable[[int, int], None] | None = None) -> tuple[Sums, list[tuple[int, int]]]:
    """Both passes over the scene; returns the sums and the chosen reprojection phases.

    ``pan`` and ``fused`` share the pan grid ``(H, W)``; ``ms`` is on the LR grid; ``ref``
    (optional) on the pan grid. ``progress(done, total)`` is called after each tile.
    """
    side = tile_side(cfg, fused.bands)
    plan = list(tiles(pan.height, pan.width, (ms.height, ms.width), side, cfg.ratio))
    total, done = 2 * len(plan), 0
    sums = Sums()
    for t in plan:
        _phase_sums(_TileData(t, cfg, pan, ms, None, None), cfg, sums)
        done += 1
        if progress:
            progress(done, total)
    phases = choose_phases(sums, cfg.ratio)
    for t in plan:
        _main_sums(_TileData(t, cfg, pan, ms, fused, ref), cfg, phases, sums)
        done += 1
        if progress:
            progress(done, total)
    return sums, phases


def skipped(sums: Sums) -> dict[str, int]:
    """What the metrics left out, by reason (blocks, windows and pixels; zero counts omitted)."""
    def total(prefix: str, suffix: str) -> int:
        return int(sum(float(v.sum()) for k, v in sums.values.items() if k.startswith(prefix) and k.endswith(suffix)))

    out = {"q_blocks_undefined": total("q_", ".skipped"), "khan_q2n_blocks_undefined": total("khan", ".skipped"),
           "r_q2n_blocks_undefined": total("r_q2n", ".skipped"), "q2n_blocks_undefined": total("q2n", ".skipped"),
           "d_rho_constant_windows": total("d_rho.constant", ""), "sam_zero_spectra": total("sam.zero", ""),
           "r_sam_zero_spectra": total("r_sam.zero", "")}
    return {k: v for k, v in out.items() if v}


_BLOCK_SUMS = {"r_q2n": ("r_q2n", "32x32 MS"), "d_lambda_k": ("khan", "MS Khan"), "hqnr": ("khan", "MS Khan"),
               "rqnr": ("khan", "MS Khan"), "q2n": ("q2n", "32x32 pan-scale")}


def why_undefined(sums: Sums, name: str) -> str:
    """Why a metric came out undefined, for the record's notes."""
    if name in _BLOCK_SUMS:
        key, what = _BLOCK_SUMS[name]
        if float(sums.values.get(key + ".skipped", 0)) > 0:
            return f"undefined: every {what} Q2n block holds nodata or a constant reference band"
        return f"undefined: the image is smaller than one {what} Q2n block"
    return "undefined: no valid block, window or pixel"


def _nan() -> float:
    return math.nan


def finalize(sums: Sums, bands: int, ratio: int, has_ref: bool) -> dict[str, float]:
    """The metric values from the sums (NaN where nothing was defined)."""
    c = bands
    pairs = [(i, j) for i in range(c) for j in range(i + 1, c)]
    out: dict[str, float] = {}

    def qmean(name: str) -> float:
        return sums.mean(name) if name + ".sum" in sums.values else math.nan

    def t(values) -> torch.Tensor:
        return torch.tensor(values, dtype=torch.float64)

    def qnr(d_l: float, d_s: float, beta: float = 1.0) -> float:  # NaN stays NaN: undefined factors
        return float(metrics.qnr(t(d_l), t(d_s), 1.0, beta))

    # standard QNR
    dl = float(metrics.distortion(t([qmean(f"q_hr.{i}.{j}") for i, j in pairs]),
                                  t([qmean(f"q_lr.{i}.{j}") for i, j in pairs]))) if pairs else _nan()
    ds = float(metrics.distortion(t([qmean(f"q_hr_pan.{i}") for i in range(c)]),
                                  t([qmean(f"q_lr_pan.{i}") for i in range(c)])))
    out.update(qnr=qnr(dl, ds), d_lambda=dl, d_s=ds)
    # paper QNR
    hs, hn = sums.get("ssim_hr.sum"), float(sums.get("ssim_hr.n"))
    ls, ln = sums.get("ssim_lr.sum"), float(sums.get("ssim_lr.n"))
    hr = t(hs / hn if hn > 0 else np.full_like(hs, math.nan))
    lr = t(ls / ln if ln > 0 else np.full_like(ls, math.nan))
    npairs = len(pairs)
    dlp = float(metrics.distortion(hr[:npairs], lr[:npairs])) if npairs else _nan()
    dsp = float(metrics.distortion(hr[npairs:], lr[npairs:]))
    out.update(qnr_paper=qnr(dlp, dsp, 1.5), d_lambda_paper=dlp, d_s_paper=dsp)
    # Khan, HQNR, D_S^R, RQNR
    dk = 1 - qmean("khan")
    dsr = float(metrics_fr.d_s_r_from_sums(torch.from_numpy(sums.get("regression"))[None])[0])
    out.update(hqnr=qnr(dk, ds), d_lambda_k=dk, rqnr=qnr(dk, dsr), d_s_r=dsr)
    # reprojection
    out["r_q2n"] = qmean("r_q2n")
    out["r_sam"] = math.degrees(float(metrics.sam_rad_from_sums(_angles(sums, "r_sam"))[0]))
    out["r_ergas"] = float(metrics.ergas_from_sums(_errors(sums, "r_err"), ratio)[0])
    n = float(sums.get("d_rho.n"))
    out["d_rho"] = float(sums.get("d_rho.sum")) / n if n > 0 else math.nan
    n = float(sums.get("d_rho_sc.n"))
    out["d_rho_sc"] = float(sums.get("d_rho_sc.sum")) / n if n > 0 else math.nan
    out["d_s_r_sc"] = float(metrics_fr.d_s_r_from_sums(torch.from_numpy(sums.get("regression"))[None],
                                                       intercept=False)[0])
    if not has_ref:
        return out
    errors = _errors(sums, "err")
    out["psnr"] = float(metrics.psnr_from_sums(errors)[0])
    rs, rn = sums.get("ssim_ref.sum"), float(sums.get("ssim_ref.n"))
    out["ssim"] = float((rs / rn).mean()) if rn > 0 else math.nan
    out["ergas"] = float(metrics.ergas_from_sums(errors, ratio)[0])
    out["sam_rad"] = float(metrics.sam_rad_from_sums(_angles(sums, "sam"))[0])
    out["sam"] = math.degrees(out["sam_rad"])
    out["q"] = float(np.mean([qmean(f"q_ref.{i}") for i in range(c)]))
    out["q2n"] = qmean("q2n")
    out["scc"] = float(metrics_fr.scc_from_sums(torch.from_numpy(sums.get("scc"))[None])[0])
    return out
