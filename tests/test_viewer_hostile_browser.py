"""A hostile batch folder in a real headless browser (Debian chromium via playwright): its
results.csv (a method named with an ``<img>`` tag and a markdown image, a failed case's
status, a case folder's name) and its case's review.json (the same in method, time, comment,
reviewer) show as text, and the page makes no request but to the viewer's own address.

Unescaped, viser 1.1.1 fetches ``<img src="...">`` and ``![x](...)`` and runs ``onerror``.
"""

from __future__ import annotations

import time
from urllib.parse import urlsplit

import pytest

from tests.fixtures.screenshot import VIEWPORT, wait_for
from tests.test_viewer_hostile import (
    HOSTILE_CASE,
    HOSTILE_METHOD,
    IMG,
    IMG_BARE,
    MD_IMG,
    hostile_batch,
)

pytestmark = pytest.mark.browser


def test_hostile_review_and_batch_table_render_as_text(browser, tmp_path):
    from colonmatch.viewer.app import serve

    b = serve(hostile_batch(tmp_path / "batch"), port=0, block=False)
    try:
        page = browser.new_page(viewport=VIEWPORT)
        requests: list[str] = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(b.url)
        assert b.current == "c0__gt"

        def text():
            return page.inner_text("body")
        # The table and the case's last review are on the page (as text or not).
        wait_for(lambda: "colonmatch batch" in text() and "last review" in text(), 60,
                 "the batch table and the review")
        time.sleep(2)          # time for any image the page would load to be asked for
        own = urlsplit(b.url)
        elsewhere = [u for u in requests if urlsplit(u).scheme not in ("data", "blob")
                     and (urlsplit(u).scheme, urlsplit(u).netloc) != (own.scheme, own.netloc)]
        assert not elsewhere, elsewhere
        # The method header, the failed case's status, a case name, the review's fields.
        shown = text()
        for s in (HOSTILE_METHOD, HOSTILE_CASE, f"input error: {IMG} {MD_IMG}",
                  f"by <b onclick=x>eve, {IMG}", f"{MD_IMG} {IMG_BARE}"):
            assert s in shown, s
        # No element from the files: viser's own page has no handler attributes, iframes nor
        # images from elsewhere.
        planted = page.evaluate("[...document.querySelectorAll('[onerror], [onclick], iframe, "
                                "img[src*=\"127.0.0.2\"]')].map(e => e.outerHTML.slice(0, 80))")
        assert planted == [], planted
        page.close()
    finally:
        b.stop()
