"""The public Python API: one function per subcommand, over the typed request the CLI builds for it.

    from pathlib import Path
    from pansharp_cli.api import InferRequest, fuse

    result = fuse(InferRequest(scene=Path("ms.tif"), pan=Path("pan.tif"), output=Path("out.tif"),
                               method="mtf-glp-hpm"))

The CLI builds these same requests from its options and calls these same functions (``cli/``), so a
script gets the command line's checks, refusals and outputs: a contradiction between options raises
:class:`UsageError` (the CLI's exit code 2), a problem with the data :class:`PansharpError` (exit 1).
Nothing is printed: a :class:`Reporter` (``fuse``) or a ``progress`` callback receives what a run says.
Every name here is importable from ``pansharp_cli.api``; the modules behind it are not promised.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from .errors import PansharpError, UsageError

__all__ = ["InferRequest", "InferResult", "PansharpError", "PrepareOptions", "PrepareRequest", "Reporter",
           "ScoreOutcome", "ScoreRequest", "TrainRequest", "UsageError", "fuse", "fuse_item", "fuse_pair", "prepare", "score",
           "train"]


def __getattr__(name: str):
    """The request and result types, imported when first named (``import pansharp_cli.api`` alone
    imports no torch)."""
    if name in ("InferRequest", "InferResult", "Reporter"):
        from .pipelines import infer

        return getattr(infer, name)
    if name == "TrainRequest":
        from .pipelines.train import TrainRequest

        return TrainRequest
    if name == "PrepareOptions":
        from .pipelines.prepare import PrepareOptions

        return PrepareOptions
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def fuse(request, reporter=None):
    """``pansharp infer``: fuse the scene (or the folder, list or STAC Item) of an
    :class:`InferRequest` into its output; returns an :class:`InferResult` (one scene's
    ``report``, or a batch's ``outcomes`` and ``failed``). ``reporter``: a :class:`Reporter`
    that receives the run's notes, lines and progress (None: silent)."""
    from .pipelines.infer import run_infer

    return run_infer(request, reporter)


def fuse_item(item, out_dir, reporter=None, **options):
    """Fuse one STAC Item's pan and MS into ``out_dir/<item id>.tif`` with its STAC Item beside it;
    returns that Item (a ``pystac.Item``). ``item``: a ``pystac.Item``, its dict, or its JSON's
    path or URL; ``options``: :class:`InferRequest`'s fields (``method``, ``threads``,
    ``overwrite``...). A batch of one: a finished output of the same settings and inputs is kept and
    its Item returned; safe to call from many processes at once (a Dask or Ray task)."""
    from .pipelines.infer.items import fuse_item as run

    return run(item, out_dir, reporter, **options)


def fuse_pair(ms, pan, out_dir, key=None, reporter=None, **options):
    """:func:`fuse_item`'s twin for an MS and a pan file: fused into ``out_dir/<key>.tif`` (``key``
    default: the MS file's stem, or its folder's name for ``ms.tif``) with its STAC Item beside it,
    which it returns; the same batch of one (a rerun keeps a finished output), options and errors."""
    from .pipelines.infer.items import fuse_pair as run

    return run(ms, pan, out_dir, key, reporter, **options)


def train(request, progress=None):
    """``pansharp train``: train (or resume, or extend) the run of a :class:`TrainRequest`; returns
    its ``TrainReport`` (the run folder, steps, losses, the final evaluation). ``progress(step,
    total, terms)`` is called at each step."""
    from .pipelines.train import run_training

    return run_training(request, progress)


@dataclass(frozen=True)
class PrepareRequest:
    """What ``pansharp prepare SRC OUT`` is asked: the source (a SpaceNet-style folder, or an MS
    GeoTIFF with ``mode`` full/reduced), the output folder, the settings (a
    :class:`PrepareOptions`: mode, size, MTF, noise, split...; ``PrepareOptions.from_choices``
    builds them from the command line's choices and checks them), the pan of a single MS file,
    and whether an existing output folder of ``prepare`` may be replaced."""

    src: Path
    out: Path
    options: object = None  # PrepareOptions (default: the defaults)
    pan: Path | None = None
    overwrite: bool = False
    threads: int | None = None  # CPU threads (None: from the allocation; docs/guide/scale-out.md)


def prepare(request: PrepareRequest, progress=None):
    """``pansharp prepare``: write the tiles and manifest of a :class:`PrepareRequest`; returns the
    ``PrepareReport`` (a row per tile, failed keys among them, and the warnings). ``progress(stage,
    done, total)`` is called per scene."""
    from .pipelines.prepare import PrepareOptions, prepare as run

    opts = request.options if request.options is not None else PrepareOptions()
    return run(Path(request.src), Path(request.out), opts, pan=request.pan, overwrite=request.overwrite,
               progress=progress, cpu_threads=request.threads)


@dataclass(frozen=True)
class ScoreRequest:
    """What ``pansharp score FUSED...`` is asked: the fused files, and where their inputs come from
    when not from the tags ``infer`` wrote (``ms``, ``pan``, ``ref``, ``tiles``), how to read them
    (``scale``, ``ms_block``, ``bidx``, ``align``, ``ms_phase``), the MTF to score with instead of
    the recorded one (``sigma`` in pan pixels or ``"auto"``, or ``sensor``; ``padding``), and
    ``jobs`` worker processes sharing ``threads`` CPU threads (None: from the allocation)."""

    paths: tuple[str, ...]
    ms: Path | None = None
    pan: Path | None = None
    ref: Path | None = None
    tiles: Path | None = None
    scale: float | None = None
    ms_block: int | None = None  # None: from the fused file's tags, else 1
    bidx: tuple[int, ...] | None = None  # None: from the tags, else every band
    align: str | None = None  # None: from the tags, else geo
    ms_phase: str | None = None  # None: from the tags, else auto
    sigma: float | str | None = None
    sensor: str | None = None
    padding: str | None = None
    jobs: int = 1
    threads: int | None = None

    def options(self) -> dict:
        """The scoring options, checked (raises :class:`UsageError` for a contradiction)."""
        from .pipelines.score import cpu_allocation, score_options

        if not self.paths:
            raise UsageError("no fused files given")
        if self.jobs < 1:
            raise UsageError(f"jobs {self.jobs}: at least 1")
        if self.threads is not None and self.threads < 1:
            raise UsageError(f"threads {self.threads}: at least 1")
        cpu_allocation(self.threads)  # a bad PANSHARP_THREADS (or the like) refused here, not mid-run
        return score_options(self.sigma, self.sensor, self.padding, ms=self.ms, pan=self.pan, ref=self.ref,
                             tiles=self.tiles, scale=self.scale, ms_block=self.ms_block, bidx=self.bidx,
                             align=self.align, ms_phase=self.ms_phase)


@dataclass(frozen=True)
class ScoreOutcome:
    """One fused file's scores (``record``: every metric by name, None where undefined, and its
    ``notes``) or why it could not be scored (``error``, a :class:`PansharpError` or
    :class:`UsageError`)."""

    path: str
    record: dict | None
    error: BaseException | None


def score(request: ScoreRequest, progress=None) -> Iterator[ScoreOutcome]:
    """``pansharp score``: score each file of a :class:`ScoreRequest`, in input order, one
    :class:`ScoreOutcome` each (a file that fails does not stop the others). ``progress(done,
    total)`` is called per tile with one job, per file with several."""
    from .pipelines.score import score_many

    kwargs = request.options()
    for path, result in zip(request.paths, score_many(list(request.paths), kwargs, request.jobs, progress,
                                                                   request.threads)):
        if isinstance(result, BaseException):
            yield ScoreOutcome(path, None, result)
        else:
            yield ScoreOutcome(path, result, None)
