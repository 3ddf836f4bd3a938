"""The statistics pass: a scene's :class:`classical.Moments`, summed window by window over the
cores of its windows (so that they do not depend on the window size), for the fusers that fit on
the scene (``needs_stats``) and for an adaptation on a classical base (:mod:`learn.bases`).

The windows are :func:`tiling.windows.iter_scene_windows` of the pan with the fuser's halo
(:func:`scene_halo`); each is read and turned into the fuser's inputs by :func:`read_window`, the
next one read on a second thread while this one is summed (GDAL releases the GIL).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from ..errors import PansharpError
from ..io.pairing import SceneReader, ScenePair
from ..physics.kernels import MTF
from ..tiling.windows import SceneWindow
from .classical import Moments
from .fusers import Fuser, WindowTensors, accumulate, prepare_tensors


def scene_halo(fuser: Fuser, pair: ScenePair) -> int:
    """The halo of pan pixels read around each window: the fuser's, and one LR pixel more when
    the MS grid is off the center phase (its taps and footprints then reach up to ``r`` pan
    pixels further on one side)."""
    return fuser.halo(pair.ratio) + (pair.ratio if any(pair.lr_phase) else 0)


def read_window(reader: SceneReader, sw: SceneWindow, pair: ScenePair, fuser: Fuser) -> WindowTensors:
    """One window of the scene (its halo included) as ``fuser``'s inputs."""
    pan, pan_valid = reader.read_pan(sw.read)
    ms, ms_valid = reader.read_ms(sw.read_lr)
    return prepare_tensors(ms, ms_valid, pan, pan_valid, pair.grid, fuser.opts, fuser.support(pair.ratio),
                           getattr(fuser, "mtf", None))


def scene_moments(reader: SceneReader, pair: ScenePair, fuser: Fuser, mtf: MTF, wins: list[SceneWindow],
                  progress: Callable[[int, int], None] | None = None) -> Moments:
    """The moments ``fuser`` fits on, over the cores of ``wins`` (``progress(done, total)``
    after each window). Raises :class:`PansharpError` when no pixel of the pan over the MS is
    valid."""
    m = Moments(pair.bands)
    with ThreadPoolExecutor(1) as io:  # reads the next window while this one is summed
        ahead = io.submit(read_window, reader, wins[0], pair, fuser) if wins else None
        for k, sw in enumerate(wins, 1):
            t = ahead.result()
            ahead = io.submit(read_window, reader, wins[k], pair, fuser) if k < len(wins) else None
            accumulate(m, t, mtf, pair.grid, sw.inner, sw.inner_lr, fuser.opts)
            if progress:
                progress(k, len(wins))
    if m.n < 2:
        raise PansharpError(f"{pair.pan_path}: no valid pixel in the pan over the MS (all nodata or NaN)")
    return m
