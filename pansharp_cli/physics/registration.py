"""Where an MS placed by its pixel grids sits on its pan, estimated from the pair (issue 32).

Files without georeferencing, and pairs read with ``--align pixels``, say nothing of their MS
grid's phase (:mod:`tiling.grid`): :func:`io.pairing.pair_scene` leaves such a pair with
``ms_phase_known`` False, read on the file's own grid. :func:`register` estimates the phase with
the blur (:func:`physics.mtf_estimate.estimate_phase`) and places the MS there
(:func:`io.pairing.place_at`), with a note: an estimate within :data:`PHASE_SNAP` pan pixels of a
named grid is taken as that grid (read as it is when that is the center grid), and a pair whose
estimate falls back (too small, no detail, a residual above the ceiling) is taken as ``corner``,
pixel-is-area and corner-aligned, GeoTIFF's default raster space. Every pipeline pairs scenes
through :func:`pair_registered`, which also checks a georeferenced pair against its content
(a note where the content places the MS more than half a pan pixel from its georeferencing).
"""

from __future__ import annotations

from ..io.pairing import ScenePair, pair_scene, place_at
from ..tiling.grid import PHASE_NAMES, named_phase

PHASE_SNAP = 0.1  # pan pixels: an estimated phase this close to a named one is taken as it
GEOREF_DOUBT = 0.5  # pan pixels: a georeferenced pair whose content says its MS lies further off is noted
CHECK_WINDOWS = 4  # of the sample's windows, the check of a georeferenced pair searches the phase on


def register(pair: ScenePair, check: bool = True) -> ScenePair:
    """``pair`` with its MS grid placed: as it is when its phase is known (georeferenced, or
    ``--ms-phase`` given), else at the phase estimated from the pair (module docstring).

    With ``check``, a georeferenced pair is also checked against its content: where the phase
    lies more than :data:`GEOREF_DOUBT` pan pixels from the one its georeferencing gives
    (``pair.lr_phase``) and fits at least twice as well, a note says so (the georeferencing is kept);
    the check searches on :data:`CHECK_WINDOWS` of the sample's windows."""
    from dataclasses import replace

    if pair.ms_phase_known and not (check and pair.georeferenced and pair.align == "geo"):
        return pair  # nothing to estimate
    from .mtf_estimate import estimate_phase

    if pair.ms_phase_known:
        est = estimate_phase(pair, CHECK_WINDOWS)
        off = max(abs(p - q) for p, q in zip(est.phase, pair.lr_phase))
        if (est.fallback is None and est.residual_at_center is not None and off > GEOREF_DOUBT
                and est.residual <= est.residual_at_center / 2):
            dy, dx = (p - q for p, q in zip(est.phase, pair.lr_phase))
            note = (f"the pair's content places the MS ({dy:+.2f}, {dx:+.2f}) pan px from where its "
                    f"georeferencing puts it (fit residual {est.residual:.3f} there, {est.residual_at_center:.3f} as "
                    "georeferenced): the georeferencing may not register the pair; --align pixels places it by its "
                    "content")
            return replace(pair, notes=[*pair.notes, note])
        return pair

    r = pair.ratio
    est = estimate_phase(pair)
    if est.fallback is not None:
        return place_at(pair, (named_phase("corner", r),) * 2,
                        f"taken as corner, pixel-is-area (the pair does not resolve it: {est.fallback}; "
                        "--ms-phase sets it)")
    near = [n for n in PHASE_NAMES if max(abs(p - named_phase(n, r)) for p in est.phase) <= PHASE_SNAP]
    phase = (named_phase(near[0], r),) * 2 if near else est.phase
    how = (f"estimated from the pair with its blur ({est.phase[0]:.2f}, {est.phase[1]:.2f}"
           + (f", taken as {near[0]}" if near else "") + f"; fit residual {est.residual:.3f}"
           + (f", {est.residual_at_center:.3f} at the center phase" if est.residual_at_center is not None else "")
           + "; --ms-phase sets it)")
    return place_at(pair, phase, how)


def pair_registered(ms_path, pan_path, ratio: int | None = None, scale: float | None = None, check: bool = True,
                    **options) -> ScenePair:
    """:func:`io.pairing.pair_scene` (same arguments), then :func:`register` (``check``: its
    check of a georeferenced pair against its content)."""
    return register(pair_scene(ms_path, pan_path, ratio, scale, **options), check)
