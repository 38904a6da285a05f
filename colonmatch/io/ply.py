"""The one PLY reader and writer (ascii and binary) for meshes and point clouds, in numpy.

Every PLY the pipeline reads goes through :func:`read_ply`: the CTC mesh, the reconstructed
and cropped clouds, a user's OC cloud. Open3D's own reader only prints "Read PLY failed" on a
truncated file and returns points of uninitialised memory; this one checks the body against
the header (a binary file must hold exactly what its header declares), finite coordinates and
face indices, and names the file in one :class:`InputError`. It also spares the viewer
Open3D's import (2-3 s on a busy 2-core machine). :func:`to_point_cloud` and
:func:`to_triangle_mesh` hand the arrays to Open3D where a stage needs its objects.

Every PLY the pipeline writes goes through :func:`write_ply` (binary little-endian):
:func:`write_cloud` and :func:`write_mesh` write Open3D objects in exactly the bytes Open3D's
own writer gives them (``cloud.ply``, ``colon.ply``), the Slicer exports add their header
comments.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np

from colonmatch.errors import InputError

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


@dataclasses.dataclass(frozen=True)
class Ply:
    """What a PLY file holds, in the file's own frame and units.

    Attributes:
        points: (N, 3) float64 vertex positions (as stored, widened).
        normals: (N, 3) float64 vertex normals, or None.
        colors: (N, 3) uint8 vertex colours, or None.
        faces: (F, 3) int32 triangles (polygons are fanned), (0, 3) for a point cloud.
    """

    points: np.ndarray
    normals: np.ndarray | None
    colors: np.ndarray | None
    faces: np.ndarray


def read_ply(path: str | Path) -> Ply:
    """Read a PLY file.

    Raises:
        InputError: naming the file when it is missing, truncated or not a PLY.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(path, "not a PLY file (no 'ply ... end_header' header)")
    body_start = data.index(b"\n", end) + 1
    fmt, elements = _parse_header(data[:end].decode("ascii", "replace"), path)
    try:
        if fmt == "ascii":
            arrays = _read_ascii(data[body_start:], elements)
        else:
            arrays = _read_binary(data, body_start, elements, "<" if fmt.startswith("binary_little") else ">")
    except (ValueError, IndexError) as exc:
        raise InputError(path, f"corrupt or truncated PLY ({exc})") from None
    return _to_ply(arrays, path)


def _parse_header(text: str, path: Path) -> tuple[str, list]:
    fmt = None
    elements: list = []    # [name, count, [(prop, dtype) | (prop, count_dtype, item_dtype)]]
    for line in text.splitlines()[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            elements.append([w[1], int(w[2]), []])
        elif w[0] == "property" and elements:
            if w[1] == "list":
                elements[-1][2].append((w[4], _TYPES[w[2]], _TYPES[w[3]]))
            elif w[1] in _TYPES:
                elements[-1][2].append((w[2], _TYPES[w[1]]))
            else:
                raise InputError(path, f"unknown PLY property type {w[1]!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(path, f"unknown PLY format {fmt!r}")
    return fmt, elements


def _read_binary(data: bytes, pos: int, elements: list, bo: str) -> dict:
    out = {}
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):
            dt = np.dtype([(p[0], bo + p[1]) for p in props])
            if pos + count * dt.itemsize > len(data):
                raise ValueError(f"element {name!r} runs past the end of the file")
            out[name] = np.frombuffer(data, dt, count, pos)
            pos += count * dt.itemsize
        elif len(props) == 1 and count:
            # A face list: fast path when every polygon has the same vertex count.
            _, cdt, idt = props[0]
            n = int(np.frombuffer(data, bo + cdt, 1, pos)[0])
            dt = np.dtype([("n", bo + cdt), ("v", bo + idt, (n,))])
            rows = np.frombuffer(data, dt, count, pos) if pos + count * dt.itemsize <= len(data) else None
            if rows is not None and np.all(rows["n"] == n):
                out[name] = {props[0][0]: rows["v"]}
                pos += count * dt.itemsize
            else:
                lists = []
                for _ in range(count):
                    k = int(np.frombuffer(data, bo + cdt, 1, pos)[0])
                    pos += np.dtype(cdt).itemsize
                    lists.append(np.frombuffer(data, bo + idt, k, pos))
                    pos += k * np.dtype(idt).itemsize
                out[name] = {props[0][0]: lists}
        elif count:
            raise ValueError(f"element {name!r} mixes lists with other properties")
    if pos != len(data):
        raise ValueError(f"{len(data) - pos} bytes after the last element the header declares")
    return out


def _read_ascii(body: bytes, elements: list) -> dict:
    lines = body.decode("ascii", "replace").splitlines()
    out, i = {}, 0
    for name, count, props in elements:
        rows = lines[i:i + count]
        if len(rows) < count:
            raise ValueError(f"element {name!r} has {len(rows)} of {count} lines")
        i += count
        if all(len(p) == 2 for p in props):
            a = np.loadtxt(rows, ndmin=2) if count else np.zeros((0, len(props)))
            out[name] = {p[0]: a[:, j].astype(p[1]) for j, p in enumerate(props)}
        else:
            out[name] = {props[0][0]: [np.array(r.split()[1:], int) for r in rows]}
    return out


def _to_ply(arrays: dict, path: Path) -> Ply:
    v = arrays.get("vertex")
    if v is None or not all(k in _names(v) for k in "xyz"):
        raise InputError(path, "no vertex x, y, z in the PLY file")
    pts = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
    nrm = np.stack([v["nx"], v["ny"], v["nz"]], 1).astype(np.float64) \
        if all(k in _names(v) for k in ("nx", "ny", "nz")) else None
    col = None
    for keys in (("red", "green", "blue"), ("r", "g", "b")):
        if all(k in _names(v) for k in keys):
            c = np.stack([v[k] for k in keys], 1)
            col = (np.clip(c, 0, 1) * 255).astype(np.uint8) if c.dtype.kind == "f" else c.astype(np.uint8)
    faces = np.zeros((0, 3), np.int32)
    f = arrays.get("face")
    if f is not None:
        key = "vertex_indices" if "vertex_indices" in _names(f) else next(iter(_names(f)), None)
        rows = f[key] if key else []
        if isinstance(rows, np.ndarray) and rows.ndim == 2 and rows.shape[1] == 3:
            faces = rows.astype(np.int32)
        elif len(rows):
            tris = [np.stack([np.full(len(r) - 2, r[0]), r[1:-1], r[2:]], 1) for r in rows if len(r) >= 3]
            faces = np.concatenate(tris).astype(np.int32) if tris else faces
    if len(faces) and (faces.min() < 0 or faces.max() >= len(pts)):
        raise InputError(path, "corrupt PLY: face indices outside the vertex list")
    if not np.isfinite(pts).all():
        raise InputError(path, "corrupt PLY: vertices hold NaN or inf")
    return Ply(pts, nrm, col, faces)


def _names(element) -> tuple[str, ...]:
    return element.dtype.names if isinstance(element, np.ndarray) else tuple(element)


def to_point_cloud(ply: Ply):
    """An Open3D PointCloud of the PLY's vertices (normals and colours when present)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ply.points))
    if ply.normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(ply.normals)
    if ply.colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(ply.colors / 255.0)
    return pcd


def to_triangle_mesh(ply: Ply):
    """An Open3D TriangleMesh of the PLY's vertices and faces (vertex normals when present)."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(ply.points),
                                     o3d.utility.Vector3iVector(ply.faces))
    if ply.normals is not None:
        mesh.vertex_normals = o3d.utility.Vector3dVector(ply.normals)
    return mesh


