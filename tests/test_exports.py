"""The score folder's `slicer/` files read back as they were meant: the σ model (VTK XML
PolyData), the OC cloud in CT space (PLY), the transform (ITK .tfm, JSON), the candidates.

The synthetic result (tests.fixtures.synthetic.result_dir) knows its answers: every patch's
T_ct_oc carries the OC cap onto that patch with scale 1.3, and cpd's σ is lowest (0.5) at
polyp 1's patch.
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from colonmatch.io.ply import read_ply
from colonmatch.scoring import load_score_dir, summarise_table
from colonmatch.scoring.exports import (
    EXPORT_DIR,
    register_cloud,
    sigma_array_name,
    write_exports,
    write_itk_transform,
    write_vtp,
)
from colonmatch.scoring.vertex_sigma import patch_interpolation
from colonmatch.transforms import apply_T
from tests.fixtures.synthetic.result_dir import make_result_dir

SCALE = 1.3          # the synthetic reconstruction's scale (result_dir.make_result_dir)


def read_vtp(path: Path) -> dict:
    """A small reader of the VTK XML PolyData we write: raw appended blocks, UInt64 headers.

    Returns the parsed header (``root``), every appended array by name, and the field-data
    strings; the blocks must tile the appended section exactly.
    """
    data = path.read_bytes()
    start = data.index(b'<AppendedData encoding="raw">')
    body = data.index(b"_", start) + 1
    end = data.rindex(b"</AppendedData>")
    root = ET.fromstring(data[:start].decode("utf-8") + "</VTKFile>")
    assert root.get("type") == "PolyData" and root.get("byte_order") == "LittleEndian"
    assert root.get("header_type") == "UInt64"
    types = {"Float64": "<f8", "Float32": "<f4", "Int64": "<i8", "Int32": "<i4", "UInt8": "u1"}
    arrays, spans = {}, []
    for el in root.iter("DataArray"):
        assert el.get("format") == "appended"
        off = body + int(el.get("offset"))
        n = int(np.frombuffer(data, "<u8", 1, off)[0])
        a = np.frombuffer(data, types[el.get("type")], n // np.dtype(types[el.get("type")]).itemsize,
                          off + 8)
        arrays[el.get("Name")] = a.reshape(-1, int(el.get("NumberOfComponents", "1")))
        spans.append((off, off + 8 + n))
    spans.sort()
    assert spans[0][0] == body and all(a[1] == b[0] for a, b in zip(spans[:-1], spans[1:], strict=True))
    assert data[spans[-1][1]:end].strip() == b""
    strings = {}
    for el in root.find("PolyData/FieldData").iter("Array"):
        codes = [int(c) for c in el.text.split()]
        strings[el.get("Name")] = bytes(codes[:codes.index(0)]).decode("ascii")
    return {"root": root, "arrays": arrays, "strings": strings}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    res = make_result_dir(tmp_path_factory.mktemp("exports") / "res", frames=False)
    return res, load_score_dir(res.root / "score")


def _export(result, folder: Path, ctc: Path | None = None) -> Path:
    res, table = result
    folder.mkdir()
    return write_exports(folder, table, cloud_path=res.root / "recon" / "cloud.ply",
                         ctc_dir=ctc or res.root / "ctc")


def test_vtp_holds_the_mesh_and_the_interpolated_sigma_of_every_method(result, tmp_path):
    res, table = result
    vtp = read_vtp(_export(result, tmp_path / "s") / "colon_sigma.vtp")
    mesh = read_ply(res.root / "ctc" / "colon.ply")
    piece = vtp["root"].find("PolyData/Piece")
    assert int(piece.get("NumberOfPoints")) == len(mesh.points) == res.n_vertices
    assert int(piece.get("NumberOfPolys")) == len(mesh.faces)
    a = vtp["arrays"]
    assert np.array_equal(a["Points"], mesh.points)
    assert np.array_equal(a["connectivity"].reshape(-1, 3), mesh.faces)
    assert np.array_equal(a["offsets"].ravel(), 3 * np.arange(1, len(mesh.faces) + 1))
    interp = patch_interpolation(mesh.points, table.centers_mm)
    for m in table.methods:
        assert np.array_equal(a[sigma_array_name(m.name)].ravel(), interp(m.sigma)), m.name
    assert np.allclose(a["Normals"], mesh.normals, atol=1e-6)
    # Slicer reads the frame from this field and colours by the active scalars.
    assert vtp["strings"] == {"SPACE": "LPS"}
    assert piece.find("PointData").get("Scalars") == "sigma_cpd_mm"


def test_sigma_at_a_vertex_on_a_patch_centre_is_that_patch_sigma(tmp_path):
    """Known truth on a tiny mesh: the interpolated σ equals the patch σ at its centre and
    lies between the patch values elsewhere; the .vtp stores it bit for bit."""
    centers = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0]])
    sigma = np.array([0.5, 2.0, 1.0])
    verts = np.vstack([centers, [[3.0, 3.0, 0.0]]])
    faces = np.array([[0, 1, 3], [0, 3, 2]])
    s = patch_interpolation(verts, centers, k=3)(sigma)
    assert np.allclose(s[:3], sigma, rtol=1e-9) and 0.5 < s[3] < 2.0
    write_vtp(tmp_path / "m.vtp", verts, faces, {"sigma_x_mm": s})
    got = read_vtp(tmp_path / "m.vtp")["arrays"]
    assert np.array_equal(got["sigma_x_mm"].ravel(), s)
    assert np.array_equal(got["Points"], verts) and "Normals" not in got


def test_vtk_itself_reads_the_model(result, tmp_path):
    vtk = pytest.importorskip("vtk")      # not a dependency: checked where it is installed
    res, table = result
    path = _export(result, tmp_path / "s") / "colon_sigma.vtp"
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()
    assert poly.GetNumberOfPoints() == res.n_vertices
    assert poly.GetPointData().GetArray("sigma_cpd_mm").GetNumberOfTuples() == res.n_vertices
    assert poly.GetFieldData().GetAbstractArray("SPACE").GetValue(0) == "LPS"
    reader.SetFileName(str(path.parent / "oc_cloud_cpd.vtp"))
    reader.Update()
    assert reader.GetOutput().GetNumberOfVerts() == reader.GetOutput().GetNumberOfPoints() > 0


def test_tfm_is_the_inverse_of_T_ct_oc_and_json_is_T_ct_oc(result, tmp_path):
    import SimpleITK as sitk

    res, table = result
    out = _export(result, tmp_path / "s")
    cpd = table["cpd"]
    patch = res.polyp_patches[1]              # cpd's lowest σ: the verdict's patch
    T = cpd.T_ct_oc[patch]
    record = json.loads((out / "transform_cpd.json").read_text(encoding="utf-8"))
    assert record["patch_id"] == patch and record["polyp_id"] == 1 and record["method"] == "cpd"
    assert np.array_equal(np.array(record["T_ct_oc"]), T)
    assert record["scale"] == pytest.approx(SCALE, rel=1e-12)
    assert record["frame"] == "CT physical LPS mm" and record["sigma_mm"] == 0.5
    text = (out / "transform_cpd.tfm").read_text(encoding="utf-8")
    assert "Similarity3DTransform_double_3_3" in text
    tx = sitk.ReadTransform(str(out / "transform_cpd.tfm"))
    # ITK's direction: a CT point to the OC cloud's frame (fixed → moving) ...
    rng = np.random.default_rng(1)
    p_ct = table.centers_mm[patch] + rng.normal(0, 10, (20, 3))
    want = apply_T(np.linalg.inv(T), p_ct)
    got = np.array([tx.TransformPoint(p.tolist()) for p in p_ct])
    assert np.abs(got - want).max() < 1e-9
    # ... so its inverse carries the OC cloud onto the CT, as T_ct_oc does.
    cloud = read_ply(res.root / "recon" / "cloud.ply").points
    inv = tx.GetInverse()
    back = np.array([inv.TransformPoint(p.tolist()) for p in cloud[:50]])
    assert np.abs(back - apply_T(T, cloud[:50])).max() < 1e-9


def test_a_transform_that_is_no_similarity_is_written_as_affine(tmp_path):
    import SimpleITK as sitk

    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.3, 0], [0, 1.2, 0], [0, 0, 0.9]]
    T[:3, 3] = [5.0, -2.0, 7.0]
    write_itk_transform(tmp_path / "a.tfm", T)
    assert "AffineTransform_double_3_3" in (tmp_path / "a.tfm").read_text(encoding="utf-8")
    tx = sitk.ReadTransform(str(tmp_path / "a.tfm"))
    p = np.array([[1.0, 2.0, 3.0], [-40.0, 12.0, 100.0]])
    assert np.abs(np.array([tx.TransformPoint(q.tolist()) for q in p])
                  - apply_T(T, p)).max() < 1e-12


def test_the_registered_cloud_is_T_ct_oc_applied_to_the_scored_cloud(result, tmp_path):
    res, table = result
    out = _export(result, tmp_path / "s")
    cloud = read_ply(res.root / "recon" / "cloud.ply")
    for m in table.methods:
        best = int(np.argmin(m.sigma))
        got = read_ply(out / f"oc_cloud_{m.name}.ply")
        assert np.array_equal(got.points, apply_T(m.T_ct_oc[best], cloud.points)), m.name
        assert np.array_equal(got.colors, cloud.colors)
        assert b"comment SPACE=LPS\n" in (out / f"oc_cloud_{m.name}.ply").read_bytes()[:300]
        # Known truth: T_ct_oc puts the cap's origin (its apex) on the patch centre.
        d = np.linalg.norm(got.points - table.centers_mm[best], axis=1).min()
        assert d < 2.0, (m.name, d)
    # The same cloud as VTK vertex cells, one a point (what Slicer and ParaView draw), and
    # in its own frame for the .tfm.
    for name, T in (("oc_cloud_cpd.vtp", table["cpd"].T_ct_oc[res.polyp_patches[1]]),
                    ("oc_cloud.vtp", np.eye(4))):
        vtp = read_vtp(out / name)
        piece = vtp["root"].find("PolyData/Piece")
        n = len(cloud.points)
        assert piece.get("NumberOfVerts") == str(n) and piece.get("NumberOfPolys") == "0"
        assert np.array_equal(vtp["arrays"]["Points"], apply_T(T, cloud.points)), name
        assert np.array_equal(vtp["arrays"]["connectivity"].ravel(), np.arange(n))
        assert np.array_equal(vtp["arrays"]["offsets"].ravel(), np.arange(1, n + 1))
        assert np.array_equal(vtp["arrays"]["RGB"], cloud.colors)
        assert vtp["strings"] == {"SPACE": "LPS"}
    # A similarity moves normals by its rotation alone: unit length, scale left out.
    T = table["cpd"].T_ct_oc[res.polyp_patches[1]]
    _, n = register_cloud(T, cloud.points, np.tile([0.0, 0.0, 1.0], (len(cloud.points), 1)))
    assert np.allclose(n, T[:3, 2] / SCALE, atol=1e-12)


def test_same_inputs_give_the_same_bytes(result, tmp_path):
    a, b = _export(result, tmp_path / "a"), _export(result, tmp_path / "b")
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    assert {"colon_sigma.vtp", "oc_cloud.vtp", "oc_cloud_cpd.ply", "oc_cloud_cpd.vtp",
            "transform_cpd.tfm", "transform_cpd.json"} <= set(names)
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_without_the_ctc_mesh_the_rest_is_written(result, tmp_path):
    res, _ = result
    ctc = tmp_path / "ctc"
    shutil.copytree(res.root / "ctc", ctc)
    (ctc / "colon.ply").unlink()
    out = _export(result, tmp_path / "s", ctc=ctc)
    names = {p.name for p in out.iterdir()}
    assert "colon_sigma.vtp" not in names and "transform_icp-point.tfm" in names


def test_colonmatch_score_writes_the_slicer_folder(result, tmp_path):
    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.scoring import score_to_dir

    res, _ = result
    table = score_to_dir(res.root / "recon" / "cloud.ply", res.root / "ctc", tmp_path / "score",
                         methods=("icp-point",), settings=ScoreSettings(progress=False))
    out = tmp_path / "score" / EXPORT_DIR
    m = table["icp-point"]
    best = summarise_table(table)["icp-point"].verdict.patch_id
    assert best == m.best
    got = read_ply(out / "oc_cloud_icp-point.ply").points
    T = load_score_dir(tmp_path / "score")["icp-point"].T_ct_oc[best]
    assert np.array_equal(got, apply_T(T, read_ply(res.root / "recon" / "cloud.ply").points))
    assert json.loads((out / "transform_icp-point.json").read_text("utf-8"))["patch_id"] == best
    vtp = read_vtp(out / "colon_sigma.vtp")
    assert set(vtp["arrays"]) >= {"sigma_icp-point_mm", "Points"}


def test_candidates_are_a_markups_list_of_the_lowest_sigma(result, tmp_path):
    from colonmatch.io.markups import read_markup_points

    res, table = result
    out = _export(result, tmp_path / "s")
    for m in table.methods:
        points = read_markup_points(out / f"candidates_{m.name}.mrk.json")
        order = m.top(10)
        assert len(points) == 10
        assert np.allclose([p.position_lps_mm for p in points], table.centers_mm[order],
                           atol=1e-9)
        assert [int(p.label.split(":")[0]) for p in points] == list(range(1, 11))
        for p, i in zip(points, order, strict=True):
            assert f"patch {i} ({table.labels[i]})" in p.description, (m.name, p)
    # cpd's known ranking: polyp 1 (σ 0.5), then polyp 2 at 3.9 × (σ 1.95).
    labels = [p.label for p in read_markup_points(out / "candidates_cpd.mrk.json")]
    assert labels[:2] == ["1: polyp 1 (σ 0.5 mm)", "2: polyp 2 (σ 1.95 mm)"]
    assert labels[2].startswith("3: ") and f"patch {table['cpd'].top(3)[2]}" in labels[2]


def test_the_viewer_uses_the_moved_interpolation():
    import colonmatch.scoring.vertex_sigma as vs
    from colonmatch.viewer import colors

    assert colors.patch_interpolation is vs.patch_interpolation
    assert colors.Interpolation is vs.Interpolation
