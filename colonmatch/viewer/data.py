"""Load and check a result folder (docs/formats.md) into frozen dataclasses for the viewer.

A result folder is what ``colonmatch run`` writes: ``ctc/`` (colon.ply, patches.npz),
``score/`` (scores.csv, transforms.npz, summary.json) and ``recon/`` (cloud.ply, poses.txt,
reconstruction.json). ``load_result`` also takes the score folder itself, finding ``ctc/``
and ``recon/`` beside it. Required: the mesh, the patches and ``scores.csv``; a missing or
corrupt one raises :class:`InputError` naming it. Everything else is optional: missing, or
a corrupt ``run.json``, ``reconstruction.json`` or ``truth.json``, it is listed in
``ResultData.notes`` and that part is not shown.

What the viewer reads it sends to every connected browser, so it reads only files inside the
result folder and the case folder that ``run.json`` names, checked after resolving ``..``
and symlinks (:class:`Readable`). A ``reconstruction.json`` ``source`` or a ``run.json``
``case`` that points elsewhere is a note, not a read.
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.ply import read_ply
from colonmatch.scoring.store import MethodScores, load_score_dir

__all__ = ["Camera", "MethodScores", "Readable", "ResultData", "ResultPaths", "find_result", "load_result"]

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
        notes: what is missing, corrupt (optional files) or outside the folders the viewer
            reads, and what is not shown because of it (shown in the viewer, not an error).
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

    @property
    def result_dir(self) -> Path:
        """The result folder: the one holding score/ (and run.json, ctc/, recon/)."""
        return self.score.parent


@dataclasses.dataclass(frozen=True)
class Readable:
    """The folders the viewer may read from, resolved: the result folder and the recorded case.

    A path is readable when it resolves (``..`` and every symlink followed) inside one of
    them, so a symlink from the result folder to elsewhere is not.
    """

    roots: tuple[Path, ...]

    def allows(self, path: Path) -> bool:
        try:
            real = path.resolve()
        except (OSError, RuntimeError):        # a symlink loop
            return False
        return any(real.is_relative_to(r) for r in self.roots)

    def outside(self, path: Path, consequence: str) -> str:
        """The note for ``path`` lying outside, and what is not shown because of it."""
        where = " and the case folder" if len(self.roots) > 1 else ""
        return f"{path} is outside the result folder{where}: not read ({consequence})"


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
    readable = Readable((paths.result_dir.resolve(),))
    case = case_dir(paths, notes)
    if case is not None:
        readable = Readable(readable.roots + (case,))
    for name in ("scores.csv", "transforms.npz", "summary.json"):
        _check_inside(paths.score / name, readable)
    ply = read_ply(_need(paths.ctc / "colon.ply", "the CTC mesh", readable))
    if len(ply.faces) == 0:
        raise InputError(paths.ctc / "colon.ply", "the mesh has no triangles")
    vertices = ply.points.astype(np.float32)
    normals = (ply.normals.astype(np.float32) if ply.normals is not None
               else vertex_normals(vertices, ply.faces))
    patches = _load_patches(paths.ctc, readable)
    P = len(patches.centers_mm)
    table = load_score_dir(paths.score, n_patches=P, notes=notes)
    methods, summary = table.methods, table.summary()
    cloud = colors = camera = None
    if paths.recon is None:
        notes.append("no recon/ folder: the OC cloud and cameras are not shown")
    else:
        # The scored cloud (the view around the polyp) when the run cropped one.
        view = paths.score.parent / "crop" / "cloud.ply"
        cloud, colors = _read_cloud(view if view.is_file() else paths.recon / "cloud.ply",
                                    readable, notes)
        camera = _read_camera(paths, case, readable, notes)
    target, diameters = _read_truth(paths, case, readable, notes)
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


def _need(path: Path, what: str, readable: Readable) -> Path:
    if not path.is_file():
        raise InputError(path, f"missing: {what} is needed to show the result")
    return _check_inside(path, readable)


def _check_inside(path: Path, readable: Readable) -> Path:
    """``path``; InputError when it exists but resolves outside (a required file)."""
    if path.exists() and not readable.allows(path):
        raise InputError(path, f"resolves to {path.resolve()}, outside the result folder: not read "
                         "(the viewer reads only the result folder and its case folder)")
    return path


def _optional(path: Path, readable: Readable, notes: list[str], consequence: str) -> bool:
    """Whether the optional file ``path`` is there to read; a note when it is outside."""
    if not path.is_file():
        return False
    if not readable.allows(path):
        notes.append(readable.outside(path, consequence))
        return False
    return True


def _load_patches(ctc: Path, readable: Readable):
    _need(ctc / "patches.npz", "the CTC patches", readable)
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


def _read_cloud(path: Path, readable: Readable, notes: list[str]):
    if not path.is_file():
        notes.append(f"no {path.name}: the OC cloud is not shown")
        return None, None
    if not _optional(path, readable, notes, "the OC cloud is not shown"):
        return None, None
    ply = read_ply(path)
    if len(ply.points) == 0:
        raise InputError(path, "the OC cloud has no points")
    return ply.points.astype(np.float32), ply.colors


def _read_camera(paths: ResultPaths, case: Path | None, readable: Readable,
                 notes: list[str]) -> Camera | None:
    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon.record import RECORD_FILE, load_recon_record

    poses = paths.recon / "poses.txt"
    if not poses.is_file():
        notes.append("no recon/poses.txt: the OC cameras are not shown")
        return None
    if not _optional(poses, readable, notes, "the OC cameras are not shown"):
        return None
    _, T = read_tum(poses)
    fov, aspect, source = None, 4 / 3, None
    no_fov = "the OC cameras are drawn without their field of view"
    record = paths.recon / RECORD_FILE
    if not record.is_file():
        notes.append(f"no {RECORD_FILE}: {no_fov}")
    elif _optional(record, readable, notes, no_fov):
        try:
            info = load_recon_record(paths.recon)
        except InputError as exc:
            notes.append(f"{exc}: {no_fov}")
        else:
            k = info.intrinsics
            fov, aspect = float(2 * np.arctan2(k.height / 2, k.fy)), k.width / k.height
            source = _source(info.source, record, notes)
    frames = _find_frames(paths, len(T), source, case, readable, notes)
    videos = [p for p in (source, case / "video.mp4" if case else None) if p is not None]
    video = None if frames else _find_video(videos, len(T), readable, notes)
    return Camera(T, fov, aspect, frames, video)


def _source(source, record: Path, notes: list[str]) -> Path | None:
    """The reconstruction's recorded frame source (a video or an image folder); a relative
    one is taken from the reconstruction folder, which reconstruction.json names it from."""
    if not isinstance(source, str) or not source:
        notes.append(f"{record}: 'source' is not a path ({source!r}): ignored")
        return None
    return record.parent / source          # an absolute source stays as it is


def _find_video(candidates: list[Path], n: int, readable: Readable, notes: list[str]) -> Path | None:
    """The first readable video among ``candidates`` with ``n`` frames."""
    import cv2

    for path in candidates:
        if not path.is_file() or path.suffix.lower() not in (".mp4", ".avi", ".mov", ".mkv"):
            continue
        if not readable.allows(path):
            notes.append(readable.outside(path, "the OC frames are not shown on the cameras; "
                                                "put them in recon/frames/ to show them"))
            continue
        cap = cv2.VideoCapture(str(path))
        try:
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        if count == n:
            return path
    return None


def _find_frames(paths: ResultPaths, n: int, source: Path | None, case: Path | None,
                 readable: Readable, notes: list[str]) -> tuple[Path, ...]:
    """Frame images for the N poses: recon/frames/, the result's frames/, the recorded
    source, or the case's frames/; images that resolve outside are left out."""
    candidates = [paths.recon / "frames", paths.root / "frames", source,
                  case / "frames" if case is not None else None]
    for d in dict.fromkeys(c for c in candidates if c is not None):
        if not d.is_dir():
            continue
        if not readable.allows(d):
            notes.append(readable.outside(d, "the OC frames are not shown on the cameras; "
                                             "put them in recon/frames/ to show them"))
            continue
        imgs = sorted(p for p in d.iterdir() if p.suffix.lower() in _FRAME_EXT)
        inside = [p for p in imgs if readable.allows(p)]
        if len(inside) < len(imgs):
            notes.append(f"{len(imgs) - len(inside)} images in {d} link outside the result "
                         "folder: not read")
        if len(inside) >= n:
            return tuple(inside[:n])
    return ()


