"""A batch folder in a real headless browser (Debian chromium via playwright):
open it, step to the second case, type a comment, click Accept; the verdict is then in that
case's review.json. Prints the times from ``serve`` to the first heatmap and of a case switch.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.fixtures.screenshot import (
    VIEWPORT,
    heatmap_visible,
    scene_pixels,
    wait_for,
)

pytestmark = pytest.mark.browser


def field(page, label: str):
    """The text box of viser's GUI element labelled ``label``: in the row of that <label>
    (viser 1.1.1's label ``for`` names an id its text inputs do not carry)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[contains("
                        "@class, 'mantine-Flex-root')][1]//*[self::textarea or self::input]").first


def test_batch_review_in_browser(browser, tmp_path):
    from colonmatch.viewer.app import serve
    from tests.test_viewer_review import make_batch

    root = make_batch(tmp_path / "batch")
    t0 = time.perf_counter()
    b = serve(root, port=0, block=False)
    try:
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(b.url)
        page.wait_for_selector("canvas", timeout=30_000)
        wait_for(lambda: heatmap_visible(scene_pixels(page)), 90, "the first case's heatmap")
        t_first = time.perf_counter() - t0
        assert b.current == "c0__gt"
        wait_for(lambda: page.get_by_text("Case c0__gt").count() > 0, 20, "the first case's folder")

        # Next: the second case replaces the first, in the scene and in the panel.
        before = scene_pixels(page)
        t1 = time.perf_counter()
        page.get_by_role("button", name="Next").click()
        wait_for(lambda: b.current == "c1__gt" and b.app is not None, 30, "the server to switch")
        shown = wait_for(lambda: (lambda im: im if np.abs(im - before).mean() > 1 and heatmap_visible(im)
                                  else None)(scene_pixels(page)), 60, "the second case's heatmap")
        t_switch = time.perf_counter() - t1
        assert shown is not None
        wait_for(lambda: page.get_by_text("Case c1__gt").count() > 0
                 and page.get_by_text("Case c0__gt").count() == 0, 20, "the panel to follow")
        assert b.data.root == root / "cases" / "c1__gt"
        print(f"serve(batch) to the first heatmap {t_first:.1f} s (server {b.open_time_s:.2f} s); "
              f"Next to the second heatmap {t_switch:.1f} s (server {b.switch_time_s:.2f} s)")

        # Type a comment and a name, click Accept: the verdict lands in that case's review.json.
        comment = "polyp 1 matches the CTC report"
        field(page, "Comment").fill(comment)
        field(page, "Reviewer").fill("dr-test")
        wait_for(lambda: b.app.review.comment.value == comment
                 and b.app.review.reviewer.value == "dr-test", 20, "the typed text on the server")
        page.get_by_role("button", name="Accept").click()
        path = root / "cases" / "c1__gt" / "review.json"
        wait_for(path.is_file, 20, "review.json")
        (r,) = json.loads(path.read_text(encoding="utf-8"))["reviews"]
        assert (r["decision"], r["comment"], r["reviewer"], r["method"], r["polyp_id"]) == (
            "accept", comment, "dr-test", "cpd", 1)
        assert not (root / "cases" / "c0__gt" / "review.json").exists()
        wait_for(lambda: page.get_by_text("saved ", exact=False).count() > 0, 20, "the status line")
        wait_for(lambda: "accept" in b.table.content, 10, "the table's review column")
        page.close()
    finally:
        b.stop()
