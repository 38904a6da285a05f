"""A batch folder in the viewer: its results table, one case at a time, each case's review.

``colonmatch batch`` writes ``results.csv`` (``colonmatch.run.batch.TABLE_FIELDS``, one row per
case, pose mode and method; one per failure) and one result folder per case and pose mode,
``cases/CASE__POSES/`` (docs/formats.md, "Batch folder"). :func:`load_batch` reads them into a
:class:`BatchData`; :class:`BatchBrowser` shows the "Batch" folder (the table, a case dropdown,
Prev / Next) and, under it, the chosen case's view, rebuilt on the same server when the case
changes. Like ``viewer.data``, it reads only inside the batch folder.
"""

from __future__ import annotations

import csv
import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path

from colonmatch.errors import InputError

__all__ = ["BatchBrowser", "BatchCase", "BatchData", "CaseAnswer", "is_batch_dir", "load_batch"]

TABLE_FILE = "results.csv"
_KEY_COLUMNS = ("case", "poses", "method", "status")
# What a batch table may hold: far above any batch's (1000 cases x 6 methods is ~1 MB), well
# below what would stall the browser the table is sent to.
MAX_TABLE_BYTES = 64 << 20
MAX_METHODS = 64


@dataclasses.dataclass(frozen=True)
class CaseAnswer:
    """One method's verdict on a case, as results.csv gives it.

    Attributes:
        method: the method.
        answer_polyp: the reported polyp in view; None: "no reported polyp in view".
        confidence: calibrated P(right), None for a method not calibrated.
        log_ratio: ln(σ_rival / σ_best).
    """

    method: str
    answer_polyp: int | None
    confidence: float | None
    log_ratio: float | None

    @property
    def text(self) -> str:
        what = "none" if self.answer_polyp is None else f"polyp {self.answer_polyp}"
        return what if self.confidence is None else f"{what} · {self.confidence:.2f}"


@dataclasses.dataclass(frozen=True)
class BatchCase:
    """One case and pose mode of the batch.

    Attributes:
        name: the case folder's name.
        poses: the pose mode (``gt``, ``track``, ``auto``).
        status: ``ok`` or ``failed``.
        reason: a failure's one line (results.csv's ``status``), or why an ``ok`` case cannot
            be shown; "" otherwise.
        answers: per method its verdict, in results.csv order.
        result_dir: the case's result folder, None when there is none to show.
        review: the newest review's decision, ``unreadable`` for a review.json that does not
            read, None when not reviewed.
    """

    name: str
    poses: str
    status: str
    reason: str
    answers: tuple[CaseAnswer, ...]
    result_dir: Path | None
    review: str | None

    @property
    def key(self) -> str:
        """``CASE__POSES``, the result folder's name."""
        return f"{self.name}__{self.poses}"


@dataclasses.dataclass(frozen=True)
class BatchData:
    """A batch folder: its cases in results.csv order."""

    root: Path
    cases: tuple[BatchCase, ...]

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(a.method for c in self.cases for a in c.answers))

    @property
    def viewable(self) -> tuple[BatchCase, ...]:
        """The cases with a result folder to show."""
        return tuple(c for c in self.cases if c.result_dir is not None)

    def case(self, key: str) -> BatchCase:
        for c in self.cases:
            if c.key == key:
                return c
        raise KeyError(f"unknown case {key!r}; valid: {', '.join(c.key for c in self.cases)}")


def is_batch_dir(path: str | Path) -> bool:
    """``path`` is a folder holding a ``results.csv`` as ``colonmatch batch`` writes it."""
    table = Path(path) / TABLE_FILE
    if not table.is_file():
        return False
    try:
        with open(table, encoding="utf-8-sig", newline="") as fh:     # -sig: saved by Excel
            header = next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return False
    return set(_KEY_COLUMNS) <= set(header)


