"""``pansharp info``: what the tool sees in a scene before any work (no torch imported)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from .common import (Align, AlignOpt, MsPhase, Bidx, JsonOpt, MsAsset, MsBlock, PanAsset, PanOpt, Ratio, Scale, _bidx, _errors,
                     command, out)


def _num(v, fmt: str = ".3g") -> str:
    return "-" if v is None else format(v, fmt)


@command
def info(
    scene: Annotated[Path, typer.Argument(metavar="SCENE", help="MS GeoTIFF, tile folder (its pan from --pan, else by the SpaceNet conventions) or STAC Item (.json).")],
    pan: PanOpt = None,
    ms_asset: MsAsset = None,
    pan_asset: PanAsset = None,
    bidx: Bidx = None,
    ms_block: MsBlock = 1,
    align: AlignOpt = Align.geo,
    ms_phase: MsPhase = "auto",
    ratio: Ratio = None,
    scale: Scale = None,
    as_json: JsonOpt = False,
) -> None:
    """Describe a scene as infer would pair it: bands, dtypes, radiometry, ratio and alignment,
    nodata and valid share, footprint, which MS bands the pan covers, which methods and models apply."""
    from ..pipelines.info import scene_info

    with _errors():
        rep = scene_info(scene, pan, ratio, scale, _bidx(bidx), ms_block, align.value, ms_phase, ms_asset, pan_asset)
    if as_json:
        out.print_json(json.dumps(rep))
        return
    t = Table(title=f"pansharp info {escape(str(scene))}", title_justify="left", show_header=False)
    t.add_column("what", style="bold")
    t.add_column("value")
    for role in ("ms", "pan"):
        f = rep[role]
        t.add_row(role.upper(), escape(f"{f['path']}: {f['bands']} band(s), {f['width']}×{f['height']}, {f['dtype']}"
                                       + (f" ({f['nbits']}-bit)" if f["nbits"] else "")
                                       + f", nodata {f['nodata']}, CRS {f['crs'] or 'none'}"))
    p, r = rep["pairing"], rep["radiometry"]
    t.add_row("ratio, alignment", f"{p['ratio']}, " + ("MS on the LR grid" if p["ms_on_grid"] else
                                                       "MS resampled onto the LR grid") + f" (--align {p['align']})"
              + (f", --ms-block {p['ms_block']}" if p["ms_block"] > 1 else "")
              + (f"; MS grid phase ({p['ms_phase'][0]:.2f}, {p['ms_phase'][1]:.2f}) pan px" if any(p["ms_phase"]) else ""))
    t.add_row("radiometry", escape(f"MS ÷ {r['ms']['scale']:g} ({r['ms']['rule']}); pan ÷ {r['pan']['scale']:g} "
                                   f"({r['pan']['rule']})"))
    s = rep["sample"]
    t.add_row("valid (centre window)", f"pan {s['pan_valid']:.1%}, MS {s['ms_valid']:.1%}")
    if rep["footprint"]:
        w, so, e, n = rep["footprint"]["wgs84"]
        t.add_row("footprint (WGS84)", f"{w:.5f}, {so:.5f} … {e:.5f}, {n:.5f}")
    else:
        t.add_row("footprint", "not georeferenced")
    fit = rep["pan_fit"]
    t.add_row("pan fit R²", _num(fit["r2"]))
    for b in rep["bands"]:
        flags = [w for w, on in (("constant: an alpha or mask band?", b["constant"]),
                                 ("outside the pan's response", b["outside_pan"])) if on]
        t.add_row(f"band {b['band']}" + (f" ({escape(b['name'])})" if b["name"] else ""),
                  f"share of the pan {_num(b['share'], '.2f')}, correlation {_num(b['correlation'], '.2f')}"
                  + (f"; {'; '.join(flags)}" if flags else ""))
    reasons = set(rep["methods"].values())
    if len(reasons) == 1 and next(iter(reasons)).startswith("no:"):  # infer refuses the scene whatever the method
        t.add_row("every method", escape(next(iter(reasons))))
    else:
        for m, why in rep["methods"].items():
            t.add_row(m, escape(why))
    for note in rep["notes"]:
        t.add_row("note", escape(note))
    out.print(t)
