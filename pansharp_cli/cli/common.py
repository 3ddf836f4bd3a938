"""What every subcommand shares: the Typer app and its conventions, the option types, the
consoles, progress, and the mapping of errors to exit codes.

Exit codes: 0 success; 1 a data or runtime error (one line on stderr); 2 a usage error.
Data goes to stdout, progress and messages to stderr.
"""

from __future__ import annotations

import math
import os
import sys
import time
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from typer import _click  # the Click Typer vendors (its exception types)
from typer.core import TyperCommand, TyperGroup

from .. import __version__, signals
from ..choices import (ALIGN_MODES, BASES, GROUPS, HCS_MODES, LOSSES, METHODS, NOISE, PADDINGS, PRECISIONS,
                       PREPARE_MODES, SENSOR_NAMES, SHARPNESS_MODES, SRF_MODES, TRAIN_SRF)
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
        _check_finite(self.get_params(ctx), args, ctx)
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


NAN_MEANS_SOMETHING = {"nodata"}  # --nodata nan: NaN marks a float output's empty pixels


def _check_finite(params, args: list[str], ctx) -> None:
    """Refuse ``nan`` and ``inf`` for every number option, in one wording, before Typer's range
    checks (which tell ``nan`` that it "should be greater than or equal to 0")."""
    floats = {o for p in params if _is_float(p) and p.name not in NAN_MEANS_SOMETHING for o in p.opts}
    for k, arg in enumerate(args):
        if arg == "--":
            return
        name, eq, value = arg.partition("=")
        if name not in floats or (not eq and k + 1 >= len(args)):
            continue
        value = value if eq else args[k + 1]
        try:
            number = float(value)
        except ValueError:
            continue  # not a number: Typer says so
        if not math.isfinite(number):
            raise typer.BadParameter(f"{value} is not a finite number", ctx=ctx, param_hint=f"'{name}'")


def _is_float(param) -> bool:
    """Whether an option takes a float (``float`` or ``float | None``)."""
    kind = getattr(getattr(param, "type_descriptor", None), "annotation", None)
    return kind is float or (getattr(kind, "__args__", None) is not None and float in kind.__args__)


