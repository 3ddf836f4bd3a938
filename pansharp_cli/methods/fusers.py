"""The fusers: what turns an MS/pan window into a fused one, the same interface for a classical
method (:class:`ClassicalFuser`) and a network (:class:`ModelFuser`, learnt beforehand or on the
scene by ``--adapt``), the statistics pass of those that fit on the scene (:func:`scene_moments`),
and the factories that make one for a scene (:data:`MakeFuser`).

Shapes: a window's tensors are ``(B, C, h, w)`` MS on its LR grid and ``(B, 1, H, W)`` pan,
``H = ratio·h``; a fuser returns ``(B, C, H, W)`` in [0, 1] units. The LR grid is a
:class:`tiling.grid.Grid`: the ratio and the phase the MS is read at (``ScenePair.grid``); an
integer ratio means the center grid.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import awlp, classical, glp
from .glp import HPMBase
from ..physics import operators as physics, kernels, sharpness as sharp
from .classical import ClassicalOptions, Moments
from ..errors import PansharpError
from ..physics.mtf_estimate import mtf_for_pair
from ..physics.kernels import MTF, MTFSettings
from ..learn.precision import arithmetic, check as check_precision
from ..io.pairing import SceneReader, ScenePair

from ..tiling.windows import SceneWindow, iter_scene_windows
from ..tiling.grid import Grid


@dataclass
class WindowTensors:
    """One window's inputs as ``(1, ·, ·, ·)`` float32 tensors plus validity masks."""

    ms_lr: torch.Tensor  # (1, C, h, w)
    ms_up: torch.Tensor | None  # (1, C, H, W); None in a statistics pass whose moments do not read it
    pan: torch.Tensor  # (1, 1, H, W)
    valid: torch.Tensor  # (H, W) bool: pan valid and MS valid under the interpolation
    ms_valid: torch.Tensor  # (h, w) bool
    pan_valid: torch.Tensor  # (H, W) bool
    pan_smooth: torch.Tensor | None = None
    grid: Grid | None = None  # the MS's LR grid (None: the center grid)
    pan_low: torch.Tensor | None = None  # (1, C, H, W): the GLP methods' low-pass pan of each band


def _dilate(bad: torch.Tensor, radius: int) -> torch.Tensor:
    """``(h, w)`` bool: True within ``radius`` pixels (a square) of a True pixel."""
    if radius <= 0 or not bad.any():
        return bad
    return F.max_pool2d(bad[None, None].float(), 2 * radius + 1, stride=1, padding=radius)[0, 0] > 0


def as_grid(grid: Grid | int) -> Grid:
    """A :class:`Grid`; an integer ratio is its center grid."""
    return grid if isinstance(grid, Grid) else Grid(int(grid))


