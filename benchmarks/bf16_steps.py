"""Seconds per `--adapt` learning step in fp32 and in bf16 (the network alone under autocast), by layout.

    .venv/bin/python benchmarks/bf16_steps.py [--scene osman-urban] [--steps 10,3] [--work /tmp/pansharp-speed]
        [--out benchmarks/results]

Runs `learn.adapt.adapt` in this process on the reduced pair of a real scene (made as
benchmarks/adapt_speed.py makes it) for a few steps: fp32 in the layout this CPU learns in
(`learn.precision.training_layout`), then bf16 channels-last (what bf16 learning uses) and bf16
in NCHW (`$PANSHARP_TRAIN_LAYOUT` forces it; not what the tool does), and prints the seconds per
step with the CPU model and ISA. On a CPU without AMX-BF16 or AVX512-BF16 the bf16 arithmetic
is emulated: the figures say what `--precision bf16` would cost there, not what it buys on the
CPUs it is for. Its quality: `python benchmarks/adapt_speed.py --scenes osman-urban,grip-wv2-8band
--configs "150 steps=--adapt-steps 150" 'bf16 network, 150 steps:{"steps": 150, "precision": "bf16"}'
--name bf16_learning` (results/bf16_learning.md).
Results: OUT/bf16_steps.jsonl and OUT/bf16_steps.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import cpu, reduced_pair, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="osman-urban")
    ap.add_argument("--steps", default="10,3", help="steps of fp32, of bf16")
    ap.add_argument("--work", default="/tmp/pansharp-speed")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    import torch

    from pansharp_cli.physics.registration import pair_registered
    from pansharp_cli.learn import adapt, precision
    from pansharp_cli.physics.kernels import MTFSettings

    red, _ = reduced_pair(args.scene, Path(args.work))
    key = next(iter(json.loads((red / "manifest.json").read_text())["tiles"]))
    pair = pair_registered(red / key / "lrms.tif", red / key / "pan.tif")
    n32, n16 = map(int, args.steps.split(","))
    adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(steps=2))  # warm-up
    rows = []
    for label, prec, layout, steps in (("fp32", "fp32", None, n32), ("bf16, channels-last", "bf16", None, n16),
                                       ("bf16, NCHW (forced)", "bf16", "nchw", n16)):
        if layout:
            os.environ[precision.LAYOUT_ENV] = layout
        precision.training_layout.cache_clear()
        try:
            _, _, rep = adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(steps=steps, precision=prec))
        finally:
            os.environ.pop(precision.LAYOUT_ENV, None)
            precision.training_layout.cache_clear()
        row = {"config": label, "steps": steps, "seconds_per_step": round(rep.seconds / steps, 3),
               "layout": layout or (precision.training_layout() if prec == "fp32" else "channels_last"),
               "scene": args.scene, "cpu": cpu(), "threads": torch.get_num_threads(), "torch": torch.__version__,
               "date": time.strftime("%Y-%m-%d")}
        rows.append(row)
        print(json.dumps(row), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bf16_steps.jsonl").write_text("".join(json.dumps(stamped(r)) + "\n" for r in rows))
    r0 = rows[0]
    lines = [f"`--adapt` learning steps on {r0['scene']} (reduced, 128-px tiles), {r0['cpu']}, {r0['threads']} threads, "
             f"torch {r0['torch']}, {r0['date']}.", "", "| arithmetic | layout | steps | s / step | vs fp32 |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['config']} | {r['layout']} | {r['steps']} | {r['seconds_per_step']} | "
              f"{r['seconds_per_step'] / r0['seconds_per_step']:.1f}× |" for r in rows]
    lines += ["", "Command: " + " ".join(["python", "benchmarks/bf16_steps.py", *sys.argv[1:]])]
    (args.out / "bf16_steps.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
