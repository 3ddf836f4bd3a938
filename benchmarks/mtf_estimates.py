"""What `--sigma auto` estimates on every real pair of ../shared/data, and how long it takes.

    .venv/bin/python benchmarks/mtf_estimates.py [--out benchmarks/results] [--sizes 4096]

For each real pair (osman-urban, grip-wv2-8band, landsat89-dn, landsat8-reflectance) it runs
`mtf_estimate.estimate_pair`'s estimate (the pair as `infer` reads it: registered, the MS on its
own grid at the phase found or given) and records the relative Nyquist gain, sigma, the fit residual and the
time. Two checks where the truth is known:

* grip-wv2-8band is a WorldView-2 pair. The WV2 preset's MS gains are 0.35 (NIR2 0.27) and its pan
  gain 0.11. Taking 0.11 as the pan's own MTF at the pan's Nyquist frequency (what a sensor sheet
  quotes; not the meaning pansharp's `pan_gain` has, the gain at the MS's Nyquist of the filter
  that takes the pan to the MS scale: `kernels.MTF`), and both blurs as Gaussians, the MS blur
  relative to the pan is `sqrt(sigma_ms^2 - sigma_pan^2)`, which is the number the estimator
  measures; the script prints it beside the estimate.
* SpaceNet-4: a test tile simulated by `prepare` with the paper's blur (sigma = ratio = 4) must
  come back as sigma 4.

`--sizes` times the estimate on osman-urban repeated to N² pan pixels (16 windows of 512 are
read whatever the size; repeated, not mirrored, so that the MS stays on the pan's grid). The CPU model and flags are recorded with the results
(OUT/mtf_estimates.jsonl and OUT/mtf_estimates.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio

from pansharp_cli.physics import kernels, mtf_estimate
from pansharp_cli.io.pairing import lr_grid_transform
from pansharp_cli.physics.registration import pair_registered

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import commit, cpu, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
PAIRS = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")


def wv2_expected(ratio: int = 4) -> tuple[float, float]:
    """The WV2 preset's MS blur relative to its pan, Gaussian model: (sigma, gain) at ``ratio``."""
    s_ms = kernels.sigma_from_gain(0.35, ratio)
    s_pan = kernels.sigma_from_gain(0.11, 1)  # 0.11 read as the sensor sheet reads it: at the pan's own Nyquist
    s = math.sqrt(s_ms ** 2 - s_pan ** 2)
    return s, math.exp(-(math.pi * s) ** 2 / (2 * ratio ** 2))


def spacenet_simulated(work: Path) -> Path | None:
    """One SpaceNet-4 test tile prepared with the paper's simulation (sigma = 4), or None."""
    from pansharp_cli.pipelines.prepare import PrepareOptions, prepare

    src = DATA / "spacenet4-subset"
    if not src.is_dir():
        return None
    out = work / "spacenet"
    prepare(src, out, PrepareOptions(size=512, split_file=src / "split.json"))
    return sorted(d for d in out.iterdir() if d.is_dir())[0]


