"""Holes in the tracker's score (`TrackerSettings.hole_neutral`, `Tracker.over_holes`): a limb
over pixels without a reading is not counted as over background, so that a raised arm whose
forearm and hand the sensor lost no longer scores worse than the same arm lowered onto the
trunk; a sensor that reads nothing beyond its range keeps its zeros as free space."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from core.body.motions import _jack
from core.body.poses import yaw_index
from core.fit.segment import segment_person
from core.io.camera import Camera
from core.io.depth import normals_from_depth
from core.synth.pair import synthesize
from core.track.frame_tracker import Tracker
from core.track.parts import PART_NAMES, vertex_parts

CAM = Camera.preset("kinect1").resized(320, 240)
LOST_PARTS = [PART_NAMES.index(f"{p}_{s}") for p in ("forearm", "hand") for s in ("left", "right")]


@pytest.fixture(scope="module")
def body(model, sampler):
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    return rest, model.project(rest)


def _arms_up(model, body, yaw_deg: float, lose: bool = True, far: float | None = None, clean: bool = False):
    """A project-rendered Kinect v1 frame of held-out body 3 with both arms over the head
    (jumping jacks, open), turned by yaw_deg, 3.5 m away before a wall at 5 m: (segmentation with
    the frame's depth, camera_from_model, true pose). lose: no reading over the forearms and hands
    (as a structured-light sensor loses thin limbs far away); far: the depth beyond this many
    metres reads 0 (a time-of-flight sensor's range); clean: the noise-free depth (no holes)."""
    rest, _ = body
    truth = _jack(model, 1.0)
    truth[yaw_index(model)] += np.radians(yaw_deg)
    view = synthesize(model, rest, truth, None, CAM, 3.5, 1.0, "kinect1", np.random.default_rng(0),
                      wall=5.0)["views"]["front"]
    depth = (view["depth_clean"] if clean else view["depth"]).copy()
    if clean:
        depth[depth == 0] = 6.0         # the sky over the wall's top: a reading everywhere
    if lose:
        arm = np.isin(vertex_parts(model.weights, model.bone_names, model.mean[:, 0]), LOST_PARTS)
        V = view["vertices"][arm]
        u = np.rint(CAM.fx * V[:, 0] / V[:, 2] + CAM.cx).astype(int)
        v = np.rint(CAM.fy * V[:, 1] / V[:, 2] + CAM.cy).astype(int)
        inside = (u >= 0) & (u < CAM.width) & (v >= 0) & (v < CAM.height)
        lost = np.zeros(depth.shape, bool)
        lost[v[inside], u[inside]] = True
        depth[binary_dilation(lost) & (view["labels"] == 1)] = 0.0
    if far is not None:
        depth[depth > far] = 0.0
    points, valid = CAM.unproject(depth), depth > 0
    seg = segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))
    seg.depth = depth                   # as the tracker's sequences keep it (`tracker._People`)
    return seg, view["camera_from_model"], view["pose"]


def _scores(model, body, seg, cam_from_model, pose, **options) -> tuple[float, float]:
    """(score of the true pose, score of the same pose with both arms down) (m)."""
    tracker = Tracker(model, body[1], CAM, None, cam_from_model=cam_from_model, **options)
    data = tracker.frame_data(seg)
    down = pose.copy()
    dofs = np.concatenate([tracker.limb_dofs[limb] for limb in ("left arm", "right arm")])
    down[dofs] = _jack(model, 0.0)[dofs]
    return tracker.evaluate(pose, data)[0], tracker.evaluate(down, data)[0]


@pytest.mark.parametrize("yaw", [0.0, 90.0])
def test_a_raised_arm_over_lost_readings_beats_the_arm_lowered_only_with_hole_neutral(model, body, yaw):
    """Measured: facing the camera the true pose scores 118 mm, arms down 110 mm without the
    option; with it 95 against 108 mm. Side-on: 169 / 150 without, 124 / 137 with."""
    seg, T, pose = _arms_up(model, body, yaw)
    truth, down = _scores(model, body, seg, T, pose, hole_neutral=0.0)
    print(f"yaw {yaw}: without, truth {truth * 1000:.1f} mm, arms down {down * 1000:.1f} mm")
    assert down < truth                 # the failure: the lowered arm wins
    truth, down = _scores(model, body, seg, T, pose, hole_neutral=4.0)
    print(f"yaw {yaw}: with, truth {truth * 1000:.1f} mm, arms down {down * 1000:.1f} mm")
    assert truth < 0.95 * down


def test_hole_neutral_changes_nothing_without_holes_or_when_zeros_are_the_background(model, body):
    """The noise-free frame (no holes) scores the same with and without the option; with
    the background beyond 4.5 m read as 0 (the wall: a time-of-flight sensor's range) the frame
    has more zeros than hole_neutral allows, so none of them is a hole."""
    seg, T, pose = _arms_up(model, body, 0.0, lose=False, clean=True)
    assert not np.any(seg.depth == 0)
    assert _scores(model, body, seg, T, pose, hole_neutral=0.0) == _scores(model, body, seg, T, pose, hole_neutral=4.0)
    seg, T, pose = _arms_up(model, body, 0.0, far=4.5)
    tracker = Tracker(model, body[1], CAM, None, cam_from_model=T, hole_neutral=4.0)
    assert np.count_nonzero(seg.depth == 0) > 4.0 * len(seg.pixels)
    assert not tracker.holes(seg).any()
    assert _scores(model, body, seg, T, pose, hole_neutral=0.0) == _scores(model, body, seg, T, pose, hole_neutral=4.0)
