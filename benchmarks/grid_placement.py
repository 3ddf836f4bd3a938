"""An MS off the pan's center grid: resampled onto it (what pansharp does) or used on its own grid?

    .venv/bin/python benchmarks/grid_placement.py [--out benchmarks/results]

Issue 32 asks whether a georeferenced MS is better used on its own grid, with its offset in the
physics (a phase-aware upsampler and a shifted-kernel A_SR, `tiling.grid` and
`physics.operators.a_sr_on`), than resampled onto the pan's center grid first (GDAL cubic, as
`io.pairing.SceneReader` reads such an MS today). Wald's protocol on the real pairs of
../shared/data: each scene's MS, read registered on its pan's center grid, is the reference x;
its pan degraded to the MS's resolution (the generic pan gain 0.15, sampled at the center phase)
is the pan. The reference is degraded by the generic MS gain 0.3 and sampled at a phase p
(`corner` (r−1)/2, `toolbox` r/2, and an arbitrary one): the LR MS a corner-aligned or toolbox
delivery would hold. Four readings of it are fused and scored against x:

* `own grid`: interpolated with its phase (`Grid(r, p).upsample`), the pan's low-pass sampled at
  its phase for the regression;
* `resampled`: first shifted onto the center grid by GDAL cubic through a WarpedVRT (the reading
  of `SceneReader`), then everything at the center phase;
* `lanczos`: the same with GDAL's Lanczos (a sharper interpolator than its cubic);
* `assumed center`: the phase ignored (pansharp before issue 32 on a file without georeferencing).

Two fusions, identical code for the four readings: `interp` (bicubic upsampling alone) and a
component-substitution GSA written here (Aiazzi, Baronti & Selva, "Improving component
substitution pansharpening through multivariate regression of MS+Pan data", IEEE TGRS 2007:
the intensity is the regression of the pan's low-pass on the LR bands; each band gets
cov(band, I)/var(I) of the pan's detail P − I; the regression leaves 2 LR pixels out at each
edge, where GDAL's resampling leaves nodata, filled here with the nearest value). ERGAS (100/r)
and SAM (degrees) against x, on the pixels 8 pan pixels away from the edges. The CPU is recorded. Results: OUT/grid_placement.jsonl and .md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from datetime import date
from pathlib import Path

import numpy as np
import rasterio
import torch
from rasterio.enums import Resampling
from rasterio.transform import Affine
from rasterio.vrt import WarpedVRT
from rasterio.windows import Window

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import MARGIN, MS_GAIN, REAL_PAIRS, commit, cpu, reference, stamped  # noqa: E402

from pansharp_cli.io.pairing import SceneReader  # noqa: E402
from pansharp_cli.metrics import indices  # noqa: E402
from pansharp_cli.physics import kernels  # noqa: E402
from pansharp_cli.physics.operators import a_sr_on  # noqa: E402
from pansharp_cli.physics.registration import pair_registered  # noqa: E402
from pansharp_cli.tiling.grid import Grid  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def gdal_to_center(y: np.ndarray, ratio: int, phase: tuple[float, float], how=Resampling.cubic) -> np.ndarray:
    """``y (C, h, w)`` on the grid of ``phase`` resampled onto the center grid by GDAL (cubic: as
    `io.pairing.SceneReader` reads an MS placed off it; pixel units, no CRS)."""
    c, h, w = y.shape
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "y.tif"
        with rasterio.open(path, "w", driver="GTiff", width=w, height=h, count=c, dtype="float64") as ds:
            ds.write(y)
        with rasterio.open(path) as src, WarpedVRT(src, src_transform=Grid(ratio, phase).lr_transform(Affine.identity()),
                                                   transform=Grid(ratio).lr_transform(Affine.identity()), width=w,
                                                   height=h, resampling=how, dtype="float64",
                                                   nodata=np.nan) as vrt:
            out = vrt.read()
    # the edge GDAL leaves uncovered (nodata; invalid in pansharp): the nearest covered value, so
    # that it does not enter the fusion as zeros (the scores leave the edges out)
    for axis in (1, 2):
        for _ in range(2):
            out = np.where(np.isnan(out), np.roll(out, 1, axis), out)
            out = np.where(np.isnan(out), np.roll(out, -1, axis), out)
    return out


def gsa(ms_lr: torch.Tensor, pan: torch.Tensor, grid: Grid, pan_sigma: float) -> torch.Tensor:
    """The GSA of the module docstring on ``grid``: ``ms_lr (1, C, h, w)``, ``pan (1, 1, H, W)``."""
    up = grid.upsample(ms_lr, "bicubic", size=tuple(pan.shape[-2:]))
    low = a_sr_on(pan, (pan_sigma,), grid)[..., : ms_lr.shape[-2], : ms_lr.shape[-1]]
    e = 2  # LR pixels left out of the regression at each edge (a resampling's border)
    inner = ms_lr[0][:, e:-e, e:-e]
    x = torch.cat([inner.flatten(1), torch.ones(1, inner[0].numel(), dtype=ms_lr.dtype)]).T
    coef = torch.linalg.lstsq(x, low[0, 0, e:-e, e:-e].flatten()[:, None]).solution[:, 0]
    intensity = (up[0] * coef[:-1, None, None]).sum(0) + coef[-1]
    ic = intensity - intensity.mean()
    gains = ((up[0] - up[0].mean((1, 2), keepdim=True)) * ic).mean((1, 2)) / (ic * ic).mean()
    return up + gains[None, :, None, None] * (pan[0, 0] - intensity)[None, None]


def scores(fused: torch.Tensor, ref: torch.Tensor, ratio: int) -> dict:
    core = (..., slice(MARGIN, -MARGIN), slice(MARGIN, -MARGIN))
    f, x = fused[core].float(), ref[core].float()
    return {"ergas": round(float(indices.ergas(f, x, ratio)[0]), 4), "sam": round(float(indices.sam(f, x)[0]), 4)}


def run_scene(name: str) -> list[dict]:
    ms_hr, pan_lr, r = reference(name)  # the reduced protocol: the MS is the scene at "pan" scale
    rows = []
    for label, phase in (("corner", ((r - 1) / 2,) * 2), ("toolbox", (r / 2,) * 2), ("arbitrary", (0.7, r - 1.4))):
        own = Grid(r, phase)
        y = a_sr_on(ms_hr, (kernels.sigma_from_gain(MS_GAIN, r),), own)  # (1, C, ceil(h/r), ceil(w/r))
        shifted = torch.from_numpy(gdal_to_center(y[0].numpy(), r, phase))[None]
        lanczos = torch.from_numpy(gdal_to_center(y[0].numpy(), r, phase, Resampling.lanczos))[None]
        readings = {"own grid": (y, own), "resampled": (shifted, Grid(r)), "lanczos": (lanczos, Grid(r)),
                    "assumed center": (y, Grid(r))}
        size = tuple(ms_hr.shape[-2:])
        for reading, (lr, grid) in readings.items():
            for method in ("interp", "gsa"):
                fused = (grid.upsample(lr, "bicubic", size=size) if method == "interp"
                         else gsa(lr, pan_lr, grid, kernels.sigma_from_gain(MS_GAIN, r)))
                rows.append({"scene": name, "ratio": r, "phase": label, "phase_px": list(phase), "reading": reading,
                             "method": method, **scores(fused, ms_hr, r)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    rows = [row for name in REAL_PAIRS for row in run_scene(name)]
    machine, at = cpu(), commit()
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "grid_placement.jsonl", "w") as f:
        for row in rows:
            f.write(json.dumps(stamped({**row, "cpu": machine, "commit": at, "date": date.today().isoformat()})) + "\n")
    lines = [f"# An MS off the center grid: its own grid, resampled, or assumed centred ({date.today().isoformat()})",
             "", f"CPU: {machine}, commit {at}. Command: `python benchmarks/grid_placement.py` (protocol: its docstring). "
             "ERGAS / SAM (°) against the reference; lower is better.", "",
             "| scene | phase | method | own grid | resampled (GDAL cubic) | resampled (GDAL lanczos) | assumed center |",
             "|---|---|---|---|---|---|---|"]
    key = {(r["scene"], r["phase"], r["method"], r["reading"]): r for r in rows}
    for name in REAL_PAIRS:
        for phase in ("corner", "toolbox", "arbitrary"):
            for method in ("interp", "gsa"):
                cells = [key[(name, phase, method, rd)] for rd in ("own grid", "resampled", "lanczos", "assumed center")]
                ph = cells[0]["phase_px"]
                lines.append(f"| {name} | {phase} ({ph[0]:g}, {ph[1]:g}) | {method} | "
                             + " | ".join(f"{c['ergas']:.3f} / {c['sam']:.3f}" for c in cells) + " |")
    (args.out / "grid_placement.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
