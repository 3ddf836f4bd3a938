"""fuse_item on a Dask cluster of two single-thread worker processes (issue 35): every Item fused exactly
once, a rerun keeps them all, and a worker killed in the middle of a fusing loses nothing finished."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed", reason="Dask's distributed is the optional extra dask")

from conftest import make_pair  # noqa: E402

TIFF = "image/tiff; application=geotiff"
KEYS = [f"scene-{i}" for i in range(6)]


def _items(folder: Path) -> list[dict]:
    items = []
    for i, key in enumerate(KEYS):
        ms, pan = make_pair(folder / key, size=128, seed=i)
        items.append({"type": "Feature", "stac_version": "1.1.0", "id": key, "geometry": None,
                      "properties": {"datetime": "2024-05-01T10:00:00Z"}, "links": [], "assets": {
                          "ms": {"href": str(ms), "type": TIFF, "roles": ["data"], "eo:bands": [{}, {}, {}, {}]},
                          "pan": {"href": str(pan), "type": TIFF, "roles": ["data"],
                                  "eo:bands": [{"common_name": "pan"}]}}})
    return items


def fuse_task(item: dict, out_dir: str, kill_marker: str | None = None) -> tuple[str, list[str], int]:
    """What a worker runs: fuse_item, with what it said (fused or kept) and its process id. With
    ``kill_marker`` (not there yet), the worker kills itself once its output's temporary appears."""
    from pansharp_cli.api import fuse_item
    from pansharp_cli.pipelines.infer import Reporter

    said: list[str] = []

    class Recorder(Reporter):
        def info(self, line: str) -> None:
            said.append(line)

    if kill_marker and not os.path.exists(kill_marker):
        import threading
        import time

        def kill_once_writing() -> None:  # as the OOM killer or a preemption would, mid-write
            while not os.path.exists(kill_marker):  # one kill in all, by the first worker to see one
                if any(p.name.startswith(".") and ".tmp" in p.name for p in Path(out_dir).glob(".*")):
                    Path(kill_marker).write_text(str(os.getpid()))
                    os.kill(os.getpid(), signal.SIGKILL)
                time.sleep(0.001)

        threading.Thread(target=kill_once_writing, daemon=True).start()
    out = fuse_item(item, out_dir, reporter=Recorder(), method="brovey", threads=1)
    return out.id, said, os.getpid()


@pytest.fixture(autouse=True)
def environ_kept():
    """distributed's nanny sets OMP_NUM_THREADS=1 (and the like) in the process that starts the
    cluster, for its workers (its pre-spawn-environ): kept out of the other tests' process."""
    import os

    before = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(before)


@pytest.fixture
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c, distributed.Client(c) as client:
        yield client


def test_six_items_once_each_a_rerun_keeps_them_and_a_killed_worker_loses_nothing_finished(cluster, tmp_path):
    items = _items(tmp_path / "in")
    out = tmp_path / "out"
    got = cluster.gather(cluster.map(fuse_task, items, out_dir=str(out), pure=False))
    assert [g[0] for g in got] == KEYS
    assert all(len(said) == 1 and said[0].startswith(f"{key}: fused") for key, said, _ in got)
    assert len({pid for *_, pid in got}) == 2  # both workers took a share
    tifs = {k: (out / f"{k}.tif").stat().st_mtime_ns for k in KEYS}
    assert sorted(p.name for p in out.iterdir()) == sorted([f"{k}.tif" for k in KEYS] + [f"{k}.json" for k in KEYS])

    again = cluster.gather(cluster.map(fuse_task, items, out_dir=str(out), pure=False))
    assert all(said[0].startswith(f"{key}: kept, written with the same settings") for key, said, _ in again)
    assert {k: (out / f"{k}.tif").stat().st_mtime_ns for k in KEYS} == tifs

    # a second folder: scene-3's worker dies in the middle of its fusing; the others are untouched
    out2, marker = tmp_path / "out2", tmp_path / "killed"
    first = cluster.gather(cluster.map(fuse_task, items[:3], out_dir=str(out2), pure=False))
    done = {k: (out2 / f"{k}.tif").stat().st_mtime_ns for k, *_ in first}
    rest = cluster.map(fuse_task, items, out_dir=str(out2), kill_marker=str(marker), pure=False)
    got = cluster.gather(rest)
    assert marker.is_file()  # a worker was killed
    said = {k: s for k, s, _ in got}
    assert all(said[k][0].startswith(f"{k}: kept") for k in done)  # nothing finished was lost or redone
    assert all(said[k][0].startswith(f"{k}: fused") for k in KEYS[3:])  # the killed one's Item redone
    assert {k: (out2 / f"{k}.tif").stat().st_mtime_ns for k in done} == done
    assert sorted(p.name for p in out2.iterdir()) == sorted([f"{k}.tif" for k in KEYS] + [f"{k}.json" for k in KEYS])
    for k in KEYS:
        assert json.loads((out2 / f"{k}.json").read_text())["id"] == k


def test_the_example_script_fuses_item_files_and_says_what_it_did(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fuse_items", Path(__file__).resolve().parents[1] / "examples" / "dask" / "fuse_items.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    files = []
    for d in _items(tmp_path / "in")[:2]:
        files.append(tmp_path / "in" / f"{d['id']}.json")
        files[-1].write_text(json.dumps(d))
    args = [str(f) for f in files] + ["-o", str(tmp_path / "out"), "--method", "brovey", "--workers", "1"]
    assert example.main(args) == 0
    said = sorted(capsys.readouterr().out.splitlines())
    assert [line.split(":")[0] for line in said] == ["scene-0", "scene-1"] and all(": fused in" in x for x in said)
    assert sorted((tmp_path / "out").glob("*.tif")) == [tmp_path / "out" / "scene-0.tif", tmp_path / "out" / "scene-1.tif"]
    assert example.main(args) == 0
    again = [line for line in capsys.readouterr().out.splitlines() if line]
    assert len(again) == 2 and all(x.endswith("kept, written with the same settings from the same inputs")
                                   for x in again)
