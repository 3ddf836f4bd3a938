"""The ``pansharp`` command line: parse, call one library function, map errors to exit codes.

Exit codes: 0 success; 1 a data or runtime error (one line on stderr); 2 a usage error.
Data goes to stdout, progress and messages to stderr.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import replace
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from typer import _click  # the Click Typer vendors (its exception types)
from typer.core import TyperCommand, TyperGroup

from .. import __version__, signals
from ..choices import (GROUPS, HCS_MODES, LOSSES, METHODS, NOISE, PADDINGS, PRECISIONS, PREPARE_MODES,
                      SENSOR_NAMES, SRF_MODES, TRAIN_SRF)
from ..errors import PansharpError, UsageError

# torch and rasterio are imported by the commands that use them, not here: `pansharp --version`
# and `--help` answer without them (tested).
EXIT_BROKEN_PIPE = 128 + 13  # what a shell reports for a tool killed by SIGPIPE (`cat big | head -1`)


class _Conventions:
    """What every pansharp command shares, on top of Typer's command and group classes:

    * flags are shown as flags in ``--help`` (Typer 0.29 prints ``<bool>`` after them, as if
      they took a value);
    * SIGTERM and SIGHUP stop a command the way Ctrl-C does, so that its temporary files are
      removed and a training run checkpoints (:mod:`signals`);
    * when stdout is closed early (``pansharp score ... | head -1``) the command stops quietly
      with the exit code of a tool killed by SIGPIPE, as Unix tools do (Typer would exit 1).
    """

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for p in params:
            if getattr(p, "is_flag", False) and p.metavar is None:
                p.metavar = ""
        return params

    def parse_args(self, ctx, args):
        flags = {o for p in self.get_params(ctx) if getattr(p, "is_flag", False) for o in p.opts}
        for flag, value in zip(args, args[1:]):
            if flag in flags and value.lower() in ("true", "false", "yes", "no", "on", "off", "1", "0"):
                raise typer.BadParameter(f"{flag} is a flag and takes no value: write {flag} alone "
                                         f"(or leave it out), not {flag} {value}", ctx=ctx)
        return super().parse_args(ctx, args)

    def invoke(self, ctx):
        try:
            with signals.raising():
                rv = super().invoke(ctx)
                sys.stdout.flush()
                return rv
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # the interpreter's last flush must not fail again
            raise typer.Exit(EXIT_BROKEN_PIPE) from None


class _Command(_Conventions, TyperCommand):
    pass


class _Group(_Conventions, TyperGroup):
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Usage errors as one ``error: …`` line naming the option (Typer draws a box of 3–5
        lines), so that ``grep ^error:`` finds every mistake; exit code 2 as before."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _click.exceptions.ClickException as e:
            where = e.ctx.command_path if getattr(e, "ctx", None) is not None else "pansharp"
            _fail(f"{e.format_message()} (see: {where} --help)")
            sys.exit(e.exit_code)
        except typer.Abort:
            err.print("[bold red]aborted[/]")
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


def _rank() -> int:
    """This process's rank under ``torchrun`` (0 otherwise): only rank 0 prints usage errors."""
    try:
        return int(os.environ.get("RANK", "0"))
    except ValueError:
        return 0


app = typer.Typer(
    name="pansharp", no_args_is_help=True, pretty_exceptions_show_locals=False, cls=_Group,
    help="Unsupervised pansharpening of satellite tiles: prepare tiles, fuse scenes, score results.",
)
command = app.command(cls=_Command)
err = Console(stderr=True, highlight=False, soft_wrap=True)
out = Console(highlight=False, soft_wrap=True)


def _choices(name: str, values) -> type[Enum]:
    """A str Enum of the library's own choice list (so the CLI never disagrees with it)."""
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)


Method = _choices("Method", METHODS + ("model",))
GroupName = _choices("GroupName", ("none",) + GROUPS)
LossName = _choices("LossName", LOSSES)
Noise = _choices("Noise", NOISE)
Device = _choices("Device", ("auto", "cpu", "cuda"))
TrainSrf = _choices("TrainSrf", TRAIN_SRF)
Padding = _choices("Padding", PADDINGS)
Sensor = _choices("Sensor", SENSOR_NAMES)
Srf = _choices("Srf", SRF_MODES)
HcsMode = _choices("HcsMode", HCS_MODES)
Format = _choices("Format", ("table", "json", "csv"))
PrepMode = _choices("PrepMode", PREPARE_MODES)
Precision = _choices("Precision", PRECISIONS)


def _positive(value: float | None) -> float | None:
    """Option callback: a finite number above 0 (Typer's ``min`` cannot exclude 0, and lets
    ``inf`` and ``1e400`` through)."""
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise typer.BadParameter(f"{value:g} is not a finite number above 0")
    return value


