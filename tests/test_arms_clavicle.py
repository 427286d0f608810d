"""The tracker's clavicle limit (`TrackerSettings.clavicle_drop`, `Tracker._clavicle_limits`): a
clavicle may turn down from the model's level rest by at most that much in the tracker's fits, the
model's own limits unchanged, and a fit started from a lowered clavicle (the start of a lost arm:
docs/experiments.md, "Why arms are lost (session 18)") puts the shoulder and the hand back."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.poses import named_pose
from core.fit.segment import segment_person
from core.io.camera import Camera, transform
from core.io.depth import normals_from_depth
from core.synth.pair import synthesize
from core.track.frame_tracker import Tracker
from core.track.settings import TRACK_SCHEDULE, TrackerSettings

CAM = Camera.preset("kinect1").resized(320, 240)


@pytest.fixture(scope="module")
def frame(model, sampler):
    """One project-rendered Kinect v1 frame of held-out body 3 in the relaxed pose, 2.8 m away:
    (shape, segmentation, view)."""
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    view = synthesize(model, rest, named_pose(model, "relaxed"), None, CAM, 2.8, 1.0, "kinect1",
                      np.random.default_rng(0))["views"]["front"]
    points, valid = CAM.unproject(view["depth"]), view["depth"] > 0
    seg = segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))
    return model.project(rest), seg, view


def _rows(model, side):
    return np.flatnonzero(model.dofs.bone == model.bone_index(f"{side}Shoulder"))


def test_the_clavicle_limit_caps_only_the_lowering_dof_of_the_tracker(model, frame):
    """With clavicle_drop=5 each clavicle's lowering DOF (z: +z raises the left one, -z the right
    one) may turn down by 5 deg, raised the model's 30 deg; the other DOF and the model's own
    limits are unchanged."""
    shape, _, view = frame
    lower0, upper0 = model.dofs.lower.copy(), model.dofs.upper.copy()
    tr = Tracker(model, shape, CAM, None, cam_from_model=view["camera_from_model"], clavicle_drop=5.0)
    left, right = _rows(model, "Left"), _rows(model, "Right")
    np.testing.assert_allclose(np.degrees(tr.kernel.lower[left]), [-30.0, -5.0])
    np.testing.assert_allclose(np.degrees(tr.kernel.upper[left]), [30.0, 30.0])
    np.testing.assert_allclose(np.degrees(tr.kernel.upper[right]), [30.0, 5.0])
    np.testing.assert_allclose(np.degrees(tr.kernel.lower[right]), [-30.0, -30.0])
    np.testing.assert_array_equal(tr.coarse_kernel.lower, tr.kernel.lower)
    np.testing.assert_array_equal(model.dofs.lower, lower0)
    np.testing.assert_array_equal(model.dofs.upper, upper0)


def test_a_fit_from_a_lowered_clavicle_puts_the_shoulder_and_hand_back(model, frame):
    """The true pose with the left clavicle turned 30 deg down, one local fit. The limit's own
    effect, with the uniform point sample it was measured with (thin_weight 0): without the limit
    the clavicle stays down and the shoulder joint / hand end 43 / 153 mm from the truth
    (measured); with clavicle_drop=0, 20 / 79 mm; with the shipped 10 deg, 7 / 24 mm. The shipped
    tracker (the thin-limb sample too): 11 / 4 mm; the sample alone, without the limit, leaves
    38 / 121 mm."""
    shape, seg, view = frame

    def fit(**options):
        tr = Tracker(model, shape, CAM, None, cam_from_model=view["camera_from_model"], **options)
        start = view["pose"].copy()
        start[3 + _rows(model, "Left")[1]] = np.radians(-30.0)
        pose, _ = tr.icp(start, tr.frame_data(seg), TRACK_SCHEDULE, ref=start)
        J = transform(tr.cam_from_model, tr.kernel.joints(pose))
        return [1000 * np.linalg.norm(J[model.bone_index(b)] - view["joints"][model.bone_index(b)])
                for b in ("LeftArm", "LeftHand")]

    out = {drop: fit(clavicle_drop=drop, thin_weight=0.0) for drop in (None, 0.0, TrackerSettings().clavicle_drop)}
    shipped = fit()
    print(f"shoulder, hand mm, uniform sample: model limits {out[None]}, clavicle_drop=0 {out[0.0]}, "
          f"{TrackerSettings().clavicle_drop} deg {out[TrackerSettings().clavicle_drop]}; shipped {shipped}")
    assert shipped[0] < 35.0 and shipped[1] < 110.0
    for drop in (0.0, TrackerSettings().clavicle_drop):
        assert out[drop][0] < 35.0 and out[drop][1] < 110.0
        assert out[None][0] > out[drop][0] + 10.0 and out[None][1] > out[drop][1] + 40.0
