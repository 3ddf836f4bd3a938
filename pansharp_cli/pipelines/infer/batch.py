"""Batches of ``infer``: the scenes of a folder or list, shards of them, and fusing them all
into one output folder (finished outputs skipped, a failing scene reported, not fatal)."""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ...errors import PansharpError, UsageError
from ...io.layouts import SceneFiles
from ...io.rasters import TAG_PREFIX
from ...methods.fusers import MakeFuser
from .scene import FuseReport, fuse_files


@dataclass(frozen=True)
class ListedScene:
    """One scene of a folder or list: its files, or why it cannot be fused (a missing pan...)."""

    key: str
    files: SceneFiles | None
    problem: str | None = None
    folder: Path | None = None  # the tile folder, when a list names one


def _missing_role(s: SceneFiles, src: Path) -> str | None:
    if s.ms is None:
        return f"{s.pan}: no MS file for this pan in {src}"
    if s.pan is None:
        return f"{s.ms}: no pan file for this MS in {src} (by the SpaceNet conventions)"
    return None


def list_scenes(src: Path) -> list[ListedScene]:
    """The scenes of a folder (any SpaceNet layout, or a ``prepare`` output) or of a text file
    listing one MS file or tile folder per line (``#`` starts a comment). Keys must be unique
    (they name the outputs).

    A scene that cannot be fused (an MS without its pan, a pan without its MS, a listed path that
    does not exist) is kept, with its ``problem``, so that the batch reports it as failed.
    Raises :class:`PansharpError` only when nothing at all is found.
    """
    from ...io.layouts import find_scenes, resolve_scene

    src = Path(src)
    listed: list[ListedScene] = []
    if src.is_file():
        try:
            text = src.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise PansharpError(f"{src}: cannot read the list of scenes ({e})") from None
        lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
        for ln in lines:
            p = Path(ln) if Path(ln).is_absolute() else (src.parent / ln)
            key = p.name if p.is_dir() else (p.absolute().parent.name if p.stem.lower() in ("ms", "lrms", "mul")
                                              else p.stem)
            try:
                s = resolve_scene(p, None)
                listed.append(ListedScene(key, SceneFiles(key, s.pan, s.ms, s.ref), folder=p if p.is_dir() else None))
            except PansharpError as e:
                listed.append(ListedScene(key, None, f"{e} (listed in {src})"))
    else:
        for s in find_scenes(src):
            if s.ms is None and s.pan is None:
                continue
            listed.append(ListedScene(s.key, s, _missing_role(s, src)))
        if listed and all(x.files.ms is None for x in listed):
            raise PansharpError(f"{src}: no MS file found (only pans); nothing to fuse")
    if not listed:
        raise PansharpError(f"{src}: no scene listed" if src.is_file() else f"{src}: no scene with an MS or a pan file")
    keys = [x.key for x in listed]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise PansharpError(f"{src}: several scenes share the name {dup[0]!r}; outputs would collide")
    return listed