def case_dir(paths: ResultPaths, notes: list[str]) -> Path | None:
    """The case folder ``run.json`` records, resolved, when it is one (``find_case`` says);
    else None, with a note. A relative record is taken from the result folder."""
    from colonmatch.run.case import find_case
    from colonmatch.scoring.store import load_run_record

    run_json = paths.result_dir / "run.json"
    if not run_json.is_file():
        return None
    unread = "the case's frames and truth.json are not read"
    if not Readable((paths.result_dir.resolve(),)).allows(run_json):
        notes.append(f"{run_json} is outside the result folder: not read ({unread})")
        return None
    try:
        recorded = load_run_record(paths.result_dir).case
    except InputError as exc:
        notes.append(f"{exc}: {unread}")
        return None
    if not isinstance(recorded, str) or not recorded:
        notes.append(f"{run_json}: 'case' is not a path ({recorded!r}): {unread}")
        return None
    case = Path(recorded)
    case = case if case.is_absolute() else paths.result_dir / case
    try:
        find_case(case)
    except InputError as exc:
        notes.append(f"{run_json}: 'case' {recorded} is not a case folder ({exc.problem}): {unread}")
        return None
    return case.resolve()


def _read_truth(paths: ResultPaths, case: Path | None, readable: Readable,
                notes: list[str]) -> tuple[int | None, dict]:
    """The sweep's target polyp and the polyps' diameters, from the result's or the case's
    truth.json (the first that reads)."""
    from colonmatch.ctc.annotations import read_annotations

    unshown = "the true polyp and the polyps' diameters are not shown"
    for p in (paths.root / "truth.json", case / "truth.json" if case else None):
        if p is None or not _optional(p, readable, notes, unshown):
            continue
        try:
            truth = read_annotations(p)
        except InputError as exc:
            notes.append(f"{exc}: {unshown}")
            continue
        return truth.target_polyp_id, {q.polyp_id: q.diameter_mm for q in truth.polyps}
    return None, {}
