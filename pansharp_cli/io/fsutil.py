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
* Outputs are regular files: an existing device, FIFO or socket at an output path is refused
  whatever ``--overwrite`` says (``-o /dev/null --overwrite`` would replace the system's node).
* Nothing is ever written into pansharp's own ``models/`` folders (:func:`check_not_protected`):
  the shipped weights are inputs of every default ``infer`` and of every ``--adapt``.
* ``--overwrite`` replaces a folder only when it is one that pansharp wrote (it holds the
  command's marker file: ``manifest.json`` of ``prepare``, ``config.json`` of ``train``); any
  other non-empty folder is refused, so ``prepare SRC . --overwrite`` cannot wipe a home folder.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import socket
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..errors import PansharpError, UsageError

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


def remove_stale_temporaries(path: Path, any_target: bool = False) -> list[Path]:
    """Delete the temporaries of ``path`` left by dead processes of this host (SIGKILL, power
    loss); returns what was removed. With ``any_target``, those of every target in ``path``'s
    folder (every write sweeps its folder, so a killed run's leftovers do not wait for a write
    to the same name). Temporaries of live processes, of other hosts sharing the folder, and of
    this process are kept."""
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
        if not t or (t.group("target") != target and not any_target) or t.group("host") != host:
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


def protected_folders() -> list[Path]:
    """pansharp's own ``models/`` folders (those that exist): never written into."""
    from ..installed import model_dirs

    return [d for d in model_dirs() if d.is_dir()]


def check_not_protected(path: Path, folder: bool = False) -> None:
    """Refuse an output in (or, for a ``folder`` output, holding) one of :func:`protected_folders`."""
    for d in protected_folders():
        if _inside(path, d) or (folder and _inside(d, path)):
            raise UsageError(f"{path}: {'lies in' if _inside(path, d) else 'holds'} pansharp's own models folder "
                             f"{d}; nothing is ever written there (its weights are inputs of every default infer "
                             "and --adapt): choose another path")


def check_regular(path: Path) -> None:
    """Refuse an existing output path that is not a regular file (a device, FIFO or socket)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        kind = ("a character device" if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode)
                else "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise UsageError(f"{path}: is {kind}; outputs are regular files, and --overwrite never replaces "
                         "anything else: choose a file path")


def check_suffix(path: Path, allowed: tuple[str, ...], option: str, what: str) -> None:
    """Refuse an output name whose extension is not one of ``allowed`` (case-insensitive): GDAL
    and image viewers pick a format by the extension, so ``-o out.png`` holding a GeoTIFF would
    be read as something it is not."""
    if Path(path).suffix.lower() not in allowed:
        got = f"the extension {Path(path).suffix!r}" if Path(path).suffix else "no extension"
        raise UsageError(f"{option} {path}: writes {what}, and this name has {got}: name it "
                         + " or ".join(f"*{a}" for a in allowed))


def check_name_length(path: Path, suffix: str = ".tmp") -> None:
    """Refuse an output name that the file system cannot hold, or whose hidden temporary
    (``.<name>~<host>~<pid>~<random><suffix>…``, see the module docstring) it cannot."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        limit = os.pathconf(parent if parent.is_dir() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    longest = len((_temp_prefix(path) + "x" * 8 + suffix + path.suffix).encode())
    if len(path.name.encode()) > limit or longest > limit:
        shown = str(path) if len(str(path)) <= 72 else f"{str(path)[:48]}…{str(path)[-16:]}"
        raise UsageError(f"{shown}: the file name is too long ({len(path.name.encode())} bytes; this file "
                         f"system takes {limit}, and pansharp writes through a temporary name "
                         f"{longest - len(path.name.encode())} bytes longer): choose a shorter name")


def check_output_file(path: Path, overwrite: bool) -> None:
    """Refuse an existing output (unless ``overwrite``), a folder that cannot take it, a path
    that is not a regular file (whatever ``overwrite`` says), a name too long for the file
    system, and pansharp's own models folder."""
    path = Path(path)
    check_name_length(path)
    check_regular(path)
    check_not_protected(path)
    if path.is_dir():
        raise PansharpError(f"{path}: is a folder, expected a file path")
    if path.exists() and not overwrite:
        raise PansharpError(f"{path}: already exists (pass --overwrite to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise PansharpError(f"{parent}: output folder does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PansharpError(f"{parent}: output folder is not writable")


def check_output_dir(path: Path, overwrite: bool, make_parents: bool = False, marker: str | None = None,
                     what: str = "pansharp", option: str = "OUT") -> None:
    """Refuse an existing non-empty folder (unless ``overwrite``) or an unwritable parent.

    With ``marker`` (the file a command writes into every folder it makes), ``overwrite``
    replaces only a folder holding it: any other non-empty folder is the user's and is refused,
    naming ``what`` made the marker. With ``make_parents`` a missing parent is allowed (the
    caller creates it later, once the work has started, so that a command failing early leaves
    no empty folders behind); the nearest existing ancestor must then be writable.
    """
    path = Path(path)
    check_name_length(path, ".partial")
    check_not_protected(path, folder=True)
    if path.exists() and not path.is_dir():
        raise PansharpError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise PansharpError(f"{path}: folder exists and is not empty (pass --overwrite to replace it)")
        if marker is not None and not (path / marker).is_file():
            raise UsageError(f"{option} {path}: not a folder {what} wrote (no {marker}); --overwrite replaces only "
                             f"what {what} wrote, never other files: choose a new or empty folder")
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
    remove_stale_temporaries(path, any_target=True)
    try:
        fd, name = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp" + path.suffix, dir=path.parent or ".")
    except OSError as e:
        raise PansharpError(f"{path.parent}: output folder is not writable ({e.strerror})") from None
    os.close(fd)
    return Path(name)


LOW_SPACE = 16 << 20  # bytes: below this much free space, a failed write is reported as a full disk


def _io_failure(e: BaseException) -> bool:
    """An OS or GDAL input/output error (rasterio's errors, when rasterio is loaded)."""
    if isinstance(e, OSError):
        return True
    errors = sys.modules.get("rasterio.errors")
    return errors is not None and isinstance(e, errors.RasterioError)


def write_failed(path: Path, e: BaseException) -> PansharpError:
    """One line naming the output and the cause of a failed write: a full disk (``ENOSPC``, or
    under :data:`LOW_SPACE` free once it failed), a size limit (``EFBIG``), or GDAL's words."""
    folder = Path(path).absolute().parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    code = getattr(e, "errno", None)
    if code == errno.ENOSPC or (free is not None and free < LOW_SPACE):
        cause = "no space left on the device" + (f" ({free / 1e6:.1f} MB free in {folder})" if free is not None else "")
    elif code == errno.EFBIG:
        cause = "file too large (a file-size limit of the file system or of this process)"
    else:
        cause = " ".join(str(e).split()) or type(e).__name__
    return PansharpError(f"{path}: writing failed: {cause}; nothing was written there")


@contextlib.contextmanager
def atomic_file(path: Path, overwrite: bool = False, shown_as: Path | None = None) -> Iterator[Path]:
    """Yield a temporary path; on success rename it to ``path``, on failure delete it. An
    I/O error (a full disk…) becomes one :class:`PansharpError` naming ``path`` (or
    ``shown_as``, when ``path`` is itself a temporary of that output) and its cause."""
    check_output_file(path, overwrite)
    tmp = temp_path_for(path)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if _io_failure(e):
            raise write_failed(shown_as or path, e) from None
        raise


def commit_file(tmp: Path, path: Path) -> None:
    """Rename a finished temporary of :func:`temp_path_for` to ``path`` (atomic, usual permissions)."""
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as e:
        raise write_failed(path, e) from None


def write_json(path: Path, obj: object, overwrite: bool = True) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_file(path, overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=False) + "\n")


@contextlib.contextmanager
def staged_dir(path: Path, overwrite: bool, marker: str | None = None, what: str = "pansharp") -> Iterator[Path]:
    """Yield an empty staging folder beside ``path``; on success it replaces ``path``.

    An existing ``path`` is removed only after the new content is complete (and only when
    ``overwrite`` and, with ``marker``, when it holds that file: see :func:`check_output_dir`);
    on failure the staging folder is deleted and ``path`` is untouched.
    """
    check_output_dir(path, overwrite, marker=marker, what=what)
    path = path.absolute()
    remove_stale_temporaries(path, any_target=True)
    try:
        stage = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".partial", dir=path.parent))
    except OSError as e:
        raise PansharpError(f"{path.parent}: folder is not writable ({e.strerror})") from None
    try:
        try:
            yield stage
        except PansharpError as e:  # name the folder being made, not its hidden staging copy
            if str(stage) in str(e):
                raise type(e)(public_message(str(e), stage, path)) from None
            raise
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


