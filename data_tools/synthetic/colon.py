"""Synthetic colons for tests and benchmarks: a bumpy tube, folds, polyps, patches, OC views.

Stands in for the phantom and CTC stages where those are not wanted (fast tests): the
patch set has the fields of ``colonmatch.ctc.PatchSet`` (docs/formats.md), and the OC-like
cloud is cut as the accuracy benchmark cuts it from a phantom: the wall seen from a camera
15-35 mm from the polyp, within the patch radius, 0.25 mm noise, 3 % outliers, under a
random similarity with scale 0.6-1.8.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.ctc.store import PatchSet


@dataclasses.dataclass(frozen=True)
class SyntheticColon:
    """A tube mesh in CT mm (normals into the lumen) and its polyps."""

    mesh: object                     # open3d.geometry.TriangleMesh
    polyp_centers: np.ndarray        # (K, 3) base centres on the wall
    polyp_normals: np.ndarray        # (K, 3) into the lumen
    polyp_diameters: np.ndarray      # (K,)


def synthetic_colon(seed: int, *, length_mm: float = 200.0, n_polyps: int = 3,
                    step_mm: float = 0.7) -> SyntheticColon:
    """A curved tube of radius 20-30 mm with haustral folds and sessile polyps (6-20 mm)."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length_mm, step_mm)
    # Centreline: a smooth random space curve, parallel-transport frames.
    k = rng.normal(0, 1, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    c = np.stack([s, np.zeros_like(s), np.zeros_like(s)], 1)
    for j in range(3):
        c[:, 1] += 15 * k[j, 0] * np.sin(2 * np.pi * s / (120 + 60 * j) + ph[j, 0])
        c[:, 2] += 15 * k[j, 1] * np.sin(2 * np.pi * s / (140 + 50 * j) + ph[j, 1])
    tang = np.gradient(c, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    n1 = np.zeros_like(c)
    n1[0] = np.cross(tang[0], [0, 0, 1.0])
    n1[0] /= np.linalg.norm(n1[0])
    for i in range(1, len(s)):
        v = n1[i - 1] - tang[i] * (n1[i - 1] @ tang[i])
        n1[i] = v / np.linalg.norm(v)
    n2 = np.cross(tang, n1)
    r0 = 25 + 5 * np.sin(2 * np.pi * s / rng.uniform(60, 120) + rng.uniform(0, 6.3))
    n_theta = int(2 * np.pi * 25 / step_mm)
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    S, TH = np.meshgrid(s, th, indexing="ij")
    r = np.repeat(r0[:, None], n_theta, 1)
    # Haustral folds: crescent ridges every 20-35 mm, 3-8 mm high.
    f = rng.uniform(10, 30)
    while f < length_mm - 10:
        h, th0, span = rng.uniform(3, 8), rng.uniform(0, 2 * np.pi), rng.uniform(1.5, 3.5)
        dth = np.angle(np.exp(1j * (TH - th0)))
        r -= h * np.exp(-0.5 * ((S - f) / 1.5) ** 2) * np.clip(1 - (dth / (span / 2)) ** 2, 0, 1)
        f += rng.uniform(20, 35)
    # Polyps: domes between folds.
    pos = np.sort(rng.uniform(25, length_mm - 25, n_polyps))
    diam = rng.uniform(6, 20, n_polyps)
    pth = rng.uniform(0, 2 * np.pi, n_polyps)
    for ps, pt, d in zip(pos, pth, diam, strict=True):
        i = int(ps / step_mm)
        arc = np.hypot(S - ps, r0[i] * np.angle(np.exp(1j * (TH - pt))))
        r -= 0.35 * d * np.sqrt(np.clip(1 - (arc / (d / 2)) ** 2, 0, 1)) ** 1.5
    V = (c[:, None] + r[..., None] * (np.cos(TH)[..., None] * n1[:, None]
                                      + np.sin(TH)[..., None] * n2[:, None]))
    ns, nt = V.shape[:2]
    a = (np.arange(ns - 1)[:, None] * nt + np.arange(nt)[None]).ravel()
    b = (np.arange(ns - 1)[:, None] * nt + (np.arange(nt)[None] + 1) % nt).ravel()
    tris = np.concatenate([np.stack([a, a + nt, b], 1), np.stack([b, a + nt, b + nt], 1)])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V.reshape(-1, 3)),
                                     o3d.utility.Vector3iVector(tris))
    mesh.compute_vertex_normals()
    nv = np.asarray(mesh.vertex_normals)
    inward = (np.repeat(c, nt, 0) - V.reshape(-1, 3))
    if np.mean((nv * inward).sum(1)) < 0:
        mesh.triangles = o3d.utility.Vector3iVector(tris[:, ::-1])
        mesh.compute_vertex_normals()
    centers, normals = [], []
    for ps, pt in zip(pos, pth, strict=True):
        i = int(ps / step_mm)
        u = np.cos(pt) * n1[i] + np.sin(pt) * n2[i]
        centers.append(c[i] + r0[i] * u)
        normals.append(-u)
    return SyntheticColon(mesh, np.array(centers), np.array(normals), diam)


