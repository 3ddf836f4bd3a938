"""File-system helpers: atomic writes, output-path checks, checksums.

Convention: nothing is half-written at an output path. Files are written to a temporary name
in the destination folder and renamed into place (``os.replace`` is atomic on one file system);
folders are staged beside the destination and renamed at the end.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import PansharpError


def check_output_file(path: Path, overwrite: bool) -> None:
    """Refuse an existing output (unless ``overwrite``) or a folder that cannot take it."""
    if path.is_dir():
        raise PansharpError(f"{path}: is a folder, expected a file path")
    if path.exists() and not overwrite:
        raise PansharpError(f"{path}: already exists (pass --overwrite to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise PansharpError(f"{parent}: output folder does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PansharpError(f"{parent}: output folder is not writable")


def check_output_dir(path: Path, overwrite: bool) -> None:
    """Refuse an existing non-empty folder (unless ``overwrite``) or an unwritable parent."""
    if path.exists() and not path.is_dir():
        raise PansharpError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise PansharpError(f"{path}: folder exists and is not empty (pass --overwrite to replace it)")
    parent = path.absolute().parent
    if not parent.is_dir():
        raise PansharpError(f"{parent}: parent folder does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PansharpError(f"{parent}: folder is not writable")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_path_for(path: Path) -> Path:
    """A fresh temporary file name in ``path``'s folder (hidden, same suffix)."""
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent or ".")
    except OSError as e:
        raise PansharpError(f"{path.parent}: output folder is not writable ({e.strerror})") from None
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_file(path: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path; on success rename it to ``path``, on failure delete it."""
    check_output_file(path, overwrite)
    tmp = temp_path_for(path)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, obj: object, overwrite: bool = True) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_file(path, overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=False) + "\n")


@contextlib.contextmanager
def staged_dir(path: Path, overwrite: bool) -> Iterator[Path]:
    """Yield an empty staging folder beside ``path``; on success it replaces ``path``.

    An existing ``path`` is removed only after the new content is complete (and only when
    ``overwrite``); on failure the staging folder is deleted and ``path`` is untouched.
    """
    check_output_dir(path, overwrite)
    path = path.absolute()
    try:
        stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    except OSError as e:
        raise PansharpError(f"{path.parent}: folder is not writable ({e.strerror})") from None
    try:
        yield stage
        os.chmod(stage, 0o777 & ~_umask())
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(stage, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(stage, path)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
