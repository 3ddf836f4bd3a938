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
   memory is bounded by ``tiles × tile²`` whatever the scene size. Windows with more than
   :data:`tiles.MAX_INVALID` nodata are skipped (the rest masked in the losses); which windows
   are used is drawn from ``seed``.
3. **Physics.** The MTF from ``--sensor``/``--sigma``, else the pair's own (its metadata or
   the estimate from the pair: :func:`mtf_estimate.mtf_for_pair`), the SRF by least
   squares of the degraded pan on the LR-MS (``regress``, the default here: Landsat's pan does
   not cover its NIR band), ``average`` or ``fixed``.
4. **Training.** PanNet from the shipped model of the same band count and ratio when there is
   one (or the ``init`` weights), else from scratch with multiplicative detail (:mod:`learn.starts`);
   on the ``mtf-glp-hpm`` base (``base``) its detail goes on that method's fusion of the scene and
   starts at zero, so the learning starts from MTF-GLP-HPM (:class:`methods.glp.HPMBase`); Adam, one tile
   per step in a seeded order, ``steps`` steps or until ``minutes`` have passed. The same seed
   gives the same weights on the same machine (a time budget does not). The loss is the paper's
   GDD + pan-tilt EI plus, with weight ``balance``, :class:`losses.BandBalanceLoss`: GDD fixes
   the detail only through the synthetic pan, so bands with a small SRF weight drift at full
   resolution (colour halos on Landsat-8/9 and WorldView); the prior keeps each band's detail
   close to one relative modulation.
5. **Held-out tiles** (``holdout`` > 0, a library option): that many more windows, sharing no
   pixel with the learning ones (``tiles.split_holdout``), are kept out of the learning; their loss
   (``stopping.held_loss``) is taken at step 0 and every :data:`HOLDOUT_EVERY` steps, and the learning
   stops before ``steps`` when ``patience`` of them in a row are not ``stopping.HOLDOUT_GAIN`` under the
   best (``stopping.plateaued``; ``stopped_by`` "holdout").

6. **Smaller tiles early** (``early_tile`` and ``early_steps``, a library option): the first
   ``early_steps`` steps learn on crops of ``early_tile`` pan pixels of their tiles
   (``tiles.crop_tile``), cheaper steps while the network is far from the scene.

The result is an ordinary model: :func:`save` writes it as safetensors + JSON, ``--model``
reads it back for the other scenes of a delivery.

**Resumable.** Given a ``checkpoint`` path (``infer`` uses :func:`checkpoint_path`, a hidden
file beside the output), the training state (weights, Adam, generator states, step, losses) is
written there atomically every :data:`CHECKPOINT_EVERY` steps, when SIGINT/SIGTERM/SIGHUP stop
it (at the end of the step in progress) and when training ends. The identical command then
continues from it, after a signal or a SIGKILL, and ends with the weights an uninterrupted run
of the same seed gives (tested); a checkpoint of any other adaptation (another scene, option,
starting model or version: :func:`adaptation_key`) is ignored and replaced. ``infer`` removes
it once the output is written.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from .. import __version__, signals
from ..physics import spectral
from ..errors import PansharpError, UsageError
from .losses import BALANCE_WEIGHT, BandBalanceLoss, TrainPhysics
from ..choices import BASES
from .nets import PanNet
from .starts import DEFAULT_LEVEL, initial_model as _initial_model, shipped_init, starting_weights  # noqa: F401
from .objectives import build_loss
from .precision import LEARN_PRECISIONS, learning_network
from .schedule import SCHEDULES, learning_rate
from ..physics.mtf_estimate import mtf_for_pair
from ..physics.kernels import MTFSettings
from ..io.pairing import SceneReader, ScenePair, check_ms_has_data, scene_level
from .stopping import held_loss, plateaued
from .tiles import MAX_INVALID, crop_tile, sample_tiles, split_holdout, tile_side, tiles_context

