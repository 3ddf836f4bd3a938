"""Peak memory and throughput of `pansharp infer` on scenes of 1k², 4k² and 8k² pan pixels.

    .venv/bin/python benchmarks/infer_scale.py [--sizes 1024,4096,8192] [--methods model,hcs]
        [--model PATH] [--window 1024] [--repeats 1] [--device cpu] [--co NAME=VALUE ...] [--label TEXT]
        [--out benchmarks/results]

The scenes are made from the real pair ../shared/data/osman-urban (else a synthetic scene, and
it says so) by mirror-tiling its pan and its MS (resampled onto the pan-derived LR grid, so the
large scenes need no warping) to the requested size, written as tiled uint16 GeoTIFFs. Each
`pansharp infer` runs in a fresh process; its peak resident memory (ru_maxrss of that process)
and wall time are recorded, beside the network's own forward rate on 256² tiles in this process
(the same threads; the ceiling that `infer` end to end is compared with, issue 20). `--co` passes
GDAL creation options to every `infer` (e.g. `NUM_THREADS=2`, `ZLEVEL=1`: to measure what the
DEFLATE writing costs). The forward is measured just before and just after each run of a
network (this machine's speed drifts by up to 1.7× between minutes) and the run is compared with
their mean. Method `model` is the shipped network alone (`--method model`, or `--model PATH`: since
issue 33 a plain `infer` of a real pair learns on it first); method `adapt` runs `infer --adapt` (1,000
steps from the shipped model) and reports its two parts, the
learning (a fixed number of tiles: the same at every size) and the fusing (linear in the pixels),
from the command's `--json` report; its "of forward" is the fusing's. The classical methods are compared with the bytes any method must move
(the MS and pan samples read, the fused samples written, uncompressed): that count over the
method's time, against two ceilings measured on the same bytes, a numpy copy in memory and the
files' own read plus a write of the output's size through the OS (`dd`-like). Results go to OUT/infer_scale.jsonl and OUT/infer_scale.md (OUT/NAME.*
with `--label NAME`), with the CPU model and its ISA.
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
from rasterio.transform import Affine
from rasterio.windows import Window

from pansharp_cli.io.pairing import lr_grid_transform, SceneReader
from pansharp_cli.physics.registration import pair_registered

from pansharp_cli.io.writing import output_profile

from harness import MEASURE, PANSHARP, SHIPPED_ALONE, cpu, cpus, make_scene, source_arrays, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def forward_rate(model: str | None, size: int = 256, repeats: int = 15) -> float:
    """The network's forward in pan Mpx/s on ``size``² tiles (batch 1, fp32, the best of
    ``repeats`` after a warm-up: a ceiling, and this machine's timings vary by up to 1.7× from
    one minute to the next), the default model unless ``model`` names one."""
    import torch

    from pansharp_cli.learn.weights import default_model, load_model

    net, _ = load_model(Path(model) if model else default_model())
    net.eval()
    ms = torch.rand(1, net.config.bands, size // net.config.ratio, size // net.config.ratio)
    pan = torch.rand(1, 1, size, size)
    times = []
    with torch.no_grad():
        for k in range(repeats + 1):
            t = time.perf_counter()
            net(ms, pan)
            if k:
                times.append(time.perf_counter() - t)
    return size * size / 1e6 / min(times)


def io_ceiling(ms: Path, pan: Path, work: Path, repeats: int = 3) -> dict:
    """What moving a scene's bytes costs on this machine: ``bytes`` (MS + pan samples read and
    the fused samples written, uncompressed, 2 bytes each), ``memcpy_gb_s`` (a numpy copy of
    that many bytes) and ``file_gb_s`` (the two files read whole, then that many bytes written
    to a file and flushed to the OS, no fsync), best of ``repeats``."""
    with rasterio.open(ms) as a, rasterio.open(pan) as b:
        n = 2 * (a.count * a.width * a.height + b.width * b.height + a.count * b.width * b.height)
    src = np.ones(n // 8, np.float64)
    dst = np.empty_like(src)
    mem, fil = [], []
    sink = work / "io-ceiling.bin"
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(dst, src)
        mem.append(time.perf_counter() - t)
        t = time.perf_counter()
        read = sum(len(Path(f).read_bytes()) for f in (ms, pan))
        with open(sink, "wb") as f:
            f.write(memoryview(dst).cast("B")[: max(0, n - read)])
        fil.append(time.perf_counter() - t)
    sink.unlink()
    return {"bytes": n, "memcpy_gb_s": round(n / min(mem) / 1e9, 2), "file_gb_s": round(n / min(fil) / 1e9, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1024,4096,8192")
    ap.add_argument("--methods", default="model,hcs")
    ap.add_argument("--model", default=None)
    ap.add_argument("--window", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each infer; the median is kept")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--co", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--label", default="infer_scale")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-bench"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    base = source_arrays()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for size in map(int, args.sizes.split(",")):
        ms, pan = make_scene(args.work / f"scene{size}", size, base)
        ceiling = io_ceiling(ms, pan, args.work)
        print(f"{size}²: {ceiling}", flush=True)
        for method in args.methods.split(","):
            out = args.work / f"fused{size}_{method}.tif"
            cmd = [PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(out), "--overwrite", "-q",
                   "--window", str(args.window), "--device", args.device]
            for co in args.co:
                cmd += ["--co", co]
            if method == "model":  # the network alone (harness.SHIPPED_ALONE)
                cmd += [*SHIPPED_ALONE] + (["--model", args.model] if args.model else [])
            elif method == "adapt":
                cmd += ["--adapt", "--json"] + (["--model", args.model] if args.model else [])
            else:
                cmd += ["--method", method]
            print("$ " + " ".join(cmd[1:]), flush=True)
            runs = []
            for _ in range(args.repeats):
                net = method in ("model", "adapt")
                fwd = forward_rate(args.model) if net else None  # beside each run: the machine's speed drifts
                res = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True)
                body, _, last = res.stdout.rstrip("\n").rpartition("\n")
                rss_kb, secs, rc = last.split()
                if int(rc) != 0:
                    sys.exit(f"infer failed: {res.stderr[-2000:]}")
                after = forward_rate(args.model) if net else None
                runs.append({"rss_kb": int(rss_kb), "secs": float(secs), "fwd": (fwd, after),
                             "report": json.loads(body) if method == "adapt" else None})
                print(f"  {float(secs):.1f} s" + (f"; network forward, 256² tiles: {fwd:.2f} Mpx/s before, "
                                                  f"{after:.2f} after" if net else ""), flush=True)
            run = sorted(runs, key=lambda r: r["secs"])[len(runs) // 2]  # the median run
            secs = run["secs"]
            row = {"size": size, "method": method, "window": args.window, "device": args.device,
                   "peak_rss_mb": round(run["rss_kb"] / 1024, 1), "seconds": round(secs, 1),
                   "mpx_per_s": round(size * size / 1e6 / secs, 2), "co": args.co, "repeats": args.repeats,
                   "all_seconds": [round(r["secs"], 1) for r in runs]}
            if method in ("model", "adapt"):
                fwd = sum(run["fwd"]) / 2
                rate = row["mpx_per_s"]
                if method == "adapt":
                    rep = run["report"]
                    fuse = rep["seconds"]
                    rate = round(size * size / 1e6 / fuse, 2)
                    row |= {"learn_seconds": round(rep["adapted"]["seconds"], 1), "fuse_seconds": round(fuse, 1),
                            "steps": rep["adapted"]["steps"], "fuse_mpx_per_s": rate}
                row |= {"forward_256_mpx_per_s": round(fwd, 3), "forward_before_after": [round(f, 3) for f in run["fwd"]],
                        "of_forward": round(rate / fwd, 3)}
            else:
                gbs = ceiling["bytes"] / secs / 1e9
                row |= {"bytes": ceiling["bytes"], "gb_s": round(gbs, 4), "of_memcpy": round(gbs / ceiling["memcpy_gb_s"], 4),
                        "of_file_io": round(gbs / ceiling["file_gb_s"], 4),
                        "ceiling": {k: ceiling[k] for k in ("memcpy_gb_s", "file_gb_s")}}
            print(row, flush=True)
            rows.append(row)
    import torch

    meta = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {cpus()} CPUs",
            "cpu": cpu(), "threads": torch.get_num_threads(), "torch": torch.__version__,
            "source": base[4], "python": platform.python_version()}
    with open(args.out / f"{args.label}.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped(r | meta)) + "\n")
    co = f", creation options {' '.join(args.co)}" if args.co else ""
    lines = [f"`pansharp infer` on {meta['source']} scenes, {meta['cpu']}, {meta['machine']}, torch "
             f"{meta['torch']} ({meta['threads']} threads), {meta['date']}, window {args.window}, device "
             f"{args.device}{co}; peak RSS of the infer process. \"of forward\": `infer` end to end against "
             "the network's own forward on 256² tiles (best of 15, in the benchmark's process, just before and just "
             "after that run: their mean); for `adapt` its fusing alone. `adapt` = the default `infer --adapt`: "
             "learning + fusing seconds from its report.", "",
             "| pan pixels | method | peak RSS (MB) | time (s) | learning + fusing (s) | throughput (Mpx/s) | "
             "forward (Mpx/s) | of forward | bytes moved, GB/s | of memcpy | of file I/O |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    pct = (lambda r, k: format(r[k], ".1%") if k in r else "—")  # noqa: E731
    parts = (lambda r: f"{r['learn_seconds']} + {r['fuse_seconds']}" if "learn_seconds" in r else "—")  # noqa: E731
    lines += [f"| {r['size']}² | {r['method']} | {r['peak_rss_mb']} | {r['seconds']} | {parts(r)} | {r['mpx_per_s']} | "
              f"{r.get('forward_256_mpx_per_s', '—')} | {pct(r, 'of_forward')} | {r.get('gb_s', '—')} | {pct(r, 'of_memcpy')} | {pct(r, 'of_file_io')} |"
              for r in rows]
    ceil = [r for r in rows if "ceiling" in r]
    if ceil:
        lines += ["", "Ceilings on the same bytes (MS and pan read, the output written, uncompressed): " + "; ".join(
            f"{r['size']}² {r['bytes'] / 1e6:.0f} MB, memcpy {r['ceiling']['memcpy_gb_s']} GB/s, file read + "
            f"write {r['ceiling']['file_gb_s']} GB/s" for r in ceil if r["method"] == ceil[0]["method"])]
    lines += ["", "Command: " + " ".join([Path(sys.executable).name, "benchmarks/infer_scale.py", *sys.argv[1:]])]
    (args.out / f"{args.label}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
