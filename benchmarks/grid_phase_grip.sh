#!/usr/bin/env bash
# grip-wv2-8band (no georeferencing) at reduced resolution, fused and scored by the code of one
# checkout: before issue 32 its MS was read as centred on pan pixel 4i, after it is placed at the
# phase estimated from the pair. Wald's protocol with the sensor's MTF (prepare --sensor WV2), every
# method with its own physics (the MTF estimated from the reduced pair), as benchmarks/physics_eval.py.
#
#   benchmarks/grid_phase_grip.sh CHECKOUT WORK      e.g.  benchmarks/grid_phase_grip.sh . /tmp/grip-after
#
# The CHECKOUT's code runs (its folder first on PYTHONPATH) with this repository's .venv.
# Prints one JSON line per fused file (score --tiles --format json).
set -euo pipefail
code=$(cd "$1" && pwd); work=$(mkdir -p "$2" && cd "$2" && pwd)
here=$(cd "$(dirname "$0")/.." && pwd)
data=$here/../shared/data/grip-wv2-8band
ps() { (cd "$code" && PYTHONPATH=$code "$here/.venv/bin/python" -m pansharp_cli.cli "$@"); }  # -m puts the cwd first
mkdir -p "$work"
[ -f "$work/red/manifest.json" ] || ps prepare "$data/ms.tif" "$work/red" --mode reduced --pan "$data/pan.tif" \
    --sensor WV2 --test-fraction 0 --tile-size 100000 -q
tile=$(ls -d "$work"/red/*/ | grep -v '/\.' | head -1)
ps infer "$tile" -o "$work/gs.tif" --method gs --overwrite -q
ps infer "$tile" -o "$work/hcs.tif" --method hcs --overwrite -q
ps infer "$tile" -o "$work/base.tif" --model "$code/models/base-wv2-8band-x4.safetensors" --overwrite -q
ps infer "$tile" -o "$work/adapt150.tif" --adapt --adapt-steps 150 --seed 0 --overwrite -q
ps score "$work/gs.tif" "$work/hcs.tif" "$work/base.tif" "$work/adapt150.tif" --tiles "$work/red" --format json
