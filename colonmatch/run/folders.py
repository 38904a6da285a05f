"""Case and result folders: where their files are, and which of them may be read.

A *case folder* holds one case's inputs (docs/formats.md): the CT (``ct.nii.gz``, ``ct.mha``,
... or ``ct_dicom/``), ``video.mp4`` or ``frames/``, ``intrinsics.json`` (or OpenCV's
``.yaml``/``.xml``), and optionally ``truth.json``, polyp annotations, ``trajectory.txt`` /
``trajectory_gt.txt``, a lumen mask and ``frame_mask.png``: :meth:`CaseFolder.find`.

A *result folder* is what ``colonmatch run`` writes: ``ctc/``, ``recon/``, ``crop/``,
``score/`` and ``run.json``, which names the case folder it ran on and its inputs there:
:meth:`ResultFolder.open`, given the result folder or its score folder. It answers where the
result's stages are and where its case's inputs are (:meth:`ResultFolder.ct`,
:meth:`ResultFolder.frame_sources`, :meth:`ResultFolder.case_input`,
:meth:`ResultFolder.truth_files`).

What may be read (:class:`Readable`, :attr:`ResultFolder.readable`): a path that resolves,
``..`` and every symlink followed, inside the result folder, or inside the recorded case
folder when that is a case folder. The viewer sends what it reads to every connected browser:
a ``run.json`` naming ``/`` as its case, a ``reconstruction.json`` source elsewhere or a
symlink out of the folder must not open the rest of the disk.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from colonmatch.errors import InputError
from colonmatch.io.ct import CT_SUFFIXES
from colonmatch.run.record import RUN_FILE

if TYPE_CHECKING:
    from colonmatch.ctc.record import CTCRecord
    from colonmatch.run.record import RunRecord

__all__ = ["ANNOTATION_NAMES", "CaseFolder", "Readable", "ResultFolder"]

# The case folder's names.
CT_DICOM, CT_STEM = "ct_dicom", "ct"          # ct.nii.gz, ct.mha, ... or ct_dicom/ (or ct/)
VIDEO_NAME, FRAMES_NAME = "video.mp4", "frames"
INTRINSICS_SUFFIXES = (".json", ".yaml", ".yml", ".xml")   # ours, or OpenCV's calibration file
TRUTH_NAME = "truth.json"
# Polyp annotations a case may hold: at most one of these (else truth.json stands in).
ANNOTATION_NAMES = ("annotations.csv", "annotations.mrk.json", "polyps.mrk.json")
LUMEN_MASK_STEM = "lumen_mask"      # lumen_mask.nii.gz (or .nii, .mha, .mhd, .nrrd)
FRAME_MASK_NAME = "frame_mask.png"
TRAJECTORY_NAME, TRAJECTORY_GT_NAME = "trajectory.txt", "trajectory_gt.txt"

# The result folder's names (what `colonmatch run` writes).
CTC_DIR, RECON_DIR, CROP_DIR, SCORE_DIR = "ctc", "recon", "crop", "score"
SCORES_FILE = "scores.csv"


@dataclasses.dataclass(frozen=True)
class Readable:
    """The folders that may be read from, resolved.

    A path is readable when it resolves (``..`` and every symlink followed) inside one of
    them, so a symlink from the result folder to elsewhere is not.
    """

    roots: tuple[Path, ...]

    def allows(self, path: Path) -> bool:
        try:
            real = Path(path).resolve()
        except (OSError, RuntimeError):        # a symlink loop
            return False
        return any(real.is_relative_to(r) for r in self.roots)

    def outside(self, path: Path, consequence: str) -> str:
        """The note for ``path`` lying outside, and what is not shown because of it."""
        where = " and the case folder" if len(self.roots) > 1 else ""
        return f"{path} is outside the result folder{where}: not read ({consequence})"

    def required(self, path: Path) -> Path:
        """``path``; InputError when it exists but resolves outside (a required file)."""
        if path.exists() and not self.allows(path):
            raise InputError(path, f"resolves to {path.resolve()}, outside the result folder: not "
                             "read (the viewer reads only the result folder and its case folder)")
        return path

    def optional(self, path: Path, notes: list[str], consequence: str) -> bool:
        """Whether the optional file ``path`` is there to read; a note when it is outside."""
        if not path.is_file():
            return False
        if not self.allows(path):
            notes.append(self.outside(path, consequence))
            return False
        return True


# ----- case folder -----

@dataclasses.dataclass(frozen=True)
class CaseFolder:
    """The inputs of a case folder (module docstring).

    Attributes:
        root: the case folder.
        ct: the CT file or DICOM folder.
        frames: ``video.mp4``, or ``frames/`` without one.
        intrinsics: the intrinsics file.
        annotations: one of :data:`ANNOTATION_NAMES`, or truth.json, or None.
        truth: truth.json (a phantom's ground truth), or None.
        trajectory: trajectory.txt (given poses, an EM tracker's), or None.
        trajectory_gt: trajectory_gt.txt (a phantom's true poses), or None.
        lumen_mask: lumen_mask.nii.gz (the colon, instead of the built-in lumen), or None.
        frame_mask: frame_mask.png (the video's valid pixels, white, not detected), or None.
    """

    root: Path
    ct: Path
    frames: Path
    intrinsics: Path
    annotations: Path | None = None
    truth: Path | None = None
    trajectory: Path | None = None
    trajectory_gt: Path | None = None
    lumen_mask: Path | None = None
    frame_mask: Path | None = None

    @classmethod
    def find(cls, root: str | Path) -> CaseFolder:
        """Locate the inputs of the case folder ``root``.

        Raises:
            InputError: no such folder, a required input missing, or two of a kind (polyp
                annotations, lumen masks) where one is read.
        """
        root = Path(root)
        if not root.is_dir():
            raise InputError(root, "case folder not found")
        cts = [root / f"{CT_STEM}{s}" for s in CT_SUFFIXES] + [root / CT_DICOM, root / CT_STEM]
        ct = next((p for p in cts if p.exists()), None)
        if ct is None:
            raise InputError(root, "no CT in the case folder (ct.nii.gz, ct.mha, ... or ct_dicom/)")
        frames = next((p for p in (root / VIDEO_NAME, root / FRAMES_NAME) if p.exists()), None)
        if frames is None:
            raise InputError(root, "no video.mp4 or frames/ in the case folder")
        intrs = [p for p in (root / f"intrinsics{s}" for s in INTRINSICS_SUFFIXES) if p.is_file()]
        if len(intrs) > 1:
            raise InputError(root, f"holds {' and '.join(p.name for p in intrs)}: keep one "
                             "intrinsics file")
        intr = intrs[0] if intrs else None
        if intr is None:
            raise InputError(root, "no intrinsics.json (or OpenCV's intrinsics.yaml/.xml) in the "
                             "case folder")
        truth = _file(root / TRUTH_NAME)
        given = [root / n for n in ANNOTATION_NAMES if (root / n).is_file()]
        if len(given) > 1:
            raise InputError(root, f"holds {' and '.join(p.name for p in given)}: keep one set of "
                             "polyp annotations")
        masks = [root / f"{LUMEN_MASK_STEM}{s}" for s in CT_SUFFIXES
                 if (root / f"{LUMEN_MASK_STEM}{s}").is_file()]
        if len(masks) > 1:
            raise InputError(root, f"holds {' and '.join(p.name for p in masks)}: keep one lumen mask")
        return cls(root, ct, frames, intr, annotations=given[0] if given else truth, truth=truth,
                   trajectory=_file(root / TRAJECTORY_NAME),
                   trajectory_gt=_file(root / TRAJECTORY_GT_NAME),
                   lumen_mask=masks[0] if masks else None, frame_mask=_file(root / FRAME_MASK_NAME))

    def pose_file(self, poses: str = "auto") -> Path | None:
        """The trajectory a run with ``--poses poses`` reads; None: the poses are tracked.

        Args:
            poses: ``auto`` (trajectory.txt when present, else track), ``track`` (ignore
                files), ``gt`` (trajectory_gt.txt, as an EM tracker with perfect accuracy
                would give), or a path to a TUM file or COLMAP model.
        """
        if poses == "auto":
            return self.trajectory
        if poses == "track":
            return None
        if poses == "gt":
            if self.trajectory_gt is None:
                raise InputError(self.root, "--poses gt asked, but the case has no trajectory_gt.txt")
            return self.trajectory_gt
        if not Path(poses).exists():
            raise InputError("--poses", f"{poses!r} is neither a pose mode (auto, track, gt) "
                             "nor a trajectory file or COLMAP model")
        return Path(poses)


def _file(*paths: Path) -> Path | None:
    return next((p for p in paths if p.is_file()), None)


# ----- result folder -----

@dataclasses.dataclass(frozen=True)
class ResultFolder:
    """A result folder, its stages, and its case as far as it may be read (module docstring).

    Attributes:
        given: the folder named (the result folder or its score folder).
        root: the result folder, the one holding ``score/`` (and run.json, ctc/, recon/, crop/).
        ctc: the CTC folder (colon.ply, patches.npz, ctc.json).
        score: the score folder (scores.csv, transforms.npz, summary.json).
        recon: the reconstruction folder (cloud.ply, poses.txt, reconstruction.json), or None.
        crop: the crop folder (the scored view, cloud.ply), or None.
        run: run.json's record, or None (there is none, or it is unreadable: ``notes``).
        run_problem: why run.json is there but not read, or None.
        case: the case folder run.json records, resolved, when it is one; else None.
        notes: why run.json or its case is not read, and what is not shown because of it.
    """

    given: Path
    root: Path
    ctc: Path
    score: Path
    recon: Path | None = None
    crop: Path | None = None
    run: RunRecord | None = None
    run_problem: str | None = None
    case: Path | None = None
    notes: tuple[str, ...] = ()

    @classmethod
    def open(cls, path: str | Path) -> ResultFolder:
        """Locate the stage folders of ``path`` (a result folder, or its score folder) and read
        its run.json and recorded case; an unreadable run.json or a recorded case that is not
        a case folder is a note (:attr:`notes`), not an error.

        Raises:
            InputError: ``path`` is not a result folder (no scores.csv nor score/, no ctc/).
        """
        given = Path(path)
        if not given.exists():
            raise InputError(given, "result folder not found")
        if not given.is_dir():
            raise InputError(given, "not a folder (give the result folder that `colonmatch run` wrote)")
        if (given / SCORES_FILE).is_file():
            score, root = given, given.parent
        elif (given / SCORE_DIR).is_dir():
            score, root = given / SCORE_DIR, given
        else:
            raise InputError(given, "no scores.csv here and no score/ folder: not a result folder "
                             "(make one with `colonmatch run` or `colonmatch score`)")
        if not (root / CTC_DIR).is_dir():
            raise InputError(given, f"no ctc/ folder (colon.ply, patches.npz) next to {score}")
        folder = cls(given, root, root / CTC_DIR, score, _dir(root / RECON_DIR), _dir(root / CROP_DIR))
        return dataclasses.replace(folder, **folder._read_case())

    @property
    def run_json(self) -> Path:
        return self.root / RUN_FILE

    @property
    def finished(self) -> bool:
        """Whether ``colonmatch run`` finished it: run.json is written last."""
        return self.run_json.is_file()

    @property
    def readable(self) -> Readable:
        """What may be read: the result folder, and the recorded case when it is a case folder."""
        roots = (self.root.resolve(),) + ((self.case,) if self.case is not None else ())
        return Readable(roots)

    def run_record(self) -> RunRecord:
        """run.json's record, read now.

        Raises:
            InputError: missing or unreadable (a finished run's folder has one).
        """
        from colonmatch.run.record import load_run_record

        return load_run_record(self.root)

    def input_path(self, name: str, *, case_dir: str | Path | None = None) -> Path | None:
        """run.json's input ``name`` (``case``, ``ct``, ``truth``, ...) as a path to open, or
        None when the run had none; ``case_dir``: where the case folder is when the caller
        knows (a batch does). No readability check: for the pipeline's own records.

        Raises:
            InputError: run.json missing or unreadable.
        """
        run = self.run if self.run is not None else self.run_record()
        return run.path(name, self.root, case_dir=case_dir)

    def case_input(self, name: str) -> Path | None:
        """run.json's input ``name`` in the readable case folder (e.g. ``intrinsics``), or
        None: no readable case, or the run recorded no such input."""
        given = getattr(self.run.inputs, name) if self.case is not None else None
        return self.case / given if given else None

    def truth_files(self) -> tuple[Path, ...]:
        """Where truth.json may be, the first that reads wins: the result's, the case's."""
        return (self.root / TRUTH_NAME,) + ((self.case / TRUTH_NAME,) if self.case else ())

    def frame_sources(self, recon_record=None, notes: list[str] | None = None
                      ) -> tuple[Path, ...]:
        """Where the reconstruction's frames may be, first first: the source its record
        (:class:`colonmatch.recon.record.ReconRecord`, if given) names, from the
        reconstruction folder; the frames run.json names in the case; the case's video.mp4
        and frames/. They may not exist or be readable.

        Args:
            notes: where a recorded source that is not a path is noted.
        """
        found = [_recorded_source(self.recon, recon_record, notes), self.case_input("frames")]
        if self.case is not None:
            found += [self.case / VIDEO_NAME, self.case / FRAMES_NAME]
        return tuple(dict.fromkeys(p for p in found if p is not None))

    def ct(self, notes: list[str] | None = None) -> tuple[Path, str | None] | None:
        """The run's CT and its DICOM series (None: the only one, or a single file), by
        reference, when it may be read.

        From run.json (its ``ct`` input and ``series`` setting), else from the CT name
        ``ctc/ctc.json`` records, looked for in the case folder and then the result folder.

        Args:
            notes: where the reason goes when no CT is found; it names inputs as the run's
                records do, never by an absolute path.
        """
        reasons, series = [], None
        readable = self.readable
        if self.run is not None:
            series = self.run.settings.series
            given = self.run.inputs.ct
            if not given:
                reasons.append("run.json names no CT")
            else:
                path = self.run.path("ct", self.root)
                if path.exists() and readable.allows(path):
                    return path, series
                reasons.append(f"run.json's CT {Path(given).name} is "
                               + ("outside the result and case folders: not read" if path.exists()
                                  else "not where run.json names it (the case folder moved?)"))
        elif self.run_problem is not None:
            reasons.append(f"run.json unread ({self.run_problem})")
        else:
            reasons.append("no run.json")
        ctc = self.ctc_record()
        name = Path(ctc.source).name if ctc is not None else None
        if name:
            for base in reversed(readable.roots):    # the case folder first, where `run` found it
                path = base / name
                if path.exists() and readable.allows(path):
                    return path, series
            reasons.append(f"ctc.json's CT {name} is in neither the case nor the result folder")
        if notes is not None:
            notes.append("no CT slices: " + "; ".join(reasons))
        return None

    def ctc_record(self) -> CTCRecord | None:
        """ctc/ctc.json's :class:`colonmatch.ctc.record.CTCRecord`, or None when it is
        missing, unreadable or outside the result folder."""
        from colonmatch.ctc.record import RECORD_FILE, load_ctc_record

        path = self.ctc / RECORD_FILE
        if not path.is_file() or not self.readable.allows(path):
            return None
        try:
            return load_ctc_record(path)
        except InputError:
            return None

    def _read_case(self) -> dict:
        """run, run_problem, case and notes (:meth:`open`): run.json's record and its case
        folder, resolved, when it is one; a relative record is taken from the result folder."""
        from colonmatch.run.record import load_run_record

        if not self.run_json.is_file():
            return {}
        unread = "the case's frames and truth.json are not read"
        if not Readable((self.root.resolve(),)).allows(self.run_json):
            return {"run_problem": "outside the result folder",
                    "notes": (f"{self.run_json} is outside the result folder: not read ({unread})",)}
        try:
            run = load_run_record(self.root)
        except InputError as exc:
            return {"run_problem": exc.problem, "notes": (f"{exc}: {unread}",)}
        if not run.case:
            return {"run": run, "notes": (f"{self.run_json}: 'case' is not a path ({run.case!r}): "
                                          f"{unread}",)}
        case = run.path("case", self.root)
        try:
            CaseFolder.find(case)
        except InputError as exc:
            return {"run": run, "notes": (f"{self.run_json}: 'case' {run.case} is not a case "
                                          f"folder ({exc.problem}): {unread}",)}
        return {"run": run, "case": case}


def _dir(path: Path) -> Path | None:
    return path if path.is_dir() else None


def _recorded_source(recon: Path | None, record, notes: list[str] | None) -> Path | None:
    """reconstruction.json's frame source (a video or an image folder); a relative one is
    taken from the reconstruction folder, which the record names it from."""
    if record is None or recon is None:
        return None
    source = record.source
    if not isinstance(source, str) or not source:
        if notes is not None:
            notes.append(f"{recon / 'reconstruction.json'}: 'source' is not a path ({source!r}): "
                         "ignored")
        return None
    return recon / source          # an absolute source stays as it is
