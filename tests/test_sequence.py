"""Depth sequences: a rendered synthetic sequence and its ground truth read back, the BVH path of
`synth-sequence` (a round trip through our own BVH writer), and every kind of bad recording."""
from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from core.io.camera import Camera, transform
from core.io.depth import write_depth_png
from core.errors import InputError
from core.synth.sequence import parse_size, place_motion, render_sequence, resample_indices, resample_poses, synth_sequence_command
from core.io.sequence import Sequence, frame_numbers, read_sequence, read_truth

CAM = Camera.preset("kinect1", 320, 240)
SMALL = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)


def _bent_arm_motion(model, n=6):
    """Poses from rest to bent elbows and a raised right arm, the root sliding 10 cm to +X."""
    from core.body.poses import bend, turn

    end = model.zero_pose()
    bend(model, end, "LeftForeArm", 60.0)
    bend(model, end, "RightForeArm", 45.0)
    turn(model, end, "RightArm", [1.0, 0.0, 0.0], -30.0)
    w = np.linspace(0.0, 1.0, n)[:, None]
    poses = w * end
    poses[:, 0] = np.linspace(0.0, 0.10, n)
    return poses


@pytest.fixture(scope="module")
def rendered(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("seq")
    poses = _bent_arm_motion(model)
    summary = render_sequence(model, model.mean, poses, CAM, out, fps=30, distance=3.0, noise="none",
                              seed=0, provenance={"source": "mean body"})
    return out, poses, summary


# --- a rendered sequence --------------------------------------------------------------------

def test_render_sequence_writes_frames_and_truth(rendered, model):
    out, poses, summary = rendered
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"frame_{i:05d}.png" for i in range(6)] + ["intrinsics.json", "timestamps.txt",
                                                                 "truth.json"]
    assert summary["frames"] == 6 and summary["render_fps"] > 0
    assert summary["frames_body_missing"] == 0 and summary["frames_body_at_border"] == 0
    truth = read_truth(out)
    assert truth["format"] == "scan_to_rig.sequence_truth" and truth["version"] == 1
    assert truth["fps"] == 30 and truth["bone_names"] == list(model.bone_names)
    assert truth["body"] == {"source": "mean body"}
    assert truth["poses"].shape == (6, model.dofs.size) and truth["joints"].shape == (6, model.n_bones, 3)
    # the motion is kept as given (the rest pose already stands on the floor): 10 cm along x
    assert np.allclose(truth["poses"][:, 3:], poses[:, 3:])
    assert truth["poses"][-1, 0] - truth["poses"][0, 0] == pytest.approx(0.10)
    assert abs(truth["vertical_shift_m"]) < 1e-9
    # joints in the camera frame are the posed heads carried by camera_from_model
    T = truth["camera_from_model"]
    heads = model.posed_joints(None, truth["poses"][3])
    assert np.allclose(truth["joints"][3], transform(T, heads), atol=1e-5)


def test_first_frame_stands_on_the_floor_and_jumps_are_kept(model, tmp_path):
    poses = np.repeat(model.zero_pose()[None], 3, axis=0)
    poses[:, 2] = [0.3, 0.5, 0.3]                     # starts 30 cm in the air, then jumps 20 cm
    render_sequence(model, model.mean, poses, SMALL, tmp_path, noise="none", floor=False)
    truth = read_truth(tmp_path)
    assert truth["vertical_shift_m"] == pytest.approx(-0.3)
    assert np.allclose(truth["poses"][:, 2], [0.0, 0.2, 0.0])
    low = model.pose_mesh(model.mean, truth["poses"][0]).vertices[:, 2].min()
    assert low == pytest.approx(truth["floor_z_model"])


def test_joints_reproject_onto_the_body(rendered, model):
    from core.synth.raster import render_depth

    out, _, _ = rendered
    truth = read_truth(out)
    T = truth["camera_from_model"]
    core = [model.bone_index(b) for b in ("Hips", "LowerBack", "Spine1", "Neck", "Head", "LeftUpLeg",
                                          "RightUpLeg", "LeftLeg", "RightLeg", "LeftArm", "RightArm")]
    for i in (0, 5):
        body = transform(T, model.pose_mesh(model.mean, truth["poses"][i]).vertices)
        depth, face = render_depth(body, model.triangles, CAM)
        uv = np.rint(CAM.project(truth["joints"][i])).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < CAM.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CAM.height)
        assert inside.all()
        hit = face[uv[:, 1], uv[:, 0]] >= 0
        assert hit[core].all() and hit.mean() > 0.8
        z = depth[uv[:, 1], uv[:, 0]]
        zj = truth["joints"][i][:, 2]
        # the visible surface lies in front of the joint, by less than a body's depth
        assert np.all((z[core] < zj[core] + 0.02) & (z[core] > zj[core] - 0.3))


