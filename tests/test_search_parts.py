"""Search hypotheses from body-part proposals (`core.track.proposals`): the part forest's left
and right parts give the person's heading, front or back, and the hypotheses stand at it."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.poses import named_pose, root_yaw, yaw_index
from core.fit.segment import segment_person
from core.io.camera import Camera
from core.io.depth import normals_from_depth
from core.synth.pair import synthesize
from core.track import proposals
from core.track.posedb import load_posedb
from core.track.tracker import Tracker

CAM = Camera.preset("kinect1").resized(320, 240)


def _angle(a: float, b: float) -> float:
    """|a - b| in degrees, wrapped to 0..180."""
    return float(abs(np.degrees(np.angle(np.exp(1j * (a - b))))))


@pytest.mark.parametrize("turn_deg", [0, 180])
def test_the_parts_give_the_heading_front_or_back(model, sampler, turn_deg):
    """A walking person 3 m from a Kinect v1, facing the camera or turned away: the heading from
    the part proposals is within 45 deg of the truth (measured -13 and 157 deg against -5 and 175;
    on the training frames within 45 deg in 87-100 %, median 5-10 deg off), so the labels tell the
    back from the front, and every hypothesis stands at it. Side-on the forest does not tell the
    sides apart (turned -90 deg: 179 against -95), so no side-on case is asserted."""
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    pose = named_pose(model, "walk")
    pose[yaw_index(model)] += np.radians(turn_deg)
    view = synthesize(model, rest, pose, None, CAM, 3.0, 1.0, "kinect1", np.random.default_rng(1))["views"]["front"]
    points, valid = CAM.unproject(view["depth"]), view["depth"] > 0
    seg = segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))
    tracker = Tracker(model, model.project(rest), CAM, load_posedb(model=model), backend="auto",
                      cam_from_model=view["camera_from_model"])
    data = tracker.frame_data(seg)
    truth = root_yaw(model, view["pose"])
    got = proposals.frame_heading(tracker, data)
    print(f"turned {turn_deg} deg: parts' heading {np.degrees(got):.0f}, truth {np.degrees(truth):.0f} deg")
    assert got is not None and _angle(got, truth) < 45.0
    hyps = proposals.hypotheses(tracker, data, got)
    assert len(hyps) >= 3 and any(name.startswith("parts:db:") for name, _ in hyps)
    for name, p in hyps:
        # within a named or database pose's own pelvis turn (the walk's: 5 deg)
        assert _angle(root_yaw(model, p), got) < 10.0, name