def load_batch(folder: str | Path) -> BatchData:
    """Read a batch folder's ``results.csv`` and find each case's result folder.

    Raises:
        InputError: naming results.csv when it is missing, not a batch table, or a row
            does not read (a short row, a number that is not one, a huge cell).
    """
    from colonmatch.run.folders import Readable
    from colonmatch.viewer.review import load_review

    root = Path(folder)
    table = root / TABLE_FILE
    if not is_batch_dir(root):
        raise InputError(table, "missing or not a batch table (its header must name "
                         f"{', '.join(_KEY_COLUMNS)}): make one with `colonmatch batch`")
    rows = _read_table(Readable((root.resolve(),)).required(table))
    inside = Readable(((root / "cases").resolve(),))
    grouped: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        grouped.setdefault((r["case"], r["poses"]), []).append(r)
    cases = []
    for (name, poses), rs in grouped.items():
        ok = all(r["status"] == "ok" for r in rs)
        reason = "" if ok else next(r["status"] for r in rs if r["status"] != "ok")
        answers = tuple(CaseAnswer(r["method"], _int(r.get("answer_polyp")),
                                   _float(r.get("confidence")), _float(r.get("log_ratio")))
                        for r in rs if r["status"] == "ok" and r.get("method"))
        folder_ = root / "cases" / f"{name}__{poses}"
        result_dir = review = None
        if ok:
            if not inside.allows(folder_) or folder_.resolve() == (root / "cases").resolve():
                reason = f"{folder_.name} is outside the batch's cases/ folder: not read"
            elif not (folder_ / "score").is_dir():
                reason = f"cases/{folder_.name}/score is missing: nothing to show"
            else:
                result_dir = folder_
                try:
                    r = load_review(folder_)
                    review = None if r is None else r.decision
                except InputError:
                    review = "unreadable"
        cases.append(BatchCase(name, poses, "ok" if ok else "failed", reason, answers,
                               result_dir, review))
    return BatchData(root, tuple(cases))


def _read_table(table: Path) -> list[dict]:
    """results.csv's rows, checked: each has the key columns, numbers read as numbers."""
    if table.stat().st_size > MAX_TABLE_BYTES:
        raise InputError(table, f"{table.stat().st_size >> 20} MB; a batch table is at most "
                         f"{MAX_TABLE_BYTES >> 20} MB")
    rows, reader = [], None
    try:
        with open(table, encoding="utf-8-sig", newline="") as fh:
            reader = csv.DictReader(fh)
            for r in reader:
                if any(r.get(k) is None for k in _KEY_COLUMNS):
                    raise ValueError(f"fewer cells than the header's {len(reader.fieldnames)}")
                if any("\x00" in r[k] for k in ("case", "poses")):      # no file name holds one
                    raise ValueError("a NUL character in a case or pose mode")
                _int(r.get("answer_polyp")), _float(r.get("confidence")), _float(r.get("log_ratio"))
                rows.append(r)
    except (OSError, UnicodeDecodeError, csv.Error, ValueError) as exc:
        raise InputError(table, f"line {reader.line_num if reader else 1}: {exc}") from None
    methods = {r["method"] for r in rows if r["status"] == "ok" and r["method"]}
    if len(methods) > MAX_METHODS:
        raise InputError(table, f"{len(methods)} methods; a batch table has at most {MAX_METHODS}")
    return rows


