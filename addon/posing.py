"""The core's rest skeleton and pose vectors as Blender bone data. Pure numpy: no bpy import, so it
is tested anywhere (tests/test_posing.py) and shared by the rig builder and the keyframe writer.

Why the mapping is exact. Blender poses a bone as

    pose_b = pose_parent @ rest_parent^-1 @ rest_b @ basis_b,     deform_b = pose_b @ rest_b^-1

and the core's bone transform g_b (model rest -> posed, `core.body.kinematics`) composes the same way,
g_b = g_parent @ [rotation of b's DOFs about b's rest head]. So deform_b == g_b for every bone
when each bone's basis is the rotation of its own DOFs written in its rest frame. We build every
Blender bone so that its rest frame (Bone.matrix_local's 3x3) equals `model.frames[b]` exactly
(`rest_bones`), which makes the non-root DOFs plain Euler angles:

- non-root bone b: its DOFs turn about frames[b]'s columns in the order x, y, z, R = Rx @ Ry @ Rz
  in the bone frame = Blender's 'ZYX' Euler mode with rotation_euler = (theta_x, theta_y,
  theta_z), missing DOFs 0 (a hinge whose DOF axis is the negated frame column gets -theta);
- root bone: the core translates by t = pose[:3] and turns by R_root (model axes, order from the
  DOF table: z, x, y) about the root head; its Blender basis is [F^T R_root F, F^T t] with
  F = frames[root], i.e. location F^T t and the quaternion of F^T R_root F.

The person's bones keep the mean body's rest frames (the DOF axes) and sit at the person's joints:
head = the person's joint, tail = head + (the person's bone length) * frames[b] y axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.body.kinematics import rodrigues
from ..core.body.rig import bone_frame

# Blender rotation modes the rig uses: they are part of the mapping above.
ROOT_ROTATION_MODE = "QUATERNION"
BONE_ROTATION_MODE = "ZYX"


@dataclass(frozen=True)
class RestBones:
    """Edit-bone data of a person's rig, model frame (= Blender world), metres.

    heads, tails (B, 3); rolls (B,) radians (Blender's EditBone.roll); frames (B, 3, 3) the rest
    frames these give (columns = bone x, y, z axes), equal to `model.frames`."""

    heads: np.ndarray
    tails: np.ndarray
    rolls: np.ndarray
    frames: np.ndarray


def solve_roll(head: np.ndarray, tail: np.ndarray, frame: np.ndarray) -> float:
    """The roll (rad) that makes Blender's frame of a bone head -> tail equal `frame` (3, 3).

    The bone direction must be frame[:, 1]; Blender's frame at roll r is rotation(y, r) @ frame
    at roll 0, so r is the angle from the roll-0 x axis to frame's x axis about y."""
    f0 = bone_frame(head, tail, 0.0)
    y = f0[:, 1]
    x0, x = f0[:, 0], frame[:, 0]
    return float(np.arctan2(np.cross(x0, x) @ y, x0 @ x))


def rest_bones(model, shape=None) -> RestBones:
    """Heads, tails and rolls of the person's bones: heads at the person's joints
    (`model.joints(shape)[0]`), each bone along its mean-body y axis with the person's length, and
    the roll that gives the mean-body frame, so that the DOF axes are the Blender bone axes."""
    heads, tails = model.joints(shape)
    lengths = np.linalg.norm(tails - heads, axis=1)
    new_tails = heads + lengths[:, None] * model.frames[:, :, 1]
    rolls = np.array([solve_roll(heads[b], new_tails[b], model.frames[b]) for b in range(model.n_bones)])
    return RestBones(heads=heads, tails=new_tails, rolls=rolls, frames=model.frames.copy())


def coefficients(model, shape) -> np.ndarray:
    """`shape` as float64 coefficients (R,) of `model` (None: the mean body); ValueError otherwise."""
    if shape is None:
        return np.zeros(model.n_components)
    shape = np.asarray(shape, dtype=np.float64)
    if shape.shape != (model.n_components,) or not np.all(np.isfinite(shape)):
        raise ValueError(f"shape has {shape.shape}, the model has {model.n_components} finite components")
    return shape


def root_index(model) -> int:
    return int(np.flatnonzero(np.asarray(model.parents) < 0)[0])


def _euler_layout(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(k, bone, axis, sign) for every non-root DOF: pose[3 + k] goes to euler[bone, axis] * sign.

    Checks the assumption the mapping rests on: each DOF axis is +- a column of its bone's rest
    frame and a bone's DOFs come in increasing axis order (x before y before z)."""
    dofs, root = model.dofs, root_index(model)
    ks = np.flatnonzero(dofs.bone != root)
    bones, axes = dofs.bone[ks], dofs.axis[ks]
    cols = model.frames[bones, :, axes]                     # (K, 3) frames[b][:, axis]
    sign = np.einsum("ij,ij->i", cols, dofs.axes[ks])
    if not np.allclose(np.abs(sign), 1.0, atol=1e-9):
        raise ValueError("a DOF axis is not an axis of its bone's rest frame: no Euler mapping")
    same = bones[1:] == bones[:-1]
    if np.any(same & (axes[1:] <= axes[:-1])):
        raise ValueError("a bone's DOFs are not in x, y, z order: no 'ZYX' Euler mapping")
    return ks, bones, axes, np.sign(sign)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (w, x, y, z) of rotation matrices (..., 3, 3), w >= 0 where
    the branch allows (Shepperd's method: the largest of w, x, y, z is computed directly)."""
    R = np.asarray(R, dtype=np.float64)
    m = {(i, j): R[..., i, j] for i in range(3) for j in range(3)}
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # 4 * (w, x, y, z) * (the component of that row's branch): each row is exact for its branch
    cands = np.stack([
        np.stack([1 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]], -1),
        np.stack([m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]], -1),
        np.stack([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]], -1),
        np.stack([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2]], -1),
    ], -2)                                                  # (..., 4 branches, 4)
    diag = np.stack([cands[..., k, k] for k in range(4)], -1)
    pick = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) (w, x, y, z), normalised first."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Quaternions (F, 4) with signs flipped so that consecutive ones have a non-negative dot
    product (q and -q are one rotation; interpolating keyframes must not take the long way)."""
    q = np.array(q, dtype=np.float64)
    if len(q) < 2:
        return q
    flip = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)])
    return q * sign[:, None]


@dataclass(frozen=True)
class PoseChannels:
    """Blender pose-bone channels of F poses of a rig built with `rest_bones`.

    location (F, 3) the root bone's location (m, in its rest frame); quaternion (F, 4) the root
    bone's rotation_quaternion (w, x, y, z), sign-continuous over the frames; euler (F, B, 3)
    every bone's rotation_euler in 'ZYX' mode (radians; the root's row is zero and unused)."""

    location: np.ndarray
    quaternion: np.ndarray
    euler: np.ndarray


def pose_channels(model, poses) -> PoseChannels:
    """Convert core pose vectors, (3 + D,) or (F, 3 + D), to Blender pose-bone channels.

    With these channels (root in QUATERNION mode, other bones in 'ZYX' Euler mode) the Blender
    deform matrix of every bone equals the core's g_b, so an Armature modifier with the model's
    skin weights reproduces `model.pose(shape, pose).vertices`."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    if poses.shape[1] != model.dofs.size:
        raise ValueError(f"poses have {poses.shape[1]} parameters, the model has {model.dofs.size}")
    n = len(poses)
    root = root_index(model)
    F = model.frames[root]
    # root rotation: the product of its DOF rotations in DOF order, about the model-frame axes
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for k in np.flatnonzero(model.dofs.bone == root):
        R = R @ rodrigues(np.broadcast_to(model.dofs.axes[k], (n, 3)), poses[:, 3 + k])
    basis = np.einsum("ji,fjk,kl->fil", F, R, F)            # F^T R F
    location = poses[:, :3] @ F                             # F^T t, row-wise
    quaternion = continuous_quaternions(matrix_to_quaternion(basis))
    euler = np.zeros((n, model.n_bones, 3))
    ks, bones, axes, sign = _euler_layout(model)
    euler[:, bones, axes] = poses[:, 3 + ks] * sign
    return PoseChannels(location=location, quaternion=quaternion, euler=euler)


