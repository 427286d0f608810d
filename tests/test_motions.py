"""The project's own motion (core.body.motions): within the joint limits, smooth, standing on the
floor, and a BVH round trip that `synth-sequence --bvh` renders back to the same joints."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.motions import DEFAULT_FPS, keyframes, project_motion, write_motion_bvh


@pytest.fixture(scope="module")
def motion(model):
    return project_motion(model)


def _world_rotation_steps(model, poses) -> np.ndarray:
    """Angle (F - 1, B) in degrees by which each bone's world rotation changes per frame."""
    R = np.stack([model.kinematics(None, p).R for p in poses])
    rel = np.einsum("fbji,fbjk->fbik", R[:-1], R[1:])
    cos = (np.trace(rel, axis1=2, axis2=3) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_motion_is_a_few_seconds_within_the_joint_limits(model, motion):
    times, keys = keyframes(model)
    assert 3.0 <= times[-1] <= 4.5
    assert motion.shape == (int(round(times[-1] * DEFAULT_FPS)) + 1, model.dofs.size)
    for poses in (keys, motion):
        assert np.all(poses[:, 3:] >= model.dofs.lower) and np.all(poses[:, 3:] <= model.dofs.upper)
    # it really moves: the right wrist rises above the base of the skull (the Head joint), a knee
    # comes up, the hips go down
    J = np.stack([model.posed_joints(None, p) for p in motion])
    b = model.bone_index
    assert (J[:, b("RightHand"), 2] - J[:, b("Head"), 2]).max() > 0.05
    assert (J[:, b("LeftLeg"), 2] - J[0, b("LeftLeg"), 2]).max() > 0.2
    assert J[0, b("Hips"), 2] - J[:, b("Hips"), 2].min() > 0.2
    # and it ends where it started
    assert np.abs(J[-1] - J[0]).max() < 1e-6


def test_motion_is_smooth_and_stands_on_the_floor(model, motion):
    J = np.stack([model.posed_joints(None, p) for p in motion])
    speed = np.linalg.norm(np.diff(J, axis=0), axis=2) * DEFAULT_FPS         # m/s
    accel = np.linalg.norm(np.diff(J, 2, axis=0), axis=2) * DEFAULT_FPS ** 2  # m/s^2
    assert speed.max() < 3.0                 # a waving hand, not a jump
    assert accel.max() < 30.0
    assert _world_rotation_steps(model, motion).max() < 15.0     # degrees per frame (450 deg/s)
    floor = model.mean[:, 2].min()
    lowest = np.array([model.pose(None, p).vertices[:, 2].min() for p in motion])
    assert np.abs(lowest - floor).max() < 1e-6


def test_motion_bvh_round_trip_and_render(model, motion, tmp_path):
    from core.io.bvh import read_bvh
    from core.io.camera import transform
    from core.body.model import DEFAULT_MODEL
    from core.body.person import write_person
    from core.body.retarget import retarget
    from core.synth.sequence import synth_sequence_command
    from core.io.sequence import read_truth

    path = write_motion_bvh(tmp_path / "motion.bvh", model, motion)
    back = read_bvh(path)
    assert back.n_frames == len(motion) and back.fps == pytest.approx(DEFAULT_FPS)
    r = retarget(back, model)
    want = np.stack([model.posed_joints(None, p) for p in motion])
    got = np.stack([model.posed_joints(None, p) for p in r.poses])
    assert np.abs(got - want).max() < 5e-3
    # synth-sequence --bvh renders it on a person: the true joints are ours, seen by the camera
    write_person(tmp_path / "p", model, DEFAULT_MODEL, np.zeros(model.n_components), {}, {}, {})
    summary = synth_sequence_command(bvh=path, person=tmp_path / "p" / "person.json", noise="none",
                                     width=80, frames=5, out_dir=tmp_path / "seq", model=model)
    assert summary["frames"] == 5 and summary["frames_body_missing"] == 0
    truth = read_truth(tmp_path / "seq")
    expect = np.stack([transform(truth["camera_from_model"], w) for w in want[:5]])
    assert np.abs(truth["joints"] - expect).max() < 5e-3