def mirrored(size: int, work: Path) -> tuple[Path, Path]:
    """osman-urban repeated to ``size``² pan pixels (uint16 GeoTIFFs)."""
    pair = pair_registered(DATA / "osman-urban" / "ms.tif", DATA / "osman-urban" / "pan.tif")
    from rasterio.windows import Window

    from pansharp_cli.io.pairing import SceneReader

    with SceneReader(pair) as rd:
        h, w = pair.lr_shape
        ms, _ = rd.read_ms(Window(0, 0, w, h))
        pan, _ = rd.read_pan(Window(0, 0, 4 * w, 4 * h))
    reps = math.ceil(size / pan.shape[-1])
    # repeated, not mirrored: a mirrored LR grid would be off the mirrored pan by r - 1 pan pixels
    pan_big = np.tile(pan, (1, reps, reps))[:, :size, :size]
    ms_big = np.tile(ms, (1, reps, reps))[:, :size // 4, :size // 4]
    t = pair.pan_transform
    paths = []
    for name, a, tr in (("ms", ms_big, lr_grid_transform(t, 4)), ("pan", pan_big, t)):
        p = work / f"{name}{size}.tif"
        with rasterio.open(p, "w", driver="GTiff", width=a.shape[2], height=a.shape[1], count=a.shape[0],
                           dtype="uint16", crs=pair.crs, transform=tr, tiled=True) as ds:
            ds.write(np.clip(a * 2047, 0, 2047).astype(np.uint16))
        paths.append(p)
    return paths[0], paths[1]


def row(name: str, ms: Path, pan: Path) -> dict:
    pair = pair_registered(ms, pan)
    t = time.perf_counter()
    est = mtf_estimate.estimate(mtf_estimate.sample_windows(pair), pair.ratio, pair.lr_phase)  # as estimate_pair
    return {"scene": name, "ratio": pair.ratio, "bands": pair.bands, "pan_shape": list(pair.pan_shape),
            "gain": round(est.ms_gain, 4), "sigma": None if est.sigma is None else round(est.sigma, 4),
            "residual": None if est.residual is None else round(est.residual, 4), "samples": est.samples,
            "windows": est.windows, "fallback": est.fallback, "seconds": round(time.perf_counter() - t, 2),
            "phase": [round(p, 2) for p in pair.lr_phase],
            "band_own_sigma": [None if b.own is None else round(b.own, 3) for b in est.bands],
            "bands_resolved": sum(b.resolved for b in est.bands), "band_gains": [round(g, 3) for g in est.gains],
            "fine_sigma": None if est.fine_sigma is None else round(est.fine_sigma, 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--sizes", default="4096", help="repeated osman-urban sizes to time (comma-separated; '' none)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in PAIRS:
            if (DATA / name / "ms.tif").is_file():
                rows.append(row(name, DATA / name / "ms.tif", DATA / name / "pan.tif"))
                print(json.dumps(rows[-1]))
        tile = spacenet_simulated(work)
        if tile is not None:
            rows.append(row(f"spacenet4 {tile.name} (simulated, sigma 4)", tile / "lrms.tif", tile / "pan.tif"))
            print(json.dumps(rows[-1]))
        for size in [int(s) for s in args.sizes.split(",") if s.strip()]:
            ms, pan = mirrored(size, work)
            rows.append(row(f"osman-urban repeated to {size}²", ms, pan))
            print(json.dumps(rows[-1]))
    meta = {"date": time.strftime("%Y-%m-%d"), "cpu": cpu(), "commit": commit(),
            "wv2_relative_expected": wv2_expected()}
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "mtf_estimates.jsonl", "w") as f:
        f.write(json.dumps(stamped({"meta": meta})) + "\n")
        for r in rows:
            f.write(json.dumps(stamped(r)) + "\n")
    s, g = meta["wv2_relative_expected"]
    lines = [f"# `--sigma auto` on the real pairs ({meta['date']}, {meta['cpu']}, commit {meta['commit']})", "",
             "Command: `.venv/bin/python benchmarks/mtf_estimates.py`. Phase: where the MS grid is read (pan pixels, "
             "`tiling.grid`). Gain: the common Nyquist gain of the MS relative to the pan; sigma in pan pixels; "
             "residual: the relative residual of the fit of the degraded pan on the MS bands. Per band: each band's "
             "own σ (fitted on its finest scales, brought to the full-scale level; `physics/mtf_estimate.py`), how "
             "many bands the pair resolves (given their own σ), and the gains the kernels get.", "",
             "| scene | ratio | bands | pan pixels | phase | gain | sigma | residual | per band: own σ | resolved | "
             "gains given | LR pixels | windows | time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        own = ", ".join("–" if v is None else f"{v:.2f}" for v in r["band_own_sigma"]) or "–"
        lines.append(f"| {r['scene']} | {r['ratio']} | {r['bands']} | {r['pan_shape'][0]}×{r['pan_shape'][1]} | "
                     f"({r['phase'][0]}, {r['phase'][1]}) | {r['gain']} | {r['sigma']} | {r['residual']} | {own} | "
                     f"{r['bands_resolved']}/{r['bands']} | {', '.join(map(str, r['band_gains']))} | {r['samples']} | "
                     f"{r['windows']} | {r['seconds']} |" + (f" fallback: {r['fallback']}" if r["fallback"] else ""))
    lines += ["", f"WorldView-2 preset (MS 0.35, pan 0.11 at its own Nyquist), as a Gaussian blur relative to the "
                  f"pan: sigma {s:.3f}, gain {g:.3f}."]
    (args.out / "mtf_estimates.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
