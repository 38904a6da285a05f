"""The OC view around the polyp: crop the fused cloud to the region the sweep fixates.

The paper registers "the 3D reconstructed point cloud around the polyp"; a sweep keeps the
polyp near the image centre, so the point closest (least squares) to all optical axes is the
fixation point. Keeping points within a radius proportional to the camera's distance from it
makes the crop independent of the reconstruction's scale, which is free when the poses were
tracked. ``radius_ratio`` 0.6 crops 15 mm around a polyp seen from 25 mm. The radius is
measured along the surface, as the CTC patches' is: on the paper phantom (ground-truth poses)
that raised CPD's margin to the runner-up patch from 28 % to 114 % and the matcher's from
7 % to 59 %.

Entry point: :func:`crop_view`. The crop folder (``colonmatch crop``, docs/formats.md) is
written by :func:`write_crop` and read back by :func:`load_crop`; :func:`crop_to_dir` goes
from a reconstruction folder to a crop folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Literal

import numpy as np

from colonmatch.errors import InputError

RadiusRule = Literal["ratio", "given"]
RADIUS_RULES = ("ratio", "given")
CLOUD_FILE, META_FILE = "cloud.ply", "crop.json"
# A given radius beyond this many cloud extents is a typo or a unit slip (a larger disc holds
# the whole cloud anyway), and its voxel size would overflow.
MAX_RADIUS_EXTENTS = 10


@dataclasses.dataclass(frozen=True)
class CropSettings:
    """How the OC view is cut out of the fused cloud. Lengths in the cloud's units.

    Attributes:
        radius_ratio: crop radius / median camera-to-fixation distance, used when no radius
            is given (tracked poses, free scale).
        max_points: the crop is voxel-downsampled to about this many points.
        min_points: fewer points within the radius means the reconstruction does not cover
            the polyp: an error, not a crop.
        geodesic: measure the radius along the surface, as the CTC patches are cut; else a
            Euclidean ball.
        graph_neighbours: k of the k-nearest-neighbour graph the geodesic runs over.
    """

    radius_ratio: float = 0.6
    max_points: int = 2500
    min_points: int = 200
    geodesic: bool = True
    graph_neighbours: int = 16

    def __post_init__(self):
        if not (math.isfinite(self.radius_ratio) and self.radius_ratio > 0):
            raise InputError("CropSettings", f"radius_ratio must be positive, got {self.radius_ratio}")
        for name in ("max_points", "min_points", "graph_neighbours"):
            if getattr(self, name) < 1:
                raise InputError("CropSettings", f"{name} must be at least 1, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class CropResult:
    """The cropped OC view.

    Attributes:
        cloud: open3d.geometry.PointCloud, the crop (normals kept when the input had them).
        fixation_world: (3,) the fixated surface point, world frame of the poses.
        radius: crop radius, cloud units (mm for given poses).
        camera_distance: median camera-to-fixation distance, cloud units.
        n_points: points in the crop.
        settings: the settings used.
        radius_rule: ``ratio`` (radius_ratio × camera_distance) or ``given``.
    """

    cloud: object
    fixation_world: np.ndarray
    radius: float
    camera_distance: float
    n_points: int
    settings: CropSettings
    radius_rule: RadiusRule


def fixation_point(T_world_cam: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to every camera's optical axis (z), (N, 4, 4) → (3,)."""
    c = T_world_cam[:, :3, 3]
    d = T_world_cam[:, :3, 2]
    A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(A.sum(0), np.einsum("nij,nj->i", A, c))


def crop_view(cloud, T_world_cam: np.ndarray, *, settings: CropSettings = CropSettings(),
              radius: float | None = None) -> CropResult:
    """Crop and thin an Open3D PointCloud to the view around the fixated polyp.

    Args:
        cloud: open3d.geometry.PointCloud, the fused reconstruction (world frame of the poses).
        T_world_cam: (N, 4, 4) camera-to-world poses of the sweep.
        settings: see :class:`CropSettings`.
        radius: crop radius in cloud units; overrides ``settings.radius_ratio``. For a metric
            cloud, the CTC patch radius in mm, so that both sides of the registration cover
            the same wall.

    Raises:
        InputError: an empty or non-finite cloud, bad poses, or too few points in the crop.
    """
    import open3d as o3d

    pts = np.asarray(cloud.points)
    T_world_cam = np.asarray(T_world_cam, float)
    if len(pts) == 0 or not np.isfinite(pts).all():
        raise InputError("cloud", "empty or holds NaN/inf points")
    if T_world_cam.ndim != 3 or T_world_cam.shape[1:] != (4, 4) or not np.isfinite(T_world_cam).all():
        raise InputError("poses", f"expected finite (N, 4, 4) T_world_cam, got {T_world_cam.shape}")
    if radius is not None and not (math.isfinite(radius) and radius > 0):
        raise InputError("--radius", f"must be a positive length, got {radius}")
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    if radius is not None and extent > 0 and radius > MAX_RADIUS_EXTENTS * extent:
        raise InputError("--radius", f"{radius:g} is not a plausible crop radius: at most "
                         f"{MAX_RADIUS_EXTENTS} x the cloud's extent ({extent:.3g}, the diagonal "
                         "of its bounding box, in the cloud's units)")
    axes = T_world_cam[:, :3, 2]
    # fixation_point's normal matrix, N·I - Σ d dᵀ: singular when every axis is parallel.
    if np.linalg.eigvalsh(len(axes) * np.eye(3) - axes.T @ axes).min() < 1e-9 * len(axes):
        raise InputError("poses", f"the {len(axes)} optical axes are all parallel: no fixated point")
    f = fixation_point(T_world_cam)
    # The fixation point of the axes may float in the lumen: snap to the nearest surface point.
    f = pts[np.argmin(np.linalg.norm(pts - f, axis=1))]
    cam_d = float(np.median(np.linalg.norm(T_world_cam[:, :3, 3] - f, axis=1)))
    rule: RadiusRule = "ratio" if radius is None else "given"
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
    return CropResult(roi, f, radius, cam_d, len(roi.points), settings, rule)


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


