"""A small, well-formed result folder (docs/formats.md) for the viewer's tests and timings.

A straight tube along x (radius 25 mm, normals into the lumen), patch centres on a spiral
over its wall, two polyp patches (polyp 1: 15 mm, the sweep's target; polyp 2: 8 mm), fake
σ per method with a known minimum (``cpd`` at polyp 1, ``icp-point`` elsewhere), transforms
that carry the OC cloud onto each patch, a short camera sweep and tiny frame images. Needs
no other stage of the pipeline.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

RADIUS_MM = 25.0
LENGTH_MM = 200.0


@dataclasses.dataclass(frozen=True)
class SyntheticResult:
    """Where the result was written and its known answers."""

    root: Path
    n_vertices: int
    n_patches: int
    polyp_patches: dict          # polyp id → patch index
    best: dict                   # method → patch index of the lowest σ


def make_result_dir(out: str | Path, *, n_patches: int = 40, n_theta: int = 64, n_len: int = 80,
                    n_frames: int = 6, seed: int = 0, frames: bool = True) -> SyntheticResult:
    """Write ``out/{ctc,score,recon}`` and ``out/truth.json``; returns the known answers.

    ``n_theta × n_len`` is the vertex count (400 × 500 = 200k for the timing benchmark).
    """
    rng = np.random.default_rng(seed)
    out = Path(out)
    for d in ("ctc", "score", "recon"):
        (out / d).mkdir(parents=True, exist_ok=True)

    # Tube mesh: vertices on rings along x, normals pointing at the axis (into the lumen).
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    x = np.linspace(0, LENGTH_MM, n_len)
    X, TH = np.meshgrid(x, th, indexing="ij")
    V = np.stack([X.ravel(), RADIUS_MM * np.cos(TH.ravel()), RADIUS_MM * np.sin(TH.ravel())], 1)
    N = -np.stack([np.zeros(len(V)), np.cos(TH.ravel()), np.sin(TH.ravel())], 1)
    i, j = np.meshgrid(np.arange(n_len - 1), np.arange(n_theta), indexing="ij")
    a, b = i * n_theta + j, i * n_theta + (j + 1) % n_theta
    c, d = a + n_theta, b + n_theta
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    write_ply(out / "ctc" / "colon.ply", V, N, F)

    # Patches on a spiral over the wall; two of them are polyps.
    s = (np.arange(n_patches) + 0.5) / n_patches
    ang = s * 2 * np.pi * 7.3
    centers = np.stack([10 + s * (LENGTH_MM - 20), RADIUS_MM * np.cos(ang), RADIUS_MM * np.sin(ang)], 1)
    normals = -np.stack([np.zeros(n_patches), np.cos(ang), np.sin(ang)], 1)
    labels = np.array(["wall"] * n_patches, "<U8")
    labels[::7] = "fold"
    polyp_ids = np.full(n_patches, -1, np.int64)
    polyp_patches = {1: n_patches // 3, 2: (2 * n_patches) // 3}
    for pid, k in polyp_patches.items():
        labels[k], polyp_ids[k] = "polyp", pid
    _write_patches(out / "ctc", centers, normals, labels, polyp_ids, rng)

    # Fake σ: cpd lowest at polyp 1 (σ 0.5, polyp 2 at 3.9×, as in the paper's Table 1);
    # icp-point lowest at the last patch, so the two heatmaps differ.
    methods = {"cpd": 2.0 + rng.uniform(0, 2, n_patches), "icp-point": 1.0 + 0.02 * np.arange(n_patches)[::-1]}
    methods["cpd"][polyp_patches[1]], methods["cpd"][polyp_patches[2]] = 0.5, 0.5 * 3.9
    best = {m: int(np.argmin(sig)) for m, sig in methods.items()}

    # OC cloud: a cap of wall around its own origin, z towards the camera; T_ct_oc carries it
    # onto each patch (z → the patch normal), with a scale as a monocular reconstruction has.
    u = rng.uniform(-1, 1, (400, 2)) * 8
    cloud = np.column_stack([u, 0.02 * (u ** 2).sum(1)]).astype(np.float32)
    scale = 1.3
    T = np.stack([_patch_frame(centers[k], normals[k], scale) for k in range(n_patches)])
    transforms = {m: T for m in methods}
    _write_scores(out / "score", methods, centers, labels, polyp_ids, transforms)
    write_ply(out / "recon" / "cloud.ply", cloud, None, None,
              colors=np.tile(np.array([[230, 120, 90]], np.uint8), (len(cloud), 1)))

    # Camera sweep in the OC frame: 20 mm in front of the cap, looking at it.
    from colonmatch.io.intrinsics import Intrinsics
    from colonmatch.io.trajectory import write_tum
    from colonmatch.recon.record import ReconRecord, write_recon_record
    from colonmatch.transforms import look_at

    eyes = np.column_stack([np.linspace(-4, 4, n_frames), np.zeros(n_frames), np.full(n_frames, 20.0)])
    T_oc_cam = np.stack([look_at(e, np.zeros(3), np.array([0, 1.0, 0])) for e in eyes])
    write_tum(out / "recon" / "poses.txt", np.arange(n_frames, dtype=float), T_oc_cam)
    write_recon_record(out / "recon", ReconRecord(
        source="frames", poses="tracked",
        intrinsics=Intrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5),
        depth_range=(10.0, 40.0), reference_frames=tuple(range(n_frames)), n_points=len(cloud),
        voxel_size=0.2, settings={}, timings_s={}))
    if frames:
        _write_frames(out / "recon" / "frames", n_frames, 64, 48)
    truth = {"polyps": [{"id": pid, "diameter_mm": d, "base_center": centers[polyp_patches[pid]].tolist()}
                        for pid, d in ((1, 15.0), (2, 8.0))],
             "target_polyp_id": 1}
    (out / "truth.json").write_text(json.dumps(truth), encoding="utf-8")
    return SyntheticResult(out, len(V), n_patches, polyp_patches, best)


def write_ply(path: Path, points: np.ndarray, normals: np.ndarray | None, faces: np.ndarray | None,
              *, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY, the layout Open3D writes."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    v = np.zeros(len(points), fields)
    v["x"], v["y"], v["z"] = np.asarray(points, np.float32).T
    if normals is not None:
        v["nx"], v["ny"], v["nz"] = np.asarray(normals, np.float32).T
    if colors is not None:
        v["red"], v["green"], v["blue"] = np.asarray(colors, np.uint8).T
    types = {"<f4": "float", "u1": "uchar"}
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    head += [f"property {types[t]} {n}" for n, t in fields]
    body = v.tobytes()
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        f = np.zeros(len(faces), [("n", "u1"), ("v", "<i4", (3,))])
        f["n"], f["v"] = 3, faces
        body += f.tobytes()
    path.write_bytes(("\n".join(head + ["end_header"]) + "\n").encode() + body)


def _patch_frame(center: np.ndarray, normal: np.ndarray, scale: float) -> np.ndarray:
    z = normal / np.linalg.norm(normal)
    x = np.cross([1.0, 0, 0], z) if abs(z[0]) < 0.9 else np.cross([0, 1.0, 0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = scale * np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = center
    return T


def _write_patches(ctc: Path, centers, normals, labels, polyp_ids, rng) -> None:
    pts = [c + rng.normal(0, 2, (30, 3)) for c in centers]
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int64)
    P = np.concatenate(pts).astype(np.float32)
    np.savez_compressed(
        ctc / "patches.npz", centers_mm=centers.astype(np.float64), normals=normals.astype(np.float64),
        labels=labels, polyp_ids=polyp_ids, offsets=offsets, points_mm=P,
        point_normals=np.repeat(normals, 30, 0).astype(np.float32), radius_mm=np.float64(10.0),
        settings_json=np.str_("{}"))
    lines = ["patch_id,cx,cy,cz,nx,ny,nz,n_points,label,polyp_id"]
    for k, (c, n) in enumerate(zip(centers, normals, strict=True)):
        lines.append(f"{k},{c[0]:.4f},{c[1]:.4f},{c[2]:.4f},{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},30,"
                     f"{labels[k]},{polyp_ids[k]}")
    (ctc / "patches.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_scores(score: Path, methods, centers, labels, polyp_ids, transforms) -> None:
    from colonmatch.scoring.store import MethodScores, ScoreTable, write_score_dir

    table = ScoreTable(
        tuple(MethodScores(m, sigma=np.asarray(sig, float), fitness=np.full(len(sig), 0.9),
                           T_ct_oc=transforms.get(m), time_s=0.01 * len(sig))
              for m, sig in methods.items()),
        np.asarray(centers, float), np.asarray(labels, "<U8"), np.asarray(polyp_ids, np.int64),
        {m: {} for m in methods})
    write_score_dir(score, table)


def _write_frames(folder: Path, n: int, w: int, h: int) -> None:
    import zlib

    folder.mkdir(exist_ok=True)
    for k in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = 200
        img[..., 1] = np.linspace(40, 200, w)[None, :].astype(np.uint8)
        img[h // 3: 2 * h // 3, (k * 7) % w: (k * 7) % w + 8] = (255, 230, 200)
        (folder / f"{k:06d}.png").write_bytes(_png(img, zlib))


def _png(img: np.ndarray, zlib) -> bytes:
    import struct

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    h, w, _ = img.shape
    raw = b"".join(b"\0" + img[r].tobytes() for r in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))
