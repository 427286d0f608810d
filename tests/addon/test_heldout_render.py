"""The held-out renderer (bench/heldout, Blender): its truth joints lie on the person it renders.

A few frames of the side-on jumping jacks (23_15) at 160x120, rendered once for the module. Each
of the 21 body joints (bench.heldout.joints.BODY21: no fingers, thumbs, toes or hip-joint helpers,
which sit at the silhouette or inside the pelvis), projected into the image, must hit the person
(its pixel or one of the 8 around it: a pixel is 2.5 cm at 3 m), the surface there must not be
behind the joint (a joint is inside the body; 15 mm for the depth's mm rounding and the pixel
grid), and for most joints the surface must be no farther in front than the body is thick.

Bounds, measured (joint depth minus the nearest body depth in its 3x3 pixels; this render, and
in brackets the bench's 124 frames at 320x240 of the same clip): at least 32 (24) mm, median 162
(150) mm, 84 % (84 %) within 0.30 m, at most 0.64 (0.83) m where a far hand is seen through the
trunk. Side-on, the pelvis and shoulders are half the body's width (150-180 mm) behind the
surface, the far hip and shoulder are seen through the near leg and arm (250-340 mm). The hands
and feet, in their nearest frame, 32-54 (24-32) mm. So: no joint more than BEHIND (15 mm: mm
rounding, the pixel grid) behind the surface; at least 80 % within THICKNESS (0.30 m, the far side
of a body seen side-on); the median within 20-200 mm; each hand and foot within EXTREMITY (70 mm,
a hand or foot is 5-7 cm thick) in at least one frame, which a truth moved away from the camera
would miss.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy", reason="the held-out renderer needs the bpy module (Blender 5.0 as a Python module)")

REPO = Path(__file__).resolve().parents[2]
CMU = REPO.parent / "shared" / "data" / "cmu"
if not (CMU / "23_15.bvh").is_file():
    pytest.skip(f"the CMU clips are not at {CMU} (../shared/data/cmu)", allow_module_level=True)

from bench.heldout import noise  # noqa: E402
from bench.heldout.joints import BODY21  # noqa: E402
from core.io.camera import load_intrinsics  # noqa: E402
from core.io.sequence import read_sequence, read_truth  # noqa: E402

BEHIND = 0.015      # m the surface may lie behind a joint (rounding, pixel grid)
THICKNESS = 0.30    # m in front of a joint: the far side of a body seen side-on
EXTREMITY = 0.07    # m: a hand or foot's thickness
SIZE = (160, 120)
FRAMES = 6


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from bench.heldout.render import render_clip

    out = tmp_path_factory.mktemp("heldout")
    doc = render_clip("23_15", out, seed=0, size=SIZE, sensors=("kinect1",), max_frames=FRAMES, step=8,
                      pair=False)
    return out / "23_15", doc


def _offsets(folder: Path):
    """(joint depth - the nearest body depth in its 3x3 neighbourhood (F, 21) m, on-body (F, 21))."""
    truth = read_truth(folder / "kinect1")
    cam = load_intrinsics(folder / "kinect1" / "intrinsics.json")
    clean = np.load(folder / "clean.npz")
    depth, labels = clean["depth_mm"] / 1000.0, clean["labels"]
    J = truth["joints"][:, [truth["bone_names"].index(n) for n in BODY21]]
    u = np.round(cam.fx * J[..., 0] / J[..., 2] + cam.cx).astype(int)
    v = np.round(cam.fy * J[..., 1] / J[..., 2] + cam.cy).astype(int)
    F, B = u.shape
    off = np.full((F, B), np.inf)
    on = np.zeros((F, B), bool)
    for f in range(F):
        for b in range(B):
            win = (slice(max(v[f, b] - 1, 0), v[f, b] + 2), slice(max(u[f, b] - 1, 0), u[f, b] + 2))
            body = labels[f][win] == 1
            on[f, b] = body.any()
            if on[f, b]:
                off[f, b] = J[f, b, 2] - depth[f][win][body].min()
    return off, on


def test_truth_reads_and_matches_the_frames(rendered):
    folder, doc = rendered
    seq = read_sequence(folder / "kinect1")
    truth = read_truth(folder / "kinect1")
    assert len(seq) == doc["frames"] == FRAMES
    assert seq.size == SIZE
    assert truth["joints"].shape == (FRAMES, 31, 3)
    assert set(BODY21) <= set(truth["bone_names"])
    assert truth["camera_from_model"].shape == (4, 4)
    # a person 1.8-4 m (plus the path's extent) in front of the camera
    hips = truth["joints"][:, truth["bone_names"].index("Hips")]
    assert np.all((hips[:, 2] > 1.5) & (hips[:, 2] < 6.0))


def test_true_joints_lie_on_the_person(rendered):
    off, on = _offsets(rendered[0])
    assert on.all(), f"joints off the person: {[BODY21[b] for b in np.nonzero(~on)[1]]}"
    assert off.min() > -BEHIND, f"the surface lies {-1000 * off.min():.0f} mm behind a joint"
    assert np.mean(off <= THICKNESS) >= 0.8
    assert 0.02 <= np.median(off) <= 0.2
    for name in ("LeftHand", "RightHand", "LeftFoot", "RightFoot"):
        assert off[:, BODY21.index(name)].min() <= EXTREMITY, name


def test_feet_stand_on_the_floor_plane(rendered):
    """truth.json's floor plane (camera frame): the first frame's lowest skin vertex is on the
    floor, so its ankles are a few cm above it (8.7 and 9.7 cm measured here; 3-12 cm allowed).
    A plane with the wrong sign or the wrong frame is metres off."""
    truth = read_truth(rendered[0] / "kinect1")
    plane = np.asarray(truth["floor_plane_camera"])
    names = truth["bone_names"]
    heights = [plane[:3] @ truth["joints"][0, names.index(n)] + plane[3] for n in ("LeftFoot", "RightFoot")]
    assert 0.03 <= min(heights) <= 0.12


def test_hip_joints_stay_rigid_in_the_pelvis(rendered):
    """The pelvis's hip-joint bones keep their rest place: the hips' distance from the root is the
    same in every frame (to float precision)."""
    truth = read_truth(rendered[0] / "kinect1")
    names = truth["bone_names"]
    J = truth["joints"]
    for side in ("LeftUpLeg", "RightUpLeg"):
        d = np.linalg.norm(J[:, names.index(side)] - J[:, names.index("Hips")], axis=1)
        assert np.ptp(d) < 1e-4


def test_kinect1_shadow_is_beside_a_foreground_edge():
    """The projector's shadow: a 1 m board in front of a 3 m wall leaves a band without readings
    on its left, f b (1/1 - 1/3) = 13 px wide at 585 px focal length (over 320 px: 290 px)."""
    depth = np.full((10, 100), 3.0)
    depth[:, 50:70] = 1.0
    shadow = noise.projector_shadow(depth, 290.0)
    width = int(shadow[0].sum())
    assert abs(width - 290.0 * noise.K1_BASELINE * (1 - 1 / 3)) <= 1
    assert shadow[0, 50 - width:50].all() and not shadow[0, 50:].any()
