"""Load and check a result folder (docs/formats.md) into frozen dataclasses for the viewer.

A result folder is what ``colonmatch run`` writes: ``ctc/`` (colon.ply, patches.npz),
``score/`` (scores.csv, transforms.npz, summary.json) and ``recon/`` (cloud.ply, poses.txt,
reconstruction.json). ``load_result`` also takes the score folder itself, finding ``ctc/``
and ``recon/`` beside it (:class:`colonmatch.run.folders.ResultFolder`). Required: the mesh,
the patches and ``scores.csv``; a missing or corrupt one raises :class:`InputError` naming it.
Everything else is optional: missing, or a corrupt ``run.json``, ``reconstruction.json`` or
``truth.json``, it is listed in ``ResultData.notes`` and that part is not shown.

What the viewer reads it sends to every connected browser, so it reads only files inside the
result folder and the case folder that ``run.json`` names, checked after resolving ``..``
and symlinks (:class:`colonmatch.run.folders.Readable`). A ``reconstruction.json``
``source`` or a ``run.json`` ``case`` that points elsewhere is a note, not a read.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.ctc import PatchSet, load_patches
from colonmatch.errors import InputError
from colonmatch.io.ply import read_ply
from colonmatch.io.video import IMAGE_SUFFIXES, VIDEO_SUFFIXES, natural_key
from colonmatch.run.folders import Readable, ResultFolder
from colonmatch.scoring import MethodScores, load_score_dir, summarise_table

__all__ = ["Camera", "MethodScores", "ResultData", "load_result", "result_folder"]

_NO_FRAMES = "the OC frames are not shown on the cameras; put them in recon/frames/ to show them"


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
        folder: the result folder's stages and case (what may be read from them).
        vertices: (V, 3) float32 colon mesh vertices.
        faces: (F, 3) int32 triangles.
        vertex_normals: (V, 3) float32 unit normals into the lumen.
        centers_mm: (P, 3) patch centres.
        normals: (P, 3) patch normals, into the lumen.
        labels: (P,) ``polyp`` / ``fold`` / ``wall``.
        polyp_ids: (P,) annotated polyp id, -1 when none.
        patches: the CTC patches (their points outline a patch on the CT slices).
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
    folder: ResultFolder
    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    centers_mm: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    polyp_ids: np.ndarray
    patches: PatchSet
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


def load_result(root: str | Path) -> ResultData:
    """Read a result folder.

    Raises:
        InputError: naming the missing or corrupt file.
    """
    folder = ResultFolder.open(root)
    notes = list(folder.notes)
    readable = folder.readable
    for name in ("scores.csv", "transforms.npz", "summary.json"):
        readable.required(folder.score / name)
    ply = read_ply(_need(folder.ctc / "colon.ply", "the CTC mesh", readable))
    if len(ply.faces) == 0:
        raise InputError(folder.ctc / "colon.ply", "the mesh has no triangles")
    vertices = ply.points.astype(np.float32)
    normals = (ply.normals.astype(np.float32) if ply.normals is not None
               else vertex_normals(vertices, ply.faces))
    _need(folder.ctc / "patches.npz", "the CTC patches", readable)
    patches = load_patches(folder.ctc)
    P = len(patches.centers_mm)
    table = load_score_dir(folder.score, n_patches=P, notes=notes)
    methods, summary = table.methods, summarise_table(table)
    cloud = colors = camera = None
    if folder.recon is None:
        notes.append("no recon/ folder: the OC cloud and cameras are not shown")
    else:
        # The scored cloud (the view around the polyp) when the run cropped one.
        view = folder.crop / "cloud.ply" if folder.crop is not None else None
        cloud, colors = _read_cloud(view if view is not None and view.is_file()
                                    else folder.recon / "cloud.ply", readable, notes)
        camera = _read_camera(folder, readable, notes)
    target, diameters = _read_truth(folder, readable, notes)
    return ResultData(
        root=folder.given, folder=folder, vertices=vertices, faces=ply.faces,
        vertex_normals=normals, centers_mm=np.asarray(patches.centers_mm, float),
        normals=np.asarray(patches.normals, float), labels=np.asarray(patches.labels).astype(str),
        polyp_ids=np.asarray(patches.polyp_ids, np.int64), patches=patches, methods=methods,
        summary=summary, cloud_oc=cloud, cloud_colors=colors, camera=camera,
        target_polyp_id=target, polyp_diameters=diameters,
        scores_csv=folder.score / "scores.csv", notes=tuple(notes))


def result_folder(result) -> ResultFolder:
    """The :class:`ResultFolder` of ``result``: a path (a result folder or its score folder),
    a ``ResultFolder``, or a :class:`ResultData`."""
    if isinstance(result, ResultFolder):
        return result
    if isinstance(result, ResultData):
        return result.folder
    return ResultFolder.open(result)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 area-weighted unit vertex normals, following the faces' winding."""
    v = vertices.astype(np.float64)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for j in range(3):
        np.add.at(n, faces[:, j], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)


