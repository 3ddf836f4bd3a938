"""The pipeline behind ``pansharp infer``: fuse a scene window by window into a GeoTIFF.

Memory is bounded by the window size, not the scene: each window is read from disk with a
halo wide enough for every operator (a fuser's :meth:`halo`), fused, cropped to its core and
written. Methods that need scene statistics make a first streaming pass
(:class:`classical.Moments`) before the writing pass, so the result does not depend on the
window size (tested). A fuser (:mod:`methods.fusers`) is a classical method or a trained
network; both take the same path.
"""

from __future__ import annotations

import json
import os
import time
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .. import __version__
from ..methods import classical
from ..methods.classical import ClassicalOptions, Moments
from ..errors import PansharpError, UsageError
from ..physics.bandcheck import check_bands
from ..physics.kernels import MTF
from ..io.layouts import SceneFiles
from ..io.rasters import (TAG_PREFIX, RasterWriter, SceneReader, ScenePair, bounded_gdal_cache, check_creation_options,
                      check_ms_has_data, check_nodata, output_profile, pair_scene)
from ..tiling.windows import SceneWindow, count_windows, iter_scene_windows, round_up
from ..methods.fusers import (ClassicalFuser, Fuser, MakeFuser, ModelFuser, WindowTensors, accumulate, prepare_tensors)

Progress = Callable[[str, int, int], None]  # (stage, windows done, windows total)
DEFAULT_WINDOW = 1024


@dataclass
class FuseReport:
    """What :func:`fuse_scene` did."""

    output: Path
    method: str
    shape: tuple[int, int, int]
    dtype: str
    windows: int
    invalid_pixels: int
    nodata: float | None
    seconds: float
    notes: list[str] = field(default_factory=list)
    adapted: dict | None = None  # what an adaptation did (steps, time, losses, seed, init)


def _read(reader: SceneReader, sw: SceneWindow, pair: ScenePair, fuser: Fuser) -> WindowTensors:
    pan, pan_valid = reader.read_pan(sw.read)
    ms, ms_valid = reader.read_ms(sw.read_lr)
    return prepare_tensors(ms, ms_valid, pan, pan_valid, pair.ratio, fuser.opts, fuser.support(pair.ratio))


def input_tags(role: str, path: Path, output: Path) -> dict[str, str]:
    """``ROLE`` (the absolute path), ``ROLE_REL`` (relative to the output's folder, so that a
    delivery moved as a whole still scores) and ``ROLE_FINGERPRINT`` (:func:`fsutil.fingerprint`,
    so that ``score`` can tell when the file is no longer the one fused)."""
    from ..io.fsutil import fingerprint

    path = Path(path).resolve()
    tags = {role: str(path), f"{role}_FINGERPRINT": fingerprint(path)}
    try:
        tags[f"{role}_REL"] = os.path.relpath(path, Path(output).resolve().parent)
    except ValueError:  # another drive (Windows): no relative path
        pass
    return tags


def output_tags(pair: ScenePair, fuser: Fuser, mtf: MTF, ref: Path | None, output: Path) -> dict[str, str]:
    """The tags ``infer`` writes; ``score`` reads them back to find the inputs and check them."""
    tags = {
        **fuser.tags(),
        **input_tags("MS", pair.ms_path, output),
        **input_tags("PAN", pair.pan_path, output),
        "RATIO": str(pair.ratio),
        "MTF": json.dumps(mtf.describe(pair.bands)),
        "SCALE": f"{pair.ms_radiometry.scale:g}",
        "RADIOMETRY": pair.ms_radiometry.rule,
        "GEOREFERENCED": "yes" if pair.georeferenced else "no",
        "VERSION": __version__,
    }
    if pair.ms_bands:
        tags["BIDX"] = ",".join(str(b) for b in pair.ms_bands)
    if pair.ms_block > 1:
        tags["MS_BLOCK"] = str(pair.ms_block)
    if ref is not None:
        tags |= input_tags("REF", ref, output)
    return {TAG_PREFIX + k: v for k, v in tags.items()}


def _batches(wins: list[SceneWindow], size: int) -> list[list[SceneWindow]]:
    """Consecutive windows with the same read shape, at most ``size`` per group."""
    groups: list[list[SceneWindow]] = []
    for sw in wins:
        shape = (sw.read.height, sw.read.width, sw.read_lr.height, sw.read_lr.width)
        last = groups[-1] if groups else None
        if last and len(last) < size and (last[0].read.height, last[0].read.width,
                                          last[0].read_lr.height, last[0].read_lr.width) == shape:
            last.append(sw)
        else:
            groups.append([sw])
    return groups


def _stack(ts: list[WindowTensors]) -> WindowTensors:
    """Windows of one shape as one batch (the fields a method reads)."""
    if len(ts) == 1:
        return ts[0]
    ps = None if ts[0].pan_smooth is None else torch.cat([t.pan_smooth for t in ts])
    return WindowTensors(torch.cat([t.ms_lr for t in ts]), torch.cat([t.ms_up for t in ts]),
                         torch.cat([t.pan for t in ts]), ts[0].valid, ts[0].ms_valid, ts[0].pan_valid, ps)


