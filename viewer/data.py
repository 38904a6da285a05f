"""Load and check a result folder (docs/formats.md) into frozen dataclasses for the viewer.

A result folder is what ``colonmatch run`` writes: ``ctc/`` (colon.ply, patches.npz),
``score/`` (scores.csv, transforms.npz, summary.json) and ``recon/`` (cloud.ply, poses.txt,
reconstruction.json). ``load_result`` also takes the score folder itself, finding ``ctc/``
and ``recon/`` beside it. Required: the mesh, the patches and ``scores.csv``; everything
else is optional and listed in ``ResultData.notes`` when missing. A present but corrupt file
raises :class:`InputError` naming it.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.ply import read_ply
from colonmatch.scoring.store import MethodScores, load_score_dir

__all__ = ["Camera", "MethodScores", "ResultData", "ResultPaths", "find_result", "load_result"]

_SCORE_NAMES = ("score", "scores", "scoring")
_RECON_NAMES = ("recon", "reconstruct", "reconstruction")
_CTC_NAMES = ("ctc",)
_REQUIRED_COLUMNS = ("patch_id", "method", "sigma")
_FRAME_EXT = (".png", ".jpg", ".jpeg")


@dataclasses.dataclass(frozen=True)
class Camera:
    """The OC sweep: poses in the reconstruction's frame, intrinsics, optional frame images.

    Attributes:
        T_oc_cam: (N, 4, 4) camera-to-OC-world poses (TUM ``T_world_cam`` of poses.txt).
        fov_y: vertical field of view, radians (None when no intrinsics were found).
        aspect: width / height.
        frames: N image paths (or empty when no frames were found).
        video: the reconstruction's source video when there are no image files and its frame
            count matches the poses (frame ``j`` is pose ``j``), else None.
    """

    T_oc_cam: np.ndarray
    fov_y: float | None
    aspect: float
    frames: tuple[Path, ...]
    video: Path | None = None


@dataclasses.dataclass(frozen=True)
class ResultData:
    """Everything the viewer shows, in CT physical mm (LPS) unless said otherwise.

    Attributes:
        root: the folder given.
        vertices: (V, 3) float32 colon mesh vertices.
        faces: (F, 3) int32 triangles.
        vertex_normals: (V, 3) float32 unit normals into the lumen.
        centers_mm: (P, 3) patch centres.
        normals: (P, 3) patch normals, into the lumen.
        labels: (P,) ``polyp`` / ``fold`` / ``wall``.
        polyp_ids: (P,) annotated polyp id, -1 when none.
        methods: per method σ, rank and transforms, in scores.csv order.
        summary: method → its answer (:class:`colonmatch.scoring.answers.MethodSummary`).
        cloud_oc: (M, 3) float32 OC cloud in its own frame, or None.
        cloud_colors: (M, 3) uint8 colours of the cloud, or None.
        camera: the OC sweep, or None.
        target_polyp_id: the polyp the OC sweep looks at (truth.json), or None.
        polyp_diameters: polyp id → diameter in mm, where known.
        scores_csv: the scores.csv path (offered for download).
        notes: what is missing (shown in the viewer, not an error).
    """

    root: Path
    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    centers_mm: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    polyp_ids: np.ndarray
    methods: tuple[MethodScores, ...]
    summary: dict
    cloud_oc: np.ndarray | None
    cloud_colors: np.ndarray | None
    camera: Camera | None
    target_polyp_id: int | None
    polyp_diameters: dict
    scores_csv: Path
    notes: tuple[str, ...]

    @property
    def method_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.methods)

    def method(self, name: str) -> MethodScores:
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(f"unknown method {name!r}; valid: {', '.join(self.method_names)}")

    def correct_patch(self, method: MethodScores | None = None) -> int | None:
        """The patch of the true polyp (truth.json's target); None when no target is known.
        The same for every method (the argument is accepted for symmetry with the panels)."""
        from colonmatch.scoring.answers import correct_patch

        return correct_patch(self.polyp_ids, self.target_polyp_id)


@dataclasses.dataclass(frozen=True)
class ResultPaths:
    root: Path
    ctc: Path
    score: Path
    recon: Path | None


def find_result(root: str | Path) -> ResultPaths:
    """Locate the ctc, score and recon folders of a result folder (or of a score folder)."""
    root = Path(root)
    if not root.exists():
        raise InputError(root, "result folder not found")
    if not root.is_dir():
        raise InputError(root, "not a folder (give the result folder that `colonmatch run` wrote)")
    if (root / "scores.csv").is_file():
        score, base = root, root.parent
    else:
        score = _first_dir(root, _SCORE_NAMES)
        base = root
        if score is None:
            raise InputError(root, "no scores.csv here and no score/ folder: not a result folder "
                             "(make one with `colonmatch run` or `colonmatch score`)")
    ctc = _first_dir(base, _CTC_NAMES) or (base if (base / "colon.ply").is_file() else None)
    if ctc is None:
        raise InputError(root, f"no ctc/ folder (colon.ply, patches.npz) next to {score}")
    return ResultPaths(root, ctc, score, _first_dir(base, _RECON_NAMES))


def load_result(root: str | Path) -> ResultData:
    """Read a result folder.

    Raises:
        InputError: naming the missing or corrupt file.
    """
    paths = find_result(root)
    notes: list[str] = []
    ply = read_ply(_need(paths.ctc / "colon.ply", "the CTC mesh"))
    if len(ply.faces) == 0:
        raise InputError(paths.ctc / "colon.ply", "the mesh has no triangles")
    vertices = ply.points.astype(np.float32)
    normals = (ply.normals.astype(np.float32) if ply.normals is not None
               else vertex_normals(vertices, ply.faces))
    patches = _load_patches(paths.ctc)
    P = len(patches.centers_mm)
    table = load_score_dir(paths.score, n_patches=P, notes=notes)
    methods, summary = table.methods, table.summary()
    cloud = colors = camera = None
    if paths.recon is None:
        notes.append("no recon/ folder: the OC cloud and cameras are not shown")
    else:
        # The scored cloud (the view around the polyp) when the run cropped one.
        view = paths.score.parent / "crop" / "cloud.ply"
        cloud, colors = _read_cloud(view if view.is_file() else paths.recon / "cloud.ply", notes)
        camera = _read_camera(paths, notes)
    target, diameters = _read_truth(paths)
    return ResultData(
        root=paths.root, vertices=vertices, faces=ply.faces, vertex_normals=normals,
        centers_mm=np.asarray(patches.centers_mm, float), normals=np.asarray(patches.normals, float),
        labels=np.asarray(patches.labels).astype(str), polyp_ids=np.asarray(patches.polyp_ids, np.int64),
        methods=methods, summary=summary, cloud_oc=cloud, cloud_colors=colors, camera=camera,
        target_polyp_id=target, polyp_diameters=diameters, scores_csv=paths.score / "scores.csv",
        notes=tuple(notes))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 area-weighted unit vertex normals, following the faces' winding."""
    v = vertices.astype(np.float64)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for j in range(3):
        np.add.at(n, faces[:, j], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)


def _first_dir(base: Path, names: tuple[str, ...]) -> Path | None:
    return next((base / n for n in names if (base / n).is_dir()), None)


def _need(path: Path, what: str) -> Path:
    if not path.is_file():
        raise InputError(path, f"missing: {what} is needed to show the result")
    return path


def _load_patches(ctc: Path):
    _need(ctc / "patches.npz", "the CTC patches")
    try:
        from colonmatch.ctc import load_patches
    except ImportError:      # the CTC stage is not installed: read the npz per docs/formats.md
        return _load_patches_npz(ctc / "patches.npz")
    return load_patches(ctc)


def _load_patches_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in ("centers_mm", "normals", "labels", "polyp_ids")}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(path, f"unreadable patches file ({type(exc).__name__}: {exc})") from None
    return type("Patches", (), d)


