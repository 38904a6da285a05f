"""The viewer's WebSocket takes only its own pages (Origin, --allow-origin, --token), it reads only
the result and case folders, and bad optional files are notes."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import inspect
import json
import shutil
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.recon.record import load_recon_record, write_recon_record
from colonmatch.run.record import RunInputs, RunRecord, write_run_record
from colonmatch.run.settings import RunSettings
from colonmatch.viewer.access import AccessPolicy, normalise_origin
from colonmatch.viewer.data import load_result
from tests.fixtures.synthetic.result_dir import make_result_dir

TUNNEL = "http://localhost:9000"


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return make_result_dir(tmp_path_factory.mktemp("sec") / "result", n_patches=20, n_theta=16, n_len=20)


@pytest.fixture(scope="module")
def app(result):
    from colonmatch.viewer.app import serve

    a = serve(result.root, port=0, block=False, allow_origins=[TUNNEL])
    yield a
    a.stop()


def handshake(port: int, origin: str | None = None, path: str = "/") -> tuple[int, int, str]:
    """(HTTP status of the handshake, scene bytes received, the refusal's text)."""
    import viser
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    async def go():
        try:
            async with connect(f"ws://127.0.0.1:{port}{path}", origin=origin, proxy=None,
                               subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
                               open_timeout=10) as ws:
                n = 0
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(5):
                        while n < 10_000:          # the first messages of the scene are enough
                            n += len(await ws.recv())
                return 101, n, ""
        except InvalidStatus as exc:
            return exc.response.status_code, 0, exc.response.body.decode()

    return asyncio.run(go())


# ----- the WebSocket: Origin, --allow-origin, token -----

@pytest.mark.parametrize("origin", ["http://evil.example", "https://evil.example:{port}", "null",
                                    "http://127.0.0.1:{other}", "http://localhost:9001"])
def test_foreign_origin_is_refused_in_the_handshake(app, origin):
    origin = origin.format(port=app.port, other=app.port + 1)
    status, received, why = handshake(app.port, origin)
    assert (status, received) == (403, 0)
    assert "is not this viewer's page" in why and len(why) < 300       # the reason, not the scene
    assert len(app.server.get_clients()) == 0


@pytest.mark.parametrize("origin", ["http://127.0.0.1:{port}", "http://localhost:{port}",
                                    "http://LOCALHOST:{port}", TUNNEL, TUNNEL + "/", None])
def test_own_page_allowed_origin_and_non_browser_clients_get_the_scene(app, origin):
    """No Origin: only non-browser clients omit it (browsers always send it), and they could
    send any, so refusing them protects nothing; the token covers that case."""
    status, received, _ = handshake(app.port, None if origin is None else origin.format(port=app.port))
    assert status == 101 and received >= 10_000


def test_token_is_carried_by_the_printed_url(result):
    from colonmatch.viewer.app import serve

    a = serve(result.root, port=0, block=False, token="s3cret-Tok_en")
    try:
        own = f"http://127.0.0.1:{a.port}"
        # viser's client takes its WebSocket URL from ?websocket=, so the token rides there.
        ws_url = parse_qs(urlsplit(a.url).query)["websocket"][0]
        assert a.url.startswith(own + "/?websocket=") and ws_url.endswith("?token=s3cret-Tok_en")
        assert handshake(a.port, own, urlsplit(ws_url).path + "?" + urlsplit(ws_url).query)[0] == 101
        for path in ("/", "/?token=wrong", "/?token="):
            status, received, why = handshake(a.port, own, path)
            assert (status, received) == (403, 0) and "token" in why
        assert handshake(a.port, "http://evil.example", "/?token=s3cret-Tok_en")[0] == 403
    finally:
        a.stop()


def test_origins_are_normalised_and_bad_ones_named():
    assert normalise_origin("HTTPS://Viewer.Example.org/") == "https://viewer.example.org:443"
    assert normalise_origin("http://[::1]:9000") == "http://[::1]:9000"
    for bad in ("localhost:9000", "http://host/path", "ftp://host", "http://user@host", "http://h:x"):
        with pytest.raises(InputError, match="--allow-origin"):
            normalise_origin(bad)
    assert AccessPolicy.make("0.0.0.0").own_origins(8080) == (
        "http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080")
    assert "http://10.1.2.3:8080" in AccessPolicy.make("10.1.2.3").own_origins(8080)
    assert AccessPolicy().refusal(["http://localhost:8080", "http://localhost:8080"], "/", 8080)


def test_cli_bad_allow_origin_is_one_line_exit_2(result, monkeypatch, capsys):
    from colonmatch.cli import main

    monkeypatch.setattr("sys.argv", ["colonmatch", "view", str(result.root), "--allow-origin", "evil"])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "--allow-origin: 'evil'" in err


def test_viser_still_starts_its_websocket_through_the_hooked_call():
    """viewer/access.py wraps websockets.asyncio.server.serve as viser 1.1.1's server thread
    calls it; an upgrade that changes this fails here first."""
    from viser.infra import WebsockServer

    src = inspect.getsource(WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in src and "process_request=" in src


def test_a_server_that_bypasses_the_hook_is_not_served(monkeypatch):
    import websockets.asyncio.server as ws_server

    from colonmatch.viewer import access

    access._install()
    monkeypatch.setattr(ws_server, "serve", access._original_serve)     # as if viser went round it
    monkeypatch.setattr(access, "_install", lambda: None)
    with pytest.raises(RuntimeError, match="origin check cannot be installed"):
        access.guarded_server(AccessPolicy(), host="127.0.0.1", port=0, verbose=False)


# ----- files: only the result folder and the recorded case folder -----

def _copy(result, tmp_path) -> Path:
    dst = tmp_path / "r"
    shutil.copytree(result.root, dst)
    return dst


def _frames(folder: Path, n: int = 6) -> Path:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        cv2.imwrite(str(folder / f"{k:04d}.png"), np.full((48, 64, 3), 30 * k, np.uint8))
    return folder


def _set_source(r: Path, source: str) -> None:
    write_recon_record(r / "recon", dataclasses.replace(load_recon_record(r / "recon"), source=source))


def _make_case(folder: Path) -> Path:
    """The files find_case looks for (their contents are not read here), frames and truth."""
    folder.mkdir(parents=True)
    for name in ("ct.nii.gz", "video.mp4"):
        (folder / name).write_bytes(b"")
    (folder / "intrinsics.json").write_text("{}")
    _frames(folder / "frames")
    (folder / "truth.json").write_text(json.dumps(
        {"polyps": [{"id": 1, "diameter_mm": 12.0, "base_center": [0, 0, 0]}], "target_polyp_id": 1}))
    return folder


def _record_case(r: Path, case: str) -> None:
    write_run_record(r, RunRecord(case=case, inputs=RunInputs(), metric=False, settings=RunSettings(),
                                  timings_s={}))


@pytest.mark.parametrize("source", ["{outside}", "../../elsewhere/frames"])  # relative: to recon/
def test_source_outside_the_result_is_a_note_not_a_read(result, tmp_path, source):
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon" / "frames")
    outside = _frames(tmp_path / "elsewhere" / "frames")
    _set_source(r, source.format(outside=outside))
    d = load_result(r)
    assert d.camera is not None and d.camera.frames == () and d.camera.video is None
    assert any(str(outside) in n or "elsewhere" in n for n in d.notes if "outside the result" in n)


def test_source_video_outside_is_a_note(result, tmp_path):
    cv2 = pytest.importorskip("cv2")
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon" / "frames")
    video = tmp_path / "video.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for k in range(6):
        w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    w.release()
    _set_source(r, str(video))
    d = load_result(r)
    assert d.camera.video is None and any(f"{video} is outside the result folder" in n for n in d.notes)


def test_symlinks_out_of_the_result_are_not_followed(result, tmp_path):
    outside = _frames(tmp_path / "elsewhere")
    r = _copy(result, tmp_path)
    link = sorted((r / "recon" / "frames").iterdir())[2]
    link.unlink()
    link.symlink_to(outside / "0002.png")
    d = load_result(r)
    assert d.camera.frames == () and any("1 images in" in n and "link outside" in n for n in d.notes)
    shutil.rmtree(r / "recon" / "frames")
    (r / "recon" / "frames").symlink_to(outside, target_is_directory=True)
    d = load_result(r)
    assert d.camera.frames == () and any("frames is outside the result folder" in n for n in d.notes)
    # A required file is an error.
    shutil.copy(r / "ctc" / "colon.ply", tmp_path / "colon.ply")
    (r / "ctc" / "colon.ply").unlink()
    (r / "ctc" / "colon.ply").symlink_to(tmp_path / "colon.ply")
    with pytest.raises(InputError, match="colon.ply: resolves to .*outside the result folder"):
        load_result(r)


def test_the_recorded_case_folder_is_read_relative_or_absolute(result, tmp_path):
    case = _make_case(tmp_path / "case")
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon" / "frames")
    (r / "truth.json").unlink()
    for recorded in ("../case", str(case)):
        _record_case(r, recorded)
        d = load_result(r)
        assert d.notes == ()
        assert [p.parent for p in d.camera.frames] == [case / "frames"] * 6
        assert d.polyp_diameters == {1: 12.0}


def test_a_case_that_is_not_a_case_folder_is_a_note(result, tmp_path):
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon" / "frames")
    (r / "truth.json").unlink()
    elsewhere = tmp_path / "home"
    _frames(elsewhere / "frames")
    (elsewhere / "truth.json").write_text((result.root / "truth.json").read_text())
    _record_case(r, str(elsewhere))
    d = load_result(r)
    assert d.camera.frames == () and d.target_polyp_id is None
    assert any("'case'" in n and "is not a case folder" in n for n in d.notes)


# ----- bad files: required ones are one-line errors, optional ones notes -----

def test_cli_infinite_sigma_is_one_line_exit_2(result, tmp_path, monkeypatch, capsys):
    from colonmatch.cli import main

    r = _copy(result, tmp_path)
    lines = (r / "score" / "scores.csv").read_text().splitlines()
    row = lines[2].split(",")
    row[2] = "inf"
    lines[2] = ",".join(row)
    (r / "score" / "scores.csv").write_text("\n".join(lines) + "\n")
    monkeypatch.setattr("sys.argv", ["colonmatch", "view", str(r), "--port", "0"])
    with pytest.raises(SystemExit) as exc:
        main()
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "scores.csv: line 3" in err


def _replace_in(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


@pytest.mark.parametrize("damage, note", [
    (lambda r: (r / "run.json").write_text("{"), "run.json: corrupt JSON"),
    (lambda r: (r / "run.json").write_text("[]"), "run.json: not a run record"),
    (lambda r: _record_case(r, 5), "run.json: 'case' is not a path (5)"),
    (lambda r: _record_case(r, "/"), "run.json: 'case' / is not a case folder"),
    (lambda r: (r / "recon" / "reconstruction.json").write_text("{"), "reconstruction.json: corrupt JSON"),
    (lambda r: (r / "recon" / "reconstruction.json").write_text("{}"),
     "reconstruction.json: not a reconstruction record"),
    (lambda r: _replace_in(r / "recon" / "reconstruction.json", '"width": 64', '"width": -1'),
     "reconstruction.json (intrinsics): width"),
    (lambda r: _replace_in(r / "recon" / "reconstruction.json", '"source": "frames"', '"source": 5'),
     "'source' is not a path (5): ignored"),
    (lambda r: (r / "truth.json").write_text("{"), "truth.json: not valid JSON"),
    (lambda r: (r / "truth.json").write_text("[1]"), "truth.json: no 'polyps' list"),
    (lambda r: (r / "truth.json").write_text('{"polyps": [], "target_polyp_id": "x"}'),
     "truth.json: target_polyp_id 'x'"),
])
def test_bad_optional_file_is_a_note(result, tmp_path, damage, note):
    r = _copy(result, tmp_path)
    damage(r)
    d = load_result(r)
    assert any(note in n for n in d.notes), d.notes
    assert d.camera is not None and len(d.methods) == 2 and d.cloud_oc is not None


def test_notes_quoting_a_file_show_as_text_not_html(result, tmp_path):
    """Notes quote the files (a run.json's keys here), and viser renders raw HTML in markdown."""
    from colonmatch.viewer.panels import plain_markdown

    r = _copy(result, tmp_path)
    (r / "run.json").write_text(json.dumps({"<img src=x onerror=alert(1)>": 1, "[a](javascript:x)": 2}))
    note = next(n for n in load_result(r).notes if "run.json" in n)
    shown = plain_markdown(note)
    assert "<img" in note and "<" not in shown and "](" not in shown and "&lt;img" in shown
