"""Product-of-exponentials kinematics: rotations, spatial twists, and their derivatives."""
from __future__ import annotations

import numpy as np
import pytest

from core.body.kinematics import (
    DofSet,
    ancestors_matrix,
    forward_kinematics,
    joint_translation_jacobian,
    rodrigues,
)


def _chain(rng, B=5):
    parents = np.array([-1] + [int(rng.integers(0, b)) for b in range(1, B)])
    heads = rng.normal(size=(B, 3))
    frames = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(B)])
    frames *= np.sign(np.linalg.det(frames))[:, None, None]       # proper rotations
    bone = np.repeat(np.arange(B), 3)
    axis = np.tile([0, 1, 2], B)
    dofs = DofSet(bone=bone, axis=axis, axes=frames[bone, :, axis], lower=-np.ones(3 * B), upper=np.ones(3 * B))
    return parents, heads, frames, dofs


def _apply(kin, b, x):
    return kin.R[b] @ x + kin.t[b]


def test_rodrigues_is_a_rotation(rng):
    axes = rng.normal(size=(10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = rodrigues(axes, rng.normal(size=10) * 3)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(np.einsum("nij,nj->ni", R, axes), axes)       # the axis is fixed


def test_zero_pose_is_identity(rng):
    parents, heads, frames, dofs = _chain(rng)
    kin = forward_kinematics(parents, heads, dofs, np.zeros(dofs.size))
    assert np.allclose(kin.R, np.eye(3))
    assert np.allclose(kin.t, 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_spatial_twist_derivative_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    parents, heads, frames, dofs = _chain(rng, B=6)
    pose = rng.normal(size=dofs.size) * 1.5                           # far from rest
    kin = forward_kinematics(parents, heads, dofs, pose)
    anc = ancestors_matrix(parents)
    x = rng.normal(size=3)
    h = 1e-6
    for k in range(dofs.size):
        dp = np.zeros(dofs.size)
        dp[k] = h
        kp = forward_kinematics(parents, heads, dofs, pose + dp)
        km = forward_kinematics(parents, heads, dofs, pose - dp)
        for b in range(len(parents)):
            fd = (_apply(kp, b, x) - _apply(km, b, x)) / (2 * h)
            if k < 3:
                analytic = np.eye(3)[k]
            elif anc[b, dofs.bone[k - 3]]:
                j = k - 3
                analytic = np.cross(kin.omega[j], _apply(kin, b, x) - kin.point[j])
            else:
                analytic = np.zeros(3)
            assert np.allclose(fd, analytic, atol=1e-8 * max(1, np.abs(fd).max())), (k, b)


def test_joint_translation_jacobian_matches_finite_differences(rng):
    parents, heads, frames, dofs = _chain(rng, B=6)
    pose = rng.normal(size=dofs.size)
    R = 4
    head_jac = rng.normal(size=(len(parents), 3, R))
    kin = forward_kinematics(parents, heads, dofs, pose)
    J = joint_translation_jacobian(kin, ancestors_matrix(parents), head_jac)
    h = 1e-6
    for r in range(R):
        kp = forward_kinematics(parents, heads + h * head_jac[:, :, r], dofs, pose)
        km = forward_kinematics(parents, heads - h * head_jac[:, :, r], dofs, pose)
        assert np.allclose((kp.t - km.t) / (2 * h), J[:, :, r], atol=1e-8)
        # rotations do not depend on the joint positions
        assert np.allclose(kp.R, km.R)
