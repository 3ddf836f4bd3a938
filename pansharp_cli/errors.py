"""The exceptions pansharp raises, and the one place that checks tensor shapes.

Every data or runtime problem a user can cause is a :class:`PansharpError`; the CLI prints its
message on one line and exits with code 1 (2 for a :class:`UsageError`). Programming errors stay
ordinary exceptions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the CLI imports this module before any command needs torch
    import torch


class PansharpError(Exception):
    """A data or runtime problem worth a one-line message to the user (exit code 1).

    Convention: the message names the file (when there is one) and the problem, e.g.
    ``"pan.tif: not a raster (TIFFReadDirectory failed)"``.
    """


class UsageError(PansharpError):
    """An option value that cannot work with the given files, found once they are read (exit
    code 2, like a parse error): an MTF larger than the image, a nodata value the output dtype
    cannot hold, an output path that is one of the inputs. The message names the option or file.
    """


def first_line(e: Exception) -> str:
    """The first line of an exception's message (GDAL's can run to many), else its type's name."""
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


class ShapeError(PansharpError, ValueError):
    """A tensor whose shape does not match what a function expects.

    Carries ``actual`` and ``expected`` so callers and tests can inspect them.
    """

    def __init__(self, name: str, actual: tuple[int, ...], expected: str):
        self.name = name
        self.actual = tuple(actual)
        self.expected = expected
        super().__init__(f"{name}: shape {self.actual} does not match expected {expected}")


def check_shape(t: torch.Tensor, dims: Sequence[str | int], name: str = "tensor") -> dict[str, int]:
    """Check that ``t`` has ``len(dims)`` dimensions and bind symbolic sizes.

    ``dims`` mixes integers (the size must equal them) and names (bound on first use, then
    required to agree), e.g. ``check_shape(ms, ["B", "C", "h", "w"])`` or
    ``check_shape(pan, ["B", 1, "H", "W"])``. Returns the bound names.

    Raises :class:`ShapeError` (never ``assert``: it must survive ``python -O``).
    """
    expected = "(" + ", ".join(str(d) for d in dims) + ")"
    if t.ndim != len(dims):
        raise ShapeError(name, tuple(t.shape), expected)
    bound: dict[str, int] = {}
    for size, dim in zip(t.shape, dims, strict=True):
        if isinstance(dim, int):
            if size != dim:
                raise ShapeError(name, tuple(t.shape), expected)
        else:
            if bound.setdefault(dim, size) != size:
                raise ShapeError(name, tuple(t.shape), expected)
    return bound


def check_same_shape(a: torch.Tensor, b: torch.Tensor, names: tuple[str, str] = ("a", "b")) -> None:
    """Raise :class:`ShapeError` unless ``a`` and ``b`` have identical shapes."""
    if a.shape != b.shape:
        raise ShapeError(names[1], tuple(b.shape), f"{tuple(a.shape)} (the shape of {names[0]})")
