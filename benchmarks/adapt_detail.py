"""What the two design choices of `infer --adapt` do on a real scene: detail (additive, PanNet's
`up(ms) + g`, or multiplicative, `up(ms)·exp(g)`) and the band-balance prior (weight 0 or the
default).

    .venv/bin/python benchmarks/adapt_detail.py [--scene grip-wv2-8band] [--steps 1000]
        [--work /tmp/pansharp-adapt-detail] [--out benchmarks/results]

For each combination, PanNet is adapted from scratch on the real full-resolution pair (the
library calls behind `pansharp infer --adapt`, seed 0) and the scene is fused; the script
reports the share of valid output values clipped to 0 (per band: the smallest and largest
share), next to interpolation's, and the full-resolution QNR of `pansharp score` (standard:
UIQI blocks, α = β = 1). Results: OUT/adapt_detail.md and .jsonl.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import rasterio

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
PANSHARP = str(Path(sys.executable).with_name("pansharp"))


def clipped_shares(path: Path) -> list[float]:
    """Per band, the percentage of valid pixels whose value is exactly 0."""
    with rasterio.open(path) as ds:
        valid = ds.read_masks(1) > 0
        return [100.0 * float((ds.read(b)[valid] == 0).mean()) for b in range(1, ds.count + 1)]


def qnr(path: Path) -> float:
    res = subprocess.run([PANSHARP, "score", str(path), "--format", "json"], capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout)["qnr"]


def main() -> None:
    from pansharp_cli.learn.adapt import AdaptOptions
    from pansharp_cli.methods.classical import ClassicalOptions
    from pansharp_cli.pipelines.infer import fuse_files
    from pansharp_cli.methods.fusers import adapt_fuser, classical_fuser
    from pansharp_cli.io.layouts import SceneFiles
    from pansharp_cli.physics.kernels import MTFSettings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="grip-wv2-8band")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-adapt-detail"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    src = SHARED / args.scene
    if not src.is_dir():
        sys.exit(f"the real scene {src} is not available; this benchmark needs it")
    files = SceneFiles(args.scene, pan=src / "pan.tif", ms=src / "ms.tif")
    args.work.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    mtf = MTFSettings()
    out = args.work / "interp.tif"
    fuse_files(files, out, classical_fuser(ClassicalOptions(method="interp"), mtf), overwrite=True)
    rows = [{"detail": "interp (reference)", "balance": None, "clipped": clipped_shares(out), "qnr": qnr(out),
             "seconds": None}]
    for detail in ("add", "mul"):
        for balance in (0.0, 0.02):  # 0.02: --adapt-balance's default until 2026-12-17
            opts = AdaptOptions(steps=args.steps, seed=0, init="scratch", detail=detail, balance=balance)
            out = args.work / f"{detail}_{balance:g}.tif"
            t = time.perf_counter()
            fuse_files(files, out, adapt_fuser(mtf, opts, device="cpu"), overwrite=True)
            rows.append({"detail": detail, "balance": balance, "clipped": clipped_shares(out), "qnr": qnr(out),
                         "seconds": round(time.perf_counter() - t, 1)})
            print(rows[-1], flush=True)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}", "scene": args.scene,
            "steps": args.steps}
    with open(args.out / "adapt_detail.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped(r | meta)) + "\n")
    lines = [f"`--adapt` from scratch on the full-resolution `{args.scene}` pair, {args.steps} steps, seed 0, "
             f"{meta['date']}: share of valid values clipped to 0 (smallest and largest over the bands) and "
             "full-resolution QNR (standard).", "",
             "| detail | band balance | clipped to 0 (%) | QNR | time (s) |", "|---|---|---|---|---|"]
    for r in rows:
        c = np.array(r["clipped"])
        bal = "–" if r["balance"] is None else f"{r['balance']:g}"
        secs = "–" if r["seconds"] is None else f"{r['seconds']:.0f}"
        lines.append(f"| {r['detail']} | {bal} | {c.min():.2f}–{c.max():.2f} | {r['qnr']:.3f} | {secs} |")
    lines += ["", "Command: " + " ".join(["python", "benchmarks/adapt_detail.py", *sys.argv[1:]])]
    (args.out / "adapt_detail.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