def test_read_sequence_reads_the_render_back(rendered, model):
    from core.synth.raster import render_depth
    from core.synth.pair import scene_meshes

    out, _, _ = rendered
    seq = read_sequence(out)
    assert isinstance(seq, Sequence) and len(seq) == 6 and seq.n_frames == 6
    assert seq.fps == pytest.approx(30.0, rel=1e-6) and seq.notes == []
    assert seq.camera == CAM and list(seq.numbers) == list(range(6))
    assert np.allclose(seq.timestamps, np.arange(6) / 30.0)
    truth = read_truth(out)
    T = truth["camera_from_model"]
    floor = scene_meshes(truth["floor_z_model"], truth["distance_m"])[0]
    for i in (0, 3, 5):
        body = model.pose_mesh(model.mean, truth["poses"][i]).vertices
        scene = transform(T, np.concatenate([body, floor[1]]))
        tris = np.concatenate([model.triangles, floor[2] + model.n_vertices])
        expect, _ = render_depth(scene, tris, CAM)
        got = seq.frame(i)
        assert got.shape == (CAM.height, CAM.width)
        assert np.array_equal(got > 0, expect > 0)
        assert np.abs(got - expect).max() <= 0.001
    assert np.array_equal(seq.frame(-1), seq.frame(5))
    with pytest.raises(IndexError):
        seq.frame(6)
    assert [i for i, _, _ in seq.iter_frames(4)] == [4, 5]


def test_noisy_render_is_reproducible_and_cancel_leaves_no_truth(model, tmp_path):
    poses = _bent_arm_motion(model, 3)
    a, b = tmp_path / "a", tmp_path / "b"
    render_sequence(model, model.mean, poses, SMALL, a, noise="kinect1", seed=5)
    render_sequence(model, model.mean, poses, SMALL, b, noise="kinect1", seed=5)
    sa, sb = read_sequence(a), read_sequence(b)
    assert all(np.array_equal(sa.frame(i), sb.frame(i)) for i in range(3))

    calls = []

    def cancel(frac, msg):
        calls.append(frac)
        return frac > 0.5

    with pytest.raises(KeyboardInterrupt):
        render_sequence(model, model.mean, poses, SMALL, a, noise="none", progress=cancel)
    assert not (a / "truth.json").exists() and not (a / "timestamps.txt").exists()
    assert calls[0] == 0.0
    # a shorter run over an old, longer one leaves only its own frames
    render_sequence(model, model.mean, poses[:2], SMALL, b, noise="none")
    assert sorted(p.name for p in b.glob("frame_*.png")) == ["frame_00000.png", "frame_00001.png"]
    assert len(read_sequence(b)) == 2


def test_render_sequence_rejects_bad_arguments(model, tmp_path):
    poses = _bent_arm_motion(model, 2)
    with pytest.raises(InputError, match="poses have shape"):
        render_sequence(model, model.mean, poses[:, :10], SMALL, tmp_path)
    with pytest.raises(InputError, match="noise"):
        render_sequence(model, model.mean, poses, SMALL, tmp_path, noise="kinect9")
    with pytest.raises(InputError, match="distance"):
        render_sequence(model, model.mean, poses, SMALL, tmp_path, distance=0.1)


# --- motion: resampling, placing, synth-sequence ------------------------------------------------

def test_resampling_picks_nearest_frames_and_interpolates_the_root():
    pos, near = resample_indices(121, 120.0, 30.0)
    assert len(pos) == 31 and np.array_equal(near, np.arange(0, 121, 4))
    pos, near = resample_indices(10, 30.0, 25.0)             # 0, 1.2, 2.4, ... source frames
    assert np.allclose(pos, np.arange(8) * 1.2) and list(near) == [0, 1, 2, 4, 5, 6, 7, 8]
    assert len(resample_indices(1000, 120.0, 30.0, max_frames=7)[0]) == 7
    src = np.zeros((10, 5))
    src[:, 0] = np.arange(10) * 0.1
    src[:, 4] = np.arange(10)
    out = resample_poses(src, 30.0, 25.0)
    assert np.allclose(out[:, 0], np.arange(8) * 0.12)       # translation: linear
    assert list(out[:, 4]) == [0, 1, 2, 4, 5, 6, 7, 8]        # angles: nearest frame


