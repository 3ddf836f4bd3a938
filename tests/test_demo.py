"""The demo end to end, in its off-line form (synthetic scene). Slow: run with -m slow."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_runs_offline_on_a_synthetic_scene(tmp_path):
    env = dict(os.environ, PANSHARP_DEMO_DATA=str(tmp_path / "absent"))
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "demo.py"), str(tmp_path / "out")],
                         env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "SYNTHETIC" in res.stdout
    assert (tmp_path / "out" / "scene" / "hcs.tif").is_file()
    assert (tmp_path / "out" / "scene_interp_hcs.png").is_file()
    assert (tmp_path / "out" / "scene" / "default.tif").is_file()  # infer's default (mtf-glp-hpm on a real pair)
    assert (tmp_path / "out" / "scene_default.png").is_file()
