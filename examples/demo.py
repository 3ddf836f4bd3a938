"""End-to-end demo of the pansharp CLI: prepare -> train (briefly) -> infer -> score.

Run with ``make demo`` (or ``.venv/bin/python examples/demo.py [OUT]``). Every step is a real
``pansharp`` command, printed before it runs, so the demo doubles as a usage example.

Data: with ``../shared/data`` present (developer machines, CI) it uses the paper's SpaceNet-4
tiles (simulated protocol, reference metrics) and the real georeferenced pair ``osman-urban``
(no reference: QNR only). Without it (a user's fresh machine) it generates a small SYNTHETIC
scene in the SpaceNet layout and says so; those numbers say nothing about real imagery.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import rasterio

ROOT = Path(__file__).resolve().parents[1]
# The shared real data sits beside the repository on developer machines and in CI;
# PANSHARP_DEMO_DATA points elsewhere (a missing folder forces the synthetic scene).
SHARED = Path(os.environ.get("PANSHARP_DEMO_DATA", ROOT.parent / "shared" / "data"))
PANSHARP = str(Path(sys.executable).with_name("pansharp"))
METHODS = ("interp", "brovey", "gs", "hcs")
DEMO_EPOCHS = 3


def sh(*args: object, capture: bool = False) -> str:
    cmd = ["pansharp", *map(str, args)]
    print("$ " + shlex.join(cmd), flush=True)
    res = subprocess.run([PANSHARP, *map(str, args)], check=True, text=True,
                         stdout=subprocess.PIPE if capture else None)
    return res.stdout if capture else ""


def synthetic_data(out: Path) -> tuple[Path, list[str], Path, Path]:
    from pansharp_cli.experiments.synthetic import write_synthetic_scene

    print("demo: ../shared/data not found -> generating a small SYNTHETIC scene (procedural, "
          "not real imagery; the numbers below only show that the pipeline runs)")
    tiles = out / "synthetic-spacenet"
    for k in range(6):
        write_synthetic_scene(tiles, size=256, seed=k, key=f"synthetic_tile{k}")
    scene = write_synthetic_scene(out / "synthetic-scene", size=512, seed=99, key="scene")
    return tiles, ["--test-fraction", "0.34"], scene["ms"], scene["pan"]


def quicklook(paths: list[Path], png: Path) -> None:
    """Side-by-side natural colour (bands 3, 2, 1 = red, green, blue) with one 2–98% stretch
    per band, shared by every panel so that they compare."""
    from skimage.io import imsave

    imgs = []
    for p in paths:
        with rasterio.open(p) as ds:
            a = ds.read().astype(np.float64)
        imgs.append(np.stack([a[2], a[1], a[0]], -1))
    allpix = np.concatenate([i.reshape(-1, 3) for i in imgs])
    lo, hi = np.percentile(allpix, 2, axis=0), np.percentile(allpix, 98, axis=0)
    row = np.concatenate([np.clip((i - lo) / (hi - lo), 0, 1) for i in imgs], 1)
    imsave(png, (row * 255).astype(np.uint8), check_contrast=False)


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "demo-out"
    out.mkdir(parents=True, exist_ok=True)
    if (SHARED / "spacenet4-subset").is_dir() and (SHARED / "osman-urban").is_dir():
        print(f"demo: using the real data in {SHARED}")
        src = SHARED / "spacenet4-subset"
        split = ["--split", src / "split.json"]
        ms, pan = SHARED / "osman-urban" / "ms.tif", SHARED / "osman-urban" / "pan.tif"
    else:
        src, split, ms, pan = synthetic_data(out)

    # 1. Simulated protocol (Wald): reference = pan-sharpened product, LR-MS = A_SR(reference).
    tiles = out / "tiles"
    sh("prepare", src, tiles, "--size", 256, *split, "--overwrite")
    manifest = json.loads((tiles / "manifest.json").read_text())
    test_keys = manifest["split"].get("test", [])
    fused_dir = out / "fused"
    for method in METHODS:
        (fused_dir / method).mkdir(parents=True, exist_ok=True)
        for key in test_keys:
            sh("infer", tiles / key, "-o", fused_dir / method / f"{key}.tif", "--method", method,
               "--overwrite", "-q")
    # A short unsupervised run (GDD + pan-tilt EI): a demonstration of the pipeline, far too
    # short to reach the paper's quality (see examples/compare_ei.py for a longer comparison).
    run = out / "runs" / "gdd-pan-tilt"
    sh("train", "--tiles", tiles, "--group", "pan-tilt", "--epochs", DEMO_EPOCHS, "--out", run,
       "--overwrite", "--eval-every", DEMO_EPOCHS)
    (fused_dir / "model").mkdir(parents=True, exist_ok=True)
    for key in test_keys:
        sh("infer", tiles / key, "-o", fused_dir / "model" / f"{key}.tif", "--model", run, "--overwrite", "-q")
    print("\nSimulated protocol, test split, mean over tiles (reference metrics against the "
          "pan-sharpened product; SAM in degrees; QNR standard = UIQI blocks):")
    rows = []
    for method in METHODS + ("model",):
        text = sh("score", *sorted((fused_dir / method).glob("*.tif")), "--tiles", tiles,
                  "--format", "csv", capture=True)
        recs = list(csv.DictReader(io.StringIO(text)))
        mean = {k: np.mean([float(r[k]) for r in recs if r[k]]) for k in ("psnr", "ergas", "sam", "qnr", "qnr_paper")}
        rows.append((method, mean))
    print(f"{'method':8} {'PSNR':>7} {'ERGAS':>7} {'SAM°':>7} {'QNR':>7} {'QNRpaper':>9}")
    for method, m in rows:
        method = f"EI({DEMO_EPOCHS}ep)" if method == "model" else method
        print(f"{method:8} {m['psnr']:7.2f} {m['ergas']:7.2f} {m['sam']:7.2f} {m['qnr']:7.3f} {m['qnr_paper']:9.3f}")

    # 2. A real (or synthetic) full-resolution scene: no reference, QNR family only.
    scene_dir = out / "scene"
    scene_dir.mkdir(exist_ok=True)
    for method in METHODS:
        sh("infer", ms, "--pan", pan, "-o", scene_dir / f"{method}.tif", "--method", method, "--overwrite", "-q")
    # No method named: infer's default on a real pair (300 steps of learning on the scene, from MTF-GLP-HPM:
    # about a minute), with its quicklook (interpolated MS | fused | pan).
    preview = out / "scene_default.png"
    sh("infer", ms, "--pan", pan, "-o", scene_dir / "default.tif", "--preview", preview, "--overwrite", "-q")
    print("\nFull-resolution scene (no reference):")
    text = sh("score", *[scene_dir / f"{m}.tif" for m in (*METHODS, "default")], "--format", "json", capture=True)
    for line in text.splitlines():
        r = json.loads(line)
        print(f"{Path(r['path']).stem:8} QNR {r['qnr']:.3f}  D_lambda {r['d_lambda']:.3f}  D_s {r['d_s']:.3f}  "
              f"QNR(paper) {r['qnr_paper']:.3f}")
    png = out / "scene_interp_hcs.png"
    quicklook([scene_dir / "interp.tif", scene_dir / "hcs.tif"], png)
    print(f"\nquicklook (interp | hcs): {png}\nquicklook (interpolated MS | infer's default | pan): {preview}")
    print("reminder: QNR alone is weak evidence (SPEC §8); judge on the reference metrics above first.")


if __name__ == "__main__":
    main()