def _need(path: Path, what: str, readable: Readable) -> Path:
    if not path.is_file():
        raise InputError(path, f"missing: {what} is needed to show the result")
    return readable.required(path)


def _read_cloud(path: Path, readable: Readable, notes: list[str]):
    if not path.is_file():
        notes.append(f"no {path.name}: the OC cloud is not shown")
        return None, None
    if not readable.optional(path, notes, "the OC cloud is not shown"):
        return None, None
    ply = read_ply(path)
    if len(ply.points) == 0:
        raise InputError(path, "the OC cloud has no points")
    return ply.points.astype(np.float32), ply.colors


def _read_camera(folder: ResultFolder, readable: Readable, notes: list[str]) -> Camera | None:
    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon.record import RECORD_FILE, load_recon_record

    poses = folder.recon / "poses.txt"
    if not poses.is_file():
        notes.append("no recon/poses.txt: the OC cameras are not shown")
        return None
    if not readable.optional(poses, notes, "the OC cameras are not shown"):
        return None
    _, T = read_tum(poses)
    fov, aspect, info = None, 4 / 3, None
    no_fov = "the OC cameras are drawn without their field of view"
    record = folder.recon / RECORD_FILE
    if not record.is_file():
        notes.append(f"no {RECORD_FILE}: {no_fov}")
    elif readable.optional(record, notes, no_fov):
        try:
            info = load_recon_record(folder.recon)
        except InputError as exc:
            notes.append(f"{exc}: {no_fov}")
        else:
            k = info.intrinsics
            fov, aspect = k.fov_y, k.width / k.height
    sources = folder.frame_sources(info, notes)
    frames = _find_frames((folder.recon / "frames", *sources), len(T), readable, notes)
    video = None if frames else _find_video(sources, len(T), readable, notes)
    return Camera(T, fov, aspect, frames, video)


def _find_video(candidates, n: int, readable: Readable, notes: list[str]) -> Path | None:
    """The first readable video among ``candidates`` with ``n`` frames."""
    import cv2

    for path in candidates:
        if not path.is_file() or path.suffix.lower() not in VIDEO_SUFFIXES:
            continue
        if not readable.allows(path):
            notes.append(readable.outside(path, _NO_FRAMES))
            continue
        cap = cv2.VideoCapture(str(path))
        try:
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        if count == n:
            return path
    return None


def _find_frames(candidates, n: int, readable: Readable, notes: list[str]) -> tuple[Path, ...]:
    """Frame images for the N poses from the first of the ``candidates`` folders (recon/frames/,
    then :meth:`ResultFolder.frame_sources`) that holds N; images that resolve outside are
    left out."""
    for d in dict.fromkeys(candidates):
        if not d.is_dir():
            continue
        if not readable.allows(d):
            notes.append(readable.outside(d, _NO_FRAMES))
            continue
        # In the reconstruction's order (colonmatch.io.video.iter_raw_frames): frame j, pose j.
        imgs = sorted((p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                      key=lambda p: natural_key(p.name))
        inside = [p for p in imgs if readable.allows(p)]
        if len(inside) < len(imgs):
            notes.append(f"{len(imgs) - len(inside)} images in {d} link outside the result "
                         "folder: not read")
        if len(inside) >= n:
            return tuple(inside[:n])
    return ()


def _read_truth(folder: ResultFolder, readable: Readable, notes: list[str]) -> tuple[int | None, dict]:
    """The sweep's target polyp and the polyps' diameters, from the result's or the case's
    truth.json (the first that reads)."""
    from colonmatch.ctc.annotations import read_annotations

    unshown = "the true polyp and the polyps' diameters are not shown"
    for p in folder.truth_files():
        if not readable.optional(p, notes, unshown):
            continue
        try:
            truth = read_annotations(p)
        except InputError as exc:
            notes.append(f"{exc}: {unshown}")
            continue
        return truth.target_polyp_id, {q.polyp_id: q.diameter_mm for q in truth.polyps}
    return None, {}
