"""Batches of ``infer``: the scenes of a folder or list, and fusing them all
into one output folder (finished outputs skipped, a failing scene reported, not fatal)."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ...errors import PansharpError, UsageError
from ...io.layouts import SceneFiles
from ...io.rasters import TAG_PREFIX
from ...methods.fusers import MakeFuser
from .scene import FuseReport, fuse_files

if TYPE_CHECKING:
    from ...io.stac_in import StacScene


@dataclass(frozen=True)
class ListedScene:
    """One scene of a folder or list: its files, or why it cannot be fused (a missing pan...)."""

    key: str
    files: SceneFiles | None
    problem: str | None = None
    folder: Path | None = None  # the tile folder, when a list names one
    stac: StacScene | None = None  # when a list names a STAC Item


def _missing_role(s: SceneFiles, src: Path) -> str | None:
    if s.ms is None:
        return f"{s.pan}: no MS file for this pan in {src}"
    if s.pan is None:
        return f"{s.ms}: no pan file for this MS in {src} (by the SpaceNet conventions)"
    return None


def _item_if_missing(out: Path, png: Path | None, kwargs: dict, stac_source: StacScene | None = None) -> str:
    """``--stac`` and a finished output without its Item (a run stopped between the two): write it."""
    from ...io.stac_out import item_path_for, write_item

    if not kwargs.get("stac") or item_path_for(out).exists():
        return ""
    write_item(out, overwrite=False, preview=png if png is not None and png.is_file() else None,
               cog=bool(kwargs.get("cog")), source=stac_source)
    return "; its STAC Item written"


GENERIC_STEMS = ("ms", "lrms", "mul")  # MS file names that say nothing of the scene: named by their folder


def file_key(p: Path) -> str:
    """The key (output name) of a listed file: its stem, or its folder's name where the stem is
    generic (:data:`GENERIC_STEMS`)."""
    return p.absolute().parent.name if p.stem.lower() in GENERIC_STEMS else p.stem


def list_scenes(src: Path) -> list[ListedScene]:
    """The scenes of a folder (any SpaceNet layout, or a ``prepare`` output) or of a text file
    listing one MS file, tile folder or STAC Item (``.json``, :mod:`io.stac_in`) per line (``#``
    starts a comment). Keys must be unique (they name the outputs).

    A scene that cannot be fused (an MS without its pan, a pan without its MS, a listed path that
    does not exist) is kept, with its ``problem``, so that the batch reports it as failed.
    Raises :class:`PansharpError` only when nothing at all is found.
    """
    from ...io.layouts import find_scenes, resolve_scene
    from ...io.stac_in import is_stac_item, read_stac_scene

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
            key = p.name if p.is_dir() else file_key(p)
            try:
                if is_stac_item(p):  # its assets (io.stac_in); named by the file, as other listed files
                    st = read_stac_scene(p)
                    listed.append(ListedScene(key, SceneFiles(key, st.files.pan, st.files.ms), stac=st))
                    continue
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


def scene_inputs(listed: list[ListedScene]) -> tuple[Path, ...]:
    """Every input file of a batch (none may be overwritten by any output)."""
    return tuple(p for x in listed if x.files for p in (x.files.ms, x.files.pan, x.files.ref,
                                                           x.stac.item_path if x.stac else None) if p is not None)


@dataclass
class SceneOutcome:
    key: str
    output: Path | None  # None when nothing was written (a failed scene)
    status: str  # "ok", "skipped" or "failed"
    reason: str | None = None  # the error of a failed scene, why one was skipped or redone
    report: FuseReport | None = None
    seconds: float = 0.0


RUN_KEY_TAG = TAG_PREFIX + "RUN_KEY"  # the run_key an output was written under
SETTINGS_TAG = TAG_PREFIX + "SETTINGS"  # the settings behind it, as JSON (to say what changed)


def run_key(settings: dict, files: SceneFiles) -> str:
    """SHA-256 of a batch's ``settings`` (JSON-able: every option that shapes an output) and the
    :func:`fsutil.fingerprint` of the scene's MS, pan and reference: a finished output is kept
    by a rerun only when its ``PANSHARP_RUN_KEY`` tag equals this."""
    import hashlib
    import json

    from ...io.fsutil import fingerprint

    doc = {"settings": settings, **{role: fingerprint(p) if p is not None else None
                                    for role, p in (("ms", files.ms), ("pan", files.pan), ("ref", files.ref))}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def existing_output(path: Path, key: str, settings: dict) -> tuple[str, str]:
    """What a batch finds at an output path that exists: ``("same", why)`` (written under
    ``key``: keep it), ``("stale", why)`` (written by infer under other settings or from inputs
    that changed since: redo it) or ``("foreign", why)`` (not infer's output: refuse)."""
    import json

    from ...io.rasters import open_raster

    try:
        with open_raster(path) as ds:
            tags = ds.tags()
    except PansharpError:
        tags = {}
    if TAG_PREFIX + "METHOD" not in tags:
        return "foreign", (f"{path}: exists and is not a pansharp output (no PANSHARP tags); --overwrite replaces "
                           "only what infer wrote: move it away")
    if tags.get(RUN_KEY_TAG) == key:
        return "same", "written with the same settings from the same inputs"
    try:
        before = json.loads(tags.get(SETTINGS_TAG, "null"))
    except ValueError:
        before = None
    if not isinstance(before, dict):
        return "stale", "it records no settings (an older pansharp wrote it)"
    changed = [f"{k} {json.dumps(before.get(k))} → {json.dumps(settings.get(k))}"
               for k in sorted(set(before) | set(settings)) if before.get(k) != settings.get(k)]
    return "stale", ("it was made with " + ", ".join(changed) if changed
                     else "its inputs changed since (their fingerprints differ)")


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
    """Whether ``path`` is a GeoTIFF ``infer`` wrote (:func:`io.ownership.is_pansharp_geotiff`)."""
    from ...io.ownership import is_pansharp_geotiff

    return is_pansharp_geotiff(path)


def fuse_many(listed: list[ListedScene], outdir: Path, make_fuser: MakeFuser, *, preview_dir: Path | None = None,
              overwrite: bool = False, on_scene: Callable[[SceneOutcome, int, int], None] | None = None,
              source: Path | None = None, inputs: tuple[Path, ...] = (), settings: dict | None = None,
              **kwargs) -> list[SceneOutcome]:
    """Fuse every scene into ``outdir/<key>.tif``, each tagged with its :func:`run_key` of
    ``settings``; a failing scene (including one listed with a problem) is reported without
    stopping the others.

    An output that exists is, without ``overwrite`` (:func:`existing_output`): kept when it was
    written under the same run key (same settings, same inputs), fused again when infer wrote it
    under others (the outcome says what changed), and refused when infer did not write it.

    ``outdir`` and ``preview_dir`` may not be or lie inside ``source`` (the folder or list the
    scenes came from) or a listed tile folder; no output file may be the list, a scene's file or
    one of ``inputs`` (a model's weights). The folders are created and checked for writing once,
    before any scene runs.
    """
    import json
    import time

    from ...io.fsutil import check_not_an_input

    settings = settings or {}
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
            t0 = time.perf_counter()
            if x.problem is not None:
                o = SceneOutcome(x.key, None, "failed", x.problem)
            else:
                try:
                    check_not_an_input(out, (*scene_inputs([x]), *inputs), option="-o")
                    key = run_key(settings, x.files)
                    state, why = existing_output(out, key, settings) if out.exists() else ("new", None)
                    if state == "foreign":
                        raise UsageError(why)
                    png = Path(preview_dir) / f"{x.key}.png" if preview_dir is not None else None
                    if state == "same" and not overwrite:
                        o = SceneOutcome(x.key, out, "skipped", why + _item_if_missing(out, png, kwargs, x.stac))
                    else:
                        tags = {RUN_KEY_TAG: key, SETTINGS_TAG: json.dumps(settings, sort_keys=True, default=str)}
                        report = fuse_files(x.files, out, make_fuser, overwrite=overwrite or state == "stale",
                                            preview=png, inputs=inputs, tags=tags, stac_source=x.stac, **kwargs)
                        o = SceneOutcome(x.key, out, "ok", f"fused again: {why}" if state == "stale" else None,
                                         report)
                except PansharpError as e:
                    o = SceneOutcome(x.key, None, "failed", str(e))
                except RasterioError as e:  # named here, so that the batch goes on to its summary
                    o = SceneOutcome(x.key, None, "failed", f"{x.files.ms}: raster error ({' '.join(str(e).split())})")
            o.seconds = time.perf_counter() - t0
            outcomes.append(o)
            if on_scene:
                on_scene(o, k, len(listed))
    finally:
        for c in created:
            _remove_if_empty(c)  # a batch that wrote nothing leaves no empty folder
    return outcomes
