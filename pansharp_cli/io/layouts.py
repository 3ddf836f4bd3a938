"""Finding pan / MS / pan-sharpened files in SpaceNet-style folder layouts.

Layouts recognised (file names case-insensitive, ``.tif`` or ``.tiff``):

* classic SpaceNet: ``SRC/PAN/PAN_<key>.tif``, ``SRC/MS/MS_<key>.tif`` (``MUL/MUL_``),
  ``SRC/Pan-Sharpen/Pan-Sharpen_<key>.tif`` (``PS-RGBNIR/PS-RGBNIR_``, ``MUL-PanSharpen/...``);
  any of the folders may be missing.
* one folder per tile: ``SRC/<key>/PAN.tif``, ``MS.tif``, ``PS-RGBNIR.tif``, or ``SRC`` itself
  is such a folder. ``pansharp prepare`` writes this layout too, as ``pan.tif``, ``lrms.tif``
  and ``ref.tif``.
"""

from __future__ import annotations

import json
import random
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import PansharpError

TIF_SUFFIXES = (".tif", ".tiff")
CLASSIC = {"pan": ("PAN",), "ms": ("MS", "MUL"), "ref": ("Pan-Sharpen", "PS-RGBNIR", "MUL-PanSharpen")}
MANIFEST = "manifest.json"  # the file of a prepare folder that lists its tiles
TILE_NAMES = {"pan": ("pan",), "ms": ("ms", "lrms", "mul"), "ref": ("ps-rgbnir", "ref", "pan-sharpen", "ps-ms")}


@dataclass(frozen=True)
class SceneFiles:
    """The files of one tile or scene; any of them may be missing."""

    key: str
    pan: Path | None = None
    ms: Path | None = None
    ref: Path | None = None


