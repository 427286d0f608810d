"""The arm check's tie rule (`TrackerSettings.arm_margin_tie`): an alternative arm that scores
about as well as the current one but explains more of the depth replaces it only with the
option on, and one that explains hardly more does not (`core.track.limbs.arm_check`; the stub
tracker scripts the scores, so only the acceptance is under test)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.track import limbs
from core.track.settings import TrackerSettings

CURRENT = np.zeros(7)
ALTERNATIVE = np.array([0, 0, 0, 0.5, 0.5, 0, 0])         # the left arm's DOFs (3, 4) moved


def stub_tracker(settings: TrackerSettings, alt_score: float, alt_unexplained: float):
    """A tracker whose current pose scores 0.100 m with 6 % of the depth unexplained and whose
    only alternative (the left arm moved) scores `alt_score` with `alt_unexplained`."""
    def evaluate(pose, data, coarse=False):
        if np.allclose(pose, ALTERNATIVE):
            return alt_score, {}, alt_unexplained
        return 0.100, {}, 0.060

    def icp(h, data, schedule, ref=None, coarse=False, hold=None):
        return h.copy(), evaluate(h, data)

    return SimpleNamespace(settings=settings, state=SimpleNamespace(history=[]), model=None,
                           limb_dofs={"left arm": np.array([3, 4]), "right arm": np.array([5, 6])},
                           evaluate=evaluate, icp=icp)


@pytest.fixture
def one_alternative(monkeypatch):
    monkeypatch.setattr(limbs, "database_poses", lambda *a, **k: [])
    monkeypatch.setattr(limbs, "root_yaw", lambda *a, **k: 0.0)
    monkeypatch.setattr(limbs, "arm_hypotheses", lambda tracker, pose, data, limb, db, history:
                        [("alt:left-arm", ALTERNATIVE.copy())] if limb == "left arm" else [])


@pytest.mark.parametrize("tie, alt_unexplained, taken", [
    (None, 0.035, False),          # without the rule: 1 % worse in score is never taken
    (1.02, 0.035, True),           # the tie rule: within 2 %, 2.5 % more of the depth explained
    (1.02, 0.050, False),          # within 2 % but only 1 % more explained: below arm_gain_tie
])
def test_a_tied_alternative_that_explains_more_replaces_the_arm_only_with_the_option(one_alternative, tie,
                                                                                    alt_unexplained, taken):
    s = TrackerSettings(arm_margin_tie=tie)
    tracker = stub_tracker(s, 0.101, alt_unexplained)
    data = SimpleNamespace(labels=None)
    score, name, pose = limbs.arm_check(tracker, CURRENT, data)
    assert (name == "alt:left-arm") is taken
    np.testing.assert_array_equal(pose, ALTERNATIVE if taken else CURRENT)
    assert score == pytest.approx(0.101 if taken else 0.100)


def test_a_clearly_worse_alternative_is_refused_even_with_the_option(one_alternative):
    tracker = stub_tracker(TrackerSettings(arm_margin_tie=1.02), 0.104, 0.020)
    _, name, pose = limbs.arm_check(tracker, CURRENT, SimpleNamespace(labels=None))
    assert name is None
    np.testing.assert_array_equal(pose, CURRENT)
