"""The MS's grid through the whole tool: `pansharp infer` on deliveries off the pan's center grid.

    .venv/bin/python benchmarks/grid_pipeline.py --checkout DIR --label NAME [--steps 60] [--mtf own|protocol] [--out benchmarks/results]
    .venv/bin/python benchmarks/grid_pipeline.py --table [--out benchmarks/results]

`benchmarks/grid_placement.py` compared readings of an off-grid MS with its own code; this runs the
tool itself, the checkout's `pansharp infer` (its folder first on PYTHONPATH, so a `git worktree` of
an older commit measures that commit), on the same Wald protocol (grid_placement's docstring: the
scene's MS read registered is the reference x, its pan degraded by the generic pan gain 0.15 at the
center phase is the pan, x degraded by the generic MS gain 0.3 and sampled at the `corner` or the
`toolbox` phase is the LR MS).
Each LR MS is written as a delivery would hold it: georeferenced, its geotransform saying where its
pixels lie (`georef`; a made-up UTM grid of 2 m pan pixels, the same on the pan), and the same arrays
without georeferencing (`plain`: the tool estimates the phase). Fused by `gs`, `hcs` and `--adapt`
(`--adapt-steps`, from the shipped model of the band count and ratio) under `--mtf own`, the
default: each method's own MTF, the tool's estimate from the pair (these files name no sensor),
not the blur the pair was degraded with (SPEC §1: a learnt result is judged under a blur it did
not learn under); `--mtf protocol` gives them the degradation's (`--sensor generic`) instead. Scored against x: ERGAS (100/r) and SAM (degrees) on the pixels 8
pan pixels from the edges. Rows: OUT/grid_pipeline.jsonl (one per checkout, label, scene, phase,
delivery, method; the CPU and commit recorded); `--table` writes OUT/grid_pipeline.md from them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from datetime import date
from pathlib import Path

import numpy as np
import rasterio
import torch
from rasterio.transform import Affine

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import MARGIN, MS_GAIN, REAL_PAIRS, cpu, reference, stamped  # noqa: E402

from pansharp_cli.metrics import indices  # noqa: E402
from pansharp_cli.physics import kernels  # noqa: E402
from pansharp_cli.physics.operators import a_sr_on  # noqa: E402
from pansharp_cli.tiling.grid import Grid  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CRS, PAN_T = "EPSG:32633", Affine(2.0, 0, 500000.0, 0, -2.0, 4000000.0)  # the made-up georeferencing
SCALE = 4095  # the deliveries' DN: 12-bit
METHODS = ("gs", "hcs", "adapt")


def _write(path: Path, a: np.ndarray, transform: Affine | None) -> None:
    geo = {"crs": CRS, "transform": transform} if transform is not None else {}
    with rasterio.open(path, "w", driver="GTiff", width=a.shape[2], height=a.shape[1], count=a.shape[0],
                       dtype="uint16", **geo) as ds:
        ds.write(np.clip(np.round(a * SCALE), 0, SCALE).astype(np.uint16))


def _commit(checkout: Path) -> str:
    sha = subprocess.run(["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(checkout), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return sha + ("-dirty" if dirty else "")


def _infer(checkout: Path, ms: Path, pan: Path, out: Path, method: str, steps: int, mtf: str) -> None:
    how = (["--adapt", "--adapt-steps", str(steps), "--device", "cpu"] if method == "adapt" else ["--method", method])
    how += ["--sensor", "generic"] if mtf == "protocol" else []
    env = dict(os.environ, PYTHONPATH=str(checkout))
    cmd = [sys.executable, "-c", "from pansharp_cli.cli import app; app()", "infer", str(ms), "--pan", str(pan),
           "-o", str(out), "-q", *how]
    r = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: {r.stderr.strip()}")


def _score(out: Path, ref: torch.Tensor, ratio: int) -> dict:
    with rasterio.open(out) as ds:
        f = torch.from_numpy(ds.read().astype(np.float64) / SCALE)[None]
    core = (..., slice(MARGIN, -MARGIN), slice(MARGIN, -MARGIN))
    return {"ergas": round(float(indices.ergas(f[core], ref[core], ratio)[0]), 4),
            "sam": round(float(indices.sam(f[core], ref[core])[0]), 4)}


def measure_checkout(checkout: Path, label: str, steps: int, work: Path, mtf: str = "own") -> list[dict]:
    rows = []
    for name in REAL_PAIRS:
        x, pan_lr, r = reference(name)
        for phase_name, phase in (("corner", ((r - 1) / 2,) * 2), ("toolbox", (float(r // 2),) * 2)):
            y = a_sr_on(x, (kernels.sigma_from_gain(MS_GAIN, r),), Grid(r, phase))[0].numpy()
            folder = work / name / phase_name
            folder.mkdir(parents=True, exist_ok=True)
            for delivery in ("georef", "plain"):
                geo = delivery == "georef"
                ms, pan = folder / f"ms-{delivery}.tif", folder / f"pan-{delivery}.tif"
                _write(ms, y, Grid(r, phase).lr_transform(PAN_T) if geo else None)
                _write(pan, pan_lr[0].numpy(), PAN_T if geo else None)
                for method in METHODS:
                    out = folder / f"{label}-{delivery}-{method}.tif"
                    _infer(checkout, ms, pan, out, method, steps, mtf)
                    rows.append({"label": label, "mtf": mtf, "scene": name, "ratio": r, "phase": phase_name, "phase_px": list(phase),
                                 "delivery": delivery, "method": method if method != "adapt" else f"adapt-{steps}",
                                 **_score(out, x, r)})
                    print(json.dumps(rows[-1]), flush=True)
    return rows


def table(out: Path) -> None:
    rows = [json.loads(line) for line in (out / "grid_pipeline.jsonl").read_text().splitlines() if line.strip()]
    labels = list(dict.fromkeys(r["label"] for r in rows))
    at = {r["label"]: f"{r['commit']} on {r['cpu']}" for r in rows}
    key = {(r["label"], r["scene"], r["phase"], r["delivery"], r.get("mtf", "protocol"), r["method"]): r for r in rows}
    lines = [f"# An MS off the center grid through `pansharp infer` ({rows[-1]['date']})", "",
             "Command: `python benchmarks/grid_pipeline.py` (protocol: its docstring). ERGAS / SAM (°) against the "
             "reference; lower is better. " + "; ".join(f"`{k}`: {v}" for k, v in at.items()) + ".", "",
             "`mtf`: `protocol`, the methods given the degradation's blur (`--sensor generic`); `own`, their own "
             "estimate from the pair.", "",
             "| scene | phase | delivery | mtf | method | " + " | ".join(labels) + " |",
             "|---|---|---|---|---|" + "---|" * len(labels)]
    for (lab, scene, phase, delivery, mtf, method), r in key.items():
        if lab != labels[0]:
            continue
        cells = [key.get((k, scene, phase, delivery, mtf, method)) for k in labels]
        lines.append(f"| {scene} | {phase} ({r['phase_px'][0]:g}, {r['phase_px'][1]:g}) | {delivery} | {mtf} | {method} | "
                     + " | ".join(f"{c['ergas']:.3f} / {c['sam']:.3f}" if c else "—" for c in cells) + " |")
    (out / "grid_pipeline.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkout", type=Path, default=ROOT)
    ap.add_argument("--label", default="this checkout")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--mtf", choices=("own", "protocol"), default="own")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--table", action="store_true", help="only write the table from the recorded rows")
    args = ap.parse_args()
    if not args.table:
        with tempfile.TemporaryDirectory() as work:
            rows = measure_checkout(args.checkout.resolve(), args.label, args.steps, Path(work), args.mtf)
        args.out.mkdir(parents=True, exist_ok=True)
        stamp = {"cpu": cpu(), "commit": _commit(args.checkout), "date": date.today().isoformat()}
        with open(args.out / "grid_pipeline.jsonl", "a") as f:
            for row in rows:
                f.write(json.dumps(stamped({**row, **stamp})) + "\n")
    table(args.out)


if __name__ == "__main__":
    main()