def public_message(message: str, stage: Path, path: Path) -> str:
    """``message`` with the staging folder ``stage`` of :func:`staged_dir` spelled as the folder
    ``path`` it becomes: a user never sees (or looks for) the hidden temporary."""
    return message.replace(str(stage), str(path))


def sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


FINGERPRINT_VERSION = "fp1"
_FP_EDGE, _FP_PIECE, _FP_PIECES = 1 << 20, 1 << 16, 16


def fingerprint(path: Path) -> str:
    """A cheap identity of a file's content, whatever its size: ``fp1:<size>:<hex>``.

    Convention (``fp1``): SHA-256 of the size in bytes (decimal), the first and the last MiB,
    and 16 pieces of 64 KiB at offsets ``k·size/17`` (k = 1 … 16). A file changed anywhere in
    its header (where a GeoTIFF keeps its tags, geotransform and tile offsets) or in most of its
    blocks, or resized, gets another fingerprint; reading it costs at most 3 MiB. A GDAL virtual
    path (``/vsicurl?url=...``, ``/vsis3/...``) gets :func:`remote.remote_fingerprint` instead.
    """
    from .remote import is_remote, remote_fingerprint

    if is_remote(path):
        return remote_fingerprint(path)
    size = os.stat(path).st_size
    h = hashlib.sha256(str(size).encode())
    with open(path, "rb") as f:
        h.update(f.read(_FP_EDGE))
        for k in range(1, _FP_PIECES + 1):
            f.seek(k * size // (_FP_PIECES + 1))
            h.update(f.read(_FP_PIECE))
        f.seek(max(0, size - _FP_EDGE))
        h.update(f.read(_FP_EDGE))
    return f"{FINGERPRINT_VERSION}:{size}:{h.hexdigest()[:32]}"