def extract_patches(colon: SyntheticColon, *, n_patches: int = 370, radius_mm: float = 15.0,
                    seed: int = 0) -> PatchSet:
    """Evenly spread patches (farthest-point centres), one centred on each polyp."""
    V = np.asarray(colon.mesh.vertices)
    Nv = np.asarray(colon.mesh.vertex_normals)
    rng = np.random.default_rng(seed)
    K = len(colon.polyp_centers)
    sel = [int(np.argmin(((V - p) ** 2).sum(1))) for p in colon.polyp_centers]
    d = np.min([((V - V[i]) ** 2).sum(1) for i in sel], 0) if sel else np.full(len(V), np.inf)
    if not sel:
        sel = [int(rng.integers(len(V)))]
        d = ((V - V[sel[0]]) ** 2).sum(1)
    while len(sel) < n_patches:
        i = int(np.argmax(d))
        sel.append(i)
        d = np.minimum(d, ((V - V[i]) ** 2).sum(1))
    offsets, pts, nrm, cen, cn = [0], [], [], [], []
    for i in sel:
        m = (((V - V[i]) ** 2).sum(1) < radius_mm**2) & ((Nv @ Nv[i]) > 0.0)
        pts.append(V[m])
        nrm.append(Nv[m])
        offsets.append(offsets[-1] + int(m.sum()))
        cen.append(V[i])
        n = Nv[m].mean(0)
        cn.append(n / np.linalg.norm(n))
    labels = np.array(["polyp"] * K + ["wall"] * (n_patches - K), dtype="<U8")
    ids = np.array(list(range(K)) + [-1] * (n_patches - K), dtype=np.int64)
    return PatchSet(np.array(cen), np.array(cn), labels, ids, np.array(offsets, np.int64),
                          np.concatenate(pts).astype(np.float32),
                          np.concatenate(nrm).astype(np.float32), float(radius_mm), settings_json="{}")


@dataclasses.dataclass(frozen=True)
class OCView:
    """An OC-like cloud and its truth."""

    points: np.ndarray          # (M, 3) in the OC frame
    normals: np.ndarray         # (M, 3) in the OC frame, towards the camera
    T_ct_oc: np.ndarray         # (4, 4) the true similarity CT mm <- OC
    polyp: int


