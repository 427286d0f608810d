"""Kinematic chain as a product of exponentials of twists (Murray, Li, Sastry, ch. 4).

The pose vector chi = [t_x, t_y, t_z, theta_1 .. theta_D] (metres, radians): a root translation,
then one angle per revolute degree of freedom. DOF k turns about the unit axis omega_k (a fixed
axis of its bone's rest frame, in the model frame) through the bone's rest head q_k; its twist is
xi_k = (-omega_k x q_k, omega_k). A bone's rigid transform is the product of the exponentials of all
DOFs on the path from the root down to it, in order:

    g_b = exp(xi_t) * prod_{k in path(b)} exp(xi_k theta_k),   g_b(x) = R_b x + t_b

The derivative of a transformed point by theta_k is the current *spatial* twist of DOF k applied to
it: d(g_b x)/d theta_k = omega'_k x (g_b x - q'_k), where omega'_k and q'_k are omega_k and q_k
carried by the transform of everything before DOF k. For the root translation the derivative is
the unit vector. `forward_kinematics` returns these spatial axes and points with the transforms.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DofSet:
    """Layout of the rotational part of the pose vector.

    bone: (D,) int, the bone each DOF turns (about that bone's head); axis: (D,) int in {0, 1, 2},
    which axis (x, y, z); axes: (D, 3) that axis as a unit vector in the model frame (rest);
    lower, upper: (D,) radians, joint limits. DOFs of one bone are contiguous and apply in order.
    For every bone but the root the axes are the bone's rest frame (y runs along the bone), in
    order x, y, z, like Blender's 'ZYX' Euler mode (R = Rx @ Ry @ Rz in the bone frame). The root
    turns about the model axes z, x, y (R = Rz @ Rx @ Ry): turning around is one angle, the yaw.
    """

    bone: np.ndarray
    axis: np.ndarray
    axes: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def size(self) -> int:
        """Length of the pose vector: 3 translations plus D angles."""
        return 3 + len(self.bone)


@dataclass(frozen=True)
class Kinematics:
    """Posed skeleton. R: (B, 3, 3) and t: (B, 3) bone transforms (model rest -> posed, metres);
    omega: (D, 3) spatial DOF axes; point: (D, 3) a point on each axis (the posed joint);
    r_before, r_after: (B, 3, 3) the rotation of the chain just before and just after the bone's
    own DOFs (equal for bones without DOFs), which give d t_b / d q (see `joint_translation_jacobian`).
    """

    R: np.ndarray
    t: np.ndarray
    omega: np.ndarray
    point: np.ndarray
    r_before: np.ndarray
    r_after: np.ndarray


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """exp(skew(axis) * angle) for unit axes (..., 3) and angles (...): rotations (..., 3, 3)."""
    k = skew(axis)
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def forward_kinematics(parents: np.ndarray, heads: np.ndarray, dofs: DofSet,
                       pose: np.ndarray) -> Kinematics:
    """Bone transforms and spatial twists for one pose.

    parents: (B,) parent index, -1 for the root, parents before children; heads: (B, 3) rest joint
    positions (m); dofs: the DOF table with its axes; pose: (3 + D,) as in `DofSet`. The root's
    transform starts with the translation pose[:3].
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (dofs.size,):
        raise ValueError(f"pose has shape {pose.shape}, expected ({dofs.size},)")
    B = len(parents)
    D = len(dofs.bone)
    axes = dofs.axes                                  # (D, 3) rest DOF axes, model frame
    rot = rodrigues(axes, pose[3:])                   # (D, 3, 3) each DOF's own rotation
    R = np.empty((B, 3, 3))
    t = np.empty((B, 3))
    r_before = np.empty((B, 3, 3))
    omega = np.empty((D, 3))
    point = np.empty((D, 3))
    # DOFs are grouped by bone in increasing bone order; find each bone's slice once.
    starts = np.searchsorted(dofs.bone, np.arange(B), side="left")
    ends = np.searchsorted(dofs.bone, np.arange(B), side="right")
    for b in range(B):
        p = parents[b]
        if p < 0:
            Rg, tg = np.eye(3), pose[:3].copy()
        else:
            Rg, tg = R[p], t[p]
        r_before[b] = Rg
        q = heads[b]
        for k in range(starts[b], ends[b]):
            omega[k] = Rg @ axes[k]
            point[k] = Rg @ q + tg
            # g <- g * exp(xi_k theta_k), exp(xi theta) = [Rk, (I - Rk) q]
            tg = Rg @ (q - rot[k] @ q) + tg
            Rg = Rg @ rot[k]
        R[b], t[b] = Rg, tg
    return Kinematics(R=R, t=t, omega=omega, point=point, r_before=r_before, r_after=R.copy())


def ancestors_matrix(parents: np.ndarray) -> np.ndarray:
    """(B, B) 0/1 matrix A with A[b, k] = 1 when k is b or an ancestor of b."""
    B = len(parents)
    A = np.eye(B)
    for b in range(B):
        if parents[b] >= 0:
            A[b] += A[parents[b]]
    return np.minimum(A, 1.0)


def joint_translation_jacobian(kin: Kinematics, ancestors: np.ndarray,
                               head_jac: np.ndarray) -> np.ndarray:
    """d t_b / d phi for every bone: (B, 3, R).

    The joints follow the shape, heads(phi) = mean_heads + head_jac @ phi with head_jac (B, 3, R),
    and the translation part of g_b is linear in the heads on its path:
    t_b = t_root + sum_k (r_before_k - r_after_k) q_k over k in path(b).
    """
    E = np.einsum("kij,kjr->kir", kin.r_before - kin.r_after, head_jac)
    return np.einsum("bk,kir->bir", ancestors, E)