def _finite(value: float | None) -> float | None:
    """Option callback: a finite number (with the option's own ``min``)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value:g} is not a finite number")
    return value


SEED_MAX = 2**63 - 1  # torch's generators take seeds in [0, 2**63)


# Options defined once, reused by every subcommand that takes them.
OutputFile = Annotated[Path, typer.Option("-o", "--output", help="Output GeoTIFF.", show_default=False)]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing output.")]
CreationOpt = Annotated[list[str] | None, typer.Option("--co", metavar="NAME=VALUE",
                                                        help="GDAL creation option (repeatable).")]
Quiet = Annotated[bool, typer.Option("-q", "--quiet", help="No progress bar or summary on stderr.")]
Ratio = Annotated[int | None, typer.Option("--ratio", min=1, help="Resolution ratio (default: inferred).")]
def _sigma(value: str | None) -> float | str | None:
    """``--sigma``: a finite number above 0 (pan pixels), or ``auto`` (estimated from each pair)."""
    if value is None or value.strip().lower() == "auto":
        return value and "auto"
    try:
        number = float(value)
    except ValueError:
        raise typer.BadParameter(f"{value!r} is neither a number nor auto") from None
    return _positive(number)


Sigma = Annotated[str | None, typer.Option("--sigma", callback=_sigma, metavar="SIGMA|auto", help="Gaussian MTF std in pan pixels, > 0 (at most 0.3 × the image side), or auto: estimated from each MS/pan pair (one Nyquist gain for every band; physics/mtf_estimate.py). Default for real pairs: the sensor's MTF (a preset named in the files' metadata, else estimated from the pair); for simulation: the ratio (the paper's).")]
SensorOpt = Annotated[Sensor | None, typer.Option("--sensor", help="MTF from a sensor's Nyquist gains (generic: 0.3 for every MS band, 0.15 for the pan).")]
PaddingOpt = Annotated[Padding, typer.Option("--padding", help="Border handling of the MTF blur.")]
Scale = Annotated[float | None, typer.Option("--scale", callback=_positive,
                                             help="Value that maps to 1.0, > 0 (default: from bit depth).")]
Bidx = Annotated[str | None, typer.Option("-b", "--bidx", help="MS bands to use, 1-based, comma-separated (default: all).")]
MsBlock = Annotated[int, typer.Option("--ms-block", min=1, help="The MS was nearest-upsampled by its provider into KxK blocks of equal pixels: read it at its true resolution.")]
DeviceOpt = Annotated[Device, typer.Option("--device", help="Where the network runs.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print a JSON report on stdout.")]
SrfWeights = Annotated[str | None, typer.Option("--srf-weights", help="Comma-separated weights for --srf fixed.")]
PanOpt = Annotated[Path | None, typer.Option("--pan", help="The pan GeoTIFF (default: found by SpaceNet conventions).")]


def _version(value: bool) -> None:
    if value:
        out.print(f"pansharp {__version__}")
        raise typer.Exit()


@app.callback()
def main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                               help="Print the version and exit.")] = False) -> None:
    """pansharp: unsupervised pansharpening of satellite tiles."""


def _fail(message: str, code: int = 1) -> typer.Exit:
    """Print ``error: MESSAGE`` on one line (once under torchrun: rank 0; every process gets the
    same message there); return the exit to raise."""
    if _rank() == 0:
        err.print(f"[bold red]error:[/] {escape(' '.join(str(message).split()))}")
    return typer.Exit(code)


@contextmanager
def _errors():
    """Turn data/runtime errors into one line on stderr and exit code 1 (2 for a usage error);
    an interruption exits with ``128 + signal``."""
    from rasterio.errors import RasterioError

    try:
        yield
    except UsageError as e:
        raise _fail(str(e), 2) from None
    except PansharpError as e:
        raise _fail(str(e)) from None
    except RasterioError as e:
        raise _fail(f"raster error: {e}") from None
    except KeyboardInterrupt as e:
        code = signals.exit_code(e)
        note = getattr(e, "note", "")
        err.print(("[bold red]interrupted[/]" if code == 130 else f"[bold red]stopped by {escape(str(e))}[/]")
                  + (f"; {escape(note)}" if note else ""))
        raise typer.Exit(code) from None


class _LogLines:
    """Progress as plain lines when stderr is not a terminal (a log file, a batch job): a line
    when a new tenth of the work is done (from 5 s after the start) or 30 s after the last line,
    as GDAL's ``-progress`` and rsync do in logs; a bar cannot redraw there."""

    EVERY, QUIET_START = 30.0, 5.0

    def __init__(self, what: str, clock=time.monotonic):
        self.what, self.clock = what, clock
        self.start = self.last = clock()
        self.tenth: dict[str, int] = {}

    def __call__(self, stage: str, done: int, total: int, extra: str = "") -> None:
        now = self.clock()
        tenth = 10 * done // total if total and done <= total else -1
        new_tenth = tenth > self.tenth.get(stage, 0)
        if not (now - self.last >= self.EVERY or (new_tenth and now - self.start >= self.QUIET_START)):
            return
        self.tenth[stage] = max(tenth, self.tenth.get(stage, 0))
        self.last = now
        share = f" ({100 * done // total}%)" if tenth >= 0 else ""
        label = f"{self.what} {stage}" if stage and stage != self.what else self.what
        err.print(f"progress: {escape(label)} {done}/{total}{share}, {now - self.start:.0f} s"
                  + (f", {escape(extra)}" if extra else ""))


@contextmanager
def _progress(quiet: bool, what: str):
    """A rich progress bar on stderr when it is a terminal, else :class:`_LogLines`; yields a
    ``(stage, done, total)`` callback (None when quiet)."""
    if quiet:
        yield None
        return
    if not err.is_terminal:
        yield _LogLines(what)
        return
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=True) as bar:
        tasks: dict[str, int] = {}

        def update(stage: str, done: int, total: int) -> None:
            label = f"{what} {stage}" if stage in ("statistics", "fusing", "adapting") else what
            if label not in tasks:
                tasks[label] = bar.add_task(label, total=total)
            bar.update(tasks[label], completed=done)
        yield update


