"""Slicer markups (.mrk.json): RAS and LPS point lists in, valid point lists out, and a polyp
given as a Slicer point landing on the same patch as the same point given in the CSV."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from colonmatch.ctc import CTCSettings, extract_ctc, read_annotations
from colonmatch.ctc.annotations import DEFAULT_DIAMETER_MM
from colonmatch.errors import InputError
from colonmatch.io.markups import SCHEMA, read_markup_points, read_markups, write_markups
from colonmatch.run.case import find_case
from tests.fixtures.synthetic.torus_ct import Torus, make_volume, rotation

SETTINGS = CTCSettings(n_patches=30, patch_radius_mm=6.0, point_spacing_mm=0.8)

# The parts of Slicer's markups-schema-v1.0.3.json a point list uses (types, enums, lengths),
# transcribed from the schema: a file colonmatch writes must satisfy them.
POINT_LIST_SCHEMA = {
    "type": "object", "required": ["@schema", "markups"],
    "properties": {
        "@schema": {"type": "string"},
        "markups": {"type": "array", "items": {
            "type": "object", "required": ["type"],
            "properties": {
                "type": {"enum": ["Fiducial", "Line", "Angle", "Curve", "ClosedCurve", "Plane", "ROI"]},
                "name": {"type": "string"},
                "coordinateSystem": {"enum": ["LPS", "RAS"]},
                "coordinateUnits": {"enum": ["mm", "um"]},
                "locked": {"type": "boolean"}, "fixedNumberOfControlPoints": {"type": "boolean"},
                "labelFormat": {"type": "string"},
                "controlPoints": {"type": "array", "items": {
                    "type": "object",
                    "properties": {
                        "id": {"type": "string"}, "label": {"type": "string"},
                        "description": {"type": "string"}, "associatedNodeID": {"type": "string"},
                        "position": {"type": "array", "items": {"type": "number"},
                                     "minItems": 3, "maxItems": 3},
                        "selected": {"type": "boolean"}, "locked": {"type": "boolean"},
                        "visibility": {"type": "boolean"},
                        "positionStatus": {"enum": ["undefined", "preview", "defined"]}}}}}}}}}


def _slicer_file(path, points, *, system="RAS", units="mm", extra_markups=()):
    """A point list as Slicer 5 saves it: ``points`` are (label, description, position)."""
    doc = {"@schema": SCHEMA, "markups": [*extra_markups, {
        "type": "Fiducial", "coordinateSystem": system, "coordinateUnits": units, "locked": False,
        "fixedNumberOfControlPoints": False, "labelFormat": "%N-%d", "lastUsedControlPointNumber": len(points),
        "controlPoints": [
            {"id": str(k + 1), "label": label, "description": desc, "associatedNodeID": "vtkMRMLScalarVolumeNode1",
             "position": list(map(float, pos)), "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0],
             "selected": True, "locked": False, "visibility": True, "positionStatus": "defined"}
            for k, (label, desc, pos) in enumerate(points)],
        "measurements": [],
        "display": {"visibility": True, "opacity": 1.0, "color": [0.4, 1.0, 1.0], "glyphType": "Sphere3D",
                    "glyphScale": 3.0, "pointLabelsVisibility": True}}]}
    path.write_text(json.dumps(doc, indent=4), encoding="utf-8")
    return path


def test_ras_points_become_lps_and_unplaced_points_and_lines_are_skipped(tmp_path):
    line = {"type": "Line", "coordinateSystem": "RAS",
            "controlPoints": [{"label": "L-1", "position": [1.0, 2.0, 3.0]}]}
    path = _slicer_file(tmp_path / "p.mrk.json", [("polyp 3", "8 mm", (10.5, -20.25, 300.0)),
                                                  ("P7", "", (-1.0, 2.0, -3.0))], extra_markups=[line])
    doc = json.loads(path.read_text(encoding="utf-8"))
    doc["markups"][1]["controlPoints"].append({"label": "half placed", "positionStatus": "preview",
                                               "position": [0.0, 0.0, 0.0]})
    path.write_text(json.dumps(doc), encoding="utf-8")
    points = read_markups(path)
    assert [label for label, _ in points] == ["polyp 3", "P7"]
    np.testing.assert_array_equal(points[0][1], [-10.5, 20.25, 300.0])
    np.testing.assert_array_equal(points[1][1], [1.0, -2.0, -3.0])
    lps = _slicer_file(tmp_path / "lps.mrk.json", [("a", "", (10.5, -20.25, 300.0))], system="LPS", units="um")
    np.testing.assert_allclose(read_markups(lps)[0][1], [0.0105, -0.02025, 0.3])


def test_written_markups_read_back_exactly_and_follow_slicers_schema(tmp_path):
    import jsonschema

    P = np.array([[-12.345678901234, 150.0, 340.1], [1e-3, -2.5, 7.0]])
    path = tmp_path / "candidates.mrk.json"
    write_markups(path, ["rank 1", "rank 2"], P, descriptions=["patch 4, sigma 0.61 mm", ""], name="ranked")
    first = path.read_bytes()
    write_markups(path, ["rank 1", "rank 2"], P, descriptions=["patch 4, sigma 0.61 mm", ""], name="ranked")
    assert path.read_bytes() == first                                  # same input, same bytes
    doc = json.loads(first)
    jsonschema.validate(doc, POINT_LIST_SCHEMA)
    # Slicer accepts a schema matching its ACCEPTED_MARKUPS_SCHEMA_REGEX (lower-cased).
    assert re.match(r".*markups-schema-v1\.[0-9]+\.[0-9]+\.json#*$", doc["@schema"].lower())
    assert doc["markups"][0]["coordinateSystem"] == "LPS" and doc["markups"][0]["name"] == "ranked"
    back = read_markup_points(path)
    assert [(p.label, p.description, p.id) for p in back] == [("rank 1", "patch 4, sigma 0.61 mm", "1"),
                                                              ("rank 2", "", "2")]
    np.testing.assert_array_equal(np.array([p.position_lps_mm for p in back]), P)
    with pytest.raises(ValueError):
        write_markups(tmp_path / "bad.mrk.json", ["a"], [[0.0, np.nan, 1.0]])
    with pytest.raises(ValueError):
        write_markups(tmp_path / "bad.mrk.json", ["a", "b"], [[0.0, 0.0, 1.0]])
    assert not (tmp_path / "bad.mrk.json").exists()


@pytest.mark.parametrize("change, problem", [
    (lambda d: d["markups"][0].update(coordinateSystem="IJK"), "coordinateSystem 'IJK'"),
    (lambda d: d["markups"][0].update(coordinateUnits="cm"), "coordinateUnits 'cm'"),
    (lambda d: d["markups"][0].update(controlPoints=[]), "holds no placed point"),
    (lambda d: d["markups"][0].update(type="Curve"), r"found: Curve"),
    (lambda d: d["markups"][0]["controlPoints"][0].update(position=[1.0, "2", 3.0]), "three finite numbers"),
    (lambda d: d["markups"][0]["controlPoints"][0].update(position=[1.0, 2.0]), "three finite numbers"),
    (lambda d: d.pop("@schema"), "@schema"),
    (lambda d: d.pop("markups"), "no 'markups' list"),
])
def test_bad_markups_fail_naming_the_file(tmp_path, change, problem):
    path = _slicer_file(tmp_path / "bad.mrk.json", [("1", "", (0.0, 0.0, 0.0))])
    doc = json.loads(path.read_text(encoding="utf-8"))
    change(doc)
    path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(InputError, match=problem) as info:
        read_markups(path)
    assert info.value.source == str(path)


def test_polyp_ids_come_from_labels_and_diameters_from_descriptions(tmp_path):
    a = read_annotations(_slicer_file(tmp_path / "a.mrk.json", [
        ("polyp 3", "sessile, 8 mm", (1.0, 2.0, 3.0)), ("P12", "1.2 cm", (4.0, 5.0, 6.0)),
        ("F-5", "", (7.0, 8.0, 9.0)), ("Polyp-4", "6,5mm", (0.0, 0.0, 0.0))]))
    assert [(p.polyp_id, p.diameter_mm, p.diameter_given) for p in a.polyps] == [
        (3, 8.0, True), (12, 12.0, True), (5, DEFAULT_DIAMETER_MM, False), (4, 6.5, True)]
    np.testing.assert_array_equal(a.polyps[0].center_mm, [-1.0, -2.0, 3.0])
    # One label without a number (or a repeated one): the file's points are numbered in order.
    for labels in (["polyp 3", "sigmoid"], ["P2", "2"]):
        b = read_annotations(_slicer_file(tmp_path / "b.mrk.json", [(t, "", (0.0, 0.0, k)) for k, t in
                                                                    enumerate(labels)]))
        assert [p.polyp_id for p in b.polyps] == [1, 2]
    with pytest.raises(InputError, match="diameter_mm 200 is outside"):
        read_annotations(_slicer_file(tmp_path / "c.mrk.json", [("1", "20 cm", (0.0, 0.0, 0.0))]))
    plain = _slicer_file(tmp_path / "polyps.json", [("P9", "", (1.0, 1.0, 1.0))])   # plain .json
    assert [p.polyp_id for p in read_annotations(plain).polyps] == [9]


def test_a_slicer_polyp_lands_on_the_patch_of_the_same_csv_polyp(tmp_path):
    torus = Torus(centre_mm=np.array([-30.0, 20.0, -400.0]))
    ct = make_volume(torus, direction=rotation([0.2, 1.0, 0.1], 0.5))
    base = torus.polyp_base_mm
    (tmp_path / "polyps.csv").write_text("polyp_id,x,y,z,diameter_mm\n"
                                         + "2,{!r},{!r},{!r},7\n".format(*map(float, base)), encoding="utf-8")
    ras = (-base[0], -base[1], base[2])      # what Slicer shows for this LPS point
    mrk = _slicer_file(tmp_path / "polyps.mrk.json", [("polyp 2", "7 mm", ras)])
    from_csv = extract_ctc(ct, tmp_path / "csv", settings=SETTINGS, annotations=tmp_path / "polyps.csv",
                           progress=False)
    from_mrk = extract_ctc(ct, tmp_path / "mrk", settings=SETTINGS, annotations=mrk, progress=False)
    assert from_mrk.polyps == from_csv.polyps and len(from_mrk.polyps) == 1
    assert from_mrk.polyps[0].polyp_id == 2
    assert from_mrk.patches.labels[from_mrk.polyps[0].patch_id] == "polyp"
    np.testing.assert_array_equal(from_mrk.patches.centers_mm, from_csv.patches.centers_mm)
    np.testing.assert_allclose(from_mrk.polyps[0].center_mm, base, atol=1e-9)   # RAS read as LPS
    # The base centre lies under the polyp: the wall (its dome) is the polyp's height away.
    assert from_mrk.polyps[0].wall_distance_mm == pytest.approx(torus.polyp_height_mm, abs=0.2)


def test_case_folder_takes_one_set_of_annotations(tmp_path):
    (tmp_path / "ct.nii.gz").write_bytes(b"")
    (tmp_path / "frames").mkdir()
    (tmp_path / "intrinsics.json").write_text("{}", encoding="utf-8")
    (tmp_path / "truth.json").write_text("{}", encoding="utf-8")
    assert find_case(tmp_path).annotations == tmp_path / "truth.json"
    for name in ("polyps.mrk.json", "annotations.mrk.json"):
        (tmp_path / name).write_text("{}", encoding="utf-8")
        if name == "polyps.mrk.json":
            assert find_case(tmp_path).annotations == tmp_path / name
    with pytest.raises(InputError, match="annotations.mrk.json and polyps.mrk.json"):
        find_case(tmp_path)
