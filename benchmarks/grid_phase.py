"""Where each real pair's MS grid sits on its pan: the phase estimated with the blur (issue 32).

    .venv/bin/python benchmarks/grid_phase.py [--out benchmarks/results]

For every real pair of ../shared/data, read two ways: by its georeferencing (`--align geo`, where
it has one; the MS is then resampled onto the pan's center grid, so a registered pair should find
a phase near (0, 0)) and by its pixel grids alone (`--align pixels`, the file's own grid, as a pair
delivered without georeferencing is read). For each it records `physics.mtf_estimate.estimate` at
the center phase (pansharp's assumption before issue 32) and with the phase searched: the phase
(pan pixels, where MS pixel (0, 0) is centred), the relative Nyquist gain and σ, the fit's
relative residual, and the seconds the search took; and what `pair_registered` now decides with
`--ms-phase auto` (its note). The CPU is recorded. Results: OUT/grid_phase.jsonl and OUT/grid_phase.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import commit, cpu, stamped  # noqa: E402

from pansharp_cli.errors import PansharpError  # noqa: E402
from pansharp_cli.io.pairing import pair_scene  # noqa: E402
from pansharp_cli.physics.registration import pair_registered  # noqa: E402
from pansharp_cli.physics import mtf_estimate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
PAIRS = ("osman-urban", "grip-wv2-8band", "landsat89-dn", "landsat8-reflectance")


def measure(name: str, align: str) -> dict | None:
    ms, pan = DATA / name / "ms.tif", DATA / name / "pan.tif"
    try:
        # read on the file's own grid (pixels) or on the center grid by its georeferencing (geo)
        raw = pair_scene(ms, pan, align=align, **({"ms_phase": "center"} if align == "pixels" else {}))
    except PansharpError as e:
        return {"scene": name, "align": align, "refused": str(e)}
    if align == "geo" and not raw.georeferenced:
        return None  # the same reading as --align pixels
    windows = mtf_estimate.sample_windows(raw)
    at_center = mtf_estimate.estimate(windows, raw.ratio)
    t = time.perf_counter()
    found = mtf_estimate.estimate(windows, raw.ratio, None)
    secs = time.perf_counter() - t
    decided = pair_registered(ms, pan, align=align)
    return {"scene": name, "align": align, "georeferenced": raw.georeferenced, "ratio": raw.ratio,
            "bands": raw.bands,
            "center": {"sigma": at_center.sigma, "gain": at_center.ms_gain, "residual": at_center.residual,
                       "fallback": at_center.fallback},
            "searched": {"phase": list(found.phase), "sigma": found.sigma, "gain": found.ms_gain,
                         "residual": found.residual, "fallback": found.fallback, "seconds": round(secs, 2)},
            "placed_at": list(decided.ms_phase), "notes": [n for n in decided.notes if "phase" in n]}


def fmt(v, spec=".3f") -> str:
    return "–" if v is None else format(v, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    rows = [r for name in PAIRS for align in ("geo", "pixels") if (r := measure(name, align)) is not None]
    machine, at = cpu(), commit()
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "grid_phase.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(stamped({**r, "cpu": machine, "commit": at, "date": date.today().isoformat()})) + "\n")
    lines = [f"# Where the MS grid sits: the phase estimated with the blur ({date.today().isoformat()})", "",
             f"CPU: {machine}, commit {at}. Command: `python benchmarks/grid_phase.py`. Phase: where MS pixel (0, 0) is centred, "
             "pan pixels (row, column); `geo`: the MS read by its georeferencing, resampled onto the pan's center "
             "grid (a registered pair finds about (0, 0)); `pixels`: the file's own grid, as a pair without "
             "georeferencing is read. Residual: the fit's unexplained share of the degraded pan's variance.", "",
             "| scene | read | at the center phase: σ / residual | searched: phase | σ / gain | residual | s | "
             "placed at (auto) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "refused" in r:
            lines.append(f"| {r['scene']} | {r['align']} | refused: {r['refused'].split(': ', 1)[-1]} | | | | | |")
            continue
        c, s = r["center"], r["searched"]
        lines.append(f"| {r['scene']} | {r['align']} | {fmt(c['sigma'])} / {fmt(c['residual'], '.4f')}"
                     f"{' (' + c['fallback'] + ')' if c['fallback'] else ''} | "
                     f"({s['phase'][0]:.2f}, {s['phase'][1]:.2f}) | {fmt(s['sigma'])} / {fmt(s['gain'])} | "
                     f"{fmt(s['residual'], '.4f')} | {s['seconds']} | "
                     f"({r['placed_at'][0]:.2f}, {r['placed_at'][1]:.2f}) |")
    (args.out / "grid_phase.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