def _mtf_settings(sigma: float | str | None, sensor: Sensor | None, padding: Padding):
    from ..physics.operators import MTFSettings
    if sigma is not None and sensor is not None:
        raise typer.BadParameter("give --sigma or --sensor, not both")
    auto = sigma == "auto"
    return MTFSettings(None if auto else sigma, sensor.value if sensor else None, padding.value, estimate=auto)


def _warn(notes: list[str], quiet: bool) -> None:
    if not quiet:
        for n in notes:
            err.print(f"[yellow]note:[/] {escape(n)}")


def _srf_weights(value: str | None, srf: str) -> tuple[float, ...] | None:
    """``--srf-weights w1,w2,...`` (for ``--srf fixed`` only), checked by the library's rule."""
    from ..physics.operators import check_srf_weights

    if not value:
        return None
    if srf != "fixed":
        raise typer.BadParameter(f"--srf-weights is used by --srf fixed only (got --srf {srf})")
    try:
        weights = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise typer.BadParameter(f"--srf-weights {value!r} is not a comma-separated list of numbers") from None
    try:
        check_srf_weights(weights)
    except UsageError as e:
        raise typer.BadParameter(str(e)) from None
    return weights


def _bidx(value: str | None) -> tuple[int, ...] | None:
    if value is None:
        return None
    try:
        bands = tuple(int(v) for v in value.split(","))
    except ValueError:
        raise typer.BadParameter(f"--bidx {value!r} is not a comma-separated list of band numbers") from None
    if len(set(bands)) != len(bands):
        raise typer.BadParameter(f"--bidx {value!r} repeats a band")
    return bands


# ---------------------------------------------------------------- prepare


@command
def prepare(
    src: Annotated[Path, typer.Argument(metavar="SRC", help="SpaceNet-style folder (or, with --mode full/reduced, an MS GeoTIFF).")],
    out_dir: Annotated[Path, typer.Argument(metavar="OUT", help="Output folder (created).")],
    mode: Annotated[PrepMode, typer.Option("--mode", help="simulate: the paper's protocol; full: real pairs, no reference; reduced: Wald's protocol on real pairs (the MS is the reference).")] = PrepMode.simulate,
    pan: PanOpt = None,
    size: Annotated[int, typer.Option("--size", min=0, help="Simulate: resize tiles to SIZE pan pixels (0 keeps native).")] = 1024,
    ratio: Annotated[int | None, typer.Option("--ratio", min=1, help="Resolution ratio (simulate: default 4; full/reduced: default from the geotransforms).")] = None,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: PaddingOpt = Padding.reflect,
    gain: Annotated[float, typer.Option("--gain", min=0.0, callback=_finite, help="Poisson gain γ (0: noiseless; the paper's noisy runs: 0.02).")] = 0.0,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed of the noise and of the split.")] = 0,
    split: Annotated[Path | None, typer.Option("--split", help='JSON {"train": [...], "test": [...]} of keys.')] = None,
    test_fraction: Annotated[float, typer.Option("--test-fraction", min=0.0, max=0.99, help="Test share without --split.")] = 0.1,
    ms_block: MsBlock = 1,
    tile_size: Annotated[int, typer.Option("--tile-size", min=1, help="Full/reduced mode: tile side in output pan pixels (MS pixels in reduced mode).")] = 256,
    scale: Scale = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
) -> None:
    """Make training/evaluation tiles: simulate LR-MS from pan-sharpened products, or cut real pairs."""
    from ..pipelines.prepare import PrepareOptions
    from ..pipelines.prepare import prepare as run

    with _errors():
        infer_ratio = ratio is None and mode != PrepMode.simulate
        settings = _mtf_settings(sigma, sensor, padding)
        mtf = replace(settings, estimate=False).build(ratio or 4)  # with --sigma auto: each pair's, estimated
        opts = PrepareOptions(mode=mode.value, size=size, mtf=mtf, gain=gain, estimate_mtf=settings.estimate,
                              sensor_mtf=mode != PrepMode.simulate and not settings.given,
                              infer_ratio=infer_ratio, ms_block=ms_block,
                              seed=seed, test_fraction=test_fraction, split_file=split, tile_size=tile_size,
                              scale=scale)
        with _progress(quiet, "tiles") as cb:
            report = run(src, out_dir, opts, pan=pan, overwrite=overwrite, progress=cb)
        _warn(report.warnings, quiet)
        if not quiet:
            _prepare_summary(report)
        for row in report.errors:
            err.print(f"[bold red]error:[/] {escape(row.status)}")
        if report.errors:
            raise typer.Exit(1)


def _prepare_summary(report) -> None:
    ok = [r for r in report.rows if r.status == "ok"]
    table = Table(title=f"prepare → {escape(str(report.output))}", title_justify="left")
    for col in ("split", "tiles", "size (pan px)"):
        table.add_column(col)
    for name in sorted({r.split for r in ok}):
        rows = [r for r in ok if r.split == name]
        sizes = sorted({f"{r.shape[0]}x{r.shape[1]}" for r in rows})
        table.add_row(name, str(len(rows)), ", ".join(sizes))
    if report.errors:
        table.add_row("[red]failed[/]", str(len(report.errors)), "")
    err.print(table)
    err.print(f"{len(ok)} tiles and manifest.json written in {report.seconds:.1f} s")


