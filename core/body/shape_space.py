"""Shape eigenmatrix (seed eqs. 1-3) without forming the 3P x 3P autocorrelation matrix.

With X the S x 3P matrix of centred meshes (rows M_s - mean), C = X^T X / S. Its nonzero
eigenvalues equal those of the S x S Gram matrix G = X X^T / S, and if G u = lam u then
Phi = X^T u / sqrt(S lam) is a unit eigenvector of C with the same eigenvalue. So the whole
decomposition costs one S x S eigenproblem and two passes over X.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShapeSpace:
    """mean: (P, 3) float64 metres; basis: (R, P, 3) orthonormal eigenvectors (as 3P-vectors),
    most significant first; variances: (R,) eigenvalues of C (m^2); explained: (K,) cumulative
    explained-variance fraction of the first 1..K components of all nonzero ones (K >= R)."""

    mean: np.ndarray
    basis: np.ndarray
    variances: np.ndarray
    explained: np.ndarray


def choose_components(explained: np.ndarray, target: float = 0.99, max_components: int = 40) -> int:
    """Smallest R whose cumulative explained variance reaches `target`, capped at `max_components`."""
    reach = int(np.searchsorted(explained, target - 1e-12) + 1)
    return max(1, min(reach, max_components, len(explained)))


def _chunks(n: int, size: int):
    for i in range(0, n, size):
        yield slice(i, min(n, i + size))


def build_shape_space(meshes: np.ndarray, components: int | None = None, target: float = 0.99,
                      max_components: int = 40, chunk: int = 8192) -> ShapeSpace:
    """PCA of S registered meshes (S, P, 3) (any float dtype, metres).

    components: R to keep; None chooses it by `target` explained variance (at most
    `max_components`). Memory: the input plus O(S^2 + R * 3P) float64; columns are processed in
    chunks of `chunk` so the centred data is never copied whole in float64.
    """
    S, P, _ = meshes.shape
    if S < 2:
        raise ValueError("need at least two meshes to build a shape space")
    X = meshes.reshape(S, 3 * P)
    mean = np.zeros(3 * P)
    gram = np.zeros((S, S))
    for c in _chunks(3 * P, chunk):
        block = X[:, c].astype(np.float64)
        mean[c] = block.mean(axis=0)
        block -= mean[c]
        gram += block @ block.T
    gram /= S
    lam, U = np.linalg.eigh(gram)
    order = np.argsort(lam)[::-1]
    lam, U = lam[order], U[:, order]
    tol = max(lam[0], 0.0) * S * np.finfo(np.float64).eps * 10
    nonzero = int(np.sum(lam > tol))
    lam = np.clip(lam[:nonzero], 0.0, None)
    explained = np.cumsum(lam) / lam.sum()
    R = components if components is not None else choose_components(explained, target, max_components)
    if not 1 <= R <= nonzero:
        raise ValueError(f"asked for {R} components, the data has {nonzero} nonzero ones")
    scale = U[:, :R] / np.sqrt(S * lam[:R])          # (S, R)
    basis = np.empty((R, 3 * P))
    for c in _chunks(3 * P, chunk):
        block = X[:, c].astype(np.float64) - mean[c]
        basis[:, c] = scale.T @ block
    # Deterministic signs: the largest-magnitude entry of each eigenvector is positive.
    flip = np.sign(basis[np.arange(R), np.abs(basis).argmax(axis=1)])
    basis *= flip[:, None]
    return ShapeSpace(mean=mean.reshape(P, 3), basis=basis.reshape(R, P, 3),
                      variances=lam[:R].copy(), explained=explained)