def prepare_tensors(ms_lr: np.ndarray, ms_valid: np.ndarray, pan: np.ndarray, pan_valid: np.ndarray,
                    grid: Grid | int, opts: ClassicalOptions, support: tuple[int | None, int] = (None, 0),
                    mtf: MTF | None = None, upsample_ms: bool = True, lowpass: bool = True) -> WindowTensors:
    """From arrays read off disk (``(C, h, w)``, ``(1, H, W)`` and masks) to method inputs.

    The ``valid`` mask covers every pixel the method reads, ``support = (ms, pan)``: on the MS,
    ``None`` means the bicubic taps at the grid's phase (:meth:`Grid.upsampled_mask`; at the
    center phase pan pixel ``j`` reads LR pixels ``⌊j/r⌋ − 1 … ⌊j/r⌋ + 2``), an integer that no
    invalid LR pixel (covering pan pixels ``r·i + p … r·i + p + r − 1``) lies within that many pan
    pixels; on the pan, that no invalid pan pixel lies within ``pan``
    pixels. A fuser's support stays within its halo, so windowed masks equal whole-image ones.
    The GLP methods also get each band's low-pass pan (:func:`glp.pan_lowpass` with ``mtf``'s
    kernels); without ``lowpass`` it is left to :func:`with_pan_low` (the fusing thread's work,
    not the I/O thread's). Without ``upsample_ms`` the MS is not interpolated (``ms_up`` None: a
    statistics pass whose moments do not read it, :attr:`classical.Moments.needs_ms_up`).
    """
    ms_t = torch.from_numpy(np.ascontiguousarray(ms_lr))[None]
    pan_t = torch.from_numpy(np.ascontiguousarray(pan))[None]
    H, W = pan_t.shape[-2:]
    grid = as_grid(grid)
    ms_up = grid.upsample(ms_t, opts.upsample, size=(H, W)) if upsample_ms else None
    if ms_valid.all():  # no invalid LR pixel reaches any pan pixel (the taps beyond the edge count as valid)
        bad_up = torch.zeros((H, W), dtype=torch.bool)
    else:
        bad_up = grid.upsampled_mask(~torch.from_numpy(ms_valid), (H, W), taps=support[0] is None)
    if support[0] is not None:
        bad_up = _dilate(bad_up, support[0])
    pan_ok = torch.from_numpy(pan_valid)
    valid = ~(bad_up | _dilate(~pan_ok, support[1]))
    ps = classical.box_smooth(pan_t, opts.hcs_smooth) if opts.needs_smooth_pan else None
    t = WindowTensors(ms_t, ms_up, pan_t, valid, torch.from_numpy(ms_valid), pan_ok, ps, grid)
    return with_pan_low(t, opts, mtf) if lowpass else t


def with_ms_up(t: WindowTensors, opts: ClassicalOptions) -> WindowTensors:
    """``t`` with its MS interpolated onto the pan grid (``opts.upsample`` at ``t``'s grid) where
    it has none yet; ``t`` itself, changed (the fusing thread's work: :func:`read_window`)."""
    if t.ms_up is None:
        if t.grid is None:
            raise PansharpError("a window without its LR grid cannot interpolate its MS")
        t.ms_up = t.grid.upsample(t.ms_lr, opts.upsample, size=tuple(t.pan.shape[-2:]))
    return t


def with_pan_low(t: WindowTensors, opts: ClassicalOptions, mtf: MTF | None) -> WindowTensors:
    """``t`` with the GLP methods' low-pass pan of each band (:func:`glp.pan_lowpass` with
    ``mtf``'s kernels) where ``opts`` needs it and ``t`` has none yet; ``t`` itself, changed."""
    if opts.needs_pan_low and t.pan_low is None:
        if mtf is None:
            raise PansharpError(f"{opts.method} needs the pair's MTF for its low-pass pan")
        t.pan_low = glp.pan_lowpass(t.pan, mtf.ms_sigmas(t.ms_lr.shape[1]), t.grid,
                                    opts.upsample, mtf.padding)
    return t


