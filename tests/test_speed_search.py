"""A later search that cannot win stops after its screening (`TrackerSettings.search_abort`): a
right fit searched again (a low relocalization mark) keeps exactly the poses it had, with fewer
ICP runs, and a search whose screened hypotheses beat the fit still runs to the end."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.io.camera import Camera
from core.track import search
from core.track.posedb import load_posedb
from core.track.settings import INIT_SCHEDULE
from core.track.tracker import Tracker
from support import standing_frames

CAM = Camera.preset("kinect1").resized(320, 240)


def test_screen_stops_when_no_hypothesis_beats_the_mark():
    scores = {"a": 0.12, "b": 0.09, "c": 0.20}
    calls = []

    def icp(pose, data, schedule, ref=None, coarse=False):
        calls.append(len(schedule))
        return pose, (scores[pose[0]] if coarse else scores[pose[0]] - 0.01, {}, 0.0)

    stub = SimpleNamespace(icp=icp)
    hyps = [(k, np.array([k])) for k in scores]
    assert search.screen(stub, hyps, None, INIT_SCHEDULE, keep=2, split=4, abort=0.09) == []
    assert calls == [4, 4, 4]                       # the screening only
    calls.clear()
    out = search.screen(stub, hyps, None, INIT_SCHEDULE, keep=2, split=4, abort=0.10)
    assert [name for _, name, _ in out] == ["b", "a"]
    assert calls == [4, 4, 4, len(INIT_SCHEDULE) - 4, len(INIT_SCHEDULE) - 4]


@pytest.fixture(scope="module")
def frames(model, sampler):
    """(shape, [(view, segmentation)] * 7): one standing person 2.8 m away, the same pose in
    every frame under fresh Kinect v1 noise."""
    from core.track import kernels_numba

    if not kernels_numba.AVAILABLE:
        pytest.skip("numba is not installed: the numpy kernels' searches are too slow for this test")
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    out = standing_frames(model, rest, CAM, 7)
    return model.project(rest), out


@pytest.mark.slow
def test_a_right_fit_searched_again_keeps_its_poses_with_fewer_fits(model, frames):
    shape, seq = frames
    db = load_posedb(model=model)
    out = {}
    for abort in (None, 1.0):
        # relocalize 0.02: a right fit (about 0.06 m here) is searched every 3 frames. The model's
        # clavicle limits (clavicle_drop None): with the shipped tighter ones this person's
        # screened hypotheses score below the fit on the coarse level, so no search is aborted
        # (and none wins); the abort is an option that is off, measured with the model's limits
        tracker = Tracker(model, shape, CAM, db, relocalize=0.02, search_abort=abort, backend="numba",
                          clavicle_drop=None)
        runs = []
        fit = tracker.icp
        tracker.icp = lambda *a, **k: (runs.append(1), fit(*a, **k))[1]
        poses = [tracker.step(i, i / 30, seg).pose for i, (_, seg) in enumerate(seq)]
        out[abort] = (np.array(poses), tracker.relocalizations, len(runs))
    print("searches and ICP runs without / with the abort:", out[None][1:], out[1.0][1:])
    assert out[None][1] == out[1.0][1] >= 2                 # the same searches were asked
    assert np.array_equal(out[None][0], out[1.0][0])        # none of them won: the same poses
    assert out[1.0][2] < out[None][2]                       # the aborted ones were not fitted on
