"""Linear blend skinning Theta_chi(p) (seed eqs. 4-6) and mesh normals.

Each vertex p gets the weighted blend of its bones' transforms, A_p = sum_b w_pb [R_b | t_b].
Positions get the whole blend (A_p x + a_p); directions (normals, eigenvector displacements) get
only the linear part A_p d, never the translation (the note under the seed's eq. 6).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def blend_transforms(weights, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex blended transforms from skin weights (N, B) (dense or sparse) and bone transforms
    R (B, 3, 3), t (B, 3): returns A (N, 3, 3) and a (N, 3)."""
    B = R.shape[0]
    A = weights @ R.reshape(B, 9)
    a = weights @ t
    return np.asarray(A).reshape(-1, 3, 3), np.asarray(a)


def skin_points(A: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Posed positions (N, 3) of rest positions x (N, 3) (metres)."""
    return np.einsum("nij,nj->ni", A, x) + a


def skin_directions(A: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Posed directions (N, 3) of rest directions d (N, 3): rotation part only, no translation."""
    return np.einsum("nij,nj->ni", A, d)


def skin_basis(A: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Skinned shape eigenvectors Phi_chi(p, i) (seed eq. 6): basis (R, N, 3) -> (R, N, 3)."""
    return np.einsum("nij,rnj->rni", A, basis)


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unnormalised face normals (F, 3): cross products, length = twice the triangle area."""
    v0, v1, v2 = (vertices[triangles[:, i]] for i in range(3))
    return np.cross(v1 - v0, v2 - v0)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh; isolated vertices get (0,0,1)."""
    fn = face_normals(vertices, triangles)
    V = len(vertices)
    F = len(triangles)
    # Scatter each face normal to its three corners with one sparse product (no Python loop).
    inc = sp.csr_matrix((np.ones(3 * F), (triangles.ravel(), np.repeat(np.arange(F), 3))),
                        shape=(V, F))
    n = inc @ fn
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    out[length[:, 0] == 0] = (0.0, 0.0, 1.0)
    return out


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the rows of v (N, 3); zero rows stay zero."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)