def random_similarity(rng: np.random.Generator, scale_range=(0.6, 1.8)) -> np.ndarray:
    """A random T_oc_ct: uniform rotation, scale in ``scale_range``, translation up to 100."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from colonmatch.transforms import quat_to_R

    T = np.eye(4)
    T[:3, :3] = rng.uniform(*scale_range) * quat_to_R(q)
    T[:3, 3] = rng.uniform(-100, 100, 3)
    return T


def cut_oc_view(mesh, center: np.ndarray, normal: np.ndarray, *, seed: int,
                radius_mm: float = 15.0, n_points: int = 2000, noise_mm: float = 0.25,
                outliers: float = 0.03, scale_range=(0.6, 1.8), polyp: int = -1,
                distance_mm=(15.0, 35.0), max_tilt_deg: float = 50.0,
                geodesic: bool = False) -> OCView:
    """The wall seen from a camera 15-35 mm from ``center``, within ``radius_mm`` of it; with
    ``geodesic``, within ``radius_mm`` of the polyp's top along the wall, as the run crops a
    reconstruction and the CTC stage cuts its patches (the synthetic colon's patches here
    are Euclidean balls: keep the default with them).

    Rays are cast from the camera (Open3D RaycastingScene), so folds occlude what they hide.
    """
    import open3d as o3d

    from colonmatch.recon.crop import geodesic_from
    from colonmatch.registration.init import axis_rotation
    from colonmatch.transforms import apply_T, look_at

    rng = np.random.default_rng(seed)
    tmesh = o3d.t.geometry.TriangleMesh.from_legacy(mesh)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tmesh)
    a = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    a = axis_rotation(normal, rng.uniform(0, 2 * np.pi)) @ a
    view = axis_rotation(a, np.radians(rng.uniform(0, max_tilt_deg))) @ normal
    eye = center + rng.uniform(*distance_mm) * view
    T_wc = look_at(eye, center, a)
    f = 200.0
    u, v = np.meshgrid(np.arange(-200, 200, 1.0), np.arange(-200, 200, 1.0))
    dirs_c = np.stack([u / f, v / f, np.ones_like(u)], -1).reshape(-1, 3)
    dirs = dirs_c @ T_wc[:3, :3].T
    rays = np.hstack([np.repeat(eye[None], len(dirs), 0), dirs]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = ans["t_hit"].numpy()
    ok = np.isfinite(t_hit)
    P = eye + dirs[ok] * t_hit[ok, None]
    Nrm = ans["primitive_normals"].numpy()[ok]
    Nrm *= -np.sign((Nrm * dirs[ok]).sum(1))[:, None]       # towards the camera
    if geodesic:
        # What the run keeps of a reconstruction (colonmatch.recon.crop): a geodesic disc
        # around the polyp's top, the wall point on the normal through ``center``.
        ray = np.concatenate([center - normal, normal])[None].astype(np.float32)
        t_top = float(scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0])
        top = center - normal + (t_top if np.isfinite(t_top) else 1.0) * normal
        near = ((P - top) ** 2).sum(1) < radius_mm**2
        P, Nrm = P[near], Nrm[near]
        idx = rng.choice(len(P), size=min(3 * n_points, len(P)), replace=False)
        P, Nrm = P[idx], Nrm[idx]
        keep = geodesic_from(P, top, 16) <= radius_mm
    else:
        keep = ((P - center) ** 2).sum(1) < radius_mm**2
    P, Nrm = P[keep], Nrm[keep]
    idx = rng.choice(len(P), size=min(n_points, len(P)), replace=False)
    P, Nrm = P[idx], Nrm[idx]
    P = P + rng.normal(0, noise_mm, P.shape)
    n_out = int(round(outliers * len(P)))
    lo, hi = P.min(0), P.max(0)
    P = np.vstack([P, rng.uniform(lo - 2, hi + 2, (n_out, 3))])
    Nrm = np.vstack([Nrm, np.tile(-view, (n_out, 1))])
    T_oc_ct = random_similarity(rng, scale_range)
    pts_oc = apply_T(T_oc_ct, P)
    nrm_oc = Nrm @ T_oc_ct[:3, :3].T
    nrm_oc /= np.linalg.norm(nrm_oc, axis=1, keepdims=True)
    return OCView(pts_oc, nrm_oc, np.linalg.inv(T_oc_ct), polyp)
