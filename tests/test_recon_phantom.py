"""The reconstruction's accuracy targets on the `paper` phantom at half resolution (960×270 video,
480×135 sweep, 48 frames, 16 views): slow, run by `make test-slow`.

The full-size figures (1920×540 video, 960×270 sweep, 32 views) are measured by
``python -m colonmatch.recon.evaluate CASE REC`` after ``colonmatch reconstruct``.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    phantom = pytest.importorskip("colonmatch.phantom")
    out = tmp_path_factory.mktemp("phantom") / "case"
    phantom.make_phantom(out, seed=0, preset="paper", width=960, height=270, n_frames=48,
                         progress=False)
    return out


@pytest.mark.parametrize("tracked", [False, True])
def test_paper_phantom_accuracy(case, tmp_path, tracked):
    from colonmatch.recon import ReconSettings, SweepSettings, reconstruct
    from colonmatch.recon.evaluate import evaluate_case

    settings = ReconSettings(sweep=SweepSettings(cost="zncc", n_views=16), ref_stride=4)
    reconstruct(case / "video.mp4", case / "intrinsics.json", tmp_path / "rec",
                poses=None if tracked else case / "trajectory_gt.txt", settings=settings)
    m = evaluate_case(case, tmp_path / "rec")
    f = 2.0 if tracked else 1.0  # tracked poses are allowed twice the error
    assert m["median_mm"] <= 0.5 * f
    assert m["p90_mm"] <= 1.5 * f
    assert m["coverage"] >= 0.7
    if tracked:
        assert m["ate_over_path"] < 0.02
