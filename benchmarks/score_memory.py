"""Peak memory and time of `pansharp score` on fused files of 1k², 4k² and 8k² pan pixels.

    .venv/bin/python benchmarks/score_memory.py [--sizes 1024,4096,8192] [--work /tmp/pansharp-bench]
        [--out benchmarks/results]

The scenes are those of benchmarks/infer_scale.py (the real osman-urban pair mirror-tiled to
the size, else a synthetic scene, and it says so); each is fused by `pansharp infer --method
hcs` (reused when already there), then scored by `pansharp score FUSED --format json` in a
fresh process: its peak resident memory (ru_maxrss) and wall time are recorded with the
scene's HQNR. Results go to OUT/score_memory.jsonl and OUT/score_memory.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import MEASURE, PANSHARP, ROOT, cpus, make_scene, source_arrays, stamped  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1024,4096,8192")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-bench"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    base = source_arrays()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for size in map(int, args.sizes.split(",")):
        ms, pan = make_scene(args.work / f"scene{size}", size, base)
        fused = args.work / f"fused{size}_hcs.tif"
        if not fused.is_file():
            subprocess.run([PANSHARP, "infer", str(ms), "--pan", str(pan), "-o", str(fused), "--method", "hcs", "-q"],
                           check=True)
        cmd = [PANSHARP, "score", str(fused), "--format", "json"]
        print("$ " + " ".join(cmd[1:]), flush=True)
        res = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True, text=True)
        lines = res.stdout.strip().splitlines()
        rss_kb, secs, rc = lines[-1].split()
        if int(rc) != 0:
            sys.exit(f"score failed: {res.stderr[-2000:]}")
        rec = json.loads(lines[0])
        row = {"size": size, "bands": 4, "peak_rss_mb": round(int(rss_kb) / 1024, 1), "seconds": round(float(secs), 1),
               "mpx_per_s": round(size * size / 1e6 / float(secs), 2), "hqnr": round(rec["hqnr"], 4),
               "d_lambda_k": round(rec["d_lambda_k"], 4), "d_s": round(rec["d_s"], 4)}
        print(row, flush=True)
        rows.append(row)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {cpus()} CPUs",
            "source": base[4], "python": platform.python_version()}
    with open(args.out / "score_memory.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped(r | meta)) + "\n")
    lines = [f"`pansharp score` (every metric, tile by tile) on {meta['source']} scenes fused by hcs, "
             f"{meta['machine']}, {meta['date']}; peak RSS of the score process (Python and torch "
             "included).", "",
             "| pan pixels | bands | peak RSS (MB) | time (s) | throughput (Mpx/s) | HQNR |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['size']}² | {r['bands']} | {r['peak_rss_mb']} | {r['seconds']} | {r['mpx_per_s']} | {r['hqnr']} |"
              for r in rows]
    lines += ["", "Command: " + " ".join([Path(sys.executable).name, "benchmarks/score_memory.py", *sys.argv[1:]])]
    (args.out / "score_memory.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
