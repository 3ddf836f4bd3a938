"""A raster's real footprint: the outline of its valid pixels, in its CRS and in WGS84 (the
``geometry`` and ``bbox`` of a STAC Item, the ``proj:geometry`` and ``proj:bbox`` of its
projection extension).

Conventions:

* Valid pixels are those of GDAL's dataset mask (nodata, NaN where nodata is NaN, an internal
  mask, alpha). The mask is read at most :data:`MAX_SIDE` pixels on its longer side (nearest
  decimation, ``dataset_mask(out_shape=...)``), so the outline is exact to one decimated pixel
  and costs one small read whatever the scene's size.
* A raster valid everywhere has its bounds as outline (4 corners in its CRS; in WGS84 each
  side cut into :data:`EDGE_POINTS` segments, so that it follows the reprojection's curvature). Otherwise
  the outline is the union of the valid regions' polygons (``rasterio.features.shapes``), each
  ring simplified by Douglas–Peucker (``skimage.measure.approximate_polygon``) at one decimated
  pixel, holes kept: a Polygon, or a MultiPolygon for disjoint regions.
* WGS84 coordinates are (longitude, latitude), cut at the antimeridian (GDAL's
  ``transform_geom``), rounded to 1e-7° (about 1 cm); the bbox is ``[west, south, east, north]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_SIDE = 512  # the mask's longer side, pixels, when the outline is traced
EDGE_POINTS = 8  # segments per side of a fully valid raster's outline
WGS84_DIGITS = 7


@dataclass(frozen=True)
class Footprint:
    """The outline of a raster's valid pixels (GeoJSON geometries: dicts)."""

    native: dict  # in the raster's CRS
    native_bbox: list[float]  # [xmin, ymin, xmax, ymax] of ``native``
    wgs84: dict | None  # None when the raster has no CRS
    wgs84_bbox: list[float] | None
    valid_share: float  # of the decimated mask


def _rectangle(transform, width: int, height: int, segments: int = 1) -> dict:
    """The outline of a ``width`` × ``height`` grid, ``segments`` segments a side, closed."""
    t = np.linspace(0.0, 1.0, segments + 1)[:-1]
    cols = np.concatenate([t * width, np.full_like(t, width), (1 - t) * width, np.zeros_like(t)])
    rows = np.concatenate([np.zeros_like(t), t * height, np.full_like(t, height), (1 - t) * height])
    xs, ys = transform @ (cols, rows)
    ring = [[float(x), float(y)] for x, y in zip(xs, ys, strict=True)]
    return {"type": "Polygon", "coordinates": [ring + [ring[0]]]}


def _simplified(ring: list, tolerance: float) -> list[list[float]] | None:
    """A closed ring simplified by Douglas–Peucker; None when too little is left of it."""
    from skimage.measure import approximate_polygon

    pts = approximate_polygon(np.asarray(ring, dtype=np.float64), tolerance)
    if len(pts) < 4:  # a closed ring needs three corners and the closing point
        return None
    return [[float(x), float(y)] for x, y in pts]


def _traced(mask: np.ndarray, transform, tolerance: float) -> dict:
    """The polygons of the valid (non-zero) pixels of ``mask`` (H, W), in ``transform``'s units."""
    from rasterio.features import shapes

    polys = []
    for geom, value in shapes(mask, mask=mask > 0, transform=transform, connectivity=8):
        if not value:
            continue
        rings = [_simplified(r, tolerance) for r in geom["coordinates"]]
        if rings[0] is None:
            continue
        polys.append([rings[0]] + [r for r in rings[1:] if r is not None])
    if len(polys) == 1:
        return {"type": "Polygon", "coordinates": polys[0]}
    return {"type": "MultiPolygon", "coordinates": polys}


def _bbox(geom: dict) -> list[float]:
    """``[xmin, ymin, xmax, ymax]`` of a (Multi)Polygon."""
    polys = geom["coordinates"] if geom["type"] == "MultiPolygon" else [geom["coordinates"]]
    pts = np.array([p for poly in polys for ring in poly for p in ring], dtype=np.float64)
    return [float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())]


def _rounded(geom: dict, digits: int) -> dict:
    def r(c):
        return [r(x) for x in c] if isinstance(c[0], list | tuple) else [round(float(v), digits) for v in c]

    return {"type": geom["type"], "coordinates": r(geom["coordinates"])}


def valid_footprint(ds) -> Footprint:
    """The footprint of an open rasterio dataset ``ds`` (see the module's conventions).

    Raises ``ValueError`` when no pixel is valid (a raster ``infer`` never writes).
    """
    from rasterio.transform import Affine
    from rasterio.warp import transform_geom

    scale = max(1.0, max(ds.height, ds.width) / MAX_SIDE)
    h, w = max(1, round(ds.height / scale)), max(1, round(ds.width / scale))
    mask = ds.dataset_mask(out_shape=(h, w))
    valid = mask > 0
    if not valid.any():
        raise ValueError(f"{ds.name}: no valid pixel")
    if valid.all():
        native = _rectangle(ds.transform, ds.width, ds.height)
        dense = _rectangle(ds.transform, ds.width, ds.height, EDGE_POINTS)  # follows the reprojection's curvature
    else:
        t = ds.transform @ Affine.scale(ds.width / w, ds.height / h)
        native = dense = _traced(valid.astype(np.uint8), t, tolerance=max(abs(t.a), abs(t.e)))
    wgs84 = bbox = None
    if ds.crs is not None:
        wgs84 = _rounded(transform_geom(ds.crs, "EPSG:4326", dense), WGS84_DIGITS)
        bbox = _bbox(wgs84)
    return Footprint(native, _bbox(native), wgs84, bbox, float(valid.mean()))
