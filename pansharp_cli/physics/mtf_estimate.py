"""The MTF of a real MS/pan pair, estimated from the pair itself (``--sigma auto``).

Model (``SPEC.md`` §1): the MS is the high-resolution scene blurred by a Gaussian MTF and
decimated, ``ms = (k_σ * x)↓r``, and the pan is close to a linear mix of the scene's bands. If σ
is the MS's blur relative to the pan, the pan degraded by the same blur, ``A_SR(pan; σ)``, is then
a linear combination of the MS bands plus a constant; at any other σ it is not. σ is therefore
found by a 1-D search: at each σ of a grid, the least-squares fit of ``A_SR(pan; σ)`` on the MS
bands and a constant (the SRF regressed at each σ), and the σ of the smallest relative residual,
refined by a parabola in ``log σ``. Estimating the blur that relates the pan to the MS from the
pair alone is the idea of semiblind estimation (Vivone, Simões, Dalla Mura et al., "Pansharpening
based on semiblind deconvolution", IEEE TGRS 2015); this search is our own, simpler form of it.

Each band's own blur (:class:`BandBlur`): the regression of every band at once cannot tell the
bands' blurs apart (its weights absorb them), and a band fitted alone against the degraded pan is
biased, 10–19 % too blurry on synthetic pairs, by the coarse scales where a band and the pan
differ in content. So each band is fitted alone on its finest scales only: both sides
high-passed at the MS scale (:data:`BAND_HIGHPASS`), the σ of the best correlation searched
(within 8 % of every band's truth on synthetic pairs of known per-band blurs, ratios 2 and 4, 4
and 8 bands, any phase; tests). On the real pairs of ``../shared/data`` the finest scales read
every band blurrier than the full-scale fit, and the joint fit of all bands on those scales
reads the same, 8–45 % blurrier: the pair's relative MTF is not one Gaussian across scales, or
its finest scales are less coherent; a property of the scale, not of the band. The bands' own σ are
therefore taken relative to that joint fine-scale σ and brought to the full-scale level
(``own_b · σ / σ_joint``): the level from the full-scale fit, the differences between bands from
their finest scales. A band is given its own σ only when it is more than :data:`BAND_DIFFER` from
the common one, its two halves agree (:data:`BAND_AGREE`) and the pan explains its fine detail
(:data:`BAND_RESIDUAL_MAX`); else the common σ, and :attr:`BandBlur.why` says why.

Conventions:

* σ in pan pixels; the gain is the Nyquist gain of the MS relative to the pan,
  ``G = exp(−π²σ²/(2r²))`` (:func:`kernels.sigma_from_gain` inverted). The pan is degraded with
  the same kernel (the estimate is the blur between the two).
* Decimation keeps LR pixel ``i`` at pan pixel ``r·i + p``, ``p`` the MS grid's phase (:mod:`tiling.grid`; 0 at the center grid); reflect padding.
* Bounded cost: at most :data:`MAX_WINDOWS` windows of :data:`WINDOW` pan pixels on a grid over the
  scene (a smaller scene is one window); in each, LR pixels within the largest kernel's reach of a
  window edge or of an invalid pixel are not counted; the normal equations are summed over windows.
* Falls back to the toolboxes' generic gains, 0.3 (MS) and 0.15 (pan), when the scene has too few
  valid LR pixels, no spatial detail, or the smallest residual lies at an end of the grid, and
  says why (:attr:`MTFEstimate.fallback`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from ..tiling.grid import sample_at
from ..io.sampling import SAMPLE_COUNT, SAMPLE_SIDE, files_key, read_key

GAIN_RANGE = (0.95, 0.002)  # the searched relative Nyquist gains (σ from 0.10·r to 1.12·r)
COARSE, FINE = 20, 9  # grid points: the whole range, then between the neighbours of the best
WINDOW, MAX_WINDOWS = SAMPLE_SIDE, SAMPLE_COUNT  # pan pixels; windows read
MIN_SAMPLES = 256  # valid LR pixels needed
PHASE_STEP = 0.25  # pan pixels: the phases searched first, in [−1, r); then a sixteenth around the best
RESIDUAL_MAX = 0.2  # above it the pair is not this model (misregistered, or a pan its bands do not make)
# A degraded pan whose variance about its mean is below this fraction of its mean square has no
# detail to fit: what is left is float32 rounding of a constant's blur (~1e-14 of it), and a residual
# over it is noise (a flat scene then failed the fit half the time instead of falling back; real
# scenes' variance is above 1e-8 of it: one DN in 4,095).
FLAT_VARIANCE = 1e-12
GENERIC_MS_GAIN, GENERIC_PAN_GAIN = 0.3, 0.15  # the toolboxes' defaults for an unknown sensor
BAND_HIGHPASS = 0.5  # LR px²: variance of the Gaussian low-pass removed from both sides of a band's fit
BAND_RANGE, BAND_COARSE = (0.5, 2.0), 25  # a band's σ searched: × the common σ; grid points
BAND_BLOCK = 16  # LR pixels: the side of the checkerboard blocks of the two halves a band is also fitted on
BAND_AGREE = 0.10  # the halves' σ within this fraction of each other, or the band's own σ is not resolved
BAND_DIFFER = 0.04  # a resolved band's σ this far (fraction) from the common σ, or the common σ serves it
BAND_MIN_SAMPLES = 5000  # LR pixels a band's own fit needs (a 384² pan at ratio 4 has about 6000)
BAND_RESIDUAL_MAX = 0.8  # above it the band's detail is not the pan's (a band outside the pan's SRF)


@dataclass(frozen=True)
class MTFEstimate:
    """What :func:`estimate` found (or why it fell back to the generic gains)."""

    ms_gain: float  # relative Nyquist gain of every MS band (the common blur)
    pan_gain: float  # the kernel that takes the pan to the MS scale (kernels.MTF.pan_gain): the MS's, here
    sigma: float | None  # pan pixels; None when it fell back
    residual: float | None  # relative residual of the fit at sigma
    samples: int  # LR pixels used
    windows: int
    ratio: int
    fallback: str | None = None  # why the generic gains were used
    phase: tuple[float, float] = (0.0, 0.0)  # the MS grid's phase used (tiling.grid), pan pixels
    phase_estimated: bool = False  # True: ``phase`` was estimated with the blur
    residual_at_center: float | None = None  # with the phase estimated: the fit's residual at the pair's read phase
    bands: tuple = ()  # BandBlur per MS band (empty when it fell back)
    fine_sigma: float | None = None  # the joint fit of every band on the finest scales only (module docstring)
    sigma_at_center: float | None = None  # with the phase estimated: the fit's σ at the read phase (pan px), same windows

    @property
    def gains(self) -> tuple[float, ...]:
        """The MS Nyquist gains: one per band (each band's own where resolved, else the common
        one), or the one common gain when no band is resolved or it fell back."""
        if not any(b.resolved for b in self.bands):
            return (self.ms_gain,)
        return tuple(kernels.gain_from_sigma(b.sigma, self.ratio) for b in self.bands)

    def describe_line(self) -> str:
        where = ""
        if self.phase_estimated:
            from ..tiling.grid import describe_phase

            where = f"; MS grid phase {describe_phase(self.phase, self.ratio)} estimated with it"
        if self.fallback is not None:
            return (f"generic Nyquist gains {self.ms_gain:g} (MS) and {self.pan_gain:g} (pan): no estimate from the "
                    f"pair ({self.fallback})")
        fit = f"fit residual {self.residual:.4f} on {self.samples} LR pixels of {self.windows} window(s){where}"
        own = [i for i, b in enumerate(self.bands) if b.resolved]
        if not own:
            why = sorted({b.why for b in self.bands})
            per = (f" (each band's own fit within {100 * BAND_DIFFER:.0f} % of it)" if all("within" in w for w in why)
                   else f" (no band's own: {'; '.join(why)})" if why else "")
            return (f"estimated from the pair: relative Nyquist gain {self.ms_gain:.3f} (sigma {self.sigma:.3f} pan "
                    f"px, ratio {self.ratio}) for every MS band and the pan{per}; {fit}")
        each = ", ".join(f"{g:.3f}" for g in self.gains)
        return (f"estimated from the pair: relative Nyquist gains {each} per MS band (band(s) "
                f"{', '.join(str(i + 1) for i in own)} their own, the rest the common {self.ms_gain:.3f}, sigma "
                f"{self.sigma:.3f} pan px, ratio {self.ratio}, which the pan takes); {fit}")


def _degrade(pan: np.ndarray, sigmas, ratio: int, radius: int, phases) -> np.ndarray:
    """``A_SR(pan; σ_k)`` at the LR centres ``r·i + p_k`` of a grid of phase ``p_k``, for every
    candidate ``k`` at once (:func:`tiling.grid.gaussians_at_centres`): ``(1, 1, H, W)`` →
    ``(1, K, ⌈H/r⌉, ⌈W/r⌉)``, reflect padding by ``radius`` (≥ the kernel's) plus the phase's reach."""
    from ..tiling.grid import gaussians_at_centres

    pad = radius + ratio + 1
    h, w = -(-pan.shape[-2] // ratio), -(-pan.shape[-1] // ratio)
    p = np.pad(pan, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="reflect")
    return gaussians_at_centres(p, sigmas, phases, ratio, radius, h, w)


class _Sums:
    """Normal equations of ``A_SR(pan; σ, p) ≈ Σ_c w_c ms_c + b``, one set per candidate ``(σ, p)``."""

    def __init__(self, sigmas, bands: int, phases=None):
        p = bands + 1
        self.sigmas = np.asarray(sigmas, dtype=np.float64)
        self.phases = list(phases) if phases is not None else [(0.0, 0.0)] * len(self.sigmas)
        self.xtx = np.zeros((len(self.sigmas), p, p))
        self.xty = np.zeros((len(self.sigmas), p))
        self.yy = np.zeros(len(self.sigmas))
        self.y = np.zeros(len(self.sigmas))
        self.n = 0

    def residuals(self) -> np.ndarray:
        """Relative residual per candidate: RSS / total sum of squares about the mean (NaN where
        that sum is not above :data:`FLAT_VARIANCE` of the sum of squares: no detail)."""
        out = []
        for k in range(len(self.sigmas)):
            beta = np.linalg.lstsq(self.xtx[k], self.xty[k], rcond=None)[0]  # any solution: the same fit
            rss = float(self.yy[k] - self.xty[k] @ beta)
            tss = float(self.yy[k] - self.y[k] ** 2 / self.n)
            out.append(max(rss, 0.0) / tss if tss > FLAT_VARIANCE * float(self.yy[k]) else math.nan)
        return np.array(out)


def _dilate(bad: np.ndarray, radius: int) -> np.ndarray:
    """``(h, w)`` bool: True within ``radius`` pixels (a square) of a True pixel; a square max
    is separable, so two 1-D passes (the image's outside counts as False)."""
    if radius <= 0 or not bool(bad.any()):
        return bad
    from numpy.lib.stride_tricks import sliding_window_view as windows

    x = np.pad(bad, ((0, 0), (radius, radius)))
    x = windows(x, 2 * radius + 1, axis=1).any(-1)
    return windows(np.pad(x, ((radius, radius), (0, 0))), 2 * radius + 1, axis=0).any(-1)


@dataclass
class _Window:
    """One window ready for every candidate: the pan, the LR pixels counted and their design matrix."""

    pan: np.ndarray  # (1, 1, H, W) float32
    keep: np.ndarray  # (h, w) bool
    x: np.ndarray  # (C+1, n) float64: the MS bands and a constant
    xtx: np.ndarray  # (C+1, C+1)
    ms: np.ndarray  # (C, h, w) float64: the whole window, for the per-band fits' high-pass


def _prepare(ms: np.ndarray, ms_valid: np.ndarray, pan: np.ndarray, pan_valid: np.ndarray, ratio: int,
             radius: int, shift: int = 0) -> _Window | None:
    """``ms (C, h, w)``, ``ms_valid (h, w)``, ``pan (1, H, W)``, ``pan_valid (H, W)`` with
    ``H = r·h``: the LR pixels away from the window's edges and from invalid pixels by a kernel's
    reach (``radius`` pan pixels, plus ``shift`` for the phases searched); None when none is left."""
    c, h, w = ms.shape
    radius = radius + shift
    reach = -(-radius // ratio) + 1  # LR pixels a kernel reaches
    if h <= 2 * reach or w <= 2 * reach or min(pan.shape[-2:]) <= radius + ratio + 1:
        return None
    bad = sample_at(_dilate(~pan_valid, radius), ratio, (0, 0), h, w) | _dilate(~ms_valid, reach)
    keep = ~bad
    keep[:reach] = keep[-reach:] = False
    keep[:, :reach] = keep[:, -reach:] = False
    n = int(keep.sum())
    if n == 0:
        return None
    ms = ms.astype(np.float64)
    x = np.concatenate([ms[:, keep], np.ones((1, n))])
    return _Window(pan[None].astype(np.float32), keep, x, x @ x.T, ms)  # the blur in float32, the sums in float64


def _accumulate(sums: _Sums, win: _Window, ratio: int, radius: int) -> None:
    """Add one prepared window's normal equations at every candidate of ``sums``."""
    h, w = win.keep.shape
    y = _degrade(win.pan, sums.sigmas, ratio, radius, sums.phases)[0, :, :h, :w][:, win.keep].astype(np.float64)  # (K, n)
    sums.xtx += win.xtx
    sums.xty += y @ win.x.T
    sums.yy += (y * y).sum(1)
    sums.y += y.sum(1)
    sums.n += win.x.shape[1]


def _vertex(xs: np.ndarray, ys: np.ndarray) -> tuple[int, float]:
    """Index of the smallest ``ys`` and the ``x`` of a parabola's vertex through it and its
    neighbours (the grid point itself at an end or a flat spot)."""
    i = int(np.nanargmin(ys))
    if i == 0 or i == len(xs) - 1:
        return i, float(xs[i])
    x, y = xs[i - 1:i + 2], ys[i - 1:i + 2]
    den = (x[0] - x[1]) * (x[0] - x[2]) * (x[1] - x[2])
    a = (x[2] * (y[1] - y[0]) + x[1] * (y[0] - y[2]) + x[0] * (y[2] - y[1])) / den
    b = (x[2] ** 2 * (y[0] - y[1]) + x[1] ** 2 * (y[2] - y[0]) + x[0] ** 2 * (y[1] - y[2])) / den
    if a <= 0 or not np.isfinite(a):
        return i, float(xs[i])
    return i, float(np.clip(-b / (2 * a), x[0], x[2]))


def _best(sigmas: np.ndarray, res: np.ndarray) -> tuple[int, float]:
    """:func:`_vertex` in ``log σ``."""
    i, v = _vertex(np.log(sigmas), res)
    return i, float(np.exp(v))


def _fallback(ratio: int, samples: int, windows: int, why: str, phase=(0.0, 0.0), searched=False) -> MTFEstimate:
    return MTFEstimate(GENERIC_MS_GAIN, GENERIC_PAN_GAIN, None, None, samples, windows, ratio, why,
                       tuple(phase), searched)


def _phase_axis(evaluate, cur: list[float], axis: int, values: np.ndarray) -> None:
    """Set ``cur[axis]`` to the value of ``values`` (refined by a parabola) of the smallest residual."""
    cands = [tuple(v if a == axis else cur[a] for a in (0, 1)) for v in values]
    res = evaluate(cands)
    _, cur[axis] = _vertex(values, res)


def estimate(windows, ratio: int, phase: tuple[float, float] | None = (0.0, 0.0), per_band: bool = True) -> MTFEstimate:
    """Estimate the relative MTF from ``windows``: a list of ``(ms (C, h, w), ms_valid (h, w),
    pan (1, r·h, r·w), pan_valid (r·h, r·w))`` arrays (numpy, or CPU tensors; see the module docstring), the MS on a
    grid of ``phase`` (:mod:`tiling.grid`); ``phase=None`` estimates the phase with the blur.
    Without ``per_band`` no band's own blur is fitted (``bands`` empty: what a phase search needs)."""
    windows = [tuple(np.asarray(a) for a in win) for win in windows]  # numpy (CPU tensors too): no torch here
    gains = np.exp(np.linspace(math.log(GAIN_RANGE[0]), math.log(GAIN_RANGE[1]), COARSE))
    coarse = np.array([kernels.sigma_from_gain(g, ratio) for g in gains])
    bands = windows[0][0].shape[0] if windows else 1
    radius = kernels.kernel_radius(float(coarse.max()))
    searched = phase is None
    cur = [0.0, 0.0] if searched else [float(p) for p in phase]
    shift = ratio + 1 if searched or any(cur) else 0
    ready = [p for p in (_prepare(*win, ratio, radius, shift) for win in windows) if p is not None]
    used = len(ready)

    def search(sigmas, phases=None) -> _Sums:
        sums = _Sums(sigmas, bands, phases)
        for win in ready:
            _accumulate(sums, win, ratio, radius)
        return sums

    sums = search(coarse, [tuple(cur)] * len(coarse))
    if sums.n < MIN_SAMPLES:
        return _fallback(ratio, sums.n, used, f"{sums.n} valid LR pixels away from edges and nodata, "
                                              f"{MIN_SAMPLES} needed", cur, searched)
    res = sums.residuals()
    if not np.isfinite(res).any() or float(np.nanmax(res) - np.nanmin(res)) < 1e-3 * float(np.nanmax(res)):
        return _fallback(ratio, sums.n, used, "no spatial detail to fit: the residual does not depend on the blur",
                         cur, searched)
    if searched:  # coordinate descent: the phase per axis at the blur found, then the blur again
        for values in (np.arange(-1.0, ratio, PHASE_STEP), None):
            i, sigma = _best(coarse, res)
            for axis in (0, 1):
                grid = values if values is not None else cur[axis] + np.arange(-4, 5) * PHASE_STEP / 4
                _phase_axis(lambda cands: search([sigma] * len(cands), cands).residuals(), cur, axis, grid)
            sums = search(coarse, [tuple(cur)] * len(coarse))
            res = sums.residuals()
    i, _ = _best(coarse, res)
    if i == 0 or i == len(coarse) - 1:
        end = "sharper" if i == 0 else "blurrier"
        return _fallback(ratio, sums.n, used, f"the best fit lies at the {end} end of the searched range "
                                              f"(gains {GAIN_RANGE[0]}..{GAIN_RANGE[1]})", cur, searched)
    fine = np.exp(np.linspace(math.log(coarse[i - 1]), math.log(coarse[i + 1]), FINE))
    sums = search(fine, [tuple(cur)] * len(fine))
    res = sums.residuals()
    j, sigma = _best(fine, res)
    if res[j] > RESIDUAL_MAX:
        return _fallback(ratio, sums.n, used, f"the best fit leaves {res[j]:.3f} of the pan's variance unexplained "
                                              f"(more than {RESIDUAL_MAX}): the pair looks misregistered or its "
                                              "bands do not make its pan", cur, searched)
    gain = math.exp(-(math.pi * sigma) ** 2 / (2 * ratio * ratio))
    bands, fine = _band_blurs(ready, ratio, radius, tuple(cur), sigma, float(coarse.max())) if per_band else ([], None)
    return MTFEstimate(gain, gain, sigma, float(res[j]), sums.n, used, ratio, None, tuple(cur), searched, None,
                       tuple(bands), fine)



# ---------------------------------------------------------------- each band's own blur


@dataclass(frozen=True)
class BandBlur:
    """One MS band's blur (:func:`_band_blurs`): its own where the pair resolves it, else the common one."""

    sigma: float  # pan pixels: the σ the band is given
    own: float | None  # its own fit's σ (None: the fit lay at an end of the searched range)
    halves: tuple[float, float] | None  # its own σ on each half of the LR pixels (a checkerboard of blocks)
    residual: float | None  # relative residual of its high-pass fit at ``own``
    resolved: bool  # True: ``sigma`` is the band's own
    why: str  # why the common σ serves it, or "its own"


def _highpass(x: np.ndarray, var: float) -> np.ndarray:
    """``(C, h, w)`` minus its blur by a Gaussian of variance ``var`` LR pixels² (reflect padding,
    separable taps to 3 std; in ``x``'s dtype)."""
    from numpy.lib.stride_tricks import sliding_window_view as windows

    rad = max(1, math.ceil(3 * math.sqrt(var)))
    d = np.arange(-rad, rad + 1, dtype=np.float64)
    t = np.exp(-d * d / (2 * var))
    t = (t / t.sum()).astype(x.dtype)
    p = np.pad(x, ((0, 0), (rad, rad), (rad, rad)), mode="reflect")
    p = windows(p, 2 * rad + 1, axis=2) @ t  # (C, h + 2 rad, w): the rows
    return x - windows(p, 2 * rad + 1, axis=1) @ t  # windows (C, h, w, taps): the columns


def _band_blurs(ready: list[_Window], ratio: int, radius: int, phase, sigma0: float,
                sigma_max: float) -> tuple[list[BandBlur], float | None]:
    """Each MS band's own σ: the σ whose ``A_SR(pan; σ)``, at the grid's ``phase``, best fits the
    band alone once both are high-passed at the MS scale (:data:`BAND_HIGHPASS`: what is left of
    the scene at the MS's finest scales, where the blur acts; the coarse scales, where a band and
    the pan differ most in content, removed). The relative residual ``1 − corr²`` of that fit over
    a log grid of σ (:data:`BAND_RANGE` × the common ``sigma0``, at most ``sigma_max``), refined by
    a parabola; also on each half of the LR pixels (a checkerboard of :data:`BAND_BLOCK` blocks).
    The bands' σ are then scaled by ``sigma0`` over the σ of the joint fit of every band on the
    same scales (module docstring). With fewer than :data:`BAND_MIN_SAMPLES` LR pixels every band
    takes the common σ (on 64² LR pixels a band's own fit was seen 36 % off). A band whose halves disagree by more than :data:`BAND_AGREE`, whose fit lies at an end of the
    range or leaves more than :data:`BAND_RESIDUAL_MAX`, or whose own σ is within
    :data:`BAND_DIFFER` of the common one, is given the common σ (``why`` says which). Returns
    the bands and the joint fine-scale σ (None with too few pixels)."""
    lo, hi = sigma0 * BAND_RANGE[0], min(sigma0 * BAND_RANGE[1], sigma_max)
    sigmas = np.geomspace(lo, hi, BAND_COARSE)
    bands = ready[0].ms.shape[0]
    rad = max(1, math.ceil(3 * math.sqrt(BAND_HIGHPASS)))
    my = np.zeros((2, bands, len(sigmas)))
    yy = np.zeros((2, len(sigmas)))
    mm = np.zeros((2, bands, bands))
    keeps = [win.keep & ~_dilate(~win.keep, rad) for win in ready]  # the high-pass reads only counted pixels
    n = int(sum(int(k.sum()) for k in keeps))
    if n < BAND_MIN_SAMPLES:  # before any blur is computed
        return [BandBlur(sigma0, None, None, None, False, f"{n} LR pixels to fit a band on, {BAND_MIN_SAMPLES} needed")
                for _ in range(bands)], None
    for win, keep in zip(ready, keeps):
        h, w = win.keep.shape
        ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        first = (((ii // BAND_BLOCK) + (jj // BAND_BLOCK)) % 2 == 0)[keep]
        m = _highpass(win.ms, BAND_HIGHPASS)[:, keep]
        parts = (first, ~first)
        for half, sel in enumerate(parts):
            mm[half] += m[:, sel] @ m[:, sel].T
        y = _degrade(win.pan, sigmas, ratio, radius, [phase] * len(sigmas))[0, :, :h, :w].astype(np.float64)
        y = _highpass(y, BAND_HIGHPASS)[:, keep]  # (K, n)
        for half, sel in enumerate(parts):
            my[half] += m[:, sel] @ y[:, sel].T
            yy[half] += (y[:, sel] ** 2).sum(1)

    def fit(a, b, c):  # per band: the grid index and σ of the smallest 1 − corr², the residual there
        res = 1 - a ** 2 / np.maximum(b[None] * np.diagonal(c)[:, None], 1e-300)
        return [(*_best(sigmas, r), float(r.min())) for r in res]

    def joint(a, b, c):  # every band at once on the same scales: σ of the smallest residual of the pan's fit
        res = np.array([1 - float(a[:, k] @ np.linalg.lstsq(c, a[:, k], rcond=None)[0]) / float(b[k])
                        for k in range(len(sigmas))])
        return _best(sigmas, res)

    whole = fit(my.sum(0), yy.sum(0), mm.sum(0))
    halves = [fit(my[h], yy[h], mm[h]) for h in (0, 1)]
    _, level = joint(my.sum(0), yy.sum(0), mm.sum(0))
    scale = sigma0 / level  # the full-scale blur over the fine scales' (module docstring)
    out = []
    for b in range(bands):
        i, own, res = whole[b]
        pair = (halves[0][b][1], halves[1][b][1])
        if i == 0 or i == len(sigmas) - 1:
            out.append(BandBlur(sigma0, None, None, res, False, "its own fit lies at an end of the searched range"))
            continue
        own, pair = own * scale, (pair[0] * scale, pair[1] * scale)
        apart = abs(pair[0] - pair[1]) / own
        why = ("its own" if res <= BAND_RESIDUAL_MAX and apart <= BAND_AGREE and abs(own / sigma0 - 1) > BAND_DIFFER
               else f"its detail is not the pan's (high-pass residual {res:.2f})" if res > BAND_RESIDUAL_MAX
               else f"its two halves disagree by {100 * apart:.0f} %" if apart > BAND_AGREE
               else f"its own is within {100 * BAND_DIFFER:.0f} % of it")
        resolved = why == "its own"
        out.append(BandBlur(own if resolved else sigma0, own, pair, res, resolved, why))
    return out, level


def sample_windows(pair, side: int = WINDOW, count: int = MAX_WINDOWS):
    """The windows :func:`estimate` takes (:func:`io.sampling.sample_windows`), numpy."""
    from ..io.sampling import sample_windows as read_samples

    return read_samples(pair, side, count)


def mtf_for_pair(settings: kernels.MTFSettings, pair) -> kernels.MTF:
    """The MTF ``settings`` give a :class:`pairing.ScenePair`.

    * ``--sigma auto`` (``estimate``): the one :func:`estimate_pair` measures on it;
    * a ``--sigma``, ``--sensor`` or recorded gains: those (``settings.for_pair``);
    * nothing chosen: :func:`sensor_mtf`, the sensor's MTF (the default for real pairs).
    """
    if settings.estimate:
        return _estimated(settings, pair, "")
    if settings.given:
        return settings.for_pair(pair)
    return sensor_mtf(settings, pair)


def sensor_mtf(settings: kernels.MTFSettings, pair) -> kernels.MTF:
    """The default MTF of a real pair (``SPEC.md`` §1): the preset of the sensor its metadata
    names (:func:`sensors.recognise`: MS first, then pan) when the preset has the pair's bands,
    else the estimate from the pair (:func:`estimate_pair`, which itself falls back to the
    generic gains). ``origin`` says which, and why."""
    from .sensors import SENSORS, recognise

    found = recognise(pair.ms_path, pair.pan_path)
    if found is not None and found.sensor is not None:
        preset = SENSORS[found.sensor]
        fits = preset.gains_for(pair.bands) is not None or (
            pair.ms_bands is not None and pair.source_bands in preset.ms_gains)
        if fits:
            m = settings.for_pair(pair)
            return kernels.MTF(ratio=m.ratio, sensor=found.sensor, padding=m.padding, selection=m.selection,
                               source_bands=m.source_bands,
                               origin=f"sensor preset {found.sensor}, recognised from {found.describe()}")
        why = f"{found.describe()} names {found.sensor}, whose preset has no {pair.bands}-band gains; "
    elif found is not None:
        why = f"{found.describe()} names a platform without an MTF preset; "
    else:
        why = "no sensor named in the files' metadata; "
    return _estimated(settings, pair, why)


def _estimated(settings: kernels.MTFSettings, pair, why: str) -> kernels.MTF:
    est = estimate_pair(pair)
    return kernels.MTF(ratio=pair.ratio, padding=settings.padding, gains=est.gains, pan_gain=est.pan_gain,
                       origin=why + est.describe_line(), nominal_gain=GENERIC_MS_GAIN)


_CACHE: dict[tuple, MTFEstimate] = {}


def estimate_pair(pair) -> MTFEstimate:
    """:func:`estimate` on :func:`sample_windows` of a :class:`pairing.ScenePair`, at the phase
    of the grid its MS is read on (``pair.lr_phase``), once per pair of files as they are (cached
    by their fingerprints and how they are read)."""
    key = read_key(pair)
    if key not in _CACHE:
        _CACHE[key] = estimate(sample_windows(pair), pair.ratio, pair.lr_phase)
    return _CACHE[key]


_PHASES: dict[tuple, MTFEstimate] = {}


def cached() -> dict[str, dict]:
    """This module's caches by name (what :mod:`physics.ahead` carries from its child)."""
    return {"estimates": _CACHE, "phases": _PHASES}


def estimate_phase(pair, windows: int | None = None) -> MTFEstimate:
    """Where the MS grid of a pair sits on the pan as the pair is read: :func:`estimate` with the
    phase searched, on :func:`sample_windows` (a pair placed by its pixel grids read on the file's
    own grid, as :func:`io.pairing.pair_scene` makes it before placing it; a georeferenced one on
    the grid its georeferencing gives, for :func:`physics.registration.register`'s check); ``residual_at_center`` is the fit
    at the phase the pair is read with (``pair.lr_phase``; (0, 0) for a pair not yet placed), for the note, and
    ``sigma_at_center`` its σ (for :func:`physics.sharpness.content_scale`). No band's
    own blur is fitted at the phase found (``bands`` empty). ``windows``: search on that many of the sample's
    windows, spread over it (the check of a georeferenced pair: a warning needs no tenth of a pixel, and the search
    costs 4× less), the fit as read on the same ones; else on all of them, where the fit as read is
    :func:`estimate_pair`'s, cached for it. Once per pair of files (cached as :func:`estimate_pair`)."""
    from dataclasses import replace

    key = (*files_key(pair), pair.lr_phase, windows)
    if key not in _PHASES:
        sample = sample_windows(pair)
        if windows is not None and len(sample) > windows:
            sample = [sample[int(i)] for i in np.linspace(0, len(sample) - 1, windows).round()]
        found = estimate(sample, pair.ratio, None, per_band=False)  # the phase; the blur is estimate_pair's
        if found.fallback is None:
            as_read_key = read_key(pair)  # estimate_pair's: computed once
            if len(sample) < len(sample_windows(pair)):
                as_read = estimate(sample, pair.ratio, pair.lr_phase, per_band=False)
            elif as_read_key in _CACHE:
                as_read = _CACHE[as_read_key]
            else:
                as_read = _CACHE[as_read_key] = estimate(sample, pair.ratio, pair.lr_phase)
            found = replace(found, residual_at_center=as_read.residual, sigma_at_center=as_read.sigma)
        _PHASES[key] = found
    return _PHASES[key]