def _keep_off_nodata(dn: np.ndarray, valid: np.ndarray, nodata: float) -> None:
    """Move valid values that equal ``nodata`` one step away, so they stay data: one DN for
    integers, the next representable float for floats (a value clipped to 0 beside nodata 0)."""
    if np.issubdtype(dn.dtype, np.floating) and np.isnan(nodata):
        return  # NaN equals nothing
    hit = (dn == nodata) & valid[None]
    if not hit.any():
        return
    if np.issubdtype(dn.dtype, np.integer):
        dn[hit] = nodata + 1 if nodata < np.iinfo(dn.dtype).max else nodata - 1
    else:
        nd = dn.dtype.type(nodata)
        up = np.nextafter(nd, dn.dtype.type(np.inf))
        dn[hit] = up if np.isfinite(up) else np.nextafter(nd, dn.dtype.type(-np.inf))


def fuse_scene(pair: ScenePair, output: Path, fuser: Fuser | ClassicalOptions, mtf: MTF, *,
               window: int = DEFAULT_WINDOW, overwrite: bool = False,
               creation_options: dict[str, str] | None = None, nodata: float | None = None,
               ref: Path | None = None, progress: Progress | None = None, batch: int = 1) -> FuseReport:
    """Fuse an aligned pair into a GeoTIFF on the pan grid, window by window.

    The output takes the pan's CRS, transform and size, the MS band count, dtype, scale,
    descriptions and nodata (``nodata`` overrides; else the MS's, else the pan's). Invalid
    pixels are written as nodata; if none is defined they are written as 0 and reported.
    Up to ``batch`` consecutive windows of the same shape go through the method together (one
    network call on a GPU); memory grows with ``batch``.
    """
    if mtf.ratio != pair.ratio:
        raise PansharpError(f"MTF ratio {mtf.ratio} differs from the pair's ratio {pair.ratio}")
    mtf.check_fits(pair.pan_shape, pair.bands, pair.pan_path)
    ms_rad = pair.ms_radiometry
    if nodata is not None:
        check_nodata(nodata, ms_rad.dtype, pair.ms_path)
    check_creation_options(creation_options or {}, "GTiff", ms_rad.dtype)
    if isinstance(fuser, ClassicalOptions):
        fuser = ClassicalFuser(fuser, mtf)
    start = time.perf_counter()
    wins = list(iter_scene_windows(pair.pan_shape, pair.ratio, window, fuser.halo(pair.ratio)))
    total = count_windows(pair.pan_shape, pair.ratio, window)
    out_nodata = nodata if nodata is not None else (ms_rad.nodata if ms_rad.nodata is not None
                                                    else pair.pan_radiometry.nodata)
    if out_nodata is None and np.issubdtype(np.dtype(ms_rad.dtype), np.floating):
        out_nodata = float("nan")  # a float output marks pixels without valid input as NaN, tagged nodata
    with bounded_gdal_cache(), SceneReader(pair) as reader:
        check_ms_has_data(reader, pair)
        m = None
        if fuser.needs_stats:
            m = Moments(pair.bands)
            for k, sw in enumerate(wins, 1):
                accumulate(m, _read(reader, sw, pair, fuser), mtf, pair.ratio, sw.inner, sw.inner_lr)
                if progress:
                    progress("statistics", k, total)
            if m.n < 2:
                raise PansharpError(f"{pair.pan_path}: no valid pixel in the pan over the MS (all nodata or NaN)")
        try:
            fuser.fit(m, pair.bands)
        except PansharpError as e:  # the method's own words, with the scene they are about
            raise type(e)(f"{pair.ms_path}: {e}") from None
        H, W = pair.pan_shape
        prof = output_profile(W, H, pair.bands, ms_rad.dtype, pair.crs, pair.pan_transform,
                              out_nodata, creation_options)
        invalid = 0
        tags = output_tags(pair, fuser, mtf, ref, output)
        with RasterWriter(output, prof, overwrite, tags, pair.descriptions) as w, ThreadPoolExecutor(1) as io:
            # One I/O thread reads the next group and writes the last one while this one is
            # fused (GDAL releases the GIL); it alone touches the datasets, in order.
            def read_group(group):
                return [_read(reader, sw, pair, fuser) for sw in group]

            def write_group(items):
                for dn, core in items:
                    w.write(dn, core)

            groups = list(_batches(wins, batch))
            ahead = io.submit(read_group, groups[0]) if groups else None
            writing = None
            done = 0
            for k, group in enumerate(groups):
                ts = ahead.result()
                ahead = io.submit(read_group, groups[k + 1]) if k + 1 < len(groups) else None
                fused = fuser.apply(_stack(ts)).numpy()
                items = []
                for i, (sw, t) in enumerate(zip(group, ts, strict=True)):
                    rs, cs = sw.inner
                    ok = t.valid[rs, cs].numpy()
                    dn = ms_rad.to_dn(fused[i][:, rs, cs])
                    if out_nodata is not None:
                        _keep_off_nodata(dn, ok, out_nodata)
                    if not ok.all():
                        invalid += int((~ok).sum())
                        dn[:, ~ok] = out_nodata if out_nodata is not None else 0
                    items.append((dn, sw.core))
                if writing is not None:
                    writing.result()  # its error, if any, stops the run here
                writing = io.submit(write_group, items)
                done += len(group)
                if progress:
                    progress("fusing", done, total)
            if writing is not None:
                writing.result()
            if invalid == H * W:
                raise PansharpError(f"{pair.pan_path}: no valid pixel in the pan over the MS (all nodata or NaN)")
    notes = list(pair.notes)
    if invalid and out_nodata is None:
        notes.append(f"{invalid} pixels have no valid input and were written as 0 (no nodata value; "
                     "pass --nodata to mark them)")
    adapted = fuser.adapted if isinstance(fuser, ModelFuser) else None
    return FuseReport(Path(output), fuser.name, (pair.bands, H, W), ms_rad.dtype, total, invalid,
                      out_nodata, time.perf_counter() - start, notes, adapted)