DEFAULT_STEPS = 1000
DEFAULT_TILE = 128
DEFAULT_TILES = 48
DEFAULT_BALANCE = BALANCE_WEIGHT  # weight of the band-balance prior: one constant, in learn/losses.py
SRF_CHOICES = ("regress", "average", "fixed")
CHECKPOINT_EVERY = 50  # steps between the checkpoints of a resumable adaptation
SEED_MAX = 2**63 - 1  # torch's generators take seeds in [0, 2**63)
HOLDOUT_EVERY = CHECKPOINT_EVERY  # steps between two losses of the held-out tiles (a checkpoint holds them all)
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
    schedule: str = "constant"  # the learning rate over the steps (learn/schedule.py); no CLI option: a measured lever
    precision: str = "fp32"  # the network's arithmetic while it learns (precision.learning_network); no CLI option
    batch: int = 1  # tiles per step (one EI transform for all of them); no CLI option: a measured lever
    holdout: int = 0  # tiles kept out of learning to stop on a plateau of their loss (0: stop by steps); no CLI option
    patience: int = 2  # held-out losses in a row without a better one (HOLDOUT_GAIN) that stop the learning
    early_tile: int = 0  # pan pixels of the crops the first early_steps steps learn on (0: whole tiles); no CLI option
    early_steps: int = 0
    base: str = "interp"  # what the network adds its detail to (methods/glp.py: HPMBase): "mtf-glp-hpm" starts from that method

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise UsageError(f"--adapt-steps {self.steps}: must be at least 1")
        if self.minutes is not None and not (self.minutes > 0 and math.isfinite(self.minutes)):
            raise UsageError(f"--adapt-minutes {self.minutes:g}: must be a finite number above 0")
        if not 0 <= self.seed <= SEED_MAX:
            raise UsageError(f"--seed {self.seed}: must be from 0 to 2**63 - 1 ({SEED_MAX})")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise UsageError(f"learning rate {self.lr:g}: must be a finite number above 0")

        if self.batch < 1:
            raise UsageError(f"tiles per step {self.batch}: must be at least 1")
        if self.holdout < 0 or self.patience < 1:
            raise UsageError(f"held-out tiles {self.holdout} and patience {self.patience}: need holdout >= 0 and "
                             "patience >= 1")
        if self.early_steps < 0 or (self.early_steps and not 16 <= self.early_tile < self.tile):
            raise UsageError(f"smaller tiles early ({self.early_tile} px for {self.early_steps} steps): need at least "
                             f"16 px and fewer than the tile's {self.tile}")
        if self.holdout and self.minutes is not None:
            raise UsageError("held-out tiles stop the learning on a plateau: give a number of steps, not minutes")
        if self.tile < 16 or self.tiles < 1:
            raise UsageError(f"adaptation needs tiles of at least 16 pixels (got {self.tile}) and at least one tile")
        if self.schedule not in SCHEDULES or (self.schedule != "constant" and self.minutes is not None):
            raise UsageError(f"learning-rate schedule {self.schedule!r}: choose from {', '.join(SCHEDULES)} "
                             "(a decaying one needs a number of steps, not minutes)")
        if self.precision not in LEARN_PRECISIONS:
            raise UsageError(f"learning precision {self.precision!r}: choose from {', '.join(LEARN_PRECISIONS)}")
        if self.base not in BASES:
            raise UsageError(f"--adapt-base {self.base}: choose from {', '.join(BASES)}")
        if self.srf not in SRF_CHOICES:
            raise UsageError(f"--srf {self.srf}: adaptation takes {', '.join(SRF_CHOICES)}")
        if self.srf == "fixed" and not self.srf_weights:
            raise UsageError("--srf fixed needs --srf-weights")
        if not (self.gain >= 0 and math.isfinite(self.gain)):
            raise UsageError(f"--gain {self.gain:g}: must be a finite number >= 0")
        if not (self.balance >= 0 and math.isfinite(self.balance)):
            raise UsageError(f"--adapt-balance {self.balance:g}: must be a finite number >= 0")
        if not 0 < self.range_fraction <= 1:
            raise UsageError(f"range fraction {self.range_fraction:g}: must be in (0, 1]")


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
    stopped_by: str  # "steps", "minutes" or "holdout" (a plateau of the held-out tiles' loss)
    curve: list[float] = field(default_factory=list)  # mean loss over each block of curve_every steps
    curve_every: int = 1
    held: list[float] = field(default_factory=list)  # loss of the held-out tiles every HOLDOUT_EVERY steps
    held_tiles: int = 0

    def describe(self) -> dict:
        out = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        out["curve"] = [float(f"{v:.4g}") for v in self.curve]  # 4 significant digits
        return out


