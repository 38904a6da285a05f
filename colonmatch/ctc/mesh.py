"""The colon mesh and its one ray-casting scene: closest points, distances, inside, rays.

Every query against a colon wall goes through :class:`ColonMesh`: the matcher's surface
(``registration/surface.py``), the CTC stage's polyp anchors, the phantom's scope renderer,
the reconstruction's evaluation against the printed wall, and the viewer's picking, residuals
and virtual endoscopy. The Open3D ``RaycastingScene`` (its BVH is the expensive part) is built
once, on the first query or by :meth:`ColonMesh.build`, and then serves them all.

The scene holds the vertices in float32 and the triangles' indices (Open3D's own float32
copy of a legacy mesh is the same numbers): queries are float32, answers are widened to
float64 where a stage computes with them. Everything is in the mesh's frame and unit (CT
physical mm for the CTC colon).
"""

from __future__ import annotations

import threading

import numpy as np

from colonmatch.errors import InputError

__all__ = ["ColonMesh"]


class ColonMesh:
    """A triangle mesh with one Open3D ``RaycastingScene``, built on the first query.

    Queries may come from several threads: the scene is built once under a lock, and
    Open3D's queries hold no per-call state.

    Args:
        vertices: (V, 3) vertex positions (kept as float32, as the scene holds them).
        faces: (F, 3) vertex indices of the triangles.
        vertex_normals: (V, 3) unit normals, or None.

    Raises:
        InputError: an empty mesh, wrong shapes, or faces that index past the vertices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray,
                 vertex_normals: np.ndarray | None = None):
        self.vertices = np.ascontiguousarray(vertices, np.float32)
        self.faces = np.ascontiguousarray(faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise InputError("vertices", f"must be (V, 3) with V > 0, got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError("faces", f"must be (F, 3) with F > 0, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError("faces", f"index outside the {len(self.vertices)} vertices")
        self.vertex_normals = (None if vertex_normals is None
                               else np.ascontiguousarray(vertex_normals, np.float32))
        if self.vertex_normals is not None and self.vertex_normals.shape != self.vertices.shape:
            raise InputError("vertex_normals", f"must be {self.vertices.shape}, got "
                             f"{self.vertex_normals.shape}")
        self._scene = None
        self._lock = threading.Lock()

    @classmethod
    def from_open3d(cls, mesh) -> ColonMesh:
        """The mesh of an ``open3d.geometry.TriangleMesh`` (its vertex normals when it has them)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.triangles),
                   np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None)

    @property
    def scene(self):
        """The ``open3d.t.geometry.RaycastingScene`` of the mesh (built on first use)."""
        return self._scene if self._scene is not None else self.build()

    def build(self):
        """Build the scene now (else the first query does); returns it."""
        with self._lock:
            if self._scene is None:
                import open3d as o3d

                scene = o3d.t.geometry.RaycastingScene()
                scene.add_triangles(o3d.core.Tensor(self.vertices),
                                    o3d.core.Tensor(self.faces.astype(np.uint32)))
                self._scene = scene
        return self._scene

    def closest_points(self, points: np.ndarray, *, chunk: int = 65536
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The closest mesh point of each query point, and its distance.

        One Open3D query per ``chunk`` points: Open3D holds the GIL but spreads a query over
        the cores, so one large call beats many small ones on threads (2.3 against 6 us per
        point at 400 points a call, on a 243k-triangle colon); the chunks keep a signal's
        wait short.

        Args:
            points: (..., 3) query points.

        Returns:
            (closest (..., 3) float64, distance (...) float64).
        """
        import open3d as o3d

        P = np.asarray(points, float)
        flat = P.reshape(-1, 3)
        Q = np.empty_like(flat)
        for a in range(0, len(flat), chunk):
            ans = self.scene.compute_closest_points(
                o3d.core.Tensor(flat[a:a + chunk].astype(np.float32)))
            Q[a:a + chunk] = ans["points"].numpy()
        Q = Q.reshape(P.shape)
        return Q, np.linalg.norm(Q - P, axis=-1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) points → (M,) float64 unsigned distance to the mesh."""
        import open3d as o3d

        points = np.asarray(points, np.float32).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        return self.scene.compute_distance(o3d.core.Tensor(points)).numpy().astype(np.float64)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (..., 3) lies inside the closed mesh (for the colon: in the
        lumen); (...) bool."""
        import open3d as o3d

        flat = np.asarray(points, np.float32).reshape(-1, 3)
        sd = self.scene.compute_signed_distance(o3d.core.Tensor(flat)).numpy()
        return (sd < 0).reshape(np.shape(points)[:-1])

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """Open3D's answer for rays ``origin + t·direction``, as numpy arrays.

        Args:
            origins: (N, 3), or (3,) broadcast to every ray.
            directions: (N, 3); the hit parameter ``t_hit`` is in units of their length.

        Returns:
            ``t_hit`` (N,) float32 (inf where nothing is hit), ``primitive_ids`` (N,) uint32,
            ``primitive_uvs`` (N, 2) float32 (the hit is ``(1 − u − v)·A + u·B + v·C`` of the
            triangle (A, B, C)), ``primitive_normals`` (N, 3) float32.
        """
        import open3d as o3d

        directions = np.asarray(directions)
        rays = np.empty((len(directions), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        # from_numpy shares the buffer: Tensor(rays) copies it element by element, ~50 ms at
        # 960×270, as long as the cast itself on 2 cores.
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        return {k: ans[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs",
                                            "primitive_normals")}

    def first_hit(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """The first point (3,) where the ray ``origin + t·direction`` (t ≥ 0) meets the mesh,
        or None if it misses."""
        origin, direction = np.asarray(origin, float), np.asarray(direction, float)
        t = float(self.cast_rays(origin[None], direction[None])["t_hit"][0])
        return origin + t * direction if np.isfinite(t) else None