def test_place_motion_faces_the_camera_and_starts_at_the_origin(model):
    from core.body.poses import turned_pose, yaw_index

    poses = np.repeat(turned_pose(model, math.radians(70.0))[None], 4, axis=0)
    poses[:, :2] = [0.8, -0.4]
    forward = np.array([math.sin(math.radians(70.0)), -math.cos(math.radians(70.0))])   # its facing
    poses[:, :2] += np.arange(4)[:, None] * 0.2 * forward        # walking forward
    poses[:, 2] = [0.0, 0.05, 0.1, 0.0]
    placed, yaw = place_motion(model, model.mean, poses)
    assert math.degrees(yaw) == pytest.approx(70.0)
    assert np.allclose(placed[:, yaw_index(model)], 0.0, atol=1e-9)
    assert np.allclose(placed[0, :2], 0.0)
    assert np.allclose(placed[:, 1], -0.2 * np.arange(4)) and np.allclose(placed[:, 0], 0.0, atol=1e-9)
    assert np.allclose(placed[:, 2], poses[:, 2])
    side, _ = place_motion(model, model.mean, poses, turn=90.0)
    assert np.allclose(side[:, 0], 0.2 * np.arange(4)) and np.allclose(side[:, 1], 0.0, atol=1e-9)


def test_synth_sequence_from_poses_on_a_heldout_body(model, sampler, tmp_path):
    poses = _bent_arm_motion(model, 9)                           # 9 frames at 60 fps -> 5 at 30
    summary = synth_sequence_command(poses=poses, poses_fps=60, shape_seed=2, fps=30, noise="none",
                                     width=160, out_dir=tmp_path, model=model, sampler=sampler)
    assert summary["frames"] == 5 and summary["size"] == [160, 120]
    truth = read_truth(tmp_path)
    assert truth["body"]["key"] == 2 and truth["body"]["source"] == "makehuman.BodySampler.heldout"
    assert np.allclose(truth["poses"][:, 3:], poses[::2, 3:])
    seq = read_sequence(tmp_path)
    assert len(seq) == 5 and seq.camera.width == 160


@pytest.mark.parametrize("fps", [30, 25])
def test_synth_sequence_from_bvh_round_trip(model, tmp_path, fps):
    """Our poses written as a 120 fps BVH and read back by synth-sequence: at 30 fps the frames
    are every fourth pose, turned to face the camera and moved to the origin; at 25 fps the root
    translation is interpolated between the nearest BVH frames."""
    pytest.importorskip("core.body.retarget")
    from core.io.bvh import write_motion
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person
    from core.body.poses import turned_pose
    from core.body.retarget import pose_to_bvh_motion
    from core.body.poses import named_pose

    n = 13
    walk = named_pose(model, "walk")
    w = np.linspace(0.0, 1.0, n)[:, None]
    poses = turned_pose(model, math.radians(-40.0)) + w * np.where(np.arange(model.dofs.size) < 6, 0.0, walk)
    poses[:, :2] = [0.5, 0.3]
    poses[:, 0] += np.linspace(0.0, 0.3, n)
    bvh = write_motion(tmp_path / "m.bvh", pose_to_bvh_motion(model, None, poses, fps=120))
    write_person(tmp_path / "p", model, DEFAULT_MODEL, np.zeros(model.n_components), {}, {}, {})
    summary = synth_sequence_command(bvh=bvh, person=tmp_path / "p" / "person.json", fps=fps,
                                     noise="none", width=160, out_dir=tmp_path / "out", model=model)
    assert summary["motion"]["skipped_tpose"] is False
    assert summary["motion"]["yaw_removed_deg"] == pytest.approx(-40.0, abs=0.5)
    truth = read_truth(tmp_path / "out")
    assert truth["body"]["motion"]["bvh_frame_index"] == ([0, 4, 8, 12] if fps == 30 else [0, 5, 10])
    assert summary["frames"] == len(truth["frames"]) == (4 if fps == 30 else 3)
    expect, _ = place_motion(model, model.mean, resample_poses(poses, 120.0, fps))
    got_j = np.array([model.posed_joints(None, p) for p in truth["poses"]])
    exp_j = np.array([model.posed_joints(None, p) for p in expect])
    d = got_j - exp_j
    assert np.abs(d[..., :2]).max() < 1e-3                         # horizontally the same motion
    assert np.abs(d[..., 2] - d[0, 0, 2]).max() < 1e-3             # heights up to one shift
    assert np.allclose(truth["poses"][0, :2], 0.0, atol=1e-9)


