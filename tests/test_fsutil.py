"""Tests of pansharp_cli.fsutil: outputs never inputs, atomic writes, stale temporaries."""

import os

import pytest

from pansharp_cli.errors import UsageError
from pansharp_cli.fsutil import atomic_file, check_not_an_input, remove_stale_temporaries, temp_path_for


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
