"""Shared fixtures: small phantom cases generated once per test session."""

from __future__ import annotations

import os

import pytest

# OpenCV reads FFmpeg's log level once, when a test first opens a video in this process: the
# CLI sets it before that (colonmatch.cli.main), and tests that run the CLI in-process after
# another test opened a video must see the same quiet FFmpeg.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


@pytest.fixture(scope="session")
def small_paper_case(tmp_path_factory):
    """The ``paper`` phantom at full CT resolution with a small, short video (320x90, 6 frames)."""
    from colonmatch.phantom import make_phantom

    out = tmp_path_factory.mktemp("phantom") / "paper_small"
    make_phantom(out, seed=0, preset="paper", width=320, height=90, n_frames=6, progress=False)
    return out


@pytest.fixture(scope="session")
def sweep_case(tmp_path_factory):
    """A paper phantom with enough parallax for a reconstruction (640x180, 16 frames)."""
    from colonmatch.phantom import make_phantom

    out = tmp_path_factory.mktemp("phantom") / "paper_sweep"
    make_phantom(out, seed=0, preset="paper", width=640, height=180, n_frames=16, progress=False)
    return out


@pytest.fixture(scope="module")
def browser():
    """Headless Debian chromium through playwright (tests marked ``browser``). Module-scoped:
    playwright's sync API holds an asyncio loop on this thread while it runs, which would
    break the tests after it that run their own (``asyncio.run``)."""
    from pathlib import Path

    from tests.fixtures.screenshot import CHROMIUM, headless_chromium

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium; `make test` does it)")
    pytest.importorskip("playwright.sync_api")
    with headless_chromium() as b:
        yield b


# Property tests draw the same examples on every run, so CI is deterministic.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("colonmatch", derandomize=True, deadline=None)
_hyp_settings.load_profile("colonmatch")