def table_markdown(batch: BatchData, current: str | None = None,
                   reviews: dict[str, str | None] | None = None) -> str:
    """The results table: a row per case, each method's verdict, the review; ▶ marks ``current``."""
    from colonmatch.viewer.panels import plain_markdown as md

    reviews = {c.key: c.review for c in batch.cases} if reviews is None else reviews
    methods = batch.methods
    head = ["", "case", "poses", *(md(m) for m in methods), "review"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in batch.cases:
        by = {a.method: a for a in c.answers}
        cells = [md(by[m].text) if m in by else "—" for m in methods]
        if c.status != "ok":
            cells = [f"failed: {md(c.reason)}"] + [""] * (len(methods) - 1) if methods else []
        review = reviews.get(c.key) or ("—" if c.result_dir is not None else "")
        mark = "▶" if c.key == current else ""
        lines.append("| " + " | ".join([mark, md(c.name), md(c.poses), *cells, md(review)]) + " |")
    return "\n".join(lines)


class BatchBrowser:
    """The "Batch" folder on a viser server and the chosen case's view under it.

    Choosing a case (the dropdown, Prev / Next) removes the previous case's GUI folder and
    scene, and builds the new one with ``make_app(result_dir)`` inside a "Case" folder; the
    Batch folder stays. Each case's Review panel reports saved verdicts back to the table.

    Args:
        server: the ``viser.ViserServer``.
        batch: the loaded batch (:func:`load_batch`).
        make_app: result folder → ``viewer.app.ViewerApp`` built on ``server``.
        token: the secret of the page's URL (``viewer.access``), or None.

    Attributes:
        app: the case shown (a ``ViewerApp``), None when no case can be shown.
        current: the shown case's key (``CASE__POSES``).
        open_time_s: seconds from ``serve`` to the Batch folder and first case being ready.
        switch_time_s: seconds the last case change took on the server.
    """

    def __init__(self, server, batch: BatchData, make_app: Callable[[Path], object], *,
                 token: str | None = None):
        self.server, self.batch, self.make_app, self.token = server, batch, make_app, token
        self.app = None
        self.current: str | None = None
        self.open_time_s = self.switch_time_s = float("nan")
        self._reviews = {c.key: c.review for c in batch.cases}
        self._keys = [c.key for c in batch.viewable]
        self._lock = threading.RLock()
        self._case_folder = None
        gui = server.gui
        gui.configure_theme(control_width="large")
        n_failed = sum(c.status != "ok" for c in batch.cases)
        with gui.add_folder("Batch"):
            gui.add_markdown(f"**colonmatch batch** · {md(batch.root.name)} · {len(batch.cases)} "
                             f"cases, {n_failed} failed")
            self.table = gui.add_markdown(table_markdown(batch, None, self._reviews))
            none = not self._keys
            self.case = gui.add_dropdown("Case", self._keys or ["(none)"], disabled=none)
            self.prev = gui.add_button("Prev", disabled=none)
            self.next = gui.add_button("Next", disabled=none)
            self.status = gui.add_markdown("no case to show" if none else "")
        self.case.on_update(lambda _: self.show(self.case.value))
        self.prev.on_click(lambda _ev: self.step(-1))
        self.next.on_click(lambda _ev: self.step(+1))
        if self._keys:
            self.show(self._keys[0])

    # ----- what the viewer's CLI and tests use, as on a ViewerApp -----

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        from colonmatch.viewer.access import page_url

        return page_url(self.server.get_host(), self.port, self.token)

    @property
    def data(self):
        """The shown case's ``ResultData`` (None when none is shown)."""
        return None if self.app is None else self.app.data

    def step(self, delta: int) -> None:
        """Show the case ``delta`` places on in the table (Prev: -1, Next: +1), if there is one."""
        with self._lock:
            if not self._keys:
                return
            i = self._keys.index(self.current) if self.current in self._keys else 0
            j = min(max(i + delta, 0), len(self._keys) - 1)
            if j != i:
                self.case.value = self._keys[j]       # fires the dropdown's handler: show()

    def show(self, key: str) -> None:
        """Replace the case view by that of ``key`` (``CASE__POSES``)."""
        case = self.batch.case(key)
        if case.result_dir is None:
            raise ValueError(f"case {key} has no result to show: {case.reason}")
        with self._lock:
            if key == self.current:
                return
            t0 = time.perf_counter()
            self._clear()
            self.current = key
            if self.case.value != key:
                self.case.value = key                 # a direct call: the dropdown follows
            self.status.content = f"loading {md(key)} …"
            i = self._keys.index(key)
            self.prev.disabled, self.next.disabled = i == 0, i == len(self._keys) - 1
            self.table.content = table_markdown(self.batch, key, self._reviews)
            error = None
            with self.server.gui.add_folder(f"Case {key}") as folder:
                self._case_folder = folder
                try:
                    self.app = self.make_app(case.result_dir)
                except InputError as exc:       # a damaged case: say so, keep the batch open
                    error = exc
            if error is not None:
                self.status.content = f"**{md(key)} not shown**: {md(str(error))}"
                return
            review = getattr(self.app, "review", None)
            if review is not None:
                review.on_saved = lambda r, key=key: self._saved(key, r)
            self._move_cameras()
            self.switch_time_s = time.perf_counter() - t0
            self.status.content = (f"case {i + 1} of {len(self._keys)}: {md(key)} "
                                   f"(built in {self.switch_time_s:.1f} s)")

    def stop(self) -> None:
        with self._lock:
            if self.app is not None:
                self.app.stop_threads()
        self.server.stop()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C), then stop the server."""
        from colonmatch.viewer.access import wait_until_interrupted

        wait_until_interrupted(self.stop)

    # ----- internals -----

    def _clear(self) -> None:
        """Remove the shown case: its frame-decoding thread, GUI folder and scene nodes."""
        if self.app is not None:
            self.app.stop_threads()
            self.app = None
        if self._case_folder is not None:
            self._case_folder.remove()
            self._case_folder = None
        self.server.scene.reset()

    def _move_cameras(self) -> None:
        """Connected tabs look at the new case as a new tab would (the case's initial camera)."""
        cam = self.server.initial_camera
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = cam.position
                client.camera.look_at = cam.look_at

    def _saved(self, key: str, review) -> None:
        self._reviews[key] = review.decision
        self.table.content = table_markdown(self.batch, self.current, self._reviews)


def md(text: str) -> str:
    from colonmatch.viewer.panels import plain_markdown

    return plain_markdown(text)


def _int(text: str | None) -> int | None:
    if text in (None, ""):
        return None
    if not text.isascii() or not text.isdigit():      # int() takes "٣" and "1_0"
        raise ValueError(f"answer_polyp {text[:40]!r} is not a polyp id")
    return int(text)


def _float(text: str | None) -> float | None:
    if text in (None, ""):
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{text[:40]!r} is not a number") from None