class _Notes:
    """What GDAL and Python warn about while a command runs, as one-line ``note:`` lines: GDAL's
    warnings (``TIFFReadDirectory: ...``, which it would print raw on stderr) and Python's
    (``RuntimeWarning: ...``) once each as they come; GDAL's errors, which also come as exceptions
    that end in one ``error:`` line, only when the command succeeds anyway. Nothing with ``-q``."""

    def __init__(self, quiet: bool):
        import logging

        self.quiet, self.seen, self.held = quiet, set(), []
        notes = self

        class Handler(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                import re

                # "CPLE_AppDefined in ...", "CPLE_AppDefined:...": GDAL's error class, not the message
                text = re.sub(r"^CPLE_\w+(?: in |:)", "", " ".join(record.getMessage().split()))
                if record.levelno >= logging.ERROR:
                    notes.held.append(f"GDAL: {text}")
                else:
                    notes.say(f"GDAL: {text}")

        self.handler = Handler(logging.WARNING)

    def say(self, text: str) -> None:
        import re

        key = re.sub(r"^GDAL: \S+?\.(?:tiff?|vrt|png|jpe?g): ", "GDAL: ", text, flags=re.IGNORECASE)  # once, with or without the file
        if key not in self.seen and not self.quiet:
            self.seen.add(key)
            err.print(f"[yellow]note:[/] {escape(text)}")

    def warning(self, message, category, filename, lineno, file=None, line=None) -> None:
        self.say(f"{category.__name__}: {' '.join(str(message).split())} ({Path(filename).name}:{lineno})")

    @contextmanager
    def catching(self):
        import logging
        import warnings

        import rasterio

        logger = logging.getLogger("rasterio")
        level, propagate = logger.level, logger.propagate
        logger.addHandler(self.handler)
        logger.propagate = False  # not also to Python's last-resort handler, which prints it raw
        if logger.level == logging.NOTSET or logger.level > logging.WARNING:
            logger.setLevel(logging.WARNING)
        try:
            # GDAL prints "Warning 1: ..." itself outside a rasterio environment; inside, it
            # reports to rasterio's logger
            with warnings.catch_warnings(), rasterio.Env(), _libtiff_errors_unprinted():
                warnings.showwarning = self.warning  # what the filters let through (RuntimeWarning, ...)
                for developers_only in (DeprecationWarning, PendingDeprecationWarning, FutureWarning,
                                        rasterio.errors.NotGeoreferencedWarning):  # said in a note of ours
                    warnings.filterwarnings("ignore", category=developers_only)
                yield
                for text in self.held:
                    self.say(text)
        finally:
            logger.removeHandler(self.handler)
            logger.setLevel(level)
            logger.propagate = propagate


@contextmanager
def _libtiff_errors_unprinted():
    """libtiff's process-wide error handler off while a command runs: GDAL reports each failed
    TIFF write or read to pansharp as an exception (one ``error:`` line), while libtiff would
    also print its own line to the process's stderr (``_tiffWriteProc: No space left on
    device.``, several times for one full disk), where Python cannot catch it. Best effort:
    the libtiff loaded into this process is found in ``/proc/self/maps`` (Linux); elsewhere
    nothing changes."""
    import ctypes

    lib = None
    try:
        with open("/proc/self/maps") as maps:
            path = next((ln.split()[-1] for ln in maps if "libtiff" in ln.split()[-1]), None)
        if path:
            lib = ctypes.CDLL(path)
            lib.TIFFSetErrorHandler.restype = ctypes.c_void_p
            lib.TIFFSetErrorHandler.argtypes = [ctypes.c_void_p]
    except (OSError, AttributeError, IndexError):
        lib = None
    previous = lib.TIFFSetErrorHandler(None) if lib is not None else None
    try:
        yield
    finally:
        if lib is not None:
            lib.TIFFSetErrorHandler(previous)


class _Command(_Conventions, TyperCommand):
    def invoke(self, ctx):
        with _Notes(bool(ctx.params.get("quiet"))).catching():
            return super().invoke(ctx)


class _Group(_Conventions, TyperGroup):
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Usage errors as one ``error: …`` line naming the option (Typer draws a box of 3–5
        lines), so that ``grep ^error:`` finds every mistake; exit code 2 as before."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _click.exceptions.NoArgsIsHelpError as e:  # the help is printed: say what is missing
            _fail(f"no command given: choose one of {', '.join(self.list_commands(e.ctx))} "
                  "(pansharp COMMAND --help tells each)")
            sys.exit(e.exit_code)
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
Base = _choices("Base", BASES)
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
Sharpness = _choices("Sharpness", SHARPNESS_MODES)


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
Align = _choices("Align", ALIGN_MODES)
AlignOpt = Annotated[Align, typer.Option("--align", help="How the MS sits on the pan: geo (by the geotransforms) or pixels (by the pixel grids alone, the ratio from the sizes or --ratio, the phase from --ms-phase; the MS's georeferencing is ignored, the pan's kept; for chips whose geotransforms are missing or contradict each other).")]
MsPhase = Annotated[str, typer.Option("--ms-phase", metavar="auto|center|corner|toolbox|DY,DX", help="Where MS pixel (0, 0) is centred on the pan when the files do not say (no georeferencing, or --align pixels): auto (estimated from the pair with its blur; corner when the pair cannot tell), center (on pan pixel 0), corner (pixel-is-area: MS pixel i covers pan pixels r*i ... r*i+r-1, centre r*i+(r-1)/2), toolbox (r*i + r/2, the toolboxes' reduced datasets) or DY,DX in pan pixels.")]
MsBlock = Annotated[int, typer.Option("--ms-block", min=1, help="The MS was nearest-upsampled by its provider into KxK blocks of equal pixels: read it at its true resolution.")]
DeviceOpt = Annotated[Device, typer.Option("--device", help="Where the network runs.")]
ThreadsOpt = Annotated[int | None, typer.Option("--threads", min=1, help="CPU threads to use (default: PANSHARP_THREADS, OMP_NUM_THREADS, SLURM_CPUS_PER_TASK, the cgroup CPU quota, the CPU affinity mask, else the machine's CPUs; said in a note).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print a JSON report on stdout.")]
SrfWeights = Annotated[str | None, typer.Option("--srf-weights", help="Comma-separated weights for --srf fixed.")]
PanOpt = Annotated[Path | None, typer.Option("--pan", help="The pan GeoTIFF (default: found by SpaceNet conventions).")]
MsAsset = Annotated[str | None, typer.Option("--ms-asset", metavar="KEY", help="SCENE is a STAC Item: the asset that is the MS (default: found by its bands and roles).", rich_help_panel="STAC")]
PanAsset = Annotated[str | None, typer.Option("--pan-asset", metavar="KEY", help="SCENE is a STAC Item: the asset that is the pan (default: its one band whose common_name is pan).", rich_help_panel="STAC")]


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
    except BrokenPipeError:
        raise  # stdout closed early: quiet, exit 141 (_Conventions.invoke)
    except OSError as e:  # the system refused a file operation pansharp did not foresee: name the file
        where = f"{e.filename}: " if e.filename else ""
        raise _fail(f"{where}{e.strerror or e}") from None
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


def _warn(notes: list[str], quiet: bool) -> None:
    if not quiet:
        for n in notes:
            err.print(f"[yellow]note:[/] {escape(n)}")


def _srf_weights(value: str | None) -> tuple[float, ...] | None:
    """``--srf-weights w1,w2,...`` as numbers (the library checks them and their ``--srf``)."""
    if not value:
        return None
    try:
        return tuple(float(v) for v in value.split(","))
    except ValueError:
        raise typer.BadParameter(f"--srf-weights {value!r} is not a comma-separated list of numbers") from None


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
