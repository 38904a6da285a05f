"""Score one OC cloud against every CTC patch with every method (DESIGN.md's `score`).

Entry points: :func:`score` (arrays and objects in, a :class:`ScoreTable` out) and
:func:`score_to_dir` (files in, ``scores.csv``, ``transforms.npz``, ``summary.json`` out,
written atomically per docs/formats.md).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.registration.methods import Problem, get_method
from colonmatch.registration.result import RegistrationResult
from colonmatch.registration.settings import ScoreSettings

DEFAULT_METHODS = ("matcher", "cpd")


@dataclasses.dataclass(frozen=True)
class MethodScores:
    """One method's results over the P patches."""

    method: str
    results: tuple[RegistrationResult, ...]
    time_s: float

    @property
    def sigma(self) -> np.ndarray:
        return np.array([r.sigma_mm for r in self.results])

    @property
    def rank(self) -> np.ndarray:
        """(P,) 1 = lowest sigma."""
        r = np.empty(len(self.results), int)
        r[np.argsort(self.sigma, kind="stable")] = np.arange(1, len(r) + 1)
        return r

    @property
    def T_ct_oc(self) -> np.ndarray:
        return np.array([r.T_target_source for r in self.results])


@dataclasses.dataclass(frozen=True)
class ScoreTable:
    """Every method's sigma per patch, with the patches' identity; ``summary()`` answers."""

    methods: tuple[MethodScores, ...]
    centers_mm: np.ndarray
    labels: np.ndarray
    polyp_ids: np.ndarray
    settings: ScoreSettings

    def __getitem__(self, method: str) -> MethodScores:
        for m in self.methods:
            if m.method == method:
                return m
        raise KeyError(method)

    def summary(self, *, temperature: float = 0.1) -> dict:
        """Per method: "where on the colon?" (all patches) and "which reported polyp?"."""
        return {m.method: _summarise(m, self.polyp_ids, temperature) for m in self.methods}

    def rows(self) -> list[dict]:
        """scores.csv rows (docs/formats.md)."""
        out = []
        for m in self.methods:
            sig, rank = m.sigma, m.rank
            smin = sig.min()
            for i, r in enumerate(m.results):
                c = self.centers_mm[i]
                out.append(dict(patch_id=i, method=m.method, sigma=f"{sig[i]:.6g}",
                                rank=int(rank[i]), sigma_over_min=f"{sig[i] / smin:.6g}",
                                cx=f"{c[0]:.4f}", cy=f"{c[1]:.4f}", cz=f"{c[2]:.4f}",
                                label=str(self.labels[i]), polyp_id=int(self.polyp_ids[i]),
                                fitness=f"{r.fitness:.4f}", time_s=f"{r.time_s:.4f}"))
        return out


def _confidence(sig: np.ndarray, idx: np.ndarray, temperature: float) -> dict:
    """Best of ``idx``, its margin to the runner-up and a softmax over log-sigma."""
    s = sig[idx]
    order = np.argsort(s)
    best = int(idx[order[0]])
    margin = float(s[order[1]] / s[order[0]] - 1) if len(s) > 1 else None
    logit = -np.log(s / s.min()) / temperature
    p = np.exp(logit - logit.max())
    p /= p.sum()
    return dict(patch_id=best, sigma_mm=float(s[order[0]]),
                runner_up_patch_id=int(idx[order[1]]) if len(s) > 1 else None,
                margin=margin, probability=float(p[order[0]]))


def _summarise(m: MethodScores, polyp_ids: np.ndarray, temperature: float) -> dict:
    sig = m.sigma
    all_idx = np.arange(len(sig))
    where = _confidence(sig, all_idx, temperature)
    where["rank_of_best_polyp_patch"] = None
    polyp_idx = np.flatnonzero(polyp_ids >= 0)
    which = None
    if len(polyp_idx):
        which = _confidence(sig, polyp_idx, temperature)
        which["polyp_id"] = int(polyp_ids[which["patch_id"]])
        which["rank_among_all"] = int(m.rank[which["patch_id"]])
        where["rank_of_best_polyp_patch"] = which["rank_among_all"]
    return {"sigma_min_mm": float(sig.min()), "best_patch": where, "which_polyp": which,
            "candidates": {"polyps": [dict(patch_id=int(i), polyp_id=int(polyp_ids[i]),
                                           sigma_mm=float(sig[i]), rank=int(m.rank[i]),
                                           sigma_over_min=float(sig[i] / sig.min()))
                                      for i in polyp_idx]},
            "time_s": m.time_s,
            "probability_temperature": temperature}