def accumulate(m: Moments, t: WindowTensors, mtf: MTF, grid: Grid | int,
               inner: tuple[slice, slice], inner_lr: tuple[slice, slice], opts: ClassicalOptions | None = None) -> None:
    """Add the core region of one window to the scene moments.

    LR pixels count for the regression only where the MS is valid and the pan's MTF footprint
    holds no invalid pan pixel; the pan is degraded at the MS grid's centres (``grid``). For
    BDSD-PC (``opts``) also its sums at the LR scale: the MS blurred on its own grid by its MTF
    (:mod:`methods.bdsd`), on the LR pixels whose kernel holds no invalid MS pixel.
    """
    rs, cs = inner
    lrs, lcs = inner_lr
    grid, sigma = as_grid(grid), (mtf.pan_sigma(),)
    if opts is not None:
        with_pan_low(t, opts, mtf)
        if m.needs_ms_up:
            with_ms_up(t, opts)
    pan_lr = physics.a_sr_on(t.pan, sigma, grid, mtf.padding)
    pan_bad_lr = (torch.zeros(pan_lr.shape[-2:]) if bool(t.pan_valid.all())  # a blurred zero mask is zero
                  else physics.a_sr_on((~t.pan_valid).float()[None, None], sigma, grid, mtf.padding)[0, 0])
    valid_lr = t.ms_valid & physics.valid_after_blur(pan_bad_lr)
    if opts is not None and opts.method == "bdsd-pc":
        sig = mtf.ms_sigmas(t.ms_lr.shape[1])
        ms_low = physics.blur(t.ms_lr, kernels.gaussian_kernel(sig), mtf.padding)
        ok = (valid_lr & ~_dilate(~t.ms_valid, kernels.kernel_radius(max(sig))))[lrs, lcs].reshape(-1)
        design = torch.cat([pan_lr[0][:, lrs, lcs], ms_low[0][:, lrs, lcs]]).reshape(m.bands + 1, -1)[:, ok]
        target = (t.ms_lr[0] - ms_low[0])[:, lrs, lcs].reshape(m.bands, -1)[:, ok]
        m.add_bdsd(design, target)
    m.add(None if t.ms_up is None else t.ms_up[0][:, rs, cs], t.pan[0][:, rs, cs], t.valid[rs, cs],
          t.ms_lr[0][:, lrs, lcs], pan_lr[0][:, lrs, lcs], valid_lr[lrs, lcs],
          None if t.pan_smooth is None else t.pan_smooth[0][:, rs, cs],
          None if t.pan_low is None else t.pan_low[0][:, rs, cs])


