"""The STAC Item ``infer --stac`` writes beside an output: ``OUT.tif`` → ``OUT.json``.

Built with ``pystac`` from the written GeoTIFF alone (its grid, bands and the ``PANSHARP_*``
tags ``infer`` records), so the Item says what the file holds, not what was asked for:

* STAC 1.1.0 (pystac's version), ``id`` the output's stem, ``geometry``/``bbox`` the valid
  pixels' outline in WGS84 (:mod:`io.footprint`; null when the output has no CRS, as STAC
  allows), ``datetime`` the acquisition's (the input Item's ``datetime`` or range, else the
  MS's ``TIFFTAG_DATETIME``; when neither exists, the time of fusing, said in a note), ``gsd``
  the pan's pixel size in metres (projected CRSs in metres only), ``platform``, ``constellation``,
  ``instruments`` and ``mission`` copied from the input Item.
* ``proj`` v2.0.0 on the Item: ``proj:code`` (``EPSG:n``; ``proj:wkt2`` for a CRS without
  one), ``proj:shape`` [rows, cols], ``proj:transform`` (GDAL's 6 affine coefficients, a…f),
  ``proj:bbox`` and ``proj:geometry`` in the CRS.
* Assets: ``data`` (the output, roles ``["data"]``, media type COG or GeoTIFF) with ``eo:bands``
  v1.1.0 (names from the band descriptions or the input Item's bands, ``common_name`` where
  known) and ``raster:bands`` v1.1.0 (``nodata``, ``data_type``, ``scale``/``offset`` when set,
  ``spatial_resolution``); ``thumbnail`` (the ``--preview`` PNG, roles thumbnail + overview).
  Hrefs relative to the Item's folder.
* ``processing`` v1.2.0: ``processing:software`` ``{"pansharp": version}``,
  ``processing:datetime`` (UTC), ``processing:lineage`` (one sentence: method, ratio, MTF, SRF,
  radiometry, adaptation); the same as data in ``pansharp:settings``.
* ``derived_from`` links: the input Item when the scene was one (and a ``--pan`` file given
  beside it), else the MS and pan files.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import PansharpError
from .rasters import TAG_PREFIX, open_raster
from .remote import is_remote

if TYPE_CHECKING:
    from .stac_in import StacScene

EO_COMMON_NAMES = ("coastal", "blue", "green", "red", "yellow", "pan", "rededge", "nir", "nir08", "nir09",
                   "cirrus", "swir16", "swir22", "lwir", "lwir11", "lwir12")  # eo v1.1.0's enum
COPIED_PROPERTIES = ("platform", "constellation", "instruments", "mission")
GEOTIFF = "image/tiff; application=geotiff"
COG = "image/tiff; application=geotiff; profile=cloud-optimized"


def item_path_for(output: Path) -> Path:
    """Where ``--stac`` writes an output's Item: its suffix replaced by ``.json``."""
    return Path(output).with_suffix(".json")


def _json_tag(tags: dict, key: str):
    v = tags.get(TAG_PREFIX + key)
    return json.loads(v) if v else None


def settings_from_tags(tags: dict[str, str]) -> dict:
    """What an output was made with, from its ``PANSHARP_*`` tags (JSON-able)."""
    model = _json_tag(tags, "MODEL")
    options = _json_tag(tags, "OPTIONS")
    mtf = _json_tag(tags, "MTF") or {}
    method = tags.get(TAG_PREFIX + "METHOD", "unknown")
    out: dict = {"method": method, "ratio": int(tags.get(TAG_PREFIX + "RATIO", 0)) or None}
    if method == "model" and model:
        physics = model.get("physics") or {}
        out["model"] = model.get("id")
        out["srf"] = {"mode": physics.get("srf_mode"), "weights": physics.get("srf")}
        adapt = model.get("adapt")
        if adapt:
            o, r = adapt.get("options") or {}, adapt.get("report") or {}
            out["method"] = "adapt"
            out["adaptation"] = {"steps": r.get("steps"), "seed": o.get("seed"), "tile": o.get("tile"),
                                 "tiles": r.get("tiles"), "seconds": r.get("seconds"), "stopped_by": r.get("stopped_by"),
                                 "init": r.get("init"), "balance": o.get("balance"), "gain": o.get("gain"),
                                 "group": o.get("group"), "precision": o.get("precision")}
        out["precision"] = tags.get(TAG_PREFIX + "PRECISION")
    elif options:
        out["srf"] = {"mode": options.get("srf"), "weights": options.get("srf_weights")}
        out["options"] = options
    out["mtf"] = {k: mtf.get(k) for k in ("sigma", "sensor", "ms_gains", "pan_gain", "origin") if k in mtf}
    out["radiometry"] = {"rule": tags.get(TAG_PREFIX + "RADIOMETRY"), "scale": float(tags.get(TAG_PREFIX + "SCALE", 1))}
    for key in ("BIDX", "MS_BLOCK", "ALIGN"):
        if TAG_PREFIX + key in tags:
            out[key.lower()] = tags[TAG_PREFIX + key]
    out["version"] = tags.get(TAG_PREFIX + "VERSION")
    return out


