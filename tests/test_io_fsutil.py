"""Tests of pansharp_cli.io.fsutil: outputs never inputs, atomic writes, stale temporaries."""

import os

import pytest

from pansharp_cli.errors import UsageError
from pansharp_cli.io.fsutil import atomic_file, check_not_an_input, remove_stale_temporaries, temp_path_for


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "src" / "sub").mkdir(parents=True)
    (tmp_path / "src" / "ms.tif").write_bytes(b"ms")
    return tmp_path


def test_a_file_output_may_not_be_an_input_however_spelled(tree):
    ms = tree / "src" / "ms.tif"
    (tree / "link.tif").symlink_to(ms)
    os.link(ms, tree / "hard.tif")
    for out in (ms, tree / "src" / "sub" / ".." / "ms.tif", tree / "link.tif", tree / "hard.tif"):
        with pytest.raises(UsageError, match="is the input"):
            check_not_an_input(out, [ms])
    check_not_an_input(tree / "src" / "fused.tif", [ms, tree / "src"])  # a new file beside the inputs is fine


def test_a_folder_output_may_not_be_hold_or_lie_inside_an_input(tree):
    src = tree / "src"
    with pytest.raises(UsageError, match="is the input"):
        check_not_an_input(src, [src], folder=True)
    with pytest.raises(UsageError, match="contains the input"):
        check_not_an_input(tree, [src], folder=True)
    with pytest.raises(UsageError, match="inside the input folder"):
        check_not_an_input(src / "sub" / "tiles", [src], folder=True)
    with pytest.raises(UsageError, match="contains the input"):
        check_not_an_input(src, [src / "ms.tif"], folder=True)
    check_not_an_input(tree / "tiles", [src, None], folder=True)


def test_temporaries_of_a_target_share_its_name_and_nest_flat(tmp_path):
    target = tmp_path / "out.tif"
    t1 = temp_path_for(target)
    t2 = temp_path_for(t1)  # a temporary of a temporary names the same target
    assert t1.name.startswith(".out.tif~") and t2.name.startswith(".out.tif~") and t1 != t2
    assert remove_stale_temporaries(target) == []  # this process's own are kept


def test_a_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.tif"
    with pytest.raises(RuntimeError):
        with atomic_file(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_a_write_sweeps_the_dead_temporaries_of_every_target_in_its_folder(tmp_path):
    """A SIGKILLed run's temporary goes with the next write into the same folder, whatever it
    writes; a live process's stays."""
    import subprocess
    import sys

    from pansharp_cli.io.fsutil import _host

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".other.tif~{_host()}~{dead}~abc.tmp.tif"
    live = tmp_path / f".other.tif~{_host()}~{os.getppid()}~abc.tmp.tif"
    stale.write_text("x")
    live.write_text("x")
    with atomic_file(tmp_path / "new.json") as tmp:
        tmp.write_text("{}")
    assert not stale.exists() and live.exists()


def test_outputs_are_regular_files_and_never_in_the_models_folder(tmp_path):
    from pansharp_cli.io.fsutil import check_output_dir, check_output_file
    from pansharp_cli.installed import MODELS_DIR

    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(UsageError, match="is a FIFO"):
        check_output_file(tmp_path / "fifo", overwrite=True)
    with pytest.raises(UsageError, match="models folder"):
        check_output_file(MODELS_DIR / "x.tif", overwrite=True)
    with pytest.raises(UsageError, match="holds pansharp's own models folder"):
        check_output_dir(MODELS_DIR.parent, overwrite=True)


def test_overwrite_replaces_only_a_folder_with_the_commands_marker(tmp_path):
    from pansharp_cli.io.fsutil import check_output_dir

    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "a.txt").write_text("x")
    with pytest.raises(UsageError, match="no manifest.json"):
        check_output_dir(tmp_path / "mine", overwrite=True, marker="manifest.json", what="pansharp prepare")
    (tmp_path / "mine" / "manifest.json").write_text("{}")
    check_output_dir(tmp_path / "mine", overwrite=True, marker="manifest.json")


def test_the_fingerprint_sees_a_change_anywhere_sampled_and_a_resize(tmp_path):
    from pansharp_cli.io.fsutil import fingerprint

    f = tmp_path / "a.bin"
    data = bytearray(os.urandom(5 << 20))
    f.write_bytes(data)
    fp = fingerprint(f)
    assert fp.startswith("fp1:5242880:") and fingerprint(f) == fp
    for offset in (10, (5 << 20) // 17 * 3 + 5, (5 << 20) - 10):  # header, a sampled piece, the tail
        changed = bytearray(data)
        changed[offset] ^= 1
        f.write_bytes(changed)
        assert fingerprint(f) != fp, offset
    f.write_bytes(data + b"\0")
    assert fingerprint(f) != fp


def test_a_failed_write_names_the_output_and_a_full_disk(tmp_path, monkeypatch):
    import errno

    from pansharp_cli.io import fsutil
    from pansharp_cli.errors import PansharpError

    with pytest.raises(PansharpError, match=r"out.tif: writing failed: no space left on the device") as e:
        with atomic_file(tmp_path / "out.tif") as tmp:
            tmp.write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert "nothing was written there" in str(e.value)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(fsutil, "LOW_SPACE", 0)
    with pytest.raises(PansharpError, match="file too large"):
        with atomic_file(tmp_path / "out.tif"):
            raise OSError(errno.EFBIG, "File too large")
