"""The viewer in a real headless browser: Debian's chromium (SwiftShader WebGL) via playwright.

One page walks through the review: the heatmap appears, another method recolours it, a row
of the ranked list and then a patch marker in the canvas select patches, a second tab joins.
Set ``COLONMATCH_SCREENSHOT=path.png`` to keep the first screenshot (docs/img/viewer.png).
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

from tests.fixtures.screenshot import (
    VIEWPORT,
    heatmap_visible,
    save_page,
    scene_pixels,
    wait_for,
)

pytestmark = pytest.mark.browser


def cloud_pixels(img: np.ndarray) -> int:
    """Pixels of the OC cloud's orange (230, 120, 90) under any brightness."""
    rgb = img.reshape(-1, 3).astype(float)
    chroma = rgb / np.maximum(rgb.sum(1, keepdims=True), 1)
    ref = np.array([230, 120, 90]) / 440
    return int(((np.linalg.norm(chroma - ref, axis=1) < 0.04) & (rgb.max(1) > 80)).sum())


def test_review_in_browser(browser, tmp_path):
    from colonmatch.viewer.app import serve
    from tests.fixtures.synthetic.result_dir import make_result_dir

    res = make_result_dir(tmp_path / "result", n_patches=40)
    app = serve(res.root, port=0, block=False)
    try:
        page = browser.new_page(viewport=VIEWPORT)
        t0 = time.perf_counter()
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)

        # The page loads and the canvas shows the heatmap's colours.
        def shows_heatmap():
            img = scene_pixels(page)
            return img if heatmap_visible(img) else None
        wait_for(shows_heatmap, 90, "the heatmap in the canvas")
        print(f"heatmap visible {time.perf_counter() - t0:.1f} s after page.goto")
        if os.environ.get("COLONMATCH_SCREENSHOT"):
            save_page(page, os.environ["COLONMATCH_SCREENSHOT"])
        assert len(app.server.get_clients()) == 1

        # A row of the ranked list selects its patch (server state, panel and scene change).
        row2 = int(app.scores.top(2)[1])
        before = scene_pixels(page)
        page.get_by_role("button", name=f"#2  patch {row2} ").click()
        wait_for(lambda: app.selected == row2, 20, "the ranked-list row to select its patch")
        wait_for(lambda: page.get_by_text(f"patch {row2}", exact=True).count() > 0, 20, "the panel to update")
        assert row2 == res.polyp_patches[2]

        # "Fly to" puts this tab's camera in the lumen, facing the patch with the OC cloud on it.
        page.get_by_role("button", name="Fly to (view from the lumen)").click()
        client = next(iter(app.server.get_clients().values()))
        expect = app.data.centers_mm[row2] + app.data.normals[row2] * app.settings.fly_distance_mm
        wait_for(lambda: np.allclose(client.camera.position, expect, atol=0.5), 20, "the camera to fly")
        inside = wait_for(lambda: (lambda im: im if cloud_pixels(im) > 200 else None)(scene_pixels(page)), 30,
                       "the registered OC cloud in the view from the lumen")
        if os.environ.get("COLONMATCH_SCREENSHOT"):
            page.screenshot(path=os.environ["COLONMATCH_SCREENSHOT"].replace(".png", "_lumen.png"))
        assert (np.abs(inside - before).max(2) > 30).sum() > 1000

        # Picking another method in the GUI's dropdown changes the colours.
        before = scene_pixels(page)
        page.locator("input[value='cpd']").first.click()
        page.get_by_role("option", name="icp-point").click()
        wait_for(lambda: app.method == "icp-point", 20, "the method to change on the server")
        changed = wait_for(lambda: (lambda im: im if np.abs(im - before).mean() > 3 else None)(scene_pixels(page)),
                        30, "the colours to change")
        assert heatmap_visible(changed)
        assert app.selected == res.best["icp-point"]

        # Clicking a patch marker in the canvas selects it: fly to a patch (its marker is then
        # at the centre of the view), click there.
        target = next(k for k in range(len(app.data.centers_mm))
                      if k not in (app.selected, app.scores.best) and app.data.labels[k] == "wall")
        app.fly_to(client, target)
        time.sleep(1.5)
        page.mouse.click(VIEWPORT["width"] / 2, VIEWPORT["height"] / 2)
        wait_for(lambda: app.selected == target, 30, f"a canvas click to select patch {target}")

        # A second tab joins the same scene.
        page2 = browser.new_page(viewport={"width": 640, "height": 400})
        page2.goto(app.url)
        wait_for(lambda: len(app.server.get_clients()) == 2, 30, "a second client")
        page2.close()
        page.close()
    finally:
        app.stop()


