"""The OC view around the polyp: crop the fused cloud to the region the sweep fixates.

The paper registers "the 3D reconstructed point cloud around the polyp"; a sweep keeps the
polyp near the image centre, so the point closest (least squares) to all optical axes is the
fixation point. Keeping points within a radius proportional to the camera's distance from it
makes the crop independent of the reconstruction's scale, which is free when the poses were
tracked. ``radius_ratio`` 0.6 crops 15 mm around a polyp seen from 25 mm. The radius is
measured along the surface, as the CTC patches' is: on the paper phantom (ground-truth poses)
that raised CPD's margin to the runner-up patch from 28 % to 114 % and the matcher's from
7 % to 59 %.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class ROISettings:
    radius_ratio: float = 0.6       # crop radius / median camera-to-fixation distance
    max_points: int = 2500          # voxel-downsampled to about this many points
    min_points: int = 200
    geodesic: bool = True           # radius along the surface, as the CTC patches are cut
    graph_neighbours: int = 16      # k of the k-nearest-neighbour graph for the geodesic


@dataclasses.dataclass(frozen=True)
class ROIResult:
    fixation_world: np.ndarray      # (3,)
    radius: float                   # in the cloud's units
    camera_distance: float          # median, cloud units
    n_points: int


def fixation_point(T_world_cam: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to every camera's optical axis (z), (N, 4, 4) → (3,)."""
    c = T_world_cam[:, :3, 3]
    d = T_world_cam[:, :3, 2]
    A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(A.sum(0), np.einsum("nij,nj->i", A, c))


def crop_to_roi(cloud, T_world_cam: np.ndarray, *, settings: ROISettings = ROISettings(),
                radius: float | None = None):
    """Crop and thin an Open3D PointCloud to the view around the fixated polyp.

    ``radius`` (cloud units) overrides ``settings.radius_ratio`` — for a metric cloud, the
    CTC patch radius in mm, so that both sides of the registration cover the same wall.

    Returns:
        (cropped PointCloud with normals, ROIResult).
    """
    import open3d as o3d

    from colonmatch.errors import InputError

    pts = np.asarray(cloud.points)
    f = fixation_point(T_world_cam)
    # The fixation point of the axes may float in the lumen: snap to the nearest surface point.
    f = pts[np.argmin(np.linalg.norm(pts - f, axis=1))]
    cam_d = float(np.median(np.linalg.norm(T_world_cam[:, :3, 3] - f, axis=1)))
    radius = settings.radius_ratio * cam_d if radius is None else float(radius)

    def enough(n: int, how: str) -> None:
        if n < settings.min_points:
            raise InputError("cloud", f"only {n} reconstructed points within {radius:.3g} of the "
                             f"fixated point{how}: the reconstruction does not cover the polyp")

    keep = np.flatnonzero(np.linalg.norm(pts - f, axis=1) <= radius)
    enough(len(keep), "")
    roi = cloud.select_by_index(o3d.utility.IntVector(keep.tolist()))
    if len(keep) > settings.max_points:
        # Voxel size for about max_points points on a surface patch: area / n = voxel².
        voxel = np.sqrt(np.pi * radius**2 / settings.max_points)
        thin = roi.voxel_down_sample(voxel)
        # A tilted or bumpy surface meets more voxels than its projected area: correct once.
        if len(thin.points) > 1.2 * settings.max_points:
            thin = roi.voxel_down_sample(voxel * np.sqrt(len(thin.points) / settings.max_points))
        roi = thin
    if settings.geodesic:
        d = geodesic_from(np.asarray(roi.points), f, settings.graph_neighbours)
        inside = np.flatnonzero(d <= radius)
        enough(len(inside), " along the surface")
        roi = roi.select_by_index(o3d.utility.IntVector(inside.tolist()))
    return roi, ROIResult(f, radius, cam_d, len(roi.points))


def geodesic_from(points: np.ndarray, source: np.ndarray, k: int) -> np.ndarray:
    """(N,) distance from ``source`` (3,) to each of the (N, 3) points along the surface they
    sample: Dijkstra over their k-nearest-neighbour graph, started at the nearest point.

    The CTC patches are geodesic discs (colonmatch.ctc.patches); a Euclidean ball around a
    polyp reaches farther out over the wall than the disc does, because the dome's arc uses
    up the disc's radius (a 15 mm polyp 6 mm high: about 2 mm farther), and those points
    have nothing to match on the polyp's own patch.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    dist, idx = tree.query(points, k=min(k + 1, len(points)))
    rows = np.repeat(np.arange(len(points)), idx.shape[1] - 1)
    g = coo_matrix((dist[:, 1:].ravel(), (rows, idx[:, 1:].ravel())), shape=(len(points),) * 2)
    start = int(tree.query(source)[1])
    d = dijkstra(g.tocsr(), directed=False, indices=start)
    # Points the graph cannot reach lie across an occlusion edge (the wall behind a
    # pedunculated polyp's head, seen past its rim): the path between is hidden, so they are
    # measured straight. Without this, a side view of a stalked polyp cropped to its head.
    return np.where(np.isfinite(d), d, np.linalg.norm(points - points[start], axis=1))
