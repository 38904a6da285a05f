"""A binary glTF (GLB) of a vertex-coloured, double-sided triangle mesh, for viser's ``add_glb``.

viser's ``add_mesh_simple`` takes one colour and ``add_mesh_trimesh`` is single-sided; a GLB
whose material says ``"doubleSided": true`` gives both, so the colon reads from outside and
from inside the lumen. Written directly with numpy (no trimesh): the 200k-vertex colon
packs in milliseconds.
"""

from __future__ import annotations

import json
import struct

import numpy as np

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear light (IEC 61966-2-1)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


_SRGB_TO_LINEAR16 = np.round(srgb_to_linear(np.arange(256) / 255) * 65535).astype(np.uint16)


def mesh_glb(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, *,
             normals: np.ndarray | None = None, double_sided: bool = True,
             roughness: float = 0.85) -> bytes:
    """Pack a mesh into GLB bytes (glTF 2.0).

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) triangle vertex indices.
        colors: (V, 3) uint8 sRGB vertex colours. glTF's COLOR_0 is linear, so they are
            stored linearised as normalised uint16 RGBA (8 bits would band the dark end).
        normals: (V, 3) unit vertex normals, or None to let the client shade flat.
        double_sided: mark the material double-sided.
        roughness: PBR roughness; metallic is 0.
    """
    V = len(vertices)
    pos = np.ascontiguousarray(vertices, np.float32).reshape(V, 3)
    col = np.full((V, 4), 65535, np.uint16)
    col[:, :3] = _SRGB_TO_LINEAR16[np.asarray(colors, np.uint8).reshape(V, 3)]
    idx = np.ascontiguousarray(faces, np.uint32).reshape(-1)
    if len(idx) and int(idx.max()) >= V:
        raise ValueError(f"face index {int(idx.max())} out of range for {V} vertices")
    attrs: list[tuple[str, np.ndarray, int, str, bool]] = [("POSITION", pos, _FLOAT, "VEC3", False)]
    if normals is not None:
        attrs.append(("NORMAL", np.ascontiguousarray(normals, np.float32).reshape(V, 3),
                      _FLOAT, "VEC3", False))
    attrs.append(("COLOR_0", col, _USHORT, "VEC4", True))

    blobs, views, accessors, offset = [], [], [], 0
    for name, arr, ctype, atype, normalized in [*attrs, ("indices", idx, _UINT, "SCALAR", False)]:
        data = arr.tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data),
                      "target": _ELEMENT_ARRAY_BUFFER if name == "indices" else _ARRAY_BUFFER})
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": len(arr), "type": atype}
        if normalized:
            acc["normalized"] = True
        if name == "POSITION":
            acc["min"] = pos.min(0).tolist() if V else [0, 0, 0]
            acc["max"] = pos.max(0).tolist() if V else [0, 0, 0]
        accessors.append(acc)
        pad = (-len(data)) % 4
        blobs.append(data + b"\0" * pad)
        offset += len(data) + pad
    attributes = {name: i for i, (name, *_rest) in enumerate(attrs)}
    gltf = {
        "asset": {"version": "2.0", "generator": "colonmatch.viewer"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": len(accessors) - 1,
                                    "material": 0, "mode": 4}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1],
                                                "metallicFactor": 0.0, "roughnessFactor": roughness},
                       "doubleSided": bool(double_sided)}],
        "buffers": [{"byteLength": offset}],
        "bufferViews": views,
        "accessors": accessors,
    }
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)


def read_glb_json(glb: bytes) -> dict:
    """The glTF JSON chunk of GLB bytes (for tests and checks)."""
    magic, version, _ = struct.unpack_from("<4sII", glb, 0)
    if magic != b"glTF" or version != 2:
        raise ValueError("not a glTF 2.0 GLB")
    n, kind = struct.unpack_from("<I4s", glb, 12)
    if kind != b"JSON":
        raise ValueError("GLB's first chunk is not JSON")
    return json.loads(glb[20:20 + n])
