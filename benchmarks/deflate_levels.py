"""What the output's compression costs: one fused GeoTIFF rewritten at several settings, timed.

    .venv/bin/python benchmarks/deflate_levels.py FUSED.tif [--repeats 3] [--out benchmarks/results]

FUSED.tif is any `pansharp infer` output (e.g. the 4096² default-model scene that
benchmarks/infer_scale.py leaves in its work folder). Its pixels are read once into memory, then
written in 1024² windows, as `infer` does, with the tool's profile (tiled 256², predictor 2 for
integers, 3 for floats) under each compression setting, one thread; wall time (best of
`--repeats`) and file size. This is where the default DEFLATE level (`io.writing.DEFLATE_LEVEL`)
comes from. Results: OUT/deflate_levels.jsonl and .md, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.windows import Window

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import cpu, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = (("DEFLATE level 1", {"compress": "DEFLATE", "zlevel": 1}),
            ("DEFLATE level 6 (GDAL's default)", {"compress": "DEFLATE", "zlevel": 6}),
            ("DEFLATE level 6, NUM_THREADS=2", {"compress": "DEFLATE", "zlevel": 6, "num_threads": 2}),
            ("LZW", {"compress": "LZW"}),
            ("ZSTD level 1", {"compress": "ZSTD", "zstd_level": 1}),
            ("none", {"compress": "NONE"}))


def write_once(arr: np.ndarray, path: Path, extra: dict) -> float:
    """Seconds to write ``arr`` (bands, H, W) in 1024² windows with ``extra`` creation options."""
    c, h, w = arr.shape
    predictor = 3 if np.issubdtype(arr.dtype, np.floating) else 2
    prof = {"driver": "GTiff", "width": w, "height": h, "count": c, "dtype": arr.dtype.name, "tiled": True,
            "blockxsize": 256, "blockysize": 256} | ({"predictor": predictor} if extra["compress"] != "NONE" else {})
    t = time.perf_counter()
    with rasterio.open(path, "w", **prof, **extra) as ds:
        for r in range(0, h, 1024):
            for k in range(0, w, 1024):
                win = Window(k, r, min(1024, w - k), min(1024, h - r))
                ds.write(arr[:, r:r + win.height, k:k + win.width], window=win)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fused", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    with rasterio.Env(GDAL_NUM_THREADS="1"), rasterio.open(args.fused) as ds:
        arr = ds.read()
    rows = []
    with tempfile.TemporaryDirectory() as tmp, rasterio.Env(GDAL_NUM_THREADS="1"):
        path = Path(tmp) / "w.tif"
        for label, extra in SETTINGS:
            secs = min(write_once(arr, path, extra) for _ in range(args.repeats))
            rows.append({"setting": label, "options": extra, "seconds": round(secs, 2),
                         "mb": round(path.stat().st_size / 1e6, 2)})
            print(rows[-1], flush=True)
    meta = {"file": str(args.fused), "shape": list(arr.shape), "dtype": arr.dtype.name, "cpu": cpu(),
            "date": time.strftime("%Y-%m-%d")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "deflate_levels.jsonl").write_text("".join(json.dumps(stamped(r | meta)) + "\n" for r in rows))
    lines = [f"Writing a fused {'×'.join(map(str, arr.shape))} {arr.dtype.name} scene in 1024² windows, tiled 256², "
             f"{meta['cpu']}, {meta['date']}; best of {args.repeats}.", "",
             "| compression | seconds | MB |", "|---|---|---|"]
    lines += [f"| {r['setting']} | {r['seconds']} | {r['mb']} |" for r in rows]
    lines += ["", "Command: python benchmarks/deflate_levels.py " + " ".join(sys.argv[1:])]
    (args.out / "deflate_levels.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
