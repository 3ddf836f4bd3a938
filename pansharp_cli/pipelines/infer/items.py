"""One STAC Item in, its pansharpened Item out: the function a Dask or Ray task, or a STAC task, calls.

:func:`fuse_item` runs ``infer`` on the Item as a batch of one (``infer LIST -o OUT_DIR --stac``), so
it has the batch's guarantees: the output is ``OUT_DIR/<item id>.tif`` beside its Item
``OUT_DIR/<item id>.json``, both written to a temporary and renamed; a finished output made under
the same settings from the same inputs (its run key, :func:`batch.run_key`) is kept and its Item
returned without fusing again; one made under other settings is redone; a file pansharp did not
write is refused. Re-entrant: each call reads its own copy of the Item and shares no state but the
output folder, so many processes may call it at once (two fusing the same Item each write a whole
output and the last rename wins). :func:`fuse_pair` is its twin for an MS and a pan file.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from ...errors import PansharpError, UsageError

SET_HERE = ("scene", "output", "stac", "pan", "shard")  # InferRequest fields fuse_item and fuse_pair set
_SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,199}")  # an id that can name files as it is


def _as_item(item):
    """A ``pystac.Item`` from an Item, its dict, or the path or URL of its JSON file."""
    import pystac

    if isinstance(item, pystac.Item):
        return item.clone()
    if isinstance(item, dict):
        try:
            return pystac.Item.from_dict(item, preserve_dict=False)
        except Exception as e:  # pystac raises several kinds for a dict that is not an Item
            raise PansharpError(f"not a STAC Item: {e}") from None
    try:
        return pystac.Item.from_file(str(item))
    except FileNotFoundError:
        raise PansharpError(f"{item}: no such file") from None
    except Exception as e:
        raise PansharpError(f"{item}: not a STAC Item ({e})") from None


def _check_id(key: str, what: str) -> None:
    if not _SAFE_ID.fullmatch(key or ""):
        raise PansharpError(f"{what} {key!r}: names the output file, so it must be letters, digits, "
                            "'.', '_' or '-' (at most 200, not starting with '.')")


def _fuse_one(item: dict, out_dir: Path, reporter, options: dict, inputs: list[tuple[str, str, str]]):
    """Fuse ``item`` (a dict: its id names the output; its asset hrefs absolute) as a batch of one
    from a temporary copy; returns the output's ``pystac.Item``, whose ``derived_from`` link to the
    copy becomes ``inputs`` (``(href, media type, title)``; none: the link goes)."""
    import pystac

    from ...io.fsutil import write_json
    from ...io.stac_out import item_path_for
    from .request import InferRequest, run_infer

    taken = sorted(set(SET_HERE) & set(options))
    if taken:
        raise UsageError(f"fuse_item and fuse_pair set {', '.join(taken)} themselves")
    with tempfile.TemporaryDirectory(prefix="pansharp-item-") as tmp:
        copy = Path(tmp) / f"{item['id']}.json"
        copy.write_text(json.dumps(item))
        listing = Path(tmp) / "items.txt"
        listing.write_text(f"{copy}\n")
        result = run_infer(InferRequest(scene=listing, output=Path(out_dir), stac=True, **options), reporter)
        outcome = result.outcomes[0]
        if outcome.status == "failed":
            raise PansharpError(outcome.reason or f"{item['id']}: not fused")
        if reporter is not None:  # which it was: fused now, or kept (a finished output of the same run)
            reporter.info(f"{item['id']}: fused in {outcome.seconds:.1f} s" if outcome.status == "ok"
                          else f"{item['id']}: kept, {outcome.reason}")
        path = item_path_for(outcome.output)
        out = pystac.Item.from_file(str(path))
        links = [ln for ln in out.links if ln.rel == "derived_from"
                 and Path(ln.get_absolute_href() or "").resolve() == copy.resolve()]
    if links:  # the copy read is gone: link what it came from instead, if anything
        out.links = [ln for ln in out.links if ln not in links]
        for href, media, title in inputs:  # relative where local, as infer --stac writes them
            target = os.path.relpath(href, path.resolve().parent) if "://" not in href else href
            out.add_link(pystac.Link("derived_from", target, media_type=media, title=title))
        write_json(path, out.to_dict(include_self_link=False, transform_hrefs=False), overwrite=True)
        out = pystac.Item.from_file(str(path))
    return out


def fuse_item(item, out_dir: str | Path, reporter=None, **options):
    """Fuse the pan and MS assets of one STAC Item into ``out_dir``; returns the output's Item
    (a ``pystac.Item``; its ``data`` asset the fused GeoTIFF, ``derived_from`` the input Item
    where it has a location).

    ``item``: a ``pystac.Item``, its dict, or the path/URL of its JSON (relative asset hrefs are
    resolved against the Item's own location). ``options``: any :class:`InferRequest` field but
    ``scene``, ``output``, ``stac`` and ``pan`` (``method="hcs"``, ``threads=1``, ``overwrite``...).
    ``reporter``: a :class:`Reporter` (None: silent; its ``info`` hears whether the Item was fused
    or kept). Raises :class:`PansharpError` when the Item cannot be fused (the reason as ``infer``
    gives it), :class:`UsageError` for bad options.
    """
    import pystac

    d, origin = item_as_read(item)
    inputs = [(origin, pystac.MediaType.GEOJSON, "input STAC Item")] if origin is not None else []
    return _fuse_one(d, Path(out_dir), reporter, options, inputs)


def item_as_read(item) -> tuple[dict, str | None]:
    """``item`` (as :func:`fuse_item` takes it) as the dict it fuses, its asset hrefs made absolute,
    and the Item's own location (None for one in memory without a self link). Raises
    :class:`PansharpError` for an id that cannot name a file, or relative hrefs with no location."""
    import pystac

    it = _as_item(item)
    _check_id(it.id, "STAC Item id")
    origin = it.get_self_href()
    if origin is not None:
        it.make_asset_hrefs_absolute()
    relative = sorted(k for k, a in it.assets.items() if not pystac.utils.is_absolute_href(a.href))
    if relative:
        raise PansharpError(f"STAC Item {it.id!r}: assets {', '.join(relative)} have relative hrefs and the Item "
                            "has no location to resolve them against")
    return it.to_dict(include_self_link=False, transform_hrefs=False), origin


def pair_key(ms: str | Path) -> str:
    """The output name of a pair: the MS file named as ``infer``'s lists name it
    (:func:`batch.file_key`; a URL by its path, without the query)."""
    from .batch import file_key

    return file_key(Path(str(ms).split("?")[0]))


def fuse_pair(ms: str | Path, pan: str | Path, out_dir: str | Path, key: str | None = None, reporter=None,
              **options):
    """:func:`fuse_item`'s twin for an MS and a pan file (local paths or URLs, as ``infer`` reads
    them): fused into ``out_dir/<key>.tif`` (``key``: default :func:`pair_key`) with its STAC Item
    ``out_dir/<key>.json`` (``derived_from`` the two files), which it returns; the same batch of
    one, options and errors."""
    from ...io.stac_out import GEOTIFF

    key = key or pair_key(ms)
    _check_id(key, "output name")
    hrefs = [str(p) if "://" in str(p) else str(Path(p).absolute()) for p in (ms, pan)]
    item = {"type": "Feature", "stac_version": "1.1.0", "id": key, "geometry": None,
            "properties": {"datetime": None}, "links": [],
            "assets": {"ms": {"href": hrefs[0], "roles": ["data"]}, "pan": {"href": hrefs[1], "roles": ["data"]}}}
    return _fuse_one(item, Path(out_dir), reporter, options, [(hrefs[0], GEOTIFF, "input MS"),
                                                              (hrefs[1], GEOTIFF, "input pan")])
