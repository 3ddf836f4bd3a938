"""Does a plateau of the held-out tiles' loss stop `--adapt` early without a loss of quality?

    .venv/bin/python benchmarks/early_stop.py [--keys 2] [--holdout 4] [--patience 2]
        [--starts scratch,shipped] [--work /tmp/pansharp-stop] [--out benchmarks/results]

Issue 20's lever "early stopping on the loss of held-out tiles of the scene"
(``AdaptOptions.holdout``: ``learn.adapt.split_holdout`` keeps tiles that share no pixel with the
learning ones; their loss, GDD + EI + the band prior under the same EI draws each time, is taken
every ``HOLDOUT_EVERY`` steps; the learning stops when ``patience`` of them in a row are not 1 %
under the best).

Where it can be judged: it needs a scene with a reference *and* room for held-out tiles. The
real pairs of ../shared/data at reduced resolution hold 2–8 windows of 128 px (osman-urban's
200² reduced pan: 2), too few to hold any out; so this runs on the SpaceNet-4 test tiles of the
paper's split, whole (900² pan, 85 windows of 128 px), simulated by `pansharp prepare` with
WorldView-2's MTF (the degradation; `--adapt` learns under its own estimate, never told it).
For each tile and start (``scratch``; ``shipped``: what `--adapt` starts from for 4 bands ×4, the
default model, trained on the other SpaceNet-4 tiles, so at home here), it runs the default
1,000 steps, 150 steps, and the held-out rule with at most 1,000 steps, and scores ERGAS and SAM
against the reference.

Finished runs are reused (delete --work to start over). Results: OUT/early_stop.jsonl and
OUT/early_stop.md, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import SHARED, adapt_library, cpu, score_files, spacenet_tiles, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--keys", type=int, default=2, help="how many of the 5 test tiles")
    ap.add_argument("--holdout", type=int, default=4)
    ap.add_argument("--patience", type=int, default=2)
    ap.add_argument("--starts", default="scratch,shipped")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pansharp-stop"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    from pansharp_cli.learn.checkpoint import read_metadata

    if not SHARED.is_dir():
        sys.exit(f"{SHARED} not found: the benchmark runs on the shared data")
    folder = args.work / "tiles"
    keys = spacenet_tiles(folder, 0)  # whole tiles
    rule = {"holdout": args.holdout, "patience": args.patience}
    configs = [("1000 steps", {"steps": 1000}), ("150 steps", {"steps": 150}),
               (f"held-out rule ({args.holdout} tiles, patience {args.patience}), at most 1000", {"steps": 1000, **rule})]
    rows = []
    for key in keys[: args.keys]:
        for start in args.starts.split(","):
            ref = None
            for label, fields in configs:
                fields = fields | ({"init": "scratch"} if start == "scratch" else {})
                tag = "_".join(f"{k}{v}" for k, v in fields.items() if k != "init")
                out = args.work / key / f"{start}_{tag}.tif"
                out.parent.mkdir(parents=True, exist_ok=True)
                info = adapt_library(folder / key, out, fields)
                rec = score_files([out], folder)[0]
                report = read_metadata(out.with_suffix(".safetensors"))["adapt"]["report"]  # the weights' metadata
                ref = ref or rec
                row = {**info, "key": key, "start": start, "config": label, "options": fields,
                       "stopped_by": report["stopped_by"], "held": report["held"], "init": report["init"],
                       "ergas": rec["ergas"], "sam": rec["sam"], "ergas_vs_1000": rec["ergas"] / ref["ergas"] - 1,
                       "sam_vs_1000": rec["sam"] / ref["sam"] - 1, "cpu": cpu(),
                       "threads": os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())), "date": time.strftime("%Y-%m-%d")}
                rows.append(row)
                print(json.dumps({k: row[k] for k in ("key", "start", "config", "steps", "adapt_seconds", "stopped_by",
                                                      "ergas", "sam", "ergas_vs_1000", "sam_vs_1000")}), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "early_stop.jsonl").write_text("".join(json.dumps(stamped(r)) + "\n" for r in rows))
    lines = [f"# Early stopping on held-out tiles ({rows[0]['date']}, {rows[0]['cpu']}, {rows[0]['threads']} threads)", "",
             "Made by `" + shlex.join(["python", "benchmarks/early_stop.py", *sys.argv[1:]]) + "` (its docstring: the "
             "protocol). SpaceNet-4 test tiles whole (900² pan), degraded with WV2's MTF; vs 1,000: relative to "
             "1,000 steps from the same start.", "",
             "| tile | start | run | steps | stopped by | learning s | ERGAS | SAM° | ERGAS vs 1,000 | SAM vs 1,000 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['key']} | {r['start']} | {r['config']} | {r['steps']} | {r['stopped_by']} | "
                     f"{r['adapt_seconds']} | {r['ergas']:.3f} | {r['sam']:.3f} | {100 * r['ergas_vs_1000']:+.1f} % | "
                     f"{100 * r['sam_vs_1000']:+.1f} % |")
    lines += ["", "Held-out losses (every 50 steps, from step 0) of the rule's runs:"]
    lines += [f"- {r['key']}, {r['start']}: " + ", ".join(f"{v:.4g}" for v in r["held"]) for r in rows if r["held"]]
    lines += ["", "Starts: " + "; ".join(sorted({f"{r['start']} = {r['init']}" for r in rows}))]
    (args.out / "early_stop.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