def lineage_sentence(s: dict) -> str:
    """``processing:lineage``: :func:`settings_from_tags` as one sentence."""
    method = {"adapt": f"the network adapted to this scene (GDD + perspective EI, {(s.get('adaptation') or {}).get('group')})",
              "model": f"the trained network {s.get('model')!r}"}.get(s["method"], f"the classical method {s['method']!r}")
    parts = [f"Pansharpened by pansharp {s.get('version')} with {method} at ratio {s.get('ratio')}"]
    m = s.get("mtf") or {}
    if m:
        gains = m.get("ms_gains")
        parts.append(f"MTF Nyquist gains {gains} (pan {m.get('pan_gain')})" + (f": {m['origin']}" if m.get("origin") else ""))
    srf = s.get("srf") or {}
    if srf:
        parts.append(f"pan SRF {srf.get('mode')}" + (f" {[round(w, 4) for w in srf['weights']]}" if srf.get("weights") else ""))
    r = s.get("radiometry") or {}
    parts.append(f"radiometry: {r.get('rule')} (scale {r.get('scale'):g})")
    a = s.get("adaptation")
    if a:
        parts.append(f"adapted {a.get('steps')} steps on {a.get('tiles')} tiles of {a.get('tile')} px, seed {a.get('seed')}, "
                     f"from {a.get('init')}")
    return "; ".join(parts) + "."


def _acquired(source_item: dict | None, ms_path: str | None) -> tuple[dict, str | None]:
    """The acquisition time as Item properties, and a note when it is not known."""
    props = (source_item or {}).get("properties") or {}
    if props.get("datetime") or (props.get("start_datetime") and props.get("end_datetime")):
        return {k: props[k] for k in ("datetime", "start_datetime", "end_datetime") if props.get(k)}, None
    if ms_path:
        try:
            with open_raster(ms_path) as ds:
                stamp = ds.tags().get("TIFFTAG_DATETIME")
            if stamp:
                t = dt.datetime.strptime(stamp.strip(), "%Y:%m:%d %H:%M:%S").replace(tzinfo=dt.timezone.utc)
                return {"datetime": t.isoformat().replace("+00:00", "Z")}, None
        except (PansharpError, ValueError):
            pass  # no readable stamp: the time of fusing, said in the note below
    now = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
    return ({"datetime": now.isoformat().replace("+00:00", "Z")},
            "no acquisition time in the inputs: the STAC Item's datetime is the time of fusing")


def _href(target: str | Path, item_dir: Path) -> str:
    if is_remote(target):
        return str(target)
    return os.path.relpath(Path(target).resolve(), item_dir)


def _band_names(ds, source_bands: tuple[dict, ...], bidx: list[int] | None) -> list[dict]:
    """One eo band per output band: from the input Item's MS bands (as selected), else the
    band descriptions."""
    from pystac.extensions.eo import Band

    chosen = [source_bands[b - 1] if b - 1 < len(source_bands) else {} for b in bidx] if bidx else list(source_bands)
    bands = []
    for i in range(ds.count):
        src = chosen[i] if i < len(chosen) else {}
        desc = ds.descriptions[i]
        name = src.get("name") or desc or f"b{i + 1}"
        common = src.get("common_name")
        guess = (desc or str(name)).lower().replace(" ", "").replace("_", "").replace("-", "")
        if common is None and guess in EO_COMMON_NAMES:
            common = guess
        b = Band.create(name=str(name), common_name=common, description=desc if desc and desc != name else None,
                        center_wavelength=src.get("center_wavelength"),
                        full_width_half_max=src.get("full_width_half_max"))
        bands.append(b)
    return bands


def _raster_bands(ds) -> list:
    import math

    from pystac.extensions.raster import DataType, RasterBand

    res = abs(ds.transform.a) if ds.crs is not None else None
    out = []
    for i in range(ds.count):
        nd = ds.nodatavals[i]
        if nd is not None and math.isnan(nd):
            nd = "nan"
        elif nd is not None and not ds.dtypes[i].startswith("float"):
            nd = int(nd)
        scale, offset = ds.scales[i], ds.offsets[i]
        out.append(RasterBand.create(nodata=nd, data_type=DataType(ds.dtypes[i]),
                                     scale=None if scale == 1 else scale, offset=None if offset == 0 else offset,
                                     spatial_resolution=res))
    return out


