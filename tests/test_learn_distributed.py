"""Tests of pansharp_cli.learn.distributed: the batch shares, and real data-parallel training (2 gloo
processes under torchrun on CPU) against one process with the same global batch."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from pansharp_cli.learn.distributed import SINGLE, World, share
from pansharp_cli.experiments.synthetic import write_synthetic_scene

PANSHARP = [sys.executable, "-m", "pansharp_cli.cli"]


def test_shares_cover_the_batch_and_weights_make_the_global_mean():
    idx = [7, 3, 5, 1, 9]
    parts = [share(idx, World(r, 2)) for r in range(2)]
    assert parts[0] == ([7, 5, 9], 3 * 2 / 5) and parts[1] == ([3, 1], 2 * 2 / 5)
    # (1/W) Σ_r w_r · mean_r(l) = mean(l) for any per-tile losses l
    loss = {7: 1.0, 3: 2.0, 5: 4.0, 1: 8.0, 9: 16.0}
    total = sum(w * sum(loss[i] for i in part) / len(part) for part, w in parts) / 2
    assert total == pytest.approx(sum(loss.values()) / 5)
    assert share([4], World(1, 2)) == ([4], 0.0)  # no tile left: compute on one, weigh it 0
    assert share(idx, SINGLE) == (idx, 1.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(args, processes=1):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if processes == 1:
        cmd = [*PANSHARP, *args]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={processes}",
               "--master_addr=127.0.0.1", f"--master_port={_free_port()}", "-m", "pansharp_cli.cli", *args]
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _records(run: Path):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture
def tiles(tmp_path):
    root = tmp_path / "root"
    for k in range(5):
        write_synthetic_scene(root, size=64, seed=k, key=f"tile{k}")
    out = tmp_path / "tiles"
    _run(["prepare", root, out, "--size", 64, "--test-fraction", 0.2, "-q"])
    return out


def test_two_processes_train_like_one_with_the_same_global_batch_and_resume(tiles, tmp_path):
    # 4 train tiles, batch 3: batches of 3 (shared 2 + 1) and 1 (the second process weighs its
    # stand-in tile 0), so both uneven shares are exercised; GDD + pan-tilt EI, noiseless.
    common = ["--tiles", tiles, "--batch-size", 3, "--device", "cpu", "-q"]
    _run(["train", *common, "--out", tmp_path / "one", "--steps", 4])
    _run(["train", *common, "--out", tmp_path / "two", "--steps", 2], processes=2)
    _run(["train", "--resume", "--out", tmp_path / "two", "--steps", 4, "--device", "cpu", "-q"], processes=2)
    one, two = _records(tmp_path / "one"), _records(tmp_path / "two")
    assert [r["kind"] for r in one] == [r["kind"] for r in two] and [r["step"] for r in one] == [r["step"] for r in two]
    for a, b in zip(one, two):
        for k in ("loss", "psnr", "qnr"):
            if k in a:
                assert b[k] == pytest.approx(a[k], rel=1e-5), (a["step"], k)
    wa, wb = load_file(tmp_path / "one" / "model.safetensors"), load_file(tmp_path / "two" / "model.safetensors")
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.allclose(wa[k], wb[k], rtol=1e-4, atol=1e-6), k
    info = json.loads((tmp_path / "two" / "config.json").read_text())
    assert info["processes"] == 2


def test_a_noisy_two_process_run_resumes_each_process_on_its_own_noise_stream(tmp_path):
    """Poisson data (SURE and noisy EI draw from each process's device generator): two
    processes, stopped after 2 steps and resumed to 4, take the same steps as 4 at once. Before,
    every process resumed rank 0's stream."""
    root = tmp_path / "root"
    for k in range(5):
        write_synthetic_scene(root, size=64, seed=k, key=f"tile{k}")
    tiles = tmp_path / "tiles"
    _run(["prepare", root, tiles, "--size", 64, "--test-fraction", 0.2, "--gain", 0.02, "-q"])
    common = ["--tiles", tiles, "--batch-size", 4, "--device", "cpu", "-q"]
    _run(["train", *common, "--out", tmp_path / "whole", "--steps", 4], processes=2)
    _run(["train", *common, "--out", tmp_path / "split", "--steps", 2], processes=2)
    ck = load_file(tmp_path / "split" / "checkpoint.safetensors")
    assert not torch.equal(ck["rng.dev_gen.0"], ck["rng.dev_gen.1"])
    _run(["train", "--resume", "--out", tmp_path / "split", "--steps", 4, "--device", "cpu", "-q"], processes=2)
    a, b = _records(tmp_path / "whole"), _records(tmp_path / "split")
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for x, y in zip(a, b):
        if "loss" in x:
            assert y["loss"] == pytest.approx(x["loss"], rel=1e-6), x["step"]
    wa, wb = load_file(tmp_path / "whole" / "model.safetensors"), load_file(tmp_path / "split" / "model.safetensors")
    for k in wa:
        assert torch.allclose(wa[k], wb[k], rtol=1e-5, atol=1e-7), k