def loss_curve(losses: list[float], points: int = 100) -> tuple[list[float], int]:
    """``(curve, every)``: the mean of each block of ``every = ceil(len / points)`` losses, so
    that at most ``points`` values describe a run of any length (the last block may be shorter)."""
    every = max(1, math.ceil(len(losses) / points))
    return [sum(b) / len(b) for b in (losses[i:i + every] for i in range(0, len(losses), every))], every


def checkpoint_path(output: Path) -> Path:
    """The checkpoint of the adaptation behind ``output``: ``.<name>.adapt.safetensors`` beside it."""
    output = Path(output)
    return output.with_name(f".{output.name}.adapt.safetensors")


def adaptation_key(pairs: list[ScenePair], opts: AdaptOptions, mtf: dict, init: Path | None, device: str,
                   side: int) -> str:
    """SHA-256 of everything an adaptation's result depends on: the scenes (their files'
    :func:`fsutil.fingerprint`, bands, block, scales, ratio), the options, the MTF, the starting
    weights (their sha256), the device type and tile side, and pansharp's version. A checkpoint
    continues only the adaptation with the same key."""
    from ..io.fsutil import fingerprint, sha256

    doc = {"version": __version__, "options": asdict(opts), "mtf": mtf, "device": device, "side": side,
           "init": sha256(init) if init is not None else None,
           "scenes": [{"ms": fingerprint(p.ms_path), "pan": fingerprint(p.pan_path), "ratio": p.ratio,
                       "bands": list(p.ms_bands) if p.ms_bands else None, "ms_block": p.ms_block,
                       **({"align": p.align} if p.align != "geo" else {}),
                       "scales": [p.ms_radiometry.scale, p.pan_radiometry.scale]} for p in pairs]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


@dataclass
class _State:
    """What a training run holds between steps (all of it checkpointed)."""

    net: PanNet
    optim: torch.optim.Optimizer
    gen: torch.Generator
    dev_gen: torch.Generator
    step: int = 0
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0  # training time before this process (for --adapt-minutes)
    held: list[float] = field(default_factory=list)  # the held-out tiles' loss at steps 0, HOLDOUT_EVERY, ...


def _save_state(path: Path, key: str, st: _State, done: bool) -> None:
    from . import checkpoint

    tensors = checkpoint.prefixed("model", st.net.state_dict())
    t_opt, m_opt = checkpoint.optimizer_tensors(st.optim, "optim")
    tensors |= t_opt | {"rng.gen": st.gen.get_state(), "rng.dev_gen": st.dev_gen.get_state().cpu(),
                        "losses": torch.tensor(st.losses, dtype=torch.float64),
                        "held": torch.tensor(st.held, dtype=torch.float64)}
    checkpoint.save(path, tensors, {"kind": "adapt-checkpoint", "key": key, "step": st.step, "done": done,
                                    "seconds": st.seconds, "optim": m_opt, "model": st.net.config.to_dict()})


def _load_state(path: Path, key: str, st: _State) -> bool:
    """Restore ``st`` from ``path`` when it is the checkpoint of the same adaptation."""
    from . import checkpoint

    meta = checkpoint.read_metadata(path)
    if meta is None or meta.get("kind") != "adapt-checkpoint" or meta.get("key") != key:
        return False
    tensors, meta = checkpoint.load(path)
    st.net.load_state_dict(checkpoint.unprefixed("model", tensors))
    checkpoint.restore_optimizer(st.optim, "optim", tensors, meta["optim"])
    st.gen.set_state(tensors["rng.gen"])
    st.dev_gen.set_state(tensors["rng.dev_gen"])
    st.step, st.seconds = int(meta["step"]), float(meta.get("seconds", 0.0))
    st.losses = [float(v) for v in tensors["losses"]]
    st.held = [float(v) for v in tensors["held"]] if "held" in tensors else []
    return True


def adapt(pairs: list[ScenePair], mtf: MTFSettings, opts: AdaptOptions, device: str = "cpu",
          progress: Progress | None = None, checkpoint: Path | None = None,
          before_training: Callable[[str], None] | None = None, bases: list | None = None
          ) -> tuple[PanNet, dict, AdaptReport]:
    """Train PanNet on tiles of ``pairs`` (one scene, or the scenes of a delivery that share a
    band count and ratio). Returns ``(model, info, report)``; ``info`` is the metadata saved
    with the weights (physics, input level, what the adaptation did). With ``checkpoint`` the
    training is resumable (module docstring); a stop signal then raises
    :class:`signals.Interrupted` once the checkpoint is written. ``before_training(key)`` is
    called with the :func:`adaptation_key` before the first step (to check an output that
    depends on it, e.g. :func:`check_save`). ``bases``: on a classical base (``opts.base``), each
    pair's :class:`methods.glp.HPMBase` at gain 1 (:func:`methods.fusers.hpm_base` makes them)."""
    from .device import resolve_device

    first = pairs[0]
    for p in pairs[1:]:
        if (p.bands, p.ratio) != (first.bands, first.ratio):
            raise PansharpError(f"{p.ms_path}: {p.bands} bands at ratio {p.ratio}, but {first.ms_path} has "
                                f"{first.bands} at ratio {first.ratio}; one adapted model serves one kind of scene")
    bands, ratio = first.bands, first.ratio
    dev = resolve_device(device)
    mtfs = [mtf_for_pair(mtf, p) for p in pairs]  # each scene's own physics (a delivery may mix sensors)
    m = mtfs[0]
    side = min(tile_side(p, opts.tile) for p in pairs)
    crop = min(side, opts.early_tile - opts.early_tile % ratio) if opts.early_steps else side
    for p, mk in zip(pairs, mtfs, strict=True):
        mk.check_fits((crop, crop), bands, p.pan_path)
    for p in pairs:  # the file at fault is named: an MS without data, before the pan's level
        with SceneReader(p) as reader:
            check_ms_has_data(reader, p)
    net, init, input_level, init_file = _initial_model(opts, bands, ratio, side)
    levels = [scene_level(p) for p in pairs]
    per_scene = max(1, math.ceil(opts.tiles / len(pairs)))
    per_held = math.ceil(opts.holdout / len(pairs))
    tiles, held = [], []
    for k, (p, level) in enumerate(zip(pairs, levels, strict=True)):
        drawn = sample_tiles(p, input_level / level, side, per_scene + 4 * per_held, opts.seed + k)
        mine, out = split_holdout([t | {"scene": k} for t in drawn], per_scene, per_held)
        if per_held and (len(out) < per_held or not mine):
            raise PansharpError(f"{p.pan_path}: too small to hold {per_held} tiles of {side}×{side} out of the learning "
                                f"and still learn ({len(drawn)} windows): stop by steps instead")
        tiles, held = tiles + mine, held + out
    tiles, held = tiles[: opts.tiles], held[: opts.holdout]
    if not tiles:
        raise PansharpError(f"{first.pan_path}: no {side}×{side} window with at most {MAX_INVALID:.0%} nodata to learn "
                            "from (a smaller --adapt-tile finds room between the holes)")
    srfs = [spectral.srf_for_tiles(opts.srf, bands, [t for t in tiles if t["scene"] == k] or tiles, mk, opts.srf_weights,
                                   pairs[k].grid)
            for k, mk in enumerate(mtfs)]
    srf = srfs[0]
    gains = [opts.gain * input_level / level for level in levels]  # the Poisson gain at the network's level
    if (opts.base != "interp") != (bases is not None and len(bases) == len(pairs)):
        raise PansharpError(f"an adaptation on the {opts.base} base needs one base per scene (methods.fusers.hpm_base)"
                            if opts.base != "interp" else "bases were given to an adaptation on the interp base")
    bases = ([b.at_gain(input_level / level) for b, level in zip(bases, levels, strict=True)]  # at the network's level
             if opts.base != "interp" else [None] * len(pairs))
    phys = [replace(TrainPhysics.on_grid(mk, bands, sk.float(), p.grid, g, g > 0).to(dev), base=b)  # each MS on its grid
            for p, mk, sk, g, b in zip(pairs, mtfs, srfs, gains, bases, strict=True)]
    gain = gains[0]
    loss = build_loss("gdd", opts.group, opts.range_fraction, bands=bands)
    if opts.balance > 0 and bands > 1:
        loss.parts.append(BandBalanceLoss(opts.balance))
    loss = loss.to(dev)
    net = net.to(dev).train()
    st = _State(net, torch.optim.Adam(net.parameters(), lr=opts.lr, weight_decay=1e-8),
                torch.Generator().manual_seed(opts.seed + 1), torch.Generator(device=dev).manual_seed(opts.seed + 2))
    described = [mk.describe(bands) for mk in mtfs]
    key = adaptation_key(pairs, opts, described[0] if len(pairs) == 1 else described, init_file, dev.type, side)
    if before_training is not None:
        before_training(key)
    resumed = checkpoint is not None and _load_state(checkpoint, key, st)
    resumed_from = st.step if resumed else 0
    start, before = time.perf_counter(), st.seconds

    def now() -> _State:  # st, its training time (this process's and before) brought up to date
        st.seconds = before + time.perf_counter() - start
        return st

    learner = learning_network(st.net, opts.precision, dev)
    budget = 60 * opts.minutes if opts.minutes is not None else math.inf
    total = opts.steps if opts.minutes is None else 10**9
    stopped = "minutes" if st.step < total and st.seconds >= budget else "steps"

    def judge() -> None:  # the held-out loss, every HOLDOUT_EVERY steps (once: a resumed run has it)
        if held and st.step % HOLDOUT_EVERY == 0 and len(st.held) <= st.step // HOLDOUT_EVERY:
            st.held.append(held_loss(learner, held, loss, phys, dev, opts.seed))

    between_steps = True
    try:
        with signals.deferred() as stop:
            judge()
            while st.step < total:
                if now().seconds >= budget:
                    stopped = "minutes"
                    break
                if held and plateaued(st.held, opts.patience):
                    stopped = "holdout"
                    break
                stop.check()
                between_steps = False
                if opts.schedule != "constant":
                    for g in st.optim.param_groups:
                        g["lr"] = learning_rate(opts.lr, opts.schedule, st.step, opts.steps)
                _step(st, learner, tiles, loss, phys, dev, opts.seed, opts.batch,
                      crop if st.step < opts.early_steps else side)
                judge()
                between_steps = True
                if checkpoint is not None and st.step % CHECKPOINT_EVERY == 0:
                    _save_state(checkpoint, key, now(), done=False)
                if progress:
                    progress(st.step, opts.steps if opts.minutes is None else st.step, st.losses[-1])
    except signals.Interrupted as e:
        if checkpoint is not None and between_steps:
            _save_state(checkpoint, key, now(), done=False)
            e.note = f"adaptation checkpoint saved at step {st.step}: the same command continues from it"
        elif checkpoint is not None:
            e.note = "the adaptation's last checkpoint stands: the same command continues from it"
        raise
    except PansharpError:
        if checkpoint is not None:
            Path(checkpoint).unlink(missing_ok=True)  # a rerun would fail the same way
        raise
    now()
    if checkpoint is not None and st.step > resumed_from:
        _save_state(checkpoint, key, st, done=True)  # a stop while fusing does not train again
    net.eval()
    step, losses = st.step, st.losses
    k = max(1, min(50, step // 10))  # one tile's loss is noisy: report means over the first and last k steps
    report = AdaptReport(step, st.seconds, sum(losses[:k]) / k, sum(losses[-k:]) / k, opts.seed, init,
                         len(tiles), side, levels, input_level, [float(v) for v in srf], stopped,
                         *loss_curve(losses), [float(f"{v:.6g}") for v in st.held], len(held))
    info = {"id": "adapted", "input_level": input_level,
            "physics": {"ratio": ratio, "mtf": m.describe(bands), "gain": opts.gain, "noisy": gain > 0,
                        **({"base": bases[0].describe()} if bases[0] is not None else {}),
                        "srf_mode": opts.srf, "srf": report.srf,
                        **({"per_scene": [{"scene": str(p.ms_path), "mtf": d, "srf": [float(v) for v in sk]}
                                          for p, d, sk in zip(pairs, described, srfs, strict=True)]}
                           if len(pairs) > 1 else {})},
            "adapt": {"options": {k: v for k, v in asdict(opts).items()}, "report": report.describe(),
                      "scenes": [str(p.ms_path) for p in pairs], "resumed_from": resumed_from, "key": key,
                      "init_file": str(init_file) if init_file is not None else None}}
    return net, info, report


def _step(st: _State, net: Callable[..., torch.Tensor], tiles: list[dict], loss, phys: list[TrainPhysics],
          dev: torch.device, seed: int, batch: int = 1, side: int | None = None) -> None:
    """One optimiser step of ``st.net`` (called as ``net``: :func:`precision.learning_network`)
    on the ``batch`` tiles the seeded order gives step ``st.step`` (tile ``st.step·batch + k`` of
    an endless sequence of seeded permutations), each under the physics of its scene
    (``phys[tile["scene"]]``): the tiles of one scene go through the loss together (one EI
    transform for them all), and the loss is the mean over the step's tiles. With ``side``
    under the tiles' own, each learns on a crop of that many pan pixels (:func:`crop_tile`, drawn
    from the seed and the step)."""
    picked = []
    for k in range(batch):
        epoch, within = divmod(st.step * batch + k, len(tiles))
        order = torch.randperm(len(tiles), generator=torch.Generator().manual_seed(seed * 1_000_003 + epoch))
        picked.append(tiles[int(order[within])])
    if side is not None:
        ratio = phys[0].ratio
        picked = [crop_tile(t, side, ratio, (seed * 7_919 + st.step * batch + k) % 2**63) for k, t in enumerate(picked)]
    value = 0.0
    for scene in sorted({t["scene"] for t in picked}):
        group = [t for t in picked if t["scene"] == scene]
        ctx = tiles_context(net, group, phys[scene], st.gen, st.dev_gen, dev)
        value = value + sum(loss(ctx).values()) * (len(group) / batch)
    if not torch.isfinite(value):
        raise PansharpError(f"adaptation diverged at step {st.step + 1} (loss {float(value)}); lower the learning "
                            "rate or check the scene")
    st.optim.zero_grad(set_to_none=True)
    value.backward()
    st.optim.step()
    st.step += 1
    st.losses.append(float(value.detach()))


def check_save(path: Path, overwrite: bool = False, inputs=(), key: str | None = None) -> None:
    """Refuse an ``--adapt-save`` target that would destroy something: not a ``.safetensors``
    name, one of ``inputs`` (the scenes, the starting weights), pansharp's models folder, a
    device or FIFO, an existing file without ``overwrite`` (unless it holds the result of this
    very adaptation, ``key``: what a stopped identical run left), or, with ``overwrite``, an
    existing file that is not pansharp weights."""
    from .checkpoint import read_metadata
    from ..io.fsutil import check_not_an_input, check_output_file

    path = Path(path)
    check_not_an_input(path, inputs, option="--adapt-save")
    if path.suffix != ".safetensors":
        raise UsageError(f"--adapt-save {path}: name a .safetensors file")
    meta = read_metadata(path) if path.is_file() else None
    ours = meta is not None and meta.get("kind") == "weights"
    same_run = ours and key is not None and (meta.get("adapt") or {}).get("key") == key
    check_output_file(path, overwrite or same_run or (key is None and ours and _adapted(meta)))
    if path.is_file() and not ours:
        raise UsageError(f"--adapt-save {path}: exists and is not pansharp weights; --overwrite replaces only "
                         "weights pansharp wrote: choose another name")


def _adapted(meta: dict) -> bool:
    """Weights an adaptation wrote (the final check, with its key, comes before training)."""
    return bool((meta.get("adapt") or {}).get("key"))


def save(path: Path, model: PanNet, info: dict, overwrite: bool = False, inputs=()) -> Path:
    """Write an adapted model as safetensors + JSON metadata (``--adapt-save``), atomically;
    never over one of ``inputs`` or its starting weights (:func:`check_save`)."""
    from .weights import save_weights

    path = Path(path)
    start = info.get("adapt", {}).get("init_file")
    check_save(path, overwrite, (*inputs, *([Path(start)] if start else [])), info.get("adapt", {}).get("key"))
    save_weights(path, model, info)
    return path
