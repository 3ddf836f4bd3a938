"""Tests of pansharp_cli.threads: the thread count follows the allocation, in the documented order."""

import json
import os
import subprocess
import sys

import pytest
import rasterio

from pansharp_cli import threads
from pansharp_cli.errors import UsageError

NO_CGROUP = dict(proc_cgroup="/nonexistent/cgroup")


def _v2(tmp_path, path: str, limits: dict[str, str]):
    """A cgroup v2 tree under tmp_path: the process in ``path``, ``cpu.max`` of the folders named."""
    root = tmp_path / "cgroup"
    (root / path.lstrip("/")).mkdir(parents=True)
    for folder, value in limits.items():
        (root / folder.lstrip("/") / "cpu.max").write_text(value + "\n")
    proc = tmp_path / "proc_cgroup"
    proc.write_text(f"0::{path}\n")
    return dict(proc_cgroup=proc, cgroup_root=root)


def _v1(tmp_path, path: str, quota: int, period: int = 100000, mount: str = "cpu,cpuacct"):
    root = tmp_path / "cgroup"
    d = root / mount / path.lstrip("/")
    d.mkdir(parents=True)
    (d / "cpu.cfs_quota_us").write_text(f"{quota}\n")
    (d / "cpu.cfs_period_us").write_text(f"{period}\n")
    proc = tmp_path / "proc_cgroup"
    proc.write_text(f"12:memory:/x\n4:{mount}:{path}\n0::/\n")
    return dict(proc_cgroup=proc, cgroup_root=root)


def test_the_order_option_then_environment_then_slurm_then_quota_then_affinity(tmp_path):
    quota = _v2(tmp_path, "/job", {"/job": "300000 100000"})
    env = {"PANSHARP_THREADS": "5", "OMP_NUM_THREADS": "6", "SLURM_CPUS_PER_TASK": "7"}
    assert threads.resolve(2, env, affinity=8, **quota) == threads.Allocation(2, "--threads")
    assert threads.resolve(None, env, affinity=8, **quota).threads == 5
    assert threads.resolve(None, env | {"PANSHARP_THREADS": ""}, affinity=8, **quota).source == "OMP_NUM_THREADS"
    slurm = threads.resolve(None, {"SLURM_CPUS_PER_TASK": "7"}, affinity=8, **quota)
    assert slurm == threads.Allocation(7, "SLURM_CPUS_PER_TASK")
    q = threads.resolve(None, {}, affinity=8, **quota)
    assert q.threads == 3 and q.source.startswith("cgroup v2 quota 3 CPUs") and "cpu.max" in q.source
    assert threads.resolve(None, {}, affinity=8, **NO_CGROUP) == threads.Allocation(8, "CPU affinity mask")
    assert threads.resolve(None, {}, affinity=None, machine=12, **NO_CGROUP) == threads.Allocation(12, "the machine's CPUs")


def test_the_allocations_own_limits_never_exceed_the_affinity_mask_but_a_users_number_is_kept(tmp_path):
    quota = _v2(tmp_path, "/job", {"/job": "800000 100000"})
    q = threads.resolve(None, {}, affinity=4, **quota)
    assert q.threads == 4 and "affinity mask holds 4" in q.source
    assert threads.resolve(None, {"SLURM_CPUS_PER_TASK": "16"}, affinity=4, **NO_CGROUP).threads == 4
    assert threads.resolve(None, {"PANSHARP_THREADS": "16"}, affinity=4, **NO_CGROUP).threads == 16
    assert threads.resolve(16, {}, affinity=4, **NO_CGROUP).threads == 16


def test_cgroup_v2_the_smallest_quota_of_the_process_and_its_parents_floored(tmp_path):
    limits = {"/": "max 100000", "/kubepods": "250000 100000", "/kubepods/pod/ctr": "max"}
    q = threads.cgroup_cpus(**_v2(tmp_path, "/kubepods/pod/ctr", limits))
    assert q[0] == 2 and "quota 2.5 CPUs" in q[1] and q[1].endswith("kubepods/cpu.max")
    assert threads.cgroup_cpus(**_v2(tmp_path / "b", "/a", {"/a": "50000 100000"}))[0] == 1  # half a CPU runs 1
    assert threads.cgroup_cpus(**_v2(tmp_path / "c", "/a", {"/a": "max 100000"})) is None
    # a container whose cgroup namespace hides the path: its own cgroup is the mount point
    hidden = _v2(tmp_path / "d", "/", {"/": "200000 100000"})
    hidden["proc_cgroup"].write_text("0::/kubepods/pod/ctr\n")
    assert threads.cgroup_cpus(**hidden)[0] == 2


def test_cgroup_v1_quota_and_period_and_no_limit(tmp_path):
    q = threads.cgroup_cpus(**_v1(tmp_path, "/slurm/job1", 150000, 50000))
    assert q[0] == 3 and "cgroup v1 quota 3 CPUs" in q[1] and "cpu.cfs_quota_us" in q[1]
    assert threads.cgroup_cpus(**_v1(tmp_path / "b", "/", -1)) is None
    assert threads.cgroup_cpus(**_v1(tmp_path / "c", "/docker/abc", 200000, mount="cpu"))[0] == 2
    assert threads.cgroup_cpus("/nonexistent", tmp_path) is None  # no /proc/self/cgroup: no quota


