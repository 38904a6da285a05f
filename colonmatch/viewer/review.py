"""A reviewer's verdict on a result's answer: accept, reject or unsure, with a comment.

``write_review(result_dir, review)`` appends a :class:`Review` to ``review.json`` in the result
folder (docs/formats.md, "review.json"), atomically; earlier reviews are kept, newest last, so a
second verdict never silently replaces the first. ``load_reviews`` reads the history and
``load_review`` its newest entry. A ``review.json`` that does not read is an
:class:`InputError` naming it and is left as it is: only :func:`set_aside` (the user's action,
a button in the viewer) moves it out of the way.

A review holds what the reviewer typed, their user name, the time, and the answer reviewed as
``summary.json`` gives it (polyp id, patch id, confidence): no path and nothing read from the
case (no DICOM field), so the file can travel with the result.

:class:`ReviewPanel` is the viewer's "Review" folder.
"""

from __future__ import annotations

import dataclasses
import datetime
import getpass
import json
import threading
from collections.abc import Callable
from pathlib import Path

from colonmatch.errors import InputError

__all__ = ["DECISIONS", "MAX_COMMENT_CHARS", "REVIEW_FILE", "Review", "ReviewPanel", "load_review",
           "load_reviews", "make_review", "review_path", "review_summary", "set_aside",
           "write_review"]

REVIEW_FILE = "review.json"     # colonmatch.run.pipeline.REVIEW_FILE carries it over --overwrite
FORMAT = "colonmatch review"
VERSION = 1
DECISIONS = ("accept", "reject", "unsure")
MAX_COMMENT_CHARS = 2000
MAX_REVIEWER_CHARS = 64
MAX_FIELD_CHARS = 200           # method, time_utc, colonmatch_version
MAX_REVIEW_BYTES = 16 << 20     # thousands of reviews; a larger file is not a review history
_write_lock = threading.Lock()     # two tabs clicking at once append in turn, not over each other


def _now_utc() -> str:
    """ISO 8601 UTC to the second, e.g. ``2026-12-01T14:02:11Z``."""
    now = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
    return now.isoformat().replace("+00:00", "Z")


def default_reviewer() -> str:
    """The login name (``getpass.getuser()``), or ``unknown`` when there is none."""
    try:
        return getpass.getuser() or "unknown"
    except (KeyError, OSError):        # no $USER and no passwd entry (a bare container)
        return "unknown"


def _version() -> str:
    import colonmatch

    return colonmatch.__version__


