"""Which memory layout the network's convolutions should use on this CPU, learning and fusing.

    .venv/bin/python benchmarks/layouts.py [--sizes 128,256] [--repeats 6] [--out benchmarks/results]

Measures, in NCHW and channels-last, with the process's threads: a 3×3 32→32 convolution's
forward (GFLOP/s, best of 7) at 128², 256², 384² and 1024², its forward + backward at the training
sizes, and PanNet's learning step as the objectives run it (two passes with gradients, then
Adam), interleaved, median of `--repeats` rounds of 3 steps. This is the measurement behind
`learn.precision.training_layout`. Results: OUT/layouts.jsonl and .md, with the CPU model and ISA.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import cpu, stamped  # noqa: E402

from pansharp_cli.learn import nets  # noqa: E402
from pansharp_cli.learn.nets import PanNet, PanNetConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORMATS = {"nchw": torch.contiguous_format, "channels_last": torch.channels_last}
CONV_FLOP = 2 * 9 * 32 * 32  # per pixel, a 3×3 32→32 convolution's forward


def best(f, n: int = 7) -> float:
    f()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts)


def conv_rates(sizes: tuple[int, ...], train_sizes: tuple[int, ...]) -> list[dict]:
    conv = torch.nn.Conv2d(32, 32, 3, padding=1)
    rows = []
    with torch.no_grad():
        for s in sizes:
            for name, f in FORMATS.items():
                x = torch.rand(1, 32, s, s).contiguous(memory_format=f)
                rows.append({"measure": "conv forward", "size": s, "layout": name,
                             "gflop_s": round(CONV_FLOP * s * s / best(lambda: conv(x)) / 1e9, 1)})
    for s in train_sizes:
        for name, f in FORMATS.items():
            x = torch.rand(1, 32, s, s).contiguous(memory_format=f).requires_grad_()
            secs = best(lambda: conv(x).sum().backward())
            rows.append({"measure": "conv forward + backward", "size": s, "layout": name,
                         "gflop_s": round(3 * CONV_FLOP * s * s / secs / 1e9, 1)})
    return rows


def step_times(size: int, repeats: int) -> dict[str, float]:
    """Median seconds of one learning step of PanNet at ``size``² in each layout."""
    torch.manual_seed(0)
    net = PanNet(PanNetConfig(bands=4, highpass=nets.highpass_size(size)))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    ms, pan = torch.rand(1, 4, size // 4, size // 4), torch.rand(1, 1, size, size)
    trunk = PanNet._trunk
    res: dict[str, list[float]] = {k: [] for k in FORMATS}
    try:
        for rep in range(repeats + 1):
            for name, f in FORMATS.items():
                PanNet._trunk = lambda self, z, f=f: self._convs(z.contiguous(memory_format=f))
                t = time.perf_counter()
                for _ in range(3):
                    opt.zero_grad()
                    (net(ms, pan).square().mean() + net(ms, pan).abs().mean()).backward()
                    opt.step()
                if rep:
                    res[name].append((time.perf_counter() - t) / 3)
    finally:
        PanNet._trunk = trunk
    return {k: statistics.median(v) for k, v in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="128,256", help="training tile sizes")
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    train = tuple(map(int, args.sizes.split(",")))
    rows = conv_rates((128, 256, 384, 1024), train)
    for s in train:
        for name, secs in step_times(s, args.repeats).items():
            rows.append({"measure": "PanNet learning step (2 passes + Adam)", "size": s, "layout": name,
                         "ms": round(secs * 1000, 1)})
    meta = {"cpu": cpu(), "capability": torch.backends.cpu.get_cpu_capability(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "date": time.strftime("%Y-%m-%d")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "layouts.jsonl").write_text("".join(json.dumps(stamped(r | meta)) + "\n" for r in rows))
    lines = [f"Memory layouts on {meta['cpu']} (torch's CPU capability {meta['capability']}), {meta['threads']} threads, "
             f"torch {meta['torch']}, {meta['date']}.", "", "| measure | size | NCHW | channels-last |", "|---|---|---|---|"]
    keys = sorted({(r["measure"], r["size"]) for r in rows}, key=lambda k: ([r["measure"] for r in rows].index(k[0]), k[1]))
    for m, s in keys:
        v = {r["layout"]: r.get("gflop_s", r.get("ms")) for r in rows if r["measure"] == m and r["size"] == s}
        unit = " GFLOP/s" if "conv" in m else " ms"
        lines.append(f"| {m} | {s}² | {v['nchw']}{unit} | {v['channels_last']}{unit} |")
    lines += ["", "Command: python benchmarks/layouts.py " + " ".join(sys.argv[1:])]
    (args.out / "layouts.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
