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
import scipy.sparse as sp

from ..body.kinematics import joint_translation_jacobian
from ..body.model import BodyModel, Posed
from ..body.skinning import blend_transforms, skin_points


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
    """Constants of one vertex set, reused across evaluations (the fitting loop calls
    `vertex_jacobian` with the same vertices many times): the rest-shape rows, the skin weights'
    sparsity, and which bones lie below each DOF's joint."""

    def __init__(self, model: BodyModel, index: np.ndarray):
        self.index = np.asarray(index)
        N, R = len(self.index), model.n_components
        self.mean = model.mean[self.index]                                        # (N, 3)
        self.basis = np.ascontiguousarray(model.basis[:, self.index].transpose(1, 2, 0))  # (N, 3, R)
        self.basis_mat = self.basis.reshape(3 * N, R)
        self.w_sparse = model.weights[self.index]                                # (N, B) CSR
        self.below = model.ancestors                                             # [b, j]: j is b or above b
        self.below_dof = np.ascontiguousarray(self.below[:, model.dofs.bone])    # (B, D)
        self.head_jac = model.joint_basis[: model.n_bones]                       # (B, 3, R)
        # Sparsity of the pose Jacobian's inner product: each nonzero skin weight (n, b) gives
        # the 4 entries (g_b(p_n) w_nb, w_nb) of row n at columns b, B + b, 2B + b, 3B + b.
        B = model.n_bones
        w = self.w_sparse
        self.nz_row = np.repeat(np.arange(N), np.diff(w.indptr))
        self.nz_bone = w.indices.astype(np.int64)
        self.nz_weight = w.data
        self.z_indptr = 4 * w.indptr
        self.z_indices = (self.nz_bone[:, None] + B * np.arange(4)[None]).ravel()

    def rest(self, shape: np.ndarray) -> np.ndarray:
        """Shaped rest positions (N, 3) of the vertex set."""
        return self.mean + (self.basis_mat @ shape).reshape(-1, 3)


def skinned_basis(A: np.ndarray, a: np.ndarray, basis: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Phi_chi(p, i) (N, 3, R): the blended rotation part A (N, 3, 3) applied to the rest
    eigenvectors basis (N, 3, R). Displacements get no translation `a` (seed eq. 6)."""
    return np.matmul(A, basis, out=out)


def _twist_operator(kin, below_dof: np.ndarray) -> np.ndarray:
    """M (4B, 3D) such that [g_b(p) w_pb | w_pb] @ M = dM(p)/d theta, laid out (i, k).

    Row j*B + b, column i*D + k holds skew(omega'_k)[i, j] if bone b lies below DOF k's joint;
    row 3B + b holds -(omega'_k x q'_k)[i] there: the two parts of omega'_k x (g_b(p) - q'_k).
    """
    B, D = below_dof.shape
    w = kin.omega
    S = np.zeros((D, 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    c = np.cross(w, kin.point)
    M = np.empty((4 * B, 3 * D))
    M[: 3 * B] = np.einsum("kij,bk->jbik", S, below_dof).reshape(3 * B, 3 * D)
    M[3 * B:] = -np.einsum("bk,ki->bik", below_dof, c).reshape(B, 3 * D)
    return M


def vertex_jacobian(model: BodyModel, shape, pose, index, want_shape: bool = True,
                    want_pose: bool = True, cache: JacobianCache | None = None,
                    out: np.ndarray | None = None, kin=None, joint_jac: np.ndarray | None = None) -> VertexJacobian:
    """Posed vertices `index` and dM/d phi (N, 3, R), dM/d chi (N, 3, 3 + D), all in bulk.

    out: optional (N, 3, n) buffer, n = R (if want_shape) + 3 + D (if want_pose), that receives
    the blocks side by side; the returned blocks are then views of it. kin: the skeleton's
    `Kinematics` for (shape, pose) if the caller has it already, and joint_jac (B, 3, R) its
    `joint_translation_jacobian` (both depend on the shape and pose only, not on the vertices:
    several vertex sets in one pose share them).
    """
    cache = cache if cache is not None else JacobianCache(model, index)
    shape = model._shape(shape)
    kin = model.kinematics(shape, pose) if kin is None else kin
    A, a = blend_transforms(cache.w_sparse, kin.R, kin.t)
    rest = cache.rest(shape)
    posed = Posed(skin_points(A, a, rest), A, a, kin, rest, cache.index)
    N, R = len(cache.index), model.n_components
    D = len(model.dofs.bone)
    if out is None and (want_shape or want_pose):
        out = np.empty((N, 3, R * want_shape + (3 + D) * want_pose))
    J_shape = J_pose = None
    if want_shape:
        J_shape = skinned_basis(A, a, cache.basis, out=out[:, :, :R])           # eq. 6
        C = joint_translation_jacobian(kin, cache.below, cache.head_jac) if joint_jac is None else joint_jac
        J_shape += (cache.w_sparse @ C.reshape(len(C), -1)).reshape(N, 3, R)
    if want_pose:
        B = model.n_bones
        J_pose = out[:, :, R * want_shape:]
        J_pose[:, :, :3] = np.eye(3)
        # Sum over bones b below DOF k of w_pb omega'_k x (g_b(p) - q'_k): a sparse product of the
        # weighted bone transforms of p (only where w_pb != 0) with the twist operator.
        b, n = cache.nz_bone, cache.nz_row
        gx = np.einsum("eij,ej->ei", kin.R[b], rest[n]) + kin.t[b]             # (nnz, 3)
        data = np.empty((len(b), 4))
        data[:, :3] = gx * cache.nz_weight[:, None]
        data[:, 3] = cache.nz_weight
        Z = sp.csr_matrix((data.ravel(), cache.z_indices, cache.z_indptr), shape=(N, 4 * B))
        J_pose[:, :, 3:] = (Z @ _twist_operator(kin, cache.below_dof)).reshape(N, 3, D)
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