@dataclasses.dataclass(frozen=True)
class Review:
    """One reviewer's verdict on one method's answer.

    Attributes:
        decision: ``accept`` | ``reject`` | ``unsure``.
        method: the method whose answer was reviewed.
        polyp_id: the answer's polyp (summary.json's verdict), None for "no reported polyp in view".
        patch_id: the answer's patch (the lowest σ of all patches).
        confidence: the answer's calibrated confidence, None for a method not calibrated.
        comment: free text, at most :data:`MAX_COMMENT_CHARS` characters.
        reviewer: a user name (default the login name), at most :data:`MAX_REVIEWER_CHARS`.
        time_utc: when, ISO 8601 UTC to the second.
        colonmatch_version: the version that wrote the review.
    Raises:
        InputError: an unknown decision, a comment or name too long, a name with a path in
            it, a field of the wrong type (a review.json written by hand).
    """

    decision: str
    method: str
    polyp_id: int | None
    patch_id: int
    confidence: float | None
    comment: str = ""
    reviewer: str = dataclasses.field(default_factory=default_reviewer)
    time_utc: str = dataclasses.field(default_factory=_now_utc)
    colonmatch_version: str = dataclasses.field(default_factory=_version)

    def __post_init__(self):
        if not isinstance(self.decision, str) or self.decision not in DECISIONS:
            raise InputError("decision", f"unknown {self.decision!r}; valid: {', '.join(DECISIONS)}")
        if not isinstance(self.comment, str) or len(self.comment) > MAX_COMMENT_CHARS:
            n = len(self.comment) if isinstance(self.comment, str) else type(self.comment).__name__
            raise InputError("comment", f"{n} characters; at most {MAX_COMMENT_CHARS}")
        name = self.reviewer
        if (not isinstance(name, str) or not name.strip() or len(name) > MAX_REVIEWER_CHARS
                or any(c in name for c in "/\\\n\r\t")):
            raise InputError("reviewer", f"{name!r} is not a user name (1-{MAX_REVIEWER_CHARS} "
                             "characters, no slash or line break)")
        for key in ("method", "time_utc", "colonmatch_version"):
            value = getattr(self, key)
            if not isinstance(value, str) or not 0 < len(value) <= MAX_FIELD_CHARS:
                raise InputError(key, f"must be text of 1-{MAX_FIELD_CHARS} characters, got "
                                 f"{type(value).__name__}")
        for key, optional in (("patch_id", False), ("polyp_id", True)):
            value = getattr(self, key)
            if not (value is None and optional) and not (
                    isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                raise InputError(key, f"must be a patch or polyp number, got {value!r:.40}")
        c = self.confidence
        if c is not None and not (isinstance(c, (int, float)) and not isinstance(c, bool)
                                  and 0.0 <= c <= 1.0):
            raise InputError("confidence", f"must be a probability 0-1 or null, got {c!r:.40}")

    @property
    def answer_text(self) -> str:
        what = "no reported polyp in view" if self.polyp_id is None else f"polyp {self.polyp_id}"
        conf = "" if self.confidence is None else f", confidence {self.confidence:.2f}"
        return f"{what} (patch {self.patch_id}{conf})"


def review_path(result_dir: str | Path) -> Path:
    """``review.json`` of a result folder (or of its score folder: the one beside it)."""
    from colonmatch.run.folders import ResultFolder

    return ResultFolder.open(result_dir).root / REVIEW_FILE


def review_summary(result_dir: str | Path, computed: dict | None = None) -> dict:
    """method → MethodSummary whose verdict is reviewed: ``summary.json``'s
    (``colonmatch.scoring.store.load_summary``); ``computed`` (the viewer's, worked out from
    scores.csv the same way) stands in where summary.json is missing, unreadable or older
    than verdicts."""
    from colonmatch.run.folders import ResultFolder
    from colonmatch.scoring.store import load_summary

    try:
        stored = load_summary(ResultFolder.open(result_dir).score)
    except InputError:
        stored = {}
    out = dict(computed or {})
    out.update({k: s for k, s in stored.items() if s.verdict is not None})
    return out


def make_review(summary: dict, method: str, decision: str, *, comment: str = "",
                reviewer: str | None = None) -> Review:
    """A :class:`Review` of ``method``'s verdict in ``summary`` (method → MethodSummary)."""
    if method not in summary or summary[method].verdict is None:
        raise InputError("method", f"no verdict for {method!r}; valid: "
                         f"{', '.join(k for k, s in summary.items() if s.verdict is not None)}")
    v = summary[method].verdict
    return Review(decision=decision, method=method, polyp_id=v.polyp_id, patch_id=int(v.patch_id),
                  confidence=None if v.confidence is None else float(v.confidence),
                  comment=comment.strip(),
                  reviewer=default_reviewer() if reviewer is None else reviewer.strip())


def load_reviews(result_dir: str | Path) -> tuple[Review, ...]:
    """Every review of the result, oldest first; () when there is no ``review.json``.

    Raises:
        InputError: naming ``review.json`` when it does not read as one.
    """
    from colonmatch.run.folders import Readable

    path = review_path(result_dir)
    if not (path.exists() or path.is_symlink()):
        return ()
    # What the viewer reads it shows to every browser: a review.json that links out of the
    # result folder (a shared folder's trap) is not read, nor a pipe or device.
    if not Readable((path.parent.resolve(),)).allows(path):
        raise InputError(path, "links outside the result folder (or in a loop): not read; it is "
                         "left as it is: move it aside to record a new review")
    if not path.is_file() or path.stat().st_size > MAX_REVIEW_BYTES:
        what = "not a regular file" if not path.is_file() else f"over {MAX_REVIEW_BYTES >> 20} MB"
        raise InputError(path, f"{what}: not read; it is left as it is: move it aside to "
                         "record a new review")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        if raw.get("format") != FORMAT or not isinstance(raw.get("reviews"), list):
            raise ValueError(f"no {FORMAT!r} format and reviews list")
        fields = [f.name for f in dataclasses.fields(Review)]
        for i, r in enumerate(raw["reviews"]):
            missing = [k for k in fields if k not in r]
            if missing:     # no default may stand in for what a reviewer recorded
                raise ValueError(f"review {i} lacks {', '.join(missing)}")
        return tuple(Review(**{k: r[k] for k in fields}) for r in raw["reviews"])
    except (OSError, UnicodeDecodeError, ValueError, TypeError, AttributeError, RecursionError,
            InputError) as exc:
        raise InputError(path, f"unreadable review file ({type(exc).__name__}: {exc}); it is "
                         "left as it is: move it aside to record a new review") from None


def load_review(result_dir: str | Path) -> Review | None:
    """The newest review of the result, or None."""
    history = load_reviews(result_dir)
    return history[-1] if history else None


def write_review(result_dir: str | Path, review: Review) -> Path:
    """Append ``review`` to the result's ``review.json`` (written atomically); returns its path.

    Raises:
        InputError: the existing ``review.json`` does not read (it is not touched).
    """
    from colonmatch.io.atomic import atomic_path

    path = review_path(result_dir)
    with _write_lock:
        history = load_reviews(result_dir) + (review,)
        doc = {"format": FORMAT, "version": VERSION,
               "reviews": [dataclasses.asdict(r) for r in history]}
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return path


def set_aside(result_dir: str | Path) -> Path:
    """Rename an unreadable ``review.json`` to ``review.json.unreadable-TIME`` (kept, not
    deleted), so that a new review can be recorded; returns the new name."""
    path = review_path(result_dir)
    stamp = _now_utc().replace(":", "").replace("-", "")
    target = path.with_name(f"{path.name}.unreadable-{stamp}")
    with _write_lock:
        path.rename(target)
    return target


class ReviewPanel:
    """The "Review" folder: the answer reviewed, Accept / Reject / Unsure, comment, reviewer.

    Each click appends a review to ``review.json`` (:func:`write_review`); the status line says
    when and by whom it was saved, or why it was not.

    Args:
        gui: the server's ``gui`` API.
        result_dir: the result folder (or its score folder).
        summary: method → MethodSummary (:func:`review_summary`).
        method: the method shown first (default: the first with a verdict).
        on_saved: called with each :class:`Review` once it is on disk.
    """

    BUTTONS = (("Accept", "accept", "green"), ("Reject", "reject", "red"), ("Unsure", "unsure", "gray"))

    def __init__(self, gui, result_dir: str | Path, summary: dict, *, method: str | None = None,
                 on_saved: Callable[[Review], object] | None = None):
        self.result_dir, self.summary, self.on_saved = Path(result_dir), summary, on_saved
        names = [k for k, s in summary.items() if s.verdict is not None] or ["(none)"]
        with gui.add_folder("Review"):
            self.method = gui.add_dropdown("Reviewed method", names,
                                           initial_value=method if method in names else names[0])
            self.answer = gui.add_markdown("")
            self.buttons = {}
            for label, decision, color in self.BUTTONS:
                self.buttons[decision] = gui.add_button(label, color=color,
                                                        disabled=names == ["(none)"])
                self.buttons[decision].on_click(lambda _ev, d=decision: self.save(d))
            self.comment = gui.add_text("Comment", "", multiline=True,
                                        hint=f"at most {MAX_COMMENT_CHARS} characters")
            self.reviewer = gui.add_text("Reviewer", default_reviewer())
            self.status = gui.add_markdown("")
            self.previous = gui.add_markdown("")
            self.set_aside = gui.add_button("Set the unreadable review.json aside", visible=False)
        self.method.on_update(lambda _: self._show_answer())
        self.set_aside.on_click(lambda _ev: self._set_aside())
        self._show_answer()
        self._show_previous()

    def save(self, decision: str) -> Review | None:
        """Record ``decision`` on the chosen method's answer with the typed comment and name;
        None (and the reason in the status line) when it could not be saved."""
        try:
            review = make_review(self.summary, self.method.value, decision,
                                 comment=self.comment.value, reviewer=self.reviewer.value)
            write_review(self.result_dir, review)
        except InputError as exc:       # named by file name: the page need not show paths
            where = f"{Path(exc.source).name}: " if exc.source else ""
            self.status.content = f"**not saved**: {_md(where + exc.problem)}"
            self._show_previous()
            return None
        except OSError as exc:
            self.status.content = f"**not saved**: {_md(f'{type(exc).__name__}: {exc.strerror}')}"
            self._show_previous()
            return None
        self.status.content = (f"saved {review.time_utc[11:19]} UTC by {_md(review.reviewer)}: "
                               f"**{review.decision}**")
        self._show_previous()
        if self.on_saved is not None:
            self.on_saved(review)
        return review

    def _show_answer(self) -> None:
        s = self.summary.get(self.method.value)
        if s is None or s.verdict is None:
            self.answer.content = "no verdict to review (summary.json has none)"
            return
        v = s.verdict
        self.answer.content = f"**{_md(s.method)}** says {_md(v.text)}, patch {_md(v.patch_id)}"

    def _show_previous(self) -> None:
        try:
            history = load_reviews(self.result_dir)
        except InputError as exc:
            self.previous.content = f"**review.json unreadable**: {_md(exc.problem)}"
            self.set_aside.visible = True
            return
        self.set_aside.visible = False
        if not history:
            self.previous.content = "not reviewed yet"
            return
        r = history[-1]
        text = (f"last review: **{_md(r.decision)}** of {_md(r.method)}'s {_md(r.answer_text)} "
                f"by {_md(r.reviewer)}, {_md(r.time_utc)}")
        if r.comment:
            text += f": “{_md(r.comment)}”"
        now = self.summary.get(r.method)
        if now is not None and now.verdict is not None and (
                now.verdict.polyp_id, now.verdict.patch_id) != (r.polyp_id, r.patch_id):
            text += ". **The answer has changed since** (rescored?): review it again"
        if len(history) > 1:
            text += f" ({len(history) - 1} earlier kept in review.json)"
        self.previous.content = text

    def _set_aside(self) -> None:
        try:
            moved = set_aside(self.result_dir)
        except OSError as exc:
            self.status.content = f"**not moved**: {_md(f'{type(exc).__name__}: {exc.strerror}')}"
            return
        self.status.content = f"the unreadable file is now {_md(moved.name)}"
        self._show_previous()


def _md(text: str) -> str:
    """Text shown as itself in markdown (no links, emphasis or HTML from what was typed)."""
    from colonmatch.viewer.panels import plain_markdown

    return plain_markdown(text)
