"""What `--adapt` does before its first step, and what overlapping it could save.

    .venv/bin/python benchmarks/adapt_setup.py [--scene /tmp/pansharp-bench/scene1024] [--repeats 3]
        [--out benchmarks/results]

Issue 20's lever "the SRF/MTF estimation and tile reading overlapped with training". Each repeat
is a fresh Python process (so every first-use cost is paid, as a user's command pays it) that
times, on the scene's pair (``ms.tif`` + ``pan.tif``, made by ``benchmarks/infer_scale.py``; any
pair works): importing torch and pansharp, pairing, then each part of ``learn.adapt.adapt``
before its first step: the MTF estimate (``mtf_for_pair``), the scene's level, the tiles, the SRF
regression, the network's start, and the first ``torch.optim.Adam`` (which imports
``torch._dynamo``); then the whole ``adapt`` of one step, once as it is and once with
``torch._dynamo`` imported in a thread meanwhile (the one overlap that needs no result of the
others: the first step needs the MTF, the SRF and the tiles). Results: OUT/adapt_setup.md and
.jsonl, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import cpu, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

PARTS = r'''
import json, sys, time
t = time.perf_counter()
import torch
out = {"import torch": time.perf_counter() - t}
t = time.perf_counter()
from pansharp_cli.io.pairing import scene_level
from pansharp_cli.physics.registration import pair_registered
from pansharp_cli.learn import adapt, tiles as tiles_mod
from pansharp_cli.physics import spectral
from pansharp_cli.physics.kernels import MTFSettings
from pansharp_cli.physics.mtf_estimate import mtf_for_pair
out["import pansharp"] = time.perf_counter() - t

def timed(name, fn):
    t = time.perf_counter()
    value = fn()
    out[name] = time.perf_counter() - t
    return value

pair = timed("pairing", lambda: pair_registered(sys.argv[1] + "/ms.tif", sys.argv[1] + "/pan.tif"))
opts = adapt.AdaptOptions(steps=1)
mtf = timed("MTF estimate", lambda: mtf_for_pair(MTFSettings(estimate=True), pair))
side = tiles_mod.tile_side(pair, opts.tile)
net, _, input_level, _ = timed("network's start", lambda: adapt._initial_model(opts, pair.bands, pair.ratio, side))
level = timed("scene level", lambda: scene_level(pair))
tiles = timed("tiles", lambda: tiles_mod.sample_tiles(pair, input_level / level, side, opts.tiles, opts.seed))
timed("SRF", lambda: spectral.srf_for_tiles(opts.srf, pair.bands, tiles, mtf, None))
timed("first Adam (imports torch._dynamo)", lambda: torch.optim.Adam(net.parameters(), lr=1e-3))
print(json.dumps(out))
'''

WHOLE = r'''
import importlib, json, sys, threading, time
import torch
from pansharp_cli.physics.registration import pair_registered
from pansharp_cli.learn import adapt
from pansharp_cli.physics.kernels import MTFSettings
t = time.perf_counter()
if sys.argv[2] == "overlapped":
    threading.Thread(target=importlib.import_module, args=("torch._dynamo",), daemon=True).start()
pair = pair_registered(sys.argv[1] + "/ms.tif", sys.argv[1] + "/pan.tif")
_, _, report = adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(steps=1))
whole = time.perf_counter() - t
print(json.dumps({"pairing + adapt, 1 step": whole, "the step": report.seconds}))
'''


def child(code: str, *args: str) -> dict:
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        sys.exit(f"failed: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, default=Path("/tmp/pansharp-bench/scene1024"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    if not (args.scene / "pan.tif").is_file():
        sys.exit(f"{args.scene}/pan.tif not found: make it with benchmarks/infer_scale.py --sizes 1024")
    runs = {"parts": [], "as it is": [], "overlapped": []}
    for _ in range(args.repeats):
        runs["parts"].append(child(PARTS, str(args.scene)))
        for how in ("as it is", "overlapped"):
            runs[how].append(child(WHOLE, str(args.scene), "overlapped" if how == "overlapped" else "plain"))
    median = {how: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for how, rs in runs.items()}
    rec = {"scene": str(args.scene), "cpu": cpu(), "repeats": args.repeats, "date": time.strftime("%Y-%m-%d"),
           "median_seconds": median, "runs": runs}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "adapt_setup.jsonl").write_text(json.dumps(stamped(rec)) + "\n")
    lines = [f"# `--adapt` before its first step ({rec['date']}, {rec['cpu']})", "",
             f"Made by `python benchmarks/adapt_setup.py --scene {args.scene} --repeats {args.repeats}` (its "
             "docstring: what is timed); medians of fresh processes, seconds.", "", "| part | s |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in median["parts"].items()]
    lines += ["", "| whole (pairing + `adapt` of one step) | s | of which the step |", "|---|---|---|"]
    lines += [f"| {how} | {median[how]['pairing + adapt, 1 step']:.3f} | {median[how]['the step']:.3f} |"
              for how in ("as it is", "overlapped")]
    (args.out / "adapt_setup.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
