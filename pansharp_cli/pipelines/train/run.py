"""A run of ``pansharp train``: unsupervised training of PanNet on prepared tiles, new or resumed.

Defaults follow ``SPEC.md`` §5: Adam, lr 1e-3, weight decay 1e-8, lr × 0.9 every 500 epochs,
batch size 1, one transform per step. The physics (ratio, MTF, padding, gain, and the LR tiles' grid phase,
``lr_phase``: ``prepare --lr-phase``) comes from the ``prepare`` manifest; ``noise="auto"`` switches the MC terms to SURE when the gain is above 0.

Run folder: ``config.json`` (everything needed to rebuild the model and repeat the run, with
the git commit), ``checkpoint.safetensors`` (model, optimisers, generator states, step; written
atomically every ``checkpoint_every`` steps, at the end and when stopped by
Ctrl-C, SIGTERM or SIGHUP at the end of the step in progress), ``model.safetensors``
(final weights with their config), ``metrics.jsonl`` and ``curve.png`` (:mod:`learn.runlog`).

Determinism: the network is initialised from ``seed``; the order of epoch ``e`` is a
permutation drawn from a generator seeded by ``(seed, e)``; transforms, noise and SURE probes
come from generators whose states are checkpointed. A resumed run therefore continues with
exactly the steps an uninterrupted one would have taken (tested on CPU).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from ... import __version__, signals
from ...learn import checkpoint, distributed, runlog
from ...metrics import indices as metrics
from ...physics import spectral
from ...learn.data import TileSet
from ...learn.distributed import SINGLE, World
from ...errors import PansharpError, UsageError
from ...io.fsutil import check_not_an_input, check_output_dir, sha256, write_json
from ...learn.losses import LossContext, TrainPhysics
from ...learn.objectives import build_loss
from ...learn.nets import PanNet, PanNetConfig, highpass_size
from ...physics.kernels import MTF, MTFSettings
from ...tiling.grid import Grid
from .config import (CHECKPOINT_FILE, CONFIG_FILE, DEFAULT_EPOCHS, WEIGHTS_FILE, Progress, RunComplete, TrainConfig,
                     TrainingInterrupted, TrainReport, git_commit)
from ...learn.weights import load_model
from ...learn.weights import resolve as weights_resolve
from ...learn.device import resolve_device
from ...learn.weights import save_weights

def _mtf(params: dict) -> MTF:
    """The MTF a ``prepare`` manifest records (a sigma, a sensor or estimated gains)."""
    return MTFSettings.from_record(params.get("mtf", {})).build(int(params.get("ratio", 4)))


@dataclass
class _Run:
    """Everything a training run holds in memory."""

    cfg: TrainConfig
    run: Path
    device: torch.device
    train_set: TileSet
    test_set: TileSet
    model: PanNet
    loss: torch.nn.Module
    phys: TrainPhysics
    opt: torch.optim.Optimizer
    aux_opt: torch.optim.Optimizer | None
    gen: torch.Generator
    dev_gen: torch.Generator
    steps_per_epoch: int
    total_steps: int
    step: int = 0
    world: World = SINGLE


def _describe(r: _Run, srf: torch.Tensor, noisy: bool, mtf: MTF) -> dict:
    return {"config": asdict(r.cfg), "model": r.model.config.to_dict(),
            "physics": {"ratio": mtf.ratio, "mtf": mtf.describe(r.train_set.bands), "gain": r.phys.gain,
                        "noisy": noisy, "srf_mode": r.cfg.srf, "srf_initial": [float(v) for v in srf]},
            "tiles": {"path": str(Path(r.cfg.tiles).resolve()), "manifest_sha256": r.train_set.manifest_sha256(),
                      "mode": r.train_set.manifest.get("mode"), "bands": r.train_set.bands,
                      "tile_shape": r.train_set.tile_shape, "train": len(r.train_set), "test": len(r.test_set)},
            "init": None if r.cfg.init is None else {"path": str(Path(r.cfg.init).resolve()),
                                                     "sha256": sha256(weights_resolve(Path(r.cfg.init)))},
            "steps_per_epoch": r.steps_per_epoch, "total_steps": r.total_steps,
            "git_commit": git_commit(), "version": __version__, "torch": torch.__version__,
            "device": str(r.device), "processes": r.world.size, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def _build(cfg: TrainConfig, run: Path, device_name: str, world: World = SINGLE) -> tuple[_Run, dict]:
    device = resolve_device(distributed.device_for(world, device_name))
    if world.parallel and cfg.batch_norm:
        raise UsageError("--batch-norm does not train data-parallel (each process would normalise its own share "
                         "of the batch); run one process, or leave batch norm off")
    train_set, test_set = TileSet(Path(cfg.tiles), "train"), TileSet(Path(cfg.tiles), "test")
    if len(train_set) == 0:
        raise PansharpError(f"{cfg.tiles}: the train split is empty")
    if test_set.bands is not None and test_set.bands != train_set.bands:
        raise PansharpError(f"{cfg.tiles}: train tiles have {train_set.bands} bands, test tiles {test_set.bands}")
    shape = train_set.tile_shape
    if cfg.batch_size > len(train_set):
        raise UsageError(f"--batch-size {cfg.batch_size}: the train split of {cfg.tiles} has {len(train_set)} tiles; "
                         f"a batch takes at most all of them (--batch-size {len(train_set)})")
    if shape is None and cfg.batch_size > 1:
        raise PansharpError(f"{cfg.tiles}: tiles of different sizes need --batch-size 1")
    loss = build_loss(cfg.loss, cfg.group, cfg.range_fraction, cfg.ei_weight, bands=train_set.bands)
    if loss.needs_reference and not train_set.has_reference:
        raise PansharpError(f"{cfg.tiles}: --loss {cfg.loss} needs reference tiles (prepare in simulate mode)")
    mtf = _mtf(train_set.parameters)
    grid = Grid(mtf.ratio, tuple(train_set.parameters.get("lr_phase") or (0.0, 0.0)))  # prepare --lr-phase
    noisy = cfg.noise == "poisson" or (cfg.noise == "auto" and train_set.gain > 0)
    if cfg.noise == "poisson" and train_set.gain <= 0:
        raise PansharpError(f"{cfg.tiles}: --noise poisson needs the gain of the data, and the manifest says 0")
    highpass = cfg.highpass or highpass_size(shape[0] if shape else 256)
    torch.manual_seed(cfg.seed)
    if cfg.init is not None:
        model, _ = load_model(Path(cfg.init))
        if (model.config.bands, model.config.ratio) != (train_set.bands, mtf.ratio):
            raise PansharpError(f"{cfg.init}: the initial model has {model.config.bands} bands at ratio "
                                f"{model.config.ratio}; the tiles have {train_set.bands} at ratio {mtf.ratio}")
        model = model.to(device)
    else:
        model = PanNet(PanNetConfig(bands=train_set.bands, ratio=mtf.ratio, features=cfg.features, blocks=cfg.blocks,
                                    batch_norm=cfg.batch_norm, highpass=highpass)).to(device)
    tiles = (train_set[i] for i in range(len(train_set)))
    srf_mode = "average" if cfg.srf == "joint" else cfg.srf  # joint: learnt jointly, from the average
    srf = spectral.srf_for_tiles(srf_mode, train_set.bands, tiles, mtf, cfg.srf_weights, grid)
    srf_t = torch.nn.Parameter(srf.float().to(device)) if cfg.srf == "joint" else srf.float().to(device)
    # tiles decimated off the center grid: the physics (and the network) at their phase
    phys = TrainPhysics.on_grid(mtf, train_set.bands, srf_t, grid, train_set.gain, noisy).to(device)
    loss = loss.to(device)
    params = list(model.parameters()) + ([srf_t] if cfg.srf == "joint" else [])
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    aux_params = list(loss.parameters())
    aux_opt = torch.optim.Adam(aux_params, lr=cfg.lr) if aux_params else None
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    dev_gen = torch.Generator(device=device).manual_seed(cfg.seed + 2 + 7919 * world.rank)  # noise: per process
    spe = math.ceil(len(train_set) / cfg.batch_size)
    total = cfg.steps if cfg.steps is not None else (cfg.epochs or DEFAULT_EPOCHS) * spe
    r = _Run(cfg, run, device, train_set, test_set, model, loss, phys, opt, aux_opt, gen, dev_gen, spe, total,
             world=world)
    return r, _describe(r, srf, noisy, mtf)


def _physics_info(r: _Run) -> dict:
    return {"ratio": r.phys.ratio, "mtf": _mtf(r.train_set.parameters).describe(r.train_set.bands),
            "gain": r.phys.gain, "noisy": r.phys.noisy, "srf_mode": r.cfg.srf,
            "srf": [float(v) for v in r.phys.srf.detach().cpu()]}


def _save_checkpoint(r: _Run, dev_states: list[torch.Tensor] | None = None) -> None:
    """Rank 0 writes the checkpoint; ``dev_states`` are every process's noise-generator states
    (:func:`distributed.gather_states`), one per rank, so that each continues its own stream."""
    tensors = checkpoint.prefixed("model", r.model.state_dict())
    t_opt, m_opt = checkpoint.optimizer_tensors(r.opt, "optim")
    tensors |= t_opt
    meta = {"kind": "checkpoint", "step": r.step, "model": r.model.config.to_dict(), "optim": m_opt,
            "config": asdict(r.cfg), "physics": _physics_info(r)}
    if r.aux_opt is not None:
        tensors |= checkpoint.prefixed("aux", r.loss.state_dict())
        t_aux, m_aux = checkpoint.optimizer_tensors(r.aux_opt, "auxoptim")
        tensors |= t_aux
        meta["auxoptim"] = m_aux
    if isinstance(r.phys.srf, torch.nn.Parameter):
        tensors["srf"] = r.phys.srf.data
    tensors["rng.gen"] = r.gen.get_state()
    tensors["rng.dev_gen"] = r.dev_gen.get_state()
    for k, state in enumerate(dev_states or []):
        tensors[f"rng.dev_gen.{k}"] = state
    checkpoint.save(r.run / CHECKPOINT_FILE, tensors, meta)


def _config_of(d: dict | None) -> PanNetConfig | None:
    """A stored model configuration (fields added later take their defaults)."""
    try:
        return PanNetConfig(**d) if d is not None else None
    except TypeError:
        return None


def _load_checkpoint(r: _Run) -> None:
    tensors, meta = checkpoint.load(r.run / CHECKPOINT_FILE)
    if meta.get("kind") != "checkpoint":
        raise PansharpError(f"{r.run / CHECKPOINT_FILE}: not a training checkpoint")
    if _config_of(meta.get("model")) != r.model.config:
        raise PansharpError(f"{r.run}: the checkpoint's model {meta.get('model')} does not match the tiles and config "
                            f"{r.model.config.to_dict()}")
    r.model.load_state_dict(checkpoint.unprefixed("model", tensors))
    checkpoint.restore_optimizer(r.opt, "optim", tensors, meta["optim"])
    if r.aux_opt is not None:
        r.loss.load_state_dict(checkpoint.unprefixed("aux", tensors))
        checkpoint.restore_optimizer(r.aux_opt, "auxoptim", tensors, meta["auxoptim"])
    if isinstance(r.phys.srf, torch.nn.Parameter):
        r.phys.srf.data.copy_(tensors["srf"])
    r.gen.set_state(tensors["rng.gen"])
    # each process its own noise stream (checkpoints before per-rank states: rank 0's for all)
    r.dev_gen.set_state(tensors.get(f"rng.dev_gen.{r.world.rank}", tensors["rng.dev_gen"]))
    r.step = int(meta["step"])


def evaluate(model: PanNet, tiles: TileSet, phys: TrainPhysics, device: torch.device) -> dict:
    """Mean of every applicable metric over a split (``metrics.evaluate`` per tile, float64), on
    outputs clipped to [0, 1] as ``infer`` writes them."""
    model.eval()
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    kernel = phys.pan_kernel.double().cpu()
    with torch.no_grad():
        for i in range(len(tiles)):
            b = tiles.batch([i], device)
            fused = model(b["ms"], b["pan"], phase=phys.phase).clamp(0, 1).double().cpu()
            pan = b["pan"].double().cpu()
            inputs = metrics.MetricInputs(ms=b["ms"].double().cpu(), pan=pan, pan_lr=phys.degrade(pan, kernel), ratio=phys.ratio,
                                          ref=None if b["ref"] is None else b["ref"].double().cpu())
            for k, v in metrics.evaluate_what_fits(fused, inputs)[0].items():
                v = float(v[0])
                if math.isfinite(v):
                    sums[k] = sums.get(k, 0.0) + v
                    counts[k] = counts.get(k, 0) + 1
    model.train()
    return {k: sums[k] / counts[k] for k in sums}


def _lr(cfg: TrainConfig, epoch: int) -> float:
    return cfg.lr * cfg.lr_decay ** (epoch // cfg.lr_decay_epochs)


def _order(cfg: TrainConfig, epoch: int, n: int) -> list[int]:
    g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch)
    return torch.randperm(n, generator=g).tolist()


def _loop(r: _Run, progress: Progress | None) -> TrainReport:
    """Run the remaining steps. A stop signal (SIGINT, SIGTERM, SIGHUP) is deferred to the end of
    the step it arrives in, then the checkpoint is written and :class:`TrainingInterrupted`
    raised: the checkpoint then holds a state that an uninterrupted run passes through, so a
    resumed run takes exactly the same steps. A second signal stops at once, keeping the last
    periodic checkpoint (a half-done step is never saved)."""
    start, first, last, final_eval, resumed = time.perf_counter(), None, None, None, r.step
    between_steps = True
    try:
        with signals.deferred() as stop:
            while r.step < r.total_steps:
                if r.world.parallel:  # every process stops at the same step boundary
                    signum = distributed.agree(stop.signum or 0, r.world, r.device if r.device.type == "cuda" else None)
                    if signum:
                        raise signals.Interrupted(signum)
                stop.check()
                between_steps = False
                rec = _step_once(r)
                between_steps = True
                first = rec["loss"] if first is None else first
                last = rec["loss"]
                if progress:
                    progress(r.step, r.total_steps, rec)
                epoch = rec["epoch"]
                end_of_epoch = r.step % r.steps_per_epoch == 0
                due = r.step % r.cfg.checkpoint_every == 0 or r.step == r.total_steps
                states = distributed.gather_states(r.dev_gen.get_state(), r.world) if due and r.world.parallel else None
                if not r.world.main:
                    continue
                if (end_of_epoch and (epoch + 1) % r.cfg.eval_every == 0) or r.step == r.total_steps:
                    if len(r.test_set):
                        final_eval = evaluate(r.model, r.test_set, r.phys, r.device)
                        runlog.append(r.run, {"kind": "eval", "step": r.step, "epoch": epoch, "split": "test",
                                              "tiles": len(r.test_set)} | final_eval)
                    runlog.write_curve(r.run)
                if due:
                    _save_checkpoint(r, states)
    except KeyboardInterrupt as e:
        code = signals.exit_code(e)
        how = "interrupted" if code == signals.exit_code(KeyboardInterrupt()) else f"stopped by {e}"
        if between_steps:
            # every process stops at the same step boundary (distributed.agree): all gather
            states = distributed.gather_states(r.dev_gen.get_state(), r.world) if r.world.parallel else None
            if r.world.main:
                _save_checkpoint(r, states)
                runlog.write_curve(r.run)
            raise TrainingInterrupted(f"{r.run}: {how} after step {r.step}; checkpoint saved "
                                      f"(resume with: pansharp train --resume --out {r.run})", code) from None
        _, meta = checkpoint.load(r.run / CHECKPOINT_FILE) if (r.run / CHECKPOINT_FILE).is_file() else ({}, {})
        saved = meta.get("step", 0)
        raise TrainingInterrupted(f"{r.run}: {how} during step {r.step + 1}; the last checkpoint (step {saved}) "
                                  f"stands (resume with: pansharp train --resume --out {r.run})", code) from None
    if r.world.main:
        _save_weights(r)
    return TrainReport(r.run, r.step, r.total_steps, first, last, final_eval, time.perf_counter() - start, resumed)


def _step_once(r: _Run) -> dict:
    """One optimiser step (and the auxiliary one of adversarial losses); its record, also
    appended to ``metrics.jsonl``."""
    epoch, within = divmod(r.step, r.steps_per_epoch)
    order = _order(r.cfg, epoch, len(r.train_set))
    idx = order[within * r.cfg.batch_size:(within + 1) * r.cfg.batch_size]
    local, weight = distributed.share(idx, r.world)  # all of idx, weight 1, in one process
    batch = r.train_set.batch(local, r.device)
    lr = _lr(r.cfg, epoch)
    for g in r.opt.param_groups:
        g["lr"] = lr
    ctx = LossContext(r.model, batch["ms"], batch["pan"], r.phys, r.gen, r.dev_gen, batch["ref"])
    terms = r.loss(ctx)
    total = sum(terms.values())
    shown = _batch_mean({k: v.detach() for k, v in terms.items()}, weight, r.world)
    if not math.isfinite(sum(shown.values())):  # the same on every process: all stop together
        raise PansharpError(f"training diverged at step {r.step + 1} (loss {sum(shown.values())}); "
                            "lower --lr or check the tiles")
    r.opt.zero_grad(set_to_none=True)
    (total * weight).backward()  # weight 1 in one process (exact)
    distributed.average_gradients([p for g in r.opt.param_groups for p in g["params"]], r.world)
    r.opt.step()
    if r.aux_opt is not None:
        aux = r.loss.aux_loss(ctx)
        r.aux_opt.zero_grad(set_to_none=True)
        (aux * weight).backward()
        distributed.average_gradients([p for g in r.aux_opt.param_groups for p in g["params"]], r.world)
        r.aux_opt.step()
        shown |= _batch_mean({"aux": aux.detach()}, weight, r.world)
    r.step += 1
    loss = sum(v for k, v in shown.items() if k != "aux") if r.world.parallel else float(total.detach())
    rec = {"kind": "train", "step": r.step, "epoch": epoch, "lr": lr, "loss": loss} | shown
    if r.world.main:
        runlog.append(r.run, rec)
    return rec


def _batch_mean(terms: dict[str, torch.Tensor], weight: float, world: World) -> dict[str, float]:
    """Each loss term as the mean over the whole global batch (one all-reduce for all terms)."""
    if not world.parallel:
        return {k: float(v) for k, v in terms.items()}
    flat = torch.stack([v.float() for v in terms.values()]) * (weight / world.size)
    distributed.all_reduce_sum(flat, world)
    return {k: float(v) for k, v in zip(terms, flat)}


def _save_weights(r: _Run) -> None:
    save_weights(r.run / WEIGHTS_FILE, r.model, {"config": asdict(r.cfg), "step": r.step,
                                                 "physics": _physics_info(r),
                                                 "git_commit": git_commit(), "version": __version__})


def _on_main(world: World, fn: Callable[[], None]) -> None:
    """Run ``fn`` (file-system work) on rank 0 only; an error it raises is raised on every
    process (same type and message), so that all stop together. Also a barrier."""
    if not world.parallel:
        fn()
        return
    failure = None
    if world.main:
        try:
            fn()
        except PansharpError as e:
            failure = (type(e).__name__, str(e))
            error = e
    failure = distributed.broadcast_error(failure, world)
    if failure is not None:
        if world.main:
            raise error
        kinds = {"UsageError": UsageError, "RunComplete": RunComplete}
        raise kinds.get(failure[0], PansharpError)(failure[1])


def train(cfg: TrainConfig, run: Path, *, device: str = "auto", overwrite: bool = False,
          progress: Progress | None = None, world: World = SINGLE) -> TrainReport:
    """Start a new run in ``run`` (refused if it holds anything, unless ``overwrite``; refused
    always when it is, holds or lies inside the tiles, or holds the ``init`` weights). The run
    folder and its parents are created only once the tiles and options have been checked.
    With several processes (:mod:`learn.distributed`), each calls this; rank 0 writes the folder."""
    run = Path(run)

    def check() -> None:
        check_not_an_input(run, (Path(cfg.tiles), Path(cfg.init) if cfg.init else None), folder=True, option="--out")
        check_output_dir(run, overwrite, make_parents=True, marker=CONFIG_FILE, what="pansharp train", option="--out")

    _on_main(world, check)
    r, info = _build(cfg, run, device, world)

    def start() -> None:
        if run.exists() and overwrite:
            for name in (CONFIG_FILE, CHECKPOINT_FILE, WEIGHTS_FILE, runlog.METRICS_FILE, runlog.CURVE_FILE):
                (run / name).unlink(missing_ok=True)
        run.mkdir(parents=True, exist_ok=True)
        write_json(run / CONFIG_FILE, info)

    _on_main(world, start)
    return _loop(r, progress)


def check_same_settings(cfg: TrainConfig, given: dict, run: Path) -> None:
    """Refuse settings given with ``--resume`` that differ from the run's recorded ones (equal
    ones are accepted: a requeued job repeats its whole command line), naming each recorded
    value. ``overwrite`` starts a new run and never combines with a resume."""
    if given.get("overwrite"):
        raise UsageError("--overwrite starts a new run and --resume continues one: give one of them")
    differ = []
    for name, value in given.items():
        if name == "overwrite":
            continue
        rec = getattr(cfg, name)
        if name == "init":
            same = (value is None) == (rec is None) and (value is None or
                                                         os.path.realpath(value) == os.path.realpath(rec))
        elif name == "srf_weights":
            same = (value is None and rec is None) or (value is not None and rec is not None and
                                                       tuple(map(float, value)) == tuple(map(float, rec)))
        elif isinstance(rec, float) or isinstance(value, float):
            same = value is not None and rec is not None and math.isclose(float(value), float(rec), rel_tol=1e-12)
        else:
            same = value == rec
        if not same:
            flag = "--" + name.replace("_", "-")
            shown = ",".join(f"{v:g}" for v in rec) if name == "srf_weights" and rec else rec
            differ.append(f"{flag} {value if not isinstance(value, tuple) else ','.join(f'{v:g}' for v in value)} "
                          f"(the run has {flag} {shown})")
    if differ:
        raise UsageError(f"{'; '.join(differ)}: a resumed run keeps the settings it started with (only --epochs or "
                         f"--steps may extend it); to train with other settings, start a new run with "
                         f"--init {Path(run) / WEIGHTS_FILE}")


def resume(run: Path, *, steps: int | None = None, epochs: int | None = None, device: str = "auto",
           progress: Progress | None = None, tiles: Path | None = None, world: World = SINGLE,
           settings: dict | None = None) -> TrainReport:
    """Continue the run in ``run`` from its last checkpoint (optionally to a new length).

    A run stopped before its first checkpoint starts again from step 0 (the same seed gives the
    same steps). A run that has done all its steps raises :class:`RunComplete`; a new length
    shorter than what was done is refused. ``tiles``, when given, must be the run's own tiles;
    ``settings`` (the options given with the resume) must equal the recorded ones
    (:func:`check_same_settings`).
    """
    run = Path(run)
    cfg_path = run / CONFIG_FILE
    if not run.is_dir():
        raise PansharpError(f"{run}: no such run folder (nothing to resume)")
    if not cfg_path.is_file():
        raise PansharpError(f"{run}: not a run folder (no {CONFIG_FILE}); nothing to resume")
    try:
        info = json.loads(cfg_path.read_text())
        cfg = TrainConfig.from_dict(info["config"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise PansharpError(f"{cfg_path}: unreadable run configuration ({e})") from None
    check_same_settings(cfg, settings or {}, run)
    if tiles is not None and Path(os.path.realpath(tiles)) != Path(os.path.realpath(cfg.tiles)):
        raise UsageError(f"--tiles {tiles}: the run {run} trains on {cfg.tiles}, and a resumed run keeps its tiles "
                         f"(to train on other tiles, start a new run with --init {run / WEIGHTS_FILE})")
    new_length = steps is not None or epochs is not None
    if new_length:
        cfg = replace(cfg, steps=steps, epochs=epochs)
    r, new_info = _build(cfg, run, device, world)
    if new_info["tiles"]["manifest_sha256"] != info["tiles"]["manifest_sha256"]:
        raise PansharpError(f"{run}: the tiles in {cfg.tiles} changed since the run started (manifest sha256 differs)")
    if _config_of(new_info["model"]) != _config_of(info["model"]):
        raise PansharpError(f"{run}: model/tile mismatch on resume ({info['model']} vs {new_info['model']})")
    if (run / CHECKPOINT_FILE).is_file():
        _load_checkpoint(r)
    extend = (f"to train further, resume with more: pansharp train --resume --out {run} --epochs N "
              f"(N above {math.ceil(r.step / r.steps_per_epoch)}) or --steps N (N above {r.step})")
    if r.step > r.total_steps:
        what = f"--steps {steps}" if steps is not None else f"--epochs {epochs}"
        raise UsageError(f"{what}: that is {r.total_steps} steps, but the run {run} has already done {r.step} "
                         f"(a resumed run can only be extended); {extend}")
    if r.step == r.total_steps:
        if world.main and not (run / WEIGHTS_FILE).is_file():
            _save_weights(r)  # stopped between its last checkpoint and the weights
        raise RunComplete(f"{run}: the run is complete ({r.step} of {r.total_steps} steps); {extend}")

    def restart() -> None:
        runlog.truncate(run, r.step)
        if new_length:
            info["config"], info["total_steps"] = asdict(cfg), r.total_steps
            write_json(cfg_path, info)

    _on_main(world, restart)
    return _loop(r, progress)
