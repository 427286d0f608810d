"""BVH files: the parser against hand-computed forward kinematics, every bad file refused with an
InputError naming it, the writer's round trip, the shared CMU clips, and retargeting them (and our
own track.bvh) onto the body model."""
from __future__ import annotations

import time

import numpy as np
import pytest

from core.io.bvh import read_bvh, write_bvh, write_motion
from core.errors import InputError
from core.body.retarget import BVH_AXES, pose_to_bvh_motion, retarget
from support import SHARED_DATA, random_pose

CMU = SHARED_DATA / "cmu"
CLIPS = {"131_01": 994, "131_03": 1102, "09_01": 149, "23_15": 496, "74_06": 326, "75_17": 325,
         "115_06": 358}
needs_cmu = pytest.mark.skipif(not CMU.is_dir(), reason=f"shared CMU clips not found at {CMU}")

# Three joints; CRLF, tabs, ragged spaces; channel orders differ per joint. Hand-computed below.
SMALL = (
    "HIERARCHY\r\n"
    "ROOT  Hips\r\n{\r\n"
    "\tOFFSET 0 0 0\r\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation   \r\n"
    "\tJOINT Knee\r\n\t{\r\n"
    "\t\tOFFSET  0.0\t-2.0  0.0\r\n"
    "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n"
    "\t\tJOINT Ankle\r\n\t\t{\r\n"
    "\t\t\tOFFSET 0 -3 0\r\n"
    "\t\t\tCHANNELS 3 Xrotation Yrotation Zrotation\r\n"
    "\t\t\tEnd Site\r\n\t\t\t{\r\n\t\t\t\tOFFSET 0 0 1\r\n\t\t\t}\r\n"
    "\t\t}\r\n"
    "\t}\r\n"
    "}\r\n"
    "MOTION\r\n"
    "Frames: 2\r\n"
    "Frame Time: 0.04\r\n"
    "1 2 3   90 0 0   0 90 0   0 0 0\r\n"
    "0 0 0 \t 0 0 0   90 90 0  0 0 0\r\n"
)


def _write(tmp_path, text, name="clip.bvh"):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return path


def _refused(path, match):
    with pytest.raises(InputError, match=match) as e:
        read_bvh(path)
    assert e.value.path == str(path) and str(path) in str(e.value)
    return e.value


# --- the parser ---------------------------------------------------------------------------

def test_small_file_parses_with_crlf_tabs_and_spaces(tmp_path):
    m = read_bvh(_write(tmp_path, SMALL))
    assert m.names == ("Hips", "Knee", "Ankle")
    assert m.parents.tolist() == [-1, 0, 1]
    assert m.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    assert m.end_sites[0] is None and m.end_sites[1] is None
    np.testing.assert_array_equal(m.end_sites[2], [0, 0, 1])
    np.testing.assert_array_equal(m.offsets, [[0, 0, 0], [0, -2, 0], [0, -3, 0]])
    assert m.motion.shape == (2, 12) and m.frame_time == 0.04 and m.fps == pytest.approx(25.0)
    np.testing.assert_array_equal(m.root_positions(), [[1, 2, 3], [0, 0, 0]])


def test_forward_kinematics_against_hand_computation(tmp_path):
    m = read_bvh(_write(tmp_path, SMALL))
    G, P = m.world()
    # Frame 0: root at (1,2,3) turned 90 deg about Z (x -> y, y -> -x). The knee sits at
    # (1,2,3) + Rz (0,-2,0) = (3,2,3); its own Rx(90) sends (0,-3,0) to (0,0,-3), which Rz keeps.
    np.testing.assert_allclose(P[0], [[1, 2, 3], [3, 2, 3], [3, 2, 0]], atol=1e-12)
    # Frame 1: knee channels Z=90 then X=90, R = Rz Rx: (0,-3,0) -> Rx -> (0,0,-3) -> Rz -> same.
    # (The other order, Rx Rz, would give (3,0,0).)
    np.testing.assert_allclose(P[1], [[0, 0, 0], [0, -2, 0], [0, -2, -3]], atol=1e-12)
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    L = m.local_rotations()
    np.testing.assert_allclose(L[0, 0], Rz, atol=1e-12)
    np.testing.assert_allclose(L[1, 1], Rz @ Rx, atol=1e-12)
    np.testing.assert_allclose(G[0, 2], Rz @ Rx, atol=1e-12)
    # frame selection gives the same rows
    G1, P1 = m.world([1])
    np.testing.assert_allclose(P1[0], P[1])