WINDOW_HALO_FACTOR = 2  # the window is at least this many halos wide (a window then reads ≤ 4× its area)


def fuse_files(files: SceneFiles, output: Path, make_fuser: MakeFuser, *, ratio: int | None = None,
               scale: float | None = None, bidx: tuple[int, ...] | None = None, ms_block: int = 1,
               window: int = DEFAULT_WINDOW,
               overwrite: bool = False, creation_options: dict[str, str] | None = None,
               nodata: float | None = None, cog: bool = False, preview: Path | None = None,
               progress: Progress | None = None, batch: int = 1, inputs: tuple[Path, ...] = ()) -> FuseReport:
    """Pair one scene's files, fuse it, and optionally write it as a COG and a quicklook PNG.

    ``make_fuser(pair)`` chooses the method for the pair (and checks it fits, e.g. band count).
    With ``cog`` the creation options go to GDAL's COG driver; the tiled GeoTIFF written first
    is a temporary file. Neither ``output`` nor ``preview`` may be one of the scene's files or
    of ``inputs`` (the model's weights, the other scenes of a batch). A ``window`` narrower than
    ``WINDOW_HALO_FACTOR`` halos of the method is raised to that, with a note: below it, the
    halo read around every window would cost more than the window itself.
    """
    from ..io.fsutil import check_not_an_input, check_output_file, check_suffix, temp_path_for
    from ..io.outputs import to_cog, write_preview

    output = Path(output)
    sources = (files.ms, files.pan, files.ref, *inputs)
    check_not_an_input(output, sources, option="-o")
    check_suffix(output, (".tif", ".tiff"), "-o", "a GeoTIFF" + (" (COG)" if cog else ""))
    check_output_file(output, overwrite)
    if preview is not None:
        check_not_an_input(Path(preview), (*sources, output), option="--preview")
        check_suffix(Path(preview), (".png",), "--preview", "a PNG quicklook")
        check_output_file(Path(preview), overwrite)
    if cog:
        check_creation_options(creation_options or {}, "COG")
    pair = pair_scene(files.ms, files.pan, ratio, scale, bidx=bidx, ms_block=ms_block)
    band_notes = check_bands(pair)  # a constant band is refused before any learning or writing
    fuser, mtf = make_fuser(pair, output)
    notes = ([f"MTF {mtf.origin}"] if mtf.origin else []) + band_notes
    mtf.check_fits(pair.pan_shape, pair.bands, pair.pan_path)
    if isinstance(fuser, ClassicalOptions):
        fuser = ClassicalFuser(fuser, mtf)
    if isinstance(fuser, ClassicalFuser):
        fuser.opts.check_fits(pair.pan_shape, pair.pan_path)
    least = round_up(WINDOW_HALO_FACTOR * fuser.halo(pair.ratio), pair.ratio)
    if window < least:
        notes.append(f"--window {window} is narrower than twice the {fuser.halo(pair.ratio)}-pixel halo that "
                     f"{fuser.name} reads around each window; using --window {least}")
        window = least
    if cog:
        tmp = temp_path_for(output)
        try:
            report = fuse_scene(pair, tmp, fuser, mtf, window=window, overwrite=True, nodata=nodata,
                                ref=files.ref, progress=progress, batch=batch)
            to_cog(tmp, output, overwrite, creation_options)
        finally:
            tmp.unlink(missing_ok=True)
        report.output = output
    else:
        report = fuse_scene(pair, output, fuser, mtf, window=window, overwrite=overwrite,
                            creation_options=creation_options, nodata=nodata, ref=files.ref, progress=progress,
                            batch=batch)
    report.notes[:0] = notes
    if preview is not None:
        write_preview(pair, output, Path(preview), overwrite)
    if isinstance(fuser, ModelFuser) and fuser.checkpoint is not None:
        fuser.checkpoint.unlink(missing_ok=True)  # the adaptation is done: its output is written
    return report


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
    from ..io.layouts import find_scenes, resolve_scene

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
    from ..io.fsutil import check_not_protected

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
    from ..io.rasters import open_raster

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
    from ..io.fsutil import check_not_an_input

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