def test_synth_sequence_argument_errors(model, tmp_path):
    assert parse_size("320x240") == (320, 240) and parse_size(" 160 X 120 ") == (160, 120)
    with pytest.raises(InputError, match="WIDTHxHEIGHT"):
        parse_size("320")
    with pytest.raises(InputError, match="exactly one motion"):
        synth_sequence_command(out_dir=tmp_path, model=model)
    with pytest.raises(InputError, match="not both"):
        synth_sequence_command(poses=np.zeros((1, model.dofs.size)), shape_seed=1, person="p.json",
                               out_dir=tmp_path, model=model)
    with pytest.raises(InputError, match="poses must be"):
        synth_sequence_command(poses=np.zeros((2, 5)), shape_seed=0, out_dir=tmp_path, model=model,
                               sampler=_FakeSampler(model))
    with pytest.raises(InputError, match="BVH file not found"):
        synth_sequence_command(bvh=tmp_path / "nope.bvh", person=None, shape_seed=0, out_dir=tmp_path,
                               model=model, sampler=_FakeSampler(model))


class _FakeSampler:
    param_names = ("x",)

    def __init__(self, model):
        self.model = model

    def heldout(self, key):
        return np.zeros(1), self.model.mean


# --- reading: the good cases --------------------------------------------------------------------

def _frame(value=2.0, cam=SMALL):
    d = np.full((cam.height, cam.width), value)
    d[0, 0] = 0.0
    return d


def _folder(path, n=6, names=None, cam=SMALL, intrinsics=True, timestamps=None):
    path.mkdir(parents=True, exist_ok=True)
    names = names or [f"frame_{i:04d}.png" for i in range(n)]
    for i, name in enumerate(names):
        write_depth_png(path / name, _frame(1.0 + 0.1 * i, cam))
    if intrinsics:
        (path / "intrinsics.json").write_text(cam.to_json())
    if timestamps is not None:
        (path / "timestamps.txt").write_text(timestamps)
    return path


def test_folder_without_timestamps_assumes_30_fps(tmp_path):
    seq = read_sequence(_folder(tmp_path / "s"))
    assert len(seq) == 6 and seq.fps == 30.0 and any("30 fps assumed" in n for n in seq.notes)
    assert seq.frame(2)[5, 5] == pytest.approx(1.2) and seq.frame(2)[0, 0] == 0.0
    assert seq.frames[0].name == "frame_0000.png"


def test_natural_sort_and_timestamps(tmp_path):
    names = [f"depth_{i}.png" for i in (10, 2, 1, 3, 4, 5, 6, 7, 8, 9)]
    folder = _folder(tmp_path / "s", names=names,
                     timestamps="# seconds\n" + "\n".join(f"{100 + i / 15:.4f}" for i in range(10)) + "\n\n")
    seq = read_sequence(folder)
    assert [p.name for p in seq.frames][:3] == ["depth_1.png", "depth_2.png", "depth_3.png"]
    assert seq.frames[-1].name == "depth_10.png" and list(seq.numbers) == list(range(1, 11))
    assert seq.fps == pytest.approx(15.0, rel=1e-3) and seq.timestamps[0] == pytest.approx(100.0)
    assert seq.frame(1)[3, 3] == pytest.approx(1.1)                # depth_2.png was written second


def test_numbering_in_steps_decimal_names_camera_override_and_empty_frames(tmp_path):
    seq = read_sequence(_folder(tmp_path / "a", names=[f"f{i:03d}.png" for i in (0, 2, 4, 6)]))
    assert len(seq) == 4 and any("steps of 2" in n for n in seq.notes)
    tum = _folder(tmp_path / "b", names=["1305031102.175304.png", "1305031102.211214.png",
                                         "1305031102.243211.png"])
    seq = read_sequence(tum)
    assert np.allclose(seq.timestamps - seq.timestamps[0], [0.0, 0.03591, 0.067907])
    cam = Camera(32, 24, 40.0, 40.0, 15.5, 11.5)
    c = _folder(tmp_path / "c", n=2, intrinsics=False)
    seq = read_sequence(c, camera=cam)
    assert seq.camera == cam
    write_depth_png(c / "frame_0001.png", np.zeros((24, 32)))       # a frame with no reading
    assert not read_sequence(c, camera=cam).frame(1).any()


