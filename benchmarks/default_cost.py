"""What `pansharp infer scene.tif -o out.tif` costs on each real pair of ../shared/data (issue 33):
the default on a real pair learns a correction of MTF-GLP-HPM for 300 steps on the scene.

    .venv/bin/python benchmarks/default_cost.py [--work /tmp/pansharp-default-cost] [--out benchmarks/results]

Each real pair at full resolution (its own files, as delivered), `pansharp infer MS --pan PAN -o
OUT --json --device cpu` in a fresh process with no method option (the default), then `--fast`
(the same without learning: MTF-GLP-HPM alone). Time: the whole process; beside it the learning
alone (the report's adaptation seconds) and the pan's size. Results: OUT/default_cost.{jsonl,md},
with the commit, the CPU and the command.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import commit, cpu, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
REAL = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")
PANSHARP = [sys.executable, "-m", "pansharp_cli.cli"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-default-cost"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene in REAL:
        src = SHARED / scene
        if not (src / "ms.tif").is_file():
            print(f"skipped {scene}: {src} not found")
            continue
        for label, extra in (("default", []), ("--fast", ["--fast"])):
            out = args.work / f"{scene}-{label.strip('-')}.tif"
            cmd = ["infer", str(src / "ms.tif"), "--pan", str(src / "pan.tif"), "-o", str(out), "--json",
                   "--device", "cpu", "--overwrite", *extra]
            print("$ pansharp " + " ".join(cmd), flush=True)
            t = time.perf_counter()
            res = subprocess.run([*PANSHARP, *cmd], capture_output=True, text=True, cwd=ROOT)
            seconds = time.perf_counter() - t
            if res.returncode != 0:
                sys.exit(f"failed: {res.stderr[-3000:]}")
            rep = json.loads(res.stdout)
            adapted = rep.get("adapted") or {}
            rows.append({"scene": scene, "run": label, "pan": rep["shape"][1:], "bands": rep["shape"][0],
                         "seconds": round(seconds, 1), "learning_seconds": round(adapted["seconds"], 1) if adapted
                         else None, "steps": adapted.get("steps")})
            print(f"  {rows[-1]}", flush=True)
    machine, at = cpu(), commit()
    command = "python benchmarks/default_cost.py " + " ".join(sys.argv[1:])
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "default_cost.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped({**r, "cpu": machine, "commit": at, "date": date.today().isoformat(),
                                        "command": command})) + "\n")
    lines = [f"# What infer's default costs on the real pairs ({date.today().isoformat()}, {machine}, commit {at})", "",
             f"Command: `{command.strip()}`. Time: the whole `infer` process, CPU only; learning: the adaptation "
             "alone (300 steps on the mtf-glp-hpm base); `--fast`: MTF-GLP-HPM alone.", "",
             "| scene | pan (rows × cols) | bands | run | time (s) | learning (s) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['pan'][0]} × {r['pan'][1]} | {r['bands']} | {r['run']} | {r['seconds']} | "
                     f"{r['learning_seconds'] if r['learning_seconds'] is not None else ''} |")
    (args.out / "default_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
