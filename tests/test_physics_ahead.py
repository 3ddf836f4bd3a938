"""Tests of pansharp_cli.physics.ahead: a scene's checks and estimates worked out in a forked child
while the run imports torch, changing no result and no error."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rasterio

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the look-ahead forks on Linux only")

RUN = r'''
import json, sys
from pansharp_cli.pipelines.infer.request import InferRequest, look_ahead, run_infer
from pansharp_cli.physics import ahead, bandcheck, mtf_estimate
req = InferRequest(scene=sys.argv[1], pan=sys.argv[2], output=sys.argv[3], method="brovey", threads=2)
started = look_ahead(req)
import pansharp_cli.methods.fusers  # torch, while the child works
collected = ahead.collect()
computed = []
for mod, name in ((mtf_estimate, "estimate"), (bandcheck, "band_stats")):
    f = getattr(mod, name)
    setattr(mod, name, lambda *a, _f=f, _n=name, **k: computed.append(_n) or _f(*a, **k))
try:
    run_infer(req)
    error = None
except Exception as e:
    error = f"{type(e).__name__}: {e}"
print(json.dumps({"started": started, "collected": collected, "computed": computed, "error": error}))
'''


def _run(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-c", RUN, *map(str, args)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_the_checks_and_the_request_import_no_torch():
    """What the child runs, and what the CLI builds before it forks, load without torch (else
    there would be no import to overlap, and :func:`ahead.possible` would refuse)."""
    code = ("import sys; import pansharp_cli.cli.infer, pansharp_cli.physics.ahead, pansharp_cli.physics.bandcheck, "
            "pansharp_cli.physics.mtf_estimate, pansharp_cli.physics.registration, pansharp_cli.io.layouts; "
            "from pansharp_cli.pipelines.infer import InferRequest, look_ahead; "
            "from pansharp_cli.physics import ahead; print('torch' in sys.modules, ahead.possible(2), ahead.possible(1))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True", "False"]


def _mirrored(src: Path, dst: Path, side: int) -> Path:
    """``src`` mirror-extended to ``side`` pixels (its georeferencing kept), written to ``dst``."""
    with rasterio.open(src) as ds:
        a, profile = ds.read(), ds.profile
    a = np.pad(a, ((0, 0), (0, side - a.shape[1]), (0, side - a.shape[2])), mode="symmetric")
    profile.update(width=side, height=side, tiled=True, blockxsize=256, blockysize=256)
    with rasterio.open(dst, "w", **profile) as out:
        out.write(a)
    return dst


def test_the_pipeline_finds_what_the_child_found_and_fuses_the_same(shared_data, tmp_path):
    """On a real pair, mirror-extended to 2304² pan pixels so that the sample is 16 windows and the
    georeferencing check reads 4 of them (a smaller scene is one window, whose check also makes the
    MTF estimate): the child's pairing, georeferencing check, band check and MTF estimate reach the
    run's caches (it computes none of them again), and the output equals a run without the
    look-ahead (this process has torch loaded: no child) but for float rounding."""
    from pansharp_cli.pipelines.infer import InferRequest, look_ahead, run_infer

    src = shared_data / "osman-urban"
    ms, pan = _mirrored(src / "ms.tif", tmp_path / "ms.tif", 576), _mirrored(src / "pan.tif", tmp_path / "pan.tif", 2304)
    got = _run(ms, pan, tmp_path / "ahead.tif")
    assert got["started"] and got["error"] is None
    assert got["collected"] >= 3 and got["computed"] == []  # the phase check, the estimate, the band stats
    req = InferRequest(scene=ms, pan=pan, output=tmp_path / "alone.tif", method="brovey")
    assert not look_ahead(req)  # torch is loaded here
    run_infer(req)
    with rasterio.open(tmp_path / "ahead.tif") as a, rasterio.open(tmp_path / "alone.tif") as b:
        x, y = a.read().astype(np.int64), b.read().astype(np.int64)
        gains_a = json.loads(a.tags()["PANSHARP_MTF"])["gains"]
        gains_b = json.loads(b.tags()["PANSHARP_MTF"])["gains"]
    assert np.abs(x - y).max() <= 1 and (x != y).mean() < 1e-3
    assert np.allclose(gains_a, gains_b, rtol=1e-5)


def test_a_child_that_fails_changes_no_error(pair, tmp_path):
    """A scene the pipeline refuses: the child's failure is silent, the run raises its own error."""
    bad = tmp_path / "not-a-raster.tif"
    bad.write_text("no raster here")
    from pansharp_cli.pipelines.infer import InferRequest, run_infer

    got = _run(bad, pair[1], tmp_path / "o.tif")
    assert got["started"] and got["collected"] == 0
    with pytest.raises(Exception) as alone:
        run_infer(InferRequest(scene=bad, pan=pair[1], output=tmp_path / "o.tif", method="mtf-glp-hpm"))
    assert got["error"] == f"{type(alone.value).__name__}: {alone.value}" and str(bad) in got["error"]
    assert not (tmp_path / "o.tif").exists()


def test_the_child_goes_with_its_parent(shared_data):
    """A parent that exits before collecting (killed, or refused after the fork) leaves no child working:
    it is gone within a second, where its work on this pair (no georeferencing: the phase search
    over the whole scene, one thread) takes longer."""
    d = shared_data / "grip-wv2-8band"
    code = ("import os, sys; from pathlib import Path; from pansharp_cli.physics import ahead; "
            "from pansharp_cli.physics.kernels import MTFSettings; "
            f"assert ahead.start(Path({str(d / 'ms.tif')!r}), Path({str(d / 'pan.tif')!r}), MTFSettings(), 2); "
            "print(ahead._PENDING[0][0], flush=True); os._exit(0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    pid = int(r.stdout.strip())
    deadline = time.monotonic() + 1
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/status") as f:
                if "State:\tZ" in f.read():
                    break  # dead, waiting for init to reap it
        except FileNotFoundError:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, 9)
        pytest.fail(f"the look-ahead's child {pid} outlived its parent by a second")
