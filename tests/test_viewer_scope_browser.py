"""Scope vs CT in a real browser: the panel's two images line up at the match.

A paper phantom run with ground-truth poses is opened in headless chromium; the match is
selected from the ranked list; the panel's image (the scope's frame above, the CTC colon
rendered from the registered camera below) is read back from the page and the two halves
must line up (``viewer.lineup.image_lineup``); a far wall patch must not. Set
``COLONMATCH_SCREENSHOT_SCOPE=path.png`` to keep the page (docs/img/scope_vs_ct.png) and the
side-by-side PNG the panel downloads.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.screenshot import heatmap_visible, scene_pixels, wait_for

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def phantom_result(sweep_case):
    """``colonmatch run`` with the phantom's true poses, beside its case (so the viewer finds
    the video by the run's recorded ``../case`` path)."""
    import shutil

    from colonmatch.run import RunSettings, run_case

    root = sweep_case.parent / "scope_view"
    if root.exists():
        shutil.rmtree(root)
    root.mkdir()
    shutil.copytree(sweep_case, root / "case")
    run_case(root / "case", root / "result",
             settings=RunSettings(poses="gt", methods=("matcher", "cpd")), echo=lambda *_: None)
    return root / "result"


def panel_halves(page, frame_h: int) -> tuple[np.ndarray, np.ndarray]:
    """The scope panel's image as the browser shows it, split into frame and rendering."""
    import cv2

    # The largest image in the page is the panel's stacked pair (the CT slices are square
    # and sit in a closed folder; the logo is small).
    boxes = [(b["width"] * b["height"], c) for c in page.locator("img").all()
             if (b := c.bounding_box()) is not None]
    assert boxes, "no image in the page"
    img = max(boxes, key=lambda t: t[0])[1]
    png = np.frombuffer(img.screenshot(), np.uint8)
    rgb = cv2.imdecode(png, cv2.IMREAD_COLOR)[..., ::-1]
    h = rgb.shape[0]
    gap = max(1, round(4 * h / (2 * frame_h + 4)))
    half = (h - gap) // 2
    return rgb[:half], rgb[h - half:]


def test_scope_and_ct_line_up_in_the_browser(browser, phantom_result, tmp_path):
    from colonmatch.viewer.app import serve
    from colonmatch.viewer.lineup import image_lineup

    t0 = time.perf_counter()
    app = serve(phantom_result, port=0, block=False)
    try:
        assert app.scope is not None and app.scope.frames is not None, app.panel_notes
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        wait_for(lambda: heatmap_visible(scene_pixels(page)), 120, "the heatmap")
        t_heatmap = time.perf_counter() - t0
        # Select the match: the method's best patch, from the ranked list (the target polyp).
        app.set_method("matcher")
        best = int(app.scores.top(1)[0])
        assert app.data.polyp_ids[best] == app.data.target_polyp_id
        t1 = time.perf_counter()
        page.get_by_role("button", name=f"#1  patch {best} ").click()
        wait_for(lambda: app.selected == best, 20, "the ranked-list row to select the match")
        frame_h = app.scope.sweep.intrinsics.height

        def lined_up():
            real, ct = panel_halves(page, frame_h)
            if real.std() < 5 or ct.std() < 5:
                return None
            return image_lineup(real, ct)

        right = wait_for(lambda: (lambda v: v if v is not None and v > 0.85 else None)(lined_up()),
                         60, "the frame and the CT view to be shown and line up")
        t_side = time.perf_counter() - t1
        # A far wall patch: the same frame, rendered from where that patch's transform puts
        # the scope, does not line up.
        far = int(np.argmax(np.linalg.norm(app.data.centers_mm - app.data.centers_mm[best],
                                           axis=1)))
        app.select(far)           # as a click on its marker does (tests/test_viewer_browser.py)
        wrong = wait_for(lambda: (lambda v: v if v is not None and v < 0.7 else None)(lined_up()),
                         60, "the far patch's view to not line up")
        print(f"heatmap {t_heatmap:.1f} s after serve; side by side {t_side:.1f} s after the "
              f"click (server render {1000 * app.scope.render_s:.0f} ms); line-up right "
              f"{right:.2f}, far wall patch {wrong:.2f}")
        assert right - wrong > 0.3
        # The CT slices through the patch, read by reference from the run's input (nothing of
        # the CT in the result folder).
        assert app.ct is not None, app.panel_notes
        axial = app.ct.images["axial"].image
        assert axial.shape == (256, 256, 3) and axial.std() > 10
        assert not any(p.suffix in (".nii", ".gz", ".dcm", ".mha") for p in
                       phantom_result.rglob("*") if p.is_file())
        # Both PNG exports download from the page: the side by side (frame | rendering) and
        # the current 3-D view (a render the browser makes for the server).
        app.select(best)
        for button, name in (("Download scope | CT (PNG)", "scope_ct_patch"),
                             ("Download the 3-D view (PNG)", "colonmatch_view")):
            with page.expect_download(timeout=60_000) as download:
                page.get_by_role("button", name=button).click()
            assert download.value.suggested_filename.startswith(name)
            data = Path(download.value.path()).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000
        png = app.scope.side_by_side_png()
        if os.environ.get("COLONMATCH_SCREENSHOT_SCOPE"):
            out = Path(os.environ["COLONMATCH_SCREENSHOT_SCOPE"])
            time.sleep(1.0)
            page.screenshot(path=str(out))
            out.with_name(out.stem + "_pair.png").write_bytes(png)
        page.close()
    finally:
        app.stop()