def _is_tif(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in TIF_SUFFIXES


def _child_dir(root: Path, name: str) -> Path | None:
    for c in root.iterdir():
        if c.is_dir() and c.name.lower() == name.lower():
            return c
    return None


def _classic(root: Path) -> list[SceneFiles] | None:
    found: dict[str, dict[str, Path]] = {}
    any_folder = False
    for role, folders in CLASSIC.items():
        for folder in folders:
            d = _child_dir(root, folder)
            if d is None:
                continue
            any_folder = True
            prefix = d.name.lower() + "_"
            for f in sorted(d.iterdir()):
                if _is_tif(f) and f.stem.lower().startswith(prefix):
                    found.setdefault(f.stem[len(prefix):], {})[role] = f
    if not any_folder:
        return None
    return [SceneFiles(key, **roles) for key, roles in sorted(found.items())]


def tile_folder(d: Path) -> SceneFiles | None:
    """Files of a one-folder-per-tile folder, or None when ``d`` holds neither pan nor MS."""
    roles: dict[str, Path] = {}
    for f in sorted(d.iterdir()):
        if not _is_tif(f):
            continue
        for role, names in TILE_NAMES.items():
            if f.stem.lower() in names and role not in roles:
                roles[role] = f
    if "pan" not in roles and "ms" not in roles:
        return None
    return SceneFiles(d.name, **roles)


def find_scenes(src: Path) -> list[SceneFiles]:
    """Every tile under ``src`` in one of the recognised layouts, sorted by key.

    Raises :class:`PansharpError` when ``src`` is missing or holds no recognisable layout.
    """
    src = Path(src)
    if not src.exists():
        raise PansharpError(f"{src}: no such folder")
    if not src.is_dir():
        raise PansharpError(f"{src}: expected a folder of tiles")
    classic = _classic(src)
    if classic:
        return classic
    own = tile_folder(src)
    if own is not None:
        return [own]
    tiles = [t for d in sorted(src.iterdir()) if d.is_dir() and (t := tile_folder(d)) is not None]
    if not tiles:
        raise PansharpError(f"{src}: no SpaceNet-style tiles found (expected PAN/, MS/, Pan-Sharpen/ "
                            "folders or one folder per tile with PAN.tif and MS.tif)")
    return tiles


def unplaced_rasters(src: Path, scenes: list[SceneFiles]) -> list[Path]:
    """GeoTIFFs in ``src`` or in its immediate folders that none of ``scenes`` (what
    :func:`find_scenes` found there) uses: a scene dropped loose beside the layout, a file named
    outside its conventions. Sorted; for a note, since a batch would otherwise pass them over
    without a word."""
    src = Path(src)
    used = {p.resolve() for s in scenes for p in (s.pan, s.ms, s.ref) if p is not None}
    found = []
    for d in [src, *sorted(c for c in src.iterdir() if c.is_dir())]:
        try:
            entries = sorted(d.iterdir())
        except OSError:
            continue
        found += [f for f in entries if _is_tif(f) and f.resolve() not in used]
    return found


def unplaced_note(src: Path, scenes: list[SceneFiles]) -> list[str]:
    """The note on :func:`unplaced_rasters` (none when every GeoTIFF is placed)."""
    loose = unplaced_rasters(src, scenes)
    if not loose:
        return []
    shown = ", ".join(str(p.relative_to(src)) for p in loose[:4]) + (f" and {len(loose) - 4} more" if len(loose) > 4
                                                                      else "")
    return [f"{src}: {len(loose)} GeoTIFF{'s' if len(loose) > 1 else ''} outside the layout the folder was read in "
            f"({shown}) left out: name {'them' if len(loose) > 1 else 'it'} by the SpaceNet conventions "
            "(PAN/PAN_<key>.tif, MS/MS_<key>.tif, or <key>/MS.tif and <key>/PAN.tif), or list the scenes in a .txt"]


def find_pan_for(ms_path: Path) -> Path:
    """The pan that belongs to an MS file by the SpaceNet conventions.

    ``.../MS/MS_<key>.tif`` → ``.../PAN/PAN_<key>.tif``; ``<tile>/MS.tif`` (or ``lrms.tif``) →
    ``<tile>/PAN.tif``; ``name_ms.tif`` → ``name_pan.tif``. Raises when none exists.
    """
    ms_path = Path(ms_path)
    candidates: list[Path] = []
    parent = ms_path.parent
    for folder in CLASSIC["ms"]:
        prefix = folder.lower() + "_"
        if parent.name.lower() == folder.lower() and ms_path.stem.lower().startswith(prefix):
            key = ms_path.stem[len(prefix):]
            pan_dir = _child_dir(parent.parent, "PAN")
            if pan_dir is not None:
                candidates += [pan_dir / f"PAN_{key}{s}" for s in (ms_path.suffix, ".tif", ".tiff")]
    if ms_path.stem.lower() in TILE_NAMES["ms"] and parent.is_dir():
        candidates += [f for f in sorted(parent.iterdir()) if _is_tif(f) and f.stem.lower() == "pan"]
    m = re.match(r"^(.*?)([_-]?)(ms|mul|lrms)$", ms_path.stem, flags=re.IGNORECASE)
    if m and m.group(1):
        for pan_name in ("pan", "PAN"):
            candidates.append(parent / f"{m.group(1)}{m.group(2)}{pan_name}{ms_path.suffix}")
    for c in candidates:
        if c.is_file():
            return c
    raise PansharpError(f"{ms_path}: cannot find its pan by the SpaceNet conventions; pass --pan PAN")


def resolve_scene(scene: Path, pan: Path | None) -> SceneFiles:
    """What ``pansharp infer SCENE [--pan PAN]`` means: an MS file (with its pan) or a tile folder."""
    scene = Path(scene)
    if not scene.exists():
        raise PansharpError(f"{scene}: no such file or folder")
    if scene.is_dir():
        t = tile_folder(scene)
        if t is None or t.ms is None:
            raise PansharpError(f"{scene}: not a tile folder (expected MS.tif and PAN.tif inside)")
        if pan is not None:
            return SceneFiles(t.key, pan=Path(pan), ms=t.ms, ref=t.ref)
        if t.pan is None:
            raise PansharpError(f"{scene}: tile folder has no PAN.tif; pass --pan PAN")
        return t
    pan_path = Path(pan) if pan is not None else find_pan_for(scene)
    return SceneFiles(scene.stem, pan=pan_path, ms=scene, ref=find_ref_for(scene))


def find_ref_for(ms_path: Path) -> Path | None:
    """A reference HRMS beside an MS file (tile folder ``ref.tif``/``PS-RGBNIR.tif``), if any."""
    ms_path = Path(ms_path)
    if ms_path.stem.lower() in TILE_NAMES["ms"] and ms_path.parent.is_dir():
        for f in sorted(ms_path.parent.iterdir()):
            if _is_tif(f) and f.stem.lower() in TILE_NAMES["ref"]:
                return f
    return None


def read_manifest(folder: Path) -> dict:
    """The manifest of a ``prepare`` folder, or a :class:`PansharpError` saying what is wrong."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.exists():
        raise PansharpError(f"{folder}: does not exist (expected a prepare folder, made by: pansharp prepare SRC {folder})")
    if not folder.is_dir():
        raise PansharpError(f"{folder}: is a file, expected a prepare folder (made by: pansharp prepare SRC TILES)")
    if not path.is_file():
        raise PansharpError(
            f"{folder}: not a prepare folder (no {MANIFEST}); a prepare folder holds the tiles and manifest that "
            f"`pansharp prepare` writes: make one with `pansharp prepare {folder} TILES` (SpaceNet-style folders) "
            f"or `pansharp prepare MS.tif TILES --mode full --pan PAN.tif` (a real pair), then use --tiles TILES")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PansharpError(f"{path}: not valid JSON ({e})") from None


# ---------------------------------------------------------------- a prepare folder's split


def make_split(keys: list[str], split_file: Path | None, test_fraction: float, seed: int) -> tuple[dict[str, str], list[str]]:
    """Assign each key to ``train`` or ``test``.

    From ``split_file`` (JSON ``{"train": [...], "test": [...]}``; unlisted keys go to
    ``unassigned``) or else a seeded shuffle with ``round(test_fraction · n)`` test keys (at
    least one when the fraction is positive and there are two or more keys).
    """
    warnings: list[str] = []
    if split_file is not None:
        try:
            spec = json.loads(Path(split_file).read_text())
        except FileNotFoundError:
            raise PansharpError(f"{split_file}: no such split file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise PansharpError(f"{split_file}: not valid JSON ({e})") from None
        if not isinstance(spec, dict) or not all(isinstance(v, list) for v in spec.values()):
            raise PansharpError(f"{split_file}: expected {{\"train\": [...], \"test\": [...]}}")
        where = {k: name for name, ks in spec.items() for k in ks}
        missing = sorted(set(where) - set(keys))
        if missing:
            warnings.append(f"{len(missing)} keys of the split file were not found: {', '.join(missing[:5])}")
        out = {k: where.get(k, "unassigned") for k in keys}
        if any(v == "unassigned" for v in out.values()):
            warnings.append(f"{sum(v == 'unassigned' for v in out.values())} keys are not in the split file")
        return out, warnings
    n_test = round(test_fraction * len(keys))
    if test_fraction > 0 and len(keys) >= 2:
        n_test = max(1, n_test)
    order = sorted(keys)
    random.Random(seed).shuffle(order)
    test = set(order[:n_test])
    return {k: ("test" if k in test else "train") for k in keys}, warnings
