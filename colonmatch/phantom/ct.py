"""Synthesise the CT colonography scan of a colon phantom.

Per voxel, the signed distance d to the lumen (from the same r(s, θ) as the mesh) sets the
tissue class; partial volume and the scanner's point-spread function are modelled together by
a Gaussian-blurred step, Φ(d / blur), which is exact for a flat wall. Noise is added last.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import ndtr

from colonmatch.io.ct import CTVolume
from colonmatch.phantom.geometry import Colon
from colonmatch.phantom.settings import PhantomSettings

AIR_HU = -1000.0
WALL_HU = 40.0
FAT_HU = -100.0
MUSCLE_HU = 50.0
WALL_MM = 2.5


@dataclasses.dataclass(frozen=True)
class CTTruth:
    air_hu: float
    wall_hu: float
    fat_hu: float
    noise_hu: float
    blur_mm: float
    gas_pocket_center_mm: tuple[float, float, float]
    gas_pocket_radius_mm: float


def make_ct(colon: Colon, settings: PhantomSettings, *, progress=None) -> tuple[CTVolume, CTTruth]:
    """The CT volume (int16-valued float32 HU, identity direction, LPS mm) and its truth."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng([settings.seed, 11])
    sp = np.asarray(settings.spacing_mm, float)
    cl = colon.centerline.points_mm
    r_max = float(colon.radius_knots_mm.max() * 1.1 + 2.0)
    lo, hi = cl.min(0) - r_max, cl.max(0) + r_max
    # Body: an elliptic cylinder (axial slices in x-y) with 25 mm of fat around the colon;
    # 10 mm of outside air at the volume's corners so that segmentation must reject it.
    centre = (lo + hi) / 2
    semi = (hi - lo)[:2] / 2 * 1.25 + 25.0
    vlo = np.concatenate([centre[:2] - semi - 10.0, [lo[2] - 12.0]])
    vhi = np.concatenate([centre[:2] + semi + 10.0, [hi[2] + 12.0]])
    origin = np.floor(vlo)
    shape_xyz = np.ceil((vhi - origin) / sp).astype(int)
    nx, ny, nz = shape_xyz
    tree = cKDTree(cl)
    # A stray gas pocket (small bowel) in the fat, well away from the colon.
    gas_c, gas_r = _gas_pocket(colon, tree, centre, semi, lo, hi, rng)
    x = origin[0] + sp[0] * np.arange(nx)
    y = origin[1] + sp[1] * np.arange(ny)
    hu = np.empty((nz, ny, nx), np.float32)
    xx, yy = np.meshgrid(x, y, indexing="xy")       # (ny, nx)
    ell = ((xx - centre[0]) / semi[0]) ** 2 + ((yy - centre[1]) / semi[1]) ** 2
    # Body outline with a muscle layer 8 mm under the skin.
    rad = np.sqrt(ell)
    edge_mm = (1.0 - rad) * semi.min()
    body = AIR_HU + (FAT_HU - AIR_HU) * ndtr(edge_mm / settings.blur_mm)
    body += (MUSCLE_HU - FAT_HU) * (ndtr(edge_mm / settings.blur_mm) - ndtr((edge_mm - 8.0) / settings.blur_mm))
    for k in range(nz):
        z = origin[2] + sp[2] * k
        sl = body.copy()
        # Only voxels near the axis can be lumen or wall.
        pts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], -1)
        dist, _ = tree.query(pts, distance_upper_bound=r_max + 6.0, workers=-1)
        near = np.isfinite(dist)
        if np.any(near):
            d = colon.signed_distance(pts[near], tree)
            v = sl.ravel()
            v[near] = (AIR_HU + (WALL_HU - AIR_HU) * ndtr(d / settings.blur_mm)
                       + (FAT_HU - WALL_HU) * ndtr((d - WALL_MM) / settings.blur_mm))
            sl = v.reshape(sl.shape)
        dg = np.sqrt((xx - gas_c[0]) ** 2 + (yy - gas_c[1]) ** 2 + (z - gas_c[2]) ** 2) - gas_r
        sl = np.minimum(sl, FAT_HU + (AIR_HU - FAT_HU) * (1 - ndtr(dg / settings.blur_mm)))
        hu[k] = sl
        if progress is not None:
            progress(1)
    hu += rng.normal(0.0, settings.noise_hu, hu.shape).astype(np.float32)
    np.rint(hu, out=hu)
    ct = CTVolume(hu_zyx=hu, spacing_xyz=sp, origin_xyz=origin, direction=np.eye(3))
    truth = CTTruth(AIR_HU, WALL_HU, FAT_HU, settings.noise_hu, settings.blur_mm,
                    tuple(float(v) for v in gas_c), float(gas_r))
    return ct, truth


def _gas_pocket(colon, tree, centre, semi, lo, hi, rng):
    r_wall = float(colon.radius_knots_mm.max() * 1.1)
    for _ in range(2000):
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(lo[2], hi[2])])
        inside = ((p[0] - centre[0]) / (semi[0] - 20)) ** 2 + ((p[1] - centre[1]) / (semi[1] - 20)) ** 2 < 1
        if inside and tree.query(p)[0] > r_wall + 16.0 and lo[2] + 8 < p[2] < hi[2] - 8:
            return p, 6.0
    return np.array([centre[0], centre[1] + semi[1] - 25.0, (lo[2] + hi[2]) / 2]), 5.0