# ---------------------------------------------------------------- infer


@command
def infer(
    scene: Annotated[Path, typer.Argument(metavar="SCENE", help="MS GeoTIFF or tile folder; or a folder of scenes / a .txt list of them (then -o is a folder).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Output GeoTIFF (a folder for many scenes).", show_default=False)],
    pan: PanOpt = None,
    bidx: Bidx = None,
    ms_block: MsBlock = 1,
    method: Annotated[Method | None, typer.Option("--method", help="Fusion method (default: the shipped model; model: a trained network).")] = None,
    model: Annotated[Path | None, typer.Option("--model", help="Trained model: a run folder or a .safetensors file (default: the shipped one).")] = None,
    device: DeviceOpt = Device.auto,
    ratio: Ratio = None,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: PaddingOpt = Padding.reflect,
    srf: Annotated[Srf | None, typer.Option("--srf", help="SRF of the pan: Brovey's band weights (default average), or what --adapt trains with (default regress).")] = None,
    srf_weights: SrfWeights = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="Learn on the scene itself first (GDD + pan-tilt EI, no ground truth), then fuse it.", rich_help_panel="Adapting to the scene")] = False,
    adapt_steps: Annotated[int | None, typer.Option("--adapt-steps", min=1, help="Training steps of --adapt (default 1000: 2 to 10 minutes on 2 CPU cores, by CPU; README).", rich_help_panel="Adapting to the scene")] = None,
    adapt_minutes: Annotated[float | None, typer.Option("--adapt-minutes", callback=_positive, help="Train for this wall time instead of a number of steps (not repeatable).", rich_help_panel="Adapting to the scene")] = None,
    adapt_save: Annotated[Path | None, typer.Option("--adapt-save", help="Also save the adapted weights (.safetensors), to fuse other scenes with --model.", rich_help_panel="Adapting to the scene")] = None,
    adapt_tile: Annotated[int | None, typer.Option("--adapt-tile", min=16, help="Side of the tiles --adapt learns on, pan pixels (default 128; a window may hold up to 5 % nodata, masked in the losses).", rich_help_panel="Adapting to the scene")] = None,
    adapt_balance: Annotated[float | None, typer.Option("--adapt-balance", min=0.0, callback=_finite, help="Weight of the band-balance prior of --adapt (default 0, off: the paper's GDD + EI only; losses.BALANCE_WEIGHT; 0.02, the default until 2026-12-17: see the README).", rich_help_panel="Adapting to the scene")] = None,
    adapt_shared: Annotated[bool, typer.Option("--adapt-shared", help="Many scenes: learn once on tiles of all of them, instead of once per scene.", rich_help_panel="Adapting to the scene")] = False,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed of --adapt (tiles, initialisation, order, transforms).", rich_help_panel="Adapting to the scene")] = 0,
    gain: Annotated[float, typer.Option("--gain", min=0.0, callback=_finite, help="Poisson gain of the data in [0, 1] units: --adapt trains with SURE when above 0.", rich_help_panel="Adapting to the scene")] = 0.0,
    hcs_mode: Annotated[HcsMode, typer.Option("--hcs-mode", help="HCS variant (Padwick 2010).")] = HcsMode.smart,
    hcs_smooth: Annotated[int, typer.Option("--hcs-smooth", min=1, help="HCS smart: smoothing box, pan pixels (odd).")] = 7,
    window: Annotated[int, typer.Option("--window", min=16, help="Window side in pan pixels (memory bound).")] = 1024,
    batch_windows: Annotated[int | None, typer.Option("--batch-windows", min=1, help="Windows per network call (default: 4 on a GPU, 1 on the CPU).")] = None,
    co: CreationOpt = None,
    nodata: Annotated[float | None, typer.Option("--nodata", help="Nodata value of the output.")] = None,
    scale: Scale = None,
    cog: Annotated[bool, typer.Option("--cog", help="Write a Cloud-Optimized GeoTIFF with overviews.")] = False,
    preview: Annotated[Path | None, typer.Option("--preview", help="Quicklook PNG: interpolated MS | fused | pan (a folder for many scenes).")] = None,
    precision: Annotated[Precision, typer.Option("--precision", help="The network's arithmetic: fp32 (IEEE on every device), tf32 (GPUs: TensorFloat-32 convolutions), or bf16 autocast: it pays only on GPUs and on CPUs with AMX or AVX512-BF16 (about 2.6x faster there; about 6.5x slower on an AVX2-only CPU, where infer says so); their effect on quality: benchmarks/README.md.")] = Precision.fp32,
    shard: Annotated[str | None, typer.Option("--shard", metavar="K/N", help="Many scenes: fuse only shard K of N (K from 1 to N; each scene's shard depends on its name alone), to split a delivery over jobs.")] = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: JsonOpt = False,
) -> None:
    """Pansharpen scenes into GeoTIFFs on the pan grid (window by window, bounded memory)."""
    from ..pipelines.infer import parse_shard
    if shard is not None:
        try:
            shard_kn = parse_shard(shard)
        except UsageError as e:
            raise typer.BadParameter(str(e)) from None
    from ..methods.classical import ClassicalOptions
    from ..pipelines.infer import classical_fuser, fuse_files, model_fuser
    from ..io.layouts import resolve_scene, tile_folder
    from ..io.rasters import check_creation_options, parse_creation_options

    bands = _bidx(bidx)
    if model is not None and method not in (None, Method.model):
        raise typer.BadParameter(f"--model runs the network; it cannot be combined with --method {method.value}")
    if adapt and method not in (None, Method.model):
        raise typer.BadParameter(f"--adapt trains the network; it cannot be combined with --method {method.value}")
    adapting_only = [n for n, v in (("--adapt-steps", adapt_steps), ("--adapt-minutes", adapt_minutes),
                                    ("--adapt-balance", adapt_balance), ("--adapt-tile", adapt_tile),
                                    ("--adapt-save", adapt_save), ("--adapt-shared", adapt_shared or None),
                                    ("--gain", gain or None)) if v is not None]
    if adapting_only and not adapt:
        raise typer.BadParameter(f"{', '.join(adapting_only)}: only with --adapt")
    if adapt_steps is not None and adapt_minutes is not None:
        raise typer.BadParameter("give --adapt-steps or --adapt-minutes, not both")
    use_model = adapt or model is not None or method in (None, Method.model)
    if precision != Precision.fp32 and (adapt or not use_model):
        raise typer.BadParameter(f"--precision {precision.value} runs a trained network: it applies to --model or "
                                 "the default model (not to a classical --method, nor to --adapt)")
    srf_mode = (srf.value if srf else ("regress" if adapt else "average"))
    weights = _srf_weights(srf_weights, srf_mode)
    many = (scene.is_dir() and (tile_folder(scene) is None or tile_folder(scene).ms is None)) or \
        (scene.is_file() and scene.suffix.lower() in (".txt", ".lst"))
    progress_to: dict = {}
    with _errors():
        creation = parse_creation_options(co)
        check_creation_options(creation, "COG" if cog else "GTiff")
        settings = _mtf_settings(sigma, sensor, padding)
        inputs: tuple[Path, ...] = ()
        if adapt:
            from ..learn.adapt import DEFAULT_BALANCE, DEFAULT_STEPS, DEFAULT_TILE, AdaptOptions
            from ..pipelines.infer import adapt_fuser

            if adapt_save is not None and many and not adapt_shared:
                raise typer.BadParameter("--adapt-save with many scenes needs --adapt-shared (one model for all)")
            opts = AdaptOptions(steps=adapt_steps or DEFAULT_STEPS, minutes=adapt_minutes, seed=seed, srf=srf_mode,
                                srf_weights=weights, gain=gain, init=str(model) if model is not None else None,
                                balance=DEFAULT_BALANCE if adapt_balance is None else adapt_balance,
                                tile=adapt_tile or DEFAULT_TILE)

            def adapt_progress(step: int, total: int, loss: float) -> None:
                if progress_to.get("cb"):
                    progress_to["cb"]("adapting", step, total)
            from ..learn.adapt import starting_weights

            make_fuser = adapt_fuser(settings, opts, device.value, adapt_save, overwrite, adapt_progress)
            inputs = tuple(starting_weights(opts))  # never an output, whatever --overwrite says
        elif use_model:
            from ..learn.precision import check as check_precision
            from ..learn.device import resolve_device

            from ..learn.precision import notes as precision_notes

            check_precision(precision.value, resolve_device(device.value))
            _warn(precision_notes(precision.value, resolve_device(device.value)), quiet)
            make_fuser, weights_file = model_fuser(model, settings, device.value, precision.value)
            inputs = (weights_file,)
        else:
            make_fuser = classical_fuser(ClassicalOptions(method=method.value, srf=srf_mode, srf_weights=weights,
                                                          hcs_mode=hcs_mode.value, hcs_smooth=hcs_smooth), settings)
        if batch_windows is None:
            from ..learn.device import resolve_device
            batch_windows = 4 if use_model and resolve_device(device.value).type == "cuda" else 1
        kwargs = dict(ratio=ratio, scale=scale, bidx=bands, ms_block=ms_block, window=window, creation_options=creation,
                      nodata=nodata, cog=cog, batch=batch_windows, inputs=inputs)
        if many:
            if pan is not None:
                raise typer.BadParameter("--pan names the pan of one scene; with many scenes each is found by its layout")
            shared_ckpt = None
            if adapt and adapt_shared:
                from ..learn.adapt import checkpoint_path

                shared_ckpt = checkpoint_path(adapt_save if adapt_save is not None else output)
                if not shared_ckpt.parent.is_dir():  # made only once the batch starts: not resumable then
                    shared_ckpt = None
                make_fuser = _shared_adapter(scene, settings, opts, device.value, adapt_save, overwrite, quiet,
                                             ratio, scale, bands, ms_block, shared_ckpt)
            ok = _infer_many(scene, output, make_fuser, preview, overwrite, quiet, as_json, kwargs,
                             shard_kn if shard is not None else None)
            if shared_ckpt is not None and ok:
                shared_ckpt.unlink(missing_ok=True)  # every scene is fused: the shared learning is done
            if not ok:
                raise typer.Exit(1)
            return
        if shard is not None:
            raise typer.BadParameter("--shard splits many scenes (a folder or a list); this is one scene")
        if adapt_shared:
            raise typer.BadParameter("--adapt-shared is for many scenes (a folder or a list)")
        files = resolve_scene(scene, pan)
        found = [] if pan is not None else [
            f"using the pan {files.pan} (found by the SpaceNet conventions; --pan chooses another)"]
        _warn(found, quiet)
        if adapt_save is not None:  # before any training: refused at once (the final check knows the run)
            from ..learn.adapt import check_save
            check_save(adapt_save, overwrite, (files.ms, files.pan, files.ref, output, preview, *inputs))
        with _progress(quiet, "model" if use_model else method.value) as cb:
            progress_to["cb"] = cb
            report = fuse_files(files, output, make_fuser, overwrite=overwrite, preview=preview, progress=cb, **kwargs)
        _warn(report.notes, quiet)
        report.notes[:0] = found
        c, h, w = report.shape
        if not quiet:
            if report.adapted:
                err.print(_adapted_line(report.adapted) + (f"; weights {escape(str(adapt_save))}" if adapt_save else ""))
            err.print(f"wrote {escape(str(output))}: {c}x{h}x{w} {report.dtype}{' COG' if cog else ''}, "
                      f"method {report.method}, {report.windows} window(s), {report.seconds:.1f} s"
                      + (f"; preview {escape(str(preview))}" if preview else ""))
        if as_json:
            out.print_json(json.dumps(_report_json(report)))


