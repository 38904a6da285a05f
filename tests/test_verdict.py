"""The verdict: a reported polyp only when its patch beats every fold and wall patch."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.scoring import answers
from colonmatch.scoring.answers import verdict

POLYPS = np.array([-1, 0, -1, 1, -1, -1])


def test_a_polyp_that_beats_every_other_patch_is_the_answer():
    v = verdict("matcher", np.array([0.9, 0.5, 0.8, 0.7, 1.0, 0.6]), POLYPS)
    assert (v.polyp_id, v.patch_id, v.rival_patch_id) == (0, 1, 5)   # rival: best not polyp 0
    assert v.log_ratio == pytest.approx(np.log(0.6 / 0.5))


def test_a_wall_patch_ahead_of_every_polyp_means_no_polyp_in_view():
    v = verdict("matcher", np.array([0.4, 0.5, 0.8, 0.7, 1.0, 0.6]), POLYPS)
    assert v.polyp_id is None and v.patch_id == 0
    assert v.rival_patch_id == 1 and v.log_ratio == pytest.approx(np.log(0.5 / 0.4))
    assert v.text.startswith("no reported polyp in view")


def test_no_reported_polyp_at_all_is_a_certain_abstention():
    v = verdict("matcher", np.array([0.4, 0.5, 0.8]), np.array([-1, -1, -1]))
    assert (v.polyp_id, v.rival_patch_id, v.confidence) == (None, None, 1.0)


def test_confidence_follows_the_calibration_and_grows_with_the_ratio(monkeypatch):
    monkeypatch.setattr(answers, "CALIBRATION", {"matcher": (20.0, -1.0, -3.0)})
    sig = np.array([0.9, 0.5, 0.8, 0.7, 1.0, 0.6])
    v1 = verdict("matcher", sig, POLYPS)
    v2 = verdict("matcher", np.where(np.arange(6) == 1, 0.3, sig), POLYPS)
    assert v1.confidence == pytest.approx(1 / (1 + np.exp(-(20 * np.log(1.2) - 1))))
    assert v2.confidence > v1.confidence
    assert verdict("icp-point", sig, POLYPS).confidence is None      # not calibrated
    none = verdict("matcher", np.where(np.arange(6) == 0, 0.5 / 1.2, sig), POLYPS)
    assert none.polyp_id is None and none.log_ratio == pytest.approx(np.log(1.2))
    assert none.confidence == pytest.approx(1 / (1 + np.exp(-(20 * np.log(1.2) - 1 - 3))))
