"""How long `--adapt` learns, and what it costs in quality, on every real scene of ../shared/data.

    .venv/bin/python benchmarks/adapt_speed.py [--scenes osman-urban,grip-wv2-8band,landsat89-dn,
        landsat8-reflectance] [--configs 'LABEL=INFER ARGS' 'LABEL:{"steps": 150, ...}' ...]
        [--full grip-wv2-8band] [--profile STEPS] [--work /tmp/pansharp-speed]
        [--baseline LABEL] [--out benchmarks/results] [--name adapt_speed]

The protocol of benchmarks/physics_eval.py (degradation blur ≠ learning blur): each real pair is
degraded by `pansharp prepare --mode reduced` with its sensor's MTF (WV2 for the WorldView-2
pair, the toolboxes' generic gains otherwise), and `--adapt` fuses the reduced pair under its
own estimate of the blur, never told the degradation. A configuration is a label and either extra
`infer` arguments (`LABEL=--adapt-steps 150`) or, for the levers that have no option,
`learn.adapt.AdaptOptions` fields as JSON (`LABEL:{"steps": 150, "schedule": "cosine"}`: the
adaptation runs in this process, then `infer --model` fuses with its weights). For each it prints the adaptation's wall time (learning only, from `infer
--json`), the whole command's time, the steps, ERGAS and SAM against the reference, and both
relative to a 1,000-step run: with `--baseline LABEL` that configuration's row of the same scene in
this run (the same code and machine), else the "--adapt (its own estimate)" row of
benchmarks/results/physics_eval.jsonl, made by the same protocol (its CPU and date are recorded there).

`--full SCENE` also times `infer --adapt` (its 1,000 steps) on the full-resolution scene (the
issue's 1k² case: grip-wv2-8band's pan is 1280²), learning and fusing, with no reference.

`--profile N` instead runs N adaptation steps in this process on the first scene's reduced pair
and prints where a step's time goes (torch.profiler, CPU), to say what bounds the speed.

Every command is printed; finished outputs are reused (delete --work to start over).
Results: OUT/NAME.jsonl and OUT/NAME.md, with the CPU model and ISA and the thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DEGRADE, SHARED, adapt_library, cpu, reduced_pair, run, score_files, stamped  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REAL = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")
BASELINE = ROOT / "benchmarks" / "results" / "physics_eval.jsonl"
BASELINE_METHOD = "--adapt (its own estimate)"
DEFAULT_CONFIGS = ("default=",)


def baseline() -> dict[str, dict]:
    """Today's 1,000-step `--adapt` per scene, from physics_eval's recorded results."""
    if not BASELINE.is_file():
        return {}
    rows = [json.loads(x) for x in BASELINE.read_text().splitlines() if x.strip()]
    return {r["scene"]: r for r in rows if r["method"] == BASELINE_METHOD}


def adapt_once(tile: Path, out: Path, margs: list[str]) -> dict:
    """``infer --adapt`` one reduced tile unless done; what it said (steps, learning seconds)."""
    meta = out.with_suffix(".json")
    if out.is_file() and meta.is_file():
        return json.loads(meta.read_text())
    stdout, _, secs = run(["infer", str(tile), "-o", str(out), "--overwrite", "-q", "--json", "--device", "cpu",
                           "--adapt", "--seed", "0", *margs], measure=True)
    rep = json.loads(stdout)
    a = rep.get("adapted") or {}
    info = {"seconds": round(secs, 1), "adapt_seconds": round(a.get("seconds", float("nan")), 1),
            "steps": a.get("steps"), "tiles": a.get("tiles"), "tile": a.get("tile")}
    meta.write_text(json.dumps(info))
    return info


def full_scene(name: str, work: Path) -> dict:
    """The default ``infer --adapt`` on a whole real scene: learning and total seconds."""
    src = SHARED / name
    out = work / name / "full-default.tif"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = out.with_suffix(".json")
    if not (out.is_file() and meta.is_file()):
        stdout, _, secs = run(["infer", str(src / "ms.tif"), "--pan", str(src / "pan.tif"), "-o", str(out),
                               "--overwrite", "-q", "--json", "--device", "cpu", "--adapt"], measure=True)
        rep = json.loads(stdout)
        meta.write_text(json.dumps({"seconds": round(secs, 1), "adapt_seconds": round(rep["adapted"]["seconds"], 1),
                                    "steps": rep["adapted"]["steps"], "shape": rep["shape"]}))
    return {"scene": name, "config": "default --adapt, full resolution", **json.loads(meta.read_text()),
            "cpu": cpu(), "date": time.strftime("%Y-%m-%d")}


def parse_config(config: str) -> tuple[str, bool, str]:
    """``LABEL=INFER ARGS`` or ``LABEL:{JSON}`` (whichever separator comes first): the label, whether
    the configuration is library fields, and the rest."""
    library = ":" in config and ("=" not in config or config.index(":") < config.index("="))
    label, _, extra = config.partition(":" if library else "=")
    return label, library, extra


def measure(args) -> list[dict]:
    base = {} if args.baseline else baseline()
    labels = [parse_config(c)[0] for c in args.configs]
    if args.baseline and args.baseline not in labels:
        sys.exit(f"--baseline {args.baseline!r} is not one of the --configs' labels ({', '.join(labels)})")
    rows = []
    for name in args.scenes.split(","):
        first = len(rows)
        red, bands = reduced_pair(name, Path(args.work))
        key = next(iter(json.loads((red / "manifest.json").read_text())["tiles"]))
        for config in args.configs:
            label, library, extra = parse_config(config)
            margs = json.loads(extra) if library else extra.split()
            safe = "".join(c if c.isalnum() else "_" for c in label)
            out = Path(args.work) / name / f"{safe}.tif"
            info = adapt_library(red / key, out, margs) if library else adapt_once(red / key, out, margs)
            rec = score_files([out], red)[0]
            b = base.get(name, {})
            row = {"scene": name, "bands": bands, "config": label, "args": margs, **info,
                   "ergas": rec["ergas"], "sam": rec["sam"], "psnr": rec["psnr"],
                   "ergas_vs_1000": rec["ergas"] / b["ergas"] - 1 if b else None,
                   "sam_vs_1000": rec["sam"] / b["sam"] - 1 if b else None,
                   "baseline": {k: b.get(k) for k in ("ergas", "sam", "seconds", "cpu", "date")} if b else None,
                   "cpu": cpu(), "threads": os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())),
                   "date": time.strftime("%Y-%m-%d")}
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("scene", "config", "adapt_seconds", "seconds", "steps", "ergas",
                                                  "sam", "ergas_vs_1000", "sam_vs_1000")}), flush=True)
        if args.baseline:  # relative to this run's own baseline configuration on the scene
            b = next(r for r in rows[first:] if r["config"] == args.baseline)
            for r in rows[first:]:
                r.update(ergas_vs_1000=r["ergas"] / b["ergas"] - 1, sam_vs_1000=r["sam"] / b["sam"] - 1,
                         baseline={"config": args.baseline, "ergas": b["ergas"], "sam": b["sam"],
                                   "seconds": b["seconds"], "cpu": b["cpu"], "date": b["date"]})
    return rows


def profile(args) -> None:
    """Where the time of an adaptation step goes, on the first scene's reduced pair."""
    import torch
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    from pansharp_cli.physics.registration import pair_registered
    from pansharp_cli.learn import adapt
    from pansharp_cli.physics.kernels import MTFSettings

    name = args.scenes.split(",")[0]
    red, _ = reduced_pair(name, Path(args.work))
    key = next(iter(json.loads((red / "manifest.json").read_text())["tiles"]))
    pair = pair_registered(red / key / "lrms.tif", red / key / "pan.tif")
    opts = adapt.AdaptOptions(steps=5)
    adapt.adapt([pair], MTFSettings(estimate=True), opts)  # warm-up (and the MTF estimate's first run)
    t0 = time.perf_counter()
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        _, _, report = adapt.adapt([pair], MTFSettings(estimate=True), adapt.AdaptOptions(steps=args.profile))
    wall = time.perf_counter() - t0
    print(f"{name}: {args.profile} steps in {report.seconds:.2f} s of learning ({wall:.2f} s with setup), "
          f"{report.seconds / args.profile * 1000:.0f} ms/step on {cpu()}, {torch.get_num_threads()} threads")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))


