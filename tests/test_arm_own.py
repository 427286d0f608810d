"""The arm check's fit on the arm's own points (`TrackerSettings.arm_own`, `arm_canonical`;
`core.track.limbs.own_points`): both arms raised over the head while the fit holds them folded
at the shoulders, a wrong fit the local fit and every alternative made from the current pose
stay in (the mirror of a folded arm is folded too). A raised arm fitted with wide gates onto the
points the trunk, legs and head leave unexplained brings each arm back."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.motions import _jack, arm_poses
from core.body.poses import bend, named_pose, yaw_index
from core.fit.segment import segment_person
from core.io.camera import Camera, transform
from core.io.depth import normals_from_depth
from core.synth.pair import synthesize
from core.track import limbs
from core.track.frame_tracker import Tracker
from core.track.posedb import load_posedb
from core.track.settings import TRACK_SCHEDULE, TrackerSettings

CAM = Camera.preset("kinect1").resized(320, 240)
OFF = {"arm_canonical": (), "arm_own": 0.0}      # the arm check as before session 24


@pytest.fixture(scope="module")
def body(model, sampler):
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    return rest, model.project(rest)


@pytest.fixture(scope="module")
def posedb(model):
    return load_posedb(model=model)


def _folded_arms(model, body, yaw_deg: float):
    """A project-rendered Kinect v1 frame of held-out body 3, 3.5 m away before a wall, both arms
    nearly over the head (a jumping jack at 0.9), turned by yaw_deg. Returns (segmentation,
    camera_from_model, the true joints (J, 3) camera frame, the true pose (3 + D,))."""
    rest, _ = body
    truth = _jack(model, 0.9)
    truth[yaw_index(model)] += np.radians(yaw_deg)
    view = synthesize(model, rest, truth, None, CAM, 3.5, 1.0, "kinect1", np.random.default_rng(0),
                      wall=5.0)["views"]["front"]
    depth = view["depth"]
    points, valid = CAM.unproject(depth), depth > 0
    seg = segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))
    seg.depth = depth                   # as the tracker's sequences keep it (`tracker._People`)
    return seg, view["camera_from_model"], view["joints"], view["pose"]


def _hands_after_check(model, body, posedb, yaw_deg, **options):
    """(left, right) hand errors (mm) of the locally fitted folded start, then after the arm check."""
    seg, T, joints, start = _folded_arms(model, body, yaw_deg)
    tracker = Tracker(model, body[1], CAM, posedb, cam_from_model=T, **options)
    # the fit's start: the true pose with both arms relaxed and the elbows bent 140 deg (the
    # hands at the shoulders)
    start = start.copy()
    for side in ("Left", "Right"):
        dofs = tracker.limb_dofs[f"{side.lower()} arm"]
        start[dofs] = named_pose(model, "relaxed")[dofs]
        bend(model, start, f"{side}ForeArm", 140.0)
    data = tracker.frame_data(seg)
    folded, _ = tracker.icp(start, data, TRACK_SCHEDULE, ref=start)
    _, name, pose = limbs.arm_check(tracker, folded, data)

    def errors(p):
        J = transform(tracker.cam_from_model, tracker.kernel.joints(p))
        return [1000 * np.linalg.norm(J[model.bone_index(h)] - joints[model.bone_index(h)])
                for h in ("LeftHand", "RightHand")]

    print(f"yaw {yaw_deg} {options}: hands {np.round(errors(folded))} -> {np.round(errors(pose))} mm ({name})")
    return errors(folded), errors(pose)


def test_both_arms_folded_at_the_shoulders_come_back_only_with_the_own_points_fit(model, body, posedb):
    """Measured, turned 40 deg: hands 402 / 433 mm off after the local fit; the arm check
    without the option leaves the left one there (402 / 99 mm), with it 32 / 24 mm."""
    (left0, right0), (left, right) = _hands_after_check(model, body, posedb, 40.0, **OFF)
    assert min(left0, right0) > 300                 # the wrong fit the check starts from
    assert max(left, right) > 300                   # the failure: one arm stays folded
    _, (left, right) = _hands_after_check(model, body, posedb, 40.0)
    assert max(left, right) < 60


def test_the_near_arm_of_a_person_turned_side_on_comes_back_with_the_own_points_fit(model, body, posedb):
    """Turned -70 deg (the left arm the near one): without the option both hands stay about
    410 mm off; with it the near hand comes within 18 mm. (The far arm, hidden behind the
    head, stays folded either way.)"""
    _, (left, _) = _hands_after_check(model, body, posedb, -70.0, **OFF)
    assert left > 300
    _, (left, _) = _hands_after_check(model, body, posedb, -70.0)
    assert left < 60


def test_arm_canonical_poses_and_settings(model):
    """The fixed arms exist for every name the setting takes (a comma list from the command line
    reads as the tuple), and a bad name is refused."""
    assert set(arm_poses(model)) == {"raised", "out", "forward"}
    assert TrackerSettings(arm_canonical="raised,out").arm_canonical == ("raised", "out")
    with pytest.raises(ValueError, match="arm_canonical"):
        TrackerSettings(arm_canonical=("overhead",))