def _shared_adapter(source: Path, settings, opts, device: str, save: Path | None, overwrite: bool, quiet: bool,
                    ratio, scale, bands, ms_block, checkpoint: Path | None = None):
    """``--adapt-shared``: pair every scene of the batch that can be paired, learn once on them."""
    from ..pipelines.infer import list_scenes, shared_adapt_fuser
    from ..io.rasters import pair_scene

    pairs, skipped = [], []
    for x in list_scenes(source):
        if x.files is None or x.problem:
            continue
        try:
            pairs.append(pair_scene(x.files.ms, x.files.pan, ratio, scale, bidx=bands, ms_block=ms_block))
        except PansharpError as e:
            skipped.append(f"{x.key}: not learnt from ({e})")
    if not pairs:
        raise PansharpError(f"{source}: no scene to learn from")
    _warn(skipped, quiet)
    with _progress(quiet, "shared model") as cb:
        make = shared_adapt_fuser(pairs, settings, opts, device, save, overwrite,
                                  (lambda s, n, loss: cb("adapting", s, n)) if cb else None, checkpoint)
    if not quiet:
        err.print(f"adapted once on {len(pairs)} scenes" + (f"; weights {escape(str(save))}" if save else ""))
    return make


def _adapted_line(a: dict) -> str:
    return (f"adapted on the scene: {a['steps']} steps on {a['tiles']} tiles of {a['tile']} px in {a['seconds']:.1f} s, "
            f"loss {a['first_loss']:.4g} -> {a['last_loss']:.4g}, seed {a['seed']}, from {escape(a['init'])}")


