"""`reconstruct --config OLD/reconstruction.json` reruns a reconstruction with exactly its
recorded settings: the same cloud.ply and poses.txt, byte for byte."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from colonmatch.io.intrinsics import Intrinsics, write_intrinsics
from colonmatch.io.trajectory import write_tum
from colonmatch.recon import ReconSettings, load_recon_settings, reconstruct
from colonmatch.transforms import look_at
from tests.fixtures.synthetic.scenes import bumpy_scene

W, H = 160, 96
KI = Intrinsics(width=W, height=H, fx=100.0, fy=100.0, cx=(W - 1) / 2, cy=(H - 1) / 2)
# Settings none of which is the default: a rerun with the defaults would differ.
OPTIONS = ["--progressive", "--full-size", "--views", "4", "--planes", "24", "--stride", "3",
           "--cost", "variance", "--seed", "3"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("config")
    scene = bumpy_scene(seed=0, distance_mm=30.0)
    T = np.stack([look_at(np.array([-3 + 6 * i / 9, 0.4 * np.sin(i / 2), -1 + 0.1 * i]),
                          np.array([0.0, 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))
                  for i in range(10)])
    (root / "frames").mkdir()
    for i, Ti in enumerate(T):
        cv2.imwrite(str(root / "frames" / f"{i:06d}.png"), scene.render(KI.K, Ti, (W, H)))
    write_intrinsics(root / "K.json", KI)
    write_tum(root / "traj.txt", np.arange(len(T)) / 25.0, T)
    return root


def _cli(monkeypatch, capfd, args) -> tuple[int, list[str]]:
    """``colonmatch ARGS`` through ``main``: (exit code, stderr lines)."""
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *map(str, args)])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code or 0
    return code, [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]


def _base(root, out) -> list:
    return ["reconstruct", root / "frames", "--intrinsics", root / "K.json", "--poses",
            root / "traj.txt", "--out", out]


def test_config_reruns_with_the_recorded_settings(inputs, tmp_path, monkeypatch, capfd):
    first, again = tmp_path / "first", tmp_path / "again"
    assert _cli(monkeypatch, capfd, _base(inputs, first) + OPTIONS)[0] == 0
    recorded = load_recon_settings(first / "reconstruction.json")
    assert recorded != ReconSettings()
    assert (recorded.sweep.n_views, recorded.sweep.n_planes, recorded.sweep.cost,
            recorded.ref_stride, recorded.seed) == (4, 24, "variance", 3, 3)
    assert recorded.frames.upper_field is False and recorded.frames.scale == (1.0, 1.0)

    code, err = _cli(monkeypatch, capfd, _base(inputs, again)
                     + ["--config", first / "reconstruction.json", "--workers", "1"])
    assert code == 0, err
    for name in ("cloud.ply", "poses.txt", "depth/000003.npy"):
        assert (again / name).read_bytes() == (first / name).read_bytes(), name
    assert sorted(p.name for p in (again / "depth").iterdir()) == [
        f"{i:06d}.npy" for i in (0, 3, 6, 9)]            # stride 3, as recorded
    rerun = load_recon_settings(again)
    assert rerun.sweep.threads == 1 and rerun == ReconSettings(
        **{**vars(recorded), "sweep": type(recorded.sweep)(**{**vars(recorded.sweep),
                                                              "threads": 1})})

    # The Python twin: the same settings, read from the folder, give the same bytes.
    res = reconstruct(inputs / "frames", KI, tmp_path / "twin", poses=inputs / "traj.txt",
                      settings=load_recon_settings(first), progress=False)
    assert (res.out_dir / "cloud.ply").read_bytes() == (first / "cloud.ply").read_bytes()


@pytest.mark.parametrize("option", [["--planes", "32"], ["--step", "2"], ["--no-detect-mask"],
                                    ["--scan", "auto"], ["--seed", "0"]])
def test_an_option_that_changes_a_setting_is_refused_with_config(inputs, tmp_path, monkeypatch,
                                                                 capfd, option):
    old = tmp_path / "old"
    old.mkdir()
    (old / "reconstruction.json").write_text('{"settings": {}}\n', encoding="utf-8")
    out = tmp_path / "out"
    code, err = _cli(monkeypatch, capfd, _base(inputs, out) + ["--config", old, *option])
    named = option[0].replace("--no-", "--")             # a flag pair is named by its first
    assert code == 2 and len(err) == 1 and named in err[0] and "--config" in err[0], err
    assert not out.exists()


def test_a_config_that_is_not_a_record_is_named(inputs, tmp_path, monkeypatch, capfd):
    bad = tmp_path / "reconstruction.json"
    bad.write_text('{"settings": {"sweep": {"n_planes": 2}}}\n', encoding="utf-8")
    code, err = _cli(monkeypatch, capfd, _base(inputs, tmp_path / "out") + ["--config", bad])
    assert code == 2 and "--planes" in err[0] and not (tmp_path / "out").exists()
    bad.write_text('{"settings": {"sweep": {"n_plane": 24}}}\n', encoding="utf-8")
    code, err = _cli(monkeypatch, capfd, _base(inputs, tmp_path / "out") + ["--config", bad])
    assert code == 2 and str(bad) in err[0] and "n_plane" in err[0]