def test_npz_stacks(tmp_path):
    depth = np.stack([(_frame(1.5 + 0.1 * i) * 1000).astype(np.uint16) for i in range(4)])
    p = tmp_path / "stack.npz"
    np.savez(p, depth=depth, timestamps=np.arange(4) / 15.0, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    seq = read_sequence(p)
    assert seq.frames is None and len(seq) == 4 and seq.fps == pytest.approx(15.0)
    assert isinstance(seq._stack, np.memmap)                        # uncompressed: read lazily
    assert seq.frame(2)[4, 4] == pytest.approx(1.7) and seq.camera.width == 32
    # compressed, float metres, intrinsics.json beside it, no timestamps
    q = tmp_path / "metres.npz"
    np.savez_compressed(q, depth=depth.astype(np.float32) / 1000.0)
    (tmp_path / "intrinsics.json").write_text(SMALL.to_json())
    seq = read_sequence(q)
    assert seq.fps == 30.0 and seq.frame(3)[4, 4] == pytest.approx(1.8, abs=1e-6)
    assert any("compressed" in n for n in seq.notes) and any("30 fps" in n for n in seq.notes)


# --- reading: every bad case names the file -------------------------------------------------------

def _raises(path, match, **kw):
    with pytest.raises(InputError, match=match) as e:
        read_sequence(path, **kw)
    return e.value


def test_empty_or_missing_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    e = _raises(tmp_path / "empty", "no PNG depth frames")
    assert e.path == str(tmp_path / "empty")
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "notes.txt").write_text("x")
    assert "notes.txt" in str(_raises(tmp_path / "text", "no PNG depth frames"))
    _raises(tmp_path / "nowhere", "not found")
    (tmp_path / "clip.mp4").write_bytes(b"x")
    _raises(tmp_path / "clip.mp4", "not a depth sequence")


def test_missing_frame_is_reported(tmp_path):
    folder = _folder(tmp_path / "s")
    (folder / "frame_0003.png").unlink()
    e = _raises(folder, r"1 missing frame in the sequence: number 3 \(between frame_0002.png and frame_0004.png\)")
    assert e.path == str(folder / "frame_0004.png")
    (folder / "frame_0004.png").unlink()
    _raises(folder, "2 missing frames.*number 3-4")


def test_duplicated_frame_is_reported(tmp_path):
    folder = _folder(tmp_path / "s", n=8)
    shutil.copy(folder / "frame_0007.png", folder / "frame_07.png")
    e = _raises(folder, "duplicated frame: frame_0007.png and frame_07.png both have number 7")
    assert "frame_07.png" in e.path


def test_mixed_names_and_names_without_numbers(tmp_path):
    folder = _folder(tmp_path / "s", n=3)
    shutil.copy(folder / "frame_0001.png", folder / "mask_0001.png")
    _raises(folder, "more than one name pattern: frame_#.png")
    (folder / "mask_0001.png").unlink()
    shutil.copy(folder / "frame_0001.png", folder / "preview.png")
    e = _raises(folder, "no frame number")
    assert e.path.endswith("preview.png")


def test_bad_timestamps(tmp_path):
    folder = _folder(tmp_path / "s", n=4)
    ts = folder / "timestamps.txt"
    cases = {
        "0\n0.033\n0.066\n": "has 3 times but the sequence has 4 frames",
        "0\n0.033\n0.033\n0.1\n": "line 2 and line 3 have the same time",
        "0\n0.066\n0.033\n0.1\n": "times must increase, but line 3",
        "0\n0.033\nabc\n0.1\n": "line 3: 'abc' is not a time",
        "0\n33\n66\n100\n": "milliseconds",
        "0\nnan\n1\n2\n": "not finite",
    }
    for text, match in cases.items():
        ts.write_text(text)
        e = _raises(folder, match)
        assert e.path == str(ts)


