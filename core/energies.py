"""Point and normal distances between the posed model and target points, with analytic derivatives.

For a correspondence (model vertex p, target point T(q), weight w) and the posed model M, N:

    d_point(p, q)  = |M(p) - T(q)|^2
    d_normal(p, q) = <M(p) - T(q), N(p)>^2

and their derivatives (seed section II). Everything rests on the Jacobian of a posed vertex,
dM(p)/d(phi, chi), computed in bulk for a set of vertices:

* shape (eq. 7): dM(p)/d phi_i = Phi_chi(p, i) + sum_b w_pb dt_b/d phi_i. The first term is the
  skinned eigenvector (rotated, never translated: eq. 6). The second is ours: our joints follow the
  shape (joints = regressor @ rest mesh), so a bone's translation t_b = sum_k (R_before_k -
  R_after_k) q_k moves with phi when the body is posed. It vanishes at the rest pose.
* pose (eqs. 9-12): for the root translation, the unit vectors; for a revolute DOF k of joint j,
  the spatial twist applied to the skinned point of the bones below j:
      dM(p)/d theta_k = omega'_k x (sum_{b below j} w_pb g_b(p) - W_pj q'_k),  W_pj = sum_{b below j} w_pb
* the normal N(p) is held fixed within one linearisation (as in the seed): d_normal's derivative is
  2 <M - T, N> <dM, N>, not counting how N turns.

Least-squares form (what the solver uses): residuals sqrt(w) (M(p) - T(q)) (3 per
correspondence) and sqrt(w) <M(p) - T(q), N(p)> (1 per correspondence), so that the squared
residuals are w d_point and w d_normal.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import joint_translation_jacobian
from .model import BodyModel, Posed


@dataclass(frozen=True)
class Correspondences:
    """vertex (N,) model vertex indices; target (N, 3) points T(q) in the model frame (m);
    normal (N, 3) unit normals N(p) held fixed for d_normal (or None: point term only);
    weight (N,) non-negative weights (None: all 1)."""

    vertex: np.ndarray
    target: np.ndarray
    normal: np.ndarray | None = None
    weight: np.ndarray | None = None

    def weights(self) -> np.ndarray:
        return np.ones(len(self.vertex)) if self.weight is None else np.asarray(self.weight, float)


@dataclass(frozen=True)
class VertexJacobian:
    """Posed vertices and their Jacobians. posed: the `Posed` body of the vertex set;
    shape: (N, 3, R) or None; pose: (N, 3, 3 + D) or None (translation columns first)."""

    posed: Posed
    shape: np.ndarray | None
    pose: np.ndarray | None


class JacobianCache:
    """Per vertex-set constants (dense skin weights, bone-below masks), reused across calls."""

    def __init__(self, model: BodyModel, index: np.ndarray):
        self.index = np.asarray(index)
        self.w = model.weights[self.index].toarray()                    # (N, B)
        below = model.ancestors                                         # [b, j]: j is b or above b
        self.below = below
        self.w_below = self.w @ below                                   # (N, B): W_pj
        self.head_jac = model.joint_basis[: model.n_bones]              # (B, 3, R)


def vertex_jacobian(model: BodyModel, shape, pose, index, want_shape: bool = True,
                    want_pose: bool = True, cache: JacobianCache | None = None) -> VertexJacobian:
    """Posed vertices `index` and dM/d phi (N, 3, R), dM/d chi (N, 3, 3 + D), all in bulk."""
    cache = cache if cache is not None else JacobianCache(model, index)
    posed = model.pose(shape, pose, cache.index)
    kin = posed.kin
    N = len(cache.index)
    J_shape = J_pose = None
    if want_shape:
        J_shape = model.posed_basis(posed).transpose(1, 2, 0)          # (N, 3, R) eq. 6
        C = joint_translation_jacobian(kin, cache.below, cache.head_jac)  # (B, 3, R)
        J_shape = J_shape + (cache.w @ C.reshape(len(C), -1)).reshape(N, 3, -1)
    if want_pose:
        B = model.n_bones
        D = len(model.dofs.bone)
        # Each bone's transform of each vertex, weighted: Z[n, b] = w_nb g_b(p_n)      (N, B, 3)
        gx = np.einsum("bij,nj->nbi", kin.R, posed.rest) + kin.t
        Z = (cache.w[:, :, None] * gx).transpose(0, 2, 1).reshape(3 * N, B)
        Y = (Z @ cache.below).reshape(N, 3, B)                           # sum over bones below j
        jb = model.dofs.bone
        diff = Y[:, :, jb] - cache.w_below[:, None, jb] * kin.point.T[None]     # (N, 3, D)
        J_pose = np.empty((N, 3, 3 + D))
        J_pose[:, :, :3] = np.eye(3)
        J_pose[:, :, 3:] = np.cross(kin.omega.T[None], diff, axisa=1, axisb=1, axisc=1)
    return VertexJacobian(posed, J_shape, J_pose)


# --- the seed's distances and their derivatives --------------------------------------------

def d_point(M: np.ndarray, T: np.ndarray) -> np.ndarray:
    """|M(p) - T(q)|^2 per correspondence (N,), m^2."""
    return np.sum((M - T) ** 2, axis=1)


def d_normal(M: np.ndarray, T: np.ndarray, N: np.ndarray) -> np.ndarray:
    """<M(p) - T(q), N(p)>^2 per correspondence (N,), m^2."""
    return np.sum((M - T) * N, axis=1) ** 2


def d_point_gradient(M: np.ndarray, T: np.ndarray, dM: np.ndarray) -> np.ndarray:
    """d d_point / d params (N, n) = 2 <M - T, dM> (eqs. 7 and 9); dM (N, 3, n)."""
    return 2.0 * np.einsum("ni,nij->nj", M - T, dM)


def d_normal_gradient(M: np.ndarray, T: np.ndarray, N: np.ndarray, dM: np.ndarray) -> np.ndarray:
    """d d_normal / d params (N, n) = 2 <M - T, N> <dM, N> (eqs. 8 and 10), N held fixed."""
    return 2.0 * np.sum((M - T) * N, axis=1)[:, None] * np.einsum("ni,nij->nj", N, dM)


# --- least-squares residual blocks ---------------------------------------------------------

def point_residuals(M: np.ndarray, corr: Correspondences, dM: np.ndarray | None = None):
    """Residuals (3N,) sqrt(w)(M - T) and, given dM (N, 3, n), their Jacobian (3N, n)."""
    s = np.sqrt(corr.weights())[:, None]
    r = (s * (M - corr.target)).ravel()
    if dM is None:
        return r, None
    return r, (s[:, :, None] * dM).reshape(-1, dM.shape[2])


def normal_residuals(M: np.ndarray, corr: Correspondences, dM: np.ndarray | None = None):
    """Residuals (N,) sqrt(w)<M - T, N> and, given dM, their Jacobian (N, n) with N held fixed."""
    s = np.sqrt(corr.weights())
    r = s * np.sum((M - corr.target) * corr.normal, axis=1)
    if dM is None:
        return r, None
    return r, s[:, None] * np.einsum("ni,nij->nj", corr.normal, dM)