class ClassicalFuser:
    """A classical method as a fuser: global fit over the scene, local apply per window."""

    def __init__(self, opts: ClassicalOptions, mtf: MTF):
        self.opts, self.mtf, self.params = opts, mtf, None
        self.name = opts.method

    @property
    def needs_stats(self) -> bool:
        return self.opts.needs_stats

    def halo(self, ratio: int) -> int:
        if self.opts.method == "bdsd-pc":  # its MS blur at the LR scale reaches kernel_radius LR pixels
            return (self.opts.halo(ratio, kernels.kernel_radius(self.mtf.pan_sigma()) + 1)
                    + ratio * (kernels.kernel_radius(self.mtf.widest_ms_sigma()) + 1))
        sigma = self.mtf.widest_ms_sigma() if self.opts.needs_pan_low else self.mtf.pan_sigma()
        return self.opts.halo(ratio, kernels.kernel_radius(sigma) + 1)

    def support(self, ratio: int) -> tuple[int | None, int]:
        """``(ms, pan)`` of :func:`prepare_tensors`: the MS through the bicubic taps, the pan
        pixel by pixel, through HCS's smoothing box, or (GLP) through the low-pass pan: the
        widest MS kernel at each LR centre the interpolation reads (within ``3r`` pan pixels)."""
        if self.opts.needs_pan_low:
            return None, kernels.kernel_radius(self.mtf.widest_ms_sigma()) + 1 + 3 * ratio
        if self.opts.method == "awlp":  # its wavelet low-pass of the pan
            return None, awlp.radius(ratio)
        return None, (self.opts.hcs_smooth // 2 if self.opts.needs_smooth_pan else 0)

    def fit(self, m: Moments | None, bands: int) -> None:
        self.params = classical.fit(self.opts, m, bands, self.mtf.ratio)

    def apply(self, t: WindowTensors, inner: tuple[slice, slice] | None = None) -> torch.Tensor:
        """``(B, C, H, W)``, or only the ``inner`` (row, col) slices of it."""
        with_pan_low(with_ms_up(t, self.opts), self.opts, self.mtf)
        out = classical.apply(self.opts, self.params, t.ms_up, t.pan, t.pan_smooth, t.pan_low)
        return out if inner is None else out[..., inner[0], inner[1]]

    def tags(self) -> dict[str, str]:
        return {"METHOD": self.opts.method, "OPTIONS": json.dumps(dict(self.opts.__dict__)),
                "PARAMS": json.dumps(classical.describe_params(self.params))}

    def notes(self) -> list[str]:
        return []  # fused as its paper defines it: nothing beyond the method (ModelFuser.notes)


class ModelFuser:
    """A trained PanNet as a fuser; runs on ``device``. A network on a classical base
    (:class:`methods.glp.HPMBase`) fits that base on the scene's statistics (``needs_stats``), at ``gain``.

    ``gain`` multiplies the inputs and divides the output: ``f(g·ms, g·pan)/g``, with
    ``g = input_level / scene level`` for models that record the level they were trained at
    (:mod:`learn.adapt`), so that the network sees every scene at that level; 1 for the others.
    ``sharpness`` (:mod:`physics.sharpness`): ``nominal`` takes the output to the MS sensor's
    nominal MTF where ``mtf`` measured on the pair (its σ times ``content_scale``,
    :func:`physics.sharpness.content_scale`) is wider (each band blurred by its ``σ_e``; the halo
    and the validity support grow by that blur's reach); ``pan``: the output as the network makes it.
    """

    def __init__(self, model: torch.nn.Module, info: dict, device: torch.device | str = "cpu", gain: float = 1.0,
                 scene_level: float | None = None, precision: str = "fp32", adapted: dict | None = None,
                 checkpoint: Path | None = None, mtf: MTF | None = None, base: HPMBase | None = None,
                 sharpness: str = "pan", content_scale: float = 1.0):
        if sharpness not in sharp.MODES:
            raise PansharpError(f"sharpness {sharpness!r}: choose from {', '.join(sharp.MODES)}")
        check_precision(precision, device)
        self.model, self.info, self.device = model.to(device).eval(), info, torch.device(device)
        self.gain, self.scene_level, self.precision = float(gain), scene_level, precision
        self.name = "model"
        self.adapted = adapted  # what adapting on this scene did; None for a model loaded as it is
        self.checkpoint = checkpoint  # the adaptation's checkpoint, removed once the output is written
        self.on_base = model.config.base != "interp"
        if self.on_base and mtf is None:
            raise PansharpError(f"a model on the {model.config.base} base needs the pair's MTF")
        # ``base``: the scene's base fitted already (an adaptation's, at gain 1), else fitted on the
        # statistics pass, whose windows need MTF-GLP-HPM's inputs; the fusing's windows need the
        # MS and pan only (the network computes its base itself).
        self.mtf, self.base = mtf, (base.at_gain(self.gain) if base is not None else None)
        self._base_opts = (ClassicalOptions(method=model.config.base, upsample=model.config.upsample)
                           if self.on_base else None)
        self._fuse_opts = ClassicalOptions(method="interp", upsample=model.config.upsample)
        self.opts = self._base_opts if self.needs_stats else self._fuse_opts
        self.sharpness, self.content_scale = sharpness, float(content_scale)
        self.excess = (sharp.excess_sigmas(mtf, model.config.bands, self.content_scale)
                       if sharpness == "nominal" and mtf is not None else None)
        self._reach = sharp.radius(self.excess) if self.excess is not None else 0

    @property
    def needs_stats(self) -> bool:
        return self.on_base and self.base is None

    def halo(self, ratio: int) -> int:
        """The network's receptive field, and on a base that base's support too."""
        own = self.model.halo()
        own = max(own, ClassicalFuser(self._base_opts, self.mtf).halo(ratio)) if self.on_base else own
        return own + self._reach

    def support(self, ratio: int) -> tuple[int, int]:
        """The network's receptive field (its halo), on the MS and the pan alike."""
        return self.halo(ratio), self.halo(ratio)

    def fit(self, m: Moments | None, bands: int) -> None:
        """On a base not fitted yet: the scene's base from its statistics (:class:`glp.HPMBase`, at
        ``gain``); the windows then need the MS and pan only."""
        if self.needs_stats:
            self.base = HPMBase(glp.fit_hpm(m), tuple(float(s) for s in self.mtf.ms_sigmas(bands)),
                                self._base_opts.upsample, self.mtf.padding, self.gain)
            self.opts = self._fuse_opts

    def apply(self, t: WindowTensors, inner: tuple[slice, slice] | None = None) -> torch.Tensor:
        """``(B, C, H, W)``, or only the ``inner`` (row, col) slices of it: the convolutions
        then skip the rest of the halo (:meth:`nets.PanNet.forward`'s ``core``). With a blur to
        the nominal MTF, the network makes ``inner`` grown by the blur's reach (clipped to the
        window: there the scene ends, as in the whole image), which the blur then crops."""
        g = self.gain
        told = {"base": self.base} if self.on_base else {}
        core, crop = inner, None
        if self.excess is not None:
            size = tuple(t.pan.shape[-2:])
            spans = [sl.indices(n)[:2] for sl, n in zip(inner or (slice(None), slice(None)), size)]
            grown = [(max(0, a - self._reach), min(n, b + self._reach)) for (a, b), n in zip(spans, size)]
            core = tuple(slice(a, b) for a, b in grown)
            crop = tuple(slice(a - ga, b - ga) for (a, b), (ga, _) in zip(spans, grown))
        with torch.no_grad(), arithmetic(self.precision, self.device):
            phase = t.grid.phase if t.grid is not None else None
            out = self.model(t.ms_lr.to(self.device) * g, t.pan.to(self.device) * g, core, phase=phase,
                             **told).float().cpu()
        if crop is not None:
            try:
                out = sharp.to_nominal(out, self.excess)[..., crop[0], crop[1]]
            except ValueError as e:
                raise PansharpError(str(e)) from None
        return out if g == 1.0 else out / g

    def notes(self) -> list[str]:
        """What the fusing changes beyond the network (the blur to the nominal MTF), for the run's notes."""
        line = self.mtf and sharp.note(self.mtf, self.model.config.bands, self.sharpness, self.content_scale)
        return [line] if line else []

    def tags(self) -> dict[str, str]:
        tags = {"METHOD": "model", "MODEL": json.dumps(self.info), "PRECISION": self.precision}
        if self.mtf is not None:
            tags["SHARPNESS"] = json.dumps(sharp.describe(self.mtf, self.model.config.bands, self.sharpness,
                                                          self.content_scale))
        if self.base is not None:
            tags["BASE"] = json.dumps(self.base.describe())
        if self.scene_level is not None:
            tags["NORMALISATION"] = json.dumps({"input_level": self.info.get("input_level"),
                                                "scene_level": round(self.scene_level, 6), "gain": round(self.gain, 6),
                                                "rule": "network(gain*ms, gain*pan)/gain, gain = input_level / "
                                                        "mean valid pan of the scene in [0, 1] units"})
        return tags


def level_gain(info: dict, pair: ScenePair) -> tuple[float, float | None]:
    """``(gain, scene level)`` for a model: ``input_level / scene level`` when the model records
    its input level, else ``(1, None)`` (the shipped models fuse their scenes as they were)."""
    from ..io.pairing import scene_level

    if info.get("input_level") is None:
        return 1.0, None
    level = scene_level(pair)
    return float(info["input_level"]) / level, level


Fuser = ClassicalFuser | ModelFuser


def fuse_whole(ms_lr: np.ndarray, ms_valid: np.ndarray, pan: np.ndarray, pan_valid: np.ndarray,
               grid: Grid | int, fuser: Fuser | ClassicalOptions, mtf: MTF) -> tuple[torch.Tensor, torch.Tensor]:
    """Fuse a whole image held in memory (the reference the windowed path must equal); ``grid``
    the MS's LR grid (an integer ratio: the center grid).

    Returns ``(fused (1, C, H, W), valid (H, W))``.
    """
    if isinstance(fuser, ClassicalOptions):
        fuser = ClassicalFuser(fuser, mtf)
    grid = as_grid(grid)
    t = prepare_tensors(ms_lr, ms_valid, pan, pan_valid, grid, fuser.opts, fuser.support(grid.ratio),
                        getattr(fuser, "mtf", mtf))
    m = None
    if fuser.needs_stats:
        m = Moments(ms_lr.shape[0], fuser.opts.moments)
        accumulate(m, t, mtf, grid, (slice(None), slice(None)), (slice(None), slice(None)), fuser.opts)
    fuser.fit(m, ms_lr.shape[0])
    return fuser.apply(t), t.valid


# ---------------------------------------------------------------- the statistics pass
# A scene's Moments, summed window by window over the cores of its windows (so that they do not
# depend on the window size), for the fusers that fit on the scene (needs_stats) and for an
# adaptation on a classical base (hpm_base); the next window is read on a second thread while
# this one is summed (GDAL releases the GIL; that thread alone touches the datasets).


def scene_halo(fuser: Fuser, pair: ScenePair) -> int:
    """The halo of pan pixels read around each window: the fuser's, and one LR pixel more when
    the MS grid is off the center phase (its taps and footprints then reach up to ``r`` pan
    pixels further on one side)."""
    return fuser.halo(pair.ratio) + (pair.ratio if any(pair.lr_phase) else 0)


def read_window(reader: SceneReader, sw: SceneWindow, pair: ScenePair, fuser: Fuser) -> WindowTensors:
    """One window of the scene (its halo included) as ``fuser``'s inputs, but for the interpolated
    MS and the GLP methods' low-pass pan (:func:`with_ms_up`, :func:`with_pan_low`: added by
    :func:`accumulate` where its moments read them and by :meth:`ClassicalFuser.apply`; a network
    interpolates its MS itself). Both on the fusing thread, which has time to spare: this thread
    also decodes the scene and encodes the output (at 4096², ``mtf-glp-hpm``'s fusing waited on it
    for about 0.6 s under cProfile)."""
    pan, pan_valid = reader.read_pan(sw.read)
    ms, ms_valid = reader.read_ms(sw.read_lr)
    return prepare_tensors(ms, ms_valid, pan, pan_valid, pair.grid, fuser.opts, fuser.support(pair.ratio),
                           getattr(fuser, "mtf", None), upsample_ms=False, lowpass=False)


def scene_moments(reader: SceneReader, pair: ScenePair, fuser: Fuser, mtf: MTF, wins: list[SceneWindow],
                  progress: Callable[[int, int], None] | None = None) -> Moments:
    """The moments ``fuser`` fits on, over the cores of ``wins`` (``progress(done, total)``
    after each window). Raises :class:`PansharpError` when no pixel of the pan over the MS is
    valid."""
    m = Moments(pair.bands, fuser.opts.moments)
    with ThreadPoolExecutor(1) as io:  # reads the next window while this one is summed
        ahead = io.submit(read_window, reader, wins[0], pair, fuser) if wins else None
        for k, sw in enumerate(wins, 1):
            t = ahead.result()
            ahead = io.submit(read_window, reader, wins[k], pair, fuser) if k < len(wins) else None
            accumulate(m, t, mtf, pair.grid, sw.inner, sw.inner_lr, fuser.opts)
            if progress:
                progress(k, len(wins))
    if m.n < 2:
        raise PansharpError(f"{pair.pan_path}: no valid pixel in the pan over the MS (all nodata or NaN)")
    return m


def hpm_base(pair: ScenePair, mtf: MTF, upsample: str = "bicubic", window: int = 1024) -> HPMBase:
    """The :class:`methods.glp.HPMBase` of ``pair`` under ``mtf`` (at gain 1): the statistics
    ``--method mtf-glp-hpm`` fits, from the same pass over the scene (windows of ``window`` pan
    pixels; the sums do not depend on it beyond float64 rounding)."""
    mtf.check_fits(pair.pan_shape, pair.bands, pair.pan_path)  # a kernel the scene cannot hold: refused, not allocated
    fuser = ClassicalFuser(ClassicalOptions(method="mtf-glp-hpm", upsample=upsample), mtf)
    wins = list(iter_scene_windows(pair.pan_shape, pair.ratio, window, scene_halo(fuser, pair)))
    with SceneReader(pair) as reader:
        m = scene_moments(reader, pair, fuser, mtf, wins)
    try:
        params = glp.fit_hpm(m)
    except PansharpError as e:  # the method's own words, with the scene they are about
        raise type(e)(f"{pair.ms_path}: {e}") from None
    return HPMBase(params, tuple(float(s) for s in mtf.ms_sigmas(pair.bands)), upsample, mtf.padding)


MakeFuser = Callable[[ScenePair, Path | None], tuple["Fuser", MTF]]  # (pair, the output it is for)


def classical_fuser(opts: ClassicalOptions, mtf: MTFSettings) -> MakeFuser:
    """A factory of classical fusers: the method of ``opts`` with the MTF of ``mtf`` at each
    pair's ratio."""
    def make(pair: ScenePair, output: Path | None = None) -> tuple[Fuser, MTF]:
        m = mtf_for_pair(mtf, pair)
        return ClassicalFuser(opts, m), m
    return make


def model_fuser(path: Path | None, mtf: MTFSettings = MTFSettings(), device: str = "auto",
                precision: str = "fp32", sharpness: str | None = None) -> tuple[MakeFuser, Path]:
    """A factory of network fusers, and the weights file it loaded (once; the shipped default
    model when ``path`` is None). Each pair's band count and ratio are checked against the
    model. The MTF recorded with the output (what ``score`` measures with) is ``mtf`` when it
    was chosen, else the pair's sensor MTF (:func:`mtf_estimate.mtf_for_pair`). ``sharpness``
    None: the one the model records (an adaptation's, saved by ``--adapt-save``), else ``pan``."""
    from ..learn.device import resolve_device
    from ..learn.weights import default_model, load_model

    shipped = path is None
    path = Path(path) if path is not None else default_model()
    net, info = load_model(path)
    dev = resolve_device(device)
    cfg = net.config
    ways = ("learn on the scene itself with --adapt, or name a classical --method" if shipped
            else "name a classical --method, or learn on the scene with --adapt")

    def make(pair: ScenePair, output: Path | None = None) -> tuple[Fuser, MTF]:
        if cfg.bands != pair.bands:
            raise PansharpError(f"{path}: the {'shipped default ' if shipped else ''}model expects {cfg.bands} MS bands, "
                                f"{pair.ms_path} has {pair.bands}: {ways} (or select bands with -b/--bidx)")
        if cfg.ratio != pair.ratio:
            raise PansharpError(f"{path}: the {'shipped default ' if shipped else ''}model was trained at ratio "
                                f"{cfg.ratio}, the scene's ratio is {pair.ratio}: {ways}")
        m = mtf_for_pair(mtf, pair)  # chosen, else the sensor's (not the model's training blur)
        gain, level = level_gain(info, pair)
        mode = sharpness or info.get("sharpness") or "pan"
        return ModelFuser(net, info, dev, gain, level, precision, mtf=m, sharpness=mode,
                          content_scale=sharp.content_scale(pair, mode)), m
    return make, Path(info["path"])


def adapt_fuser(mtf: MTFSettings, opts, device: str = "auto", save: Path | None = None, overwrite: bool = False,
                progress: Callable[[int, int, float], None] | None = None, resumable: bool = True,
                sharpness: str = "pan") -> MakeFuser:
    """A factory of fusers that first learn on each pair (:func:`adapt.adapt`), then fuse it
    with what they learnt, both in ``opts.precision``; ``save`` also writes the adapted weights
    (``--adapt-save``). With ``resumable``, the training checkpoints beside the output
    (:func:`adapt.checkpoint_path`), so that the identical command continues a stopped run; the
    checkpoint goes once the output is written. ``sharpness``: :class:`ModelFuser`'s, recorded
    with the weights."""
    from ..learn import adapt as adapt_mod
    from ..learn.device import resolve_device

    dev = resolve_device(device)

    def make(pair: ScenePair, output: Path | None = None) -> tuple[Fuser, MTF]:
        ckpt = adapt_mod.checkpoint_path(output) if resumable and output is not None else None
        net, info, report, bases = _adapt_and_save([pair], mtf, opts, dev, progress, ckpt, save, overwrite, sharpness)
        level, m = report.levels[0], mtf_for_pair(mtf, pair)
        return (ModelFuser(net, info, dev, report.input_level / level, level, precision=opts.precision,
                           adapted=_adapted(info), checkpoint=ckpt, mtf=m, base=bases[0], sharpness=sharpness,
                           content_scale=sharp.content_scale(pair, sharpness)), m)
    return make


def _adapt_and_save(pairs: list[ScenePair], mtf: MTFSettings, opts, dev: torch.device, progress,
                    checkpoint: Path | None, save: Path | None, overwrite: bool, sharpness: str = "pan"):
    """:func:`adapt.adapt` on ``pairs``, then ``save`` the weights (``--adapt-save``), checked
    before the first step against the adaptation's key; never over the scenes or the weights
    the adaptation starts from. Returns ``(net, info, report, bases)``: each pair's base at gain 1
    (None on the interp base), for its fusing to reuse rather than refit."""
    from ..learn import adapt as adapt_mod

    inputs = [f for p in pairs for f in (p.ms_path, p.pan_path)] + adapt_mod.starting_weights(opts)

    def check(key: str) -> None:
        if save is not None:
            adapt_mod.check_save(save, overwrite, inputs, key)

    bases = None
    if opts.base != "interp":  # each scene's MTF-GLP-HPM statistics, as --method mtf-glp-hpm fits them
        bases = [hpm_base(p, mtf_for_pair(mtf, p)) for p in pairs]
    net, info, report = adapt_mod.adapt(pairs, mtf, opts, str(dev), progress, checkpoint, check, bases)
    info = info | {"sharpness": sharpness}  # how its products are fused: --model with these weights does the same
    if save is not None:
        info = info | {"path": str(Path(save).resolve()), "id": Path(save).stem}
        adapt_mod.save(save, net, info, overwrite, inputs=inputs)
    return net, info, report, bases or [None] * len(pairs)


def shared_adapt_fuser(pairs: list[ScenePair], mtf: MTFSettings, opts, device: str = "auto", save: Path | None = None,
                       overwrite: bool = False, progress: Callable[[int, int, float], None] | None = None,
                       checkpoint: Path | None = None, sharpness: str = "pan") -> MakeFuser:
    """Learn once on tiles of all ``pairs`` (``--adapt-shared``), then fuse each scene with that
    model at its own level; ``save`` writes the weights; ``checkpoint`` makes the learning
    resumable (the caller removes it once the batch is done)."""
    from ..learn.device import resolve_device

    dev = resolve_device(device)
    net, info, report, bases = _adapt_and_save(pairs, mtf, opts, dev, progress, checkpoint, save, overwrite, sharpness)
    learnt = list(zip(pairs, bases, strict=True))  # the scenes learnt on, with their bases as learnt

    def make(pair: ScenePair, output: Path | None = None) -> tuple[Fuser, MTF]:
        gain, level = level_gain(info, pair)
        m = mtf_for_pair(mtf, pair)
        return (ModelFuser(net, info, dev, gain, level, precision=opts.precision, adapted=_adapted(info), mtf=m,
                           base=next((b for p, b in learnt if p is pair), None), sharpness=sharpness,
                           content_scale=sharp.content_scale(pair, sharpness)), m)
    return make


def _adapted(info: dict) -> dict:
    """What an adaptation did, for the summary and ``--json``: its report and the step it
    resumed from (0: a fresh start)."""
    return info["adapt"]["report"] | {"resumed_from": info["adapt"]["resumed_from"]}