def euler_zyx_matrix(euler: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of Blender 'ZYX' Euler angles (..., 3): Rx @ Ry @ Rz."""
    e = np.asarray(euler, dtype=np.float64)
    eye = np.eye(3)
    Rx = rodrigues(np.broadcast_to(eye[0], e.shape), e[..., 0])
    Ry = rodrigues(np.broadcast_to(eye[1], e.shape), e[..., 1])
    Rz = rodrigues(np.broadcast_to(eye[2], e.shape), e[..., 2])
    return Rx @ Ry @ Rz


def deform_matrices(model, rest: RestBones, channels: PoseChannels, frame: int = 0) -> np.ndarray:
    """Blender's deform matrices pose_b @ rest_b^-1 (B, 4, 4) for one frame of `channels`,
    computed the way Blender does from the rest bones: a check of the mapping without Blender."""
    B = model.n_bones
    rest_m = np.tile(np.eye(4), (B, 1, 1))
    rest_m[:, :3, :3], rest_m[:, :3, 3] = rest.frames, rest.heads
    basis = np.tile(np.eye(4), (B, 1, 1))
    basis[:, :3, :3] = euler_zyx_matrix(channels.euler[frame])
    root = root_index(model)
    basis[root, :3, :3] = quaternion_to_matrix(channels.quaternion[frame])
    basis[root, :3, 3] = channels.location[frame]
    pose = np.empty((B, 4, 4))
    for b in range(B):                                      # parents come before children
        p = model.parents[b]
        local = rest_m[b] @ basis[b]
        pose[b] = local if p < 0 else pose[p] @ np.linalg.inv(rest_m[p]) @ local
    return pose @ np.linalg.inv(rest_m)
