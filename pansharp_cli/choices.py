"""The names every option list is built from, in one light module (no torch, no rasterio).

The CLI builds its choice types from these tuples, so that ``pansharp --version`` and
``--help`` start without importing torch; each library module re-exports the names it owns
(``classical.METHODS``, ``groups.GROUPS`` …) and checks against them.
"""

from __future__ import annotations

METHODS = ("interp", "brovey", "gs", "hcs", "mtf-glp-hpm", "mtf-glp-fs", "bdsd-pc", "awlp")  # methods/: classical, glp, bdsd, awlp
BASES = ("interp", "mtf-glp-hpm")  # what a network adds its detail to (methods/glp.py: HPMBase)
REAL_DEFAULT = "mtf-glp-hpm"  # infer's default on a real pair learns on this base; --fast gives it alone (docs/guide/infer.md: "The default")
QUICK_STEPS = 300  # the steps of that default adaptation (docs/guide/infer.md, "The default": about a minute on 2 CPU cores)
HCS_MODES = ("smart", "naive")  # methods/classical.py
GROUPS = ("shift", "rotation", "scale", "similarity", "affine", "pan-tilt", "perspective", "homography")  # transforms/groups.py
LOSSES = ("gdd", "zpnn", "ssq", "pangan", "wald", "supervised", "mc", "spectral")  # learn/objectives.py
PADDINGS = ("reflect", "circular")  # physics/operators.py
SRF_MODES = ("average", "fixed", "regress")  # physics/operators.py
SENSOR_NAMES = ("QB", "IKONOS", "GE1", "WV2", "WV3", "Pleiades", "generic")  # sensors.SENSORS, in its order
PREPARE_MODES = ("simulate", "full", "reduced")  # pipelines/prepare.py
PROTOCOLS = ("tool", "toolbox")  # prepare --mode reduced: pansharp's degradation, or the toolboxes' Wald protocol
NOISE = ("auto", "none", "poisson")  # pipelines/train.py
TRAIN_SRF = ("average", "fixed", "regress", "joint")  # pipelines/train.py
PRECISIONS = ("fp32", "tf32", "bf16", "auto")  # learn/precision.py
SHARPNESS_MODES = ("nominal", "pan")  # physics/sharpness.py: a network's product at the MS sensor's nominal MTF, or all the pan's detail
ALIGN_MODES = ("geo", "pixels")  # io/pairing.py: by the geotransforms, or by the pixel grids alone