@pytest.mark.parametrize("name", ["PANSHARP_THREADS", "OMP_NUM_THREADS", "SLURM_CPUS_PER_TASK"])
@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_value_is_refused_naming_its_source(name, value):
    with pytest.raises(UsageError, match=f"{name}='{value}'.*positive integer"):
        threads.resolve(None, {name: value}, affinity=4, **NO_CGROUP)
    with pytest.raises(UsageError, match="--threads"):
        threads.resolve(0, {}, affinity=4, **NO_CGROUP)


def test_shared_divides_the_allocation_but_not_a_users_per_process_number():
    assert threads.shared(threads.Allocation(5, "SLURM_CPUS_PER_TASK"), 2) == threads.Allocation(
        2, "SLURM_CPUS_PER_TASK, shared by 2 processes")
    assert threads.shared(threads.Allocation(1, "CPU affinity mask"), 4).threads == 1
    assert threads.shared(threads.Allocation(3, "--threads"), 2).threads == 3


def test_inline_executor_runs_at_once_and_hands_back_errors():
    ex = threads.Inline()
    calls = []
    f = ex.submit(lambda x: calls.append(x) or x * 2, 4)
    assert calls == [4] and f.result() == 8
    g = ex.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        g.result()


def _child(code: str, env: dict, cpus: set[int] | None = None, stderr: bool = False) -> str:
    """Run ``code`` in a fresh Python (optionally pinned to ``cpus``), return its stdout (and stderr)."""
    full = {k: v for k, v in os.environ.items() if k not in ("PANSHARP_THREADS", "OMP_NUM_THREADS",
                                                             "SLURM_CPUS_PER_TASK")} | env
    pre = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    r = subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, preexec_fn=pre,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return (r.stdout, r.stderr) if stderr else r.stdout


APPLY = ("from pansharp_cli import threads; a = threads.apply(threads.resolve()); import torch; "
         "print(a.threads, a.source, torch.get_num_threads(), sep='|')")


def test_torch_runs_the_count_from_slurm_and_from_the_affinity_mask_in_a_fresh_process():
    assert _child(APPLY, {"SLURM_CPUS_PER_TASK": "1"}).strip() == "1|SLURM_CPUS_PER_TASK|1"
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: no smaller affinity mask to pin to")
    one = {sorted(os.sched_getaffinity(0))[0]}
    assert _child(APPLY, {}, one).strip() == "1|CPU affinity mask|1"


def test_infer_says_and_records_the_threads_it_ran_on(pair, tmp_path):
    out = tmp_path / "o.tif"
    code = ("import sys; from pansharp_cli.cli import main; "
            f"sys.argv = ['pansharp', 'infer', {str(pair[0])!r}, '--pan', {str(pair[1])!r}, '-o', {str(out)!r}, "
            "'--method', 'brovey', '--json']; main()")
    stdout, stderr = _child(code, {"SLURM_CPUS_PER_TASK": "1"}, stderr=True)
    assert json.loads(stdout)["output"] == str(out)
    assert "note: 1 CPU thread (SLURM_CPUS_PER_TASK)" in stderr
    with rasterio.open(out) as ds:
        assert ds.tags()["PANSHARP_THREADS"] == "1 (SLURM_CPUS_PER_TASK)"


@pytest.mark.parametrize("command", ["infer", "score", "prepare", "train"])
def test_a_bad_count_in_the_environment_is_one_usage_error_before_any_work(command, pair, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from pansharp_cli.cli import app

    args = {"infer": ["infer", pair[0], "--pan", pair[1], "-o", tmp_path / "o.tif", "--method", "brovey"],
            "score": ["score", tmp_path / "o.tif"],
            "prepare": ["prepare", pair[0], "--pan", pair[1], tmp_path / "prep"],
            "train": ["train", "--tiles", tmp_path / "prep", "--steps", "1"]}[command]
    monkeypatch.setattr(threads, "_CURRENT", None)
    r = CliRunner().invoke(app, [str(a) for a in args], env={"PANSHARP_THREADS": "zero"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "PANSHARP_THREADS='zero'" in lines[0], r.stderr
    assert not (tmp_path / "o.tif").exists() and not (tmp_path / "prep").exists()


def test_the_note_is_given_where_a_setting_or_an_allocation_limits_the_run():
    every = os.cpu_count()
    assert threads.Allocation(every, "CPU affinity mask").note() == []
    assert threads.Allocation(every, "the machine's CPUs").note() == []
    assert threads.Allocation(1, "CPU affinity mask").note() == ["1 CPU thread (CPU affinity mask)"] or every == 1
    assert threads.Allocation(every, "PANSHARP_THREADS").note() == [
        f"{every} CPU thread{'s' if every > 1 else ''} (PANSHARP_THREADS)"]


def test_numpys_blas_runs_the_count_too_in_a_fresh_process():
    """The MTF estimate's products run in numpy (issue 33): its BLAS takes the allocation as torch does."""
    code = ("import numpy, threadpoolctl; from pansharp_cli import threads; threads.apply(threads.resolve()); "
            "print(sorted({i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'}))")
    assert _child(code, {"SLURM_CPUS_PER_TASK": "1"}).strip() == "[1]"
