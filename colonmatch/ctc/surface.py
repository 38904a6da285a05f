"""The colon surface: marching cubes at the half-way level, in CT physical mm (LPS).

The iso-surface is taken where the HU field crosses ``surface_level_hu`` (linear interpolation
along voxel edges: sub-voxel), only inside the lumen's region so that other air (outside,
lungs, stray gas) leaves no surface. The region is the built-in lumen's or, with a user's lumen
mask, the one around the mask's air (``colonmatch.ctc.segment.lumen_from_mask``): in both cases
the wall is where the CT itself crosses the level, never a mask's voxel boundary, so a mask
drawn a voxel off, or one that covers the wall too, places the wall where the built-in does.
Vertices go from array order (z, y, x) to index order (x, y, z), then through the CT's own
index-to-physical map (origin + direction @ spacing), which is the one map every other stage
uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.ctc.segment import Lumen
from colonmatch.ctc.settings import CTCSettings
from colonmatch.io.ct import CTVolume

# Pieces of surface smaller than this are stray fragments, not colon (mm^2); a 5 mm polyp
# head cut off from its stalk at the air threshold still has about 80 mm^2.
MIN_PIECE_AREA_MM2 = 10.0


@dataclasses.dataclass(frozen=True)
class ExtractedSurface:
    """What :func:`extract_surface` made: the colon wall, an Open3D ``TriangleMesh`` with
    vertex normals into the lumen, and its sizes.

    Attributes:
        mesh: open3d.geometry.TriangleMesh in CT physical mm.
        n_triangles_marching_cubes: size before cleaning, smoothing and decimation.
        area_mm2: surface area of ``mesh``.
    """

    mesh: object
    n_triangles_marching_cubes: int
    area_mm2: float


def extract_surface(ct: CTVolume, lumen: Lumen, *, settings: CTCSettings = CTCSettings()) -> ExtractedSurface:
    """Marching cubes, stray pieces removed, Taubin smoothing, decimation, normals into the lumen."""
    import open3d as o3d
    from skimage import measure

    level = settings.surface_level_hu
    hu = ct.hu_zyx[lumen.box_zyx]
    # Outside the region, tissue (air -1000 HU mirrored about the level): the level is then
    # crossed only at the colon's own wall.
    field = np.where(lumen.region_zyx, hu, np.float32(2 * level + 1000.0))
    field = field.astype(np.float32, copy=False)
    # Unit spacing: vertices in continuous index units, mapped to mm by the CT's own map below
    # (the same as passing the reversed spacing, but direction is applied in one place).
    verts_zyx, faces, normals_zyx, _ = measure.marching_cubes(
        field, level, gradient_direction="descent", allow_degenerate=False)
    del field
    offset_zyx = np.array([s.start for s in lumen.box_zyx], float)
    verts_mm = ct.index_to_physical((verts_zyx + offset_zyx)[:, ::-1])
    # The returned normals are HU gradients in index space, pointing down the gradient (into
    # the air); a gradient maps to physical space by the inverse transpose of the index map.
    A = ct.direction * ct.spacing_xyz
    into_lumen = normals_zyx[:, ::-1] @ np.linalg.inv(A)
    faces = _orient(verts_mm, faces, into_lumen)
    n_mc = len(faces)
    del verts_zyx, normals_zyx, into_lumen
    verts_mm, faces = _drop_fragments(verts_mm, faces)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts_mm),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    if settings.taubin_iterations > 0:
        mesh = mesh.filter_smooth_taubin(number_of_iterations=settings.taubin_iterations)
    if len(faces) > settings.target_triangles:
        mesh = _decimate(mesh, settings.target_triangles)
    mesh.compute_triangle_normals()
    mesh.compute_vertex_normals()
    return ExtractedSurface(mesh=mesh, n_triangles_marching_cubes=n_mc, area_mm2=float(mesh.get_surface_area()))


def _decimate(mesh, target_triangles: int):
    import open3d as o3d

    V, F = decimate(np.asarray(mesh.vertices), np.asarray(mesh.triangles), target_triangles)
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32)))


def decimate(vertices: np.ndarray, faces: np.ndarray, target_triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric-error decimation of (V, 3) / (F, 3) arrays to about ``target_triangles``.

    Fast-Quadric-Mesh-Simplification: 0.7 s where Open3D's takes 6-8 s at 500k triangles; the
    tests check that accuracy and winding (normals into the lumen) survive it. Open borders,
    where the colon leaves the image, stay put.
    """
    import fast_simplification

    if len(faces) <= target_triangles:
        return vertices, faces
    V, F = fast_simplification.simplify(np.asarray(vertices, np.float64), np.asarray(faces, np.int32),
                                        target_count=target_triangles, preserve_border=True)
    return _drop_fragments(V, _non_degenerate(F))


def _orient(verts: np.ndarray, faces: np.ndarray, into_lumen: np.ndarray) -> np.ndarray:
    """Wind every face so that its normal points into the lumen.

    Marching cubes winds all faces alike, but a direction matrix with det < 0 (a flipped axis)
    and the z,y,x to x,y,z swap each mirror the winding, so it is checked, not assumed.
    """
    tri = verts[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    agree = np.einsum("ij,ij->i", face_n, into_lumen[faces].sum(1))
    if np.count_nonzero(agree < 0) > np.count_nonzero(agree > 0):
        faces = faces[:, [0, 2, 1]]
    return faces


def _non_degenerate(faces: np.ndarray) -> np.ndarray:
    f = np.asarray(faces)
    return f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]


def _drop_fragments(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove connected pieces under MIN_PIECE_AREA_MM2 and unused vertices (numpy and scipy:
    Open3D's cluster_connected_triangles takes seconds at this size)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
    n_comp, comp = connected_components(graph, directed=False)
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    piece = comp[faces[:, 0]]
    piece_area = np.bincount(piece, weights=area, minlength=n_comp)
    faces = faces[piece_area[piece] >= MIN_PIECE_AREA_MM2]
    used = np.zeros(n, bool)
    used[faces.ravel()] = True
    new_index = np.cumsum(used) - 1
    return verts[used], new_index[faces]
