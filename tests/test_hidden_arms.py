"""The hidden-arm prior's gate (`Tracker.hidden_arms`, `TrackerSettings.hidden_prior`): the far
arm of a person seen side-on is judged hidden against the depth and only its DOFs get the prior;
a person facing the camera gets none."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.poses import named_pose, yaw_index
from core.fit.segment import segment_person
from core.io.camera import Camera
from core.io.depth import normals_from_depth
from core.synth.pair import synthesize
from core.track.frame_tracker import ARM_ROWS, Tracker

CAM = Camera.preset("kinect1").resized(320, 240)


@pytest.fixture(scope="module")
def body(model, sampler):
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    return rest, model.project(rest)


def _frame(model, body, yaw_deg: float, **options):
    """A tracker (no database) on one project-rendered Kinect v1 frame of held-out body 3 in the
    relaxed pose turned by yaw_deg, 2.8 m away: (tracker, frame data, true pose)."""
    rest, shape = body
    truth = named_pose(model, "relaxed")
    truth[yaw_index(model)] += np.radians(yaw_deg)
    view = synthesize(model, rest, truth, None, CAM, 2.8, 1.0, "kinect1", np.random.default_rng(0))["views"]["front"]
    points, valid = CAM.unproject(view["depth"]), view["depth"] > 0
    seg = segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))
    tracker = Tracker(model, shape, CAM, None, cam_from_model=view["camera_from_model"], **options)
    return tracker, tracker.frame_data(seg), view["pose"]


def test_the_far_arm_of_a_side_on_person_alone_gets_the_hidden_arm_prior(model, body):
    """Turned 90 deg (the left arm away from the camera) 8 % of the left arm's fitted vertices are
    seen and 48 % of the right's (measured): the prior goes on the left arm's DOFs and nowhere
    else. Facing the camera (49 % / 55 % seen) no arm is hidden; with the prior off, none either."""
    tracker, data, pose = _frame(model, body, 90.0, hidden_prior=0.01)
    V, N = tracker.kernel.skin(tracker.kernel.fk(pose))
    seen = tracker.visible(V, N, data)[0]
    shares = [seen[tracker.limb_masks[row]].mean() for row in ARM_ROWS]
    print(f"seen shares of the left / right arm, side-on: {shares[0]:.2f} / {shares[1]:.2f}")
    assert shares[0] < 0.15 < shares[1]
    stiff = tracker.hidden_arms(pose, data)
    assert stiff is not None
    far = tracker.limb_dofs["left arm"]
    assert np.all(stiff[far] == 0.01)
    assert np.count_nonzero(stiff) == len(far)

    off = Tracker(model, tracker.shape, CAM, None, cam_from_model=tracker.cam_from_model)
    assert off.hidden_arms(pose, data) is None

    facing, data0, pose0 = _frame(model, body, 0.0, hidden_prior=0.01)
    V, N = facing.kernel.skin(facing.kernel.fk(pose0))
    seen = facing.visible(V, N, data0)[0]
    print("facing:", [round(float(seen[facing.limb_masks[row]].mean()), 2) for row in ARM_ROWS])
    assert facing.hidden_arms(pose0, data0) is None