BAD = {
    "empty": ("", "empty file"),
    "blank": ("  \r\n\r\n", "empty file"),
    "other kind": ("ply\nformat ascii 1.0\nelement vertex 3\n", "not a BVH file"),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary"),
    "no hierarchy": (SMALL.replace("HIERARCHY\r\n", ""), "not a BVH file"),
    "no motion": (SMALL[: SMALL.index("MOTION")], "no MOTION"),
    "truncated hierarchy": (SMALL[: SMALL.index("\t\tJOINT Ankle") + 40], "truncated"),
    "unclosed hierarchy": (SMALL.replace("\t}\r\n}\r\nMOTION", "\t}\r\nMOTION"), "not closed"),
    "unknown channel": (SMALL.replace("Zrotation Xrotation Yrotation", "Zrotation Wrotation Yrotation"),
                        "unknown channel 'Wrotation'"),
    "bad channel count": (SMALL.replace("CHANNELS 3 Xrotation", "CHANNELS x Xrotation"), "count"),
    "bad offset": (SMALL.replace("OFFSET 0 -3 0", "OFFSET 0 -3 zero"), "must be a number"),
    "fewer frames": (SMALL.replace("Frames: 2", "Frames: 3"), "truncated.*Frames: 3.*only 2"),
    "more frames": (SMALL.replace("Frames: 2", "Frames: 1"), "Frames: 1.*2 motion lines"),
    "truncated line": (SMALL[: SMALL.rindex("90 90 0")], "motion line 2 .*has 6 values.*12 channels"),
    "wrong count": (SMALL.replace("1 2 3   90", "1 2 3 7   90"), "motion line 1 .*13 values"),
    "non-numeric": (SMALL.replace("90 90 0", "90 abc 0"), "non-numeric value 'abc'"),
    "nan": (SMALL.replace("90 90 0", "90 nan 0"), "NaN"),
    "no frames line": (SMALL.replace("Frames: 2\r\n", ""), "Frames:"),
    "bad frame time": (SMALL.replace("Frame Time: 0.04", "Frame Time: 0"), "positive"),
    "no root": ("HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "no ROOT"),
    "duplicate joint": (SMALL.replace("JOINT Ankle", "JOINT Knee"), "appears twice"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_are_refused_naming_the_file(tmp_path, case):
    text, match = BAD[case]
    _refused(_write(tmp_path, text), match)


def test_missing_file(tmp_path):
    _refused(tmp_path / "nope.bvh", "not found")


def test_write_read_round_trip(tmp_path):
    m = read_bvh(_write(tmp_path, SMALL))
    out = write_motion(tmp_path / "out" / "again.bvh", m)
    back = read_bvh(out)
    assert back.names == m.names and back.channels == m.channels
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_allclose(back.offsets, m.offsets)
    np.testing.assert_allclose(back.motion, m.motion, atol=1e-6)
    np.testing.assert_allclose(back.end_sites[2], m.end_sites[2])
    assert back.frame_time == pytest.approx(m.frame_time)
    assert not list((tmp_path / "out").glob(".*"))          # no temporary file left behind


def test_writer_reorders_joints_into_file_order(tmp_path):
    # joint 2 is a child of the root but listed after a grandchild: written depth-first
    names, parents = ["R", "A", "B", "C"], [-1, 0, 0, 1]
    offsets = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0.0]])
    ch = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + \
         [("Zrotation", "Xrotation", "Yrotation")] * 3
    motion = np.arange(15, dtype=float)[None] * np.array([1, -1])[:, None]
    back = read_bvh(write_bvh(tmp_path / "t.bvh", names, parents, offsets, ch, motion, 1 / 30))
    assert back.names == ("R", "A", "C", "B")
    np.testing.assert_allclose(back.motion[:, 6:9], motion[:, 6:9])    # A
    np.testing.assert_allclose(back.motion[:, 9:12], motion[:, 12:15])  # C
    np.testing.assert_allclose(back.motion[:, 12:15], motion[:, 9:12])  # B
    with pytest.raises(ValueError):
        write_bvh(tmp_path / "u.bvh", names, parents, offsets, ch, motion[:, :-1], 1 / 30)


# --- the shared CMU clips -----------------------------------------------------------------

@pytest.fixture(scope="module")
def clips():
    if not CMU.is_dir():
        pytest.skip(f"shared CMU clips not found at {CMU}")
    out, times = {}, {}
    for name in CLIPS:
        t = time.perf_counter()
        out[name] = read_bvh(CMU / f"{name}.bvh")
        times[name] = time.perf_counter() - t
    print("parse times (ms):", {k: round(v * 1000, 1) for k, v in times.items()})
    return out


@needs_cmu
@pytest.mark.shared_data
def test_all_clips_parse_with_the_indexed_frame_counts(clips):
    for name, frames in CLIPS.items():
        m = clips[name]
        assert m.n_frames == frames, name
        assert m.n_joints == 31 and m.n_channels == 96 and sum(e is not None for e in m.end_sites) == 7
        assert m.fps == pytest.approx(120.0, rel=1e-4)
        G, P = m.world()
        assert np.all(np.isfinite(P)) and P.shape == (frames, 31, 3)
        assert 14 < P[:, 0, 1].max() < 25           # hips stand 16-18 CMU units above the floor