def build_item(output: Path, item_path: Path, *, preview: Path | None = None, cog: bool = False,
               source: StacScene | None = None, read_from: Path | None = None):
    """The ``pystac.Item`` of a written output (see the module's conventions) and its notes;
    ``source`` the input Item the scene's files came from, when they did; ``read_from`` the
    file to read the output's content from (its staged temporary, before it is renamed to
    ``output``, which the Item names)."""
    import pystac
    from pystac.extensions.eo import EOExtension
    from pystac.extensions.processing import ProcessingExtension
    from pystac.extensions.projection import ProjectionExtension
    from pystac.extensions.raster import RasterExtension

    from .footprint import valid_footprint

    output, item_path = Path(output), Path(item_path)
    item_dir = item_path.resolve().parent
    with open_raster(read_from or output) as ds:
        tags = ds.tags()
        fp = valid_footprint(ds)
        settings = settings_from_tags(tags)
        bidx = [int(b) for b in settings["bidx"].split(",")] if settings.get("bidx") else None
        eo_bands = _band_names(ds, source.ms_bands if source is not None else (), bidx)
        raster_bands = _raster_bands(ds)
        crs, transform, shape = ds.crs, ds.transform, (ds.height, ds.width)
    ms_path, pan_path = tags.get(TAG_PREFIX + "MS"), tags.get(TAG_PREFIX + "PAN")
    source_json = source.item if source is not None else None
    when, note = _acquired(source_json, ms_path)
    props = {k: v for k, v in ((source_json or {}).get("properties") or {}).items() if k in COPIED_PROPERTIES}
    if crs is not None and crs.is_projected and (crs.linear_units or "").lower() in ("metre", "meter", "m"):
        props["gsd"] = round(abs(transform.a), 4)
    start, end = when.get("start_datetime"), when.get("end_datetime")
    item = pystac.Item(id=output.stem, geometry=fp.wgs84, bbox=fp.wgs84_bbox,
                       datetime=pystac.utils.str_to_datetime(when["datetime"]) if "datetime" in when else None,
                       start_datetime=pystac.utils.str_to_datetime(start) if start else None,
                       end_datetime=pystac.utils.str_to_datetime(end) if end else None, properties=props)
    proj = ProjectionExtension.ext(item, add_if_missing=True)
    if crs is not None:
        epsg = crs.to_epsg()
        if epsg is not None:
            proj.code = f"EPSG:{epsg}"
        else:
            proj.wkt2 = crs.to_wkt()
        proj.geometry, proj.bbox = fp.native, fp.native_bbox
    else:
        proj.code = None  # a grid without a CRS: said so, as the extension asks
    proj.shape = list(shape)
    proj.transform = [float(v) for v in tuple(transform)[:6]]
    data = pystac.Asset(href=_href(output, item_dir), media_type=COG if cog else GEOTIFF, roles=["data"],
                        title=f"pansharpened ({settings['method']})")
    item.add_asset("data", data)
    EOExtension.ext(data, add_if_missing=True).bands = eo_bands
    RasterExtension.ext(data, add_if_missing=True).bands = raster_bands
    if preview is not None:
        item.add_asset("thumbnail", pystac.Asset(href=_href(preview, item_dir), media_type=pystac.MediaType.PNG,
                                                 roles=["thumbnail", "overview"],
                                                 title="quicklook: interpolated MS | pansharpened | pan"))
    proc = ProcessingExtension.ext(item, add_if_missing=True)
    proc.software = {"pansharp": __version__}
    proc.lineage = lineage_sentence(settings)
    proc.datetime = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
    item.properties["pansharp:settings"] = settings
    inputs: list[tuple[str | Path, str, str]] = []
    if source is not None:
        inputs.append((source.item_path, pystac.MediaType.GEOJSON, "input STAC Item"))
        if source.pan_asset is None:  # the pan was a file given beside the Item (--pan)
            inputs.append((source.files.pan, GEOTIFF, "input pan"))
    else:
        inputs += [(p, GEOTIFF, f"input {role}") for p, role in ((ms_path, "MS"), (pan_path, "pan")) if p]
    for target, media, title in inputs:
        item.add_link(pystac.Link("derived_from", _href(target, item_dir), media_type=media, title=title))
    return item, [note] if note else []


def write_item(output: Path, *, overwrite: bool = False, **kw) -> tuple[Path, list[str]]:
    """Build the Item of ``output`` (:func:`build_item`) and write it atomically at
    :func:`item_path_for` (refused when it exists, unless ``overwrite``); its path and notes."""
    from .fsutil import write_json

    path = item_path_for(output)
    item, notes = build_item(output, path, **kw)
    write_json(path, item.to_dict(include_self_link=False, transform_hrefs=False), overwrite=overwrite)
    return path, notes


def stage_item(output: Path, staged_output: Path, **kw) -> tuple[Path, Path, list[str]]:
    """The Item of ``output`` built from its staged temporary ``staged_output`` and written to a
    temporary beside :func:`item_path_for` (``kw``: :func:`build_item`'s); returns the Item's
    path, its temporary (for :func:`fsutil.commit_file` once the output is renamed) and notes."""
    import json

    from .fsutil import temp_path_for, write_failed

    path = item_path_for(output)
    item, notes = build_item(output, path, read_from=staged_output, **kw)
    tmp = temp_path_for(path)
    try:
        tmp.write_text(json.dumps(item.to_dict(include_self_link=False, transform_hrefs=False), indent=1) + "\n")
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise write_failed(path, e) from None
    return path, tmp, notes
