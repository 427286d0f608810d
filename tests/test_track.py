"""Tracker parts that work today: the pose database, geodesic extrema of a depth frame, and the
frame-to-frame pose tracking on a slow synthetic motion. (The tracker is work in progress: see
the README's status.)"""
from __future__ import annotations

import numpy as np
import pytest

from core.camera import Camera, transform
from core.depthio import normals_from_depth
from core.errors import InputError
from core.features import geodesic_extrema
from core.posedb import (PERMUTATIONS, build_posedb, default_poses, end_effectors, load_posedb, pose_feature,
                         save_posedb)
from core.segment import segment_person
from core.synth import named_pose, synthesize
from core.track import Tracker

CAM = Camera.preset("kinect1").resized(320, 240)


@pytest.fixture(scope="module")
def body(model, sampler):
    _, verts = sampler.heldout(3)
    rest = verts[: model.n_vertices]
    return rest, model.project(rest)


def _frame(model, rest, pose, seed=0):
    out = synthesize(model, rest, pose, None, CAM, 2.8, 1.0, "kinect1", np.random.default_rng(seed))
    view = out["views"]["front"]
    depth = view["depth"]
    points, valid = CAM.unproject(depth), depth > 0
    return view, segment_person(points, valid, CAM, normals=normals_from_depth(points, valid))


def test_posedb_finds_its_own_entries_under_any_labelling(model, tmp_path):
    db = build_posedb(model, default_poses(model, 200, seed=3), {"source": "test"})
    assert 50 < len(db) <= 200
    rng = np.random.default_rng(0)
    for i in rng.choice(len(db), 5, replace=False):
        shuffled = db.features[i][PERMUTATIONS[rng.integers(120)]]
        idx, dist = db.query(shuffled, k=2)
        assert idx[0] == i and dist[0] < 1e-9
    path = save_posedb(db, model, tmp_path / "db.npz")
    again = load_posedb(path, model)
    assert np.allclose(again.poses, db.poses, atol=1e-6) and again.provenance["source"] == "test"
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        load_posedb(tmp_path / "bad.npz")


def test_pose_feature_ignores_heading_and_position(model):
    pose = named_pose(model, "walk")
    moved = pose.copy()
    moved[:3] += (0.5, -1.0, 0.1)
    from core.personalize import yaw_index

    moved[yaw_index(model)] += 1.3
    assert np.allclose(pose_feature(model, None, pose), pose_feature(model, None, moved), atol=1e-9)


def test_geodesic_extrema_find_head_hands_and_feet(model, body):
    rest, shape = body
    view, seg = _frame(model, rest, named_pose(model, "scan"))
    ext = geodesic_extrema(seg.points, seg.pixels)
    effectors = transform(view["camera_from_model"], end_effectors(model, shape, view["pose"]))
    d = np.linalg.norm(ext[:, None] - effectors[None], axis=2)
    # every end effector has an extremum near it (head top, finger tips and toes are rounded ends)
    assert np.all(d.min(axis=0) < 0.08), np.round(d.min(axis=0) * 1000)


def test_tracker_follows_a_slow_motion(model, body):
    """From the scan pose a quarter of the way into a stride over 6 frames: joints within 40 mm
    on average in every frame."""
    rest, shape = body
    a, b = named_pose(model, "scan"), named_pose(model, "walk")
    tracker = Tracker(model, shape, CAM, None)
    errors = []
    for i, w in enumerate(np.linspace(0.0, 0.25, 6)):
        view, seg = _frame(model, rest, (1 - w) * a + w * b, seed=i)
        frame = tracker.step(i, i / 30, seg)
        errors.append(1000 * np.linalg.norm(frame.joints - view["joints"], axis=1).mean())
    print("tracked joint error per frame (mm):", np.round(errors, 1))
    assert max(errors) < 40.0


def test_track_command_writes_track_json_and_bvh(model, sampler, tmp_path):
    """synth-sequence (a CMU walk, 12 frames, 320x240) -> track -> track.json and track.bvh that
    other tools can read; the joints settle near the truth after the first frames."""
    import json
    import subprocess
    import sys

    from core.bvh import read_bvh
    from core.model import DEFAULT_MODEL
    from core.person import write_person
    from support import REPO, SHARED_DATA

    clip = SHARED_DATA / "cmu" / "131_01.bvh"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared data folder is not beside the repo)")
    seq = tmp_path / "seq"
    r = subprocess.run([sys.executable, "-m", "core", "synth-sequence", "--bvh", str(clip), "--shape-seed", "4",
                        "--size", "320x240", "--frames", "12", "--out", str(seq)], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    _, verts = sampler.heldout(4)
    shape = model.project(verts[: model.n_vertices])
    write_person(tmp_path / "person", model, DEFAULT_MODEL, shape, {}, {}, {})
    out = tmp_path / "track"
    r = subprocess.run([sys.executable, "-m", "core", "track", "--sequence", str(seq), "--person",
                        str(tmp_path / "person" / "person.json"), "--out", str(out)], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    track = json.loads((out / "track.json").read_text())
    truth = json.loads((seq / "truth.json").read_text())
    assert track["format"] == "scan_to_rig.track" and len(track["frames"]) == 12
    names = track["bone_names"]
    errors = [1000 * np.linalg.norm(np.array([f["joints"][n] for n in names])
                                    - np.array([truth["frames"][f["index"]]["joints"][n] for n in names]), axis=1).mean()
              for f in track["frames"]]
    print("track joint error per frame (mm):", np.round(errors))
    assert np.median(errors[4:]) < 60.0        # measured 36 mm: the tracker is work in progress
    motion = read_bvh(out / "track.bvh")
    assert motion.n_frames == 12 and set(names) <= set(motion.names)