def _walk_speed(r) -> float:
    """Fastest horizontal root speed (m/s) over one-second windows."""
    w = int(round(r.fps))
    xy = r.poses[:, :2]
    return float(np.max(np.linalg.norm(xy[w:] - xy[:-w], axis=1)))


def _check_retarget(model, r, n_frames):
    assert len(r.poses) == n_frames and r.poses.shape[1] == model.dofs.size
    assert len(r.matched) == model.n_bones and not r.unmatched_bvh and not r.unmatched_model
    angles = r.poses[:, 3:]
    assert np.all(angles >= model.dofs.lower - 1e-9) and np.all(angles <= model.dofs.upper + 1e-9)
    e = r.joint_error_mm
    assert np.median(e) < 10.0 and np.percentile(e, 95) < 25.0, (np.median(e), np.percentile(e, 95))
    # standing height kept: the hips move up or down by at most a few cm at the median
    assert abs(np.median(r.poses[:, 2])) < 0.15


@needs_cmu
@pytest.mark.shared_data
def test_retarget_walk_3dsmax_names(model, clips):
    r = retarget(clips["131_01"], model)
    assert r.convention == "3dsmax" and not r.skipped_tpose and r.frame_index[0] == 0
    assert r.matched["LeftArm"] == "LeftShoulder" and r.matched["LeftShoulder"] == "LeftCollar"
    assert r.matched["Spine1"] == "Chest2" and r.matched["LeftHandFinger1"] == "LFingers"
    assert 0.04 < r.scale < 0.07                          # CMU units are ~5.6 cm
    _check_retarget(model, r, 994)
    assert 0.5 < _walk_speed(r) < 2.5
    # the walk goes forwards: -Y in the model frame (the person faces -Y), +Z in the BVH
    d = r.poses[-1, :2] - r.poses[0, :2]
    assert d[1] < -1.5 and abs(d[0]) < 0.5 * abs(d[1])


@needs_cmu
@pytest.mark.shared_data
def test_retarget_run_motionbuilder_names(model, clips):
    r = retarget(clips["09_01"], model)
    assert r.convention == "cmu_mb" and r.skipped_tpose and r.frame_index[0] == 1
    assert r.matched["LeftHandFinger1"] == "LeftHandIndex1" and r.matched["LeftShoulder"] == "LeftShoulder"
    _check_retarget(model, r, 148)
    speed = np.linalg.norm(r.poses[-1, :2] - r.poses[0, :2]) * r.fps / (len(r.poses) - 1)
    assert 2.5 < speed < 6.0                               # running
    # it runs the way it faces: the root's yaw is near zero and the run goes along -Y
    assert np.all(np.abs(np.degrees(r.poses[:, 3])) < 30)
    assert r.poses[-1, 1] - r.poses[0, 1] < -3.0
    # an explicit frame list keeps the T-pose if asked for
    r0 = retarget(clips["09_01"], model, frames=[0, 1, 2], iterations=0)
    assert r0.frame_index.tolist() == [0, 1, 2] and not r0.skipped_tpose


def test_unknown_skeleton_is_refused(tmp_path, model):
    path = _write(tmp_path, SMALL)
    with pytest.raises(InputError, match="only 1 of the body model's 31 bones") as e:
        retarget(read_bvh(path), model)
    assert e.value.path == str(path)


# --- our own track.bvh --------------------------------------------------------------------

def test_our_poses_round_trip_through_bvh(tmp_path, model, rng):
    shape = rng.normal(0, 1, model.n_components) * np.sqrt(model.variances)
    poses = np.stack([random_pose(model, rng) for _ in range(12)])
    m = pose_to_bvh_motion(model, shape, poses, fps=30.0)
    assert m.names == model.bone_names and len(m.channels[0]) == 6
    path = write_motion(tmp_path / "track.bvh", m)
    back = read_bvh(path)
    assert back.names == model.bone_names and back.n_frames == 12
    _, P = back.world()
    floor = model.rest_vertices(shape)[:, 2].min()
    ours = P / 100.0 @ BVH_AXES.T + [0.0, 0.0, floor]          # centimetres, Y up -> our frame
    want = np.stack([model.posed_joints(shape, p) for p in poses])
    assert np.abs(ours - want).max() < 1e-3
    # in our rest pose the person stands on the BVH floor (y = 0): the lowest joints, the toes,
    # a few centimetres above it
    _, P0 = pose_to_bvh_motion(model, shape, model.zero_pose(), fps=30.0).world()
    assert 0.0 < P0[0, :, 1].min() < 10.0
    # and retargeting that file recovers our joints
    r = retarget(back, model, shape)
    assert r.convention == "cmu_mb" and not r.skipped_tpose and r.scale == pytest.approx(0.01, rel=1e-6)
    got = np.stack([model.posed_joints(shape, p) for p in r.poses])
    assert np.abs(got - want).max() < 5e-3
    assert r.joint_error_mm.max() < 5.0