def _read_json(path: Path, notes: list[str]):
    if not path.is_file():
        notes.append(f"no {path.name}")
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"corrupt JSON ({exc})") from None


def _read_cloud(path: Path, notes: list[str]):
    if not path.is_file():
        notes.append(f"no {path.name}: the OC cloud is not shown")
        return None, None
    ply = read_ply(path)
    if len(ply.points) == 0:
        raise InputError(path, "the OC cloud has no points")
    return ply.points.astype(np.float32), ply.colors


def _read_camera(paths: ResultPaths, notes: list[str]) -> Camera | None:
    from colonmatch.io.trajectory import read_tum

    poses = paths.recon / "poses.txt"
    if not poses.is_file():
        notes.append("no recon/poses.txt: the OC cameras are not shown")
        return None
    _, T = read_tum(poses)
    from colonmatch.recon.record import RECORD_FILE, load_recon_record

    fov, aspect, source = None, 4 / 3, None
    if (paths.recon / RECORD_FILE).is_file():
        info = load_recon_record(paths.recon)
        k = info.intrinsics
        fov, aspect, source = float(2 * np.arctan2(k.height / 2, k.fy)), k.width / k.height, info.source
    else:
        notes.append(f"no {RECORD_FILE}: the OC cameras are drawn without their field of view")
    frames = _find_frames(paths, len(T), source)
    video = None if frames else _find_video(source, len(T))
    return Camera(T, fov, aspect, frames, video)


def _find_video(source: str | None, n: int) -> Path | None:
    if source is None:
        return None
    source = Path(source)
    if not source.is_file() or source.suffix.lower() not in (".mp4", ".avi", ".mov", ".mkv"):
        return None
    import cv2

    cap = cv2.VideoCapture(str(source))
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return source if count == n else None


def _find_frames(paths: ResultPaths, n: int, source: str | None) -> tuple[Path, ...]:
    """Frame images for the N poses: recon/frames/, the result's frames/, or the case's."""
    candidates = [paths.recon / "frames", paths.root / "frames"]
    if source:
        candidates.append(Path(source))
    case = _case_dir(paths)
    if case is not None:
        candidates.append(case / "frames")
    for d in candidates:
        if d.is_dir():
            imgs = sorted(p for p in d.iterdir() if p.suffix.lower() in _FRAME_EXT)
            if len(imgs) >= n:
                return tuple(imgs[:n])
    return ()


def _case_dir(paths: ResultPaths) -> Path | None:
    from colonmatch.scoring.store import load_run_record

    if (paths.score.parent / "run.json").is_file():
        case = Path(load_run_record(paths.score.parent).case)
        if case.is_dir():
            return case
    sibling = paths.root.parent / "case"
    return sibling if sibling.is_dir() else None


def _read_truth(paths: ResultPaths) -> tuple[int | None, dict]:
    """The sweep's target polyp and the polyps' diameters, from the case's truth.json."""
    from colonmatch.ctc.annotations import read_annotations

    case = _case_dir(paths)
    for p in (paths.root / "truth.json", case / "truth.json" if case else None):
        if p is not None and p.is_file():
            truth = read_annotations(p)
            return truth.target_polyp_id, {q.polyp_id: q.diameter_mm for q in truth.polyps}
    return None, {}