def test_frames_of_different_sizes_and_wrong_intrinsics(tmp_path):
    folder = _folder(tmp_path / "s", n=5)
    write_depth_png(folder / "frame_0002.png", np.full((12, 16), 1.0))
    e = _raises(folder, r"frame is 16x12 but the other frames \(e.g. frame_0000.png\) are 32x24")
    assert e.path == str(folder / "frame_0002.png")
    folder = _folder(tmp_path / "t", n=3)
    (folder / "intrinsics.json").write_text(Camera(64, 48, 60.0, 60.0, 31.5, 23.5).to_json())
    e = _raises(folder, "frames are 32x24 but the intrinsics .*intrinsics.json.* are 64x48")
    assert e.path == str(folder / "frame_0000.png")
    _raises(folder, "the given camera", camera=Camera.preset("kinect1"))
    (folder / "intrinsics.json").unlink()
    e = _raises(folder, "intrinsics file not found")
    assert e.path == str(folder / "intrinsics.json")
    (folder / "intrinsics.json").write_text('{"width": 32}')
    _raises(folder, "bad intrinsics")


def test_corrupt_frames(tmp_path):
    from PIL import Image

    folder = _folder(tmp_path / "s", n=4)
    good = (folder / "frame_0001.png").read_bytes()
    (folder / "frame_0001.png").write_bytes(good[: len(good) // 2])          # cut short
    e = _raises(folder, "truncated PNG")
    assert e.path == str(folder / "frame_0001.png")
    (folder / "frame_0001.png").write_bytes(b"this is not an image")
    e = _raises(folder, "not a PNG file")
    assert e.path == str(folder / "frame_0001.png")
    Image.fromarray(np.full((24, 32), 9, np.uint8)).save(folder / "frame_0001.png")
    e = _raises(folder, "8-bit grey PNG, not a depth frame")
    assert e.path == str(folder / "frame_0001.png")
    # header and end intact, the image data damaged: found when the frame is decoded
    bad = bytearray(good)
    start = bad.index(b"IDAT") + 8
    bad[start:start + 40] = b"\x00" * 40
    (folder / "frame_0001.png").write_bytes(bytes(bad))
    seq = read_sequence(folder)
    seq.frame(0)
    with pytest.raises(InputError, match="corrupt PNG") as e:
        seq.frame(1)
    assert e.value.path == str(folder / "frame_0001.png")


def test_bad_npz_stacks(tmp_path):
    depth = np.stack([(_frame(1.5) * 1000).astype(np.uint16)] * 3)
    fields = dict(fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    cases = [
        (dict(depth=depth[0], **fields), "'depth' must be a number array"),
        (dict(frames=depth, **fields), "needs 'depth'"),
        (dict(depth=depth), "no intrinsics"),
        (dict(depth=depth, fx=30.0, fy=30.0), r"not \['cx', 'cy'\]"),
        (dict(depth=depth, timestamps=np.arange(2.0), **fields), "'timestamps' must be 3 numbers"),
        (dict(depth=depth, timestamps=np.array([0.0, 0.1, 0.05]), **fields), r"timestamps\[2\]"),
        (dict(depth=depth, timestamps=np.array([0.0, 0.1, 0.1]), **fields), "the same time"),
        (dict(depth=depth, fx=30.0, fy=30.0, cx=99.0, cy=11.5), "bad intrinsics in the stack"),
        (dict(depth=depth[:0], **fields), "no frames"),
    ]
    for k, (arrays, match) in enumerate(cases):
        p = tmp_path / f"bad{k}.npz"
        np.savez(p, **arrays)
        e = _raises(p, match)
        assert e.path == str(p), match
    p = tmp_path / "sub" / "stack.npz"
    p.parent.mkdir()
    np.savez(p, depth=depth)
    (p.parent / "intrinsics.json").write_text(Camera(64, 48, 60.0, 60.0, 31.5, 23.5).to_json())
    _raises(p, "frames are 32x24 but the intrinsics")
    (tmp_path / "fake.npz").write_text("not a zip")
    _raises(tmp_path / "fake.npz", "not an .npz file")
    # a frame with implausible units is reported with the stack and the frame number
    p = tmp_path / "units.npz"
    np.savez(p, depth=np.full((2, 24, 32), 1500.0), **fields)      # millimetres stored as floats
    with pytest.raises(InputError, match="wrong units") as e:
        read_sequence(p).frame(1)
    assert "units.npz (frame 1)" in str(e.value)


def test_frame_numbers_helper(tmp_path):
    nums, pattern = frame_numbers(["a_1_x.png", "a_10_x.png", "a_02_x.PNG"], tmp_path)
    assert list(nums) == [1, 10, 2] and pattern == "a_#_x.png"
