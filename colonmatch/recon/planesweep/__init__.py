"""Multi-view plane sweep (Collins 1996; Yang & Pollefeys 2005), the paper's dense-depth step.

Fronto-parallel planes ``z = d`` in the reference camera are swept, uniformly in inverse
depth. For each plane every view is warped into the reference by the plane-induced
homography and a per-pixel dissimilarity across the views is accumulated:

* ``"variance"`` — the paper's cost (Roth et al. 2014, eq. 1–2):
  ζ = (1/N_V) Σ_i I_iᵀI_i − sᵀs with s = (1/N_V) Σ_i I_i, the variance across views.
* ``"zncc"`` — 1 − mean zero-mean normalised cross-correlation between the reference and
  each view. Every image is normalised once by its local mean and deviation (the window
  of the aggregation) before warping, so that ZNCC costs one warp and one accumulate per
  view and plane, like the variance; it ignores the smooth gain and offset changes of a
  light that moves with the scope.

The cost is aggregated over a box window, the depth is the argmin over planes refined by a
parabola through the neighbouring planes, and each pixel gets a confidence from the ratio
of the best cost to the best cost away from it. Pixels that are ambiguous, textureless,
specular, seen by too few views or at the ends of the range are NaN.

The package, one file per step: ``operands`` (what each image contributes, ZNCC
normalisation and quantisation), ``geometry`` (plane homographies, the views' footprints),
``warps`` (the affine form of a view's plane warps), ``costs`` (one plane's aggregated
cost), ``minima`` (the running minima over the planes, depth selection) and ``sweep``
(settings, the thread driver and :func:`plane_sweep`).
"""

from colonmatch.recon.planesweep.geometry import inverse_depth_planes, plane_homography
from colonmatch.recon.planesweep.minima import SweepMinima, select_depth
from colonmatch.recon.planesweep.operands import COSTS, CostName, Operands, sweep_operands
from colonmatch.recon.planesweep.sweep import DepthMap, SweepSettings, plane_sweep, sweep

__all__ = [
    "COSTS",
    "CostName",
    "DepthMap",
    "Operands",
    "SweepMinima",
    "SweepSettings",
    "inverse_depth_planes",
    "plane_homography",
    "plane_sweep",
    "select_depth",
    "sweep",
    "sweep_operands",
]