def write(rows: list[dict], out: Path, name: str, full: list[dict], baseline_config: str = "") -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.jsonl").write_text("".join(json.dumps(stamped(r)) + "\n" for r in rows + full))
    rec = stamped({})
    lines = [f"# `--adapt` speed and quality ({rows[0]['date']}, {rows[0]['cpu']}, {rows[0]['threads']} threads)", "",
             f"Made by `{rec['command']}` (its docstring: the protocol; commit {rec['commit']}"
             f"{'-dirty' if rec['dirty'] else ''}). Learning: the adaptation's "
             "own time; total: the whole `infer --adapt` command (reading, MTF estimate, learning, fusing). "
             "ERGAS / SAM against the reference at reduced resolution, degradation blur ≠ learning blur; "
             "vs 1,000: relative to " + (f"this run's `{baseline_config}` row of the scene." if baseline_config else
                                           "the 1,000-step run of benchmarks/results/physics_eval.jsonl."), "",
             "| scene | config | learning s | total s | steps | ERGAS | SAM° | ERGAS vs 1,000 | SAM vs 1,000 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rel = (lambda v: "n/a" if v is None else f"{100 * v:+.1f} %")
        lines.append(f"| {r['scene']} | {r['config']} | {r['adapt_seconds']} | {r['seconds']} | {r['steps']} | "
                     f"{r['ergas']:.3f} | {r['sam']:.3f} | {rel(r['ergas_vs_1000'])} | {rel(r['sam_vs_1000'])} |")
    for f in full:
        lines += ["", f"Full resolution, {f['scene']} ({'x'.join(map(str, f['shape']))}): `infer --adapt` "
                  f"learnt {f['steps']} steps in {f['adapt_seconds']} s; the whole command took {f['seconds']} s."]
    base = {r["scene"]: r["baseline"] for r in rows if r["baseline"]}
    if base:
        lines += ["", "The 1,000-step baseline: " + "; ".join(
            f"{s} {b['ergas']:.3f} / {b['sam']:.3f}° in {b['seconds']} s ({b['cpu']}, {b['date']})" for s, b in base.items())]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / name}.jsonl and .md")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default=",".join(REAL))
    ap.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS),
                    help="LABEL=EXTRA INFER ARGUMENTS (e.g. 'steps 200=--adapt-steps 200')")
    ap.add_argument("--full", default="", help="also time the default --adapt on these whole scenes")
    ap.add_argument("--profile", type=int, default=0, help="profile this many steps instead of measuring")
    ap.add_argument("--work", default="/tmp/pansharp-speed")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--name", default="adapt_speed")
    ap.add_argument("--baseline", default="", help="the configuration (label) the others are compared with, per scene")
    args = ap.parse_args()
    if not SHARED.is_dir():
        sys.exit(f"{SHARED} not found: the benchmark runs on the shared data")
    if args.profile:
        profile(args)
        return
    full = [full_scene(s, Path(args.work)) for s in args.full.split(",") if s]
    for f in full:
        print(json.dumps(f), flush=True)
    write(measure(args), args.out, args.name, full, args.baseline)


if __name__ == "__main__":
    main()
