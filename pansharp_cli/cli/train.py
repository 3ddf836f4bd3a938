"""``pansharp train``: learn without ground truth (resumable, data-parallel under torchrun)."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ..errors import UsageError
from .common import (Device, DeviceOpt, ThreadsOpt, GroupName, JsonOpt, LossName, Noise, Overwrite, Quiet,
                     SEED_MAX, SrfWeights, TrainSrf, _LogLines, _errors, _finite, _srf_weights,
                     _warn, command, err, out)


@command
def train(
    ctx: typer.Context,
    tiles: Annotated[Path | None, typer.Option("--tiles", help="A prepare folder (either mode); required unless --resume (a resumed run keeps its own).")] = None,
    group: Annotated[GroupName, typer.Option("--group", help="EI transformation group (none: no EI).")] = GroupName("pan-tilt"),
    loss: Annotated[LossName, typer.Option("--loss", help="Measurement-consistency or competitor loss.")] = LossName.gdd,
    noise: Annotated[Noise, typer.Option("--noise", help="auto: SURE when the manifest's gain is above 0.")] = Noise.auto,
    epochs: Annotated[int | None, typer.Option("--epochs", min=1, help="Epochs (default 100 unless --steps).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="Optimiser steps instead of epochs.")] = None,
    batch_size: Annotated[int, typer.Option("--batch-size", min=1, help="Tiles per step.")] = 1,
    lr: Annotated[float, typer.Option("--lr", min=0.0, callback=_finite, help="Adam learning rate (× 0.9 every 500 epochs).")] = 1e-3,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed of initialisation, order, transforms and noise.")] = 0,
    device: DeviceOpt = Device.auto,
    threads: ThreadsOpt = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="Run folder (default runs/LOSS-GROUP-TIME).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its last checkpoint.")] = False,
    eval_every: Annotated[int, typer.Option("--eval-every", min=1, help="Evaluate the test split every N epochs.")] = 1,
    checkpoint_every: Annotated[int, typer.Option("--checkpoint-every", min=1, help="Checkpoint every N steps.")] = 100,
    range_fraction: Annotated[float, typer.Option("--range-fraction", min=0.001, max=1.0, help="Scale of the transform ranges (0.1: the paper's; 1: full).")] = 0.1,
    ei_weight: Annotated[float, typer.Option("--ei-weight", min=0.0, callback=_finite, help="Weight of the EI term.")] = 1.0,
    srf: Annotated[TrainSrf, typer.Option("--srf", help="R_pan: average, fixed, regress (before training) or joint (learned).")] = TrainSrf.average,
    srf_weights: SrfWeights = None,
    batch_norm: Annotated[bool, typer.Option("--batch-norm", help="Batch normalisation in PanNet's blocks.")] = False,
    init: Annotated[Path | None, typer.Option("--init", help="Start from these weights (fine-tuning): a run folder or .safetensors.")] = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: JsonOpt = False,
) -> None:
    """Train PanNet without ground truth: MC loss + perspective-equivariance (SURE in noise)."""
    from ..api import train as run_training
    from ..pipelines.train import RUN_SETTINGS, RunComplete, TrainingInterrupted, TrainRequest

    values = dict(group=group, loss=loss, noise=noise, batch_size=batch_size, lr=lr, seed=seed,
                  eval_every=eval_every, checkpoint_every=checkpoint_every, range_fraction=range_fraction,
                  ei_weight=ei_weight, srf=srf, srf_weights=_srf_weights(srf_weights), batch_norm=batch_norm, init=init)
    values = {n: v.value if isinstance(v, Enum) else str(v) if isinstance(v, Path) else v for n, v in values.items()}
    if resume:  # only what was given again: compared with the run's own settings by the library
        values = {n: v for n, v in values.items()
                  if n in RUN_SETTINGS and ctx.get_parameter_source(n).name not in ("DEFAULT", "DEFAULT_MAP")}
    with _errors():  # a contradiction between options: a usage error naming them
        try:
            req = TrainRequest(tiles=tiles, out=out_dir, resume=resume, steps=steps, epochs=epochs, device=device.value,
                               threads=threads, overwrite=overwrite, settings=values)
        except UsageError as e:
            raise typer.BadParameter(str(e)) from None
    world = req.world
    quiet = quiet or not world.main
    as_json = as_json and world.main
    with _errors():
        bar = None if quiet or not err.is_terminal else Progress(
            TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[terms]}"),
            TimeElapsedColumn(), console=err, transient=True)
        lines = _LogLines("train") if not quiet and bar is None else None
        task = None

        def update(step: int, total: int, rec: dict) -> None:
            nonlocal task
            terms = " ".join(f"{k} {v:.3g}" for k, v in rec.items() if k not in ("kind", "step", "epoch", "lr"))
            if lines is not None:
                lines("steps", step, total, terms)
            if bar is None:
                return
            if task is None:
                task = bar.add_task("train", total=total, terms="")
            bar.update(task, completed=step, total=total, terms=terms)

        try:
            if bar is not None:
                bar.start()
            report = run_training(req, update)
        except TrainingInterrupted as e:
            if bar is not None:
                bar.stop()
            if world.main:
                err.print(f"[yellow]{escape(str(e))}[/]")
            raise typer.Exit(e.exit_code) from None
        except RunComplete as e:
            if bar is not None:
                bar.stop()
            _warn([str(e)], not world.main)
            return
        finally:
            if bar is not None:
                bar.stop()
        if not quiet:
            ev = report.final_eval or {}
            shown = ", ".join(f"{k} {ev[k]:.4g}" for k in ("psnr", "ergas", "sam", "qnr", "qnr_paper") if k in ev)
            losses = (f"; loss {report.first_loss:.4g} -> {report.last_loss:.4g}"
                      if report.first_loss is not None else "")
            err.print(f"trained {report.steps - report.resumed_from} steps (to step {report.steps}) in "
                      f"{report.seconds:.1f} s (CPU threads: {report.threads}){losses}"
                      + (f"; test: {shown}" if shown else "") + f"; weights: {report.run / 'model.safetensors'}")
        if as_json:
            out.print_json(json.dumps({"run": str(report.run), "steps": report.steps, "seconds": round(report.seconds, 2),
                                       "first_loss": report.first_loss, "last_loss": report.last_loss,
                                       "test": report.final_eval, "threads": report.threads}))