def _report_json(report) -> dict:
    return {"output": str(report.output), "method": report.method, "shape": list(report.shape),
            "dtype": report.dtype, "windows": report.windows, "invalid_pixels": report.invalid_pixels,
            "nodata": "nan" if report.nodata is not None and report.nodata != report.nodata else report.nodata,
            "seconds": round(report.seconds, 3), "notes": report.notes,
            **({"adapted": report.adapted} if report.adapted else {})}


def _infer_many(source: Path, outdir: Path, make_fuser, preview: Path | None, overwrite: bool, quiet: bool,
                as_json: bool, kwargs: dict, shard: tuple[int, int] | None = None) -> bool:
    """Fuse a batch and report it; True when no scene failed."""
    from ..pipelines.infer import fuse_many, list_scenes, select_shard

    listed = list_scenes(source)
    if shard is not None:
        k, n = shard
        total, listed = len(listed), select_shard(listed, k, n)
        if not quiet:
            err.print(f"shard {k}/{n}: {len(listed)} of {total} scenes")
        if not listed:
            return True
    with _progress(quiet, "scenes") as cb:
        outcomes = fuse_many(listed, outdir, make_fuser, preview_dir=preview, overwrite=overwrite, source=source,
                             on_scene=(lambda o, k, n: cb(o.key, k, n)) if cb else None, **kwargs)
    failed = [o for o in outcomes if o.status not in ("ok", "skipped (exists)")]
    if not quiet:
        table = Table(title=f"infer → {escape(str(outdir))}", title_justify="left")
        for col in ("scene", "status", "output"):
            table.add_column(col)
        for o in outcomes:
            status = "[green]ok[/]" if o.status == "ok" else escape(o.status) if o.status.startswith("skipped") \
                else f"[red]{escape(o.status)}[/]"
            table.add_row(escape(o.key), status, escape(o.output.name) if o.output else "-")
        err.print(table)
        done = sum(o.status == "ok" for o in outcomes)
        err.print(f"{done} fused, {len(outcomes) - done - len(failed)} skipped, {len(failed)} failed")
    for o in failed:
        err.print(f"[bold red]error:[/] {escape(o.key)}: {escape(' '.join(o.status.split()))}")
    if as_json:
        for o in outcomes:
            sys.stdout.write(json.dumps({"scene": o.key, "status": o.status,
                                         "output": str(o.output) if o.output else None,
                                         **({"report": _report_json(o.report)} if o.report else {})}) + "\n")
    return not failed


# ---------------------------------------------------------------- train


