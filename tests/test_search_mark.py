"""The relocalization mark (`TrackerSettings.relocalize_ratio`): a search from scratch that finds
nothing better makes the score it failed to beat the reference, so a person whose right fit
scores above the fixed mark (far away, a noisy sensor) is not searched again every few frames,
while a tracker lost from the start still searches at once."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.io.camera import Camera
from core.track.posedb import load_posedb
from core.track.settings import TrackerSettings
from core.track.state import TrackerState
from core.track.tracker import Tracker
from support import standing_frames

CAM = Camera.preset("kinect1").resized(320, 240)


@pytest.fixture(scope="module")
def scene(model, sampler):
    """(rest vertices, shape, [(view, segmentation)] * 8): one standing person 2.8 m away, the
    same pose in every frame under fresh Kinect v1 noise."""
    from core.track import kernels_numba

    if not kernels_numba.AVAILABLE:
        pytest.skip("numba is not installed: the numpy kernels' searches are too slow for this test")
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    frames = standing_frames(model, rest, CAM, 8)
    return rest, model.project(rest), frames


def _mark(ratio, reference, relocalize=0.10, cap=0.15, noise=0.0, per_noise=5.0):
    stub = SimpleNamespace(settings=TrackerSettings(relocalize=relocalize, relocalize_ratio=ratio, relocalize_cap=cap,
                                                    relocalize_noise=per_noise),
                           state=TrackerState(rng=np.random.default_rng(0), wait=0, search_reference=reference))
    return Tracker._search_mark(stub, noise)


def test_the_mark_follows_the_last_vain_search_within_the_fixed_mark_and_the_cap():
    assert _mark(None, 0.12) == 0.10                       # off: the fixed mark alone
    assert _mark(1.1, None) == 0.10                        # no search in vain yet (or one won since)
    assert _mark(1.1, 0.12) == pytest.approx(0.132)
    assert _mark(1.1, 0.05) == 0.10                        # never below the fixed mark
    assert _mark(1.1, 0.30) == 0.15                        # a lost fit's score cannot silence searches


def test_the_mark_grows_with_the_measured_depth_noise():
    """A far structured-light person (2.7 cm of noise) is searched only above 5 x that; a
    time-of-flight one (4 mm) and a near one keep the fixed mark; the reference still counts."""
    assert _mark(None, None, noise=0.027) == pytest.approx(0.135)
    assert _mark(None, None, noise=0.004) == 0.10
    assert _mark(None, None, noise=0.027, per_noise=0.0) == 0.10      # off
    assert _mark(1.1, 0.13, noise=0.027) == pytest.approx(0.143)      # the reference above it
    assert _mark(1.1, 0.30, noise=0.027) == 0.15


def test_a_right_fit_above_the_fixed_mark_is_not_searched_again_every_few_frames(model, scene):
    """With a fixed mark below what a right fit scores (as for a person 3-4 m from a Kinect v1),
    the tracker searches every `relocalize_every` frames; with the reference, once, then not while
    the fit stays as good, and it tracks as well."""
    rest, shape, frames = scene
    db = load_posedb(model=model)
    out = {}
    for ratio in (None, 1.1):
        tracker = Tracker(model, shape, CAM, db, relocalize=0.02, relocalize_ratio=ratio, backend="numba")
        err = []
        for i, (view, seg) in enumerate(frames):
            frame = tracker.step(i, i / 30, seg)
            err.append(1000 * np.linalg.norm(frame.joints - view["joints"], axis=1).mean())
        out[ratio] = (tracker.relocalizations, float(np.mean(err[1:])), tracker.state.search_reference)
    print("searches, mean joint error (mm), reference (m):", out)
    # measured: 3 searches against 1, 61.4 mm both, reference 0.067 m (numba, 7 tracked frames)
    assert out[None][0] >= 2 and out[1.1][0] == 1
    assert out[1.1][2] is not None and out[1.1][2] > 0.02
    assert out[1.1][1] < 1.2 * out[None][1] + 5.0
