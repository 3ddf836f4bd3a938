"""The paper's reproductions (examples/reproduce_*.py) for one step on two tiles: they run to
the end, fill every row of their pages, and resume without retraining what is finished."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from pansharp_cli.experiments.synthetic import write_synthetic_scene

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: object) -> str:
    res = subprocess.run([sys.executable, str(ROOT / "examples" / script), *map(str, args)], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res.stdout


def test_reproduce_pansharpening_one_step_on_two_tiles_and_resume(tmp_path):
    src = tmp_path / "spacenet"
    write_synthetic_scene(src, size=64, seed=1, key="tileA")
    write_synthetic_scene(src, size=64, seed=2, key="tileB")
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["tileA"], "test": ["tileB"]}))
    args = ("--source", src, "--split", split, "--size", 64, "--steps", 1, "--seeds", "0", "--ablations",
            "--work", tmp_path / "work", "--out", tmp_path / "out")
    log = _run("reproduce_pansharpening.py", *args)
    page = (tmp_path / "out" / "pansharpening.md").read_text()
    assert (tmp_path / "out" / "pansharpening.png").stat().st_size > 10_000
    for section in ("## Table 4, noiseless", "## Table 4, noisy", "### structural loss", "### SRF", "### transform range",
                    "## The paper's claims in these runs"):
        assert section in page
    rows = [line for line in page.splitlines() if line.startswith("| ") and not line.startswith("| method")]
    assert len(rows) == 14 + 15 + 10 + 3 + 2
    for row in rows:  # every row filled: its PSNR column (the 7th cell) is a number
        float(row.split("|")[7].split("±")[0])
    assert log.count("$ pansharp train ") == 10 + 11 + 9  # 10 + 11 learned rows; the ablations add 9 new runs
    results = json.loads((tmp_path / "work" / "results.json").read_text())
    pt = next(r for r in results["tables"]["noisy"] if r["label"] == "pan-tilt EI")
    assert np.isfinite(pt["scores"][0]["psnr"]) and np.isfinite(pt["scores"][0]["hqnr"])
    # resume: one run lost its weights after its last checkpoint; nothing else is retrained
    (tmp_path / "work" / "runs" / "noisy" / "gdd-shift-auto-s0" / "model.safetensors").unlink()
    log = _run("reproduce_pansharpening.py", *args)
    trains = [line for line in log.splitlines() if line.startswith("$ pansharp train")]
    assert len(trains) == 1 and "--resume" in trains[0] and "gdd-shift-auto-s0" in trains[0]


def test_reproduce_inpainting_one_epoch_on_a_few_images(tmp_path):
    from skimage.io import imsave

    rng = np.random.default_rng(0)
    (tmp_path / "src").mkdir()
    for i in range(3):
        imsave(tmp_path / "src" / f"img_{i:03d}.png",
               (rng.random((4, 4, 3)) * 255).astype(np.uint8).repeat(8, 0).repeat(8, 1), check_contrast=False)
    args = ("--source", tmp_path / "src", "--test", 1, "--epochs", 1, "--crop", 16, "--base", 4,
            "--work", tmp_path / "work", "--out", tmp_path / "out")
    _run("reproduce_inpainting.py", *args)
    page = (tmp_path / "out" / "inpainting.md").read_text()
    rows = [line for line in page.splitlines() if line.startswith("| ") and not line.startswith("| method")]
    assert len(rows) == 12 and all(np.isfinite(float(r.split("|")[2].split("±")[0])) for r in rows)
    assert "## The paper's claims in this run" in page and (tmp_path / "out" / "inpainting.png").is_file()
    results = json.loads((tmp_path / "work" / "results.json").read_text())
    assert len({round(r["psnr"][0], 9) for r in results["results"]}) > 1  # the methods trained differently
    log = _run("reproduce_inpainting.py", *args)
    assert ": epoch " not in log and "MC: " in log  # finished runs are loaded, not retrained