# Options of a new run; `--resume` continues a run with its own (only its length may change).
RUN_SETTINGS = ("group", "loss", "noise", "batch_size", "lr", "seed", "eval_every", "checkpoint_every",
                "range_fraction", "ei_weight", "srf", "srf_weights", "batch_norm", "init", "overwrite")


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
    import time as _time

    from ..learn import distributed
    from ..pipelines.train import RunComplete, TrainConfig, TrainingInterrupted, resolve_device
    from ..pipelines.train import resume as resume_run
    from ..pipelines.train import train as run_train

    world = distributed.from_environment()  # several processes under torchrun
    if world.parallel and out_dir is None:
        raise typer.BadParameter("data-parallel training needs --out (every process must name the same run folder)")
    quiet = quiet or not world.main
    as_json = as_json and world.main

    weights = _srf_weights(srf_weights, srf.value)
    if epochs is not None and steps is not None:
        raise typer.BadParameter("give --epochs or --steps, not both")
    if resume and out_dir is None:
        raise typer.BadParameter("--resume needs --out RUN_FOLDER")
    if not resume and tiles is None:
        raise typer.BadParameter("--tiles is required (a prepare folder)")
    given: dict = {}
    if resume:  # compared with the run's own settings by the library: equal ones are accepted
        values = dict(group=group, loss=loss, noise=noise, batch_size=batch_size, lr=lr, seed=seed,
                      eval_every=eval_every, checkpoint_every=checkpoint_every, range_fraction=range_fraction,
                      ei_weight=ei_weight, srf=srf, srf_weights=weights, batch_norm=batch_norm, init=init,
                      overwrite=overwrite)
        for n in RUN_SETTINGS:
            if ctx.get_parameter_source(n).name not in ("DEFAULT", "DEFAULT_MAP"):
                v = values[n]
                given[n] = v.value if isinstance(v, Enum) else str(v) if isinstance(v, Path) else v
    with _errors():
        if world.parallel:
            distributed.init(world, resolve_device(distributed.device_for(world, device.value)))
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
            if resume:
                report = resume_run(out_dir, steps=steps, epochs=epochs, device=device.value, progress=update,
                                    tiles=tiles, world=world, settings=given)
            else:
                cfg = TrainConfig(tiles=str(tiles), group=group.value, loss=loss.value, noise=noise.value,
                                  epochs=epochs, steps=steps, batch_size=batch_size, lr=lr, seed=seed,
                                  eval_every=eval_every, checkpoint_every=checkpoint_every,
                                  range_fraction=range_fraction, ei_weight=ei_weight, srf=srf.value,
                                  srf_weights=weights, batch_norm=batch_norm,
                                  init=str(init) if init is not None else None)
                run = out_dir or Path("runs") / f"{loss.value}-{group.value}-{_time.strftime('%Y%m%d-%H%M%S')}"
                report = run_train(cfg, run, device=device.value, overwrite=overwrite, progress=update,
                                   world=world)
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
            distributed.close(world)
        if not quiet:
            ev = report.final_eval or {}
            shown = ", ".join(f"{k} {ev[k]:.4g}" for k in ("psnr", "ergas", "sam", "qnr", "qnr_paper") if k in ev)
            losses = (f"; loss {report.first_loss:.4g} -> {report.last_loss:.4g}"
                      if report.first_loss is not None else "")
            err.print(f"trained {report.steps - report.resumed_from} steps (to step {report.steps}) in "
                      f"{report.seconds:.1f} s{losses}"
                      + (f"; test: {shown}" if shown else "") + f"; weights: {report.run / 'model.safetensors'}")
        if as_json:
            out.print_json(json.dumps({"run": str(report.run), "steps": report.steps, "seconds": round(report.seconds, 2),
                                       "first_loss": report.first_loss, "last_loss": report.last_loss,
                                       "test": report.final_eval}))


# ---------------------------------------------------------------- score


# The table's columns: the headline of each family (every metric is in --format json/csv).
TABLE_COLUMNS = (("hqnr", "HQNR"), ("d_lambda_k", "D_λ(K)"), ("d_s", "D_s"), ("rqnr", "RQNR"),
                 ("d_s_r", "D_S^R"), ("r_q2n", "R-Q2n"), ("r_sam", "R-SAM°"), ("r_ergas", "R-ERGAS"),
                 ("d_rho", "D_ρ"), ("qnr", "QNR"), ("qnr_paper", "QNR(paper)"),
                 ("psnr", "PSNR"), ("ergas", "ERGAS"), ("sam", "SAM°"), ("q2n", "Q2n"), ("scc", "SCC"))


def _gains(mtf: dict) -> str:
    """``0.300/0.150``, or ``0.22–0.34/0.150`` for per-band gains: the Nyquist gains the
    no-reference indices were computed with."""
    g = mtf.get("ms_gains") or []
    ms = "?" if not g else f"{g[0]:.3f}" if max(g) - min(g) < 5e-4 else f"{min(g):.2f}–{max(g):.2f}"
    return f"{ms}/{mtf['pan_gain']:.3f}" if mtf.get("pan_gain") is not None else ms