SHARD_MAX = 10_000_000  # more shards than any scheduler's array (Slurm's MaxArraySize is at most 4,000,001)


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` → ``(K, N)``, ``1 ≤ K ≤ N``; raises :class:`UsageError` naming ``--shard``."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected K/N, two whole numbers (shard K of N, K from 1 to N)") from None
    if not 1 <= n <= SHARD_MAX:
        raise UsageError(f"--shard {text}: N must be from 1 to {SHARD_MAX:,} (no job array has more tasks; "
                         f"got {n:,})")
    if not 1 <= k <= n:
        raise UsageError(f"--shard {text}: K must be from 1 to N (got shard {k} of {n})")
    return k, n


def shard_of(key: str, n: int) -> int:
    """The shard (1 … ``n``) a scene belongs to: CRC-32 of its key modulo ``n``, plus 1.

    It depends on the key alone, so a scene stays in its shard however the folder or list
    around it changes (shards started at different times never overlap or leave a gap).
    """
    return zlib.crc32(key.encode("utf-8")) % n + 1


def select_shard(listed: list[ListedScene], k: int, n: int) -> list[ListedScene]:
    """The scenes of shard ``k`` of ``n`` (:func:`shard_of`), in their listed order."""
    return [x for x in listed if shard_of(x.key, n) == k]


def scene_inputs(listed: list[ListedScene]) -> tuple[Path, ...]:
    """Every input file of a batch (none may be overwritten by any output)."""
    return tuple(p for x in listed if x.files for p in (x.files.ms, x.files.pan, x.files.ref) if p is not None)


@dataclass
class SceneOutcome:
    key: str
    output: Path | None  # None when nothing was written (a failed scene)
    status: str  # "ok", "skipped (exists)" or the error message
    report: FuseReport | None = None


def _prepare_dir(path: Path, what: str) -> list[Path]:
    """Create an output folder of a batch and check once that it takes files; returns the
    folders it created (removed again by :func:`_remove_if_empty` when nothing was written)."""
    from ...io.fsutil import check_not_protected

    check_not_protected(path, folder=True)
    created = []
    p = path.absolute()
    while not p.exists() and p != p.parent:
        created.append(p)
        p = p.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PansharpError(f"{path}: cannot create the {what} folder ({e.strerror})") from None
    if not path.is_dir():
        raise PansharpError(f"{path}: exists and is not a folder")
    if not os.access(path, os.W_OK | os.X_OK):
        _remove_if_empty(created)
        raise PansharpError(f"{path}: {what} folder is not writable")
    return created


def _remove_if_empty(created: list[Path]) -> None:
    """Remove the folders a batch created (innermost first) where they stayed empty."""
    for d in created:
        try:
            d.rmdir()
        except OSError:
            return


def is_pansharp_output(path: Path) -> bool:
    """Whether ``path`` is a GeoTIFF ``infer`` wrote (it carries the ``PANSHARP_METHOD`` tag)."""
    from ...io.rasters import open_raster

    try:
        with open_raster(path) as ds:
            return TAG_PREFIX + "METHOD" in ds.tags()
    except PansharpError:
        return False


def fuse_many(listed: list[ListedScene], outdir: Path, make_fuser: MakeFuser, *, preview_dir: Path | None = None,
              overwrite: bool = False, on_scene: Callable[[SceneOutcome, int, int], None] | None = None,
              source: Path | None = None, inputs: tuple[Path, ...] = (), **kwargs) -> list[SceneOutcome]:
    """Fuse every scene into ``outdir/<key>.tif``; finished outputs are skipped (unless
    ``overwrite``), and a failing scene (including one listed with a problem) is reported
    without stopping the others.

    ``outdir`` and ``preview_dir`` may not be or lie inside ``source`` (the folder or list the
    scenes came from) or a listed tile folder; no output file may be the list, a scene's file or
    one of ``inputs`` (a model's weights). The folders are created and checked for writing once,
    before any scene runs.
    """
    from ...io.fsutil import check_not_an_input

    outdir = Path(outdir)
    inputs = scene_inputs(listed) + tuple(inputs) + ((source,) if source is not None and source.is_file() else ())
    roots = ((source,) if source is not None else ()) + tuple(x.folder for x in listed if x.folder is not None)
    for folder, option in ((outdir, "-o"), (preview_dir, "--preview")):
        if folder is not None:
            check_not_an_input(Path(folder), roots, folder=True, may_hold_inputs=True, option=option)
    from rasterio.errors import RasterioError

    created = [_prepare_dir(outdir, "output")]
    if preview_dir is not None:
        try:
            created.append(_prepare_dir(Path(preview_dir), "preview"))
        except PansharpError:
            _remove_if_empty(created[0])
            raise
    outcomes = []
    try:
        for k, x in enumerate(listed, 1):
            out = outdir / f"{x.key}.tif"
            if x.problem is not None:
                o = SceneOutcome(x.key, None, x.problem)
            elif out.exists() and not overwrite:
                o = SceneOutcome(x.key, out, "skipped (exists)")
            else:
                try:
                    if out.exists() and not is_pansharp_output(out):
                        check_not_an_input(out, (*scene_inputs([x]), *inputs), option="-o")  # the first refusal
                        raise UsageError(f"{out}: exists and is not a pansharp output (no PANSHARP tags); "
                                         "--overwrite replaces only what infer wrote: move it away")
                    png = Path(preview_dir) / f"{x.key}.png" if preview_dir is not None else None
                    o = SceneOutcome(x.key, out, "ok", fuse_files(x.files, out, make_fuser, overwrite=overwrite,
                                                                   preview=png, inputs=inputs, **kwargs))
                except PansharpError as e:
                    o = SceneOutcome(x.key, None, str(e))
                except RasterioError as e:  # named here, so that the batch goes on to its summary
                    o = SceneOutcome(x.key, None, f"{x.files.ms}: raster error ({' '.join(str(e).split())})")
            outcomes.append(o)
            if on_scene:
                on_scene(o, k, len(listed))
    finally:
        for c in created:
            _remove_if_empty(c)  # a batch that wrote nothing leaves no empty folder
    return outcomes