def write_crop(folder: str | Path, result: CropResult) -> None:
    """Write ``cloud.ply`` (points + normals) and ``crop.json`` into ``folder``."""
    from colonmatch.io.ply import write_cloud

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_cloud(folder / CLOUD_FILE, result.cloud)
    meta = {"fixation_world": [float(v) for v in result.fixation_world],
            "radius": float(result.radius), "camera_distance": float(result.camera_distance),
            "n_points": int(result.n_points), "radius_rule": result.radius_rule,
            "settings": dataclasses.asdict(result.settings)}
    (folder / META_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")


def load_crop(folder: str | Path) -> CropResult:
    """Read a crop folder written by :func:`write_crop`.

    Raises:
        InputError: naming the folder or file when it is missing, unreadable or inconsistent.
    """
    from colonmatch.io.ply import read_ply, to_point_cloud

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "crop folder not found (make one with `colonmatch crop`)")
    meta_path, cloud_path = folder / META_FILE, folder / CLOUD_FILE
    for p in (meta_path, cloud_path):
        if not p.is_file():
            raise InputError(p, "missing: not a crop folder (make one with `colonmatch crop`)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        fixation = np.asarray(meta["fixation_world"], float)
        radius, cam_d = float(meta["radius"]), float(meta["camera_distance"])
        n_points, rule = int(meta["n_points"]), meta["radius_rule"]
        fields = {f.name for f in dataclasses.fields(CropSettings)}
        if not isinstance(meta["settings"], dict) or set(meta["settings"]) != fields:
            raise ValueError(f"settings must hold exactly {', '.join(sorted(fields))}")
        settings = CropSettings(**meta["settings"])
    except InputError as exc:
        raise InputError(meta_path, f"corrupt crop file: {exc.problem}") from None
    except (ValueError, KeyError, TypeError) as exc:
        what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise InputError(meta_path, f"corrupt crop file: {what}") from None
    if fixation.shape != (3,) or not np.isfinite([*fixation, radius, cam_d]).all() or radius <= 0:
        raise InputError(meta_path, "corrupt crop file: fixation_world must be 3 finite numbers, "
                         "radius and camera_distance finite, radius positive")
    if rule not in RADIUS_RULES:
        raise InputError(meta_path, f"unknown radius_rule {rule!r}; valid: {', '.join(RADIUS_RULES)}")
    cloud = to_point_cloud(read_ply(cloud_path))
    pts = np.asarray(cloud.points)
    if len(pts) == 0:
        raise InputError(cloud_path, "no points read (empty, corrupt or not a point cloud)")
    if not np.isfinite(pts).all():
        raise InputError(cloud_path, "holds NaN or infinite points")
    if len(pts) != n_points:
        raise InputError(cloud_path, f"{len(pts)} points, but {META_FILE} says {n_points}")
    return CropResult(cloud, fixation, radius, cam_d, n_points, settings, rule)


def crop_to_dir(recon_dir: str | Path, out_dir: str | Path, *,
                settings: CropSettings = CropSettings(), radius: float | None = None,
                overwrite: bool = False) -> CropResult:
    """`colonmatch crop`: crop ``recon_dir``'s ``cloud.ply`` by its ``poses.txt`` into ``out_dir``.

    ``out_dir`` is written atomically: on any error nothing of it is left behind, and an
    existing one is replaced only with ``overwrite``.

    Raises:
        InputError: naming the input: a missing or bad reconstruction file, an ``out_dir``
            that exists (without ``overwrite``) or holds ``recon_dir``, too few points.
    """
    from colonmatch.io.atomic import atomic_dir
    from colonmatch.io.ply import read_ply, to_point_cloud
    from colonmatch.io.trajectory import read_tum

    recon_dir, out_dir = Path(recon_dir), Path(out_dir)
    if not recon_dir.is_dir():
        raise InputError(recon_dir, "reconstruction folder not found (make one with "
                         "`colonmatch reconstruct`)")
    cloud_path = recon_dir / CLOUD_FILE
    with atomic_dir(out_dir, overwrite=overwrite, inputs=(recon_dir,), command="crop") as tmp:
        if not cloud_path.is_file():
            raise InputError(cloud_path, "missing: not a reconstruction folder")
        _, T_world_cam = read_tum(recon_dir / "poses.txt")
        cloud = to_point_cloud(read_ply(cloud_path))
        if len(cloud.points) == 0:
            raise InputError(cloud_path, "no points read (empty, corrupt or not a point cloud)")
        try:
            result = crop_view(cloud, T_world_cam, settings=settings, radius=radius)
        except InputError as exc:
            source = {"cloud": cloud_path, "poses": recon_dir / "poses.txt"}.get(exc.source, exc.source)
            raise InputError(source, exc.problem) from None
        write_crop(tmp, result)
    return result
