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


# --- the wide scene set: heading, turn, a second person, multipath ------------------------------

HEADING, TURN = 90.0, 60.0      # deg: forced (a 6-frame clip's drawn turn would be a few degrees)


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    """The same clip, seed and frames as `rendered`, in the wide set with its draws given: turned
    by HEADING and by TURN over the frames, a second person beside the path, both sensors."""
    from bench.heldout.render import render_clip
    from bench.heldout.scene import Extras

    out = tmp_path_factory.mktemp("heldout_wide")
    extras = Extras(heading=HEADING, turn=TURN, multipath=True,
                    other={"clip": "74_06", "frame_u": 0.0, "place": "beside", "heading": 180.0, "gap": 0.5,
                           "lateral": 0.5, "body_seed": 1})
    doc = render_clip("23_15", out, seed=0, size=SIZE, sensors=("kinect1", "tof"), max_frames=FRAMES, step=8,
                      pair=False, scene_set="wide", extras=extras)
    return out / "23_15", doc


def _facing(folder: Path) -> np.ndarray:
    """(F,) deg: the direction of the true hip axis (right hip to left hip) in the world frame."""
    truth = read_truth(folder / "kinect1")
    names = truth["bone_names"]
    T = truth["camera_from_model"]
    J = (truth["joints"] - T[:3, 3]) @ T[:3, :3]                     # camera -> world
    axis = J[:, names.index("LeftUpLeg")] - J[:, names.index("RightUpLeg")]
    return np.degrees(np.arctan2(axis[:, 1], axis[:, 0]))


def test_wide_set_turns_the_person_as_asked(rendered, wide):
    """The truth joints' facing is the default render's turned by HEADING + TURN * i / (F - 1):
    the rotation is exact, so to 0.01 deg (measured within 0.0005 deg: the truth's joints are
    rounded to 1 um); a motion left unturned is 90 deg off."""
    turned = np.mod(_facing(wide[0]) - _facing(rendered[0]) + 180.0, 360.0) - 180.0
    want = np.mod(HEADING + TURN * np.linspace(0, 1, FRAMES) + 180.0, 360.0) - 180.0
    assert np.allclose(turned, want, atol=0.01), (turned, want)


def test_second_person_is_seen_but_not_scored(wide):
    """The second person is in the depth the tracker gets (label 5, readings in the Kinect v1
    frames) and away from the tracked one; truth.json holds the tracked person's 31 joints only,
    and they still lie on the tracked person (label 1), never on the other. Measured: 729
    pixels of it in every frame, 83 % with a Kinect v1 reading in the first, its root 0.82 m
    from the nearest tracked joint (horizontally)."""
    folder, doc = wide
    placed = doc["wide"]["other_placed"]
    assert placed is not None and placed["pixels"] > 0
    clean = np.load(folder / "clean.npz")
    other = clean["labels"] == 5
    assert other.any(axis=(1, 2)).all()
    seq = read_sequence(folder / "kinect1")
    assert np.mean(seq.frame(0)[other[0]] > 0) > 0.5          # holes at its edges only
    truth = read_truth(folder / "kinect1")
    assert truth["joints"].shape == (FRAMES, 31, 3)
    T = truth["camera_from_model"]
    J = (truth["joints"] - T[:3, 3]) @ T[:3, :3]
    gap = np.linalg.norm(J[..., :2] - np.asarray(placed["root_world"])[:2], axis=-1)
    assert gap.min() > 0.3
    off, on = _offsets(folder)
    assert on.all()


def test_multipath_only_for_tof_and_near_the_floor(wide):
    """Depth minus the clean depth, by the surface's distance from the floor/wall corner
    (`scene.corner_distance`): ToF reads 2.4-4 cm long within 0.1 m of it (noise.MP_BIAS 4 cm,
    decay 0.2 m: 4 exp(-0.5) = 2.4 cm at 0.1 m; measured median 29 mm over 3186 pixels) and is
    unbiased above 1 m (0.0 mm); Kinect v1 is not read long there (-9 mm measured: its disparity
    steps are 6 cm at the wall's 4-5 m), and its noise ignores a corner map altogether."""
    from bench.heldout import scene as scenes
    from core.io.camera import load_intrinsics

    folder, doc = wide
    s = doc["scene"]
    sc = scenes.Scene(**{**s, "centre": tuple(s["centre"]), "box": None if s["box"] is None else tuple(s["box"])})
    cam = load_intrinsics(folder / "tof" / "intrinsics.json")
    T = read_truth(folder / "tof")["camera_from_model"]
    clean = np.load(folder / "clean.npz")
    near, far, err = [], [], {"tof": [], "kinect1": []}
    for f in range(FRAMES):
        d0 = clean["depth_mm"][f] / 1000.0
        c = scenes.corner_distance(sc, T, cam, d0, clean["labels"][f])
        near.append(c < 0.1)
        far.append(c > 1.0)
        for sensor in err:
            d = read_sequence(folder / sensor).frame(f)
            err[sensor].append(np.where((d > 0) & (d0 > 0), d - d0, np.nan))
    near, far = np.array(near), np.array(far)
    tof, k1 = np.array(err["tof"]), np.array(err["kinect1"])
    assert np.sum(np.isfinite(tof[near])) > 200
    assert 0.022 <= np.nanmedian(tof[near]) <= 0.041
    assert abs(np.nanmedian(tof[far])) < 0.003
    assert np.nanmedian(k1[near]) < 0.015
    d0 = clean["depth_mm"][0] / 1000.0
    c = scenes.corner_distance(sc, T, cam, d0, clean["labels"][0])
    plain = noise.apply("kinect1", d0, cam.fx, np.random.default_rng(0))
    assert np.array_equal(noise.apply("kinect1", d0, cam.fx, np.random.default_rng(0), c), plain)