def _score_table(records: list[dict]) -> None:
    cols = [(k, label) for k, label in TABLE_COLUMNS if k == "hqnr" or any(r.get(k) is not None for r in records)]
    q2n_name = next((r["config"]["q2n_name"] for r in records if r.get("q2n") is not None), "Q2n")
    table = Table(title="pansharp score (HQNR = (1-D_λ(K))(1-D_s); QNR: classic UIQI, α=β=1; QNR(paper): "
                        "SSIM, β=1.5; SAM in degrees; every convention: --format json)", title_justify="left")
    table.add_column("file")
    for k, label in cols:
        table.add_column(q2n_name if k == "q2n" else label, justify="right")
    table.add_column("MTF gains MS/pan", justify="right")
    for r in records:
        table.add_row(escape(r["path"]), *("n/a" if r.get(k) is None else f"{r[k]:.4f}" for k, _ in cols),
                      _gains(r["config"]["mtf"]))
    wide = max(len(r["path"]) for r in records) + 11 * len(cols) + 18
    Console(highlight=False, width=max(out.width, wide)).print(table)


@command
def score(
    fused: Annotated[list[str], typer.Argument(metavar="FUSED", help="Fused GeoTIFFs ('-' reads paths from stdin).")],
    ms: Annotated[Path | None, typer.Option("--ms", help="The MS the fused file was made from.")] = None,
    pan: Annotated[Path | None, typer.Option("--pan", help="The pan the fused file was made from.")] = None,
    ref: Annotated[Path | None, typer.Option("--ref", help="Reference HRMS (enables PSNR, SSIM, ERGAS, SAM, Q, Q2n, SCC).")] = None,
    tiles: Annotated[Path | None, typer.Option("--tiles", help="A prepare folder: inputs and reference by key.")] = None,
    fmt: Annotated[Format, typer.Option("--format", help="Output format on stdout.")] = Format.table,
    sigma: Sigma = None,
    sensor: SensorOpt = None,
    padding: Annotated[Padding | None, typer.Option("--padding", help="Border handling of the MTF blur (default: as recorded in the fused file's tags, else reflect).")] = None,
    scale: Scale = None,
    bidx: Annotated[str | None, typer.Option("-b", "--bidx", help="The MS bands the fused file was made from, 1-based (default: from its tags, else all).")] = None,
    ms_block: Annotated[int | None, typer.Option("--ms-block", min=1, help="As in infer (default: from the fused file's tags, else 1).")] = None,
    jobs: Annotated[int, typer.Option("-j", "--jobs", min=1, help="Score N files in parallel (output stays in input order).")] = 1,
    plot: Annotated[Path | None, typer.Option("--plot", help="Also draw every metric per file into this PNG.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing --plot file.")] = False,
    quiet: Quiet = False,
) -> None:
    """Score fused images: HQNR, Khan's D_λ, D_S^R, RQNR, reprojection metrics, D_ρ, the classic and the
    paper's QNR (no reference) and, with a reference, PSNR/SSIM/ERGAS/SAM/Q/Q2n/SCC. Memory stays bounded."""
    from ..io.fsutil import check_not_an_input, check_output_file, check_suffix
    from ..pipelines.score import METRIC_ORDER, input_files, score_many

    paths = []
    for p in fused:
        # '-': one path per line; blank lines and '# comments' are skipped (as in infer's lists)
        paths += [ln.strip() for ln in sys.stdin if ln.strip() and not ln.strip().startswith("#")] if p == "-" else [p]
    if not paths:
        raise typer.BadParameter("no fused files given")
    override = _mtf_settings(sigma, sensor, padding or Padding.reflect)
    override = override if override.given else None
    bands = _bidx(bidx)
    kwargs = dict(ms=ms, pan=pan, ref=ref, tiles=tiles, mtf=override, scale=scale, ms_block=ms_block,
                  padding=padding.value if padding else None, bidx=bands)
    if plot is not None:
        with _errors():
            check_not_an_input(plot, [*map(Path, paths), *input_files(paths, kwargs)], option="--plot")
            check_suffix(plot, (".png",), "--plot", "a PNG chart")
            check_output_file(plot, overwrite)
    records, failed = [], []
    writer = csv.writer(sys.stdout) if fmt == Format.csv else None
    if writer:
        writer.writerow(["path", *METRIC_ORDER])
    with _progress(quiet or jobs > 1 or len(paths) > 1, "scoring") as cb:
        progress = (lambda done, total: cb("scoring", done, total)) if cb else None
        for p, result in zip(paths, score_many(paths, kwargs, jobs, progress)):
            try:
                with _errors():
                    if isinstance(result, BaseException):
                        raise result
            except typer.Exit as e:
                if e.exit_code not in (1, 2):
                    raise  # interrupted
                failed.append(e.exit_code)
                continue
            rec = result
            records.append(rec)
            if not quiet:  # what makes a number null or partial, in every format
                _warn([f"{rec['path']}: {n}" for n in rec.get("notes", ())], quiet)
            if fmt == Format.json:
                sys.stdout.write(json.dumps(rec) + "\n")
                sys.stdout.flush()
            elif writer:
                writer.writerow([rec["path"], *("" if rec.get(k) is None else f"{rec[k]:.6g}" for k in METRIC_ORDER)])
                sys.stdout.flush()
    if fmt == Format.table and records:
        _score_table(records)
    if plot is not None and records:
        from ..metrics.plot import plot_scores
        with _errors():
            plot_scores(records, plot, overwrite)
        if not quiet:
            err.print(f"plot: {escape(str(plot))}")
    if failed:
        raise typer.Exit(max(failed))  # 2 when an option did not fit some file

