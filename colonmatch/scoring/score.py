"""Score one OC cloud against every CTC patch with every method (`colonmatch score`).

Entry points: :func:`score` (arrays and objects in, a :class:`ScoreTable` out) and
:func:`score_to_dir` (files in, a score folder out, written atomically by
:mod:`colonmatch.scoring.store`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.cloud import read_cloud, validate_cloud
from colonmatch.registration.methods import Problem, get_method
from colonmatch.registration.settings import ScoreSettings
from colonmatch.scoring.store import write_score_dir
from colonmatch.scoring.table import MethodScores, ScoreTable

DEFAULT_METHODS = ("matcher", "cpd")


def validate_patches(patches, *, source: str = "patches") -> None:
    n = 0 if patches is None else len(np.asarray(patches.centers_mm))
    if n == 0:
        raise InputError(source, "no CTC patches")
    for i in range(n):
        if len(patches.points(i)) < 3:
            raise InputError(source, f"patch {i} has fewer than 3 points")


def score(cloud, patches, *, methods: Sequence[str] = DEFAULT_METHODS, surface=None,
          normals: np.ndarray | None = None, cameras: np.ndarray | None = None,
          settings: ScoreSettings = ScoreSettings()) -> ScoreTable:
    """Register ``cloud`` to every patch with every method.

    Args:
        cloud: (M, 3) array or Open3D PointCloud (normals used when present), any frame/scale.
        patches: a ``colonmatch.ctc.PatchSet`` (or an object with its fields).
        methods: names, see :data:`colonmatch.registration.methods.METHOD_NAMES`.
        surface: the dense CTC surface (Open3D TriangleMesh); default: all patch points.
        cameras: (C, 3) the scope's positions in the cloud's frame (the poses of its frames),
            or None. The matcher counts an alignment that puts them outside the lumen against
            it (needs ``surface``); the paper's CPD and the ICP baselines ignore them.
        settings: every tuning knob (seed, workers, progress bar, per-method settings).
    Returns:
        A :class:`ScoreTable`; sigma in CTC mm, T_ct_oc per patch and method.
    """
    import time

    from colonmatch.registration.init import viewing_direction
    from colonmatch.registration.surface import Surface

    # Unknown names fail before any work; a name given twice is scored once.
    impls = [get_method(m) for m in dict.fromkeys(methods)]
    P, nrm = validate_cloud(cloud, normals)
    validate_patches(patches)
    surf = Surface(surface) if surface is not None else Surface(
        None, np.asarray(patches.points_mm, float))
    if cameras is not None:
        cameras = np.asarray(cameras, float).reshape(-1, 3)
        if not np.all(np.isfinite(cameras)):
            raise InputError("cameras", "camera positions must be finite")
    problem = Problem(P, viewing_direction(P, nrm), patches, surf, settings,
                      faces_camera=nrm is not None, cameras=cameras)
    out = []
    for impl in impls:
        t = time.perf_counter()
        res = impl.run(problem)
        out.append(MethodScores(
            impl.name, sigma=np.array([r.sigma_mm for r in res], float),
            fitness=np.array([r.fitness for r in res], float),
            T_ct_oc=np.array([r.T_target_source for r in res], float),
            time_s=time.perf_counter() - t))
    # What the results depend on, not how they were computed (threads, progress bar).
    as_run = dataclasses.replace(settings, workers=1, progress=False)
    return ScoreTable(tuple(out), np.asarray(patches.centers_mm, float),
                      np.asarray(patches.labels).astype("<U8"),
                      np.asarray(patches.polyp_ids, np.int64),
                      {impl.name: as_run for impl in impls})


def score_files(cloud_path: str | Path, ctc_dir: str | Path, *,
                methods: Sequence[str] = DEFAULT_METHODS, cameras: str | Path | None = None,
                settings: ScoreSettings = ScoreSettings()) -> ScoreTable:
    """Read an OC cloud file and a CTC folder (and ``cameras``, a TUM file of the frames the
    cloud came from, in its frame: `reconstruct`'s poses.txt) and score them; writes nothing."""
    for m in methods:
        get_method(m)
    return _score_inputs(_read_inputs(cloud_path, ctc_dir, cameras), methods, settings)


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """What `score` reads, read once: the cloud (Open3D), the patches, the CTC mesh (a
    :class:`colonmatch.io.ply.Ply`, or None) and the scope positions (C, 3) or None."""

    cloud_path: Path
    cloud: object
    patches: object
    colon: object
    cameras: np.ndarray | None


def _read_inputs(cloud_path, ctc_dir, cameras) -> _Inputs:
    from colonmatch.io.ply import read_ply

    cloud_path, ctc_dir = Path(cloud_path), Path(ctc_dir)
    pcd = read_cloud(cloud_path)
    patches = _load_patches(ctc_dir)
    colon = None
    if (ctc_dir / "colon.ply").is_file():
        colon = read_ply(ctc_dir / "colon.ply")
        if len(colon.faces) == 0:
            raise InputError(ctc_dir / "colon.ply", "the CTC mesh has no triangles")
    C = None
    if cameras is not None:
        from colonmatch.io.trajectory import read_tum

        C = read_tum(cameras)[1][:, :3, 3]
    return _Inputs(cloud_path, pcd, patches, colon, C)


def _score_inputs(inputs: _Inputs, methods: Sequence[str], settings: ScoreSettings) -> ScoreTable:
    from colonmatch.io.ply import to_triangle_mesh

    mesh = None if inputs.colon is None else to_triangle_mesh(inputs.colon)
    P, nrm = validate_cloud(inputs.cloud, source=str(inputs.cloud_path))
    return score(P, inputs.patches, methods=methods, surface=mesh, normals=nrm,
                 cameras=inputs.cameras, settings=settings)


def score_to_dir(cloud_path: str | Path, ctc_dir: str | Path, out_dir: str | Path, *,
                 methods: Sequence[str] = DEFAULT_METHODS, cameras: str | Path | None = None,
                 overwrite: bool = False,
                 settings: ScoreSettings = ScoreSettings()) -> ScoreTable:
    """`colonmatch score`: read the cloud and the CTC folder, score, write ``out_dir``
    (the σ table, and ``slicer/``: :func:`colonmatch.scoring.exports.write_exports`)."""
    from colonmatch.io.atomic import atomic_dir, check_output
    from colonmatch.scoring.exports import write_exports

    out_dir = Path(out_dir)
    for m in methods:
        get_method(m)
    inputs = (cloud_path, ctc_dir) + ((cameras,) if cameras is not None else ())
    check_output(out_dir, inputs=inputs, overwrite=overwrite)     # before the scoring
    read = _read_inputs(cloud_path, ctc_dir, cameras)         # once, for scores and exports
    table = _score_inputs(read, methods, settings)
    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="score") as tmp:
        write_score_dir(tmp, table)
        write_exports(tmp, table, cloud_path=cloud_path, ctc_dir=ctc_dir, cloud=read.cloud,
                      colon=read.colon)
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
