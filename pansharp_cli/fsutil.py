"""File-system helpers: atomic writes, output-path checks, checksums.

Conventions:

* Nothing is half-written at an output path. Files are written to a temporary name in the
  destination folder and renamed into place (``os.replace`` is atomic on one file system);
  folders are staged beside the destination and renamed at the end.
* Temporaries are hidden and name their target, host and process:
  ``.<target>~<host>~<pid>~<random>.tmp<suffix>`` (files), ``….partial`` (staged folders),
  ``….old`` (a replaced folder being deleted). A process killed with SIGKILL cannot remove
  them, so the next write to the same target removes those of dead processes of this host
  (:func:`remove_stale_temporaries`); a live writer's files are never touched.
* An output never replaces an input (:func:`check_not_an_input`), whatever ``--overwrite``
  says. Paths are compared resolved (symlinks, ``..``) and by inode (hard links).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import PansharpError, UsageError

_TEMP = re.compile(r"^\.(?P<target>.+)~(?P<host>[^~]+)~(?P<pid>\d+)~[^~]+\.(?:tmp.*|partial|old)$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9.-]", "-", socket.gethostname()) or "host"


def _temp_prefix(path: Path) -> str:
    """``.<target>~<host>~<pid>~`` for ``path`` (the target of a temporary is its own target)."""
    m = _TEMP.match(path.name)
    target = m.group("target") if m else path.name
    return f".{target}~{_host()}~{os.getpid()}~"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the temporaries of ``path`` left by dead processes of this host (SIGKILL, power
    loss); returns what was removed. Temporaries of live processes, of other hosts sharing the
    folder, and of this process are kept."""
    path = Path(path)
    m = _TEMP.match(path.name)
    target = m.group("target") if m else path.name
    parent = path.parent if str(path.parent) else Path(".")
    removed = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    host, me = _host(), os.getpid()
    for e in entries:
        t = _TEMP.match(e.name)
        if not t or t.group("target") != target or t.group("host") != host:
            continue
        pid = int(t.group("pid"))
        if pid == me or _alive(pid):
            continue
        if e.is_dir() and not e.is_symlink():
            shutil.rmtree(e, ignore_errors=True)
        else:
            e.unlink(missing_ok=True)
        removed.append(e)
    return removed


def _real(path: Path) -> Path:
    return Path(os.path.realpath(Path(path).expanduser()))


def _same(a: Path, b: Path) -> bool:
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def _inside(inner: Path, outer: Path) -> bool:
    """True when ``inner`` is ``outer`` or lies below it (resolved paths)."""
    i, o = _real(inner), _real(outer)
    return i == o or o in i.parents


def check_not_an_input(output: Path, inputs: Iterable[Path | None], *, folder: bool = False,
                       may_hold_inputs: bool = False, option: str = "-o") -> None:
    """Refuse an output that would replace or delete an input; ``--overwrite`` does not override.

    A file output may not be any input file. A ``folder`` output may not be an input or lie
    inside an input folder, and, unless ``may_hold_inputs``, may not contain an input either:
    ``--overwrite`` replaces the whole of ``prepare OUT`` and the files of ``train --out``,
    while ``infer -o DIR`` only adds ``<key>.tif`` files (each checked as a file output).
    Raises :class:`UsageError` naming both paths.
    """
    output = Path(output)
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        if _same(output, inp):
            raise UsageError(f"{option} {output}: is the input {inp}; an output may never replace an input "
                             "(--overwrite does not change this); choose another path")
        if not folder:
            continue
        if not may_hold_inputs and _inside(inp, output):
            raise UsageError(f"{option} {output}: contains the input {inp}; an output folder may not hold "
                             "inputs (--overwrite would replace them), choose one outside the inputs")
        if inp.is_dir() and _inside(output, inp):
            raise UsageError(f"{option} {output}: lies inside the input folder {inp}; "
                             "choose a folder outside the inputs")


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


def check_output_dir(path: Path, overwrite: bool, make_parents: bool = False) -> None:
    """Refuse an existing non-empty folder (unless ``overwrite``) or an unwritable parent.

    With ``make_parents`` a missing parent is allowed (the caller creates it later, once the
    work has started, so that a command failing early leaves no empty folders behind); the
    nearest existing ancestor must then be writable.
    """
    if path.exists() and not path.is_dir():
        raise PansharpError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise PansharpError(f"{path}: folder exists and is not empty (pass --overwrite to replace it)")
    parent = path.absolute().parent
    if not parent.is_dir():
        if not make_parents:
            raise PansharpError(f"{parent}: parent folder does not exist")
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise PansharpError(f"{parent}: exists and is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PansharpError(f"{parent}: folder is not writable")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_path_for(path: Path) -> Path:
    """A fresh temporary file in ``path``'s folder (hidden, same suffix; naming in the module
    docstring), after removing stale temporaries of the same target."""
    path = Path(path)
    remove_stale_temporaries(path)
    try:
        fd, name = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp" + path.suffix, dir=path.parent or ".")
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
    remove_stale_temporaries(path)
    try:
        stage = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".partial", dir=path.parent))
    except OSError as e:
        raise PansharpError(f"{path.parent}: folder is not writable ({e.strerror})") from None
    try:
        yield stage
        os.chmod(stage, 0o777 & ~_umask())
        if path.exists():
            old = stage.with_name(stage.name[: -len(".partial")] + ".old")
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
