"""Every settings class of the project makes the round trip through JSON (colonmatch.settings):
``from_dict(cls, to_dict(s)) == s`` for the defaults and for other values; a key the class
does not have, or a value of the wrong type, is an InputError naming it; a key a record lacks
takes the default (an older record loads)."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from colonmatch.calib import CalibSettings
from colonmatch.ctc import CTCSettings
from colonmatch.errors import InputError
from colonmatch.phantom.settings import PhantomSettings, preset_settings
from colonmatch.recon import (
    FrameSettings,
    FusionSettings,
    ReconSettings,
    SweepSettings,
    TrackingSettings,
)
from colonmatch.recon.crop import CropSettings
from colonmatch.registration.cpd import CPDSettings
from colonmatch.registration.cpd_search import SearchSettings
from colonmatch.registration.icp import ICPSettings
from colonmatch.registration.init import InitSettings
from colonmatch.registration.matcher import MatcherSettings
from colonmatch.registration.settings import ScoreSettings, resolve_score_settings
from colonmatch.render.scope import LightSettings
from colonmatch.run.settings import RunSettings
from colonmatch.settings import from_dict, from_json, to_dict, to_json
from colonmatch.viewer.settings import ViewSettings

# One instance of every settings class with the defaults, one with values other than them.
INSTANCES = {
    "CTCSettings": (CTCSettings(), CTCSettings(n_patches=20, patch_radius_mm=6.0, seed=3,
                                               air_threshold_hu=-750.0, taubin_iterations=0)),
    "FrameSettings": (FrameSettings(), FrameSettings(upper_field=None, scale=None, start=1.5,
                                                     end=40, step=2, detect_mask=False)),
    "TrackingSettings": (TrackingSettings(), TrackingSettings(max_features=300, global_ba=False,
                                                              normalise_px=0.0)),
    "SweepSettings": (SweepSettings(), SweepSettings(n_views=8, n_planes=16, cost="zncc",
                                                     depth_range=(5.0, 60.0), threads=2)),
    "FusionSettings": (FusionSettings(), FusionSettings(n_neighbours=3, voxel_rel=0.01)),
    "ReconSettings": (ReconSettings(), ReconSettings(
        frames=FrameSettings(upper_field=False, scale=(0.5, 0.5)), ref_stride=2, seed=7,
        sweep=SweepSettings(cost="variance", window=9, n_planes=32))),
    "CropSettings": (CropSettings(), CropSettings(radius_ratio=0.8, geodesic=False)),
    "CPDSettings": (CPDSettings(), CPDSettings(w=0.2, max_iterations=40, scale=False)),
    "SearchSettings": (SearchSettings(), SearchSettings(keep=2, prune=False)),
    "InitSettings": (InitSettings(), InitSettings(n_rotations=4, both_signs=False)),
    "ICPSettings": (ICPSettings(), ICPSettings(kind="plane", iterations=20, scale=False)),
    "MatcherSettings": (MatcherSettings(), MatcherSettings(shift_scales=(), icp_top=10)),
    "ScoreSettings": (ScoreSettings(), resolve_score_settings(
        ScoreSettings(seed=5, workers=2, progress=False, inlier_mm=1.5), metric=True)),
    "RunSettings": (RunSettings(), RunSettings(
        poses="trajectory.txt", poses_units="m", poses_time_offset_s=-0.25, series="#2",
        T_sensor_cam=((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 12.5),
                      (0.0, 0.0, 0.0, 1.0)),
        methods=("cpd",), ctc=CTCSettings(n_patches=20), metric_scale="no",
        score=ScoreSettings(progress=False)).with_workers(1)),
    "PhantomSettings": (PhantomSettings(), preset_settings("random", seed=3, width=320,
                                                           height=90, interlaced=False)),
    "LightSettings": (LightSettings(), LightSettings(specular=0.0, gamma=1.0)),
    "ViewSettings": (ViewSettings(), ViewSettings(top_k=3, cmap="magma")),
    "CalibSettings": (CalibSettings(board=(9, 6), square_mm=25.0),
                      CalibSettings(board=(7, 5), square_mm=12.5, model="fisheye", step=3)),
}
CASES = [(name, k, s) for name, pair in INSTANCES.items() for k, s in zip(("default", "other"),
                                                                           pair, strict=True)]


def test_every_settings_class_is_covered():
    """A settings class added to the project without a round trip here fails this test."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "colonmatch"
    found = set()
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.ClassDef) and node.name.endswith("Settings")
                    and any("dataclass" in ast.unparse(d) for d in node.decorator_list)):
                found.add(node.name)
    assert found <= set(INSTANCES), sorted(found - set(INSTANCES))


