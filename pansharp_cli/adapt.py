"""Scene-adaptive training, behind ``pansharp infer --adapt``: learn on the scene, then fuse it.

The method needs no ground truth, so it can learn on the very scene a user wants fused
(Wang & Davies 2024: GDD + pan-tilt EI, SURE-Poisson when the data are photon-noisy). Steps:

1. **Level.** The scene's radiometric level is the mean of its valid pan pixels in [0, 1]
   units, streamed over the pan (:func:`scene_level`). Every input of the network is multiplied
   by ``gain = input_level / level`` and every output divided by it, so the network always
   sees a scene at the same level whatever its bit depth or brightness, and fusing
   ``a·(MS, pan)`` gives ``a·fused`` (the learned path is invariant to the radiometric scale).
   ``input_level`` is stored with the weights; a model fine-tuned from another keeps that
   model's level.
2. **Tiles.** Up to ``tiles`` windows of ``tile`` pan pixels, on a grid aligned to the ratio,
   are read from the scene at full resolution (pan and the LR-MS under it) and kept in memory:
   memory is bounded by ``tiles × tile²`` whatever the scene size. Windows holding any nodata
   are skipped; which windows are used is drawn from ``seed``.
3. **Physics.** The MTF from ``--sensor``/``--sigma`` (default σ = ratio), the SRF by least
   squares of the degraded pan on the LR-MS (``regress``, the default here: Landsat's pan does
   not cover its NIR band), ``average`` or ``fixed``.
4. **Training.** PanNet from the shipped model of the same band count and ratio when there is
   one (or the ``init`` weights), else from scratch with multiplicative detail; Adam, one tile
   per step in a seeded order, ``steps`` steps or until ``minutes`` have passed. The same seed
   gives the same weights on the same machine (a time budget does not). The loss is the paper's
   GDD + pan-tilt EI plus, with weight ``balance``, :class:`losses.BandBalanceLoss`: GDD fixes
   the detail only through the synthetic pan, so bands with a small SRF weight drift at full
   resolution (colour halos on Landsat-8/9 and WorldView); the prior keeps each band's detail
   close to one relative modulation.

The result is an ordinary model: :func:`save` writes it as safetensors + JSON, ``--model``
reads it back for the other scenes of a delivery.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from rasterio.windows import Window

from . import physics
from .errors import PansharpError, UsageError
from .losses import BandBalanceLoss, LossContext, TrainPhysics
from .nets import PanNet, PanNetConfig, highpass_size
from .objectives import build_loss
from .physics import MTF, MTFSettings
from .rasters import SceneReader, ScenePair, iter_blocks

DEFAULT_STEPS = 1000
DEFAULT_TILE = 128
DEFAULT_TILES = 48
DEFAULT_LEVEL = 0.25  # the input level of a model trained from scratch
DEFAULT_BALANCE = 0.02  # weight of the band-balance prior (see losses.BandBalanceLoss)
SRF_CHOICES = ("regress", "average", "fixed")
Progress = Callable[[int, int, float], None]  # (step, total, loss)


@dataclass(frozen=True)
class AdaptOptions:
    """Settings of one adaptation (all recorded in the output's tags)."""

    steps: int = DEFAULT_STEPS
    minutes: float | None = None  # stop at this wall time instead (not repeatable)
    seed: int = 0
    tile: int = DEFAULT_TILE  # pan pixels
    tiles: int = DEFAULT_TILES
    group: str = "pan-tilt"
    range_fraction: float = 0.1
    srf: str = "regress"
    srf_weights: tuple[float, ...] | None = None
    gain: float = 0.0  # Poisson gain of the data in [0, 1] units; > 0 trains with SURE
    lr: float = 1e-3
    init: str | None = None  # weights to start from; None: the shipped model that fits, else scratch; "scratch"
    detail: str = "mul"  # a model from scratch: multiplicative detail (default) or additive (PanNet)
    balance: float = DEFAULT_BALANCE  # weight of losses.BandBalanceLoss (0: the paper's GDD + EI only)

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise UsageError(f"--adapt-steps {self.steps}: must be at least 1")
        if self.minutes is not None and not self.minutes > 0:
            raise UsageError(f"--adapt-minutes {self.minutes:g}: must be above 0")
        if self.tile < 16 or self.tiles < 1:
            raise UsageError(f"adaptation needs tiles of at least 16 pixels (got {self.tile}) and at least one tile")
        if self.srf not in SRF_CHOICES:
            raise UsageError(f"--srf {self.srf}: adaptation takes {', '.join(SRF_CHOICES)}")
        if self.srf == "fixed" and not self.srf_weights:
            raise UsageError("--srf fixed needs --srf-weights")
        if self.gain < 0:
            raise UsageError(f"--gain {self.gain:g}: must be >= 0")
        if self.balance < 0:
            raise UsageError(f"--adapt-balance {self.balance:g}: must be >= 0")


@dataclass
class AdaptReport:
    """What an adaptation did (the tags and the summary say it)."""

    steps: int
    seconds: float
    first_loss: float  # mean over the first k = clamp(steps/10, 1, 50) steps
    last_loss: float  # mean over the last k steps
    seed: int
    init: str
    tiles: int
    tile: int
    levels: list[float]
    input_level: float
    srf: list[float]
    stopped_by: str  # "steps" or "minutes"
    curve: list[float] = field(default_factory=list)  # mean loss over each block of curve_every steps
    curve_every: int = 1

    def describe(self) -> dict:
        out = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        out["curve"] = [float(f"{v:.4g}") for v in self.curve]  # 4 significant digits
        return out


def loss_curve(losses: list[float], points: int = 100) -> tuple[list[float], int]:
    """``(curve, every)``: the mean of each block of ``every = ceil(len / points)`` losses, so
    that at most ``points`` values describe a run of any length (the last block may be shorter)."""
    every = max(1, math.ceil(len(losses) / points))
    return [sum(b) / len(b) for b in (losses[i:i + every] for i in range(0, len(losses), every))], every


def scene_level(pair: ScenePair) -> float:
    """Mean of the valid pan pixels of a scene, in [0, 1] units, streamed block by block."""
    total, count = 0.0, 0
    H, W = pair.pan_shape
    with SceneReader(pair) as reader:
        for win in iter_blocks(H, W, 1024):
            pan, valid = reader.read_pan(win)
            total += float(pan[0][valid].astype("float64").sum())
            count += int(valid.sum())
    if count == 0 or total <= 0:
        raise PansharpError(f"{pair.pan_path}: no valid positive pan pixel to set the radiometric level")
    return total / count


def _tile_side(pair: ScenePair, tile: int) -> int:
    r = pair.ratio
    side = min(tile, *pair.pan_shape)
    side -= side % r
    if side < 4 * r:
        raise PansharpError(f"{pair.pan_path}: the scene ({pair.pan_shape[0]}×{pair.pan_shape[1]}) is too small to "
                            f"learn from (tiles of at least {4 * r} pan pixels)")
    return side


def sample_tiles(pair: ScenePair, gain: float, side: int, count: int, seed: int) -> list[dict]:
    """Up to ``count`` windows of ``side`` pan pixels without nodata, drawn from ``seed``.

    Returns dicts of ``ms`` ``(C, side/r, side/r)`` and ``pan`` ``(1, side, side)`` float32
    tensors multiplied by ``gain``. Candidates: the grid of stride ``side`` and the same grid
    shifted by half a tile (both aligned to the ratio).
    """
    r = pair.ratio
    H, W = pair.pan_shape
    half = (side // 2) - (side // 2) % r
    origins = {(y, x) for off in (0, half) for y in range(off, H - side + 1, side) for x in range(off, W - side + 1, side)}
    order = sorted(origins)
    random.Random(seed).shuffle(order)
    tiles = []
    with SceneReader(pair) as reader:
        for y, x in order:
            pan, pv = reader.read_pan(Window(x, y, side, side))
            ms, mv = reader.read_ms(Window(x // r, y // r, side // r, side // r))
            if not (pv.all() and mv.all()):
                continue
            tiles.append({"ms": torch.from_numpy(ms) * gain, "pan": torch.from_numpy(pan) * gain})
            if len(tiles) == count:
                break
    return tiles


def _srf(opts: AdaptOptions, tiles: list[dict], mtf: MTF, bands: int) -> torch.Tensor:
    if opts.srf == "fixed":
        return physics.srf_fixed(list(opts.srf_weights), bands)
    if opts.srf == "average":
        return physics.srf_average(bands)
    xtx = torch.zeros(bands, bands, dtype=torch.float64)
    xty = torch.zeros(bands, dtype=torch.float64)
    kernel = mtf.pan_kernel().double()
    for t in tiles:
        x = t["ms"].double().reshape(bands, -1)
        y = physics.a_sr(t["pan"][None].double(), kernel, mtf.ratio, mtf.padding).reshape(-1)
        xtx += x @ x.T
        xty += x @ y
    return physics.solve_nonnegative(xtx, xty)


def shipped_init(bands: int, ratio: int) -> Path | None:
    """The shipped model with this band count and ratio (the default model first), if any."""
    from .weights import default_model, load_model, model_dirs

    candidates = []
    try:
        candidates.append(default_model())
    except PansharpError:
        pass
    for d in model_dirs():
        if d.is_dir():
            candidates += sorted(d.glob("*.safetensors"))
    for path in candidates:
        try:
            net, _ = load_model(path)
        except PansharpError:
            continue
        if (net.config.bands, net.config.ratio) == (bands, ratio):
            return path
    return None


def _initial_model(opts: AdaptOptions, bands: int, ratio: int, side: int) -> tuple[PanNet, str, float]:
    """``(model, what it started from, its input level)``."""
    from .weights import load_model

    path = None if opts.init == "scratch" else Path(opts.init) if opts.init else shipped_init(bands, ratio)
    if path is None:
        torch.manual_seed(opts.seed)
        net = PanNet(PanNetConfig(bands=bands, ratio=ratio, highpass=highpass_size(side), detail=opts.detail))
        return net, f"scratch (seed {opts.seed})", DEFAULT_LEVEL
    net, info = load_model(path)
    if (net.config.bands, net.config.ratio) != (bands, ratio):
        raise PansharpError(f"{path}: the initial model has {net.config.bands} bands at ratio {net.config.ratio}; "
                            f"the scene has {bands} at ratio {ratio}")
    return net, f"{info.get('id', path.stem)} ({info['path']})", float(info.get("input_level") or DEFAULT_LEVEL)


def adapt(pairs: list[ScenePair], mtf: MTFSettings, opts: AdaptOptions, device: str = "cpu",
          progress: Progress | None = None) -> tuple[PanNet, dict, AdaptReport]:
    """Train PanNet on tiles of ``pairs`` (one scene, or the scenes of a delivery that share a
    band count and ratio). Returns ``(model, info, report)``; ``info`` is the metadata saved
    with the weights (physics, input level, what the adaptation did)."""
    from .train import resolve_device

    first = pairs[0]
    for p in pairs[1:]:
        if (p.bands, p.ratio) != (first.bands, first.ratio):
            raise PansharpError(f"{p.ms_path}: {p.bands} bands at ratio {p.ratio}, but {first.ms_path} has "
                                f"{first.bands} at ratio {first.ratio}; one adapted model serves one kind of scene")
    bands, ratio = first.bands, first.ratio
    dev = resolve_device(device)
    m = mtf.for_pair(first)
    side = min(_tile_side(p, opts.tile) for p in pairs)
    for p in pairs:
        m.check_fits((side, side), bands, p.pan_path)
    net, init, input_level = _initial_model(opts, bands, ratio, side)
    levels = [scene_level(p) for p in pairs]
    per_scene = max(1, math.ceil(opts.tiles / len(pairs)))
    tiles = []
    for k, (p, level) in enumerate(zip(pairs, levels, strict=True)):
        tiles += sample_tiles(p, input_level / level, side, per_scene, opts.seed + k)
    tiles = tiles[: opts.tiles]
    if not tiles:
        raise PansharpError(f"{first.pan_path}: no {side}×{side} window without nodata to learn from")
    srf = _srf(opts, tiles, m, bands)
    gain = opts.gain * input_level / levels[0]  # the Poisson gain at the network's level
    phys = TrainPhysics(ratio, m.ms_kernel(bands), m.pan_kernel(), srf.float(), m.padding, gain, gain > 0).to(dev)
    loss = build_loss("gdd", opts.group, opts.range_fraction, bands=bands)
    if opts.balance > 0 and bands > 1:
        loss.parts.append(BandBalanceLoss(opts.balance))
    loss = loss.to(dev)
    net = net.to(dev).train()
    optim = torch.optim.Adam(net.parameters(), lr=opts.lr, weight_decay=1e-8)
    gen = torch.Generator().manual_seed(opts.seed + 1)
    dev_gen = torch.Generator(device=dev).manual_seed(opts.seed + 2)
    start = time.perf_counter()
    deadline = start + 60 * opts.minutes if opts.minutes is not None else math.inf
    total = opts.steps if opts.minutes is None else 10**9
    losses: list[float] = []
    step, stopped = 0, "steps"
    while step < total:
        if time.perf_counter() >= deadline:
            stopped = "minutes"
            break
        epoch, within = divmod(step, len(tiles))
        order = torch.randperm(len(tiles), generator=torch.Generator().manual_seed(opts.seed * 1_000_003 + epoch))
        t = tiles[int(order[within])]
        ctx = LossContext(net, t["ms"][None].to(dev), t["pan"][None].to(dev), phys, gen, dev_gen)
        value = sum(loss(ctx).values())
        if not torch.isfinite(value):
            raise PansharpError(f"adaptation diverged at step {step + 1} (loss {float(value)}); lower the learning "
                                "rate or check the scene")
        optim.zero_grad(set_to_none=True)
        value.backward()
        optim.step()
        step += 1
        losses.append(float(value.detach()))
        if progress:
            progress(step, opts.steps if opts.minutes is None else step, losses[-1])
    net.eval()
    k = max(1, min(50, step // 10))  # one tile's loss is noisy: report means over the first and last k steps
    report = AdaptReport(step, time.perf_counter() - start, sum(losses[:k]) / k, sum(losses[-k:]) / k, opts.seed, init,
                         len(tiles), side, levels, input_level, [float(v) for v in srf], stopped,
                         *loss_curve(losses))
    info = {"id": "adapted", "input_level": input_level,
            "physics": {"ratio": ratio, "mtf": m.describe(bands), "gain": opts.gain, "noisy": gain > 0,
                        "srf_mode": opts.srf, "srf": report.srf},
            "adapt": {"options": {k: v for k, v in asdict(opts).items()}, "report": report.describe(),
                      "scenes": [str(p.ms_path) for p in pairs]}}
    return net, info, report


def save(path: Path, model: PanNet, info: dict, overwrite: bool = False, inputs=()) -> Path:
    """Write an adapted model as safetensors + JSON metadata (``--adapt-save``), atomically;
    never over one of ``inputs``."""
    from .fsutil import check_not_an_input, check_output_file
    from .train import save_weights

    path = Path(path)
    if path.suffix != ".safetensors":
        raise UsageError(f"--adapt-save {path}: name a .safetensors file")
    check_not_an_input(path, inputs, option="--adapt-save")
    check_output_file(path, overwrite)
    save_weights(path, model, info)
    return path