def validate_cloud(points, normals=None, *, source: str = "cloud") -> tuple[np.ndarray,
                                                                              np.ndarray | None]:
    """(M, 3) float points (and normals) from an array or Open3D PointCloud, or InputError."""
    if hasattr(points, "points"):     # open3d.geometry.PointCloud
        pcd = points
        points = np.asarray(pcd.points)
        if normals is None and pcd.has_normals():
            normals = np.asarray(pcd.normals)
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(source, f"expected (N, 3) points, got shape {P.shape}")
    if len(P) == 0:
        raise InputError(source, "the cloud is empty")
    if not np.isfinite(P).all():
        raise InputError(source, f"{int((~np.isfinite(P).all(1)).sum())} points hold NaN or inf")
    if len(P) < 10:
        raise InputError(source, f"only {len(P)} points; registration needs at least 10")
    sv = np.linalg.svd(P - P.mean(0), compute_uv=False)
    if sv[1] <= 1e-6 * max(sv[0], 1e-300):
        raise InputError(source, "the points are collinear (or all equal): no surface to match")
    if normals is not None:
        normals = np.asarray(normals, float)
        if normals.shape != P.shape or not np.isfinite(normals).all():
            normals = None
    return P, normals


def validate_patches(patches, *, source: str = "patches") -> None:
    n = 0 if patches is None else len(np.asarray(patches.centers_mm))
    if n == 0:
        raise InputError(source, "no CTC patches")
    for i in range(n):
        if len(patches.points(i)) < 3:
            raise InputError(source, f"patch {i} has fewer than 3 points")


def score(cloud, patches, *, methods: Sequence[str] = DEFAULT_METHODS, surface=None,
          normals: np.ndarray | None = None, settings: ScoreSettings = ScoreSettings()) -> ScoreTable:
    """Register ``cloud`` to every patch with every method.

    Args:
        cloud: (M, 3) array or Open3D PointCloud (normals used when present), any frame/scale.
        patches: a ``colonmatch.ctc.PatchSet`` (or an object with its fields).
        methods: names, see :data:`colonmatch.registration.methods.METHOD_NAMES`.
        surface: the dense CTC surface (Open3D TriangleMesh); default: all patch points.
        settings: every tuning knob (seed, workers, progress bar, per-method settings).
    Returns:
        A :class:`ScoreTable`; sigma in CTC mm, T_ct_oc per patch and method.
    """
    import time

    from colonmatch.registration.init import viewing_direction
    from colonmatch.registration.surface import Surface

    impls = [get_method(m) for m in methods]     # unknown names fail before any work
    P, nrm = validate_cloud(cloud, normals)
    validate_patches(patches)
    surf = Surface(surface) if surface is not None else Surface(
        None, np.asarray(patches.points_mm, float))
    problem = Problem(P, viewing_direction(P, nrm), patches, surf, settings,
                      faces_camera=nrm is not None)
    out = []
    for impl in impls:
        t = time.perf_counter()
        res = impl.run(problem)
        out.append(MethodScores(impl.name, tuple(res), time.perf_counter() - t))
    return ScoreTable(tuple(out), np.asarray(patches.centers_mm, float),
                      np.asarray(patches.labels), np.asarray(patches.polyp_ids), settings)


def write_table(table: ScoreTable, out: Path) -> None:
    """scores.csv, transforms.npz, summary.json into the folder ``out``."""
    import csv

    rows = table.rows()
    with open(out / "scores.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    np.savez_compressed(out / "transforms.npz", **{m.method: m.T_ct_oc for m in table.methods})
    summary = {"methods": table.summary(),
               "settings": json.loads(json.dumps(dataclasses.asdict(table.settings)))}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))


def score_to_dir(cloud_path: str | Path, ctc_dir: str | Path, out_dir: str | Path, *,
                 methods: Sequence[str] = DEFAULT_METHODS, overwrite: bool = False,
                 settings: ScoreSettings = ScoreSettings()) -> ScoreTable:
    """`colonmatch score`: read the cloud and the CTC folder, score, write ``out_dir``."""
    import open3d as o3d

    from colonmatch.io.atomic import atomic_dir

    cloud_path, ctc_dir, out_dir = Path(cloud_path), Path(ctc_dir), Path(out_dir)
    for m in methods:
        get_method(m)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise InputError(out_dir, "output folder exists and is not empty (pass --overwrite)")
    if not cloud_path.is_file():
        raise InputError(cloud_path, "no such file")
    pcd = o3d.io.read_point_cloud(str(cloud_path))
    if len(pcd.points) == 0:
        raise InputError(cloud_path, "no points read (empty or not a point cloud)")
    patches = _load_patches(ctc_dir)
    mesh = None
    if (ctc_dir / "colon.ply").is_file():
        mesh = o3d.io.read_triangle_mesh(str(ctc_dir / "colon.ply"))
    try:
        P, nrm = validate_cloud(pcd, source=str(cloud_path))
    except InputError as e:
        raise InputError(cloud_path, e.problem) from None
    table = score(P, patches, methods=methods, surface=mesh, normals=nrm, settings=settings)
    with atomic_dir(out_dir, overwrite=overwrite) as tmp:
        write_table(table, tmp)
    return table


def _load_patches(ctc_dir: Path):
    if not ctc_dir.is_dir():
        raise InputError(ctc_dir, "no such folder")
    if not (ctc_dir / "patches.npz").is_file():
        raise InputError(ctc_dir, "no patches.npz: not a CTC folder (run `colonmatch ctc`)")
    from colonmatch.ctc import load_patches

    patches = load_patches(ctc_dir)
    validate_patches(patches, source=str(ctc_dir / "patches.npz"))
    return patches