@pytest.mark.parametrize("name, which, s", CASES, ids=[f"{n}-{k}" for n, k, _ in CASES])
def test_round_trip(name, which, s):
    cls = type(s)
    assert from_dict(cls, to_dict(s)) == s
    assert from_json(cls, to_json(s)) == s
    if which == "other":
        assert s != INSTANCES[name][0]            # the test would see a setting dropped


@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_an_unknown_key_is_named(name):
    s = INSTANCES[name][0]
    with pytest.raises(InputError, match="unknown setting 'no_such_knob'") as info:
        from_dict(type(s), {**to_dict(s), "no_such_knob": 1}, source="run.json")
    assert info.value.source == "run.json"


def test_an_unknown_nested_key_is_named_with_its_path():
    d = to_dict(RunSettings())
    d["score"]["matcher"]["cap"] = 2.0
    with pytest.raises(InputError, match=r"score\.matcher: unknown setting 'cap' for MatcherSettings"):
        from_dict(RunSettings, d)


@pytest.mark.parametrize("name", sorted(INSTANCES))
def test_a_value_of_the_wrong_type_is_an_input_error(name):
    """Every field of every class refuses a value no field type takes."""
    s = INSTANCES[name][0]
    for f in dataclasses.fields(s):
        with pytest.raises(InputError, match=f.name):
            from_dict(type(s), {**to_dict(s), f.name: [{"x": None}]})


@pytest.mark.parametrize("field, value", [("n_patches", "20"), ("n_patches", True),
                                          ("n_patches", 20.5), ("patch_radius_mm", None),
                                          ("seed", [0])])
def test_a_wrong_scalar_is_named(field, value):
    with pytest.raises(InputError, match=field):
        from_dict(CTCSettings, {field: value})


def test_a_value_out_of_range_is_the_class_own_error():
    with pytest.raises(InputError, match="at least one patch") as info:
        from_dict(CTCSettings, {"n_patches": 0})
    assert info.value.source == "--patches"


def test_a_record_without_newer_keys_loads_with_the_defaults():
    assert from_dict(RunSettings, {}) == RunSettings()
    old = from_dict(RunSettings, {"poses": "gt", "ctc": {"n_patches": 5}, "score": {"seed": 1}})
    assert old == RunSettings(poses="gt", ctc=CTCSettings(n_patches=5), score=ScoreSettings(seed=1))


finite = dict(allow_nan=False, allow_infinity=False)


@given(n_patches=st.integers(1, 5000), radius=st.floats(1.0, 80.0, **finite),
       spacing=st.floats(0.05, 0.99, **finite), air=st.floats(-1100.0, -501.0, **finite),
       seed=st.integers(0, 2**32), taubin=st.integers(0, 20))
def test_ctc_settings_round_trip_for_any_valid_values(n_patches, radius, spacing, air, seed,
                                                      taubin):
    s = CTCSettings(n_patches=n_patches, patch_radius_mm=radius, point_spacing_mm=spacing,
                    air_threshold_hu=air, seed=seed, taubin_iterations=taubin)
    assert from_json(CTCSettings, to_json(s)) == s


@given(seed=st.integers(0, 2**32), workers=st.none() | st.integers(1, 64),
       inlier=st.floats(0.01, 50.0, **finite), metric=st.booleans(),
       shifts=st.lists(st.floats(0.5, 2.0, **finite), max_size=4).map(tuple),
       w=st.floats(0.0, 0.99, **finite), kind=st.sampled_from(["point", "plane", "gicp"]))
def test_score_settings_round_trip_for_any_valid_values(seed, workers, inlier, metric, shifts,
                                                        w, kind):
    r = dataclasses.replace
    base = ScoreSettings()
    s = resolve_score_settings(ScoreSettings(
        seed=seed, workers=workers, inlier_mm=inlier, cpd=r(base.cpd, w=w),
        icp=r(base.icp, kind=kind), matcher=r(base.matcher, shift_scales=shifts)), metric=metric)
    assert from_json(ScoreSettings, to_json(s)) == s
    run = RunSettings(score=s, methods=("matcher", "cpd"))
    assert from_json(RunSettings, to_json(run)) == run


@given(start=st.none() | st.integers(0, 1000) | st.floats(0.0, 100.0, **finite),
       step=st.integers(1, 10), scale=st.none() | st.tuples(st.floats(0.1, 1.0, **finite),
                                                            st.floats(0.1, 1.0, **finite)))
def test_frame_settings_keep_seconds_and_frame_indices_apart(start, step, scale):
    """``start`` 2 is frame 2, 2.0 is two seconds: the round trip keeps which it was."""
    s = FrameSettings(start=start, step=step, scale=scale)
    back = from_json(FrameSettings, to_json(s))
    assert back == s and type(back.start) is type(s.start)
