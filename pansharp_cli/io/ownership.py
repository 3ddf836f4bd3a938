"""Whether a file or folder at an output path is one pansharp wrote: ``--overwrite`` replaces
only those, never a user's file that happens to carry the name.

What marks each kind of output (written by pansharp, checked here):

* a fused GeoTIFF: its ``PANSHARP_METHOD`` tag (every ``infer`` output carries it);
* a PNG (``--preview``, ``score --plot``): a ``tEXt`` chunk ``Software`` = ``pansharp <version>``
  (:func:`mark_png`); PNGs written before this mark existed (2026-12-23) carry none and are
  refused like a user's (delete them to replace them);
* a STAC Item (``--stac``): JSON whose ``properties."processing:software"`` names pansharp;
* a ``prepare`` folder: ``manifest.json``, and every file in it is one the manifest lists
  (:func:`foreign_files`): notes or analyses a user added make ``--overwrite`` refuse, since the
  folder is replaced whole.

``--adapt-save`` weights and ``train --out`` folders have their own markers (``learn.adapt``,
``pipelines.train``).
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

from ..errors import PansharpError, UsageError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_KEY = b"Software"


def _png_chunks(data: bytes):
    """``(type, payload)`` of each chunk of a PNG's bytes (stops at a truncated chunk)."""
    k = len(PNG_SIGNATURE)
    while k + 8 <= len(data):
        (n,) = struct.unpack(">I", data[k:k + 4])
        kind = data[k + 4:k + 8]
        yield kind, data[k + 8:k + 8 + n]
        k += 12 + n


def software() -> str:
    """What pansharp's PNGs say made them: ``pansharp <version>``."""
    from .. import __version__

    return f"pansharp {__version__}"


def mark_png(data: bytes, software: str) -> bytes:
    """The PNG ``data`` with a ``tEXt`` chunk ``Software`` = ``software`` after its header."""
    if not data.startswith(PNG_SIGNATURE):
        raise ValueError("not PNG data")
    payload = PNG_KEY + b"\0" + software.encode("latin-1", "replace")
    chunk = struct.pack(">I", len(payload)) + b"tEXt" + payload + struct.pack(">I", zlib.crc32(b"tEXt" + payload))
    end_of_header = len(PNG_SIGNATURE) + 8 + 13 + 4  # IHDR is always first, always 13 bytes
    return data[:end_of_header] + chunk + data[end_of_header:]


def png_software(path: Path) -> str | None:
    """The ``Software`` text of a PNG file (None when it has none or is not a PNG)."""
    try:
        with open(path, "rb") as f:
            data = f.read(1 << 16)  # text chunks written by pansharp sit right after the header
    except OSError:
        return None
    if not data.startswith(PNG_SIGNATURE):
        return None
    for kind, payload in _png_chunks(data):
        if kind == b"tEXt" and payload.startswith(PNG_KEY + b"\0"):
            return payload[len(PNG_KEY) + 1:].decode("latin-1")
        if kind == b"IDAT":
            break
    return None


def is_pansharp_png(path: Path) -> bool:
    return (png_software(path) or "").startswith("pansharp")


def is_pansharp_geotiff(path: Path) -> bool:
    """Whether ``path`` is a GeoTIFF ``infer`` wrote (it carries the ``PANSHARP_METHOD`` tag)."""
    from .rasters import TAG_PREFIX, open_raster

    try:
        with open_raster(path) as ds:
            return TAG_PREFIX + "METHOD" in ds.tags()
    except PansharpError:
        return False


def is_pansharp_item(path: Path) -> bool:
    """Whether ``path`` is a STAC Item ``--stac`` wrote (its processing software is pansharp)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    software = (doc.get("properties") or {}).get("processing:software") if isinstance(doc, dict) else None
    return isinstance(software, dict) and "pansharp" in software


_CHECKS = {"geotiff": (is_pansharp_geotiff, "infer", "no PANSHARP tags"),
           "png": (is_pansharp_png, "pansharp", "no pansharp Software text"),
           "item": (is_pansharp_item, "infer --stac", "not a STAC Item pansharp wrote")}


def check_replaceable(path: Path, overwrite: bool, kind: str, option: str) -> None:
    """With ``overwrite``, refuse an existing file at ``path`` that pansharp did not write
    (``kind``: ``geotiff``, ``png`` or ``item``; see the module docstring). Without it the
    caller's own check refuses any existing file."""
    path = Path(path)
    if not overwrite or not path.is_file():
        return
    ours, who, why = _CHECKS[kind]
    if not ours(path):
        raise UsageError(f"{option} {path}: exists and is not a file {who} wrote ({why}); --overwrite replaces "
                         "only pansharp's own outputs: move it away or choose another name")


def listed_files(manifest: dict) -> set[str]:
    """The files a ``prepare`` manifest says its folder holds (relative paths), itself included."""
    from .layouts import MANIFEST

    out = {MANIFEST}
    for entry in (manifest.get("tiles") or {}).values():
        for f in (entry.get("files") or {}).values():
            if isinstance(f, dict) and isinstance(f.get("path"), str):
                out.add(f["path"])
    return out


def foreign_files(folder: Path, marker: str) -> list[str]:
    """Files and folders under a ``prepare`` folder that its manifest (``marker``) does not list,
    as relative paths, sorted; a folder counts when nothing listed lies in it."""
    folder = Path(folder)
    try:
        manifest = json.loads((folder / marker).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return [marker + " (unreadable)"]
    listed = listed_files(manifest) if isinstance(manifest, dict) else {marker}
    parents = {str(p) for f in listed for p in Path(f).parents if str(p) != "."}
    extra = []
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if rel in listed or (p.is_dir() and not p.is_symlink() and rel in parents):
            continue
        if any(str(q) in extra for q in Path(rel).parents):
            continue  # inside a foreign folder already named
        extra.append(rel)
    return extra


def check_prepare_folder(folder: Path, marker: str, option: str = "OUT") -> None:
    """Refuse to replace a ``prepare`` folder holding files its manifest does not list."""
    extra = foreign_files(folder, marker)
    if extra:
        shown = ", ".join(extra[:3]) + (f" and {len(extra) - 3} more" if len(extra) > 3 else "")
        raise UsageError(f"{option} {folder}: holds files pansharp prepare did not write ({shown}); --overwrite "
                         "replaces the whole folder, so it refuses: move them out, or choose another folder")