# The header comment Open3D's writer puts in every file: cloud.ply and colon.ply carry it, so
# that they are the same bytes whichever writer made them.
OPEN3D_COMMENT = "Created by Open3D"
_PLY_NAMES = {"<f8": "double", "<f4": "float", "u1": "uchar"}


def write_ply(path: str | Path, points: np.ndarray, normals: np.ndarray | None = None,
              faces: np.ndarray | None = None, *, colors: np.ndarray | None = None,
              comments: tuple[str, ...] = (), float_type: Literal["double", "float"] = "double"
              ) -> None:
    """Write a point cloud or a triangle mesh as binary little-endian PLY.

    The layout is Open3D's: vertex x, y, z, then nx, ny, nz, then uchar red, green, blue;
    faces as ``list uchar uint vertex_indices``; ``comments`` after the format line (Slicer
    reads ``SPACE=LPS`` there).

    Args:
        path: the file to write.
        points: (N, 3) vertex positions.
        normals: (N, 3) vertex normals, or None.
        faces: (F, 3) triangles (vertex indices), or None for a point cloud.
        colors: (N, 3) uint8 vertex colours, or None.
        comments: header comment lines, without the ``comment`` keyword.
        float_type: ``double`` (float64) or ``float`` (float32) coordinates and normals.
    """
    if float_type not in ("double", "float"):
        raise ValueError(f"float_type must be 'double' or 'float', got {float_type!r}")
    f = "<f8" if float_type == "double" else "<f4"
    fields = [("x", f), ("y", f), ("z", f)]
    if normals is not None:
        fields += [("nx", f), ("ny", f), ("nz", f)]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    v = np.zeros(len(points), fields)
    v["x"], v["y"], v["z"] = np.asarray(points).T
    if normals is not None:
        v["nx"], v["ny"], v["nz"] = np.asarray(normals).T
    if colors is not None:
        v["red"], v["green"], v["blue"] = np.asarray(colors, np.uint8).T
    head = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
            f"element vertex {len(points)}", *(f"property {_PLY_NAMES[t]} {n}" for n, t in fields)]
    body = v.tobytes()
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar uint vertex_indices"]
        rows = np.zeros(len(faces), [("n", "u1"), ("v", "<u4", (3,))])
        rows["n"], rows["v"] = 3, faces
        body += rows.tobytes()
    Path(path).write_bytes(("\n".join(head + ["end_header"]) + "\n").encode("ascii") + body)


def write_cloud(path: str | Path, cloud) -> None:
    """An Open3D PointCloud as ``o3d.io.write_point_cloud`` writes it, byte for byte
    (binary; normals and colours when the cloud has them)."""
    write_ply(path, np.asarray(cloud.points),
              np.asarray(cloud.normals) if cloud.has_normals() else None,
              colors=_open3d_colors(cloud.colors) if cloud.has_colors() else None,
              comments=(OPEN3D_COMMENT,))


def write_mesh(path: str | Path, mesh) -> None:
    """An Open3D TriangleMesh as ``o3d.io.write_triangle_mesh(..., write_ascii=False)`` writes
    it, byte for byte (vertex normals and colours when the mesh has them)."""
    write_ply(path, np.asarray(mesh.vertices),
              np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None,
              np.asarray(mesh.triangles),
              colors=_open3d_colors(mesh.vertex_colors) if mesh.has_vertex_colors() else None,
              comments=(OPEN3D_COMMENT,))


def _open3d_colors(colors) -> np.ndarray:
    """(N, 3) float colours in [0, 1] → uint8 as Open3D rounds them: clamped, then C's
    ``round`` (half away from zero, not numpy's half to even)."""
    x = np.clip(np.asarray(colors, np.float64), 0.0, 1.0) * 255.0
    r = np.floor(x)
    return (r + (x - r >= 0.5)).astype(np.uint8)