@pytest.mark.slow
def test_open_time_200k_vertices_370_patches(browser, tmp_path):
    """The budget: a 370-patch result on a 200k-vertex mesh opens in under 5 s."""
    from colonmatch.viewer.app import serve
    from tests.fixtures.synthetic.result_dir import make_result_dir

    res = make_result_dir(tmp_path / "big", n_patches=370, n_theta=400, n_len=500)
    assert res.n_vertices == 200_000
    t0 = time.perf_counter()
    app = serve(res.root, port=0, block=False)
    try:
        t_server = time.perf_counter() - t0
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        wait_for(lambda: heatmap_visible(scene_pixels(page)), 120, "the 200k-vertex heatmap")
        t_total = time.perf_counter() - t0
        print(f"server ready {t_server:.2f} s (app {app.open_time_s:.2f} s), "
              f"heatmap in the browser {t_total:.2f} s")
        assert t_server < 5.0
        page.close()
    finally:
        app.stop()
        shutil.rmtree(tmp_path / "big", ignore_errors=True)


def test_token_url_connects_and_the_plain_url_does_not(browser, tmp_path):
    """viser's client carries ``--token`` to the WebSocket through ``?websocket=`` (reloads too);
    the page without it is refused."""
    from colonmatch.viewer.access import new_token
    from colonmatch.viewer.app import serve
    from tests.fixtures.synthetic.result_dir import make_result_dir

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=16, n_len=20)
    app = serve(res.root, port=0, block=False, token=new_token())
    try:
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(app.url)
        wait_for(lambda: len(app.server.get_clients()) == 1, 30, "the page with the token to connect")
        page.reload()
        wait_for(lambda: "token=" in page.url and len(app.server.get_clients()) == 1, 30,
                 "the reloaded page to connect again")
        plain = browser.new_page(viewport=VIEWPORT)
        plain.goto(f"http://127.0.0.1:{app.port}")
        plain.wait_for_selector("canvas", timeout=30_000)
        time.sleep(3)                  # the client's first attempts, refused
        assert len(app.server.get_clients()) == 1
        plain.close()
        page.close()
    finally:
        app.stop()


def test_a_page_of_another_origin_cannot_open_the_websocket(browser, tmp_path):
    """The cross-site WebSocket attack: a page from elsewhere (here another port) opens a WebSocket to
    the viewer; the browser sends that page's Origin and the handshake is refused."""
    import http.server
    import threading

    import viser

    from colonmatch.viewer.app import serve
    from tests.fixtures.synthetic.result_dir import make_result_dir

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=16, n_len=20)
    app = serve(res.root, port=0, block=False)
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "index.html").write_text("<html><body>a page</body></html>")
    handler = lambda *a: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path / "site"))  # noqa: E731
    other = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=other.serve_forever, daemon=True).start()
    js = f"""() => new Promise(done => {{
        const ws = new WebSocket("ws://127.0.0.1:{app.port}", ["viser-v{viser.__version__}"]);
        ws.onopen = () => {{ ws.close(); done("open"); }};
        ws.onerror = () => done("refused");
    }})"""
    try:
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{other.server_port}/index.html")
        assert page.evaluate(js) == "refused"
        page.goto(app.url)              # the viewer's own page: the same script connects
        assert page.evaluate(js) == "open"
        page.close()
    finally:
        other.shutdown()
        app.stop()
