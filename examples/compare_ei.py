"""Short real comparison: GDD alone vs GDD + perspective-EI on the SpaceNet-4 test tiles.

    .venv/bin/python examples/compare_ei.py [--size 128] [--epochs 50] [--groups none,pan-tilt] [--out DIR]

Every step is a `pansharp` command (printed): prepare the paper's 15 tiles with its split, train
each configuration with the same seed, fuse the 5 test tiles with each model and with the
classical methods, and score everything with `pansharp score`. Writes DIR/compare.md.
Needs ../shared/data (the paper's tiles); takes about 10 minutes on 2 CPU cores at the defaults.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT.parent / "shared" / "data" / "spacenet4-subset"
PANSHARP = str(Path(sys.executable).with_name("pansharp"))
KEYS = ("psnr", "ergas", "sam", "qnr", "qnr_paper")


def sh(*args: object, capture: bool = False) -> str:
    print("$ " + shlex.join(["pansharp", *map(str, args)]), flush=True)
    res = subprocess.run([PANSHARP, *map(str, args)], check=True, text=True,
                         stdout=subprocess.PIPE if capture else None)
    return res.stdout if capture else ""


def score(paths: list[Path], tiles: Path) -> dict[str, float]:
    recs = [json.loads(line) for line in sh("score", *paths, "--tiles", tiles, "--format", "json",
                                            capture=True).splitlines()]
    return {k: float(np.mean([r[k] for r in recs])) for k in KEYS}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--groups", default="none,pan-tilt")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "demo-out" / "compare")
    args = ap.parse_args()
    if not SRC.is_dir():
        sys.exit(f"{SRC} not found: this comparison needs the paper's tiles")
    args.out.mkdir(parents=True, exist_ok=True)
    tiles = args.out / f"tiles{args.size}"
    sh("prepare", SRC, tiles, "--size", args.size, "--split", SRC / "split.json", "--overwrite", "-q")
    test = json.loads((tiles / "manifest.json").read_text())["split"]["test"]
    rows = []
    for method in ("interp", "brovey", "gs", "hcs"):
        fused = []
        for key in test:
            f = args.out / "fused" / method / f"{key}.tif"
            f.parent.mkdir(parents=True, exist_ok=True)
            sh("infer", tiles / key, "-o", f, "--method", method, "--overwrite", "-q")
            fused.append(f)
        rows.append((method, "-", score(fused, tiles)))
    for group in args.groups.split(","):
        run = args.out / "runs" / f"gdd-{group}"
        t0 = time.perf_counter()
        sh("train", "--tiles", tiles, "--loss", "gdd", "--group", group, "--epochs", args.epochs, "--seed", args.seed,
           "--device", "cpu", "--out", run, "--overwrite", "--eval-every", max(1, args.epochs // 5), "-q")
        minutes = (time.perf_counter() - t0) / 60
        fused = []
        for key in test:
            f = args.out / "fused" / f"gdd-{group}" / f"{key}.tif"
            f.parent.mkdir(parents=True, exist_ok=True)
            sh("infer", tiles / key, "-o", f, "--model", run, "--device", "cpu", "--overwrite", "-q")
            fused.append(f)
        name = "GDD" if group == "none" else f"GDD + {group} EI"
        rows.append((name, f"{minutes:.1f} min", score(fused, tiles)))
    lines = [f"SpaceNet-4 subset, simulated protocol at {args.size} px (LR-MS {args.size // 4} px), "
             f"5 test tiles, mean; {args.epochs} epochs on the 10 train tiles, seed {args.seed}, CPU.",
             "Reference metrics against the pan-sharpened product; SAM in degrees; QNR standard "
             "(UIQI blocks) and paper (SSIM, beta 1.5).", "",
             "| method | training | PSNR | ERGAS | SAM | QNR | QNR (paper) |", "|---|---|---|---|---|---|---|"]
    for name, t, m in rows:
        lines.append(f"| {name} | {t} | {m['psnr']:.2f} | {m['ergas']:.2f} | {m['sam']:.2f} | "
                     f"{m['qnr']:.3f} | {m['qnr_paper']:.3f} |")
    lines += ["", "Command: " + shlex.join([sys.executable, "examples/compare_ei.py", *sys.argv[1:]])]
    (args.out / "compare.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
