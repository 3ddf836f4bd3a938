"""A STAC Item as the input of ``infer``: which of its assets are the pan and the MS.

Rules (each refusal names the item and what it found):

* Candidates are the assets that hold rasters: a GeoTIFF media type (``image/tiff...``) or an
  href ending in ``.tif``/``.tiff``, and none of the roles ``thumbnail``, ``overview``,
  ``metadata`` or ``visual`` (STAC's role for an already sharpened RGB product), nor a key or
  title that says "pansharpened".
* Band lists are read from the asset's ``eo:bands`` (STAC 1.0) or ``bands`` (STAC 1.1).
* **Pan**: the one candidate whose band list is a single band of ``common_name`` (or
  ``name``) ``pan``, else the one whose key or title says pan/panchromatic. ``--pan-asset KEY``
  or ``--pan FILE`` chooses it.
* **MS**: the one other candidate with two or more bands (listed, or by its key: ms, mul,
  multispectral, analytic); ``--ms-asset KEY`` chooses it. An MS split over single-band assets
  (Landsat's Collection-2 items) is refused with what to do: stack them into one file first.
* Hrefs are resolved by :func:`remote.gdal_path` (relative ones against the item's folder).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import PansharpError, UsageError
from .layouts import SceneFiles
from .remote import gdal_path, is_remote

SKIP_ROLES = {"thumbnail", "overview", "metadata", "visual"}
_PAN_WORDS = re.compile(r"(^|[^a-z])(pan|panchromatic)([^a-z]|$)")
_MS_WORDS = re.compile(r"(^|[^a-z])(ms|mul|multi|multispectral|msi|analytic)([^a-z]|$)")
_SHARPENED = re.compile(r"sharp|(^|[^a-z])ps([^a-z]|$)")


@dataclass(frozen=True)
class StacScene:
    """An Item's pan and MS, as ``infer`` reads them."""

    item_path: Path  # the item's JSON file
    item: dict  # the item, as read
    files: SceneFiles
    ms_asset: str
    pan_asset: str | None  # None when --pan named a file
    ms_bands: tuple[dict, ...] = field(default=())  # the MS asset's band list (eo:bands or bands), may be empty


def is_stac_item(path: Path) -> bool:
    """True for a ``.json`` file (the content is checked by :func:`read_stac_scene`)."""
    p = Path(path)
    return p.suffix.lower() == ".json" and p.is_file()


def _bands(asset: dict) -> list[dict]:
    b = asset.get("eo:bands", asset.get("bands"))
    return [x for x in b if isinstance(x, dict)] if isinstance(b, list) else []


def _label(key: str, asset: dict) -> str:
    return f"{key} {asset.get('title') or ''}".lower()


def _is_raster(key: str, asset: dict) -> bool:
    roles = {str(r).lower() for r in asset.get("roles") or []}
    kind = str(asset.get("type") or "").lower()
    href = str(asset.get("href") or "").lower().split("?")[0]
    raster = "tiff" in kind or (not kind and href.endswith((".tif", ".tiff")))
    return raster and not roles & SKIP_ROLES and not _SHARPENED.search(_label(key, asset))


def _is_pan(key: str, asset: dict) -> bool:
    b = _bands(asset)
    if len(b) == 1 and "pan" in (str(b[0].get("common_name", "")).lower(), str(b[0].get("name", "")).lower()):
        return True
    return len(b) <= 1 and bool(_PAN_WORDS.search(_label(key, asset)))


def _is_ms(key: str, asset: dict) -> bool:
    b = _bands(asset)
    return len(b) >= 2 or (not b and bool(_MS_WORDS.search(_label(key, asset))))


def _choose(item_path: Path, assets: dict, key: str | None, option: str, rule, what: str,
            candidates: list[str]) -> str:
    if key is not None:
        if key not in assets:
            raise UsageError(f"{option} {key!r}: {item_path} has no such asset (it has {', '.join(assets) or 'none'})")
        return key
    found = [k for k in candidates if rule(k, assets[k])]
    if len(found) == 1:
        return found[0]
    if not found:
        raise PansharpError(f"{item_path}: no asset is the {what} (raster assets: {', '.join(candidates) or 'none'}); "
                            f"name it with {option} KEY")
    raise PansharpError(f"{item_path}: several assets could be the {what} ({', '.join(found)}); name one with {option} KEY")


def read_item(path: Path) -> dict:
    """The JSON of a STAC Item, or a :class:`PansharpError` saying why it is not one."""
    path = Path(path)
    try:
        item = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise PansharpError(f"{path}: cannot be read ({e})") from None
    except json.JSONDecodeError as e:
        raise PansharpError(f"{path}: not JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(item, dict) or item.get("type") != "Feature" or "stac_version" not in item:
        raise PansharpError(f"{path}: not a STAC Item (expected a GeoJSON Feature with stac_version)")
    if not isinstance(item.get("assets"), dict) or not item["assets"]:
        raise PansharpError(f"{path}: the STAC Item has no assets")
    return item


def read_stac_scene(path: Path, pan: Path | None = None, ms_asset: str | None = None,
                    pan_asset: str | None = None) -> StacScene:
    """The pan and MS of a STAC Item (see the module's rules); ``pan`` a file that replaces its pan."""
    path = Path(path)
    item = read_item(path)
    assets = {k: a for k, a in item["assets"].items() if isinstance(a, dict)}
    candidates = [k for k, a in assets.items() if _is_raster(k, a)]
    pan_key = None
    if pan is None:
        pan_key = _choose(path, assets, pan_asset, "--pan-asset", _is_pan, "pan", candidates)
    elif pan_asset is not None:
        raise UsageError("give --pan or --pan-asset, not both")
    rest = [k for k in candidates if k != pan_key]
    if ms_asset is None and not any(_is_ms(k, assets[k]) for k in rest):
        single = [k for k in rest if len(_bands(assets[k])) == 1]
        if len(single) >= 2:
            raise PansharpError(f"{path}: the MS is split over single-band assets ({', '.join(single)}); stack the "
                                "bands you want into one file (gdalbuildvrt -separate ms.vrt B1.tif B2.tif ...) "
                                "and pass it with its pan, or name a multi-band asset with --ms-asset KEY")
    ms_key = _choose(path, assets, ms_asset, "--ms-asset", _is_ms, "MS", rest)
    if ms_key == pan_key:
        raise UsageError(f"--ms-asset {ms_key!r} is also the pan asset")
    base = path.resolve().parent

    def file(key: str) -> Path:
        a = assets[key]
        if not isinstance(a.get("href"), str):
            raise PansharpError(f"{path}: asset {key!r} has no href")
        p = gdal_path(a["href"], base, f"{path}: asset {key!r}")
        if not is_remote(p) and not p.is_file():
            raise PansharpError(f"{path}: asset {key!r}: {p}: no such file")
        return p

    files = SceneFiles(str(item.get("id") or path.stem), pan=file(pan_key) if pan_key else Path(pan), ms=file(ms_key))
    return StacScene(path, item, files, ms_key, pan_key, tuple(_bands(assets[ms_key])))
