"""A user's lumen mask instead of the built-in air segmentation: the same wall from the built-in
lumen, the true lumen, an organ mask (lumen and wall) or an eroded one; clear errors otherwise."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from colonmatch.ctc import CTCSettings, extract_ctc
from colonmatch.ctc.segment import segment_lumen
from colonmatch.errors import InputError
from colonmatch.io.ct import write_ct
from colonmatch.run.case import find_case
from tests.fixtures.synthetic.torus_ct import (
    Torus,
    area_samples,
    make_volume,
    rotation,
    true_distance_mm,
)

SETTINGS = CTCSettings(n_patches=40, patch_radius_mm=6.0, point_spacing_mm=0.8)
# The wall from a mask lies where the built-in one does: within this of the built-in mesh at
# every sample (the same HU iso-surface; only the region around it comes from the mask).
SAME_WALL_MM = 0.01


@pytest.fixture(scope="module")
def torus_case(tmp_path_factory):
    """An oblique torus colon, its built-in run, and the signed distance to its true wall per voxel."""
    root = tmp_path_factory.mktemp("lumen_mask")
    torus = Torus(centre_mm=np.array([12.0, -150.0, 340.0]))
    ct = make_volume(torus, direction=rotation([1.0, 2.0, 3.0], 0.7))
    write_ct(root / "ct.nii.gz", ct)
    built_in = extract_ctc(ct, root / "built_in", settings=SETTINGS, progress=False)
    z, y, x = np.indices(ct.hu_zyx.shape)
    points = ct.index_to_physical(np.stack([x.ravel(), y.ravel(), z.ravel()], -1))
    signed_mm = torus.signed_distance(points).reshape(ct.hu_zyx.shape)   # < 0 in the lumen
    return root, torus, ct, built_in, signed_mm


def _save(root, name, ct, labels) -> object:
    write_ct(root / name, dataclasses.replace(ct, hu_zyx=np.asarray(labels, np.float32)))
    return root / name


def _mesh(out_dir):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(out_dir / "colon.ply"))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def _wall_offset_mm(out_a, out_b) -> float:
    """Largest distance from b's wall (area samples) to a's mesh (point to triangle)."""
    import open3d as o3d

    Va, Fa = _mesh(out_a)
    Vb, Fb = _mesh(out_b)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(Va.astype(np.float32)), o3d.core.Tensor(Fa.astype(np.uint32)))
    samples = area_samples(Vb, Fb, 20000).astype(np.float32)
    return float(scene.compute_distance(o3d.core.Tensor(samples)).numpy().max())


def test_the_built_in_lumen_as_a_mask_file_gives_the_same_ctc(torus_case):
    root, _, ct, built_in, _ = torus_case
    lumen = segment_lumen(ct, settings=SETTINGS)
    labels = np.zeros(ct.hu_zyx.shape, np.uint8)
    labels[lumen.box_zyx][lumen.mask_zyx] = 1
    out = root / "from_built_in"
    result = extract_ctc(ct, out, settings=SETTINGS, progress=False,
                         lumen_mask=_save(root, "lumen_mask.nii.gz", ct, labels))
    Va, Fa = _mesh(built_in.out_dir)
    Vb, Fb = _mesh(out)
    np.testing.assert_array_equal(Va, Vb)
    np.testing.assert_array_equal(Fa, Fb)
    np.testing.assert_array_equal(result.patches.centers_mm, built_in.patches.centers_mm)
    assert result.lumen_volume_ml == pytest.approx(built_in.lumen_volume_ml)
    lumen_a = json.loads((built_in.out_dir / "ctc.json").read_text(encoding="utf-8"))["lumen"]
    lumen_b = json.loads((out / "ctc.json").read_text(encoding="utf-8"))["lumen"]
    assert (lumen_a["mask"], lumen_b["mask"], lumen_b["label"]) == ("built-in", "lumen_mask.nii.gz", None)
    assert str(root) not in (out / "ctc.json").read_text(encoding="utf-8")   # a name, not a path


@pytest.mark.parametrize("name, inside_mm", [("true", 0.0), ("organ", 2.0), ("eroded", -1.5)])
def test_true_organ_or_eroded_masks_place_the_wall_where_the_built_in_does(torus_case, name, inside_mm):
    """The true lumen; an organ mask 2 mm into the wall (TotalSegmentator's colon covers the
    wall); a lumen drawn 1.5 mm (about two voxels) short of the wall."""
    root, torus, ct, built_in, signed_mm = torus_case
    out = root / f"mask_{name}"
    extract_ctc(ct, out, settings=SETTINGS, progress=False,
                lumen_mask=_save(root, f"{name}.nii.gz", ct, signed_mm < inside_mm))
    assert _wall_offset_mm(built_in.out_dir, out) <= SAME_WALL_MM
    V, F = _mesh(out)
    assert np.median(true_distance_mm(torus, area_samples(V, F, 20000))) < 0.1   # and the true wall


def test_a_label_of_a_multi_label_mask_picks_the_colon(torus_case):
    root, _, ct, built_in, signed_mm = torus_case
    labels = np.where(signed_mm < 0.0, 2, 0)
    labels[ct.hu_zyx < -800] = np.maximum(labels[ct.hu_zyx < -800], 1)   # other gas: label 1
    path = _save(root, "multi.nii.gz", ct, labels)
    out = root / "label2"
    extract_ctc(ct, out, settings=SETTINGS, progress=False, lumen_mask=path, lumen_label=2)
    assert _wall_offset_mm(built_in.out_dir, out) <= SAME_WALL_MM
    assert json.loads((out / "ctc.json").read_text(encoding="utf-8"))["lumen"]["label"] == 2
    with pytest.raises(InputError, match=r"no voxel has label 7.*labels present: 0 \(\d+ voxels\), 1 \(\d+ voxels\), 2 ") as info:
        extract_ctc(ct, root / "label7", settings=SETTINGS, progress=False, lumen_mask=path, lumen_label=7)
    assert info.value.source == str(path) and not (root / "label7").exists()


@pytest.mark.parametrize("change, problem", [
    (lambda v: dataclasses.replace(v, origin_xyz=v.origin_xyz + [0.0, 0.4, 0.0]), "origin"),
    (lambda v: dataclasses.replace(v, hu_zyx=v.hu_zyx[1:]), "size"),
    (lambda v: dataclasses.replace(v, spacing_xyz=v.spacing_xyz * [1.0, 1.0, 1.01]), "spacing"),
    (lambda v: dataclasses.replace(v, direction=rotation([0.0, 0.0, 1.0], 0.01) @ v.direction), "direction"),
])
def test_a_mask_on_another_grid_fails_naming_the_file_and_the_mismatch(torus_case, change, problem):
    root, _, ct, _, signed_mm = torus_case
    path = root / f"grid_{problem}.nii.gz"
    write_ct(path, change(dataclasses.replace(ct, hu_zyx=(signed_mm < 0).astype(np.float32))))
    out = root / f"out_{problem}"
    with pytest.raises(InputError, match=f"not on the CT's grid: {problem}") as info:
        extract_ctc(ct, out, settings=SETTINGS, progress=False, lumen_mask=path)
    assert info.value.source == str(path) and not out.exists()


def test_empty_airless_or_conflicting_masks_fail_clearly(torus_case):
    root, _, ct, _, signed_mm = torus_case
    cases = [({"lumen_mask": _save(root, "empty.nii.gz", ct, np.zeros(ct.hu_zyx.shape))}, "empty"),
             ({"lumen_mask": _save(root, "tissue.nii.gz", ct, (signed_mm > 3.0) & (ct.hu_zyx > -300))}, "no air inside"),
             ({"lumen_mask": signed_mm < 0, "seed_point_mm": [0.0, 0.0, 0.0]}, "not both"),
             ({"lumen_label": 1}, "needs --lumen-mask"),
             ({"lumen_mask": root / "absent.nii.gz"}, "lumen mask not found")]
    for kw, problem in cases:
        with pytest.raises(InputError, match=problem):
            extract_ctc(ct, root / "bad", settings=SETTINGS, progress=False, **kw)
        assert not (root / "bad").exists()


def test_cli_takes_the_mask_and_its_label(torus_case):
    from colonmatch.cli import _register, app

    root, _, ct, _, signed_mm = torus_case
    path = _save(root, "cli_mask.nii.gz", ct, np.where(signed_mm < 0, 4, 0))
    _register()
    res = CliRunner().invoke(app, ["ctc", str(root / "ct.nii.gz"), "--out", str(root / "cli"),
                                   "--patches", "40", "--patch-radius", "6",
                                   "--lumen-mask", str(path), "--lumen-label", "4"])
    assert res.exit_code == 0, res.output
    assert "(from cli_mask.nii.gz)" in res.output
    lumen = json.loads((root / "cli" / "ctc.json").read_text(encoding="utf-8"))["lumen"]
    assert (lumen["mask"], lumen["label"], lumen["air_components_in_mask"]) == ("cli_mask.nii.gz", 4, 1)


def test_progress_bar_counts_the_steps_on_a_terminal_only(torus_case, capsys, monkeypatch):
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    root, _, ct, _, _ = torus_case
    extract_ctc(ct, root / "piped", settings=SETTINGS, progress=True)      # stderr: not a TTY
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(sys, "stderr", Terminal())
    extract_ctc(ct, root / "quiet", settings=SETTINGS, progress=False)
    assert sys.stderr.getvalue() == ""
    result = extract_ctc(ct, root / "loud", settings=SETTINGS, progress=True)
    frames = sys.stderr.getvalue().split("\r")
    for k, step in enumerate(["read", "segment", "surface", "patches", "write"]):
        assert any(f"{k}/5" in f and step in f for f in frames), step
    assert any("5/5" in f for f in frames) and frames[-1].strip() == ""   # cleared at the end
    assert list(result.timings_s) == ["read", "segment", "surface", "patches", "write"]


def test_case_folder_finds_a_lumen_mask(tmp_path):
    (tmp_path / "ct.nii.gz").write_bytes(b"")
    (tmp_path / "frames").mkdir()
    (tmp_path / "intrinsics.json").write_text("{}", encoding="utf-8")
    assert find_case(tmp_path).lumen_mask is None
    (tmp_path / "lumen_mask.nii.gz").write_bytes(b"")
    assert find_case(tmp_path).lumen_mask == tmp_path / "lumen_mask.nii.gz"
    (tmp_path / "lumen_mask.mha").write_bytes(b"")
    with pytest.raises(InputError, match="keep one lumen mask"):
        find_case(tmp_path)
