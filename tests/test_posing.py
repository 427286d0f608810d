"""addon/posing.py without Blender: the person's rest bones have exactly the model's DOF frames,
and the pose-bone channels, composed the way Blender composes them, give the core's transforms
and posed mesh."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.rig import bone_frame
from core.body.skinning import blend_transforms, skin_points
from repo_package import repo_module
from support import random_pose

posing = repo_module("addon.posing")


@pytest.fixture(scope="module")
def shape(model):
    rng = np.random.default_rng(3)
    return rng.normal(0, 1.5, model.n_components) * np.sqrt(model.variances)


def test_rest_bones_have_the_model_frames_at_the_person_joints(model, shape):
    rest = posing.rest_bones(model, shape)
    heads, tails = model.joints(shape)
    assert np.allclose(rest.heads, heads)
    # each bone keeps the person's length
    assert np.allclose(np.linalg.norm(rest.tails - rest.heads, axis=1), np.linalg.norm(tails - heads, axis=1))
    for b in range(model.n_bones):
        frame = bone_frame(rest.heads[b], rest.tails[b], rest.rolls[b])
        assert np.abs(frame - model.frames[b]).max() < 1e-6, model.bone_names[b]
    # the person's own bone directions differ from the mean body's, so the frames were not trivial
    own = (tails - heads) / np.linalg.norm(tails - heads, axis=1)[:, None]
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", own, model.frames[:, :, 1]), -1, 1))).max() > 0.5


def test_solve_roll_recovers_any_roll():
    rng = np.random.default_rng(5)
    for _ in range(30):
        head, tail, roll = rng.normal(size=3), rng.normal(size=3), rng.uniform(-np.pi, np.pi)
        frame = bone_frame(head, tail, roll)
        r = posing.solve_roll(head, tail, frame)
        assert np.allclose(bone_frame(head, tail, r), frame, atol=1e-12)


def test_quaternions_round_trip_and_stay_continuous():
    rng = np.random.default_rng(6)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = posing.quaternion_to_matrix(q)
    back = posing.matrix_to_quaternion(R)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)
    assert np.allclose(posing.quaternion_to_matrix(back), R, atol=1e-12)
    # a slow spin through 2 pi: the matrix -> quaternion branch flips sign, continuity undoes it
    angles = np.linspace(0, 2 * np.pi, 50)
    spin = np.stack([np.cos(angles / 2), 0 * angles, 0 * angles, np.sin(angles / 2)], 1)
    raw = posing.matrix_to_quaternion(posing.quaternion_to_matrix(spin))
    assert np.any(np.einsum("ij,ij->i", raw[1:], raw[:-1]) < 0)
    cont = posing.continuous_quaternions(raw)
    assert np.all(np.einsum("ij,ij->i", cont[1:], cont[:-1]) > 0)
    assert np.allclose(posing.quaternion_to_matrix(cont), posing.quaternion_to_matrix(spin), atol=1e-12)


def test_channels_composed_like_blender_give_the_core_transforms_and_mesh(model, shape):
    rng = np.random.default_rng(11)
    poses = np.stack([random_pose(model, rng, 0.7) for _ in range(4)])
    rest = posing.rest_bones(model, shape)
    ch = posing.pose_channels(model, poses)
    assert ch.location.shape == (4, 3) and ch.quaternion.shape == (4, 4)
    assert ch.euler.shape == (4, model.n_bones, 3)
    for f, pose in enumerate(poses):
        kin = model.kinematics(shape, pose)
        D = posing.deform_matrices(model, rest, ch, f)
        assert np.abs(D[:, :3, :3] - kin.R).max() < 1e-9
        assert np.abs(D[:, :3, 3] - kin.t).max() < 1e-9
        A, a = blend_transforms(model.weights, D[:, :3, :3], D[:, :3, 3])
        assert np.abs(skin_points(A, a, model.rest_vertices(shape)) - model.pose(shape, pose).vertices).max() < 1e-9


def test_single_pose_and_layout(model):
    pose = model.zero_pose()
    root = posing.root_index(model)
    pose[:3] = [0.1, -0.2, 0.9]
    elbow = int(np.flatnonzero(model.dofs.bone == model.bone_index("LeftForeArm"))[0])
    pose[3 + elbow] = 0.5
    ch = posing.pose_channels(model, pose)
    assert np.allclose(ch.quaternion[0], [1, 0, 0, 0])
    assert np.allclose(model.frames[root] @ ch.location[0], pose[:3])
    b, a = model.dofs.bone[elbow], model.dofs.axis[elbow]
    sign = np.sign(model.frames[b][:, a] @ model.dofs.axes[elbow])
    assert ch.euler[0, b, a] == pytest.approx(0.5 * sign)
    assert np.count_nonzero(ch.euler) == 1
    with pytest.raises(ValueError, match="parameters"):
        posing.pose_channels(model, pose[:-1])
